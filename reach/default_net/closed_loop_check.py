"""Closed-loop acceptance check of a TaxiNet controller: does it bring the aircraft back?

The acceptance bar for the embedded default network: from random starts p ∈ [-9, 9] m,
θ ∈ [-10, 10] deg, simulate the TaxiNet closed loop (``reach.systems.taxinet().plant.f``,
v = L = 5) for 30 s with random latents, and count the runs whose final |p| is below 2 m; the
network passes when that fraction is at least 95 %.

How it is simulated: a sampled-data loop. Every ``control_period_s`` (0.05 s, 20 Hz) fresh
latents z ~ U([-0.8, 0.8]²) are drawn for every run, the network gives φ, and φ is held while the
plant is integrated with classical RK4 (``rk4_substeps`` steps per control period). All runs are
batched, so 1000 runs × 600 control steps take seconds. This is a *simulation* figure for the
README, not a verified result: nothing here is used as a soundness argument.

CLI: ``python -m reach.default_net.closed_loop_check [--network PATH] [--runs N] [--json]``
(default: the shipped default network).
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from checker.errors import InputError
from reach.systems.taxinet import taxinet

__all__ = ["ClosedLoopOptions", "ClosedLoopResult", "simulate", "network_controller", "main"]


@dataclass(frozen=True)
class ClosedLoopOptions:
    """What the check simulates; defaults are the acceptance bar of the embedded network."""

    runs: int = 1000
    horizon_s: float = 30.0
    control_period_s: float = 0.05
    rk4_substeps: int = 2
    p_start: tuple[float, float] = (-9.0, 9.0)
    theta_start_deg: tuple[float, float] = (-10.0, 10.0)
    p_goal: float = 2.0
    required_fraction: float = 0.95
    seed: int = 0

    def __post_init__(self) -> None:
        """Validate ranges with one uniform message per option."""
        checks = [("runs", self.runs >= 1, ">= 1"),
                  ("horizon_s", self.horizon_s > 0, "> 0"),
                  ("control_period_s", 0 < self.control_period_s <= self.horizon_s,
                   "in (0, horizon_s]"),
                  ("rk4_substeps", self.rk4_substeps >= 1, ">= 1"),
                  ("p_start", self.p_start[0] <= self.p_start[1], "a (low, high) pair"),
                  ("theta_start_deg", self.theta_start_deg[0] <= self.theta_start_deg[1],
                   "a (low, high) pair"),
                  ("p_goal", self.p_goal > 0, "> 0"),
                  ("required_fraction", 0 <= self.required_fraction <= 1, "in [0, 1]")]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"ClosedLoopOptions.{name} must be {allowed}, "
                                 f"got {getattr(self, name)!r}")


@dataclass(frozen=True)
class ClosedLoopResult:
    """Outcome: fraction of runs with final |p| < p_goal, and summary statistics."""

    runs: int
    fraction_ok: float
    passed: bool
    final_abs_p_median: float
    final_abs_p_max: float
    final_abs_theta_max: float
    max_abs_p_seen: float

    def to_dict(self) -> dict:
        """Plain-JSON form."""
        return asdict(self)


def network_controller(path: str, threads: int = 1) -> Callable[[np.ndarray], np.ndarray]:
    """φ(x_in) for network-input rows (N, 4), from an ONNX file (float32, batched).

    Evaluates with ``threads`` torch threads (restored afterwards): on a shared, oversubscribed
    machine one thread is over 10× faster than torch's default for these small matrices.
    """
    import torch  # local: only needed to run the check

    from checker.io.onnx_graph import load_network
    net = load_network(path)
    if net.n_inputs != 4 or net.n_outputs != 1:
        raise InputError(f"network has {net.n_inputs} inputs and {net.n_outputs} outputs",
                         file=path, fix="use a TaxiNet controller: 4 inputs, 1 output (phi)")

    def phi(x_in: np.ndarray) -> np.ndarray:
        """Batched φ in degrees."""
        prev = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            with torch.no_grad():
                out = net.torch_forward(torch.as_tensor(x_in, dtype=torch.float32))
        finally:
            torch.set_num_threads(prev)
        return out.numpy()[:, 0].astype(np.float64)
    return phi


def simulate(phi: Callable[[np.ndarray], np.ndarray],
             options: ClosedLoopOptions = ClosedLoopOptions()) -> ClosedLoopResult:
    """Run the batched sampled-data closed loop and summarise where the runs end."""
    system = taxinet()
    f, contract = system.plant.f, system.contract
    rng = np.random.default_rng(options.seed)
    n = options.runs
    x = np.stack([rng.uniform(*options.p_start, n), rng.uniform(*options.theta_start_deg, n)],
                 axis=1)
    lo, hi = np.asarray(contract.latent_low), np.asarray(contract.latent_high)
    steps = int(round(options.horizon_s / options.control_period_s))
    h = options.control_period_s / options.rk4_substeps
    max_p = np.abs(x[:, 0]).copy()
    for _ in range(steps):
        z = rng.uniform(lo, hi, size=(n, contract.n_latent))
        u = phi(contract.network_input(x, z))
        for _ in range(options.rk4_substeps):
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        max_p = np.maximum(max_p, np.abs(x[:, 0]))
    final_p = np.abs(x[:, 0])
    frac = float(np.mean(final_p < options.p_goal))
    return ClosedLoopResult(runs=n, fraction_ok=frac, passed=frac >= options.required_fraction,
                            final_abs_p_median=float(np.median(final_p)),
                            final_abs_p_max=float(final_p.max()),
                            final_abs_theta_max=float(np.abs(x[:, 1]).max()),
                            max_abs_p_seen=float(max_p.max()))


def main(argv: list[str] | None = None) -> int:
    """CLI: simulate the closed loop of a network and print the figure (exit 1 if below bar)."""
    from reach.default_net import default_network_path
    ap = argparse.ArgumentParser(
        prog="python -m reach.default_net.closed_loop_check",
        description="Simulate the TaxiNet closed loop from random starts p in [-9, 9] m, "
                    "theta in [-10, 10] deg with fresh random latents every control period, and "
                    "report the fraction of runs with |p| < 2 m after 30 s (bar: 95 %%).")
    ap.add_argument("--network", default=None,
                    help="ONNX controller with the TaxiNet contract (default: the shipped one)")
    ap.add_argument("--runs", type=int, default=ClosedLoopOptions.runs, help="number of runs")
    ap.add_argument("--seed", type=int, default=ClosedLoopOptions.seed, help="random seed")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    path = args.network or default_network_path()
    try:
        options = ClosedLoopOptions(runs=args.runs, seed=args.seed)
        result = simulate(network_controller(path), options)
    except InputError as exc:
        print(exc.one_line(), file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"network": path, **result.to_dict()}, indent=2))
    else:
        print(f"{path}: {100 * result.fraction_ok:.1f} % of {result.runs} runs end with "
              f"|p| < {options.p_goal} m after {options.horizon_s:g} s "
              f"({'pass' if result.passed else 'FAIL'}; median final |p| "
              f"{result.final_abs_p_median:.3f} m, max {result.final_abs_p_max:.3f} m)")
    return 0 if result.passed else 1


if __name__ == "__main__":
    sys.exit(main())
