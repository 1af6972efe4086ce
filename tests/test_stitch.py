"""Video stitching (facegeo.apps.stitch, facegeo stitch): the cut, the filler, bad input, atomic output.

The clip: 10 frames (128 px, unlit albedo on the reference rasterizer, so no GL) of an unseen
identity turning and changing expression on a textured background, with the renderer's
ground-truth landmarks; the 3d morph runs on the reference rasterizer too.
"""

from __future__ import annotations

import numpy as np
import pytest

from facegeo.errors import InputError

SIZE = 128
N_FRAMES = 10


@pytest.fixture(scope="module")
def clip():
    from facegeo.corpus import corpus_models
    from facegeo.testing.morph_scenes import make_morph_scene, truth_frames

    models, faces, definition = corpus_models()
    scene = make_morph_scene(1100, SIZE, faces=faces, definition=definition, shading="albedo", backend="reference")
    truth = truth_frames(scene, np.linspace(0.0, 1.0, N_FRAMES), definition)
    return truth.frames, truth.landmarks, (models, faces, definition), scene


@pytest.fixture(scope="module")
def clip_file(clip, tmp_path_factory):
    from facegeo.video.io import write_video

    folder = tmp_path_factory.mktemp("stitch")
    path = write_video(folder / "clip.avi", clip[0], 25.0)
    return path


def _run(video, cut, clip, **kw):
    from facegeo.apps.stitch import stitch

    frames, lms, (models, faces, definition), _ = clip
    a, b = cut
    if "landmarks" not in kw:
        kw["landmarks"] = np.stack([lms[a - 1], lms[b]])
    return stitch(video, cut, models=models, faces=faces, definition=definition, backend="reference", **kw)


def test_stitch_array_replaces_the_cut_by_the_morph(clip):
    frames = clip[0]
    res = _run(frames, (3, 7), clip, frames=2)
    assert res.cut == (3, 7) and res.input_frames == N_FRAMES
    assert res.output_frames == N_FRAMES - 4 + 2 == len(res.frames)
    assert res.frames.dtype == np.uint8 and res.frames.shape[1:] == frames.shape[1:]
    assert np.array_equal(res.frames[:3], frames[:3])          # kept before the cut
    assert np.array_equal(res.frames[5:], frames[7:])          # kept after it
    assert np.array_equal(res.frames[3:5], res.filler) and res.filler.shape == (2, SIZE, SIZE, 3)
    # the filler is the true in-between state (the clip is linear in time, so the state between
    # frames 2 and 7 at morph time s is the clip's state at (2 + 5 s) / 9): each filler frame is
    # nearer to its truth than the nearer of the two frames around the cut
    from facegeo.metrics import psnr
    from facegeo.testing.morph_scenes import render_state

    for k, f in enumerate(res.filler):
        s = (k + 1) / 3
        _, truth = render_state(clip[3], (2 + 5 * s) / (N_FRAMES - 1))
        held = max(psnr(frames[2], truth), psnr(frames[7], truth))
        assert psnr(f, truth) > held + 3.0, (k, psnr(f, truth), held)
    assert np.allclose(res.landmarks, np.stack([clip[1][2], clip[1][7]]))


def test_default_filler_length_and_callable_landmarks(clip):
    from facegeo.apps.stitch import default_filler_length

    assert default_filler_length((2, 5)) == 3 and default_filler_length((2, 50)) == 8
    lms = clip[1]
    names = []

    def landmarks(image, name):
        names.append(name)
        return lms[int(name.split()[1])]

    res = _run(clip[0], (4, 6), clip, landmarks=landmarks)
    assert names == ["frame 3", "frame 6"]
    assert len(res.filler) == 2 and res.output_frames == N_FRAMES


