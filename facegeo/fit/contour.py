"""Contour correspondence: which model vertex each of the 17 jaw landmarks sits on (as eos's
``contour_correspondence``).

Inner landmarks have fixed vertices; a jaw landmark marks the face's silhouette, which moves over
the mesh as the head turns, so each has a list of candidate vertices
(:attr:`facegeo.landmarks.LandmarkDefinition.contour`) and is matched to one of them for the
current camera. Modes (``contour=`` of the fits):

- ``"hull"`` (thesis): the nearest vertex of the convex hull of all projected candidates;
- ``"outward"``: among its own candidates, the one projecting furthest out along the landmark jaw
  line's outward normal (the silhouette of a turned head);
- ``"closest"`` (the fits' default): among its own candidates, the one projecting nearest the
  landmark (eos style);
- ``"silhouette"``: the candidates on the projected occluding contour, one or more per path (a
  front-facing candidate whose successor on its path faces away, and that successor; or the last
  one of a path all of whose candidates face the viewer; a path with none facing the viewer gives
  its first), and of
  these, from any path, the one nearest the landmark (a landmark may slide along the outline,
  as it does between annotators). This is where :func:`facegeo.render.ground_truth_landmarks` puts the rendered truth's
  jaw points and where an annotator puts them on a photo: the visible outline.

Facing, for ``"silhouette"``, from the projected candidates alone (no mesh needed): the candidate
lists form a strip of roughly parallel paths, so the cross product of a candidate's tangent along
its path and the direction to the nearest candidates of the neighbouring paths (both projected)
is, under a weak-perspective camera, the image-space z of a surface normal; its sign at the paths'
first candidates (the front of the face, which faces the viewer in any pose a landmark detector
handles) marks front-facing.
"""

from __future__ import annotations

import numpy as np

from ..errors import UnknownNameError
from ..landmarks.definition import N_JAW

__all__ = ["CONTOUR_MODES", "match_jaw", "check_contour"]

CONTOUR_MODES = ("hull", "outward", "closest", "silhouette")
_JAW_ROWS = np.arange(N_JAW)
SILHOUETTE_WINDOW = 0
"""``"silhouette"``: candidates this many steps along their path from a contour candidate count as on
the contour too. 0 (the contour candidates only) was chosen on validation: the corpus fit's jaw on
40 franck frames with detected landmarks (``python benchmarks/eval_real_photos.py --validate 40``)
and single fits on the corpus validation scenes; wider windows help the rendered truth with the
true mesh a little and real jaws not at all."""


def check_contour(mode: str) -> str:
    """``mode`` if it is one of :data:`CONTOUR_MODES`, else an UnknownNameError."""
    if mode not in CONTOUR_MODES:
        raise UnknownNameError(f"contour: unknown mode {mode!r}; known: {', '.join(CONTOUR_MODES)}")
    return mode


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


def _path_lengths(pad: np.ndarray) -> np.ndarray:
    """(17,) true lengths of the padded candidate lists ``pad`` (17, kmax) (padding repeats the last)."""
    kmax = pad.shape[1]
    same = pad == pad[:, -1:]
    # first position from which every entry equals the last one
    tail = np.flip(np.cumprod(np.flip(same, axis=1), axis=1), axis=1).astype(bool)
    return kmax - tail.sum(axis=1) + 1


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def facing(projected: np.ndarray, rows) -> np.ndarray:
    """(17, kmax) bool: the jaw candidates of ``rows.contour_pad`` that face the viewer (module docstring).

    Parameters
    ----------
    projected : (q, 2) px, the candidate set projected by the current camera
    rows : facegeo.fit._solver.LandmarkRows

    Padded entries (beyond a path's length) copy their path's last flag.
    """
    pad = rows.contour_pad
    n, kmax = pad.shape
    length = _path_lengths(pad)
    p = projected[pad]                                                    # (17, kmax, 2)
    idx = np.arange(kmax)
    nxt = np.minimum(idx + 1, length[:, None] - 1)
    prv = np.maximum(idx - 1, 0)
    prv = np.minimum(prv, length[:, None] - 1)
    along = p[_JAW_ROWS[:, None], nxt] - p[_JAW_ROWS[:, None], prv]       # (17, kmax, 2)
    valid = idx[None, :] < length[:, None]                                # (17, kmax)
    # the nearest (projected) real candidate of each neighbouring path
    def nearest_on(j_other):
        q = p[j_other]                                                    # (17, kmax, 2)
        d = np.sum((p[:, :, None, :] - q[:, None, :, :]) ** 2, axis=3)    # (17, kmax, kmax)
        d = np.where(valid[j_other][:, None, :], d, np.inf)
        return q[_JAW_ROWS[:, None], np.argmin(d, axis=2)]
    up = nearest_on(np.minimum(_JAW_ROWS + 1, n - 1))
    down = nearest_on(np.maximum(_JAW_ROWS - 1, 0))
    up = np.where((_JAW_ROWS == n - 1)[:, None, None], p, up)
    down = np.where((_JAW_ROWS == 0)[:, None, None], p, down)
    z = _cross2(along, up - down)                                         # (17, kmax)
    ref = np.median(z[:, 0])
    front = z * (1.0 if ref >= 0 else -1.0) > 0.0
    last = front[_JAW_ROWS, length - 1]
    return np.where(valid, front, last[:, None])


def _silhouette(projected, landmarks, rows, previous):
    pad = rows.contour_pad
    kmax = pad.shape[1]
    length = _path_lengths(pad)
    front = facing(projected, rows)
    idx = np.arange(kmax)
    nxt_front = np.concatenate([front[:, 1:], np.zeros((len(pad), 1), bool)], axis=1)
    on = front & ((~nxt_front) | (idx[None, :] == length[:, None] - 1)) & (idx[None, :] < length[:, None])
    none = ~on.any(axis=1)
    on[none, 0] = True
    on[:, 1:] |= on[:, :-1] & ~front[:, 1:]     # the first candidate past the fold is as near the outline
    if SILHOUETTE_WINDOW > 0:     # every candidate within the window of a contour one (sampling slack)
        near = on.copy()
        for k in range(1, SILHOUETTE_WINDOW + 1):
            near[:, k:] |= on[:, :-k]
            near[:, :-k] |= on[:, k:]
        on = near & (idx[None, :] < length[:, None])
    # the projected occluding contour, sampled where the paths cross it: each landmark takes the
    # nearest of these, whichever path it lies on (it may slide along the outline)
    on_rows = np.unique(pad[on])
    jaw = landmarks[:N_JAW]
    d = np.sum((projected[on_rows][None] - jaw[:, None, :]) ** 2, axis=2)     # (17, k)
    new = on_rows[np.argmin(d, axis=1)]
    if previous is None:
        return new
    # keep the current match if it is still on the contour and at least as near
    previous = np.asarray(previous)
    keep = np.isin(previous, on_rows) & (_dist(projected[previous], jaw) <= _dist(projected[new], jaw))
    return np.where(keep, previous, new)
