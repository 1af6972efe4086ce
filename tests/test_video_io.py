"""Video I/O (facegeo.video.io): round trips, truncated and foreign files, atomic writers, caps."""

from __future__ import annotations

import hashlib
import warnings

import numpy as np
import pytest

from facegeo.errors import InputError, ShapeError
from facegeo.imageio import load_image
from facegeo.paths import shared_data_dir
from facegeo.video.io import (FRAME_PATTERN, VideoWriter, content_hash, iter_frames, probe_video, read_frames,
                              read_video_frames, write_video)

H, W, N, FPS = 48, 64, 10, 10.0


@pytest.fixture(scope="module")
def frames():
    """10 distinct 64x48 frames: a smooth gradient with a bright square moving right (compresses well)."""
    yy, xx = np.mgrid[0:H, 0:W]
    out = np.empty((N, H, W, 3), np.uint8)
    for k in range(N):
        out[k, ..., 0] = (xx * 3 + 10 * k) % 256
        out[k, ..., 1] = yy * 4
        out[k, ..., 2] = 90
        out[k, 16:32, 4 + 4 * k:20 + 4 * k] = (240, 230, 40)
    return out


def _leftovers(folder, keep=()):
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


@pytest.mark.parametrize("suffix, max_mean_error", [(".mp4", 6.0), (".avi", 6.0), (".gif", 3.0)])
def test_round_trip_files(tmp_path, frames, suffix, max_mean_error):
    path = write_video(tmp_path / f"clip{suffix}", frames, FPS)
    assert path == tmp_path / f"clip{suffix}" and _leftovers(tmp_path) == [path.name]
    info = probe_video(path)
    assert (info.width, info.height, info.size) == (W, H, (H, W))
    assert info.fps == pytest.approx(FPS, rel=1e-3)
    back = read_frames(path)
    assert back.shape == (N, H, W, 3) and back.dtype == np.uint8
    err = np.abs(back.astype(np.int16) - frames).mean(axis=(1, 2, 3))
    assert err.max() < max_mean_error, err
    # each decoded frame is closest to its own source frame (order and count kept)
    dist = np.abs(back[:, None].astype(np.int16) - frames[None]).mean(axis=(2, 3, 4))
    assert np.array_equal(dist.argmin(axis=1), np.arange(N))


def test_gif_timing_and_loop(tmp_path, frames):
    from PIL import Image

    path = write_video(tmp_path / "clip.gif", frames, 25)
    with Image.open(path) as im:
        assert im.n_frames == N and im.info["loop"] == 0 and im.info["duration"] == 40


def test_round_trip_png_folder(tmp_path, frames):
    out = write_video(tmp_path / "frames", frames, FPS)
    assert sorted(p.name for p in out.iterdir()) == [FRAME_PATTERN.format(k) for k in range(N)]
    for k in (0, N - 1):
        assert np.array_equal(load_image(out / FRAME_PATTERN.format(k)), frames[k])   # lossless
    write_video(out, frames[:3], FPS)       # an earlier frame folder is replaced as a whole
    assert sorted(p.name for p in out.iterdir()) == [FRAME_PATTERN.format(k) for k in range(3)]
    assert _leftovers(tmp_path) == ["frames"]
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match=r"frames: the folder holds other files .*notes\.txt"):
        write_video(out, frames, FPS)
    assert (out / "notes.txt").read_text() == "mine"


def test_read_range_and_indices(tmp_path, frames):
    path = write_video(tmp_path / "clip.avi", frames, FPS)
    got = list(iter_frames(path, 3, 6))
    assert [i for i, _ in got] == [3, 4, 5]
    assert np.array_equal(read_frames(path, 3, 6), np.stack([f for _, f in got]))
    picked = read_video_frames(path, [7, 2, 7])
    assert len(picked) == 3 and np.array_equal(picked[0], picked[2])
    assert np.abs(picked[1].astype(int) - frames[2]).mean() < 6
    with pytest.raises(InputError, match=r"clip\.avi: start frame 12 is past the end: the video has only 10 frames"):
        read_frames(path, 12)
    with pytest.raises(InputError, match=r"clip\.avi: has only 10 frames, frames up to 14 asked for"):
        read_frames(path, 0, 15)
    with pytest.raises(InputError, match="empty frame range"):
        iter_frames(path, 5, 5)
    with pytest.raises(InputError, match="start must be a non-negative"):
        iter_frames(path, -1)


