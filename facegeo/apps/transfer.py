"""Facial component transfer between two photos of one person (thesis chapter 3).

Pipeline (``mode="full"``)::

    landmarks (target, reference) -> joint fit (one identity; per photo a mixture of expression models)
    -> expression flow warps the target into the reference's expression (whole image, fold-free)
    -> alignment flow warps the reference into the target's pose
    -> graph-cut crop region around the chosen part (Eqs. 3.16-3.17)
    -> wavelet detail enhancement of the crop -> Poisson blending into the warped target

Other modes: ``"expression"`` (the warped target only: smile enhancement, Fig. 3.11),
``"component"`` (no expression flow: the aligned reference part on the unwarped target,
Fig. 3.12), and ``"2d"`` (baseline: similarity + ECC alignment of the reference, then the same
compositing on the unwarped target).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..fit.joint import joint_fit_pruned  # noqa: F401  (moved to facegeo.fit.joint; in __all__ here)
from ..validate import check_array

__all__ = ["MODES", "TransferResult", "transfer", "selection_mask", "joint_fit_pruned", "expression_map"]

MODES = ("full", "expression", "component", "2d")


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
    """

    result: np.ndarray
    warped_target: np.ndarray
    warped_reference: np.ndarray | None
    crop: np.ndarray | None
    fit: object | None
    mode: str
    intermediates: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)


def _image(name, image):
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return check_array(name, img, (None, None, 3), np.uint8)


def _pad_to(image, h, w):
    out = np.zeros((h, w, 3), np.uint8)
    out[: image.shape[0], : image.shape[1]] = image
    return out


def selection_mask(part, landmarks, size) -> np.ndarray:
    """The user's selection as seeds: a part name, a clicked ``(x, y)``, or an ``(H, W)`` mask."""
    from ..landmarks.parts import click_mask, part_mask

    if isinstance(part, str):
        return part_mask(landmarks, part, size, grow=0.05)
    arr = np.asarray(part)
    if arr.shape == (2,):
        return click_mask(arr, size)
    if arr.shape == tuple(size):
        if not arr.astype(bool).any():
            raise InputError("the selection mask is empty")
        return arr.astype(bool)
    raise InputError(f"part: expected a part name, an (x, y) click or a {tuple(size)} mask, got shape {arr.shape}")


def _map_method(backend: str) -> str:
    """The fast GL backward map unless the reference rasterizer is asked for (it falls back itself)."""
    return "exact" if backend == "reference" else "gl"


def expression_map(src_image_vertices, dst_image_vertices, faces, size, resolution, margin, backend):
    """Full-image backward map ``(H, W, 2)`` of the expression flow, extended outside the face.

    Computed with the longer side scaled down to ``resolution`` px (if larger) and upsampled:
    the flow is smooth, and the extension's cost grows with the pixel count.
    """
    import cv2

    from ..flow.extend import extend_map
    from ..flow.maps import backward_map
    from ..imageops.warp import flow_to_map, map_to_flow

    h, w = size
    f = 1.0 if not resolution or max(h, w) <= resolution else resolution / max(h, w)
    if f == 1.0:
        emap, evalid = backward_map(src_image_vertices, dst_image_vertices, faces, (h, w), backend=backend,
                                    method=_map_method(backend))
        return extend_map(emap, evalid, margin)[0]
    hs, ws = max(1, int(round(h * f))), max(1, int(round(w * f)))
    # pixel centres: x_small = (x + 0.5) f - 0.5
    shift = lambda v: np.c_[(v[:, :2] + 0.5) * f - 0.5, v[:, 2:] * f]
    emap, evalid = backward_map(shift(src_image_vertices), shift(dst_image_vertices), faces, (hs, ws),
                                backend=backend, method=_map_method(backend))
    small = map_to_flow(extend_map(emap, evalid, None if margin is None else margin * f)[0])
    flow = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR) / f
    return flow_to_map(flow)


