"""Graph-cut crop region for compositing (thesis Sec. 3.2.4, Eqs. 3.16-3.17).

Labels: 1 = take the pixel from the (warped) reference, 0 = keep the (warped) target.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..validate import check_array

__all__ = ["crop_likelihood", "graph_cut_crop", "crop_constraints", "crop_window", "face_support", "fill_invalid",
           "REACH", "SKIN_DISTANCE"]

_HARD = 1e9

REACH = 0.6
"""How far the crop region may extend from the selection, in inter-ocular distances."""


def _float_image(name: str, image) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[..., None]
    a = check_array(name, a, (None, None, None), np.float64)
    return a / 255.0 if np.asarray(image).dtype == np.uint8 else a


def _gradients(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward differences ``(H, W, C)`` along x and y (0 at the far border)."""
    gx = np.zeros_like(image)
    gy = np.zeros_like(image)
    gx[:, :-1] = image[:, 1:] - image[:, :-1]
    gy[:-1] = image[1:] - image[:-1]
    return gx, gy


def crop_likelihood(seeds, source, *, alpha: float = 0.5, sigma_d: float = 15.0,
                    sigma_s: float = 0.05) -> np.ndarray:
    """Eq. 3.16: ``C(p) = a exp(-D_s(p)/sigma_d) + (1-a)(1 - exp(-|grad S(p)|/sigma_s))``.

    Parameters
    ----------
    seeds : (H, W) bool
        Pixels the user selected (a click, or a part's landmark polygon).
    source : (H, W) or (H, W, C) image, uint8 or float in [0, 1]
        The image whose gradient magnitude draws the region (the warped reference).
    sigma_d : float, pixels
    sigma_s : float, intensity units per pixel (images scaled to [0, 1])

    Returns
    -------
    (H, W) float64 in [0, 1]
    """
    import cv2

    src = _float_image("source", source)
    seeds = np.asarray(seeds, dtype=bool)
    if seeds.shape != src.shape[:2]:
        raise InputError(f"seeds: expected shape {src.shape[:2]}, got {seeds.shape}")
    if not seeds.any():
        raise InputError("seeds: no pixel selected")
    dist = cv2.distanceTransform((~seeds).astype(np.uint8), cv2.DIST_L2, 5)
    gx, gy = _gradients(src)
    grad = np.sqrt((gx ** 2 + gy ** 2).sum(axis=2))
    return alpha * np.exp(-dist / sigma_d) + (1 - alpha) * (1 - np.exp(-grad / sigma_s))


def graph_cut_crop(target, reference, seeds, *, alpha: float = 0.5, sigma_d: float = 15.0,
                   sigma_s: float = 0.05, smoothness: float = 2.0, compactness: float = 0.02,
                   allowed=None, add=None, remove=None) -> np.ndarray:
    """Crop region: minimum cut of Eq. 3.16's data term plus Eq. 3.17's "match gradient" term.

    The pairwise cost between 4-neighbours p, q with different labels is
    ``smoothness * (|grad T(p) - grad R(p)| + |grad T(q) - grad R(q)|) + compactness``, so the
    seam runs where the two warped images agree.

    Parameters
    ----------
    target, reference : (H, W, C) images (uint8, or float in [0, 1]), already aligned
    seeds : (H, W) bool, forced into the region
    allowed : (H, W) bool, optional; pixels outside it are forced out (e.g. where the warped
        reference is valid). The image border is always out.
    add, remove : (H, W) bool, optional; user corrections (strokes) forced in / out.

    Returns
    -------
    (H, W) bool crop region (True = from the reference): the connected parts of the minimum cut
    that contain forced-in pixels.
    """
    import maxflow

    t = _float_image("target", target)
    r = _float_image("reference", reference)
    if t.shape != r.shape:
        raise InputError(f"target and reference differ in shape: {t.shape} vs {r.shape}")
    h, w = t.shape[:2]
    seeds = np.asarray(seeds, dtype=bool)
    c = crop_likelihood(seeds, r, alpha=alpha, sigma_d=sigma_d, sigma_s=sigma_s)
    tgx, tgy = _gradients(t)
    rgx, rgy = _gradients(r)
    mismatch = np.sqrt(((tgx - rgx) ** 2 + (tgy - rgy) ** 2).sum(axis=2))

    # Forced labels: out = image border, outside ``allowed``, ``remove`` strokes; in = seeds and
    # ``add`` strokes, unless forced out.
    force_out = np.zeros((h, w), bool)
    force_out[[0, -1], :] = True
    force_out[:, [0, -1]] = True
    force_in = seeds.copy()
    for name, m in (("allowed", allowed), ("add", add), ("remove", remove)):
        if m is None:
            continue
        m = np.asarray(m, dtype=bool)
        if m.shape != (h, w):
            raise InputError(f"{name}: expected shape {(h, w)}, got {m.shape}")
        if name == "add":
            force_in |= m
        else:
            force_out |= ~m if name == "allowed" else m
    force_in &= ~force_out
    if not force_in.any():
        raise InputError("no selected pixel is left inside the allowed region")
    cost_in, cost_out = 1.0 - c, c.copy()
    cost_out[force_in] = _HARD
    cost_in[force_out] = _HARD

    g = maxflow.Graph[float]()
    ids = g.add_grid_nodes((h, w))
    right = np.zeros((h, w))
    right[:, :-1] = smoothness * (mismatch[:, :-1] + mismatch[:, 1:]) + compactness
    down = np.zeros((h, w))
    down[:-1] = smoothness * (mismatch[:-1] + mismatch[1:]) + compactness
    g.add_grid_edges(ids, right, np.array([[0, 0, 0], [0, 0, 1], [0, 0, 0]]), symmetric=True)
    g.add_grid_edges(ids, down, np.array([[0, 0, 0], [0, 0, 0], [0, 1, 0]]), symmetric=True)
    # source side = inside: cutting the source edge (cost_out) puts the pixel outside.
    g.add_grid_tedges(ids, cost_out, cost_in)
    g.maxflow()
    region = ~g.get_grid_segments(ids)
    # keep only the parts grown from the selection (drop islands that merely match the data term)
    import cv2

    n, labels = cv2.connectedComponents(region.astype(np.uint8), connectivity=4)
    keep = np.unique(labels[force_in & region])
    return np.isin(labels, keep[keep > 0])


