"""Resolve a mesh argument of the command line: a mesh file or a corpus name like ``id03_smile``."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import MeshFileError
from .landmarks import LandmarkDefinition
from .mesh import read_mesh

__all__ = ["MeshSource", "load_mesh_spec", "is_corpus_topology", "corpus_landmarks"]

_CORPUS_NAME = re.compile(r"^(id\d+)(?:_(\w+))?$")


@dataclass(frozen=True)
class MeshSource:
    """A mesh with what facegeo knows about it.

    ``vertices (n, 3)`` mm, ``faces (m, 3)``, ``colors (n, 3)`` in [0, 1] or None, the landmark
    definition and region labels when the mesh has the corpus topology, and a short ``name``.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None
    landmarks: LandmarkDefinition | None = None
    path: Path | None = None


def is_corpus_topology(faces) -> bool:
    """Whether ``faces (m, 3)`` is the corpus's face array, by its SHA-256 in the shipped manifest
    (:mod:`facegeo.synth.manifest`); the corpus itself is not loaded."""
    from .synth.manifest import faces_digest, load_manifest

    faces = np.asarray(faces)
    return (faces.ndim == 2 and faces.shape[1:] == (3,) and np.issubdtype(faces.dtype, np.integer)
            and faces_digest(faces) == load_manifest()["faces_sha256"])


def corpus_landmarks(faces) -> LandmarkDefinition | None:
    """The corpus landmark definition if ``faces`` is the corpus topology (:func:`is_corpus_topology`), else None."""
    if not is_corpus_topology(faces):
        return None
    from .synth import topology

    return topology()[1]


def load_mesh_spec(spec: str, expression: str | None = None) -> MeshSource:
    """Load ``spec``: an existing mesh file, or a corpus name ``idNN`` / ``idNN_expression``.

    Parameters
    ----------
    spec : str
        File path (PLY, OBJ, ... read by trimesh) or corpus name.
    expression : str, optional
        Expression for a bare ``idNN`` (default ``neutral``); must agree with a suffixed name.

    Raises
    ------
    MeshFileError, UnknownNameError
    """
    path = Path(spec)
    m = _CORPUS_NAME.match(spec)
    if path.is_file() or not m:
        data = read_mesh(path)
        landmarks = corpus_landmarks(data.faces)
        return MeshSource(path.stem, data.vertices, data.faces, data.colors, landmarks, path)
    from .corpus import Corpus

    identity, suffix = m.group(1), m.group(2)
    if suffix and expression and suffix != expression:
        raise MeshFileError(f"{spec!r} names expression {suffix!r} but --expression is {expression!r}")
    expr = suffix or expression or "neutral"
    corpus = Corpus.load()
    return MeshSource(f"{identity}_{expr}", corpus.vertices(identity, expr), corpus.faces,
                      corpus.colors(identity, expr), corpus.landmarks, None)
