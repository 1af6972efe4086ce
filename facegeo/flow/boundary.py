"""Boundary correction: one backward map for a whole frame from a face map and an outer map.

Inside the face the model-driven map (expression / alignment flow) decides; outside it an image
map (optical flow, :func:`facegeo.imageops.optflow.optical_flow_map`) does, so background, hair
and neck follow the image rather than a harmonic extension of the face. In a band outside the face
outline the two meet by moving least squares (thesis chapter 4, boundary correction): every band
pixel takes an affine fit (Schaefer et al. 2006, affine MLS) of the displacements at control
points on the two rims of the band, weighted by ``1 / d^4`` (so the nearest rim dominates and the
result meets the face map at the outline), then a smoothstep ramp hands over to the outer map at
the band's outer edge, so there is no seam on either side.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..imageops.warp import OUTSIDE, sample
from ..validate import check_array

__all__ = ["blend_face_map", "blend_face_maps", "limit_displacement", "boundary_band"]

_CONTROLS = 96      # control points per rim of the band
_STEP = 4           # px between the points where the MLS fit is evaluated
_CHUNK = 4096       # band pixels per vectorised MLS block


def boundary_band(face_valid: np.ndarray) -> float:
    """Default band width (px) for a face mask: 15 % of the square root of its area, within 4-40 px."""
    return float(np.clip(0.15 * np.sqrt(max(int(np.count_nonzero(face_valid)), 1)), 4.0, 40.0))


def _rim(mask: np.ndarray, n: int) -> np.ndarray:
    """Up to ``n`` pixel positions (x, y) of ``mask`` spread evenly by angle around its centroid."""
    ys, xs = np.divmod(np.flatnonzero(mask), mask.shape[1])       # np.nonzero's order, faster on 2-D masks
    if len(xs) == 0:
        return np.zeros((0, 2))
    order = np.argsort(np.arctan2(ys - ys.mean(), xs - xs.mean()), kind="stable")
    pick = order[np.unique(np.linspace(0, len(order) - 1, min(n, len(order))).round().astype(int))]
    return np.stack([xs[pick], ys[pick]], 1).astype(np.float64)


def _mls(points: np.ndarray, controls: np.ndarray, values) -> list:
    """Affine moving-least-squares fits of each of ``values`` (a list of (k, 2)) at ``controls`` (k, 2),
    evaluated at ``points`` (p, 2): a list of (p, 2), one per entry of ``values``.

    The weighted moments are matrix products with the (p, k) weights, so the cost is ``O(p k)``;
    the weights are computed once for all the value sets.
    """
    centre = controls.mean(0)
    q = controls - centre
    pts = points - centre
    qx, qy = q[:, 0], q[:, 1]
    moments = [np.stack([qx, qy, v[:, 0], v[:, 1], qx * qx, qx * qy, qy * qy,
                         qx * v[:, 0], qx * v[:, 1], qy * v[:, 0], qy * v[:, 1]], 1) for v in values]
    q2 = (q * q).sum(1)
    outs = [np.empty((len(points), 2)) for _ in values]
    for s in range(0, len(points), _CHUNK):
        p = pts[s:s + _CHUNK]
        d2 = np.maximum((p * p).sum(1)[:, None] + q2[None] - 2.0 * (p @ q.T), 0.0)
        w = 1.0 / (d2 * d2 + 1e-6)                                    # (p, k)
        total = w.sum(1, keepdims=True)
        for out, mom in zip(outs, moments):
            m = (w @ mom) / total                                     # weighted means (p, 11)
            cx, cy, vx, vy = m[:, 0], m[:, 1], m[:, 2], m[:, 3]
            sxx, sxy, syy = m[:, 4] - cx * cx + 1e-6, m[:, 5] - cx * cy, m[:, 6] - cy * cy + 1e-6
            c = np.stack([m[:, 7] - cx * vx, m[:, 8] - cx * vy, m[:, 9] - cy * vx, m[:, 10] - cy * vy], 1)
            det = sxx * syy - sxy * sxy
            # a = inverse([[sxx, sxy], [sxy, syy]]) @ [[c0, c1], [c2, c3]]; d(p) = vc + (p - qc) a
            a00 = (syy * c[:, 0] - sxy * c[:, 2]) / det
            a01 = (syy * c[:, 1] - sxy * c[:, 3]) / det
            a10 = (sxx * c[:, 2] - sxy * c[:, 0]) / det
            a11 = (sxx * c[:, 3] - sxy * c[:, 1]) / det
            dx, dy = p[:, 0] - cx, p[:, 1] - cy
            out[s:s + _CHUNK, 0] = vx + dx * a00 + dy * a10
            out[s:s + _CHUNK, 1] = vy + dx * a01 + dy * a11
    return outs


def _lattice_sample(field: np.ndarray, xs: np.ndarray, ys: np.ndarray, step: int) -> np.ndarray:
    """Bilinear samples ``(p, 2)`` float64 of ``field (h, w, 2)``, known every ``step`` px, at the pixels ``(xs, ys)``.

    The pixels are integers, so the lattice cell and the weights are integer divisions (no
    general resampler needed); beyond the last lattice row or column the edge value is kept.
    """
    import cv2

    # cv2.remap's bilinear weights are multiples of 1/32: exact for the fractions k / step of
    # steps that divide 32
    if 32 % step == 0:
        mx = (xs / step).astype(np.float32)[None]
        my = (ys / step).astype(np.float32)[None]
        out = cv2.remap(np.ascontiguousarray(field, np.float32), mx, my, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(-1, 2).astype(np.float64)
    h, w = field.shape[:2]
    iy, ry = np.divmod(ys, step)
    ix, rx = np.divmod(xs, step)
    iy, ix = np.minimum(iy, h - 1), np.minimum(ix, w - 1)
    dy, dx = np.where(iy < h - 1, w, 0), (ix < w - 1).astype(ys.dtype)   # index steps to the next row / column
    f = field.reshape(-1, 2).astype(np.float64)
    i00 = iy * w + ix
    c00, c01, c10, c11 = f[i00], f[i00 + dx], f[i00 + dy], f[i00 + dy + dx]
    fy, fx = (ry / step)[:, None], (rx / step)[:, None]
    top = c00 + fx * (c01 - c00)
    return top + fy * (c10 + fx * (c11 - c10) - top)


def blend_face_map(face_map, face_valid, outer_map, *, band: float | None = None) -> np.ndarray:
    """Join a face map and an outer map into one backward map for the whole frame.

    Parameters
    ----------
    face_map : (H, W, 2) float32
        Backward map (absolute source coordinates, px) that holds on the face; only its values
        where ``face_valid`` are read.
    face_valid : (H, W) bool
        The face region.
    outer_map : (H, W, 2) float32
        Backward map for the rest of the frame (finite everywhere), e.g. optical flow.
    band : float, px, optional
        Width of the transition outside the face outline (default :func:`boundary_band`).

    Returns
    -------
    (H, W, 2) float32
        ``face_map`` on the face, ``outer_map`` beyond the band, moving least squares between.
    """
    return blend_face_maps([face_map], face_valid, [outer_map], band=band)[0]


def blend_face_maps(face_maps, face_valid, outer_maps, *, band: float | None = None) -> list:
    """:func:`blend_face_map` of several pairs ``(face_maps[i], outer_maps[i])`` on one face region:
    the band, its rims and the MLS weights are computed once. Returns a list of (H, W, 2) float32,
    each what :func:`blend_face_map` gives for its pair."""
    import cv2

    face_valid = check_array("face_valid", face_valid, (None, None), bool)
    h, w = face_valid.shape
    outers = [check_array("outer_map", o, (h, w, 2), np.float32) for o in outer_maps]
    faces = [check_array("face_map", f, (h, w, 2), np.float32, finite=False) for f in face_maps]
    if len(faces) != len(outers):
        raise InputError(f"face_maps and outer_maps: expected as many of each, got {len(faces)} and {len(outers)}")
    for face in faces:
        if not (np.isfinite(face[..., 0]) & np.isfinite(face[..., 1]) | ~face_valid).all():
            raise InputError("face_map: non-finite values inside face_valid")
    outs = [o.copy() for o in outers]
    if not face_valid.any():
        return outs
    for out, face in zip(outs, faces):
        np.copyto(out, face, where=face_valid[..., None])
    if face_valid.all():
        return outs
    band = boundary_band(face_valid) if band is None else float(band)
    if not np.isfinite(band) or band <= 0:
        raise InputError(f"band: expected a positive width in px, got {band}")
    d_out = cv2.distanceTransform((~face_valid).astype(np.uint8), cv2.DIST_L2, 5)
    d_in = cv2.distanceTransform(face_valid.astype(np.uint8), cv2.DIST_L2, 5)
    zone = (~face_valid) & (d_out < band)
    inner = _rim(face_valid & (d_in <= 1.5), _CONTROLS)
    outer_rim = _rim((~face_valid) & (d_out >= band) & (d_out < band + 1.5), _CONTROLS)
    at = np.flatnonzero(zone)                                        # flat pixel indices (np.nonzero's order)
    ys, xs = np.divmod(at, w)
    if len(xs) == 0:
        return outs
    controls = np.concatenate([inner, outer_rim])
    ix = controls.astype(int)
    values = [np.concatenate([face[ix[:len(inner), 1], ix[:len(inner), 0]],
                              outer[ix[len(inner):, 1], ix[len(inner):, 0]]]).astype(np.float64) - controls
              for face, outer in zip(faces, outers)]                 # displacements at the controls
    # the MLS field is smooth: evaluate it every _STEP px over the band (and a rim around it), then
    # interpolate bilinearly to the band's pixels
    cover = cv2.dilate(zone.astype(np.uint8), np.ones((2 * _STEP + 1, 2 * _STEP + 1), np.uint8)).astype(bool)
    coarse = cover[::_STEP, ::_STEP]
    cy, cx = np.nonzero(coarse)
    pts = np.stack([xs, ys], 1).astype(np.float64)
    t = np.clip(d_out.ravel()[at] / band, 0.0, 1.0)
    ramp = (t * t * (3 - 2 * t))[:, None]                            # 0 at the outline, 1 at the band's edge
    for out, outer, fit in zip(outs, outers, _mls(np.stack([cx, cy], 1) * float(_STEP), controls, values)):
        field = np.zeros(coarse.shape + (2,), np.float32)
        field[cy, cx] = fit
        disp = _lattice_sample(field, xs, ys, _STEP)
        outer_disp = outer.reshape(-1, 2)[at].astype(np.float64) - pts
        out.reshape(-1, 2)[at] = (pts + (1 - ramp) * disp + ramp * outer_disp).astype(np.float32)
    return outs


def limit_displacement(backward_map, reference, max_px: float) -> np.ndarray:
    """``backward_map`` with its displacements from ``reference`` clamped to ``max_px`` in length.

    Parameters
    ----------
    backward_map, reference : (H, W, 2) float32
        Backward maps of one size; pixels of ``backward_map`` at :data:`OUTSIDE` (no source) are kept.
    max_px : float
        Largest displacement allowed, px.

    Returns
    -------
    (H, W, 2) float32
    """
    m = check_array("backward_map", backward_map, (None, None, 2), np.float32)
    ref = check_array("reference", reference, m.shape, np.float32)
    max_px = float(max_px)
    if not np.isfinite(max_px) or max_px < 0:
        raise InputError(f"max_px: expected a non-negative length in px, got {max_px}")
    d = m - ref
    length = np.hypot(d[..., 0], d[..., 1])
    over = length > max_px
    out = m.copy()
    if not over.any():
        return out
    over &= ~((m[..., 0] == OUTSIDE) & (m[..., 1] == OUTSIDE))
    scale = (max_px / length[over])[:, None]
    out[over] = ref[over] + d[over] * scale
    return out
