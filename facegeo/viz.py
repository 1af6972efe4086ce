"""Pictures: colour-coded flow (Middlebury wheel), quiver plots, labelled panels, overlays, PNGs.

Images are RGB ``(H, W, 3)`` uint8 unless said otherwise; grayscale ``(H, W)`` and bool inputs
are accepted where an image is drawn on (bool -> 0 / 255).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError, ShapeError
from .fileio import atomic_open
from .validate import check_array

__all__ = ["color_wheel", "flow_to_color", "quiver", "panel", "save_png", "to_rgb", "draw_landmarks",
           "draw_wireframe", "draw_outline", "front_faces", "fit_overlay"]

# Segment lengths of the Middlebury colour wheel (Baker et al. 2011): red-yellow, yellow-green,
# green-cyan, cyan-blue, blue-magenta, magenta-red.
_SEGMENTS = (15, 6, 4, 11, 13, 6)


def color_wheel() -> np.ndarray:
    """``(55, 3)`` float64 RGB in [0, 1]: the Middlebury hue ring, starting at red."""
    anchors = np.array([[1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 1, 1], [0, 0, 1], [1, 0, 1]], float)
    rows = []
    for k, n in enumerate(_SEGMENTS):
        t = np.arange(n)[:, None] / n
        rows.append(anchors[k] * (1 - t) + anchors[(k + 1) % 6] * t)
    return np.concatenate(rows)


def flow_to_color(flow, max_magnitude: float | None = None, *, mask=None) -> np.ndarray:
    """Colour-code a flow with the Middlebury wheel: hue = direction, saturation = magnitude.

    Parameters
    ----------
    flow : (H, W, 2) float, pixels
    max_magnitude : float, optional
        Magnitude shown fully saturated (default: the largest finite magnitude). Larger ones are
        drawn saturated and darkened.
    mask : (H, W) bool, optional
        Pixels outside are drawn black (so are non-finite flows).

    Returns
    -------
    (H, W, 3) uint8 RGB. Zero flow is white; +x (right) is red, +y (down) orange-yellow,
    -x (left) cyan-blue, -y (up) blue-violet.
    """
    f = check_array("flow", flow, (None, None, 2), np.float64, finite=False)
    ok = np.isfinite(f).all(-1)
    if mask is not None:
        ok &= check_array("mask", mask, f.shape[:2], np.bool_)
    u = np.where(ok, f[..., 0], 0.0)
    v = np.where(ok, f[..., 1], 0.0)
    mag = np.hypot(u, v)
    if max_magnitude is None:
        max_magnitude = float(mag.max()) if mag.size else 0.0
    if not max_magnitude > 0:
        max_magnitude = 1.0
    rad = mag / max_magnitude
    wheel = color_wheel()
    n = len(wheel)
    # angle 0 at +x, increasing clockwise in the image (towards +y, i.e. down)
    a = np.arctan2(v, u) % (2 * np.pi) / (2 * np.pi) * n
    k0 = np.floor(a).astype(np.int64) % n
    k1 = (k0 + 1) % n
    t = (a - np.floor(a))[..., None]
    col = wheel[k0] * (1 - t) + wheel[k1] * t
    r = rad[..., None]
    out = np.where(r <= 1, 1 - np.minimum(r, 1) * (1 - col), col * 0.75)
    img = np.round(out * 255).astype(np.uint8)
    img[~ok] = 0
    return img


def to_rgb(image) -> np.ndarray:
    """Any ``(H, W)``, ``(H, W, 1|3|4)`` image (uint8, bool, or float in [0, 1]) -> RGB uint8 copy."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (1, 3, 4):
        img = img[..., :3] if img.shape[2] != 1 else img[..., 0]
    if img.ndim not in (2, 3) or img.shape[0] == 0 or img.shape[1] == 0:
        raise ShapeError(f"image: expected shape (H, W) or (H, W, 1|3|4), got {np.shape(image)}")
    if img.dtype == np.bool_:
        img = img.astype(np.uint8) * 255
    elif img.dtype.kind == "f":
        img = np.round(np.clip(np.nan_to_num(img), 0, 1) * 255).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.array(img, dtype=np.uint8, order="C", copy=True)


