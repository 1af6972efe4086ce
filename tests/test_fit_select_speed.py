"""The fast model selection of ``fit_single`` (``full_fits``): ranking stage, shared-basis solves, warm refits."""

import numpy as np
import pytest

from facegeo.camera import WeakPerspective
from facegeo.errors import InputError, UnknownNameError
from facegeo.fit import fit_single
from facegeo.fit._solver import (Photo, _LMProblem, alternate, check_weights, landmark_rows, linear_shape,
                                 solve_spd)
from facegeo.fit.defaults import SELECTION_FULL_FITS, TUNED, resolve_selection
from facegeo.fit.single import _same_basis_groups, model_rows, rank_models
from facegeo.landmarks import MOUTH2_WEIGHTS
from facegeo.models import PCAModel

from test_fit import DEF, EXPR, MODEL, _landmarks, lam

ROWS = landmark_rows(DEF)
W = check_weights(MOUTH2_WEIGHTS)


def _shifted(name, field_seed, amplitude=6.0):
    """MODEL's basis with its mean moved by a smooth field (an 'expression' of a shared identity space)."""
    mean = MODEL.mean.reshape(-1, 3)
    rng = np.random.default_rng(field_seed)
    a = rng.normal(size=(3, 3))
    field = amplitude * np.tanh((mean / np.array([75.0, 100.0, 90.0])) @ a)
    return PCAModel((mean + field).ravel(), MODEL.basis, MODEL.stddev, name)


SHARED = {"neutral": MODEL, "a": _shifted("a", 1), "b": _shifted("b", 2), "c": _shifted("c", 3)}
CAM = WeakPerspective(2.0, 0.25, -0.05, 0.03, 256, 250)


def _photo(x, camera=CAM):
    ph = Photo(x, W, ROWS, "closest", True)
    ph.camera = camera
    return ph


def test_rank_models_is_the_closed_form_minimiser():
    x = _landmarks(SHARED["b"].shape(np.random.default_rng(5).standard_normal(10) * 0.7), CAM)
    x = x + np.random.default_rng(6).normal(0.0, 0.5, x.shape)
    ph = _photo(x, WeakPerspective(2.05, 0.22, -0.03, 0.0, 254, 252))      # not the true camera
    prior = 50.0
    rms, coef = rank_models(ph, SHARED, prior)
    assert set(rms) == set(SHARED) == set(coef)
    for name, model in SHARED.items():
        mean_c, jac_c = model_rows(model, ROWS)
        h, g = ph.normal_equations(mean_c, jac_c)                             # the solver's own normal equations
        theta = solve_spd(h + prior * np.eye(len(h)), g)
        np.testing.assert_allclose(coef[name], theta, rtol=1e-9, atol=1e-9)
        expected = np.sqrt(np.mean(ph.residuals(linear_shape(mean_c, jac_c, theta)) ** 2))
        assert rms[name] == pytest.approx(expected, rel=1e-9)
    assert not np.allclose(coef["a"], coef["b"])
    # at the true camera and matched jaw, the generating model ranks first
    ph = _photo(x)
    ph.rematch(SHARED["b"].shape()[ROWS.cand])
    rms, _ = rank_models(ph, SHARED, prior)
    assert min(rms, key=rms.get) == "b"


def test_models_of_one_basis_share_a_solve_and_others_do_not():
    other = PCAModel(MODEL.mean, np.linalg.qr(MODEL.basis[:, ::-1])[0], MODEL.stddev, "other")
    models = {**SHARED, "other": other}
    jacs = [model_rows(m, ROWS)[1] for m in models.values()]
    assert _same_basis_groups(jacs) == [[0, 1, 2, 3], [4]]
    assert _same_basis_groups(jacs) is _same_basis_groups(jacs)             # cached on the arrays
    x = _landmarks(SHARED["c"].shape(), CAM)
    ph = _photo(x)
    together, _ = rank_models(ph, models, 10.0)
    for name, model in models.items():                                      # one model at a time: its own group
        alone, _ = rank_models(ph, {name: model}, 10.0)
        assert alone[name] == pytest.approx(together[name], rel=1e-10)


