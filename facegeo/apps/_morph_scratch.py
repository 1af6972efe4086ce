"""SCRATCH (delete when main's "flow.boundary:" lands): stand-ins with the lead's signatures."""

from __future__ import annotations

import numpy as np


def optical_flow_map(dst, src, *, preset="medium"):
    import cv2

    from ..flow.fields import flow_to_map

    def grey(im):
        im = np.asarray(im)
        if im.dtype != np.uint8:
            im = np.clip(im, 0, 255).astype(np.uint8)
        return cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) if im.ndim == 3 else im

    p = {"ultrafast": 0, "fast": 1, "medium": 2}[preset]
    dis = cv2.DISOpticalFlow_create(p)
    return flow_to_map(dis.calc(grey(dst), grey(src), None))


def blend_face_map(face_map, face_valid, outer_map, *, band=None):
    import cv2

    valid = np.asarray(face_valid, bool)
    ys, xs = np.nonzero(valid)
    size = max(np.ptp(ys), np.ptp(xs)) if ys.size else 10
    band = band or 0.1 * size
    inner = np.where(valid[..., None], face_map, outer_map)
    wgt = cv2.GaussianBlur(valid.astype(np.float32), (0, 0), band / 3)[..., None]
    wgt = np.where(valid[..., None], 1.0, wgt)
    return (wgt * inner + (1 - wgt) * outer_map).astype(np.float32)


def limit_displacement(map, reference, max_px):
    d = map - reference
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    f = np.minimum(1.0, max_px / np.maximum(n, 1e-9))
    return (reference + d * f).astype(np.float32)
