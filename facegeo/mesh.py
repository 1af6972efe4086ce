"""Triangle meshes that share one topology: reading, writing and checking them.

Vertices are ``(n, 3)`` float64 C-contiguous; faces ``(m, 3)`` int64; colours ``(n, 3)`` float64
in [0, 1]. Files are binary PLY (vertex positions float32, colours uint8) that trimesh and
pyvista both read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import MeshFileError, ShapeError, TopologyError
from .fileio import atomic_open
from .validate import check_array, check_faces, check_vertices

__all__ = ["MeshData", "read_mesh", "write_mesh", "check_same_topology", "face_normals", "vertex_normals"]


@dataclass(frozen=True)
class MeshData:
    """A mesh as plain arrays: ``vertices (n, 3)`` float64, ``faces (m, 3)`` int64, ``colors (n, 3)`` or None."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None = None


def read_mesh(path) -> MeshData:
    """Read a mesh file (PLY, OBJ, ... anything trimesh reads) without merging or reordering vertices.

    A triangle PLY goes through trimesh's PLY parser alone (much faster than ``trimesh.load``,
    which builds a scene and face colours); anything else through ``trimesh.load``.

    Raises
    ------
    MeshFileError
        If the file is missing, unreadable, or not a triangle mesh.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise MeshFileError(f"mesh file not found: {path}")
    if path.suffix.lower() == ".ply":
        try:
            with open(path, "rb") as fh:
                raw = trimesh.exchange.ply.load_ply(fh)
        except Exception as exc:
            raise MeshFileError(f"cannot read mesh file {path}: {exc}") from None
        v, f = raw.get("vertices"), raw.get("faces")
        if v is not None and f is not None and np.ndim(v) == 2 and np.ndim(f) == 2 and np.shape(f)[1] == 3:
            return _mesh_data(path, v, f, raw.get("vertex_colors"))
    try:
        mesh = trimesh.load(path, process=False, maintain_order=True, force="mesh")
    except Exception as exc:
        raise MeshFileError(f"cannot read mesh file {path}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshFileError(f"{path} holds no triangle mesh")
    vc = getattr(mesh.visual, "vertex_colors", None) if mesh.visual.kind == "vertex" else None
    return _mesh_data(path, mesh.vertices, mesh.faces, vc)


def _mesh_data(path, vertices, faces, vertex_colors) -> MeshData:
    """The arrays read from ``path`` checked against the contract: finite ``(n, 3)`` vertices,
    ``(m, 3)`` faces indexing them, colours ``(n, 3)`` in [0, 1] (or None)."""
    if len(vertices) == 0 or len(faces) == 0:
        raise MeshFileError(f"{path} holds no triangle mesh")
    try:
        v = check_vertices("vertices", np.asarray(vertices, dtype=np.float64))
        f = check_faces("faces", np.asarray(faces, dtype=np.int64), len(v))
    except (ShapeError, ValueError, TypeError, OverflowError) as exc:
        raise MeshFileError(f"{path}: malformed mesh: {exc}") from None
    if not np.isfinite(v).all():
        raise MeshFileError(f"{path}: non-finite vertex coordinates")
    colors = None
    if vertex_colors is not None and len(vertex_colors) == len(v):
        c = np.asarray(vertex_colors)
        if c.ndim == 2 and c.shape[1] >= 3 and np.issubdtype(c.dtype, np.number):
            colors = np.clip(np.ascontiguousarray(c[:, :3], dtype=np.float64) / 255.0, 0.0, 1.0)
    return MeshData(v, f, colors)


def write_mesh(path, vertices, faces, colors=None) -> Path:
    """Write a binary PLY atomically (temporary file + rename). Returns the path.

    Parameters
    ----------
    vertices : (n, 3) float, stored as float32
    faces : (m, 3) int
    colors : (n, 3) float in [0, 1], optional; stored as uint8 RGB
    """
    import trimesh

    v = check_vertices("vertices", vertices)
    f = check_faces("faces", faces, len(v))
    kwargs = {}
    if colors is not None:
        c = check_array("colors", colors, (len(v), 3))
        rgba = np.concatenate([np.round(np.clip(c, 0, 1) * 255).astype(np.uint8),
                               np.full((len(v), 1), 255, np.uint8)], axis=1)
        kwargs["vertex_colors"] = rgba
    mesh = trimesh.Trimesh(v.astype(np.float32), f, process=False, **kwargs)
    path = Path(path)
    with atomic_open(path) as fh:
        fh.write(trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
    return path


def check_same_topology(faces_a, faces_b, what: str = "meshes") -> None:
    """Raise :class:`TopologyError` unless the two face arrays are identical."""
    a, b = np.asarray(faces_a), np.asarray(faces_b)
    if a.shape != b.shape or not np.array_equal(a, b):
        raise TopologyError(f"{what} do not share one topology: faces {a.shape} vs {b.shape}"
                            + ("" if a.shape != b.shape else f", {int((a != b).any(1).sum())} faces differ"))


def face_normals(vertices, faces) -> np.ndarray:
    """``(m, 3)`` unnormalised face normals (cross product; length = 2 x area), right-hand rule."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def vertex_normals(vertices, faces) -> np.ndarray:
    """``(n, 3)`` area-weighted unit vertex normals."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    fn = face_normals(v, f)
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norm > 0, norm, 1.0)
