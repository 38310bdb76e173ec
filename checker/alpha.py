"""alpha-CROWN: optimised lower slopes of the unstable ReLUs (Xu et al. 2021), in numpy.

For fixed pre-activation bounds, every alpha in [0, 1]^n gives a valid lower relaxation
``relu(z) >= alpha z`` on [l, u] with l < 0 < u, hence a valid CROWN lower bound: any value
reached during the optimisation is sound, and the best one per row is kept. The bound is a
piecewise-multilinear function of alpha; its gradient is computed exactly (where defined) by
reverse-mode differentiation of the backward pass, which is a *forward* sweep over the DAG:
with G_j = d bound / d A_j (A_j = backward coefficient on node j's output),

    G_0 = c - sign(A_0) r                      (box centre c, radius r)
    G_j = bias_j + sum_p G_p W_p^T             (affine node j, parents p)
    G_k = G_p * slope_k + t_k [A_k < 0]        (ReLU node k with parent p)
    d bound / d alpha_k = G_p * [A_k > 0]

Adam ascent with projection on [0, 1]; one alpha per (box, row, neuron) as in alpha-CROWN.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from checker.bounds import Bounds, backward_alpha, concretize_min, relaxation
from checker.io.onnx_graph import Affine, Network, Relu

__all__ = ["optimize_alpha"]


def _gradients(net: Network, bnd: Bounds, a0: np.ndarray, kept: dict, alphas: dict,
               with_nodes: bool = False):
    """d lower bound / d alpha_k for every ReLU node k, shapes (B, M, size).

    with_nodes: also return G (d lower bound / d backward coefficient of every node), which
    gives the gradient of any term added to a node's coefficient (the split multipliers of
    :mod:`checker.relu_split`).
    """
    c, r = 0.5 * (bnd.lo + bnd.hi), 0.5 * (bnd.hi - bnd.lo)
    g: dict[int, np.ndarray] = {0: c[:, None, :] - np.sign(a0) * r[:, None, :]}
    out: dict[int, np.ndarray] = {}
    for j, node in enumerate(net.nodes[1:-1], start=1):
        if isinstance(node, Affine):
            acc = np.broadcast_to(node.bias, g[0].shape[:2] + (node.size,))
            for p, w in zip(node.parents, node.weights):
                if p in g:
                    gp = g[p]
                    acc = acc + (gp.reshape(-1, gp.shape[-1]) @ w.T).reshape(acc.shape)
            g[j] = acc
        elif isinstance(node, Relu):
            gp = g[node.parent]
            a = kept.get(j)
            if a is None:
                g[j] = gp
                continue
            l, u = bnd.pre[j]
            lo_s, up_s, up_t = relaxation(l, u)
            unst = ((l < 0.0) & (u > 0.0))[:, None, :]
            slope_lo = np.where(unst, alphas[j], lo_s[:, None, :])
            g[j] = np.where(a > 0, gp * slope_lo, gp * up_s[:, None, :] + up_t[:, None, :])
            out[j] = np.where(unst & (a > 0), gp, 0.0)
    return (out, g) if with_nodes else out


def keep_best(bnd: Bounds, a0: np.ndarray, const: np.ndarray, a_x: np.ndarray, c: np.ndarray,
              best_lb: np.ndarray, best_a0: np.ndarray):
    """One iterate's bound rows: its A_0 (a_x added) and the best lower bound per row so far
    with the A_0 that gave it (every iterate's bound is valid, so the best one is)."""
    a0 = a0 + a_x[None]
    lb = concretize_min(a0, const + c[None], bnd.lo, bnd.hi)
    better = lb > best_lb
    return a0, np.where(better, lb, best_lb), np.where(better[:, :, None], a0, best_a0)


def adam_ascent(params: dict, grads: dict, mom: dict, vel: dict, t: int,
                lr: Callable[[object], float], project: Callable) -> None:
    """One Adam ascent step (step t >= 1) on params[key] along grads[key], in place, each
    projected back by ``project(key, value)`` onto the set where the bound stays valid."""
    for key, gk in grads.items():
        mom[key] = 0.9 * mom[key] + 0.1 * gk
        vel[key] = 0.999 * vel[key] + 0.001 * gk * gk
        mhat, vhat = mom[key] / (1 - 0.9 ** t), vel[key] / (1 - 0.999 ** t)
        params[key] = project(key, params[key] + lr(key) * mhat / (np.sqrt(vhat) + 1e-12))


def _clip_unit(key, v: np.ndarray) -> np.ndarray:
    return np.clip(v, 0.0, 1.0)


def optimize_alpha(net: Network, bnd: Bounds, a_x: np.ndarray, a_y: np.ndarray, c: np.ndarray,
                   steps: int, lb0: np.ndarray, a00: np.ndarray, lr: float = 0.2):
    """Best lower bounds (B, M) of a_x x + a_y N(x) + c found in ``steps`` Adam steps, and A_0."""
    batch, m = bnd.lo.shape[0], a_y.shape[0]
    alphas = {}
    for k, (l, u) in bnd.pre.items():
        init = (u >= -l).astype(np.float64)
        alphas[k] = np.repeat(init[:, None, :], m, axis=1)
    best_lb, best_a0 = lb0.copy(), a00.copy()
    mom = {k: np.zeros_like(v) for k, v in alphas.items()}
    vel = {k: np.zeros_like(v) for k, v in alphas.items()}
    for t in range(1, steps + 1):
        a0, const, kept = backward_alpha(net, bnd, a_y, alphas)
        a0, best_lb, best_a0 = keep_best(bnd, a0, const, a_x, c, best_lb, best_a0)
        if t == steps:
            break
        adam_ascent(alphas, _gradients(net, bnd, a0, kept, alphas), mom, vel, t,
                    lambda key: lr, _clip_unit)
    return best_lb, best_a0
