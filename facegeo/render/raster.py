"""Raster buffers: which triangle covers each pixel centre, where inside it, and how deep.

Every backend only decides *which* triangle is visible at each pixel centre (the reference by
exact edge functions, GL by rendering triangle ids); barycentric weights and depth are then
computed here, in float64, from the pixel centre and the triangle's image-space vertices. So
wherever two backends agree on the triangle they agree on weights and depth to float32 rounding.
GL snaps vertices to a 1/256 px grid, so its ids can differ from the exact ones at pixel centres
within a few thousandths of a pixel of an edge; those pixels (and background pixels next to the
face) are re-decided with the reference's exact rule (:data:`EDGE_TOLERANCE`), which makes GL
rasters match the reference on all but a handful of pixels (0.01 % at 512 on corpus faces).

Orientation: both orientations are rasterized unless ``cull_back=True``. *Front* means positive
image-space area, ``cross(v1 - v0, v2 - v0) > 0`` with y down: counter-clockwise seen from the
viewer in model space (y up), which is how the face meshes are wound.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import BackendError, ShapeError, UnknownNameError
from ..validate import check_array, check_faces, check_size, check_vertices
from .reference import _setup, reference_triangle_ids

__all__ = ["Raster", "rasterize", "interpolate", "raster_from_ids", "front_triangles", "visible_points", "BACKENDS"]

BACKENDS = ("auto", "egl", "osmesa", "reference")


@dataclass(frozen=True)
class Raster:
    """Per-pixel visibility buffers of a triangle mesh in image space.

    Attributes
    ----------
    triangle : (H, W) int32
        Visible triangle index at each pixel centre, -1 for background.
    bary : (H, W, 3) float32
        Barycentric weights of the triangle's three vertices (sum 1; 0 on background).
    depth : (H, W) float32
        Image-space depth in px (smaller = nearer), ``inf`` on background.
    """

    triangle: np.ndarray
    bary: np.ndarray
    depth: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """``(H, W)`` bool, True where a triangle covers the pixel centre."""
        return self.triangle >= 0

    @property
    def size(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.triangle.shape


def _weights(vertices_image, faces, tri, pix, width, altitude=False, planes=False):
    """Barycentric weights ``w0, w1`` (k,) and depth (k,) of pixels ``pix`` (flat) in triangles ``tri``.

    With ``altitude``, also each pixel's triangle's smallest altitude (px): then
    ``min_k |w_k| * altitude`` is at most the pixel centre's distance to the triangle's edges.
    With ``planes``, last the depth plane of every triangle, ``(zx, zy, z0)`` (m,) each
    (``z = zx x + zy y + z0``; finite nonsense on degenerate triangles).
    """
    # Per triangle, the affine maps (x, y) -> w0, w1 and depth, as 9 rows gathered per pixel:
    # w_k = E_k(x, y) / (2 area) with E_k the edge function of the edge opposite vertex k.
    x0, y0, z0 = (vertices_image[faces[:, 0], c] for c in range(3))
    x1, y1, z1 = (vertices_image[faces[:, 1], c] for c in range(3))
    x2, y2, z2 = (vertices_image[faces[:, 2], c] for c in range(3))
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    inv = 1.0 / np.where(area == 0, 1.0, area)
    a0, b0, c0 = (y1 - y2) * inv, (x2 - x1) * inv, ((y2 - y1) * x1 - (x2 - x1) * y1) * inv
    a1, b1, c1 = (y2 - y0) * inv, (x0 - x2) * inv, ((y0 - y2) * x2 - (x0 - x2) * y2) * inv
    dz0, dz1 = z0 - z2, z1 - z2
    rows = [a0, b0, c0, a1, b1, c1, a0 * dz0 + a1 * dz1, b0 * dz0 + b1 * dz1, z2 + c0 * dz0 + c1 * dz1]
    if altitude:  # altitude_k = 1 / |grad w_k|; grad w2 = -(grad w0 + grad w1)
        grad = np.maximum(np.maximum(np.hypot(a0, b0), np.hypot(a1, b1)), np.hypot(a0 + a1, b0 + b1))
        rows.append(1.0 / np.where(grad == 0, np.inf, grad))
    tab = np.take(np.stack(rows), tri, axis=1)  # (9 or 10, k)
    y, x = np.divmod(pix, width)
    x = x.astype(np.float64)
    y = y.astype(np.float64)
    w0 = tab[0] * x
    w0 += tab[1] * y
    w0 += tab[2]
    w1 = tab[3] * x
    w1 += tab[4] * y
    w1 += tab[5]
    z = tab[6] * x
    z += tab[7] * y
    z += tab[8]
    out = (w0, w1, z, tab[9]) if altitude else (w0, w1, z)
    return out + (tuple(rows[6:9]),) if planes else out


def _assemble(tri, pix, w0, w1, z, patch=None):
    """Raster from per-pixel weights; ``patch = (pix, w0, w1, z)`` overwrites some pixels afterwards."""
    h, w = tri.shape
    bary = np.zeros((h * w, 3), np.float32)
    depth = np.full(h * w, np.inf, np.float32)
    for p, a0, a1, d in ([(pix, w0, w1, z)] + ([patch] if patch is not None else [])):
        bary[p, 0] = a0
        bary[p, 1] = a1
        bary[p, 2] = 1.0 - a0 - a1
        depth[p] = d
    return Raster(tri, bary.reshape(h, w, 3), depth.reshape(h, w))


def raster_from_ids(triangle, vertices_image, faces) -> Raster:
    """Complete a triangle-id buffer with exact barycentrics and interpolated depth.

    Parameters
    ----------
    triangle : (H, W) int
        Triangle index per pixel, -1 for background.
    vertices_image : (n, 3) float64
    faces : (m, 3) int64

    Returns
    -------
    Raster
    """
    vertices_image = check_vertices("vertices_image", vertices_image)
    faces = check_faces("faces", faces, len(vertices_image))
    tri = check_array("triangle", triangle, (None, None), np.int32)
    if tri.size and (tri.min() < -1 or tri.max() >= len(faces)):
        raise ShapeError(f"triangle: ids must lie in [-1, {len(faces)}), got [{tri.min()}, {tri.max()}]")
    flat = tri.ravel()
    pix = np.flatnonzero(flat >= 0)
    return _assemble(tri, pix, *_weights(vertices_image, faces, flat[pix], pix, tri.shape[1]))


# GL snaps vertices to 1/256 px (llvmpipe) after float32 transforms: pixel centres closer than
# this to a triangle edge are re-decided exactly.
EDGE_TOLERANCE = 0.01


NEARER_PLANE = 0.25
"""px: within :data:`RIM` px of the background, a neighbour's triangle extended as a plane this
much in front of a pixel makes it a suspect of :func:`_refine_edges` (a fold of the surface at
its silhouette)."""
RIM = 3


def _refine_edges(ids, v, f, cull_back):
    """Raster of GL ids with pixels near triangle edges re-decided by the exact reference rule.

    Suspects are covered pixels within ``EDGE_TOLERANCE`` px of an edge of their GL triangle (a
    superset: slivers are tested more often), background pixels 4-adjacent to covered ones,
    4-neighbours on two triangles without a common vertex (occlusion edges and seams), and pixels
    near the silhouette (:data:`RIM`) whose 4-neighbour's triangle, extended as a plane, lies
    :data:`NEARER_PLANE` px in front of them (folds): there GL may have missed a nearer triangle whose edge passes within its
    snapping of the centre.
    Each takes the reference's choice among *all* triangles at its centre (top-left rule, nearest
    depth, then smaller index; :func:`front_triangles`), so a suspect pixel is decided exactly as
    the reference decides it. (Choosing among the triangles GL drew in the 3x3 neighbourhood, as
    before, could hand a pixel to a surface tens of px behind the true one when the front-most
    triangle was a sliver no neighbour showed.)
    """
    h, w = ids.shape
    flat = ids.ravel()
    pix = np.flatnonzero(flat >= 0)
    w0, w1, z, alt, (zx, zy, z0) = _weights(v, f, flat[pix], pix, w, altitude=True, planes=True)
    near_edge = np.minimum(np.minimum(np.abs(w0), np.abs(w1)), np.abs(1.0 - w0 - w1)) * alt < EDGE_TOLERANCE
    mask = ids >= 0
    grown = mask.copy()  # 4-neighbour dilation of the mask
    grown[:, 1:] |= mask[:, :-1]
    grown[:, :-1] |= mask[:, 1:]
    grown[1:] |= mask[:-1]
    grown[:-1] |= mask[1:]
    suspect = (grown & ~mask).ravel()
    suspect[pix[near_edge]] = True
    # 4-neighbour pairs on two triangles where GL may have missed a nearer triangle whose edge
    # passes within its snapping of a pixel centre: triangles without a common vertex (an
    # occlusion edge, or a seam such as closed lips; both pixels), and a pixel whose neighbour's
    # triangle, extended as a plane, lies more than NEARER_PLANE px in front of it (a fold).
    zimg = np.full(h * w, np.inf)
    zimg[pix] = z
    zimg = zimg.reshape(h, w)
    sus = suspect.reshape(h, w)
    rim = ~mask   # covered pixels within RIM px of the background: where the surface folds away
    for _ in range(RIM):
        grow = rim.copy()
        grow[:, 1:] |= rim[:, :-1]
        grow[:, :-1] |= rim[:, 1:]
        grow[1:] |= rim[:-1]
        grow[:-1] |= rim[1:]
        rim = grow
    columns = face_columns(f)
    for a, b, (di, dj) in ((ids[:, :-1], ids[:, 1:], (0, 1)), (ids[:-1], ids[1:], (1, 0))):
        pa, pb = np.nonzero((a != b) & (a >= 0) & (b >= 0))
        if not len(pa):
            continue
        qa, qb = pa + di, pb + dj           # the second pixel of each pair
        t1, t2 = ids[pa, pb], ids[qa, qb]
        apart = ~shares_vertex(columns, t1, t2)
        with np.errstate(invalid="ignore", over="ignore"):
            front1 = zx[t2] * pb + zy[t2] * pa + z0[t2] < zimg[pa, pb] - NEARER_PLANE
            front2 = zx[t1] * qb + zy[t1] * qa + z0[t1] < zimg[qa, qb] - NEARER_PLANE
        front1 &= rim[pa, pb]
        front2 &= rim[qa, qb]
        sus[pa[apart | front1], pb[apart | front1]] = True
        sus[qa[apart | front2], qb[apart | front2]] = True
    sp = np.flatnonzero(suspect)
    if not len(sp):
        return _assemble(ids, pix, w0, w1, z)
    si, sj = sp // w, sp % w
    # the exact owner among all triangles at the pixel centre (nearest, then smaller index): the
    # reference's own choice, so a pixel is never handed to a surface hidden behind another
    best, _depth = front_triangles(v, f, sj.astype(np.float64), si.astype(np.float64), cull_back=cull_back)
    best = best.astype(np.int32)
    changed = best != flat[sp]
    if not changed.any():
        return _assemble(ids, pix, w0, w1, z)
    ids = ids.copy()
    cp, ct = sp[changed], best[changed]
    ids.ravel()[cp] = ct
    gone = cp[ct < 0]  # GL covered them, the exact rule does not
    cp, ct = cp[ct >= 0], ct[ct >= 0]
    r = _assemble(ids, pix, w0, w1, z, patch=(cp, *_weights(v, f, ct, cp, w)))
    r.bary.reshape(-1, 3)[gone] = 0.0
    r.depth.ravel()[gone] = np.inf
    return r


def face_columns(faces):
    """The three vertex columns of ``faces`` (m, 3) as contiguous int32 arrays (for :func:`shares_vertex`)."""
    return [np.ascontiguousarray(faces[:, k], np.int32) for k in range(3)]


def shares_vertex(columns, a, b):
    """(k,) bool: triangles ``a`` and ``b`` (k,) int have a vertex in common (a triangle shares with itself).

    ``columns`` is :func:`face_columns` of the faces (9 comparisons of gathered int32 columns;
    several times faster than broadcasting ``faces[a]`` against ``faces[b]``).
    """
    ca = [np.take(c, a) for c in columns]
    out = None
    for c in columns:
        cb = np.take(c, b)
        for x in ca:
            out = (x == cb) if out is None else out | (x == cb)
    return out


_PAIRS = 1 << 21   # (triangle, point) pairs tested at once by front_triangles


def front_triangles(vertices_image, faces, x, y, *, cull_back: bool = False, max_depth=None):
    """The front-most triangle at arbitrary image points, by the reference rasterizer's exact rule.

    Each point ``(x, y)`` (px, any sub-pixel position) is tested against every triangle whose
    bounding box contains it, with the reference's inside test (float64 edge functions, top-left
    rule; :func:`facegeo.render.reference.sample_triangles`); the nearest covering triangle wins,
    equal depths go to the smaller index. At pixel centres this is
    :func:`~facegeo.render.reference.reference_triangle_ids`. Triangles are binned by bounding box
    into cells (1 px for dense points), so a point meets only the few triangles over its cell.

    Parameters
    ----------
    vertices_image : (n, 3) float64, px (x, y, depth; smaller depth = nearer)
    faces : (m, 3) int64
    x, y : (k,) float
        Image positions of the points, px.
    cull_back : bool
        Back-facing (negative image-space area) triangles cover nothing.
    max_depth : (k,) float, optional
        Only triangles nearer than this at the point are looked for (faster where a visibility
        test needs only whether *something* lies in front): a point with none gets -1 and ``inf``.

    Returns
    -------
    triangle : (k,) int64
        Front-most covering triangle, -1 where none covers the point.
    depth : (k,) float64
        Its depth at the point, px; ``inf`` where none.
    """
    v = check_vertices("vertices_image", vertices_image)
    f = check_faces("faces", faces, len(v))
    px = np.asarray(x, np.float64).ravel()
    py = np.asarray(y, np.float64).ravel()
    if px.shape != py.shape:
        raise ShapeError(f"y: expected shape {px.shape} (same as x), got {py.shape}")
    return _front_triangles(v, f, px, py, cull_back, max_depth)


def _front_triangles(v, f, px, py, cull_back=False, max_depth=None):
    """:func:`front_triangles` on validated arrays: ``v`` (n, 3) float64, ``f`` (m, 3) int64, ``px, py`` (k,) float64."""
    k = len(px)
    best_t = np.full(k, -1, np.int64)
    best_z = np.full(k, np.inf)
    fin = np.isfinite(px) & np.isfinite(py)
    if max_depth is not None:
        limit = np.broadcast_to(np.asarray(max_depth, np.float64), (k,))
        fin &= ~np.isnan(limit)
    if not len(f):
        return best_t, best_z
    # bounding boxes (m, 2) as elementwise min / max of the three corners (a reduction over the
    # short middle axis is several times slower)
    bmin, bmax = np.empty((len(f), 2)), np.empty((len(f), 2))
    for c in range(2):
        q = np.take(v[:, c], f)
        np.minimum(np.minimum(q[:, 0], q[:, 1]), q[:, 2], out=bmin[:, c])
        np.maximum(np.maximum(q[:, 0], q[:, 1]), q[:, 2], out=bmax[:, c])
    xlo, xhi, ylo, yhi = v[:, 0].min(), v[:, 0].max(), v[:, 1].min(), v[:, 1].max()  # (a superset)
    fin &= (px >= xlo) & (px <= xhi) & (py >= ylo) & (py <= yhi)
    if not fin.any():
        return best_t, best_z
    qi = np.flatnonzero(fin)
    # cell size: 1 px for dense points (a point meets only the triangles over its pixel), larger
    # for sparse ones (fewer cells per triangle); a cost model of (cells per triangle) + 3 x
    # (point-triangle pairs) at the median bounding-box side
    side = float(np.median((bmax[::16] - bmin[::16]).mean(axis=1)))  # every 16th triangle is enough
    density = len(qi) / ((np.ptp(px[qi]) + 1.0) * (np.ptp(py[qi]) + 1.0))
    cell = min((1, 2, 4, 8, 16), key=lambda c: (side / c + 1) ** 2 + 3 * (side + c) ** 2 * density)
    cx = np.floor(px[qi] / cell).astype(np.int64)
    cy = np.floor(py[qi] / cell).astype(np.int64)
    gx0, gy0 = int(cx.min()), int(cy.min())
    gw, gh = int(cx.max()) - gx0 + 1, int(cy.max()) - gy0 + 1
    pcell = (cy - gy0) * gw + (cx - gx0)
    order = np.argsort(pcell, kind="stable")
    pcount = np.bincount(pcell, minlength=gw * gh)
    pstart = np.cumsum(pcount) - pcount
    # triangles -> the cells their bounding boxes touch
    lo = np.floor(bmin / cell).astype(np.int64) - (gx0, gy0)
    hi = np.floor(bmax / cell).astype(np.int64) - (gx0, gy0)
    np.maximum(lo, 0, out=lo)
    np.minimum(hi, (gw - 1, gh - 1), out=hi)
    # only triangles whose bounding box meets the grid and holds a point (an integral image of the
    # point counts; the empty ranges of the others clipped into it, their sums unused)
    integral = np.zeros((gh + 1, gw + 1), np.int64)
    integral[1:, 1:] = pcount.reshape(gh, gw).cumsum(0).cumsum(1)
    l0 = np.minimum(lo, (gw, gh))
    h1 = np.maximum(hi, -1) + 1
    held = ((hi[:, 0] >= lo[:, 0]) & (hi[:, 1] >= lo[:, 1])
            & ((integral[h1[:, 1], h1[:, 0]] - integral[l0[:, 1], h1[:, 0]]
                - integral[h1[:, 1], l0[:, 0]] + integral[l0[:, 1], l0[:, 0]]) > 0))
    tris = np.flatnonzero(held)
    lo, hi = lo[tris], hi[tris]
    pt = v[f[tris]]
    e0, e1 = pt[:, 1, :2] - pt[:, 0, :2], pt[:, 2, :2] - pt[:, 0, :2]
    area = e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]
    keep = (area > 0) if cull_back else (area != 0)
    if not keep.all():
        tris, lo, hi, pt = tris[keep], lo[keep], hi[keep], pt[keep]
    if not len(tris):
        return best_t, best_z
    nx, ny = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    ca, cb, cc, owned, zx, zy, z0 = _setup(pt)
    zmin = np.minimum(np.minimum(pt[:, 0, 2], pt[:, 1, 2]), pt[:, 2, 2])
    coef = np.ascontiguousarray(np.stack([ca, cb, cc], axis=1).transpose(2, 1, 0).reshape(9, -1))  # edge e: 3e..3e+2
    owned = np.ascontiguousarray(owned.T)
    ncell = nx * ny
    # points per triangle: the sum of the point counts of its cells (batches bound the pairs)
    ends = np.cumsum(ncell)
    found = []
    b0 = 0
    while b0 < len(tris):
        b1 = max(b0 + 1, int(np.searchsorted(ends, (ends[b0 - 1] if b0 else 0) + _PAIRS // 2, side="right")))
        cnt = ncell[b0:b1]
        g = np.repeat(np.arange(b0, b1), cnt)        # local triangle of each (triangle, cell) entry
        j = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        cid = (lo[g, 1] + j // nx[g]) * gw + lo[g, 0] + j % nx[g]
        n = pcount[cid]
        g, cid, n = g[n > 0], cid[n > 0], n[n > 0]
        b0 = b1
        if not len(g):
            continue
        g = np.repeat(g, n)
        j = np.arange(len(g)) - np.repeat(np.cumsum(n) - n, n)
        q = order[np.repeat(pstart[cid], n) + j]      # index into qi
        if max_depth is not None:   # a triangle wholly behind the point cannot be in front of it
            near = np.take(zmin, g) < limit[qi[q]]
            g, q = g[near], q[near]
        qx, qy = px[qi[q]], py[qi[q]]
        ok = None
        for e in range(3):
            fe = np.take(coef[3 * e], g)
            fe *= qx
            fe += np.take(coef[3 * e + 1], g) * qy
            fe += np.take(coef[3 * e + 2], g)
            inside = (fe > 0) | ((fe == 0) & np.take(owned[e], g))
            ok = inside if ok is None else ok & inside
        g, q = g[ok], q[ok]
        z = np.take(zx, g) * qx[ok] + np.take(zy, g) * qy[ok] + np.take(z0, g)
        if max_depth is not None:
            near = z < limit[qi[q]]
            g, q, z = g[near], q[near], z[near]
        found.append((qi[q], z, tris[g]))
    if found:
        dest, z, t = (np.concatenate(c) for c in zip(*found))
        np.minimum.at(best_z, dest, z)
        win = z == best_z[dest]
        big = np.iinfo(np.int64).max
        best_t[:] = big
        np.minimum.at(best_t, dest[win], t[win])
        best_t[best_t == big] = -1
    return best_t, best_z



def visible_points(image_vertices, faces, points, size, *, margin: float = 1e-2) -> np.ndarray:
    """Exact visibility of surface points ``(p, 3)`` (image x, y, depth px) in a mesh's view.

    A point is visible when it lies inside the image and no triangle covers its exact sub-pixel
    position (the reference rasterizer's inside test, :func:`front_triangles`)
    nearer than the point's own depth minus ``margin`` px. Unlike the plane of the triangle at the
    nearest pixel centre, this does not depend on which triangle happens to be seen there, so
    steep surfaces and silhouettes need no depth slack.

    Parameters
    ----------
    image_vertices : (n, 3) float64, px; faces : (m, 3) int64
    points : (p, 3) float, px
    size : (H, W) of the image
    margin : float, px
        Depth difference below which a covering triangle counts as the point's own surface (the
        rounding of points evaluated in float32, as the backward map's are).

    Returns
    -------
    (p,) bool
    """
    v = check_vertices("image_vertices", image_vertices)
    f = check_faces("faces", faces, len(v))
    pts = check_vertices("points", points)
    return _visible_points(v, f, pts, check_size("size", size), margin)


def _visible_points(v, f, pts, size, margin):
    """:func:`visible_points` on validated arrays (``size`` = (H, W))."""
    h, w = size
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    vis = (x > -0.5) & (x < w - 0.5) & (y > -0.5) & (y < h - 0.5)
    idx = np.flatnonzero(vis)
    front, _depth = _front_triangles(v, f, x[idx], y[idx], max_depth=z[idx] - margin)
    vis[idx[front >= 0]] = False
    return vis


_warned_fallback = False


def rasterize(vertices_image, faces, size, *, backend: str = "auto", cull_back: bool = False,
              exact_edges: bool = True) -> Raster:
    """Rasterize an image-space triangle mesh at pixel centres with a depth test.

    Parameters
    ----------
    vertices_image : (n, 3) float
        Image-space vertices: x, y in pixels (pixel ``(i, j)``'s centre is ``(x=j, y=i)``), depth
        in px (smaller = nearer), e.g. ``WeakPerspective.project(vertices)``.
    faces : (m, 3) int
    size : int or (height, width)
    backend : {"auto", "egl", "osmesa", "reference"}
        ``"reference"`` is the exact numpy rasterizer; ``"egl"`` / ``"osmesa"`` render triangle ids
        offscreen (see :mod:`facegeo.render.gl`). ``"auto"`` uses ``$FACEGEO_GL_BACKEND`` if set
        (it may say ``reference``), else a working GL backend, else the reference (with a warning).
    cull_back : bool
        Drop back-facing triangles (negative image-space area, see the module docstring).
    exact_edges : bool
        GL backends: re-decide pixels near triangle edges by the exact reference rule (see the
        module docstring). ``False`` keeps GL's ids as rendered (faster; they differ from the
        reference on ~0.05-0.15 % of covered pixels, all within GL's sub-pixel snapping of an
        edge). The reference is always exact.

    Returns
    -------
    Raster

    Raises
    ------
    ShapeError
        Bad shapes, out-of-range indices, non-finite vertices, bad size.
    UnknownNameError
        Unknown backend name.
    BackendError
        An explicitly requested GL backend cannot be used.

    Examples
    --------
    >>> import numpy as np
    >>> from facegeo.render import rasterize
    >>> triangle = np.array([[10.0, 10.0, 0.0], [100.0, 10.0, 0.0], [10.0, 100.0, 0.0]])
    >>> r = rasterize(triangle, np.array([[0, 1, 2]]), (128, 128), backend="reference")
    >>> r.size, int(r.triangle[20, 20]), int(r.triangle[120, 120])
    ((128, 128), 0, -1)
    >>> bool(np.allclose(r.bary[r.mask].sum(axis=1), 1.0))
    True
    """
    v = check_vertices("vertices_image", vertices_image)
    f = check_faces("faces", faces, len(v))
    h, w = check_size("size", size)
    ids, exact = id_buffer(v, f, (h, w), backend=backend, cull_back=cull_back)
    if exact:
        return raster_from_ids(ids, v, f)
    return _refine_edges(ids, v, f, cull_back) if exact_edges else raster_from_ids(ids, v, f)


def id_buffer(vertices_image, faces, size, *, backend: str = "auto", cull_back: bool = False):
    """The triangle-id buffer alone, as :func:`rasterize` chooses its backend (no barycentrics, no edge fix-up).

    Returns
    -------
    ids : (H, W) int32
        Triangle at each pixel centre, -1 for background.
    exact : bool
        True where the reference rasterizer made them; False for GL ids (which may differ from
        the reference within GL's sub-pixel snapping of an edge, see :data:`EDGE_TOLERANCE`).
    """
    global _warned_fallback
    v = check_vertices("vertices_image", vertices_image)
    f = check_faces("faces", faces, len(v))
    h, w = check_size("size", size)
    if backend not in BACKENDS:
        raise UnknownNameError(f"unknown raster backend {backend!r}; known: {', '.join(BACKENDS)}")
    if backend == "auto" and os.environ.get("FACEGEO_GL_BACKEND", "").strip().lower() == "reference":
        backend = "reference"
    if backend != "reference":
        from . import gl

        try:
            return gl.triangle_ids(v, f, (h, w), backend=backend, cull_back=cull_back), False
        except BackendError as exc:
            if backend != "auto":
                raise
            if not _warned_fallback:
                warnings.warn(f"no GL backend, using the reference rasterizer: {exc}", RuntimeWarning, stacklevel=3)
                _warned_fallback = True
    return reference_triangle_ids(v, f, h, w, cull_back=cull_back), True


def interpolate(raster: Raster, faces, attributes) -> np.ndarray:
    """Interpolate per-vertex attributes through a raster's barycentric weights.

    Parameters
    ----------
    raster : Raster
    faces : (m, 3) int
        The face array the raster was made from.
    attributes : (n,) or (n, k) float
        Per-vertex values: positions, displacements, colours, normals...

    Returns
    -------
    (H, W) or (H, W, k) float64
        Interpolated values, 0 outside the mask.
    """
    a = np.asarray(attributes)
    scalar = a.ndim == 1
    a = check_array("attributes", a[:, None] if scalar else a, (None, None), np.float64)
    f = check_faces("faces", faces, len(a))
    tri = raster.triangle
    h, w = tri.shape
    if tri.size and tri.max() >= len(f):
        raise ShapeError(f"faces: raster references triangle {int(tri.max())} but faces has {len(f)} rows")
    flat = tri.ravel()
    pix = np.flatnonzero(flat >= 0)
    bary = raster.bary.reshape(-1, 3)
    b = [bary[pix, k].astype(np.float64) for k in range(3)]
    vid = f[flat[pix]]
    vid = [vid[:, k] for k in range(3)]
    out = np.zeros((h * w, a.shape[1]))
    for c in range(a.shape[1]):
        col = a[:, c]
        out[pix, c] = b[0] * col[vid[0]] + b[1] * col[vid[1]] + b[2] * col[vid[2]]
    out = out.reshape(h, w, a.shape[1])
    return out[..., 0] if scalar else out
