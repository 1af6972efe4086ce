"""Facial component transfer between two photos of one person (thesis chapter 3).

Pipeline (``mode="full"``)::

    landmarks (target, reference) -> joint fit (one identity; per photo a mixture of expression models)
    -> expression flow warps the target into the reference's expression (whole image, fold-free)
    -> alignment flow warps the reference into the target's pose
    -> graph-cut crop region around the chosen part (Eqs. 3.16-3.17), kept where both photos show
       face (facegeo.imageops.crop.face_support); undefined reference pixels there inpainted
    -> wavelet detail enhancement of the crop -> Poisson blending into the warped target

Other modes: ``"expression"`` (the warped target only: smile enhancement, Fig. 3.11),
``"component"`` (no expression flow: the aligned reference part on the unwarped target,
Fig. 3.12), and ``"2d"`` (baseline: similarity + ECC alignment of the reference, then the same
compositing on the unwarped target).

This module only composes stages: the fits (:mod:`facegeo.fit`), the expression and alignment
maps (:mod:`facegeo.flow.expression`), the selection (:mod:`facegeo.landmarks.parts`), the crop
region (:mod:`facegeo.imageops.crop`), detail, blending and the pictures (:mod:`facegeo.viz`).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..validate import check_array

__all__ = ["MODES", "POSE_RANGE_DEG", "TransferResult", "transfer"]

MODES = ("full", "expression", "component", "2d")

POSE_RANGE_DEG = 50.0
"""Largest fitted yaw difference (deg) between reference and target where a mouth transfer was
measured to help: on rendered unseen identities (frontal target, reference at 0-75 deg yaw, 8
scenes per yaw) the transfer's mouth-region PSNR beats the untouched target's by at least 1 dB
on every scene up to 50 deg (mean +3.4 dB, least +2.3 dB); at 55 deg the least gain is +0.8 dB,
at 60 deg +0.3 dB (mean +0.9 dB) and at 75 deg the transfer is worse than no transfer (mean
-0.8 dB); ``benchmarks/eval_pose_range.py``. Beyond it :func:`transfer` warns
(``warnings.warn`` and :attr:`TransferResult.warnings`)."""


@dataclass(frozen=True)
class TransferResult:
    """Output of :func:`transfer`; images are ``(H, W, 3)`` uint8 RGB on the target's grid.

    Attributes
    ----------
    result : the composite
    warped_target : the target after the expression flow (the target itself in modes component/2d)
    warped_reference : the reference in the target's pose (None in mode expression)
    crop : (H, W) bool crop region (None in mode expression)
    fit : the joint fit (None in mode 2d)
    intermediates : name -> uint8 image, for ``--save-intermediates``
    timings : stage -> seconds (fit, expression_flow, alignment_flow, crop, detail, blend)
    warnings : tuple of str
        What the transfer warned about (e.g. a reference turned beyond :data:`POSE_RANGE_DEG`).
    """

    result: np.ndarray
    warped_target: np.ndarray
    warped_reference: np.ndarray | None
    crop: np.ndarray | None
    fit: object | None
    mode: str
    intermediates: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    warnings: tuple = ()


def _image(name, image):
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return check_array(name, img, (None, None, 3), np.uint8)


def _pad_to(image, h, w):
    out = np.zeros((h, w, 3), np.uint8)
    out[: image.shape[0], : image.shape[1]] = image
    return out


@dataclass
class _Job:
    """One transfer's inputs, fit and bookkeeping (stage timings, intermediate pictures)."""

    target: np.ndarray
    reference: np.ndarray
    landmarks_target: np.ndarray
    landmarks_reference: np.ndarray
    faces: np.ndarray
    options: dict
    fit: object | None = None
    intermediates: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    clock: float = field(default_factory=time.perf_counter)
    notes: list = field(default_factory=list)

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + now - self.clock
        self.clock = now

    @property
    def canvas(self) -> tuple[int, int]:
        """One grid holding both photos (coordinates unchanged), so the maps share it."""
        return (max(self.target.shape[0], self.reference.shape[0]), max(self.target.shape[1], self.reference.shape[1]))

    def result(self, result, base, warped_reference=None, crop=None) -> TransferResult:
        return TransferResult(result, base, warped_reference, crop, self.fit, self.options["mode"],
                              self.intermediates, self.timings, tuple(self.notes))

    def check_pose(self) -> None:
        """Warn when the fitted yaw difference exceeds :data:`POSE_RANGE_DEG`."""
        turn = abs(np.degrees(np.angle(np.exp(1j * (self.fit.reference.camera.yaw - self.fit.target.camera.yaw)))))
        if turn > POSE_RANGE_DEG:
            note = (f"the reference is turned {turn:.0f} deg from the target (fitted yaw); beyond "
                    f"{POSE_RANGE_DEG:.0f} deg the transfer was not measured to help (expect torn parts)")
            self.notes.append(note)
            warnings.warn(note, UserWarning, stacklevel=3)


