"""Joint fit of two photos of one person with per-expression models (thesis Algorithm 7, Eqs. 3.9-3.15).

Photo ``p`` uses expression model ``e_p`` with mean ``m_p`` and mean-centred training shapes
``S_p`` (``(3n, M)``, column ``i`` = subject ``i``). One identity vector ``gamma`` (M,) is shared:
``s_p = m_p + S_p gamma``. In the model's standard-normal units ``c_p = Q_p^T gamma`` with
``Q_p = S_p^T V_p / stddev_p`` (``(M, k)``), so the energy is::

    E(gamma) = sum_p [ 1/2 sum_k w_k |P_p(m_pk + S_pk gamma) - x_pk|^2 / s_p^2 + prior/2 |Q_p^T gamma|^2 ]

(``prior`` here in mm^2: :func:`fit_joint` takes it dimensionless and multiplies it by
:func:`facegeo.fit._solver.prior_scale` of the expression models, as :func:`facegeo.fit.fit_single`;
:func:`joint_energy` and :func:`solve_identity` take the mm^2 value)

and, cameras fixed, its normal equations are (the corrected Eq. 3.13/3.14)::

    sum_p [ sum_k w_k (A_pk)^T A_pk / s_p^2 + prior Q_p Q_p^T ] gamma = sum_p sum_k w_k (A_pk)^T b_pk / s_p^2

with ``A_pk = P_p S_pk`` (2 x M, the linear part of the projection applied to the landmark's
three rows of ``S_p``) and ``b_pk = x_pk - t_p - P_p m_pk``. A tiny ridge (``1e-6 |gamma|^2``) fixes
the direction that the mean-centred training shapes cannot see. The expression pair is chosen
by fitting every pair (``pairs="all"``, minimum RMS over both photos) or, as the thesis does,
from the single-image model selection of each photo (``pairs="select"``);
:func:`joint_fit_pruned` tries only the pairs of each photo's best single-fit models.

The per-expression model helpers here (:func:`coefficient_map`, the training-shape rows) are
shared with :mod:`facegeo.fit.mixture`. Priors and weights default to :mod:`facegeo.fit.defaults`.
"""

from __future__ import annotations

import itertools
import weakref
from dataclasses import replace

import numpy as np

from ..errors import InputError, UnknownNameError
from ..landmarks.definition import LandmarkDefinition
from ..models.pca import PCAModel
from ._solver import Photo, alternate, check_landmarks, check_weights, finish, landmark_rows, linear_shape
from ._solver import normal_equations, prior_scale, solve_spd
from .defaults import TUNED, resolve
from .results import JointFitResult
from .single import fit_single

__all__ = ["JointFitResult", "fit_joint", "joint_fit_pruned", "joint_energy", "solve_identity",
           "coefficient_map", "training_rows", "check_expression_models"]

_RIDGE = 1e-6
_Q_CACHE: dict[int, tuple] = {}


def coefficient_map(model: PCAModel) -> np.ndarray:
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


def training_rows(model: PCAModel, rows) -> tuple[np.ndarray, np.ndarray]:
    """``(mean_c (q, 3), jac_c (q, 3, M))``: mean and training shapes at the candidate rows."""
    mean_c = model.mean[rows.xyz].reshape(-1, 3)
    jac_c = np.ascontiguousarray(model.training[:, rows.xyz].T).reshape(len(rows.cand), 3, -1)
    return mean_c, jac_c


def _prior(models: list[PCAModel], prior: float) -> tuple[np.ndarray, np.ndarray]:
    m = models[0].training.shape[0]
    blocks = [np.sqrt(prior) * coefficient_map(mdl).T for mdl in models] + [np.sqrt(_RIDGE) * np.eye(m)]
    rows = np.vstack(blocks)
    return rows, np.zeros(len(rows))


def joint_energy(gamma, landmarks_list, cameras, models: list[PCAModel], landmark_vertices_list,
                 weights, prior: float) -> float:
    """The joint energy of the module docstring for given cameras and correspondences.

    ``landmark_vertices_list``: per photo the (68,) vertex per landmark; ``weights`` as
    :func:`facegeo.fit._solver.check_weights` (``None``: the thesis's). For checks and tests.
    """
    w = check_weights(weights)
    e = 0.0
    for x, cam, mdl, lv in zip(landmarks_list, cameras, models, landmark_vertices_list):
        xyz = (3 * np.asarray(lv)[:, None] + np.arange(3)).ravel()
        pts = (mdl.mean[xyz] + mdl.training[:, xyz].T @ gamma).reshape(-1, 3)
        r = (cam.project(pts)[:, :2] - x) / cam.scale
        e += 0.5 * float(np.sum(w * np.sum(r ** 2, axis=1)))
        e += 0.5 * prior * float(np.sum((coefficient_map(mdl).T @ gamma) ** 2))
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
        q = coefficient_map(mdl)
        h += hh + prior * q @ q.T
        g += gg
    return solve_spd(h, g)


def check_expression_models(models) -> dict:
    """``models`` if it is a non-empty dict of PCAModels keeping training shapes of one size."""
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
    linear = [training_rows(m, rows) for m in models]
    pr, rhs = _prior(models, prior)
    gamma, it, conv = alternate(photos, linear, pr, rhs, np.zeros(pr.shape[1]),
                                max_iterations=max_iterations, tol=tol, method=method)
    res = np.concatenate([ph.residuals(linear_shape(m, j, gamma)) for ph, (m, j) in zip(photos, linear)])
    return photos, gamma, it, conv, float(np.sqrt(np.mean(res ** 2)))


