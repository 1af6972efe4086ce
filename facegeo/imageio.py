"""Reading photos and video frames as RGB arrays, with clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError, ShapeError

__all__ = ["load_image", "read_video_frames"]


def load_image(image) -> np.ndarray:
    """Image as a C-contiguous uint8 array: ``(H, W, 3)`` RGB or ``(H, W)`` grayscale.

    Parameters
    ----------
    image : str, Path or ndarray
        A file path (read with OpenCV, returned as RGB), or an ``(H, W)`` / ``(H, W, 3)`` /
        ``(H, W, 4)`` uint8 array (RGB(A); alpha is dropped).

    Raises
    ------
    InputError
        Missing, unreadable or non-image file.
    ShapeError
        Array of the wrong dtype or shape.
    """
    if isinstance(image, (str, Path)):
        import cv2

        path = Path(image)
        if not path.is_file():
            raise InputError(f"{path}: image file not found")
        arr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if arr is None:
            raise InputError(f"{path}: cannot read image file (not an image, or unreadable)")
        return np.ascontiguousarray(arr[:, :, ::-1])
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ShapeError(f"image: expected dtype uint8, got {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 4:
        arr = arr[:, :, :3]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)) or min(arr.shape[:2]) == 0:
        raise ShapeError(f"image: expected shape (H, W) or (H, W, 3), got {arr.shape}")
    return np.ascontiguousarray(arr)


def read_video_frames(path, indices) -> list[np.ndarray]:
    """Frames ``indices`` (0-based, any order) of a video file as ``(H, W, 3)`` uint8 RGB arrays.

    Decodes sequentially (seeking in WebM is not frame-exact), so the cost grows with the
    largest index.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: video file not found")
    wanted = sorted({int(i) for i in indices})
    if not wanted or wanted[0] < 0:
        raise InputError(f"frame indices must be non-negative, got {list(indices)}")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"{path}: cannot open video file")
    frames, i = {}, 0
    try:
        while i <= wanted[-1]:
            ok, frame = cap.read()
            if not ok:
                raise InputError(f"{path}: has only {i} frames, frame {wanted[-1]} asked for")
            if i in wanted:
                frames[i] = np.ascontiguousarray(frame[:, :, ::-1])
            i += 1
    finally:
        cap.release()
    return [frames[int(k)] for k in indices]
