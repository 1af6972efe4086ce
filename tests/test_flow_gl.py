"""backward_map(method="gl"): the GL fast path against analytic maps and the exact method on small meshes."""

import numpy as np
import pytest

from facegeo.errors import BackendError, InputError, ShapeError, UnknownNameError
from facegeo.flow import OUTSIDE, backward_map
from facegeo.flow.fields import identity_map

SIZE = (80, 96)  # height != width: catches swapped axes


@pytest.fixture(scope="module")
def backend():
    from facegeo.render import gl

    try:
        return gl.resolve_backend("auto")
    except BackendError as exc:
        pytest.skip(f"no offscreen GL backend: {exc}")


def grid_mesh(n, origin, step, depth=0.0):
    """``n x n`` vertex grid in image space, front-facing triangles (positive area, y down)."""
    yy, xx = np.mgrid[0:n, 0:n]
    v = np.stack([origin[0] + xx.ravel() * step, origin[1] + yy.ravel() * step, np.full(n * n, float(depth))], 1)
    a = (yy[:-1, :-1] * n + xx[:-1, :-1]).ravel()
    f = np.concatenate([np.stack([a, a + 1, a + n], 1), np.stack([a + 1, a + n + 1, a + n], 1)])
    return v.astype(np.float64), f.astype(np.int64)


def both(src, dst, faces, size=SIZE, **kw):
    exact = backward_map(src, dst, faces, size, backend="reference", **kw)
    fast = backward_map(src, dst, faces, size, method="gl", **kw)
    return exact, fast


@pytest.mark.gl
def test_affine_map_is_analytic_and_matches_exact(backend):
    v, f = grid_mesh(9, (8.3, 6.1), 8.0)
    a, b = np.array([[1.08, 0.12], [-0.06, 0.93]]), np.array([2.5, -1.75])
    d = v.copy()
    d[:, :2] = v[:, :2] @ a.T + b
    d[:, 2] = 0.01 * v[:, 0]
    (m_e, v_e), (m_g, v_g) = both(v, d, f)
    assert m_g.dtype == np.float32 and m_g.shape == SIZE + (2,) and v_g.dtype == bool and v_g.shape == SIZE
    q = identity_map(SIZE).astype(np.float64)
    expected = (q - b) @ np.linalg.inv(a).T
    assert v_g.sum() > 3500
    np.testing.assert_allclose(m_g[v_g], expected[v_g], atol=1e-3)
    cov_e, cov_g = (m_e != OUTSIDE).all(-1), (m_g != OUTSIDE).all(-1)
    assert (cov_e == cov_g).mean() > 0.999 and (v_e == v_g).mean() > 0.999
    assert (m_g[~cov_g] == OUTSIDE).all() and not v_g[~cov_g].any()
    np.testing.assert_allclose(m_g[v_e & v_g], m_e[v_e & v_g], atol=1e-3)


def two_sheets():
    """``(src, dst, faces, n_big)``: in the source a small sheet lies in front of a big one's middle;
    in the destination it moves aside, uncovering big-sheet points that the source does not show."""
    big_v, big_f = grid_mesh(7, (10.0, 10.0), 10.0, depth=20.0)
    small_v, small_f = grid_mesh(4, (35.0, 30.0), 6.0, depth=5.0)
    src = np.concatenate([big_v, small_v])
    faces = np.concatenate([big_f, small_f + len(big_v)])
    dst = src.copy()
    dst[len(big_v):, 0] += 30.0
    return src, dst, faces, len(big_v)


@pytest.mark.gl
def test_occluded_source_points_are_invalid(backend):
    src, dst, faces, _ = two_sheets()
    (m_e, v_e), (m_g, v_g) = both(src, dst, faces)
    hidden = (m_g[..., 0] > 36) & (m_g[..., 0] < 52) & (m_g[..., 1] > 31) & (m_g[..., 1] < 47)
    big_in_dst = (identity_map(SIZE)[..., 0] < 64) | (identity_map(SIZE)[..., 0] > 84)
    assert (hidden & big_in_dst).sum() > 100 and not v_g[hidden & big_in_dst].any()
    assert v_g.sum() > 3000
    assert (v_e == v_g).mean() > 0.998
    np.testing.assert_allclose(m_g[v_e & v_g], m_e[v_e & v_g], atol=1e-3)


