"""Landmark tracking through a video (facegeo.video.track, ``facegeo track``).

The clips are built from the first 30 frames of franck.webm (the thesis's talking face) and a
face-free gradient image: 15 franck frames, 10 gradient frames, 15 franck frames, so the clip
has two cuts and a stretch without a face.
"""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from facegeo.errors import InputError
from facegeo.paths import shared_data_dir
from facegeo.video.io import read_frames, write_video
from facegeo.video.track import (DlibDetector, OneEuroFilter, Track, _lucas_kanade, acceleration_jitter,
                                 track_video)

FPS = 25.0


def _franck():
    data = shared_data_dir()
    path = None if data is None else data / "video" / "franck.webm"
    if path is None or not path.is_file():
        pytest.skip("shared data (video/franck.webm) not available")
    pytest.importorskip("dlib", reason="the detect extra (dlib) is not installed")
    return path


@pytest.fixture(scope="module")
def franck_frames():
    return read_frames(_franck(), 0, 30)


def _blank(shape):
    h, w = shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.empty((h, w, 3), np.uint8)
    img[..., 0] = 60 + 120 * xx // w
    img[..., 1] = 200 - 100 * yy // h
    img[..., 2] = 40
    return img


@pytest.fixture(scope="module")
def clips(tmp_path_factory, franck_frames):
    d = tmp_path_factory.mktemp("clips")
    blank = _blank(franck_frames.shape[1:])
    cut = write_video(d / "cut.avi", [*franck_frames[:15], *[blank] * 10, *franck_frames[15:]], FPS)
    noface = write_video(d / "noface.avi", [blank] * 10, FPS)
    return {"cut": cut, "noface": noface}


@pytest.fixture(scope="module")
def cut_track(clips):
    return track_video(clips["cut"], key_every=5, cache=False, progress=False)


# --- One-Euro filter ---------------------------------------------------------------------------

def test_one_euro_reduces_jitter_of_a_constant():
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.5, (600, 68, 2))     # px: about dlib's jitter on a still face
    # beta = 0: a first-order low-pass with alpha = 1 / (1 + rate / (2 pi f)); white noise keeps a
    # standard deviation of sqrt(alpha / (2 - alpha)) of its own
    alpha = 1.0 / (1.0 + FPS / (2 * np.pi * 1.0))
    for beta, most in ((0.0, np.sqrt(alpha / (2 - alpha))), (10.0, 0.6)):
        f = OneEuroFilter(FPS, min_cutoff=1.0, beta=beta)
        out = np.array([f(100.0 + x, scale=50.0) for x in noise])
        ratio = (out[100:] - 100.0).std() / noise[100:].std()
        assert ratio < 1.1 * most, (beta, ratio, most)
        assert abs(out[100:].mean() - 100.0) < 0.05
        assert acceleration_jitter(out) < 0.25 * acceleration_jitter(noise)
    assert ratio > 1.1 * np.sqrt(alpha / (2 - alpha))     # the speed term opens the filter a little


def test_one_euro_follows_a_ramp_with_bounded_lag():
    speed, scale = 20.0, 50.0                 # px/s; IOD px
    t = np.arange(200) / FPS
    ramp = np.stack([speed * t, np.zeros_like(t)], axis=-1)[:, None, :]
    lags = {}
    for beta in (0.0, 10.0):
        f = OneEuroFilter(FPS, min_cutoff=1.0, beta=beta)
        out = np.array([f(x, scale=scale) for x in ramp])
        lags[beta] = float(ramp[-1, 0, 0] - out[-1, 0, 0])
    # steady lag of a first-order low-pass: speed / (2 pi cutoff), discretized; cutoff = 1 + beta * speed / scale
    for beta, lag in lags.items():
        cutoff = 1.0 + beta * speed / scale
        bound = speed / FPS * (1 + FPS / (2 * np.pi * cutoff)) - speed / FPS
        assert 0 < lag <= bound * 1.05, (beta, lag, bound)
    assert lags[10.0] < 0.25 * lags[0.0]


def test_one_euro_reset_passes_the_next_sample():
    f = OneEuroFilter(FPS, 1.0, 0.0)
    f(np.zeros((2, 2)))
    f.reset()
    assert np.array_equal(f(np.full((2, 2), 7.0)), np.full((2, 2), 7.0))


# --- tracking ----------------------------------------------------------------------------------

