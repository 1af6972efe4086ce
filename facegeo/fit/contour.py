"""Contour correspondence: which model vertex each of the 17 jaw landmarks sits on (as eos's
``contour_correspondence``).

Inner landmarks have fixed vertices; a jaw landmark marks the face's silhouette, which moves over
the mesh as the head turns, so each has a list of candidate vertices
(:attr:`facegeo.landmarks.LandmarkDefinition.contour`) and is matched to one of them for the
current camera. Modes (``contour=`` of the fits):

- ``"hull"`` (thesis): the nearest vertex of the convex hull of all projected candidates;
- ``"outward"``: among its own candidates, the one projecting furthest out along the landmark jaw
  line's outward normal (the silhouette of a turned head);
- ``"closest"`` (the default of the SFM family and of the joint, tensor, mixture and video fits):
  among its own candidates, the one projecting nearest the landmark (eos style);
- ``"silhouette"`` (the corpus family's single-fit default, :data:`facegeo.fit.defaults.CONTOUR`):
  the candidates on the projected occluding contour, one or two per path (a front-facing
  candidate whose successor on its path faces away, and that successor; or the last one of a path
  all of whose candidates face the viewer; a path with none facing the viewer gives its first),
  and of these, from any path, the one nearest the landmark (a landmark may slide along the
  outline, as it does between annotators). This is where
  :func:`facegeo.render.ground_truth_landmarks` puts the rendered truth's jaw points and where an
  annotator puts them on a photo: the visible outline. The paths read are an outline strip: the 17
  jaw paths and, between each two, paths at :data:`OUTLINE_FRACTIONS` of the way
  (:func:`outline_strip`, built on the model's mean; ``fit_single`` passes them in
  :class:`~facegeo.fit._solver.LandmarkRows`), so the outline is sampled where no jaw path meets it
  (the corpus's lower jaw corners).

Jaw residual (:data:`JAW_RESIDUAL`, :func:`jaw_metric`). A jaw landmark marks a point of the outline,
not of a vertex, so with ``"normal"`` the fits of :mod:`facegeo.fit._solver` (single, joint, tensor,
mixture) measure a jaw landmark's residual only across the outline: ``n^T (P(X) - x)`` with ``n`` the
unit normal, in the image, of the landmark jaw polyline at that landmark (the outline's tangent from
the neighbouring jaw landmarks, fixed for a photo, so the energy of fixed correspondences is a fixed
least-squares function and its Gauss-Newton Jacobian is exact: ``n^T dP(X)/dparams``), plus
:data:`OUTLINE_TANGENT_WEIGHT` times the squared component along the outline; ``"point"``: the full
2-D residual ``P(X) - x`` (as for the inner landmarks). The other rows are unchanged, and the fits'
``residuals`` / ``rms`` stay point distances. (:func:`facegeo.fit.fit_video` has its own solver and
keeps the point residual; ``method="alternate"`` uses it in its coefficient step only, its camera
step fits point residuals.) ``"silhouette"`` has ``("normal", 4)``: chosen on 40 franck.webm frames
with dlib's landmarks (``python benchmarks/eval_real_photos.py --validate 40``; mean distance of the
jaw points to the fitted outline 0.0281 eye-corner distances with the point residual, 0.0261 with
the normal one, 0.0191 with it at weight 4, the largest weight whose leave-one-group-out error, 0.0730,
stays under the point residual's 0.0739; the point residual at weight 4: 0.0227, held out 0.0751).
Every other rule keeps ``("point", 1)`` (``"closest"`` with the normal residual: 0.179 against 0.153).

Facing, for ``"silhouette"``, from the projected candidates alone (no mesh needed): the candidate
lists form a strip of roughly parallel paths, so the cross product of a candidate's tangent along
its path and the direction to the nearest candidates of the neighbouring paths (both projected)
is, under a weak-perspective camera, the image-space z of a surface normal; its sign at the paths'
first candidates (the front of the face, which faces the viewer in any pose a landmark detector
handles) marks front-facing.
"""

from __future__ import annotations

import math
import weakref

import numpy as np

from ..errors import UnknownNameError
from ..landmarks.definition import N_JAW

