"""Joint fit of two photos as linear mixtures of the per-expression models (thesis chapter 4's
"general linear mixture of expressions and identities").

Photo ``p`` is ``sum_e a_pe (m_e + S_e gamma)`` with weights ``a_p`` on the simplex (sum one,
non-negative) and one shared ``gamma``. It spans what the full-rank tensor spans, but the weights
have no scale gauge (the tensor's ``beta -> c beta, gamma -> gamma / c`` is fixed only by its
Gaussian priors, which pull every fit towards the average training expression) and pure
expressions are corners of the simplex. Beyond that, an optional style offset gives the
expression deformations an identity of their own (``prior_style``), since how a person moves need
not follow from the neutral face alone, and an L1 term (``sparsity``) favours few expressions per
photo. The unknowns sit in one vector laid out by :class:`MixtureLayout`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, UnknownNameError
from ..landmarks.definition import LandmarkDefinition
from ..models.pca import PCAModel
from ..validate import check_array
from ._solver import Photo, check_landmarks, check_weights, finish, landmark_rows, lm_solve, prior_scale, solve_inner_first
from .defaults import TUNED, resolve
from .joint import _RIDGE, check_expression_models, coefficient_map, training_rows
from .results import JointFitResult

__all__ = ["fit_joint_mixture", "mixture_vertices", "amplified_note", "AMPLIFIED", "MixtureLayout"]

_NEG_TOL = 1e-3   # mixture weights below -this are clamped to 0
_CLAMP = 1e8     # prior weight (mm^2) that holds a clamped mixture weight at 0
AMPLIFIED = (-1.5, 2.0)
"""Mixture weights outside this range (dimensionless) mean the model's expressions were amplified
(or cancelled) to reach the landmarks, so the weights no longer read as the face's expression.
Synthetic faces of the corpus's family stay inside (``render_tests/test_fit_ground_truth.py``
checks its fits); on the real frames of ``scripts/transfer_franck.py`` the corpus model gives
anger +2.27 / +2.76 and neutral -1.27 / -3.15."""


@dataclass(frozen=True)
class MixtureLayout:
    """Where the unknowns of :func:`fit_joint_mixture` sit in its parameter vector ``theta``.

    ``theta = [gamma (M), delta (M, or nothing without a style offset), d_1 (E-1), ..., d_P (E-1)]``
    with ``d_p`` photo ``p``'s non-neutral mixture weights.
    """

    identity: slice
    style: slice
    weights: tuple          # per photo: slice of d_p
    all_weights: slice      # every d_p together
    size: int

    @classmethod
    def of(cls, n_identity: int, with_style: bool, n_weights: int, n_photos: int) -> MixtureLayout:
        """Layout for ``n_identity`` (M) identity coefficients, ``n_weights`` (E-1) weights per photo."""
        d0 = n_identity * (2 if with_style else 1)
        return cls(slice(0, n_identity), slice(n_identity, d0),
                   tuple(slice(d0 + i * n_weights, d0 + (i + 1) * n_weights) for i in range(n_photos)),
                   slice(d0, d0 + n_photos * n_weights), d0 + n_photos * n_weights)

    @property
    def with_style(self) -> bool:
        return self.style.stop > self.style.start


def _mixture_parts(models: list[PCAModel], rows):
    """Per-expression models at the candidate rows, relative to the first (the neutral):
    ``mean_n (q, 3)``, ``S_n (q, 3, M)``, ``D (q, 3, E-1)`` = m_e - m_n, ``G (q, 3, E-1, M)`` = S_e - S_n."""
    lin = [training_rows(m, rows) for m in models]
    mean_n, jac_n = lin[0]
    d = np.stack([m - mean_n for m, _ in lin[1:]], axis=2)
    g = np.stack([j - jac_n for _, j in lin[1:]], axis=2)
    return mean_n, jac_n, d, g


def _shape_functions(models: list[PCAModel], rows, layout: MixtureLayout) -> list:
    """Per photo ``f(theta, sel) -> (X (r, 3), dX/dtheta (r, 3, size))`` at candidate rows ``sel``:
    ``m_n + S_n gamma + sum_e d_e (m_e - m_n + (S_e - S_n)(gamma + delta))``."""
    mean_n, jac_n, dd, gg = _mixture_parts(models, rows)
    n_g, n_d = jac_n.shape[2], dd.shape[2]
    g_md = np.ascontiguousarray(gg.transpose(0, 1, 3, 2))      # (q, 3, M, E-1)
    cache: dict = {}
    ids, sty = layout.identity, layout.style

    def parts(sel):
        key = sel.tobytes()
        hit = cache.get(key)
        if hit is None:
            k = len(sel)                                           # 2-D for fast matrix-vector products
            hit = cache[key] = (mean_n[sel], jac_n[sel], dd[sel], g_md[sel].reshape(k * 3 * n_g, n_d),
                                gg[sel].reshape(k * 3 * n_d, n_g))
        return hit

    def shape_fn(blk):
        def f(theta, sel):
            g, d = theta[ids], theta[blk]
            eta = g + theta[sty] if layout.with_style else g
            mn, sn, ds, gmd, gdm = parts(sel)
            k = len(sel)
            gd = (gmd @ d).reshape(k, 3, n_g)                      # deformation basis at d
            jac = np.zeros((k, 3, layout.size))
            jac[:, :, ids] = sn + gd
            if layout.with_style:
                jac[:, :, sty] = gd
            jac[:, :, blk] = ds + (gdm @ eta).reshape(k, 3, n_d)
            return (mn + (sn.reshape(k * 3, n_g) @ g).reshape(k, 3) + (gd.reshape(k * 3, n_g) @ eta).reshape(k, 3)
                    + ds @ d), jac
        return f

    return [shape_fn(blk) for blk in layout.weights]


def _prior(models: list[PCAModel], layout: MixtureLayout, prior, prior_style, prior_mixture, sparsity):
    """``(prior_rows, prior_rhs, first)``: the priors as rows over ``theta``; ``first`` is the row of
    the first mixture weight's prior (the active set clamps a weight through its row)."""
    n_g, n_p = layout.identity.stop, len(layout.weights)

    def identity_rows(weight):          # weight/2 * sum_p mean_e |Q_e^T v|^2 (+ the ridge) as rows
        return np.vstack([np.sqrt(weight * n_p / len(models)) * coefficient_map(m).T for m in models]
                         + [np.sqrt(_RIDGE) * np.eye(n_g)])

    pr_g = identity_rows(prior)
    n_r = len(pr_g)
    n_w = layout.all_weights.stop - layout.all_weights.start
    prior_rows = np.zeros((n_r * (2 if layout.with_style else 1) + n_w, layout.size))
    prior_rows[:n_r, layout.identity] = pr_g
    if layout.with_style:
        prior_rows[n_r:2 * n_r, layout.style] = identity_rows(prior_style)
        n_r *= 2
    prior_rows[n_r:, layout.all_weights] = np.sqrt(prior_mixture) * np.eye(n_w)
    prior_rhs = np.zeros(len(prior_rows))
    if sparsity:            # pm/2 |d + c|^2 = pm/2 |d|^2 + pm c sum(d) + const, c = sparsity / pm
        prior_rhs[n_r:] = -sparsity / np.sqrt(prior_mixture)
    return prior_rows, prior_rhs, n_r


