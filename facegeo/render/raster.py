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
from .reference import reference_triangle_ids, sample_triangles

__all__ = ["Raster", "rasterize", "interpolate", "raster_from_ids", "BACKENDS"]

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


def _weights(vertices_image, faces, tri, pix, width, altitude=False):
    """Barycentric weights ``w0, w1`` (k,) and depth (k,) of pixels ``pix`` (flat) in triangles ``tri``.

    With ``altitude``, also each pixel's triangle's smallest altitude (px): then
    ``min_k |w_k| * altitude`` is at most the pixel centre's distance to the triangle's edges.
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
    return (w0, w1, z, tab[9]) if altitude else (w0, w1, z)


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


def _refine_edges(ids, v, f, cull_back):
    """Raster of GL ids with pixels near triangle edges re-decided by the exact reference rule.

    Suspects are covered pixels within ``EDGE_TOLERANCE`` px of an edge of their GL triangle (a
    superset: slivers are tested more often) and background pixels 4-adjacent to covered ones.
    Each takes the reference's choice among the triangles GL found in its 3x3 neighbourhood
    (top-left rule, nearest depth, then smaller index), or keeps GL's triangle if none of them
    contains it.
    """
    h, w = ids.shape
    flat = ids.ravel()
    pix = np.flatnonzero(flat >= 0)
    w0, w1, z, alt = _weights(v, f, flat[pix], pix, w, altitude=True)
    near_edge = np.minimum(np.minimum(np.abs(w0), np.abs(w1)), np.abs(1.0 - w0 - w1)) * alt < EDGE_TOLERANCE
    mask = ids >= 0
    grown = mask.copy()  # 4-neighbour dilation of the mask
    grown[:, 1:] |= mask[:, :-1]
    grown[:, :-1] |= mask[:, 1:]
    grown[1:] |= mask[:-1]
    grown[:-1] |= mask[1:]
    suspect = (grown & ~mask).ravel()
    suspect[pix[near_edge]] = True
    sp = np.flatnonzero(suspect)
    if not len(sp):
        return _assemble(ids, pix, w0, w1, z)
    si, sj = sp // w, sp % w
    pad = np.full((h + 2, w + 2), -1, np.int32)
    pad[1:-1, 1:-1] = ids
    cand = np.stack([pad[si + di, sj + dj] for di in range(3) for dj in range(3)], axis=1)  # (s, 9)
    cand.sort(axis=1)  # drop repeated candidates (most neighbours share a triangle)
    cand[:, 1:][cand[:, 1:] == cand[:, :-1]] = -1
    _, depth = sample_triangles(v, f, cand.ravel().astype(np.int64), np.repeat(sj, 9).astype(np.float64),
                                np.repeat(si, 9).astype(np.float64), cull_back)
    depth = depth.reshape(-1, 9)
    zmin = depth.min(axis=1)
    best = np.where(depth == zmin[:, None], cand, np.iinfo(np.int32).max).min(axis=1)
    # No candidate contains the centre: keep GL's answer (the exact owner is not among the
    # neighbours, e.g. a sliver hidden behind GL's triangle), so refinement never opens holes.
    best = np.where(np.isinf(zmin), flat[sp], best).astype(np.int32)
    changed = best != flat[sp]
    if not changed.any():
        return _assemble(ids, pix, w0, w1, z)
    # Changed pixels get a triangle (best is -1 only where GL had background and still has).
    ids = ids.copy()
    cp, ct = sp[changed], best[changed]
    ids.ravel()[cp] = ct
    return _assemble(ids, pix, w0, w1, z, patch=(cp, *_weights(v, f, ct, cp, w)))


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
            ids = gl.triangle_ids(v, f, (h, w), backend=backend, cull_back=cull_back)
        except BackendError as exc:
            if backend != "auto":
                raise
            if not _warned_fallback:
                warnings.warn(f"no GL backend, using the reference rasterizer: {exc}", RuntimeWarning, stacklevel=2)
                _warned_fallback = True
            backend = "reference"
    if backend == "reference":
        return raster_from_ids(reference_triangle_ids(v, f, h, w, cull_back=cull_back), v, f)
    return _refine_edges(ids, v, f, cull_back) if exact_edges else raster_from_ids(ids, v, f)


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
