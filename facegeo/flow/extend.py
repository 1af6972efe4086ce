"""Extending a flow known on part of the image (the face) to the whole image.

The unknown pixels within ``margin`` px of the known ones solve Laplace's equation (membrane /
harmonic extension, 4-neighbour stencil, sparse LU): Dirichlet values are the flow on the known
pixels and zero at distance ``margin``; the image border is a free (Neumann) edge. Holes inside
the known region (e.g. pixels occluded in the other view) are filled the same way. The result
decays smoothly to zero, so the full-image warp neither tears nor folds at the face outline as
long as the flow's change over the margin is gentle.

Tears: where the deformed mesh overlaps itself in the image (an amplified expression folding
the lips over the cheek, lids over the eye), the depth test hands a pixel to the front surface
and its neighbour to the hidden one, and the known map jumps by several pixels (seen on real
frames as a straight, stair-stepped edge from the mouth corner towards the chin). With ``tear``
set (:func:`facegeo.flow.expression.expression_map` sets :data:`TEAR`), bands around every jump
above it are solved again as a membrane from the values around them before the fold fallback,
the band doubling until no jump is left (:func:`max_jump` measures it), so the map stays
continuous. Between two poses a jump is usually a true occlusion edge, so it is off by default.

Fallback where the extended map folds (occlusion boundaries at large yaw, a mouth opening onto
a lip line, corners of the outline where harmonic gradients concentrate): the folds are found
with :func:`facegeo.flow.fields.jacobian_determinant` (scheme "min"), and round by round a
Gaussian-smoothed flow (sigma 1, 2, 4, ... px) is blended in around the remaining folds (radius
3 sigma), over known pixels too (dropping known pixels and solving again converged worse). The
returned mask says which pixels kept their input values; ``is_fold_free`` on the result says
whether the fallback succeeded within ``max_rounds``.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..validate import check_array

__all__ = ["extend_flow", "extend_map", "harmonic_fill", "max_jump", "TEAR"]

TEAR = 1.5
"""Largest displacement jump (px) between neighbouring pixels that :func:`extend_flow` keeps.

A smooth expression map stretches or shrinks the image by well under one pixel per pixel; a
jump above this is a tear (two surfaces of the deformed mesh overlap in the image), and the
stretch a tear repair leaves behind is about the jump over the band's width."""


def max_jump(backward_map, mask=None) -> float:
    """Largest change (px) of the displacement ``map - identity`` between 4-neighbours inside ``mask``.

    A continuous map changes its displacement by a fraction of a pixel from one pixel to the
    next; a tear shows as a jump of several pixels.

    Parameters
    ----------
    backward_map : (H, W, 2) float, absolute source coordinates
    mask : (H, W) bool, optional (default: everywhere); pairs with both pixels inside count
    """
    from .fields import map_to_flow

    m = check_array("backward_map", backward_map, (None, None, 2), np.float32)
    inside = np.ones(m.shape[:2], bool) if mask is None else check_array("mask", mask, m.shape[:2], np.bool_)
    flow = map_to_flow(m).astype(np.float64)
    best = 0.0
    for axis in (0, 1):
        d = np.linalg.norm(np.diff(flow, axis=axis), axis=-1)
        both = inside[1:] & inside[:-1] if axis == 0 else inside[:, 1:] & inside[:, :-1]
        if both.any():
            best = max(best, float(d[both].max()))
    return best


def harmonic_fill(values, known, free) -> np.ndarray:
    """Solve Laplace on the ``free`` pixels; ``known`` pixels keep ``values``; other pixels are 0.

    Parameters
    ----------
    values : (H, W, k) float
        Values on the known pixels (others ignored).
    known, free : (H, W) bool, disjoint
        Dirichlet pixels and unknowns. Neighbours that are neither count as Dirichlet 0;
        neighbours outside the image are left out (Neumann edge).

    Returns
    -------
    (H, W, k) float64.

    Notes
    -----
    The system is :func:`facegeo.imageops.grid_laplacian` over ``free``.
    """
    from ..imageops.laplacian import grid_laplacian

    val = np.asarray(values, dtype=np.float64)
    h, w, k = val.shape
    known = np.asarray(known, bool)
    free = np.asarray(free, bool) & ~known
    out = np.where(known[..., None], val, 0.0)
    if not free.any():
        return out
    lap = grid_laplacian(free)
    rhs = np.zeros((lap.n, k))
    for rows, qy, qx, unknown in lap.neighbours:
        kn = ~unknown
        rhs[rows[kn]] += out[qy[kn], qx[kn]]  # known values, or 0 beyond the margin
    out[free] = lap.solve(rhs)
    return out


