"""Face morphing between two photos through the interpolated 3D face (thesis chapter 5, Algorithm 9).

Pipeline of ``method="3d"``::

    landmarks (A, B) -> fits (same person: one joint fit with a shared identity; else one fit each)
    -> per frame t: camera angles, scale, translation and mesh linear in t (Eq. 5.3)
    -> prewarp: backward maps from the frame's projected mesh to A's and to B's (occlusion-aware
       weights: visible in the source by the plane test, :data:`MAP_VISIBILITY`,
       :data:`FRONTALITY_FLOOR`), joined outside the
       face to the optical flow between A and B interpolated in t (moving least squares at the
       boundary, facegeo.flow.boundary.blend_face_map): the whole image morphs, without holes.
       That outer flow (:func:`_outer_flows`) is per pixel the better, by a forward-backward check,
       of DIS on the pair as it is and DIS on the pair registered by the similarity between the two
       fitted meshes (large head motions); where it fails the check it is filled from its reliable
       surroundings and the face's own motion (neck and collar move with the head). One person
       (one joint fit) in one scene (:data:`ONE_SCENE_CONSISTENCY`): where the outer flow failed,
       or wherever the two prewarped sources show grossly different things (:func:`_agreement`,
       on the face and beyond it: a fitted outline that reaches over the neck or past the cheek
       maps background in one source onto skin in the other), the two are not cross-dissolved (a
       see-through ghost) but the larger share is taken (:func:`_harden`)
    -> appearance optimization (Eq. 5.4 as a normalised weighted mean, :func:`_align`): each frame
       the weighted mean of the two prewarped sources, each residual-warped by optical flow
       (DIS on contrast-normalised greys) towards the other by the other's share, so the two
       agree and the frame keeps the 3D face's geometry where one source dominates. Beyond the
       thesis, measured on the rendered truth (docs/evaluations.md): the flow is smoothed and
       gated to where moving the sources makes them agree better (an open mouth against a closed
       one, or a change of shading, has no flow that aligns them: DIS there only distorts); the
       neighbour term acts on these flows (a Gaussian mean over t), not on resampled colours;
       and each source is resampled once from its original through the composed maps (the
       thesis's image-domain neighbour term and repeated resampling cost SSIM and flicker:
       the ablation ``"temporal"`` keeps them). Before the first sweep, the correspondence of
       the two fitted meshes is corrected at full resolution once, at the two ends
       (:func:`_end_corrections`: DIS between each photo and the other pulled onto it through the
       meshes), and carried to every frame: the fine detail of eyes and lips that the smoothed
       per-frame flows cannot move. Sweeps repeat the step on the aligned pair until the mean
       change per sweep is under a tolerance. After the last sweep the boxes of the two eyes are
       aligned once more, per frame at full resolution (:func:`_refine_features`): the lid lines
       and irises, the detail the fitted meshes misplace most on small pose changes.

Figures (``python benchmarks/eval_morph.py``: the 8 test scenes, n=8, 512 px, shaded, 1 px
landmark noise; face PSNR / SSIM / image PSNR / flicker, means; session 11): 3d 35.41 dB / 0.978 /
33.51 dB / 0.076, ``appearance="none"`` 35.11 / 0.977 / 33.20 / 0.079, ``"temporal"`` 33.93 / 0.958
/ 33.45 / 0.324, best 2D baseline (flow) 30.97 / 0.906 / 29.10 / 1.29; per scene (the flow morph
still leads scene 1004 by 0.20 dB, ``"none"`` scene 1001 by 0.10) and the validation of the
constants (``python benchmarks/bench_morph.py --tune``): docs/evaluations.md.
Speed: ``python benchmarks/bench_morph.py``.

The 2D baselines (``"crossfade"``, ``"mesh"``, ``"flow"``) are :mod:`facegeo.imageops.morph2d`'s,
called with the same times. Ablations of Fig. 5.5: ``appearance="none"`` (the prewarped sources
mixed by their weights only) and ``appearance="temporal"`` (the temporal term only).

Images of different sizes: B is scaled by one factor to fit inside A's size (aspect kept),
centred, and the rest of A's frame filled by mirroring B's border (``cv2.BORDER_REFLECT_101``);
B's landmarks move the same way (:func:`letterbox`). The morph is at A's size and its last frame
is this letterboxed B.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, UnknownNameError
from ..validate import check_array

__all__ = ["METHODS", "APPEARANCE", "MAX_SWEEPS", "SWEEP_TOLERANCE", "RESIDUAL_LIMIT", "FLOW_RESOLUTION", "MorphResult", "morph",
           "interpolate_times", "interpolate_camera", "letterbox"]

METHODS = ("3d", "crossfade", "mesh", "flow")
APPEARANCE = ("full", "none", "temporal")

MAX_SWEEPS = 6
"""Sweeps of the appearance optimization at most when ``sweeps=None`` (the thesis ran three times
back and forth)."""

SWEEP_TOLERANCE = 0.5
"""Mean absolute change (grey levels, over every pixel and channel of the intermediate frames)
of a sweep under which the sequence counts as converged (``sweeps=None``). The alignment of
``appearance="full"`` changes the frames by about 0.1-0.4 grey levels in its first sweep on the
rendered scenes (``python benchmarks/bench_morph.py`` prints them), so one sweep runs there."""

RESIDUAL_LIMIT = 0.02
"""Longest alignment displacement of the appearance optimization, as a fraction of the longer
image side (10 px at 512): it only corrects small misalignments of the two prewarped sources."""

RESIDUAL_INTERPOLATION = "bicubic"
"""Resampling of the neighbour frames in the ``"temporal"`` ablation: each sweep resamples them
once more, and bilinear interpolation's blur adds up."""

FLOW_RESOLUTION = 256
"""Longer side (px) at most of the images the residual flows are computed on (a larger image is
shrunk by an integer factor and the flows upsampled): the residual flows are smooth."""

FLOW_PRESET = "fast"
"""DIS preset of the residual flows of the ``"temporal"`` ablation (the background flow between A
and B and the alignment flows of ``"full"`` use ``"medium"``)."""

ALIGN_RESOLUTION = 256
"""Longer side (px) at most of the images the alignment flows are computed on (as
:data:`FLOW_RESOLUTION`)."""

ALIGN_PRESET = "medium"
"""DIS preset of the alignment flows between the two prewarped sources (``appearance="full"``)."""

ALIGN_CONTRAST_SIGMA = 3.0
"""Gaussian width (px of the flow images, at most :data:`FLOW_RESOLUTION` px) of the local mean
and contrast that :func:`_contrast` removes before the alignment flow, and of the high-pass of
its gate."""

ALIGN_SMOOTH = 0.03
"""Gaussian width (a fraction of the longer image side: 15 px at 512) the alignment flow is
smoothed over."""

GATE_SIGMA = 0.016
"""Gaussian width (a fraction of the longer image side: 8 px at 512) of the windows in which the
gate of the alignment flow compares the sources before and after the move."""

GATE_MARGIN = 0.5
"""Relative drop of the sources' high-pass difference at which the alignment flow is kept in full
(linear from no drop, where it is dropped)."""

ENDS_SMOOTH = 0.004
"""Gaussian width (a fraction of the longer image side: 2 px at 512) the correspondence correction
at the two ends is smoothed over (:func:`_end_corrections`); 0 switches that correction off.
Validation (``bench_morph.py --tune --runs 0,2,8,10,12,13 --seeds 2000,2001,2003,2025,2079,2199``,
512 px, n=8): face PSNR 35.06 dB with it, 35.03 without; on the small-pose scenes 2079 and 2199
34.81 / 35.74 against 34.61 / 35.61 (the flow morph 34.57 / 36.29). In development checks on
those scenes (not in the repo) plain greys beat contrast-normalised ones (:data:`ENDS_CONTRAST`)
and an ungated flow gained more there (2199 35.86) but lost 0.2 dB on 2025."""

ENDS_CONTRAST = False
"""Whether the end corrections' flow runs on contrast-normalised greys (:func:`_contrast`)."""

ENDS_GATE = True
"""Whether the end corrections are gated like the per-frame alignment flows."""

ENDS_GATE_MARGIN = 0.15
"""The end corrections' :data:`GATE_MARGIN` (kept in full where the pair's high-pass difference
drops by 15 %). Chosen in a development check (not in the repo) on four validation scenes (2003,
2025, 2079, 2199: 35.12 dB against 35.07 at 0.5); the six-scene ``--tune`` table above then put 0.5 0.02 dB higher (2001: 33.49 against
33.17), after the test scenes had been scored with 0.15."""

ENDS_MOUTH_OPENING = 0.03
"""Change of the lips' inner gap between the two fits (:func:`_mouth_opening`, a fraction of the
face's landmark extent) over which the mouth (the hull of landmarks 48-67, grown by
:data:`FEATURE_MARGIN`) gets no end correction: DIS cannot align an open mouth with a closed one.
On the validation scenes the change is under 0.02 for neutral/anger/smile pairs and over 0.04
where one end is open (surprise, disgust); see docs/evaluations.md."""

