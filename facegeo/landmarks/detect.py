"""68-point landmark detection with dlib (optional extra ``facegeo[detect]``).

Backend: dlib's HOG + linear SVM frontal face detector, then its ensemble-of-regression-trees
shape predictor ``shape_predictor_68_face_landmarks.dat`` (shipped by the PyPI package
``face-recognition-models``). The predictor was trained on iBUG 300-W; its training data carries
non-commercial terms, which is why it is an optional extra. dlib is imported lazily, on the first
call, so ``import facegeo.landmarks`` stays light; the detector and the predictor are loaded once
per process (:func:`load_backend`; the predictor's 100 MB file takes 2-4 s to read).

Output follows facegeo's conventions: ``(68, 2)`` float64 ``(x, y)`` pixel coordinates, 0-based
(the centre of the top-left pixel is (0, 0)), iBUG-68 order. dlib's parts are whole pixels.

Steering (:func:`locate_face`): every face found is reported (:class:`Face`: box, detector score,
the upsampling it was found at); one is chosen (the largest, or ``face_index``); and when no face
is found, ``face_index`` is out of range, or the chosen face is small (:data:`SMALL_EYE_DISTANCE`
px between the eye centres), the detector runs once more with one more upsampling step.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, MissingDependencyError
from ..imageio import load_image
from .definition import N_LANDMARKS

__all__ = ["Face", "Detection", "MAX_DETECT_PIXELS", "SMALL_EYE_DISTANCE", "detect_all", "detect_faces", "detect_landmarks",
           "eye_distance", "load_backend", "locate_face", "load_image", "predict_landmarks"]

_INSTALL_HINT = "pip install 'facegeo[detect]'  (installs dlib-bin and face-recognition-models)"

SMALL_EYE_DISTANCE = 50.0
"""Eye-centre distance (px) under which :func:`locate_face` retries with one more upsampling step.

