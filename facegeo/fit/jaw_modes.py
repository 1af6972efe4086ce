"""Lower-face shape modes: smooth jaw-corner and chin deformations appended to an identity basis.

The corpus's identity space (63 generated identities) cannot pull the lower jaw corners of a real face
in without distorting the rest (issue 13; docs/evaluations.md, "lower-face shape modes"). These modes
widen it where it does not cover real faces: each is a displacement field on a model's mean that moves
one region of the jaw outline (a jaw corner sideways, both corners up, the chin up, the chin sideways)
and falls off smoothly with the Euclidean distance from that region, appended to the model's basis as
extra columns with a standard deviation (mm) of their own, so the fit's prior holds them in
standard-deviation units like the identity columns. They can be orthogonalised against the basis
(``orthogonal=True``), but the stored choice takes the raw, local fields: orthogonalised ones move the
whole face and cost held-out landmark error on the validation frames (docs/evaluations.md).

Only the fit ``facegeo fit --model corpus`` runs uses them (:func:`facegeo.fit.fit_single` with the
``"silhouette"`` rule, :data:`facegeo.fit.defaults.JAW_MODES`); the library default (``"closest"``) and
every other fit keep the plain model.

Regions are read from the landmark definition's 17 jaw candidate paths: the anchor of path ``j`` is its
frontal outline vertex, the vertex of the path that lies furthest out (in x, y) along the direction from
the paths' centre to the path's first vertex (where a frontal view's silhouette crosses the path).
"""

from __future__ import annotations

import weakref

import numpy as np

from ..errors import InputError
from ..models.pca import PCAModel

__all__ = ["MODE_NAMES", "MODE_RADIUS", "path_anchors", "jaw_mode_fields", "with_jaw_modes"]

MODE_NAMES = ("corner_width_a", "corner_width_b", "corner_height", "chin_height", "chin_width")
"""The modes in the order they are appended (the first ``count`` are used): the jaw corner of paths 5-6
moved towards the midline (x), the corner of paths 10-11 likewise, both corners up (y), the chin (path 8)
up (y), the chin's sides (paths 7 and 9) apart (x, outward)."""

MODE_REGIONS = {"corner_width_a": (5, 6), "corner_width_b": (10, 11), "corner_height": (5, 6, 10, 11),
                "chin_height": (8,), "chin_width": (7, 9)}
"""Mode -> the jaw paths (0-based of 0..16) whose anchors (:func:`path_anchors`) centre its region."""

MODE_RADIUS = 20.0
"""mm: the Gaussian fall-off ``exp(-d^2 / (2 r^2))`` of a mode's displacement with the distance ``d`` from
the nearest anchor of its region (at 2 r, 0.14 of the peak; the mouth corners lie about 3 r away)."""

MIDLINE_RAMP = 20.0
"""mm: a corner-width mode's displacement is scaled by a smoothstep of ``|x|`` from 0 at the midline to 1 at
this distance, so it moves its own side only (the other side's vertices stay put)."""


