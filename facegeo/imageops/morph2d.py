"""Pure 2D morphing baselines: registered cross-fade, Delaunay mesh morph, optical-flow morph.

Each baseline takes two RGB images of one size, their landmarks and a list of times and returns
one frame per time, ``(T, H, W, 3)`` uint8. The frame at ``t = 0`` is image ``a`` and the frame
at ``t = 1`` is image ``b`` (exactly); in between, both images are warped to an interpolated
geometry and cross-dissolved with weights ``1 - t`` and ``t``. None of them knows about pose or
3D shape: they are the peers the 3D method (:func:`facegeo.apps.morph.morph`) is measured
against (issue 16, item 5).

- :func:`crossfade_morph`: one similarity (scale, rotation, translation) from the landmarks,
  interpolated in its parameters; the whole image moves rigidly.
- :func:`mesh_morph`: Delaunay triangles over the landmarks and points on the frame's border,
  piecewise affine warps to the linearly interpolated landmarks (the face_morpher approach; the
  triangles are rasterized once per frame into a label image and the maps evaluated in numpy).
- :func:`flow_morph`: dense optical flow (OpenCV DIS, :func:`facegeo.imageops.optflow.optical_flow_map`)
  both ways, each image pushed by ``t`` / ``1 - t`` of its flow; the landmarks' similarity
  registers the pair first, so the flow only has to find the residual motion.

All three share the signature ``(a, b, la, lb, times)``; :data:`BASELINES` maps their names
("crossfade", "mesh", "flow") to them.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..validate import check_array
from .align2d import similarity_from_landmarks
from .warp import warp

__all__ = ["crossfade_morph", "mesh_morph", "flow_morph", "BASELINES", "check_morph_inputs",
           "interpolate_similarity", "border_points", "registered_flow"]


def check_morph_inputs(a, b, la, lb, times):
    """Validate the inputs of a 2D morph.

    Parameters
    ----------
    a, b : (H, W, 3) uint8, RGB, one size
    la, lb : (k, 2) float, px (k >= 3, the same k; 68 iBUG points usually); ``None`` allowed for both
    times : (T,) float in [0, 1]

    Returns
    -------
    a, b : (H, W, 3) uint8 C-contiguous
    la, lb : (k, 2) float64, or None
    times : (T,) float64

    Raises
    ------
    InputError
        Images of different sizes, times outside [0, 1] or empty.
    ShapeError
        Bad shapes or non-finite values.
    """
    a = check_array("a", a, (None, None, 3), np.uint8)
    b = check_array("b", b, (None, None, 3), np.uint8)
    if a.shape != b.shape:
        raise InputError(f"images a and b differ in size: {a.shape[:2]} vs {b.shape[:2]} (2D morphs need one size)")
    if (la is None) != (lb is None):
        raise InputError("give landmarks for both images or for neither")
    if la is not None:
        la = check_array("la", la, (None, 2))
        lb = check_array("lb", lb, (len(la), 2))
        if len(la) < 3:
            raise InputError(f"la: need at least 3 landmarks, got {len(la)}")
    t = check_array("times", times, (None,))
    if len(t) == 0:
        raise InputError("times: empty")
    if t.min() < 0.0 or t.max() > 1.0:
        raise InputError(f"times must lie in [0, 1], got [{t.min():.3g}, {t.max():.3g}]")
    return a, b, la, lb, t


def _dissolve(wa, wb, t: float) -> np.ndarray:
    """``(1 - t) wa + t wb`` rounded to uint8."""
    mix = wa.astype(np.float32) * np.float32(1.0 - t)
    mix += wb.astype(np.float32) * np.float32(t)
    return np.clip(np.rint(mix), 0, 255).astype(np.uint8)


def _frames(a, b, times, warps):
    """Stack of frames: ``warps(t) -> (map_a, map_b)`` backward maps of the frame at ``t``.

    ``t = 0`` gives ``a`` and ``t = 1`` gives ``b`` unchanged (no resampling).
    """
    out = np.empty((len(times),) + a.shape, np.uint8)
    for k, t in enumerate(times):
        if t == 0.0:
            out[k] = a
        elif t == 1.0:
            out[k] = b
        else:
            map_a, map_b = warps(float(t))
            out[k] = _dissolve(warp(a, map_a, border="replicate"), warp(b, map_b, border="replicate"), float(t))
    return out


_IDENTITY = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _affine_map(m, size) -> np.ndarray:
    """``(H, W, 2)`` float32 backward map of the ``(2, 3)`` affine ``m`` (output -> source px)."""
    h, w = size
    x = np.arange(w, dtype=np.float64)[None, :]
    y = np.arange(h, dtype=np.float64)[:, None]
    out = np.empty((h, w, 2), np.float32)
    out[..., 0] = m[0, 0] * x + m[0, 1] * y + m[0, 2]
    out[..., 1] = m[1, 0] * x + m[1, 1] * y + m[1, 2]
    return out


def _invert(m) -> np.ndarray:
    """Inverse of a ``(2, 3)`` affine."""
    full = np.vstack([m, [0.0, 0.0, 1.0]])
    return np.linalg.inv(full)[:2]


def interpolate_similarity(la, lb, t: float) -> np.ndarray:
    """``(2, 3)`` similarity from image a's frame to the frame at time ``t`` (px -> px).

    The least-squares similarity ``S`` (``la -> lb``) is split into scale, rotation and the
    motion of the landmarks' centroid; at ``t`` the scale is ``s**t``, the angle ``t * angle``
    (about a's centroid) and the centroid has moved by ``t`` of its way. ``t = 0`` is the
    identity and ``t = 1`` is ``S``.
    """
    s_ab = similarity_from_landmarks(la, lb)
    scale = float(np.hypot(s_ab[0, 0], s_ab[1, 0]))
    angle = float(np.arctan2(s_ab[1, 0], s_ab[0, 0]))
    ca = la.mean(0)
    cb = s_ab[:, :2] @ ca + s_ab[:, 2]
    st, at = scale ** t, angle * t
    r = st * np.array([[np.cos(at), -np.sin(at)], [np.sin(at), np.cos(at)]])
    m = np.empty((2, 3))
    m[:, :2] = r
    m[:, 2] = ca + t * (cb - ca) - r @ ca
    return m


def crossfade_morph(a, b, la, lb, times) -> np.ndarray:
    """Registered cross-fade: both images moved by the interpolated landmark similarity, then dissolved.

    Parameters
    ----------
    a, b : (H, W, 3) uint8, RGB, one size
    la, lb : (k, 2) float, px, landmarks of a and b (same order)
    times : (T,) float in [0, 1]

    Returns
    -------
    (T, H, W, 3) uint8
        Frame ``k`` shows the state at ``times[k]``: a moved by :func:`interpolate_similarity`
        and b moved by the same similarity after the inverse of ``la -> lb``; the parts of the
        frame that a moved image does not cover repeat its edge pixels.
    """
    a, b, la, lb, times = check_morph_inputs(a, b, la, lb, times)
    if la is None:
        raise InputError("crossfade_morph needs the landmarks of both images")
    size = a.shape[:2]
    s_ba = _invert(similarity_from_landmarks(la, lb))      # b -> a, so that t = 1 is b's own frame

    def warps(t):
        m_at = interpolate_similarity(la, lb, t)            # a -> frame t
        m_bt = np.vstack([m_at, [0, 0, 1]]) @ np.vstack([s_ba, [0, 0, 1]])  # b -> a -> frame t
        return _affine_map(_invert(m_at), size), _affine_map(_invert(m_bt[:2]), size)

    return _frames(a, b, times, warps)


def border_points(size, per_side: int = 4) -> np.ndarray:
    """``(4 * per_side, 2)`` float64 points on a rectangle one pixel outside the image, corners included.

    Fixed in every frame, they make the triangulation cover every pixel centre, so the whole
    image (background included) takes part in the mesh morph.
    """
    h, w = size
    s = np.linspace(0.0, 1.0, per_side + 1)[:-1]
    x0, y0, x1, y1 = -1.0, -1.0, float(w), float(h)
    top = np.column_stack([x0 + s * (x1 - x0), np.full_like(s, y0)])
    right = np.column_stack([np.full_like(s, x1), y0 + s * (y1 - y0)])
    bottom = np.column_stack([x1 - s * (x1 - x0), np.full_like(s, y1)])
    left = np.column_stack([np.full_like(s, x0), y1 - s * (y1 - y0)])
    return np.vstack([top, right, bottom, left])


def _triangle_labels(points, triangles, size) -> np.ndarray:
    """``(H, W)`` int32 index of the triangle covering each pixel centre (-1 where none).

    OpenCV fills each triangle (1/16 px vertex precision, boundary pixels included); where
    triangles share an edge the later one wins, which does not matter for a continuous
    piecewise-affine map.
    """
    import cv2

    h, w = size
    labels = np.full((h, w), -1, np.int32)
    fixed = np.rint(points * 16.0).astype(np.int32)
    for k, tri in enumerate(triangles):
        cv2.fillConvexPoly(labels, fixed[tri], int(k), lineType=cv2.LINE_8, shift=4)
    return labels


def _piecewise_affine(dst_points, src_points, triangles):
    """``(m, 2, 3)`` float64 affine per triangle mapping destination px to source px."""
    d = dst_points[triangles]                     # (m, 3, 2)
    s = src_points[triangles]
    dh = np.concatenate([d, np.ones(d.shape[:2] + (1,))], axis=2)  # (m, 3, 3) rows [x y 1]
    good = np.abs(np.linalg.det(dh)) > 1e-9
    out = np.zeros((len(triangles), 2, 3))
    out[~good, :, 2] = s[~good, 0]               # degenerate: the first vertex's position
    out[good] = np.transpose(np.linalg.solve(dh[good], s[good]), (0, 2, 1))
    return out


def _label_map(labels, affines) -> np.ndarray:
    """Backward map ``(H, W, 2)`` float32 from per-pixel triangle labels and per-triangle affines.

    Pixels no triangle covers (label -1) keep their own position.
    """
    h, w = labels.shape
    table = np.vstack([affines.reshape(-1, 6), [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]]).astype(np.float32).T  # (6, m + 1)
    lab = np.where(labels >= 0, labels, len(affines)).ravel()
    x = np.tile(np.arange(w, dtype=np.float32), h)
    y = np.repeat(np.arange(h, dtype=np.float32), w)
    out = np.empty((h * w, 2), np.float32)
    for j in range(2):
        v = np.take(table[3 * j], lab)
        v *= x
        v += np.take(table[3 * j + 1], lab) * y
        v += np.take(table[3 * j + 2], lab)
        out[:, j] = v
    return out.reshape(h, w, 2)


def mesh_morph(a, b, la, lb, times, *, per_side: int = 4) -> np.ndarray:
    """Delaunay mesh morph: piecewise affine warps to the interpolated landmarks, then a cross-dissolve.

    The triangulation (:class:`scipy.spatial.Delaunay`) is made once, on the mean of the two
    landmark sets (clipped to the image) plus :func:`border_points`, and kept for every frame.
    At ``t`` the landmarks are ``(1 - t) la + t lb`` and the border points stay put; each image
    is warped triangle by triangle (affine inside each) onto that geometry.

    Parameters
    ----------
    a, b : (H, W, 3) uint8, RGB, one size
    la, lb : (k, 2) float, px
    times : (T,) float in [0, 1]
    per_side : int
        Border points on each side of the frame (corners included).

    Returns
    -------
    (T, H, W, 3) uint8

    Notes
    -----
    Where the landmarks move far (a large change of pose), triangles can fold over at
    intermediate times; the triangle drawn last then wins those pixels. That is the baseline's
    known weakness, kept as it is.
    """
    from scipy.spatial import Delaunay

    a, b, la, lb, times = check_morph_inputs(a, b, la, lb, times)
    if la is None:
        raise InputError("mesh_morph needs the landmarks of both images")
    h, w = a.shape[:2]
    clip = lambda p: np.clip(p, [0.0, 0.0], [w - 1.0, h - 1.0])
    edge = border_points((h, w), per_side)
    pa = np.vstack([clip(la), edge])
    pb = np.vstack([clip(lb), edge])
    triangles = Delaunay(0.5 * (pa + pb)).simplices.astype(np.int64)

    def warps(t):
        pt = (1.0 - t) * pa + t * pb
        labels = _triangle_labels(pt, triangles, (h, w))
        return (_label_map(labels, _piecewise_affine(pt, pa, triangles)),
                _label_map(labels, _piecewise_affine(pt, pb, triangles)))

    return _frames(a, b, times, warps)


def registered_flow(dst, src, m_dst_src, preset: str = "medium") -> np.ndarray:
    """Backward map on ``dst``'s grid into ``src`` (px): DIS after registering ``src`` by ``m_dst_src``.

    Parameters
    ----------
    dst, src : (H, W, 3) uint8 RGB, one size
    m_dst_src : (2, 3) float
        Affine from dst px to src px (the identity when not registering): ``src`` is first
        resampled onto ``dst`` by it, so DIS only has to find the residual motion.
    preset : str
        DIS preset of :func:`facegeo.imageops.optflow.optical_flow_map`.

    Returns
    -------
    (H, W, 2) float32
        For each pixel of ``dst``, its position in ``src`` (px).
    """
    from .optflow import optical_flow_map

    size = dst.shape[:2]
    pre = _affine_map(m_dst_src, size)
    src_in_dst = warp(src, pre, border="replicate")
    residual = optical_flow_map(dst, src_in_dst, preset=preset)   # dst px -> src_in_dst px
    return warp(pre, residual, border="replicate")                   # compose: dst px -> src px


def _partial_map(disp, t: float, iterations: int) -> np.ndarray:
    """Backward map of pixels pushed forward by ``t`` of their displacement ``disp (H, W, 2)``.

    Solves ``x + t disp(x) = y`` for every frame pixel ``y`` by fixed-point iteration
    (``x <- y - t disp(x)``, ``disp`` sampled bilinearly); returns ``x``.
    """
    ident = _affine_map(_IDENTITY, disp.shape[:2])
    x = ident - np.float32(t) * disp
    for _ in range(iterations):
        x = ident - np.float32(t) * warp(disp, x, border="replicate")
    return x


def flow_morph(a, b, la, lb, times, *, preset: str = "medium", iterations: int = 3) -> np.ndarray:
    """Optical-flow morph: each image pushed along its dense flow to the other, then dissolved.

    The flows ``a -> b`` and ``b -> a`` come from :func:`facegeo.imageops.optflow.optical_flow_map`
    (OpenCV DIS). With landmarks, ``b`` is first registered onto ``a`` (and ``a`` onto ``b``) by
    their least-squares similarity and the flow finds the rest, which keeps large motions
    within DIS's reach. At ``t`` each pixel of ``a`` has moved by ``t`` of its displacement and
    each pixel of ``b`` by ``1 - t`` of its own; the frame's backward maps invert those pushes
    by fixed-point iteration.

    Parameters
    ----------
    a, b : (H, W, 3) uint8, RGB, one size
    la, lb : (k, 2) float px, or None for both (no registration)
    times : (T,) float in [0, 1]
    preset : str
        DIS preset passed to ``optical_flow_map``.
    iterations : int
        Fixed-point iterations of the inversion (0: the first-order map ``y - t disp(y)``).

    Returns
    -------
    (T, H, W, 3) uint8
    """
    a, b, la, lb, times = check_morph_inputs(a, b, la, lb, times)
    ident = _affine_map(_IDENTITY, a.shape[:2])
    if la is None:
        m_ab = m_ba = _IDENTITY
    else:
        m_ab = similarity_from_landmarks(la, lb)
        m_ba = _invert(m_ab)
    inner = (times > 0) & (times < 1)
    if inner.any():
        disp_a = registered_flow(a, b, m_ab, preset) - ident   # a px -> its b correspondence
        disp_b = registered_flow(b, a, m_ba, preset) - ident
    warps = lambda t: (_partial_map(disp_a, t, iterations), _partial_map(disp_b, 1.0 - t, iterations))
    return _frames(a, b, times, warps)


BASELINES = {"crossfade": crossfade_morph, "mesh": mesh_morph, "flow": flow_morph}
"""Name -> 2D baseline, each ``(a, b, la, lb, times) -> (T, H, W, 3) uint8``."""
