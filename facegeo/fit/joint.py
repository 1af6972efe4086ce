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

Linear mixture (:func:`fit_joint_mixture`, chapter 4's "general linear mixture of expressions
and identities" with the per-expression models): photo ``p`` is ``sum_e a_pe (m_e + S_e gamma)``
with weights ``a_p`` on the simplex (sum one, non-negative) and one shared ``gamma``. It spans
what the full-rank tensor spans, but the weights have no scale gauge (the tensor's
``beta -> c beta, gamma -> gamma / c`` is fixed only by its Gaussian priors, which pull every
fit towards the average training expression) and pure expressions are corners of the simplex.
Beyond that, an optional style offset gives the expression deformations an identity of their
own (``prior_style``), since how a person moves need not follow from the neutral face alone, and
an L1 term (``sparsity``) favours few expressions per photo.
"""

from __future__ import annotations

import itertools
import weakref
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, UnknownNameError
from ..landmarks.definition import N_JAW, UNIFORM_WEIGHTS, LandmarkDefinition
from ..models.pca import PCAModel
from ..models.tensor import TensorModel
from ..validate import check_array
from .single import (FitResult, Photo, alternate, check_landmarks, check_weights, finish, fit_single,
                     landmark_rows, linear_shape, lm_solve, normal_equations, solve_spd)

__all__ = ["JointFitResult", "fit_joint", "fit_joint_mixture", "mixture_vertices", "amplified_note", "fit_joint_tensor",
           "fit_tensor", "joint_energy", "solve_identity"]

_RIDGE = 1e-6
_NEG_TOL = 1e-3   # mixture weights below -this are clamped to 0
_CLAMP = 1e8     # prior weight (mm^2) that holds a clamped mixture weight at 0
AMPLIFIED = (-1.5, 2.0)
"""Mixture weights outside this range (dimensionless) mean the model's expressions were amplified
(or cancelled) to reach the landmarks, so the weights no longer read as the face's expression.
Synthetic faces of the corpus's family stay inside (``render_tests/test_fit_ground_truth.py``
checks its fits); on the real frames of ``scripts/transfer_franck.py`` the corpus model gives
anger +2.27 / +2.76 and neutral -1.27 / -3.15."""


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
    style : (M,) float64 or None
        :func:`fit_joint_mixture` with ``prior_style``: the expression deformations' identity
        offset ``delta``; else None.
    """

    target: FitResult
    reference: FitResult
    identity: np.ndarray
    pair: tuple
    pair_errors: dict = field(default_factory=dict)
    rms: float = 0.0
    iterations: int = 0
    converged: bool = False
    style: np.ndarray | None = None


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
    res = np.concatenate([ph.residuals(linear_shape(m, j, gamma)) for ph, (m, j) in zip(photos, linear)])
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
        subject ``i`` in row ``i`` of each: a training identity, or a principal subject with
        ``components``, as in ``Corpus.expression_models()``).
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


# ----------------------------------------------------------------------------- linear mixture

def _mixture_parts(models: list[PCAModel], rows):
    """Per-expression models at the candidate rows, relative to the first (the neutral):
    ``mean_n (q, 3)``, ``S_n (q, 3, M)``, ``D (q, 3, E-1)`` = m_e - m_n, ``G (q, 3, E-1, M)`` = S_e - S_n."""
    lin = [_linear(m, rows) for m in models]
    mean_n, jac_n = lin[0]
    d = np.stack([m - mean_n for m, _ in lin[1:]], axis=2)
    g = np.stack([j - jac_n for _, j in lin[1:]], axis=2)
    return mean_n, jac_n, d, g


