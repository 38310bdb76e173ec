"""`checker` on bad input: one line on stderr (file, place, fix), exit 2, no file's content.

Binary csv files, instances.csv paths leaving the benchmark folder, input bounds beyond
float32, non-ASCII digits, and messages that never copy more than a short token of a file.
"""
from __future__ import annotations

import pytest

from checker.cli import main
from tests.checker.frontend_nets import BOX, HEAD, write_net, write_prop
from tests.helpers import assert_one_line_error


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CHECKER_CACHE_DIR", str(tmp_path / "cache"))


def _one_line(capsys, *needles) -> str:
    return assert_one_line_error(capsys.readouterr().err, "checker", *needles)


def test_batch_on_a_binary_csv(tmp_path, capsys):
    bad = tmp_path / "instances.csv"
    bad.write_bytes(bytes(range(256)) * 8)
    assert main(["batch", str(bad)]) == 2
    _one_line(capsys, "instances.csv", "not a text CSV file")
    nul = tmp_path / "nul.csv"
    nul.write_bytes(b"onnx/a.onnx,\x00p.vnnlib,60\n")
    assert main(["batch", str(nul)]) == 2
    _one_line(capsys, "nul.csv")


SECRET = "TOPSECRET-do-not-print-" * 40


@pytest.mark.parametrize("where", ["../outside/secret.vnnlib", "ABS",
                                   "sub/../../outside/secret.vnnlib"])
def test_instances_path_leaving_the_folder_is_refused(tmp_path, capsys, where):
    bench, outside = tmp_path / "bench", tmp_path / "outside"
    bench.mkdir()
    outside.mkdir()
    (outside / "secret.vnnlib").write_text(SECRET)
    net = write_net(bench / "n.onnx")
    rel = str(outside / "secret.vnnlib") if where == "ABS" else where
    (bench / "instances.csv").write_text(f"n.onnx,{rel},60\n")
    assert main(["batch", str(bench / "instances.csv")]) == 2
    err = _one_line(capsys, "instances.csv:1", "leaves the benchmark folder")
    assert "TOPSECRET" not in err
    assert net


@pytest.mark.parametrize("link", ["file", "folder", "gz", "through_dotdot"])
def test_instances_link_leaving_the_folder_is_refused(tmp_path, capsys, link):
    """A link inside the benchmark whose real path is outside it is not followed."""
    bench, outside = tmp_path / "bench", tmp_path / "outside"
    bench.mkdir()
    outside.mkdir()
    (outside / "secret.vnnlib").write_text(SECRET)
    write_net(bench / "n.onnx")
    if link == "file":
        (bench / "p.vnnlib").symlink_to(outside / "secret.vnnlib")
        rel = "p.vnnlib"
    elif link == "folder":
        (bench / "vnnlib").symlink_to(outside, target_is_directory=True)
        rel = "vnnlib/secret.vnnlib"
    elif link == "gz":                      # only the .gz exists, and it is the link
        (bench / "p.vnnlib.gz").symlink_to(outside / "secret.vnnlib")
        rel = "p.vnnlib"
    else:                                   # lexically inside, physically outside
        (outside / "deeper").mkdir()
        (bench / "sub").symlink_to(outside / "deeper", target_is_directory=True)
        rel = "sub/../secret.vnnlib"
    (bench / "instances.csv").write_text(f"n.onnx,{rel},60\n")
    assert main(["batch", str(bench / "instances.csv")]) == 2
    err = _one_line(capsys, "instances.csv:1", "property", "link that leaves the benchmark",
                    "copy a linked file")
    assert "TOPSECRET" not in err


def test_links_inside_the_folder_are_followed(tmp_path, capsys):
    bench = tmp_path / "bench"
    (bench / "nets").mkdir(parents=True)
    write_net(bench / "nets" / "n.onnx")
    (bench / "alias").symlink_to(bench / "nets", target_is_directory=True)
    write_prop(bench / "p.vnnlib", "joint_unsat")
    (bench / "q.vnnlib").symlink_to(bench / "p.vnnlib")
    (bench / "instances.csv").write_text("alias/n.onnx,q.vnnlib,60\n")
    assert main(["batch", str(bench / "instances.csv")]) == 0, capsys.readouterr().err
    assert "unsat" in capsys.readouterr().out


def test_messages_quote_only_a_short_token(tmp_path, capsys):
    net = write_net(tmp_path / "n.onnx")
    for text in (SECRET, "(assert " + SECRET + ")", HEAD + "(assert (<= " + SECRET + " 1))"):
        p = tmp_path / "p.vnnlib"
        p.write_text(text)
        assert main(["verify", net, str(p)]) == 2
        err = _one_line(capsys, "p.vnnlib:")
        assert "TOPSECRET-do-not-print-TOPSECRET" not in err and len(err) < 400, err


def test_csv_row_is_not_echoed(tmp_path, capsys):
    (tmp_path / "instances.csv").write_text(SECRET + "," + SECRET + "\n")
    assert main(["batch", str(tmp_path / "instances.csv")]) == 2
    err = _one_line(capsys, "instances.csv:1", "2 field(s)")
    assert SECRET[:60] not in err


