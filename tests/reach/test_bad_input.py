"""`reach` on bad input and faults: one line on stderr, exit 2, nothing written or lost.

Grid sizes (wrong count, absurd, beyond memory), --out naming a file, an SQLite store edited
by hand, a full disk during `reach run`, and a rerun with other options without --recompute.
"""
from __future__ import annotations

import os
import sqlite3

import pytest

import reach.store.run_store as store_mod
from reach.cli.main import main
from reach.store.run_store import RunStore
from tests.reach.report.conftest import make_store
from tests.helpers import assert_one_line_error

FAST = ["--n-sims", "12", "--n-regression", "200", "--no-progress"]


def _one_line(capsys, *needles) -> str:
    return assert_one_line_error(capsys.readouterr().err, "reach", *needles)


@pytest.mark.parametrize("grid, needle", [
    ("8", "has 1 size(s), the taxinet system has 2 states"),
    ("8x8x8", "has 3 size(s)"),
    ("99999999999x2", "of memory to summarise"),
    ("10000x10000", "100,000,000 cells"),
    ("0x8", "bad grid"),
    ("\uff18x8", "bad grid"),                                # fullwidth digit
    ("8x", "bad grid"),
])
@pytest.mark.parametrize("hz", ["inf", "10"])
def test_bad_grid_is_refused_before_anything_is_written(tmp_path, tiny_onnx, capsys, grid,
                                                        needle, hz):
    out = tmp_path / "run"
    assert main(["run", "--network", str(tiny_onnx), "--out", str(out), "--grid", grid,
                 "--hz", hz, *FAST]) == 2
    _one_line(capsys, "--grid", needle)
    assert not out.exists()


def test_run_out_naming_a_file(tmp_path, tiny_onnx, capsys):
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    assert main(["run", "--network", str(tiny_onnx), "--out", str(f), "--grid", "8x8",
                 *FAST]) == 2
    _one_line(capsys, "notes.txt", "is a file, not a run folder")
    assert f.read_text() == "mine"
    for cmd in (["summary", str(f)], ["show", str(f), "cell_0"]):
        assert main(cmd) == 2
        _one_line(capsys, "is a file")


# ---- an SQLite store edited by hand ---------------------------------------------------------

