"""Backward-map validity against an independent exact visibility test (issue 14, item 9).

The fast version of ``benchmarks/eval_visibility.py``: two rendered scenes per model (corpus and
SFM), yaw within +-15 deg per view, at 512 px. For the default maps (``backward_map`` on the
reference rasterizer and ``method="gl"``, both with exact visibility): validity differs from
:func:`facegeo.testing.visibility.visibility_truth` on at most 0.1 % of the face pixels (the 1 px
destination silhouette band excluded), and the GL map is within 0.5 px of the exact map on every
pixel valid in both; the GL rasters of both views differ from the reference's ids on at most 2
pixels. The plane test of before misses the goal on the corpus scenes (about 1 %),
which shows the check can fail.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

GOAL_DISAGREE = 1e-3
GOAL_MAP_PX = 0.5


def _eval_module():
    path = Path(__file__).resolve().parent.parent / "benchmarks" / "eval_visibility.py"
    spec = importlib.util.spec_from_file_location("eval_visibility", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def evaluated():
    from facegeo.models.sfm import sfm_dir

    if sfm_dir() is None:
        pytest.skip("Surrey Face Model data not found")
    ev = _eval_module()
    methods = {k: ev.METHODS[k] for k in ("exact", "gl", "plane")}
    return [(name, ev.evaluate(s, d, f, 512, methods)) for model in ("corpus", "sfm")
            for name, s, d, f in ev.scene_pairs(model, 2, 512, 15.0)]


@pytest.mark.gl
@pytest.mark.slow
def test_default_maps_agree_with_exact_visibility(evaluated):
    for name, row in evaluated:
        for method in ("exact", "gl"):
            r = row[method]
            assert r["face_px"] > 50_000, name
            assert r["disagree"] <= GOAL_DISAGREE, (name, method, r)
        assert row["gl"]["map_max"] <= GOAL_MAP_PX, (name, row["gl"])
        # the GL raster's edge fix-up decides suspect pixels as the reference does
        assert row["raster_id_mismatch"] <= 2, (name, row["raster_id_mismatch"])
        print(f"{name}: exact {100 * row['exact']['disagree']:.3f} %, gl {100 * row['gl']['disagree']:.3f} % "
              f"(map {row['gl']['map_max']:.2g} px), plane {100 * row['plane']['disagree']:.3f} %")
    # the plane test (1 px slack at the nearest pixel's triangle) misses on the corpus scenes
    assert max(row["plane"]["disagree"] for name, row in evaluated if name.startswith("corpus")) > GOAL_DISAGREE
