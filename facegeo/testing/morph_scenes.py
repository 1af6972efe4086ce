"""Ground truth for morphing (issue 16): rendered same-identity pairs and their true in-between frames.

A :class:`MorphScene` is one identity (:func:`facegeo.synth.sample_identity` of a seed no model was
built from; the corpus uses family 0) rendered twice, A (``t = 0``) and B (``t = 1``), with two
different corpus expressions and two poses (yaw within +-30 deg of the frontal view, at most
``max_apart`` deg apart; pitch, roll, scale and image position drawn too), on one static
textured background (the camera is still, the head moves in front of it). The truth at time
``t`` is the render of the interpolated state, exactly as :mod:`facegeo.apps.morph` interpolates
its fits: the camera by :func:`facegeo.apps.morph.interpolate_camera` (angles, scale and 2D
translation linear in ``t``) and the expression controls linear in ``t``, the mesh being
``facegeo.synth.face_mesh(identity, controls_t)``, with the identity's colours.

Scores (:func:`score_morph`) per intermediate frame: PSNR and SSIM over the truth's face mask
(eroded 2 px), and the temporal flicker of a sequence: the mean absolute difference between
each frame and the next one warped back onto it with the true motion between the two truth
meshes (:func:`facegeo.flow.backward_map`), over the face pixels that stay visible, minus the
same figure on the truth frames (shading changes with pose, so even the truth is not zero).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["MorphScene", "MorphTruth", "make_morph_scene", "interpolate_controls", "background_texture",
           "render_state", "truth_frames", "face_region", "score_morph", "flicker", "SCENE_PAIRS", "METHODS",
           "run_method", "evaluate_scene"]

SCENE_PAIRS = (("neutral", "smile"), ("neutral", "surprise"), ("sadness", "smile"), ("anger", "surprise"),
               ("fear", "neutral"), ("disgust", "asym_smile"), ("smile", "surprise"), ("neutral", "anger"))
"""Expression pairs (A, B) of the scenes, taken in turn by seed."""

METHODS = ("3d", "3d_none", "3d_temporal", "crossfade", "mesh", "flow")
"""What :func:`evaluate_scene` scores: the 3d method (:func:`facegeo.apps.morph.morph`, appearance
"full"), its two ablations of Fig. 5.5 (appearance "none" and "temporal") and the three 2D
baselines of :mod:`facegeo.imageops.morph2d`."""


@dataclass(frozen=True)
class MorphScene:
    """Two renders of one identity and what is needed to render any state between them.

    Attributes
    ----------
    seed : int
    size : int, px (square images)
    identity : facegeo.synth.IdentityParams
    expressions : (str, str), the corpus expressions of A and B
    controls : (dict, dict), their control weights
    cameras : (WeakPerspective, WeakPerspective)
    images : (2, H, W, 3) uint8, A and B on the background
    landmarks : (2, 68, 2) float64 px, the renderer's ground-truth landmarks (plus ``noise``)
    faces : (m, 3) int64; colors : (n, 3) float in [0, 1]
    background : (H, W, 3) uint8
    shading : "shaded" | "albedo"; backend : raster backend of the renders
    """

    seed: int
    size: int
    identity: object
    expressions: tuple
    controls: tuple
    cameras: tuple
    images: np.ndarray
    landmarks: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    background: np.ndarray
    shading: str
    backend: str


@dataclass(frozen=True)
class MorphTruth:
    """True frames at ``times``: ``frames (T, H, W, 3)`` uint8, ``masks (T, H, W)`` bool (face
    pixels), ``image_vertices (T, n, 3)`` float64 px of the true meshes and their ``faces (m, 3)``;
    ``landmarks (T, 68, 2)`` px when :func:`truth_frames` was given a landmark definition."""

    times: np.ndarray
    frames: np.ndarray
    masks: np.ndarray
    image_vertices: np.ndarray
    faces: np.ndarray
    landmarks: np.ndarray | None = None


def background_texture(size: int, seed: int) -> np.ndarray:
    """``(size, size, 3)`` uint8 seeded backdrop: smooth colour blotches plus finer grain and stripes.

    Structure at several scales, so that a method that smears or tears the background shows it,
    and no colour of a face is needed.
    """
    import cv2

    rng = np.random.default_rng([int(seed), 7])
    coarse = cv2.resize(rng.uniform(40, 220, (6, 6, 3)).astype(np.float32), (size, size),
                        interpolation=cv2.INTER_CUBIC)
    fine = cv2.GaussianBlur(rng.normal(0.0, 40.0, (size, size, 3)).astype(np.float32), (0, 0), size / 128)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    angle = rng.uniform(0, np.pi)
    stripes = 25.0 * np.sin((np.cos(angle) * x + np.sin(angle) * y) * (2 * np.pi / (size / 12)))
    return np.clip(coarse + fine + stripes[..., None], 0, 255).astype(np.uint8)


def interpolate_controls(controls_a: dict, controls_b: dict, t: float) -> dict:
    """Control weights linear in ``t`` (a control missing on one side counts as 0)."""
    names = sorted(set(controls_a) | set(controls_b))
    return {c: (1.0 - t) * controls_a.get(c, 0.0) + t * controls_b.get(c, 0.0) for c in names}


def _state(scene: MorphScene, t: float):
    """``(vertices (n, 3) mm, camera)`` of the true state at ``t``."""
    from ..apps.morph import interpolate_camera
    from ..synth import face_mesh

    v, _ = face_mesh(scene.identity, interpolate_controls(*scene.controls, float(t)))
    return v, interpolate_camera(*scene.cameras, float(t))


def _render(vertices, camera, faces, colors, background, shading, backend, definition=None):
    """The face rendered on ``background``: ``FaceRender`` with its image composited."""
    from ..render import render_face

    r = render_face(vertices, faces, colors, camera, background.shape[:2], shading=shading, backend=backend,
                    landmarks=definition)
    image = np.where(r.mask[..., None], r.image, background)
    return r, image


def make_morph_scene(seed: int, size: int = 512, *, faces=None, definition=None, max_yaw: float = 30.0,
                     max_apart: float = 30.0, shading: str = "shaded", backend: str = "auto",
                     noise: float = 0.0, expressions=None) -> MorphScene:
    """Render the two ends of one morph scene; everything drawn from ``seed``.

    Parameters
    ----------
    seed : int
        Identity ``sample_identity(seed)`` (use 1000 and above: the corpus's identities are family 0);
        poses from ``default_rng([seed, 16])``.
    size : int, px
    faces, definition : the generator's topology (default :func:`facegeo.synth.topology`)
    max_yaw, max_apart : float, deg
        Each yaw within +-``max_yaw``; the two yaws at least 5 and at most ``max_apart`` apart.
        Pitch within +-8, roll within +-5 deg; B's scale within 8 % of A's and its origin moved by
        up to 5 % of the image.
    shading, backend : as :func:`facegeo.render.render_face` ("albedo" with backend "reference"
        needs no GL)
    noise : float, px
        Gaussian noise added to the ground-truth landmarks (seeded).
    expressions : (str, str), optional
        Default: :data:`SCENE_PAIRS` ``[seed % 8]``.
    """
    from ..camera import WeakPerspective
    from ..synth import EXPRESSION_CONTROLS, face_mesh, sample_identity, topology

    if faces is None or definition is None:
        faces, definition, _, _ = topology()
    if max_apart < 5.0 or max_yaw <= 0:
        raise InputError(f"max_apart must be at least 5 deg and max_yaw positive, got {max_apart}, {max_yaw}")
    rng = np.random.default_rng([int(seed), 16])
    ea, eb = expressions if expressions is not None else SCENE_PAIRS[int(seed) % len(SCENE_PAIRS)]
    ident = sample_identity(int(seed))
    yaw_a = rng.uniform(-max_yaw, max_yaw)
    apart = rng.uniform(5.0, max_apart)
    sign = rng.choice([-1.0, 1.0])
    if abs(yaw_a + sign * apart) > max_yaw:
        sign = -sign
    yaw_b = float(np.clip(yaw_a + sign * apart, -max_yaw, max_yaw))
    scale = 1.8 * size / 512
    cams = []
    for yaw, s, dx, dy in ((yaw_a, 1.0, 0.0, 0.0),
                           (yaw_b, rng.uniform(0.92, 1.08), rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05))):
        cams.append(WeakPerspective(scale * s, np.radians(yaw), np.radians(rng.uniform(-8, 8)),
                                    np.radians(rng.uniform(-5, 5)), (size - 1) / 2 + dx * size,
                                    size / 2 + 0.04 * size + dy * size))
    background = background_texture(size, seed)
    images, landmarks, colors = [], [], None
    for expr, cam in zip((ea, eb), cams):
        v, colors = face_mesh(ident, expr)
        r, image = _render(v, cam, faces, colors, background, shading, backend, definition)
        images.append(image)
        lm = r.landmarks
        if noise:
            lm = lm + rng.normal(0.0, noise, lm.shape)
        landmarks.append(lm)
    return MorphScene(int(seed), int(size), ident, (ea, eb),
                      (dict(EXPRESSION_CONTROLS[ea]), dict(EXPRESSION_CONTROLS[eb])), tuple(cams),
                      np.stack(images), np.stack(landmarks), np.asarray(faces, np.int64), colors, background,
                      shading, backend)


def render_state(scene: MorphScene, t: float, definition=None):
    """The true state at ``t``: :class:`facegeo.render.FaceRender` (with the ground-truth landmarks
    of ``definition`` if given) and its image on the background ``(H, W, 3)`` uint8."""
    v, cam = _state(scene, t)
    return _render(v, cam, scene.faces, scene.colors, scene.background, scene.shading, scene.backend, definition)


def truth_frames(scene: MorphScene, times, definition=None) -> MorphTruth:
    """The true frames at ``times`` (T,) in [0, 1] (the ends: the scene's own images); with a landmark
    ``definition`` their ground-truth landmarks too."""
    t = np.asarray(times, np.float64)
    out = [render_state(scene, float(x), definition) for x in t]
    lms = None if definition is None else np.stack([r.landmarks for r, _ in out])
    return MorphTruth(t, np.stack([im for _, im in out]), np.stack([r.mask for r, _ in out]),
                      np.stack([r.vertices_image for r, _ in out]), scene.faces, lms)


def face_region(mask, erode: int = 2) -> np.ndarray:
    """``(H, W)`` bool: ``mask`` eroded by ``erode`` px (the face, without its jagged outline)."""
    import cv2

    m = np.asarray(mask, np.uint8)
    if erode > 0:
        m = cv2.erode(m, np.ones((2 * erode + 1, 2 * erode + 1), np.uint8))
    return m > 0


def _step_residuals(frames, truth: MorphTruth) -> np.ndarray:
    """``(T - 1,)`` mean abs difference (grey levels) of frame k and frame k+1 warped onto it by the true motion."""
    from ..flow import backward_map
    from ..imageops import warp

    out = []
    for k in range(len(frames) - 1):
        vk, vn = truth.image_vertices[k], truth.image_vertices[k + 1]
        bmap, valid = backward_map(vn, vk, truth.faces, truth.masks.shape[1:], backend="reference")
        region = face_region(truth.masks[k]) & valid
        moved = warp(frames[k + 1], bmap).astype(np.float64)
        out.append(float(np.abs(moved[region] - frames[k][region].astype(np.float64)).mean()))
    return np.array(out)


def flicker(frames, truth: MorphTruth, truth_residuals=None) -> float:
    """Temporal flicker (grey levels) of ``frames (T, H, W, 3)`` against the truth's own (module docstring).

    ``truth_residuals``: the truth's per-step residuals if already computed (:func:`score_morph`
    computes them once per scene).
    """
    base = _step_residuals(truth.frames, truth) if truth_residuals is None else truth_residuals
    return float(np.mean(_step_residuals(frames, truth) - base))


def score_morph(frames, truth: MorphTruth, *, truth_residuals=None) -> dict:
    """Scores of one morph ``frames (T, H, W, 3)`` uint8 against ``truth`` (same times).

    Returns
    -------
    dict
        ``psnr``, ``ssim``: per intermediate frame ``(T - 2,)`` arrays over the face region;
        ``psnr_mean``, ``ssim_mean``; ``psnr_image``: mean over the intermediate frames of the
        whole-image PSNR (background included); ``flicker`` (grey levels, see :func:`flicker`).
    """
    from ..metrics import psnr, ssim

    f = np.asarray(frames)
    if f.shape != truth.frames.shape:
        raise InputError(f"frames: expected shape {truth.frames.shape} (the truth's), got {f.shape}")
    ps, ss, pi = [], [], []
    for k in range(1, len(f) - 1):
        region = face_region(truth.masks[k])
        ps.append(psnr(f[k], truth.frames[k], region))
        ss.append(ssim(f[k], truth.frames[k], region))
        pi.append(psnr(f[k], truth.frames[k]))
    return {"psnr": np.array(ps), "ssim": np.array(ss), "psnr_mean": float(np.mean(ps)),
            "ssim_mean": float(np.mean(ss)), "psnr_image": float(np.mean(pi)),
            "flicker": flicker(f, truth, truth_residuals)}


def run_method(name: str, scene: MorphScene, n: int, models=None, definition=None) -> tuple[np.ndarray, float]:
    """``(frames (n + 2, H, W, 3) uint8, seconds)`` of one :data:`METHODS` entry on the scene's ends.

    ``models``, ``definition``: the 3d method's (e.g. ``Corpus.expression_models()`` and
    ``Corpus.landmarks``); the 2D baselines need neither.
    """
    import time

    from ..apps.morph import interpolate_times, morph
    from ..errors import UnknownNameError
    from ..imageops.morph2d import BASELINES

    if name not in METHODS:
        raise UnknownNameError(f"unknown morph method {name!r}; known: {', '.join(METHODS)}")
    (a, b), (la, lb) = scene.images, scene.landmarks
    start = time.perf_counter()
    if name in BASELINES:
        frames = BASELINES[name](a, b, la, lb, interpolate_times(n))
    else:
        appearance = {"3d": "full", "3d_none": "none", "3d_temporal": "temporal"}[name]
        frames = morph(a, b, la, lb, n=n, method="3d", models=models, faces=scene.faces, definition=definition,
                       same_person=True, appearance=appearance).frames
    return frames, time.perf_counter() - start


def evaluate_scene(scene: MorphScene, n: int, methods=METHODS, *, models=None, definition=None,
                   truth: MorphTruth | None = None) -> dict:
    """``{method: score_morph(...) plus "seconds"}`` of ``methods`` on one scene, ``n`` intermediate frames."""
    from ..apps.morph import interpolate_times

    truth = truth_frames(scene, interpolate_times(n)) if truth is None else truth
    base = _step_residuals(truth.frames, truth)
    out = {}
    for name in methods:
        frames, seconds = run_method(name, scene, n, models, definition)
        out[name] = {**score_morph(frames, truth, truth_residuals=base), "seconds": seconds}
    return out
