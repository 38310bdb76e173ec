"""CROWN bounds in torch (float64) for ``--device cuda``: the same bounds as the numpy engine.

The numpy engine (:mod:`checker.bounds`, :mod:`checker.crown_chain`) is the default: on the
CPU it is faster for these ~200k-MAC networks because it restricts every backward product to
each box's live neurons. On a GPU the dense form is the natural one, so this module computes the
*same* CROWN bounds densely in torch float64: per ReLU layer, IBP intersected with the known
(parent) bounds and the parent's lines concretized on the box, then CROWN rows (identity rows,
both signs) through every lower layer with the same relaxation (chord above; lower slope 1 if
u >= -l else 0), applied only to the neurons still unstable, and the lines kept per neuron by
the same rule as :func:`checker.crown_chain.crown_rows_chain`. Dead neurons carry slope 0 and
intercept 0, so the dense product equals the numpy engine's restricted one up to float64
summation order (tested to 1e-9 relative on random chains).

Soundness is the numpy engine's argument (``checker/bounds.py``): every step is a valid linear
relaxation, in float64 on the exact float64 values of the float32 weights, and the float32
margin is still computed from these bounds by :func:`checker.float_margin.float32_error`.
Results come back as numpy :class:`checker.bounds.Bounds`, so branch and bound, the margin and
the MILP are unchanged. Chain networks (Gemm/Relu layers, node k reads node k-1) only; other
DAGs are refused with a clear error.

The tests run it with torch on the CPU and compare it with the numpy engine; CUDA is not
covered by the tests.
"""
from __future__ import annotations

import numpy as np

from checker.bounds import Bounds
from checker.crown_chain import is_chain
from checker.errors import InputError
from checker.io.onnx_graph import Affine, Network

__all__ = ["crown_pre_torch", "linear_lower_torch", "check_device", "DEVICE_MAP"]

_PARAMS: dict = {}
# VerifyOptions.device -> torch device (tests map 'cuda' to 'cpu' to run this path without a GPU)
DEVICE_MAP: dict[str, str] = {"cuda": "cuda"}


def check_device(net: Network, device: str) -> None:
    """InputError unless torch can run on ``device`` and the network is a Gemm/Relu chain."""
    try:
        import torch
    except ImportError:
        raise InputError("device 'cuda' needs torch, which is not installed",
                         where="VerifyOptions.device", fix="use device 'cpu' (the default)")
    if DEVICE_MAP.get(device, device).startswith("cuda") and not torch.cuda.is_available():
        raise InputError("device 'cuda' requested but torch sees no CUDA device",
                         where="VerifyOptions.device", fix="use device 'cpu' (the default)")
    if not is_chain(net):
        raise InputError("the torch bound path handles Gemm/Relu chains only; this network has "
                         "skip connections", where="VerifyOptions.device",
                         fix="use device 'cpu' (the default), which handles any DAG")


def _params(net: Network, device: str):
    """Per affine node: (W, |W|, b) as float64 tensors on device, cached per network."""
    import torch

    key = (id(net), device)
    hit = _PARAMS.get(key)
    if hit is None or hit[0] is not net:
        out = {}
        for k, node in enumerate(net.nodes):
            if isinstance(node, Affine):
                w = torch.as_tensor(node.weights[0], dtype=torch.float64, device=device)
                out[k] = (w, w.abs(), torch.as_tensor(node.bias, dtype=torch.float64,
                                                       device=device))
        hit = _PARAMS[key] = (net, out)
    return hit[1]


def _relax(l, u):
    """(lower slope, upper slope, upper intercept) as in :func:`checker.bounds.relaxation`."""
    import torch

    act = l >= 0.0
    unst = (l < 0.0) & (u > 0.0)
    denom = torch.where(unst, u - l, torch.ones_like(l))
    up_s = torch.where(act, torch.ones_like(l), torch.where(unst, u / denom,
                                                            torch.zeros_like(l)))
    up_t = torch.where(unst, -l * u / denom, torch.zeros_like(l))
    alpha = (u >= -l).to(l.dtype)
    lo_s = torch.where(act, torch.ones_like(l), torch.where(unst, alpha, torch.zeros_like(l)))
    return lo_s, up_s, up_t


def _backward(net: Network, prm: dict, relax: dict, start: int, coef, const):
    """Propagate rows coef (B, R, size of node start's input ReLU output) down to the input.

    ``start`` is an affine node whose parent is ReLU start-1; returns (A_0 (B, R, n), const).
    Lower-bounds coef . h with the relaxations ``relax`` (positive coefficient: lower line).
    """
    import torch

    a = coef
    k = start - 1                                   # a ReLU node
    while True:
        lo_s, up_s, up_t = relax[k]
        pos = torch.clamp(a, min=0.0)
        nxt = a * up_s[:, None, :] + pos * (lo_s - up_s)[:, None, :]
        const = const + torch.einsum("brc,bc->br", a - pos, up_t)
        w, _, b = prm[k - 1]                        # affine feeding ReLU k
        const = const + torch.einsum("brc,c->br", nxt, b)
        a = torch.matmul(nxt, w)
        if k - 1 == 1:
            return a, const
        k -= 2


