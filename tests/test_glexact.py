"""The exact GL backward map (:mod:`facegeo.render.glexact`): shader flags and the CPU re-decision.

- every pixel where GL's raw destination triangle differs from the reference rasterizer's is
  flagged by the shaders (the completeness argument of the module docstring), on corpus faces
  at 200-512 px with pose changes up to 60 deg;
- after the CPU re-decision every pixel's triangle is the reference rasterizer's; the finished
  map covers exactly the reference's pixels, its validity equals the exact method
  on the reference (``backward_map(backend="reference")``) but for a handful of pixels, and the
  map agrees within float32 rounding of the Jacobian;
- a second map onto the same destination (as a morph makes) reuses its re-decision and gives
  the same result as a fresh one;
- shrinking a flag's tolerance to nothing leaves GL's wrong pixels unflagged (the check can fail).
"""

import numpy as np
import pytest

from facegeo.errors import BackendError

SCENES = [  # identity, expression A -> B, yaw A, yaw B (deg), size (H, W)
    (0, "neutral", "smile", 10.0, -5.0, (288, 360)),
    (1, "neutral", "surprise", -30.0, 30.0, (256, 256)),
    (2, "anger", "asym_smile", 30.0, 0.0, (200, 200)),
    (3, "smile", "sadness", -20.0, -20.0, (512, 512)),
]


@pytest.fixture(scope="module")
def backend():
    from facegeo.render import gl

    try:
        return gl.resolve_backend("auto")
    except BackendError as exc:
        pytest.skip(f"no offscreen GL backend: {exc}")


@pytest.fixture(scope="module")
def corpus():
    from facegeo.corpus import Corpus

    return Corpus.load()


def _views(corpus, scene):
    from facegeo.flow import common_cameras

    k, ea, eb, ya, yb, size = scene
    ident = corpus.identities[k]
    va, vb = corpus.vertices(ident, ea), corpus.vertices(ident, eb)
    ca, cb = common_cameras(va, vb, size, (np.deg2rad(ya), 0.0, 0.0), (np.deg2rad(yb), 0.0, 0.0))
    return ca.project(va), cb.project(vb), np.asarray(corpus.faces, np.int64), size


@pytest.mark.gl
@pytest.mark.parametrize("scene", SCENES, ids=lambda s: f"{s[1]}-{s[2]}-{s[5][0]}")
def test_flags_cover_every_wrong_gl_pixel(backend, corpus, scene):
    from facegeo.render.glexact import gl_flags
    from facegeo.render.reference import reference_triangle_ids

    src, dst, faces, size = _views(corpus, scene)
    ids, code, edge, _ = gl_flags(src, dst, faces, size, backend=backend)
    exact = reference_triangle_ids(dst, faces, *size)
    wrong = ids != exact
    flagged = ((code & 4) != 0) | (edge != 0)
    assert (ids >= 0).sum() > 10_000
    assert not (wrong & ~flagged).any(), np.argwhere(wrong & ~flagged)[:5]
    # the flags are few: at most 12 % of the face pixels on these small triangles
    assert flagged.sum() < 0.12 * (exact >= 0).sum()


@pytest.mark.gl
@pytest.mark.parametrize("scene", SCENES, ids=lambda s: f"{s[1]}-{s[2]}-{s[5][0]}")
def test_map_matches_the_exact_method(backend, corpus, scene):
    from facegeo.flow import OUTSIDE, backward_map
    from facegeo.render.glexact import gl_exact_backward_map
    from facegeo.render.reference import reference_triangle_ids

    src, dst, faces, size = _views(corpus, scene)
    stats = {}
    m, v = gl_exact_backward_map(src, dst, faces, size, backend=backend, stats=stats)
    me, ve = backward_map(src, dst, faces, size, backend="reference")
    # the re-decided destination triangles are the reference rasterizer's at every pixel
    np.testing.assert_array_equal(stats["triangle"], reference_triangle_ids(dst, faces, *size))
    assert ((m != OUTSIDE).all(-1) == (me != OUTSIDE).all(-1)).all()
    assert v.sum() > 0.3 * (me != OUTSIDE).all(-1).sum()
    assert (v != ve).sum() <= max(3, 2e-4 * ve.sum()), (v != ve).sum()
    both = v & ve
    assert np.quantile(np.abs(m - me)[both].max(-1), 0.999) < 1e-3
    assert stats["exact_tested"] < 0.25 * v.sum() and stats["suspects"] < 0.12 * v.sum()
    assert stats["searched"] < 0.1 * stats["suspects"]   # most are settled among their edge neighbours
    # backward_map's GL default is this map
    mg, vg = backward_map(src, dst, faces, size, backend=backend, method="gl")
    np.testing.assert_array_equal(mg, m)
    np.testing.assert_array_equal(vg, v)