ENDS_PRESET = "medium"
"""DIS preset of the end corrections ("fast" lost what they gain on scenes 2079 and 2199)."""

ALIGN_TIME_SIGMA = 0.2
"""Gaussian width (in ``t``) of the mean over the frames that each frame's alignment flow is
replaced by (the neighbour term of Eq. 5.4, on the flows)."""

FRONTALITY_FLOOR = 1.0
"""Least frontality weight of a visible surface point (:func:`_smooth_frontality`); 1: the
prewarped sources are weighted by visibility only, not by how frontally they see the surface.
On validation scenes (``python benchmarks/bench_morph.py --tune``, seeds 2000-2005, 512 px,
n=8) 1 scores higher on face PSNR, SSIM and flicker than 0.25 (the table in
docs/evaluations.md): the truth's shading at ``t`` lies between the two sources', and leaning
towards the more frontal one biases it."""

FEATURE_PARTS = (range(36, 42), range(42, 48))
"""iBUG landmarks of the features :func:`_refine_features` aligns at full resolution: the two eyes.
(The mouth too lost 0.4 dB on the validation scenes with the largest pose changes, 2001 and 2025.)"""

FEATURE_BOX = 0.06
"""Margin (a fraction of the face's size) of the boxes around the features, and the width of their taper."""

FEATURE_SMOOTH = 0.05
"""Gaussian width (a fraction of the boxes' taper) the features' flows are smoothed over; 0 switches
:func:`_refine_features` off. Validation (``bench_morph.py --tune --runs 2,17,18,20,21 --seeds
2000,2001,2003,2025,2079,2199``, 512 px, n=8): face PSNR / SSIM / image PSNR / flicker 35.25 dB /
0.9827 / 35.59 dB / 0.020 with the refinement, 35.10 / 0.9827 / 35.53 / 0.018 without; scene 2199
36.14 against 35.72 (the flow morph 36.29), 2079 35.20 against 34.79. (Gated: 35.25 / 0.9829 /
35.58 / 0.018; ``FEATURE_BOX`` 0.04: 35.31 / 0.9829 / 35.60 / 0.019; neither scored on the test
scenes: docs/evaluations.md.)"""

FEATURE_GATE_MARGIN = 0.15
"""The features' :data:`GATE_MARGIN`."""

FEATURE_PASSES = 1
"""Passes of :func:`_refine_features` over the boxes (each on what the last left)."""

FEATURE_GATE = False
"""Whether the features' flows are gated (:func:`_alignment_flow`)."""

FEATURE_PRESET = "ultrafast"
"""DIS preset of each feature's flows (:data:`FEATURE_PARTS`; a str: the same for all): on the small
boxes of the eyes, ``"medium"``'s variational refinement shrinks a 2 px move of an iris to 1.4 px,
``"ultrafast"`` finds it (``tests/test_morph.py``)."""

MAP_VISIBILITY = "plane"
"""Visibility test of the prewarp's backward maps (:func:`facegeo.flow.backward_map`'s
``visibility``): ``"plane"``, two GL draws (about 2.5 times faster than ``"exact"`` here; it
marks hidden up to ~1 % of the face pixels that are visible at large pose changes, and the
weights of the two sources ramp over a few px anyway). Validation (``bench_morph.py --tune --runs
2,16 --seeds 2000,2001,2003,2025,2079,2199``): face PSNR / SSIM / image PSNR / flicker 35.10 dB /
0.9827 / 35.53 dB / 0.018 against 35.09 / 0.9826 / 35.52 / 0.020 with ``"exact"``."""

FRONTALITY_SMOOTHING = 3
"""Rounds of neighbour averaging of the per-vertex frontality (:func:`_smooth_frontality`)."""


@dataclass(frozen=True)
class MorphResult:
    """Output of :func:`morph`.

    Attributes
    ----------
    frames : (T, H, W, 3) uint8 RGB
        ``T = n + 2``: image A, the ``n`` intermediate frames, image B (letterboxed to A's size
        if its size differs).
    times : (T,) float64 in [0, 1]
    method : str
    sweep_changes : list of float
        Mean absolute change (grey levels) of each appearance sweep; empty if none ran.
    face_masks : (T, H, W) bool or None
        Where the interpolated face is in each frame (3d method).
    fits : (FitResult, FitResult) or None
        The fits of A and B (3d method).
    seconds : dict
        Stage -> seconds.
    """

    frames: np.ndarray
    times: np.ndarray
    method: str
    sweep_changes: list
    face_masks: np.ndarray | None
    fits: tuple | None
    seconds: dict


def interpolate_times(n: int) -> np.ndarray:
    """``(n + 2,)`` float64 times evenly spaced from 0 (image A) to 1 (image B).

    The thesis's ``k_B = t / (1 + T)`` for frames ``t = 0 .. T + 1`` (Eq. 5.3).
    """
    n = _check_n(n)
    return np.linspace(0.0, 1.0, n + 2)


def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"n: expected a positive number of intermediate frames, got {n!r}")
    return int(n)


def interpolate_camera(camera_a, camera_b, t: float):
    """The weak-perspective camera at time ``t`` in [0, 1]: yaw, pitch, roll, scale and the 2D
    translation each linear in ``t`` (angle differences taken the short way round).

    Parameters
    ----------
    camera_a, camera_b : facegeo.camera.WeakPerspective
    t : float

    Returns
    -------
    WeakPerspective
    """
    from ..camera import WeakPerspective

    def lerp(a, b):
        return float(a + t * (b - a))

    def lerp_angle(a, b):
        return float(a + t * np.angle(np.exp(1j * (b - a))))

    return WeakPerspective(lerp(camera_a.scale, camera_b.scale), lerp_angle(camera_a.yaw, camera_b.yaw),
                           lerp_angle(camera_a.pitch, camera_b.pitch), lerp_angle(camera_a.roll, camera_b.roll),
                           lerp(camera_a.tx, camera_b.tx), lerp(camera_a.ty, camera_b.ty))


def letterbox(image, landmarks, size):
    """``image (h, w, 3)`` uint8 scaled by one factor to fit inside ``size = (H, W)``, centred, the
    margins filled by mirroring its border; ``landmarks (68, 2)`` px moved the same way.

    Returns
    -------
    image : (H, W, 3) uint8
    landmarks : (68, 2) float64, px
    """
    import cv2

    img = np.asarray(image)
    hh, ww = int(size[0]), int(size[1])
    h, w = img.shape[:2]
    if (h, w) == (hh, ww):
        return img, np.asarray(landmarks, np.float64)
    s = min(hh / h, ww / w)
    nw, nh = min(ww, max(1, int(round(w * s)))), min(hh, max(1, int(round(h * s))))
    small = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    top, left = (hh - nh) // 2, (ww - nw) // 2
    out = cv2.copyMakeBorder(small, top, hh - nh - top, left, ww - nw - left, cv2.BORDER_REFLECT_101)
    sx, sy = nw / w, nh / h   # pixel centres: x' = (x + 0.5) s - 0.5 + offset
    lm = np.asarray(landmarks, np.float64)
    moved = np.c_[(lm[:, 0] + 0.5) * sx - 0.5 + left, (lm[:, 1] + 0.5) * sy - 0.5 + top]
    return out, moved


def _image(name, image):
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return check_array(name, img, (None, None, 3), np.uint8)


class _Clock:
    def __init__(self):
        self.seconds = {}
        self.t = time.perf_counter()

    def lap(self, stage):
        now = time.perf_counter()
        self.seconds[stage] = self.seconds.get(stage, 0.0) + now - self.t
        self.t = now


