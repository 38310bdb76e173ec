"""Sound per-cell *linear* control bounds: φ between two lines in the state over cell × latents.

The constant bounds [φ_lo(c), φ_hi(c)] of :mod:`reach.engine.bounds.control_bounds` forget how φ
moves with the state inside a cell; a U over γ built from them (``bounded_u``) then pays the
cell's whole φ range on top of the model's slope. The block trees of
:mod:`reach.engine.bounds.block_bab` already hold more: every leaf L carries CROWN lines valid on
L. This module turns a tree's final leaves into, per cell c, two lines in the state s,

    lower(s) = α·s + β  <=  φ(s, z)  <=  α'·s + β' = upper(s)    for s in box(c), every latent z,

stored as ``{"lower": [α_1, ..., α_n, β], "upper": [α'_1, ..., α'_n, β']}`` (state units: deg
per state unit, deg), valid on box(c) × the latent box, for the exact network and for float32
inference.

Why it is sound (lower side; the upper one is the lower line of -φ, negated):

1. Each leaf L gives ``a·x + c <= φ(x)`` on L for the exact network (CROWN,
   :func:`checker.crown_jit.bound_rows_known`), and ``m`` (the leaf's float32 margin, already
   times the safety factor 4) bounds |float32 inference − exact| on L, covering also the
   float64 rounding of CROWN's concretization; so φ >= a·x + c − m for both.
2. A *piece* is L ∩ input_box(c) with positive volume. On it, the latent part of the line is
   at least its minimum over the piece's latent interval (corner logic: min(a_i lo_i, a_i hi_i)
   per latent), so φ >= g·x_s + h on the piece, x_s the network's state inputs, h = c +
   Σ_latent min(a_i lo_i, a_i hi_i) − m.
3. The leaves tile each block box, which contains input_box(c) exactly, so the pieces of c
   cover input_box(c) (cells are closed boxes; a point of c lies in a leaf meeting c's
   interior, the argument of ``block_bab``). For *any* slope α, with β = min over the pieces
   of min over the piece box of (g − α)·x_s + h (corner logic again), α·x_s + β <= g·x_s + h
   <= φ on every piece, hence on all of input_box(c). The slope only decides how tight the
   line is: it is chosen to maximise the line's mean over the cell (its value at the cell's
   centre; a concave function of α, climbed by compass search). Soundness never depends on it.
4. State units: x_s = s / scale, so the line is (α / scale)·s + β. β is moved outward by
   ``_pad``: 1e-9 deg + 1e-12 of the magnitudes involved, which covers the float64 rounding of
   the few operations above (each below 1e-15 relative) and of the division α / scale, plus
   Σ |α_i| · max|x_i| · 2^-23, which covers the network reading its state inputs as float32
   (|fl32(x) − x| <= 2^-24 |x|): the line then also bounds φ at the rounded input.

A line and the cell's constant bounds are both valid, so their pointwise max (lower side) is
too; ``bounded_u`` uses both, and a U from lines is never wider than one from constants.

Glossary: piece = leaf ∩ cell box; x_s = state part of the network input; lines array (2, N,
n_s + 1): row 0 lower bound of φ, row 1 lower bound of -φ (i.e. -upper), in network units.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from reach.engine.bounds.block_bab import Blocks, Leaves
from reach.base.cells import cell_number

__all__ = ["CellLines", "cell_lines_from_leaves", "line_pair", "lines_from_store",
           "tighter_lines"]

_F32_INPUT = 2.0 ** -23      # > the relative rounding of a float32 network input (2^-24)
_SEARCH_ROUNDS = 8           # compass-search rounds of the slope fit (tightness only; on 32
#                              AllInOne cells 8.6 ms per cell, 24 rounds: 23 ms and 0.3 % tighter)


@dataclass(frozen=True)
class CellLines:
    """Sound lines per cell, state units: ``lower``/``upper`` (N, n_s + 1) = (α..., β) with
    lower(s) <= φ(s, z) <= upper(s) on box(cell) × latents (module docstring)."""

    cells: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def cell_dict(self, i: int) -> dict:
        """The JSON-able record of the i-th cell (what a cell model stores)."""
        return {"lower": [float(v) for v in self.lower[i]],
                "upper": [float(v) for v in self.upper[i]]}

    def as_map(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """cell -> (lower, upper), the form ``bounded_u`` takes."""
        return {int(k): (self.lower[i], self.upper[i]) for i, k in enumerate(self.cells)}


def line_pair(record: Mapping) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) arrays of a stored ``{"lower": [...], "upper": [...]}`` record."""
    lo = np.asarray(record["lower"], dtype=float)
    hi = np.asarray(record["upper"], dtype=float)
    # finite slopes; an offset may be infinite (a vacuous but valid line: the float32 margin
    # of a leaf can overflow), never NaN, and never on the inner side
    if lo.shape != hi.shape or lo.ndim != 1 or lo.size < 2 or not (
            np.all(np.isfinite(lo[:-1])) and np.all(np.isfinite(hi[:-1])) and
            lo[-1] < np.inf and hi[-1] > -np.inf):
        raise ValueError(f"a cell-lines record needs two lists of equal length with finite "
                         f"slopes and outward offsets, got {record!r}")
    return lo, hi