EDITS = {
    "grid one size": ("UPDATE meta SET value='[3]' WHERE key='grid'", "meta grid"),
    "grid a string": ("UPDATE meta SET value='\"abc\"' WHERE key='grid'", "meta grid"),
    "grid zero": ("UPDATE meta SET value='[0, 3]' WHERE key='grid'", "meta grid"),
    "grid beyond memory": ("UPDATE meta SET value='[10000, 10000]' WHERE key='grid'",
                           "of memory to summarise"),
    "system a number": ("UPDATE meta SET value='5' WHERE key='system'", "meta system"),
    "system unknown": ("UPDATE meta SET value='\"cartpole\"' WHERE key='system'", "unknown system"),
    "model a list": ("UPDATE cells SET model='[]' WHERE k=0", "not a JSON object"),
    "model fields gone": ("UPDATE cells SET model='{\"id\": \"cell_0\"}' WHERE k=0",
                          "missing field(s)"),
    "id swapped": ("UPDATE cells SET model=json_set(model, '$.id', 'cell_1') WHERE k=0",
                   "in the row of cell_0"),
    "cell outside grid": ("UPDATE cells SET k=99999 WHERE k=0", "outside the grid"),
    "negative cell": ("UPDATE cells SET k=-1 WHERE k=0", "outside the grid"),
    "stats a list": ("UPDATE cells SET stats='[]'", "bookkeeping"),
    "box moved": ("UPDATE cells SET model=json_set(model, '$.box', json('[[1,2],[3,4]]')) "
                  "WHERE k=0", "not the grid's box"),
    "index moved": ("UPDATE cells SET model=json_set(model, '$.index', json('[1,1]')) "
                    "WHERE k=0", "not the grid index"),
    "U a string": ("UPDATE cells SET model=json_set(model, '$.U', 'abc') WHERE k=0", "field U"),
    "U reversed": ("UPDATE cells SET model=json_set(model, '$.U', json('[1, -1]')) WHERE k=0",
                   "field U"),
    "successor a number": ("UPDATE cells SET model=json_set(model, '$.successors', "
                           "json('[5]')) WHERE k=0", "field successors"),
    "column dropped": ("ALTER TABLE cells DROP COLUMN stats", "table cells"),
    "model a blob": ("UPDATE cells SET model=x'00ff' WHERE k=0", "not text"),
    "stats corrupt JSON": ("UPDATE cells SET stats='{broken' WHERE k=1",
                           "cell_1: edited or damaged store: corrupt JSON"),
    "seconds a string": ("UPDATE cells SET stats=json_set(stats, '$.seconds', 'abc') WHERE k=1",
                         "cell_1: edited or damaged store: bookkeeping field seconds"),
    "seconds negative": ("UPDATE cells SET stats=json_set(stats, '$.seconds', -3) WHERE k=2",
                         "cell_2: edited or damaged store: bookkeeping field seconds"),
    "evaluations a float": ("UPDATE cells SET stats=json_set(stats, '$.evaluations', 1.5) "
                            "WHERE k=0", "bookkeeping field evaluations"),
    "sim successor off the grid": ("UPDATE cells SET stats=json_set(stats, '$.sim_successors', "
                                   "json('[1, 99999]')) WHERE k=0", "field sim_successors"),
    "sim_leaves_grid a number": ("UPDATE cells SET stats=json_set(stats, '$.sim_leaves_grid', 1)"
                                 " WHERE k=0", "field sim_leaves_grid"),
    "final_box one state": ("UPDATE cells SET stats=json_set(stats, '$.final_box', "
                            "json('[[0, 1]]')) WHERE k=3", "cell_3: edited or damaged store: "
                            "bookkeeping field final_box"),
    "final_box reversed": ("UPDATE cells SET stats=json_set(stats, '$.final_box', "
                           "json('[[0, 1], [2, 1]]')) WHERE k=3", "field final_box"),
    "time_boxes broken": ("UPDATE cells SET stats=json_set(stats, '$.time_boxes', "
                          "json('{\"r\": 0.1, \"T\": 1, \"groups\": [[0, 1]]}')) WHERE k=0",
                          "field time_boxes"),
    "key dropped": ("CREATE TABLE c2 (k INTEGER, options_hash TEXT NOT NULL, model TEXT NOT NULL,"
                    " stats TEXT NOT NULL); INSERT INTO c2 SELECT * FROM cells; "
                    "INSERT INTO c2 SELECT * FROM cells WHERE k=0; DROP TABLE cells; "
                    "ALTER TABLE c2 RENAME TO cells", "table cells"),
    "slope NaN-ish": ("UPDATE cells SET model=json_set(model, '$.slope', json('[1e999, 0]')) "
                      "WHERE k=0", "field slope"),
}


# bookkeeping edits below the top level of a field (one pair of a box, one successor, one group
# of the time boxes): found where the bookkeeping is read (`reach summary`, `reach table`, ...),
# not by the one cheap SQL pass at open
DEEP = {"final_box reversed", "sim successor off the grid", "time_boxes broken"}
AT_OPEN = sorted(k for k in EDITS if k.startswith(("stats", "seconds", "evaluations", "sim",
                                                   "final", "time", "key")) and k not in DEEP)


@pytest.fixture
def small_store(tmp_path):
    return make_store(tmp_path / "run", {0: [1], 1: [0, 2], 2: [2], 3: [3]}, unsafe={3})


@pytest.mark.parametrize("name", sorted(EDITS))
def test_edited_store_is_one_line_everywhere(small_store, capsys, name):
    sql, needle = EDITS[name]
    conn = sqlite3.connect(os.path.join(small_store, "reach.sqlite"))
    conn.executescript(sql)
    conn.commit()
    conn.close()
    readers = [["summary", small_store], ["show", small_store, "cell_0"],
               ["show", small_store, "cell_0", "--json"], ["table", small_store]]
    if name in DEEP:
        readers = [readers[0], readers[3]]
    for argv in readers:
        assert main(argv) == 2, argv
        err = _one_line(capsys, "reach.sqlite", needle)
        assert "edited or damaged store" in err


@pytest.mark.parametrize("name", AT_OPEN)
def test_edited_bookkeeping_is_refused_at_open(small_store, name):
    """Once, when the store is opened: no command reads half of it first."""
    conn = sqlite3.connect(os.path.join(small_store, "reach.sqlite"))
    conn.executescript(EDITS[name][0])
    conn.close()
    with pytest.raises(store_mod.InputError, match="edited or damaged store|corrupt JSON"):
        RunStore.open(small_store)


