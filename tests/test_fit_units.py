"""Priors in the model's own units (issue 13): one dimensionless prior means the same for any model,
and the fits report the shape's Mahalanobis norm with an implausible-fit flag."""

import numpy as np
import pytest
from scipy.stats import chi

from facegeo.camera import WeakPerspective
from facegeo.fit import fit_joint_mixture, fit_joint_tensor, fit_single
from facegeo.fit.results import mahalanobis, plausibility_limit
from facegeo.landmarks import UNIFORM_WEIGHTS
from facegeo.models import PCAModel, build_tensor
from test_fit import DEF, EXPR, MODEL, STACK, _angles, _landmarks

PRIOR = 3e-5        # dimensionless; about the corpus's tuned single-fit value


def _noisy_scene(seed=4, scale=2.0):
    rng = np.random.default_rng(seed)
    v = MODEL.shape(rng.standard_normal(MODEL.n_components))
    cam = WeakPerspective(scale, np.radians(18), np.radians(-5), 0.02, 250, 260)
    return _landmarks(v, cam) + rng.normal(0, 1.5, (68, 2))


def test_prior_does_not_depend_on_the_model_length_unit():
    """The same head in centimetres, seen at the same pixels: the same coefficients and pose for the
    same prior (in mm^2 units the prior would have had to change by 100x)."""
    x = _noisy_scene()
    cm = PCAModel(MODEL.mean / 10, MODEL.basis, MODEL.stddev / 10, "cm")
    a = fit_single(x, MODEL, DEF, prior=PRIOR, weights=UNIFORM_WEIGHTS)
    b = fit_single(x, cm, DEF, prior=PRIOR, weights=UNIFORM_WEIGHTS)
    np.testing.assert_allclose(b.coefficients, a.coefficients, atol=1e-6)
    np.testing.assert_allclose(_angles(b.camera), _angles(a.camera), atol=1e-6)
    assert b.camera.scale == pytest.approx(10 * a.camera.scale, rel=1e-6)
    # and the prior does act: a 100x stronger one gives another fit
    c = fit_single(x, MODEL, DEF, prior=100 * PRIOR, weights=UNIFORM_WEIGHTS)
    assert np.linalg.norm(c.coefficients) < 0.9 * np.linalg.norm(a.coefficients)


def test_prior_does_not_depend_on_the_scale_of_the_weights():
    x = _noisy_scene(seed=6)
    a = fit_single(x, MODEL, DEF, prior=PRIOR, weights=UNIFORM_WEIGHTS)
    b = fit_single(x, MODEL, DEF, prior=PRIOR, weights=dict.fromkeys(UNIFORM_WEIGHTS, 3.0))
    np.testing.assert_allclose(b.coefficients, a.coefficients, atol=1e-6)


def test_mahalanobis_norm_and_limit():
    assert plausibility_limit(63) == pytest.approx(chi.ppf(0.99, 63))
    assert plausibility_limit(10) == pytest.approx(4.8176, abs=1e-3)
    norm, limit, flag = mahalanobis(np.full(10, 2.0))
    assert norm == pytest.approx(np.sqrt(40)) and limit == pytest.approx(chi.ppf(0.99, 10)) and flag
    assert not mahalanobis(np.full(10, 1.0))[2]
    # faces drawn from the prior stay under the limit about 99 % of the time
    c = np.random.default_rng(0).standard_normal((4000, 10))
    assert np.mean([mahalanobis(ci)[2] for ci in c]) == pytest.approx(0.01, abs=0.006)


def test_single_fit_flags_an_implausible_face():
    rng = np.random.default_rng(8)
    cam = WeakPerspective(2.0, np.radians(10), 0.0, 0.0, 256, 256)
    typical = rng.standard_normal(MODEL.n_components)
    tiny = 1e-12
    for c, expect in ((typical, False), (4.0 * typical / np.linalg.norm(typical) * plausibility_limit(10), True)):
        r = fit_single(_landmarks(MODEL.shape(c), cam), MODEL, DEF, prior=tiny)
        assert r.mahalanobis == pytest.approx(np.linalg.norm(r.coefficients))
        assert r.mahalanobis == pytest.approx(np.linalg.norm(c), rel=0.05)
        assert r.mahalanobis_limit == pytest.approx(plausibility_limit(10))
        assert r.implausible is expect


def test_joint_fits_report_the_identity_norm():
    ct, cr = WeakPerspective(2.0, 0.3, 0.05, 0.0, 256, 256), WeakPerspective(2.0, -0.2, 0.0, 0.0, 256, 256)
    xt, xr = _landmarks(STACK[1, 1], ct), _landmarks(STACK[1, 2], cr)
    m = fit_joint_mixture(xt, xr, EXPR, DEF)
    assert np.isfinite(m.target.mahalanobis) and m.target.mahalanobis == m.reference.mahalanobis
    t = build_tensor(STACK, expressions=["neutral", "open", "smile"])
    j = fit_joint_tensor(xt, xr, t, DEF)
    mu, sd = t.identity_prior()
    assert j.target.mahalanobis == pytest.approx(np.linalg.norm((j.identity - mu) / sd))


def test_cli_warns_on_an_implausible_fit(capsys):
    from facegeo.cli.fit import _plausibility, _warn_implausible

    cam = WeakPerspective(2.0, np.radians(10), 0.0, 0.0, 256, 256)
    c = np.full(MODEL.n_components, 3.0)                           # |c| = 9.5 > 4.8
    r = fit_single(_landmarks(MODEL.shape(c), cam), MODEL, DEF, prior=1e-12)
    _warn_implausible("", r)
    assert "implausible" in capsys.readouterr().err
    assert _plausibility(r)["implausible"] is True and _plausibility(r)["mahalanobis_sd"] > 9


def test_plausibility_limit_is_the_chi_quantile():
    """The limit equals scipy.stats.chi.ppf (computed here without importing scipy.stats there)."""
    from scipy.stats import chi

    from facegeo.fit.results import plausibility_limit

    for k in (1, 5, 31, 63):
        assert abs(plausibility_limit(k) - chi.ppf(0.99, k)) < 1e-9
    assert plausibility_limit(0) == 0.0
