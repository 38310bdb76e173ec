"""reach.sets exports what its __all__ lists, and nothing heavy."""
from __future__ import annotations

import reach.sets


def test_all_names_exist():
    assert sorted(reach.sets.__all__) == ["Interval", "Zonotope"]
    for name in reach.sets.__all__:
        assert getattr(reach.sets, name).__module__.startswith("reach.sets.")
