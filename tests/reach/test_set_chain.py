"""The set chain (reach.passes.set_chain) on the ARCH-COMP plants with their shipped networks.

Every chain here is checked by ``reach.passes.chain_audit``, which reads only the chain's file
and the ONNX network: the loop simulated densely with onnxruntime (continuously: the network on
every RK4 stage; held: read at each period) from corners and random starts of the initial box
stays in the links' time-interval boxes and regions, the recorded sets stay in γ, and the
network conforms to every proven U at random points of γ. Planted bugs (a U that is not
proven, a γ check dropped) must be caught by the same audit. Short horizons (the answer is
then ``unknown``: the property ends later); the one full proof is TORA held every 1 s, through
``reach certify`` and ``reach summary --json``.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reach.engine import chain_link
from reach.engine.chain_link import LinkOptions
from reach.passes import set_chain
from reach.passes.chain_audit import audit_chain
from reach.passes.set_chain import ChainOptions, check_link_property, run_chain
from reach.systems import SYSTEMS
from tests.reach.test_arch_systems import ARCH, NETS, needs_arch


def _chain(tmp_path, name, period, horizon, split=1, max_pieces=256, **link):
    s = SYSTEMS[name]()
    net = str(ARCH / NETS[name])
    res = run_chain(s, net, period, str(tmp_path), ChainOptions(
        horizon_s=horizon, split=split, max_pieces=max_pieces, link=LinkOptions(**link)))
    return s, net, res


def _audit(s, net, res, n_starts=48, h=0.0025):
    return audit_chain(s, net, res.file, n_starts=n_starts, h=h)


@needs_arch
def test_tora_continuous_links_hold_the_network_loop(tmp_path):
    s, net, res = _chain(tmp_path, "tora", None, 0.3)
    assert res.links == 3 and res.answer == "unknown" and "shortened" in res.reason
    a = _audit(s, net, res)
    assert a.ok and a.t_checked >= 0.3 - 1e-9, a


@needs_arch
def test_tora_held_links_hold_the_network_loop_held_every_second(tmp_path):
    s, net, res = _chain(tmp_path, "tora", 1.0, 2.0)
    assert res.links == 2
    a = _audit(s, net, res)
    assert a.ok, a


@needs_arch
def test_unicycle_two_outputs_and_disturbance_held_and_continuous(tmp_path):
    s, net, res = _chain(tmp_path / "h", "unicycle", 0.2, 0.4)
    assert res.links == 2
    assert _audit(s, net, res).ok
    s, net, res = _chain(tmp_path / "c", "unicycle", None, 0.2)
    assert res.links >= 2
    assert _audit(s, net, res).ok


@needs_arch
def test_double_pendulum_two_outputs_continuous(tmp_path):
    s, net, res = _chain(tmp_path, "double_pendulum_less_robust", None, 0.05, max_pieces=9)
    assert res.links >= 1
    a = _audit(s, net, res)
    assert a.ok and a.t_checked > 0, a


@needs_arch
def test_a_u_that_is_not_proven_is_caught(tmp_path, monkeypatch):
    """Plant: the 'proof' returns the sampled U shrunk to a third around its middle."""
    real = chain_link.prove_region_u

    def shrunk(system, network, gamma, slope, intercept, u, *args, **kw):
        out = real(system, network, gamma, slope, intercept, u, *args, **kw)
        mids = [(0.5 * (lo + hi), (hi - lo) / 6) for lo, hi in out.proven]
        out.proven = [(m - r, m + r) for m, r in mids]
        return out
    monkeypatch.setattr(chain_link, "prove_region_u", shrunk)
    s, net, res = _chain(tmp_path, "tora", None, 0.2)
    a = _audit(s, net, res, n_starts=8)
    assert a.model_excess > 0 and not a.ok


@needs_arch
def test_a_dropped_gamma_check_is_caught(tmp_path, monkeypatch):
    """Plant: the engine reaches without the region and the link's own inclusion check says
    yes; γ without bloat (the hull of the simulations) is then left by the sets."""
    real = chain_link.reach_step

    def no_region(plant, model, box, horizon, options, region=None, init_set=None):
        return real(plant, model, box, horizon, options, None, init_set)
    monkeypatch.setattr(chain_link, "reach_step", no_region)
    monkeypatch.setattr(chain_link, "_inside", lambda boxes, region: True)
    s, net, res = _chain(tmp_path, "tora", None, 0.2, bloat=0.0, bloat_retries=0)
    a = _audit(s, net, res, n_starts=8)
    assert a.region_excess > 0 and not a.ok


def test_property_check_on_a_window_and_at_an_instant():
    from reach.systems.time_property import BoxWindowProperty
    init = ((0.0, 1.0), (0.0, 1.0))
    window = BoxWindowProperty("w", init, ((0, -1.0, 1.0), (1, -1.0, 1.0)), 0.0, 1.0)
    boxes = np.array([[[0.0, 0.5], [0.0, 0.5]], [[0.0, 1.2], [0.0, 0.5]]])
    ok, margin, why, state = check_link_property(window, 0.5, 0.25, boxes, boxes[-1], 1.0)
    assert not ok and state == 0 and math.isclose(margin, -0.2)
    # a box whose interval only touches the window's end is checked too
    ok, *_ = check_link_property(window, 0.5 + 0.25, 0.25, boxes[::-1], None, 1.25)
    assert not ok
    instant = BoxWindowProperty("i", init, ((0, -1.0, 1.0),), 1.0, 1.0)
    # at an instant only the set at it: the wide box before it does not count
    ok, margin, _, _ = check_link_property(instant, 0.5, 0.25, boxes, boxes[0], 1.0)
    assert ok and math.isclose(margin, 0.5)
    ok, *_ = check_link_property(instant, 0.5, 0.25, boxes, boxes[1], 1.0)
    assert not ok


@needs_arch
def test_a_killed_chain_resumes_to_the_same_sets(tmp_path):
    s, net, full = _chain(tmp_path / "a", "tora", None, 0.2)
    lines = Path(full.file).read_text().split("\n")
    cut = tmp_path / "b"
    cut.mkdir()
    # the header, the first link, then a torn line (the process killed mid-write)
    (cut / "chain-continuous.jsonl").write_text("\n".join(lines[:2]) + "\n" + lines[2][:50])
    _, _, again = _chain(cut, "tora", None, 0.2)
    last = [json.loads(x) for x in Path(again.file).read_text().split("\n") if x.strip()][-1]
    want = json.loads(lines[2])
    assert again.links == full.links == 2
    assert last["link"]["final"] == want["link"]["final"]


def _reach(*args, timeout=1800):
    return subprocess.run([sys.executable, "-m", "reach.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


@needs_arch
def test_certify_proves_tora_held_every_second_and_the_proof_survives(tmp_path):
    run = str(tmp_path / "tora-1hz")
    net = str(ARCH / NETS["tora"])
    r = _reach("certify", run, "--system", "tora", "--network", net, "--hz", "1")
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(_reach("summary", run, "--json").stdout)
    prop = s["property"]
    assert prop["answer"] == "proven", prop["reason"]
    assert prop["controller"].startswith("held") and prop["counterexample"] is None
    chain = prop["proof"]["set_chain"]
    assert chain["answer"] == "proven" and chain["links"] == 20
    a = audit_chain(SYSTEMS["tora"](), net, chain["file"], n_starts=200, h=0.005)
    assert a.ok, a
    # the folder holds this controller's chain: another --hz is refused, one line, exit 2
    r = _reach("certify", run, "--system", "tora", "--network", net)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


@needs_arch
def test_hz_on_a_system_without_a_box_property_is_one_line(tmp_path):
    r = _reach("certify", str(tmp_path / "x"), "--grid", "4x4", "--hz", "1")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "--hz" in r.stderr