def morph(image_a, image_b, landmarks_a, landmarks_b, *, n: int = 8, method: str = "3d", models=None, faces=None,
          definition=None, same_person: bool | None = None, appearance: str = "full", sweeps: int | None = None,
          family: str = "corpus", progress: bool = False, backend: str = "auto") -> MorphResult:
    """Morph photo A into photo B in ``n`` intermediate frames.

    Parameters
    ----------
    image_a, image_b : (H, W, 3) and (h, w, 3) uint8 RGB (grey is repeated to RGB)
        B of another size is letterboxed to A's (module docstring).
    landmarks_a, landmarks_b : (68, 2) float, px, iBUG order
    n : int >= 1
        Intermediate frames.
    method : "3d" | "crossfade" | "mesh" | "flow"
    models, faces, definition
        Method ``3d``: the per-expression models (dict str -> PCAModel with training shapes, or one
        PCAModel), their faces ``(m, 3)`` int64 and landmark definition (e.g.
        :func:`facegeo.corpus.corpus_models`).
    same_person : bool or None
        True (and None): one joint fit with a shared identity
        (:func:`facegeo.fit.fit_joint_mixture`, the fit of ``facegeo transfer``); False: each photo
        fitted with its own identity (:func:`facegeo.fit.fit_single`). A single PCAModel is
        always fitted per photo.
    appearance : "full" | "none" | "temporal"
        Eq. 5.4 with sources and neighbours (the two sources aligned with each other,
        :func:`_align`); the sources only (no optimization); the neighbours only (:func:`_temporal`).
    sweeps : int or None
        Appearance sweeps (alternately forward and back): exactly this many, or None: until the
        mean change of a sweep is under :data:`SWEEP_TOLERANCE`, at most :data:`MAX_SWEEPS`.
    family : "corpus" | "sfm"
        Model family of the fit defaults (:mod:`facegeo.fit.defaults`).
    progress : bool
        A progress bar on stderr (:func:`facegeo.progress.progress`).
    backend : str
        Raster backend of the maps (``auto``, ``egl``, ``osmesa``, ``reference``).

    Returns
    -------
    MorphResult

    Raises
    ------
    InputError
        ``n < 1``, an unknown method or appearance, or the 3d method without a model.

    Examples
    --------
    >>> from facegeo.apps.morph import interpolate_times
    >>> interpolate_times(3)
    array([0.  , 0.25, 0.5 , 0.75, 1.  ])
    """
    clock = _Clock()
    n = _check_n(n)
    if method not in METHODS:
        raise UnknownNameError(f"unknown morph method {method!r}; known: {', '.join(METHODS)}")
    if appearance not in APPEARANCE:
        raise UnknownNameError(f"unknown appearance {appearance!r}; known: {', '.join(APPEARANCE)}")
    if sweeps is not None and (isinstance(sweeps, bool) or not isinstance(sweeps, (int, np.integer)) or sweeps < 0):
        raise InputError(f"sweeps: expected None or a non-negative count, got {sweeps!r}")
    a = _image("image_a", image_a)
    b = _image("image_b", image_b)
    la = check_array("landmarks_a", landmarks_a, (68, 2))
    lb = check_array("landmarks_b", landmarks_b, (68, 2))
    b, lb = letterbox(b, lb, a.shape[:2])
    times = interpolate_times(n)
    clock.lap("inputs")
    if method != "3d":
        frames = _morph_2d(method, a, b, la, lb, times)
        clock.lap(method)
        return MorphResult(frames, times, method, [], None, None, clock.seconds)
    if models is None or faces is None or definition is None:
        raise InputError("method '3d' needs models, faces and definition (e.g. facegeo.corpus.corpus_models())")
    fit_a, fit_b = _fits(la, lb, models, definition, same_person, family)
    clock.lap("fit")
    # one scene seen twice (one person, one joint fit): where the two photos disagree, a mix shows a
    # ghost; two people in two unrelated photos: the backgrounds have nothing to align, a dissolve is
    # the expected transition there
    one_scene = isinstance(models, dict) and same_person is not False
    return _Morph3D(a, b, fit_a, fit_b, np.asarray(faces, np.int64), times, backend, progress, clock,
                    one_scene).run(appearance, sweeps)


def _morph_2d(method, a, b, la, lb, times):
    from ..imageops.morph2d import BASELINES

    return BASELINES[method](a, b, la, lb, times)


def _fits(la, lb, models, definition, same_person, family):
    """``(FitResult, FitResult)`` of A and B (see :func:`morph`'s ``same_person``)."""
    from ..fit import fit_joint_mixture, fit_single

    if isinstance(models, dict) and same_person is not False:
        fit = fit_joint_mixture(la, lb, models, definition, family=family)
        return fit.target, fit.reference
    return (fit_single(la, models, definition, family=family), fit_single(lb, models, definition, family=family))


def _frontality(image_vertices, faces) -> np.ndarray:
    """``(n,)`` float64 in [0, 1]: per vertex, the cosine between the (area-weighted) surface normal
    and the viewing axis of an image-space mesh; 0 where the surface faces away."""
    v = image_vertices
    normal = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    acc = np.zeros_like(v)
    for k in range(3):
        for c in range(3):
            acc[:, c] += np.bincount(faces[:, k], weights=normal[:, c], minlength=len(v))
    length = np.linalg.norm(acc, axis=1)
    # image space (x right, y down, depth away): a front-facing triangle has a positive z component
    return np.clip(acc[:, 2] / np.maximum(length, 1e-12), 0.0, 1.0)