@pytest.mark.parametrize("bound", ["3.5e38", "1e308", "-3.5e38", "-1e300"])
def test_input_bound_beyond_float32_is_a_clear_error(tmp_path, capsys, bound):
    net = write_net(tmp_path / "n.onnx")
    side = ">=" if bound.startswith("-") else "<="
    box = BOX.replace(f"(assert ({side} X_1 {'-1' if side == '>=' else '1'}))",
                      f"(assert ({side} X_1 {bound}))")
    assert box != BOX
    p = tmp_path / "p.vnnlib"
    p.write_text(HEAD + box + "(assert (>= Y_0 1.5))\n")
    assert main(["verify", net, str(p), "--timeout", "20"]) == 2
    _one_line(capsys, "p.vnnlib:4:", "X_1", "beyond the float32 range", "3.4e38")


def test_largest_float32_bound_is_accepted(tmp_path, capsys):
    net = write_net(tmp_path / "n.onnx")
    p = tmp_path / "p.vnnlib"
    p.write_text(HEAD + BOX.replace("(<= X_1 1)", "(<= X_1 3.4028234663852886e38)")
                 + "(assert (>= Y_0 1.5))\n")
    assert main(["verify", net, str(p), "--timeout", "20"]) == 0
    assert capsys.readouterr().out.strip() == "sat"


@pytest.mark.parametrize("text, needle", [
    (HEAD + BOX + "(assert (>= Y_0 \uff10.43))\n", "is not a declared variable or a number"),
    (HEAD + BOX.replace("(<= X_0 1)", "(<= X_0 \uff11)") + "(assert (>= Y_0 1))\n",
     "is not a declared variable or a number"),
    (HEAD.replace("X_1", "X_\uff11") + BOX + "(assert (>= Y_0 1))\n", "is neither X_i nor Y_i"),
])
def test_fullwidth_digits_are_refused(tmp_path, capsys, text, needle):
    net = write_net(tmp_path / "n.onnx")
    p = tmp_path / "p.vnnlib"
    p.write_text(text)
    assert main(["verify", net, str(p)]) == 2
    _one_line(capsys, "p.vnnlib:", needle)


def test_fullwidth_timeout_in_csv_is_refused(tmp_path, capsys):
    write_net(tmp_path / "n.onnx")
    write_prop(tmp_path / "p.vnnlib", "sat")
    (tmp_path / "instances.csv").write_text("n.onnx,p.vnnlib,\uff19\uff10\n")
    assert main(["batch", str(tmp_path / "instances.csv")]) == 2
    _one_line(capsys, "instances.csv:1", "timeout > 0")


def test_property_path_is_a_folder(tmp_path, capsys):
    net = write_net(tmp_path / "n.onnx")
    (tmp_path / "d.vnnlib").mkdir()
    assert main(["verify", net, str(tmp_path / "d.vnnlib")]) == 2
    _one_line(capsys, "d.vnnlib")


@pytest.mark.parametrize("term", ["(* 1e200 1e200 X_0)", "(+ 1e308 1e308)",
                                  "(- (* 1e200 1e200 X_0) (* 1e200 1e200 X_0))"])
def test_constants_overflowing_when_folded_are_refused(tmp_path, capsys, term):
    """1e200 * 1e200 is not a float64: an inf (or inf - inf = nan) row would be a different
    property (nan comparisons are false), so it is refused, not decided."""
    net = write_net(tmp_path / "n.onnx")
    p = tmp_path / "p.vnnlib"
    p.write_text(HEAD + BOX + f"(assert (<= {term} Y_0))\n")
    assert main(["verify", net, str(p)]) == 2
    _one_line(capsys, "p.vnnlib:5:", "overflow float64")


def test_fullwidth_tensor_index_is_refused():
    from checker.errors import InputError
    from checker.io.vnnlib import parse_vnnlib
    text = ("(vnnlib-version <2.0>)\n(declare-network N (declare-input X Real [2]) "
            "(declare-output Y Real [1]))\n(assert (>= X[0] 0))(assert (<= X[0] 1))"
            "(assert (>= X[1] 0))(assert (<= X[1] 1))(assert (>= Y[0] 1))")
    assert len(parse_vnnlib(text).queries) == 1
    with pytest.raises(InputError, match=r"<string>:3:75: non-ASCII character '１' \(U\+FF11\)"):
        parse_vnnlib(text.replace("(<= X[1] 1)", "(<= X[\uff11] 1)"))


def test_box_bounds_are_never_negative_zero():
    """(<= X_0 0) with (>= X_0 0) gave the box [0.0, -0.0]: equal values, but numpy's uniform
    refuses it (high - low < 0); found by the fuzz tests."""
    import numpy as np

    from checker.io.vnnlib import parse_vnnlib
    spec = parse_vnnlib("(declare-const X_0 Real)(declare-const Y_0 Real)"
                        "(assert (<= X_0 0))(assert (<= 0 X_0))(assert (>= Y_0 -0.0))")
    box = spec.queries[0].input_box
    assert not np.any(np.signbit(box))
    np.random.default_rng(0).uniform(box[:, 0], box[:, 1])