def transfer(target, reference, landmarks_target, landmarks_reference, models, faces, definition, *,
             part="mouth", mode: str = "full", add=None, remove=None, detail_gain: float = 1.5,
             prior: float = 0.5, margin: float | None = None, reach: float = 0.6,
             fit=None, fit_method: str = "mixture", candidates: int | None = 3,
             flow_resolution: int | None = 512,
             intermediates: bool = True, backend: str = "auto") -> TransferResult:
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
    prior : float
        Shape prior weight of the pair-search joint fit (``fit_method="joint"``).
    margin : float, px, optional
        Distance over which the expression flow decays to zero outside the face.
    reach : float
        The crop may extend at most ``reach`` x the inter-ocular distance from the selection.
    fit : JointFitResult, optional
        A joint fit of these landmarks to reuse (e.g. to compare modes); computed if None.
    fit_method : "mixture" | "joint"
        ``"mixture"``: :func:`facegeo.fit.fit_joint_mixture` (each photo a convex mixture of the
        expression models, one identity; better on the ground truth, and real faces are
        mixtures); ``"joint"``: the thesis's Algorithm 7 over expression pairs
        (:func:`joint_fit_pruned`).
    candidates : int or None
        For ``fit_method="joint"``: search the pairs among the ``candidates`` best expression
        models of each photo's single fit (None: every pair).
    flow_resolution : int or None, px
        The expression flow is computed with the longer image side at most this size and
        upsampled (it is smooth; the part that is not gets replaced by the crop). None: full size.
    intermediates : bool
        Also return pictures of the flows and the crop region (costs a little time).
    """
    import cv2

    from ..flow.maps import backward_map
    from ..imageops.align2d import align_2d
    from ..imageops.blend import poisson_blend
    from ..imageops.crop import graph_cut_crop
    from ..imageops.detail import enhance_details
    from ..imageops.warp import map_to_flow, warp
    from ..viz import flow_to_color

    if mode not in MODES:
        raise InputError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    tgt = _image("target", target)
    ref = _image("reference", reference)
    lt = check_array("landmarks_target", landmarks_target, (68, 2))
    lr = check_array("landmarks_reference", landmarks_reference, (68, 2))
    h, w = tgt.shape[:2]
    inter = {}
    times = {}
    clock = [time.perf_counter()]

    def lap(stage):
        now = time.perf_counter()
        times[stage] = times.get(stage, 0.0) + now - clock[0]
        clock[0] = now

    lm_selection = lt
    if mode == "2d":
        fit = None
        base = tgt
        # ECC over the target's face (landmark hull), not the background
        hull = cv2.convexHull(np.round(lt).astype(np.int32))
        face = cv2.fillConvexPoly(np.zeros((h, w), np.uint8), hull, 1)
        warped_ref, _ = align_2d(ref, tgt, lr, lt, mask=face)
        ref_valid = np.ones((h, w), bool)
        lap("alignment_2d")
    else:
        if fit is None and fit_method == "mixture":
            from ..fit import fit_joint_mixture

            fit = fit_joint_mixture(lt, lr, models, definition)
        elif fit is None and fit_method == "joint":
            fit = joint_fit_pruned(lt, lr, models, definition, prior=prior, candidates=candidates)
        elif fit is None:
            raise InputError(f"fit_method: expected 'mixture' or 'joint', got {fit_method!r}")
        lap("fit")
        cam_t, cam_r = fit.target.camera, fit.reference.camera
        s_t, s_r = fit.target.vertices, fit.reference.vertices
        # one canvas holding both photos (coordinates unchanged), so maps share a grid
        ch, cw = max(h, ref.shape[0]), max(w, ref.shape[1])
        src_t, dst_t = cam_t.project(s_t), cam_t.project(s_r)
        if mode in ("full", "expression"):
            emap = expression_map(src_t, dst_t, faces, (ch, cw), flow_resolution, margin, backend)
            base = warp(_pad_to(tgt, ch, cw), emap, border="replicate")[:h, :w]
            if intermediates:
                inter["expression_flow"] = flow_to_color(map_to_flow(emap)[:h, :w])
            inter["warped_target"] = base
            # landmarks follow the expression: move each by its vertex's displacement
            lv = fit.target.landmark_vertices
            lm_selection = lt + (dst_t[lv, :2] - src_t[lv, :2])
            lap("expression_flow")
        else:
            base = tgt
        if mode == "expression":
            return TransferResult(base, base, None, None, fit, mode, inter, times)
        amap, avalid = backward_map(cam_r.project(s_r), dst_t, faces, (ch, cw), backend=backend,
                                    method=_map_method(backend))
        warped_ref = warp(_pad_to(ref, ch, cw), amap, border="constant")[:h, :w]
        ref_valid = avalid[:h, :w]
        if intermediates:
            aflow = np.where(avalid[..., None], map_to_flow(np.where(avalid[..., None], amap, 0)), 0)
            inter["alignment_flow"] = flow_to_color(aflow[:h, :w], mask=ref_valid)
        lap("alignment_flow")
    inter["warped_reference"] = warped_ref

    seeds = selection_mask(part, lm_selection, (h, w))
    iod = float(np.linalg.norm(lm_selection[36] - lm_selection[45]))
    reach_px = max(2, int(round(reach * iod)))
    near = cv2.distanceTransform((~seeds).astype(np.uint8), cv2.DIST_L2, 3) <= reach_px
    # Occlusion slivers (surface hidden in the reference view) leave small holes in the valid
    # mask; close them so the seam does not run through the part, then keep off the outline.
    k = max(3, int(round(0.08 * iod)) | 1)
    valid = cv2.morphologyEx(ref_valid.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((k, k), np.uint8))
    allowed = near & (cv2.erode(valid, np.ones((5, 5), np.uint8)) > 0)
    if add is not None:  # the user's strokes may reach beyond the automatic limit
        allowed |= np.asarray(add, bool) & (valid > 0)
    seeds &= allowed
    if not seeds.any():
        raise InputError("the selected part is not visible in the aligned reference")
    # Everything after this point only touches a window around the allowed region.
    ys, xs = np.nonzero(allowed)
    pad = 16
    y0, y1 = max(0, ys.min() - pad), min(h, ys.max() + pad + 1)
    x0, x1 = max(0, xs.min() - pad), min(w, xs.max() + pad + 1)
    win = np.s_[y0:y1, x0:x1]
    cut = lambda m: None if m is None else np.asarray(m, bool)[win]
    crop = np.zeros((h, w), bool)
    crop[win] = graph_cut_crop(base[win], warped_ref[win], seeds[win], allowed=allowed[win],
                               add=cut(add), remove=cut(remove))
    lap("crop")
    sharp = warped_ref[win]
    if detail_gain != 1:
        sharp = enhance_details(sharp, gain=detail_gain, mask=crop[win])
    lap("detail")
    result = base.copy()
    result[win] = poisson_blend(sharp, base[win], crop[win])
    lap("blend")
    overlay = base.copy()
    edge = crop ^ (cv2.erode(crop.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    overlay[edge] = (255, 220, 0)
    inter["crop"] = overlay
    inter["result"] = result
    return TransferResult(result, base, warped_ref, crop, fit, mode, inter, times)