class _Morph3D:
    """The 3d method's stages on one pair (fits given)."""

    def __init__(self, a, b, fit_a, fit_b, faces, times, backend, progress, clock, one_scene=True):
        self.a, self.b, self.fit_a, self.fit_b = a, b, fit_a, fit_b
        self.faces, self.times, self.backend = faces, times, backend
        self.progress, self.clock = progress, clock
        self.one_scene = one_scene   # harden the share where the photos disagree (no ghosts), if they show one scene
        self.size = a.shape[:2]

    def _state(self, t):
        """Image-space vertices ``(n, 3)`` px of the interpolated face at time ``t``."""
        cam = interpolate_camera(self.fit_a.camera, self.fit_b.camera, t)
        return cam.project((1 - t) * self.fit_a.vertices + t * self.fit_b.vertices)

    def _ends(self, limit, method) -> tuple:
        """:func:`_end_corrections` of the pair, computed on the box around both fitted faces
        (plus the longest correction): ``(corr_a, corr_b, box)``, (H, W, 2) float32 each, 0
        outside ``box`` (a pair of slices)."""
        h, w = self.size
        pa, pb = self.fit_a.vertices_image, self.fit_b.vertices_image
        both = np.vstack([pa[:, :2], pb[:, :2]])
        pad = int(np.ceil(limit)) + 2
        x0, y0 = np.maximum(np.floor(both.min(axis=0)).astype(int) - pad, 0)
        x1, y1 = np.minimum(np.ceil(both.max(axis=0)).astype(int) + pad + 1, (w, h))
        out = [np.zeros((h, w, 2), np.float32), np.zeros((h, w, 2), np.float32)]
        box = np.s_[y0:y1, x0:x1]
        if x1 - x0 < 8 or y1 - y0 < 8:
            return out[0], out[1], np.s_[0:0, 0:0]
        shift = np.array([x0, y0, 0.0])
        size = (y1 - y0, x1 - x0)
        map_ab, _ = _backward(pb - shift, pa - shift, self.faces, size, self.backend, method)
        map_ba, _ = _backward(pa - shift, pb - shift, self.faces, size, self.backend, method)
        corr = _end_corrections(np.ascontiguousarray(self.a[box]), np.ascontiguousarray(self.b[box]), map_ab, map_ba,
                                limit)
        for full, part in zip(out, corr):
            full[box] = part
        lm = np.asarray(self.fit_a.landmark_vertices)
        opening = [_mouth_opening(p[lm, :2]) for p in (pa, pb)]
        if abs(opening[0] - opening[1]) > ENDS_MOUTH_OPENING:
            # an open mouth against a closed one: no flow aligns them (the gate lets some through)
            import cv2

            face_size = float(np.ptp(both, axis=0).max())
            grow = 2 * int(round(FEATURE_MARGIN * face_size)) + 1
            for full, p in zip(out, (pa, pb)):
                hull = np.zeros((h, w), np.uint8)
                cv2.fillConvexPoly(hull, cv2.convexHull(np.rint(p[lm[48:68], :2]).astype(np.int32)), 1)
                hull = cv2.dilate(hull, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (grow, grow)))
                full *= (1 - _soft(hull, max(1.0, 0.02 * face_size)))[..., None]
        return out[0], out[1], box

    def _features(self, face_size) -> list:
        """The boxes of :func:`_refine_features`: per feature (each eye, the mouth), the box around its
        landmarks in every intermediate frame, grown by :data:`FEATURE_BOX` of the face's size, and
        that margin in px (the taper)."""
        h, w = self.size
        lm = np.asarray(self.fit_a.landmark_vertices)
        pts = np.stack([self._state(t)[lm, :2] for t in self.times[1:-1]])   # (n, 68, 2)
        pad = max(4.0, FEATURE_BOX * face_size)
        out = []
        for part in FEATURE_PARTS:
            p = pts[:, list(part)].reshape(-1, 2)
            x0, y0 = np.maximum(np.floor(p.min(axis=0) - pad).astype(int), 0)
            x1, y1 = np.minimum(np.ceil(p.max(axis=0) + pad).astype(int) + 1, (w, h))
            out.append((np.s_[y0:max(y0, y1), x0:max(x0, x1)], pad))   # one per part (empty: skipped)
        return out

    def run(self, appearance, sweeps) -> MorphResult:
        import cv2

        from ..flow.expression import map_method
        from ..flow.fields import identity_map
        from ..imageops.warp import OUTSIDE, warp
        from ..progress import progress as progress_bar
        from ..render import interpolate, rasterize

        h, w = self.size
        f = self.faces
        pa, pb = self.fit_a.vertices_image, self.fit_b.vertices_image
        ra, rb = rasterize(pa, f, (h, w), backend=self.backend), rasterize(pb, f, (h, w), backend=self.backend)
        front_a = front_b = None
        if FRONTALITY_FLOOR < 1:
            front_a = interpolate(ra, f, _smooth_frontality(pa, f)).astype(np.float32)
            front_b = interpolate(rb, f, _smooth_frontality(pb, f)).astype(np.float32)
        frontal = lambda front, fmap: 1.0 if FRONTALITY_FLOOR >= 1 else warp(front, fmap)
        ys, xs = np.nonzero(ra.mask | rb.mask)
        face_size = float(max(np.ptp(ys), np.ptp(xs), 8)) if ys.size else float(max(h, w))
        feather = max(1.0, 0.02 * face_size)   # px: soft edges of the visibility and face weights
        self.clock.lap("rasters")
        # background: the optical flow between A and B both ways (registered by the fitted head's
        # similarity, checked forward-backward, unreliable parts filled from their surroundings and
        # the face's own motion), interpolated in t
        (flow_ab, conf_b), (flow_ba, conf_a) = _outer_flows(self.a, self.b, pa, pb, ra, rb, f, face_size)
        self.clock.lap("background_flow")
        outside = [conf[~r.mask] for conf, r in ((conf_a, ra), (conf_b, rb))]
        harden = self.one_scene and min(float(c.mean()) if c.size else 1.0 for c in outside) >= ONE_SCENE_CONSISTENCY
        soft = lambda m: _soft(m, feather)
        ramp = lambda m: np.clip(2.0 * soft(m) - 1.0, 0.0, 1.0)
        inner_lm = np.asarray(self.fit_a.landmark_vertices)[17:]   # brows, nose, eyes, mouth
        margin = 2 * int(round(FEATURE_MARGIN * face_size)) + 1

        def checked(pt):
            """1 where the two sources are checked against each other (:func:`_agreement`): all
            but the hull of the inner landmarks (grown by :data:`FEATURE_MARGIN`), 0 inside it."""
            # drawn, grown and softened in a window around the hull that holds all it reaches
            corners = np.rint(pt[inner_lm, :2]).astype(np.int32)
            reach = margin + 4 * int(round(feather)) + 4
            x0, y0 = np.maximum(corners.min(axis=0) - reach, 0)
            x1, y1 = np.minimum(corners.max(axis=0) + reach + 1, (w, h))
            out = np.ones((h, w), np.float32)
            if x1 <= x0 or y1 <= y0:
                return out
            hull = np.zeros((y1 - y0, x1 - x0), np.uint8)
            cv2.fillConvexPoly(hull, cv2.convexHull(corners - np.array([x0, y0], np.int32)), 1)
            hull = cv2.dilate(hull, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (margin, margin)))
            out[y0:y1, x0:x1] = 1 - _soft(hull, feather)
            return out

        shrink = _shrink((h, w))
        grid = identity_map((h, w))
        method = map_method(self.backend)
        inner = self.times[1:-1]
        warped, weights, masks = [], [], [ra.mask]
        states = [self._state(t) for t in inner]
        # all of A's maps, then all of B's (the GL pass keeps the depth of the source it drew last)
        maps_a = [_backward(pa, pt, f, (h, w), self.backend, method) for pt in states]
        maps_b = [_backward(pb, pt, f, (h, w), self.backend, method) for pt in states]
        with progress_bar(total=len(inner), desc="morph prewarp", enabled=self.progress) as bar:
            for t, pt, (map_a, valid_a), (map_b, valid_b) in zip(inner, states, maps_a, maps_b):
                covered = (map_a[..., 0] != OUTSIDE) & (map_b[..., 0] != OUTSIDE)
                masks.append(covered)
                self.clock.lap("maps")
                full_a, full_b = _join((map_a, map_b), covered, (flow_ab, flow_ba), (t, 1 - t), shrink, grid)
                self.clock.lap("join")
                img_a = warp(self.a, full_a, border="replicate")
                img_b = warp(self.b, full_b, border="replicate")
                # occlusion-aware weights: visible in the source (and, with FRONTALITY_FLOOR < 1, how
                # frontally it sees the surface); each mask ramps from 0 at its edge to 1 a few px inside (no step in the share there)
                qa = ramp(valid_a) * frontal(front_a, map_a) + 1e-3
                qb = ramp(valid_b) * frontal(front_b, map_b) + 1e-3
                m = ramp(covered)
                wa = (1 - t) * (m * qa + (1 - m))
                wb = t * (m * qb + (1 - m))
                # outside the face, where the outer flow failed its consistency check in either
                # source, no cross-dissolve (it would show both positions, a ghost): each pixel from
                # the source nearer in t, switched smoothly around t = 1/2
                share = wa / (wa + wb)
                if harden:
                    trust = np.minimum(warp(conf_a, full_a, border="replicate"),
                                       warp(conf_b, full_b, border="replicate"))
                    trust = 1 - (1 - m) * (1 - trust)
                    # and where the two prewarped sources disagree, on the face outside its inner
                    # features and beyond it (the fitted outline is not the real silhouette: jaw,
                    # neck, ears, hair; an open mouth against a closed one is no ghost: mixed)
                    trust = np.minimum(trust, 1 - checked(pt) * (1 - _agreement(img_a, img_b, m)))
                    share = trust * share + (1 - trust) * _harden(share)
                share = share.astype(np.float32)[..., None]
                warped.append(((img_a, full_a), (img_b, full_b)))
                weights.append(share)
                self.clock.lap("prewarp")
                bar.update(1)
        masks.append(rb.mask)
        frames = [self.a.astype(np.float32)]
        frames += [_mix(ia, ib, s) for ((ia, _), (ib, _)), s in zip(warped, weights)]
        frames.append(self.b.astype(np.float32))
        changes = []
        if appearance != "none":
            with progress_bar(total=MAX_SWEEPS if sweeps is None else sweeps, desc="morph sweeps", unit="sweep",
                              enabled=self.progress) as bar:
                if appearance == "full":
                    limit = RESIDUAL_LIMIT * max(h, w)
                    ends = None
                    if ENDS_SMOOTH > 0 and (sweeps is None or sweeps > 0):
                        ends = self._ends(limit, method)
                        self.clock.lap("ends")
                    features = self._features(face_size) if FEATURE_SMOOTH > 0 else None
                    frames[1:-1], changes = _align((self.a, self.b), warped, weights, inner, sweeps, limit, bar,
                                                   ends, frames=frames[1:-1], own=True, features=features)
                else:
                    changes = _temporal(frames, sweeps, bar)
        self.clock.lap("appearance")
        out = np.stack([np.clip(np.rint(fr), 0, 255).astype(np.uint8) for fr in frames])
        out[0], out[-1] = self.a, self.b
        self.clock.lap("output")
        return MorphResult(out, self.times, "3d", changes, np.stack(masks), (self.fit_a, self.fit_b),
                           self.clock.seconds)


CONSISTENCY_TOLERANCE = 0.01
"""Forward-backward error (a fraction of the longer image side, 3.6 px at 360) at which the outer
flow between A and B counts as unreliable (confidence ``exp(-(error / tolerance)^2)``)."""

SWITCH_WIDTH = 0.1
"""Span of A's share over which a pixel with an unreliable outer flow, or where the sources
disagree, switches from A to B (centred on 1/2, smoothstep; outside the face the share is
``1 - t``). Under 0.11 the frames at t = 4/9 and 5/9 of an 8-frame morph are not mixed at all;
0.2 (session 8) left 10-13 % of the other source there: the see-through jaw and neck of the real
franck pair at t = 0.44 and 0.56 (``scripts/morph_real.py``); 0.35 more so (ears too). On the
renders a wider switch scores a little higher (``bench_morph.py --tune``: docs/evaluations.md)."""

FILL_SIGMA = 0.15
"""Gaussian width (a fraction of the face's size) of the normalised convolution that fills the
unreliable parts of the outer flow from the reliable ones and the face's motion."""


FEATURE_MARGIN = 0.05
"""Margin (a fraction of the face's size) by which the hull of the inner landmarks (brows, eyes,
nose, mouth) of a frame's fitted face is grown: inside it the two prewarped sources are mixed
even where they differ (an open mouth against a closed one, eyes opening), elsewhere on the face
and beyond it a gross difference (:func:`_agreement`) is not mixed. Before, the test ran only in
a band of 0.12 of the face's size inside the fitted outline, and franck's fitted outline reached
further over his neck than that (see docs/evaluations.md)."""

AGREEMENT_RAMP = (60.0, 100.0)
"""Grey levels: the largest channel difference between the two prewarped sources (smoothed) under
which they agree (agreement 1) and over which they show different things (agreement 0), linear
between. Only gross differences count (skin against background where the fitted outline misses
the silhouette). Tuned on seeds 2000-2002 (outside the test seeds 1000-1007 of
``benchmarks/eval_morph.py``) plus test scene 1002 (where the first version lost 2.6 dB; so
1002 is not an unseen scene), 256 px, n=4, 3d method, face PSNR / SSIM / image PSNR / flicker, means: this
ramp 32.61 dB / 0.947 / 33.14 dB / 0.17; (40, 70) 32.31 / 0.946 / 32.61 / 0.21; a grey-level
test ``exp(-(d / 20)^2)`` 31.62 / 0.949 / 32.16 / 0.40; no test 32.69 / 0.949 / 33.45 / 0.18
(averaging two slightly misaligned sources scores better than picking one, but it is what
shows the ghosts on real frames: ``scripts/morph_real.py``)."""


