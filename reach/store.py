"""Run store: one SQLite file per run folder, one row per cell (team interface #3).

Contract (what every reader may rely on):

* ``RunStore.open(run_dir)`` opens ``run_dir/reach.sqlite``; ``create=True`` makes it. A missing
  store, a file that is not SQLite, or an SQLite file without our format tag is an
  :class:`InputError` naming the file and the fix.
* ``meta()`` -> dict with ``format``, ``system``, ``grid`` (shape), ``network`` (path),
  ``network_sha256``, ``options`` (JSON of the options), ``options_hash``.
* ``cell(k)`` -> the cell model dict (interface #1); ``cells()`` iterates them in id order;
  ``cell_stats(k)`` the bookkeeping beside it (evaluations, seconds, retries).
* ``put_cell(k, model, options_hash, stats)`` writes one cell in its own transaction, so a run
  killed at any moment leaves only whole cells; ``done_cells(hash)`` are the cells to skip on
  resume (same options hash; a cell made with other options is recomputed);
  ``update_cell(k, verified_U=..., control_bounds=...)`` sets fields later steps add.
* ``put_records(records, options_hash)`` / ``update_records(records)``: a chunk of
  :class:`reach.cells.CellRecord` in one transaction (the run layer's writer): all or none.

Stdlib only (``sqlite3``, ``json``) so that ``vnngen`` can read models without numpy or torch.
Writes happen from one process (the run's client, which holds the folder's lock); readers may
open it concurrently (WAL).
"""
from __future__ import annotations

import json
import os
import sqlite3
from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING, Any

from reach.errors import InputError

if TYPE_CHECKING:
    from reach.cells import CellRecord

__all__ = ["RunStore", "STORE_FILE", "FORMAT"]

