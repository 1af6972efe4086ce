"""Editing throughput at 360x288 (franck.webm), detection, tracking and fitting excluded (issue 15 goal: >= 15 frames/s, 30 stretch).

The track (:func:`facegeo.video.track.track_video`, cached) and the video fit of the first
``--frames`` frames are computed first and not timed; then :func:`facegeo.apps.video_edit.edit_video`
edits every frame (magnify 1.5, and suppress 0.5, where DTW picks other source frames so the
optical flow runs too) and the wall time, frames/s and the per-stage split (report ``timings``)
are printed (``mouth``: the lips path's own step on frames whose DTW source is another frame, the
face map from the source onto the desired mouth and its blend; per edited frame like the others;
since the face maps are made on a second thread, ``meshes``, ``face_map`` and ``mouth_map`` are
that thread's, ``wait`` the compositing's time waiting for them, ``cpu_maps`` / ``cpu_compose``
the CPU of the two threads: the rest of the process's CPU is llvmpipe's rasterizer threads),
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

``--maps-against TREE``: the exact GL face maps of the magnify run (the frame's map and the lips
path's mouth map), captured and replayed through this tree's
:func:`facegeo.render.glexact.gl_exact_backward_map` and through ``TREE``'s copy of that module,
alternately in this one process (the same load for both): median CPU and wall ms per map, and
whether the two give the same map, validity and triangles.

    .venv/bin/python benchmarks/bench_video_edit.py [--frames 100] [--blend membrane,poisson] [--backend auto]
        [--edit whole|range] [--membrane 4] [--save FILE] [--against FILE] [--maps-against TREE]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from contextlib import contextmanager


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
    ap.add_argument("--maps-against", default=None, metavar="TREE",
                    help="replay the face maps through this tree's and TREE's glexact, alternately (per-map A/B)")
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
        with _captured_maps(args.maps_against is not None and label.startswith("magnify")) as calls:
            results[label, blend] = _timed_edit(video, fit, edit, track, faces, blend, args.backend, label)
        if calls:
            _maps_against(calls, args.maps_against, args.backend)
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


_STAGES = ("meshes", "face_map", "mouth_map", "wait", "optical_flow", "boundary", "warp", "blend", "mouth",
           "cpu_maps", "cpu_compose")


@contextmanager
def _captured_maps(on: bool):
    """While open (and ``on``), the arguments of every exact GL map are appended to the yielded list."""
    import numpy as np

    from facegeo.render import glexact

    calls: list = []
    if not on:
        yield calls
        return
    real = glexact.gl_exact_backward_map

    def spy(src, dst, faces, size, **kw):
        calls.append((np.array(src), np.array(dst), np.array(faces), tuple(size), kw.get("backend", "auto")))
        return real(src, dst, faces, size, **kw)

    glexact.gl_exact_backward_map = spy
    try:
        yield calls
    finally:
        glexact.gl_exact_backward_map = real


def _maps_against(calls, tree, backend):
    """Replay ``calls`` through this tree's glexact and ``tree``'s, alternately; print medians and agreement."""
    import importlib.util
    from pathlib import Path

    import numpy as np

    from facegeo.render import glexact

    path = Path(tree) / "facegeo" / "render" / "glexact.py"
    spec = importlib.util.spec_from_file_location("facegeo.render._glexact_other", path)
    other = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(other)     # a module of this package: the same GL contexts, its own passes and caches
    whole = max(len(c[2]) for c in calls)
    mods = {"this tree": glexact, tree: other}
    for kind in ("face map", "mouth map"):
        sel = [c for c in calls if (len(c[2]) == whole) == (kind == "face map")]
        if not sel:
            continue
        times = {k: ([], []) for k in mods}
        same = True
        for i, (src, dst, faces, size, bk) in enumerate(sel):
            got = {}
            for name in (list(mods) if i % 2 == 0 else list(mods)[::-1]):
                mod = mods[name]
                mod._last_destination.clear()      # a fresh destination, as in the edit
                mod._adjacency[mod._digest(faces)] = glexact.edge_neighbours(faces)   # as faces_subset leaves it
                stats: dict = {}
                c0, t0 = time.process_time(), time.perf_counter()
                m, v = mod.gl_exact_backward_map(src, dst, faces, size, backend=bk, stats=stats)
                times[name][0].append(time.process_time() - c0)
                times[name][1].append(time.perf_counter() - t0)
                got[name] = (m.copy(), v.copy(), stats["triangle"])
            a, b = got.values()
            same &= all(np.array_equal(x, y) for x, y in zip(a, b))
        print(f"  {kind}s ({len(sel)}, {len(sel[0][2])} triangles): "
              + "; ".join(f"{name}: CPU {1000 * np.median(c):.2f} ms, wall {1000 * np.median(w):.2f} ms"
                          for name, (c, w) in times.items())
              + f"; same maps, validity and triangles: {same}; load {os.getloadavg()[0]:.1f}")


def _head(fit, n):
    """The first ``n`` frames of a fit, for the warm-up."""
    from types import SimpleNamespace

    return SimpleNamespace(kind=fit.kind, identity=fit.identity, expressions=fit.expressions[:n],
                           cameras=fit.cameras[:n], found=fit.found[:n], vertices=fit.vertices,
                           model=getattr(fit, "model", None))


if __name__ == "__main__":
    sys.exit(main())
