"""Editing throughput at 360x288 (franck.webm), detection, tracking and fitting excluded (issue 15 goal: >= 15 frames/s, 30 stretch).

The track (:func:`facegeo.video.track.track_video`, cached) and the video fit of the first
``--frames`` frames are computed first and not timed; then :func:`facegeo.apps.video_edit.edit_video`
edits every frame (magnify 1.5, and suppress 0.5, where DTW picks other source frames so the
optical flow runs too) and the wall time, frames/s and the per-stage split (report ``timings``)
are printed (``mouth``: the lips path's own step on frames whose DTW source is another frame, the
face map from the source onto the desired mouth and its blend; per edited frame like the others),
per edit and compositing mode (``--blend``; the exact Poisson solve on magnify only).
The machine may be shared: each row also gives the CPU seconds per frame of this process
(``time.process_time``, which another process's load does not inflate the way it does the wall
time) and the load average before and after it. ``--edit range`` edits frames 20..F-10 only
(as on franck's smile), where DTW takes other source frames and the optical flow runs.

``--membrane K``: the same edits again with :data:`facegeo.apps.video_edit.MEMBRANE_COARSE` = K,
and how far their frames are from the default's (mean and largest |difference| in grey levels
over the edited frames' pixels that differ from the input in either run).

``--save FILE`` keeps every run's output frames (.npz); ``--against FILE`` compares this run's
frames with a saved one's (another tree's, say: run this script with ``PYTHONPATH`` set to the
other checkout): mean |difference| (grey levels), the fraction of pixel values more than 2 apart,
the largest difference.

    .venv/bin/python benchmarks/bench_video_edit.py [--frames 100] [--blend membrane,poisson] [--backend auto]
        [--edit whole|range] [--membrane 4] [--save FILE] [--against FILE]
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
    ap.add_argument("--edit", default="whole", choices=["whole", "range"],
                    help="whole: every frame edited; range: frames 20..F-10 (DTW picks other source frames)")
    ap.add_argument("--membrane", type=int, default=None, metavar="K",
                    help="also run with MEMBRANE_COARSE = K and print how much the frames differ")
    ap.add_argument("--no-lips", dest="lips", action="store_false",
                    help="edit without the lips (edit_video's lips=None, the thesis's synthesis); default: with "
                         "them, as `facegeo edit-video` and `facegeo batch edit-video` run")
    ap.add_argument("--save", default=None, metavar="FILE", help="write every run's output frames to this .npz")
    ap.add_argument("--against", default=None, metavar="FILE", help="compare the output frames with a --save file")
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
    if args.lips:
        from facegeo.apps.video_edit import lip_vertices

        _EXTRA["lips"] = lip_vertices(definition)
    edit_video(video[:3], _head(fit, 3), [Magnify(1.5)], faces=faces, backend=args.backend)   # warm-up (GL context, caches)
    print(f"franck.webm frames {args.start}-{stop - 1}, {video.shape[2]}x{video.shape[1]}, "
          f"load average {os.getloadavg()[0]:.1f}, backend {args.backend}")
    print("| edit | blend | frames | from other frames | wall s | frames/s | CPU ms/frame | load before / after | "
          + " | ".join(_STAGES) + " |")
    print("|---|---|---|---|---|---|---|---|" + "---|" * len(_STAGES))
    blends = args.blend.split(",")
    frames = None if args.edit == "whole" else (min(20, len(video) - 2), max(len(video) - 10, min(21, len(video) - 1)))
    runs = [("magnify 1.5", Magnify(1.5, frames), b) for b in blends] + [("suppress 0.5", Magnify(0.5, frames), blends[0])]
    results = {}
    for label, edit, blend in runs:
        results[label, blend] = _timed_edit(video, fit, edit, track, faces, blend, args.backend, label)
    saved = {f"{label} | {blend}": res.frames for (label, blend), res in results.items()}
    if args.save:
        np.savez_compressed(args.save, **saved)
    if args.against:
        with np.load(args.against) as other:
            for key, frames in saved.items():
                if key not in other:
                    continue
                d = np.abs(frames.astype(np.int16) - other[key].astype(np.int16))
                print(f"  {key}: against {args.against}: mean |difference| {d.mean():.4f} grey levels, "
                      f"{100 * (d > 2).mean():.4f} % of values more than 2 apart, largest {int(d.max())}")
    if args.membrane is not None:
        import facegeo.apps.video_edit as ve

        default, ve.MEMBRANE_COARSE = ve.MEMBRANE_COARSE, int(args.membrane)
        try:
            for label, edit, blend in runs:
                if blend != "membrane":
                    continue
                res = _timed_edit(video, fit, edit, track, faces, blend, args.backend, f"{label} (coarse {args.membrane})")
                ref = results[label, blend]
                touched = (res.frames != video).any(-1) | (ref.frames != video).any(-1)
                diff = np.abs(res.frames.astype(np.int16) - ref.frames.astype(np.int16))[touched]
                print(f"  {label}: MEMBRANE_COARSE {args.membrane} against {default}: mean |difference| "
                      f"{diff.mean():.3f} grey levels, largest {int(diff.max()) if diff.size else 0}, "
                      f"over {int(touched.sum())} pixels of {len(res.report['edited'])} frames")
        finally:
            ve.MEMBRANE_COARSE = default
    return 0


_EXTRA: dict = {}       # more keywords of edit_video (--lips)


def _timed_edit(video, fit, edit, track, faces, blend, backend, label):
    """One :func:`edit_video` run, its table row printed (wall and CPU time, load average before and after)."""
    import numpy as np

    from facegeo.apps.video_edit import edit_video

    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    res = edit_video(video, fit, [edit], landmarks=track, faces=faces, blend=blend, backend=backend, **_EXTRA)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = len(res.report["edited"])
    moved = int((res.source_index != np.arange(len(video))).sum())
    ms = {k: 1000 * v / max(n, 1) for k, v in res.report["timings"].items()}
    print(f"| {label} | {blend} | {n} | {moved} | {wall:.2f} | {n / wall:.1f} | {1000 * cpu / max(n, 1):.1f} | "
          f"{load0:.1f} / {os.getloadavg()[0]:.1f} | " + " | ".join(f"{ms.get(k, 0.0):.1f} ms" for k in _STAGES) + " |")
    return res


_STAGES = ("meshes", "face_map", "optical_flow", "boundary", "warp", "blend", "mouth")


def _head(fit, n):
    """The first ``n`` frames of a fit, for the warm-up."""
    from types import SimpleNamespace

    return SimpleNamespace(kind=fit.kind, identity=fit.identity, expressions=fit.expressions[:n],
                           cameras=fit.cameras[:n], found=fit.found[:n], vertices=fit.vertices,
                           model=getattr(fit, "model", None))


if __name__ == "__main__":
    sys.exit(main())
