"""facegeo.flow: backward map / forward flow on small meshes, extension, smoothing, .flo files."""

import numpy as np
import pytest

from facegeo.errors import InputError, ShapeError
from facegeo.flow import (OUTSIDE, backward_map, extend_flow, forward_flow, harmonic_fill, read_flo, smooth_flow,
                          write_flo)
from facegeo.flow.fields import identity_map, is_fold_free
from facegeo.imageops import sample

SIZE = 96


def grid_mesh(n, origin, step, depth=0.0):
    """``n x n`` vertex grid in image space, triangles wound front-facing (positive area, y down)."""
    yy, xx = np.mgrid[0:n, 0:n]
    v = np.stack([origin[0] + xx.ravel() * step, origin[1] + yy.ravel() * step,
                  np.full(n * n, float(depth))], 1)
    a = (yy[:-1, :-1] * n + xx[:-1, :-1]).ravel()
    f = np.concatenate([np.stack([a, a + 1, a + n], 1), np.stack([a + 1, a + n + 1, a + n], 1)])
    return v.astype(np.float64), f.astype(np.int64)


def pixel_grid():
    return identity_map(SIZE).astype(np.float64)


def test_grid_mesh_is_front_facing():
    v, f = grid_mesh(3, (0, 0), 1)
    p = v[f]
    e1, e2 = p[:, 1, :2] - p[:, 0, :2], p[:, 2, :2] - p[:, 0, :2]
    area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    assert (area > 0).all()


def test_affine_displacement_gives_analytic_map_and_flow():
    v, f = grid_mesh(9, (10.3, 12.1), 9.0)
    a, b = np.array([[1.08, 0.12], [-0.06, 0.93]]), np.array([2.5, -1.75])
    d = v.copy()
    d[:, :2] = v[:, :2] @ a.T + b
    d[:, 2] = 0.01 * v[:, 0]
    m, valid = backward_map(v, d, f, SIZE, backend="reference")
    q = pixel_grid()
    expected = (q - b) @ np.linalg.inv(a).T
    assert valid.sum() > 4000
    np.testing.assert_allclose(m[valid], expected[valid], atol=1e-3)
    covered = (m != OUTSIDE).all(-1)
    assert (m[~covered] == OUTSIDE).all()
    # covered but invalid: only where the source point lies within a pixel of the source outline
    src_pts = m[covered & ~valid]
    lo, hi = v[:, :2].min(0), v[:, :2].max(0)
    assert len(src_pts) < 0.1 * valid.sum()
    assert (np.minimum(src_pts - lo, hi - src_pts).min(-1) < 1.0).all()
    flow, fmask = forward_flow(v, d, f, SIZE, backend="reference")
    np.testing.assert_allclose(flow[fmask], (q @ a.T + b - q)[fmask], atol=1e-3)
    assert (flow[~fmask] == 0).all() and fmask.sum() > 4000


def bumpy_pair():
    """A curved sheet and a smooth non-affine deformation of it."""
    v, f = grid_mesh(25, (8, 8), 3.3)
    x, y = v[:, 0], v[:, 1]
    v[:, 2] = 5 * np.sin(x / 15) * np.cos(y / 20)
    d = v.copy()
    d[:, 0] += 4 * np.sin(y / 25)
    d[:, 1] += 3 * np.cos(x / 30) - 1.0
    return v, d, f


def test_forward_backward_consistency():
    v, d, f = bumpy_pair()
    flow, fmask = forward_flow(v, d, f, SIZE, backend="reference")
    m, valid = backward_map(v, d, f, SIZE, backend="reference")
    # a source pixel p lands at q = p + F(p); the backward map at q points back to p
    p = pixel_grid()[fmask]
    q = p + flow[fmask]
    back = sample(np.where(valid[..., None], m, np.nan), q)
    ok = np.isfinite(back).all(-1)
    assert ok.mean() > 0.9
    err = np.linalg.norm(back[ok] - p[ok], axis=1)
    assert np.median(err) < 0.01 and np.percentile(err, 99) < 0.1, (np.median(err), err.max())