def fit_joint_mixture(landmarks_target, landmarks_reference, expression_models: dict,
                      definition: LandmarkDefinition, *, weights=UNIFORM_WEIGHTS, prior: float = 0.3,
                      prior_mixture: float = 0.1, prior_style: float | None = 0.3, sparsity: float = 3.0,
                      neutral: str = "neutral", max_iterations: int = 30, contour: str = "closest") -> JointFitResult:
    """Joint fit of two photos as linear mixtures of the per-expression models (one shared identity).

    Photo ``p`` is ``s_p = sum_e a_pe (m_e + S_e gamma)`` with mixture weights ``a_p`` (E,)
    summing to one (the thesis's "general linear mixture of expressions and identities", with
    the per-expression models of :func:`fit_joint`: a pure expression is a one-hot ``a_p``).
    The unknowns are ``gamma`` (M,), the non-neutral weights ``d_p`` (E-1,) of each photo
    (``a_p,neutral = 1 - sum d_p``) and both cameras; the energy is the data term of
    :func:`joint_energy` plus ``prior/2 sum_p mean_e |Q_e^T gamma|^2`` (the identity prior
    averaged over the expression models), ``prior_mixture/2 sum_p |d_p|^2`` (towards the
    neutral face) and ``sparsity sum_p sum_e d_pe`` (an L1 norm of the non-negative weights: few
    expressions per photo), subject to ``d_p >= 0``. Bilinear in ``(gamma, d_p)``: solved by
    Levenberg-Marquardt over all coefficients and cameras (:func:`facegeo.fit.single.lm_solve`)
    from the mean neutral face, first on the inner landmarks, then passes with jaw re-matching;
    after each pass a weight below ``-1e-3`` is held at 0 from then on (active set) and the
    passes go on until neither the correspondences nor the active set change. (The neutral
    weight ``1 - sum d_p`` is not bounded: holding it at 0 too measured no better on the
    validation scenes and took about 1.5 times as long.)

    With ``prior_style`` (beyond the thesis) the expression deformations get an identity of their
    own: ``s_p = m_n + S_n gamma + sum_e d_pe (m_e - m_n + (S_e - S_n)(gamma + delta))``, a
    shared offset ``delta`` (M,) with the identity prior's form at weight ``prior_style``, so a
    person's way of smiling need not follow from the neutral face's nearest training subjects
    (the corpus's expressions carry a per-identity style). ``None``: ``delta = 0`` (the mixture
    above).

    Parameters
    ----------
    landmarks_target, landmarks_reference : (68, 2) float, px
    expression_models : dict str -> PCAModel
        As for :func:`fit_joint` (training shapes kept); must contain ``neutral``.
    prior : float, mm^2
        Identity prior weight (as in :func:`fit_joint`).
    prior_mixture : float, mm^2
        Weight of ``|d_p|^2`` (mixture weights, dimensionless).
    prior_style : float or None, mm^2
        Weight of the prior on the style offset ``delta``; ``None`` fits without it.
    sparsity : float, mm^2
        Weight of the L1 term on the non-neutral weights (needs ``prior_mixture > 0``: both enter
        as the one square ``prior_mixture/2 |d_p + sparsity/prior_mixture|^2``).
    weights : dict, (68,) array or None
        Per-landmark weights as in :func:`facegeo.fit.fit_single` (``None``: the thesis's);
        default :data:`facegeo.landmarks.UNIFORM_WEIGHTS`. The defaults of ``weights``, the
        three priors and ``sparsity`` were chosen together by ``benchmarks/eval_fit.py`` on its
        validation scenes.
    max_iterations, contour
        As in :func:`facegeo.fit.fit_single`.

    Returns
    -------
    JointFitResult
        ``target`` / ``reference`` ``coefficients`` = that photo's (E,) mixture weights ``a_p``
        in the order of ``expression_models``, ``model_name`` = the expression of largest weight;
        ``identity`` = ``gamma``; ``style`` = ``delta`` (``None`` without ``prior_style``);
        ``pair`` = ("mixture", "mixture"); :func:`mixture_vertices` rebuilds a mesh from them.
        For a person the model does not hold, the weights are those that make this model fit,
        not the expression's true proportions (``benchmarks/fit_in_sample.py`` measures both).
    """
    xs = [check_landmarks("landmarks_target", landmarks_target),
          check_landmarks("landmarks_reference", landmarks_reference)]
    w = check_weights(weights)
    models = _check_models(expression_models)
    if neutral not in models:
        raise UnknownNameError(f"neutral: unknown expression model {neutral!r}; known: {', '.join(models)}")
    if prior < 0 or prior_mixture < 0 or (prior_style is not None and prior_style < 0) or sparsity < 0:
        raise InputError(f"prior, prior_mixture, prior_style, sparsity: expected non-negative weights, got {prior}, "
                         f"{prior_mixture}, {prior_style}, {sparsity}")
    if sparsity > 0 and prior_mixture == 0:
        raise InputError("sparsity: needs prior_mixture > 0 (the L1 term is folded into its square)")
    names = [neutral] + [n for n in models if n != neutral]
    mdl = [models[n] for n in names]
    rows = landmark_rows(definition)
    rows.check_vertices(mdl[0].n_vertices)
    mean_n, jac_n, dd, gg = _mixture_parts(mdl, rows)
    n_g, n_d, n_p = jac_n.shape[2], len(names) - 1, 2
    n_s = 0 if prior_style is None else n_g          # style offset delta: deformations use gamma + delta
    n_th = n_g + n_s + n_p * n_d

    g_md = np.ascontiguousarray(gg.transpose(0, 1, 3, 2))      # (q, 3, M, E-1)
    cache: dict = {}

    def parts(sel):
        key = sel.tobytes()
        hit = cache.get(key)
        if hit is None:
            k = len(sel)                                           # 2-D for fast matrix-vector products
            hit = cache[key] = (mean_n[sel], jac_n[sel], dd[sel], g_md[sel].reshape(k * 3 * n_g, n_d),
                                gg[sel].reshape(k * 3 * n_d, n_g))
        return hit

    d0 = n_g + n_s

    def shape_fn(i):
        blk = slice(d0 + i * n_d, d0 + (i + 1) * n_d)

        def f(theta, sel):
            g, d = theta[:n_g], theta[blk]
            eta = g + theta[n_g:d0] if n_s else g
            mn, sn, ds, gmd, gdm = parts(sel)
            k = len(sel)
            gd = (gmd @ d).reshape(k, 3, n_g)                      # deformation basis at d
            jac = np.zeros((k, 3, n_th))
            jac[:, :, :n_g] = sn + gd
            if n_s:
                jac[:, :, n_g:d0] = gd
            jac[:, :, blk] = ds + (gdm @ eta).reshape(k, 3, n_d)
            return (mn + (sn.reshape(k * 3, n_g) @ g).reshape(k, 3) + (gd.reshape(k * 3, n_g) @ eta).reshape(k, 3)
                    + ds @ d), jac
        return f

    fns = [shape_fn(i) for i in range(n_p)]

    def identity_rows(weight):          # weight/2 * sum_p mean_e |Q_e^T v|^2 (+ the ridge) as rows
        return np.vstack([np.sqrt(weight * n_p / len(mdl)) * _coefficient_map(m).T for m in mdl]
                         + [np.sqrt(_RIDGE) * np.eye(n_g)])

    pr_g = identity_rows(prior)
    n_r = len(pr_g)
    prior_rows = np.zeros((n_r * (2 if n_s else 1) + n_p * n_d, n_th))
    prior_rows[:n_r, :n_g] = pr_g
    if n_s:
        prior_rows[n_r:2 * n_r, n_g:d0] = identity_rows(prior_style)
        n_r *= 2
    prior_rows[n_r:, d0:] = np.sqrt(prior_mixture) * np.eye(n_p * n_d)
    prior_rhs = np.zeros(len(prior_rows))
    if sparsity:            # pm/2 |d + c|^2 = pm/2 |d|^2 + pm c sum(d) + const, c = sparsity / pm
        prior_rhs[n_r:] = -sparsity / np.sqrt(prior_mixture)
    theta = np.zeros(n_th)
    every = np.arange(len(rows.cand))
    photos = [Photo(x, w, rows, contour, True) for x in xs]
    for ph, f in zip(photos, fns):
        ph.update(f(theta, every)[0])             # closed-form camera of the mean neutral face
    full_w = [ph.w for ph in photos]
    for ph in photos:                              # first the inner landmarks (as in fit_single)
        ph.w = ph.w.copy()
        ph.w[:N_JAW] = 0.0
    theta = lm_solve(photos, fns, prior_rows, prior_rhs, theta, max_iterations=5)
    for ph, wf, f in zip(photos, full_w, fns):
        ph.w = wf
        ph.rematch(f(theta, every)[0])
    converged = False
    it = 0
    clamped = np.zeros(n_p * n_d, bool)
    for it in range(1, int(max_iterations) + 1):
        theta = lm_solve(photos, fns, prior_rows, prior_rhs, theta, rematch=True)
        changed = False
        for ph, f in zip(photos, fns):
            changed |= ph.rematch(f(theta, every)[0])
        # non-negative weights (active set): a negative non-neutral weight is held at 0 and the
        # fit repeated (a strong prior row on it), so mixtures stay convex-like
        neg = (theta[d0:] < -_NEG_TOL) & ~clamped
        if neg.any():
            clamped |= neg
            theta[d0:][clamped] = 0.0
            idx = n_r + np.flatnonzero(clamped)
            prior_rows[idx, d0 + np.flatnonzero(clamped)] = np.sqrt(_CLAMP)
            prior_rhs[idx] = 0.0
            changed = True
        if not changed:
            converged = True
            break
    theta[d0:][clamped] = 0.0                      # held there up to 1 / _CLAMP
    gamma = theta[:n_g]
    style = theta[n_g:d0].copy() if n_s else None
    order = np.array([names.index(n) for n in models])
    results = []
    for i, ph in enumerate(photos):
        d = theta[d0 + i * n_d:d0 + (i + 1) * n_d]
        a = np.concatenate([[1.0 - d.sum()], d])[order]
        verts = mixture_vertices(models, a, gamma, style, neutral=neutral)
        results.append(finish(ph, verts, a, list(models)[int(np.argmax(a))], it, converged))
    rms = float(np.sqrt((results[0].rms ** 2 + results[1].rms ** 2) / 2))
    return JointFitResult(results[0], results[1], gamma, ("mixture", "mixture"), {"mixture|mixture": rms},
                          rms, it, converged, style)