__all__ = ["CONTOUR_MODES", "JAW_RESIDUAL", "JAW_RESIDUALS", "OUTLINE_TANGENT_WEIGHT", "OUTLINE_NORMAL",
           "OUTLINE_NORMALS", "OUTLINE_FRACTIONS", "match_jaw", "check_contour", "facing", "jaw_metric",
           "outline_strip", "parse_jaw_residual"]

CONTOUR_MODES = ("hull", "outward", "closest", "silhouette")
_JAW_ROWS = np.arange(N_JAW)
SILHOUETTE_WINDOW = 0
"""``"silhouette"``: candidates this many steps along their path from a contour candidate count as on
the contour too. 0 (the contour candidates only) was chosen on validation: the corpus fit's jaw on
40 franck frames with detected landmarks (``python benchmarks/eval_real_photos.py --validate 40``)
and single fits on the corpus validation scenes; wider windows help the rendered truth with the
true mesh a little and real jaws not at all."""


JAW_RESIDUALS = ("point", "normal")

JAW_RESIDUAL = {"hull": ("point", 1.0), "outward": ("point", 1.0), "closest": ("point", 1.0),
                "silhouette": ("normal", 4.0)}
"""rule -> ``(residual, weight)``: the jaw landmarks' residual in the fits (module docstring, where the
values come from), ``"point"`` or ``"normal"``, and a factor on the jaw landmarks' squared residuals (on
top of the fit's landmark weights; it does not enter the prior's scale
:func:`facegeo.fit._solver.prior_scale`)."""

OUTLINE_TANGENT_WEIGHT = 0.0
"""With the ``"normal"`` residual: weight of the squared residual component along the outline (0: point
to line; 1: the point residual)."""

OUTLINE_NORMALS = ("landmarks", "fit")
OUTLINE_NORMAL = "landmarks"
"""Where the ``"normal"`` residual's normals come from: ``"landmarks"``, the landmark jaw polyline (fixed
per photo); ``"fit"``, the polyline of the matched jaw vertices as projected when the correspondences
last changed (the fitted outline's tangent from the neighbouring matches; held between changes, so
the energy of fixed correspondences stays one function). Validation in :data:`JAW_RESIDUAL`'s notes."""


def check_contour(mode: str) -> str:
    """``mode`` if it is one of :data:`CONTOUR_MODES`, else an UnknownNameError."""
    if mode not in CONTOUR_MODES:
        raise UnknownNameError(f"contour: unknown mode {mode!r}; known: {', '.join(CONTOUR_MODES)}")
    return mode


def parse_jaw_residual(text: str) -> tuple[str, float, float | None, str | None]:
    """``(residual, weight, tangent weight or None, normals or None)`` from
    ``"RESIDUAL[*WEIGHT][@TANGENT][+NORMALS]"`` (e.g. ``"normal*4"``, ``"normal*4+fit"``, ``"point"``): the form
    the benchmarks' ``--jaw-residual`` options take (weight left out: 1; NORMALS: :data:`OUTLINE_NORMALS`)."""
    head, _, normals = str(text).partition("+")
    head, _, tangent = head.partition("@")
    residual, _, weight = head.partition("*")
    if residual not in JAW_RESIDUALS or (normals and normals not in OUTLINE_NORMALS):
        raise UnknownNameError(f"jaw residual: unknown {text!r}; known residuals: {', '.join(JAW_RESIDUALS)}, "
                               f"normals: {', '.join(OUTLINE_NORMALS)}")
    try:
        return residual, float(weight) if weight else 1.0, float(tangent) if tangent else None, normals or None
    except ValueError:
        raise UnknownNameError(f"jaw residual: expected RESIDUAL[*WEIGHT][@TANGENT][+NORMALS], got {text!r}") from None


