"""Graph-cut crop region for compositing (thesis Sec. 3.2.4, Eqs. 3.16-3.17).

Labels: 1 = take the pixel from the (warped) reference, 0 = keep the (warped) target.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..validate import check_array

__all__ = ["crop_likelihood", "graph_cut_crop", "crop_constraints", "crop_window", "REACH"]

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


def crop_constraints(seeds, reference_valid, landmarks, *, reach: float = REACH, add=None):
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
    allowed = near & (cv2.erode(valid, np.ones((5, 5), np.uint8)) > 0)
    if add is not None:
        allowed |= np.asarray(add, bool) & (valid > 0)
    seeds = seeds & allowed
    if not seeds.any():
        raise InputError("the selected part is not visible in the aligned reference")
    return seeds, allowed


def crop_window(allowed, pad: int = 16) -> tuple[slice, slice]:
    """``(rows, cols)`` slices of the bounding box of ``allowed (H, W)`` bool grown by ``pad`` px (clipped)."""
    h, w = np.shape(allowed)
    ys, xs = np.nonzero(allowed)
    if ys.size == 0:
        raise InputError("allowed: the crop region may go nowhere")
    return np.s_[max(0, ys.min() - pad):min(h, ys.max() + pad + 1), max(0, xs.min() - pad):min(w, xs.max() + pad + 1)]
