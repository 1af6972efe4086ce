"""Landmark tracking on franck.webm: jitter on a still stretch (track vs per-frame detection) and throughput.

Jitter is the mean frame-to-frame acceleration ``|x[t+1] - 2 x[t] + x[t-1]|`` (px, over the 68
points) on a still stretch of the clip, for the smoothed track and for the raw dlib detection run
on every frame. The default stretch, frames 1684-1783, is the 100-frame window of franck.webm
with the smallest mean absolute grey-level difference between consecutive frames, and the
"moving" one (3973-4072) the window with the largest (``--find-stretches`` recomputes both;
it decodes the whole clip). On the moving stretch the track's mean distance to the per-frame
detection (px and inter-ocular distances) tells how far smoothing and tracking lag.

Throughput: frames per second of :func:`facegeo.video.track.track_video` (decoding, cut test,
Lucas-Kanade, detection on key frames, smoothing; the detector's model load excluded) over the
first ``--frames`` frames, cache off, single-threaded OpenCV; wall-clock and per second of this
process's CPU time (steadier on a shared machine).

``--sweep`` runs the tracker on both stretches for several key-frame intervals and One-Euro
settings, with per-frame detections memoised (each frame is detected once), to choose the
defaults.

    python benchmarks/bench_track.py [--frames 1000] [--still 1684:1784] [--moving 3973:4073]
        [--key-every 10] [--sweep] [--find-stretches] [--report out/bench_track.md]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path

import numpy as np

from facegeo.fileio import write_report

VIDEO = "video/franck.webm"


class MemoDetector:
    """A :class:`facegeo.video.track.DlibDetector` whose answers are remembered per frame (image bytes)."""

    def __init__(self, inner):
        self.inner, self.memo, self.calls = inner, {}, 0

    @property
    def name(self):
        return self.inner.name

    def find(self, image, near=None):
        self.calls += 1
        key = (hashlib.sha1(image.tobytes()).hexdigest(), near is None)
        if key not in self.memo:
            self.memo[key] = self.inner.find(image, near)
        return self.memo[key]


def _range(text):
    a, b = text.split(":")
    return int(a), int(b)


def per_frame(video, start, stop, detector):
    """``(F, 68, 2)`` dlib landmarks of every frame in ``[start, stop)`` (NaN where none)."""
    from facegeo.video.io import iter_frames

    out = []
    for _, frame in iter_frames(video, start, stop):
        lm = detector.find(frame, None)
        out.append(np.full((68, 2), np.nan) if lm is None else lm)
    return np.array(out)


def iod(lm):
    return float(np.nanmedian(np.linalg.norm(lm[:, 36:42].mean(axis=1) - lm[:, 42:48].mean(axis=1), axis=1)))


def find_stretches(video, width=100):
    import cv2

    from facegeo.video.io import iter_frames

    prev, mad = None, []
    for _, frame in iter_frames(video):
        g = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY).astype(np.float32)
        if prev is not None:
            mad.append(float(np.abs(g - prev).mean()))
        prev = g
    c = np.convolve(mad, np.ones(width) / width, "valid")
    still, moving = int(c.argmin()), int(c.argmax())
    # a window of differences starting at d covers frames d .. d + width
    return (still, still + width), (moving, moving + width), float(c.min()), float(c.max())


def main(argv=None):
    import cv2

    from facegeo.landmarks.detect import load_backend
    from facegeo.paths import shared_data_dir
    from facegeo.video.track import DEFAULT_KEY_EVERY, DlibDetector, TrackParams, acceleration_jitter, track_video

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000, help="frames for the throughput run (from frame 0)")
    ap.add_argument("--still", type=_range, default=(1684, 1784))
    ap.add_argument("--moving", type=_range, default=(3973, 4073))
    ap.add_argument("--key-every", type=int, default=DEFAULT_KEY_EVERY)
    ap.add_argument("--sweep", action="store_true")
    ap.add_argument("--find-stretches", action="store_true")
    ap.add_argument("--report", type=Path, default=None)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    data = shared_data_dir()
    if data is None:
        sys.exit("bench_track: the shared data folder (../shared/data) is missing")
    video = data / VIDEO
    lines = [f"# bench_track ({video.name}; load average {os.getloadavg()[0]:.2f})", ""]
    if args.find_stretches:
        still, moving, lo, hi = find_stretches(video)
        lines += [f"stillest 100-frame window: frames {still[0]}-{still[1] - 1} (mean |dI| {lo:.3f}); "
                  f"most moving: {moving[0]}-{moving[1] - 1} ({hi:.3f})", ""]
        args.still, args.moving = still, moving
    load_backend()
    defaults = TrackParams()
    detector = MemoDetector(DlibDetector(defaults.upsample, retry=defaults.retry))
    t, c = time.perf_counter(), time.process_time()
    raw_still = per_frame(video, *args.still, detector)
    n_still = args.still[1] - args.still[0]
    t_detect, c_detect = (time.perf_counter() - t) / n_still, (time.process_time() - c) / n_still
    raw_moving = per_frame(video, *args.moving, detector)

    def run(start, stop, **kw):
        return track_video(video, start=start, stop=stop, cache=False, progress=False, detector=detector, **kw)

    def scores(key_every, **kw):
        still = run(*args.still, key_every=key_every, **kw)
        moving = run(*args.moving, key_every=key_every, **kw)
        dev = np.linalg.norm(moving.landmarks - raw_moving, axis=2).mean(axis=1)
        return (acceleration_jitter(still.landmarks), float(np.nanmean(dev)), float(np.nanmean(dev)) / iod(raw_moving))

    lines += [f"Still stretch: frames {args.still[0]}-{args.still[1] - 1}; moving stretch: {args.moving[0]}-"
              f"{args.moving[1] - 1}; inter-ocular distance {iod(raw_still):.1f} px (still), {iod(raw_moving):.1f} px "
              "(moving).", ""]
    jit_raw = acceleration_jitter(raw_still)
    jit, dev, dev_iod = scores(args.key_every)
    lines += ["| landmarks | jitter on the still stretch (px) | mean distance to per-frame detection, moving (px / IOD) |",
              "|---|---|---|",
              f"| per-frame dlib detection (raw) | {jit_raw:.3f} | 0 (reference) |",
              f"| track, key frames every {args.key_every}, One-Euro (defaults) | {jit:.3f} | {dev:.2f} / {dev_iod:.3f} |",
              ""]
    if args.sweep:
        lines += ["Sweep (the same stretches; detections memoised):", "",
                  "| key every | min_cutoff (Hz) | beta | jitter still (px) | distance moving (px / IOD) |",
                  "|---|---|---|---|---|"]
        for key_every in (5, 10, 15, 25):
            for mc, beta in ((1e6, 0.0), (0.5, 1.0), (1.0, 0.0), (1.0, 2.0), (1.0, 10.0), (2.0, 2.0), (3.0, 5.0)):
                j, d, di = scores(key_every, min_cutoff=mc, beta=beta)
                shown = "off" if mc >= 1e6 else f"{mc:g}"
                lines.append(f"| {key_every} | {shown} | {beta:g} | {j:.3f} | {d:.2f} / {di:.3f} |")
        lines.append("")
    # throughput: a fresh detector (nothing memoised), the model already loaded
    fresh = DlibDetector(defaults.upsample, retry=defaults.retry)
    t, c = time.perf_counter(), time.process_time()
    tr = track_video(video, stop=args.frames, key_every=args.key_every, cache=False, progress=False, detector=fresh)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    lines += [f"Throughput, frames 0-{args.frames - 1}, key frames every {args.key_every}: "
              f"{tr.n_frames / wall:.1f} frames/s wall-clock, {tr.n_frames / cpu:.1f} per CPU second ({wall:.1f} s; detector on {len(tr.key_frames)} frames, face found "
              f"on {int(tr.found.sum())}, {len(tr.cuts)} cut(s)); dlib on every frame (decoding included): "
              f"{1 / t_detect:.1f} frames/s wall-clock, {1 / c_detect:.1f} per CPU second."]
    text = "\n".join(lines) + "\n"
    if args.report:
        write_report(args.report, text)
    else:
        print(text)


if __name__ == "__main__":
    main()
