"""Ground-truth video sequences (issue 15): trajectories, poses, exact landmarks, noise, renders."""

import numpy as np
import pytest

from facegeo.errors import InputError, ShapeError, UnknownNameError
from facegeo.models.sfm import load_sfm, sfm_dir
from facegeo.testing.video_scenes import make_video_scene, noisy_track, render_video_scene, scene_vertices

FRAMES = 24


@pytest.fixture(scope="module")
def corpus_scenes():
    return {tr: make_video_scene(1000, "corpus", frames=FRAMES, trajectory=tr, size=128) for tr in ("smile", "mixed")}


@pytest.fixture(scope="module")
def sfm():
    if sfm_dir() is None:
        pytest.skip("Surrey Face Model data not found")
    return load_sfm(n_identities=4)


@pytest.fixture(scope="module")
def sfm_scene(sfm):
    return make_video_scene(3000, "sfm", frames=FRAMES, trajectory="mixed", size=128, sfm=sfm)


def test_smile_goes_neutral_smile_neutral(corpus_scenes):
    s = corpus_scenes["smile"]
    assert s.weights.shape == (FRAMES, len(s.expressions)) and s.expressions[0] == "neutral"
    np.testing.assert_allclose(s.weights.sum(1), 1.0)
    smile = s.weights[:, s.expressions.index("smile")]
    assert smile[0] == pytest.approx(0.0, abs=1e-12) and smile[-1] == pytest.approx(0.0, abs=1e-12)
    assert smile.max() > 0.95 and 0.3 * FRAMES < np.argmax(smile) < 0.7 * FRAMES
    # only the smile moves, and the controls are the smile's controls scaled by its weight
    others = np.delete(s.weights, [0, s.expressions.index("smile")], axis=1)
    assert np.abs(others).max() == 0.0
    k = int(np.argmax(smile))
    assert s.controls[k, s.control_names.index("smile_left")] == pytest.approx(smile[k])


def test_mixed_passes_through_several_expressions_smoothly(corpus_scenes):
    s = corpus_scenes["mixed"]
    np.testing.assert_allclose(s.weights.sum(1), 1.0)
    assert (s.weights >= -1e-12).all()
    assert (s.weights[:, 1:].max(0) > 0.3).sum() >= 2          # at least two expressions shown
    assert (s.weights[:, 1:] > 0.1).sum(1).max() >= 2          # and a frame mixing two
    assert s.weights[0, 0] == pytest.approx(1.0) and s.weights[-1, 0] == pytest.approx(1.0)
    # smooth curves (no kinks): twice the frames, a quarter of the largest second difference
    from facegeo.synth import EXPRESSIONS
    from facegeo.testing.video_scenes import _trajectory_weights

    names = list(EXPRESSIONS[1:])
    acc = [np.abs(np.diff(_trajectory_weights("mixed", names, "smile", f, np.random.default_rng(5)), 2, axis=0)).max()
           for f in (60, 120)]
    assert acc[1] < 0.3 * acc[0]


def test_poses_vary_slowly_within_limits(corpus_scenes):
    for s in corpus_scenes.values():
        yaw = np.degrees([c.yaw for c in s.cameras])
        pitch = np.degrees([c.pitch for c in s.cameras])
        assert np.abs(yaw).max() <= 25.0 + 1e-9 and np.abs(pitch).max() <= 8.0 + 1e-9
        assert np.ptp(yaw) > 10.0                               # the head does turn
        assert np.abs(np.diff(yaw)).max() < 4 * 25.0 * np.pi / FRAMES   # at most ~one cycle per clip
        assert (s.landmarks >= 0).all() and (s.landmarks <= s.size - 1).all()


