"""Input-space branch and bound on batches of boxes.

A query holds on a box when every disjunct has a row whose CROWN (or alpha-CROWN) lower bound of
``A_x x + A_y N(x) - b`` exceeds the float32 rounding bound of that row (see
:func:`checker.float_margin.float32_error`): then no float32 inference in the box can satisfy all
rows of that disjunct. Boxes that are not decided are split in half along the dimension whose two
halves leave the least total gap (trial splits; candidates are all dimensions up to
``split_trials``, else the ``split_trials`` largest ``|slope_j| * width_j``, the "smear" estimate of
Wang et al. 2018): a filter and then an exact test of the few survivors, as in filtered smart
branching (De Palma et al. 2021) for ReLU splits. Three survivors (default) were faster than trying
every dimension: the 60 linearizenn instances 9.4 s CPU against 12.0 s with all 4, ACAS Xu 1_1
property 6 3.4 s against 9.2 s with all 5 (the smear filter rarely drops the best dimension, and
each trial costs two bound passes). ``split_score='full'`` bounds both halves of every candidate
with CROWN in one batch and keeps the best pair; ``'cheap'`` scores the trial halves with bounds
that need no CROWN rows (IBP intersected with the parent's ReLU bounds and with the parent's linear
bounds concretized on the half), and computes CROWN only for the kept halves that these cheap bounds
do not already refute; ``'hybrid'`` (default) scores boxes shallower than ``split_full_depth`` in
full (there the choice matters most and boxes are few), and so is every box while fewer than
``split_full_boxes`` have been bounded (small trees, like the linearizenn instances, are fastest in
full: prop_120_30 489 boxes in full, 892 in cheap); the rest is scored cheaply. Measured on the
paper's conformance sides (hard ones, 40 s each, this machine): hybrid proved 30_30 upper in 17 s
CPU and 50_50 lower in 17 s, where full needed 24-25 s (50_50 upper: 4.2k boxes against 16k in
full). Slope-times-width alone misleads on these networks: the narrow p/theta inputs have large but
*linear* effects that CROWN already captures exactly. A greedy gain can also stall (10 % of an ever
smaller gap per split of one thin dimension), so a dimension is split only while its relative width
is at least 1/``_ASPECT`` (16) of the box's widest. Disjuncts refuted on a box stay refuted on its
children, so each box carries its pending set; its ReLU bounds and linear bounds are passed down and
intersected into the children's. Each undecided box also yields two candidate points (centre and the
minimiser of the linear bound) that are handed to the onnxruntime check; a box split ``milp_depth``
times with at most ``milp_max_unstable`` unstable ReLUs goes to the complete leaf solver (MILP,
given the box's bounds); wider leaves are split further.

Soundness: a box is discarded only when every disjunct is refuted with the margin above, and
the union of the children is the parent box (split at the midpoint, both halves closed).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from checker.alpha import optimize_alpha
from checker.bounds import Bounds, crown_pre, linear_lower
from checker.float_margin import float32_error
from checker.confirm import confirm
from checker.falsify import local_descent, stack_rows
from checker.io.onnx_graph import Network
from checker.options import VerifyOptions
from checker.spec import Query

__all__ = ["BabOutcome", "branch_and_bound", "row_margins"]

_ASPECT = 16.0       # a box is never split along a dimension 16x thinner (relative) than its widest


@dataclass
class BabOutcome:
    """Result of branch and bound on one query: status in holds/violated/undecided/timeout."""

    status: str
    counterexample: tuple[np.ndarray, np.ndarray] | None = None
    stats: dict = field(default_factory=dict)


# leaf(lo, hi, pending disjunct ids, known bounds of the box[, isolate]) -> ("holds" |
# "violated" | "unknown", (x, y) | None); the known bounds (a one-box :class:`Bounds`) tighten
# the big-M; isolate=False (ReLU-split leaves without binaries) solves in this process
LeafSolver = Callable[[np.ndarray, np.ndarray, list[int], Bounds], tuple[str, object]]


def row_margins(net: Network, bnd, ax: np.ndarray, ay: np.ndarray, safety: float) -> np.ndarray:
    """Margin (B, M) a row's lower bound must exceed: float32 error of A_y N(x) and of A_x x."""
    x_mag = np.maximum(np.abs(bnd.lo), np.abs(bnd.hi))
    ax_err = 2.0 ** -23 * (x_mag @ np.abs(ax).T)
    return safety * (float32_error(net, bnd, ay) + ax_err) + 1e-12