def test_cuts_and_lost_frames_are_flagged(cut_track):
    t = cut_track
    assert t.n_frames == 40 and t.cuts == [15, 25]
    assert t.found[:15].all() and not t.found[15:25].any() and t.found[25:].all()
    assert np.isnan(t.landmarks[15:25]).all() and np.isfinite(t.landmarks[t.found]).all()
    assert t.key_frames.tolist() == [0, 5, 10, 15, 20, 25, 30, 35]   # detection every 5; retries every 5 while lost
    assert t.detected[[0, 5, 10, 25, 30, 35]].all() and not t.detected[[15, 20]].any()
    assert np.isnan(t.raw[~t.detected]).all()
    assert {0, 25} <= set(t.resets)
    assert np.array_equal(t.landmarks[25], t.raw[25])       # nothing filtered across the cut
    assert not np.array_equal(t.landmarks[30], t.raw[30])   # ...but within a shot
    # the track stays on the face: within a few px of the detector on its key frames
    keys = [0, 5, 10, 30, 35]
    assert np.linalg.norm(t.landmarks[keys] - t.raw[keys], axis=2).mean() < 3.0


def test_track_is_smoother_than_per_frame_detection(franck_frames):
    path = _franck()
    detector = DlibDetector()
    raw = np.array([detector.find(f) for f in franck_frames])
    track = track_video(path, stop=30, cache=False, progress=False)
    assert track.found.all()
    assert acceleration_jitter(track.landmarks) < 0.5 * acceleration_jitter(raw)
    assert np.linalg.norm(track.landmarks - raw, axis=2).mean() < 3.0


def test_drift_is_detected(franck_frames):
    import cv2

    prev = cv2.cvtColor(franck_frames[0], cv2.COLOR_RGB2GRAY)
    lm = DlibDetector().find(franck_frames[0])
    from facegeo.video.track import TrackParams

    p = TrackParams()
    assert _lucas_kanade(prev, cv2.cvtColor(franck_frames[1], cv2.COLOR_RGB2GRAY), lm, 57.0, p) is not None
    noise = np.random.default_rng(1).integers(0, 256, prev.shape, dtype=np.uint8)
    assert _lucas_kanade(prev, noise, lm, 57.0, p) is None


def test_video_without_a_face_gives_an_all_lost_track(clips):
    with pytest.warns(UserWarning, match="no face found in any of the 10 frames"):
        t = track_video(clips["noface"], cache=False, progress=False)
    assert not t.found.any() and not t.detected.any() and t.key_frames.tolist() == [0, 5]
    assert np.isnan(t.landmarks).all()


class _Counting:
    def __init__(self, fail=False):
        self.inner, self.calls, self.fail = DlibDetector(), 0, fail

    name = "dlib-hog-68"

    def find(self, image, near=None):
        assert not self.fail, "the detector ran although the track is cached"
        self.calls += 1
        return self.inner.find(image, near)


def test_cache_hit_skips_the_detector(clips, tmp_path, monkeypatch):
    monkeypatch.setenv("FACEGEO_CACHE", str(tmp_path / "cache"))
    first = _Counting()
    a = track_video(clips["cut"], stop=12, key_every=5, progress=False, detector=first)
    assert first.calls == 3 and not a.from_cache
    assert len(list((tmp_path / "cache" / "tracks").glob("*.npz"))) == 1
    b = track_video(clips["cut"], stop=12, key_every=5, progress=False, detector=_Counting(fail=True))
    assert b.from_cache and b == a
    other = _Counting()
    track_video(clips["cut"], stop=12, key_every=4, progress=False, detector=other)   # other settings: a miss
    assert other.calls == 3


class _FreshOnly(_Counting):
    """Finds faces only when there is no track (a detector that misses every key frame of a healthy track)."""

    def find(self, image, near=None):
        self.calls += 1
        return self.inner.find(image) if near is None else None


def test_key_frame_miss_keeps_the_track(clips):
    detector = _FreshOnly()
    t = track_video(clips["cut"], stop=12, key_every=5, cache=False, progress=False, detector=detector)
    assert t.found.all() and t.detected.tolist() == [True] + [False] * 11
    assert t.key_frames.tolist() == [0, 5, 10] and detector.calls == 3 and t.resets == [0]