@pytest.mark.parametrize("truth", ["a", "c"])
def test_fast_selection_picks_the_generating_model(truth):
    v = SHARED[truth].shape(np.random.default_rng(7).standard_normal(10) * 0.5)
    x = _landmarks(v, CAM)
    prior = lam(1e-6, SHARED)
    exact = fit_single(x, SHARED, DEF, prior=prior, contour="closest", full_fits=None)
    fast = fit_single(x, SHARED, DEF, prior=prior, contour="closest", full_fits=2)
    one = fit_single(x, SHARED, DEF, prior=prior, contour="closest", full_fits=1)
    assert exact.model_name == fast.model_name == one.model_name == truth
    assert set(fast.model_errors) == set(one.model_errors) == set(SHARED)   # every model ranked
    assert fast.rms == pytest.approx(fast.model_errors[truth]) and fast.rms < 1e-3
    np.testing.assert_allclose(fast.vertices, exact.vertices, atol=1e-3)     # the same optimum, warm or cold
    assert all(fast.model_errors[n] > 10 * fast.rms for n in SHARED if n != truth)


def test_full_fits_default_per_family():
    x = _landmarks(SHARED["a"].shape(), CAM)
    assert resolve_selection("corpus") is None and resolve_selection("sfm") == SELECTION_FULL_FITS["sfm"] >= 2
    # the corpus family fits every model fully: the default equals full_fits=None
    a = fit_single(x, EXPR, DEF)
    b = fit_single(x, EXPR, DEF, full_fits=None)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert a.model_errors == b.model_errors
    # a full_fits of at least the number of models is the full selection too
    c = fit_single(x, EXPR, DEF, full_fits=len(EXPR))
    np.testing.assert_array_equal(a.vertices, c.vertices)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_full_fits_input_errors(bad):
    with pytest.raises(InputError):
        resolve_selection("sfm", bad)
    with pytest.raises(InputError):
        fit_single(_landmarks(MODEL.shape(), CAM), SHARED, DEF, full_fits=bad)


def test_full_fits_unknown_family():
    with pytest.raises(UnknownNameError):
        resolve_selection("bfm", TUNED)
    assert resolve_selection("bfm", 3) == 3                                 # a given value needs no family entry


def test_warm_alternate_from_the_optimum_stays_there():
    x = _landmarks(SHARED["a"].shape(np.random.default_rng(3).standard_normal(10) * 0.5), CAM)
    x = x + np.random.default_rng(4).normal(0.0, 0.3, x.shape)
    mean_c, jac_c = model_rows(SHARED["a"], ROWS)
    k = jac_c.shape[2]
    rows, rhs = np.sqrt(20.0) * np.eye(k), np.zeros(k)
    cold = Photo(x, W, ROWS, "closest", True)
    theta, it, conv = alternate([cold], [(mean_c, jac_c)], rows, rhs, np.zeros(k), max_iterations=30, tol=1e-3,
                                method="lm")
    assert conv
    warm = Photo(x, W, ROWS, "closest", True)
    warm.camera, warm.sel = cold.camera, cold.sel.copy()
    theta2, it2, conv2 = alternate([warm], [(mean_c, jac_c)], rows, rhs, theta, max_iterations=30, tol=1e-3,
                                   method="lm", warm=True)
    assert conv2 and it2 == 1
    np.testing.assert_allclose(theta2, theta, atol=1e-4)
    np.testing.assert_array_equal(warm.sel, cold.sel)


