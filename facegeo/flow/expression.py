"""The flows of a fitted photo pair: the full-image expression map and the alignment map.

Stages of :func:`facegeo.apps.transfer.transfer` and of ``facegeo fit --joint``; both work on
image-space vertices ``(n, 3)`` (x, y in px, z depth) of one topology.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .extend import TEAR

__all__ = ["FLOW_RESOLUTION", "map_method", "expression_map", "alignment_map", "masked_flow", "JointFlows",
           "joint_fit_flows", "MeshPairFlow", "mesh_pair_flow"]

FLOW_RESOLUTION = 512
"""Longer image side (px) at which :func:`expression_map` computes the map before upsampling."""


def map_method(backend: str) -> str:
    """The fast GL backward map unless the reference rasterizer is asked for (it falls back itself)."""
    return "exact" if backend == "reference" else "gl"


def expression_map(src_image_vertices, dst_image_vertices, faces, size, resolution: int | None = FLOW_RESOLUTION,
                   margin: float | None = None, backend: str = "auto", tear: float | None = TEAR) -> np.ndarray:
    """Full-image backward map ``(H, W, 2)`` float of the expression flow, extended outside the face.

    Parameters
    ----------
    src_image_vertices, dst_image_vertices : (n, 3) float, px
        The two expressions seen by one camera; the map samples the source at each destination pixel.
    faces : (m, 3) int
    size : (H, W)
    resolution : int or None, px
        The map is computed with the longer side scaled down to this size (if larger) and
        upsampled: the flow is smooth, and the extension's cost grows with the pixel count.
        None: full size.
    margin : float, px, optional
        Distance over which the flow decays to zero outside the face (:func:`facegeo.flow.extend_map`).
    backend : str
        Raster backend (:func:`facegeo.flow.backward_map`).
    tear : float or None, px
        Largest displacement jump kept between neighbouring pixels (:func:`facegeo.flow.extend.extend_flow`):
        both shapes are seen by one camera, so a jump is the deformed mesh overlapping itself, not
        an occlusion edge of a pose change; None: the map as rasterized.
    """
    import cv2

    from .fields import flow_to_map, map_to_flow
    from .extend import extend_map
    from .maps import backward_map

    h, w = size
    f = 1.0 if not resolution or max(h, w) <= resolution else resolution / max(h, w)
    if f == 1.0:
        emap, evalid = backward_map(src_image_vertices, dst_image_vertices, faces, (h, w), backend=backend,
                                    method=map_method(backend))
        return extend_map(emap, evalid, margin, tear=tear)[0]
    hs, ws = max(1, int(round(h * f))), max(1, int(round(w * f)))
    # pixel centres: x_small = (x + 0.5) f - 0.5
    shift = lambda v: np.c_[(v[:, :2] + 0.5) * f - 0.5, v[:, 2:] * f]
    emap, evalid = backward_map(shift(src_image_vertices), shift(dst_image_vertices), faces, (hs, ws),
                                backend=backend, method=map_method(backend))
    small = map_to_flow(extend_map(emap, evalid, None if margin is None else margin * f,
                                   tear=None if tear is None else tear * f)[0])
    flow = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR) / f
    return flow_to_map(flow)


def alignment_map(src_image_vertices, dst_image_vertices, faces, size, backend: str = "auto",
                  tear: float | None = None):
    """Backward map ``(H, W, 2)`` and valid mask ``(H, W)`` bool moving a photo between two poses.

    ``src_image_vertices`` is the shape in the photo's pose, ``dst_image_vertices`` the shape to
    appear in (both ``(n, 3)`` px); only the face is covered (no extension).

    ``tear`` (px; None: off): where the map jumps by more than this between neighbouring valid
    pixels, a band around the jump is solved again as a membrane, so the map stays continuous
    (as :func:`facegeo.flow.extend.extend_flow` mends tears; jumps are looked for between valid
    pixels only, the invalid ones hold their nearest valid pixel's displacement). A fitted shape that
    overlaps itself in the destination view (a folded mouth patch, a lower lip over the mouth
    interior) hands neighbouring pixels to different surfaces; warping the photo by such a jump
    draws the triangle boundary as a pixel staircase (seen on franck 1764 <- 3960: sheared,
    stair-stepped teeth over a dark band). The valid mask is unchanged. Where the shapes are
    right (rendered ground truth) such a jump is a true occlusion edge and mending it costs
    accuracy, so it is off by default; :func:`facegeo.apps.transfer.transfer` turns it on for
    amplified mixture fits.
    """
    from .maps import backward_map

    bmap, valid = backward_map(src_image_vertices, dst_image_vertices, faces, size, backend=backend,
                               method=map_method(backend))
    if tear is None or not valid.any():
        return bmap, valid
    return _mend_tears(bmap, valid, float(tear)), valid


def _mend_tears(bmap, valid, tear: float, max_rounds: int = 5) -> np.ndarray:
    """``bmap`` with bands around jumps above ``tear`` px between valid 4-neighbours re-solved
    as a membrane (:func:`facegeo.flow.extend.harmonic_fill`), the band radius doubling (2, 4,
    ... px) while jumps remain; invalid pixels hold their nearest valid pixel's displacement as
    boundary values, and only the valid pixels' values change. Works on the valid pixels'
    bounding box (plus the largest band)."""
    import cv2
    from scipy import ndimage

    from .extend import harmonic_fill
    from .fields import flow_to_map, map_to_flow

    pad = 2 ** (max_rounds + 1)
    ys, xs = np.nonzero(valid)
    box = (slice(max(0, ys.min() - pad), ys.max() + pad + 1), slice(max(0, xs.min() - pad), xs.max() + pad + 1))
    ok = valid[box]
    nearest = ndimage.distance_transform_edt(~ok, return_distances=False, return_indices=True)
    flow = map_to_flow(bmap[box][nearest[0], nearest[1]]).astype(np.float64)
    radius, mended = 2, False
    for _round in range(max_rounds):
        bad = np.zeros(ok.shape, bool)
        for axis in (0, 1):
            lo = [slice(None), slice(None)]
            hi = [slice(None), slice(None)]
            lo[axis], hi[axis] = slice(None, -1), slice(1, None)
            jump = (np.linalg.norm(flow[tuple(hi)] - flow[tuple(lo)], axis=-1) > tear) & ok[tuple(hi)] & ok[tuple(lo)]
            bad[tuple(lo)] |= jump
            bad[tuple(hi)] |= jump
        if not bad.any():
            break
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2)
        band = cv2.dilate(bad.astype(np.uint8), disc) > 0
        flow = harmonic_fill(flow, ~band, band)
        radius *= 2
        mended = True
    if not mended:
        return bmap
    out = bmap.copy()
    out[box] = np.where(ok[..., None], flow_to_map(flow.astype(np.float32)), bmap[box])
    return out


def masked_flow(backward, valid) -> np.ndarray:
    """Displacement ``(H, W, 2)`` (source - destination, px) of a backward map, 0 where not ``valid``."""
    from .fields import map_to_flow

    valid = np.asarray(valid, bool)[..., None]
    return np.where(valid, map_to_flow(np.where(valid, backward, 0)), 0)


@dataclass(frozen=True)
class JointFlows:
    """The flows of a joint fit on the target image (``(H, W, 2)`` float32 px, ``(H, W)`` bool masks).

    Attributes
    ----------
    expression : forward flow, reference shape - target shape seen by the target camera
    expression_mask : where ``expression`` is defined
    alignment_map : backward map moving the reference photo into the target's pose
    alignment : ``alignment_map`` as a displacement (source - destination), 0 outside
    alignment_valid : where the alignment is defined
    """

    expression: np.ndarray
    expression_mask: np.ndarray
    alignment_map: np.ndarray
    alignment: np.ndarray
    alignment_valid: np.ndarray


def joint_fit_flows(joint, faces, size, *, backend: str = "auto") -> JointFlows:
    """Expression and alignment flows of a :class:`facegeo.fit.JointFitResult` on an ``(H, W)`` target image.

    The expression flow is :func:`facegeo.flow.expression_flow`; the alignment flow is
    :func:`facegeo.flow.alignment_flow` (the reference shape moved from the reference pose to the
    target's).
    """
    from .maps import alignment_flow, expression_flow

    t, r = joint.target, joint.reference
    eflow, emask = expression_flow(t.vertices, r.vertices, faces, t.camera, size, backend=backend)
    amap, avalid = alignment_flow(r.vertices, faces, r.camera, t.camera, size, backend=backend)
    return JointFlows(eflow, emask, amap, masked_flow(amap, avalid).astype(np.float32), avalid)


@dataclass(frozen=True)
class MeshPairFlow:
    """Flows between two posed meshes of one topology (:func:`mesh_pair_flow`).

    Attributes
    ----------
    camera_src, camera_dst : WeakPerspective, the two poses framed with one scale
    flow : (S, S, 2) float32 forward flow on the source image, px
    flow_mask : (S, S) bool, where ``flow`` is defined
    full_map : (S, S, 2) float backward map on the destination image (absolute source
        coordinates), extended outside the face
    valid : (S, S) bool, destination pixels seen in both views
    """

    camera_src: object
    camera_dst: object
    flow: np.ndarray
    flow_mask: np.ndarray
    full_map: np.ndarray
    valid: np.ndarray


def mesh_pair_flow(src_vertices, dst_vertices, faces, size: int, pose_src=(0.0, 0.0, 0.0), pose_dst=(0.0, 0.0, 0.0),
                   *, smooth: float = 0.0, margin: float | None = None, backend: str = "auto") -> MeshPairFlow:
    """Forward flow and full-image backward map between two meshes ``(n, 3)`` mm in two poses.

    Parameters
    ----------
    src_vertices, dst_vertices : (n, 3) float, mm; faces : (m, 3) int
    size : int, px (square images)
    pose_src, pose_dst : (yaw, pitch, roll), radians (:func:`facegeo.flow.common_cameras`)
    smooth : float, px
        Gaussian smoothing of the forward flow inside the face (0: off).
    margin : float, px, optional
        Distance over which the full map decays to identity (:func:`facegeo.flow.extend_map`).
    backend : str
        Raster backend.
    """
    from .extend import extend_map
    from .maps import backward_map, common_cameras, forward_flow
    from .smooth import smooth_flow

    cam_s, cam_d = common_cameras(src_vertices, dst_vertices, size, pose_src, pose_dst)
    vs, vd = cam_s.project(src_vertices), cam_d.project(dst_vertices)
    flow, fmask = forward_flow(vs, vd, faces, size, backend=backend)
    if smooth > 0:
        flow = smooth_flow(flow, fmask, smooth)
    bmap, valid = backward_map(vs, vd, faces, size, backend=backend)
    full, _kept = extend_map(bmap, valid, margin)
    return MeshPairFlow(cam_s, cam_d, flow, fmask, full, valid)
