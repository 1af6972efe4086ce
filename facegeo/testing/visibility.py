"""An independent exact visibility truth for backward maps (issue 14, item 9).

:func:`visibility_truth` decides, for every destination pixel, what a backward map should say,
with code that shares nothing with :func:`facegeo.flow.backward_map` but the reference
rasterizer's exact inside test (:func:`facegeo.render.reference.sample_triangles`, the
definition of "covers"):

- the destination triangle at each pixel centre from
  :func:`facegeo.render.reference.reference_triangle_ids`;
- the source position in float64 from barycentric weights computed here;
- visibility by a ray along the depth axis at that exact sub-pixel position, tested against every
  triangle whose bounding circle contains it (a k-d tree over the points, not the 1 px bins of
  :func:`facegeo.render.raster.front_triangles`): hidden if any covers it more than ``margin``
  px nearer;
- valid = covered, unflipped between the views, inside the source image, not hidden.

:func:`compare_maps` scores a map and its validity against it: the disagreement of validity over
the face pixels (with and without the 1 px silhouette band of the destination) and the largest
map difference on pixels valid in both.
"""

from __future__ import annotations

import numpy as np

__all__ = ["VisibilityTruth", "visibility_truth", "compare_maps", "silhouette_band"]

MARGIN = 1e-2
"""px: a covering triangle nearer than the point by less than this is the point's own surface."""


class VisibilityTruth:
    """The truth of one view pair: ``map`` (H, W, 2) float64 source position, ``valid``,
    ``covered`` and ``band`` (H, W) bool (``band``: covered pixels with background among their
    8 neighbours in the destination)."""

    def __init__(self, map_, valid, covered, band):
        self.map, self.valid, self.covered, self.band = map_, valid, covered, band


def silhouette_band(covered: np.ndarray) -> np.ndarray:
    """(H, W) bool: covered pixels with an uncovered pixel (or the image edge) among their 8 neighbours."""
    pad = np.pad(covered, 1, constant_values=False)
    h, w = covered.shape
    inner = np.ones_like(covered)
    for di in range(3):
        for dj in range(3):
            inner &= pad[di:di + h, dj:dj + w]
    return covered & ~inner


def _hidden(src, faces, x, y, z, margin):
    """(k,) bool: some triangle of ``src`` covers ``(x, y)`` nearer than ``z - margin``."""
    from scipy.spatial import cKDTree

    from ..render.reference import sample_triangles

    hidden = np.zeros(len(x), bool)
    if not len(x):
        return hidden
    tree = cKDTree(np.c_[x, y])
    tri = src[faces][:, :, :2]
    lo, hi = tri.min(1), tri.max(1)
    centre = (lo + hi) / 2
    radius = np.hypot(*(hi - lo).T) / 2 + 1e-9
    for s0 in range(0, len(faces), 2048):
        s1 = min(len(faces), s0 + 2048)
        hits = tree.query_ball_point(centre[s0:s1], radius[s0:s1], return_sorted=False)
        counts = np.fromiter((len(h) for h in hits), np.int64, len(hits))
        if not counts.sum():
            continue
        pts = np.concatenate([np.asarray(h, np.int64) for h in hits if len(h)])
        cand = np.repeat(np.arange(s0, s1), counts)
        inside, depth = sample_triangles(src, faces, cand, x[pts], y[pts])
        front = inside & (depth < z[pts] - margin)
        hidden[pts[front]] = True
    return hidden


def visibility_truth(src_image_vertices, dst_image_vertices, faces, size, *, margin: float = MARGIN) -> VisibilityTruth:
    """The exact backward map and validity of one view pair (module docstring).

    Parameters
    ----------
    src_image_vertices, dst_image_vertices : (n, 3) float64, px (x, y, depth)
    faces : (m, 3) int64
    size : (H, W)
    margin : float, px
    """
    from ..render.reference import reference_triangle_ids

    s = np.asarray(src_image_vertices, np.float64)
    d = np.asarray(dst_image_vertices, np.float64)
    f = np.asarray(faces, np.int64)
    h, w = size
    ids = reference_triangle_ids(d, f, h, w)
    covered = ids >= 0
    yy, xx = np.nonzero(covered)
    t = ids[yy, xx]
    a, b, c = (d[f[t, k], :2] for k in range(3))
    area_d = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    wb = ((xx - a[:, 0]) * (c[:, 1] - a[:, 1]) - (yy - a[:, 1]) * (c[:, 0] - a[:, 0])) / area_d
    wc = ((b[:, 0] - a[:, 0]) * (yy - a[:, 1]) - (b[:, 1] - a[:, 1]) * (xx - a[:, 0])) / area_d
    sa, sb, sc = (s[f[t, k]] for k in range(3))
    p = sa + wb[:, None] * (sb - sa) + wc[:, None] * (sc - sa)
    area_s = ((sb[:, 0] - sa[:, 0]) * (sc[:, 1] - sa[:, 1]) - (sb[:, 1] - sa[:, 1]) * (sc[:, 0] - sa[:, 0]))
    ok = (np.sign(area_s) == np.sign(area_d)) & (p[:, 0] > -0.5) & (p[:, 0] < w - 0.5) & \
         (p[:, 1] > -0.5) & (p[:, 1] < h - 0.5)
    idx = np.flatnonzero(ok)
    ok[idx[_hidden(s, f, p[idx, 0], p[idx, 1], p[idx, 2], margin)]] = False
    out = np.full((h, w, 2), np.nan)
    out[yy, xx] = p[:, :2]
    valid = np.zeros((h, w), bool)
    valid[yy, xx] = ok
    return VisibilityTruth(out, valid, covered, silhouette_band(covered))


def compare_maps(truth: VisibilityTruth, bmap, valid) -> dict:
    """Scores of a backward map ``(H, W, 2)`` and its ``valid`` ``(H, W)`` against ``truth``.

    Returns
    -------
    dict
        ``disagree`` / ``disagree_all``: fraction of face pixels (covered in the truth, outside
        the silhouette band / all of them) where validity differs; ``hidden_wrongly`` /
        ``visible_wrongly``: the two kinds (band excluded), as fractions; ``map_max``: largest
        ``|map - truth|`` (px, max over x and y) over pixels valid in both; ``face_px``.
    """
    valid = np.asarray(valid, bool)
    core = truth.covered & ~truth.band
    n = max(int(core.sum()), 1)
    both = valid & truth.valid
    diff = np.abs(np.asarray(bmap, np.float64) - truth.map).max(-1)
    return {
        "face_px": int(core.sum()),
        "disagree": float((valid != truth.valid)[core].sum() / n),
        "disagree_all": float((valid != truth.valid)[truth.covered].sum() / max(int(truth.covered.sum()), 1)),
        "hidden_wrongly": float((truth.valid & ~valid)[core].sum() / n),
        "visible_wrongly": float((valid & ~truth.valid)[core].sum() / n),
        "map_max": float(diff[both].max(initial=0.0)),
    }