def _conc_min(a, const, c, r):
    """min over the box of a x + const (a (B, R, n), c and r (B, n))."""
    import torch

    return const + torch.einsum("brn,bn->br", a, c) - torch.einsum("brn,bn->br", a.abs(), r)


def crown_pre_torch(net: Network, lo: np.ndarray, hi: np.ndarray, known: dict | None = None,
                    tighten: bool = True, known_lin: dict | None = None,
                    device: str = "cuda") -> Bounds:
    """:func:`checker.bounds.crown_pre` (chain networks) computed in torch on ``device``."""
    import torch

    f64 = torch.float64
    prm = _params(net, device)

    def t(v):
        return torch.as_tensor(v, dtype=f64, device=device)

    tlo, thi = t(lo), t(hi)
    c, r = 0.5 * (tlo + thi), 0.5 * (thi - tlo)
    batch, n = lo.shape
    ibp_c, ibp_r = c, r
    relax: dict = {}
    pre: dict = {}
    lin: dict = {}
    for k, node in enumerate(net.nodes[1:], start=1):
        if isinstance(node, Affine):
            w, aw, b = prm[k]
            ibp_c, ibp_r = ibp_c @ w.T + b, ibp_r @ aw.T
            continue
        p = node.parent
        l, u = ibp_c - ibp_r, ibp_c + ibp_r
        if known is not None:
            l, u = torch.maximum(l, t(known[k][0])), torch.minimum(u, t(known[k][1]))
        deep = p != 1
        lk = None
        if deep:
            if known_lin is not None and k in known_lin:
                lk = [t(v).clone() for v in known_lin[k]]
                al, cl, au, cu = lk
                lmin = _conc_min(al, cl, c, r)
                umax = -_conc_min(-au, -cu, c, r)
                l, u = torch.maximum(l, lmin), torch.minimum(u, umax)
            else:
                z = torch.zeros((batch, node.size, n), dtype=f64, device=device)
                lk = [z, l.clone(), z.clone(), u.clone()]
        u = torch.maximum(u, l)
        if tighten and deep:
            unst = (l < 0.0) & (u > 0.0)
            if bool(unst.any()):
                w, _, b = prm[p]
                coef = torch.cat([w, -w])[None].expand(batch, -1, -1)
                const = torch.cat([b, -b])[None].expand(batch, -1)
                a0, const = _backward(net, prm, relax, p, coef, const)
                bnd = _conc_min(a0, const, c, r)
                size = node.size
                new_l, new_u = bnd[:, :size], -bnd[:, size:]
                al, cl, au, cu = lk
                better = unst & (new_l > l)
                al[better] = a0[:, :size][better]
                cl[better] = const[:, :size][better]
                better = unst & (new_u < u)
                au[better] = -a0[:, size:][better]
                cu[better] = -const[:, size:][better]
                l = torch.where(unst, torch.maximum(l, new_l), l)
                u = torch.where(unst, torch.minimum(u, new_u), u)
                u = torch.maximum(u, l)
        pre[k] = (l, u)
        if lk is not None:
            lin[k] = lk
        relax[k] = _relax(l, u)
        ibp_c, ibp_r = 0.5 * (l.clamp(min=0.0) + u.clamp(min=0.0)), \
            0.5 * (u.clamp(min=0.0) - l.clamp(min=0.0))
    to_np = (lambda v: v.detach().cpu().numpy())
    return Bounds(lo, hi, {k: (to_np(l), to_np(u)) for k, (l, u) in pre.items()},
                  {k: tuple(to_np(v) for v in lk) for k, lk in lin.items()})


def linear_lower_torch(net: Network, bounds: Bounds, a_x: np.ndarray, a_y: np.ndarray,
                       c: np.ndarray, device: str = "cuda"):
    """:func:`checker.bounds.linear_lower` (no alphas) in torch: lower bounds (B, m), A_0."""
    import torch

    f64 = torch.float64
    prm = _params(net, device)

    def t(v):
        return torch.as_tensor(v, dtype=f64, device=device)

    relax = {k: _relax(t(l), t(u)) for k, (l, u) in bounds.pre.items()}
    lo, hi = t(bounds.lo), t(bounds.hi)
    batch = lo.shape[0]
    out = net.output_node
    w, _, b = prm[out]
    ay = t(a_y)
    coef = (ay @ w)[None].expand(batch, -1, -1)
    const = (ay @ b)[None].expand(batch, -1)
    if out == 1:                                     # a single affine layer
        a0 = coef
    else:
        a0, const = _backward(net, prm, relax, out, coef, const)
    a0 = a0 + t(a_x)[None]
    const = const + t(c)[None]
    lb = _conc_min(a0, const, 0.5 * (lo + hi), 0.5 * (hi - lo))
    return lb.detach().cpu().numpy(), a0.detach().cpu().numpy()