def _refuted(lb: np.ndarray, marg: np.ndarray, owner: np.ndarray, nd: int) -> np.ndarray:
    """(B, nd): is some row of the disjunct above its margin on the whole box?"""
    ok = lb > marg
    return np.stack([ok[:, owner == k].any(axis=1) for k in range(nd)], axis=1)


def _gap(lb, marg, pending, owner, nd):
    """(B,) score of a box: sum over pending disjuncts of min(0, best row's lb - margin)."""
    slack = lb - marg
    tot = np.zeros(len(lb))
    for k in range(nd):
        best = slack[:, owner == k].max(axis=1)
        tot += np.where(pending[:, k], np.minimum(best, 0.0), 0.0)
    return tot


def _candidate_dims(lo, hi, a0, lb, marg, pending, owner, limit):
    """Up to ``limit`` split dimensions per box, by |slope| * width of the worst pending row."""
    n = lo.shape[1]
    if n <= limit:
        return np.broadcast_to(np.arange(n), (len(lo), n))
    gap = np.where(pending[:, owner], lb - marg, np.inf)
    worst = np.argmin(gap, axis=1)
    score = np.abs(a0[np.arange(len(lo)), worst]) * (hi - lo) + 1e-12 * (hi - lo)
    return np.argsort(-score, axis=1)[:, :limit]


def _halves(lo, hi, dims):
    """Children of each box for each candidate dim: lo, hi of shape (B, D, 2, n)."""
    b, d = dims.shape
    mid = 0.5 * (lo[np.arange(b)[:, None], dims] + hi[np.arange(b)[:, None], dims])  # (B, D)
    clo = np.repeat(np.repeat(lo[:, None, None, :], d, 1), 2, 2)
    chi = clo.copy()
    chi[:] = hi[:, None, None, :]
    bi, di = np.meshgrid(np.arange(b), np.arange(d), indexing="ij")
    chi[bi, di, 0, dims] = mid
    clo[bi, di, 1, dims] = mid
    return clo, chi


def _bound(net, lo, hi, ax, ay, b, owner, nd, pend, options, stats, known=None, lb_known=None):
    """CROWN (+ alpha-CROWN on the undecided) bounds; returns lb, a0, margins, pending, bounds.

    known (a :class:`Bounds` per box) / lb_known: bounds valid on a box containing each box
    (its parent), intersected in (its ReLU bounds, and its linear ones concretized on the box).
    """
    stats["boxes"] += len(lo)
    pre_fn, lower_fn = _engine(options)
    bnd = pre_fn(net, lo, hi, None if known is None else known.pre,
                 known_lin=None if known is None else known.lin)
    lb, a0 = lower_fn(net, bnd, ax, ay, -b)
    if lb_known is not None:
        lb = np.maximum(lb, lb_known)
    marg = row_margins(net, bnd, ax, ay, options.float_safety)
    pend = pend & ~_refuted(lb, marg, owner, nd)
    open_ = pend.any(axis=1)
    if options.alpha_steps and open_.any() and not net.has_smooth():
        sel = np.nonzero(open_)[0]
        stats["alpha_boxes"] += len(sel)
        lb_a, a0_a = optimize_alpha(net, bnd.subset(sel), ax, ay, -b, options.alpha_steps,
                                    lb[sel], a0[sel])
        lb[sel], a0[sel] = lb_a, a0_a
        pend[sel] = pend[sel] & ~_refuted(lb_a, marg[sel], owner, nd)
    return lb, a0, marg, pend, bnd


