"""Exact pure-numpy rasterizer of image-space triangles (the reference every GL backend is tested against).

Sampling and tie rule
---------------------
A pixel ``(i, j)`` is sampled at its centre, image point ``(x=j, y=i)``. Edge functions are
evaluated in float64 from a canonical (lexicographically ordered) copy of each edge, so two
triangles that share an edge get exactly opposite values: the mesh is watertight. A centre that
lies exactly on an edge belongs to the triangle for which that edge, traversed with the interior
on its right-hand side as seen on screen (y down), is a *top* edge (horizontal, pointing right) or
a *left* edge (pointing up): the Direct3D / OpenGL top-left rule. Degenerate (zero-area)
triangles cover nothing.

Visibility: the depth (third image coordinate, px, smaller = nearer) is interpolated linearly
(orthographic); the nearest triangle wins, and equal depths go to the smaller triangle index.
"""

from __future__ import annotations

import numpy as np

__all__ = ["edge_coefficients", "reference_triangle_ids", "sample_triangles"]

# Candidate pixel-triangle pairs held in memory at once (bounds the working set to ~100 MB).
_BATCH = 1 << 21


def edge_coefficients(p2):
    """Edge functions ``E_k(x, y) = A_k x + B_k y + C_k`` of ``(m, 3, 2)`` image-space triangles.

    ``E_k`` belongs to the edge opposite vertex ``k`` (``1->2``, ``2->0``, ``0->1``); it is
    positive inside a triangle of positive image-space area, and ``E_k / sum(E)`` are barycentric
    weights. The coefficients are computed from the canonical copy of the edge (from its
    lexicographically smaller endpoint, negated where that reverses the triangle's order), so the
    two triangles sharing an edge get exactly opposite values: rasterization is watertight.

    Returns
    -------
    A, B, C : (m, 3) float64
    """
    x, y = p2[..., 0], p2[..., 1]
    sx, sy = x[:, [1, 2, 0]], y[:, [1, 2, 0]]
    ex, ey = x[:, [2, 0, 1]], y[:, [2, 0, 1]]
    swap = (sx > ex) | ((sx == ex) & (sy > ey))
    ax, ay = np.where(swap, ex, sx), np.where(swap, ey, sy)
    dx, dy = np.where(swap, sx, ex) - ax, np.where(swap, sy, ey) - ay
    sign = np.where(swap, -1.0, 1.0)
    return -sign * dy, sign * dx, sign * (dy * ax - dx * ay)


def _setup(p):
    """Per-triangle sampling data of ``(k, 3, 3)`` image-space triangles (non-degenerate).

    Returns oriented edge coefficients ``A, B, C`` (k, 3) (``F = A x + B y + C > 0`` inside), the
    top-left ownership of each edge (k, 3) bool, and the depth plane ``z = Zx x + Zy y + Z0`` (k,).
    """
    p2 = p[..., :2]
    e0 = p[:, 1] - p[:, 0]
    e1 = p[:, 2] - p[:, 0]
    det = e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]  # twice the signed image-space area
    # Orient so the interior is positive. The coefficients come from the canonical edge, so a
    # shared edge gets exactly opposite values in its two triangles.
    orient = np.sign(det)[:, None]
    coef_a, coef_b, coef_c = (c * orient for c in edge_coefficients(p2))
    # Edge direction with the interior on its right on screen (y down): top edges point right
    # (dy == 0, dx > 0), left edges point up (dy < 0).
    own_d = (p2[:, [2, 0, 1]] - p2[:, [1, 2, 0]]) * orient[..., None]
    owned = (own_d[..., 1] < 0) | ((own_d[..., 1] == 0) & (own_d[..., 0] > 0))
    # Depth plane (orthographic: depth is affine in the image).
    with np.errstate(divide="ignore", invalid="ignore"):
        zx = (e0[:, 2] * e1[:, 1] - e1[:, 2] * e0[:, 1]) / det
        zy = (e1[:, 2] * e0[:, 0] - e0[:, 2] * e1[:, 0]) / det
    z0 = p[:, 0, 2] - zx * p[:, 0, 0] - zy * p[:, 0, 1]
    return coef_a, coef_b, coef_c, owned, zx, zy, z0


