"""Dense 2D flow from two image-space meshes with vertex correspondence (thesis 3.2.3, Fig. 3.4).

Both meshes share ``faces``; their vertices are already projected to image space (x px, y px,
depth px, smaller = nearer), e.g. by :meth:`facegeo.camera.WeakPerspective.project`. Inside each
triangle the correspondence is the affine map between its two projections, so the flow is
exact for the piecewise-linear surfaces.

- :func:`backward_map` lives on the *destination* image: for each pixel, where to sample the
  source image (``cv2.remap``) so that the warped source shows the destination geometry.
- :func:`forward_flow` lives on the *source* image: where each source pixel moves (Fig. 3.4).
- :func:`expression_flow` / :func:`alignment_flow` are the thesis's two uses: two expressions
  seen by one camera, and one shape seen by two cameras.
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from ..errors import BackendError, InputError, ShapeError, UnknownNameError
from ..validate import check_faces, check_size, check_vertices
from ..render.raster import face_columns, id_buffer, shares_vertex, visible_points
from .fields import OUTSIDE

__all__ = ["backward_map", "forward_flow", "expression_flow", "alignment_flow", "common_cameras", "visible_points",
           "visible_exact", "OUTSIDE"]



def _inputs(src, dst, faces):
    s = check_vertices("src_image_vertices", src)
    d = check_vertices("dst_image_vertices", dst)
    if s.shape != d.shape:
        raise ShapeError(f"dst_image_vertices: expected shape {s.shape} (same as src_image_vertices), got {d.shape}")
    f = check_faces("faces", faces, len(s))
    return s, d, f


def _affine_table(image_vertices, faces, attributes):
    """Per-triangle affine maps from image position to attribute values.

    Parameters
    ----------
    image_vertices : (n, 3) float64, the triangles' image-space positions (x, y used)
    faces : (m, 3) int64
    attributes : (n, k) float64, per-vertex values (linear inside each triangle)

    Returns
    -------
    table : (k, 3, m) float32
        ``attr_j = table[j, 0] x + table[j, 1] y + table[j, 2]`` on each triangle
        (degenerate triangles: the first vertex's value, constant).
    area : (m,) float64
        Signed image-space area x 2.
    """
    i0, i1, i2 = faces[:, 0], faces[:, 1], faces[:, 2]
    x0, y0 = image_vertices[i0, 0], image_vertices[i0, 1]
    e1x, e1y = image_vertices[i1, 0] - x0, image_vertices[i1, 1] - y0
    e2x, e2y = image_vertices[i2, 0] - x0, image_vertices[i2, 1] - y0
    det = e1x * e2y - e1y * e2x
    good = np.abs(det) > 1e-12
    inv = np.where(good, 1.0 / np.where(good, det, 1.0), 0.0)
    attr = attributes.T  # (k, n)
    a0 = attr[:, i0]
    da1, da2 = attr[:, i1] - a0, attr[:, i2] - a0  # (k, m)
    # inverse of [e1 e2] (columns): [[e2y, -e2x], [-e1y, e1x]] / det
    gx = (da1 * e2y - da2 * e1y) * inv
    gy = (da2 * e1x - da1 * e2x) * inv
    c = a0 - gx * x0 - gy * y0
    table = np.empty((attr.shape[0], 3, len(faces)), np.float32)
    table[:, 0], table[:, 1], table[:, 2] = gx, gy, c
    return table, det


_GRIDS: dict = {}


def _pixel_coords(h, w):
    """Flat float32 x and y of every pixel centre (cached per size)."""
    key = (h, w)
    if key not in _GRIDS:
        if len(_GRIDS) > 8:
            _GRIDS.clear()
        _GRIDS[key] = (np.tile(np.arange(w, dtype=np.float32), h), np.repeat(np.arange(h, dtype=np.float32), w))
    return _GRIDS[key]


def _covered(raster):
    """Covered pixels of a raster: flat indices, int32 triangle ids, float32 x and y."""
    flat = raster.triangle.ravel()
    pix = np.flatnonzero(flat >= 0)
    gx, gy = _pixel_coords(*raster.size)
    return pix, flat[pix], gx[pix], gy[pix]


def _evaluate(table, t, x, y, out=None):
    """``(len(t), k)`` float32 values of the affine ``table`` rows ``t`` at positions ``x``, ``y``."""
    k = table.shape[0]
    if out is None:
        out = np.empty((len(t), k), np.float32)
    for j in range(k):
        v = np.take(table[j, 0], t)
        v *= x
        v += np.take(table[j, 1], t) * y
        v += np.take(table[j, 2], t)
        out[:, j] = v
    return out


def _visible_in(raster, depth_table, points, tol):
    """True where surface points ``points (p, 3)`` (image x, y, depth) are visible in ``raster``.

    The visible triangle at the nearest pixel centre is extended as a plane (``depth_table``, see
    :func:`_affine_table`) to the exact sub-pixel position; a point is visible if it is no deeper
    than that plane plus ``tol`` px.
    """
    h, w = raster.size
    x, y = points[:, 0], points[:, 1]
    vis = (x > -0.5) & (x < w - 0.5) & (y > -0.5) & (y < h - 0.5)
    j = np.clip(np.rint(x), 0, w - 1).astype(np.int32)
    i = np.clip(np.rint(y), 0, h - 1).astype(np.int32)
    i *= w
    i += j
    t_vis = np.take(raster.triangle.ravel(), i)
    covered = t_vis >= 0
    vis &= covered
    z = _evaluate(depth_table, np.where(covered, t_vis, 0), x, y)[:, 0]
    vis &= points[:, 2] <= z + np.float32(tol)
    return vis


def visible_exact(src_image_vertices, faces, points, triangles, src_ids, *, margin: float = 1e-2,
                  orientation=None) -> np.ndarray:
    """:func:`visible_points` of surface points, the exact test run only where the source raster is ambiguous.

    Each point ``points[k]`` lies on triangle ``triangles[k]`` (T). Where the source triangle ids at
    the four pixel centres around the point (floor / ceil of x and y) are all T, or triangles that
    share a vertex with T and have T's orientation in the source view, the point is on the visible
    sheet of the surface there and counts as visible with no further test. Everywhere else (an
    occlusion edge, a fold, the silhouette, the background, the outer half pixel of the image)
    :func:`visible_points` decides it exactly.

    A part of the surface in front of T that covers the point but none of the four centres (a
    sliver narrower than a pixel, or the tip of an occluder's outline between the centres) is
    missed: the independent ray test of ``benchmarks/eval_visibility.py`` measures what that costs
    (32 scenes at 512 px: worst 0.011 % of face pixels disagree, as with the full test alone; on
    corpus pairs 60 deg apart, 0-13 of ~110k points differ from :func:`visible_points`). Background
    centres count as ambiguous: near the outline slivers seen at no centre are common (accepting
    them made up to 0.06 % differ). On a 512 px corpus face about 3-5 % of the points reach the
    exact test; at small faces (triangles about a pixel) and large pose changes more (17 % of the
    visible points at 200 px, 50 deg apart), since centres then often fall on triangles two rings away.

    Parameters
    ----------
    src_image_vertices : (n, 3) float64, px (x, y, depth); faces : (m, 3) int64
    points : (p, 3) float, px
        The points in the source image (x, y, depth).
    triangles : (p,) int
        The triangle each point lies on.
    src_ids : (H, W) int
        Triangle id at each source pixel centre (-1 background), e.g. ``Raster.triangle``.
    margin : float, px
        See :func:`visible_points`.
    orientation : (m,) float, optional
        Sign of each triangle's image-space area in the source view, if already known.

    Returns
    -------
    (p,) bool
    """
    h, w = src_ids.shape
    x = points[:, 0]
    y = points[:, 1]
    t = np.asarray(triangles, np.int64)
    vis = (x > -0.5) & (x < w - 0.5) & (y > -0.5) & (y < h - 0.5)
    # points between the outer pixel centres and the image border have fewer than four centres around them
    inner = np.flatnonzero(vis & (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1))
    if h < 2 or w < 2:
        inner = inner[:0]
    ti = t[inner]
    base = np.minimum(points[inner, 1].astype(np.int64), h - 2) * w + np.minimum(points[inner, 0].astype(np.int64), w - 2)
    flat = src_ids.ravel()
    sure = np.ones(len(inner), bool)
    sign, columns = orientation, None
    for off in (0, 1, w, w + 1):  # the four centres around each point
        c = np.take(flat, base + off)
        other = np.flatnonzero(sure & (c != ti))
        if not len(other):
            continue
        if sign is None:  # orientation of every triangle in the source view
            e1 = src_image_vertices[faces[:, 1], :2] - src_image_vertices[faces[:, 0], :2]
            e2 = src_image_vertices[faces[:, 2], :2] - src_image_vertices[faces[:, 0], :2]
            sign = np.sign(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        if columns is None:
            columns = face_columns(faces)
        co, to = c[other], ti[other]
        ok = co >= 0  # a background centre: near the outline, where slivers seen at no centre gather
        ok[ok] = shares_vertex(columns, co[ok], to[ok]) & (np.take(sign, co[ok]) == np.take(sign, to[ok]))
        sure[other[~ok]] = False
    check = np.ones(len(x), bool)
    check[inner[sure]] = False
    check &= vis
    idx = np.flatnonzero(check)
    if len(idx):
        vis[idx] = visible_points(src_image_vertices, faces, points[idx], (h, w), margin=margin)
    return vis


def backward_map(src_image_vertices, dst_image_vertices, faces, size, *, backend: str = "auto",
                 depth_tolerance: float = 1.0, dst_raster=None, src_raster=None,
                 method: str = "exact", out=None, visibility: str = "exact",
                 region=None, defer: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Backward map on the destination image: where each pixel samples the source image.

    Rasterizes the destination mesh, interpolates the source positions of the surface point seen
    at each pixel, and checks that this point is visible in the source view: by default exactly
    (nothing of the mesh covers the point's sub-pixel source position nearer than the point,
    :func:`facegeo.render.raster.visible_points`), the exact test run only where the source
    triangle ids around the point leave it in doubt (:func:`visible_exact`; the source ids come
    from ``src_raster`` or one id pass of the backend, GL ids as drawn).

    ``method="exact"`` uses a :class:`~facegeo.render.Raster` of the destination (exact triangle
    decisions at pixel centres; GL ids re-decided near edges, see :func:`facegeo.render.rasterize`;
    with ``visibility="plane"`` also one of the source) and evaluates the map in numpy.
    ``method="gl"`` with ``visibility="exact"`` (the default) is the exact method with its
    per-pixel work on GL (:func:`facegeo.render.glexact.gl_exact_backward_map`): the shaders
    compute the map, the destination ids and :func:`visible_exact`'s rule, and flag the pixels
    whose GL triangle may differ from the exact rule's; the CPU re-decides only those and runs
    the exact visibility test only where the rule leaves doubt. The destination triangles are the
    reference's at every pixel; validity differs from ``method="exact"`` on a handful of pixels
    (the rule evaluated at GL's float32 source position; re-decided pixels take the exact test),
    the map by float32 rounding (GL's interpolation). With ``visibility="plane"`` it does the per-pixel work in
    two GL draws (:func:`facegeo.render.gl_backward_map`; fastest, see
    ``benchmarks/bench_flow.py``): the same map to float32 rounding
    (``|difference| <= 1e-3 px x max(1, |d source / d destination|)``), but GL decides coverage and
    visibility with its own sub-pixel snapping, so validity can differ on pixel centres within
    ~0.01 px of a triangle edge or of the depth tolerance (~0.01 % of covered pixels on corpus
    faces), and the flip test uses the map's derivatives. With ``backend="auto"`` and no working
    GL it falls back to the exact method; an explicit ``"egl"`` / ``"osmesa"`` that fails raises.

    Parameters
    ----------
    src_image_vertices, dst_image_vertices : (n, 3) float64
        The same surface in the source and destination image spaces (x px, y px, depth px).
    faces : (m, 3) int64
    size : int or (height, width)
        Size of both images.
    backend : str
        Raster backend (see :func:`facegeo.render.rasterize`).
    depth_tolerance : float
        Depth slack (px) of the plane visibility test (``visibility="plane"`` only).
    dst_raster, src_raster : Raster, optional
        Rasters of the two meshes, if already made (skips rasterizing them again; exact method
        only; the source raster's ids decide where the exact visibility test runs, and the plane
        test uses its depth).
    region : (rows, cols) slices, optional
        Only these pixels are needed (``np.s_[r0:r1, c0:c1]``, clipped to the image): they get the
        whole map's values, the others are not covered (:data:`OUTSIDE`, not valid). With
        ``method="gl"`` and exact visibility the work stays inside them (a small window of a large
        frame costs its own pixels, not the frame's); the other methods compute the whole map.
    method : {"exact", "gl"}
    out : ((H, W, 2) float32, (H, W) bool), optional
        ``method="gl"``: C-contiguous arrays to write the results into (no allocation per call).
    defer : bool
        ``method="gl"`` with exact visibility, drawn on GL: return, once the draws are done, a
        function of no arguments that does the CPU's part and returns the pair (another thread may
        call it while this one draws the next map; :func:`facegeo.render.glexact.gl_exact_backward_map`).
        Without GL, or with another method, the pair itself is returned.
    visibility : {"exact", "plane"}
        ``"exact"`` (default): :func:`visible_points` (nothing in front of the point at its exact
        sub-pixel position; ``depth_tolerance`` unused); checked against an independent test in
        ``benchmarks/eval_visibility.py``. ``"plane"``: the triangle seen at the nearest source
        pixel centre, extended as a plane, plus ``depth_tolerance`` (faster; marks up to ~1 % of
        the face pixels hidden that are visible at large pose changes).

    Returns
    -------
    backward_map : (H, W, 2) float32
        Absolute source coordinates (x, y) for ``facegeo.imageops.warp``; :data:`OUTSIDE` where
        the destination is not covered.
    valid : (H, W) bool
        Covered in the destination, the surface point visible in the source (inside the image,
        not hidden by a nearer part of the surface) and its triangle not flipped between the views.

    Examples
    --------
    A corpus face, neutral -> smile, same camera: the map tells each pixel of the smile where to
    sample the neutral image.

    >>> from facegeo.camera import framing_camera
    >>> from facegeo.corpus import Corpus
    >>> from facegeo.flow import backward_map
    >>> c = Corpus.load()
    >>> v0, v1 = c.vertices("id03", "neutral"), c.vertices("id03", "smile")
    >>> cam = framing_camera(v0, 256)
    >>> bmap, valid = backward_map(cam.project(v0), cam.project(v1), c.faces, 256, backend="reference")
    >>> bmap.shape, bmap.dtype.name, bool(0.2 < valid.mean() < 0.6)
    ((256, 256, 2), 'float32', True)
    """
    from ..render import rasterize

    s, d, f = _inputs(src_image_vertices, dst_image_vertices, faces)
    h, w = check_size("size", size)
    if method not in ("exact", "gl"):
        raise UnknownNameError(f"unknown backward-map method {method!r}; known: exact, gl")
    if visibility not in ("plane", "exact"):
        raise UnknownNameError(f"unknown visibility test {visibility!r}; known: plane, exact")
    region = _region(region, h, w)
    if method == "gl":
        if dst_raster is not None or src_raster is not None:
            raise InputError("backward_map: dst_raster / src_raster apply to method='exact' only")
        if backend not in ("auto", "egl", "osmesa"):
            raise UnknownNameError(f"method='gl' needs a GL backend (auto, egl, osmesa), got {backend!r}")
        if out is not None:
            from ..render.glmap import _outputs

            _outputs(out, h, w)  # checked before any work
        mapped = _backward_map_gl(s, d, f, (h, w), backend, float(depth_tolerance), out, visibility, region, defer)
        if mapped is not None:
            return mapped if visibility == "exact" else _outside(region, *mapped)
    given = out if method == "gl" else None  # the caller's arrays (checked above)
    if method == "gl" and visibility == "plane":  # the plane test without GL: the exact method on the reference
        backend = "reference"
    rd = dst_raster if dst_raster is not None else rasterize(d, f, (h, w), backend=backend)
    rs = src_raster
    if rs is None and visibility == "plane":
        rs = rasterize(s, f, (h, w), backend=backend)
    if rd.size != (h, w) or (rs is not None and rs.size != (h, w)):
        raise ShapeError(f"rasters: expected size {(h, w)}, got {rd.size} and {None if rs is None else rs.size}")
    ids_d = rd.triangle
    flat = ids_d.ravel()
    pix = np.flatnonzero(flat >= 0)
    t = flat[pix]
    gx, gy = _pixel_coords(h, w)
    x, y = gx[pix], gy[pix]
    table, area_d = _affine_table(d, f, s)  # destination position -> source (x, y, depth)
    p = _evaluate(table, t, x, y)
    out = np.full((h * w, 2), OUTSIDE, np.float32)
    out[pix] = p[:, :2]
    depth_table, area_s = _affine_table(s, f, s[:, 2:])  # source position -> source depth
    sign_s = np.sign(area_s)
    ok = (sign_s == np.sign(area_d))[t]
    if visibility == "exact":
        ids = rs.triangle if rs is not None else id_buffer(s, f, (h, w), backend=backend)[0]
        ok &= visible_exact(s, f, p, t, ids, orientation=sign_s)
    else:
        ok &= _visible_in(rs, depth_table, p, float(depth_tolerance))
    valid = np.zeros(h * w, bool)
    valid[pix] = ok
    if given is not None:
        np.copyto(given[0], out.reshape(h, w, 2))
        np.copyto(given[1], valid.reshape(h, w))
        return _outside(region, *given)
    return _outside(region, out.reshape(h, w, 2), valid.reshape(h, w))


def _region(region, h: int, w: int):
    """``region`` of :func:`backward_map` as ``(rows, cols)`` slices with int bounds within ``(h, w)``, or None."""
    if region is None:
        return None
    try:
        rows, cols = region
        bounds = rows.indices(h), cols.indices(w)
    except (TypeError, ValueError, AttributeError):
        raise InputError(f"region: expected (rows, cols) slices, e.g. numpy.s_[10:50, 20:80], got {region!r}") from None
    if any(step != 1 for _a, _b, step in bounds):
        raise InputError(f"region: slices with step 1 expected, got {region!r}")
    (r0, r1, _), (c0, c1, _) = bounds
    return np.s_[r0:max(r0, r1), c0:max(c0, c1)]


def _outside(region, backward, valid):
    """``backward`` and ``valid`` with every pixel outside ``region`` not covered (in place)."""
    if region is not None:
        keep = np.zeros(valid.shape, bool)
        keep[region] = True
        backward[~keep] = OUTSIDE
        valid &= keep
    return backward, valid


_warned_fallback = False


def _backward_map_gl(s, d, f, size, backend, tolerance, out, visibility="plane", region=None, defer=False):
    """The GL map (:func:`facegeo.render.gl_backward_map` for the plane test,
    :func:`facegeo.render.glexact.gl_exact_backward_map` for the exact one), or None where
    ``backend="auto"`` finds no GL."""
    global _warned_fallback
    auto = backend == "auto"
    if auto and os.environ.get("FACEGEO_GL_BACKEND", "").strip().lower() == "reference":
        return None
    from ..render import gl_backward_map
    from ..render.glexact import gl_exact_backward_map

    try:
        if visibility == "exact":
            return gl_exact_backward_map(s, d, f, size, backend=backend, fill=OUTSIDE, out=out, region=region,
                                         defer=defer)
        return gl_backward_map(s, d, f, size, backend=backend, depth_tolerance=tolerance, fill=OUTSIDE, out=out)
    except BackendError as exc:
        if not auto:
            raise
        if not _warned_fallback:
            warnings.warn(f"no GL backend, backward_map uses the exact method: {exc}", RuntimeWarning, stacklevel=3)
            _warned_fallback = True
        return None


def forward_flow(src_image_vertices, dst_image_vertices, faces, size, *, backend: str = "auto",
                 src_raster=None) -> tuple[np.ndarray, np.ndarray]:
    """Forward flow on the source image: each covered pixel moves by ``dst - src`` of its surface point.

    Parameters
    ----------
    src_image_vertices, dst_image_vertices : (n, 3) float64, image space
    faces : (m, 3) int64
    size : int or (height, width)
    backend : str
    src_raster : Raster, optional

    Returns
    -------
    flow : (H, W, 2) float32
        Displacement (dx, dy) px; 0 outside the source mask.
    valid : (H, W) bool
        Covered in the source image.
    """
    from ..render import rasterize

    s, d, f = _inputs(src_image_vertices, dst_image_vertices, faces)
    h, w = check_size("size", size)
    rs = src_raster if src_raster is not None else rasterize(s, f, (h, w), backend=backend)
    pix, t, x, y = _covered(rs)
    table, _area = _affine_table(s, f, d[:, :2] - s[:, :2])
    out = np.zeros((h * w, 2), np.float32)
    out[pix] = _evaluate(table, t, x, y)
    return out.reshape(h, w, 2), rs.mask.copy()


def expression_flow(vertices_a, vertices_b, faces, camera, size, *, backend: str = "auto"):
    """Expression flow (thesis Fig. 3.4): model-space shapes ``a -> b`` (mm) seen by one camera.

    Returns :func:`forward_flow` of the projections: ``(H, W, 2)`` float32 flow on the image of
    ``a`` and its ``(H, W)`` bool mask.
    """
    return forward_flow(camera.project(vertices_a), camera.project(vertices_b), faces, size, backend=backend)


def alignment_flow(vertices, faces, camera_src, camera_dst, size, *, backend: str = "auto"):
    """Alignment flow (thesis 3.2.3): one shape (mm) moved from ``camera_src``'s pose to ``camera_dst``'s.

    Returns :func:`backward_map` ``(H, W, 2)`` float32 and ``(H, W)`` bool valid, on the image of
    the destination pose, ready to warp the source photo.
    """
    return backward_map(camera_src.project(vertices), camera_dst.project(vertices), faces, size, backend=backend)


def common_cameras(vertices_src, vertices_dst, size, pose_src=(0.0, 0.0, 0.0), pose_dst=(0.0, 0.0, 0.0), *,
                   fill: float = 0.8):
    """Two weak-perspective cameras with one scale and one image position of the model origin.

    Each posed mesh is framed by :func:`facegeo.camera.framing_camera`; both cameras get the
    smaller of the two scales and the mean of the two translations (at that scale), so sizes
    match and two expressions under one pose are seen by the very same camera.

    Parameters
    ----------
    vertices_src, vertices_dst : (n, 3) float, mm
    size : int or (height, width)
    pose_src, pose_dst : (yaw, pitch, roll), radians
    fill : float
        Fraction of the image the larger extent of either mesh may fill.

    Returns
    -------
    (WeakPerspective, WeakPerspective)
    """
    from ..camera import WeakPerspective, framing_camera

    cams = [framing_camera(v, size, yaw=p[0], pitch=p[1], roll=p[2], fill=fill)
            for v, p in ((vertices_src, pose_src), (vertices_dst, pose_dst))]
    h, w = check_size("size", size)
    scale = min(c.scale for c in cams)
    # the origin's image position at the common scale: shrink each towards the image centre
    cx, cy = (w - 1) / 2, (h - 1) / 2
    tx = float(np.mean([cx + (c.tx - cx) * scale / c.scale for c in cams]))
    ty = float(np.mean([cy + (c.ty - cy) * scale / c.scale for c in cams]))
    return tuple(WeakPerspective(scale, p[0], p[1], p[2], tx, ty) for p in (tuple(pose_src), tuple(pose_dst)))
