"""Reference rasterizer and raster API on hand-made triangles (no GL)."""

import numpy as np
import pytest

from facegeo.errors import ShapeError, UnknownNameError
from facegeo.render import Raster, interpolate, raster_from_ids, rasterize


def ref(v, f, size, **kw):
    return rasterize(np.asarray(v, float), np.asarray(f), size, backend="reference", **kw)


def covered(r, t=None):
    """Set of covered (x, y) pixel centres (of triangle t if given)."""
    ii, jj = np.nonzero(r.mask if t is None else r.triangle == t)
    return {(int(j), int(i)) for i, j in zip(ii, jj)}


def test_pixel_centre_convention():
    # Pixel (i, j) is sampled at (x=j, y=i): this triangle strictly contains (1,1), (2,1), (1,2)
    # and (x=1, y=1) is nowhere near an edge.
    r = ref([[0.5, 0.5, 0], [3.4, 0.5, 0], [0.5, 3.4, 0]], [[0, 1, 2]], (6, 8))
    assert covered(r) == {(1, 1), (2, 1), (1, 2)}
    assert r.triangle.shape == (6, 8) and r.triangle.dtype == np.int32
    assert r.bary.shape == (6, 8, 3) and r.bary.dtype == np.float32
    assert r.depth.dtype == np.float32 and np.isinf(r.depth[~r.mask]).all()
    assert (r.bary[~r.mask] == 0).all()
    # Shifting the triangle by one pixel in x shifts coverage by one column.
    r2 = ref([[1.5, 0.5, 0], [4.4, 0.5, 0], [1.5, 3.4, 0]], [[0, 1, 2]], (6, 8))
    assert covered(r2) == {(2, 1), (3, 1), (2, 2)}


@pytest.mark.parametrize("flip", [False, True])
def test_top_left_tie_rule_on_shared_edges(flip):
    # Square [0,4]^2 cut along its diagonal, all edges through pixel centres.
    v = [[0, 0, 0], [4, 0, 0], [4, 4, 0], [0, 4, 0]]
    f = np.array([[0, 1, 2], [0, 2, 3]])
    if flip:
        f = f[:, ::-1]
    r = ref(v, f, 8)
    # Top and left edges of the square are in, right and bottom out.
    assert covered(r) == {(x, y) for x in range(4) for y in range(4)}
    # The diagonal pixels (x == y) go to exactly one triangle: the one for which the diagonal is a
    # left edge (traversed upwards with the interior on its right on screen): the upper-right one.
    diag = {(k, k) for k in range(4)}
    assert diag <= covered(r, 0)
    assert not diag & covered(r, 1)


def test_single_triangle_edges_follow_top_left_rule():
    # Right triangle with a horizontal top edge and a vertical left edge through pixel centres.
    r = ref([[1, 1, 0], [5, 1, 0], [1, 5, 0]], [[0, 1, 2]], 8)
    expect = {(x, y) for x in range(1, 6) for y in range(1, 6) if x + y < 6}  # hypotenuse excluded
    assert covered(r) == expect


def test_watertight_on_pixel_aligned_mesh():
    # A fan/grid mesh with every vertex on a pixel centre: each covered pixel exactly once, no holes.
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(3)
    pts = np.vstack([[[0, 0], [20, 0], [20, 20], [0, 20]], rng.integers(0, 21, (40, 2))])
    pts = np.unique(pts, axis=0).astype(float)
    tri = Delaunay(pts).simplices
    v = np.column_stack([pts, np.zeros(len(pts))])
    r = ref(v, tri, 24)
    assert covered(r) == {(x, y) for x in range(20) for y in range(20)}
    # Each pixel belongs to exactly one triangle: rasterizing triangles one by one never overlaps.
    count = np.zeros((24, 24), int)
    for t in range(len(tri)):
        count += ref(v, tri[t:t + 1], 24).mask
    assert count[:20, :20].min() == 1 and count.max() == 1


