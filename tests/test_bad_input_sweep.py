"""The README's promise for every command: bad input is one line on stderr and exit status 2.

Each command is given what a user may mistype: a binary file, a text file, an empty folder or
a missing path where a run, a benchmark, a network or a property is expected, and an unknown
flag. None may print a traceback or more than one line.
"""
from __future__ import annotations

import contextlib
import io

import pytest

from checker.cli import main as checker
from reach.cli import main as reach
from vnngen.cli import main as vnngen
from vnngen.submission import main as submission

KINDS = ["binary", "text", "empty_dir", "missing"]


@pytest.fixture
def bad(tmp_path, request):
    kind = request.param
    p = tmp_path / f"bad_{kind}"
    if kind == "binary":
        p.write_bytes(bytes(range(256)) * 12)
    elif kind == "text":
        p.write_text("hello\n")
    elif kind == "empty_dir":
        p.mkdir()
    return str(p)


def _commands(b: str, out: str):
    return [
        (reach, ["show", b, "cell_0"]), (reach, ["summary", b]), (reach, ["gap", b]),
        (reach, ["verify", b, "--timeout", "1"]), (reach, ["table", b]),
        (reach, ["refine-list", b, "--u-from-bounds", b]),
        (reach, ["plot", b, "--out", out]), (reach, ["report", b, "--out", out]),
        (reach, ["bounds-check", b]), (reach, ["bounds-compare", b, b]),
        (reach, ["run", "--network", b, "--out", out, "--grid", "4x4"]),
        (vnngen, ["export", "--models", b, "--out", out]),
        (vnngen, ["export", "--run", b, "--out", out]),
        (submission, ["--out", out, "--config", b]), (submission, ["--out", out, "--models", b]),
        (checker, ["verify", b, b]), (checker, ["batch", b]),
        (checker, ["verify", "cell_0", "--bench", b]), (checker, ["verify", "cell_0", "--run", b]),
        (checker, ["verify", b, b, "--config", b]),
    ]


def _call(fn, argv):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = fn(argv)
    return rc, err.getvalue()


@pytest.mark.parametrize("bad", KINDS, indirect=True)
def test_every_command_refuses_a_bad_path_in_one_line(bad, tmp_path):
    for fn, argv in _commands(bad, str(tmp_path / "out")):
        rc, err = _call(fn, argv)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert rc == 2 and len(lines) == 1 and "Traceback" not in err, (argv, rc, err)
        assert "error:" in lines[0] and "(fix: " in lines[0], (argv, err)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("fn, argv", [
    (reach, ["run", "--bogus"]), (reach, []), (reach, ["show"]), (checker, ["verify"]),
    (checker, ["batch", "a", "b"]), (vnngen, ["export"]), (vnngen, ["export", "--form", "x"]),
    (reach, ["run", "--workers", "two"]), (submission, ["--bogus"]), (submission, []),
])
def test_usage_errors_are_one_line(fn, argv, capsys):
    try:
        rc = fn(argv)
    except SystemExit as exc:              # reach and vnngen let argparse exit
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "error:" in err and "--help" in err


# -- reach certify: the same promise for the one command that chains every stage ---------------
def _one_line_refusal(argv: list[str]) -> str:
    rc, err = _call(reach, argv)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, (argv, rc, err)
    assert "error:" in lines[0] and "(fix: " in lines[0], (argv, err)
    return lines[0]


def _store_of(run_dir, network: str, grid: list[int]) -> None:
    """A run folder as `reach run` leaves it (metadata only: nothing has to be computed)."""
    from reach.run_inputs import file_sha256
    from reach.store import RunStore

    with RunStore.open(str(run_dir), create=True) as st:
        st.set_meta({"system": "taxinet", "grid": grid, "network": network,
                     "network_sha256": file_sha256(network), "options": {},
                     "reach_options": {}, "options_hash": "0" * 16})


@pytest.mark.parametrize("grid", ["4", "4x4x4", "0x4", "axb", "4x" + "9" * 12])
def test_certify_refuses_a_bad_grid_in_one_line(grid, tmp_path):
    line = _one_line_refusal(["certify", str(tmp_path / "run"), "--grid", grid, "--no-progress"])
    assert "--grid" in line
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("bad", KINDS, indirect=True)
def test_certify_refuses_a_bad_network_in_one_line(bad, tmp_path):
    _one_line_refusal(["certify", str(tmp_path / "run"), "--network", bad, "--grid", "4x4",
                       "--no-progress"])
    assert not (tmp_path / "run").exists()


def test_certify_refuses_a_file_as_its_run_folder(tmp_path):
    f = tmp_path / "run"
    f.write_text("not a folder\n")
    line = _one_line_refusal(["certify", str(f), "--grid", "4x4", "--no-progress"])
    assert "is a file" in line and f.read_text() == "not a folder\n"


def test_certify_refuses_a_run_of_another_network(tmp_path):
    from tests.reach.test_verify_pass import _controller

    a, b = _controller(tmp_path / "a.onnx"), _controller(tmp_path / "b.onnx", seed=5)
    _store_of(tmp_path / "run", str(a), [4, 4])
    line = _one_line_refusal(["certify", str(tmp_path / "run"), "--network", str(b),
                              "--no-progress"])
    assert "another network" in line


def test_certify_names_recompute_for_a_run_of_other_options(tmp_path):
    # an earlier `reach run` without the escape rule: certify's ∞ Hz stage would turn its cells
    # stale, so it refuses, naming what differs and `reach certify --recompute`
    from tests.reach.test_verify_pass import _controller

    net = str(_controller(tmp_path / "tiny.onnx"))
    run = str(tmp_path / "run")
    rc, err = _call(reach, ["run", "--network", net, "--out", run, "--grid", "4x4", "--cells",
                            "5", "--workers", "1", "--n-sims", "20", "--n-regression", "500",
                            "--no-progress"])
    assert rc == 0, err
    line = _one_line_refusal(["certify", run, "--network", net, "--workers", "1",
                              "--no-progress"])
    assert "other options" in line and "--gamma-growth" in line
    assert "reach certify --recompute" in line


def test_certify_passes_recompute_to_its_drivers(tmp_path, monkeypatch):
    from reach import pipeline
    from tests.reach.test_verify_pass import _controller

    seen = []

    def fake_run(req, *args, **kwargs):
        seen.append(req.recompute)
        raise KeyboardInterrupt                 # stop the chain here (exit 130)

    monkeypatch.setattr(pipeline, "run", fake_run)
    net = str(_controller(tmp_path / "tiny.onnx"))
    for flags, want in (([], False), (["--recompute"], True)):
        rc, _ = _call(reach, ["certify", str(tmp_path / "run"), "--network", net, "--grid",
                              "4x4", "--no-progress", *flags])
        assert rc == 130 and seen[-1] is want


@pytest.mark.parametrize("argv", [["certify"], ["certify", "r", "--grid"],
                                  ["certify", "r", "--recompute", "x"],
                                  ["certify", "r", "--gamma-retries", "many"]])
def test_certify_usage_errors_are_one_line(argv, capsys):
    try:
        rc = reach(argv)
    except SystemExit as exc:
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "error:" in err and "--help" in err