def _extend(values, known, margin: float, coarse: int) -> np.ndarray:
    """Harmonic extension, two-level when the image is larger than ``coarse`` px.

    The whole problem is solved on a grid ``s`` times coarser (block means of the known values),
    upsampled bilinearly, and then re-solved at full resolution in a band of ``3 s`` px around
    the known pixels with the upsampled solution as the band's outer boundary values.
    """
    import cv2

    h, w = known.shape
    dist = cv2.distanceTransform((~known).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    free = ~known & (dist < margin)
    s = max(1, min(h, w) // max(int(coarse), 8))
    if s < 2:
        return harmonic_fill(values, known, free)
    wc, hc = -(-w // s), -(-h // s)
    area = cv2.INTER_AREA
    cov = cv2.resize(known.astype(np.float32), (wc, hc), interpolation=area)
    vc = cv2.resize((values * known[..., None]).astype(np.float32), (wc, hc), interpolation=area)
    vc = vc.reshape(hc, wc, -1) / np.maximum(cov, 1e-6)[..., None]
    known_c = cov > 0.999
    dist_c = cv2.resize(dist, (wc, hc), interpolation=area)
    uc = harmonic_fill(vc, known_c, ~known_c & (dist_c < margin)).astype(np.float32)
    u0 = cv2.resize(uc, (w, h), interpolation=cv2.INTER_LINEAR).reshape(h, w, -1).astype(np.float64)
    u0[~free & ~known] = 0.0
    band = free & (dist < 3 * s)
    return harmonic_fill(np.where(known[..., None], values, u0), ~band, band)


def _blur(field, sigma: float) -> np.ndarray:
    """Gaussian blur of ``(H, W, k)`` float32 (replicated edges); wide kernels via a coarser grid."""
    import cv2

    h, w = field.shape[:2]
    step = int(sigma // 2) if sigma >= 4 else 1
    if step < 2:
        return cv2.GaussianBlur(field, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE).reshape(field.shape)
    small = cv2.resize(field, (max(1, w // step), max(1, h // step)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / step, borderType=cv2.BORDER_REPLICATE)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR).reshape(field.shape)


def _jump_pixels(flow, tear: float) -> np.ndarray:
    """``(H, W)`` bool: both pixels of every 4-neighbour pair whose displacements differ by more than ``tear`` px."""
    bad = np.zeros(flow.shape[:2], bool)
    dy = np.linalg.norm(np.diff(flow, axis=0), axis=-1) > tear
    dx = np.linalg.norm(np.diff(flow, axis=1), axis=-1) > tear
    bad[1:] |= dy
    bad[:-1] |= dy
    bad[:, 1:] |= dx
    bad[:, :-1] |= dx
    return bad


def _repair_tears(flow, known, tear: float, max_rounds: int = 5) -> np.ndarray:
    """Make ``flow (H, W, 2)`` continuous: where neighbours jump by more than ``tear`` px (the
    deformed mesh overlapping itself in the image, so the front surface's map meets the one it
    hides), a band around the jump is solved again as a membrane (:func:`harmonic_fill`) from the
    values around it; the band's radius doubles (2, 4, 8, ... px) while jumps remain. ``known``
    (H, W) bool loses the band's pixels (in place). Returns the (H, W, 2) flow."""
    import cv2

    out = np.asarray(flow, np.float64)
    radius = 2
    for _round in range(max_rounds):
        bad = _jump_pixels(out, tear)
        if not bad.any():
            break
        band = cv2.dilate(bad.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2)) > 0
        out = harmonic_fill(out, ~band, band)
        known &= ~band
        radius *= 2
    return out


def _repair_folds(flow, known, max_rounds: int) -> np.ndarray:
    """The fallback of the module docstring: round by round, blend a Gaussian-smoothed ``flow`` in
    around its remaining folds (sigma 1, 2, 4, ... px); ``known`` (H, W) bool loses the blended pixels
    (in place). Returns the (H, W, 2) float32 flow."""
    import cv2

    from .fields import jacobian_determinant

    out = flow
    sigma = 1.0
    for _round in range(max_rounds):
        bad = jacobian_determinant(out, kind="flow", scheme="min") <= 0
        if not bad.any():
            break
        radius = int(np.ceil(3 * sigma))
        region = cv2.dilate(bad.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2))
        wgt = cv2.GaussianBlur(region.astype(np.float32), (0, 0), sigma)[..., None]
        wgt[wgt < 1e-3] = 0.0
        smooth = _blur(out, sigma)
        out = (1 - wgt) * out + wgt * smooth
        known &= wgt[..., 0] == 0
        sigma *= 2
    return out


def extend_flow(flow, mask, margin: float | None = None, *, trim: int = 2, repair_folds: bool = True,
                max_rounds: int = 8, coarse: int = 128, tear: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Extend ``flow`` from ``mask`` to the whole image, decaying to zero over ``margin`` px.

    Parameters
    ----------
    flow : (H, W, 2) float, pixels
        Displacement; only the values on ``mask`` are used (others may be NaN).
    mask : (H, W) bool
        Where ``flow`` is known (e.g. the valid mask of a backward map).
    margin : float, optional
        Distance (px) from the known pixels at which the extension reaches zero; default
        ``max(0.2 * min(H, W), 2 * max |flow|)`` so that large flows decay gently.
    trim : int
        Pixels eroded from ``mask`` first: the outermost pixels of a silhouette see the surface
        at grazing angles, and their flow is too rough to be a boundary condition.
    repair_folds : bool
        Apply the repairs of the module docstring (tears, then folds); False: the raw membrane
        extension, known values untouched.
    max_rounds : int
        Smoothing rounds of the fallback at most (sigma doubles each round).
    coarse : int
        Size (px) of the coarse grid of the two-level solve; images up to about twice this size
        are solved directly at full resolution.
    tear : float or None, px
        Largest displacement jump allowed between neighbouring pixels: bands around larger jumps
        are re-solved as a membrane before the fold repair (e.g. :data:`TEAR`); None (default):
        off. Only for maps of one camera (an expression change seen in one pose): between two
        poses a jump is usually a true occlusion edge (the nose over the cheek) and must stay.

    Returns
    -------
    flow : (H, W, 2) float32
        The extended flow (``flow_to_map`` gives the full-image backward map).
    kept : (H, W) bool
        Pixels that kept their input values (``mask`` minus trimmed and smoothed ones).
    """
    import cv2

    f = check_array("flow", flow, (None, None, 2), np.float64, finite=False)
    h, w = f.shape[:2]
    known = check_array("mask", mask, (h, w), np.bool_).copy()
    known &= np.isfinite(f).all(-1)
    kernel = np.ones((3, 3), np.uint8)
    if trim > 0:
        known = cv2.erode(known.astype(np.uint8), kernel, iterations=int(trim), borderValue=1).astype(bool)
    if not known.any():
        return np.zeros((h, w, 2), np.float32), known
    values = np.where(known[..., None], f, 0.0)
    if margin is None:
        margin = max(0.2 * min(h, w), 2.0 * float(np.abs(values).max()))
    if not margin > 0:
        raise InputError(f"margin: expected a positive distance in pixels, got {margin}")
    max_rounds = max(0, int(max_rounds)) if repair_folds else 0

    out = _extend(values, known, float(margin), coarse)
    if tear is not None and repair_folds:
        out = _repair_tears(out, known, float(tear))
    out = _repair_folds(out.astype(np.float32), known, max_rounds)
    return out.astype(np.float32), known


def extend_map(backward_map, valid, margin: float | None = None, **kwargs) -> tuple[np.ndarray, np.ndarray]:
    """Full-image backward map from one known on ``valid`` (e.g. :func:`facegeo.flow.backward_map`).

    The displacement ``map - identity`` is extended with :func:`extend_flow` (``kwargs`` go
    there), so the map becomes the identity ``margin`` px away from the valid pixels.

    Returns
    -------
    backward_map : (H, W, 2) float32, finite everywhere
    kept : (H, W) bool, pixels that kept their input coordinates
    """
    from .fields import flow_to_map, map_to_flow

    m = check_array("backward_map", backward_map, (None, None, 2), np.float32, finite=False)
    flow, kept = extend_flow(map_to_flow(m), valid, margin, **kwargs)
    return flow_to_map(flow), kept
