"""Train the embedded default TaxiNet-like network and write it, with its provenance, as ONNX.

``python -m reach.default_net.train`` does, with fixed seeds:

1. renders ``n_train`` images with :func:`reach.default_net.renderer.render` at random states
   p ∈ [-11, 11] m, θ ∈ [-32, 32] deg (the analysis grid, slightly widened) and latents
   z ∈ [-0.85, 0.85]² (the contract's box, slightly widened);
2. trains a generator G: [z1, z2, p/6.36615, θ/17.247995] -> image (4-64-64-64-64-128 by default,
   ``gen_width`` x ``gen_depth`` hidden ReLU layers, linear image layer, per-pixel standardised
   images) by mean-squared error on the renderer: a regression stand-in for the cGAN of Katz et
   al.;
3. trains an image-based state estimator E: image -> (p̂, θ̂) (128-16-8-8-2, ReLU, the size of
   TinyTaxiNet) on rendered images with pixel noise *and* on G's images of the same states, so it
   is accurate on what it will see inside the composed network; the loss also weighs the error of
   φ = -0.74·p̂ - 0.44·θ̂, the quantity the controller outputs;
4. folds G's image layer into E's first layer and writes ONE ReLU MLP,
   4-64-64-64-64-16-8-8-2 then the gain (:mod:`reach.default_net.export`);
5. measures the estimator's accuracy on fresh validation states, the spread of φ over the latents,
   and the closed-loop figure on the *written file*
   (:mod:`reach.default_net.closed_loop_check`), and records all of it, with the command, seed and
   data size, in the file's ONNX ``metadata_props`` and in ``provenance.json`` beside it.

Weight decay (AdamW) keeps the weights, and so the network's Lipschitz constant, small: the
analysis fits a linear model of φ per cell and bounds its residual, so a smooth φ gives tight
bounds. The generator is narrower than the paper's (width 64, not 256): every forward pass and
every CROWN box of the verifier costs roughly the square of the width, and fewer unstable
neurons make CROWN tighter (docs/default-network.md has the measured trade). Training is
CPU-only and sized for a few minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from reach.default_net import NETWORK_FILE, PROVENANCE_FILE
from reach.default_net.closed_loop_check import (ClosedLoopOptions, network_controller,
                                                 simulate)
from reach.default_net.export import (GAIN, build_model, compose_layers, forward_layers,
                                      write_atomic, write_json_atomic)
from reach.default_net.renderer import COLS, ROWS, render
from reach.systems.taxinet import P_SCALE, THETA_SCALE

__all__ = ["TrainOptions", "train", "main"]

_SCALE = np.array([P_SCALE, THETA_SCALE])
_P_RANGE, _THETA_RANGE, _Z_RANGE = 11.0, 32.0, 0.85


@dataclass(frozen=True)
class TrainOptions:
    """Everything that determines the trained network (defaults = the shipped file)."""

    seed: int = field(default=0, metadata={"help": "seed of numpy and torch"})
    gen_width: int = field(default=64, metadata={"help": "hidden width of the generator "
                                                          "(every verifier step scales with "
                                                          "its square)"})
    gen_depth: int = field(default=4, metadata={"help": "hidden ReLU layers of the generator"})
    n_train: int = field(default=100000, metadata={"help": "rendered training images"})
    n_val: int = field(default=4000, metadata={"help": "fresh validation states for the "
                                                       "accuracy figures"})
    gen_steps: int = field(default=20000, metadata={"help": "generator minibatch steps"})
    est_steps: int = field(default=20000, metadata={"help": "estimator minibatch steps"})
    batch: int = field(default=256, metadata={"help": "minibatch size"})
    lr: float = field(default=2e-3, metadata={"help": "peak AdamW learning rate (one-cycle)"})
    weight_decay: float = field(default=1e-4, metadata={"help": "AdamW weight decay (keeps "
                                                                "the Lipschitz constant small)"})
    pixel_noise: float = field(default=0.01, metadata={"help": "std of pixel noise on rendered "
                                                               "images for the estimator"})
    phi_weight: float = field(default=1.0, metadata={"help": "weight of the phi error in the "
                                                             "estimator loss"})
    threads: int = field(default=1, metadata={"help": "torch threads (1 = bit-reproducible "
                                                      "and fastest on a shared machine)"})
    closed_loop_runs: int = field(default=1000, metadata={"help": "runs of the closed-loop "
                                                                  "check of the written file"})

    def __post_init__(self) -> None:
        """Validate ranges with one uniform message per option."""
        positive = ("gen_width", "gen_depth", "n_train", "n_val", "gen_steps", "est_steps",
                    "batch", "threads", "closed_loop_runs")
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"TrainOptions.{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("lr", "weight_decay", "pixel_noise", "phi_weight"):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f"TrainOptions.{name} must be >= 0, got {getattr(self, name)!r}")


def _sample(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Random states (n, 2) [m, deg] and latents (n, 2)."""
    s = np.stack([rng.uniform(-_P_RANGE, _P_RANGE, n),
                  rng.uniform(-_THETA_RANGE, _THETA_RANGE, n)], axis=1)
    z = rng.uniform(-_Z_RANGE, _Z_RANGE, (n, 2))
    return s, z


