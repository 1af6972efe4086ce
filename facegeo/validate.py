"""One validator for array arguments: names the argument and shows expected vs actual."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import InputError, ShapeError

__all__ = ["check_array", "check_vertices", "check_faces", "check_size", "check_index_list", "point_spread",
           "check_point_spread", "MIN_SPREAD_PX", "MIN_ASPECT"]

MIN_SPREAD_PX = 1.0
"""Smallest standard deviation (px) of a landmark set along its main axis that a fit accepts."""

MIN_ASPECT = 0.05
"""Smallest ratio of a landmark set's spread across its main axis to the spread along it (a face's
68 landmarks: about 0.5 to 1 from frontal to profile; a line: 0)."""


def _fmt(shape: Sequence[int | None]) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def check_array(name: str, value, shape: Sequence[int | None], dtype=np.float64, *,
                finite: bool = True) -> np.ndarray:
    """Return ``value`` as a C-contiguous array of ``dtype`` with the given shape.

    Parameters
    ----------
    name : str
        Argument name used in the error message.
    shape : sequence of int or None
        Expected shape; ``None`` matches any length along that axis.
    dtype : numpy dtype
        Target dtype (values are converted; float -> int conversions must be exact).
    finite : bool
        For float dtypes, reject NaN and inf.

    Raises
    ------
    ShapeError
        With ``"<name>: expected shape (*, 3), got (5, 2)"``-style messages.
    """
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise ShapeError(f"{name}: expected an array of shape {_fmt(shape)}, got {type(value).__name__} ({exc})") from None
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise ShapeError(f"{name}: expected shape {_fmt(shape)}, got {tuple(arr.shape)}")
    dtype = np.dtype(dtype)
    if arr.dtype.kind not in "biuf" and not (dtype.kind == "b" and arr.dtype.kind == "b"):
        raise ShapeError(f"{name}: expected numeric values, got dtype {arr.dtype}")
    if dtype.kind in "iu" and arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise ShapeError(f"{name}: expected integer values, got non-integer floats")
    out = np.ascontiguousarray(arr, dtype=dtype)
    if finite and dtype.kind == "f" and not np.all(np.isfinite(out)):
        raise ShapeError(f"{name}: contains NaN or infinite values")
    return out


def check_vertices(name: str, value, n: int | None = None, dim: int = 3) -> np.ndarray:
    """``(n, dim)`` float64 C-contiguous vertex array."""
    return check_array(name, value, (n, dim), np.float64)


def check_faces(name: str, value, n_vertices: int | None = None) -> np.ndarray:
    """``(m, 3)`` int64 face array; with ``n_vertices``, indices must lie in ``[0, n_vertices)``."""
    faces = check_array(name, value, (None, 3), np.int64)
    if n_vertices is not None and faces.size and (faces.min() < 0 or faces.max() >= n_vertices):
        raise ShapeError(f"{name}: vertex indices must lie in [0, {n_vertices}), got [{faces.min()}, {faces.max()}]")
    return faces


def check_size(name: str, value) -> tuple[int, int]:
    """Image size as ``(height, width)``; an int means a square image."""
    if isinstance(value, (int, np.integer)):
        value = (int(value), int(value))
    try:
        h, w = (int(v) for v in value)
    except Exception:
        raise ShapeError(f"{name}: expected an int or (height, width), got {value!r}") from None
    if h <= 0 or w <= 0:
        raise ShapeError(f"{name}: expected positive sizes, got {(h, w)}")
    return h, w


_INT64_MAX = int(np.iinfo(np.int64).max)


def check_index_list(name: str, value, upper: int | None = None, *, min_length: int = 0) -> np.ndarray:
    """A list of non-negative integers as it comes from JSON or TOML, as ``(k,)`` int64.

    Stricter than :func:`check_array`: every element must be a Python or numpy integer (bools,
    floats, strings, nested lists and integers past int64 are refused, never converted), and
    ``upper`` (when given) bounds the indices: ``0 <= i < upper``.

    Raises
    ------
    ShapeError
        Naming the argument, the offending element's type or the range.
    """
    if isinstance(value, np.ndarray):
        if value.ndim != 1 or value.dtype.kind not in "iu":
            raise ShapeError(f"{name}: expected a list of integers, got a {value.dtype} array of shape {value.shape}")
        items = value.tolist()
    elif isinstance(value, (list, tuple)):
        items = value
    else:
        raise ShapeError(f"{name}: expected a list of integers, got {type(value).__name__}")
    if len(items) < min_length:
        raise ShapeError(f"{name}: expected at least {min_length} indices, got {len(items)}")
    top = _INT64_MAX if upper is None else int(upper) - 1
    for v in items:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise ShapeError(f"{name}: expected integer indices, got a {type(v).__name__}")
        if not 0 <= v <= top:
            shown = v if abs(v) < 10 ** 30 else f"of {int(v).bit_length()} bits"
            raise ShapeError(f"{name}: index {shown} outside [0, {top + 1 if upper is not None else '2^63'})")
    return np.array(items, dtype=np.int64)


def point_spread(points) -> tuple[float, float]:
    """``(major, minor)``: standard deviations (same unit as ``points (k, 2)``) along the principal axes."""
    p = np.asarray(points, dtype=np.float64)
    sv = np.linalg.svd(p - p.sum(axis=0) / len(p), compute_uv=False) / np.sqrt(max(len(p), 1))   # the mean, less overhead
    return float(sv[0]), float(sv[-1]) if len(sv) > 1 else 0.0


def check_point_spread(name: str, points, *, min_spread: float = MIN_SPREAD_PX,
                       min_aspect: float = MIN_ASPECT) -> np.ndarray:
    """Refuse a ``(k, 2)`` point set (px) that is degenerate for a fit: all on (nearly) one pixel, or on a line.

    Parameters
    ----------
    name : str
        Argument name for the message.
    points : (k, 2) float
    min_spread : float
        Smallest standard deviation along the main axis, px (:data:`MIN_SPREAD_PX`).
    min_aspect : float
        Smallest ratio of the spreads across and along the main axis (:data:`MIN_ASPECT`).

    Returns
    -------
    (k, 2) float64, the points

    Raises
    ------
    InputError
        Naming the argument and the spread found.
    """
    p = check_array(name, points, (None, 2))
    major, minor = point_spread(p)
    if major < min_spread:
        raise InputError(f"{name}: the points span only {major:.3g} px (standard deviation along their main axis; "
                         f"at least {min_spread:g} px needed): all landmarks on (nearly) one spot, nothing to fit")
    if minor < min_aspect * major:
        raise InputError(f"{name}: the points lie (nearly) on a line (spread {minor:.3g} px across it, {major:.3g} px "
                         f"along it; a ratio of at least {min_aspect:g} needed), nothing to fit a face to")
    return p
