"""Ground-truth evaluation of the fits on synthetic scenes (the harness of the fit benchmarks, render test and tests).

A :class:`Scene` is one identity from :func:`facegeo.synth.sample_identity` (``seed``) seen in
two photos (target, reference) at two poses (yaw within +-``max_yaw``, pitch within
+-``max_pitch`` deg), each with its ground-truth landmarks (:func:`facegeo.render.ground_truth_landmarks`)
and the ground-truth expression flow (reference shape - target shape seen by the target camera)
restricted to the pixels inside the hull of the target's landmarks. Kinds:

- ``"pure"``: two different corpus expressions (:data:`facegeo.synth.EXPRESSIONS`);
- ``"mixed"``: each photo a random convex mixture of the control weights of two or three
  non-neutral corpus expressions (an expression no single per-expression model holds).

Methods (:data:`METHODS`): ``"single"`` (two independent :func:`~facegeo.fit.fit_single` with
model selection, the thesis's baseline), ``"joint"`` (:func:`~facegeo.fit.fit_joint`, every
expression pair), ``"tensor"`` (:func:`~facegeo.fit.fit_joint_tensor`), ``"mixture"``
(:func:`~facegeo.fit.fit_joint_mixture`: each photo a convex mixture of the per-expression
models, one shared identity). Metrics per scene
(:func:`score`): pose error (deg, largest of the yaw / pitch / roll errors, mean over the two
photos), mesh error (mm, RMS vertex distance after a similarity alignment, mean over the two
photos) and the flow error: mean end-point error (px) of the fitted expression flow against the
truth over the pixels covered in both, and that divided by the mean true flow magnitude there.

Scenes of another model (:mod:`facegeo.testing.sfm_scenes`, the Surrey Face Model) are built by
:func:`render_scene` the same way. :func:`pose_diagnostics` splits a fit's pose error (issue 13):
cameras fitted to the same landmarks with the true mesh and with the true identity's neutral face
(:func:`camera_for_mesh`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, UnknownNameError
from ..fit.defaults import fit_defaults

__all__ = ["View", "Scene", "KINDS", "METHODS", "TUNED_PRIORS", "make_scene", "noisy_landmarks", "fit_scene", "score",
           "summarise", "similarity_rms", "pose_error", "hull_mask", "render_scene", "camera_for_mesh",
           "pose_diagnostics"]

KINDS = ("pure", "mixed")
METHODS = ("single", "joint", "tensor", "mixture")
TUNED_PRIORS = {m: fit_defaults(m, "corpus") for m in METHODS}
"""method -> the corpus family's tuned keywords of its fit (:mod:`facegeo.fit.defaults`)."""


@dataclass(frozen=True)
class View:
    """One photo: ``vertices`` (n, 3) mm, ``camera`` (WeakPerspective), ``landmarks`` (68, 2) px;
    ``expression`` its label and ``weights`` its true expression weights (corpus expression name ->
    weight, summing to 1: one entry of 1.0 for a pure scene, the mixture's controls weights for a
    mixed one)."""

    vertices: np.ndarray
    camera: object
    landmarks: np.ndarray
    expression: str
    weights: dict


@dataclass(frozen=True)
class Scene:
    """Two photos of one identity; ``flow`` (H, W, 2) float32 px and ``mask`` (H, W) bool: the truth;
    ``neutral`` the identity's neutral face (n, 3) mm."""

    seed: int
    kind: str
    target: View
    reference: View
    flow: np.ndarray
    mask: np.ndarray
    size: int
    neutral: np.ndarray | None = None      # (n, 3) mm: the identity with a neutral face


def similarity_rms(a: np.ndarray, b: np.ndarray) -> float:
    """RMS distance (mm) between ``a`` (n, 3) aligned to ``b`` (n, 3) by the best similarity (Umeyama) and ``b``."""
    ca, cb = a - a.mean(0), b - b.mean(0)
    u, s, vt = np.linalg.svd(ca.T @ cb)
    e = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ e @ vt
    scale = np.trace(np.diag(s) @ e) / np.sum(ca ** 2)
    return float(np.sqrt(np.mean(np.sum((scale * ca @ rot - cb) ** 2, axis=1))))