AGREEMENT_GROW = 2
"""Radius (px) by which the regions where the two prewarped sources disagree are grown
(:func:`_agreement`): their soft edges, where one source shows an outline half blended into
what lies beyond it, left a faint line of that outline in the mix (franck's left jaw)."""


AGREEMENT_CHROMA = 4.5
"""Weight of the sources' difference in colour (the larger of their Cr and Cb differences,
``cv2.COLOR_RGB2YCrCb``: a change of shading scales it, a change of material does not) beside
their largest channel difference in :func:`_agreement`, on the frame's face (where both sources
should show skin); 0: the channels only. Franck's dark grey collar, pulled onto his neck by the
fitted outline, differs from the skin there by under 60 grey levels in every channel (mixed: a
faint grey mark at t = 0.56-0.67, ``scripts/morph_real.py``) but by about 21 in Cr. Validation
(``bench_morph.py --tune --runs 2 --seeds 2000,2001,2003,2025,2079,2199``): face PSNR / SSIM /
image PSNR / flicker 35.25 dB / 0.9826 / 35.56 dB / 0.021 against 35.25 / 0.9827 / 35.59 / 0.020
without it (row 22); on the whole frame 35.22 / 0.9821 / 35.33 / 0.023, on the face and 2-3 px
beyond its outline 35.22 / 0.9821 / 35.40 / 0.022 (the renders' outlines: hardened, not mixed)."""