def branch_and_bound(net: Network, query: Query, options: VerifyOptions, deadline: float,
                     leaf: LeafSolver | None = None,
                     hook: Callable[[int], tuple | None] | None = None) -> BabOutcome:
    """Decide one query by input splitting; holds / violated / undecided / timeout.

    hook, if given, is called once per round with the number of boxes bounded so far (it keeps
    its own work budget) and may return a confirmed counterexample, which ends the search as
    'violated'.
    """
    ax, ay, b, owner = stack_rows(query)
    nd = len(query.disjuncts)
    box = np.asarray(query.input_box, dtype=np.float64)
    stats = {"boxes": 0, "max_depth": 0, "leaf_calls": 0, "alpha_boxes": 0,
             "volume_closed": 0.0}
    lo, hi = box[None, :, 0].copy(), box[None, :, 1].copy()
    root_width = np.maximum(hi - lo, 1e-300)
    lb, a0, marg, pend, pre = _bound(net, lo, hi, ax, ay, b, owner, nd,
                                     np.ones((1, nd), bool), options, stats)
    # stack of open boxes whose bounds are known: (lo, hi, a0, lb, marg, pend, depth, pre);
    # each open box is searched for a counterexample once, when it is bounded (so a box
    # waiting deep in the stack has been searched already)
    stack = [(lo, hi, a0, lb, marg, pend, np.zeros(1, np.int64), pre)]
    cex = _try_points(net, query, lo, hi, a0, lb, pend, owner, options.box_pgd_steps)
    if cex is not None:
        return BabOutcome("violated", cex, stats)
    undecided = False
    while stack:
        if time.monotonic() > deadline:
            return BabOutcome("timeout", stats=stats)
        if stats["boxes"] > options.bab_max_boxes:
            return BabOutcome("undecided", stats=stats)
        if hook is not None:
            cex = hook(stats["boxes"])
            if cex is not None:
                return BabOutcome("violated", cex, stats)
        item = stack.pop()
        keep = item[5].any(axis=1)
        stats["volume_closed"] += _volume(item[0][~keep], item[1][~keep], root_width)
        if not keep.any():
            continue
        # the boxes whose bounds leave the widest gap first: where a violation is likeliest
        # (the order changes no box's fate, only which the search meets first)
        idx = np.nonzero(keep)[0]
        idx = idx[np.argsort(_gap(item[3][idx], item[4][idx], item[5][idx], owner, nd),
                             kind="stable")]
        lo, hi, a0, lb, marg, pend, depth = (v[idx] for v in item[:7])
        pre = _take(item[7], idx)
        stats["max_depth"] = max(stats["max_depth"], int(depth.max()))
        # the MILP is fast only with few unstable ReLUs; wider leaves are split further
        deep = (depth >= options.milp_depth) & (_unstable(pre) <= options.milp_max_unstable)
        for i in np.nonzero(deep)[0]:
            status, res = _leaf(leaf, lo[i], hi[i], pend[i], _take(pre, [i]), stats)
            if status == "violated":
                return BabOutcome("violated", res, stats)
            undecided |= status != "holds"
            if status == "holds":
                stats["volume_closed"] += _volume(lo[i:i + 1], hi[i:i + 1], root_width)
            if time.monotonic() > deadline:
                return BabOutcome("timeout", stats=stats)
        sel = ~deep
        if not sel.any():
            continue
        lo, hi, a0, lb, marg, pend, depth = (v[sel] for v in (lo, hi, a0, lb, marg, pend,
                                                                depth))
        pre = _take(pre, sel)
        dims = _candidate_dims(lo, hi, a0, lb, marg, pend, owner, options.split_trials)
        full = _full_scoring(options, depth, stats["boxes"])
        per = max(1, options.bab_batch // (2 * (dims.shape[1] if full.any() else 1)))
        if len(lo) > per:                     # expand at most ``per`` boxes per round
            rest = np.arange(per, len(lo))
            stack.append(tuple(v[per:] for v in (lo, hi, a0, lb, marg, pend, depth))
                         + (_take(pre, rest),))
            head = np.arange(per)
            lo, hi, a0, lb, marg, pend, depth, dims = (v[:per] for v in (lo, hi, a0, lb, marg,
                                                                         pend, depth, dims))
            pre = _take(pre, head)
        full = full[:per]
        for group in (full, ~full):           # shallow boxes: full scoring; deeper: cheap
            if not group.any():
                continue
            children = _expand(net, lo[group], hi[group], lb[group], marg[group], pend[group],
                               depth[group], dims[group], _take(pre, group), ax, ay, b, owner,
                               nd, options, stats, root_width, "full" if group is full else
                               "cheap")
            if children is None:
                continue
            open_ = children[5].any(axis=1)
            if open_.any():
                c_lo, c_hi, c_a0, c_lb, c_pend = (children[i][open_] for i in (0, 1, 2, 3, 5))
                cex = _try_points(net, query, c_lo, c_hi, c_a0, c_lb, c_pend, owner,
                                  options.box_pgd_steps)
                if cex is not None:
                    return BabOutcome("violated", cex, stats)
            stack.append(children)
    return BabOutcome("undecided" if undecided else "holds", stats=stats)


def _engine(options: VerifyOptions):
    """(crown_pre, linear_lower) of the bound engine for options.device: numpy on 'cpu',
    the same bounds in torch (:mod:`checker.torch_bounds`) on 'cuda'."""
    if options.device == "cpu":
        return crown_pre, linear_lower
    from functools import partial

    from checker import torch_bounds as tb

    dev = tb.DEVICE_MAP.get(options.device, options.device)
    return (partial(tb.crown_pre_torch, device=dev), partial(tb.linear_lower_torch, device=dev))


def _full_scoring(options: VerifyOptions, depth: np.ndarray, boxes: int) -> np.ndarray:
    """Per box: score its trial splits with full CROWN (else cheaply)?"""
    if options.split_score == "hybrid":
        # small trees (the linearizenn instances: <= ~1000 boxes) are fastest in full; large
        # ones (the paper's gamma boxes: 10^4 and more) with cheap scoring below the top levels
        return (depth < options.split_full_depth) | (boxes < options.split_full_boxes)
    return np.full(len(depth), options.split_score == "full")


def _volume(lo, hi, root_width) -> float:
    """Sum of the boxes' volumes as a fraction of the query box (progress statistic only)."""
    return float(np.prod(np.where(root_width > 1e-300, (hi - lo) / root_width, 1.0),
                         axis=1).sum())


def _leaf(leaf, lo, hi, pend_row, known, stats):
    """Run the complete leaf solver on one box (or report 'unknown' without one)."""
    if leaf is None:
        return "unknown", None
    stats["leaf_calls"] += 1
    return leaf(lo, hi, [k for k in range(len(pend_row)) if pend_row[k]], known)


def _unstable(pre: Bounds) -> np.ndarray:
    """Unstable ReLUs per box."""
    return sum(np.sum((l < 0.0) & (u > 0.0), axis=1) for l, u in pre.pre.values())


def _take(pre: Bounds, idx) -> Bounds:
    """The bounds of boxes idx (mask or indices)."""
    return pre.subset(idx)


def _expand(net, lo, hi, lb, marg, pend, depth, dims, pre, ax, ay, b, owner, nd, options, stats,
            root_width, mode):
    """Split each box along the candidate dim whose two halves leave the least gap.

    split_score 'full': both halves of every candidate are bounded with full CROWN and the best
    pair is kept. 'cheap': candidates are scored with the parent's ReLU bounds intersected with
    IBP and the parent's lines (no CROWN rows), and only the chosen halves that these cheap
    bounds do not already refute get full bounds. The score only picks the dimension; a box is
    closed only by valid bounds (cheap or full), so soundness does not depend on it. Returns
    the open children (None when every child is closed).
    """
    bsz, d = dims.shape
    n = lo.shape[1]
    clo, chi = _halves(lo, hi, dims)
    rep = np.repeat(np.arange(bsz), 2 * d)            # child -> parent index
    cpend = pend[rep]
    if mode == "full" or d == 1:
        clb, ca0, cmarg, cp, cpre = _bound(net, clo.reshape(-1, n), chi.reshape(-1, n), ax, ay,
                                           b, owner, nd, cpend, options, stats,
                                           _take(pre, rep), lb[rep])
        score = _gap(clb, cmarg, cp, owner, nd).reshape(bsz, d, 2).sum(axis=2)
    else:
        par = _take(pre, rep)
        pre_fn, lower_fn = _engine(options)
        bnd = pre_fn(net, clo.reshape(-1, n), chi.reshape(-1, n), par.pre, tighten=False,
                     known_lin=par.lin)
        slb = np.maximum(lower_fn(net, bnd, ax, ay, -b)[0], lb[rep])
        score = _gap(slb, marg[rep], cpend, owner, nd).reshape(bsz, d, 2).sum(axis=2)
    best = np.argmax(score, axis=1)
    # One-step lookahead is greedy: where no trial closes >= 10 % of the parent's gap, split
    # the candidate that is widest relative to the query box (longest-edge rule). A relative
    # gain alone can go on forever (a gap that shrinks by 10 % per split of one thin dimension
    # converges to a positive limit, seen on a paper cell: p and theta split to 1e-16 while a
    # latent stayed at 1/4), so a dimension is split only while its relative width is at least
    # 1/_ASPECT of the box's widest: every box then shrinks in every dimension, which guarantees
    # convergence.
    parent = 2.0 * _gap(lb, marg, pend, owner, nd)
    stuck = (score.max(axis=1) - parent[:, None].ravel()) < 0.1 * np.abs(parent)
    rel_all = (hi - lo) / root_width
    rel = np.take_along_axis(rel_all, dims, axis=1)
    thin = rel[np.arange(bsz), best] < rel_all.max(axis=1) / _ASPECT
    best = np.where(stuck | thin, np.argmax(rel, axis=1), best)
    pick = ((np.arange(bsz)[:, None] * d + best[:, None]) * 2 + np.arange(2)[None]).ravel()
    if mode != "full" and d > 1:
        clo, chi = clo.reshape(-1, n)[pick], chi.reshape(-1, n)[pick]
        # A kept half that its cheap bound already refutes needs no CROWN rows: the cheap
        # pre-activation bounds are valid (IBP, parent's bounds and lines), so are the lower
        # bound and the float32 margin computed from them.
        cheap = bnd.subset(pick)
        cpend_k = cpend[pick] & ~_refuted(slb[pick], row_margins(net, cheap, ax, ay,
                                                                 options.float_safety),
                                          owner, nd)
        open_ = cpend_k.any(axis=1)
        stats["volume_closed"] += _volume(clo[~open_], chi[~open_], root_width)
        stats["closed_cheap"] = stats.get("closed_cheap", 0) + int((~open_).sum())
        if not open_.any():
            return None
        clo, chi, src = clo[open_], chi[open_], rep[pick][open_]
        clb, ca0, cmarg, cp, cpre = _bound(net, clo, chi, ax, ay, b, owner, nd, cpend_k[open_],
                                           options, stats, _take(pre, src), lb[src])
        return clo, chi, ca0, clb, cmarg, cp, np.repeat(depth + 1, 2)[open_], cpre
    return (clo.reshape(-1, n)[pick], chi.reshape(-1, n)[pick], ca0[pick], clb[pick],
            cmarg[pick], cp[pick], np.repeat(depth + 1, 2), _take(cpre, pick))


def _try_points(net, query, lo, hi, a0, lb, pend, owner, steps: int = 0):
    """Centre and linear-bound minimiser of each box, each followed by ``steps`` steps of
    sign-gradient descent inside its box; an onnxruntime-confirmed violation or None.

    The open boxes are where the bounds still allow a violation, and they shrink around it as
    the search goes on, so a short descent inside each finds narrow violations that whole-box
    PGD misses (ACAS Xu 1_5 property 2: after ~300 boxes, against rounds of 8192 cell-projected
    starts otherwise). It costs a few forward and backward passes per box against the CROWN
    pass that bounded it."""
    rowpend = pend[:, owner]
    worst = np.argmin(np.where(rowpend, lb, np.inf), axis=1)
    slope = a0[np.arange(len(lo)), worst]
    vert = np.where(slope > 0, lo, hi)
    pts, m = local_descent(net, query, np.concatenate([0.5 * (lo + hi), vert]),
                           np.concatenate([lo, lo]), np.concatenate([hi, hi]), steps)
    bad = np.nonzero(m <= 0.0)[0]
    if bad.size == 0:
        return None
    return confirm(net, query, pts[bad[np.argsort(m[bad])][:8]])
