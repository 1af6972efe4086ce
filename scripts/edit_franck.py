"""Expression editing on the real talking-face clip ../shared/data/video/franck.webm (issue 15, "Real").

Frames 0-299 (12 s at 25 fps) hold a smile: the mouth width over the eye distance (dlib landmarks
on every 10th frame of the video) rises from about 0.65 at frame 0 to 0.80 at frames 40-80 and
falls back to 0.60 by frame 110, where the face stays near neutral to frame 300. Edits:

- ``magnify``: the smile magnified (alpha 1.5) over frames 20-129 (8-frame ramps);
- ``suppress``: the same range suppressed (alpha 0.5);
- ``replace``: frames 30-109 replaced by interpolation toward frame 200's (neutral) expression.

Pipeline: :func:`facegeo.video.track.track_video` (cached), one video fit of the clip
(:func:`facegeo.apps.video_edit.fit_shots`, corpus models, mixture kind), then
:func:`facegeo.apps.video_edit.edit_video` per edit. Writes into ``--docs`` (default
docs/video_edit/): per edit the trajectory plot (Fig. 4.3), the DTW plot (Fig. 4.6) and
side-by-side frames (input | output) as JPEG, a 2x zoom of the face at the edit's strongest frame,
the energy plot of the fit (Fig. 4.4) and ``report.json`` (with a flicker figure: the mean temporal
second difference of the grey levels in the face box over the edited frames, input and output); the edited videos go to ``--out``
(default out/video_edit/, MP4, not committed).

    .venv/bin/python scripts/edit_franck.py [--frames 300] [--docs docs/video_edit] [--out out/video_edit]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

CLIP = (0, 300)
SMILE = (20, 130)
REPLACE, WITH = (30, 110), 200


def zoom(video, result, t, landmarks, scale=2):
    """Input | output crops around the face of frame ``t`` (landmark box grown by half), ``scale`` x."""
    import cv2

    from facegeo.viz import panel

    lm = landmarks[t]
    x0, y0 = np.nanmin(lm, 0)
    x1, y1 = np.nanmax(lm, 0)
    gx, gy = 0.5 * (x1 - x0), 0.5 * (y1 - y0)
    h, w = video.shape[1:3]
    xa, xb = int(max(0, x0 - gx)), int(min(w, x1 + gx))
    ya, yb = int(max(0, y0 - gy)), int(min(h, y1 + gy))
    crop = lambda im: cv2.resize(im[ya:yb, xa:xb], None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
    return panel([crop(video[t]), crop(result.frames[t])], [f"input {t}", f"output {t} (from {result.source_index[t]})"])


def flicker(frames, landmarks, span):
    """Mean |I[t+1] - 2 I[t] + I[t-1]| (grey levels) over the face's landmark box grown by a third, frames in ``span``."""
    a, b = max(span[0], 1), min(span[1], len(frames) - 1)
    vals = []
    for t in range(a, b):
        lm = landmarks[t]
        if not np.isfinite(lm).all():
            continue
        (x0, y0), (x1, y1) = lm.min(0), lm.max(0)
        gx, gy = (x1 - x0) / 3, (y1 - y0) / 3
        box = np.s_[int(max(0, y0 - gy)):int(y1 + gy), int(max(0, x0 - gx)):int(x1 + gx)]
        f = [frames[k][box].astype(np.float32) for k in (t - 1, t, t + 1)]
        vals.append(float(np.abs(f[2] - 2 * f[1] + f[0]).mean()))
    return float(np.mean(vals)) if vals else float("nan")