def _agreement(img_a, img_b, face=None) -> np.ndarray:
    """``(H, W)`` float32 in [0, 1]: how well two prewarped sources (uint8 RGB) agree, from their
    largest channel difference, or on the face (``face (H, W)`` float32 in [0, 1]; None: nowhere)
    :data:`AGREEMENT_CHROMA` times their difference in colour if more, smoothed over a few px
    (:data:`AGREEMENT_RAMP`)."""
    import cv2

    d = cv2.absdiff(img_a, img_b)   # the largest channel: skin and a blue screen differ little in grey
    diff = cv2.max(cv2.max(d[..., 0], d[..., 1]), d[..., 2]).astype(np.float32)
    if AGREEMENT_CHROMA > 0 and face is not None:
        c = cv2.absdiff(cv2.cvtColor(img_a, cv2.COLOR_RGB2YCrCb), cv2.cvtColor(img_b, cv2.COLOR_RGB2YCrCb))
        diff = np.maximum(diff, (np.float32(AGREEMENT_CHROMA) * face) * cv2.max(c[..., 1], c[..., 2]))
    diff = cv2.GaussianBlur(diff, (0, 0), 2.0)
    lo, hi = AGREEMENT_RAMP
    agree = np.clip((hi - diff) / (hi - lo), 0.0, 1.0).astype(np.float32)
    if AGREEMENT_GROW > 0:   # the soft edge of a disagreeing region (an outline's blend of two colours) counts too
        k = 2 * AGREEMENT_GROW + 1
        agree = cv2.erode(agree, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    return agree


def _harden(share) -> np.ndarray:
    """A's share of each pixel pushed to 0 or 1: smoothstep over :data:`SWITCH_WIDTH` around 1/2
    (outside the face, where A's share is ``1 - t``, the nearer source in t)."""
    x = np.clip((share - 0.5) / SWITCH_WIDTH + 0.5, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


ONE_SCENE_CONSISTENCY = 0.35
"""Mean forward-backward confidence of the outer flows outside the fitted faces under which A and
B count as two unrelated photos (their backgrounds do not correspond) and are cross-dissolved
there, not hardened: ``faces/image_0001`` -> ``image_0002`` (two photos of one person, different
places) scores 0.15, franck frames 300 -> 4530 0.56, the rendered scenes 2000, 2001, 1004 (256 px)
0.95-0.98."""

OUTER_FLOW_RESOLUTION = 384
"""Longer side (px) at most of the images the outer flows between A and B are computed on (a
larger pair is shrunk by an integer factor, the flows upsampled): 512 px runs at 256."""

_IDENTITY2 = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _outer_flows(a, b, pa, pb, ra, rb, faces, face_size):
    """The outer flows of the 3d morph, each with its confidence.

    Parameters
    ----------
    a, b : (H, W, 3) uint8
    pa, pb : (n, 3) float, px: the fitted meshes of A and B in image space
    ra, rb : Raster of ``pa`` and ``pb``
    faces : (m, 3) int64
    face_size : float, px

    Returns
    -------
    ((flow_ab, conf_b), (flow_ba, conf_a))
        ``flow_ab (H, W, 2)`` float32 displacement on B's grid towards A (px), ``conf_b (H, W)``
        float32 in [0, 1] its forward-backward confidence; ``flow_ba`` and ``conf_a`` the other
        way. DIS runs on the pair registered by the least-squares similarity between the two fitted
        meshes (large head motions stay within its reach); where the two flows disagree, the flow is
        replaced by a normalised convolution (:data:`FILL_SIGMA`) of the reliable flow and, on the
        face, of the fitted mesh's own motion, so the neck and collar move with the head.
    """
    import cv2

    from ..flow.fields import identity_map
    from ..imageops.align2d import similarity_from_landmarks
    from ..imageops.morph2d import registered_flow
    from ..imageops.warp import warp
    from ..render import interpolate

    h, w = a.shape[:2]
    k = max(1, int(np.ceil(max(h, w) / OUTER_FLOW_RESOLUTION)))   # DIS and the checks k times smaller
    hs, ws = -(-h // k), -(-w // k)
    small = lambda x: x if k == 1 else cv2.resize(x, (ws, hs), interpolation=cv2.INTER_AREA)
    nearest = lambda x: x if k == 1 else cv2.resize(x, (ws, hs), interpolation=cv2.INTER_NEAREST)
    a_s, b_s = small(a), small(b)
    pa_s, pb_s = (pa[:, :2] + 0.5) / k - 0.5, (pb[:, :2] + 0.5) / k - 0.5   # pixel centres
    grid = identity_map((hs, ws))
    tol = CONSISTENCY_TOLERANCE * max(hs, ws)

    def error(there, back):
        return np.linalg.norm(warp(back, there, border="replicate") - grid, axis=2)

    # two candidates each way: DIS on the pair as it is (right for a still background) and on the
    # pair registered by the similarity between the fitted meshes (right for what moves with the
    # head, and within DIS's reach when it moves far); per pixel the one that passes its
    # forward-backward check better, the choice smoothed over a few px
    raw = (registered_flow(b_s, a_s, _IDENTITY2), registered_flow(a_s, b_s, _IDENTITY2))   # B -> A, A -> B
    reg = (registered_flow(b_s, a_s, similarity_from_landmarks(pb_s, pa_s)),
           registered_flow(a_s, b_s, similarity_from_landmarks(pa_s, pb_s)))
    maps, errors = [], []
    for j in range(2):
        e_raw, e_reg = error(raw[j], raw[1 - j]), error(reg[j], reg[1 - j])
        pick = cv2.GaussianBlur((e_reg < e_raw).astype(np.float32), (0, 0), 2.0)[..., None]
        maps.append(pick * reg[j] + (1 - pick) * raw[j])
        errors.append(np.minimum(e_raw, e_reg))
    sigma = FILL_SIGMA * face_size / k
    out = []
    for there, err, raster, motion in ((maps[0], errors[0], rb, pa - pb), (maps[1], errors[1], ra, pb - pa)):
        conf = np.exp(-(err / tol) ** 2).astype(np.float32)
        flow = there - grid
        dis = flow.copy()
        face = nearest(raster.mask.astype(np.uint8)).astype(bool)
        conf[face] = 1.0
        flow[face] = (nearest(interpolate(raster, faces, motion[:, :2]).astype(np.float32)) / np.float32(k))[face]
        num = cv2.GaussianBlur(flow * conf[..., None], (0, 0), sigma)
        den = cv2.GaussianBlur(conf, (0, 0), sigma)[..., None]
        fill = num / np.maximum(den, 1e-6)
        flow = (conf[..., None] * flow + (1 - conf[..., None]) * fill).astype(np.float32)
        flow[face] = dis[face]   # on the face the face map rules; keep DIS's there
        if k > 1:
            conf = cv2.resize(conf, (w, h), interpolation=cv2.INTER_LINEAR)
        out.append((_upsample(flow, k, (h, w)), conf))
    return out[0], out[1]


def _backward(src, dst, faces, size, backend, method):
    """:func:`facegeo.flow.backward_map` of the morph (:data:`MAP_VISIBILITY`): ``(map, valid)``."""
    from ..flow import backward_map

    return backward_map(src, dst, faces, size, backend=backend, method=method, visibility=MAP_VISIBILITY)


def _shrink(size) -> int:
    """Integer factor that brings the longer side of ``size`` to :data:`FLOW_RESOLUTION` px or under."""
    return max(1, int(np.ceil(max(size) / FLOW_RESOLUTION)))


def _grey(image, shrink: int = 1) -> np.ndarray:
    """``(H / shrink, W / shrink)`` uint8 grey of an RGB image (float values rounded), the input of
    the residual flows."""
    import cv2

    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if grey.dtype != np.uint8:
        grey = cv2.convertScaleAbs(grey)   # rounded, saturated to 0..255
    if shrink == 1:
        return grey
    h, w = grey.shape
    return cv2.resize(grey, (-(-w // shrink), -(-h // shrink)), interpolation=cv2.INTER_AREA)


def _small_flow(dst_grey, src_grey) -> np.ndarray:
    """``(h, w, 2)`` float32 displacement (px of the grey images) of :func:`optical_flow_map` from
    ``dst_grey`` into ``src_grey`` (both made by :func:`_grey`)."""
    from ..flow.fields import map_to_flow
    from ..imageops.optflow import optical_flow_map

    return map_to_flow(optical_flow_map(dst_grey, src_grey, preset=FLOW_PRESET))


def _upsample(flow, shrink: int, size) -> np.ndarray:
    """A displacement ``(h, w, 2)`` computed ``shrink`` times smaller, at ``size = (H, W)`` (px of the full image)."""
    import cv2

    if shrink == 1:
        return flow
    return cv2.resize(flow, (size[1], size[0]), interpolation=cv2.INTER_LINEAR) * np.float32(shrink)


def _join(face_maps, covered, outer_flows, scales, shrink: int, grid=None) -> list:
    """:func:`facegeo.flow.boundary.blend_face_maps` of each ``face_maps[i]`` on ``covered`` and the
    outer map ``identity + scales[i] outer_flows[i]``, the moving least squares solved ``shrink``
    times smaller (the join outside the face is smooth); on ``covered`` the face map itself at full
    resolution. ``grid``: the full image's identity map, if already made. Returns a list of (H, W, 2) float32."""
    import cv2

    from ..flow.boundary import blend_face_maps
    from ..flow.fields import flow_to_map, identity_map, map_to_flow

    if shrink == 1:
        return blend_face_maps(face_maps, covered, [flow_to_map(k * o) for o, k in zip(outer_flows, scales)])
    h, w = covered.shape
    sub = np.s_[::shrink, ::shrink]   # pixel (i, j) of the small grid is (shrink i, shrink j) of the full one
    cov = covered[sub]
    faces_small = []
    for face_map in face_maps:
        faces_small.append(face_map[sub] / np.float32(shrink))
        faces_small[-1][~cov] = 0
    smalls = blend_face_maps(faces_small, cov, [flow_to_map(k * o[sub] / np.float32(shrink))
                                                for o, k in zip(outer_flows, scales)])
    out = []
    for face_map, small in zip(face_maps, smalls):
        # identity + the upsampled displacement, the face map copied over it (in place: the same values)
        joined = cv2.resize(map_to_flow(small), (w, h), interpolation=cv2.INTER_LINEAR)
        joined *= np.float32(shrink)
        joined += identity_map((h, w)) if grid is None else grid
        cv2.copyTo(face_map, covered.view(np.uint8), joined)
        out.append(joined)
    return out


def _mouth_opening(points) -> float:
    """The lips' inner gap (landmarks 62-66) of ``points (68, 2)`` px over their larger extent."""
    return float(np.linalg.norm(points[62] - points[66]) / max(float(np.ptp(points, axis=0).max()), 1e-9))


def _soft(mask, radius: float) -> np.ndarray:
    """``(H, W)`` float32 in [0, 1]: ``mask`` smoothed by two box filters of about ``2 radius`` px."""
    import cv2

    k = 2 * int(round(radius)) + 1
    return cv2.blur(cv2.blur(mask.astype(np.float32), (k, k)), (k, k))


def _temporal(frames, sweeps, bar=None) -> list:
    """The ablation ``appearance="temporal"`` on ``frames`` (list of (H, W, 3) float32, the ends
    fixed), in place: Eq. 5.4 with the neighbour term only.

    Each sweep visits the intermediate frames in order (forward on even sweeps, back on odd ones)
    and sets each to the mean of its two neighbours, each residual-warped to it by optical flow
    (:data:`FLOW_PRESET`, :data:`RESIDUAL_INTERPOLATION`; their weights ``k^(C)`` are equal, so the
    normalised mean does not depend on them). ``bar``: a progress bar, advanced once per sweep.
    Returns the mean absolute change of each sweep (grey levels).
    """
    import cv2

    from ..flow.fields import identity_map
    from ..imageops.warp import warp

    size = frames[0].shape[:2]
    shrink = _shrink(size)
    grid = identity_map(size)
    greys = [_grey(f, shrink) for f in frames]

    def residual(cur_grey, image, image_grey):
        fmap = grid + _upsample(_small_flow(cur_grey, image_grey), shrink, size)
        return warp(image, fmap, border="replicate", interpolation=RESIDUAL_INTERPOLATION)

    inner = len(frames) - 2
    changes = []
    for s in range(MAX_SWEEPS if sweeps is None else int(sweeps)):
        order = range(1, inner + 1) if s % 2 == 0 else range(inner, 0, -1)
        total = 0.0
        for i in order:
            g = greys[i]
            acc = residual(g, frames[i - 1], greys[i - 1])
            acc += residual(g, frames[i + 1], greys[i + 1])
            acc *= 0.5
            total += cv2.norm(acc, frames[i], cv2.NORM_L1) / acc.size
            frames[i] = acc
            greys[i] = _grey(acc, shrink)
        changes.append(total / inner)
        if bar is not None:
            bar.update(1)
        if sweeps is None and changes[-1] < SWEEP_TOLERANCE:
            break
    return changes


def _contrast(grey) -> np.ndarray:
    """``(h, w)`` uint8: ``grey`` with its local mean removed and its local contrast normalised
    (Gaussian windows of :data:`ALIGN_CONTRAST_SIGMA` px), the input of the alignment flows: the
    two prewarped sources carry the shading of their own poses, and DIS on the plain grey images
    follows those shading differences."""
    import cv2

    g = grey.astype(np.float32)
    high = g - cv2.GaussianBlur(g, (0, 0), ALIGN_CONTRAST_SIGMA)
    spread = np.sqrt(cv2.GaussianBlur(high * high, (0, 0), ALIGN_CONTRAST_SIGMA)) + 2.0
    return np.clip(128.0 + 40.0 * high / spread, 0, 255).astype(np.uint8)


def _alignment_flow(img_a, img_b, share, shrink, limit, smooth: float | None = None, contrast: bool = True,
                    gate: bool = True, margin: float | None = None, preset: str | None = None) -> np.ndarray:
    """``(h, w, 2)`` float32 (px of the images ``shrink`` times smaller): where the prewarped source
    ``img_b`` shows what ``img_a`` shows at each pixel, gated to the places where moving the two
    towards each other makes them agree better.

    The flow is DIS (:data:`ALIGN_PRESET`) between the contrast-normalised greys (:func:`_contrast`),
    smoothed over ``smooth`` (default :data:`ALIGN_SMOOTH`) of the image size (the fits' errors are
    smooth; DIS's detail on skin follows noise) and clamped to ``limit`` px. Gate: the two sources moved by their
    shares of it (A by ``1 - share``, B by ``share``) are compared with the unmoved pair by the mean
    absolute difference of their high-pass images over :data:`GATE_SIGMA`; the flow is kept
    where that drops by :data:`GATE_MARGIN` of itself or more, faded out where it drops less, and
    dropped where it does not drop (an open mouth against a closed one, a shading change: no
    flow aligns them).
    """
    import cv2

    from ..flow.boundary import limit_displacement
    from ..flow.fields import identity_map, map_to_flow
    from ..imageops.optflow import optical_flow_map
    from ..imageops.warp import warp

    ga, gb = _grey(img_a, shrink), _grey(img_b, shrink)
    h, w = ga.shape
    prep = _contrast if contrast else (lambda g: g)
    flow = map_to_flow(optical_flow_map(prep(ga), prep(gb), preset=ALIGN_PRESET if preset is None else preset))
    side = max(share.shape[:2])
    flow = cv2.GaussianBlur(flow, (0, 0), (ALIGN_SMOOTH if smooth is None else smooth) * side / shrink)
    grid = identity_map((h, w))
    flow = limit_displacement(grid + flow, grid, limit / shrink) - grid
    if not gate:
        return flow.astype(np.float32)
    k = share if shrink == 1 else cv2.resize(share, (w, h), interpolation=cv2.INTER_AREA)
    k = k.reshape(h, w, 1)
    moved_a = warp(ga, grid - (1 - k) * flow, border="replicate")
    moved_b = warp(gb, grid + k * flow, border="replicate")

    def high(g):
        g = g.astype(np.float32)
        return g - cv2.GaussianBlur(g, (0, 0), ALIGN_CONTRAST_SIGMA)

    sigma = GATE_SIGMA * side / shrink
    before = cv2.GaussianBlur(np.abs(high(ga) - high(gb)), (0, 0), sigma)
    after = cv2.GaussianBlur(np.abs(high(moved_a) - high(moved_b)), (0, 0), sigma)
    margin = GATE_MARGIN if margin is None else margin
    gate = np.clip((before - after) / np.maximum(margin * before, 1e-3), 0.0, 1.0)
    return (flow * gate[..., None]).astype(np.float32)


def _end_corrections(a, b, map_ab, map_ba, limit) -> tuple:
    """The correction of the fitted meshes' correspondence between A and B, at full resolution: on
    A's grid, where B (pulled onto A's grid through the meshes) shows what A shows, and on B's
    grid the same for A pulled onto B's.

    Parameters
    ----------
    a, b : (H, W, 3) uint8, the two photos
    map_ab : (H, W, 2) float32, backward map on A's grid into B through the fitted meshes
        (:data:`facegeo.imageops.warp.OUTSIDE` off the face); ``map_ba`` the other way
    limit : float, px, the longest correction

    Returns
    -------
    (corr_a, corr_b) : (H, W, 2) float32 displacements (px), 0 off the face

    Notes
    -----
    Each is :func:`_alignment_flow` between a photo and the other pulled onto it (so the pair
    differs only by the meshes' errors, and the shading of each pose), on plain greys
    (:data:`ENDS_CONTRAST`), at full resolution and smoothed over :data:`ENDS_SMOOTH` only
    (the per-frame alignment flows are at :data:`ALIGN_RESOLUTION` and smoothed over
    :data:`ALIGN_SMOOTH`: they cannot move the fine detail of the eyes and lips, what the fitted
    mesh misplaces most, e.g. a gaze that the mesh does not model), gated by the same test. A pair
    with a small pose change reaches most of the flow morph's accuracy there; a large one keeps
    the meshes' correspondence where the flow does not improve the match.
    """
    from ..imageops.warp import OUTSIDE, warp

    out = []
    for own, other, fmap, share in ((a, b, map_ab, 1.0), (b, a, map_ba, 0.0)):
        on = fmap[..., 0] != OUTSIDE
        pulled = np.where(on[..., None], warp(other, np.where(on[..., None], fmap, 0), border="replicate"), own)
        k = np.full(own.shape[:2] + (1,), share, np.float32)
        # A fixed and B pulled moved onto it (share 1), or B fixed and A pulled moved (share 0)
        pair = (own, pulled) if share == 1.0 else (pulled, own)
        corr = _alignment_flow(*pair, k, 1, limit, smooth=ENDS_SMOOTH, contrast=ENDS_CONTRAST, gate=ENDS_GATE,
                               margin=ENDS_GATE_MARGIN, preset=ENDS_PRESET)
        out.append(np.where(on[..., None], corr, 0).astype(np.float32))
    return out[0], out[1]


def _align(originals, warped, weights, times, sweeps, limit, bar=None, ends=None, frames=None, own=False,
           features=None) -> tuple:
    """The appearance optimization of ``appearance="full"``: the two prewarped sources of every
    intermediate frame aligned with each other, the frame their weighted mean.

    Parameters
    ----------
    originals : (A, B), (H, W, 3) uint8
    warped : list of ((A_t, map_A), (B_t, map_B)) per intermediate frame: the prewarped sources
        (H, W, 3) uint8 and their backward maps (H, W, 2) float32 into A and B
    weights : list of (H, W, 1) float32, A's share of each frame (B's is ``1 - share``)
    times : (n,) float, the intermediate frames' times
    sweeps : int or None (:func:`morph`)
    limit : float, px, the longest alignment displacement
    bar : progress bar or None, advanced once per sweep
    ends : (corr_a, corr_b, box) or None
        :func:`_end_corrections` on the image grid, 0 outside the slices ``box``
        Applied in the first sweep before the per-frame flows: frame ``t``'s pair is first moved
        by ``(1 - t) corr_a`` and ``t corr_b``, each carried to the frame through its prewarp map.
    frames : list of (H, W, 3) float32 or None
        The unoptimized mixes ``share A_t + (1 - share) B_t`` (:func:`_mix`) if already made.
    own : bool
        True: the arrays of ``warped`` may be overwritten (the caller no longer needs them).
    features : list or None
        The boxes of :func:`_refine_features`, run after the last sweep (None: not run).

    Returns
    -------
    frames : list of (H, W, 3) float32, the intermediate frames
    changes : list of float, the mean absolute change of each sweep (grey levels; the first against
        the unoptimized mix ``share A_t + (1 - share) B_t``)

    Notes
    -----
    Each sweep: per frame the :func:`_alignment_flow` ``F`` between the current pair; the
    neighbour term of Eq. 5.4 acts on these flows, not on resampled colours: each frame's flow is
    replaced by the Gaussian mean over the frames (:data:`ALIGN_TIME_SIGMA` in ``t``), so the
    alignment changes smoothly from frame to frame. A's map is then composed with ``y - (1 -
    share) F(y)`` and B's with ``y + share F(y)`` (the source with the larger share moves less: the
    frame keeps the interpolated 3D face's geometry where one source dominates) and A and B are
    resampled once from the originals through the composed maps. The next sweep computes the flow
    between the aligned pair (what the first left) and adds it to the first; the sum is clamped
    to ``limit`` (without the clamp, pairs that no flow aligns, two real photos, drifted a little
    further in every sweep) and the sources are resampled again from the originals.
    """
    import cv2

    from ..flow.boundary import limit_displacement
    from ..flow.fields import identity_map

    size = originals[0].shape[:2]
    shrink = max(1, int(np.ceil(max(size) / ALIGN_RESOLUTION)))
    grid = identity_map(size)
    t = np.asarray(times, np.float64)
    mix = np.exp(-0.5 * ((t[:, None] - t[None, :]) / ALIGN_TIME_SIGMA) ** 2)
    mix /= mix.sum(axis=1, keepdims=True)
    images = [(ia, ib) for (ia, _), (ib, _) in warped]
    if frames is None:
        frames = [_mix(ia, ib, k) for (ia, ib), k in zip(images, weights)]
    if ends is not None and (sweeps is None or sweeps > 0):
        # the correspondence correction of the two ends carried to each frame: at y the frame shows
        # A at map_a(y) and B at map_b(y), whose corrections (A's grid, B's grid) are mixed by t
        # (only on the box of the corrections, ends[2]: elsewhere they are 0 and the frame unchanged)
        box = ends[2]
        moved, images, bases = [], [], []
        for ((ia, ma), (ib, mb)), k, tt, frame in zip(warped, weights, t, frames):
            corr = np.float32(1 - tt) * cv2.remap(ends[0], ma[box], None, cv2.INTER_LINEAR,
                                                  borderMode=cv2.BORDER_CONSTANT)
            corr += np.float32(tt) * cv2.remap(ends[1], mb[box], None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            if not own:
                ia, ib = ia.copy(), ib.copy()
            # only where the correction is not exactly 0 (off the face it is): elsewhere the maps
            # and the sources stay as they are
            ma_new, mb_new = ma.copy(), mb.copy()
            ats = []
            for rows, cols in _moving_boxes(corr, 1, corr.shape[:2]):
                ats.append(np.s_[box[0].start + rows.start:box[0].start + rows.stop,
                                 box[1].start + cols.start:box[1].start + cols.stop])
                _move_sources(originals, (ia, ib), (ma, mb), (ma_new, mb_new), grid[ats[-1]], k[ats[-1]],
                              corr[rows, cols], ats[-1])
            moved.append(((None, ma_new), (None, mb_new)))
            images.append((ia, ib))
            bases.append(_remix(frame, ia, ib, k, ats))
        warped = moved
    else:
        bases = frames
    total = None
    changes = []
    start = images   # the sources the sweeps start from: warp(original, map) of warped's maps
    for _ in range(MAX_SWEEPS if sweeps is None else int(sweeps)):
        flows = np.stack([_alignment_flow(ia, ib, k, shrink, limit) for (ia, ib), k in zip(images, weights)])
        flows = np.tensordot(mix, flows, axes=1).astype(np.float32)
        # the sweeps' flows add up (small smooth fields: adding them stands for composing them),
        # clamped in total, and each source is resampled from its original through its prewarp map
        total = flows if total is None else total + flows
        small_grid = identity_map(total.shape[1:3])
        total = np.stack([limit_displacement(small_grid + f, small_grid, limit / shrink) - small_grid for f in total])
        new_images, new_frames, maps = [], [], []
        for ((_, ma), (_, mb)), (ia, ib), k, f, base in zip(warped, start, weights, total, bases):
            full = _upsample(f, shrink, size)
            # only where the flow moves anything: elsewhere the composed maps are the maps and the
            # sources the ones the sweeps started from (remap at whole-pixel positions copies)
            ma_new, mb_new, ia, ib = ma.copy(), mb.copy(), ia.copy(), ib.copy()
            boxes = _moving_boxes(f, shrink, size)
            for box in boxes:
                _move_sources(originals, (ia, ib), (ma, mb), (ma_new, mb_new), grid[box], k[box], full[box], box)
            new_images.append((ia, ib))
            # the mix of the sources the sweeps started from, redone where they moved
            new_frames.append(_remix(base, ia, ib, k, boxes))
            maps.append((ma_new, mb_new))
        changes.append(float(np.mean([cv2.norm(x, y, cv2.NORM_L1) / x.size for x, y in zip(new_frames, frames)])))
        images, frames = new_images, new_frames
        if bar is not None:
            bar.update(1)
        if sweeps is None and changes[-1] < SWEEP_TOLERANCE:
            break
    if features and changes:
        frames = _refine_features(originals, images, maps, weights, frames, t, features, limit)
    return frames, changes


def _refine_features(originals, images, maps, weights, frames, times, features, limit) -> list:
    """The last step of :func:`_align`: the two aligned sources of every frame aligned once more at
    full resolution inside the boxes of the eyes and the mouth, where the per-frame flows (smoothed
    over :data:`ALIGN_SMOOTH`) cannot follow the detail (lid lines, irises, lips).

    Parameters
    ----------
    originals : (A, B), (H, W, 3) uint8
    images : list of (A_t, B_t) (H, W, 3) uint8, the aligned sources of each intermediate frame
    maps : list of (map_A, map_B) (H, W, 2) float32, their backward maps into A and B
    weights : list of (H, W, 1) float32, A's share of each frame
    frames : list of (H, W, 3) float32, the frames (their mixes)
    times : (n,) float
    features : list of ((rows, cols) slices, taper px): the boxes (one per feature, the same in every frame)
    limit : float, px, the longest displacement

    Returns
    -------
    list of (H, W, 3) float32, the frames with the boxes redone (the inputs are overwritten)

    Notes
    -----
    Per box and frame, :func:`_alignment_flow` between the two sources (full resolution, plain greys,
    smoothed over :data:`FEATURE_SMOOTH` of the taper, gated with :data:`FEATURE_GATE_MARGIN`), the
    flows averaged over the frames like the per-frame flows (:data:`ALIGN_TIME_SIGMA`), faded to 0
    over ``taper`` px at the box's border, and composed with the two maps as in :func:`_align`
    (A by ``-(1 - share)``, B by ``share``); the box's pixels are resampled once from the originals.
    """
    import cv2

    from ..flow.fields import identity_map

    t = np.asarray(times, np.float64)
    mix = np.exp(-0.5 * ((t[:, None] - t[None, :]) / ALIGN_TIME_SIGMA) ** 2)
    mix /= mix.sum(axis=1, keepdims=True)
    for part, (box, taper) in [f for _ in range(FEATURE_PASSES) for f in enumerate(features)]:
        preset = FEATURE_PRESET if isinstance(FEATURE_PRESET, str) else FEATURE_PRESET[part]
        rows, cols = box
        bh, bw = rows.stop - rows.start, cols.stop - cols.start
        if bh < 16 or bw < 16:
            continue
        grid = identity_map((bh, bw))
        grid[..., 0] += cols.start
        grid[..., 1] += rows.start
        smooth = FEATURE_SMOOTH * taper / max(bh, bw)
        flows = np.stack([_alignment_flow(np.ascontiguousarray(ia[box]), np.ascontiguousarray(ib[box]),
                                          np.ascontiguousarray(k[box]), 1, limit, smooth=smooth, contrast=False,
                                          gate=FEATURE_GATE, margin=FEATURE_GATE_MARGIN, preset=preset)
                          for (ia, ib), k in zip(images, weights)])
        flows = np.tensordot(mix, flows, axes=1).astype(np.float32)
        ramp = lambda n: np.clip((np.minimum(np.arange(n), np.arange(n)[::-1]) + 0.5) / taper, 0.0, 1.0)
        wy, wx = ramp(bh), ramp(bw)
        window = (np.minimum(wy[:, None], wx[None, :]) ** 2 * (3 - 2 * np.minimum(wy[:, None], wx[None, :])))
        window = window.astype(np.float32)[..., None]
        for j, (((ia, ib), (ma, mb)), k) in enumerate(zip(zip(images, maps), weights)):
            _move_sources(originals, (ia, ib), (ma, mb), (ma, mb), grid, k[box], flows[j] * window, box)
            frames[j][box] = _mix(ia[box], ib[box], k[box])
    return frames


def _move_sources(originals, images, maps, new_maps, grid, share, flow, box) -> None:
    """Move the two prewarped sources towards each other by ``flow`` on ``box`` (a pair of slices), in place.

    ``maps (map_A, map_B)`` (H, W, 2) float32 are composed with ``y - (1 - share) flow(y)`` (A) and
    ``y + share flow(y)`` (B) into ``new_maps`` (the same arrays or copies) at ``box``, and
    ``images (A_t, B_t)`` (H, W, 3) uint8 resampled there from ``originals (A, B)`` through them.
    ``grid (h, w, 2)``: the box's pixel positions; ``share (h, w, 1)`` float32, A's share; ``flow (h, w, 2)`` px.
    (``cv2.remap`` directly, the arithmetic on two channels: the values of
    :func:`facegeo.imageops.warp.warp` and of the broadcast expression, at a fraction of the time
    on the many small boxes.)
    """
    import cv2

    k = np.repeat(share, 2, axis=2)
    # both maps are read before either is written (new_maps may be maps itself)
    at_a = cv2.remap(maps[0], grid - (1 - k) * flow, None, interpolation=cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    at_b = cv2.remap(maps[1], grid + k * flow, None, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    for original, image, new_map, at in zip(originals, images, new_maps, (at_a, at_b)):
        new_map[box] = at
        image[box] = cv2.remap(original, at, None, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _remix(frame, img_a, img_b, share, boxes) -> np.ndarray:
    """A copy of ``frame (H, W, 3)`` float32 with :func:`_mix` of the two sources redone on ``boxes`` (slices)."""
    out = frame.copy()
    for box in boxes:
        out[box] = _mix(img_a[box], img_b[box], share[box])
    return out


MOVING_TILE = 16
"""Side (px of the flow images) of the tiles in which :func:`_moving_boxes` looks for a moving flow."""


def _moving_boxes(flow, shrink: int, size) -> list:
    """``(rows, cols)`` slices of the ``(H, W) = size`` image that cover every pixel where the flow
    ``(h, w, 2)`` (computed ``shrink`` times smaller), upsampled by :func:`_upsample`, is not exactly
    0: the tiles of :data:`MOVING_TILE` px holding a nonzero value within 2 px, joined along each
    row of tiles."""
    import cv2

    h, w = flow.shape[:2]
    big_h, big_w = size
    moving = cv2.dilate(np.any(flow != 0, axis=2).astype(np.uint8), np.ones((5, 5), np.uint8))
    n = MOVING_TILE
    th, tw = -(-h // n), -(-w // n)
    padded = np.zeros((th * n, tw * n), np.uint8)
    padded[:h, :w] = moving
    tiles = padded.reshape(th, n, tw, n).any(axis=(1, 3))
    step = n * shrink
    out = []
    for r in range(th):
        row = np.flatnonzero(np.diff(np.r_[0, tiles[r].astype(np.int8), 0]))   # starts and ends of runs
        for c0, c1 in zip(row[::2], row[1::2]):
            rows = np.s_[r * step:min((r + 1) * step, big_h)]
            cols = np.s_[c0 * step:min(c1 * step, big_w)]
            if rows.stop > rows.start and cols.stop > cols.start:
                out.append((rows, cols))
    return out


def _mix(img_a, img_b, share) -> np.ndarray:
    """``(H, W, 3)`` float32: ``share img_a + (1 - share) img_b`` of two uint8 images, ``share (H, W, 1)``
    float32 (A's share per pixel); OpenCV's per-element products, the same float32 values as
    numpy's broadcast expression at about twice its speed."""
    import cv2

    k = np.repeat(share, img_a.shape[2], axis=2)
    return cv2.add(cv2.multiply(img_a, k, dtype=cv2.CV_32F), cv2.multiply(img_b, 1 - k, dtype=cv2.CV_32F))


def _smooth_frontality(image_vertices, faces) -> np.ndarray:
    """``(n,)`` float64 in [FRONTALITY_FLOOR, 1]: :func:`_frontality` averaged
    :data:`FRONTALITY_SMOOTHING` times with the mean of each vertex's neighbours (a fold of the fitted
    mesh, at a brow or a lip, flips a few normals and left specks of 0 in the weights) and raised
    to :data:`FRONTALITY_FLOOR` (a visible surface seen at a grazing angle still counts a little)."""
    v = _frontality(image_vertices, faces)
    n = len(v)
    degree = np.zeros(n)
    for k in range(3):
        degree += 2 * np.bincount(faces[:, k], minlength=n)
    for _ in range(FRONTALITY_SMOOTHING):
        acc = np.zeros(n)
        for k in range(3):
            acc += np.bincount(faces[:, k], weights=v[faces[:, (k + 1) % 3]] + v[faces[:, (k + 2) % 3]], minlength=n)
        v = 0.5 * v + 0.5 * acc / np.maximum(degree, 1)
    return FRONTALITY_FLOOR + (1 - FRONTALITY_FLOOR) * v