def jaw_metric(landmarks: np.ndarray, mode: str) -> np.ndarray | None:
    """(17, 2, 2) matrices ``M_k`` that turn jaw landmark ``k``'s residual ``r_k`` (2,) into ``M_k r_k``, or None.

    With :data:`JAW_RESIDUAL` ``(residual, a)`` of the rule: ``"point"``, ``M = sqrt(a) I`` (None when
    ``a`` is 1); ``"normal"``, ``M = sqrt(a) (n n^T + sqrt(t) u u^T)`` with ``n`` (17, 2) the unit
    normals of the jaw polyline of ``landmarks`` (68, 2) px (:func:`jaw_normals`), ``u`` the tangents
    and ``t`` :data:`OUTLINE_TANGENT_WEIGHT`, so ``|M r|^2 = a ((n^T r)^2 + t (u^T r)^2)``. ``M`` is
    fixed for a photo (it depends on the landmarks only), hence ``M J`` is the exact Jacobian of ``M r``.
    """
    residual, weight = JAW_RESIDUAL[check_contour(mode)]
    if residual not in JAW_RESIDUALS or not weight >= 0:
        raise UnknownNameError(f"JAW_RESIDUAL[{mode!r}]: unknown {(residual, weight)!r}; known residuals: "
                               f"{', '.join(JAW_RESIDUALS)}, with a weight >= 0")
    if residual == "point":
        return None if weight == 1.0 else np.broadcast_to(math.sqrt(weight) * np.eye(2), (N_JAW, 2, 2))
    n = jaw_normals(landmarks)
    u = np.stack([-n[:, 1], n[:, 0]], axis=1)
    m = n[:, :, None] * n[:, None, :] + math.sqrt(OUTLINE_TANGENT_WEIGHT) * u[:, :, None] * u[:, None, :]
    return math.sqrt(weight) * m


def jaw_normals(x: np.ndarray) -> np.ndarray:
    """(17, 2) outward unit normals of the landmark jaw polyline of ``x`` (68, 2) px."""
    jaw = x[:N_JAW]
    idx = np.arange(N_JAW)
    tan = jaw[np.minimum(idx + 1, N_JAW - 1)] - jaw[np.maximum(idx - 1, 0)]
    nrm = np.stack([tan[:, 1], -tan[:, 0]], axis=1)
    centre = x[N_JAW:].mean(0)
    flip = np.sum(nrm * (jaw - centre), axis=1) < 0
    nrm[flip] *= -1
    return nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)