def test_occluded_points_are_invalid():
    # back sheet at depth 10, a small front sheet at depth 0 that moves 20 px right in dst
    vb, fb = grid_mesh(9, (8, 8), 10.0, depth=10.0)
    vf, ff = grid_mesh(3, (30, 30), 10.0, depth=0.0)
    src = np.concatenate([vb, vf])
    faces = np.concatenate([fb, ff + len(vb)])
    dst = src.copy()
    dst[len(vb):, 0] += 20
    m, valid = backward_map(src, dst, faces, SIZE, backend="reference")
    q = pixel_grid()
    hidden_in_src = (q[..., 0] > 30.5) & (q[..., 0] < 49.5) & (q[..., 1] > 30.5) & (q[..., 1] < 49.5)
    front_in_dst = (q[..., 0] >= 50) & (q[..., 0] <= 70) & (q[..., 1] >= 30) & (q[..., 1] <= 50)
    assert not valid[hidden_in_src & ~front_in_dst].any()
    covered = (q >= 8).all(-1) & (q <= 88).all(-1)
    clear = covered & ~hidden_in_src & ~front_in_dst
    shrink = (q > 9).all(-1) & (q < 87).all(-1) & ~((q > 28).all(-1) & (q < 52).all(-1))
    assert valid[clear & shrink].all()
    assert valid[front_in_dst & (q[..., 0] > 52) & (q[..., 0] < 68) & (q[..., 1] > 32) & (q[..., 1] < 48)].all()
    # the same scene with visibility from the depth test turned off accepts them
    _, loose = backward_map(src, dst, faces, SIZE, backend="reference", depth_tolerance=1e6,
                            visibility="plane")
    assert loose[hidden_in_src & ~front_in_dst].all()


def test_flipped_triangles_are_invalid():
    v, f = grid_mesh(5, (20, 20), 10.0)
    d = v.copy()
    d[:, 0] = 100 - v[:, 0]  # mirror: every triangle flips orientation
    _, valid = backward_map(v, d, f, SIZE, backend="reference")
    assert not valid.any()


def _corpus_points(size, yaw_src, yaw_dst, expression="smile"):
    """Source points of a corpus pair's destination pixels: (src px, faces, points (p, 3), triangles (p,))."""
    from facegeo.corpus import Corpus
    from facegeo.flow import common_cameras
    from facegeo.flow.maps import _affine_table, _covered, _evaluate
    from facegeo.render import rasterize

    c = Corpus.load()
    va, vb = c.vertices(c.identities[1], "neutral"), c.vertices(c.identities[1], expression)
    cam_a, cam_b = common_cameras(va, vb, size, (np.deg2rad(yaw_src), 0.0, 0.0), (np.deg2rad(yaw_dst), 0.0, 0.0))
    pa, pb = cam_a.project(va), cam_b.project(vb)
    _pix, t, x, y = _covered(rasterize(pb, c.faces, size, backend="reference"))
    table, _ = _affine_table(pb, c.faces, pa)
    return pa, c.faces, _evaluate(table, t, x, y), t


@pytest.mark.parametrize("yaw_src, yaw_dst, few", [(10.0, -5.0, 0.1), (-25.0, 25.0, None)])
def test_visible_exact_equals_the_full_exact_test_and_tests_few_points(monkeypatch, yaw_src, yaw_dst, few):
    # visible_exact runs the exact test (visible_points) only where the source ids around a
    # point are ambiguous; on corpus faces it must give the full test's answer and skip most points
    import facegeo.flow.maps as maps
    from facegeo.render.raster import id_buffer, visible_points

    src, faces, p, t = _corpus_points(200, yaw_src, yaw_dst)
    full = visible_points(src, faces, p, 200)
    tested = []  # (points sent to the exact test, how many of them came out visible)

    def counting(*args, **kw):
        out = visible_points(*args, **kw)
        tested.append((len(out), int(out.sum())))
        return out

    monkeypatch.setattr(maps, "visible_points", counting)
    fast = maps.visible_exact(src, faces, p, t, id_buffer(src, faces, 200, backend="reference")[0])
    assert len(p) > 10_000 and 0.02 < (~full).mean() < 0.5
    assert (fast != full).sum() <= 1e-4 * len(p), int((fast != full).sum())
    # hidden points must reach the exact test; of the visible ones, few do at a moderate pose
    # change (at 50 deg and 200 px, where triangles are about a pixel, 17 %)
    assert sum(n for n, _ in tested) >= (~full).sum()
    if few is not None:
        assert sum(v for _, v in tested) < few * full.sum(), (tested, int(full.sum()))