def main(argv=None) -> int:
    import cv2

    from facegeo.apps.video_edit import Magnify, Replace, edit_video, fit_shots, lip_vertices, write_intermediates
    from facegeo.cli._common import resolve_model
    from facegeo.fileio import atomic_open
    from facegeo.paths import shared_data_dir
    from facegeo.video.io import probe_video, read_frames, write_video
    from facegeo.video.track import track_video

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=CLIP[1], help="frames 0..N-1 of the video (default 300)")
    ap.add_argument("--docs", type=Path, default=Path("docs/video_edit"))
    ap.add_argument("--out", type=Path, default=Path("out/video_edit"))
    args = ap.parse_args(argv)
    data = shared_data_dir()
    video_path = None if data is None else data / "video" / "franck.webm"
    if video_path is None or not video_path.is_file():
        print("shared data (video/franck.webm) not found; set FACEGEO_DATA", file=sys.stderr)
        return 1
    t0 = time.perf_counter()
    fps = probe_video(video_path).fps
    video = read_frames(video_path, 0, args.frames)
    track = track_video(video_path, start=0, stop=args.frames, progress=True)
    t_track = time.perf_counter() - t0
    models, faces, definition = resolve_model("corpus")
    fit = fit_shots(track.landmarks, models, definition, cuts=track.cuts, kind="mixture", family="corpus",
                    progress=True)
    t_fit = time.perf_counter() - t0 - t_track
    args.docs.mkdir(parents=True, exist_ok=True)
    args.out.mkdir(parents=True, exist_ok=True)
    edits = {"magnify": [Magnify(1.5, SMILE)], "suppress": [Magnify(0.5, SMILE)],
             "replace": [Replace(REPLACE, WITH)]}
    reports = {"clip": [0, args.frames], "fps": fps, "track_seconds": round(t_track, 1), "fit_seconds": round(t_fit, 1),
               "fit_kind": fit.kind, "fit_rms_px": float(np.nanmean(fit.rms)), "cuts": list(track.cuts),
               "frames_without_face": [int(t) for t in np.flatnonzero(~np.asarray(track.found))]}
    for name, edit in edits.items():
        res = edit_video(video, fit, edit, landmarks=track, faces=faces, lips=lip_vertices(definition), progress=True)
        strength = np.linalg.norm(res.desired - fit.expressions, axis=1)
        peak = int(np.argmax(strength))
        edited = res.report["edited"]
        picks = sorted({edited[len(edited) // 4], peak, edited[(3 * len(edited)) // 4]}) if edited else []
        folder = args.docs / name
        write_intermediates(folder, video, res, frames=picks, jpeg=True)
        (folder / "energies.jpg").unlink(missing_ok=True)          # one energy plot for the clip, below
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(zoom(video, res, peak, track.landmarks)[..., ::-1]),
                               [cv2.IMWRITE_JPEG_QUALITY, 90])
        with atomic_open(folder / f"zoom_{peak:06d}.jpg", "wb") as fh:
            fh.write(buf.tobytes())
        write_video(args.out / f"franck_{name}.mp4", res.frames, fps)
        side = np.concatenate([video, res.frames], axis=2)
        write_video(args.out / f"franck_{name}_side_by_side.mp4", side, fps)
        rep = {k: v for k, v in res.report.items() if k not in ("edited",)}
        span = (min(edited), max(edited) + 1) if edited else (0, 0)
        rep.update({"flicker_input": round(flicker(video, track.landmarks, span), 3),
                    "flicker_output": round(flicker(res.frames, track.landmarks, span), 3)})
        rep.update({"edited_frames": len(edited), "peak_frame": peak, "pictures": picks,
                    "source_frames_differ": int((res.source_index != np.arange(len(video))).sum())})
        reports[name] = rep
        print(f"{name}: {len(edited)} frames edited, {rep['frames_per_second']} frames/s, peak {peak}, flicker "
              f"{rep['flicker_input']} -> {rep['flicker_output']}", file=sys.stderr)
    write_intermediates(args.docs, video, res, frames=[], jpeg=True)   # energies.jpg (and the replace plots)
    for extra in ("trajectory.jpg", "dtw.jpg"):
        (args.docs / extra).unlink(missing_ok=True)
    with atomic_open(args.docs / "report.json", "w") as fh:
        json.dump(reports, fh, indent=1)
    print(f"done in {time.perf_counter() - t0:.0f} s; pictures in {args.docs}, videos in {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
