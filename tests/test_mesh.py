import numpy as np
import pytest
import trimesh

from facegeo.errors import MeshFileError, TopologyError
from facegeo.mesh import check_same_topology, read_mesh, vertex_normals, write_mesh


def _sphere():
    m = trimesh.creation.icosphere(2, radius=10.0)
    return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)


def test_ply_round_trip_keeps_order_and_colours(tmp_path):
    v, f = _sphere()
    rng = np.random.default_rng(0)
    c = rng.uniform(size=v.shape)
    p = write_mesh(tmp_path / "a.ply", v, f, c)
    m = read_mesh(p)
    np.testing.assert_allclose(m.vertices, v.astype(np.float32), atol=0)
    np.testing.assert_array_equal(m.faces, f)
    np.testing.assert_allclose(m.colors, np.round(c * 255) / 255, atol=1e-12)
    assert not list(tmp_path.glob(".*tmp"))  # atomic write leaves no temporary behind


def test_read_errors(tmp_path):
    with pytest.raises(MeshFileError, match="not found"):
        read_mesh(tmp_path / "missing.ply")
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nend_header\n\x00\x01")
    with pytest.raises(MeshFileError):
        read_mesh(bad)


def test_topology_check():
    v, f = _sphere()
    check_same_topology(f, f.copy())
    g = f.copy()
    g[0] = g[0, ::-1]
    with pytest.raises(TopologyError, match="1 faces differ"):
        check_same_topology(f, g)
    with pytest.raises(TopologyError):
        check_same_topology(f, f[:-1])


def test_vertex_normals_point_outwards():
    v, f = _sphere()
    n = vertex_normals(v, f)
    assert np.all(np.einsum("ij,ij->i", n, v / np.linalg.norm(v, axis=1, keepdims=True)) > 0.95)
