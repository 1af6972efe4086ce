"""Joint fits of two photos of one person (thesis Algorithm 7, Eqs. 3.9-3.15; chapter 4's tensor).

Per-expression models (:func:`fit_joint`): photo ``p`` uses expression model ``e_p`` with mean
``m_p`` and mean-centred training shapes ``S_p`` (``(3n, M)``, column ``i`` = subject ``i``). One
identity vector ``gamma`` (M,) is shared: ``s_p = m_p + S_p gamma``. In the model's
standard-normal units ``c_p = Q_p^T gamma`` with ``Q_p = S_p^T V_p / stddev_p`` (``(M, k)``), so
the energy is::

    E(gamma) = sum_p [ 1/2 sum_k w_k |P_p(m_pk + S_pk gamma) - x_pk|^2 / s_p^2 + prior/2 |Q_p^T gamma|^2 ]

and, cameras fixed, its normal equations are (the corrected Eq. 3.13/3.14)::

    sum_p [ sum_k w_k (A_pk)^T A_pk / s_p^2 + prior Q_p Q_p^T ] gamma = sum_p sum_k w_k (A_pk)^T b_pk / s_p^2

with ``A_pk = P_p S_pk`` (2 x M, the linear part of the projection applied to the landmark's
three rows of ``S_p``) and ``b_pk = x_pk - t_p - P_p m_pk``. A tiny ridge (``1e-6 |gamma|^2``) fixes
the direction that the mean-centred training shapes cannot see. The expression pair is chosen
by fitting every pair (``pairs="all"``, minimum RMS over both photos) or, as the thesis does,
from the single-image model selection of each photo (``pairs="select"``).

Tensor model (:func:`fit_joint_tensor`, beyond the thesis's chapter 3): shared identity
coefficients ``gamma``, continuous expression coefficients ``beta_p`` per photo (so mixtures of
expressions are representable). Alternating least squares first (gamma with the betas fixed,
then each beta with gamma fixed, each step jointly with the cameras, see
:func:`facegeo.fit.single.lm_solve`), then, because ALS converges slowly, Levenberg-Marquardt
on all coefficients and cameras together with jaw re-matching. Priors are Gaussian on the
coefficients with the mean and spread of the training identities / expressions (Eqs. 4.4-4.5
with the correction of Eq. 4.11: ``+ lambda_gamma`` on the identity block).
"""

from __future__ import annotations

import itertools
import weakref
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, UnknownNameError
from ..landmarks.definition import LandmarkDefinition
from ..models.pca import PCAModel
from ..models.tensor import TensorModel
from .single import (FitResult, Photo, alternate, check_landmarks, check_weights, finish, fit_single,
                     landmark_rows, lm_solve, normal_equations, solve_spd)

__all__ = ["JointFitResult", "fit_joint", "fit_joint_tensor", "fit_tensor", "joint_energy", "solve_identity"]

_RIDGE = 1e-6


@dataclass(frozen=True)
class JointFitResult:
    """Result of a joint fit of a target and a reference photo.

    Attributes
    ----------
    target, reference : FitResult
        Per-photo results (``model_name`` = the expression model; for the tensor fit
        ``"tensor"`` and ``coefficients`` = that photo's expression coefficients).
    identity : (M,) or (I',) float64
        Shared identity coefficients (training-subject weights, or tensor identity coefficients).
    pair : (str, str)
        Expression models of (target, reference) ("tensor", "tensor" for the tensor fit).
    pair_errors : dict "target|reference" -> float
        RMS (px, over both photos' 68 landmarks) of every pair tried.
    rms : float, px
    iterations : int
    converged : bool
    """

    target: FitResult
    reference: FitResult
    identity: np.ndarray
    pair: tuple
    pair_errors: dict = field(default_factory=dict)
    rms: float = 0.0
    iterations: int = 0
    converged: bool = False


_Q_CACHE: dict[int, tuple] = {}


def _coefficient_map(model: PCAModel) -> np.ndarray:
    """``(M, k)`` Q with standard-normal coefficients ``c = Q^T gamma`` (cached per model)."""
    hit = _Q_CACHE.get(id(model))
    if hit is not None and hit[0]() is model:
        return hit[1]
    if model.training is None:
        raise InputError(f"model {model.name!r} keeps no training shapes (build it with "
                         "build_expression_models or keep_training=True)")
    sd = np.where(model.stddev > 0, model.stddev, 1.0)
    q = (model.training @ model.basis) / sd
    _Q_CACHE[id(model)] = (weakref.ref(model), q)
    return q