def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean distance of (k, 2) arrays (``np.linalg.norm(a - b, axis=1)``, less overhead)."""
    d = a - b
    return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])


def match_jaw(projected: np.ndarray, landmarks: np.ndarray, rows, mode: str,
              previous: np.ndarray | None = None) -> np.ndarray:
    """(17,) rows of ``rows.cand`` for the jaw landmarks.

    Parameters
    ----------
    projected : (q, 2) px, the candidate set projected by the current camera
    landmarks : (68, 2) px
    rows : facegeo.fit._solver.LandmarkRows
    mode : "hull" | "outward" | "closest" | "silhouette" (module docstring)
    previous : (17,) rows, optional
        The current matches: each is kept unless the new one is strictly better (distance to the
        landmark for "hull" and "closest", outward extent for "outward"; for "silhouette" a match
        that left the occluding contour is always replaced).
    """
    if check_contour(mode) == "silhouette":
        return _silhouette(projected, landmarks, rows, previous)
    if mode == "closest":                 # the fits' inner loop: the distances computed once
        pad, jaw = rows.contour_pad, landmarks[:N_JAW]
        d = projected.take(pad, axis=0) - jaw[:, None, :]    # (17, kmax, 2); take: faster than indexing
        d2 = d[:, :, 0] * d[:, :, 0] + d[:, :, 1] * d[:, :, 1]
        flat = _JAW_ROWS * pad.shape[1] + d2.argmin(axis=1)   # the nearest candidate per landmark
        new = pad.take(flat)
        if previous is None:
            return new
        return np.where(_dist(projected.take(previous, axis=0), jaw) > np.sqrt(d2.take(flat)), new, previous)
    new = _best_candidates(projected, landmarks, rows, mode)
    if previous is None:
        return new
    jaw = landmarks[:N_JAW]
    if mode == "outward":
        nrm = jaw_normals(landmarks)
        gain = np.sum((projected[new] - projected[previous]) * nrm, axis=1)
    else:
        gain = _dist(projected[previous], jaw) - _dist(projected[new], jaw)
    return np.where(gain > 0.0, new, previous)


def _best_candidates(projected, landmarks, rows, mode):
    jaw = landmarks[:N_JAW]
    if mode == "hull":
        from scipy.spatial import ConvexHull

        pts = projected[rows.contour_all]
        try:
            hull = rows.contour_all[ConvexHull(pts).vertices]
        except Exception:  # degenerate (collinear) candidate set
            hull = rows.contour_all
        d = np.linalg.norm(projected[hull][None, :, :] - jaw[:, None, :], axis=2)
        return hull[np.argmin(d, axis=1)]
    pad = rows.contour_pad
    px, py = projected[pad, 0], projected[pad, 1]            # (17, kmax) each
    if mode == "closest":
        dx, dy = px - jaw[:, :1], py - jaw[:, 1:]
        pick = np.argmin(dx * dx + dy * dy, axis=1)
    else:                                                    # "outward"
        nrm = jaw_normals(landmarks)
        pick = np.argmax(px * nrm[:, :1] + py * nrm[:, 1:], axis=1)
    return pad[_JAW_ROWS, pick]


OUTLINE_FRACTIONS = (1 / 3, 2 / 3)
"""``"silhouette"``: paths added between each two neighbouring jaw candidate paths, at these fractions of the
way from one to the next (:func:`outline_strip`; ``()``: the 17 jaw paths only, as before session 10). The
corpus's side paths run across the cheek and its chin paths down under the jaw, so without them the
lower jaw corner between paths 6 and 7 (and 9 and 10), where annotators put points 6 and 10 on a real
face, carries no contour candidate: the outline there bulges outside the jaw and no landmark pulls it
in. Chosen on validation (docs/evaluations.md, session 10)."""


def outline_strip(definition, vertices, fractions=None) -> tuple:
    """The ordered strip of vertex paths the ``"silhouette"`` rule samples the outline with.

    The 17 jaw candidate paths of ``definition`` with, between paths ``j`` and ``j + 1``, one path per
    fraction ``f``: both paths resampled at the same fractions of their 3-D length on ``vertices``, the
    points ``(1 - f) a + f b`` snapped to their nearest vertex, repeats dropped.

    Parameters
    ----------
    definition : LandmarkDefinition
    vertices : (n, 3) float, mm
        A mesh of the model's topology (a model mean).
    fractions : sequence of float in (0, 1), optional
        Default :data:`OUTLINE_FRACTIONS`.

    Returns
    -------
    tuple of (k_i,) int64 vertex ids, from the first jaw path to the last.
    """
    from scipy.spatial import cKDTree

    fractions = OUTLINE_FRACTIONS if fractions is None else tuple(float(f) for f in fractions)
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    tree = cKDTree(v)

    def resample(path, m):
        p = v[path]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        t = np.linspace(0.0, 1.0, m) * s[-1]
        return np.stack([np.interp(t, s, p[:, k]) for k in range(3)], axis=1)

    out = []
    for a, b in zip(definition.contour[:-1], definition.contour[1:]):
        out.append(np.asarray(a, np.int64))
        m = 2 * max(len(a), len(b))
        pa, pb = resample(a, m), resample(b, m)
        for f in fractions:
            ids = tree.query((1.0 - f) * pa + f * pb)[1]
            keep = np.sort(np.unique(ids, return_index=True)[1])   # first visit of each vertex, in path order
            out.append(ids[keep].astype(np.int64))
    out.append(np.asarray(definition.contour[-1], np.int64))
    return tuple(out)


def outline_pad(rows) -> np.ndarray:
    """(p, kmax) rows of ``rows.cand``: the ordered strip of candidate paths the ``"silhouette"`` rule reads
    the outline from: ``rows.outline_pad`` where the rows carry one (the 17 jaw paths with paths between
    them, :class:`facegeo.fit._solver.LandmarkRows` of a definition with an ``outline``), else
    ``rows.contour_pad`` (the 17 jaw paths)."""
    pad = getattr(rows, "outline_pad", None)
    return rows.contour_pad if pad is None else pad


class _Strip:
    """Index arrays of the candidate strip of one :class:`~facegeo.fit._solver.LandmarkRows` (cached)."""

    def __init__(self, rows):
        pad = outline_pad(rows)
        n, kmax = pad.shape
        paths = np.arange(n)
        same = pad == pad[:, -1:]
        tail = np.flip(np.cumprod(np.flip(same, axis=1), axis=1), axis=1).astype(bool)
        self.length = kmax - tail.sum(axis=1) + 1                          # (17,) true lengths (padding repeats)
        idx = np.arange(kmax)
        self.valid = idx[None, :] < self.length[:, None]                  # (17, kmax)
        self.last = idx[None, :] == self.length[:, None] - 1
        last = self.length[:, None] - 1
        self.nxt = np.minimum(idx + 1, last)                              # along-path neighbours
        self.prv = np.minimum(np.maximum(idx - 1, 0), last)
        self.paths = paths
        self.far = np.where(self.valid, 0.0, np.inf)                      # padding never a neighbour


_STRIPS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _strip(rows) -> _Strip:
    hit = _STRIPS.get(rows)
    if hit is None:
        hit = _STRIPS[rows] = _Strip(rows)
    return hit


def _neighbours(px, py, far):
    """x and y (each (p, kmax)) of the nearest real candidate on the next path (``up``) and on the previous
    path (``down``) to each candidate of each path of the strip; the last path's ``up`` and the first's
    ``down`` are its own coordinates (one-sided). One squared-distance array per pair of neighbouring
    paths serves both directions (it is symmetric)."""
    d2 = (px[:-1, :, None] - px[1:, None, :]) ** 2 + (py[:-1, :, None] - py[1:, None, :]) ** 2   # (p-1, kmax, kmax)
    r = np.arange(len(px) - 1)[:, None]
    ku = np.argmin(d2 + far[1:, None, :], axis=2)         # on path j+1, for each candidate of path j
    kd = np.argmin(d2 + far[:-1, :, None], axis=1)        # on path j, for each candidate of path j+1
    ux, uy, dx, dy = px.copy(), py.copy(), px.copy(), py.copy()
    ux[:-1], uy[:-1] = px[1:][r, ku], py[1:][r, ku]
    dx[1:], dy[1:] = px[:-1][r, kd], py[:-1][r, kd]
    return ux, uy, dx, dy


def facing(projected: np.ndarray, rows) -> np.ndarray:
    """(17, kmax) bool: the jaw candidates of ``rows.contour_pad`` that face the viewer (module docstring).

    Parameters
    ----------
    projected : (q, 2) px, the candidate set projected by the current camera
    rows : facegeo.fit._solver.LandmarkRows

    Padded entries (beyond a path's length) copy their path's last flag.
    """
    st = _strip(rows)
    pad = outline_pad(rows)
    px, py = projected[pad, 0], projected[pad, 1]                        # (p, kmax) each
    r = st.paths[:, None]
    ax = px[r, st.nxt] - px[r, st.prv]
    ay = py[r, st.nxt] - py[r, st.prv]
    ux, uy, dx, dy = _neighbours(px, py, st.far)
    z = ax * (uy - dy) - ay * (ux - dx)                                   # (17, kmax) image-space normal z
    front = z * (1.0 if np.median(z[:, 0]) >= 0 else -1.0) > 0.0
    last = front[st.paths, st.length - 1]
    return np.where(st.valid, front, last[:, None])


def _silhouette(projected, landmarks, rows, previous):
    st = _strip(rows)
    pad = outline_pad(rows)
    front = facing(projected, rows)
    on = front & np.concatenate([~front[:, 1:], np.ones((len(pad), 1), bool)], axis=1)   # last front before a turn
    on |= front & st.last
    on &= st.valid
    on[~on.any(axis=1), 0] = True
    # the first candidate past the fold projects as near the outline
    on[:, 1:] |= on[:, :-1] & ~front[:, 1:] & st.valid[:, 1:]
    if SILHOUETTE_WINDOW > 0:     # every candidate within the window of a contour one (sampling slack)
        near = on.copy()
        for k in range(1, SILHOUETTE_WINDOW + 1):
            near[:, k:] |= on[:, :-k]
            near[:, :-k] |= on[:, k:]
        on = near & st.valid
    # the projected occluding contour, sampled where the paths cross it: each landmark takes the
    # nearest of these, whichever path it lies on (it may slide along the outline)
    on_rows = np.unique(pad[on])
    jaw = landmarks[:N_JAW]
    dx = projected[on_rows, 0][None, :] - jaw[:, :1]
    dy = projected[on_rows, 1][None, :] - jaw[:, 1:]
    new = on_rows[np.argmin(dx * dx + dy * dy, axis=1)]                   # (17,)
    if previous is None:
        return new
    # keep the current match if it is still on the contour and at least as near
    previous = np.asarray(previous)
    keep = np.isin(previous, on_rows) & (_dist(projected[previous], jaw) <= _dist(projected[new], jaw))
    return np.where(keep, previous, new)