def quiver(image, flow, step: int = 16, *, mask=None, color=(255, 0, 0), scale: float = 1.0,
           thickness: int = 1) -> np.ndarray:
    """Arrows of ``flow`` every ``step`` pixels drawn on a copy of ``image`` (cv2).

    Parameters
    ----------
    image : (H, W[, c]) image, see :func:`to_rgb`
    flow : (H, W, 2) float, pixels; an arrow goes from ``p`` to ``p + scale * flow[p]``
    mask : (H, W) bool, optional; arrows only where True (and the flow is finite)
    """
    import cv2

    img = to_rgb(image)
    f = check_array("flow", flow, img.shape[:2] + (2,), np.float64, finite=False)
    if int(step) < 1:
        raise InputError(f"step: expected a positive integer, got {step}")
    step = int(step)
    ok = np.isfinite(f).all(-1)
    if mask is not None:
        ok &= check_array("mask", mask, img.shape[:2], np.bool_)
    h, w = img.shape[:2]
    for y in range(step // 2, h, step):
        for x in range(step // 2, w, step):
            if not ok[y, x]:
                continue
            dx, dy = f[y, x] * scale
            end = (int(round(x + dx)), int(round(y + dy)))
            if end == (x, y):
                cv2.circle(img, (x, y), 0, color, -1)
                continue
            cv2.arrowedLine(img, (x, y), end, color, thickness, cv2.LINE_AA, tipLength=0.3)
    return img


def panel(images, labels=None, *, pad: int = 4, font_scale: float = 0.5, background=(255, 255, 255)) -> np.ndarray:
    """Images side by side (tops aligned) with a text label above each; RGB uint8."""
    import cv2

    imgs = [to_rgb(im) for im in images]
    if not imgs:
        raise InputError("panel: no images")
    if labels is None:
        labels = [""] * len(imgs)
    labels = [str(s) for s in labels]
    if len(labels) != len(imgs):
        raise InputError(f"panel: {len(imgs)} images but {len(labels)} labels")
    font = cv2.FONT_HERSHEY_SIMPLEX
    text_h = 0
    if any(labels):
        text_h = max(cv2.getTextSize(s or " ", font, font_scale, 1)[0][1] for s in labels) + 2 * pad + 2
    h = max(im.shape[0] for im in imgs) + text_h + pad
    w = sum(im.shape[1] for im in imgs) + pad * (len(imgs) + 1)
    out = np.empty((h, w, 3), np.uint8)
    out[:] = background
    x = pad
    for im, s in zip(imgs, labels):
        if s:
            cv2.putText(out, s, (x, text_h - pad - 1), font, font_scale, (0, 0, 0), 1, cv2.LINE_AA)
        out[text_h: text_h + im.shape[0], x: x + im.shape[1]] = im
        x += im.shape[1] + pad
    return out


def save_png(path, image) -> Path:
    """Write an RGB (or grayscale / bool / float [0, 1]) image as PNG atomically. Returns the path."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 2 and img.dtype in (np.uint8, np.uint16):
        enc = img
    elif img.ndim == 3 and img.shape[2] == 4 and img.dtype == np.uint8:
        enc = cv2.cvtColor(img, cv2.COLOR_RGBA2BGRA)
    else:
        enc = cv2.cvtColor(to_rgb(img), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", enc)
    if not ok:
        raise InputError(f"cannot encode image of shape {img.shape} as PNG")
    path = Path(path)
    with atomic_open(path) as fh:
        fh.write(buf.tobytes())
    return path


def draw_landmarks(image, landmarks, color=(0, 255, 0), radius: int = 2, numbers: bool = False) -> np.ndarray:
    """Dots (and optionally 0-based indices) at ``landmarks (k, 2)`` pixels on a copy of ``image``."""
    import cv2

    img = to_rgb(image)
    pts = check_array("landmarks", landmarks, (None, 2), np.float64, finite=False)
    for i, (x, y) in enumerate(pts):
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        c = (int(round(x)), int(round(y)))
        cv2.circle(img, c, int(radius), color, -1, cv2.LINE_AA)
        if numbers:
            cv2.putText(img, str(i), (c[0] + radius + 1, c[1] - radius - 1), cv2.FONT_HERSHEY_SIMPLEX,
                        0.3, color, 1, cv2.LINE_AA)
    return img


def draw_wireframe(image, vertices_image, faces, color=(255, 255, 255), thickness: int = 1) -> np.ndarray:
    """Edges of the mesh (image-space ``vertices_image (n, 2|3)`` px) drawn on a copy of ``image``."""
    import cv2

    img = to_rgb(image)
    v = check_array("vertices_image", vertices_image, (None, None), np.float64)
    if v.shape[1] not in (2, 3):
        raise ShapeError(f"vertices_image: expected shape (*, 2) or (*, 3), got {v.shape}")
    from .validate import check_faces

    f = check_faces("faces", faces, len(v))
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    edges = np.unique(edges, axis=0)
    shift = 4  # sub-pixel precision of cv2 drawing
    p = np.round(v[:, :2] * (1 << shift)).astype(np.int32)
    lines = p[edges]  # (e, 2, 2)
    cv2.polylines(img, list(lines), False, color, thickness, cv2.LINE_AA, shift)
    return img


def draw_outline(image, mask, color=(255, 220, 0)) -> np.ndarray:
    """The inner boundary (1 px) of the ``(H, W)`` bool region ``mask`` drawn on a copy of ``image``."""
    import cv2

    img = to_rgb(image)
    region = np.asarray(mask, bool)
    if region.shape != img.shape[:2]:
        raise ShapeError(f"mask: expected shape {img.shape[:2]}, got {region.shape}")
    img[region ^ (cv2.erode(region.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)] = color
    return img


def front_faces(vertices_image, faces) -> np.ndarray:
    """The rows of ``faces (m, 3)`` whose image-space winding agrees with the majority (facing the camera)."""
    v = np.asarray(vertices_image)
    f = np.asarray(faces)
    a, b, c = (v[f[:, i], :2] for i in range(3))
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    sign = np.sign(area.sum()) or 1.0
    return f[area * sign > 0]


def fit_overlay(image, result, faces, landmarks, definition) -> np.ndarray:
    """A model fit drawn on its photo: wireframe, contour silhouette, jaw matches, landmarks.

    Parameters
    ----------
    image : (H, W[, C]) photo
    result : FitResult
        Its ``vertices_image (n, 3)`` px and ``landmark_vertices (68,)`` are drawn.
    faces : (m, 3) int
    landmarks : (68, 2) float, px
        The fitted landmarks (green); the model's landmark vertices are cyan, the jaw matches
        blue lines, the projected silhouette of the contour candidates magenta.
    definition : LandmarkDefinition
    """
    import cv2
    from scipy.spatial import ConvexHull

    img = to_rgb(image)
    vi = result.vertices_image
    img = (0.6 * img + 0.4 * draw_wireframe(img, vi, front_faces(vi, faces), color=(170, 170, 255))).astype(np.uint8)
    pts = vi[definition.contour_vertices, :2]
    try:
        hull = pts[ConvexHull(pts).vertices]
        cv2.polylines(img, [np.round(hull * 16).astype(np.int32)], True, (255, 0, 255), 1, cv2.LINE_AA, 4)
    except Exception:
        pass
    matched = vi[result.landmark_vertices, :2]
    for p, q in zip(landmarks[:17], matched[:17]):
        cv2.line(img, tuple(np.round(p * 16).astype(int)), tuple(np.round(q * 16).astype(int)), (255, 0, 0), 1,
                 cv2.LINE_AA, 4)
    img = draw_landmarks(img, matched, color=(255, 255, 0), radius=1)
    return draw_landmarks(img, landmarks, color=(0, 255, 0), radius=2)