def _linear(model: PCAModel, rows) -> tuple[np.ndarray, np.ndarray]:
    mean_c = model.mean[rows.xyz].reshape(-1, 3)
    jac_c = np.ascontiguousarray(model.training[:, rows.xyz].T).reshape(len(rows.cand), 3, -1)
    return mean_c, jac_c


def _prior(models: list[PCAModel], prior: float) -> tuple[np.ndarray, np.ndarray]:
    m = models[0].training.shape[0]
    blocks = [np.sqrt(prior) * _coefficient_map(mdl).T for mdl in models] + [np.sqrt(_RIDGE) * np.eye(m)]
    rows = np.vstack(blocks)
    return rows, np.zeros(len(rows))


def joint_energy(gamma, landmarks_list, cameras, models: list[PCAModel], landmark_vertices_list,
                 weights, prior: float) -> float:
    """The joint energy of the module docstring for given cameras and correspondences.

    ``landmark_vertices_list``: per photo the (68,) vertex per landmark. For checks and tests.
    """
    w = check_weights(weights)
    e = 0.0
    for x, cam, mdl, lv in zip(landmarks_list, cameras, models, landmark_vertices_list):
        xyz = (3 * np.asarray(lv)[:, None] + np.arange(3)).ravel()
        pts = (mdl.mean[xyz] + mdl.training[:, xyz].T @ gamma).reshape(-1, 3)
        r = (cam.project(pts)[:, :2] - x) / cam.scale
        e += 0.5 * float(np.sum(w * np.sum(r ** 2, axis=1)))
        e += 0.5 * prior * float(np.sum((_coefficient_map(mdl).T @ gamma) ** 2))
    return e + 0.5 * _RIDGE * float(gamma @ gamma)


def solve_identity(landmarks_list, cameras, models: list[PCAModel], landmark_vertices_list, weights,
                   prior: float) -> np.ndarray:
    """Closed-form shared identity ``gamma`` (M,) for fixed cameras and correspondences.

    Solves the normal equations of the module docstring (corrected Eqs. 3.13-3.15); minimises
    :func:`joint_energy`.
    """
    w = check_weights(weights)
    m0 = models[0].training.shape[0]
    h = _RIDGE * np.eye(m0)
    g = np.zeros(m0)
    for x, cam, mdl, lv in zip(landmarks_list, cameras, models, landmark_vertices_list):
        xyz = (3 * np.asarray(lv)[:, None] + np.arange(3)).ravel()
        mean_sel = mdl.mean[xyz].reshape(-1, 3)
        jac_sel = np.ascontiguousarray(mdl.training[:, xyz].T).reshape(len(lv), 3, -1)
        hh, gg = normal_equations(cam, check_landmarks("landmarks", x), w, mean_sel, jac_sel)
        q = _coefficient_map(mdl)
        h += hh + prior * q @ q.T
        g += gg
    return solve_spd(h, g)


def _check_models(models) -> dict:
    if not isinstance(models, dict) or not models or not all(isinstance(m, PCAModel) for m in models.values()):
        raise InputError("expression_models: expected a non-empty dict name -> PCAModel")
    sizes = {m.training.shape if m.training is not None else None for m in models.values()}
    if None in sizes:
        raise InputError("expression_models: every model must keep its training shapes")
    if len(sizes) != 1:
        raise InputError(f"expression_models: training shapes differ in shape: {sorted(sizes)}")
    return models


def _joint_pair(xs, w, rows, models, prior, max_iterations, tol, contour, method):
    photos = [Photo(x, w, rows, contour, True) for x in xs]
    linear = [_linear(m, rows) for m in models]
    pr, rhs = _prior(models, prior)
    gamma, it, conv = alternate(photos, linear, pr, rhs, np.zeros(pr.shape[1]),
                                max_iterations=max_iterations, tol=tol, method=method)
    res = np.concatenate([ph.residuals(m + j @ gamma) for ph, (m, j) in zip(photos, linear)])
    return photos, gamma, it, conv, float(np.sqrt(np.mean(res ** 2)))