def test_open_looks_past_rows_only_sqlite_doubts(tmp_path):
    """NaN (which Python's JSON writes and SQLite's reader refuses) in a field no reader checks
    is accepted; an edit behind more than one page of such rows is still found at open."""
    run = make_store(tmp_path / "run", {k: [k] for k in range(200)}, unsafe=set(), grid=(20, 20))
    conn = sqlite3.connect(os.path.join(run, "reach.sqlite"))
    conn.execute("UPDATE cells SET stats='{\"seconds\": 1.0, \"raw_residuals\": [NaN, 1.0]}'")
    conn.commit()
    RunStore.open(run).close()
    conn.execute("UPDATE cells SET stats='{\"seconds\": NaN}' WHERE k=150")
    conn.commit()
    conn.close()
    with pytest.raises(store_mod.InputError, match="cell_150: edited or damaged store: "
                       "bookkeeping field seconds"):
        RunStore.open(run)


def test_unedited_store_reads(small_store, capsys):
    assert main(["summary", small_store]) == 0 and main(["show", small_store, "cell_0"]) == 0


# ---- a full disk during `reach run` ----------------------------------------------------------

class _FullDisk:
    """A connection whose cell INSERTs fail as SQLite does on a full disk after ``ok`` rows."""

    def __init__(self, conn, ok: int) -> None:
        self._conn, self._ok = conn, ok

    def execute(self, sql, *args):
        if sql.startswith("INSERT OR REPLACE INTO cells"):
            if self._ok == 0:
                raise sqlite3.OperationalError("database or disk is full")
            self._ok -= 1
        return self._conn.execute(sql, *args)

    def __getattr__(self, name):
        return getattr(self._conn, name)


def test_disk_full_during_run_keeps_whole_cells_and_resumes(tmp_path, tiny_onnx, capsys,
                                                            monkeypatch):
    real_open = RunStore.open.__func__

    def full_after_one(cls, run_dir, create=False):
        st = real_open(cls, run_dir, create)
        st._conn = _FullDisk(st._conn, ok=1)
        return st

    monkeypatch.setattr(store_mod.RunStore, "open", classmethod(full_after_one))
    run = str(tmp_path / "run")
    argv = ["run", "--network", str(tiny_onnx), "--out", run, "--grid", "8x8", "--cells", "0-2",
            "--chunk-cells", "1", *FAST]
    assert main(argv) == 2
    _one_line(capsys, "reach.sqlite", "cannot write the store", "database or disk is full",
              "free disk space")
    monkeypatch.undo()
    with RunStore.open(run) as st:
        assert st.n_cells() == 1 and len(list(st.cells())) == 1     # the committed cell, whole
    assert main(argv) == 0
    assert "2 cells computed, 1 already stored" in capsys.readouterr().out


def test_rerun_with_another_network_names_it(tmp_path, tiny_onnx, capsys):
    from tests.reach.baseline_helpers import write_random_mlp
    run = str(tmp_path / "run")
    base = ["run", "--out", run, "--grid", "8x8", "--cells", "0", *FAST]
    assert main(base + ["--network", str(tiny_onnx)]) == 0
    capsys.readouterr()
    other = write_random_mlp(tmp_path / "other.onnx", seed=3)
    assert main(base + ["--network", str(other), "--bloat", "0.3"]) == 2
    err = _one_line(capsys, "--network (file content)", "--bloat 0.2 -> 0.3",
                    "1 stored cell(s) stale")
    assert "--recompute" in err
    same_file_moved = tmp_path / "moved.onnx"
    same_file_moved.write_bytes(tiny_onnx.read_bytes())
    assert main(base + ["--network", str(same_file_moved)]) == 0      # same content: resume
    assert "0 cells computed, 1 already stored" in capsys.readouterr().out


def test_fixed_frequency_rerun_with_other_bound_options_is_refused(tmp_path, tiny_onnx, capsys):
    run = str(tmp_path / "hz")
    base = ["run", "--network", str(tiny_onnx), "--out", run, "--grid", "4x4", "--cells", "0",
            "--hz", "10", "--control-bounds", "sampled", "--no-progress"]
    assert main(base) == 0
    capsys.readouterr()
    assert main(base + ["--cb-samples", "64"]) == 2
    _one_line(capsys, "--cb-samples 256 -> 64", "1 stored cell(s) stale", "--recompute")
    assert main(base + ["--cb-samples", "64", "--recompute"]) == 0
