"""Single-image fit of a PCA model to 68 landmarks (thesis Algorithm 6, Eqs. 3.1-3.8).

Energy (coefficients ``c`` in standard-normal units)::

    E(camera, c) = 1/2 sum_k w_k |P(mean_k + B_k c) - x_k|^2 / s^2 + prior S/2 |c|^2

with ``P`` the weak-perspective projection to pixels, ``s`` its scale and ``B = basis * stddev``.
Dividing the pixel residuals by the scale (held at its value at the start of each solve)
measures the data term in model millimetres, so the prior does not depend on the image
resolution; ``prior`` is dimensionless and ``S = W L^2`` (mm^2, total landmark weight times the
models' squared landmark radius, :func:`facegeo.fit._solver.prior_scale`) makes it mean the same
for any model (the module docstring of :mod:`facegeo.fit._solver` derives it). For a fixed
camera the minimiser is closed form (Eq. 3.6 in these units): ``(sum w A^T A + prior S I) c = sum w A^T b`` with
``A_k = P' B_k``, ``b_k = (x_k - t) / s - P' mean_k``, ``P'`` the projection's linear part / s
(:func:`facegeo.fit._solver.normal_equations`).

The solvers (``method=``) are those of :mod:`facegeo.fit._solver`; jaw matching (``contour=``)
is :mod:`facegeo.fit.contour`. The prior and the landmark weights default to the tuned values
of :mod:`facegeo.fit.defaults`.
"""

from __future__ import annotations

import weakref

import numpy as np

from ..errors import InputError
from ..landmarks.definition import LandmarkDefinition
from ..models.pca import PCAModel
from ._solver import LandmarkRows, Photo, alternate, check_landmarks, check_weights, finish, landmark_rows, linear_shape
from ._solver import prior_scale, solve_spd
from . import contour as _jaw_rules
from .contour import CONTOUR_MODES, check_contour, outline_strip
from .defaults import CONTOUR, JAW_MODES, SELECTION_RANKING_COMPONENTS, SELECTION_RTOL, TUNED, resolve, resolve_selection
from .jaw_modes import with_jaw_modes
from .results import FitResult

__all__ = ["FitResult", "fit_single", "select_model", "CONTOUR_MODES", "SELECTION_CONTOUR"]

SELECTION_CONTOUR = {"silhouette": "closest"}
"""Jaw rule -> the rule of the fits that rank the models of a model selection (``model_errors``);
the chosen model is then fitted again with the rule asked for. With ``"silhouette"`` the jaw
points slide along the outline and the model that best takes in a narrow real jaw wins whatever
the expression: on the hand-labelled franck frames of ``benchmarks/eval_model_selection.py``
ranking by the silhouette fits' RMS (all 68 points) got 0.613 of the test frames right, by
their inner 51 points 0.806, by the "closest" fits' RMS (as before the silhouette rule) 1.000."""


def select_model(errors: dict, landmarks, neutral_margin: float | None = None) -> str:
    """The expression model a model selection returns: the smallest RMS, with neutral as the default.

    Parameters
    ----------
    errors : dict str -> float
        RMS (px) of every candidate model (``FitResult.model_errors``).
    landmarks : (68, 2) float, px
        The fitted landmarks; their RMS radius (:func:`facegeo.validate.point_spread`) is the unit
        of ``neutral_margin``.
    neutral_margin : float or None, landmark radii
        ``"neutral"`` (when a candidate) is kept unless the best model's RMS is lower by more than
        this; ``None``: no preference (the smallest RMS). On real faces the non-neutral corpus models
        fit a neutral face within a few hundredths of a pixel of each other and of neutral, so the
        smallest RMS is a coin toss among them (issue 13: "surprise" on 20 of 32 hand-labelled
        neutral franck frames).
    """
    best = min(errors, key=errors.get)
    if neutral_margin is None or "neutral" not in errors or best == "neutral":
        return best
    from ..validate import point_spread

    radius = float(np.hypot(*point_spread(landmarks)))
    return "neutral" if errors["neutral"] - errors[best] <= float(neutral_margin) * radius else best


_MODEL_ROWS: dict[tuple, tuple] = {}


