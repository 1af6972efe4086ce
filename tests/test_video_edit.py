"""Expression editing in video (facegeo.apps.video_edit): edits, source frames, synthesis, compositing."""

from dataclasses import dataclass

import numpy as np
import pytest

from facegeo.apps.video_edit import (ChangeIdentity, Magnify, Replace, desired_expressions, desired_identity,
                                     edit_video, edited_runs, membrane_blend, synthesize_frame)
from facegeo.errors import InputError, ShapeError

SIZE = (120, 150)      # (H, W): small frames keep the module fast
FRAMES = 14


@dataclass
class LinearFit:
    """A stand-in for a VideoFitResult of a two-shape model: neutral + e (smile - neutral)."""

    identity: np.ndarray
    expressions: np.ndarray
    cameras: tuple
    found: np.ndarray
    neutral: np.ndarray
    smile: np.ndarray
    kind: str = "mixture"

    def vertices(self, frame, *, identity=None, expression=None):
        e = self.expressions[frame] if expression is None else np.asarray(expression)
        gamma = self.identity if identity is None else np.asarray(identity)
        # weights (neutral, smile) summing to one; the identity coefficient widens the face in x
        v = e[0] * self.neutral + e[1] * self.smile
        return v * np.array([1.0 + gamma[0], 1.0, 1.0])


@pytest.fixture(scope="module")
def scene():
    """A rendered 14-frame clip: a smile rising and falling while the head turns a little."""
    from facegeo.camera import WeakPerspective
    from facegeo.corpus import Corpus
    from facegeo.render import render_face

    c = Corpus.load()
    v0, v1 = c.vertices("id03", "neutral"), c.vertices("id03", "smile")
    smile = 0.8 * np.sin(np.linspace(0, np.pi, FRAMES))
    cams = tuple(WeakPerspective(0.55, np.radians(8 * np.sin(t / 4)), 0.0, 0.0, 75.0 + 0.5 * t, 58.0)
                 for t in range(FRAMES))
    fit = LinearFit(np.zeros(1), np.c_[1 - smile, smile], cams, np.ones(FRAMES, bool), v0, v1)
    colors = c.colors("id03")

    def render(vertices, cam):
        return render_face(vertices, c.faces, colors, cam, SIZE, shading="albedo", backend="reference",
                           background=(70, 110, 60)).image

    frames = np.stack([render(fit.vertices(t), cams[t]) for t in range(FRAMES)])
    return {"fit": fit, "frames": frames, "faces": c.faces, "render": render}


def _edit(scene, edits, **kw):
    return edit_video(scene["frames"], scene["fit"], edits, faces=scene["faces"], backend="reference", **kw)


def test_magnify_one_returns_the_input(scene):
    res = _edit(scene, [Magnify(1.0)])
    np.testing.assert_array_equal(res.frames, scene["frames"])
    np.testing.assert_array_equal(res.source_index, np.arange(FRAMES))
    assert res.report["edited"] == []


def test_zero_residual_synthesis_is_the_frame_itself(scene):
    # the full synthesis path (map, boundary, limit, blend) with the desired mesh equal to the fitted one
    fit, t = scene["fit"], 6
    v = fit.cameras[t].project(fit.vertices(t))
    out, info = synthesize_frame(scene["frames"][t], scene["frames"][t], v, v, scene["faces"], same_frame=True,
                                 backend="reference")
    diff = np.abs(out.astype(int) - scene["frames"][t].astype(int))
    assert info["region"] > 1000
    assert diff.max() <= 2 and diff.mean() < 0.05


def test_range_edit_leaves_other_frames_untouched(scene):
    res = _edit(scene, [Magnify(1.6, frames=(4, 11), ramp=2)])
    for t in range(FRAMES):
        if t < 4 or t >= 11:
            np.testing.assert_array_equal(res.frames[t], scene["frames"][t], err_msg=f"frame {t}")
    changed = [int((res.frames[t] != scene["frames"][t]).any(-1).sum()) for t in range(4, 11)]
    assert min(changed) > 200, changed
    assert res.report["edited"] == list(range(4, 11))
    assert all(4 <= j < 11 for j in res.source_index[4:11])


def test_magnified_frames_approach_the_render_of_the_magnified_mesh(scene):
    fit, render = scene["fit"], scene["render"]
    res = _edit(scene, [Magnify(1.5)])
    gains = []
    for t in (5, 7, 9):
        truth = render(fit.vertices(t, expression=res.desired[t]), fit.cameras[t]).astype(float)
        face = np.abs(truth - scene["frames"][t]).sum(-1) > 0            # where the edit should change pixels
        err_in = np.abs(scene["frames"][t] - truth)[face].mean()
        err_out = np.abs(res.frames[t] - truth)[face].mean()
        gains.append(err_in - err_out)
    assert min(gains) > 0, gains          # every checked frame is nearer the truth than the input was