def fit_joint(landmarks_target, landmarks_reference, expression_models: dict, definition: LandmarkDefinition,
              *, weights=None, prior: float = 0.5, pairs="all", max_iterations: int = 30, tol: float = 1e-3,
              contour: str = "closest", method: str = "lm") -> JointFitResult:
    """Jointly fit two photos of one person with per-expression models (Algorithm 7).

    Parameters
    ----------
    landmarks_target, landmarks_reference : (68, 2) float, px
    expression_models : dict str -> PCAModel
        Models from :func:`facegeo.models.build_expression_models` (training shapes kept,
        subject ``i`` in row ``i`` of each).
    pairs : "all" | "select" | (str, str)
        Try every expression pair, take each photo's single-fit selection, or use this pair.
    weights, prior, max_iterations, tol, contour, method
        As in :func:`facegeo.fit.fit_single`.
    """
    xs = [check_landmarks("landmarks_target", landmarks_target),
          check_landmarks("landmarks_reference", landmarks_reference)]
    w = check_weights(weights)
    models = _check_models(expression_models)
    rows = landmark_rows(definition)
    rows.check_vertices(next(iter(models.values())).n_vertices)
    if isinstance(pairs, str) and pairs == "all":
        todo = list(itertools.product(models, models))
    elif isinstance(pairs, str) and pairs == "select":
        sel = [fit_single(x, models, definition, weights=w, prior=prior, contour=contour).model_name for x in xs]
        todo = [tuple(sel)]
    elif isinstance(pairs, (tuple, list)) and len(pairs) == 2:
        for p in pairs:
            if p not in models:
                raise UnknownNameError(f"pairs: unknown expression model {p!r}; known: {', '.join(models)}")
        todo = [tuple(pairs)]
    else:
        raise InputError(f"pairs: expected 'all', 'select' or a (target, reference) pair, got {pairs!r}")
    best = None
    errors = {}
    for et, er in todo:
        out = _joint_pair(xs, w, rows, [models[et], models[er]], float(prior), int(max_iterations),
                          float(tol), contour, method)
        errors[f"{et}|{er}"] = out[-1]
        if best is None or out[-1] < best[0][-1]:
            best = (out, (et, er))
    (photos, gamma, it, conv, rms), pair = best
    results = []
    for ph, name in zip(photos, pair):
        m = models[name]
        verts = (m.mean + m.training.T @ gamma).reshape(-1, 3)
        results.append(finish(ph, verts, _coefficient_map(m).T @ gamma, name, it, conv))
    return JointFitResult(results[0], results[1], gamma, pair, errors, rms, it, conv)


# ----------------------------------------------------------------------------- tensor