def pose_error(camera, truth) -> float:
    """Largest of the yaw, pitch and roll errors (deg) of ``camera`` against ``truth``."""
    d = np.array([camera.yaw - truth.yaw, camera.pitch - truth.pitch, camera.roll - truth.roll])
    d = (d + np.pi) % (2 * np.pi) - np.pi
    return float(np.degrees(np.max(np.abs(d))))


def hull_mask(points: np.ndarray, size: int) -> np.ndarray:
    """(size, size) bool: pixel centres inside the convex hull of ``points`` (k, 2) px."""
    import cv2
    from scipy.spatial import ConvexHull

    hull = points[ConvexHull(points).vertices]
    mask = np.zeros((size, size), np.uint8)
    cv2.fillConvexPoly(mask, np.round(hull * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    return mask.astype(bool)


def _mixture(rng) -> tuple[dict, str, dict]:
    from ..synth import EXPRESSION_CONTROLS, EXPRESSIONS

    names = [e for e in EXPRESSIONS if e != "neutral"]
    pick = rng.choice(len(names), size=int(rng.integers(2, 4)), replace=False)
    w = rng.dirichlet(np.ones(len(pick)))
    controls: dict[str, float] = {}
    for i, wi in zip(pick, w):
        for c, v in EXPRESSION_CONTROLS[names[i]].items():
            controls[c] = controls.get(c, 0.0) + float(wi) * v
    label = "+".join(f"{wi:.2f} {names[i]}" for i, wi in zip(pick, w))
    return controls, label, {names[i]: float(wi) for i, wi in zip(pick, w)}


def make_scene(seed: int, kind: str, faces: np.ndarray, definition, size: int = 512, *,
               max_yaw: float = 30.0, max_pitch: float = 10.0) -> Scene:
    """Render the ground truth of one scene (module docstring); everything drawn from ``seed``.

    Parameters
    ----------
    seed : int
        Identity ``sample_identity(seed)``; expressions and poses from ``default_rng([seed, kind])``.
    kind : "pure" | "mixed"
    faces : (m, 3) int64, definition : LandmarkDefinition
        The generator's topology (the corpus's).
    size : int, px (square images)
    max_yaw, max_pitch : float, deg
    """
    from ..synth import EXPRESSIONS, face_mesh, sample_identity

    if kind not in KINDS:
        raise UnknownNameError(f"kind: unknown {kind!r}; known: {', '.join(KINDS)}")
    rng = np.random.default_rng([int(seed), KINDS.index(kind)])
    ident = sample_identity(int(seed))
    if kind == "pure":
        a, b = rng.choice(len(EXPRESSIONS), size=2, replace=False)
        exprs = [(EXPRESSIONS[k], EXPRESSIONS[k], {EXPRESSIONS[k]: 1.0}) for k in (a, b)]
    else:
        exprs = [_mixture(rng), _mixture(rng)]
    shapes = [(face_mesh(ident, expr)[0], label, weights) for expr, label, weights in exprs]
    return render_scene(seed, kind, shapes, face_mesh(ident, {})[0], faces, definition, rng, size,
                        max_yaw=max_yaw, max_pitch=max_pitch)


def render_scene(seed: int, kind: str, shapes, neutral: np.ndarray, faces: np.ndarray, definition, rng,
                 size: int = 512, *, max_yaw: float = 30.0, max_pitch: float = 10.0) -> Scene:
    """The :class:`Scene` of two given shapes of one identity, each seen at a pose drawn from ``rng``.

    Parameters
    ----------
    shapes : two (vertices (n, 3) mm, label, weights) tuples
        Target and reference (``weights``: expression name -> true weight).
    neutral : (n, 3) float, mm
        The identity's neutral face (for the pose diagnostics of :func:`pose_diagnostics`).
    rng : numpy Generator
        Draws yaw within +-``max_yaw`` then pitch within +-``max_pitch`` (deg) per photo, in order.
    """
    from ..camera import framing_camera
    from ..flow import expression_flow
    from ..render import ground_truth_landmarks, rasterize

    views = []
    for v, label, weights in shapes:
        yaw, pitch = rng.uniform(-max_yaw, max_yaw), rng.uniform(-max_pitch, max_pitch)
        cam = framing_camera(v, size, yaw=np.radians(yaw), pitch=np.radians(pitch))
        vi = cam.project(v)
        lm = ground_truth_landmarks(vi, faces, definition, rasterize(vi, faces, size))
        views.append(View(v, cam, lm, label, weights))
    t, r = views
    flow, mask = expression_flow(t.vertices, r.vertices, faces, t.camera, size)
    return Scene(int(seed), kind, t, r, flow, mask & hull_mask(t.landmarks, size), int(size), neutral)


def camera_for_mesh(landmarks, vertices: np.ndarray, definition, weights=None, *, iterations: int = 20,
                    contour: str = "closest"):
    """The camera fitted to ``landmarks`` (68, 2) px with the mesh held at ``vertices`` (n, 3) mm.

    The fits' own camera steps (:class:`facegeo.fit._solver.Photo`): a closed-form camera from the
    inner landmarks, then the restricted camera by Levenberg-Marquardt and the jaw re-matched
    (``contour`` rule of :mod:`facegeo.fit.contour`) in turn until the correspondences stop changing. ``weights`` as the fits'
    (default: uniform). What the pose error of a fit would be if its shape were this mesh.
    """
    from ..fit._solver import Photo, check_landmarks, check_weights, landmark_rows
    from ..landmarks import UNIFORM_WEIGHTS

    rows = landmark_rows(definition)
    ph = Photo(check_landmarks("landmarks", landmarks), check_weights(UNIFORM_WEIGHTS if weights is None else weights),
               rows, contour, True)
    shape_c = np.asarray(vertices, dtype=np.float64)[rows.cand]
    ph.update(shape_c)
    for _ in range(int(iterations)):
        if not ph.update(shape_c):
            break
    ph.update(shape_c)
    return ph.camera


def pose_diagnostics(scene: Scene, landmarks_target, landmarks_reference, definition) -> dict:
    """Pose errors (deg, mean over the two photos) of cameras fitted to the scene's landmarks with
    the true mesh (``pose_true_mesh``) and with the true identity's neutral face (``pose_true_neutral``):
    how much of a fit's pose error is left when its shape is exactly right, or right but for the expression."""
    out = {}
    xs = (landmarks_target, landmarks_reference)
    views = (scene.target, scene.reference)
    out["pose_true_mesh"] = float(np.mean([pose_error(camera_for_mesh(x, v.vertices, definition), v.camera)
                                           for x, v in zip(xs, views)]))
    if scene.neutral is not None:
        out["pose_true_neutral"] = float(np.mean([pose_error(camera_for_mesh(x, scene.neutral, definition), v.camera)
                                                  for x, v in zip(xs, views)]))
    return out


def noisy_landmarks(scene: Scene, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Both photos' landmarks plus Gaussian noise of ``sigma`` px (seeded by the scene and ``sigma``)."""
    rng = np.random.default_rng([scene.seed, KINDS.index(scene.kind), int(round(100 * sigma))])
    return tuple(v.landmarks + (rng.normal(0.0, sigma, v.landmarks.shape) if sigma else 0.0)
                 for v in (scene.target, scene.reference))


def fit_scene(method: str, landmarks_target, landmarks_reference, models: dict, tensor, definition,
              priors: dict | None = None, family: str = "corpus"):
    """``(target FitResult, reference FitResult)`` of one method.

    ``priors``: ``{"prior": w}`` for single / joint, ``{"prior_identity": a, "prior_expression": b}``
    for the tensor, ``{"prior": w, "prior_mixture": m, "prior_style": s or None, "sparsity": l}``
    for the mixture; any of them may add ``"weights"`` (per-landmark weights, as
    :func:`~facegeo.fit.fit_single`). ``None``: the method's tuned values for the corpus models
    (:data:`TUNED_PRIORS`); ``family``: whose tuned values fill what ``priors`` leaves out.
    """
    from ..fit import fit_joint, fit_joint_mixture, fit_joint_tensor, fit_single

    if priors is None:
        priors = fit_defaults(method, family) if method in METHODS else {}
    priors = {**priors, "family": family}

    if method == "single":
        return (fit_single(landmarks_target, models, definition, **priors),
                fit_single(landmarks_reference, models, definition, **priors))
    if method == "joint":
        j = fit_joint(landmarks_target, landmarks_reference, models, definition, **priors)
    elif method == "mixture":
        j = fit_joint_mixture(landmarks_target, landmarks_reference, models, definition, **priors)
    elif method == "tensor":
        if tensor is None:
            raise InputError("method 'tensor' needs a TensorModel")
        j = fit_joint_tensor(landmarks_target, landmarks_reference, tensor, definition, **priors)
    else:
        raise UnknownNameError(f"method: unknown {method!r}; known: {', '.join(METHODS)}")
    return j.target, j.reference


def score(scene: Scene, fit_target, fit_reference, faces: np.ndarray) -> dict:
    """Metrics of one fitted scene: ``pose`` deg, ``mesh`` mm, ``epe`` px, ``gtflow`` px, ``flow`` (EPE / gtflow)."""
    from ..flow import expression_flow

    f_fit, m_fit = expression_flow(fit_target.vertices, fit_reference.vertices, faces, fit_target.camera,
                                   scene.size)
    m = scene.mask & m_fit
    if not m.any():
        raise InputError(f"scene {scene.seed} ({scene.kind}): the fitted face covers none of the true face region")
    epe = float(np.linalg.norm(f_fit[m] - scene.flow[m], axis=1).mean())
    gt = float(np.linalg.norm(scene.flow[m], axis=1).mean())
    return {"pose": float(np.mean([pose_error(fit_target.camera, scene.target.camera),
                                   pose_error(fit_reference.camera, scene.reference.camera)])),
            "pose_target": pose_error(fit_target.camera, scene.target.camera),
            "pose_reference": pose_error(fit_reference.camera, scene.reference.camera),
            "mesh": float(np.mean([similarity_rms(fit_target.vertices, scene.target.vertices),
                                   similarity_rms(fit_reference.vertices, scene.reference.vertices)])),
            "epe": epe, "gtflow": gt, "flow": epe / max(gt, 1e-12)}


def summarise(rows: list[dict], goal: float = 0.2) -> dict:
    """Scores of several scenes (dicts from :func:`score`, at least ``epe``, ``gtflow``, ``flow``)
    in one dict: the mean of every metric, plus three views of the flow error: ``pooled`` (sum
    of the scenes' EPE / sum of their true flow magnitudes), ``median`` and ``under_goal``
    (fraction of scenes at most ``goal``) of the per-scene fractions."""
    if not rows:
        raise InputError("summarise: no scenes")
    out = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k not in ("seed", "kind")}
    poses = [p for r in rows for p in (r.get("pose_target"), r.get("pose_reference")) if p is not None]
    if poses:
        out["pose_median"] = float(np.median(poses))          # over the photos
    fr = np.array([r["flow"] for r in rows])
    out.update(pooled=float(sum(r["epe"] for r in rows) / sum(r["gtflow"] for r in rows)),
               median=float(np.median(fr)), under_goal=float(np.mean(fr <= goal)))
    return out