def crop_constraints(seeds, reference_valid, landmarks, *, reach: float = REACH, add=None, face=None):
    """Where the crop region may go: near the selection and on the valid part of the aligned reference.

    Parameters
    ----------
    seeds : (H, W) bool
        The selection (:func:`facegeo.landmarks.parts.selection_mask`).
    reference_valid : (H, W) bool
        Where the aligned reference is defined. Occlusion slivers (surface hidden in the
        reference view) leave small holes in it; they are closed (a square of 0.08 x the
        inter-ocular distance) so the seam does not run through the part, and the region keeps
        2 px off the outline.
    landmarks : (68, 2) float, px
        The target's landmarks in the expression of the result (for the inter-ocular distance).
    reach : float
        The region ends at most ``reach`` x the inter-ocular distance from the selection.
    add : (H, W) bool, optional
        User strokes forced in: they may reach beyond that limit (still on the valid reference).
    face : (H, W) bool, optional
        Where both photos show face (:func:`face_support` of the target, and of the reference
        carried into the target's frame): applied after the closing, with the same 2 px margin, so
        the region never takes background that the fitted silhouette wrongly counts as face.

    Returns
    -------
    seeds : (H, W) bool, the selection inside ``allowed``
    allowed : (H, W) bool
    """
    import cv2

    lm = check_array("landmarks", landmarks, (68, 2))
    seeds = np.asarray(seeds, bool)
    iod = float(np.linalg.norm(lm[36] - lm[45]))
    reach_px = max(2, int(round(reach * iod)))
    near = cv2.distanceTransform((~seeds).astype(np.uint8), cv2.DIST_L2, 3) <= reach_px
    k = max(3, int(round(0.08 * iod)) | 1)
    valid = cv2.morphologyEx(np.asarray(reference_valid).astype(np.uint8), cv2.MORPH_CLOSE, np.ones((k, k), np.uint8))
    if face is not None:
        valid = valid & np.asarray(face, np.uint8)
    allowed = near & (cv2.erode(valid, np.ones((5, 5), np.uint8)) > 0)
    if add is not None:
        allowed |= np.asarray(add, bool) & (valid > 0)
    seeds = seeds & allowed
    if not seeds.any():
        raise InputError("the selected part is not visible in the aligned reference")
    return seeds, allowed


SKIN_DISTANCE = 4.0
"""Colour distance (robust standard deviations, YCrCb) within which a pixel counts as skin (:func:`face_support`)."""