def test_visible_exact_sends_occlusion_edges_to_the_exact_test():
    # a front sheet over a back sheet: back-sheet points next to the front sheet's outline see
    # front-sheet ids at some of their four centres (no common vertex) and must come out hidden
    # exactly where visible_points says so; points on open back sheet never reach the exact test
    import facegeo.flow.maps as maps
    from facegeo.render.raster import id_buffer, visible_points

    vb, fb = grid_mesh(9, (8.25, 8.25), 10.0, depth=10.0)
    vf, ff = grid_mesh(3, (30.4, 30.7), 10.0, depth=0.0)
    src = np.concatenate([vb, vf])
    faces = np.concatenate([fb, ff + len(vb)])
    rng = np.random.default_rng(5)
    tri = rng.integers(0, len(fb), 4000)
    w = rng.dirichlet(np.ones(3), 4000)
    pts = np.einsum("kj,kjc->kc", w, src[faces[tri]])
    ids = id_buffer(src, faces, SIZE, backend="reference")[0]
    fast = maps.visible_exact(src, faces, pts, tri, ids)
    full = visible_points(src, faces, pts, SIZE)
    assert 100 < (~full).sum() < 1000
    np.testing.assert_array_equal(fast, full)


def test_input_errors():
    v, f = grid_mesh(3, (0, 0), 10.0)
    with pytest.raises(ShapeError, match="dst_image_vertices"):
        backward_map(v, v[:-1], f, SIZE, backend="reference")
    with pytest.raises(ShapeError, match="faces"):
        forward_flow(v, v, f + 100, SIZE, backend="reference")
    with pytest.raises(ShapeError, match="size"):
        forward_flow(v, v, f, (0, 5), backend="reference")


def test_flo_round_trip(tmp_path):
    flow = np.random.default_rng(3).normal(size=(7, 11, 2)).astype(np.float32)
    path = write_flo(tmp_path / "a.flo", flow)
    data = path.read_bytes()
    assert data[:4] == b"PIEH" and np.frombuffer(data[4:12], "<i4").tolist() == [11, 7]
    assert len(data) == 12 + 7 * 11 * 8
    np.testing.assert_array_equal(read_flo(path), flow)
    assert read_flo(path).flags.c_contiguous


def test_flo_malformed(tmp_path):
    good = write_flo(tmp_path / "g.flo", np.zeros((3, 4, 2))).read_bytes()
    cases = {"magic": b"XXXX" + good[4:], "truncated": good[:-4], "short": good[:6],
             "size": good[:4] + np.array([-1, 3], "<i4").tobytes() + good[12:]}
    for name, data in cases.items():
        p = tmp_path / f"{name}.flo"
        p.write_bytes(data)
        with pytest.raises(InputError):
            read_flo(p)
    with pytest.raises(InputError, match="not found"):
        read_flo(tmp_path / "missing.flo")
    with pytest.raises(ShapeError):
        write_flo(tmp_path / "bad.flo", np.zeros((3, 4)))


def _ellipse(h, w):
    y, x = np.mgrid[0:h, 0:w]
    return ((x - w / 2) / (0.3 * w)) ** 2 + ((y - h / 2) / (0.35 * h)) ** 2 < 1


@pytest.mark.parametrize("size", [64, 300])
def test_extension_keeps_face_and_decays(size):
    mask = _ellipse(size, size)
    y, x = np.mgrid[0:size, 0:size]
    flow = np.stack([4 * np.sin(y / size * 5), 3 * np.cos(x / size * 4)], -1).astype(np.float32)
    flow[~mask] = np.nan
    margin = 0.15 * size
    out, kept = extend_flow(flow, mask, margin, trim=0)
    assert kept.sum() == mask.sum()
    np.testing.assert_array_equal(out[mask], flow[mask])
    import cv2

    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    assert (out[dist >= margin] == 0).all()
    assert np.isfinite(out).all() and is_fold_free(out, kind="flow")
    # continuity across the outline: neighbours just outside are close to the face values
    ring = (dist > 0) & (dist < 1.5)
    near = cv2.dilate(np.where(mask, 1, 0).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert ring.any() and near[ring].all()
    assert np.abs(out[ring]).max() <= np.abs(flow[mask]).max() + 1e-6


def test_harmonic_fill_solves_laplace():
    h, w = 30, 40
    known = np.zeros((h, w), bool)
    known[:, 0] = known[:, -1] = True
    values = np.zeros((h, w, 1))
    values[:, -1] = 39.0
    out = harmonic_fill(values, known, ~known)[..., 0]  # Neumann top/bottom: linear ramp in x
    np.testing.assert_allclose(out, np.tile(np.arange(w, dtype=float), (h, 1)), atol=1e-8)


def test_extension_repairs_a_folding_flow():
    size = 80
    mask = _ellipse(size, size)
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    bump = np.exp(-((x - 40) ** 2 + (y - 38) ** 2) / (2 * 3.0 ** 2))
    flow = np.stack([8 * bump, np.zeros_like(x)], -1)  # folds inside the face (d(dx)/dx < -1)
    assert not is_fold_free(flow, kind="flow")
    out, kept = extend_flow(flow, mask, 20, trim=0)
    assert is_fold_free(out, kind="flow")
    changed = mask & ~kept
    assert changed.any() and changed.sum() < 0.35 * mask.sum()
    assert (np.hypot(x[changed] - 43, y[changed] - 38) < 20).all()  # only around the fold
    np.testing.assert_array_equal(out[kept], flow[kept].astype(np.float32))
    raw, kept_raw = extend_flow(flow, mask, 20, trim=0, repair_folds=False)
    assert (kept_raw == mask).all() and not is_fold_free(raw, kind="flow")
    # trimming erodes the known region by that many pixels
    _, kept2 = extend_flow(flow, mask, 20, trim=2, repair_folds=False)
    import cv2

    assert (kept2 == cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=2).astype(bool)).all()


