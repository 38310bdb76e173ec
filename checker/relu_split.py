"""Branch and bound over ReLU splits (beta-CROWN style) for networks with many inputs.

Input splitting halves one input interval per step, so its tree grows like 2^(n_inputs) before
boxes get small; with 20-50 inputs it is hopeless. Here the input box stays whole and the
*activation* space is split instead: a subdomain is the input box plus a set of split
constraints ``s_j z_j(x) >= 0`` on unstable ReLUs (s_j = +1: the pre-activation z_j is >= 0, the
ReLU is the identity; s_j = -1: z_j <= 0, the ReLU is zero). The two children of a split cover
the parent (every x has z_j >= 0 or z_j <= 0), so a query holds on the box when it is refuted
on every leaf.

Bounds on a subdomain (each step valid for every x of the box that satisfies its splits):

* pre-activation bounds: CROWN (:func:`checker.bounds.crown_pre`) with the split neuron's
  interval clamped (l = max(l, 0) for s = +1, u = min(u, 0) for s = -1) and intersected with
  the parent's bounds and lines (valid on the parent, a superset), so later layers see the
  split neuron as stable;
* the property rows: Lagrangian relaxation of the split constraints (Wang et al. 2021,
  beta-CROWN). For beta_j >= 0, ``f(x) >= f(x) - sum_j beta_j s_j z_j(x)`` on the subdomain
  because every ``s_j z_j(x) >= 0`` there; the right-hand side is a linear form in the node
  values, bounded below over the whole box by CROWN with the extra coefficient ``-beta s`` on
  node z_j. Any beta >= 0 and alpha in [0, 1] give a valid bound; both are optimised by Adam
  (gradients exact where defined, :func:`checker.alpha._gradients`), beta projected on >= 0,
  and the best bound per row is kept. This brings back to the earlier layers what the split
  says (clamping alone does not constrain x).

A subdomain is closed only when every pending disjunct has a row whose bound exceeds the same
float32 margin the input-split search uses (:func:`checker.bab.row_margins` on the subdomain's
bounds: the clamped neuron has l = 0 or u = 0, which :func:`checker.float_margin.float32_error`
counts as neither active nor dead, so its mask is the sound [0, 1]). A subdomain with at most
``relu_leaf_unstable`` unstable ReLUs goes to the complete MILP leaf (:mod:`checker.milp`,
given the clamped bounds: a split neuron is a stable one there, with its column bounded on the
split's side), which makes the search complete: each split makes one unstable neuron stable and
bounds only tighten down the tree, so every branch ends in a leaf. Counterexamples come from the
linear-bound minimisers of open subdomains and the cell attack, each confirmed by onnxruntime.

Branching (the field's rules): BaBSR's intercept score (Bunel et al. 2020): an unstable neuron
whose backward coefficient a_j < 0 on the worst pending row costs the bound
``-a_j * (-l_j u_j / (u_j - l_j))`` through the chord's intercept; the ``branch_candidates``
best are then tried (filtered smart branching, De Palma et al. 2021): both children of each
candidate are bounded with CROWN on the parent's intermediate bounds in one batch, and the
candidate whose children leave the least gap is split.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from checker.alpha import _gradients, adam_ascent, keep_best
from checker.bab import BabOutcome, LeafSolver, _gap, _refuted, _try_points, row_margins
from checker.bounds import Bounds, backward_alpha, crown_pre, linear_lower, relaxation
from checker.falsify import stack_rows
from checker.io.onnx_graph import Affine, Network, Relu
from checker.options import VerifyOptions
from checker.spec import Query

__all__ = ["relu_branch_and_bound", "optimize_alpha_beta", "backward_beta", "clamp_splits"]

Splits = dict[int, np.ndarray]          # ReLU node -> (B, size) int8 in {-1, 0, +1}


def clamp_splits(pre: dict, split: Splits) -> dict:
    """Pre-activation bounds with each split neuron's interval cut to its side of 0."""
    out = {}
    for k, (l, u) in pre.items():
        s = split.get(k)
        if s is None:
            out[k] = (l, u)
            continue
        out[k] = (np.where(s > 0, np.maximum(l, 0.0), l), np.where(s < 0, np.minimum(u, 0.0), u))
    return out


def backward_beta(net: Network, bnd: Bounds, a_y: np.ndarray, alphas: dict, betas: dict,
                  split: Splits):
    """Backward pass of ``a_y N(x) - sum_j beta_j s_j z_j(x)``; returns a0, const, kept.

    alphas[k] (B, M, size) lower slopes of ReLU k, betas[k] (B, M, size) >= 0 multipliers of its
    split constraints (zero where not split). The beta term is added to the coefficient of the
    ReLU's input node z when the pass reaches it.
    """
    extra = {net.nodes[r].parent: -(betas[r] * split[r][:, None, :]) for r in split}
    return backward_alpha(net, bnd, a_y, alphas, extra)


