"""Editing throughput at 360x288 (franck.webm), detection, tracking and fitting excluded (issue 15 goal: >= 15 frames/s, 30 stretch).

The track (:func:`facegeo.video.track.track_video`, cached) and the video fit of the first
``--frames`` frames are computed first and not timed; then :func:`facegeo.apps.video_edit.edit_video`
edits every frame (magnify 1.5, and suppress 0.5, where DTW picks other source frames so the
optical flow runs too) and the wall time, frames/s and the per-stage split (report ``timings``)
are printed, per edit and compositing mode (``--blend``; the exact Poisson solve on magnify only).

    .venv/bin/python benchmarks/bench_video_edit.py [--frames 100] [--blend membrane,poisson] [--backend auto]
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def main(argv=None) -> int:
    import numpy as np

    from facegeo.apps.video_edit import BLENDS, Magnify, edit_video, fit_shots
    from facegeo.cli._common import resolve_model
    from facegeo.paths import shared_data_dir
    from facegeo.video.io import read_frames
    from facegeo.video.track import track_video

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--blend", default="membrane,poisson", help=f"comma-separated of {', '.join(BLENDS)}")
    ap.add_argument("--backend", default="auto", help="raster backend of the face maps (auto: GL if it works)")
    args = ap.parse_args(argv)
    data = shared_data_dir()
    path = None if data is None else data / "video" / "franck.webm"
    if path is None or not path.is_file():
        print("shared data (video/franck.webm) not found; set FACEGEO_DATA", file=sys.stderr)
        return 1
    stop = args.start + args.frames
    video = read_frames(path, args.start, stop)
    track = track_video(path, start=args.start, stop=stop, progress=False)
    models, faces, definition = resolve_model("corpus")
    fit = fit_shots(track.landmarks, models, definition, cuts=track.cuts, kind="mixture", family="corpus")
    edit_video(video[:3], _head(fit, 3), [Magnify(1.5)], faces=faces, backend=args.backend)   # warm-up (GL context, caches)
    print(f"franck.webm frames {args.start}-{stop - 1}, {video.shape[2]}x{video.shape[1]}, "
          f"load average {os.getloadavg()[0]:.1f}, backend {args.backend}")
    print("| edit | blend | frames | from other frames | wall s | frames/s | " + " | ".join(_STAGES) + " |")
    print("|---|---|---|---|---|---|" + "---|" * len(_STAGES))
    blends = args.blend.split(",")
    runs = [("magnify 1.5", Magnify(1.5), b) for b in blends] + [("suppress 0.5", Magnify(0.5), blends[0])]
    for label, edit, blend in runs:
        t0 = time.perf_counter()
        res = edit_video(video, fit, [edit], landmarks=track, faces=faces, blend=blend, backend=args.backend)
        wall = time.perf_counter() - t0
        n = len(res.report["edited"])
        moved = int((res.source_index != np.arange(len(video))).sum())
        ms = {k: 1000 * v / max(n, 1) for k, v in res.report["timings"].items()}
        print(f"| {label} | {blend} | {n} | {moved} | {wall:.2f} | {n / wall:.1f} | "
              + " | ".join(f"{ms.get(k, 0.0):.1f} ms" for k in _STAGES) + " |")
    return 0


_STAGES = ("meshes", "face_map", "optical_flow", "boundary", "warp", "blend")


def _head(fit, n):
    """The first ``n`` frames of a fit, for the warm-up."""
    from types import SimpleNamespace

    return SimpleNamespace(kind=fit.kind, identity=fit.identity, expressions=fit.expressions[:n],
                           cameras=fit.cameras[:n], found=fit.found[:n], vertices=fit.vertices,
                           model=getattr(fit, "model", None))


if __name__ == "__main__":
    sys.exit(main())
