"""Dense optical flow between two images (OpenCV DIS), as a backward map.

Used where no 3D model speaks for the pixels: the background and hair around a face in video
editing, morphing and stitching (thesis chapters 4 and 5), joined to the face's model-driven map
by :func:`facegeo.flow.boundary.blend_face_map`.
"""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError, UnknownNameError

__all__ = ["optical_flow_map", "PRESETS"]

PRESETS = ("ultrafast", "fast", "medium")
"""DIS presets (``cv2.DISOPTICAL_FLOW_PRESET_*``), from coarse and fast to fine and slow."""


def _grey(name: str, image) -> np.ndarray:
    import cv2

    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        arr = cv2.cvtColor(np.ascontiguousarray(arr[..., :3]), cv2.COLOR_RGB2GRAY) if arr.dtype == np.uint8 else \
            arr[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    if arr.ndim != 2 or arr.size == 0:
        raise ShapeError(f"{name}: expected an (H, W) or (H, W, 3) image, got shape {tuple(np.shape(image))}")
    if arr.dtype != np.uint8:
        a = arr.astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise ShapeError(f"{name}: contains NaN or infinite values")
        scale = 255.0 if a.max(initial=0.0) <= 1.0 else 1.0
        arr = np.clip(np.rint(a * scale), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(arr)


def optical_flow_map(dst, src, *, preset: str = "medium") -> np.ndarray:
    """Backward map into ``src`` that makes it look like ``dst``: ``warp(src, m) ~ dst``.

    Parameters
    ----------
    dst, src : (H, W) or (H, W, 3) arrays of one size
        RGB or grey images (uint8, or floats in [0, 1] or [0, 255]).
    preset : {"ultrafast", "fast", "medium"}
        DIS preset (:data:`PRESETS`).

    Returns
    -------
    (H, W, 2) float32
        Absolute ``src`` coordinates (x, y) in pixels for every ``dst`` pixel
        (:mod:`facegeo.imageops.warp`'s convention).

    Raises
    ------
    ShapeError
        Images of different sizes, or not images.
    UnknownNameError
        An unknown preset.
    """
    import cv2

    if preset not in PRESETS:
        raise UnknownNameError(f"preset: unknown {preset!r}; known: {', '.join(PRESETS)}")
    a, b = _grey("dst", dst), _grey("src", src)
    if a.shape != b.shape:
        raise ShapeError(f"dst and src differ in size: {a.shape[1]}x{a.shape[0]} and {b.shape[1]}x{b.shape[0]}")
    dis = cv2.DISOpticalFlow_create(PRESETS.index(preset))
    flow = dis.calc(a, b, None)                       # a(x) ~ b(x + flow(x))
    h, w = a.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    flow[..., 0] += xs
    flow[..., 1] += ys
    return flow
