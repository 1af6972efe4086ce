"""Joint fit of linear mixtures of per-expression models (fit_joint_mixture) on the toy head of test_fit."""

import numpy as np
import pytest
from scipy.optimize import approx_fprime

from facegeo.camera import WeakPerspective
from facegeo.errors import InputError, ShapeError, UnknownNameError
from facegeo.fit.joint import _RIDGE
from facegeo.fit.joint import coefficient_map as _coefficient_map
from facegeo.fit.mixture import fit_joint_mixture, mixture_vertices

from facegeo.landmarks import MOUTH2_WEIGHTS, UNIFORM_WEIGHTS
from facegeo.models import build_expression_models
from test_fit import DEF, EXPR, STACK, _angles, _landmarks, lam


def _scene(a_t, a_r, seed=11):
    """Target / reference shapes sum_e a_e (identity w under expression e) and their cameras, landmarks."""
    w = np.random.default_rng(seed).dirichlet(np.ones(len(STACK)))
    vt = np.einsum("e,i,iend->nd", a_t, w, STACK)
    vr = np.einsum("e,i,iend->nd", a_r, w, STACK)
    ct = WeakPerspective(2.0, np.radians(-18), 0.05, 0.0, 250, 256)
    cr = WeakPerspective(2.2, np.radians(12), -0.04, 0.02, 262, 248)
    return vt, vr, ct, cr, _landmarks(vt, ct), _landmarks(vr, cr)


def _rms(a, b):
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, 1))))


@pytest.mark.parametrize("a_t, a_r", [((0.0, 0.6, 0.4), (1.0, 0.0, 0.0)),      # a mixture and the neutral
                                      ((0.0, 1.0, 0.0), (0.0, 0.3, 0.7))])     # a pure expression and a mixture
def test_exact_landmarks_of_a_mixture_recover_it(a_t, a_r):
    a_t, a_r = np.array(a_t), np.array(a_r)
    vt, vr, ct, cr, xt, xr = _scene(a_t, a_r)
    r = fit_joint_mixture(xt, xr, EXPR, DEF, prior=lam(1e-8, EXPR), prior_mixture=lam(1e-8, EXPR),
                          prior_style=None, sparsity=0.0)
    assert r.converged and r.pair == ("mixture", "mixture")
    for res, cam, v, a in ((r.target, ct, vt, a_t), (r.reference, cr, vr, a_r)):
        assert np.abs(_angles(res.camera) - _angles(cam)).max() < 0.05
        assert _rms(res.vertices, v) < 0.1
        np.testing.assert_allclose(res.coefficients, a, atol=0.02)
        assert res.model_name == list(EXPR)[int(np.argmax(a))]
        assert res.rms < 0.05
    assert _rms(r.target.vertices - r.reference.vertices, vt - vr) < 0.1