def path_anchors(definition, vertices) -> np.ndarray:
    """``(17,)`` vertex ids: each jaw path's frontal outline vertex on ``vertices`` (module docstring).

    Parameters
    ----------
    definition : LandmarkDefinition
    vertices : (n, 3) float, mm, x to the side, y up, z towards the viewer
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    firsts = v[[int(p[0]) for p in definition.contour], :2]
    centre = firsts.mean(axis=0)
    out = []
    for path, first in zip(definition.contour, firsts):
        direction = first - centre
        direction /= max(float(np.linalg.norm(direction)), 1e-12)
        path = np.asarray(path, dtype=np.int64)
        out.append(int(path[np.argmax(v[path, :2] @ direction)]))
    return np.array(out, dtype=np.int64)


def jaw_mode_fields(definition, vertices, count: int, radius: float = MODE_RADIUS) -> np.ndarray:
    """``(count, n, 3)`` mm: the first ``count`` raw displacement fields of :data:`MODE_NAMES`, peak 1 mm.

    Each field is a unit direction per vertex (towards the midline, up, or away from it) times
    ``exp(-d^2 / (2 radius^2))``, ``d`` the distance (mm) to the nearest anchor of the mode's region (the
    corner widths also times a smoothstep of ``|x|``, :data:`MIDLINE_RAMP`, on their own side only).
    """
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or not 0 <= count <= len(MODE_NAMES):
        raise InputError(f"count: expected an integer in 0..{len(MODE_NAMES)}, got {count!r}")
    if not radius > 0:
        raise InputError(f"radius: expected a positive distance (mm), got {radius!r}")
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    anchors = path_anchors(definition, v)
    side = np.sign(v[:, 0])
    out = np.zeros((count, len(v), 3))
    for i, name in enumerate(MODE_NAMES[:count]):
        centres = v[anchors[list(MODE_REGIONS[name])]]
        d2 = np.min(np.sum((v[:, None, :] - centres[None]) ** 2, axis=2), axis=1)
        weight = np.exp(-d2 / (2.0 * radius ** 2))
        if name.startswith("corner_width"):
            toward = -np.sign(centres[0, 0])
            t = np.clip(-toward * v[:, 0] / MIDLINE_RAMP, 0.0, 1.0)     # 0 at and beyond the midline
            out[i, :, 0] = toward * weight * t * t * (3.0 - 2.0 * t)   # towards the midline, own side only
        elif name == "chin_width":
            out[i, :, 0] = side * weight                               # the chin's sides apart
        else:
            out[i, :, 1] = weight                                      # up
    return out


def with_jaw_modes(model: PCAModel, definition, count: int, sd: float, radius: float = MODE_RADIUS,
                   orthogonal: bool = True) -> PCAModel:
    """``model`` with the first ``count`` lower-face modes appended to its basis.

    Each raw field (:func:`jaw_mode_fields`, on ``model.mean``) has its component in the span of the
    model's basis (and of the modes before it) removed (``orthogonal``; else the raw field is the column, and
    the basis is no longer orthonormal: the fits' normal equations do not need it); the rest, normalised,
    is a new basis column with
    standard deviation ``sd`` times that rest's norm, so a coefficient of 1 adds ``sd`` times the rest: the
    field's peak moved by about ``sd`` mm, less what the identity space already does. Cached on the model object and
    arguments (the result is one object, so the fits' caches hold).

    Parameters
    ----------
    model : PCAModel
    definition : LandmarkDefinition
    count : int, 0..5
    sd : float, mm
        The modes' standard deviation (their prior, in the model's SD units).
    radius : float, mm
    orthogonal : bool
        Orthogonalise against the basis. The removed part is a combination of identity columns that moves
        the whole face (up to 0.1 mm at the eyes and mouth per mm of corner height), so an orthogonalised
        mode is not local; the raw fields are.

    Returns
    -------
    PCAModel with ``n_components + count`` columns (``count == 0``: ``model`` itself); its name is the
    model's; ``training`` is not carried.
    """
    if count == 0:
        return model
    if not sd > 0:
        raise InputError(f"sd: expected a positive standard deviation (mm), got {sd!r}")
    key = (id(model), id(definition), int(count), float(sd), float(radius), bool(orthogonal))
    hit = _CACHE.get(key)
    if hit is not None and hit[0]() is model and hit[1]() is definition:
        return hit[2]
    fields = jaw_mode_fields(definition, model.mean.reshape(-1, 3), count, radius).reshape(count, -1)
    basis = model.basis
    columns, stddev = [], []
    for f in fields:
        g = f
        if orthogonal:
            span = np.column_stack([basis] + columns)
            g = f - span @ (span.T @ f)
            g -= span @ (span.T @ g)                                   # twice: orthogonal to rounding
        norm = float(np.linalg.norm(g))
        columns.append(g / norm)
        stddev.append(float(sd) * norm)
    out = PCAModel(model.mean, np.column_stack([basis] + columns), np.concatenate([model.stddev, stddev]),
                   name=model.name)
    for k in [k for k, v in _CACHE.items() if v[0]() is None or v[1]() is None]:
        del _CACHE[k]
    _CACHE[key] = (weakref.ref(model), weakref.ref(definition), out)
    return out


_CACHE: dict[tuple, tuple] = {}
