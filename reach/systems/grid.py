"""The state-space grid and its cell ids.

A grid splits a box of the state space into n_0 × n_1 × ... equal cells. Cells are numbered
row-major over the state order: for the 2-D TaxiNet grid (p index i, θ index j, 0 = lowest)
the id is ``k = i·n_θ + j``. Both spellings are accepted on input: ``cell_<k>`` and
``cell_<i>_<j>``. A cell SPEC for ``--cells`` is a comma list of items, each ``all``, an id,
an index ``K``, or a range ``A-B`` (inclusive, of flat indices or ``cell_A-cell_B``).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from checker.errors import InputError

__all__ = ["Grid", "parse_cell_id", "parse_cell_spec"]


@dataclass(frozen=True)
class Grid:
    """Equal cells over a box: ``low``/``high`` per state, ``shape`` cells per state."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    shape: tuple[int, ...]

    def __post_init__(self) -> None:
        if not (len(self.low) == len(self.high) == len(self.shape)):
            raise ValueError("Grid: low, high and shape must have one entry per state")
        if any(n < 1 for n in self.shape) or any(h <= lo for lo, h in zip(self.low, self.high)):
            raise ValueError(f"Grid: need shape >= 1 and high > low, got {self}")

    @property
    def n_cells(self) -> int:
        """Number of cells in the grid."""
        return int(np.prod(self.shape))

    @property
    def widths(self) -> np.ndarray:
        """Cell width per state."""
        return (np.array(self.high) - np.array(self.low)) / np.array(self.shape)

    def index_of(self, k: int) -> tuple[int, ...]:
        """Multi-index (i, j, ...) of flat cell k."""
        if not 0 <= k < self.n_cells:
            raise InputError(f"cell {k} is outside the grid (0..{self.n_cells - 1})",
                             fix="use an id in range, e.g. cell_0")
        return tuple(int(v) for v in np.unravel_index(k, self.shape))

    def flat_of(self, index: tuple[int, ...]) -> int:
        """Flat id of multi-index (i, j, ...)."""
        if len(index) != len(self.shape) or any(not 0 <= v < n for v, n in zip(index, self.shape)):
            raise InputError(f"cell index {index} is outside the grid of shape {self.shape}",
                             fix="use indices from 0 to n-1 per state")
        return int(np.ravel_multi_index(index, self.shape))

    def box(self, k: int) -> np.ndarray:
        """Box of cell k as a (n_states, 2) array [low, high]."""
        idx = np.array(self.index_of(k))
        lo = np.array(self.low) + idx * self.widths
        return np.stack([lo, lo + self.widths], axis=1)

    def boxes(self, cells) -> np.ndarray:
        """Boxes of many cells at once, (N, n_states, 2): ``box`` of each, the same floats."""
        ks = np.asarray(cells, dtype=np.int64).reshape(-1)
        if ks.size and (ks.min() < 0 or ks.max() >= self.n_cells):
            bad = int(ks[(ks < 0) | (ks >= self.n_cells)][0])
            raise InputError(f"cell {bad} is outside the grid (0..{self.n_cells - 1})",
                             fix="use an id in range, e.g. cell_0")
        idx = np.stack(np.unravel_index(ks, self.shape), axis=1)
        w = self.widths
        lo = np.array(self.low) + idx * w
        return np.stack([lo, lo + w], axis=2)

    def cells_touching(self, box: np.ndarray) -> tuple[list[int], bool]:
        """Flat ids of the cells a closed box meets, and whether the box leaves the grid.

        Sound for successors: a cell is listed whenever its closed box intersects ``box``
        (shared faces count), so every point of ``box`` inside the grid lies in a listed cell.
        """
        box = np.asarray(box, dtype=float)
        low, high, w = np.array(self.low), np.array(self.high), self.widths
        leaves = bool(np.any(box[:, 0] < low) or np.any(box[:, 1] > high))
        lo_idx = np.floor((np.maximum(box[:, 0], low) - low) / w).astype(int)
        hi_idx = np.floor((np.minimum(box[:, 1], high) - low) / w).astype(int)
        # a face exactly on a grid line belongs to both neighbours: step one cell back / forward
        lo_idx = np.where(np.isclose(low + lo_idx * w, np.maximum(box[:, 0], low), rtol=0,
                                     atol=1e-12) & (lo_idx > 0), lo_idx - 1, lo_idx)
        lo_idx = np.clip(lo_idx, 0, np.array(self.shape) - 1)
        hi_idx = np.clip(hi_idx, 0, np.array(self.shape) - 1)
        if np.any(box[:, 1] < low) or np.any(box[:, 0] > high):
            return [], True
        ranges = [range(a, b + 1) for a, b in zip(lo_idx, hi_idx)]
        grids = np.meshgrid(*[np.array(r) for r in ranges], indexing="ij")
        flat = np.ravel_multi_index([g.ravel() for g in grids], self.shape)
        return sorted(int(v) for v in flat), leaves

    def cells_of_points(self, points: np.ndarray) -> tuple[list[int], bool]:
        """Flat ids of the cells holding the points (N, d), and whether any point is outside.

        Evidence, not a bound: the simulated end points of a cell give the successors its
        sampled trajectories reach (every sound successor set contains them).
        """
        pts = np.asarray(points, dtype=float).reshape(-1, len(self.shape))
        low, high = np.array(self.low), np.array(self.high)
        inside = np.all((pts >= low) & (pts <= high), axis=1)
        idx = np.floor((pts[inside] - low) / self.widths).astype(int)
        idx = np.minimum(idx, np.array(self.shape) - 1)       # the upper faces belong to the last cell
        flat = np.ravel_multi_index(idx.T, self.shape) if len(idx) else np.empty(0, int)
        return sorted(int(v) for v in np.unique(flat)), bool(not np.all(inside))


_ID_FLAT = re.compile(r"^(?:cell_)?(\d+)$", re.ASCII)
_ID_MULTI = re.compile(r"^cell_(\d+(?:_\d+)+)$", re.ASCII)


def parse_cell_id(text: str, grid: Grid) -> int:
    """Flat id of ``cell_<k>``, ``cell_<i>_<j>`` or ``<k>``; InputError naming the fix otherwise."""
    t = text.strip()
    m = _ID_MULTI.match(t)
    if m:
        return grid.flat_of(tuple(int(v) for v in m.group(1).split("_")))
    m = _ID_FLAT.match(t)
    if m:
        return grid.flat_of(grid.index_of(int(m.group(1))))
    raise InputError(f"unknown cell id {text!r}", where="--cells",
                     fix=f"write cell_<k> with 0 <= k < {grid.n_cells}, or cell_<i>_<j>")


def parse_cell_spec(spec: str, grid: Grid) -> list[int]:
    """Sorted flat ids of a SPEC: ``all``, ``0-99``, ``cell_5,cell_7``, ``cell_3_4``, mixes."""
    chosen: set[int] = set()
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        if item == "all":
            return list(range(grid.n_cells))
        if "-" in item:
            a, b = (parse_cell_id(x, grid) for x in item.split("-", 1))
            if b < a:
                raise InputError(f"empty range {item!r}", where="--cells", fix="write LOW-HIGH")
            chosen.update(range(a, b + 1))
        else:
            chosen.add(parse_cell_id(item, grid))
    if not chosen:
        raise InputError(f"no cells in {spec!r}", where="--cells", fix="e.g. --cells all or 0-99")
    return sorted(chosen)
