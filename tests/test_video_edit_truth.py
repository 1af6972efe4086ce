"""The fairer video-edit truth (facegeo.testing.video_scenes: expressive appearance, supersampling) and the
synthesis parts it judges (facegeo.apps.video_edit: own-source margin, rigid teeth, mouth from the DTW source)."""

import numpy as np
import pytest

from facegeo.apps.video_edit import choose_source_frames, mouth_weight, rigid_mouth_map
from facegeo.errors import InputError, UnknownNameError
from facegeo.render import rasterize
from facegeo.testing.video_scenes import (SceneFit, expressive_mesh, make_video_scene, mouth_interior,
                                          render_video_scene, scene_vertices, shade, supersampled_camera)

SIZE = 96
BG = (40, 90, 140)


@pytest.fixture(scope="module")
def scene():
    return make_video_scene(1000, "corpus", frames=9, trajectory="smile", size=SIZE)


def test_supersampled_camera_blocks_are_the_original_pixels(scene):
    cam = scene.cameras[2]
    v = scene.vertices[2][::97]
    for k in (2, 3):
        big = supersampled_camera(cam, k).project(v)[:, :2]
        small = cam.project(v)[:, :2]
        # pixel i of the small image is the block k i .. k i + k - 1 of the big one: its centre k i + (k - 1) / 2
        np.testing.assert_allclose(big, k * small + (k - 1) / 2, atol=1e-9)


def test_supersampling_antialiases_and_keeps_the_image(scene):
    plain = render_video_scene(scene, frames=[4], backend="reference", background=BG)[0].astype(float)
    ss = render_video_scene(scene, frames=[4], backend="reference", background=BG, supersample=3)[0].astype(float)
    bg = np.array(BG, float)
    edge_plain = ((plain != bg).any(-1) & (np.abs(plain - bg).sum(-1) < 30)).sum()
    inside = (plain != bg).any(-1) & (ss != bg).any(-1)
    assert np.abs(ss - plain)[inside].mean() < 6.0                # the same picture ...
    mixed = (ss != bg).any(-1) & (plain == bg).all(-1) | (ss != bg).any(-1) & (plain != bg).any(-1) & (
        np.abs(ss - bg).sum(-1) < np.abs(plain - bg).sum(-1) - 20)
    assert mixed.sum() > 40 and mixed.sum() > edge_plain     # ... with edge pixels that mix face and background


def test_expressive_appearance_changes_with_the_expression_and_shows_teeth(scene):
    k = int(np.argmax(scene.weights[:, scene.expressions.index("smile")]))
    wide = np.stack([scene_vertices(scene, 1.5 * c) for c in scene.controls])
    kw = dict(backend="reference", background=BG, appearance="expressive", supersample=2)
    own = render_video_scene(scene, frames=[0, k], **kw)
    opened = render_video_scene(scene, vertices=wide, frames=[k], **kw)[0]
    interior = mouth_interior(scene.faces, scene.definition, scene.neutral)
    assert interior is not None and interior.points.shape[1] == 3

    def shown(vertices, t):   # pixels of the mouth interior seen (its triangles win the depth test)
        v, f, _ = expressive_mesh(scene, vertices, scene.cameras[t], interior)
        tri = rasterize(scene.cameras[t].project(v), f, SIZE, backend="reference").triangle
        return int((tri >= len(scene.faces)).sum())

    assert shown(scene.vertices[0], 0) == 0                       # closed lips hide it
    assert shown(wide[k], k) > shown(scene.vertices[k], k) > 0     # a wider smile shows more
    assert (own[1] != opened).any(-1).sum() > 20                   # and the renders differ
    # shading follows the surface: the same albedo, other colours where the expression bends it
    c0 = shade(scene.vertices[0], scene.faces, scene.colors, scene.cameras[0])
    c1 = shade(scene.vertices[k], scene.faces, scene.colors, scene.cameras[0])
    moved = np.linalg.norm(scene.vertices[k] - scene.vertices[0], axis=1) > 2.0
    assert np.abs(c1 - c0)[moved].max() > 0.05 and np.abs(c1 - c0)[~moved].mean() < np.abs(c1 - c0)[moved].mean()


def test_render_options_are_checked(scene):
    with pytest.raises(UnknownNameError):
        render_video_scene(scene, frames=[0], backend="reference", appearance="glossy")
    with pytest.raises(InputError):
        render_video_scene(scene, frames=[0], backend="reference", supersample=0)
    with pytest.raises(InputError):
        render_video_scene(scene, frames=[0], backend="reference", appearance="expressive", shading="shaded")


