"""Model selection with neutral as the default (facegeo.fit.single.select_model, issue 13) and the
jaw-silhouette distance of benchmarks/eval_real_photos.py."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from facegeo.camera import WeakPerspective
from facegeo.fit import fit_single
from facegeo.fit.single import select_model

from test_fit import DEF, EXPR, STACK, _landmarks

SQUARE = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)   # landmark radius sqrt(50) px


def test_select_model_keeps_neutral_unless_clearly_beaten():
    errors = {"neutral": 3.60, "surprise": 3.55, "smile": 3.58}
    assert select_model(errors, SQUARE) == "surprise"                       # no margin: smallest RMS
    radius = np.sqrt(50.0)
    assert select_model(errors, SQUARE, 0.05 / radius + 1e-9) == "neutral"  # beaten by 0.05 px only
    assert select_model(errors, SQUARE, 0.05 / radius - 1e-6) == "surprise"
    assert select_model({"neutral": 5.0, "smile": 3.0}, SQUARE, 0.01) == "smile"
    assert select_model({"open": 3.0, "smile": 2.0}, SQUARE, 10.0) == "smile"   # no neutral model: smallest


def test_fit_single_neutral_margin_changes_only_the_choice():
    cam = WeakPerspective(2.0, 0.2, 0.0, 0.0, 256, 256)
    x = _landmarks(STACK[2, 2], cam) + np.random.default_rng(4).normal(0, 1.0, (68, 2))   # a smile
    plain = fit_single(x, EXPR, DEF)
    assert plain.model_name == "smile"
    kept = fit_single(x, EXPR, DEF, neutral_margin=0.0)                    # a zero margin: same choice
    assert kept.model_name == "smile" and kept.model_errors == plain.model_errors
    forced = fit_single(x, EXPR, DEF, neutral_margin=1e3)                  # any margin beyond the gap: neutral
    assert forced.model_name == "neutral"
    assert forced.rms == pytest.approx(plain.model_errors["neutral"])
    assert forced.model_errors == plain.model_errors


def test_silhouette_distance_of_a_square_mesh():
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    from eval_real_photos import silhouette_distances, silhouette_outline

    v = np.array([[10, 10, 0], [50, 10, 0], [50, 50, 0], [10, 50, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    outline = silhouette_outline(v, faces)
    assert outline.min(0) == pytest.approx([10, 10], abs=0.2) and outline.max(0) == pytest.approx([50, 50], abs=0.2)
    d = silhouette_distances(v, faces, [[30, 30], [30, 12], [30, 5], [60, 60]])
    # inside positive, outside negative; to within the 1/8 px raster
    np.testing.assert_allclose(d, [20, 2, -5, -np.sqrt(200)], atol=0.2)