def lines_from_store(models: Sequence[Mapping], key: str = "control_lines"
                     ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """cell -> (lower, upper) from stored cell models (``id`` = "cell_K") that carry ``key``."""
    return {cell_number(m["id"]): line_pair(m[key]) for m in models
            if m.get(key) is not None}


def tighter_lines(maps: Sequence[Mapping[int, tuple[np.ndarray, np.ndarray]]],
                  centres: Mapping[int, np.ndarray]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Per cell, of the line pairs several bounds runs give (e.g. a refined run beside the
    first), the one with the smaller upper − lower at the cell's centre (``centres``: cell ->
    state point). Each pair is sound on its own, so choosing one is; the choice is tightness
    only. Cells in any map are kept."""
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for lines in maps:
        for k, (lo, hi) in lines.items():
            c = np.asarray(centres[k], dtype=float)
            gap = float(hi[:-1] @ c + hi[-1] - lo[:-1] @ c - lo[-1])
            if k not in out or gap < float(out[k][1][:-1] @ c + out[k][1][-1] -
                                           out[k][0][:-1] @ c - out[k][0][-1]):
                out[k] = (np.asarray(lo, dtype=float), np.asarray(hi, dtype=float))
    return out


def _pieces(leaves: Leaves, blocks: Blocks, n_latent: int):
    """Every (leaf, cell) overlap of positive volume, sorted by cell: (cell (P,), state box lo,
    hi (P, n_s), g (2, P, n_s), h (2, P)) with φ >= g[0]·x_s + h[0] and -φ >= g[1]·x_s + h[1]
    on the piece (module docstring, steps 1-2)."""
    members = blocks.members[leaves.owner]                                 # (L, S)
    cb = blocks.cell_boxes[np.where(members >= 0, members, 0)]             # (L, S, n, 2)
    i_lo = np.maximum(leaves.lo[:, None, :], cb[..., 0])
    i_hi = np.minimum(leaves.hi[:, None, :], cb[..., 1])
    ov = np.all(i_hi > i_lo, axis=2) & (members >= 0)
    leaf, slot = np.nonzero(ov)
    cell = members[leaf, slot]
    order = np.argsort(cell, kind="stable")
    leaf, cell = leaf[order], cell[order]
    p_lo, p_hi = i_lo[leaf, slot[order]], i_hi[leaf, slot[order]]          # (P, n_in)
    gs, hs = [], []
    for row in (1, 0):                 # row 1: a·x + c <= φ; row 0: a·x + c <= -φ
        a, c = leaves.lin[leaf, row, :-1], leaves.lin[leaf, row, -1]
        z = np.minimum(a[:, :n_latent] * p_lo[:, :n_latent],
                       a[:, :n_latent] * p_hi[:, :n_latent]).sum(axis=1)
        gs.append(a[:, n_latent:])
        hs.append(c + z - leaves.margin[leaf])
    return (cell, p_lo[:, n_latent:], p_hi[:, n_latent:], np.stack(gs), np.stack(hs))


def _offsets(alpha: np.ndarray, cell: np.ndarray, starts: np.ndarray, lo: np.ndarray,
             hi: np.ndarray, g: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """β(α) per cell (min over its pieces of min over the piece of (g − α)·x + h) and the
    magnitude of the terms (for the rounding pad); alpha (N, n_s)."""
    d = g - alpha[cell]
    mag = np.abs(h) + (np.abs(d) * np.maximum(np.abs(lo), np.abs(hi))).sum(axis=1)
    return _beta(d, starts, lo, hi, h), np.maximum.reduceat(mag, starts)


def _beta(d: np.ndarray, starts: np.ndarray, lo: np.ndarray, hi: np.ndarray,
          h: np.ndarray) -> np.ndarray:
    """β of :func:`_offsets` alone, from d = g − α per piece (what the slope search needs)."""
    return np.minimum.reduceat(h + np.minimum(d * lo, d * hi).sum(axis=1), starts)


def _beta_at(alpha: np.ndarray, cell: np.ndarray, starts: np.ndarray, lo: np.ndarray,
             hi: np.ndarray, g: np.ndarray, h: np.ndarray) -> np.ndarray:
    """:func:`_beta` of d = g − alpha[cell], compiled where numba is there: the slope search
    calls it ~30 times per side on every piece, and in numpy each call makes six arrays of
    the pieces' size. The same numbers (below 8 state dimensions, where numpy sums a row
    term by term; see :func:`_beta_loops`)."""
    if _beta_loops is None or g.shape[1] >= 8:
        return _beta(g - alpha[cell], starts, lo, hi, h)
    return _beta_loops(alpha, cell, starts, lo, hi, g, h)


try:
    import numba as _nb
except ImportError:                          # numpy only (_beta_at falls back)
    _beta_loops = None
else:
    @_nb.njit(cache=True, nogil=True)
    def _beta_loops(alpha, cell, starts, lo, hi, g, h):
        """_beta in loops, operation for operation: d = g − α[cell]; np.minimum(x, y) is x
        where x < y (or x is NaN), else y; a row's sum starts from 0 and adds the terms in
        order (numpy's for fewer than 8 terms); np.minimum.reduceat starts from a segment's
        first value."""
        n_seg, n_pieces, n_s = starts.size, g.shape[0], g.shape[1]
        out = np.empty(n_seg)
        for c in range(n_seg):
            end = starts[c + 1] if c + 1 < n_seg else n_pieces
            best = 0.0
            for p in range(starts[c], end):
                acc = 0.0
                for j in range(n_s):
                    d = g[p, j] - alpha[cell[p], j]
                    x, y = d * lo[p, j], d * hi[p, j]
                    acc += x if (x < y or x != x) else y
                v = h[p] + acc
                best = v if p == starts[c] or not (best < v or best != best) else best
            out[c] = best
        return out


def _directions(n: int) -> np.ndarray:
    """Compass directions: ± each axis, and ± each diagonal for up to 3 dimensions."""
    axes = np.concatenate([np.eye(n), -np.eye(n)])
    if n > 3:
        return axes
    diag = np.array(list(itertools.product((-1.0, 1.0), repeat=n))) / np.sqrt(n)
    return np.concatenate([axes, diag])


def _fit_side(cell, starts, lo, hi, g, h, centre, n_cells):
    """Slope α (N, n_s) maximising α·centre + β(α), by compass search from the better of the
    volume-weighted mean piece slope and 0; the search only chooses α (module docstring)."""
    vol = np.prod(hi - lo, axis=1)
    w = np.add.reduceat(vol, starts)
    mean_g = np.add.reduceat(g * vol[:, None], starts) / np.maximum(w, 1e-300)[:, None]
    best, best_obj = None, None
    for cand in (mean_g, np.zeros_like(mean_g)):
        obj = np.sum(cand * centre, axis=1) + _beta_at(cand, cell, starts, lo, hi, g, h)
        if best is None:
            best, best_obj = cand.copy(), obj
        else:
            take = obj > best_obj
            best[take], best_obj[take] = cand[take], obj[take]
    spread = np.sqrt(np.maximum(np.add.reduceat(g * g * vol[:, None], starts) /
                                np.maximum(w, 1e-300)[:, None] - mean_g ** 2, 0.0))
    step = 0.5 * spread + 1e-6 * (np.abs(mean_g) + 1.0)
    dirs = _directions(g.shape[1])
    for _ in range(_SEARCH_ROUNDS):
        moved = np.zeros(n_cells, dtype=bool)
        for u in dirs:
            cand = best + step * u
            obj = np.sum(cand * centre, axis=1) + _beta_at(cand, cell, starts, lo, hi, g, h)
            take = obj > best_obj
            best[take], best_obj[take] = cand[take], obj[take]
            moved |= take
        step = np.where(moved[:, None], step, 0.5 * step)
    return best


def cell_lines_from_leaves(leaves: Leaves, blocks: Blocks, n_latent: int,
                           state_scale: Sequence[float], cells: np.ndarray,
                           extra_margin: float = 0.0) -> CellLines:
    """Per-cell sound lines in state units from a block tree's leaves (module docstring).

    ``blocks.cell_boxes`` are the cells' network-input boxes; ``cells`` their flat ids;
    ``extra_margin`` [deg] moves both lines outward (``ControlBoundsOptions.float_margin_deg``).
    """
    n_cells = blocks.cell_boxes.shape[0]
    cell, lo, hi, g, h = _pieces(leaves, blocks, n_latent)
    starts = np.r_[0, np.nonzero(np.diff(cell))[0] + 1]
    if cell.size == 0 or starts.size != n_cells or np.any(cell[starts] != np.arange(n_cells)):
        raise AssertionError("the leaves do not cover every cell (block tree bug)")
    sbox = blocks.cell_boxes[:, n_latent:]                                  # (N, n_s, 2)
    centre = 0.5 * (sbox[:, :, 0] + sbox[:, :, 1])
    scale = np.asarray(state_scale, dtype=float)
    x_max = np.max(np.abs(sbox), axis=2)                                    # (N, n_s)
    out = []
    for side in range(2):
        alpha = _fit_side(cell, starts, lo, hi, g[side], h[side], centre, n_cells)
        beta, mag = _offsets(alpha, cell, starts, lo, hi, g[side], h[side])
        slope_s = alpha / scale                                             # per state unit
        pad = (1e-9 + 1e-12 * (mag + np.abs(beta) + np.sum(np.abs(alpha) * x_max, axis=1))
               + _F32_INPUT * np.sum(np.abs(alpha) * x_max, axis=1))
        off = np.nextafter(beta - pad - extra_margin, -np.inf)
        out.append(np.concatenate([slope_s, off[:, None]], axis=1))
    upper = -out[1]                  # -φ >= α·s + β  <=>  φ <= -α·s - β
    return CellLines(np.asarray(cells, dtype=int), out[0], upper)