def test_depth_test_nearest_wins_and_ties_go_to_smaller_index():
    near = [[0, 0, 1.0], [9, 0, 1.0], [0, 9, 1.0]]
    far = [[0, 0, 5.0], [9, 0, 5.0], [0, 9, 5.0]]
    for order in ([near, far], [far, near]):
        v = np.array(order[0] + order[1])
        r = ref(v, [[0, 1, 2], [3, 4, 5]], 10)
        winner = 0 if order[0] is near else 1
        assert (r.triangle[r.mask] == winner).all()
        assert np.allclose(r.depth[r.mask], 1.0)
    # Crossing triangles: depth along x decides per pixel.
    v = np.array([[0, 0, 0], [9, 0, 9], [0, 9, 0], [0, 0, 9], [9, 0, 0], [0, 9, 9.0]])
    r = ref(v, [[0, 1, 2], [3, 4, 5]], 10)
    ii, jj = np.nonzero(r.mask)
    z0, z1 = jj, 9 - jj
    expect = np.where(z0 < z1, 0, np.where(z1 < z0, 1, 0))
    assert (r.triangle[ii, jj] == expect).all()
    # Equal depth: smaller triangle index wins.
    v = np.array(near + near)
    r = ref(v, [[0, 1, 2], [3, 4, 5]], 10)
    assert (r.triangle[r.mask] == 0).all()


def test_interpolation_reproduces_linear_attributes():
    rng = np.random.default_rng(0)
    from scipy.spatial import Delaunay

    pts = rng.uniform(-5, 69, (200, 2))
    f = Delaunay(pts).simplices
    v = np.column_stack([pts, 3.0 + 0.1 * pts[:, 0] - 0.05 * pts[:, 1]])
    r = ref(v, f, (60, 64))
    assert r.mask.all()  # the hull covers the whole image
    pos = interpolate(r, f, v)
    ii, jj = np.mgrid[:60, :64]
    assert np.abs(pos[..., 0] - jj).max() < 1e-4
    assert np.abs(pos[..., 1] - ii).max() < 1e-4
    assert np.abs(pos[..., 2] - r.depth).max() < 1e-4
    assert np.abs(r.depth - (3.0 + 0.1 * jj - 0.05 * ii)).max() < 1e-4
    assert np.allclose(r.bary.sum(-1), 1, atol=1e-6) and r.bary.min() > -1e-6
    s = interpolate(r, f, 2 * v[:, 0] - v[:, 1])  # scalar attribute -> (H, W)
    assert s.shape == (60, 64) and np.abs(s - (2 * jj - ii)).max() < 1e-4


def test_interpolate_is_zero_outside_mask():
    r = ref([[1, 1, 0], [5, 1, 0], [1, 5, 0]], [[0, 1, 2]], 8)
    out = interpolate(r, [[0, 1, 2]], np.ones((3, 2)))
    assert out.shape == (8, 8, 2)
    assert (out[~r.mask] == 0).all() and np.allclose(out[r.mask], 1)


def test_cull_back():
    ccw_model = [[0, 0, 0], [8, 0, 0], [0, 8, 0]]  # positive image-space area: front
    f = [[0, 1, 2]]
    assert ref(ccw_model, f, 10, cull_back=True).mask.any()
    assert not ref(ccw_model, [[0, 2, 1]], 10, cull_back=True).mask.any()
    assert ref(ccw_model, [[0, 2, 1]], 10).mask.sum() == ref(ccw_model, f, 10).mask.sum()


def test_clipping_and_large_triangles():
    # Partly outside the image, one huge triangle (several batches worth of candidates) and one
    # completely outside.
    v = [[-100, -100, 0], [700, -100, 0], [-100, 700, 0], [900, 900, 0], [950, 900, 0], [900, 950, 0]]
    r = ref(v, [[0, 1, 2], [3, 4, 5]], (300, 500))
    ii, jj = np.mgrid[:300, :500]
    assert (r.mask == (jj + ii < 600)).all()
    assert not (r.triangle == 1).any()


def test_degenerate_and_empty():
    r = ref([[0, 0, 0], [5, 5, 0], [9, 9, 0]], [[0, 1, 2]], 10)
    assert not r.mask.any()
    r = ref(np.zeros((3, 3)), np.zeros((0, 3), int), 4)
    assert not r.mask.any() and isinstance(r, Raster) and r.size == (4, 4)


def test_raster_from_ids_matches_rasterize():
    v = np.array([[0.2, 0.3, 1], [9.1, 0.7, 2], [0.4, 8.8, 3]])
    r = ref(v, [[0, 1, 2]], 10)
    r2 = raster_from_ids(r.triangle, v, [[0, 1, 2]])
    assert np.array_equal(r.bary, r2.bary) and np.array_equal(r.depth, r2.depth)
    with pytest.raises(ShapeError, match="triangle"):
        raster_from_ids(np.full((4, 4), 3), v, [[0, 1, 2]])


