"""The summary of ground-truth scores (facegeo.fit.evaluate.summarise) that the fit benchmarks print."""

import pytest

from facegeo.errors import InputError
from facegeo.fit.evaluate import summarise


def test_summary_views_of_the_flow_error():
    rows = [{"seed": 1, "kind": "mixed", "epe": 0.5, "gtflow": 0.5, "flow": 1.0, "pose": 1.0},
            {"seed": 2, "kind": "mixed", "epe": 1.0, "gtflow": 10.0, "flow": 0.1, "pose": 3.0},
            {"seed": 3, "kind": "mixed", "epe": 0.3, "gtflow": 2.0, "flow": 0.15, "pose": 2.0}]
    s = summarise(rows, goal=0.2)
    assert s["flow"] == pytest.approx((1.0 + 0.1 + 0.15) / 3)       # mean of the per-scene fractions
    assert s["pooled"] == pytest.approx(1.8 / 12.5)                 # one small-flow scene weighs little here
    assert s["median"] == pytest.approx(0.15)
    assert s["under_goal"] == pytest.approx(2 / 3)
    assert s["pose"] == pytest.approx(2.0)
    assert "seed" not in s and "kind" not in s
    with pytest.raises(InputError):
        summarise([])
