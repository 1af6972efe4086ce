"""Middlebury ``.flo`` files: b"PIEH", int32 width, int32 height, float32 (dx, dy) row-major.

All fields little-endian, as written by the Middlebury tools on x86.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_open
from ..validate import check_array

__all__ = ["write_flo", "read_flo"]

MAGIC = b"PIEH"  # float32 202021.25 little-endian
_MAX_SIDE = 1 << 16


def write_flo(path, flow) -> Path:
    """Write a ``(H, W, 2)`` flow (pixels) as a ``.flo`` file, atomically. Returns the path.

    NaN and inf are written as they are (Middlebury readers treat |value| > 1e9 as unknown).
    """
    f = check_array("flow", flow, (None, None, 2), np.float32, finite=False)
    h, w = f.shape[:2]
    if h == 0 or w == 0:
        raise InputError(f"flow: empty flow {f.shape}")
    path = Path(path)
    with atomic_open(path) as fh:
        fh.write(MAGIC)
        fh.write(np.array([w, h], "<i4").tobytes())
        fh.write(f.astype("<f4").tobytes())
    return path


def read_flo(path) -> np.ndarray:
    """Read a ``.flo`` file into a ``(H, W, 2)`` float32 C-contiguous array.

    Raises
    ------
    InputError
        Missing file, wrong magic bytes, implausible size, or a data length that does not match.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"flow file not found: {path}")
    data = path.read_bytes()
    if len(data) < 12:
        raise InputError(f"{path}: not a .flo file (only {len(data)} bytes, header needs 12)")
    if data[:4] != MAGIC:
        raise InputError(f"{path}: not a .flo file (magic {data[:4]!r}, expected {MAGIC!r})")
    w, h = (int(v) for v in np.frombuffer(data[4:12], "<i4"))
    if not (0 < w <= _MAX_SIDE and 0 < h <= _MAX_SIDE):
        raise InputError(f"{path}: implausible .flo size width={w} height={h}")
    expected = 12 + 8 * w * h
    if len(data) != expected:
        raise InputError(f"{path}: .flo data length mismatch: {len(data)} bytes, expected {expected} "
                         f"for {w} x {h}")
    return np.frombuffer(data, "<f4", offset=12).reshape(h, w, 2).astype(np.float32)
