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

import numpy as np

from ..errors import InputError
from ..landmarks.definition import LandmarkDefinition
from ..models.pca import PCAModel
from ._solver import LandmarkRows, Photo, alternate, check_landmarks, check_weights, finish, landmark_rows, linear_shape
from ._solver import prior_scale
from .contour import CONTOUR_MODES, check_contour
from .defaults import CONTOUR, TUNED, resolve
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


def _fit_pca(x, model: PCAModel, rows: LandmarkRows, w, prior, max_iterations, tol, contour, refine, method):
    rows.check_vertices(model.n_vertices)
    mean_c = model.mean[rows.xyz].reshape(-1, 3)
    jac_c = (model.basis[rows.xyz] * model.stddev).reshape(len(rows.cand), 3, -1)
    k = model.n_components
    photo = Photo(x, w, rows, contour, refine)
    c, it, conv = alternate([photo], [(mean_c, jac_c)], np.sqrt(prior) * np.eye(k), np.zeros(k), np.zeros(k),
                            max_iterations=max_iterations, tol=tol, method=method)
    return photo, c, it, conv, linear_shape(mean_c, jac_c, c)


def fit_single(landmarks, models, definition: LandmarkDefinition, *, weights=TUNED, prior: float | None = None,
               max_iterations: int = 30, tol: float = 1e-3, contour: str | None = "closest",
               refine_camera: bool = True, method: str = "lm", family: str = "corpus",
               neutral_margin: float | None = None) -> FitResult:
    """Fit a PCA model (or choose among several) to 68 landmarks of one image.

    Parameters
    ----------
    landmarks : (68, 2) float, px, iBUG order
    models : PCAModel or dict str -> PCAModel
        With several, each is fitted and the one with the smallest RMS is returned (with
        ``neutral_margin``, ``"neutral"`` unless another beats it by more); ``model_errors`` holds
        every model's RMS (px). With ``contour="silhouette"`` the models are ranked by fits with
        the ``"closest"`` rule (:data:`SELECTION_CONTOUR`) and the chosen one is fitted again with
        ``"silhouette"``, so its ``model_errors`` entry is not the result's ``rms``.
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
        ``facegeo fit`` uses; corpus ``"silhouette"``: the visible outline; SFM ``"closest"``).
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
    rows = landmark_rows(definition)
    if isinstance(models, PCAModel):
        models = {models.name or "model": models}
    if not isinstance(models, dict) or not models or not all(isinstance(m, PCAModel) for m in models.values()):
        raise InputError("models: expected a PCAModel or a non-empty dict of PCAModels")
    if prior < 0:
        raise InputError(f"prior: expected a non-negative weight, got {prior}")
    for model in models.values():
        rows.check_vertices(model.n_vertices)
    prior_mm2 = float(prior) * prior_scale([m.mean for m in models.values()], rows, w)
    fits = {}
    errors = {}
    ranking = SELECTION_CONTOUR.get(contour, contour) if len(models) > 1 else contour
    for name, model in models.items():
        photo, c, it, conv, shape_c = _fit_pca(x, model, rows, w, prior_mm2, int(max_iterations),
                                               float(tol), ranking, refine_camera, method)
        errors[name] = float(np.sqrt(np.mean(photo.residuals(shape_c) ** 2)))
        fits[name] = (photo, c, it, conv)
    name = select_model(errors, x, neutral_margin)
    model = models[name]
    if ranking != contour:                    # the chosen model, fitted with the rule asked for
        fits[name] = _fit_pca(x, model, rows, w, prior_mm2, int(max_iterations), float(tol), contour,
                              refine_camera, method)[:4]
    photo, c, it, conv = fits[name]
    return finish(photo, model.shape(c), c, name, it, conv, errors, sd_coefficients=c)