def test_own_margin_keeps_a_dtw_source_only_where_it_is_nearer():
    rng = np.random.default_rng(3)
    smile = np.sin(np.linspace(0, np.pi, 30)) ** 2
    source = np.c_[smile, 0.3 * smile ** 2] + rng.normal(0, 0.01, (30, 2))
    desired = 0.5 * source                     # a suppressed smile: the rising frames hold it
    runs = [(0, 30)]
    dtw = choose_source_frames(desired, source, runs)
    assert (dtw != np.arange(30)).any()
    np.testing.assert_array_equal(choose_source_frames(desired, source, runs, own_margin=0.0), np.arange(30))
    np.testing.assert_array_equal(choose_source_frames(desired, source, runs, own_margin=np.inf), dtw)
    half = choose_source_frames(desired, source, runs, own_margin=0.5)
    t = np.arange(30)
    kept = half != t
    assert kept.any() and (half[kept] == dtw[kept]).all()
    d_src = np.linalg.norm(desired - source[dtw], axis=1)
    d_own = np.linalg.norm(desired - source, axis=1)
    np.testing.assert_array_equal(kept, (d_src < 0.5 * d_own) & (dtw != t))
    with pytest.raises(InputError):
        choose_source_frames(desired, source, runs, own_margin=-1.0)


def _mouth_mesh():
    """A flat mesh: an outer ring of 12 lip points, an inner ring of 8 (landmarks 48-59, 60-67), 30 far points."""
    a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    b = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    outer = np.c_[50 + 20 * np.cos(a), 40 + 10 * np.sin(a), np.zeros(12)]
    inner = np.c_[50 + 14 * np.cos(b), 40 + 4 * np.sin(b), np.zeros(8)]
    rng = np.random.default_rng(0)
    far = np.c_[rng.uniform(0, 100, 30), rng.uniform(0, 80, 30), rng.uniform(-5, 5, 30)]
    return np.r_[outer, inner, far], np.arange(20)


def test_rigid_mouth_map_moves_the_teeth_with_the_head():
    mesh, lips = _mouth_mesh()
    shape = (80, 100)
    blank = np.full(shape + (2,), -1e6, np.float32)
    valid = np.zeros(shape, bool)
    # the source frame's head is shifted by (3, -2) px; the desired mouth opens half as wide as the source's
    src = mesh + [3.0, -2.0, 0.0]
    dst = mesh.copy()
    dst[12:20, 1] = 40 + 0.5 * (dst[12:20, 1] - 40)
    m, ok = rigid_mouth_map(blank, valid, src, dst, mesh, lips, (0.0, 0.0), shape)
    ys, xs = np.nonzero(ok)
    assert len(ys) > 60
    np.testing.assert_allclose(m[ys, xs], np.c_[xs + 3.0, ys - 2.0], atol=1e-4)     # the head's shift, no squeeze
    # the mesh's own surface (a closed mouth's triangles, the lips) keeps its map
    covered = valid.copy()
    covered[:, :50] = True
    m3, ok3 = rigid_mouth_map(blank, covered, src, dst, mesh, lips, (0.0, 0.0), shape)
    assert (m3[:, :50] == -1e6).all() and ok3[:, 50:].sum() == ok[:, 50:].sum() > 0
    # where the desired mouth opens beyond the source's, the map is left as it was
    src2 = src.copy()
    src2[12:20, 1] = 38 + 0.25 * (src2[12:20, 1] - 38)
    dst2 = mesh.copy()
    m2, ok2 = rigid_mouth_map(blank, valid, src2, dst2, mesh, lips, (0.0, 0.0), shape)
    import cv2

    opening = cv2.fillPoly(np.zeros(shape, np.uint8), [np.round(dst2[12:20, :2]).astype(np.int32)], 1) > 0
    assert 0 < ok2.sum() < 0.5 * opening.sum() and (m2[~ok2] == -1e6).all() and not (ok2 & ~opening).any()


def test_mouth_weight_is_one_on_the_mouth_and_zero_beyond_its_reach():
    mesh, lips = _mouth_mesh()
    win, w = mouth_weight(mesh[lips], (80, 100), 6.0)
    full = np.zeros((80, 100), np.float32)
    full[win] = w
    assert full[40, 50] == 1.0 and full[40, 25] > 0.0            # the mouth, and its ramp
    assert full[40, 80] == 0.0 and full[5, 50] == 0.0 and 0.0 <= full.min() and full.max() <= 1.0


