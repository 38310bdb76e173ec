"""Run store: round trip, atomic per-cell rows, resume by hash, corrupt / foreign files."""
from __future__ import annotations

import sqlite3

import pytest

from checker.errors import InputError
from reach.store.run_store import STORE_FILE, RunStore
from reach.systems import taxinet


_GRID = taxinet((2, 2)).grid


def _model(k: int) -> dict:
    """A cell model of the 2x2 TaxiNet grid (index and box are the grid's: the store checks)."""
    return {"id": f"cell_{k}", "index": list(_GRID.index_of(k)), "box": _GRID.box(k).tolist(),
            "gamma": [[-1, 2], [-1, 2]], "slope": [1.0, 2.0], "intercept": 0.5,
            "U": [-0.1, 0.2], "bloat": 0.2, "successors": [f"cell_{k}"], "leaves_grid": False,
            "status": "ok", "verified_U": None, "control_bounds": None}


def test_round_trip_and_resume(tmp_path):
    with RunStore.open(str(tmp_path / "run"), create=True) as st:
        st.set_meta({"system": "taxinet", "grid": [2, 2], "options_hash": "h1"})
        st.put_cell(3, _model(3), "h1", {"evaluations": 7})
        st.put_cell(1, _model(1), "h2", {})
    with RunStore.open(str(tmp_path / "run")) as st:
        assert st.meta()["grid"] == [2, 2]
        assert st.cell(3) == _model(3)
        assert st.cell_stats(3) == {"evaluations": 7}
        assert [m["id"] for m in st.cells()] == ["cell_1", "cell_3"]
        assert [m["id"] for m in st.cells("h1")] == ["cell_3"]
        assert st.done_cells("h1") == {3} and st.done_cells("h2") == {1}
        st.put_cell(1, _model(1), "h1")          # recomputed with the new options
        assert st.done_cells("h1") == {1, 3}


def test_failed_write_leaves_nothing(tmp_path):
    with RunStore.open(str(tmp_path), create=True) as st:
        with pytest.raises(TypeError):
            st.put_cell(5, {"bad": object()}, "h")   # not JSON: raised before the row exists
        assert st.n_cells() == 0


def test_missing_store(tmp_path):
    with pytest.raises(InputError, match="no reach store here"):
        RunStore.open(str(tmp_path))


def test_garbage_file_is_input_error(tmp_path):
    (tmp_path / STORE_FILE).write_bytes(b"this is not sqlite at all" * 100)
    with pytest.raises(InputError, match="corrupt or not a reach store") as ei:
        RunStore.open(str(tmp_path))
    assert STORE_FILE in ei.value.one_line() and "\n" not in ei.value.one_line()


def test_foreign_sqlite_is_input_error(tmp_path):
    conn = sqlite3.connect(tmp_path / STORE_FILE)
    conn.execute("CREATE TABLE other (x INTEGER)")
    conn.commit()
    conn.close()
    with pytest.raises(InputError, match="not a reach store"):
        RunStore.open(str(tmp_path), create=True)


def test_corrupt_row_is_input_error(tmp_path):
    with RunStore.open(str(tmp_path), create=True) as st:
        st.put_cell(0, _model(0), "h")
    conn = sqlite3.connect(tmp_path / STORE_FILE)
    conn.execute("UPDATE cells SET model='{broken' WHERE k=0")
    conn.commit()
    conn.close()
    with pytest.raises(InputError, match="cell_0: edited or damaged store: corrupt JSON"):
        # at open, before any read
        RunStore.open(str(tmp_path))


def test_unknown_cell(tmp_path):
    with RunStore.open(str(tmp_path), create=True) as st, \
            pytest.raises(InputError, match="cell_9 has not been computed"):
        st.cell(9)


def test_update_cell_keeps_hash_and_stats(tmp_path):
    with RunStore.open(str(tmp_path), create=True) as st:
        st.put_cell(2, _model(2), "h", {"evaluations": 3})
        new = st.update_cell(2, verified_U=[-0.2, 0.3], control_bounds=[-1.0, 2.0])
        assert new["verified_U"] == [-0.2, 0.3] and st.cell(2) == new
        assert st.done_cells("h") == {2} and st.cell_stats(2) == {"evaluations": 3}
        with pytest.raises(InputError, match="cell_7 has not been computed"):
            st.update_cell(7, verified_U=[0, 1])


def test_cells_with_stats_pairs_models_with_their_stats_in_cell_order(tmp_path):
    with RunStore.open(str(tmp_path / "r"), create=True) as st:
        for k in (3, 1, 2):
            st.put_cell(k, _model(k), "h", {"k": k})
        st.put_cell(0, _model(0), "other", {"k": 0})
        pairs = list(st.cells_with_stats("h"))
    assert [(m["id"], s["k"]) for m, s in pairs] == [("cell_1", 1), ("cell_2", 2), ("cell_3", 3)]