STORE_FILE = "reach.sqlite"
FORMAT = "nncs-conformance/reach-store/1"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS cells (
    k INTEGER PRIMARY KEY,
    options_hash TEXT NOT NULL,
    model TEXT NOT NULL,
    stats TEXT NOT NULL
);
"""


class RunStore:
    """A run folder's cell results; open with :meth:`open`."""

    def __init__(self, path: str, conn: sqlite3.Connection) -> None:
        self.path, self._conn = path, conn

    # -- opening ---------------------------------------------------------------------------
    @classmethod
    def open(cls, run_dir: str, create: bool = False) -> "RunStore":
        """Open (or with ``create`` make) the store of ``run_dir``; InputError if unusable."""
        path = os.path.join(run_dir, STORE_FILE)
        if not os.path.exists(path):
            if not create:
                raise InputError("no reach store here", file=path,
                                 fix="give a folder made by `reach run --out RUN`")
            os.makedirs(run_dir, exist_ok=True)
        elif os.path.isdir(path):
            raise InputError("is a folder, not a store file", file=path, fix="remove it")
        try:
            conn = sqlite3.connect(path, timeout=30.0, isolation_level=None)
            # WAL + NORMAL: a commit survives any crash of the process (kill -9 included); only
            # a power loss may drop the last commits (never corrupt): resume recomputes them
            conn.execute("PRAGMA synchronous=NORMAL")
            tables = {r[0] for r in conn.execute(
                "SELECT name FROM sqlite_master WHERE type='table'")}
            if not tables and create:
                conn.execute("PRAGMA journal_mode=WAL")
                conn.executescript("BEGIN;" + _SCHEMA +
                                   "INSERT INTO meta VALUES ('format', "
                                   f"'{json.dumps(FORMAT)}'); COMMIT;")
                tables = {"meta", "cells"}
            fmt = None
            if {"meta", "cells"} <= tables:
                row = conn.execute("SELECT value FROM meta WHERE key='format'").fetchone()
                fmt = json.loads(row[0]) if row else None
        except (sqlite3.DatabaseError, json.JSONDecodeError) as exc:
            raise InputError(f"corrupt or not a reach store ({exc})", file=path,
                             fix="delete the run folder and run `reach run` again") from None
        if fmt != FORMAT:
            conn.close()
            raise InputError(f"not a reach store (format {fmt!r}, expected {FORMAT!r})",
                             file=path, fix="use another --out folder for this run")
        return cls(path, conn)

    def close(self) -> None:
        """Close the connection."""
        self._conn.close()

    def __enter__(self) -> "RunStore":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- reading ---------------------------------------------------------------------------
    def _rows(self, sql: str, args: tuple = ()) -> list[tuple]:
        try:
            return self._conn.execute(sql, args).fetchall()
        except sqlite3.DatabaseError as exc:
            raise InputError(f"corrupt reach store ({exc})", file=self.path,
                             fix="delete the run folder and run `reach run` again") from None

    def _decode(self, text: str, where: str) -> Any:
        try:
            return json.loads(text)
        except json.JSONDecodeError:
            raise InputError("corrupt JSON in the store", file=self.path, where=where,
                             fix="delete the run folder and run `reach run` again") from None

    def meta(self) -> dict:
        """Run metadata (see module docstring)."""
        return {k: self._decode(v, f"meta {k}") for k, v in self._rows("SELECT key, value FROM meta")}

    def cell(self, k: int) -> dict:
        """Cell model of cell k; InputError if it was not computed."""
        rows = self._rows("SELECT model FROM cells WHERE k=?", (k,))
        if not rows:
            raise InputError(f"cell_{k} has not been computed in this run", file=self.path,
                             fix=f"run `reach run --out RUN --cells cell_{k}` first")
        return self._decode(rows[0][0], f"cell_{k}")

    def cell_stats(self, k: int) -> dict:
        """Bookkeeping of cell k (evaluations, seconds, retries, ...)."""
        rows = self._rows("SELECT stats FROM cells WHERE k=?", (k,))
        return self._decode(rows[0][0], f"cell_{k}") if rows else {}

    def _column(self, column: str, options_hash: str | None) -> Iterator[dict]:
        sql = f"SELECT k, {column} FROM cells"
        args: tuple = ()
        if options_hash is not None:
            sql, args = sql + " WHERE options_hash=?", (options_hash,)
        for k, text in self._rows(sql + " ORDER BY k", args):
            yield self._decode(text, f"cell_{k}")

    def cells(self, options_hash: str | None = None) -> Iterator[dict]:
        """Stored cell models in id order (only those of ``options_hash`` when given)."""
        return self._column("model", options_hash)

    def all_stats(self, options_hash: str | None = None) -> Iterator[dict]:
        """Stored cells' bookkeeping in id order (only those of ``options_hash`` when given)."""
        return self._column("stats", options_hash)

    def cells_with_stats(self, options_hash: str | None = None) -> Iterator[tuple[dict, dict]]:
        """(model, stats) pairs in id order, from one query (a writer cannot pair them wrong)."""
        sql = "SELECT k, model, stats FROM cells"
        args: tuple = ()
        if options_hash is not None:
            sql, args = sql + " WHERE options_hash=?", (options_hash,)
        for k, model, stats in self._rows(sql + " ORDER BY k", args):
            yield self._decode(model, f"cell_{k}"), self._decode(stats, f"cell_{k}")

    def done_cells(self, options_hash: str) -> set[int]:
        """Cells stored with this options hash (skipped on resume)."""
        return {r[0] for r in self._rows("SELECT k FROM cells WHERE options_hash=?",
                                         (options_hash,))}

    def n_cells(self) -> int:
        """Number of stored cells."""
        return int(self._rows("SELECT COUNT(*) FROM cells")[0][0])

    # -- writing ---------------------------------------------------------------------------
    def set_meta(self, values: dict) -> None:
        """Replace the given metadata keys in one transaction."""
        with self._tx():
            for key, v in values.items():
                if key == "format":
                    continue
                self._conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                                   (key, json.dumps(v, sort_keys=True)))

    def put_cell(self, k: int, model: dict, options_hash: str, stats: dict | None = None) -> None:
        """Write one cell (model JSON + bookkeeping) atomically."""
        with self._tx():
            self._conn.execute("INSERT OR REPLACE INTO cells VALUES (?, ?, ?, ?)",
                               (k, options_hash, json.dumps(model), json.dumps(stats or {})))

    def put_records(self, records: "Iterable[CellRecord]", options_hash: str) -> None:
        """Write a chunk of cells (each record's model and stats) in one transaction."""
        with self._tx():
            for r in records:
                self._conn.execute("INSERT OR REPLACE INTO cells VALUES (?, ?, ?, ?)",
                                   (r.k, options_hash, json.dumps(r.model), json.dumps(r.stats)))

    def update_records(self, records: "Iterable[CellRecord]") -> None:
        """Add each record's model fields to its stored cell, the whole chunk in one
        transaction (an unknown cell: InputError, and nothing of the chunk is written)."""
        with self._tx():
            for r in records:
                self._update(r.k, r.model)

    def update_cell(self, k: int, **fields: Any) -> dict:
        """Set fields of cell k's model (e.g. ``verified_U``, ``control_bounds``) atomically.

        Keeps its options hash and bookkeeping; returns the new model. Unknown cell: InputError.
        """
        with self._tx():
            return self._update(k, fields)

    def _update(self, k: int, fields: dict) -> dict:
        """update_cell inside an open transaction."""
        rows = self._conn.execute("SELECT model FROM cells WHERE k=?", (k,)).fetchall()
        if not rows:
            raise InputError(f"cell_{k} has not been computed in this run", file=self.path,
                             fix=f"run `reach run --out RUN --cells cell_{k}` first")
        model = self._decode(rows[0][0], f"cell_{k}")
        model.update(fields)
        self._conn.execute("UPDATE cells SET model=? WHERE k=?", (json.dumps(model), k))
        return model

    def _tx(self) -> "_Transaction":
        return _Transaction(self._conn)


class _Transaction:
    """BEGIN IMMEDIATE ... COMMIT, ROLLBACK on any exception."""

    def __init__(self, conn: sqlite3.Connection) -> None:
        self.conn = conn

    def __enter__(self) -> None:
        self.conn.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        self.conn.execute("ROLLBACK" if exc_type else "COMMIT")