def _render(s: np.ndarray, z: np.ndarray, chunk: int = 4000) -> np.ndarray:
    """Flattened rendered images (n, 128) in float32, in chunks to bound memory."""
    out = [render(s[i:i + chunk, 0], s[i:i + chunk, 1], z[i:i + chunk, 0], z[i:i + chunk, 1])
           for i in range(0, len(s), chunk)]
    return np.concatenate(out).reshape(len(s), ROWS * COLS).astype(np.float32)


def _net_input(s: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The contract's input rows [z1, z2, p/6.36615, θ/17.247995]."""
    return np.concatenate([z, s / _SCALE], axis=1).astype(np.float32)


def _mlp(sizes: list[int]) -> nn.Sequential:
    """Linear+ReLU chain, no ReLU after the last layer."""
    layers: list[nn.Module] = []
    for k in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def _layers(model: nn.Sequential) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W, b) of each Linear in float64."""
    return [(m.weight.detach().double().numpy(), m.bias.detach().double().numpy())
            for m in model if isinstance(m, nn.Linear)]


def _fit(model: nn.Module, loss_fn, n: int, steps: int, opt: TrainOptions,
         gen: torch.Generator, label: str) -> float:
    """AdamW with a one-cycle schedule over ``steps`` minibatches; returns the final loss."""
    optim = torch.optim.AdamW(model.parameters(), lr=opt.lr, weight_decay=opt.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(optim, max_lr=opt.lr, total_steps=steps,
                                                pct_start=0.1)
    running = float("nan")
    for step in range(steps):
        idx = torch.randint(0, n, (min(opt.batch, n),), generator=gen)
        loss = loss_fn(idx)
        optim.zero_grad()
        loss.backward()
        optim.step()
        sched.step()
        running = loss.item() if step == 0 else 0.98 * running + 0.02 * loss.item()
        if (step + 1) % max(1, steps // 10) == 0:
            print(f"  {label} step {step + 1}/{steps}: loss {running:.5f}", flush=True)
    return running


def _estimator_metrics(est: nn.Sequential, layers, mu, sd, rng, n_val: int) -> dict:
    """Accuracy of E on rendered images and of the composed network, on fresh states."""
    s, z = _sample(rng, n_val)
    with torch.no_grad():
        x = torch.as_tensor((_render(s, z) - mu) / sd)
        hat_r = est(x).double().numpy() * _SCALE
    h = _net_input(s, z).astype(np.float64)
    for k, (w, b) in enumerate(layers):
        h = h @ w.T + b
        if k < len(layers) - 1:
            h = np.maximum(h, 0.0)
    hat_c = h
    phi_true = s @ GAIN[:, 0]
    central = (np.abs(s[:, 0]) <= 10) & (np.abs(s[:, 1]) <= 20)

    def rmse(a: np.ndarray) -> float:
        """Root mean square."""
        return float(np.sqrt(np.mean(a ** 2)))
    out = {}
    for tag, hat in (("estimator_on_renderer", hat_r), ("composed_network", hat_c)):
        err = hat - s
        out[tag] = {"rmse_p_m": rmse(err[:, 0]), "rmse_theta_deg": rmse(err[:, 1]),
                    "rmse_phi_deg": rmse(hat @ GAIN[:, 0] - phi_true),
                    "central_rmse_p_m": rmse(err[central, 0]),
                    "central_rmse_theta_deg": rmse(err[central, 1])}
    # Spread of φ over the latent box at fixed states: a proxy for the residual widths U.
    st, _ = _sample(rng, 300)
    zg = np.stack(np.meshgrid(np.linspace(-0.8, 0.8, 5), np.linspace(-0.8, 0.8, 5)), -1)
    zg = zg.reshape(-1, 2)
    xs = _net_input(np.repeat(st, len(zg), 0), np.tile(zg, (len(st), 1)))
    phi = forward_layers(layers, xs)[:, 0].reshape(len(st), len(zg))
    spread = phi.max(1) - phi.min(1)
    out["phi_latent_spread_deg"] = {"mean": float(spread.mean()), "max": float(spread.max())}
    out["linear_fit_residual_width_deg"] = _residual_widths(layers, rng,
                                                            n=min(2000, max(100, n_val // 2)))
    return out


def _residual_widths(layers, rng: np.random.Generator, boxes: int = 40, n: int = 2000) -> dict:
    """Proxy of the analysis' U widths: 1.1 × residual range of a least-squares linear fit of φ
    over random 1 m × 6 deg state boxes inside the grid, latents over their whole box."""
    widths = []
    for _ in range(boxes):
        c = [rng.uniform(-9.5, 9.5), rng.uniform(-27.0, 27.0)]
        s = np.stack([rng.uniform(c[0] - 0.5, c[0] + 0.5, n),
                      rng.uniform(c[1] - 3.0, c[1] + 3.0, n)], axis=1)
        phi = forward_layers(layers, _net_input(s, rng.uniform(-0.8, 0.8, (n, 2))))[:, 0]
        a = np.c_[s, np.ones(n)]
        r = phi - a @ np.linalg.lstsq(a, phi, rcond=None)[0]
        widths.append(1.1 * float(r.max() - r.min()))
    return {"boxes": boxes, "box_size": "1 m x 6 deg", "mean": float(np.mean(widths)),
            "max": float(np.max(widths))}


def _architecture(layers: list[tuple[np.ndarray, np.ndarray]]) -> str:
    """The composed chain's real sizes, e.g. ``Gemm+Relu 4-64-64-64-64-16-8-8, Gemm 8->2, ...``."""
    sizes = [layers[0][0].shape[1]] + [w.shape[0] for w, _ in layers[:-1]]
    last_in, last_out = layers[-1][0].shape[1], layers[-1][0].shape[0]
    return (f"Gemm+Relu {'-'.join(map(str, sizes))}, Gemm {last_in}->{last_out}, "
            "MatMul [[-0.74],[-0.44]]")


