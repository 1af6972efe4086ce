"""Transfer artifacts of issue 14: background in the crop, tears in the map, holes, no mouth interior."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest


# ---- 1. the crop's face support -------------------------------------------------------------

@pytest.fixture(scope="module")
def turned_face():
    """A corpus face turned 25 deg, albedo render on blue, with its true landmarks."""
    from facegeo.camera import framing_camera
    from facegeo.corpus import Corpus
    from facegeo.render import render_face

    c = Corpus.load()
    v = c.vertices("id03", "smile")
    cam = framing_camera(v, 200, yaw=np.radians(25))
    return render_face(v, c.faces, c.colors("id03"), cam, 200, shading="albedo", landmarks=c.landmarks,
                       backend="reference", background=(20, 60, 255))


def test_face_support_drops_background_inside_a_too_wide_jaw_contour(turned_face):
    import cv2

    from facegeo.imageops.crop import face_support
    from facegeo.landmarks.parts import hull_mask

    r = turned_face
    lm = r.landmarks.copy()
    centre = lm[27:36].mean(0)
    lm[:17] = centre + 1.25 * (lm[:17] - centre)        # a jaw contour beyond the real cheek
    hull = hull_mask(lm, r.mask.shape) > 0
    assert (hull & ~r.mask).sum() > 200                  # the premise: the hull takes background
    support = face_support(r.image, lm)
    assert (support & ~r.mask).sum() == 0
    face_in_hull = (cv2.erode(r.mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0) & hull
    assert (support & face_in_hull).sum() >= 0.95 * face_in_hull.sum()


def test_fill_invalid_leaves_no_black():
    from facegeo.imageops.crop import fill_invalid

    img = np.full((40, 40, 3), (200, 150, 120), np.uint8)
    valid = np.ones((40, 40), bool)
    valid[15:18, 8:30] = False                           # an arc of undefined pixels
    img[~valid] = 0
    where = np.zeros((40, 40), bool)
    where[10:25, 5:35] = True
    out = fill_invalid(img, valid, where)
    assert np.abs(out[~valid].astype(int) - (200, 150, 120)).max() <= 2
    assert np.array_equal(out[valid], img[valid])
    where[:, 20:] = False                                # invalid pixels outside ``where`` stay
    assert (fill_invalid(img, valid, where)[16, 25] == 0).all()


# ---- 2. tears -------------------------------------------------------------------------------

def test_tear_repair_makes_a_stepped_map_continuous():
    from facegeo.flow.extend import TEAR, extend_flow, max_jump
    from facegeo.flow.fields import flow_to_map, is_fold_free

    h, w = 60, 80
    flow = np.zeros((h, w, 2))
    flow[:, 40:, 1] = 5.0                                 # the right half samples 5 px lower: a tear
    mask = np.zeros((h, w), bool)
    mask[10:50, 10:70] = True
    torn, _ = extend_flow(flow, mask)                     # off by default (two poses: occlusion edges)
    fixed, kept = extend_flow(flow, mask, tear=TEAR)
    assert max_jump(flow_to_map(torn)) > 4.5
    assert max_jump(flow_to_map(fixed)) <= TEAR
    assert is_fold_free(flow_to_map(fixed))
    assert not kept[:, 38:42].any() and kept[20:40, 15:25].all()   # only a band around the step is re-solved


def test_tear_repair_keeps_a_smooth_map():
    from facegeo.flow.extend import TEAR, extend_flow

    h, w = 50, 50
    ys, xs = np.mgrid[0:h, 0:w]
    flow = np.stack([0.3 * xs - 7, 0.2 * ys - 5], -1).astype(float)   # 0.3 px per px: a stretch, no tear
    mask = np.zeros((h, w), bool)
    mask[5:45, 5:45] = True
    out, kept = extend_flow(flow, mask, tear=TEAR)
    inner = np.zeros((h, w), bool)
    inner[8:42, 8:42] = True
    assert kept[inner].all()
    np.testing.assert_allclose(out[inner], flow[inner], atol=1e-5)


def test_expression_map_has_no_tear_where_the_mesh_overlaps_itself():
    from facegeo.flow.expression import expression_map
    from facegeo.flow.extend import TEAR, max_jump

    # a strip of two triangles per cell; the destination folds the middle column over its neighbour
    xs, ys = np.meshgrid(np.arange(0, 61, 6.0), np.arange(0, 49, 6.0))
    src = np.c_[xs.ravel() + 10, ys.ravel() + 10, np.zeros(xs.size)]
    nx = xs.shape[1]
    faces = []
    for r in range(xs.shape[0] - 1):
        for c in range(nx - 1):
            a = r * nx + c
            faces += [(a, a + 1, a + nx + 1), (a, a + nx + 1, a + nx)]
    dst = src.copy()
    col = np.isin(np.arange(xs.size) % nx, [5])
    dst[col, 0] += 9.0                                      # pushed past its right neighbour: overlap
    dst[col, 2] -= 1.0                                      # and in front of it
    faces = np.asarray(faces, np.int64)
    face = np.zeros((70, 80), bool)
    face[14:54, 14:66] = True
    torn = expression_map(src, dst, faces, (70, 80), backend="reference", tear=None)
    fixed = expression_map(src, dst, faces, (70, 80), backend="reference")
    assert max_jump(torn, face) > 3
    assert max_jump(fixed, face) <= TEAR


def test_max_jump_counts_neighbours_inside_the_mask_only():
    from facegeo.flow.extend import max_jump
    from facegeo.flow.fields import identity_map

    m = identity_map((10, 10)).copy()
    m[:, 5:, 0] += 3.0
    assert max_jump(m) == pytest.approx(3.0)
    left = np.zeros((10, 10), bool)
    left[:, :5] = True
    assert max_jump(m, left) == pytest.approx(0.0)


# ---- 4. a mouth interior ----------------------------------------------------------------------

def _ring_mesh():
    """Two octagons (inner = the lips, vertices 0-7; outer 8-15) joined by 16 triangles, a hole inside."""
    a = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    inner = np.c_[20 * np.cos(a), 6 * np.sin(a), np.zeros(8)]
    outer = np.c_[40 * np.cos(a), 20 * np.sin(a), np.zeros(8)]
    faces = []
    for i in range(8):
        j = (i + 1) % 8
        faces += [(i, 8 + i, 8 + j), (i, 8 + j, j)]
    definition = SimpleNamespace(inner=np.r_[np.arange(16, 59), [0, 1, 2, 3, 4, 5, 6, 7]])   # 60..67 -> 0..7
    return np.vstack([inner, outer]), np.asarray(faces, np.int64), definition


def _directed_edges(faces):
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])


def test_close_mouth_fills_the_lip_hole_with_new_faces_only():
    from facegeo.models.mouth import close_mouth, inner_lip_loop, mouth_interior_faces

    v, f, d = _ring_mesh()
    assert inner_lip_loop(f, d) is not None
    new = mouth_interior_faces(f, d, v)
    assert new.shape == (6, 3) and set(new.ravel()) <= set(range(8))
    closed = close_mouth(f, d, v)
    assert np.array_equal(closed[: len(f)], f)
    e = _directed_edges(closed)
    assert len(np.unique(e, axis=0)) == len(e)           # one orientation throughout
    assert inner_lip_loop(closed, d) is None
    p = v[new][:, :, :2]                                  # the new triangles tile the octagon (signed areas)
    cross = lambda a, b: a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    signed = 0.5 * cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ring = v[:8, :2]
    octagon = 0.5 * abs(np.sum(ring[:, 0] * np.roll(ring[:, 1], -1) - np.roll(ring[:, 0], -1) * ring[:, 1]))
    ps = v[f][:, :, :2]
    sign = np.sign(cross(ps[0, 1] - ps[0, 0], ps[0, 2] - ps[0, 0]))
    assert (np.sign(signed) == sign).all() and abs(signed).sum() == pytest.approx(octagon)
    assert np.array_equal(close_mouth(closed, d, v), closed)   # nothing to do twice


def test_sfm_open_mouth_is_covered_after_close_mouth():
    from facegeo.camera import framing_camera
    from facegeo.landmarks.parts import hull_mask
    from facegeo.models.mouth import close_mouth
    from facegeo.models.sfm import load_sfm, sfm_dir
    from facegeo.render import rasterize

    if sfm_dir() is None:
        pytest.skip("Surrey Face Model data not found")
    sfm = load_sfm(n_identities=2)
    mean = sfm.shape_model.mean.reshape(-1, 3)
    v = mean + 1.5 * sfm.blendshapes["surprise"]
    cam = framing_camera(v, 256)
    vi = cam.project(v)
    lips = vi[sfm.landmarks.inner[43:51], :2]
    mouth = hull_mask(lips, (256, 256)) > 0
    assert mouth.sum() > 50                                # the premise: the mouth is open
    covered = lambda faces: rasterize(vi, faces, (256, 256), backend="reference").triangle >= 0
    before = (covered(sfm.faces) & mouth).mean() / mouth.mean()
    closed = close_mouth(sfm.faces, sfm.landmarks, mean)
    after = (covered(closed) & mouth).mean() / mouth.mean()
    assert before < 0.5 and after > 0.95, (before, after)


# ---- 9. exact visibility --------------------------------------------------------------------

def _brute_visible(v, f, pts, size, margin):
    from facegeo.render.reference import sample_triangles

    h, w = size
    out = []
    for x, y, z in pts:
        if not (-0.5 < x < w - 0.5 and -0.5 < y < h - 0.5):
            out.append(False)
            continue
        inside, depth = sample_triangles(v, f, np.arange(len(f)), np.full(len(f), x), np.full(len(f), y))
        out.append(not (inside & (depth < z - margin)).any())
    return np.array(out)


def test_visible_points_equals_a_test_against_every_triangle():
    from facegeo.flow.maps import visible_points

    rng = np.random.default_rng(9)
    v = np.c_[rng.uniform(-5, 45, (60, 2)), rng.uniform(0, 20, 60)]
    f = rng.integers(0, 60, (80, 3))
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    pts = np.c_[rng.uniform(-2, 42, (400, 2)), rng.uniform(0, 20, 400)]
    got = visible_points(v, f, pts, (40, 40), margin=1e-6)
    assert np.array_equal(got, _brute_visible(v, f, pts, (40, 40), 1e-6))
    assert 0.05 < got.mean() < 0.95


def test_exact_visibility_agrees_with_every_triangle_where_it_differs_from_the_plane_test():
    from facegeo.camera import framing_camera
    from facegeo.corpus import Corpus
    from facegeo.flow.maps import backward_map, visible_points

    c = Corpus.load()
    v = c.vertices("id03", "neutral")
    s = framing_camera(v, 160, yaw=np.radians(-25)).project(v)
    d = framing_camera(v, 160, yaw=np.radians(5)).project(v)
    bm, plane = backward_map(s, d, c.faces, 160, backend="reference")
    _, exact = backward_map(s, d, c.faces, 160, backend="reference", visibility="exact")
    # where the two tests disagree, the exact one matches a test against every triangle
    differ = np.argwhere(plane != exact)
    sample = differ[:: max(1, len(differ) // 40)]
    from facegeo.render import rasterize
    from facegeo.flow.maps import _affine_table, _evaluate

    r = rasterize(d, c.faces, (160, 160), backend="reference")
    t = r.triangle[sample[:, 0], sample[:, 1]]
    table, _ = _affine_table(d, c.faces, s)
    pts = _evaluate(table, t, sample[:, 1].astype(np.float32), sample[:, 0].astype(np.float32)).astype(np.float64)
    brute = _brute_visible(s, c.faces, pts, (160, 160), 1e-2)
    assert np.array_equal(exact[sample[:, 0], sample[:, 1]], brute)
    print(f"plane vs exact visibility: {len(differ)} of {int(plane.sum())} valid pixels differ; "
          f"plane only {int((plane & ~exact).sum())}, exact only {int((exact & ~plane).sum())}")
