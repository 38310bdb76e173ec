"""One branch-and-bound tree for a block of neighbouring cells (the compiled bounder's path).

Why: on TaxiNet the latent box (1.6 wide in network units) is ~60 times wider than a cell's
states (0.025), so the trees of neighbouring cells split the latents almost the same way. One
tree over a block of cells (2 x 2 by default) shares those splits, and CROWN's bound is
*linear* in the input, so a leaf that spans several cells still gives each cell its own bound:
the leaf's line minimised over the part of the leaf inside that cell. Measured on AllInOne.onnx
(BENCHMARKS.md, "control bounds"): 2 x 2 block trees at 400 boxes per cell and side are
tighter than per-cell trees at 2000 in about a seventh of the time.

What is computed, per side (``sign`` = +1 for the maximum of φ, -1 for the minimum, i.e. the
maximum of -φ), for every cell K: an upper bound of max sign·φ over K × latents.

* Leaves are input boxes of the block's tree; each leaf L carries a linear lower bound
  ``a·x + c <= -sign·φ(x)`` valid on L (exact network; :func:`checker.crown_jit.
  bound_rows_known`) and its float32 margin m (valid on L, see ``KnownBounds``). For each cell
  K whose box overlaps L with positive volume, ``ub(L, K) = -(c + min over L∩K of a·x) + m``
  bounds sign·φ (float32 inference or exact) on L ∩ K; it is also capped by the parent's
  ``ub(parent, K)``, valid on parent ∩ K ⊇ L ∩ K.
* Coverage: the leaves tile the block box, which contains every cell box; a point of K lies in
  a leaf that meets K's interior, i.e. overlaps K with positive volume (cells are closed boxes,
  so the argument goes through closures). Hence ``max(best_K, max_L ub(L, K))`` over the kept
  and settled pairs bounds max over K, where a pair with ``ub <= best_K`` (a network value at
  a point of K) is dropped: nothing in it exceeds a value the network takes in K.
* Best-first: each round every block bisects its leaves with the largest gap ``ub - best``
  over their cells (``per_round`` per cell and side of the block); a pair with gap <= tol is
  settled (best only rises, so it stays settled); a leaf with no open pair leaves the tree.
* ``best_K`` is raised by the network at the midpoint of each split leaf's part in K.

Soundness never depends on ``best`` (it is only a threshold under which a pair is already
covered by ``best`` itself) nor on the split order; it rests on the coverage argument and on
each ``ub(L, K)`` being valid, i.e. on the bounder (CROWN in float64 plus the rigorous float32
margin times 4, which also covers the float64 rounding of the concretization here).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["Blocks", "KnownBounds", "Leaves", "make_blocks", "block_order", "block_bab",
           "latent_grid", "replace_leaves", "top_per_owner"]

_REUSE_OF_GAP = 0.05    # see KnownBounds: a margin this small next to the gap is reused
_GRID_MAX = 16          # cuts per latent dimension of a block's first grid (latent_grid)

Evaluator = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class KnownBounds:
    """What a bounder may pass from a box to its halves (the compiled bounder does).

    ``pre_l`` / ``pre_u`` (B, n_relu, float32): valid pre-activation bounds of every ReLU on the
    box (intersected into the halves' IBP: a neuron stable in the parent needs no CROWN pass in
    the child). ``margin`` (B,): the float32 margin [deg] (already times the safety factor)
    valid on the box; a half whose parent's margin is <= ``reuse_margin_below`` (a number, or
    one per box) reuses it instead of computing its own. Both are sound because a bound valid
    on a box is valid on every part of it; the reused margin is looser than the half's own by
    at most itself. :func:`block_bab` reuses below max(0.1 x tolerance, 5 % of the parent's
    gap above the best value): where the margin is that small next to the gap, it does not
    decide the bound (on 32 AllInOne cells: 16 % less time, mean width +0.6 %).
    """

    pre_l: np.ndarray
    pre_u: np.ndarray
    margin: np.ndarray
    reuse_margin_below: float | np.ndarray

    @staticmethod
    def root(n_boxes: int, n_relu: int, reuse_margin_below: float) -> "KnownBounds":
        """Nothing known (the cell's own box)."""
        return KnownBounds(np.full((n_boxes, n_relu), -np.inf, np.float32),
                           np.full((n_boxes, n_relu), np.inf, np.float32),
                           np.full(n_boxes, np.nan), reuse_margin_below)


class _KnownPool:
    """The open leaves' :class:`KnownBounds`, one slot per leaf, in float32 rounded outward.

    Slots (not a per-round concatenation) because these rows are ~10^3 times the size of a
    leaf's box: rebuilding them every round cost more than the bounds it saved. float32 (the
    bounder rounds them outward) halves the memory. The kernel reads a half's known bounds
    from its parent's row and writes the half's own into a fresh row (``bounder.both_rows``,
    :func:`_bound_into`), so no row is copied: on 500 AllInOne cells 9 % less CPU than
    gathering the parents' rows and storing the kernel's output, with the same bounds. A
    parent's row is released only after both halves are bounded (the kernel refuses to
    write a row it reads)."""

    def __init__(self, n_relu: int, reuse_margin_below: float, capacity: int = 0) -> None:
        self.pre_l = np.empty((capacity + 1, n_relu), dtype=np.float32)
        self.pre_u = np.empty((capacity + 1, n_relu), dtype=np.float32)
        self.margin = np.empty(capacity + 1)
        self.reuse = reuse_margin_below
        # the last row knows nothing (-inf / +inf, no margin): what a root box reads
        self.unknown = capacity
        self.pre_l[capacity], self.pre_u[capacity], self.margin[capacity] = -np.inf, np.inf, np.nan
        self.free = np.arange(capacity)

    def get(self, slots: np.ndarray) -> KnownBounds:
        return KnownBounds(self.pre_l[slots], self.pre_u[slots], self.margin[slots],
                           self.reuse)

    def put(self, kb: KnownBounds, slots: np.ndarray | None = None) -> np.ndarray:
        """Store kb's rows (in ``slots`` if given, else in fresh ones); returns the slots."""
        if slots is None:
            slots = self.alloc(kb.pre_l.shape[0])
        self.pre_l[slots] = kb.pre_l       # float32, rounded outward by the bounder
        self.pre_u[slots] = kb.pre_u
        self.margin[slots] = kb.margin
        return slots

    def release(self, slots: np.ndarray) -> None:
        # released slots first: their pages are already touched, fresh ones page-fault
        self.free = np.concatenate([slots, self.free])

    def alloc(self, k: int) -> np.ndarray:
        """``k`` free slots (released ones first), growing the pool if needed; their rows
        are to be written (:func:`_bound_into` writes them in place)."""
        if self.free.size < k:
            cap = self.margin.size
            grow = max(k - self.free.size, cap)
            self.pre_l = np.concatenate([self.pre_l, np.empty((grow, self.pre_l.shape[1]),
                                                              dtype=np.float32)])
            self.pre_u = np.concatenate([self.pre_u, np.empty((grow, self.pre_u.shape[1]),
                                                              dtype=np.float32)])
            self.margin = np.concatenate([self.margin, np.empty(grow)])
            self.free = np.concatenate([self.free, np.arange(cap, cap + grow)])
        out, self.free = self.free[:k], self.free[k:]
        return out


@dataclass(frozen=True)
class Leaves:
    """A block tree's final leaves: they tile every block box (a split leaf is replaced by its
    two halves, and a leaf leaves the tree unsplit). ``owner`` (L,) block, ``lo``/``hi``
    (L, n_in) the leaf box, ``lin`` (L, 2, n_in + 1) its CROWN lines (row 0: a·x + c <= -φ,
    row 1: a·x + c <= φ on the leaf, exact network), ``margin`` (L,) the float32 margin valid
    on the leaf (already times the safety factor)."""

    owner: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    lin: np.ndarray
    margin: np.ndarray


@dataclass(frozen=True)
class Blocks:
    """Cells grouped into blocks: ``members`` (nb, S) indices into the cell list (-1 = none),
    ``cell_boxes`` (n_cells, n_in, 2) network-input boxes, ``roots`` (nb, n_in, 2) the box of
    each block (the hull of its cells' boxes, so it contains each of them exactly)."""

    members: np.ndarray
    cell_boxes: np.ndarray
    roots: np.ndarray

    @property
    def sizes(self) -> np.ndarray:
        return np.sum(self.members >= 0, axis=1)


def make_blocks(multi_index: np.ndarray, cell_boxes: np.ndarray, side: int) -> Blocks:
    """Group cells (multi-indices (N, n_s)) into aligned blocks of ``side`` cells per state.

    A block is formed only where all side^n_s of its cells are asked for (so its hull is the
    union of its cells); every other cell is a block of its own."""
    n = multi_index.shape[0]
    whole, rest = _aligned_groups([tuple(int(v) for v in idx) for idx in multi_index], side)
    groups = whole + [[m] for m in rest]
    width = max(len(g) for g in groups) if groups else 1
    table = np.full((len(groups), width), -1, dtype=int)
    for b, g in enumerate(groups):
        table[b, :len(g)] = g
    safe = np.where(table >= 0, table, table.max(initial=0))
    used = (table >= 0)[:, :, None]
    roots = np.stack([np.where(used, cell_boxes[safe][..., 0], np.inf).min(1),
                      np.where(used, cell_boxes[safe][..., 1], -np.inf).max(1)],
                     axis=-1) if n else np.zeros((0, cell_boxes.shape[1], 2))
    return Blocks(table, cell_boxes, roots)


def block_order(cells: list[int], grid, side: int) -> list[int]:
    """``cells`` reordered block by block (aligned blocks of ``side`` cells per state), so
    that consecutive chunks of a multiple of side^n_s cells keep whole blocks together."""
    if side <= 1 or not cells:
        return list(cells)
    whole, rest = _aligned_groups([grid.index_of(int(k)) for k in cells], side)
    # complete blocks first, so a few stray cells cannot shift a block across a chunk edge
    return [k for g in whole for k in sorted(int(cells[i]) for i in g)] + \
        sorted(int(cells[i]) for i in rest)


def _aligned_groups(indices: list[tuple], side: int) -> tuple[list[list[int]], list[int]]:
    """Positions in ``indices`` (multi-indices) grouped by aligned block of ``side`` cells per
    state: (the complete blocks, in block order, each in position order; the other positions,
    in order). side 1 makes no blocks."""
    if side <= 1 or not indices:
        return [], list(range(len(indices)))
    keys: dict[tuple, list[int]] = {}
    for i, idx in enumerate(indices):
        keys.setdefault(tuple(v // side for v in idx), []).append(i)
    full = side ** len(indices[0])
    whole = [g for _, g in sorted(keys.items()) if len(g) == full]
    rest = sorted(i for g in keys.values() if len(g) != full for i in g)
    return whole, rest


def _overlap(lo: np.ndarray, hi: np.ndarray, cb: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                      np.ndarray]:
    """Leaf ∩ cell boxes: lo, hi (L, S, n) and the positive-volume mask (L, S)."""
    i_lo = np.maximum(lo[:, None, :], cb[..., 0])
    i_hi = np.minimum(hi[:, None, :], cb[..., 1])
    return i_lo, i_hi, np.all(i_hi > i_lo, axis=2)


def _pair_bounds(lin: np.ndarray, margin: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 owner: np.ndarray, blocks: Blocks) -> np.ndarray:
    """ub(L, K) (L, S) for each leaf and each cell slot of its block (-inf: no overlap)."""
    members = blocks.members[owner]                                   # (L, S)
    cb = blocks.cell_boxes[np.where(members >= 0, members, 0)]        # (L, S, n, 2)
    i_lo, i_hi, ov = _overlap(lo, hi, cb)
    ov &= members >= 0
    a, c = lin[:, None, :-1], lin[:, None, -1]
    low = c + np.sum(np.minimum(a * i_lo, a * i_hi), axis=2)          # min of the line on L∩K
    return np.where(ov, -low + margin[:, None], -np.inf)


def replace_leaves(pick: np.ndarray, leaves: tuple, children: tuple) -> list[np.ndarray]:
    """Each leaf array with its ``pick`` rows removed and the children's rows appended."""
    rest = np.ones(leaves[0].shape[0], dtype=bool)
    rest[pick] = False
    return [np.concatenate([a[rest], c]) for a, c in zip(leaves, children)]


def top_per_owner(owner: np.ndarray, key: np.ndarray, quota: np.ndarray) -> np.ndarray:
    """Indices of the ``quota[owner]`` largest ``key`` entries of each owner."""
    order = np.lexsort((-key, owner))
    sorted_owner = owner[order]
    first = np.r_[True, sorted_owner[1:] != sorted_owner[:-1]]
    start = np.maximum.accumulate(np.where(first, np.arange(order.size), 0))
    rank = np.arange(order.size) - start
    return order[rank < quota[sorted_owner]]


def latent_grid(roots: np.ndarray, n_latent: int, side: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each root box (nb, n_in, 2) cut into side[b]^n_latent equal boxes along its first
    n_latent (latent) dimensions: (lo, hi, owner). The cuts are computed once per edge and
    shared by both neighbours, and the last edge is the root's own, so the boxes tile it."""
    los, his, owners = [], [], []
    for b in range(roots.shape[0]):
        p = int(side[b]) if n_latent else 1
        edges = [np.r_[roots[b, d, 0] + (roots[b, d, 1] - roots[b, d, 0]) * np.arange(p) / p,
                       roots[b, d, 1]] for d in range(n_latent)]
        for cut in itertools.product(range(p), repeat=n_latent):
            lo, hi = roots[b, :, 0].copy(), roots[b, :, 1].copy()
            for d, i in enumerate(cut):
                lo[d], hi[d] = edges[d][i], edges[d][i + 1]
            los.append(lo)
            his.append(hi)
            owners.append(b)
    n_in = roots.shape[1]
    return (np.array(los).reshape(-1, n_in), np.array(his).reshape(-1, n_in),
            np.array(owners, dtype=int))


def _grid_side(budget: np.ndarray, n_latent: int) -> np.ndarray:
    """Cuts per latent dimension of each block's first grid: the most (up to 16) whose
    side^n_latent boxes take at most a seventh of the block's budget (at the defaults 16 x 16
    of a 2 x 2 block's 2 x 4 x 250 boxes, 8 x 8 of a lone cell's 2 x 250).

    Why a grid first: the top of a best-first tree is its dearest part (a box over the whole
    latent range has hundreds of unstable neurons) and its least useful (every such box is
    split anyway). On 32 AllInOne cells at 400 boxes per cell and side, a 16 x 16 start cut
    the mean width from 2.57 to 1.95 deg in 17 % less time (BENCHMARKS.md, control bounds)."""
    if n_latent == 0:
        return np.ones(budget.size, dtype=int)
    side = np.floor((budget / 7.0) ** (1.0 / n_latent) + 1e-9).astype(int)
    return np.clip(side, 1, _GRID_MAX)


def block_bab(bounder, evaluate: Evaluator, blocks: Blocks, best_hi: np.ndarray,
              best_lo: np.ndarray, tol: float, max_boxes_per_cell: int, stuck_splits: int,
              batch: int, split_dims, bisect, reuse_margin_below: float, n_latent: int = 0,
              per_round: int = 16, stuck_ratio: float = 0.9, alpha_leaves: int = 0,
              alpha_steps: int = 0, line_split: bool = False) -> tuple:
    """Both sides of every cell's control interval from one tree per block (module docstring).

    Each box is bounded once for both sides (one kernel call, two output rows: the
    intermediate bounds, most of the work, are shared). A leaf's pairs are (side, cell): the
    columns 0..S-1 bound max φ on the block's cells, S..2S-1 bound max -φ. ``best_hi`` /
    ``best_lo`` (n_cells,): φ seen at points of each cell (largest / smallest; raised / lowered
    here). A block of S cells gets ``2 S max_boxes_per_cell`` boxes (what two one-sided
    trees of ``max_boxes_per_cell`` per cell would get). ``split_dims`` / ``bisect`` are
    control_bounds' branching rule and bisection. Returns (lo, hi, best_lo, best_hi,
    converged, boxes bounded, :class:`Leaves`): the last item is the tree's final tiling of
    every block box, each leaf with its two CROWN lines and float32 margin (what
    :mod:`reach.engine.bounds.cell_lines` turns into per-cell linear bounds)."""
    nb, n_cells = blocks.members.shape[0], best_hi.size
    best = np.concatenate([best_hi, -best_lo])          # sign·φ per (side, cell)
    settled = np.full(best.size, -np.inf)
    budget = 2 * blocks.sizes * max_boxes_per_cell
    # every box ever bounded fits: no growth (np.empty pages are only touched when written)
    pool = _KnownPool(bounder.n_relu, reuse_margin_below, capacity=int(budget.sum()) + 2 * nb)
    root_width = blocks.roots[:, :, 1] - blocks.roots[:, :, 0]
    lo, hi, owner = latent_grid(blocks.roots, n_latent, _grid_side(budget, n_latent))
    slot = pool.alloc(owner.size)
    mg, lin = _bound_into(bounder, lo, hi, pool, np.full(owner.size, pool.unknown),
                          reuse_margin_below, slot, batch)
    ubc = _both_pairs(lin, mg, lo, hi, owner, blocks)
    done: list[tuple] = []      # leaves that left the tree: (owner, lo, hi, lin, margin)
    stuck = np.zeros(owner.size, dtype=int)
    used = np.bincount(owner, minlength=nb)
    total = owner.size
    members = np.concatenate([blocks.members, blocks.members], axis=1)         # (nb, 2S)
    col = np.where(members >= 0, members, 0) + np.r_[np.zeros(blocks.members.shape[1], int),
                                                     np.full(blocks.members.shape[1], n_cells)]

    def pair_best(own: np.ndarray) -> np.ndarray:
        return np.where(members[own] >= 0, best[col[own]], np.inf)
    while True:
        gap = ubc - pair_best(owner)                                  # -inf: no pair
        open_leaf = np.any(gap > tol, axis=1)
        _settle(settled, col[owner[~open_leaf]], ubc[~open_leaf], gap[~open_leaf])
        pool.release(slot[~open_leaf])
        out = ~open_leaf
        done.append((owner[out], lo[out], hi[out], lin[out], mg[out]))
        keep = open_leaf
        owner, lo, hi, ubc, stuck, slot, lin, mg = (owner[keep], lo[keep], hi[keep], ubc[keep],
                                                    stuck[keep], slot[keep], lin[keep],
                                                    mg[keep])
        gap = gap[keep]
        score = gap.max(axis=1) if gap.size else np.zeros(0)
        quota = np.minimum(2 * per_round * blocks.sizes, (budget - used) // 2)
        pick = top_per_owner(owner, score, np.maximum(quota, 0))
        if not pick.size:
            break
        p_owner, p_lo, p_hi = owner[pick], lo[pick], hi[pick]
        if line_split:
            dim = _line_split_dims(lin[pick], p_lo, p_hi, root_width[p_owner],
                                   stuck[pick] >= stuck_splits)
        else:
            _, dim = split_dims(evaluate, p_lo, p_hi, 1.0, root_width[p_owner],
                                stuck[pick] >= stuck_splits)
        _raise_best(best, n_cells, evaluate, p_lo, p_hi, p_owner, blocks)
        c_lo, c_hi = bisect(p_lo, p_hi, dim)
        c_owner = np.concatenate([p_owner, p_owner])
        # each half reads its parent's row and writes a fresh one (the parents' rows are
        # freed after both halves are bounded); a half reuses its parent's float32 margin
        # when it is small next to the parent's gap (<= 5 %, or below the fixed floor): then
        # it is not what decides the bound
        c_slot = pool.alloc(2 * pick.size)
        c_margin, c_lin = _bound_into(bounder, c_lo, c_hi, pool, np.tile(slot[pick], 2),
                                      np.maximum(reuse_margin_below,
                                                 _REUSE_OF_GAP * np.tile(score[pick], 2)),
                                      c_slot, batch)
        pool.release(slot[pick])
        c_ubc = np.minimum(_both_pairs(c_lin, c_margin, c_lo, c_hi, c_owner, blocks),
                           np.tile(ubc[pick], (2, 1)))
        no_help = (c_ubc - pair_best(c_owner)).max(axis=1) > stuck_ratio * np.tile(score[pick],
                                                                                   2)
        c_stuck = np.where(no_help, np.tile(stuck[pick], 2) + 1, 0)
        np.add.at(used, c_owner, 1)
        total += c_owner.size
        owner, lo, hi, ubc, stuck, slot, lin, mg = replace_leaves(
            pick, (owner, lo, hi, ubc, stuck, slot, lin, mg),
            (c_owner, c_lo, c_hi, c_ubc, c_stuck, c_slot, c_lin, c_margin))
    if alpha_leaves > 0 and alpha_steps > 0 and owner.size:
        # the leaves' known bounds are read from the pool as they are refined (a copy of every
        # open leaf's rows first is tens of MB of temporaries; the same rows either way)
        ubc, lin = _alpha_refine(bounder, blocks, owner, lo, hi, ubc, lin, mg,
                                 lambda rows, slot=slot: pool.get(slot[rows]), pair_best,
                                 alpha_leaves * 2 * blocks.sizes, alpha_steps,
                                 2 * per_round * blocks.sizes, batch)
    _settle(settled, col[owner], ubc, ubc - pair_best(owner))
    done.append((owner, lo, hi, lin, mg))
    bound = np.maximum(best, settled)
    conv = bound <= best + tol
    leaves = Leaves(*(np.concatenate([d[i] for d in done]) for i in range(5)))
    return (-bound[n_cells:], bound[:n_cells], -best[n_cells:], best[:n_cells],
            conv[:n_cells] & conv[n_cells:], total, leaves)


def _line_split_dims(lin: np.ndarray, lo: np.ndarray, hi: np.ndarray, root_width: np.ndarray,
                     stuck: np.ndarray) -> np.ndarray:
    """control_bounds' branching rule with the leaf's own CROWN lines for the gradient.

    The slopes of a leaf's two lines (below -φ and below φ) are a linear fit of how φ moves
    across the leaf, so their mean |slope| x width ranks the dimensions as the midpoint
    gradient does, without the 1 + n_in network evaluations per split; a ``stuck`` leaf
    takes the dimension widest relative to its block's box among those the lines move
    along. Only the choice of dimension: soundness does not depend on it."""
    slope = 0.5 * (np.abs(lin[:, 0, :-1]) + np.abs(lin[:, 1, :-1]))
    w = hi - lo
    dim = np.argmax(slope * w + 1e-12 * w, axis=1)
    rel = np.where(root_width > 0, w / np.where(root_width > 0, root_width, 1.0), 0.0)
    moving = slope > 0
    rel_moving = np.where(moving.any(axis=1, keepdims=True), np.where(moving, rel, -1.0), rel)
    return np.where(stuck, np.argmax(rel_moving, axis=1), dim)


def _alpha_refine(bounder, blocks: Blocks, owner, lo, hi, ubc, lin, mg,
                  known: Callable[[np.ndarray], KnownBounds], pair_best,
                  quota_total: np.ndarray, steps: int, per_round: np.ndarray,
                  batch: int) -> tuple[np.ndarray, np.ndarray]:
    """The open leaves' pair bounds and lines after alpha-CROWN on the worst of them
    (``known(rows)``: the :class:`KnownBounds` of those open leaves).

    Best-first like the tree: each round every block re-bounds its not yet refined leaves of
    largest gap (``per_round`` per block, ``quota_total`` in all) with ``bounder.refine``
    (the leaf's own pre-activation bounds fixed, the lower slopes optimised), so the leaves
    that decide a cell's bound go first; of a leaf only the sides whose gap is at least half
    its largest (one output row each: the cost of a step is per row). Sound: each refined
    line is a valid lower bound on the leaf (checker.crown_jit.alpha), the leaf's float32 margin
    is valid on it whatever the line, and a pair keeps the smaller of its old and new bound
    (both valid); a row's line is replaced only where the new one's minimum over the leaf is
    higher."""
    ubc, lin = ubc.copy(), lin.copy()
    done = np.zeros(owner.size, dtype=bool)
    left = quota_total.astype(int).copy()
    while True:
        gap = (ubc - pair_best(owner)).max(axis=1)
        score = np.where(done | ~(gap > 0), -np.inf, gap)
        quota = np.minimum(per_round, left)
        pick = top_per_owner(owner, score, np.maximum(quota, 0))
        pick = pick[np.isfinite(score[pick])]
        if not pick.size:
            return ubc, lin
        n_s = ubc.shape[1] // 2
        side_gap = np.stack([(ubc[pick] - pair_best(owner[pick]))[:, q * n_s:(q + 1) * n_s]
                             .max(axis=1) for q in (0, 1)], axis=1)              # (P, 2)
        new = lin[pick].copy()
        for q in (0, 1):
            rows = np.flatnonzero(side_gap[:, q] >= 0.5 * score[pick])
            for s in range(0, rows.size, batch):
                r = rows[s:s + batch]
                new[r, q] = bounder.refine(lo[pick[r]], hi[pick[r]], known(pick[r]),
                                           steps, q)[:, 0]
        better = _line_min(new, lo[pick], hi[pick]) > _line_min(lin[pick], lo[pick], hi[pick])
        lin[pick] = np.where(better[:, :, None], new, lin[pick])
        ubc[pick] = np.minimum(ubc[pick], _both_pairs(lin[pick], mg[pick], lo[pick], hi[pick],
                                                      owner[pick], blocks))
        done[pick] = True
        np.subtract.at(left, owner[pick], 1)


def _line_min(lin: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(L, 2) minimum of each leaf's two lines over the leaf box."""
    a, c = lin[..., :-1], lin[..., -1]
    return c + np.sum(np.minimum(a * lo[:, None, :], a * hi[:, None, :]), axis=2)


def _both_pairs(lin: np.ndarray, margin: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                owner: np.ndarray, blocks: Blocks) -> np.ndarray:
    """(L, 2S): :func:`_pair_bounds` of the max side (line 0), then of the min side (line 1)."""
    return np.concatenate([_pair_bounds(lin[:, 0], margin, lo, hi, owner, blocks),
                           _pair_bounds(lin[:, 1], margin, lo, hi, owner, blocks)], axis=1)


def _settle(settled: np.ndarray, cells: np.ndarray, ubc: np.ndarray, gap: np.ndarray) -> None:
    """settled[K] = max(settled[K], ub) over the pairs above their cell's best."""
    take = gap > 0
    np.maximum.at(settled, cells[take], ubc[take])


def _raise_best(best: np.ndarray, n_cells: int, evaluate: Evaluator, lo: np.ndarray,
                hi: np.ndarray, owner: np.ndarray, blocks: Blocks) -> None:
    """best[K] (max side) and best[n_cells + K] (min side, -φ) from φ at the midpoint of each
    leaf's part in K."""
    members = blocks.members[owner]
    cb = blocks.cell_boxes[np.where(members >= 0, members, 0)]
    i_lo, i_hi, ov = _overlap(lo, hi, cb)
    ov &= members >= 0
    pts = 0.5 * (i_lo + i_hi)[ov]
    if pts.size:
        y = np.asarray(evaluate(pts), dtype=float).reshape(-1)
        np.maximum.at(best, members[ov], y)
        np.maximum.at(best, n_cells + members[ov], -y)


def _bound_into(bounder, lo: np.ndarray, hi: np.ndarray, pool: _KnownPool,
                known_slots: np.ndarray, reuse: float | np.ndarray, out_slots: np.ndarray,
                batch: int) -> tuple[np.ndarray, np.ndarray]:
    """``bounder.both_rows`` in batches on the pool's rows: box i reads slot
    ``known_slots[i]`` (its parent's, or the pool's unknown row) and writes its own
    pre-activation bounds into ``out_slots[i]`` and its margin into the pool; returns
    (margin (B,), lin (B, 2, n_in + 1)). The caller gives fresh ``out_slots``, so no row
    written is one read."""
    margins, lins = [], []
    for s in range(0, lo.shape[0], batch):
        sl = slice(s, s + batch)
        k_sl = known_slots[sl]
        mg, lin = bounder.both_rows(lo[sl], hi[sl], pool.pre_l, pool.pre_u, k_sl,
                                    pool.margin[k_sl], reuse[sl] if np.ndim(reuse) else reuse,
                                    out_slots[sl])
        pool.margin[out_slots[sl]] = mg
        margins.append(mg)
        lins.append(lin)
    if not margins:
        return np.zeros(0), np.zeros((0, 2, lo.shape[1] + 1))
    return np.concatenate(margins), np.concatenate(lins)