def test_smoothing_preserves_linear_flow_and_removes_noise():
    size = 64
    mask = _ellipse(size, size)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    const = np.stack([np.full_like(x, 2.5), np.full_like(x, -1.0)], -1)
    out = smooth_flow(const, mask, sigma=3)
    np.testing.assert_allclose(out[mask], const[mask], atol=1e-5)  # normalized: no pull at the outline
    lin = np.stack([0.05 * x, -0.03 * y], -1)
    inner = _ellipse(size, size) & (np.hypot(x - 32, y - 32) < 8)
    np.testing.assert_allclose(smooth_flow(lin, mask, 2)[inner], lin[inner], atol=1e-4)
    noisy = lin + np.random.default_rng(0).normal(0, 0.5, lin.shape).astype(np.float32)
    err_raw = np.linalg.norm(noisy - lin, axis=-1)[mask].mean()
    err_s = np.linalg.norm(smooth_flow(noisy, mask, 2) - lin, axis=-1)[mask].mean()
    assert err_s < 0.4 * err_raw
    np.testing.assert_array_equal(smooth_flow(noisy, mask, 2)[~mask], noisy[~mask])
    np.testing.assert_array_equal(smooth_flow(noisy, mask, 0), noisy)
    with pytest.raises(InputError):
        smooth_flow(noisy, mask, -1)


def _cli(*argv):
    from facegeo.cli import main

    return main(list(argv))


def test_cli_writes_outputs(tmp_path, capsys):
    out = tmp_path / "out"
    rc = _cli("flow", "id00_neutral", "id00_smile", "--size", "64", "--src-yaw", "10", "--backend", "reference",
              "--no-mesh-view", "-o", str(out))
    assert rc == 0, capsys.readouterr().err
    names = {p.name for p in out.iterdir()}
    assert {"flow.flo", "flow.npy", "backward_map.npy", "valid.png", "flow_color.png", "quiver.png",
            "warped.png"} <= names
    assert not any(n.startswith(".") for n in names)  # no temporary files left
    flow = np.load(out / "flow.npy")
    np.testing.assert_array_equal(read_flo(out / "flow.flo"), flow)
    full = np.load(out / "backward_map.npy")
    assert full.shape == (64, 64, 2) and np.isfinite(full).all() and is_fold_free(full)
    assert np.abs(flow).max() > 0.5  # yaw 10 -> 0 and a smile move pixels


def test_cli_errors(tmp_path, capsys):
    from facegeo.corpus import Corpus
    from facegeo.mesh import write_mesh

    corpus = Corpus.load()
    v = corpus.vertices(corpus.identities[0], "neutral")
    other = write_mesh(tmp_path / "other.ply", v, corpus.faces[::-1].copy())
    src = write_mesh(tmp_path / "src.ply", v, corpus.faces)
    assert _cli("flow", str(src), str(other), "--size", "32", "--no-mesh-view", "-o", str(tmp_path / "o")) == 2
    assert "topology" in capsys.readouterr().err
    assert _cli("flow", "id00_neutral", "id00_grin", "--size", "32", "--no-mesh-view", "-o", str(tmp_path / "o")) == 2
    assert "grin" in capsys.readouterr().err
    assert _cli("flow", str(src), "id00_smile", "--size", "32", "--no-mesh-view", "-o", str(src)) == 2
    assert "input" in capsys.readouterr().err
    assert src.stat().st_size > 0 and not (tmp_path / "o").exists()