def mixture_vertices(expression_models: dict, weights, identity, style=None, *,
                     neutral: str = "neutral") -> np.ndarray:
    """The mesh of :func:`fit_joint_mixture`'s model: ``m_n + S_n gamma + sum_e a_e (m_e - m_n +
    (S_e - S_n)(gamma + delta))``, (n, 3) mm, model space.

    ``weights`` (E,) are the mixture weights ``a`` in the order of ``expression_models`` (the
    neutral's included; a fit result's ``coefficients``), ``identity`` = ``gamma`` (M,) and
    ``style`` = ``delta`` (M,) or None (as in :class:`JointFitResult`). Any weights are accepted,
    so a fitted identity can be shown with other expression weights (e.g. the true ones).
    """
    models = _check_models(expression_models)
    if neutral not in models:
        raise UnknownNameError(f"neutral: unknown expression model {neutral!r}; known: {', '.join(models)}")
    a = check_array("weights", weights, (len(models),))
    base = models[neutral]
    gamma = check_array("identity", identity, (base.training.shape[0],))
    eta = gamma if style is None else gamma + check_array("style", style, (base.training.shape[0],))
    verts = base.mean + base.training.T @ gamma
    for ai, (name, m) in zip(a, models.items()):
        if name != neutral and ai != 0:
            verts = verts + ai * (m.mean - base.mean + (m.training - base.training).T @ eta)
    return verts.reshape(-1, 3)


def amplified_note(weights, names) -> str | None:
    """A warning when mixture ``weights`` (E,) over ``names`` leave :data:`AMPLIFIED`, else None."""
    w = np.asarray(weights, dtype=np.float64)
    if AMPLIFIED[0] <= w.min() and w.max() <= AMPLIFIED[1]:
        return None
    big = ", ".join(f"{n} {v:+.2f}" for n, v in zip(names, w) if abs(v) >= 0.05)
    return (f"mixture weights far outside the convex region ({big}): the model's expressions were "
            f"amplified to reach these landmarks, so the largest weight does not name this face's expression")