def test_frames_without_a_face_are_kept_and_reported(scene):
    fit = scene["fit"]
    found = fit.found.copy()
    found[[5, 6]] = False
    lost = LinearFit(fit.identity, fit.expressions, fit.cameras, found, fit.neutral, fit.smile)
    res = edit_video(scene["frames"], lost, [Magnify(1.5)], faces=scene["faces"], backend="reference")
    for t in (5, 6):
        np.testing.assert_array_equal(res.frames[t], scene["frames"][t])
    assert res.report["without_face"] == [5, 6]
    assert 5 not in res.report["edited"] and 4 in res.report["edited"]
    assert all(r[1] <= 5 or r[0] >= 7 for r in res.report["runs"])   # no DTW run spans the lost frames
    assert not np.isin(res.source_index[res.report["edited"]], [5, 6]).any()


def test_desired_expressions_follow_eq_4_25_with_soft_ramps():
    fit = LinearFit(np.zeros(1), np.c_[np.full(30, 0.4), np.full(30, 0.6)], (None,) * 30, np.ones(30, bool),
                    None, None)
    d = desired_expressions(fit, [Magnify(2.0, frames=(10, 20), ramp=3, reference="neutral")])
    beta0 = np.array([1.0, 0.0])
    np.testing.assert_array_equal(d[:10], fit.expressions[:10])
    np.testing.assert_array_equal(d[20:], fit.expressions[20:])
    np.testing.assert_allclose(d[13:17], beta0 + 2.0 * (fit.expressions[13:17] - beta0))
    ramp_up = d[10:14, 1]
    assert np.all(np.diff(ramp_up) > 0) and 0.6 < ramp_up[0] < 1.2 < ramp_up[-1] + 1e-12
    np.testing.assert_allclose(d.sum(1), 1.0)          # mixture weights keep summing to one
    whole = desired_expressions(fit, [Magnify(0.5)])   # the whole clip: no ramp at the clip's ends
    np.testing.assert_allclose(whole[:, 1], 0.3)


def test_range_magnify_scales_about_the_resting_face_at_its_ends():
    # a resting offset (0.3 on expression 1) with a bump on top inside the range
    bump = np.r_[np.zeros(10), np.sin(np.linspace(0, np.pi, 12)), np.zeros(10)] * 0.4
    e = np.c_[0.7 - bump, 0.3 + bump]
    fit = LinearFit(np.zeros(1), e, (None,) * 32, np.ones(32, bool), None, None)
    d = desired_expressions(fit, [Magnify(1.5, frames=(10, 22), ramp=0)])
    np.testing.assert_allclose(d[10:22, 1], 0.3 + 1.5 * bump[10:22])          # only the bump is scaled
    np.testing.assert_array_equal(d[:10], e[:10])
    d0 = desired_expressions(fit, [Magnify(1.5, frames=(10, 22), ramp=0, reference="neutral")])
    np.testing.assert_allclose(d0[10:22, 1], 1.5 * e[10:22, 1])               # Eq. 4.25 about the model's neutral
    d5 = desired_expressions(fit, [Magnify(1.5, frames=(10, 22), ramp=0, reference=16)])
    np.testing.assert_allclose(d5[16], e[16])
    with pytest.raises(InputError, match="reference frame 40"):
        desired_expressions(fit, [Magnify(1.5, frames=(10, 22), reference=40)])


def test_replace_interpolates_toward_the_chosen_frame():
    e = np.linspace(0, 1, 40)[:, None] * np.array([[1.0, -2.0]])
    fit = LinearFit(np.zeros(1), e, (None,) * 40, np.ones(40, bool), None, None, kind="tensor")
    d = desired_expressions(fit, [Replace((10, 21), with_frame=35)], neutral=np.zeros(2))
    np.testing.assert_allclose(d[15], e[35])                          # the section's centre
    np.testing.assert_array_equal(d[:10], e[:10])
    np.testing.assert_array_equal(d[21:], e[21:])
    np.testing.assert_allclose(d[10:16, 0], np.linspace(e[9, 0], e[35, 0], 7)[1:])   # linear from the frame before
    np.testing.assert_allclose(d[15:21, 0], np.linspace(e[35, 0], e[21, 0], 7)[:-1])