@pytest.mark.parametrize("sparsity", [0.0, 0.5])
def test_gradient_zero_at_the_solution(sparsity):
    """Noisy landmarks: the returned coefficients minimise the energy for the returned cameras and
    correspondences (derivative along the identity and the free mixture weights ~ 0), with and
    without the L1 term on the weights."""
    vt, vr, ct, cr, xt, xr = _scene(np.array([0.0, 0.6, 0.4]), np.array([0.2, 0.0, 0.8]), seed=12)
    rng = np.random.default_rng(13)
    xs = [xt + rng.normal(0, 1.0, xt.shape), xr + rng.normal(0, 1.0, xr.shape)]
    prior, prior_mixture = 0.3, 2.0
    r = fit_joint_mixture(*xs, EXPR, DEF, prior=lam(prior, EXPR, None), prior_mixture=lam(prior_mixture, EXPR, None),
                          prior_style=None, weights=None, sparsity=lam(sparsity, EXPR, None))
    mdl = list(EXPR.values())
    n_g = mdl[0].training.shape[0]
    from facegeo.fit._solver import check_weights

    wts = check_weights(None)

    def energy(theta):
        g = theta[:n_g]
        e = 0.5 * prior * 2 / len(mdl) * sum(float(np.sum((_coefficient_map(m).T @ g) ** 2)) for m in mdl)
        e += 0.5 * _RIDGE * float(g @ g)
        for i, (res, x) in enumerate(zip((r.target, r.reference), xs)):
            d = theta[n_g + 2 * i:n_g + 2 * i + 2]
            a = np.concatenate([[1 - d.sum()], d])
            lv = res.landmark_vertices
            xyz = (3 * lv[:, None] + np.arange(3)).ravel()
            pts = sum(ai * (m.mean[xyz] + m.training[:, xyz].T @ g) for ai, m in zip(a, mdl)).reshape(-1, 3)
            e += 0.5 * float(np.sum(wts * np.sum(((res.camera.project(pts)[:, :2] - x) / res.camera.scale) ** 2, 1)))
            e += 0.5 * prior_mixture * float(d @ d) + sparsity * float(d.sum())
        return e

    theta = np.concatenate([r.identity, r.target.coefficients[1:], r.reference.coefficients[1:]])
    free = np.concatenate([np.ones(n_g, bool), theta[n_g:] > 1e-6])      # clamped weights sit on a bound
    assert free[n_g:].sum() >= 2
    grad = approx_fprime(theta, energy, 1e-7)
    ref = np.abs(approx_fprime(np.zeros_like(theta), energy, 1e-7)).max()
    assert np.abs(grad[free]).max() < 1e-4 * ref
    # and a different point is worse
    assert energy(theta) < energy(theta + 0.05 * rng.standard_normal(theta.shape))


def _style_stack(seed=5):
    """STACK's subjects with deformations whose shape (not only strength) is the subject's own style."""
    rng = np.random.default_rng(seed)
    mean = STACK[0, 0]
    side, height = mean[:, :1] / 75, mean[:, 1:2] / 100
    deform = STACK[:, 1:] - STACK[:, :1]                                   # (I, 2, n, 3)
    k = rng.uniform(-0.8, 0.8, size=(len(STACK), 2, 1, 2))
    styled = deform * (1 + k[..., :1] * side + k[..., 1:] * height)
    return np.concatenate([STACK[:, :1], STACK[:, :1] + styled], axis=1)


STYLE_STACK = _style_stack()
STYLE_EXPR = build_expression_models(STYLE_STACK, list(EXPR))


def _style_scene(a_t, a_r, seed=21):
    """Shapes of STYLE_STACK's models whose expression deformations come from other subject
    weights than the neutral face (a new person with another's way of moving)."""
    rng = np.random.default_rng(seed)
    w, w2 = rng.dirichlet(np.ones(len(STACK))), rng.dirichlet(np.ones(len(STACK)))
    neutral = np.einsum("i,ind->nd", w, STYLE_STACK[:, 0])
    deform = np.einsum("i,iend->end", w2, STYLE_STACK - STYLE_STACK[:, :1])          # (E, n, 3)
    vt, vr = neutral + np.einsum("e,end->nd", a_t, deform), neutral + np.einsum("e,end->nd", a_r, deform)
    ct = WeakPerspective(2.0, np.radians(-15), 0.05, 0.0, 250, 256)
    cr = WeakPerspective(2.1, np.radians(10), -0.03, 0.02, 262, 248)
    return vt, vr, ct, cr, _landmarks(vt, ct), _landmarks(vr, cr)


def test_style_offset_recovers_deformations_of_another_identity():
    a_t, a_r = np.array([0.0, 0.7, 0.3]), np.array([0.4, 0.0, 0.6])
    vt, vr, ct, cr, xt, xr = _style_scene(a_t, a_r)
    r = fit_joint_mixture(xt, xr, STYLE_EXPR, DEF, prior=lam(1e-8, STYLE_EXPR, UNIFORM_WEIGHTS),
                          prior_mixture=lam(1e-8, STYLE_EXPR, UNIFORM_WEIGHTS), prior_style=lam(1e-8, STYLE_EXPR, UNIFORM_WEIGHTS),
                          sparsity=0.0)
    assert r.converged and r.style is not None and r.style.shape == r.identity.shape
    for res, v in ((r.target, vt), (r.reference, vr)):
        assert _rms(res.vertices, v) < 0.1
        assert res.rms < 0.05
    assert _rms(r.target.vertices - r.reference.vertices, vt - vr) < 0.01
    # one identity for shape and deformations cannot represent the scene
    shared = fit_joint_mixture(xt, xr, STYLE_EXPR, DEF, prior=lam(1e-8, STYLE_EXPR, UNIFORM_WEIGHTS),
                               prior_mixture=lam(1e-8, STYLE_EXPR, UNIFORM_WEIGHTS), prior_style=None,
                               sparsity=0.0)
    assert shared.style is None
    assert _rms(shared.target.vertices - shared.reference.vertices, vt - vr) > 0.05     # measured 0.10


