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
  landmark (eos style).
"""

from __future__ import annotations

import numpy as np

from ..errors import UnknownNameError
from ..landmarks.definition import N_JAW

__all__ = ["CONTOUR_MODES", "match_jaw", "check_contour"]

CONTOUR_MODES = ("hull", "outward", "closest")
_JAW_ROWS = np.arange(N_JAW)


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
    mode : "hull" | "outward" | "closest" (module docstring)
    previous : (17,) rows, optional
        The current matches: each is kept unless the new one is strictly better (distance to the
        landmark for "hull" and "closest", outward extent for "outward").
    """
    new = _best_candidates(projected, landmarks, rows, check_contour(mode))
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