def test_landmarks_are_the_exact_projection_of_the_mesh(corpus_scenes, sfm_scene):
    for s in (*corpus_scenes.values(), sfm_scene):
        assert s.vertices.shape == (FRAMES, len(s.neutral), 3) and s.landmarks.shape == (FRAMES, 68, 2)
        for k in (0, FRAMES // 2, FRAMES - 1):
            vi = s.cameras[k].project(s.vertices[k])
            np.testing.assert_allclose(s.landmarks[k, 17:], vi[s.definition.inner, :2], atol=1e-9)
            # jaw points lie on the rendered face: within a pixel of some projected vertex's hull
            jaw = s.landmarks[k, :17]
            lo, hi = vi[:, :2].min(0) - 1, vi[:, :2].max(0) + 1
            assert ((jaw >= lo) & (jaw <= hi)).all()


def test_jaw_points_are_spread_along_the_outline(corpus_scenes, sfm_scene):
    # (the SFM's own candidate lists would collapse several jaw points onto one vertex)
    for s in (*corpus_scenes.values(), sfm_scene):
        for k in range(0, FRAMES, 6):
            jaw = s.landmarks[k, :17]
            assert len(np.unique(np.round(jaw, 6), axis=0)) >= 14


def test_scene_vertices_reproduce_and_modify_frames(corpus_scenes, sfm_scene, sfm):
    s = corpus_scenes["smile"]
    k = FRAMES // 2
    np.testing.assert_array_equal(scene_vertices(s, s.controls[k]), s.vertices[k])
    bigger = scene_vertices(s, 1.3 * s.controls[k])
    assert np.linalg.norm(bigger - s.neutral, axis=1).max() > np.linalg.norm(s.vertices[k] - s.neutral, axis=1).max()
    np.testing.assert_allclose(scene_vertices(sfm_scene, np.zeros(len(sfm_scene.control_names))), sfm_scene.neutral)
    c = sfm_scene.controls[k]
    expect = sfm_scene.neutral + sum(w * sfm.blendshapes[n] for n, w in zip(sfm_scene.control_names, c))
    np.testing.assert_allclose(sfm_scene.vertices[k], expect)
    with pytest.raises(ShapeError):
        scene_vertices(s, np.zeros(3))


def test_seeded_and_distinct(corpus_scenes):
    s = corpus_scenes["mixed"]
    again = make_video_scene(1000, "corpus", frames=FRAMES, trajectory="mixed", size=128)
    np.testing.assert_array_equal(again.landmarks, s.landmarks)
    other = make_video_scene(1001, "corpus", frames=4, trajectory="mixed", size=128)
    assert np.abs(other.neutral - s.neutral).max() > 0.5


def test_noisy_track_statistics(corpus_scenes):
    s = corpus_scenes["mixed"]
    clean = noisy_track(s, sigma=0.0, outlier_rate=0.0)
    np.testing.assert_array_equal(clean, s.landmarks)
    x = noisy_track(s, sigma=1.0, outlier_rate=0.1, outlier_px=15.0, seed=3)
    d = np.linalg.norm(x - s.landmarks, axis=2)
    far = d > 8.0
    assert 0.05 < far.mean() < 0.15                              # the outliers
    assert np.std((x - s.landmarks)[~far]) == pytest.approx(1.0, rel=0.15)
    np.testing.assert_array_equal(noisy_track(s, sigma=1.0, outlier_rate=0.1, seed=3), x)
    assert not np.array_equal(noisy_track(s, seed=4), noisy_track(s, seed=3))


def test_bad_arguments():
    with pytest.raises(UnknownNameError):
        make_video_scene(1000, "bfm", frames=3)
    with pytest.raises(UnknownNameError):
        make_video_scene(1000, frames=3, trajectory="wink")
    with pytest.raises(InputError):
        make_video_scene(1000, frames=2)
    with pytest.raises(InputError):
        make_video_scene(0, frames=3)                             # the corpus's own identity family
    with pytest.raises(InputError):
        make_video_scene(1000, "sfm", frames=3)                   # needs the model


def test_render_albedo_reference_frames(corpus_scenes):
    s = corpus_scenes["smile"]
    few = make_video_scene(1000, "corpus", frames=3, size=96)
    img = render_video_scene(few, backend="reference", background=(0, 0, 255))
    assert img.shape == (3, 96, 96, 3) and img.dtype == np.uint8
    assert (img[:, 0, 0] == (0, 0, 255)).all()
    np.testing.assert_array_equal(render_video_scene(few, backend="reference", background=(0, 0, 255), frames=[2]),
                                  img[2:])
    with pytest.raises(InputError):
        render_video_scene(few, backend="reference", frames=[3])
    face = (img != (0, 0, 255)).any(axis=3)
    assert 0.2 < face.mean() < 0.8
    assert s.colors.shape == s.neutral.shape


@pytest.mark.gl
def test_render_shaded_sfm_frames(sfm_scene):
    from facegeo.render import gl

    from facegeo.errors import BackendError
    try:
        gl.resolve_backend("auto")
    except BackendError as exc:
        pytest.skip(f"no offscreen GL backend: {exc}")
    img = render_video_scene(sfm_scene, shading="shaded", frames=[0, FRAMES - 1])
    assert img.shape == (2, 128, 128, 3)
    face = img.any(axis=3)
    assert 0.2 < face.mean() < 0.8
    # the head moves: frames differ
    assert np.abs(img[0].astype(int) - img[-1].astype(int)).mean() > 1.0
