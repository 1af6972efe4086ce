"""The iBUG-68 landmark scheme and its definition on a mesh topology.

Index ranges (0-based, iBUG-68 order): jaw line 0-16 (0 at the subject's right, i.e. image left
in a frontal view; 8 is the chin), right brow 17-21, left brow 22-26, nose bridge 27-30, nostrils
31-35, right eye 36-41 (36 outer corner), left eye 42-47 (45 outer corner), outer lip 48-59,
inner lip 60-67.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ShapeError, UnknownNameError

N_LANDMARKS = 68
N_JAW = 17

GROUPS: dict[str, range] = {
    "jaw": range(0, 17),
    "right_brow": range(17, 22),
    "left_brow": range(22, 27),
    "nose": range(27, 36),
    "right_eye": range(36, 42),
    "left_eye": range(42, 48),
    "mouth": range(48, 68),
}

# Per-landmark weights of the thesis's single-image fit: eyebrows 0.5, contour 2, mouth 3, others 1.
THESIS_WEIGHTS = {"jaw": 2.0, "right_brow": 0.5, "left_brow": 0.5, "nose": 1.0,
                  "right_eye": 1.0, "left_eye": 1.0, "mouth": 3.0}
# Uniform weights: the mixture fit's default, chosen on the validation scenes of
# benchmarks/eval_fit.py (among the thesis's, these and MOUTH2_WEIGHTS, with the priors).
UNIFORM_WEIGHTS = dict.fromkeys(THESIS_WEIGHTS, 1.0)
# Uniform weights with the mouth doubled: the single and tensor fits' choice there.
MOUTH2_WEIGHTS = {**UNIFORM_WEIGHTS, "mouth": 2.0}


def landmark_weights(weights: dict[str, float] | None = None) -> np.ndarray:
    """``(68,)`` float64 per-landmark weights from per-group weights (default: the thesis's)."""
    w = dict(THESIS_WEIGHTS)
    for k, v in (weights or {}).items():
        if k not in GROUPS:
            raise UnknownNameError(f"unknown landmark group {k!r}; known: {', '.join(GROUPS)}")
        w[k] = float(v)
    out = np.empty(N_LANDMARKS)
    for k, r in GROUPS.items():
        out[list(r)] = w[k]
    return out


@dataclass(frozen=True)
class LandmarkDefinition:
    """Where the 68 landmarks sit on a mesh topology.

    Attributes
    ----------
    inner : (51,) int64
        Vertex index of landmarks 17..67 (brows, nose, eyes, mouth), in iBUG order.
    contour : tuple of 17 (k_j,) int64 arrays
        For each jaw-line landmark 0..16, candidate vertices ordered from the front of the face
        outwards (towards the ear or under the chin); the landmark is the candidate on the
        silhouette of the current view.
    """

    inner: np.ndarray
    contour: tuple

    def __post_init__(self):
        inner = np.asarray(self.inner, dtype=np.int64)
        if inner.shape != (N_LANDMARKS - N_JAW,):
            raise ShapeError(f"inner: expected shape ({N_LANDMARKS - N_JAW},), got {inner.shape}")
        if len(self.contour) != N_JAW:
            raise ShapeError(f"contour: expected {N_JAW} candidate lists, got {len(self.contour)}")
        contour = tuple(np.asarray(c, dtype=np.int64).ravel() for c in self.contour)
        if any(len(c) == 0 for c in contour):
            raise ShapeError("contour: every jaw landmark needs at least one candidate vertex")
        object.__setattr__(self, "inner", inner)
        object.__setattr__(self, "contour", contour)

    @property
    def contour_vertices(self) -> np.ndarray:
        """All contour candidates, concatenated (for convex-hull contour correspondence)."""
        return np.unique(np.concatenate(self.contour))

    def frontal_vertices(self) -> np.ndarray:
        """``(68,)`` vertex per landmark with each jaw point at its first (front-most) candidate."""
        return np.concatenate([[c[0] for c in self.contour], self.inner]).astype(np.int64)

    def to_json(self) -> dict:
        return {"inner": self.inner.tolist(), "contour": [c.tolist() for c in self.contour]}

    @classmethod
    def from_json(cls, data: dict) -> "LandmarkDefinition":
        return cls(np.asarray(data["inner"]), tuple(np.asarray(c) for c in data["contour"]))
