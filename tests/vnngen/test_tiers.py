"""The tiered benchmark: residual search, ladder, calibration records, the seeded tier draw."""
from __future__ import annotations

import json

import numpy as np
import onnx
import pytest

from reach.systems import taxinet
from tests.vnngen.conftest import make_mlp, synthetic_models
from vnngen import _portable
from vnngen import _submission_generator as gen
from vnngen import tiers
from vnngen.network import run_onnx
from vnngen.residual_search import ResidualModel, residual, search


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    path = make_mlp(tmp_path_factory.mktemp("tiers") / "net.onnx", sizes=(4, 16, 16, 1))
    layers = _portable.affine_chain(onnx.load(str(path)))
    contract = taxinet().contract
    cell = synthetic_models([4000])[0]
    return str(path), layers, contract, cell


def test_residual_is_the_published_networks_output(setup):
    """r(x) of the search and Y_0 of the instance network differ by the threshold's offset:
    Y_0 - c0 = r - U_hi up to float32 and the slope rounding (checked on random inputs)."""
    _, layers, contract, cell = setup
    model = tiers.residual_model(layers, cell, contract)
    box = tiers.region_box(cell, contract)
    u = (-1.0, 1.0)
    num = _portable.cell_numbers(cell["slope"], cell["intercept"], list(u), cell["gamma"],
                                 list(zip(contract.latent_low, contract.latent_high)),
                                 contract.state_scale)
    net = _portable.portable_model(layers, num["lb32"], num["w32"])
    x = (box[:, 0] + np.random.default_rng(1).random((64, 4)) * (box[:, 1] - box[:, 0]))
    x = x.astype(np.float32).astype(np.float64)
    y = run_onnx(net, x)
    r = residual(model, x)
    assert np.max(np.abs((y[:, 0] - num["c0"]) - (r - u[1]))) < 1e-4
    assert np.max(np.abs((y[:, 1] - num["c1"]) - (u[0] - r))) < 1e-4


def test_search_beats_sampling_and_its_points_are_evaluated(setup):
    _, layers, contract, cell = setup
    model = tiers.residual_model(layers, cell, contract)
    box = tiers.region_box(cell, contract)
    ext = search(model, box, samples=2000)
    assert ext.max_value >= ext.sample_max >= ext.corner_max
    assert ext.min_value <= ext.sample_min <= ext.corner_min
    assert residual(model, ext.max_x[None])[0] == pytest.approx(ext.max_value, abs=1e-12)
    assert np.all(ext.max_x >= box[:, 0]) and np.all(ext.max_x <= box[:, 1])
    dense = box[:, 0] + np.random.default_rng(7).random((100000, 4)) * (box[:, 1] - box[:, 0])
    assert residual(model, dense).max() <= ext.max_value + 0.05 * (ext.max_value - ext.min_value)


def test_gradient_matches_finite_differences(setup):
    _, layers, contract, cell = setup
    from vnngen.residual_search import _gradient
    model = tiers.residual_model(layers, cell, contract)
    x = np.array([[0.1, -0.2, 0.3, 0.05]])
    g = _gradient(model, x)[0]
    for i in range(4):
        e = np.zeros(4)
        e[i] = 1e-7
        fd = (residual(model, x + e) - residual(model, x - e))[0] / 2e-7
        assert fd == pytest.approx(g[i], abs=1e-5)


def test_next_mu_steps_down_gently_and_stays_above_a_failure():
    assert tiers.next_mu([(0.3, 2.0), (0.05, 100.0)], None) is None      # already hard
    assert tiers.next_mu([(0.3, 2.0), (0.05, 6.0)], None) == pytest.approx(0.05 / tiers.STEP)
    mu = tiers.next_mu([(0.3, 2.0)], 0.25)                              # a fixed rung failed
    assert 0.25 < mu < 0.3 and mu == pytest.approx(np.sqrt(0.3 * 0.25))
    assert tiers.next_mu([(0.3, 2.0)], 0.299) is None                  # nothing left between


def test_tier_of_bands():
    assert [tiers.tier_of(s) for s in (0.1, 4.99, 5.0, 59.9, 60.0, 119.0)] == \
        ["easy", "easy", "medium", "medium", "hard", "hard"]


def test_quotas_split_cap_and_pass_on():
    q = gen._quotas(16, {"hard": 0.5, "medium": 0.25, "easy": 0.25},
                    {"hard": 20, "medium": 20, "easy": 20})
    assert q == {"hard": 8, "medium": 4, "easy": 4}
    q = gen._quotas(16, {"hard": 0.5, "medium": 0.25, "easy": 0.25},
                    {"hard": 3, "medium": 20, "easy": 1})
    assert q["hard"] == 3 and q["easy"] == 1 and sum(q.values()) == 16
    with pytest.raises(ValueError, match="too few"):
        gen._quotas(5, {"hard": 1.0}, {"hard": 2, "easy": 1})


