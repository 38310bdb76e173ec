"""One cell-id codec: checker's, which reach re-exports and the checker's front end uses."""
from __future__ import annotations

import json

import pytest

import checker.cell_ids as codec
import reach.base.cells
from checker.cells import _flat_id


def test_reach_uses_the_checkers_codec():
    for name in ("cell_name", "cell_number", "cell_numbers"):
        assert getattr(reach.base.cells, name) is getattr(codec, name), name


@pytest.mark.parametrize("k", [0, 7, 8256, 16383])
def test_codec_round_trips_and_the_front_end_agrees(tmp_path, k):
    assert codec.cell_number(codec.cell_name(k)) == k
    assert _flat_id(str(tmp_path), str(k)) == _flat_id(str(tmp_path), f"cell_{k}") == \
        codec.cell_name(k)


def test_front_end_translates_a_grid_index_to_the_codecs_id(tmp_path):
    (tmp_path / "models.json").write_text(json.dumps([{"id": codec.cell_name(129),
                                                       "index": [1, 1]}]))
    assert codec.cell_number(_flat_id(str(tmp_path), "cell_1_1")) == 129


@pytest.mark.parametrize("bad", ["cell_", "cell_1_2", "8256", "Cell_3", "cell_-1", "cell_\u0663",
                                 "cell_ 1", None, 5])
def test_codec_rejects_every_other_form(bad):
    with pytest.raises(ValueError, match="cell_<k>"):
        codec.cell_number(bad)