def model_rows(model: PCAModel, rows: LandmarkRows) -> tuple[np.ndarray, np.ndarray]:
    """``(mean_c (q, 3), jac_c (q, 3, k))`` mm: a PCA model's mean and ``basis * stddev`` at the candidate
    rows of ``rows`` (read-only arrays, cached on the model and rows objects: a model's arrays are not
    to be changed in place once it has been fitted)."""
    key = (id(model), id(rows))
    hit = _MODEL_ROWS.get(key)
    if hit is not None and hit[0]() is model and hit[1]() is rows:
        return hit[2]
    rows.check_vertices(model.n_vertices)
    mean_c = model.mean[rows.xyz].reshape(-1, 3)
    jac_c = (model.basis[rows.xyz] * model.stddev).reshape(len(rows.cand), 3, -1)
    for a in (mean_c, jac_c):
        a.flags.writeable = False
    for k in [k for k, v in _MODEL_ROWS.items() if v[0]() is None or v[1]() is None]:
        del _MODEL_ROWS[k]                          # entries of models that are gone
    _MODEL_ROWS[key] = (weakref.ref(model), weakref.ref(rows), (mean_c, jac_c))
    return mean_c, jac_c


_OUTLINE_ROWS: dict[tuple, tuple] = {}


def contour_rows(definition: LandmarkDefinition, models: dict, contour: str) -> LandmarkRows:
    """The rows a fit with jaw rule ``contour`` works on: :func:`~facegeo.fit._solver.landmark_rows` of
    ``definition``, and for ``"silhouette"`` (with :data:`facegeo.fit.contour.OUTLINE_FRACTIONS` set) rows
    that also carry the outline strip (:func:`facegeo.fit.contour.outline_strip`) built on the mean of the
    ``"neutral"`` model of ``models`` (else the first); cached on the definition, model and fractions."""
    rows = landmark_rows(definition)
    fractions = tuple(_jaw_rules.OUTLINE_FRACTIONS)
    if contour != "silhouette" or not fractions:
        return rows
    model = models.get("neutral", next(iter(models.values())))
    key = (id(definition), id(model), fractions)
    hit = _OUTLINE_ROWS.get(key)
    if hit is not None and hit[0]() is definition and hit[1]() is model:
        return hit[2]
    rows.check_vertices(model.n_vertices)
    out = LandmarkRows(definition, outline=outline_strip(definition, model.mean, fractions))
    for k in [k for k, v in _OUTLINE_ROWS.items() if v[0]() is None or v[1]() is None]:
        del _OUTLINE_ROWS[k]
    _OUTLINE_ROWS[key] = (weakref.ref(definition), weakref.ref(model), out)
    return out


_PRIOR_SCALES: dict[tuple, tuple] = {}


def _prior_scale(models: dict, rows: LandmarkRows, w: np.ndarray) -> float:
    """:func:`~facegeo.fit._solver.prior_scale` of the models' means, cached on the model objects and weights."""
    key = (tuple(id(m) for m in models.values()), id(rows), w.tobytes())
    hit = _PRIOR_SCALES.get(key)
    if hit is not None and hit[0]() is rows and all(r() is m for r, m in zip(hit[1], models.values())):
        return hit[2]
    scale = prior_scale([m.mean for m in models.values()], rows, w)
    if len(_PRIOR_SCALES) > 64:
        _PRIOR_SCALES.clear()
    _PRIOR_SCALES[key] = (weakref.ref(rows), tuple(weakref.ref(m) for m in models.values()), scale)
    return scale


def _prior_rows(prior, k):
    return np.sqrt(prior) * np.eye(k), np.zeros(k)


def _fit_pca(x, model: PCAModel, rows: LandmarkRows, w, prior, max_iterations, tol, contour, refine, method):
    mean_c, jac_c = model_rows(model, rows)
    k = model.n_components
    photo = Photo(x, w, rows, contour, refine)
    c, it, conv = alternate([photo], [(mean_c, jac_c)], *_prior_rows(prior, k), np.zeros(k),
                            max_iterations=max_iterations, tol=tol, method=method)
    return photo, c, it, conv, linear_shape(mean_c, jac_c, c)


def _fit_ranking(x, models: dict, rows, w, prior, max_iterations, tol, contour, refine, components) -> Photo:
    """The shared fit of a fast model selection (:func:`fit_single`'s ``full_fits``): the first model's mean
    and its leading ``components`` basis columns, plus one column per other model, its mean minus the
    first's (coefficient 1: that model's mean), so that one fit finds a camera and jaw correspondences
    that suit whichever of the models' expressions the face shows. Returns the finished photo state."""
    lins = [model_rows(m, rows) for m in models.values()]
    mean_c, jac_c = lins[0]
    jac = np.concatenate([jac_c[:, :, :components], np.stack([m - mean_c for m, _ in lins[1:]], axis=2)], axis=2)
    k = jac.shape[2]
    photo = Photo(x, w, rows, contour, refine)
    alternate([photo], [(mean_c, jac)], *_prior_rows(prior, k), np.zeros(k),
              max_iterations=max_iterations, tol=tol, method="lm", rtol=SELECTION_RTOL)
    return photo