def _table(setup, n_each: int = 3) -> dict:
    """A tiered config of synthetic rows (thresholds from the generator's own numbers)."""
    path, layers, contract, cell = setup
    lat = list(zip(contract.latent_low, contract.latent_high))
    model = tiers.residual_model(layers, cell, contract)
    ext = search(model, tiers.region_box(cell, contract), samples=2000)
    rows = []
    for kind in ("sat", "unsat"):
        for t, tier in enumerate(("easy", "medium", "hard")):
            for j in range(n_each):
                u = ([ext.min_value - 0.1, ext.max_value - 0.01 * (j + 1)] if kind == "sat"
                     else [ext.min_value - 0.1 * (j + 1), ext.max_value + 0.1 * (j + 1)])
                num = _portable.cell_numbers(cell["slope"], cell["intercept"], u, cell["gamma"],
                                             lat, contract.state_scale)
                row = {"cell": cell["id"], "kind": kind, "tier": tier, "seconds": 1.0 + t,
                       "state_box": cell["gamma"], "U": u, "c0": num["c0"], "c1": num["c1"],
                       "load": 1.0}
                if kind == "sat":
                    row["witness_x"] = ext.max_x.tolist()
                rows.append(row)
    return {"name": "t", "cells": [cell], "instances": rows, "n_sat": 4, "n_unsat": 8,
            "latent_low": list(contract.latent_low), "latent_high": list(contract.latent_high),
            "state_scale": list(contract.state_scale), "timeout_s": 120.0, "mix": tiers.MIX}


def test_tiered_draw_is_seeded_mixed_and_exact(setup):
    _, layers, _, _ = setup
    cfg = _table(setup)
    a, b = gen.draw(cfg, 0), gen.draw(cfg, 0)
    assert [i["row"] for i in a] == [i["row"] for i in b]
    assert [i["row"] for i in a] != [i["row"] for i in gen.draw(cfg, 1)]
    kinds = [i["kind"] for i in a]
    assert kinds.count("sat") == 4 and kinds.count("unsat") == 8
    unsat_tiers = [i["tier"] for i in a if i["kind"] == "unsat"]
    assert unsat_tiers.count("hard") == 3 and set(unsat_tiers) == {"easy", "medium", "hard"}
    assert len({id(i["row"]) for i in a}) == len(a)                     # no repeats
    for inst in a:
        num = gen.build_instance(inst, cfg, layers)
        assert num["c0"] == inst["row"]["c0"] and num["c1"] == inst["row"]["c1"]


def test_tiered_draw_refuses_a_row_that_is_not_the_calibrated_instance(setup):
    _, layers, _, _ = setup
    cfg = _table(setup)
    for r in cfg["instances"]:
        r["c0"] = np.nextafter(r["c0"], -np.inf)       # one ulp off: another file
    inst = gen.draw(cfg, 0)[0]
    with pytest.raises(ValueError, match="not the calibrated one"):
        gen.build_instance(inst, cfg, layers)


def test_sat_row_whose_witness_does_not_violate_is_refused(setup):
    _, layers, contract, cell = setup
    cfg = _table(setup)
    sat = next(i for i in gen.draw(cfg, 0) if i["kind"] == "sat")
    sat["witness_x"] = tiers.region_box(cell, contract)[:, 0].tolist()   # a corner: no pocket
    with pytest.raises(ValueError, match="does not break"):
        gen.build_instance(sat, cfg, layers)


def test_calibration_cache_resumes_and_refuses_garbage(tmp_path):
    path = tmp_path / "c.jsonl"
    cache = tiers.CalibrationCache(str(path))
    cache.put({"key": "k1", "verdict": "unsat", "seconds": 2.0})
    again = tiers.CalibrationCache(str(path))
    assert again.get("k1")["verdict"] == "unsat" and again.get("k2") is None
    path.write_text(path.read_text() + "not json\n")
    from checker.errors import InputError
    with pytest.raises(InputError, match="not a calibration record"):
        tiers.CalibrationCache(str(path))


def test_calibrate_cell_keeps_only_what_the_checker_decided(setup, tmp_path):
    """One real cell on the tiny network: every kept unsat row was proved (its twin, U narrower
    by MARGIN) and every kept sat row's witness and counterexample break the published
    instance under onnxruntime; the second pass is served from the cache."""
    path, layers, contract, cell = setup
    logs: list[str] = []
    rows = tiers.calibrate_tiers([cell], path, contract, str(tmp_path), 30.0, 600,
                                 log=logs.append)
    records = [json.loads(line) for line in (tmp_path / "calibration.jsonl").read_text()
               .splitlines()]
    assert rows and records
    by_key = {r["key"]: r for r in records}
    lat = list(zip(contract.latent_low, contract.latent_high))
    for row in rows:
        if row["kind"] == "unsat":
            lo, hi = row["proof"]["U_proved"]
            assert lo == pytest.approx(row["U"][0] + tiers.MARGIN)
            assert hi == pytest.approx(row["U"][1] - tiers.MARGIN)
            twin = _portable.cell_numbers(cell["slope"], cell["intercept"], [lo, hi],
                                          cell["gamma"], lat, contract.state_scale)
            assert by_key[tiers.instance_key(twin)]["verdict"] == "unsat"
        else:
            pub = _portable.cell_numbers(cell["slope"], cell["intercept"], row["U"],
                                         cell["gamma"], lat, contract.state_scale)
            assert tiers.replay_witness(layers, pub, row["witness_x"]) > 1e-4
            assert by_key[tiers.instance_key(pub)]["ort_slack"] >= 0
    n = len(records)
    again = tiers.calibrate_tiers([cell], path, contract, str(tmp_path), 30.0, 600,
                                  log=logs.append)
    assert again == rows
    assert len((tmp_path / "calibration.jsonl").read_text().splitlines()) == n   # no rerun