def train(opt: TrainOptions, out_dir: Path, command: str) -> dict:
    """Train, export ``out_dir/taxinet_default.onnx`` + ``provenance.json``; return provenance.

    Runs with ``opt.threads`` torch threads and denormals flushed to zero (tiny Adam moments
    otherwise make steps ~50x slower); both process-wide settings are restored afterwards.
    """
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(opt.threads)
    torch.set_flush_denormal(True)
    try:
        return _train(opt, out_dir, command)
    finally:
        torch.set_flush_denormal(False)
        torch.set_num_threads(prev_threads)


def _train(opt: TrainOptions, out_dir: Path, command: str) -> dict:
    """The body of :func:`train`."""
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)      # fail before minutes of training, not after
    torch.manual_seed(opt.seed)
    gen = torch.Generator().manual_seed(opt.seed)
    rng = np.random.default_rng(opt.seed)
    print(f"rendering {opt.n_train} images ...", flush=True)
    s, z = _sample(rng, opt.n_train)
    img = _render(s, z)
    mu, sd = img.mean(0), img.std(0) + 1e-3
    x_img = torch.as_tensor((img - mu) / sd)
    x_in = torch.as_tensor(_net_input(s, z))
    y = torch.as_tensor((s / _SCALE).astype(np.float32))

    g_net = _mlp([4, *[opt.gen_width] * opt.gen_depth, ROWS * COLS])
    print("training the generator G(z, p, theta) -> image ...", flush=True)
    g_loss = _fit(g_net, lambda i: ((g_net(x_in[i]) - x_img[i]) ** 2).mean(),
                  opt.n_train, opt.gen_steps, opt, gen, "G")
    with torch.no_grad():
        x_gen = g_net(x_in)
    gain_n = torch.as_tensor((GAIN[:, 0] * _SCALE / 10.0).astype(np.float32))  # φ / 10 deg
    noise_sd = torch.as_tensor(opt.pixel_noise / sd)

    e_net = _mlp([ROWS * COLS, 16, 8, 8, 2])

    def e_loss(i: torch.Tensor) -> torch.Tensor:
        """Half rendered (+ pixel noise), half generated images; state + φ error."""
        half = len(i) // 2
        noise = torch.randn(half, ROWS * COLS, generator=gen) * noise_sd
        xb = torch.cat([x_img[i[:half]] + noise, x_gen[i[half:]]])
        err = e_net(xb) - y[i]
        return (err ** 2).mean() + opt.phi_weight * ((err @ gain_n) ** 2).mean()
    print("training the estimator E(image) -> (p, theta) ...", flush=True)
    e_loss_final = _fit(e_net, e_loss, opt.n_train, opt.est_steps, opt, gen, "E")

    est_layers = _layers(e_net)
    w_last, b_last = est_layers[-1]
    est_layers[-1] = (w_last * _SCALE[:, None], b_last * _SCALE)   # normalised -> m, deg
    layers = compose_layers(_layers(g_net), est_layers)
    metrics = _estimator_metrics(e_net, layers, mu, sd, np.random.default_rng(opt.seed + 1),
                                 opt.n_val)
    train_s = time.perf_counter() - t0

    provenance = {
        "training_command": command, "seed": opt.seed, "data_size": opt.n_train,
        "options": asdict(opt), "torch_version": torch.__version__,
        "train_seconds": round(train_s, 1),
        "final_loss": {"generator_mse": g_loss, "estimator": e_loss_final},
        "accuracy": metrics,
        "architecture": _architecture(layers),
        "contract": "input [z1, z2, p/6.36615, theta/17.247995] shape [1,4], z in [-0.8,0.8]; "
                    "output phi [deg] shape [1,1]",
    }
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        probe = Path(tmp) / NETWORK_FILE
        write_atomic(build_model(layers, {}), probe)
        print(f"closed-loop check on {opt.closed_loop_runs} runs ...", flush=True)
        cl_opt = ClosedLoopOptions(runs=opt.closed_loop_runs, seed=opt.seed)
        cl = simulate(network_controller(str(probe), threads=opt.threads), cl_opt)
    provenance["closed_loop"] = {**cl.to_dict(), "options": asdict(cl_opt)}
    meta = {k: (v if isinstance(v, str) else json.dumps(v, sort_keys=True))
            for k, v in provenance.items()}
    write_atomic(build_model(layers, meta), out_dir / NETWORK_FILE)
    write_json_atomic(provenance, out_dir / PROVENANCE_FILE)
    return provenance


