"""The converted-network cache never serves a network that is not the file's.

Every entry is untrusted: a damaged one (truncated, not a zip, wrong shapes, NaN, edited
metadata) and an edited one whose digest was recomputed (only the onnxruntime probe can tell)
are rejected and rebuilt from the ONNX file, and the verdict equals the one without the cache.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from checker.cli import main
from checker.io import network_cache
from checker.io.network_cache import (CacheMismatch, _arrays_digest, cache_key, load_cached,
                                      load_network_cached)
from checker.io.onnx_graph import load_network
from tests.checker.frontend_nets import write_net
from tests.conftest import LINEARIZENN


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CHECKER_CACHE_DIR", str(tmp_path / "cache"))


def _entry(tmp_path):
    (entry,) = (tmp_path / "cache").glob("*.npz")
    return entry


def _rewrite(entry, edit, digest: bool = True) -> None:
    """Apply edit(arrays, meta) to a cache entry; recompute its digest unless told not to."""
    with np.load(entry) as z:
        arrays = {k: z[k].copy() for k in z.files}
    meta = json.loads(str(arrays["meta"][()]))
    edit(arrays, meta)
    if digest:
        meta["arrays_sha256"] = _arrays_digest(arrays)
    arrays["meta"] = np.array(json.dumps(meta))
    with open(entry, "wb") as fh:
        np.savez(fh, **arrays)


def _zero_last_layer(arrays, meta) -> None:
    k = len(meta["nodes"]) - 1
    for name in arrays:
        if name == f"b{k}" or name.startswith(f"w{k}_"):
            arrays[name][...] = 0.0


def _constant_safe_output(arrays, meta) -> None:
    """Output layer zeroed, bias (0, -100): outside both disjuncts of prop_10_10 everywhere."""
    _zero_last_layer(arrays, meta)
    arrays[f"b{len(meta['nodes']) - 1}"][...] = [0.0, -100.0]


def _verify(capsys, *argv):
    rc = main(["verify", *map(str, argv), "--timeout", "120"])
    out, err = capsys.readouterr()
    return rc, out.strip(), err


@pytest.mark.shared
@pytest.mark.parametrize("tamper", [_zero_last_layer, _constant_safe_output],
                         ids=["zeroed", "constant-safe"])
@pytest.mark.parametrize("digest", [True, False], ids=["digest-recomputed", "digest-stale"])
def test_edited_output_layer_in_the_cache_is_rebuilt_and_the_verdict_is_sat(
        tmp_path, capsys, digest, tamper):
    onnx, prop = LINEARIZENN / "onnx" / "AllInOne_10_10.onnx", \
        LINEARIZENN / "vnnlib" / "prop_10_10.vnnlib"
    if not onnx.exists():
        pytest.skip("linearizenn not present")
    assert _verify(capsys, onnx, prop, "--no-cache")[:2] == (0, "sat")   # the known answer
    assert _verify(capsys, onnx, prop)[:2] == (0, "sat")                 # fills the cache
    _rewrite(_entry(tmp_path), tamper, digest)
    with pytest.raises(CacheMismatch, match="onnxruntime" if digest else "digest"):
        load_cached(str(onnx))
    rc, out, err = _verify(capsys, onnx, prop)
    assert (rc, out) == (0, "sat")
    assert "rejected" in err and err.count("\n") == 1
    assert load_cached(str(onnx)) is not None                            # rebuilt, proven


@pytest.mark.shared
def test_the_tampered_entry_would_have_answered_unsat(tmp_path, capsys, monkeypatch):
    """The planted bug: with the checks off, the zeroed entry is trusted and the verdict flips
    (so the test above fails if the probe stops working)."""
    onnx, prop = LINEARIZENN / "onnx" / "AllInOne_10_10.onnx", \
        LINEARIZENN / "vnnlib" / "prop_10_10.vnnlib"
    if not onnx.exists():
        pytest.skip("linearizenn not present")
    _verify(capsys, onnx, prop)
    _rewrite(_entry(tmp_path), _constant_safe_output, digest=True)
    monkeypatch.setattr(network_cache, "_check_behaviour", lambda net, key: None)
    assert _verify(capsys, onnx, prop)[:2] == (0, "unsat")


# The tiny network converts to: node 0 input, node 1 ReLU, node 2 affine (w2_0, b2).


def _truncate(entry):
    entry.write_bytes(entry.read_bytes()[:200])


def _garbage(entry):
    entry.write_bytes(b"PK\x03\x04 not really a zip")


def _edit(fn):
    return lambda entry: _rewrite(entry, fn)


def _wrong_shape(arrays, meta):
    arrays["w2_0"] = np.ones((3, 5))


def _nan(arrays, meta):
    arrays["w2_0"][0, 0] = np.nan


def _meta_bool(arrays, meta):
    meta["nodes"][1] = ["relu", True, 2]


def _meta_forward_ref(arrays, meta):
    meta["nodes"][1] = ["relu", 2, 2]


def _meta_kind(arrays, meta):
    meta["nodes"][2] = ["softsign", [1]]


def _meta_not_json(arrays, meta):
    meta.clear()


def _output_shape(arrays, meta):
    meta["output_shape"] = [1, 2]


@pytest.mark.parametrize("damage", [
    _truncate, _garbage, _edit(_wrong_shape), _edit(_nan), _edit(_meta_bool),
    _edit(_meta_forward_ref), _edit(_meta_kind), _edit(_meta_not_json), _edit(_output_shape),
    _edit(lambda a, m: a.pop("b2")), _edit(lambda a, m: a.update(w2_0=a["w2_0"] * 2.0)),
], ids=["truncated", "bad-zip", "wrong-shape", "nan", "bool-index", "forward-ref",
        "unknown-node", "empty-meta", "output-shape", "missing-array", "doubled-weights"])
def test_damaged_entry_is_rejected_then_rebuilt(tmp_path, capsys, damage):
    p = write_net(tmp_path / "n.onnx")
    reference = load_network(p)
    load_network_cached(p)
    damage(_entry(tmp_path))
    with pytest.raises(CacheMismatch):
        load_cached(p)
    net = load_network_cached(p)
    assert "rejected" in capsys.readouterr().err
    x = np.random.default_rng(0).uniform(-2, 2, (50, 2))
    assert np.array_equal(net.evaluate(x), reference.evaluate(x))
    assert load_cached(p, cache_key(p)) is not None          # the rebuilt entry passes


def test_every_run_after_a_damage_answers(tmp_path, capsys):
    """Not a traceback on every later run until someone deletes the entry by hand."""
    from tests.checker.frontend_nets import write_prop
    p, prop = write_net(tmp_path / "n.onnx"), write_prop(tmp_path / "p.vnnlib", "sat")
    assert _verify(capsys, p, prop)[:2] == (0, "sat")
    _garbage(_entry(tmp_path))
    for _ in range(2):
        assert _verify(capsys, p, prop)[:2] == (0, "sat")
