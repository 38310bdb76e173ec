"""Retraining smoke test: the whole train -> compose -> export -> check path runs on tiny data."""
from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from checker.io.onnx_graph import load_network
from reach.default_net import NETWORK_FILE, PROVENANCE_FILE
from reach.default_net.export import compose_layers, forward_layers
from reach.default_net.train import TrainOptions, main


def test_compose_folds_the_image_layer_exactly() -> None:
    rng = np.random.default_rng(0)
    sizes_g, sizes_e = [4, 6, 5, 9], [9, 3, 2]
    gen = [(rng.normal(size=(b, a)), rng.normal(size=b)) for a, b in zip(sizes_g, sizes_g[1:])]
    est = [(rng.normal(size=(b, a)), rng.normal(size=b)) for a, b in zip(sizes_e, sizes_e[1:])]
    x = rng.normal(size=(20, 4))
    h = x
    for k, (w, b) in enumerate(gen):
        h = h @ w.T + b
        h = np.maximum(h, 0) if k < len(gen) - 1 else h
    for k, (w, b) in enumerate(est):
        h = h @ w.T + b
        h = np.maximum(h, 0) if k < len(est) - 1 else h
    layers = compose_layers(gen, est)
    assert [w.shape for w, _ in layers] == [(6, 4), (5, 6), (3, 5), (2, 3)]
    np.testing.assert_allclose(forward_layers(layers, x), h @ [[-0.74], [-0.44]], rtol=1e-12)


def test_retrain_smoke(tmp_path) -> None:
    argv = ["--out", str(tmp_path), "--n-train", "600", "--n-val", "50", "--gen-steps", "30",
            "--est-steps", "30", "--batch", "64", "--closed-loop-runs", "5", "--threads", "1",
            "--gen-width", "12", "--gen-depth", "2"]
    assert main(argv) == 0
    path = tmp_path / NETWORK_FILE
    net = load_network(str(path))
    assert net.n_inputs == 4 and net.n_outputs == 1
    # The generator's width and depth shape the chain; the provenance names the real sizes.
    assert [net.nodes[i].size for i in net.relu_nodes()] == [12, 12, 16, 8, 8]
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert json.loads(meta["data_size"]) == 600
    assert "--n-train 600" in meta["training_command"]
    prov = json.loads((tmp_path / PROVENANCE_FILE).read_text())
    assert prov["closed_loop"]["runs"] == 5
    assert prov["architecture"].startswith("Gemm+Relu 4-12-12-16-8-8, Gemm 8->2")
    assert prov["options"]["gen_width"] == 12 and prov["options"]["gen_depth"] == 2
    x = np.array([[0.1, -0.2, 0.3, -0.4]], np.float32)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    ref = sess.run(None, {sess.get_inputs()[0].name: x})[0]
    np.testing.assert_allclose(net.evaluate(x), ref, rtol=1e-4, atol=1e-4)
    assert not list(tmp_path.glob(".tmp_*"))


def test_bad_option_exit_2(capsys) -> None:
    assert main(["--gen-steps", "0"]) == 2
    assert "TrainOptions.gen_steps" in capsys.readouterr().err
    assert main(["--gen-width", "0"]) == 2
    assert "TrainOptions.gen_width" in capsys.readouterr().err


def test_options_validated() -> None:
    with pytest.raises(ValueError, match="TrainOptions.lr"):
        TrainOptions(lr=-1.0)


def test_retrain_is_deterministic(tmp_path) -> None:
    # Same seed, same options, one thread: the same weights, bit for bit.
    argv = ["--n-train", "300", "--n-val", "20", "--gen-steps", "20", "--est-steps", "20",
            "--batch", "32", "--closed-loop-runs", "2", "--threads", "1"]
    weights = []
    for sub in ("a", "b"):
        out = tmp_path / sub
        assert main(["--out", str(out), *argv]) == 0
        model = onnx.load(str(out / NETWORK_FILE))
        weights.append([onnx.numpy_helper.to_array(t) for t in model.graph.initializer])
    assert all(np.array_equal(a, b) for a, b in zip(*weights))


def test_unwritable_out_is_one_line_exit_2(tmp_path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    argv = ["--out", str(blocker / "sub"), "--n-train", "100", "--n-val", "10", "--gen-steps",
            "2", "--est-steps", "2", "--batch", "16", "--closed-loop-runs", "1"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--out" in err and len(err.strip().splitlines()) == 1