@pytest.mark.gl
def test_source_depth_kept_between_calls_only_for_the_same_source(backend):
    # the pass keeps the last source's depth: one source into several destinations gives what a
    # fresh draw gives, and another source in between is drawn anew (else the occluder of the
    # first would hide points of the second, or the other way round)
    from facegeo.render import glmap

    occluded, dst, faces, n_big = two_sheets()
    clear = occluded.copy()
    clear[n_big:, 2] = 40.0   # the small sheet behind the big one: hides nothing of it
    dst2 = dst.copy()
    dst2[:, 1] += 1.5

    def fresh(src, d):
        for p in glmap._map_passes.values():
            p.depth_of = None
        return backward_map(src, d, faces, SIZE, method="gl", visibility="plane")

    expected = {k: fresh(*k_args) for k, k_args in
                (("o1", (occluded, dst)), ("o2", (occluded, dst2)), ("c1", (clear, dst)))}
    assert (expected["o1"][1] != expected["c1"][1]).sum() > 100   # the two sources differ in what they hide
    for key, src, d in (("o1", occluded, dst), ("o2", occluded, dst2), ("c1", clear, dst), ("o1", occluded, dst),
                        ("c1", clear, dst), ("o2", occluded, dst2)):
        m, v = backward_map(src, d, faces, SIZE, method="gl", visibility="plane")
        np.testing.assert_array_equal(m, expected[key][0])
        np.testing.assert_array_equal(v, expected[key][1])


@pytest.mark.gl
def test_depth_tolerance_is_applied(backend):
    # in the source an occluder lies 0.6 px in front of the sheet; in the destination the sheet
    # moves 4 px right and the occluder leaves the image: valid with a tolerance of 1, not of 0.3
    # (the plane test's slack; the exact test, the default, has none)
    sheet, f = grid_mesh(6, (12.0, 10.0), 12.0, depth=3.0)
    occluder = sheet.copy()
    occluder[:, 2] = 2.4
    src = np.concatenate([sheet, occluder])
    dst = np.concatenate([sheet + np.array([4.0, 0.0, 0.0]), occluder + np.array([400.0, 0.0, 0.0])])
    faces = np.concatenate([f, f + len(sheet)])
    for tol, expect in ((1.0, True), (0.3, False)):
        (m_e, v_e), (m_g, v_g) = both(src, dst, faces, depth_tolerance=tol, visibility="plane")
        inner = (m_g[..., 0] > 14) & (m_g[..., 0] < 70) & (m_g[..., 1] > 12) & (m_g[..., 1] < 68)
        assert inner.sum() > 2000
        assert (v_g[inner] == expect).all() and (v_e[inner] == expect).all()


@pytest.mark.gl
def test_flipped_triangles_and_outside_sources_are_invalid(backend):
    v, f = grid_mesh(6, (10.0, 10.0), 10.0)
    mirrored = v.copy()
    mirrored[:, 0] = 70.0 - v[:, 0]  # the destination is the source mirrored: every triangle flips
    (_, v_e), (m_g, v_g) = both(v, mirrored, f)
    assert (m_g != OUTSIDE).all(-1).sum() > 2000 and not v_g.any() and not v_e.any()
    shifted = v.copy()
    shifted[:, 0] -= 40.0  # source half outside the image on the left
    (m_e, v_e), (m_g, v_g) = both(shifted, v, f)
    cov = (m_g != OUTSIDE).all(-1)
    assert not v_g[cov & (m_g[..., 0] < -0.5)].any()
    assert v_g[cov & (m_g[..., 0] > 1.0)].all()
    assert (v_e == v_g).mean() > 0.999


