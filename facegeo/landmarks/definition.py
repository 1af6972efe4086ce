"""The iBUG-68 landmark scheme and its definition on a mesh topology.

Index ranges (0-based, iBUG-68 order): jaw line 0-16 (0 at the subject's right, i.e. image left
in a frontal view; 8 is the chin), right brow 17-21, left brow 22-26, nose bridge 27-30, nostrils
31-35, right eye 36-41 (36 outer corner), left eye 42-47 (45 outer corner), outer lip 48-59,
inner lip 60-67.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ShapeError, UnknownNameError
from ..validate import check_array, check_index_list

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
        inner = check_array("inner", self.inner, (N_LANDMARKS - N_JAW,), np.int64)
        if isinstance(self.contour, (str, bytes)) or not hasattr(self.contour, "__len__"):
            raise ShapeError(f"contour: expected {N_JAW} candidate lists, got {type(self.contour).__name__}")
        if len(self.contour) != N_JAW:
            raise ShapeError(f"contour: expected {N_JAW} candidate lists, got {len(self.contour)}")
        contour = tuple(check_array(f"contour[{j}]", np.ravel(c) if isinstance(c, np.ndarray) else c, (None,), np.int64)
                        for j, c in enumerate(self.contour))
        if any(len(c) == 0 for c in contour):
            raise ShapeError("contour: every jaw landmark needs at least one candidate vertex")
        if inner.min() < 0 or min(c.min() for c in contour) < 0:
            raise ShapeError("inner, contour: vertex indices must be non-negative")
        object.__setattr__(self, "inner", inner)
        object.__setattr__(self, "contour", contour)

    def check_vertex_count(self, n_vertices: int, what: str = "landmark definition") -> "LandmarkDefinition":
        """Return self if every vertex index lies in ``[0, n_vertices)``, else raise ShapeError."""
        top = max(int(self.inner.max()), max(int(c.max()) for c in self.contour))
        if top >= n_vertices:
            raise ShapeError(f"{what}: vertex index {top} outside the mesh's [0, {n_vertices})")
        return self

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
    def from_json(cls, data, n_vertices: int | None = None, source=None) -> "LandmarkDefinition":
        """Parse the dict of :meth:`to_json` (``{"inner": [51 ints], "contour": [17 lists of ints]}``).

        Parameters
        ----------
        data : dict
            As parsed from JSON: every index a non-negative integer (no bools, floats or
            strings), within int64.
        n_vertices : int, optional
            The mesh's vertex count: every index must be below it.
        source : str or Path, optional
            The file the data came from, named in error messages.

        Raises
        ------
        InputError
            Missing keys, wrong types, integers past int64, negative or out-of-range indices.
        """
        where = f"{source}: landmark definition" if source is not None else "landmark definition"
        if not isinstance(data, dict) or "inner" not in data or "contour" not in data:
            got = f"an object with {len(data)} other keys" if isinstance(data, dict) else type(data).__name__
            raise InputError(f"{where}: expected an object with 'inner' and 'contour', got {got}")
        contour = data["contour"]
        if not isinstance(contour, (list, tuple)):
            raise InputError(f"{where}: 'contour' must be a list of {N_JAW} lists, got {type(contour).__name__}")
        try:
            inner = check_index_list(f"{where}: 'inner'", data["inner"])
            lists = tuple(check_index_list(f"{where}: 'contour'[{j}]", c) for j, c in enumerate(contour))
            d = cls(inner, lists)
            if n_vertices is not None:
                d.check_vertex_count(int(n_vertices), where)
        except ShapeError as exc:
            raise InputError(str(exc) if str(exc).startswith(where) else f"{where}: {exc}") from None
        return d