Not a limit of the detector: on the six annotated photos of ``faces/`` scaled down, clean frontal
faces are found at ``upsample=1`` down to about 12 px between the eye centres (at 2: about 7 px),
and dlib's box is about 2.3 times that distance. Misses of larger faces come from pose, light or
occlusion, where a finer pass can still succeed: on a real photo with two people the default
pass missed the main face (about 45 px between the eyes) and returned the other person's, and
upsampling once more found it (issue 13). 50 px covers that case; below it a second pass is
worth its cost (about 4x the first: ~1 s on a 360x288 frame on a loaded 2-core machine). The
franck video frames (about 56 px) stay above it, so a transfer on them runs a single pass."""


@dataclass(frozen=True)
class Face:
    """One face found by the detector.

    Attributes
    ----------
    box : tuple of 4 int
        ``(left, top, right, bottom)`` pixel coordinates, right/bottom inclusive (dlib's convention).
    score : float
        The detector's SVM score (larger = more confident; dlib reports faces above 0).
    upsample : int
        How many 2x upsampling steps the detector ran with when it found this face.
    """

    box: tuple
    score: float
    upsample: int

    @property
    def width(self) -> int:
        """Box width in px."""
        return self.box[2] - self.box[0] + 1

    @property
    def height(self) -> int:
        """Box height in px."""
        return self.box[3] - self.box[1] + 1

    def describe(self) -> str:
        """``WxH at (left, top), score S`` for messages."""
        return f"{self.width}x{self.height} px at ({self.box[0]}, {self.box[1]}), score {self.score:.2f}"


@dataclass(frozen=True)
class Detection:
    """What :func:`locate_face` found and chose.

    Attributes
    ----------
    faces : tuple of Face
        Every face of the pass that was used, largest first.
    index : int
        The chosen face's index in ``faces``.
    landmarks : (68, 2) float64
        Its landmarks, ``(x, y)`` px, 0-based, iBUG-68 order.
    upsample : int
        Upsampling of the pass that was used.
    retry : str or None
        Why a second pass ran (None: it did not).
    first_faces : tuple of Face
        The faces of the first pass (the same as ``faces`` without a retry).
    first_upsample : int
        Upsampling of the first pass.
    """

    faces: tuple
    index: int
    landmarks: np.ndarray
    upsample: int
    retry: str | None
    first_faces: tuple
    first_upsample: int

    @property
    def face(self) -> Face:
        """The chosen face."""
        return self.faces[self.index]

    def report(self, what: str = "image") -> list[str]:
        """Lines for stderr: the retry (if any), the count, each box, the choice and a warning for several faces."""
        lines = []
        if self.retry:
            lines.append(f"{what}: {self.retry} at upsample {self.first_upsample} ({len(self.first_faces)} face(s)); "
                         f"retried at upsample {self.first_upsample + 1}"
                         + ("" if self.upsample > self.first_upsample else ", which found none: kept the first pass"))
        lines.append(f"{what}: {len(self.faces)} face(s) found at upsample {self.upsample} (largest first):")
        for i, f in enumerate(self.faces):
            mark = "  <- chosen" if i == self.index else ""
            lines.append(f"  [{i}] {f.describe()}{mark}")
        if len(self.faces) > 1:
            lines.append(f"warning: {what} has {len(self.faces)} faces; using face {self.index} "
                         f"(eye distance {eye_distance(self.landmarks):.0f} px); pick another with the face-index option"
                         + (f" and --upsample {self.upsample}" if self.retry else ""))
        return lines


def _predictor_file() -> Path:
    """Path of face-recognition-models' 68-point model, found without importing that package.

    Its ``__init__`` imports ``pkg_resources`` (0.3-0.5 s of start-up) only to build this path.
    """
    import importlib.util

    try:
        spec = importlib.util.find_spec("face_recognition_models")
    except (ImportError, ValueError) as exc:
        spec, reason = None, str(exc)
    else:
        reason = "no module named 'face_recognition_models'"
    if spec is None or not spec.submodule_search_locations:
        raise MissingDependencyError("landmark detection needs the 68-point model from "
                                     f"face-recognition-models, which is not installed ({reason}); "
                                     f"{_INSTALL_HINT}")
    return Path(list(spec.submodule_search_locations)[0]) / "models" / "shape_predictor_68_face_landmarks.dat"


@functools.lru_cache(maxsize=1)
def _backend():
    """``(dlib module, face detector, shape predictor)``, loaded once per process."""
    try:
        import dlib
    except ImportError as exc:
        raise MissingDependencyError(f"landmark detection needs dlib, which is not installed ({exc}); "
                                     f"{_INSTALL_HINT}") from exc
    model = _predictor_file()
    if not model.is_file():
        raise MissingDependencyError(f"68-point model file not found at {model}; {_INSTALL_HINT}")
    return dlib, dlib.get_frontal_face_detector(), dlib.shape_predictor(str(model))


def load_backend() -> float:
    """Load dlib, its face detector and the 68-point predictor (once per process).

    Returns
    -------
    float
        Seconds this call took (about 0 once loaded).

    Raises
    ------
    MissingDependencyError
        dlib or the model is not installed.
    """
    t0 = time.perf_counter()
    _backend()
    return time.perf_counter() - t0


MAX_DETECT_PIXELS = 1 << 26
"""Largest upsampled image (px) the detector is given: 67 Mpx, e.g. a 2048x2048 photo at upsample 2."""


def _upsampled_pixels(img: np.ndarray, upsample: int) -> int:
    return img.shape[0] * img.shape[1] * 4 ** upsample


def _check_upsample(upsample, img: np.ndarray) -> int:
    if isinstance(upsample, bool) or int(upsample) != upsample or upsample < 0:
        raise InputError(f"upsample: expected a non-negative integer, got {upsample!r}")
    if _upsampled_pixels(img, int(upsample)) > MAX_DETECT_PIXELS:
        raise InputError(f"upsample {upsample}: the {img.shape[1]}x{img.shape[0]} image would become "
                         f"{_upsampled_pixels(img, int(upsample)) / 1e6:.1f} Mpx for the detector "
                         f"(at most {MAX_DETECT_PIXELS / 1e6:.0f} Mpx); use a smaller upsample")
    return int(upsample)


def _run(img: np.ndarray, upsample: int) -> list:
    """``[(Face, dlib rectangle)]`` found in ``img``, largest first (ties by position)."""
    _, detector, _ = _backend()
    rects, scores, _ = detector.run(img, _check_upsample(upsample, img), 0.0)
    found = [(Face((r.left(), r.top(), r.right(), r.bottom()), float(s), int(upsample)), r)
             for r, s in zip(rects, scores)]
    found.sort(key=lambda fr: (-fr[1].area(), fr[1].top(), fr[1].left()))
    return found


def detect_all(image, *, upsample: int = 1) -> list:
    """Every face dlib's HOG detector finds, largest first.

    Parameters
    ----------
    image : path or uint8 array
        See :func:`load_image`.
    upsample : int
        How many times the detector doubles the image first (each step costs about 4x the time;
        see :data:`SMALL_EYE_DISTANCE` for the sizes found).

    Returns
    -------
    list of Face
        Sorted by box area, largest first (ties by top, then left); may be empty.
    """
    return [f for f, _ in _run(load_image(image), upsample)]


def detect_faces(image, *, upsample: int = 1) -> np.ndarray:
    """Face boxes of :func:`detect_all` as an array.

    Returns
    -------
    (k, 4) int64
        ``(left, top, right, bottom)`` pixel coordinates, right/bottom inclusive (dlib's
        convention); ``k`` may be 0. Sorted by box area, largest first.
    """
    return np.array([f.box for f in detect_all(image, upsample=upsample)], dtype=np.int64).reshape(-1, 4)


def eye_distance(landmarks) -> float:
    """Distance in px between the eye centres (means of iBUG points 36-41 and 42-47) of ``(68, 2)`` landmarks."""
    lm = np.asarray(landmarks, dtype=np.float64)
    return float(np.linalg.norm(lm[36:42].mean(axis=0) - lm[42:48].mean(axis=0)))


def _predict(img: np.ndarray, rect) -> np.ndarray:
    _, _, predictor = _backend()
    shape = predictor(img, rect)
    if shape.num_parts != N_LANDMARKS:
        raise InputError(f"shape predictor returned {shape.num_parts} points, expected {N_LANDMARKS}")
    return np.array([(p.x, p.y) for p in shape.parts()], dtype=np.float64)


def predict_landmarks(image, box) -> np.ndarray:
    """68 landmarks of the face in ``box`` (as :attr:`Face.box`: left, top, right, bottom px, inclusive).

    Only dlib's shape predictor runs (about 1-3 ms), not the face detector: for a box that
    :func:`detect_all` found, or one a tracker carries along a video.

    Returns
    -------
    (68, 2) float64
        ``(x, y)`` px, 0-based, iBUG-68 order.
    """
    dlib, _, _ = _backend()
    left, top, right, bottom = (int(round(v)) for v in box)
    if right < left or bottom < top:
        raise InputError(f"box: expected (left, top, right, bottom) with right >= left and bottom >= top, got {box}")
    return _predict(load_image(image), dlib.rectangle(left, top, right, bottom))


def _check_index(face_index, n: int) -> int:
    index = 0 if face_index is None else face_index
    if isinstance(index, bool) or int(index) != index or not 0 <= index < n:
        raise InputError(f"face_index {face_index!r} is out of range: found {n} face(s), "
                         f"valid indices 0..{n - 1}")
    return int(index)


def locate_face(image, *, face_index: int | None = None, upsample: int = 1, retry: bool = True,
                small: float = SMALL_EYE_DISTANCE) -> Detection:
    """Find every face, choose one and return its landmarks, with one automatic retry.

    The first pass runs at ``upsample``. With ``retry``, a second pass at ``upsample + 1`` runs
    when the first found no face, when ``face_index`` is out of its range, or when the chosen
    face's eye-centre distance is below ``small`` px, unless the upsampled image would exceed
    :data:`MAX_DETECT_PIXELS`; its faces are used when it finds any (the indices then refer to its
    list, which :attr:`Detection.faces` holds).

    Parameters
    ----------
    image : path or uint8 array
        See :func:`load_image`.
    face_index : int, optional
        Which face, largest first; default 0 (the largest).
    upsample : int
        Upsampling of the first pass (see :func:`detect_all`).
    retry : bool
        Allow the second pass.
    small : float
        Eye-centre distance (px) below which the chosen face counts as small.

    Returns
    -------
    Detection

    Raises
    ------
    InputError
        No face found, ``face_index`` out of range (the message says how many were found), or
        the upsampled image above :data:`MAX_DETECT_PIXELS`.
    MissingDependencyError
        dlib or the model is not installed.
    """
    img = load_image(image)
    found = _run(img, upsample)
    first = tuple(f for f, _ in found)
    index = landmarks = None
    reason = None
    if not found:
        reason = "no face found"
    else:
        try:
            index = _check_index(face_index, len(found))
        except InputError:
            reason = f"face {face_index} asked for but only {len(found)} found"
        else:
            landmarks = _predict(img, found[index][1])
            if eye_distance(landmarks) < small:
                reason = f"chosen face is small ({eye_distance(landmarks):.0f} px between the eyes, < {small:g})"
    used = upsample
    if reason and retry and _upsampled_pixels(img, upsample + 1) > MAX_DETECT_PIXELS:
        retry, reason = False, None         # a finer pass would exceed the detector's pixel cap
    if reason and retry:
        again = _run(img, upsample + 1)
        if again:
            found, used, index, landmarks = again, upsample + 1, None, None
    if not found:
        tried = f"upsample={upsample}" + (f", then {upsample + 1}" if retry else "")
        raise InputError(f"no face found in the {img.shape[1]}x{img.shape[0]} image ({tried}); "
                         "try a larger upsample for small faces")
    if landmarks is None:
        index = _check_index(face_index, len(found))
        landmarks = _predict(img, found[index][1])
    return Detection(tuple(f for f, _ in found), index, landmarks, used, reason if reason and retry else None,
                     first, int(upsample))


def detect_landmarks(image, *, face_index: int | None = None, upsample: int = 1) -> np.ndarray:
    """68 landmarks of one face: the largest by default (no retry; see :func:`locate_face`).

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
    return locate_face(image, face_index=face_index, upsample=upsample, retry=False).landmarks