def _active_set_passes(photos, fns, prior_rows, prior_rhs, first, theta, layout, max_iterations):
    """Passes of :func:`lm_solve` with jaw re-matching; after each a non-neutral weight below
    ``-_NEG_TOL`` is held at 0 from then on (a strong prior row on it). Until neither the
    correspondences nor the active set change: ``(theta, iterations, converged)``; modifies the
    prior rows of the clamped weights in place."""
    every = np.arange(len(photos[0].rows.cand))
    w_sl = layout.all_weights
    converged = False
    it = 0
    clamped = np.zeros(w_sl.stop - w_sl.start, bool)
    for it in range(1, int(max_iterations) + 1):
        theta = lm_solve(photos, fns, prior_rows, prior_rhs, theta, rematch=True)
        changed = False
        for ph, f in zip(photos, fns):
            changed |= ph.rematch(f(theta, every)[0])
        neg = (theta[w_sl] < -_NEG_TOL) & ~clamped
        if neg.any():
            clamped |= neg
            theta[w_sl][clamped] = 0.0
            idx = first + np.flatnonzero(clamped)
            prior_rows[idx, w_sl.start + np.flatnonzero(clamped)] = np.sqrt(_CLAMP)
            prior_rhs[idx] = 0.0
            changed = True
        if not changed:
            converged = True
            break
    theta[w_sl][clamped] = 0.0                      # held there up to 1 / _CLAMP
    return theta, it, converged