@pytest.fixture(scope="module")
def expressive(scene):
    """The scene rendered with its expressive appearance, and the truth of a suppressed smile (alpha 0.5)."""
    video = render_video_scene(scene, backend="reference", background=BG, appearance="expressive")
    half = np.stack([scene_vertices(scene, 0.5 * c) for c in scene.controls])
    truth = render_video_scene(scene, vertices=half, backend="reference", background=BG, appearance="expressive")
    return video, truth


def test_lips_take_the_mouth_from_the_dtw_source_and_the_rest_from_the_frame(scene, expressive):
    from facegeo.apps.video_edit import Magnify, edit_video, lip_vertices

    video = expressive[0]
    fit, lips = SceneFit(scene), lip_vertices(scene.definition)
    kw = dict(faces=scene.faces, neutral=np.zeros(scene.controls.shape[1]), backend="reference", lips=lips,
              pose_weight=0.0)           # expressions alone: the suppressed smile takes the rising frames
    edits = [Magnify(0.5)]
    mixed = edit_video(video, fit, edits, **kw)
    own = edit_video(video, fit, edits, dtw=False, **kw)
    whole = edit_video(video, fit, edits, mouth_reach=None, **kw)
    np.testing.assert_array_equal(mixed.source_index, whole.source_index)
    other = [t for t in range(scene.frames) if mixed.source_index[t] != t]
    assert other, "DTW chose no other source frame"
    for t in range(scene.frames):
        if t not in other:                          # the frame is its own source: one synthesis for all
            np.testing.assert_array_equal(mixed.frames[t], own.frames[t])
            continue
        dst = scene.cameras[t].project(fit.vertices(t, expression=mixed.desired[t]))
        win, wgt = mouth_weight(dst[lips], video.shape[1:3], 0.08 * np.ptp(dst[:, 0]))
        outside = np.ones(video.shape[1:3], bool)
        outside[win] = wgt == 0
        np.testing.assert_array_equal(mixed.frames[t][outside], own.frames[t][outside])    # the face: its own warp
        assert (mixed.frames[t][~outside] != own.frames[t][~outside]).any()               # the mouth: the source's
        assert (mixed.frames[t] != whole.frames[t]).any()


class _ShiftedFit(SceneFit):
    """The scene's fit with each frame's camera off by ``offsets[t]`` px: a video fit's registration error."""

    def __init__(self, scene, offsets):
        from dataclasses import replace

        super().__init__(scene)
        self.cameras = tuple(replace(c, tx=c.tx + dx, ty=c.ty + dy) for c, (dx, dy) in zip(scene.cameras, offsets))


def _mouth_psnr(frames, truth, scene, fit, desired, lips, t):
    """PSNR of frame ``t`` against the truth over its mouth window (where the DTW mouth can enter)."""
    from facegeo.metrics import psnr

    dst = fit.cameras[t].project(fit.vertices(t, expression=desired[t]))
    win, wgt = mouth_weight(dst[lips], truth.shape[1:3], 0.08 * np.ptp(dst[:, 0]))
    mask = np.zeros(truth.shape[1:3], bool)
    mask[win] = wgt > 0
    return psnr(frames[t], truth[t], mask)


def test_the_dtw_mouth_is_registered_onto_the_frame_when_the_fit_is_off(scene, expressive):
    from facegeo.apps.video_edit import Magnify, edit_video, lip_vertices

    video, truth = expressive
    lips = lip_vertices(scene.definition)
    offsets = np.array([(0.5, -0.3) if t % 2 else (-0.5, 0.3) for t in range(scene.frames)])
    fit = _ShiftedFit(scene, offsets)
    kw = dict(faces=scene.faces, neutral=np.zeros(scene.controls.shape[1]), backend="reference", lips=lips,
              pose_weight=0.0, mouth_tolerance=np.inf)
    edits = [Magnify(0.5)]
    plain = edit_video(video, fit, edits, mouth_shift=0.0, **kw)
    reg = edit_video(video, fit, edits, mouth_shift=0.05, **kw)
    np.testing.assert_array_equal(plain.source_index, reg.source_index)
    other = [t for t in range(scene.frames) if reg.source_index[t] != t]
    assert other and reg.report["mouth_from_source"] == other
    # with the true cameras a registration rarely removes a quarter of the difference (MOUTH_GAIN),
    # so the mouths stay where the meshes put them (but on one frame of these aliased 96 px frames
    # of a fast smile, whose mouths differ most)
    exact = edit_video(video, SceneFit(scene), edits, mouth_shift=0.05, **kw)
    np.testing.assert_array_equal(exact.source_index, reg.source_index)
    assert sum(dx == dy == 0 for _f, dx, dy in exact.report["mouth_shift"]) >= len(other) - 1
    # with the cameras off, the source positions move by the difference of the two cameras' errors
    # (1.17 px), but on at most one frame
    shifts = {f: np.array([dx, dy]) for f, dx, dy in reg.report["mouth_shift"]}
    close = [np.allclose(shifts[t], offsets[t] - offsets[int(reg.source_index[t])], atol=0.6) for t in other]
    assert sum(close) >= len(other) - 1
    assert all(dx == dy == 0 for _f, dx, dy in plain.report["mouth_shift"])
    gain = [_mouth_psnr(reg.frames, truth, scene, fit, reg.desired, lips, t)
            - _mouth_psnr(plain.frames, truth, scene, fit, reg.desired, lips, t) for t in other]
    assert np.mean(gain) > 1.0 and np.median(gain) > 0.5 and min(gain) > 0.0