def _joint_fit(job: _Job, models, definition, fit_method: str, prior, family: str = "corpus"):
    """The given fit, or a joint fit of the landmarks (``prior`` None: the fit's own default for
    the model ``family``)."""
    prior_kw = {"family": family} if prior is None else {"prior": prior, "family": family}
    if job.fit is None and fit_method == "mixture":
        from ..fit import fit_joint_mixture

        job.fit = fit_joint_mixture(job.landmarks_target, job.landmarks_reference, models, definition, **prior_kw)
    elif job.fit is None and fit_method == "joint":
        from ..fit import joint_fit_pruned

        job.fit = joint_fit_pruned(job.landmarks_target, job.landmarks_reference, models, definition, **prior_kw)
    elif job.fit is None:
        raise InputError(f"fit_method: expected 'mixture' or 'joint', got {fit_method!r}")
    job.lap("fit")


def _expression_stage(job: _Job):
    """The target warped into the reference's expression, and its landmarks moved along."""
    from ..flow.expression import expression_map
    from ..flow.fields import map_to_flow
    from ..imageops.warp import warp
    from ..viz import flow_to_color

    h, w = job.target.shape[:2]
    cam_t = job.fit.target.camera
    src, dst = cam_t.project(job.fit.target.vertices), cam_t.project(job.fit.reference.vertices)
    emap = expression_map(src, dst, job.faces, job.canvas, backend=job.options["backend"])
    base = warp(_pad_to(job.target, *job.canvas), emap, border="replicate")[:h, :w]
    if job.options["intermediates"]:
        job.intermediates["expression_flow"] = flow_to_color(map_to_flow(emap)[:h, :w])
    job.intermediates["warped_target"] = base
    lv = job.fit.target.landmark_vertices   # each landmark moves by its vertex's displacement
    landmarks = job.landmarks_target + (dst[lv, :2] - src[lv, :2])
    job.lap("expression_flow")
    return base, landmarks


def _amplified(fit) -> bool:
    """A mixture fit with weights outside :data:`facegeo.fit.mixture.AMPLIFIED`: its extrapolated
    shapes tend to fold over themselves, so the alignment map's tears are mended
    (:func:`facegeo.flow.expression.alignment_map`); on fits inside, jumps are occlusion edges."""
    from ..fit.mixture import AMPLIFIED

    if getattr(fit, "pair", None) != ("mixture", "mixture"):
        return False
    return any(np.min(p.coefficients) < AMPLIFIED[0] or np.max(p.coefficients) > AMPLIFIED[1]
               for p in (fit.target, fit.reference))


def _alignment_stage(job: _Job):
    """The reference in the target's pose (through the fitted shapes), where it is defined, and
    where it shows face (:func:`facegeo.imageops.crop.face_support` carried along)."""
    from ..flow.expression import alignment_map, masked_flow
    from ..flow.extend import TEAR
    from ..imageops.crop import face_support
    from ..imageops.warp import warp
    from ..viz import flow_to_color

    h, w = job.target.shape[:2]
    t, r = job.fit.target, job.fit.reference
    amap, avalid = alignment_map(r.camera.project(r.vertices), t.camera.project(r.vertices), job.faces, job.canvas,
                                 backend=job.options["backend"], tear=TEAR if _amplified(job.fit) else None)
    warped = warp(_pad_to(job.reference, *job.canvas), amap, border="constant")[:h, :w]
    face = face_support(job.reference, job.landmarks_reference).astype(np.uint8)
    face = np.pad(face, [(0, job.canvas[0] - face.shape[0]), (0, job.canvas[1] - face.shape[1])])
    # where the map is undefined (occlusion slivers) the crop constraints decide from the valid mask
    face = (warp(face, amap, interpolation="nearest", border="constant") > 0) | ~avalid
    face = face[:h, :w]
    if job.options["intermediates"]:
        job.intermediates["alignment_flow"] = flow_to_color(masked_flow(amap, avalid)[:h, :w], mask=avalid[:h, :w])
    job.lap("alignment_flow")
    return warped, avalid[:h, :w], face