def test_gradient_zero_at_the_solution_with_style():
    vt, vr, ct, cr, xt, xr = _style_scene(np.array([0.0, 0.6, 0.4]), np.array([0.2, 0.0, 0.8]), seed=22)
    rng = np.random.default_rng(23)
    xs = [xt + rng.normal(0, 1.0, xt.shape), xr + rng.normal(0, 1.0, xr.shape)]
    prior, prior_mixture, prior_style = 0.3, 2.0, 0.5
    r = fit_joint_mixture(*xs, STYLE_EXPR, DEF, prior=lam(prior, STYLE_EXPR), prior_mixture=lam(prior_mixture, STYLE_EXPR),
                          prior_style=lam(prior_style, STYLE_EXPR), sparsity=0.0, weights=MOUTH2_WEIGHTS)
    mdl = list(STYLE_EXPR.values())
    n_g = mdl[0].training.shape[0]
    from facegeo.fit._solver import check_weights

    wts = check_weights(MOUTH2_WEIGHTS)          # the weights of the fit above

    def identity_prior(weight, v):
        return 0.5 * weight * 2 / len(mdl) * sum(float(np.sum((_coefficient_map(m).T @ v) ** 2)) for m in mdl) \
            + 0.5 * _RIDGE * float(v @ v)

    def energy(theta):
        g, dl = theta[:n_g], theta[n_g:2 * n_g]
        e = identity_prior(prior, g) + identity_prior(prior_style, dl)
        for i, (res, x) in enumerate(zip((r.target, r.reference), xs)):
            d = theta[2 * n_g + 2 * i:2 * n_g + 2 * i + 2]
            xyz = (3 * res.landmark_vertices[:, None] + np.arange(3)).ravel()
            base = mdl[0].mean[xyz] + mdl[0].training[:, xyz].T @ g
            pts = (base + sum(di * (m.mean[xyz] - mdl[0].mean[xyz] + (m.training[:, xyz] - mdl[0].training[:, xyz]).T
                                    @ (g + dl)) for di, m in zip(d, mdl[1:]))).reshape(-1, 3)
            e += 0.5 * float(np.sum(wts * np.sum(((res.camera.project(pts)[:, :2] - x) / res.camera.scale) ** 2, 1)))
            e += 0.5 * prior_mixture * float(d @ d)
        return e

    theta = np.concatenate([r.identity, r.style, r.target.coefficients[1:], r.reference.coefficients[1:]])
    free = np.concatenate([np.ones(2 * n_g, bool), theta[2 * n_g:] > 1e-6])
    assert free[2 * n_g:].sum() >= 2
    grad = approx_fprime(theta, energy, 1e-7)
    ref = np.abs(approx_fprime(np.zeros_like(theta), energy, 1e-7)).max()
    assert np.abs(grad[free]).max() < 1e-4 * ref
    assert energy(theta) < energy(theta + 0.05 * rng.standard_normal(theta.shape))


def test_mixture_weights_sum_to_one_and_are_not_negative():
    vt, vr, ct, cr, xt, xr = _scene(np.array([0.0, 0.5, 0.5]), np.array([1.0, 0.0, 0.0]), seed=14)
    rng = np.random.default_rng(15)
    r = fit_joint_mixture(xt + rng.normal(0, 2.0, xt.shape), xr + rng.normal(0, 2.0, xr.shape), EXPR, DEF,
                          prior=lam(0.1, EXPR, UNIFORM_WEIGHTS), prior_mixture=lam(0.1, EXPR, UNIFORM_WEIGHTS))
    for res in (r.target, r.reference):
        assert abs(res.coefficients.sum() - 1) < 1e-9
        assert res.coefficients[1:].min() > -1e-3
    # the reference's free fit wants a negative 'open' weight: the active set holds it at exactly 0
    assert r.reference.coefficients[1] == 0.0