def test_save_load_round_trip_and_hardening(cut_track, tmp_path):
    path = cut_track.save(tmp_path / "t.npz")
    back = Track.load(path)
    assert back == cut_track
    for name in ("landmarks", "raw"):
        assert np.array_equal(getattr(back, name), getattr(cut_track, name), equal_nan=True)
    assert back.cuts == [15, 25] and back.params["key_every"] == 5 and back.fps == FPS

    def rewrite(name, **change):
        with np.load(path) as z:
            data = {k: z[k] for k in z.files}
        data.update(change)
        out = tmp_path / name
        np.savez(out, **data)
        return out

    found = cut_track.found.copy()
    found[17] = True
    with pytest.raises(InputError, match=r"bad_flag\.npz: .*landmarks row 17 disagrees with its flag"):
        Track.load(rewrite("bad_flag.npz", found=found))
    with pytest.raises(InputError, match=r"bad_shape\.npz: .*landmarks: expected shape \(\*, 68, 2\)"):
        Track.load(rewrite("bad_shape.npz", landmarks=cut_track.landmarks[:, :60]))
    with pytest.raises(InputError, match="not a facegeo track file"):
        Track.load(rewrite("other.npz", format=np.str_("facegeo-model")))
    with pytest.raises(InputError, match=r"cuts must be ascending row indices"):
        Track.load(rewrite("bad_cuts.npz", cuts=np.array([25, 99])))
    (tmp_path / "cut.npz").write_bytes(path.read_bytes()[:300])
    with pytest.raises(InputError, match=r"cut\.npz"):
        Track.load(tmp_path / "cut.npz")
    assert zipfile.is_zipfile(path)


# --- the command -------------------------------------------------------------------------------

def _cli(capsys, *argv):
    from facegeo.cli import main

    rc = main(["track", *map(str, argv), "--no-progress"])
    return rc, capsys.readouterr().err


def test_cli_track_and_overlay(clips, tmp_path, capsys, monkeypatch):
    from PIL import Image

    monkeypatch.setenv("FACEGEO_CACHE", str(tmp_path / "cache"))
    out, overlay = tmp_path / "t.npz", tmp_path / "ov.gif"   # Pillow merges identical frames: count the time
    rc, err = _cli(capsys, clips["cut"], "-o", out, "--range", "10:20", "--key-every", "5", "--overlay", overlay)
    assert rc == 0, err
    t = Track.load(out)
    assert t.n_frames == 10 and t.start == 10 and t.cuts == [5] and t.found[:5].all() and not t.found[5:].any()
    assert "face found on 5, lost on 5" in err and "1 cut(s)" in err
    with Image.open(overlay) as im:
        durations = []
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
        assert sum(durations) == 10 * 40 and im.size == (360, 288) and im.n_frames > 5
    rc, err = _cli(capsys, clips["cut"], "-o", out, "--range", "10:20", "--key-every", "5")
    assert rc == 0 and "(from the cache)" in err


def test_cli_bad_inputs(clips, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("FACEGEO_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "t.npz"
    rc, err = _cli(capsys, clips["cut"], "-o", out, "--range", "30:100")
    assert rc == 2 and "has only 40 frames, frames up to 99 asked for" in err
    rc, err = _cli(capsys, clips["cut"], "-o", out, "--range", "50:")
    assert rc == 2 and "start frame 50 is past the end: the video has only 40 frames" in err
    rc, err = _cli(capsys, clips["cut"], "-o", out, "--range", "x")
    assert rc == 2 and "--range: expected A:B" in err
    rc, err = _cli(capsys, clips["cut"], "-o", out, "--key-every", "0")
    assert rc == 2 and "key_every: expected an integer >= 1" in err
    rc, err = _cli(capsys, clips["cut"], "-o", out, "--overlay", clips["cut"])
    assert rc == 2 and "is one of the inputs" in err
    rc, err = _cli(capsys, clips["cut"], "-o", tmp_path / "t.json")
    assert rc == 2 and "expected a .npz file" in err
    (tmp_path / "text.mp4").write_text("not a video\n" * 20)
    rc, err = _cli(capsys, tmp_path / "text.mp4", "-o", out)
    assert rc == 2 and "cannot open video file" in err
    cut = tmp_path / "truncated.avi"
    cut.write_bytes(clips["cut"].read_bytes()[: clips["cut"].stat().st_size * 4 // 5])
    rc, err = _cli(capsys, cut, "-o", out, "--range", "0:40")
    assert rc == 2 and "a truncated file?" in err
    rc, err = _cli(capsys, clips["noface"], "-o", out)
    assert rc == 0 and "no face found in any of the 10 frames" in err and "face found on 0, lost on 10" in err
    assert not Track.load(out).found.any()


def test_docstring_examples():
    import doctest

    import facegeo.video.track as module

    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