def test_diagonal_prior_gives_the_general_normal_equations():
    """The LM's diagonal-prior shortcut against the same prior given as non-square rows (general path)."""
    x = _landmarks(MODEL.shape(np.random.default_rng(9).standard_normal(10)), CAM)
    mean_c, jac_c = model_rows(MODEL, ROWS)
    k = jac_c.shape[2]
    d = np.linspace(1.0, 3.0, k)
    theta0 = np.random.default_rng(10).standard_normal(k)
    rhs = np.random.default_rng(11).standard_normal(k)
    out = []
    for prior_rows, prior_rhs in [(np.diag(d), rhs), (np.vstack([np.diag(d), np.zeros((1, k))]), np.append(rhs, 0.0))]:
        ph = _photo(x)
        problem = _LMProblem([ph], [(mean_c, jac_c)], prior_rows, prior_rhs, theta0)
        p = problem.start(theta0)
        cost = problem.cost(p)
        out.append((cost, *problem.normal(p)))
    assert out[0][0] == pytest.approx(out[1][0], rel=1e-12)
    np.testing.assert_allclose(out[0][1], out[1][1], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(out[0][2], out[1][2], rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("full_fits", [None, 2])
def test_zero_weight_landmarks_do_not_vote_on_the_model(full_fits):
    # a landmark left out of the fit by weight 0 (as the leave-one-group-out evaluation does) must not
    # choose the model either: moving the left-out mouth changes neither the choice nor the coefficients
    x = _landmarks(SHARED["b"].shape(np.random.default_rng(7).standard_normal(10) * 0.5), CAM)
    w = W.copy()
    w[48:] = 0.0
    moved = x.copy()
    moved[48:] += (6.0, 9.0)
    fits = [fit_single(p, SHARED, DEF, weights=w, prior=0.5, full_fits=full_fits) for p in (x, moved)]
    assert fits[0].model_name == fits[1].model_name == "b"
    np.testing.assert_allclose(fits[0].coefficients, fits[1].coefficients, rtol=0, atol=1e-9)
    assert fits[0].model_errors == pytest.approx(fits[1].model_errors, rel=1e-9)

def _counting_normal(monkeypatch):
    calls = []
    original = _LMProblem.normal

    def normal(self, p):
        calls.append(1)
        return original(self, p)
    monkeypatch.setattr(_LMProblem, "normal", normal)
    return calls


def test_lm_rtol_stops_earlier_near_the_same_optimum(monkeypatch):
    x = _landmarks(SHARED["a"].shape(np.random.default_rng(12).standard_normal(10) * 0.5), CAM)
    x = x + np.random.default_rng(13).normal(0.0, 0.5, x.shape)
    mean_c, jac_c = model_rows(SHARED["a"], ROWS)
    k = jac_c.shape[2]
    calls = _counting_normal(monkeypatch)
    out = {}
    for rtol in (1e-9, 1e-4, 1.0):
        calls.clear()
        ph = Photo(x, W, ROWS, "closest", True)
        theta, it, conv = alternate([ph], [(mean_c, jac_c)], np.sqrt(20.0) * np.eye(k), np.zeros(k), np.zeros(k),
                                    max_iterations=30, tol=1e-3, method="lm", rtol=rtol)
        out[rtol] = (len(calls), theta, ph.residuals(linear_shape(mean_c, jac_c, theta)))
    assert out[1.0][0] < out[1e-4][0] < out[1e-9][0]       # each solve stops at its first step that gains < rtol
    np.testing.assert_allclose(out[1e-4][1], out[1e-9][1], atol=0.05)
    np.testing.assert_allclose(out[1e-4][2], out[1e-9][2], atol=0.05)    # px


def test_normal_equations_do_not_depend_on_the_previous_call():
    """The Jacobian buffer is reused between calls (translation columns written once per solve): a second call
    at other parameters gives what a fresh problem's first call gives there."""
    x = _landmarks(MODEL.shape(np.random.default_rng(14).standard_normal(10)), CAM)
    mean_c, jac_c = model_rows(MODEL, ROWS)
    k = jac_c.shape[2]
    theta0 = np.random.default_rng(15).standard_normal(k) * 0.3
    prior = (np.sqrt(3.0) * np.eye(k), np.zeros(k))
    used = _LMProblem([_photo(x)], [(mean_c, jac_c)], *prior, theta0)
    p = used.start(theta0)
    used.cost(p)
    used.normal(p)
    q = p + np.random.default_rng(16).normal(0.0, 0.02, p.shape)
    used.cost(q)
    fresh = _LMProblem([_photo(x)], [(mean_c, jac_c)], *prior, theta0)
    fresh.cost(q)
    for a, b in zip(used.normal(q), fresh.normal(q)):
        np.testing.assert_array_equal(a, b)
    # and the Jacobian is the residuals' derivative (forward differences)
    h, r0, jac = 1e-6, used.r.copy(), used.jac.copy()
    for col in (0, 3, 4, 5, 6 + 2):
        dq = q.copy()
        dq[col] += h
        used.cost(dq)
        np.testing.assert_allclose((used.r - r0) / h, jac[:, col], atol=1e-4)