@pytest.mark.gl
def test_out_arrays_are_filled_in_place(backend):
    v, f = grid_mesh(5, (10.0, 10.0), 12.0)
    d = v + np.array([3.0, -2.0, 0.0])
    out = (np.full(SIZE + (2,), 7.0, np.float32), np.ones(SIZE, bool))
    m, valid = backward_map(v, d, f, SIZE, method="gl", out=out)
    assert m is out[0] and valid is out[1]
    m2, valid2 = backward_map(v, d, f, SIZE, method="gl")
    np.testing.assert_array_equal(m, m2)
    np.testing.assert_array_equal(valid, valid2)
    with pytest.raises(ShapeError, match="out map"):
        backward_map(v, d, f, SIZE, method="gl", out=(np.zeros((3, 3, 2), np.float32), out[1]))
    with pytest.raises(ShapeError, match="out valid"):
        backward_map(v, d, f, SIZE, method="gl", out=(out[0], np.zeros(SIZE, np.uint8)))


@pytest.mark.gl
def test_empty_mesh_gives_outside_everywhere(backend):
    v, _ = grid_mesh(3, (5.0, 5.0), 5.0)
    m, valid = backward_map(v, v, np.zeros((0, 3), np.int64), SIZE, method="gl")
    assert (m == OUTSIDE).all() and not valid.any()


def test_bad_arguments():
    v, f = grid_mesh(3, (5.0, 5.0), 5.0)
    with pytest.raises(UnknownNameError, match="method"):
        backward_map(v, v, f, SIZE, method="fast")
    with pytest.raises(UnknownNameError, match="GL backend"):
        backward_map(v, v, f, SIZE, method="gl", backend="reference")
    from facegeo.render import rasterize

    r = rasterize(v, f, SIZE, backend="reference")
    with pytest.raises(InputError, match="exact"):
        backward_map(v, v, f, SIZE, method="gl", dst_raster=r)
    with pytest.raises(ShapeError):
        backward_map(v, v[:-1], f, SIZE, method="gl")


def test_reference_environment_falls_back_to_exact(monkeypatch):
    v, f = grid_mesh(6, (10.0, 10.0), 10.0)
    d = v + np.array([2.0, 1.0, 0.0])
    monkeypatch.setenv("FACEGEO_GL_BACKEND", "reference")
    m_g, v_g = backward_map(v, d, f, SIZE, method="gl")
    m_e, v_e = backward_map(v, d, f, SIZE, backend="reference")
    np.testing.assert_array_equal(m_g, m_e)
    np.testing.assert_array_equal(v_g, v_e)
    out = (np.zeros(SIZE + (2,), np.float32), np.zeros(SIZE, bool))
    m_o, v_o = backward_map(v, d, f, SIZE, method="gl", out=out)
    assert m_o is out[0] and v_o is out[1]
    np.testing.assert_array_equal(m_o, m_e)
    np.testing.assert_array_equal(v_o, v_e)


@pytest.mark.gl
def test_render_gl_backward_map_is_the_fast_path_and_validates(backend):
    # the public render API behind backward_map(method="gl"): same arrays, its own validation
    from facegeo.render import gl_backward_map

    v, f = grid_mesh(7, (9.0, 7.0), 9.0)
    d = v.copy()
    d[:, :2] = v[:, :2] @ np.array([[1.05, 0.1], [-0.04, 0.97]]).T + np.array([1.5, -2.0])
    m_f, v_f = backward_map(v, d, f, SIZE, method="gl", visibility="plane")
    m_r, v_r = gl_backward_map(v, d, f, SIZE, backend=backend)
    np.testing.assert_array_equal(m_r, m_f)
    np.testing.assert_array_equal(v_r, v_f)
    assert v_r.sum() > 2000
    m_x, _ = gl_backward_map(v, d, f, SIZE, fill=-7.0)
    assert (m_x[(m_r == OUTSIDE).all(-1)] == -7.0).all()
    with pytest.raises(ShapeError, match="dst_image_vertices"):
        gl_backward_map(v, d[:-1], f, SIZE)
    with pytest.raises(ShapeError, match="faces"):
        gl_backward_map(v, d, f + len(v), SIZE)
