"""Reading and writing 68-point landmark files (iBUG ``.pts`` and menpo ``.ljson``).

In memory, landmarks are ``(68, 2)`` float64 ``(x, y)`` pixel coordinates, 0-based (the centre of
the top-left pixel is (0, 0)), iBUG-68 order.

File formats
------------
``.pts`` (iBUG / 300-W)
    ``version: 1``, ``n_points: 68``, then ``{``, one ``x y`` pair per line, ``}``. Coordinates are
    1-based (Matlab convention, as in the 300-W release and menpo's reader): 1 is subtracted on
    reading and added on writing.
``.ljson`` (menpo landmark JSON)
    Version 2 (what menpo writes)::

        {"version": 2,
         "landmarks": {"points": [[y, x], ...], "connectivity": [[i, j], ...]},
         "labels": [{"label": "jaw", "mask": [0, 1, ...]}, ...]}

    Points are stored in menpo's axis order, which for images is ``(y, x)`` (row first), and are
    0-based like menpo's images; ``null`` marks a missing point. ``connectivity`` is optional,
    ``labels`` may be empty. Version 3 nests one such ``{"landmarks", "labels"}`` dict per group
    under ``"groups": {name: ...}``; version 1 lists groups as
    ``{"label", "landmarks": [{"point": [y, x]}, ...]}``. All three are read; version 2 is written,
    with the landmark groups of :data:`facegeo.landmarks.definition.GROUPS` as labels.

    facegeo adds an optional per-point ``"visible": [true, false, ...]`` list beside ``"points"``
    (68 booleans; false = occluded or outside the image, as the sparse registration flags it);
    readers that do not know it ignore it. :func:`read_visibility` reads it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_open
from ..validate import check_array
from .definition import GROUPS, N_LANDMARKS

__all__ = ["read_landmarks", "write_landmarks", "check_landmarks", "read_visibility"]

_FORMATS = (".pts", ".ljson")


def _format_of(path: Path) -> str:
    ext = path.suffix.lower()
    if ext not in _FORMATS:
        raise InputError(f"{path}: unknown landmark file extension {ext!r}; supported: {', '.join(_FORMATS)}")
    return ext


def _count_error(path, found: int) -> InputError:
    return InputError(f"{path}: found {found} landmark points, expected {N_LANDMARKS}")


def _parse_pts(path: Path, text: str) -> np.ndarray:
    lines = text.splitlines()
    header_n = None
    start = None
    for i, line in enumerate(lines):
        s = line.strip()
        if s.startswith("{"):
            start = i
            break
        if s.lower().startswith("n_points"):
            try:
                header_n = int(s.split(":", 1)[1])
            except (IndexError, ValueError):
                raise InputError(f"{path}: line {i + 1}: malformed header {s!r} (expected 'n_points: 68')") from None
    if start is None:
        raise InputError(f"{path}: missing opening brace '{{' before the point list")
    points = []
    end = None
    for i in range(start + 1, len(lines)):
        s = lines[i].strip()
        if not s:
            continue
        if s.startswith("}"):
            end = i
            break
        fields = s.split()
        if len(fields) != 2:
            raise InputError(f"{path}: line {i + 1}: expected two numbers 'x y', got {s!r}")
        try:
            x, y = float(fields[0]), float(fields[1])
        except ValueError:
            raise InputError(f"{path}: line {i + 1}: malformed number in {s!r}") from None
        if not (np.isfinite(x) and np.isfinite(y)):
            raise InputError(f"{path}: line {i + 1}: non-finite coordinate in {s!r}")
        points.append((x, y))
    if end is None:
        raise InputError(f"{path}: missing closing brace '}}' after the point list")
    if header_n is not None and header_n != len(points):
        raise InputError(f"{path}: header says n_points: {header_n} but found {len(points)} points, "
                         f"expected {N_LANDMARKS}")
    if len(points) != N_LANDMARKS:
        raise _count_error(path, len(points))
    return np.asarray(points, dtype=np.float64) - 1.0


def _ljson_points(path: Path, data: dict) -> list:
    version = data.get("version")
    try:
        if version == 2:
            return data["landmarks"]["points"]
        if version == 3:
            groups = data["groups"]
            if len(groups) == 1:
                (group,) = groups.values()
            else:
                fits = [k for k, g in groups.items() if len(g["landmarks"]["points"]) == N_LANDMARKS]
                if len(fits) != 1:
                    raise InputError(f"{path}: ljson v3 file has groups {list(groups)}; cannot tell which "
                                     f"holds the {N_LANDMARKS} landmarks")
                group = groups[fits[0]]
            return group["landmarks"]["points"]
        if version == 1:
            return [p["point"] for g in data["groups"] for p in g["landmarks"]]
    except (KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"{path}: malformed ljson version {version}: missing or wrong key ({exc})") from None
    raise InputError(f"{path}: unknown ljson version {version!r}; supported: 1, 2, 3")


def _parse_ljson(path: Path, text: str) -> np.ndarray:
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, RecursionError, ValueError) as exc:  # ValueError: int-digit limit
        raise InputError(f"{path}: not valid JSON ({type(exc).__name__}: {str(exc)[:200]})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object at the top level")
    points = _ljson_points(path, data)
    if not isinstance(points, list):
        raise InputError(f"{path}: 'points' must be a list of [y, x] pairs")
    if len(points) != N_LANDMARKS:
        raise _count_error(path, len(points))
    out = np.empty((N_LANDMARKS, 2))
    for i, p in enumerate(points):
        if not isinstance(p, list) or len(p) != 2:
            raise InputError(f"{path}: point {i}: expected a [y, x] pair, got {p!r}")
        if p[0] is None or p[1] is None:
            raise InputError(f"{path}: point {i} is missing (null)")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p):
            raise InputError(f"{path}: point {i}: malformed number in {p!r}")
        try:
            out[i] = (float(p[1]), float(p[0]))  # menpo (y, x) -> (x, y)
        except OverflowError:
            raise InputError(f"{path}: point {i}: number too large") from None
    if not np.all(np.isfinite(out)):
        raise InputError(f"{path}: non-finite coordinates")
    return out


def read_landmarks(path) -> np.ndarray:
    """Read a 68-point landmark file; the format follows the extension (``.pts``, ``.ljson``).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    (68, 2) float64
        ``(x, y)`` pixel coordinates, 0-based, iBUG-68 order.

    Raises
    ------
    InputError
        Unknown extension, unreadable file, malformed content or a point count other than 68.
    """
    path = Path(path)
    fmt = _format_of(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read landmark file ({exc})") from None
    return _parse_pts(path, text) if fmt == ".pts" else _parse_ljson(path, text)


def _ljson_text(lm: np.ndarray, visible=None, eyes=None) -> str:
    data = {
        "version": 2,
        "landmarks": {"points": [[float(y), float(x)] for x, y in lm]},
        "labels": [{"label": name, "mask": list(r)} for name, r in GROUPS.items()],
    }
    if visible is not None:
        data["landmarks"]["visible"] = [bool(v) for v in visible]
    if eyes is not None:
        centres, confidence = eyes
        data["eye_centres"] = {"order": ["right_eye", "left_eye"],
                               "points": [[float(y), float(x)] for x, y in centres],
                               "confidence": [float(c) for c in confidence]}
    return json.dumps(data, indent=1)


def read_visibility(path):
    """The per-point ``"visible"`` list of a facegeo ``.ljson`` file: ``(68,)`` bool, or None when absent.

    Raises InputError on a malformed list (not 68 booleans) or a file :func:`read_landmarks` rejects.
    """
    path = Path(path)
    read_landmarks(path)
    if _format_of(path) != ".ljson":
        return None
    data = json.loads(path.read_text(encoding="utf-8"))
    vis = data.get("landmarks", {}).get("visible") if isinstance(data.get("landmarks"), dict) else None
    if vis is None:
        return None
    if not isinstance(vis, list) or len(vis) != N_LANDMARKS or not all(isinstance(v, bool) for v in vis):
        raise InputError(f"{path}: 'visible' must be a list of {N_LANDMARKS} booleans")
    return np.array(vis, dtype=bool)


def read_eye_centres(path):
    """The ``"eye_centres"`` of a facegeo ``.ljson`` file: ``((2, 2) float64 (x, y) px, (2,) confidence)``
    (rows: right eye, left eye), or None when absent. Raises InputError on a malformed entry."""
    path = Path(path)
    read_landmarks(path)
    if _format_of(path) != ".ljson":
        return None
    eyes = json.loads(path.read_text(encoding="utf-8")).get("eye_centres")
    if eyes is None:
        return None
    try:
        pts = np.array(eyes["points"], dtype=np.float64)[:, ::-1]
        conf = np.array(eyes["confidence"], dtype=np.float64)
    except (KeyError, TypeError, ValueError, IndexError, OverflowError):
        raise InputError(f"{path}: malformed 'eye_centres'") from None
    if pts.shape != (2, 2) or conf.shape != (2,) or not (np.isfinite(pts).all() and np.isfinite(conf).all()):
        raise InputError(f"{path}: 'eye_centres' must hold 2 finite points and 2 confidences")
    return np.ascontiguousarray(pts), conf


def _pts_text(lm: np.ndarray) -> str:
    rows = "".join(f"{x!r} {y!r}\n" for x, y in (lm + 1.0).tolist())
    return f"version: 1\nn_points: {N_LANDMARKS}\n{{\n{rows}}}\n"


def write_landmarks(path, landmarks, *, visible=None, eye_centres=None) -> Path:
    """Write ``(68, 2)`` 0-based landmarks atomically; the format follows the extension.

    The text goes to a temporary file in the same folder, which then replaces ``path``, so a reader
    never sees a partial file. Values round-trip through :func:`read_landmarks` to ~1e-12 px.

    Parameters
    ----------
    path : str or Path
        ``.pts`` (written 1-based) or ``.ljson`` (menpo version 2, ``(y, x)`` order).
    landmarks : (68, 2) float
        ``(x, y)`` pixel coordinates, 0-based.
    visible : (68,) bool, optional
        Per-point visibility, stored in ``.ljson`` files (``.pts`` has no place for it).
    eye_centres : ((2, 2) float px, (2,) float), optional
        Eye centres (rows: the subject's right eye, iBUG 36-41, then the left, 42-47; ``(x, y)``)
        and their confidences in [0, 1], stored in ``.ljson`` files as ``"eye_centres"`` (points
        in menpo ``(y, x)`` order, like the landmarks); :func:`read_eye_centres` reads them.

    Returns
    -------
    Path
    """
    path = Path(path)
    fmt = _format_of(path)
    lm = check_array("landmarks", landmarks, (N_LANDMARKS, 2))
    vis = None if visible is None else check_array("visible", visible, (N_LANDMARKS,), bool)
    eyes = None
    if eye_centres is not None:
        eyes = (check_array("eye_centres", eye_centres[0], (2, 2)), check_array("eye confidence", eye_centres[1], (2,)))
    text = _pts_text(lm) if fmt == ".pts" else _ljson_text(lm, vis, eyes)
    with atomic_open(path, "w") as f:
        f.write(text)
    return path


def check_landmarks(landmarks, image_shape) -> np.ndarray:
    """Validate landmarks against an image: ``(68, 2)`` finite and inside the image.

    A point is inside when ``-0.5 <= x <= W - 0.5`` and ``-0.5 <= y <= H - 0.5`` (the image area,
    pixel centres at integers).

    Parameters
    ----------
    landmarks : (68, 2) float
        0-based ``(x, y)`` pixel coordinates.
    image_shape : tuple
        ``(H, W)`` or ``(H, W, C)``, as ``image.shape``.

    Returns
    -------
    (68, 2) float64 C-contiguous copy of ``landmarks``.

    Raises
    ------
    ShapeError
        Wrong shape or non-finite values.
    InputError
        Points outside the image; the message lists their 0-based indices and coordinates.
    """
    lm = check_array("landmarks", landmarks, (N_LANDMARKS, 2))
    try:
        h, w = int(image_shape[0]), int(image_shape[1])
    except Exception:
        raise InputError(f"image_shape: expected (H, W) or (H, W, C), got {image_shape!r}") from None
    if h <= 0 or w <= 0:
        raise InputError(f"image_shape: expected positive sizes, got {(h, w)}")
    bad = np.flatnonzero((lm[:, 0] < -0.5) | (lm[:, 0] > w - 0.5) | (lm[:, 1] < -0.5) | (lm[:, 1] > h - 0.5))
    if bad.size:
        shown = ", ".join(f"{i} ({lm[i, 0]:.1f}, {lm[i, 1]:.1f})" for i in bad[:10])
        more = f" and {bad.size - 10} more" if bad.size > 10 else ""
        raise InputError(f"landmarks: {bad.size} point(s) outside the {w}x{h} image (0-based index (x, y)): "
                         f"{shown}{more}")
    return lm