@pytest.mark.gl
def test_zero_tolerance_misses_wrong_pixels(backend, corpus, monkeypatch):
    import facegeo.render.glexact as glexact
    from facegeo.render import raster
    from facegeo.render.reference import reference_triangle_ids

    src, dst, faces, size = _views(corpus, SCENES[0])
    monkeypatch.setattr(glexact, "EDGE_TOLERANCE", -glexact.FLAG_SLACK)   # reach 0: nothing near an edge
    ids, code, edge, _ = glexact.gl_flags(src, dst, faces, size, backend=backend)
    wrong = ids != reference_triangle_ids(dst, faces, *size)
    assert raster.EDGE_TOLERANCE > 0 and wrong.sum() > 0
    assert (wrong & ((code & 4) == 0) & (edge == 0)).sum() > 0


@pytest.mark.gl
def test_same_destination_reuses_its_redecision(backend, corpus):
    import facegeo.render.glexact as glexact

    src_a, dst, faces, size = _views(corpus, SCENES[1])
    src_b, _dst, _faces, _size = _views(corpus, (1, "surprise", "surprise", 10.0, 30.0, SCENES[1][5]))
    first, again, fresh = {}, {}, {}
    glexact.gl_exact_backward_map(src_a, dst, faces, size, backend=backend, stats=first)
    m, v = glexact.gl_exact_backward_map(src_b, dst, faces, size, backend=backend, stats=again)
    glexact._last_destination.clear()
    m2, v2 = glexact.gl_exact_backward_map(src_b, dst, faces, size, backend=backend, stats=fresh)
    assert again["reused"] and not fresh["reused"]
    np.testing.assert_array_equal(m, m2)
    np.testing.assert_array_equal(v, v2)
    np.testing.assert_array_equal(again["triangle"], fresh["triangle"])
    # another destination is not taken for the cached one
    other = dst + np.array([0.5, 0.0, 0.0])
    moved = {}
    glexact.gl_exact_backward_map(src_b, other, faces, size, backend=backend, stats=moved)
    assert not moved["reused"]


def test_faces_subset_neighbours_equal_a_fresh_table():
    """A subset's renumbered edge neighbours equal those computed from the subset itself, and leave the cache on exit."""
    from facegeo.corpus import Corpus
    from facegeo.render import glexact

    faces = np.asarray(Corpus.load().faces, np.int64)
    rng = np.random.default_rng(0)
    keep = rng.random(len(faces)) < 0.2
    keep[:50] = True
    with glexact.faces_subset(faces, keep) as near:
        assert np.array_equal(near, faces[keep])
        key = glexact._digest(near)
        assert key in glexact._adjacency
        renumbered = glexact._adjacency[key].copy()
    assert key not in glexact._adjacency
    fresh = glexact.edge_neighbours(near)
    assert np.array_equal(renumbered, fresh)
    assert (fresh >= 0).any() and (fresh == -1).any()