def test_sparsity_drops_weak_expressions():
    """A weak third expression in noisy landmarks: the L1 term sets small weights to exactly 0 and
    shrinks the total weight, never raising any weight."""
    vt, vr, ct, cr, xt, xr = _scene(np.array([0.0, 0.7, 0.3]), np.array([0.6, 0.3, 0.1]), seed=18)
    rng = np.random.default_rng(19)
    xs = (xt + rng.normal(0, 1.0, xt.shape), xr + rng.normal(0, 1.0, xr.shape))
    kw = dict(prior=lam(0.1, EXPR, UNIFORM_WEIGHTS), prior_mixture=lam(0.1, EXPR, UNIFORM_WEIGHTS), prior_style=None)
    plain = fit_joint_mixture(*xs, EXPR, DEF, sparsity=0.0, **kw)
    sparse = fit_joint_mixture(*xs, EXPR, DEF, sparsity=lam(20.0, EXPR, UNIFORM_WEIGHTS), **kw)
    for p, q in ((plain.target, sparse.target), (plain.reference, sparse.reference)):
        assert q.coefficients[1:].sum() < p.coefficients[1:].sum()
        assert abs(q.coefficients.sum() - 1) < 1e-9 and q.coefficients[1:].min() >= 0
    zeros = lambda r: int(np.sum(r.target.coefficients[1:] == 0) + np.sum(r.reference.coefficients[1:] == 0))  # noqa: E731
    assert zeros(sparse) > zeros(plain)


def test_mixture_input_errors():
    x = _landmarks(STACK[0, 0], WeakPerspective(2.0, 0.0, 0.0, 0.0, 256, 256))
    with pytest.raises(UnknownNameError):
        fit_joint_mixture(x, x, EXPR, DEF, neutral="rest")
    with pytest.raises(InputError):
        fit_joint_mixture(x, x, EXPR, DEF, prior_mixture=-1.0)
    with pytest.raises(InputError):
        fit_joint_mixture(x, x, EXPR, DEF, prior_style=-1.0)
    with pytest.raises(InputError):
        fit_joint_mixture(x, x, EXPR, DEF, sparsity=-1.0)
    with pytest.raises(InputError):
        fit_joint_mixture(x, x, EXPR, DEF, prior_mixture=0.0, sparsity=1.0)
    with pytest.raises(ShapeError):
        fit_joint_mixture(x[:10], x, EXPR, DEF)


def test_mixture_vertices_rebuild_the_fit_and_take_other_weights():
    vt, vr, ct, cr, xt, xr = _scene(np.array([0.0, 0.6, 0.4]), np.array([0.2, 0.0, 0.8]), seed=16)
    rng = np.random.default_rng(17)
    r = fit_joint_mixture(xt + rng.normal(0, 1.0, xt.shape), xr + rng.normal(0, 1.0, xr.shape), EXPR, DEF)
    assert r.style is not None
    for res in (r.target, r.reference):
        np.testing.assert_allclose(mixture_vertices(EXPR, res.coefficients, r.identity, r.style), res.vertices,
                                   atol=1e-9)
    # a one-hot weight with identity = training subject k and no style is that subject's training shape
    k, e = 2, 1
    n_sub = STACK.shape[0]
    gamma = np.zeros(n_sub)
    gamma[k] = 1.0                            # mean + (S_k - mean): subject k
    onehot = np.eye(len(EXPR))[e]
    np.testing.assert_allclose(mixture_vertices(EXPR, onehot, gamma), STACK[k, e], atol=1e-9)
    with pytest.raises(ShapeError):
        mixture_vertices(EXPR, onehot[:2], gamma)
    with pytest.raises(UnknownNameError):
        mixture_vertices(EXPR, onehot, gamma, neutral="rest")