def _refit_warm(start: Photo, x, model: PCAModel, rows, prior, theta0, max_iterations, tol):
    """A full LM fit of ``model`` from another model's finished fit (``start``: its camera and jaw
    correspondences, left unchanged) and the start coefficients ``theta0``; as :func:`_fit_pca`."""
    mean_c, jac_c = model_rows(model, rows)
    photo = Photo(x, start.w, rows, start.contour, start.refine)
    photo.camera, photo.sel, photo.metric = start.camera, start.sel.copy(), start.metric
    c, it, conv = alternate([photo], [(mean_c, jac_c)], *_prior_rows(prior, model.n_components), theta0,
                            max_iterations=max_iterations, tol=tol, method="lm", warm=True, rtol=SELECTION_RTOL)
    return photo, c, it, conv, linear_shape(mean_c, jac_c, c)


_GROUPS: dict[tuple, tuple] = {}


def _same_basis_groups(jacs: list) -> list[list[int]]:
    """Indices of ``jacs`` (models' ``(q, 3, k)`` candidate-row bases) grouped by equal basis (to 1e-9 of the
    largest entry), cached on the arrays (those of :func:`model_rows`). The per-expression models of one
    identity set whose expressions add a fixed offset (the SFM's blendshapes) share one basis."""
    key = tuple(id(j) for j in jacs)
    hit = _GROUPS.get(key)
    if hit is not None and all(r() is j for r, j in zip(hit[0], jacs)):
        return hit[1]
    groups: list[list[int]] = []
    for i, j in enumerate(jacs):
        for g in groups:
            ref = jacs[g[0]]
            if ref.shape == j.shape and np.allclose(ref, j, rtol=0.0, atol=1e-9 * float(np.abs(ref).max())):
                g.append(i)
                break
        else:
            groups.append([i])
    for k in [k for k, v in _GROUPS.items() if any(r() is None for r in v[0])]:
        del _GROUPS[k]
    _GROUPS[key] = (tuple(weakref.ref(j) for j in jacs), groups)
    return groups


def rank_models(photo: Photo, models: dict, prior: float) -> tuple[dict, dict]:
    """Every model's landmark RMS with the camera and jaw correspondences of one finished fit.

    For each model the coefficients are the closed-form minimiser of the fit's energy (module
    docstring) for ``photo``'s camera and correspondences, held fixed: one small linear solve per
    model instead of a fit (the ranking stage of a fast model selection, :func:`fit_single`'s
    ``full_fits``). Models that share a basis (the SFM's per-expression models: the same identity
    space, shifted by each blendshape) share one normal matrix and one solve.

    Parameters
    ----------
    photo : facegeo.fit._solver.Photo
        A finished fit's state: landmarks (68, 2) px, weights, camera, correspondences.
    models : dict str -> PCAModel
    prior : float, mm^2
        The solver's prior weight (dimensionless prior times :func:`~facegeo.fit._solver.prior_scale`).

    Returns
    -------
    ``(rms, coefficients)``: dicts name -> RMS (px, unweighted, over the landmarks of non-zero weight, as
    ``FitResult.model_errors``) and name -> (k,) coefficients (standard deviations of the model).
    """
    cam = photo.camera
    lin = cam.matrix[:2, :3] / cam.scale                     # (2, 3) scaled rotation rows / s
    target = (photo.x - cam.matrix[:2, 3]) / cam.scale        # (68, 2) mm
    sw = np.repeat(np.sqrt(photo.w), 2)[:, None]              # (136, 1)
    used = np.asarray(photo.w) > 0                            # (68,) the landmarks a fit sees
    names = list(models)
    lins = [model_rows(models[n], photo.rows) for n in names]
    rms, coefficients = {}, {}
    for group in _same_basis_groups([j for _, j in lins]):
        jac = lins[group[0]][1].take(photo.sel, axis=0)        # (68, 3, k)
        a = np.matmul(lin, jac).reshape(-1, jac.shape[2])      # (136, k)
        aw = a * sw
        h = aw.T @ aw
        h[np.diag_indices_from(h)] += prior
        means = np.stack([lins[g][0] for g in group]).take(photo.sel, axis=1)          # (G, 68, 3)
        b = (target - means @ lin.T).reshape(len(group), -1).T                      # (136, G)
        theta = solve_spd(h, aw.T @ (b * sw))                  # (k, G)
        r = (a @ theta - b).reshape(-1, 2, len(group))
        err = cam.scale * np.sqrt((r * r).sum(axis=1)[used].mean(axis=0))
        for col, g in enumerate(group):
            rms[names[g]] = float(err[col])
            coefficients[names[g]] = theta[:, col].copy()
    return rms, coefficients