@pytest.mark.parametrize("args, match", [
    ((np.zeros((3, 2)), [[0, 1, 2]], 8), "vertices_image"),
    ((np.zeros((3, 3)), [[0, 1, 3]], 8), "faces"),
    ((np.zeros((3, 3)), [[0, 1, -1]], 8), "faces"),
    ((np.zeros((3, 3)), [[0, 1]], 8), "faces"),
    ((np.zeros((3, 3)), [[0, 1, 2]], 0), "size"),
    ((np.zeros((3, 3)), [[0, 1, 2]], (4, -1)), "size"),
    ((np.zeros((3, 3)), [[0, 1, 2]], "big"), "size"),
    ((np.full((3, 3), np.nan), [[0, 1, 2]], 8), "vertices_image"),
])
def test_bad_input(args, match):
    with pytest.raises(ShapeError, match=match):
        rasterize(*args, backend="reference")


def test_unknown_backend_and_bad_attributes():
    with pytest.raises(UnknownNameError):
        rasterize(np.zeros((3, 3)), [[0, 1, 2]], 8, backend="vulkan")
    r = ref([[1, 1, 0], [5, 1, 0], [1, 5, 0]], [[0, 1, 2]], 8)
    with pytest.raises(ShapeError, match="faces"):
        interpolate(r, [[0, 1, 2]], np.ones((2, 3)))  # too few vertices for the faces
    with pytest.raises(ShapeError, match="attributes"):
        interpolate(r, [[0, 1, 2]], np.ones((3, 2, 2)))


def _run_python(code, **env):
    import os
    import subprocess
    import sys

    e = {k: v for k, v in os.environ.items() if k not in ("PYOPENGL_PLATFORM", "FACEGEO_GL_BACKEND")}
    e.update(env)
    return subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, timeout=120)


def test_backend_env_reference_never_loads_gl():
    code = ("import sys, numpy as np\nfrom facegeo.render import rasterize, active_backend\n"
            "r = rasterize(np.array([[0, 0, 0], [9, 0, 0], [0, 9, 0.0]]), [[0, 1, 2]], 10)\n"
            "assert r.mask.sum() == 45, r.mask.sum()\n"
            "assert 'OpenGL' not in sys.modules and active_backend() is None\nprint('ok')")
    proc = _run_python(code, FACEGEO_GL_BACKEND="reference")
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr


def test_no_gl_backend_error_names_both_and_auto_falls_back():
    # Both probes fail (simulated): explicit GL requests raise a BackendError naming what was
    # tried, why, and the Debian packages; "auto" rasterizes with the reference and warns.
    code = ("import sys, warnings, numpy as np\nfrom facegeo.render import gl, rasterize\n"
            "gl._PROBES.update(egl=lambda: 'no display (simulated)', osmesa=lambda: 'no lib (simulated)')\n"
            "from facegeo.errors import BackendError\n"
            "try:\n    gl.resolve_backend('auto')\nexcept BackendError as e:\n    print('ERR', e)\n"
            "with warnings.catch_warnings(record=True) as w:\n    warnings.simplefilter('always')\n"
            "    r = rasterize(np.array([[0, 0, 0], [9, 0, 0], [0, 9, 0.0]]), [[0, 1, 2]], 10)\n"
            "print('WARN', len(w), r.mask.sum(), 'OpenGL' in sys.modules)")
    proc = _run_python(code)
    assert proc.returncode == 0, proc.stderr
    err = proc.stdout.split("ERR", 1)[1]
    for word in ("egl", "osmesa", "no display (simulated)", "no lib (simulated)", "libegl1", "libosmesa6"):
        assert word in err
    assert "WARN 1 45 False" in proc.stdout


def test_unknown_backend_env():
    code = ("import numpy as np\nfrom facegeo.render import rasterize\nfrom facegeo.errors import UnknownNameError\n"
            "try:\n    rasterize(np.zeros((3, 3)), [[0, 1, 2]], 4)\nexcept UnknownNameError as e:\n    print('ERR', e)")
    proc = _run_python(code, FACEGEO_GL_BACKEND="vulkan")
    assert "ERR" in proc.stdout and "vulkan" in proc.stdout, proc.stderr
