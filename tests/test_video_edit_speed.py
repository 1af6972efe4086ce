"""The fast paths of the video edit's synthesis give what the plain computations give.

VideoFitResult.vertices from its cached linear basis (both model kinds), the MLS lattice sampler
of blend_face_map, limit_displacement on clamped pixels only, the membrane's shortcut where
nothing mismatches, the windowed exact face map of synthesize_frame, and fill_face_map's search
near its holes.
"""

import numpy as np
import pytest

from facegeo.apps import video_edit as ve
from facegeo.camera import WeakPerspective
from facegeo.corpus import corpus_models
from facegeo.fit import mixture_vertices
from facegeo.fit.video import VideoFitResult, tensor_of_models
from facegeo.flow.boundary import _lattice_sample, blend_face_map, limit_displacement
from facegeo.imageops.warp import OUTSIDE, sample


@pytest.fixture(scope="module")
def corpus():
    return corpus_models()


def _fit(kind, model, n_identity, n_expression, names=()):
    rng = np.random.default_rng(3)
    cams = tuple(WeakPerspective(0.5, 0.1 * t, 0.0, 0.0, 60.0, 60.0) for t in range(3))
    expressions = rng.uniform(-0.3, 1.0, (3, n_expression))
    return VideoFitResult(kind, rng.normal(0, 0.3, n_identity), expressions, cams, np.zeros(3), np.ones(3, bool),
                          [], 1, True, model, tuple(names))


def test_mixture_vertices_from_the_cached_basis(corpus):
    models = corpus[0]
    names = list(models)
    fit = _fit("mixture", models, models["neutral"].training.shape[0], len(names), names)
    rng = np.random.default_rng(4)
    other = fit.identity + rng.normal(0, 0.2, fit.identity.shape)
    for frame, identity, scale in [(0, None, 1.0), (1, None, 1.7), (2, other, 0.4), (1, other, 1.0)]:
        b = scale * fit.expressions[frame]
        want = mixture_vertices(models, b, fit.identity if identity is None else identity, neutral=names[0])
        got = fit.vertices(frame, identity=identity, expression=b)
        np.testing.assert_allclose(got, want, atol=1e-9)
    np.testing.assert_allclose(fit.vertices(2), mixture_vertices(models, fit.expressions[2], fit.identity), atol=1e-9)
    assert len(fit.__dict__["_bases"]) == 2                     # one basis per identity asked for


def test_tensor_vertices_from_the_cached_basis(corpus):
    tensor = tensor_of_models(corpus[0])
    fit = _fit("tensor", tensor, tensor.n_identity, tensor.n_expression)
    for frame in range(3):
        np.testing.assert_allclose(fit.vertices(frame), tensor.shape(fit.identity, fit.expressions[frame]), atol=1e-9)
    b = 2.0 * fit.expressions[1]
    np.testing.assert_allclose(fit.vertices(1, expression=b), tensor.shape(fit.identity, b), atol=1e-9)


@pytest.mark.parametrize("step", [2, 3, 4, 5])
def test_lattice_sample_is_bilinear_interpolation(step):
    rng = np.random.default_rng(step)
    field = (10 * rng.standard_normal((17, 13, 2))).astype(np.float32)
    xs = rng.integers(0, 13 * step + 6, 3000)                   # beyond the last lattice column too
    ys = rng.integers(0, 17 * step + 6, 3000)
    want = sample(field, np.stack([xs, ys], 1) / step)
    np.testing.assert_allclose(_lattice_sample(field, xs, ys, step), want, atol=1e-5)


def test_limit_displacement_clamps_only_long_displacements():
    rng = np.random.default_rng(5)
    ref = rng.uniform(0, 50, (20, 30, 2)).astype(np.float32)
    m = ref + rng.normal(0, 3, ref.shape).astype(np.float32)
    m[3, 4] = OUTSIDE
    out = limit_displacement(m, ref, 2.5)
    length = np.linalg.norm(m - ref, axis=-1)
    short = length <= 2.5
    np.testing.assert_array_equal(out[short], m[short])
    long_ = ~short
    long_[3, 4] = False
    assert long_.sum() > 50
    np.testing.assert_allclose(np.linalg.norm(out[long_] - ref[long_], axis=-1), 2.5, rtol=1e-5)
    np.testing.assert_allclose((out - ref)[long_] / 2.5, ((m - ref)[long_] / length[long_][:, None]), atol=1e-5)
    np.testing.assert_array_equal(out[3, 4], [OUTSIDE, OUTSIDE])