def fit_single(landmarks, models, definition: LandmarkDefinition, *, weights=TUNED, prior: float | None = None,
               max_iterations: int = 30, tol: float = 1e-3, contour: str | None = "closest",
               refine_camera: bool = True, method: str = "lm", family: str = "corpus",
               neutral_margin: float | None = None, full_fits=TUNED) -> FitResult:
    """Fit a PCA model (or choose among several) to 68 landmarks of one image.

    Parameters
    ----------
    landmarks : (68, 2) float, px, iBUG order
    models : PCAModel or dict str -> PCAModel
        With several, each is fitted and the one with the smallest RMS is returned (with
        ``neutral_margin``, ``"neutral"`` unless another beats it by more); ``model_errors`` holds
        every model's RMS (px) over the landmarks of non-zero weight (a landmark left out of the fit
        by a zero weight does not vote on the model either). With ``contour="silhouette"`` the models are ranked by fits with
        the ``"closest"`` rule (:data:`SELECTION_CONTOUR`) and the chosen one is fitted again with
        ``"silhouette"``, so its ``model_errors`` entry is not the result's ``rms``. With
        ``full_fits`` below the number of models, only that many are fitted fully (below).
    definition : LandmarkDefinition
    weights : (68,) float, dict group -> weight, None or TUNED
        Per-landmark weights; ``None``: the thesis's (:func:`facegeo.landmarks.landmark_weights`);
        default: the tuned set of :mod:`facegeo.fit.defaults` (uniform with the mouth at 2).
    prior : float or None, dimensionless
        Weight of the squared Mahalanobis norm of the coefficients (standard deviations of the
        model) against the weighted mean squared landmark residual in units of the face's
        landmark radius (module docstring); ``None``: the tuned value of
        :mod:`facegeo.fit.defaults` for ``family``.
    max_iterations : int
    tol : float, mm
        Converged when no landmark/candidate vertex moves more than ``tol`` and the jaw
        correspondences did not change.
    contour : "hull" | "outward" | "closest" | "silhouette" or None
        Jaw matching rule (:mod:`facegeo.fit.contour`). Default ``"closest"``: on the rendered
        ground truth of ``benchmarks/eval_fit.py`` it gives the single fits' smallest flow error.
        ``None``: the family's rule for real faces, :data:`facegeo.fit.defaults.CONTOUR` (what
        ``facegeo fit`` uses; corpus ``"silhouette"``: the visible outline, read from the outline strip
        of :func:`contour_rows`; SFM ``"closest"``). With ``"silhouette"`` and the family's
        :data:`facegeo.fit.defaults.JAW_MODES` set, the chosen model is fitted again with the lower-face
        modes of :mod:`facegeo.fit.jaw_modes` beside its identity columns (the result's ``coefficients``
        then hold those modes' coefficients after the model's, in their SDs; ``model_errors`` are the
        plain models').
    refine_camera : bool
        Restricted camera by Levenberg-Marquardt (else closed-form affine -> nearest rotation);
        only for ``method="alternate"``.
    method : "lm" | "alternate"
        ``"lm"``: per pass, cameras and coefficients jointly by Levenberg-Marquardt (fast
        convergence); ``"alternate"``: the thesis's alternation (camera, jaw, closed form),
        which converges slowly because camera scale/pose and shape trade off.
    family : "corpus" | "sfm"
        Model family whose tuned defaults fill ``weights`` and ``prior`` (:mod:`facegeo.fit.defaults`).
    neutral_margin : float or None, landmark radii
        Model selection keeps ``"neutral"`` unless another model's RMS is lower by more than this
        times the landmarks' RMS radius (:func:`select_model`); ``None`` (default): the smallest RMS
        wins. ``facegeo fit`` passes :data:`facegeo.fit.defaults.REAL_FACE_NEUTRAL_MARGIN` with the
        corpus models (chosen on hand-labelled real frames; not the default, since on the rendered
        ground truth it costs the pure-expression single fits).
    full_fits : int, None or TUNED
        Fast model selection (``method="lm"``): one shared ranking fit (:func:`_fit_ranking`: the
        first model's mean and leading components plus one column per other model's mean
        difference, so its camera and jaw suit whichever expression the face shows), every model
        ranked by the RMS of its closed-form coefficients at that fit's camera and jaw
        (:func:`rank_models`), and only the ``full_fits`` best fitted fully, each from the ranking
        fit's camera and jaw (not from scratch); the choice (``neutral_margin`` included) is made
        among those. ``model_errors`` then holds the full fits' RMS for those and the ranking RMS
        for the others. ``None``: every model fitted fully from scratch (as before). Default: the
        family's :data:`facegeo.fit.defaults.SELECTION_FULL_FITS` (corpus ``None``; SFM 2, what
        ``facegeo fit --model sfm`` runs: about 3x faster than fitting its 7 models, and on the
        SFM rendered truth as accurate, ``benchmarks/eval_fit.py --model sfm``).

    Examples
    --------
    Fit the corpus's per-expression models to a rendered face's ground-truth landmarks:

    >>> from facegeo.camera import framing_camera
    >>> from facegeo.corpus import Corpus
    >>> from facegeo.fit import fit_single
    >>> from facegeo.render import render_face
    >>> c = Corpus.load()
    >>> v = c.vertices("id03", "neutral")
    >>> view = render_face(v, c.faces, c.colors("id03"), framing_camera(v, 256), 256,
    ...                    shading="albedo", landmarks=c.landmarks, backend="reference")
    >>> fit = fit_single(view.landmarks, c.expression_models(), c.landmarks)
    >>> fit.model_name, bool(fit.converged), bool(fit.rms < 1.0)
    ('neutral', True, True)
    """
    tuned = resolve("single", family, weights=weights, prior=prior)
    contour = CONTOUR[family] if contour is None else contour
    check_contour(contour)   # before the landmarks, so a wrong option is named whatever the landmarks
    x = check_landmarks("landmarks", landmarks)
    w = check_weights(tuned["weights"])
    prior = tuned["prior"]
    plain = landmark_rows(definition)
    if isinstance(models, PCAModel):
        models = {models.name or "model": models}
    if not isinstance(models, dict) or not models or not all(isinstance(m, PCAModel) for m in models.values()):
        raise InputError("models: expected a PCAModel or a non-empty dict of PCAModels")
    if prior < 0:
        raise InputError(f"prior: expected a non-negative weight, got {prior}")
    for model in models.values():
        plain.check_vertices(model.n_vertices)
    ranking = SELECTION_CONTOUR.get(contour, contour) if len(models) > 1 else contour
    rows = contour_rows(definition, models, ranking)
    prior_mm2 = float(prior) * _prior_scale(models, rows, w)
    fits = {}
    errors = {}
    full_fits = resolve_selection(family, full_fits)
    fast = full_fits is not None and method == "lm" and full_fits < len(models)
    if fast:                                  # rank every model at one shared fit, fit the best fully
        first = _fit_ranking(x, models, rows, w, prior_mm2, int(max_iterations), float(tol), ranking, refine_camera,
                             SELECTION_RANKING_COMPONENTS)
        errors, start = rank_models(first, models, prior_mm2)
        chosen = sorted(errors, key=errors.get)[:full_fits]
    else:
        chosen = list(models)
    for name in chosen:
        if fast:
            photo, c, it, conv, shape_c = _refit_warm(first, x, models[name], rows, prior_mm2, start[name],
                                                      int(max_iterations), float(tol))
        else:
            photo, c, it, conv, shape_c = _fit_pca(x, models[name], rows, w, prior_mm2, int(max_iterations),
                                                   float(tol), ranking, refine_camera, method)
        errors[name] = float(np.sqrt(np.mean(photo.residuals(shape_c)[w > 0] ** 2)))
        fits[name] = (photo, c, it, conv)
    name = select_model({n: errors[n] for n in fits}, x, neutral_margin)
    model = models[name]
    modes = JAW_MODES.get(family) if contour == "silhouette" else None
    if modes:                                 # the lower-face modes beside the chosen model's identity columns
        model = with_jaw_modes(model, definition, int(modes[0]), float(modes[1]), orthogonal=modes[2:] != (False,))
    if ranking != contour or modes:           # the chosen model, fitted with the rule asked for
        fits[name] = _fit_pca(x, model, contour_rows(definition, models, contour), w, prior_mm2,
                              int(max_iterations), float(tol), contour, refine_camera, method)[:4]
    photo, c, it, conv = fits[name]
    return finish(photo, model.shape(c), c, name, it, conv, errors, sd_coefficients=c)
