"""The shipped default network: it loads, matches onnxruntime, has the contract and provenance."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from checker.io.onnx_graph import Relu, load_network
from reach.default_net import default_network_path, provenance_path
from reach.default_net.closed_loop_check import (ClosedLoopOptions, main, network_controller,
                                                 simulate)


def _generator_size() -> tuple[int, int]:
    """The generator's hidden width and depth the shipped file was trained with."""
    opts = json.loads(Path(provenance_path()).read_text())["options"]
    return int(opts["gen_width"]), int(opts["gen_depth"])


@pytest.fixture(scope="module")
def net():
    return load_network(default_network_path())


def test_file_is_small_float32_and_shaped_as_its_provenance_says() -> None:
    w, depth = _generator_size()
    path = Path(default_network_path())
    assert path.is_file() and path.stat().st_size <= 2 * 1024 * 1024
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    ops = [n.op_type for n in model.graph.node]
    assert ops == ["Gemm", "Relu"] * (depth + 3) + ["Gemm", "MatMul"]
    dims = [tuple(t.dims) for t in model.graph.initializer if t.name.endswith(".weight")]
    assert dims == [(w, 4)] + [(w, w)] * (depth - 1) + [(16, w), (8, 16), (8, 8), (2, 8)]
    assert all(t.data_type == onnx.TensorProto.FLOAT for t in model.graph.initializer)
    gain = [t for t in model.graph.initializer if t.name == "gain"][0]
    np.testing.assert_allclose(onnx.numpy_helper.to_array(gain), [[-0.74], [-0.44]], rtol=1e-6)


def test_contract(net) -> None:
    w, depth = _generator_size()
    assert net.n_inputs == 4 and net.n_outputs == 1
    assert len(net.relu_nodes()) == depth + 3
    assert [net.nodes[i].size for i in net.relu_nodes()] == [w] * depth + [16, 8, 8]
    assert all(isinstance(net.nodes[i], Relu) for i in net.relu_nodes())


def test_equals_onnxruntime(net) -> None:
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-0.8, 0.8, (64, 2)),
                        rng.uniform(-10, 10, (64, 1)) / 6.36615,
                        rng.uniform(-30, 30, (64, 1)) / 17.247995], axis=1).astype(np.float32)
    sess = ort.InferenceSession(default_network_path(), providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    ref = np.array([sess.run(None, {name: row[None]})[0][0, 0] for row in x])
    np.testing.assert_allclose(net.evaluate(x)[:, 0], ref, rtol=1e-4, atol=1e-4)


def test_steers_back_towards_the_centreline(net) -> None:
    # φ = -0.74 p̂ - 0.44 θ̂ with p̂ ≈ p, θ̂ ≈ θ: signs and rough size of the proportional law.
    s = np.array([[5.0, 0.0], [-5.0, 0.0], [0.0, 10.0], [0.0, -10.0]])
    x = np.concatenate([np.zeros((4, 2)), s / [6.36615, 17.247995]], axis=1)
    phi = net.evaluate(x)[:, 0]
    np.testing.assert_allclose(phi, s @ [-0.74, -0.44], atol=1.5)


def test_provenance_in_metadata_and_sidecar() -> None:
    model = onnx.load(default_network_path())
    meta = {p.key: p.value for p in model.metadata_props}
    for key in ("training_command", "seed", "data_size", "accuracy", "closed_loop"):
        assert key in meta, key
    assert meta["training_command"].startswith("python -m reach.default_net.train")
    side = json.loads(Path(provenance_path()).read_text())
    assert side["seed"] == json.loads(meta["seed"])
    assert side["closed_loop"] == json.loads(meta["closed_loop"])
    assert side["closed_loop"]["fraction_ok"] >= 0.95
    assert side["accuracy"]["composed_network"]["rmse_p_m"] < 1.0


def test_closed_loop_meets_the_bar_on_200_runs() -> None:
    result = simulate(network_controller(default_network_path()),
                      ClosedLoopOptions(runs=200, seed=12345))
    assert result.runs == 200
    assert result.fraction_ok >= 0.95, result


def test_closed_loop_check_detects_a_bad_controller() -> None:
    # A controller that steers the wrong way must fail the bar (the check can fail).
    bad = simulate(lambda x: np.clip(0.74 * 6.36615 * x[:, 2], -10, 10),
                   ClosedLoopOptions(runs=50))
    assert not bad.passed and bad.fraction_ok < 0.5


def test_cli_bad_network_is_one_line_exit_2(tmp_path, capsys) -> None:
    missing = tmp_path / "nope.onnx"
    assert main(["--network", str(missing), "--runs", "2"]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and len(err.strip().splitlines()) == 1


def test_options_validated() -> None:
    with pytest.raises(ValueError, match="ClosedLoopOptions.runs"):
        ClosedLoopOptions(runs=0)


def test_phi_close_to_the_proportional_law_over_the_grid(net) -> None:
    # Independent of provenance.json: φ(z, p, θ) ≈ -0.74 p - 0.44 θ on fresh states of the grid.
    rng = np.random.default_rng(3)
    s = np.stack([rng.uniform(-10, 10, 3000), rng.uniform(-30, 30, 3000)], axis=1)
    x = np.concatenate([rng.uniform(-0.8, 0.8, (3000, 2)), s / [6.36615, 17.247995]], axis=1)
    err = net.evaluate(x)[:, 0] - s @ [-0.74, -0.44]
    assert np.sqrt(np.mean(err ** 2)) < 0.3


def test_cli_json_on_the_default_network(capsys) -> None:
    assert main(["--runs", "20", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["network"] == default_network_path() and out["runs"] == 20 and out["passed"]