def face_support(image, landmarks, *, reach: float = 0.3, distance: float = SKIN_DISTANCE) -> np.ndarray:
    """``(H, W)`` bool: where ``image`` shows the face, judged from the image itself.

    The core of the face counts whatever its colour (lips, teeth, eyes, brows, shadows): the
    convex hull of landmarks 17-67 and the eye and mouth outlines grown by 2 px. Elsewhere, up
    to ``reach`` inter-ocular distances beyond the hull of all 68 landmarks, only pixels whose
    colour fits a skin model of this photo count: the median
    and a robust covariance (median absolute deviations, correlation of the central samples) of
    the YCrCb colour over the inner face (the core minus the features), pixels within
    ``distance`` robust standard deviations (Mahalanobis). The jaw contour of a turned head can
    lie beyond the real cheek, so the band between the core and the contour must pass the colour
    test too. Only skin connected to the core is kept (a skin-coloured patch of background is not),
    and holes in it (moles, specks) are filled.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    landmarks : (68, 2) float, px, on ``image``
    reach : float, inter-ocular distances
    distance : float, robust standard deviations
    """
    import cv2

    img = check_array("image", image, (None, None, 3), np.uint8)
    lm = check_array("landmarks", landmarks, (68, 2))
    h, w = img.shape[:2]
    iod = max(float(np.linalg.norm(lm[36] - lm[45])), 1.0)
    # convex hulls filled directly (imageops sits beside landmarks, not above: no parts.hull_mask)
    hull_of = lambda pts: cv2.fillConvexPoly(np.zeros((h, w), np.uint8),
                                             cv2.convexHull(np.round(pts).astype(np.int32)), 1)
    hull = hull_of(lm) > 0
    features = np.zeros((h, w), bool)
    for pts in (lm[36:42], lm[42:48], lm[48:60]):
        features |= cv2.dilate(hull_of(pts), _disk(2)) > 0
    core = (hull_of(lm[17:]) > 0) | features
    inner = ~_within(~core, 0.1 * iod)
    inner &= ~_within(features, 0.1 * iod)
    ycc = cv2.cvtColor(img, cv2.COLOR_RGB2YCrCb).astype(np.float64)
    samples = ycc[inner] if inner.sum() >= 20 else ycc[core]
    if samples.shape[0] < 3:
        return core
    med = np.median(samples, axis=0)
    dev = samples - med
    # robust covariance: the correlation of the central samples, scaled by 1.4826 MAD per channel
    scale = np.maximum(1.4826 * np.median(np.abs(dev), axis=0), 2.0)
    z = dev / scale
    central = (np.abs(z) < 2.5).all(1)
    corr = np.corrcoef(z[central].T) if central.sum() > 10 else np.eye(3)
    corr = np.nan_to_num(corr) + 1e-3 * np.eye(3)
    zi = (ycc - med) / scale
    d2 = np.einsum("...i,ij,...j->...", zi, np.linalg.inv(corr), zi)
    near = _within(hull, reach * iod)
    skin = (d2 <= distance ** 2) & near
    skin = cv2.morphologyEx(skin.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
    support = (skin | core).astype(np.uint8)
    n, labels = cv2.connectedComponents(support, connectivity=4)
    keep = np.unique(labels[core])
    support = np.isin(labels, keep[keep > 0])
    # holes (moles, specks, shadowed pores the colour test refused) belong to the face
    n, labels = cv2.connectedComponents((~support).astype(np.uint8), connectivity=8)
    edge = np.unique(np.r_[labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    return support | ~np.isin(labels, edge)


def _within(mask: np.ndarray, radius: float) -> np.ndarray:
    """``(H, W)`` bool: pixels within ``radius`` px (Euclidean, at least 1) of a True pixel of ``mask``.

    The dilation by a disk, through a distance transform: its cost does not grow with the radius
    (a large elliptic kernel in ``cv2.dilate`` took seconds at 1024 px).
    """
    import cv2

    if not mask.any():
        return np.zeros_like(mask, dtype=bool)
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist <= max(1.0, float(radius))


def _disk(radius: float) -> np.ndarray:
    """Elliptic structuring element of ``radius`` px (at least 1)."""
    import cv2

    r = max(1, int(round(radius)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def fill_invalid(image, valid, where) -> np.ndarray:
    """``image (H, W, 3)`` uint8 with its invalid pixels inside ``where`` inpainted (OpenCV Telea, 3 px).

    ``valid``, ``where`` : (H, W) bool. Pixels that are invalid and outside ``where`` are left as they are.
    """
    import cv2

    img = check_array("image", image, (None, None, 3), np.uint8)
    holes = ~np.asarray(valid, bool) & np.asarray(where, bool)
    if not holes.any():
        return img
    return cv2.inpaint(np.ascontiguousarray(img), holes.astype(np.uint8), 3, cv2.INPAINT_TELEA)


def crop_window(allowed, pad: int = 16) -> tuple[slice, slice]:
    """``(rows, cols)`` slices of the bounding box of ``allowed (H, W)`` bool grown by ``pad`` px (clipped)."""
    h, w = np.shape(allowed)
    ys, xs = np.nonzero(allowed)
    if ys.size == 0:
        raise InputError("allowed: the crop region may go nowhere")
    return np.s_[max(0, ys.min() - pad):min(h, ys.max() + pad + 1), max(0, xs.min() - pad):min(w, xs.max() + pad + 1)]