def test_stitch_file_streams_to_an_atomic_output(clip, clip_file, tmp_path):
    from facegeo.imageio import load_image
    from facegeo.video.io import read_frames

    out = tmp_path / "out"                      # a folder of PNG frames: lossless, so exact checks
    res = _run(clip_file, (2, 8), clip, frames=3, output=out)
    assert res.frames is None and res.output == out and out.is_dir()
    back = np.stack([load_image(p) for p in sorted(out.glob("frame_*.png"))])
    assert len(back) == res.output_frames == N_FRAMES - 6 + 3
    assert res.fps == pytest.approx(25.0)
    decoded = read_frames(clip_file)
    assert np.array_equal(back[:2], decoded[:2]) and np.array_equal(back[5:], decoded[8:])
    assert np.array_equal(back[2:5], res.filler)


@pytest.mark.parametrize("cut, message", [((0, 3), "no frame before"), ((5, 5), "empty range"),
                                          ((3, N_FRAMES), f"has {N_FRAMES} frames"),
                                          ((12, 15), f"has {N_FRAMES} frames")])
def test_bad_cuts(clip, clip_file, tmp_path, cut, message):
    out = tmp_path / "bad.mp4"
    for video in (clip[0], clip_file):
        with pytest.raises(InputError, match=message):
            _run(video, cut, clip, landmarks=np.zeros((2, 68, 2)), output=out)
        assert not out.exists()


def test_bad_arguments(clip, clip_file, tmp_path):
    from facegeo.apps.stitch import parse_cut

    assert parse_cut("3:7") == (3, 7)
    for text in ("3", "3:x", "1:2:3", "-1:4"):
        with pytest.raises(InputError):
            parse_cut(text)
    with pytest.raises(InputError, match="filler length"):
        _run(clip[0], (3, 7), clip, frames=0)
    with pytest.raises(InputError, match="input video"):
        _run(clip_file, (3, 7), clip, output=clip_file)
    broken = tmp_path / "broken.webm"
    broken.write_bytes(b"not a video at all")
    with pytest.raises(InputError):
        _run(broken, (3, 7), clip, output=tmp_path / "x.mp4")
    assert not (tmp_path / "x.mp4").exists()


def _cli(*argv):
    from facegeo.cli import main

    return main(["stitch", *map(str, argv)])


@pytest.mark.slow
def test_cli(clip, clip_file, tmp_path, capsys):
    from facegeo.landmarks import write_landmarks
    from facegeo.video.io import probe_video, read_frames

    lms = clip[1]
    before, after = write_landmarks(tmp_path / "b.pts", lms[2]), write_landmarks(tmp_path / "a.pts", lms[6])
    out = tmp_path / "out.mp4"
    marks = ["--landmarks-before", before, "--landmarks-after", after]
    assert _cli(clip_file, "--cut", "3:6", "--frames", "2", "-o", out, *marks) == 0
    assert len(read_frames(out)) == N_FRAMES - 3 + 2
    assert probe_video(out).width == SIZE
    assert "wrote" in capsys.readouterr().out
    for argv, message in (
            (["--cut", "3:40"], f"has {N_FRAMES} frames"),
            (["--cut", "0:4"], "no frame before"),
            (["--cut", "4:2"], "empty range"),
            (["--cut", "3:6", "--frames", "0"], "at least 1"),
            (["--cut", "three"], "expected A:B"),
    ):
        bad = tmp_path / "bad.mp4"
        assert _cli(clip_file, *argv, "-o", bad, *marks) == 2, argv
        err = capsys.readouterr().err
        assert message in err, (argv, err)
        assert not bad.exists()
    assert _cli(clip_file, "--cut", "3:6", "-o", clip_file, *marks) == 2
    assert "one of the inputs" in capsys.readouterr().err
    broken = tmp_path / "broken.webm"
    broken.write_bytes(b"\x00" * 100)
    assert _cli(broken, "--cut", "3:6", "-o", tmp_path / "c.mp4", *marks) == 2
    assert str(broken) in capsys.readouterr().err
    assert not (tmp_path / "c.mp4").exists()