def _check_mixture_args(expression_models, neutral, prior, prior_mixture, prior_style, sparsity) -> dict:
    models = check_expression_models(expression_models)
    if neutral not in models:
        raise UnknownNameError(f"neutral: unknown expression model {neutral!r}; known: {', '.join(models)}")
    if prior < 0 or prior_mixture < 0 or (prior_style is not None and prior_style < 0) or sparsity < 0:
        raise InputError(f"prior, prior_mixture, prior_style, sparsity: expected non-negative weights, got {prior}, "
                         f"{prior_mixture}, {prior_style}, {sparsity}")
    if sparsity > 0 and prior_mixture == 0:
        raise InputError("sparsity: needs prior_mixture > 0 (the L1 term is folded into its square)")
    return models


def fit_joint_mixture(landmarks_target, landmarks_reference, expression_models: dict,
                      definition: LandmarkDefinition, *, weights=TUNED, prior: float | None = None,
                      prior_mixture: float | None = None, prior_style=TUNED, sparsity: float | None = None,
                      neutral: str = "neutral", max_iterations: int = 30, contour: str = "closest",
                      family: str = "corpus") -> JointFitResult:
    """Joint fit of two photos as linear mixtures of the per-expression models (one shared identity).

    Photo ``p`` is ``s_p = sum_e a_pe (m_e + S_e gamma)`` with mixture weights ``a_p`` (E,)
    summing to one (the thesis's "general linear mixture of expressions and identities", with
    the per-expression models of :func:`facegeo.fit.fit_joint`: a pure expression is a one-hot
    ``a_p``). The unknowns are ``gamma`` (M,), the non-neutral weights ``d_p`` (E-1,) of each photo
    (``a_p,neutral = 1 - sum d_p``) and both cameras; the energy is the data term of
    :func:`facegeo.fit.joint.joint_energy` plus ``prior/2 sum_p mean_e |Q_e^T gamma|^2`` (the
    identity prior averaged over the expression models), ``prior_mixture/2 sum_p |d_p|^2`` (towards
    the neutral face) and ``sparsity sum_p sum_e d_pe`` (an L1 norm of the non-negative weights: few
    expressions per photo), subject to ``d_p >= 0``. Bilinear in ``(gamma, d_p)``: solved by
    Levenberg-Marquardt over all coefficients and cameras (:func:`facegeo.fit._solver.lm_solve`)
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
        As for :func:`facegeo.fit.fit_joint` (training shapes kept); must contain ``neutral``.
    prior : float, dimensionless
        Identity prior weight (as in :func:`facegeo.fit.fit_joint`). Every weight here is
        dimensionless and multiplied by :func:`facegeo.fit._solver.prior_scale` of the models
        (the energy above holds those mm^2 values).
    prior_mixture : float, dimensionless
        Weight of ``|d_p|^2`` (mixture weights, dimensionless).
    prior_style : float or None, dimensionless
        Weight of the prior on the style offset ``delta``; ``None`` fits without it.
    sparsity : float, dimensionless
        Weight of the L1 term on the non-neutral weights (needs ``prior_mixture > 0``: both enter
        as the one square ``prior_mixture/2 |d_p + sparsity/prior_mixture|^2``).
    weights : dict, (68,) array or None
        Per-landmark weights as in :func:`facegeo.fit.fit_single` (``None``: the thesis's).
    family : "corpus" | "sfm"
        Left at their defaults (``None``; ``TUNED`` for ``weights`` and ``prior_style``),
        ``weights``, the three priors and ``sparsity`` are this family's values in
        :mod:`facegeo.fit.defaults`, chosen together by ``benchmarks/eval_fit.py`` on its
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

    Examples
    --------
    Two rendered views of one corpus person, neutral and smiling, fitted with one identity:

    >>> from facegeo.camera import framing_camera
    >>> from facegeo.corpus import Corpus
    >>> from facegeo.fit import fit_joint_mixture
    >>> from facegeo.render import render_face
    >>> c = Corpus.load()
    >>> views = [render_face(c.vertices("id03", e), c.faces, c.colors("id03"),
    ...                      framing_camera(c.vertices("id03", e), 256), 256, shading="albedo",
    ...                      landmarks=c.landmarks, backend="reference") for e in ("neutral", "smile")]
    >>> fit = fit_joint_mixture(views[0].landmarks, views[1].landmarks, c.expression_models(), c.landmarks)
    >>> fit.target.model_name, fit.reference.model_name
    ('neutral', 'smile')
    """
    tuned = resolve("mixture", family, weights=weights, prior=prior, prior_mixture=prior_mixture,
                    prior_style=prior_style, sparsity=sparsity)
    prior, prior_mixture, prior_style, sparsity = (tuned[k] for k in ("prior", "prior_mixture", "prior_style",
                                                                      "sparsity"))
    xs = [check_landmarks("landmarks_target", landmarks_target),
          check_landmarks("landmarks_reference", landmarks_reference)]
    w = check_weights(tuned["weights"])
    models = _check_mixture_args(expression_models, neutral, prior, prior_mixture, prior_style, sparsity)
    names = [neutral] + [n for n in models if n != neutral]
    mdl = [models[n] for n in names]
    rows = landmark_rows(definition)
    rows.check_vertices(mdl[0].n_vertices)
    layout = MixtureLayout.of(mdl[0].training.shape[0], prior_style is not None, len(names) - 1, 2)
    fns = _shape_functions(mdl, rows, layout)
    scale = prior_scale([m.mean for m in mdl], rows, w)       # dimensionless weights -> mm^2
    prior_rows, prior_rhs, first = _prior(mdl, layout, prior * scale, None if prior_style is None else prior_style * scale,
                                          prior_mixture * scale, sparsity * scale)
    theta = np.zeros(layout.size)
    every = np.arange(len(rows.cand))
    photos = [Photo(x, w, rows, contour, True) for x in xs]
    for ph, f in zip(photos, fns):
        ph.update(f(theta, every)[0])             # closed-form camera of the mean neutral face
    theta = solve_inner_first(photos, fns, prior_rows, prior_rhs, theta)
    for ph, f in zip(photos, fns):
        ph.rematch(f(theta, every)[0])
    theta, it, converged = _active_set_passes(photos, fns, prior_rows, prior_rhs, first, theta, layout,
                                              max_iterations)
    gamma = theta[layout.identity]
    style = theta[layout.style].copy() if layout.with_style else None
    order = np.array([names.index(n) for n in models])
    results = []
    for blk, ph in zip(layout.weights, photos):
        d = theta[blk]
        a = np.concatenate([[1.0 - d.sum()], d])[order]
        verts = mixture_vertices(models, a, gamma, style, neutral=neutral)
        results.append(finish(ph, verts, a, list(models)[int(np.argmax(a))], it, converged,
                              sd_coefficients=coefficient_map(models[neutral]).T @ gamma))
    rms = float(np.sqrt((results[0].rms ** 2 + results[1].rms ** 2) / 2))
    return JointFitResult(results[0], results[1], gamma, ("mixture", "mixture"), {"mixture|mixture": rms},
                          rms, it, converged, style)


def mixture_vertices(expression_models: dict, weights, identity, style=None, *,
                     neutral: str = "neutral") -> np.ndarray:
    """The mesh of :func:`fit_joint_mixture`'s model: ``m_n + S_n gamma + sum_e a_e (m_e - m_n +
    (S_e - S_n)(gamma + delta))``, (n, 3) mm, model space.

    ``weights`` (E,) are the mixture weights ``a`` in the order of ``expression_models`` (the
    neutral's included; a fit result's ``coefficients``), ``identity`` = ``gamma`` (M,) and
    ``style`` = ``delta`` (M,) or None (as in :class:`facegeo.fit.JointFitResult`). Any weights are
    accepted, so a fitted identity can be shown with other expression weights (e.g. the true ones).
    """
    models = check_expression_models(expression_models)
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