def optimize_alpha_beta(net: Network, bnd: Bounds, split: Splits, a_x: np.ndarray,
                        a_y: np.ndarray, c: np.ndarray, steps: int, lb0: np.ndarray,
                        a00: np.ndarray, lr_alpha: float = 0.2, lr_beta: float = 0.05):
    """Best lower bounds (B, M) of a_x x + a_y N(x) + c on each subdomain, their A_0 and kept.

    Adam ascent on alpha in [0, 1] and beta >= 0 (both projected); every iterate is a valid
    bound, the best per row is returned with the coefficients on the ReLU outputs of the last
    pass (for the branching score).
    """
    batch, m = bnd.lo.shape[0], a_y.shape[0]
    params: dict = {}
    for k, (l, u) in bnd.pre.items():
        params[("a", k)] = np.repeat((u >= -l).astype(np.float64)[:, None, :], m, axis=1)
    for k in split:
        params[("b", k)] = np.zeros((batch, m, net.nodes[k].size))
    mom = {key: np.zeros_like(v) for key, v in params.items()}
    vel = {key: np.zeros_like(v) for key, v in params.items()}
    best_lb, best_a0 = lb0.copy(), a00.copy()
    kept: dict = {}
    for t in range(1, steps + 1):
        alphas = {k: params[("a", k)] for k in bnd.pre}
        betas = {k: params[("b", k)] for k in split}
        a0, const, kept = backward_beta(net, bnd, a_y, alphas, betas, split)
        a0, best_lb, best_a0 = keep_best(bnd, a0, const, a_x, c, best_lb, best_a0)
        if t == steps:
            break
        g_alpha, g_node = _gradients(net, bnd, a0, kept, alphas, with_nodes=True)
        grads = {("a", k): v for k, v in g_alpha.items()}
        for k, s in split.items():
            # d bound / d beta = d bound / d (coefficient of z) * d coefficient / d beta = -s G_z
            grads[("b", k)] = -s[:, None, :] * g_node[net.nodes[k].parent]
        adam_ascent(params, grads, mom, vel, t,
                    lambda key: lr_alpha if key[0] == "a" else lr_beta,
                    lambda key, v: _project(key[0], v))
    return best_lb, best_a0, kept


def _project(kind: str, v: np.ndarray) -> np.ndarray:
    """Back onto the set where every bound is valid: alpha in [0, 1], beta >= 0."""
    return np.clip(v, 0.0, 1.0) if kind == "a" else np.maximum(v, 0.0)


class _Domains:
    """A batch of subdomains: input boxes, bounds, splits and the state of their rows."""

    def __init__(self, lo, hi, bnd, split, lb, a0, marg, pend, depth, choice=None):
        self.lo, self.hi, self.bnd, self.split = lo, hi, bnd, split
        self.lb, self.a0, self.marg, self.pend, self.depth = lb, a0, marg, pend, depth
        self.choice = choice if choice is not None else np.full((len(lo), 2), -1)

    def __len__(self) -> int:
        return len(self.lo)

    def take(self, idx) -> "_Domains":
        return _Domains(self.lo[idx], self.hi[idx], self.bnd.subset(idx),
                        {k: s[idx] for k, s in self.split.items()}, self.lb[idx], self.a0[idx],
                        self.marg[idx], self.pend[idx], self.depth[idx], self.choice[idx])


def _relus(net: Network) -> list[int]:
    return [k for k, node in enumerate(net.nodes) if isinstance(node, Relu)]


def _unstable_mask(bnd: Bounds, k: int) -> np.ndarray:
    l, u = bnd.pre[k]
    return (l < 0.0) & (u > 0.0)


def _bound(net, lo, hi, known, known_lin, split, lb_known, pend, rows, options, stats):
    """Bounds of a batch of subdomains; a :class:`_Domains` with pending disjuncts updated."""
    ax, ay, b, owner, nd = rows
    stats["domains"] += len(lo)
    bnd = crown_pre(net, lo, hi, known, known_lin=known_lin)
    # crown_pre intersects ``known`` (already clamped) before its own CROWN rows, which only
    # tighten; the clamp is applied again so a split neuron never reads as unstable. The lines
    # are dropped: every subdomain has the same input box, where a parent's lines concretize
    # to no more than its bounds (already in ``known``), and they cost (B, size, n) each.
    bnd = Bounds(bnd.lo, bnd.hi, clamp_splits(bnd.pre, split), None)
    lb, a0 = linear_lower(net, bnd, ax, ay, -b)
    if lb_known is not None:
        lb = np.maximum(lb, lb_known)         # the parent's bound holds on this subset
    marg = row_margins(net, bnd, ax, ay, options.float_safety)
    pend = pend & ~_refuted(lb, marg, owner, nd)
    dom = _Domains(lo, hi, bnd, split, lb, a0, marg, pend, np.zeros(len(lo), np.int64))
    open_ = np.nonzero(pend.any(axis=1))[0]
    if open_.size == 0:
        return dom
    sub = bnd.subset(open_)
    ssplit = {k: s[open_] for k, s in split.items()}
    if options.beta_steps:
        lb_o, a0_o, kept = optimize_alpha_beta(net, sub, ssplit, ax, ay, -b, options.beta_steps,
                                               lb[open_], a0[open_])
        lb[open_], a0[open_] = lb_o, a0_o
        pend[open_] &= ~_refuted(lb_o, marg[open_], owner, nd)
    else:
        kept = _kept_crown(net, sub, ay)
    _choose(net, dom, open_, kept, rows, options, stats)
    return dom