def test_cached_only_reads_every_proved_twin_back_with_its_margin(setup, tmp_path):
    """--cached-only: every proved unsat rung of the cache comes back (whatever path ran it),
    its published thresholds MARGIN above the proved twin's; no checker run."""
    path, layers, contract, cell = setup
    live = tiers.calibrate_tiers([cell], path, contract, str(tmp_path), 30.0, 600,
                                 log=lambda s: None)
    n = len((tmp_path / "calibration.jsonl").read_text().splitlines())
    back = tiers.calibrate_tiers([cell], path, contract, str(tmp_path), 30.0, 600,
                                 log=lambda s: None, cached_only=True)
    assert len((tmp_path / "calibration.jsonl").read_text().splitlines()) == n
    got = sorted(tuple(np.round(r["U"], 9)) for r in back if r["kind"] == "unsat")
    want = sorted(tuple(np.round(r["U"], 9)) for r in live if r["kind"] == "unsat")
    assert got == want and got
    for r in back:
        if r["kind"] == "unsat":
            assert r["c0"] - r["proof"]["c0"] >= tiers.MARGIN * (1 - 1e-9)
            assert r["c1"] - r["proof"]["c1"] >= tiers.MARGIN * (1 - 1e-9)
    (tmp_path / "empty").mkdir()
    assert tiers.calibrate_tiers([cell], path, contract, str(tmp_path / "empty"), 30.0, 600,
                                 log=lambda s: None, cached_only=True) == []
    assert not (tmp_path / "empty" / "calibration.jsonl").exists()      # nothing was run


@pytest.mark.parametrize("name", ["vnncomp_taxinet_default", "vnncomp_taxinet_paper"])
def test_shipped_tiered_tables_are_sound_by_construction(name):
    """Every committed row: unsat thresholds MARGIN above the proved twin's on the same cell
    numbers (re-derived here), the calibration record of the twin says unsat in time; sat
    thresholds re-derived equal, and its record's counterexample replayed sat. Seed 0 draws
    both verdicts and every tier the table has."""
    from tests.vnngen.test_reader_conventions import REPO
    folder = REPO / "benchmarks" / name
    cfg = json.loads((folder / "benchmark.json").read_text())
    records = {}
    for line in (folder / "calibration.jsonl").read_text().splitlines():
        r = json.loads(line)
        records[r["key"]] = r
    cells = {c["id"]: c for c in cfg["cells"]}
    lat = list(zip(cfg["latent_low"], cfg["latent_high"]))
    for row in cfg["instances"]:
        c = cells[row["cell"]]
        num = _portable.cell_numbers(c["slope"], c["intercept"], row["U"], row["state_box"],
                                     lat, cfg["state_scale"])
        assert (num["c0"], num["c1"]) == (row["c0"], row["c1"])
        assert row["tier"] == tiers.tier_of(row["seconds"])
        if row["kind"] == "unsat":
            p = row["proof"]
            assert row["c0"] - p["c0"] >= cfg["margin"] * (1 - 1e-9)
            assert row["c1"] - p["c1"] >= cfg["margin"] * (1 - 1e-9)
            key = json.dumps([json.loads(json.dumps(num["box"])), num["lb32"], num["w32"],
                              p["c0"], p["c1"]])
            rec = records[key]
            assert rec["verdict"] == "unsat" and rec["seconds"] <= cfg["timeout_s"] - 15
        else:
            key = json.dumps([json.loads(json.dumps(num["box"])), num["lb32"], num["w32"],
                              num["c0"], num["c1"]])
            assert records[key]["verdict"] == "sat" and records[key]["ort_slack"] >= 0
            assert row["witness_slack"] > 1e-4
    drawn = gen.draw(cfg, 0)
    assert {i["kind"] for i in drawn} == {"sat", "unsat"}
    assert {i["tier"] for i in drawn} == {r["tier"] for r in cfg["instances"]}
    assert len(drawn) == cfg["n_sat"] + cfg["n_unsat"]
    assert len(drawn) * cfg["timeout_s"] <= 6 * 3600
