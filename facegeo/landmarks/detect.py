"""68-point landmark detection with dlib (optional extra ``facegeo[detect]``).

Backend: dlib's HOG + linear SVM frontal face detector, then its ensemble-of-regression-trees
shape predictor ``shape_predictor_68_face_landmarks.dat`` (shipped by the PyPI package
``face-recognition-models``). The predictor was trained on iBUG 300-W; its training data carries
non-commercial terms, which is why it is an optional extra. dlib is imported lazily, on the first
call, so ``import facegeo.landmarks`` stays light.

Output follows facegeo's conventions: ``(68, 2)`` float64 ``(x, y)`` pixel coordinates, 0-based
(the centre of the top-left pixel is (0, 0)), iBUG-68 order. dlib's parts are whole pixels.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from ..errors import InputError, MissingDependencyError
from ..imageio import load_image
from .definition import N_LANDMARKS

__all__ = ["detect_faces", "detect_landmarks", "load_image"]

_INSTALL_HINT = "pip install 'facegeo[detect]'  (installs dlib-bin and face-recognition-models)"


@functools.lru_cache(maxsize=1)
def _backend():
    """``(dlib module, face detector, shape predictor)``, loaded once."""
    try:
        import dlib
    except ImportError as exc:
        raise MissingDependencyError(f"landmark detection needs dlib, which is not installed ({exc}); "
                                     f"{_INSTALL_HINT}") from exc
    try:
        import face_recognition_models
    except ImportError as exc:
        raise MissingDependencyError("landmark detection needs the 68-point model from "
                                     f"face-recognition-models, which is not installed ({exc}); "
                                     f"{_INSTALL_HINT}") from exc
    model = Path(face_recognition_models.__file__).parent / "models" / "shape_predictor_68_face_landmarks.dat"
    if not model.is_file():
        raise MissingDependencyError(f"68-point model file not found at {model}; {_INSTALL_HINT}")
    return dlib, dlib.get_frontal_face_detector(), dlib.shape_predictor(str(model))


def _rectangles(dlib, detector, img: np.ndarray, upsample: int) -> list:
    if int(upsample) != upsample or upsample < 0:
        raise InputError(f"upsample: expected a non-negative integer, got {upsample!r}")
    rects = list(detector(img, int(upsample)))
    # Largest first; ties by position so that the order is deterministic.
    rects.sort(key=lambda r: (-r.area(), r.top(), r.left()))
    return rects


def detect_faces(image, *, upsample: int = 1) -> np.ndarray:
    """Face boxes found by dlib's HOG detector, largest first.

    Parameters
    ----------
    image : path or uint8 array
        See :func:`load_image`.
    upsample : int
        How many times the detector doubles the image first (finds faces down to ~40 px at 1,
        ~80 px at 0; each step costs about 4x the time).

    Returns
    -------
    (k, 4) int64
        ``(left, top, right, bottom)`` pixel coordinates, right/bottom inclusive (dlib's
        convention); ``k`` may be 0. Sorted by box area, largest first.
    """
    dlib, detector, _ = _backend()
    rects = _rectangles(dlib, detector, load_image(image), upsample)
    return np.array([[r.left(), r.top(), r.right(), r.bottom()] for r in rects], dtype=np.int64).reshape(-1, 4)


def detect_landmarks(image, *, face_index: int | None = None, upsample: int = 1) -> np.ndarray:
    """68 landmarks of one face: the largest by default.

    Parameters
    ----------
    image : path or uint8 array
        See :func:`load_image`.
    face_index : int, optional
        Which face, in the largest-first order of :func:`detect_faces`; default 0 (largest).
    upsample : int
        Passed to the detector (see :func:`detect_faces`).

    Returns
    -------
    (68, 2) float64
        ``(x, y)`` pixel coordinates, 0-based, iBUG-68 order. Points of a face cut by the image
        border may lie outside the image: :func:`facegeo.landmarks.io.check_landmarks` tells.

    Raises
    ------
    InputError
        No face found, or ``face_index`` out of range (the message says how many were found).
    MissingDependencyError
        dlib or the model is not installed (an ImportError; the message says what to install).
    """
    dlib, detector, predictor = _backend()
    img = load_image(image)
    rects = _rectangles(dlib, detector, img, upsample)
    if not rects:
        raise InputError(f"no face found in the {img.shape[1]}x{img.shape[0]} image (upsample={upsample}); "
                         "try a larger upsample for small faces")
    index = 0 if face_index is None else face_index
    if int(index) != index or not 0 <= index < len(rects):
        raise InputError(f"face_index {face_index!r} is out of range: found {len(rects)} face(s), "
                         f"valid indices 0..{len(rects) - 1}")
    shape = predictor(img, rects[int(index)])
    if shape.num_parts != N_LANDMARKS:
        raise InputError(f"shape predictor returned {shape.num_parts} points, expected {N_LANDMARKS}")
    return np.array([(p.x, p.y) for p in shape.parts()], dtype=np.float64)
