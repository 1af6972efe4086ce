"""facegeo.fit.defaults: one table of tuned priors and weights, read by every fit left at its defaults."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from facegeo.camera import WeakPerspective
from facegeo.errors import UnknownNameError
from facegeo.fit import TUNED, fit_joint, fit_joint_mixture, fit_single, fit_tensor, fit_video, joint_fit_pruned
from facegeo.fit.defaults import DEFAULTS, FAMILIES, FITS, JAW_HALF_WEIGHTS, NONE_IS_A_VALUE, fit_defaults, resolve
from facegeo.landmarks import MOUTH2_WEIGHTS, UNIFORM_WEIGHTS

from test_fit import DEF, EXPR, MODEL, STACK, _landmarks, lam

FUNCTIONS = {"single": fit_single, "joint": fit_joint, "tensor": fit_tensor, "mixture": fit_joint_mixture,
             "pruned": joint_fit_pruned, "video_tensor": fit_video, "video_mixture": fit_video}


def test_stored_values_are_the_eval_fit_choice():
    # the values benchmarks/eval_fit.py chose on its validation scenes (corpus models), in the
    # dimensionless units of issue 13 (the earlier mm^2 values / the corpus models' prior_scale)
    c = DEFAULTS["corpus"]
    assert c["single"] == {"prior": 4.17e-5, "weights": MOUTH2_WEIGHTS}
    assert c["joint"] == {"prior": 1.35e-7, "weights": UNIFORM_WEIGHTS}
    assert c["tensor"] == {"prior_identity": 5.23e-6, "prior_expression": 5.23e-6, "weights": MOUTH2_WEIGHTS}
    assert c["mixture"] == {"prior": 2.02e-6, "prior_mixture": 6.75e-7, "prior_style": 2.02e-6, "sparsity": 2.02e-5,
                            "weights": UNIFORM_WEIGHTS}
    assert set(FAMILIES) >= {"corpus", "sfm"} and set(FITS) == set(c)
    s = DEFAULTS["sfm"]                                   # chosen on SFM validation scenes (issue 13)
    assert s["single"] == {"prior": 6.67e-4, "weights": JAW_HALF_WEIGHTS} and set(s) == set(c)
    assert s["mixture"]["prior_style"] is None and s["joint"] == {"prior": 1.04e-7, "weights": UNIFORM_WEIGHTS}


@pytest.mark.parametrize("fit", FITS)
def test_every_stored_parameter_defaults_to_the_table(fit):
    """Each stored parameter is a keyword of the fit whose default is None (or TUNED where None is a value)."""
    params = inspect.signature(FUNCTIONS[fit]).parameters
    for name in fit_defaults(fit):
        assert params[name].default is (TUNED if name in NONE_IS_A_VALUE else None), (fit, name)
    assert params["family"].default == "corpus"


def test_resolve_keeps_given_values_and_none_where_it_is_a_value():
    assert resolve("single", prior=None, weights=TUNED) == {"prior": 4.17e-5, "weights": MOUTH2_WEIGHTS}
    assert resolve("single", prior=0.5, weights=None) == {"prior": 0.5, "weights": None}   # None: thesis weights
    assert resolve("mixture", prior_style=None)["prior_style"] is None                   # None: no style offset
    assert resolve("mixture", prior_style=TUNED)["prior_style"] == 2.02e-6
    assert resolve("pruned", candidates=None)["candidates"] is None                      # None: every pair
    assert resolve("pruned", candidates=TUNED)["candidates"] == 3
    assert resolve("joint", contour="hull") == {"contour": "hull"}                       # not stored: unchanged


def test_copies_do_not_change_the_table():
    d = fit_defaults("single")
    d["weights"]["mouth"] = 99.0
    resolve("joint", weights=TUNED)["weights"]["mouth"] = 99.0
    assert DEFAULTS["corpus"]["single"]["weights"]["mouth"] == 2.0
    assert DEFAULTS["corpus"]["joint"]["weights"]["mouth"] == 1.0


def test_unknown_fit_or_family():
    with pytest.raises(UnknownNameError, match="family"):
        fit_defaults("single", "bfm")
    with pytest.raises(UnknownNameError, match="fit"):
        resolve("nonlinear")
    x = _landmarks(STACK[0, 0], WeakPerspective(2.0, 0.2, 0.0, 0.0, 256, 256))
    with pytest.raises(UnknownNameError):
        fit_single(x, MODEL, DEF, family="bfm")


def test_default_fits_are_the_tuned_fits():
    rng = np.random.default_rng(3)
    ct, cr = WeakPerspective(2.0, 0.3, 0.05, 0.0, 256, 256), WeakPerspective(2.0, -0.2, 0.0, 0.0, 256, 256)
    xt = _landmarks(STACK[1, 1], ct) + rng.normal(0, 1.0, (68, 2))
    xr = _landmarks(STACK[1, 2], cr) + rng.normal(0, 1.0, (68, 2))
    a = fit_single(xt, MODEL, DEF)
    np.testing.assert_array_equal(a.vertices, fit_single(xt, MODEL, DEF, **fit_defaults("single")).vertices)
    # and the table is what decides: the thesis's prior and weights give another fit
    assert np.abs(a.vertices - fit_single(xt, MODEL, DEF, prior=lam(0.5, MODEL, None), weights=None).vertices).max() > 1e-6
    j = fit_joint(xt, xr, EXPR, DEF, pairs=("open", "smile"))
    np.testing.assert_array_equal(j.target.vertices, fit_joint(xt, xr, EXPR, DEF, pairs=("open", "smile"),
                                                               **fit_defaults("joint")).target.vertices)
    m = fit_joint_mixture(xt, xr, EXPR, DEF)
    np.testing.assert_array_equal(m.target.vertices,
                                  fit_joint_mixture(xt, xr, EXPR, DEF, **fit_defaults("mixture")).target.vertices)
    p = joint_fit_pruned(xt, xr, EXPR, DEF, candidates=1)
    assert len(p.pair_errors) == 1
    np.testing.assert_array_equal(p.target.vertices, fit_joint(xt, xr, EXPR, DEF, pairs=p.pair).target.vertices)
