"""A mouth interior for meshes whose lips bound a hole (the Surrey Face Model).

Without triangles between the lips, an open mouth has no surface: the aligned reference is
undefined where the teeth are and the crop becomes a ring around the lips. :func:`close_mouth`
adds faces only (no vertex is added or moved, so the vertex correspondence of a model is kept):
the inner-lip boundary loop is split at the mouth corners (landmarks 60 and 64) into the upper
and the lower inner lip, and the two chains are zipped together by their relative arc length.
With the mouth closed the new triangles collapse onto the lip line; opened, they span the gap
and carry the reference photo's mouth interior through the alignment map.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..validate import check_array

__all__ = ["inner_lip_loop", "mouth_interior_faces", "close_mouth"]

_INNER_LIPS = slice(60 - 17, 68 - 17)   # landmarks 60..67 in LandmarkDefinition.inner


def _boundary_next(faces: np.ndarray) -> dict:
    """Directed boundary edges ``a -> b`` (edges of one face whose reverse belongs to no face)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    have = set(map(tuple, e.tolist()))
    return {a: b for a, b in e.tolist() if (b, a) not in have}


def inner_lip_loop(faces, definition) -> np.ndarray | None:
    """Vertex ids ``(k,)`` of the boundary loop through the inner-lip landmark vertices, or None.

    The loop follows the boundary's own direction and starts at the vertex of landmark 60
    (None when the inner lips do not all lie on one boundary loop: the mesh has a mouth surface).
    """
    f = check_array("faces", faces, (None, 3), np.int64)
    lips = [int(v) for v in np.asarray(definition.inner)[_INNER_LIPS]]
    nxt = _boundary_next(f)
    if lips[0] not in nxt:
        return None
    loop, v = [lips[0]], nxt[lips[0]]
    while v != lips[0] and len(loop) <= len(nxt):
        loop.append(v)
        v = nxt.get(v)
        if v is None:
            return None
    loop = np.asarray(loop, np.int64)
    return loop if np.isin(lips, loop).all() else None


def mouth_interior_faces(faces, definition, vertices) -> np.ndarray:
    """Faces ``(k, 3)`` int64 closing the inner-lip hole (``(0, 3)`` when there is none).

    Parameters
    ----------
    faces : (m, 3) int
    definition : LandmarkDefinition
        Gives the vertices of landmarks 60-67 (inner lips; 60 and 64 are the corners).
    vertices : (n, 3) float, mm
        A shape of the mesh (e.g. a model's mean) for the arc lengths along the two lips.

    Notes
    -----
    Each new triangle has one edge on a lip chain and is ordered against that boundary edge,
    so the closed mesh keeps a consistent orientation.
    """
    f = check_array("faces", faces, (None, 3), np.int64)
    v = check_array("vertices", vertices, (None, 3), np.float64)
    loop = inner_lip_loop(f, definition)
    if loop is None:
        return np.zeros((0, 3), np.int64)
    corner = int(np.asarray(definition.inner)[_INNER_LIPS][64 - 60])
    k = int(np.nonzero(loop == corner)[0][0])
    if k == 0:
        raise InputError("close_mouth: the mouth corners 60 and 64 are the same vertex")
    upper = loop[: k + 1]                             # 60 -> 64 one way round
    lower = np.r_[loop[k:], loop[:1]][::-1]           # 60 -> 64 the other way round

    def arc(chain):
        d = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(v[chain], axis=0), axis=1))]
        return d / d[-1] if d[-1] > 0 else np.linspace(0, 1, len(chain))

    ta, tb = arc(upper), arc(lower)
    nxt = _boundary_next(f)
    tris, i, j = [], 0, 0
    while i < len(upper) - 1 or j < len(lower) - 1:
        if j == len(lower) - 1 or (i < len(upper) - 1 and ta[i + 1] <= tb[j + 1]):
            tri, edge = (upper[i], upper[i + 1], lower[j]), (upper[i], upper[i + 1])
            i += 1
        else:
            tri, edge = (upper[i], lower[j + 1], lower[j]), (lower[j + 1], lower[j])
            j += 1
        if len(set(tri)) < 3:
            continue
        a, b = edge
        # the new face must run against the boundary edge (a -> b on the mesh means b -> a here)
        if nxt.get(a) == b:
            tri = (tri[1], tri[0], tri[2]) if tri[:2] == edge else (tri[0], tri[2], tri[1])
        tris.append(tri)
    return np.asarray(tris, np.int64).reshape(-1, 3)


def close_mouth(faces, definition, vertices) -> np.ndarray:
    """``faces`` with :func:`mouth_interior_faces` appended (unchanged if the lips bound no hole)."""
    f = check_array("faces", faces, (None, 3), np.int64)
    return np.concatenate([f, mouth_interior_faces(f, definition, vertices)])