def test_a_dtw_mouth_that_disagrees_with_the_frame_is_not_taken(scene, expressive):
    from facegeo.apps.video_edit import MOUTH_TOLERANCE, Magnify, edit_video, lip_vertices

    video, truth = expressive
    lips = lip_vertices(scene.definition)
    fit = SceneFit(scene)
    kw = dict(faces=scene.faces, neutral=np.zeros(scene.controls.shape[1]), backend="reference", lips=lips,
              pose_weight=0.0)
    edits = [Magnify(0.5)]
    index = edit_video(video, fit, edits, dtw=True, **kw).source_index
    other = [t for t in range(scene.frames) if index[t] != t]
    # spoil the frames that serve as sources of others (sensor noise of 40 grey levels), not those others
    spoiled = sorted({int(index[t]) for t in other})
    clean = [t for t in other if t not in spoiled]
    assert clean, "no frame takes its source from another frame that is not itself a source"
    noisy = video.copy()
    rng = np.random.default_rng(5)
    for j in spoiled:
        noisy[j] = np.clip(noisy[j] + rng.normal(0, 40, noisy[j].shape), 0, 255).astype(np.uint8)
    chosen = edit_video(noisy, fit, edits, **kw)
    always = edit_video(noisy, fit, edits, mouth_tolerance=np.inf, **kw)
    own = edit_video(noisy, fit, edits, dtw=False, **kw)
    assert MOUTH_TOLERANCE < np.inf and set(clean) <= set(chosen.report["mouth_kept_own"])
    for t in clean:
        np.testing.assert_array_equal(chosen.frames[t], own.frames[t])            # the frame's own mouth
        assert _mouth_psnr(chosen.frames, truth, scene, fit, chosen.desired, lips, t) > \
            _mouth_psnr(always.frames, truth, scene, fit, chosen.desired, lips, t) + 3.0
    # on the clean video every DTW mouth agrees with its frame and is taken
    clean_run = edit_video(video, fit, edits, **kw)
    assert clean_run.report["mouth_kept_own"] == [] and clean_run.report["mouth_from_source"] == other


def test_register_mouth_finds_a_known_shift_and_checks_its_motion():
    from facegeo.apps.video_edit import register_mouth

    rng = np.random.default_rng(2)
    import cv2

    source = cv2.GaussianBlur(rng.integers(0, 255, (60, 80, 3)).astype(np.uint8), (0, 0), 2.0)
    ys, xs = np.mgrid[10:40, 20:60].astype(np.float32)
    face_map = np.stack([xs, ys], -1)
    valid = np.ones(xs.shape, bool)
    ring = valid.copy()
    # the reference shows the source 0.6 px to the right and 0.4 px down of where the map samples it
    from facegeo.imageops.warp import warp

    reference = warp(source, face_map + np.float32([0.6, 0.4]), border="replicate")
    for motion in ("translation", "affine"):
        d, before, after, warped = register_mouth(source, face_map, valid, reference, ring, limit=2.0, motion=motion)
        np.testing.assert_allclose(d[ring].mean(0), [0.6, 0.4], atol=0.1)
        assert after < 0.5 * before
    d, before, after, _ = register_mouth(source, face_map, valid, reference, ring, limit=0.0)
    assert not d.any() and after == before                      # limit 0: not registered
    with pytest.raises(InputError):
        register_mouth(source, face_map, valid, reference, ring, limit=2.0, motion="projective")