def _pairs_to_try(pairs, xs, models, definition, w, prior, contour) -> list[tuple]:
    if isinstance(pairs, str) and pairs == "all":
        return list(itertools.product(models, models))
    if isinstance(pairs, str) and pairs == "select":
        return [tuple(fit_single(x, models, definition, weights=w, prior=prior, contour=contour).model_name
                      for x in xs)]
    if isinstance(pairs, (tuple, list)) and len(pairs) == 2:
        for p in pairs:
            if p not in models:
                raise UnknownNameError(f"pairs: unknown expression model {p!r}; known: {', '.join(models)}")
        return [tuple(pairs)]
    raise InputError(f"pairs: expected 'all', 'select' or a (target, reference) pair, got {pairs!r}")


def fit_joint(landmarks_target, landmarks_reference, expression_models: dict, definition: LandmarkDefinition,
              *, weights=TUNED, prior: float | None = None, pairs="all", max_iterations: int = 30,
              tol: float = 1e-3, contour: str = "closest", method: str = "lm",
              family: str = "corpus") -> JointFitResult:
    """Jointly fit two photos of one person with per-expression models (Algorithm 7).

    Parameters
    ----------
    landmarks_target, landmarks_reference : (68, 2) float, px
    expression_models : dict str -> PCAModel
        Models from :func:`facegeo.models.build_expression_models` (training shapes kept,
        subject ``i`` in row ``i`` of each: a training identity, or a principal subject with
        ``components``, as in ``Corpus.expression_models()``).
    pairs : "all" | "select" | (str, str)
        Try every expression pair, take each photo's single-fit selection (with this fit's
        ``weights`` and ``prior``), or use this pair.
    weights, prior : as in :func:`facegeo.fit.fit_single`
        Defaults: the tuned joint values of :mod:`facegeo.fit.defaults` (``prior`` dimensionless,
        on the identity's coefficients in each model's standard deviations).
    max_iterations, tol, contour, method, family
        As in :func:`facegeo.fit.fit_single`.
    """
    tuned = resolve("joint", family, weights=weights, prior=prior)
    xs = [check_landmarks("landmarks_target", landmarks_target),
          check_landmarks("landmarks_reference", landmarks_reference)]
    w = check_weights(tuned["weights"])
    prior = tuned["prior"]
    models = check_expression_models(expression_models)
    rows = landmark_rows(definition)
    rows.check_vertices(next(iter(models.values())).n_vertices)
    todo = _pairs_to_try(pairs, xs, models, definition, w, prior, contour)
    prior_mm2 = float(prior) * prior_scale([m.mean for m in models.values()], rows, w)
    best = None
    errors = {}
    for et, er in todo:
        out = _joint_pair(xs, w, rows, [models[et], models[er]], prior_mm2, int(max_iterations),
                          float(tol), contour, method)
        errors[f"{et}|{er}"] = out[-1]
        if best is None or out[-1] < best[0][-1]:
            best = (out, (et, er))
    (photos, gamma, it, conv, rms), pair = best
    results = []
    for ph, name in zip(photos, pair):
        m = models[name]
        verts = (m.mean + m.training.T @ gamma).reshape(-1, 3)
        c = coefficient_map(m).T @ gamma
        results.append(finish(ph, verts, c, name, it, conv, sd_coefficients=c))
    return JointFitResult(results[0], results[1], gamma, pair, errors, rms, it, conv)


def joint_fit_pruned(landmarks_target, landmarks_reference, models, definition, *, prior: float | None = None,
                     weights=TUNED, candidates=TUNED, family: str = "corpus") -> JointFitResult:
    """Joint fit (Algorithm 7) searching the expression pairs among each photo's best single fits.

    Each photo is fitted alone with every expression model; the joint fit then tries the
    ``candidates`` x ``candidates`` pairs of the lowest-error models (all pairs if None) and keeps
    the pair of lowest joint error. ``pair_errors`` of the result lists every pair tried.

    Parameters
    ----------
    prior, weights : as in :func:`fit_joint`, optional
        Given, both the single and the joint fits use them; left at their defaults, the single
        fits use the tuned single values and the joint fits the tuned joint ones
        (:mod:`facegeo.fit.defaults`).
    candidates : int or None
        Default: ``"pruned"`` of :mod:`facegeo.fit.defaults` (3).
    family : as in :func:`fit_joint`
    """
    candidates = resolve("pruned", family, candidates=candidates)["candidates"]
    kw = dict(prior=prior, weights=weights, family=family)
    if candidates is None or candidates >= len(models):
        return fit_joint(landmarks_target, landmarks_reference, models, definition, **kw)
    best = []
    for lm in (landmarks_target, landmarks_reference):
        errors = fit_single(lm, models, definition, **kw).model_errors
        best.append(sorted(errors, key=errors.get)[: max(1, int(candidates))])
    result, tried = None, {}
    for et in best[0]:
        for er in best[1]:
            r = fit_joint(landmarks_target, landmarks_reference, models, definition, pairs=(et, er), **kw)
            tried.update(r.pair_errors)
            if result is None or r.rms < result.rms:
                result = r
    return replace(result, pair_errors=tried)