def _composite(job: _Job, base, landmarks, warped_ref, ref_valid, ref_face) -> TransferResult:
    """Crop region around the selection, detail enhancement, Poisson blending into ``base``.

    The crop stays where both photos show face (``ref_face``, and the face support of ``base``);
    pixels of the aligned reference that are invalid inside (or beside) the crop are inpainted
    before blending, so no undefined (black) pixel reaches the result.
    """
    import cv2

    from ..imageops.blend import poisson_blend
    from ..imageops.crop import crop_constraints, crop_window, face_support, fill_invalid, graph_cut_crop
    from ..imageops.detail import enhance_details
    from ..landmarks.parts import selection_mask
    from ..viz import draw_outline

    o = job.options
    job.intermediates["warped_reference"] = warped_ref
    seeds = selection_mask(o["part"], landmarks, base.shape[:2])
    face = ref_face & face_support(base, landmarks)
    if o["intermediates"]:
        job.intermediates["crop_support"] = np.where(face[..., None], base, base // 3)   # darkened: not face
    seeds, allowed = crop_constraints(seeds, ref_valid, landmarks, add=o["add"], face=face)
    win = crop_window(allowed)   # everything after this only touches a window around the allowed region
    cut = lambda m: None if m is None else np.asarray(m, bool)[win]
    crop = np.zeros(base.shape[:2], bool)
    crop[win] = graph_cut_crop(base[win], warped_ref[win], seeds[win], allowed=allowed[win], add=cut(o["add"]),
                               remove=cut(o["remove"]))
    job.lap("crop")
    # invalid reference pixels: inpainted inside the crop and its 2-px ring (the blend's guidance
    # reads the neighbours), the warped target elsewhere
    near_crop = cv2.dilate(crop[win].astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    sharp = fill_invalid(np.where(ref_valid[win][..., None], warped_ref[win], base[win]), ref_valid[win], near_crop)
    if o["detail_gain"] != 1:
        sharp = enhance_details(sharp, gain=o["detail_gain"], mask=crop[win])
    job.lap("detail")
    result = base.copy()
    result[win] = poisson_blend(sharp, base[win], crop[win])
    job.lap("blend")
    job.intermediates["crop"] = draw_outline(base, crop)
    job.intermediates["result"] = result
    return job.result(result, base, warped_ref, crop)


def _mode_full(job: _Job) -> TransferResult:
    base, landmarks = _expression_stage(job)
    return _composite(job, base, landmarks, *_alignment_stage(job))


def _mode_expression(job: _Job) -> TransferResult:
    base, _ = _expression_stage(job)
    return job.result(base, base)


def _mode_component(job: _Job) -> TransferResult:
    return _composite(job, job.target, job.landmarks_target, *_alignment_stage(job))


def _mode_2d(job: _Job) -> TransferResult:
    from ..imageops.align2d import align_2d
    from ..landmarks.parts import hull_mask

    import cv2

    from ..imageops.crop import face_support

    job.fit = None
    tgt, lt = job.target, job.landmarks_target
    face = hull_mask(lt, tgt.shape[:2])   # ECC over the target's face, not the background
    warped_ref, affine = align_2d(job.reference, tgt, job.landmarks_reference, lt, mask=face)
    h, w = tgt.shape[:2]
    carry = lambda m: cv2.warpAffine(m.astype(np.uint8), affine, (w, h), flags=cv2.INTER_NEAREST) > 0
    valid = carry(np.ones(job.reference.shape[:2], bool))   # inside the reference photo
    ref_face = carry(face_support(job.reference, job.landmarks_reference))
    job.lap("alignment_2d")
    return _composite(job, tgt, lt, warped_ref, valid, ref_face)


_MODE_STAGES = {"full": _mode_full, "expression": _mode_expression, "component": _mode_component, "2d": _mode_2d}


def transfer(target, reference, landmarks_target, landmarks_reference, models, faces, definition, *,
             part="mouth", mode: str = "full", add=None, remove=None, detail_gain: float = 1.5,
             prior: float | None = None, fit=None, fit_method: str = "mixture", intermediates: bool = True,
             backend: str = "auto", family: str = "corpus") -> TransferResult:
    """Transfer a facial part from ``reference`` into ``target`` so the face follows the new expression.

    Parameters
    ----------
    target, reference : (H, W, 3) uint8 RGB photos of one person (sizes may differ)
    landmarks_target, landmarks_reference : (68, 2) float, px
    models : dict str -> PCAModel
        Per-expression models with training shapes (:func:`facegeo.models.build_expression_models`).
    faces : (m, 3) int64, definition : LandmarkDefinition
        The models' topology and landmark definition.
    part : str | (x, y) | (H, W) bool
        ``mouth``, ``eyes``, ``left_eye``, ``right_eye``, ``brows``, a clicked pixel, or a mask.
    mode : "full" | "expression" | "component" | "2d"
    add, remove : (H, W) bool, optional
        User corrections of the crop region (strokes forced in / out).
    detail_gain : float
        Wavelet detail gain for the crop (1 = off).
    prior : float, optional
        Dimensionless shape prior weight of the joint fit (see :mod:`facegeo.fit._solver`); None:
        the fit's own default for ``family`` (:mod:`facegeo.fit.defaults`).
    fit : JointFitResult, optional
        A joint fit of these landmarks to reuse (e.g. to compare modes); computed if None.
    fit_method : "mixture" | "joint"
        ``"mixture"``: :func:`facegeo.fit.fit_joint_mixture` (each photo a convex mixture of the
        expression models, one identity; better on the ground truth, and real faces are
        mixtures); ``"joint"``: the thesis's Algorithm 7 over the expression pairs of each photo's
        best single fits (:func:`joint_fit_pruned`).
    intermediates : bool
        Also return pictures of the flows (costs a little time); the crop region is always drawn.
    backend : str
        Raster backend of the maps (``auto``, ``egl``, ``osmesa``, ``reference``).
    family : "corpus" | "sfm"
        Model family whose tuned fit defaults apply (``"sfm"`` for the Surrey Face Model).

    Warns
    -----
    UserWarning
        In modes ``full`` and ``component``, when the fitted reference is turned more than
        :data:`POSE_RANGE_DEG` (yaw) from the target; the message is also in
        :attr:`TransferResult.warnings`.

    The expression map is computed at :data:`facegeo.flow.expression.FLOW_RESOLUTION` px and
    upsampled, without tears (:data:`facegeo.flow.extend.TEAR`); the crop reaches
    :data:`facegeo.imageops.crop.REACH` inter-ocular distances. A model whose lips bound a hole
    (SFM) needs its mouth interior for open mouths: pass ``facegeo.models.mouth.close_mouth(faces,
    ...)`` as ``faces`` (``--model sfm`` does).

    Examples
    --------
    Put the smile of one rendered view into the neutral view of the same corpus person:

    >>> from facegeo.apps.transfer import transfer
    >>> from facegeo.camera import framing_camera
    >>> from facegeo.corpus import Corpus
    >>> from facegeo.render import render_face
    >>> c = Corpus.load()
    >>> a, b = (render_face(c.vertices("id03", e), c.faces, c.colors("id03"),
    ...                     framing_camera(c.vertices("id03", e), 256), 256, shading="albedo",
    ...                     landmarks=c.landmarks, backend="reference") for e in ("neutral", "smile"))
    >>> res = transfer(a.image, b.image, a.landmarks, b.landmarks, c.expression_models(), c.faces,
    ...                c.landmarks, part="mouth", backend="reference")
    >>> res.result.shape, res.result.dtype.name, bool(res.crop.any())
    ((256, 256, 3), 'uint8', True)
    """
    if mode not in MODES:
        raise InputError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    job = _Job(_image("target", target), _image("reference", reference),
               check_array("landmarks_target", landmarks_target, (68, 2)),
               check_array("landmarks_reference", landmarks_reference, (68, 2)), faces,
               dict(mode=mode, part=part, add=add, remove=remove, detail_gain=detail_gain,
                    intermediates=intermediates, backend=backend), fit=fit)
    if mode != "2d":
        _joint_fit(job, models, definition, fit_method, prior, family)
        if mode != "expression":   # the modes that paste the reference's pixels
            job.check_pose()
    return _MODE_STAGES[mode](job)