def _kept_crown(net, bnd, ay):
    """Coefficients on each ReLU output of the plain CROWN pass (slopes alpha = CROWN's)."""
    from checker.bounds import backward
    relax = {k: _relax(l, u) for k, (l, u) in bnd.pre.items()}
    return backward(net, net.output_node, ay, relax, len(bnd.lo), keep=True)[2]


def _relax(l, u):
    lo_s, up_s, up_t = relaxation(l, u)
    return lo_s, up_s, up_t, np.nonzero(np.any((l < 0.0) & (u > 0.0), axis=0))[0], None


def _choose(net, dom, idx, kept, rows, options, stats):
    """Pick the neuron to split for domains idx (BaBSR filter, then smart-branching trial)."""
    ax, ay, b, owner, nd = rows
    lb, marg, pend = dom.lb[idx], dom.marg[idx], dom.pend[idx]
    worst = np.argmin(np.where(pend[:, owner], lb - marg, np.inf), axis=1)
    scores, where = [], []
    for k in _relus(net):
        if k not in kept:
            continue
        l, u = dom.bnd.pre[k]
        l, u = l[idx], u[idx]
        unst = (l < 0.0) & (u > 0.0)
        kk = np.broadcast_to(kept[k], (len(idx),) + kept[k].shape[-2:])
        a = kk[np.arange(len(idx)), worst]                     # (B, size)
        icpt = np.where(unst, -l * u / np.where(unst, u - l, 1.0), 0.0)
        # the intercept term, then (tie-break, also for a > 0) the size of the relaxation
        s = np.maximum(-a, 0.0) * icpt + 1e-3 * np.abs(a) * icpt
        scores.append(np.where(unst, s, -np.inf))
        where += [(k, i) for i in range(l.shape[1])]
    if not scores:
        return
    score = np.concatenate(scores, axis=1)                     # (B, total neurons)
    kc = min(options.branch_candidates, score.shape[1])
    cand = np.argsort(-score, axis=1)[:, :kc]                  # (B, kc)
    valid = np.take_along_axis(score, cand, axis=1) > -np.inf
    where = np.array(where)
    if kc > 1:
        gain = _trial(net, dom, idx, where[cand], valid, rows, stats)
        best = cand[np.arange(len(idx)), np.argmax(gain, axis=1)]
    else:
        best = cand[:, 0]
    ok = valid.any(axis=1)
    dom.choice[idx[ok]] = where[best[ok]]


def _trial(net, dom, idx, cand, valid, rows, stats):
    """(B, kc) score of each candidate: gap left by its two children (CROWN, parent's bounds)."""
    ax, ay, b, owner, nd = rows
    bsz, kc = cand.shape[:2]
    rep = np.repeat(idx, 2 * kc)
    par = dom.bnd.subset(rep)
    pre = {k: (l.copy(), u.copy()) for k, (l, u) in par.pre.items()}
    flat = cand.reshape(-1, 2)
    node_of = np.repeat(flat[:, 0], 2)
    neu_of = np.repeat(flat[:, 1], 2)
    side = np.tile([1, -1], bsz * kc)
    for k in pre:
        sel = np.nonzero(node_of == k)[0]
        l, u = pre[k]
        act, ina = sel[side[sel] > 0], sel[side[sel] < 0]
        l[act, neu_of[act]] = np.maximum(l[act, neu_of[act]], 0.0)
        u[ina, neu_of[ina]] = np.minimum(u[ina, neu_of[ina]], 0.0)
    stats["trial_domains"] = stats.get("trial_domains", 0) + len(rep)
    tb = Bounds(par.lo, par.hi, pre)
    clb, _ = linear_lower(net, tb, ax, ay, -b)
    gap = _gap(clb, dom.marg[rep], dom.pend[rep], owner, nd).reshape(bsz, kc, 2).sum(axis=2)
    return np.where(valid, gap, -np.inf)