def test_identity_change_moves_the_identity_and_edits_every_frame(scene):
    fit = scene["fit"]
    gamma = desired_identity(fit, [ChangeIdentity(np.array([0.2]), amount=0.5)])
    np.testing.assert_allclose(gamma, [0.1])
    res = _edit(scene, [ChangeIdentity(np.array([0.2]), amount=0.5)])
    assert res.report["edited"] == list(range(FRAMES))
    np.testing.assert_array_equal(res.source_index, np.arange(FRAMES))   # same expressions: DTW's diagonal
    # a wider face: the face's outermost columns move outwards
    background = np.array([70, 110, 60])
    width = lambda img: np.ptp(np.flatnonzero((np.abs(img.astype(int) - background).sum(-1) > 30).any(0)))
    assert width(res.frames[7]) >= width(scene["frames"][7]) + 3


def test_edited_runs_split_at_cuts_and_gaps():
    edited = np.array([0, 1, 1, 1, 0, 1, 1, 1, 1, 0], bool)
    assert edited_runs(edited) == [(1, 4), (5, 9)]
    assert edited_runs(edited, breaks=[7]) == [(1, 4), (5, 7), (7, 9)]
    assert edited_runs(np.zeros(4, bool)) == []


def test_membrane_blend_removes_a_brightness_step():
    yy, xx = np.mgrid[:64, :80]
    target = np.clip(np.stack([xx * 2, yy * 3, 100 + 0 * xx], -1), 0, 255).astype(np.uint8)
    rng = np.random.default_rng(0)
    texture = rng.integers(-6, 7, target.shape)
    source = np.clip(target.astype(int) + 25 + texture, 0, 255).astype(np.uint8)   # brighter, textured
    mask = (xx - 40) ** 2 + (yy - 32) ** 2 < 20 ** 2
    out = membrane_blend(source, target, mask)
    np.testing.assert_array_equal(out[~mask], target[~mask])
    resid = out.astype(int) - target.astype(int) - texture
    assert np.abs(resid[mask]).mean() < 3.0          # the offset is gone, the texture kept
    ring = mask & ~((xx - 40) ** 2 + (yy - 32) ** 2 < 17 ** 2)
    assert np.abs(out.astype(int) - target.astype(int))[ring].mean() < 8


def test_bad_input(scene):
    fit, frames = scene["fit"], scene["frames"]
    with pytest.raises(InputError, match=r"outside the video \(14 frames"):
        _edit(scene, [Magnify(1.5, frames=(10, 40))])
    with pytest.raises(InputError, match="with_frame 99"):
        _edit(scene, [Replace((2, 6), with_frame=99)])
    with pytest.raises(ShapeError, match="expected 10 frames"):
        edit_video(frames[:10], fit, [Magnify(1.5)], faces=scene["faces"])
    with pytest.raises(InputError, match="faces"):
        edit_video(frames, fit, [Magnify(1.5)])
    with pytest.raises(InputError, match="expected Magnify"):
        _edit(scene, ["smile"])
    with pytest.raises(InputError, match="finite"):
        _edit(scene, [Magnify(float("nan"))])


# --------------------------------------------------------------------------- command line