def sample_triangles(vertices_image, faces, tri, px, py, cull_back=False):
    """Exact inside test (top-left rule) and depth of given (triangle, pixel centre) pairs.

    Parameters
    ----------
    vertices_image : (n, 3) float64
    faces : (m, 3) int64
    tri : (k,) int
        Triangle indices (-1 allowed: never inside).
    px, py : (k,) float64
        Pixel centres.
    cull_back : bool
        Back-facing (negative area) triangles are never inside.

    Returns
    -------
    inside : (k,) bool
    depth : (k,) float64 (inf where not inside)
    """
    valid = tri >= 0
    inside = np.zeros(len(tri), bool)
    depth = np.full(len(tri), np.inf)
    if not valid.any():
        return inside, depth
    t = tri[valid]
    p = vertices_image[faces[t]]
    ca, cb, cc, owned, zx, zy, z0 = _setup(p)
    x, y = px[valid], py[valid]
    ok = np.ones(len(x), bool)
    for k in range(3):
        f = ca[:, k] * x + cb[:, k] * y + cc[:, k]
        ok &= (f > 0) | ((f == 0) & owned[:, k])
    e0, e1 = p[:, 1, :2] - p[:, 0, :2], p[:, 2, :2] - p[:, 0, :2]
    area = e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]
    ok &= (area > 0) if cull_back else (area != 0)
    inside[valid] = ok
    depth[valid] = np.where(ok, zx * x + zy * y + z0, np.inf)
    return inside, depth


def reference_triangle_ids(vertices_image, faces, height, width, cull_back=False):
    """Visible triangle per pixel centre, by exact edge functions and a depth test.

    Parameters
    ----------
    vertices_image : (n, 3) float64
        Image-space vertices (x px, y px, depth px).
    faces : (m, 3) int64
    height, width : int
    cull_back : bool
        Drop triangles of negative image-space area (clockwise seen from the viewer in model space).

    Returns
    -------
    (height, width) int32
        Triangle index, -1 for background.
    """
    p = vertices_image[faces]  # (m, 3, 3)
    p2 = p[..., :2]
    area = (p2[:, 1, 0] - p2[:, 0, 0]) * (p2[:, 2, 1] - p2[:, 0, 1]) - \
           (p2[:, 1, 1] - p2[:, 0, 1]) * (p2[:, 2, 0] - p2[:, 0, 0])
    lo = np.ceil(p2.min(axis=1))
    hi = np.floor(p2.max(axis=1))
    x0 = np.clip(lo[:, 0], 0, width).astype(np.int64)
    y0 = np.clip(lo[:, 1], 0, height).astype(np.int64)
    nx = np.clip(hi[:, 0], -1, width - 1).astype(np.int64) - x0 + 1
    ny = np.clip(hi[:, 1], -1, height - 1).astype(np.int64) - y0 + 1
    keep = ((area > 0) if cull_back else (area != 0)) & (nx > 0) & (ny > 0)
    tris = np.flatnonzero(keep)
    ids = np.full(height * width, -1, np.int32)
    if not len(tris):
        return ids.reshape(height, width)

    coef_a, coef_b, coef_c, owned, zx, zy, z0 = _setup(p[tris])

    # Group triangles by bounding-box shape; each group is one dense (g, nx*ny) computation.
    bx, by = nx[tris], ny[tris]
    key = bx * (height + 1) + by
    order = np.argsort(key, kind="stable")
    bounds = np.flatnonzero(np.diff(key[order])) + 1
    found = []
    for grp in np.split(order, bounds):
        gx, gy = int(bx[grp[0]]), int(by[grp[0]])
        step = max(1, _BATCH // (gx * gy))
        for s0 in range(0, len(grp), step):
            g = grp[s0:s0 + step]
            cell = np.arange(gx * gy)
            px = (x0[tris[g], None] + cell % gx).astype(np.float64)
            py = (y0[tris[g], None] + cell // gx).astype(np.float64)
            inside = None
            for k in range(3):
                f = coef_a[g, k, None] * px + coef_b[g, k, None] * py + coef_c[g, k, None]
                ok = (f > 0) | ((f == 0) & owned[g, k, None])
                inside = ok if inside is None else inside & ok
            gi, ci = np.nonzero(inside)
            if not len(gi):
                continue
            tg = g[gi]
            qx, qy = px[gi, ci], py[gi, ci]
            z = zx[tg] * qx + zy[tg] * qy + z0[tg]
            found.append((qy.astype(np.int64) * width + qx.astype(np.int64), z, tg))

    if not found:
        return ids.reshape(height, width)
    zbuf = np.full(height * width, np.inf)
    for pix, z, _ in found:
        np.minimum.at(zbuf, pix, z)
    best = np.full(height * width, len(tris), np.int64)
    for pix, z, tg in found:
        win = z == zbuf[pix]
        np.minimum.at(best, pix[win], tg[win])
    hit = best < len(tris)
    ids[hit] = tris[best[hit]]
    return ids.reshape(height, width)