@pytest.mark.gl
@pytest.mark.parametrize("case", ["off-image", "subset"])
def test_boxes_keep_the_map_exact(backend, corpus, case):
    """The passes draw in the meshes' boxes: a face half off the image, and a mesh subset drawn with the
    whole vertex array (as the lips path draws the mouth), give the reference's triangles and the exact
    method's validity; nothing is left covered outside the drawn triangles' box."""
    from facegeo.flow import OUTSIDE, backward_map
    from facegeo.render import glexact
    from facegeo.render.reference import reference_triangle_ids

    src, dst, faces, size = _views(corpus, (1, "neutral", "smile", 15.0, -10.0, (200, 240)))
    h, w = size
    if case == "off-image":   # the face's left part beyond the image's left edge, the source's top part above it
        dst = dst - np.array([0.45 * np.ptp(dst[:, 0]) + dst[:, 0].min(), 0.0, 0.0])
        src = src - np.array([0.0, 0.3 * np.ptp(src[:, 1]) + src[:, 1].min(), 0.0])
    else:                     # the triangles with a corner in a window around the mouth
        x, y = dst[:, 0], dst[:, 1]
        inside = (np.abs(x - x.mean()) < 0.2 * np.ptp(x)) & (y > y.min() + 0.6 * np.ptp(y))
        faces = np.ascontiguousarray(faces[inside[faces].any(1)])
        x0, y0, bw, bh = glexact._box(dst, faces, w, h)
        assert bw * bh < 0.5 * (np.ptp(dst[:, 0]) * np.ptp(dst[:, 1]))
    stats = {}
    m, v = glexact.gl_exact_backward_map(src, dst, faces, size, backend=backend, stats=stats)
    exact_ids = reference_triangle_ids(dst, faces, h, w)
    assert 2000 < (exact_ids >= 0).sum() < (0.9 if case == "off-image" else 0.5) * h * w
    np.testing.assert_array_equal(stats["triangle"], exact_ids)
    me, ve = backward_map(src, dst, faces, size, backend="reference")
    assert ((m != OUTSIDE).all(-1) == (exact_ids >= 0)).all() and (m[exact_ids < 0] == OUTSIDE).all()
    assert (v != ve).sum() <= max(3, 2e-4 * ve.sum()), (v != ve).sum()
    assert v.sum() > 0.3 * (exact_ids >= 0).sum()
    both = v & ve
    assert np.quantile(np.abs(m - me)[both].max(-1), 0.999) < 1e-3
    ids, code, edge, _ = glexact.gl_flags(src, dst, faces, size, backend=backend)
    wrong = ids != exact_ids
    assert not (wrong & ((code & 4) == 0) & (edge == 0)).any()


@pytest.mark.gl
def test_mesh_outside_the_image_covers_nothing(backend, corpus):
    from facegeo.flow import OUTSIDE
    from facegeo.render import glexact

    src, dst, faces, size = _views(corpus, SCENES[0])
    stats = {}
    m, v = glexact.gl_exact_backward_map(src, dst + np.array([1000.0, 0.0, 0.0]), faces, size, backend=backend,
                                         stats=stats)
    assert (m == OUTSIDE).all() and not v.any() and (stats["triangle"] == -1).all()
    # and the next map onto the image is whole again (no stale pixels from the empty box)
    m2, v2 = glexact.gl_exact_backward_map(src, dst, faces, size, backend=backend)
    glexact._last_destination.clear()
    m3, v3 = glexact.gl_exact_backward_map(src, dst, faces, size, backend=backend)
    np.testing.assert_array_equal(m2, m3)
    assert v2.sum() > 10_000 and np.array_equal(v2, v3)


@pytest.mark.gl
def test_region_gives_the_whole_maps_pixels(backend, corpus):
    """backward_map(region=...): inside the region the whole map's values and validity (GL and the exact
    method), outside nothing covered; the GL work is the region's (fewer pixels re-decided)."""
    from facegeo.flow import OUTSIDE, backward_map
    from facegeo.render import glexact

    src, dst, faces, size = _views(corpus, SCENES[0])
    rows, cols = slice(150, 215), slice(130, 230)     # about the mouth
    whole, part = {}, {}
    m, v = glexact.gl_exact_backward_map(src, dst, faces, size, backend=backend, stats=whole)
    mr, vr = glexact.gl_exact_backward_map(src, dst, faces, size, backend=backend, stats=part, region=(rows, cols))
    np.testing.assert_array_equal(mr[rows, cols], m[rows, cols])
    np.testing.assert_array_equal(vr[rows, cols], v[rows, cols])
    np.testing.assert_array_equal(part["triangle"][rows, cols], whole["triangle"][rows, cols])
    keep = np.zeros(size, bool)
    keep[rows, cols] = True
    assert (mr[~keep] == OUTSIDE).all() and not vr[~keep].any() and (part["triangle"][~keep] == -1).all()
    assert v[~keep].sum() > 5000 and part["suspects"] < 0.5 * whole["suspects"]
    # through backward_map, on GL and on the reference (which computes the whole map and keeps the region)
    for kw in (dict(backend=backend, method="gl"), dict(backend="reference")):
        full_m, full_v = backward_map(src, dst, faces, size, **kw)
        reg_m, reg_v = backward_map(src, dst, faces, size, region=np.s_[150:215, 130:230], **kw)
        np.testing.assert_array_equal(reg_m[keep], full_m[keep].reshape(-1, 2))
        np.testing.assert_array_equal(reg_v[keep], full_v[keep])
        assert (reg_m[~keep] == OUTSIDE).all() and not reg_v[~keep].any()