def test_truncated_file_is_detected(tmp_path, frames):
    path = write_video(tmp_path / "clip.avi", frames, FPS)
    cut = tmp_path / "cut.avi"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 4 // 5])   # the header takes about half
    reader = iter_frames(cut)
    n = sum(1 for _ in reader)            # stop=None: ends quietly, the shortfall is exposed
    assert 0 < n < N and reader.decoded == n and reader.ended and reader.short
    assert reader.info.reported_frames == N
    with pytest.raises(InputError, match=rf"cut\.avi: has only {n} frames, frames up to 9 asked for \(the container reports 10: a truncated file\?\)"):
        read_frames(cut, 0, N)
    mp4 = write_video(tmp_path / "clip.mp4", frames, FPS)     # index (moov) at the end: refused at once
    (tmp_path / "cut.mp4").write_bytes(mp4.read_bytes()[: mp4.stat().st_size // 2])
    with pytest.raises(InputError, match=r"cut\.mp4: cannot open video file"):
        probe_video(tmp_path / "cut.mp4")


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match=r"nothere\.mp4: video file not found"):
        probe_video(tmp_path / "nothere.mp4")
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(InputError, match=r"empty\.mp4: empty video file"):
        probe_video(tmp_path / "empty.mp4")
    (tmp_path / "text.mp4").write_text("this is not a video\n" * 50)
    with pytest.raises(InputError, match=r"text\.mp4: cannot open video file"):
        iter_frames(tmp_path / "text.mp4")
    with pytest.raises(InputError, match="is a folder"):
        probe_video(tmp_path)


def test_pixel_and_memory_caps(tmp_path, frames, monkeypatch):
    path = write_video(tmp_path / "clip.avi", frames, FPS)
    with pytest.raises(InputError, match=r"clip\.avi: image is 64 x 48 .* over the cap"):
        probe_video(path, max_pixels=1000)
    with pytest.raises(InputError, match=r"clip\.avi: image is 64 x 48"):
        read_video_frames(path, [0], max_pixels=1000)
    one = H * W * 3
    with pytest.raises(InputError, match=r"10 frames of 64x48 .* over the cap"):
        read_frames(path, max_bytes=5 * one)
    monkeypatch.setenv("FACEGEO_MAX_VIDEO_BYTES", str(3 * one))
    with pytest.raises(InputError, match=r"4 frames of 64x48"):
        read_frames(path, 2, 6)
    assert read_frames(path, 2, 5).shape == (3, H, W, 3)


class _FakeCapture:
    """Stands in for cv2.VideoCapture: frames of given sizes, a reported count and fps."""

    def __init__(self, sizes, reported, fps):
        self.sizes, self.reported, self.fps, self.k = list(sizes), reported, fps, 0

    def isOpened(self):
        return True

    def get(self, prop):
        import cv2

        return {cv2.CAP_PROP_FRAME_WIDTH: self.sizes[0][1], cv2.CAP_PROP_FRAME_HEIGHT: self.sizes[0][0],
                cv2.CAP_PROP_FPS: self.fps, cv2.CAP_PROP_FRAME_COUNT: self.reported}[prop]

    def grab(self):
        ok = self.k < len(self.sizes)
        self.k += ok
        return ok

    def read(self):
        if self.k >= len(self.sizes):
            return False, None
        self.k += 1
        return True, np.zeros((*self.sizes[self.k - 1], 3), np.uint8)

    def release(self):
        pass


def _fake(monkeypatch, tmp_path, sizes, reported=None, fps=25.0):
    import cv2

    monkeypatch.setattr(cv2, "VideoCapture", lambda *a, **k: _FakeCapture(sizes, reported or len(sizes), fps))
    path = tmp_path / "fake.webm"
    path.write_bytes(b"\x1aE\xdf\xa3 not decoded: the capture is a stand-in")
    return path


def test_variable_frame_size_refused(tmp_path, monkeypatch):
    path = _fake(monkeypatch, tmp_path, [(288, 360)] * 120 + [(240, 320)])
    with pytest.raises(InputError, match=r"fake\.webm: frame 120 is 320x240, the video started at 360x288: "
                                         "variable frame size is not supported"):
        read_frames(path)


def test_frame_count_and_rate_fallbacks(tmp_path, monkeypatch):
    path = _fake(monkeypatch, tmp_path, [(8, 8)] * 5, reported=7, fps=float("nan"))
    with pytest.warns(UserWarning, match="no frame rate"):
        reader = iter_frames(path)
    assert reader.info.fps == 25.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert len(list(reader)) == 5 and reader.short and reader.info.reported_frames == 7
        path = _fake(monkeypatch, tmp_path, [(8, 8)] * 5, fps=-3.0)
    with pytest.raises(InputError, match="invalid frame rate of -3"):
        probe_video(path)


def test_writer_refuses_mixed_sizes_and_leaves_nothing(tmp_path, frames):
    for name in ("mixed.mp4", "mixed.gif", "mixed"):
        with pytest.raises(InputError, match=r"frame 3 is 32x48, the video is 64x48: all frames must have one size"):
            with VideoWriter(tmp_path / name, FPS) as w:
                for k in range(3):
                    w.write(frames[k])
                w.write(frames[3][:, :32])
        assert _leftovers(tmp_path) == []
    with pytest.raises(ShapeError, match=r"frame 0: expected an \(H, W, 3\) uint8"):
        write_video(tmp_path / "f.avi", frames.astype(np.float32), FPS)
    with pytest.raises(InputError, match="no frames to write"):
        write_video(tmp_path / "f.avi", [], FPS)
    with pytest.raises(InputError, match=r"cannot write \.webm"):
        write_video(tmp_path / "f.webm", frames, FPS)
    with pytest.raises(InputError, match="fps must be a finite"):
        VideoWriter(tmp_path / "f.avi", 0)
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize("name", ["out.mp4", "out.avi", "out.gif", "out"])
@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_interrupted_writing_leaves_old_output(tmp_path, frames, name, error):
    target = tmp_path / name
    write_video(target, frames[:2], FPS)
    before = sorted(p.name for p in target.iterdir()) if target.is_dir() else target.read_bytes()
    with pytest.raises(error):
        with VideoWriter(target, FPS) as w:
            for k in range(N):
                if k == 5:
                    raise error("stop in the middle")
                w.write(frames[k])
    after = sorted(p.name for p in target.iterdir()) if target.is_dir() else target.read_bytes()
    assert after == before and _leftovers(tmp_path) == [name]


def test_content_hash(tmp_path):
    data = np.random.default_rng(0).integers(0, 256, 3_000_000, dtype=np.uint8).tobytes()
    (tmp_path / "blob").write_bytes(data)
    assert content_hash(tmp_path / "blob") == hashlib.sha256(data).hexdigest()
    with pytest.raises(InputError, match="cannot read file"):
        content_hash(tmp_path / "none")


def test_franck_first_frames():
    data = shared_data_dir()
    if data is None or not (data / "video" / "franck.webm").is_file():
        pytest.skip("shared data (franck.webm) not available")
    path = data / "video" / "franck.webm"
    info = probe_video(path)
    assert (info.width, info.height, info.fps, info.reported_frames) == (360, 288, 25.0, 4998)
    clip = read_frames(path, 0, 5)
    assert clip.shape == (5, 288, 360, 3) and clip.dtype == np.uint8
    assert 40 < clip.mean() < 220 and np.abs(np.diff(clip.astype(np.int16), axis=0)).mean() < 20


def test_stale_staging_folders_are_swept(tmp_path, frames):
    import os

    stale = tmp_path / ".out.avi.deadbeef.tmp"
    stale.mkdir()
    (stale / "out.avi").write_bytes(b"half")
    os.utime(stale, (1_000_000, 1_000_000))          # a run killed long ago
    live = tmp_path / ".out.avi.cafe.tmp"            # a concurrent writer's: kept
    live.mkdir()
    write_video(tmp_path / "out.avi", frames[:2], FPS)
    assert _leftovers(tmp_path) == [".out.avi.cafe.tmp", "out.avi"]


def test_docstring_examples():
    import doctest

    import facegeo.video.io as module

    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