def fit_tensor(landmarks_list, tensor: TensorModel, definition: LandmarkDefinition, *, weights=None,
               prior_identity: float = 10.0, prior_expression: float = 10.0, max_iterations: int = 30,
               tol: float = 1e-3, contour: str = "closest", als_sweeps: int = 2):
    """Fit any number of photos of one person with a tensor model (shared identity).

    ``prior_identity`` / ``prior_expression`` weigh ``|(gamma - mean) / sd|^2`` and
    ``|(beta_p - mean) / sd|^2`` over the training identities' / expressions' coefficients
    (defaults chosen on the rendered ground truth). ``als_sweeps`` alternating sweeps
    (identity with the expressions fixed, then each photo's
    expression with the identity fixed, cameras refined in each) start the fit; then every
    pass solves all coefficients and cameras together and re-matches the jaw, until the
    correspondences stop changing.

    Returns ``(results, identity, iterations, converged)``: a list of FitResult (coefficients
    = expression coefficients ``(E',)``), the ``(I',)`` identity coefficients.
    """
    if not isinstance(tensor, TensorModel):
        raise InputError(f"tensor: expected a TensorModel, got {type(tensor).__name__}")
    xs = [check_landmarks(f"landmarks[{i}]", x) for i, x in enumerate(landmarks_list)]
    if not xs:
        raise InputError("landmarks_list: expected at least one (68, 2) landmark array")
    w = check_weights(weights)
    rows = landmark_rows(definition)
    rows.check_vertices(tensor.n_vertices)
    mean_c = tensor.mean[rows.xyz].reshape(-1, 3)
    core_c = tensor.core[rows.xyz].reshape(len(rows.cand), 3, tensor.n_expression, tensor.n_identity)
    mu_g, sd_g = tensor.identity_prior()
    mu_b, sd_b = tensor.expression_prior()
    pr_g = np.sqrt(prior_identity) * np.diag(1 / sd_g), np.sqrt(prior_identity) * mu_g / sd_g
    pr_b = np.sqrt(prior_expression) * np.diag(1 / sd_b), np.sqrt(prior_expression) * mu_b / sd_b
    gamma = mu_g.copy()
    betas = [tensor.neutral_coefficients for _ in xs]
    photos = [Photo(x, w, rows, contour, True) for x in xs]

    def shape_c(b, g):
        return mean_c + np.einsum("qdei,e,i->qd", core_c, b, g)

    shapes = [shape_c(b, gamma) for b in betas]
    for ph, sc in zip(photos, shapes):
        ph.update(sc)
    n_g, n_b, n_p = tensor.n_identity, tensor.n_expression, len(xs)
    # joint parameter vector theta = [gamma, beta_1, ..., beta_P] for the final polish
    prior_rows = np.zeros((n_g + n_p * n_b, n_g + n_p * n_b))
    prior_rows[:n_g, :n_g] = pr_g[0]
    prior_rhs = np.concatenate([pr_g[1]] + [pr_b[1]] * n_p)
    for i in range(n_p):
        sl = slice(n_g + i * n_b, n_g + (i + 1) * n_b)
        prior_rows[sl, sl] = pr_b[0]

    def bilinear(i):
        def f(theta, sel):
            g = theta[:n_g]
            b = theta[n_g + i * n_b:n_g + (i + 1) * n_b]
            c = core_c[sel]
            cg = np.einsum("kdei,i->kde", c, g)
            jac = np.zeros((len(sel), 3, len(theta)))
            jac[:, :, :n_g] = np.einsum("kdei,e->kdi", c, b)
            jac[:, :, n_g + i * n_b:n_g + (i + 1) * n_b] = cg
            return mean_c[sel] + cg @ b, jac
        return f

    converged = False
    it = 0
    for it in range(1, int(max_iterations) + 1):
        if it <= als_sweeps:            # alternating least squares: identity, then expressions
            lin_g = [(mean_c, np.einsum("qdei,e->qdi", core_c, b)) for b in betas]
            gamma = lm_solve(photos, lin_g, pr_g[0], pr_g[1], gamma)
            jac_b = np.einsum("qdei,i->qde", core_c, gamma)
            betas = [lm_solve([ph], [(mean_c, jac_b)], pr_b[0], pr_b[1], b) for ph, b in zip(photos, betas)]
        else:                           # then all coefficients and cameras together
            theta = lm_solve(photos, [bilinear(i) for i in range(n_p)], prior_rows, prior_rhs,
                             np.concatenate([gamma, *betas]))
            gamma = theta[:n_g]
            betas = [theta[n_g + i * n_b:n_g + (i + 1) * n_b] for i in range(n_p)]
        new = [shape_c(b, gamma) for b in betas]
        step = max(float(np.max(np.abs(a - c))) for a, c in zip(new, shapes))
        shapes = new
        changed = False
        for ph, sc in zip(photos, shapes):
            changed |= ph.rematch(sc)
        if it > als_sweeps and (not changed or step < tol):
            converged = not changed
            break
    results = [finish(ph, tensor.shape(gamma, b), b, tensor.name or "tensor", it, converged)
               for ph, b in zip(photos, betas)]
    return results, gamma, it, converged


def fit_joint_tensor(landmarks_target, landmarks_reference, tensor: TensorModel, definition: LandmarkDefinition,
                     **kwargs) -> JointFitResult:
    """Joint fit of two photos with a :class:`TensorModel` (keywords as :func:`fit_tensor`)."""
    (t, r), gamma, it, conv = fit_tensor([landmarks_target, landmarks_reference], tensor, definition, **kwargs)
    rms = float(np.sqrt((t.rms ** 2 + r.rms ** 2) / 2))
    return JointFitResult(t, r, gamma, (t.model_name, r.model_name), {f"{t.model_name}|{r.model_name}": rms},
                          rms, it, conv)