def test_region_is_checked():
    from facegeo.errors import InputError
    from facegeo.flow import backward_map

    v = np.array([[1.0, 1.0, 0.0], [20.0, 1.0, 0.0], [1.0, 20.0, 0.0]])
    f = np.array([[0, 1, 2]])
    for bad in ((1, 2), np.s_[0:10:2, 0:10], "rows"):
        with pytest.raises(InputError, match="region"):
            backward_map(v, v, f, (24, 24), backend="reference", region=bad)
    m, valid = backward_map(v, v, f, (24, 24), backend="reference", region=np.s_[-100:5, 3:1000])
    assert valid[:5, 3:].any() and not valid[5:].any() and not valid[:, :3].any()


@pytest.mark.gl
def test_pixels_redecided_to_background_stay_uncovered(backend, corpus):
    """A pixel GL covered whose exact triangle is none (the outline) and whose source point the shader's
    rule left in doubt: uncovered and not valid (it was evaluated on triangle -1, i.e. the last one)."""
    from facegeo.flow import OUTSIDE
    from facegeo.render import glexact
    from facegeo.render.reference import reference_triangle_ids

    src, dst, faces, size = _views(corpus, (3, "neutral", "smile", 10.0, -5.0, (144, 180)))
    ids, code, _edge, _ = glexact.gl_flags(src, dst, faces, size, backend=backend)
    exact = reference_triangle_ids(dst, faces, *size)
    gone = (ids >= 0) & (exact < 0) & ((code & 2) != 0)
    assert gone.sum() >= 3                      # the case occurs in this scene
    glexact._last_destination.clear()
    m, v = glexact.gl_exact_backward_map(src, dst, faces, size, backend=backend)
    assert (m[exact < 0] == OUTSIDE).all() and not v[exact < 0].any()


@pytest.mark.gl
def test_deferred_cpu_part_gives_the_same_map_after_other_draws(backend, corpus):
    """gl_exact_backward_map(defer=True) / backward_map(defer=True): the CPU's part run later, after
    the pass drew other maps (its read-back arrays overwritten), gives the map drawn at once."""
    from facegeo.flow import backward_map
    from facegeo.render import glexact

    src, dst, faces, size = _views(corpus, SCENES[0])
    second = (dst, src, faces, size)         # the way back: another map of the same size (the same pass)
    now_stats, later_stats = {}, {}
    m, v = glexact.gl_exact_backward_map(src, dst, faces, size, backend=backend, stats=now_stats)
    glexact._last_destination.clear()
    finish = glexact.gl_exact_backward_map(src, dst, faces, size, backend=backend, stats=later_stats, defer=True)
    assert callable(finish)
    other = backward_map(*second, backend=backend, method="gl", defer=True)      # draws over the pass's arrays
    om, ov = other()
    dm, dv = finish()
    np.testing.assert_array_equal(dm, m)
    np.testing.assert_array_equal(dv, v)
    np.testing.assert_array_equal(later_stats["triangle"], now_stats["triangle"])
    assert not later_stats["reused"] and later_stats["suspects"] == now_stats["suspects"] > 0
    sm, sv = backward_map(*second, backend=backend, method="gl")
    np.testing.assert_array_equal(om, sm)
    np.testing.assert_array_equal(ov, sv)
    # without GL the pair itself
    rm, rv = backward_map(src, dst, faces, size, backend="reference", defer=True)
    assert rm.shape == (*size, 2) and rv.dtype == bool