def _children(dom: _Domains):
    """Both children of every domain along its chosen neuron: (lo, hi, known, lin, split, lb)."""
    b = len(dom)
    rep = np.repeat(np.arange(b), 2)
    side = np.tile(np.array([1, -1], np.int8), b)
    split = {k: s[rep].copy() for k, s in dom.split.items()}
    knode, kneu = dom.choice[rep, 0], dom.choice[rep, 1]
    for k in np.unique(knode):
        sel = np.nonzero(knode == k)[0]
        if k not in split:
            split[int(k)] = np.zeros((2 * b, dom.bnd.pre[int(k)][0].shape[1]), np.int8)
        split[int(k)][sel, kneu[sel]] = side[sel]
    par = dom.bnd.subset(rep)
    known = clamp_splits(par.pre, split)
    return dom.lo[rep], dom.hi[rep], known, par.lin, split, dom.lb[rep], dom.pend[rep], \
        dom.depth[rep] + 1


def relu_branch_and_bound(net: Network, query: Query, options: VerifyOptions, deadline: float,
                          leaf: LeafSolver | None = None,
                          hook: Callable[[int], tuple | None] | None = None) -> BabOutcome:
    """Decide one query by ReLU splits: holds / violated / undecided / timeout."""
    if net.has_smooth():
        raise ValueError("ReLU-split branch and bound needs a ReLU network")
    ax, ay, b, owner = stack_rows(query)
    nd = len(query.disjuncts)
    rows = (ax, ay, b, owner, nd)
    box = np.asarray(query.input_box, dtype=np.float64)
    stats = {"domains": 0, "max_depth": 0, "leaf_calls": 0, "boxes": 0}
    lo, hi = box[None, :, 0].copy(), box[None, :, 1].copy()
    root = _bound(net, lo, hi, None, None, {}, None, np.ones((1, nd), bool), rows, options,
                  stats)
    stack = [root]
    undecided = False
    while stack:
        if time.monotonic() > deadline:
            return BabOutcome("timeout", stats=_done(stats))
        if stats["domains"] > options.bab_max_boxes:
            return BabOutcome("undecided", stats=_done(stats))
        if hook is not None:
            cex = hook(stats["domains"])
            if cex is not None:
                return BabOutcome("violated", cex, _done(stats))
        dom = stack.pop()
        dom = dom.take(np.nonzero(dom.pend.any(axis=1))[0])
        if len(dom) == 0:
            continue
        cex = _try_points(net, query, dom.lo, dom.hi, dom.a0, dom.lb, dom.pend, owner,
                         options.box_pgd_steps)
        if cex is not None:
            return BabOutcome("violated", cex, _done(stats))
        stats["max_depth"] = max(stats["max_depth"], int(dom.depth.max()))
        unst = sum(_unstable_mask(dom.bnd, k).sum(axis=1) for k in _relus(net))
        to_leaf = (unst <= options.relu_leaf_unstable) | (dom.choice[:, 0] < 0)
        for i in np.nonzero(to_leaf)[0]:
            status, res = _leaf(leaf, dom, i, stats)
            if status == "violated":
                return BabOutcome("violated", res, _done(stats))
            undecided |= status != "holds"
            if time.monotonic() > deadline:
                return BabOutcome("timeout", stats=_done(stats))
        dom = dom.take(np.nonzero(~to_leaf)[0])
        if len(dom) == 0:
            continue
        per = max(1, options.bab_batch // 2)
        if len(dom) > per:                 # expand at most ``per`` domains per round
            stack.append(dom.take(np.arange(per, len(dom))))
            dom = dom.take(np.arange(per))
        lo, hi, known, lin, split, lb, pend, depth = _children(dom)
        child = _bound(net, lo, hi, known, lin, split, lb, pend, rows, options, stats)
        child.depth = depth
        stack.append(child)
    return BabOutcome("undecided" if undecided else "holds", stats=_done(stats))


def _done(stats: dict) -> dict:
    stats["boxes"] = stats["domains"]          # the driver sums 'boxes' over the queries
    return stats


def _leaf(leaf, dom: _Domains, i: int, stats: dict):
    """The complete leaf solver on subdomain i (its clamped bounds carry the splits)."""
    if leaf is None:
        return "unknown", None
    stats["leaf_calls"] += 1
    pend = [k for k in range(dom.pend.shape[1]) if dom.pend[i, k]]
    sub = dom.bnd.subset([i])
    # at most 2 unstable ReLUs: an LP or a MILP of <= 4 branch-and-bound nodes, solved in this
    # process (a fork per leaf cost ~0.1 s against milliseconds for the solve; the fork guards
    # large MILPs that ignore their time limit)
    binaries = sum(int(((l < 0.0) & (u > 0.0)).sum()) for l, u in sub.pre.values())
    return leaf(dom.lo[i], dom.hi[i], pend, sub, isolate=binaries > 2)