def test_membrane_is_a_paste_where_nothing_mismatches_outside():
    rng = np.random.default_rng(6)
    target = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    mask = np.zeros((40, 50), bool)
    mask[10:30, 12:40] = True
    source = target.copy()
    source[mask] = 255 - source[mask]
    np.testing.assert_array_equal(ve.membrane_blend(source, target, mask), np.where(mask[..., None], source, target))
    # a mismatch outside the mask: the membrane carries it inside
    brighter = np.clip(source.astype(int) + 20, 0, 255).astype(np.uint8)
    out = ve.membrane_blend(brighter, target, mask)
    assert out[mask].astype(int).mean() < brighter[mask].astype(int).mean() - 10


def _fill_over_the_covered_box(face_map, face_valid):
    """fill_face_map's rule over the whole covered box: each hole takes its nearest valid pixel's displacement."""
    from scipy.ndimage import distance_transform_edt

    holes = (face_map[..., 0] > OUTSIDE / 2) & ~face_valid
    _, (iy, ix) = distance_transform_edt(~face_valid, return_indices=True)
    ys, xs = np.mgrid[0:face_valid.shape[0], 0:face_valid.shape[1]]
    out = face_map.copy()
    out[holes, 0] = face_map[iy, ix, 0][holes] + (xs - ix)[holes]
    out[holes, 1] = face_map[iy, ix, 1][holes] + (ys - iy)[holes]
    return out, face_valid | holes


@pytest.mark.parametrize("island", [False, True])
def test_fill_face_map_near_its_holes_is_the_fill_over_the_covered_box(island):
    from scipy.ndimage import distance_transform_edt

    rng = np.random.default_rng(5)
    h, w = 120, 110
    ys, xs = np.mgrid[0:h, 0:w]
    covered = (ys - 60) ** 2 / 50 ** 2 + (xs - 50) ** 2 / 40 ** 2 < 1
    valid = covered.copy()
    if island:                             # covered, no valid pixel within _FILL_REACH of the holes' box
        covered[55:60, 104:108] = True
    else:
        valid[50:56, 40:46] = False        # a block of holes (ties between valid pixels at one distance)
        valid[70, 60:63] = False
    face_map = np.where(covered[..., None], rng.normal(0, 40, (h, w, 2)), OUTSIDE).astype(np.float32)
    farthest = distance_transform_edt(~valid)[covered & ~valid].max()
    assert (farthest > ve._FILL_REACH) == island
    got, got_valid = ve.fill_face_map(face_map, valid)
    want, want_valid = _fill_over_the_covered_box(face_map, valid)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got_valid, want_valid)
    assert got_valid[covered].all() and not np.array_equal(got, face_map)


def test_blend_face_map_meets_both_maps():
    h, w = 90, 100
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    outer = np.stack([xs, ys], -1)
    face_valid = (xs - 50) ** 2 + (ys - 45) ** 2 < 20 ** 2
    face = np.where(face_valid[..., None], outer + np.float32(3.0), np.float32(OUTSIDE))
    out = blend_face_map(face, face_valid, outer, band=12.0)
    np.testing.assert_array_equal(out[face_valid], face[face_valid])
    far = (xs - 50) ** 2 + (ys - 45) ** 2 > 34 ** 2
    np.testing.assert_array_equal(out[far], outer[far])
    r = np.hypot(xs - 50, ys - 45)
    shift = (out - outer).mean(-1)
    next_to = ~face_valid & (r < 21)                              # one pixel beyond the outline: no seam
    assert next_to.sum() > 50 and np.all(shift[next_to] > 2.0)
    means = [shift[~face_valid & (r >= a) & (r < a + 2)].mean() for a in range(20, 34, 2)]
    assert np.all(np.diff(means) < 0) and 0.0 <= means[-1] < 0.5  # handing over to the outer map


def test_windowed_exact_face_map_is_the_full_frame_map_cropped():
    from facegeo.corpus import Corpus
    from facegeo.flow.maps import backward_map

    c = Corpus.load()
    v0, v1 = c.vertices("id03", "neutral"), c.vertices("id03", "smile")
    size = (110, 140)
    # the source face near the frame's left edge (partly off it), the desired face further right
    src = WeakPerspective(0.45, 0.3, 0.0, 0.0, 30.0, 55.0).project(v0)
    dst = WeakPerspective(0.45, 0.1, 0.0, 0.0, 80.0, 52.0).project(v1)
    win = ve._window(dst[:, :2].min(0) - 6, dst[:, :2].max(0) + 6, size)
    got_map, got_valid = ve._window_face_map(src, dst, c.faces, size, win, "reference")
    full_map, full_valid = ve.fill_face_map(*backward_map(src, dst, c.faces, size, backend="reference", method="exact"))
    off = np.array([win[1].start, win[0].start], np.float32)
    assert ve._shape_of(win) != size and got_valid.sum() > 1000
    np.testing.assert_array_equal(got_valid, full_valid[win])
    np.testing.assert_allclose(got_map[got_valid], full_map[win][got_valid] - off, atol=1e-3)