def main(argv: list[str] | None = None) -> int:
    """CLI: retrain the default network (flags = :class:`TrainOptions` fields)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(
        prog="python -m reach.default_net.train",
        description="Retrain the embedded default TaxiNet-like network (renderer -> generator + "
                    "state estimator -> one ReLU MLP in ONNX) and write it with its provenance. "
                    "Defaults reproduce the shipped file (about 4-6 minutes on 2 shared cores).")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent,
                    help="folder for taxinet_default.onnx and provenance.json "
                         "(default: the package folder, i.e. replace the shipped network)")
    for f in fields(TrainOptions):
        ap.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default,
                        help=f"{f.metadata['help']} (default {f.default})")
    args = ap.parse_args(argv)
    try:
        opt = TrainOptions(**{f.name: getattr(args, f.name) for f in fields(TrainOptions)})
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    command = " ".join(["python -m reach.default_net.train", *map(shlex.quote, argv)])
    try:
        prov = train(opt, args.out, command)
    except OSError as exc:
        print(f"{args.out}: cannot write the network: {exc.strerror or exc} "
              "(fix: pass --out with a writable folder)", file=sys.stderr)
        return 2
    acc = prov["accuracy"]["composed_network"]
    cl = prov["closed_loop"]
    print(f"wrote {args.out / NETWORK_FILE} in {prov['train_seconds']} s: composed RMSE "
          f"p {acc['rmse_p_m']:.3f} m, theta {acc['rmse_theta_deg']:.3f} deg; closed loop "
          f"{100 * cl['fraction_ok']:.1f} % of {cl['runs']} runs end with |p| < 2 m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