@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A 16-frame rendered clip (mp4) of an unseen identity smiling, and its exact landmarks."""
    from facegeo.testing.video_scenes import make_video_scene, render_video_scene
    from facegeo.video.io import write_video

    scene = make_video_scene(1001, frames=16, size=128)
    frames = render_video_scene(scene, background=(40, 90, 140), backend="reference")
    path = write_video(tmp_path_factory.mktemp("clip") / "clip.mp4", frames, 25.0)
    return {"path": path, "landmarks": scene.landmarks, "frames": frames}


@pytest.fixture
def given_track(clip, monkeypatch):
    """The CLI's tracking replaced by the clip's exact landmarks (the tracker has its own tests)."""
    from types import SimpleNamespace

    import facegeo.cli.edit_video as cmd

    track = SimpleNamespace(landmarks=clip["landmarks"], found=np.ones(16, bool), cuts=[])
    monkeypatch.setattr(cmd, "_load_track", lambda args, n: track)
    return track


def test_cli_edits_a_range_and_writes_its_report(clip, given_track, tmp_path, capsys):
    import json

    from facegeo.cli import main
    from facegeo.video.io import probe_video, read_frames

    out, inter = tmp_path / "out.mp4", tmp_path / "inter"
    pngs = tmp_path / "pngs"
    rc = main(["edit-video", str(clip["path"]), "--magnify", "1.5", "--range", "4:12", "-o", str(out),
               "--save-intermediates", str(inter), "--frames-png", str(pngs), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    info = probe_video(out)
    assert (info.width, info.height, info.fps) == (128, 128, 25.0)
    assert len(read_frames(out)) == 16
    report = json.loads((inter / "report.json").read_text())
    assert report["edited"] and set(report["edited"]) <= set(range(4, 12))
    assert report["without_face"] == []
    for name in ("trajectory.png", "energies.png", "dtw.png"):
        assert (inter / name).stat().st_size > 1000
    assert list(inter.glob("side_by_side_*.png"))
    assert "frames edited" in capsys.readouterr().err
    assert len(list(pngs.glob("frame_*.png"))) == 16


@pytest.mark.parametrize("extra, message", [
    (["--magnify", "1.5", "--range", "10:40"], "outside the video (16 frames"),
    (["--replace", "2:6"], "--replace A:B and --with K go together"),
    (["--replace", "2:6", "--with", "30"], "--with 30: outside the video (16 frames"),
    (["--suppress", "1.5"], "expected a factor in [0, 1)"),
    ([], "nothing to do"),
    (["--identity", "nobody"], "not a corpus identity"),
    (["--magnify", "1.5", "--mouth-shift", "-0.1"], "--mouth-shift -0.1: expected a fraction >= 0"),
    (["--magnify", "1.5", "--mouth-tolerance", "nan"], "--mouth-tolerance nan: expected a fraction >= 0"),
])
def test_cli_bad_edits_exit_2_and_write_nothing(clip, given_track, tmp_path, capsys, extra, message):
    from facegeo.cli import main

    out = tmp_path / "out.mp4"
    assert main(["edit-video", str(clip["path"]), "-o", str(out), "--no-progress", *extra]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_cli_passes_the_mouth_options(clip, given_track, tmp_path, capsys, monkeypatch):
    import facegeo.apps.video_edit as ve
    from facegeo.cli import main

    seen = []
    real = ve.edit_video

    def spy(*args, **kwargs):
        seen.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(ve, "edit_video", spy)
    out = tmp_path / "out.mp4"
    rc = main(["edit-video", str(clip["path"]), "--magnify", "1.5", "--range", "4:8", "--mouth-shift", "0",
               "--mouth-tolerance", "inf", "-o", str(out), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    assert seen[0]["mouth_shift"] == 0.0 and seen[0]["mouth_tolerance"] == float("inf")
    rc = main(["edit-video", str(clip["path"]), "--magnify", "1.5", "--range", "4:8", "-o", str(tmp_path / "b.mp4"),
               "--no-progress"])
    assert rc == 0 and "mouth_shift" not in seen[1] and "mouth_tolerance" not in seen[1]


def test_cli_bad_files(clip, tmp_path, capsys):
    from facegeo.cli import main

    assert main(["edit-video", str(clip["path"]), "--magnify", "1.5", "-o", str(clip["path"])]) == 2
    assert "input" in capsys.readouterr().err
    text = tmp_path / "notes.webm"
    text.write_text("not a video")
    assert main(["edit-video", str(text), "--magnify", "1.5", "-o", str(tmp_path / "o.mp4")]) == 2
    assert "notes.webm" in capsys.readouterr().err
    truncated = tmp_path / "cut.mp4"
    truncated.write_bytes(clip["path"].read_bytes()[:600])
    assert main(["edit-video", str(truncated), "--magnify", "1.5", "-o", str(tmp_path / "o.mp4")]) == 2
    assert "cut.mp4" in capsys.readouterr().err
    assert not (tmp_path / "o.mp4").exists()


@pytest.mark.filterwarnings("ignore:fit_video. not converged")
def test_shots_between_cuts_are_fitted_apart(clip):
    from facegeo.apps.video_edit import SegmentedFit, fit_shots
    from facegeo.corpus import corpus_models

    models, faces, definition = corpus_models()
    fit = fit_shots(clip["landmarks"], models, definition, cuts=[9], kind="mixture", max_iterations=5)
    assert isinstance(fit, SegmentedFit) and fit.ranges == [(0, 9), (9, 16)]
    assert fit.expressions.shape[0] == 16 and len(fit.cameras) == 16
    np.testing.assert_array_equal(fit.vertices(11), fit.parts[1].vertices(2))
    # a shot too short to fit alone joins the one before, its frames without landmarks (kept unedited)
    short = fit_shots(clip["landmarks"], models, definition, cuts=[14], kind="mixture", max_iterations=5)
    assert not isinstance(short, SegmentedFit) and not short.found[14:].any()


def test_cli_refuses_a_track_of_another_length(clip, tmp_path, capsys):
    from facegeo.cli import main
    from facegeo.video.track import Track

    n = 10
    lm = clip["landmarks"][:n]
    track = Track(landmarks=lm, raw=lm.copy(), detected=np.ones(n, bool), found=np.ones(n, bool),
                  key_frames=np.arange(n), cuts=[], fps=25.0, size=(128, 128), video_hash="0" * 64, params={})
    path = track.save(tmp_path / "short.npz")
    out = tmp_path / "out.mp4"
    assert main(["edit-video", str(clip["path"]), "--magnify", "1.5", "--track", str(path), "-o", str(out)]) == 2
    assert "holds 10 frames" in capsys.readouterr().err and not out.exists()
