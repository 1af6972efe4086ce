"""facegeo batch: serial against a 2-worker Dask LocalCluster, side by side in one run (identical
results?): 200 transfers, the engine's scaling curve (time per item, overhead per task at 10 / 100 /
1000 small items), and in the video mode one clip's frame chunks, a batch of edits and a batch of morphs.

    .venv/bin/python benchmarks/bench_batch.py [--rendered 160] [--video 40] [--workers 2]
                                               [--sizes 10 100 1000] [--skip-transfer] [--skip-env]
                                               [--skip-scaling]
    .venv/bin/python benchmarks/bench_batch.py --skip-scaling --skip-env          # the 200 transfers alone
    .venv/bin/python benchmarks/bench_batch.py --video-edit [--long-frames 96] [--clips 4] [--clip-frames 32]
                                               [--clip-size 144] [--franck-frames 40] [--chunk-frames N]
                                               [--morphs 8] [--morph-size 192]

(``--video`` is the number of franck.webm frame pairs among the transfers; ``--video-edit`` is the
video mode: it runs only its sections.)

Every comparison (``_compare``) prints one table: wall time with the start-up, the start-up apart
(serially: the same warm-up in process; on the cluster: its start and every worker's warm-up: the
kind's context, imports, the GL context), the compute time (first item in to last row out) and both
ratios; then CPU seconds, which the machine's load hardly changes: the serial process's over the
compute span against the workers' processes (all threads, each listed) plus the rest of the process
tree (this process: the client, the LocalCluster's scheduler and nannies). "CPU efficiency" = serial
CPU / the cluster's CPU in all;
"CPU-bound projection" = serial CPU / max(the busiest worker's CPU, the cluster's CPU / workers): the
speed-up idle cores would give if the work were CPU-bound (an estimate, not a measured time: an idle
Dask worker takes ~0.004 s of CPU per second of wall time and the client, scheduler and nannies
~0.008 with facegeo's settings (``engine._start_cluster``), so a run slowed by load over-counts the
cluster's CPU a little). For edit items also the chunk tasks' CPU
(their render thread's, summed over the items).

Transfers: ``--rendered`` pairs of unseen synthetic identities at 512 px (renderer landmarks +
0.5 px noise, ``facegeo.batch.samples.write_rendered_pairs``) plus ``--video`` pairs of real
frames of ``../shared/data/video/franck.webm`` (360x288, landmarks by the dlib detector inside
each item). Both runs start from empty output folders. The results of the two runs must agree on
every column but the timings and the worker names.

Worker environment: CPU time and minor page faults per transfer in process, in a worker of the
LocalCluster facegeo starts, and in one of Dask's default LocalCluster (whose
MALLOC_TRIM_THRESHOLD_ turns image-sized temporaries into fresh mmaps), before and after the
allocator reset facegeo's workers do on their first item.

Video mode (``--video-edit``): one ``--long-frames`` rendered clip alone, where only the item's frame
chunks can run in parallel (by default one chunk in process and 2 per worker thread on the cluster,
balanced over the edited frames; ``--chunk-frames N``: chunks of N frames); then ``--clips``
rendered clips (``facegeo.testing.video_batch.write_rendered_clips``: unseen identities,
ground-truth tracks, edits cycled over magnify / suppress a range / replace) plus one
``--franck-frames`` excerpt of franck.webm (tracked by dlib inside the item, magnified 1.5x); then
``--morphs`` morphs of rendered pairs (``facegeo.testing.morph_scenes``, 3d method, 8 frames). The
result rows must agree (``frames_sha256``: the frames byte for byte, ``video_sha256``: the file).
``--contention`` adds the CPU seconds of the morph batch run in process by one process alone and
by two at once (what two busy cores cost each other here, whatever the engine does).
``--profile-chunks`` adds a CPU-time cProfile of the long clip's chunk tasks on each worker's render
thread (on a cluster warmed by a first run) beside the same edit in process: the per-frame calls,
and what must not appear per chunk (imports, GL renderers, shader programs, plan loads).

Scaling: a ``small`` kind (one input file, ~20 ms of numpy work, one output file) and a
``trivial`` one (no work) at each size, serial and on the cluster with one item per task and with
items / (8 x workers) per task; overhead per task = (cluster compute time - serial compute
time / workers) / tasks. Prints the machine's load (``uptime``) before and after and the load
average around each run (the kernel shares the CPU between sessions (autogroup), so on a busy
machine a batch's workers share one session's part and parallel runs gain little), and writes
``out/benchmarks/bench_batch.md``. Inputs are cached in ``out/bench_batch/inputs``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

OUT = Path("out/bench_batch")


def _load() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def _inputs(n_rendered: int, n_video: int):
    from facegeo.batch import read_manifest
    from facegeo.batch.samples import write_rendered_pairs, write_video_pairs
    from facegeo.paths import shared_data_dir

    items = []
    rdir = OUT / "inputs" / f"rendered{n_rendered}"
    if n_rendered:
        if not (rdir / "manifest.csv").is_file():
            t0 = time.perf_counter()
            write_rendered_pairs(rdir, n_rendered, seed=9000, size=512)
            print(f"rendered {n_rendered} pairs in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        items += read_manifest(rdir / "manifest.csv", "transfer")
    if n_video:
        data = shared_data_dir()
        video = None if data is None else data / "video" / "franck.webm"
        if video is None or not video.is_file():
            raise SystemExit("../shared/data/video/franck.webm not found (set FACEGEO_DATA) or pass --video 0")
        vdir = OUT / "inputs" / f"video{n_video}"
        if not (vdir / "manifest.csv").is_file():
            step = 4800 // n_video
            pairs = [(60 + k * step, 60 + k * step + step // 2) for k in range(n_video)]
            write_video_pairs(video, vdir, pairs)
        items += read_manifest(vdir / "manifest.csv", "transfer")
    return items


def _fresh(path: Path) -> Path:
    shutil.rmtree(path, ignore_errors=True)
    return path


def bench_transfer(args, lines):
    items = _inputs(args.rendered, args.video)
    return _compare("transfer", items, {}, f"{len(items)} transfers ({args.rendered} rendered pairs at 512 px, "
                    f"{args.video} franck.webm frame pairs)", args, lines)


def _video_inputs(args):
    from facegeo.batch import read_manifest
    from facegeo.batch.samples import write_manifest, write_video_excerpt
    from facegeo.testing.video_batch import write_rendered_clips
    from facegeo.paths import shared_data_dir

    items = []
    if args.clips:
        cdir = OUT / "inputs" / f"clips{args.clips}x{args.clip_frames}x{args.clip_size}"
        if not (cdir / "manifest.csv").is_file():
            t0 = time.perf_counter()
            write_rendered_clips(cdir, args.clips, frames=args.clip_frames, size=args.clip_size, seed=1000)
            print(f"rendered {args.clips} clips in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        items = read_manifest(cdir / "manifest.csv", "edit-video")
    if args.franck_frames:
        data = shared_data_dir()
        video = None if data is None else data / "video" / "franck.webm"
        if video is None or not video.is_file():
            raise SystemExit("../shared/data/video/franck.webm not found (set FACEGEO_DATA) or pass --franck-frames 0")
        fdir = OUT / "inputs" / f"franck{args.franck_frames}"
        if not (fdir / "manifest.csv").is_file():
            path = write_video_excerpt(video, fdir, 100, 100 + args.franck_frames, name="franck")
            write_manifest(fdir / "manifest.csv", [{"video": path.name, "magnify": "1.5"}], ("video", "magnify"))
        items += read_manifest(fdir / "manifest.csv", "edit-video")
    if not args.long_frames:
        return items, []
    ldir = OUT / "inputs" / f"long{args.long_frames}x{args.clip_size}"
    if not (ldir / "manifest.csv").is_file():
        write_rendered_clips(ldir, 1, frames=args.long_frames, size=args.clip_size, seed=1100)
    return items, read_manifest(ldir / "manifest.csv", "edit-video")


def _morph_inputs(args):
    """``--morphs`` rendered morph pairs (:func:`facegeo.testing.morph_scenes.make_morph_scene`, seeds 1000+,
    albedo, ground-truth landmarks) at ``--morph-size`` px and their manifest (cached)."""
    from facegeo.batch import read_manifest
    from facegeo.batch.samples import write_manifest
    from facegeo.landmarks import write_landmarks
    from facegeo.testing.morph_scenes import make_morph_scene
    from facegeo.viz import save_png

    mdir = OUT / "inputs" / f"morph{args.morphs}x{args.morph_size}"
    if not (mdir / "manifest.csv").is_file():
        mdir.mkdir(parents=True, exist_ok=True)
        rows = []
        for k in range(args.morphs):
            sc = make_morph_scene(1000 + k, args.morph_size, shading="albedo", backend="reference")
            row = {}
            for end, image, lm in zip("ab", sc.images, sc.landmarks):
                row[end] = save_png(mdir / f"pair{k:03d}_{end}.png", image).name
                row[f"landmarks_{end}"] = write_landmarks(mdir / f"pair{k:03d}_{end}.pts", lm).name
            rows.append(row)
        write_manifest(mdir / "manifest.csv", rows, ("a", "b", "landmarks_a", "landmarks_b"))
    return read_manifest(mdir / "manifest.csv", "morph")


def _compare(kind, items, options, title, args, lines) -> bool:
    """``items`` of ``kind`` serially and on a LocalCluster of ``args.workers``, side by side: wall
    (start-up included) and compute time, their ratios, and CPU seconds (load-independent): the
    serial process against the workers' processes (all their threads) plus this process (the client
    and the LocalCluster's scheduler). Appends a markdown table to ``lines``; returns whether the
    two runs' results agree (:func:`facegeo.batch.stable_columns`)."""
    from facegeo.batch import run_batch, stable_columns

    runs = {}
    for label, workers in (("serial", 0), (f"LocalCluster {args.workers} workers", args.workers)):
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        res = run_batch(kind, items, _fresh(OUT / f"{kind}_{len(items)}_{workers}"), workers=workers,
                        options=options, progress=not args.quiet)
        runs[label] = (time.perf_counter() - t0, res, load, os.getloadavg()[0])
    (ts, serial, *_), (tc, cluster, *_) = runs.values()
    same = stable_columns(serial.rows) == stable_columns(cluster.rows)
    s_cpu = serial.cpu_seconds
    chunked = any("seconds_chunks_cpu" in r for r in serial.rows)
    lines += [f"## {title}", "",
              "| run | wall s (with start-up) | start-up s | compute s | compute ratio | wall ratio | "
              "CPU s: workers (each) + the rest (client, scheduler, nannies) | CPU s in all | CPU efficiency | "
              "CPU-bound projection"
              + (" | chunk tasks' CPU s (sum)" if chunked else "") + " | load avg (1 min) before / after |",
              "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if chunked else "") + "---|"]
    for label, (t, res, l0, l1) in runs.items():
        each = sorted((res.worker_cpu_seconds or {}).values())
        total = res.cpu_seconds
        busiest = max(each) if each else total
        projection = s_cpu / max(busiest, total / max(len(each), 1), 1e-9)
        where = (" + ".join(f"{c:.2f}" for c in each) + f" + {total - sum(each):.2f}") if each else f"{total:.2f}"
        chunk = sum(r.get("seconds_chunks_cpu", 0.0) or 0.0 for r in res.rows)
        lines.append(f"| {label} | {t:.1f} | {res.startup_seconds:.1f} | {res.compute_seconds:.1f} | "
                     f"{serial.compute_seconds / max(res.compute_seconds, 1e-9):.2f}x | {ts / t:.2f}x | {where} | "
                     f"{total:.2f} | {s_cpu / max(total, 1e-9):.2f} | {projection:.2f}x"
                     + (f" | {chunk:.2f}" if chunked else "") + f" | {l0:.1f} / {l1:.1f} |")
    status = ", ".join(f"{n} {what}" for what, n in Counter(
        r["status"] + (f" ({r['error'][:60]})" if r["error"] else "") for r in serial.rows).items())
    hashes = ", frames_sha256 and video_sha256 included" if kind != "transfer" else ""
    lines += ["", f"results identical (every column but timings / workers{hashes}): "
                  f"**{same}**; items: {status}", ""]
    print("\n".join(lines[-(len(runs) + 6):]), file=sys.stderr)
    return same


def bench_video_edit(args, lines) -> bool:
    """The video mode (module docstring): one long edit in chunks, a batch of edits, a batch of morphs."""
    items, long_item = _video_inputs(args)
    opts = {"chunk_frames": args.chunk_frames}
    split = (f"chunks of {args.chunk_frames} frames" if args.chunk_frames
             else "chunks: 1 in process, 2 per worker on the cluster")
    ok = not long_item or _compare("edit-video", long_item, opts, f"one {args.long_frames}-frame rendered clip at "
                                   f"{args.clip_size} px ({split})", args, lines)
    franck = f", 1 franck.webm excerpt of {args.franck_frames} frames" if args.franck_frames else ""
    ok &= not items or _compare("edit-video", items, opts, f"{len(items)} video edits ({args.clips} rendered clips of "
                                f"{args.clip_frames} frames at {args.clip_size} px{franck})", args, lines)
    if args.morphs:
        ok &= _compare("morph", _morph_inputs(args), {}, f"{args.morphs} morphs (rendered pairs at {args.morph_size} "
                       "px, 3d, 8 frames, appearance full)", args, lines)
    return ok


def _morph_cpu(manifest: str, out: str) -> float:
    """CPU seconds of this process for the morph items of ``manifest`` run in a row (after one warm-up item)."""
    from facegeo.batch import read_manifest
    from facegeo.batch.items import KINDS, Outputs, context_for, warm_for

    kind = KINDS["morph"]
    opts = dict(kind.options)
    warm_for(kind, opts)
    ctx, _ = context_for(kind, opts)
    items = read_manifest(manifest, "morph")
    kind.run(dict(items[0]), Outputs(Path(out) / "warm"), ctx, opts)
    c0 = time.process_time()
    for i, it in enumerate(items):
        kind.run(dict(it), Outputs(Path(out) / str(i)), ctx, opts)
    return time.process_time() - c0


def bench_contention(args, lines):
    """The same in-process morph batch in one process alone, then in two processes at once: the CPU
    seconds each needs (what two busy cores cost each other on this machine, whatever the engine)."""
    _morph_inputs(args)
    manifest = OUT / "inputs" / f"morph{args.morphs}x{args.morph_size}" / "manifest.csv"
    code = ("import sys; sys.path.insert(0, 'benchmarks'); import bench_batch as b; "
            f"print(b._morph_cpu({str(manifest)!r}, sys.argv[1]))")
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "LP_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}

    def start(tag):
        return subprocess.Popen([sys.executable, "-c", code, str(_fresh(OUT / f"contention_{tag}"))], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)

    def cpu(proc):
        out, _ = proc.communicate()
        return float(out.strip().splitlines()[-1])

    load = os.getloadavg()[0]
    solo = cpu(start("solo"))
    pair = [start("a"), start("b")]
    both = [cpu(q) for q in pair]
    lines += [f"## CPU of {args.morphs} morphs in process ({args.morph_size} px): one process alone, then two at once",
              "",
              "| run | CPU s per process | against alone |", "|---|---|---|",
              f"| alone | {solo:.2f} | 1.00x |"]
    lines += [f"| two at once, process {k + 1} | {c:.2f} | {c / solo:.2f}x |" for k, c in enumerate(both)]
    lines += ["", f"load avg (1 min) at the start: {load:.1f}; single-threaded processes (OpenBLAS, OpenMP, "
                  "llvmpipe)", ""]
    print("\n".join(lines[-9:]), file=sys.stderr)


#: What ``--profile-chunks`` adds up (cumulative CPU by function name): the per-frame work, and
#: what must not happen per chunk (imports, GL renderers, shader programs, the id pass, plan loads).
_PROFILED = ("synthesize_chunk", "synthesize_frame", "backward_map", "optical_flow_map", "membrane_blend",
             "read_frames", "_fitted", "_desired", "_expression_basis", "shipped_plan", "renderer",
             "compileProgram", "_find_and_load", "OffscreenRenderer.__init__", "_IdPass.__init__")


def _profile_summary(stats) -> dict:
    out = {}
    for (path, _, name), (_, calls, _, cum, _) in stats.stats.items():
        cls = {"gl.py": "_IdPass", "offscreen.py": "OffscreenRenderer"}.get(Path(path).name)
        for key in (name, f"{cls}.{name}" if cls else None):
            if key in _PROFILED:
                n, t = out.get(key, (0, 0.0))
                out[key] = (n + calls, t + cum)
    return out


def _render_thread_profiler(on: bool):
    """On a worker: start (``on``) or stop a CPU-time cProfile of its render thread; returns the summary."""
    import cProfile
    import pstats

    from facegeo.batch import items

    def run():
        if on:
            items._bench_profile = cProfile.Profile(time.thread_time)
            items._bench_profile.enable()
            return None
        items._bench_profile.disable()
        return _profile_summary(pstats.Stats(items._bench_profile))

    return items.render_thread(run)


def bench_profile_chunks(args, lines):
    """cProfile (CPU time) of the chunk tasks on every worker's render thread, against the same edit in
    process: one long clip, the cluster warmed by a first run, then profiled in a second."""
    import cProfile
    import pstats

    from facegeo.batch import run_batch
    from facegeo.batch.engine import _start_cluster
    from facegeo.batch.items import KINDS, warm_for

    _, long_item = _video_inputs(args)
    opts = {"chunk_frames": args.chunk_frames}
    client, cluster = _start_cluster(args.workers, None, 0, sys.stderr)
    try:
        address = cluster.scheduler_address
        run_batch("edit-video", long_item, _fresh(OUT / "profile_warm"), scheduler=address, options=opts,
                  progress=False)
        client.run(_render_thread_profiler, True)
        run_batch("edit-video", long_item, _fresh(OUT / "profile_cluster"), scheduler=address, options=opts,
                  progress=False)
        per_worker = client.run(_render_thread_profiler, False)
    finally:
        client.close()
        cluster.close()
    kind = KINDS["edit-video"]
    warm_for(kind, {**kind.options, **opts})
    prof = cProfile.Profile(time.thread_time)
    prof.enable()
    run_batch("edit-video", long_item, _fresh(OUT / "profile_serial"), workers=0, options=opts, progress=False)
    prof.disable()
    columns = {**{f"worker {i + 1}": v for i, v in enumerate(per_worker.values())},
               "in process": _profile_summary(pstats.Stats(prof))}
    lines += [f"## cProfile of the chunk tasks (CPU s, calls) of one {args.long_frames}-frame clip: the workers' "
              "render threads (second run on a warmed cluster) and the same edit in process", "",
              "| function | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for key in _PROFILED:
        cells = [f"{c[key][1]:.3f} ({c[key][0]})" if key in c else "-" for c in columns.values()]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    lines.append("")
    print("\n".join(lines[-(len(_PROFILED) + 5):]), file=sys.stderr)


def _small_item(item, out, ctx, options):
    data = Path(item["value"]).read_bytes()
    rng, t0 = np.random.default_rng(len(data)), time.perf_counter()
    while time.perf_counter() - t0 < options["work_ms"] / 1e3:  # CPU work in small numpy calls
        np.linalg.svd(rng.random((64, 64)), compute_uv=False)
    out.write_bytes("out.txt", data[::-1])
    return {"n": len(data)}


def bench_scaling(args, lines):
    from facegeo.batch import run_batch
    from facegeo.batch.items import ItemKind

    kind = ItemKind("small", fields=("value",), required=("value",), files=("value",), run=_small_item,
                    options={"work_ms": 20.0})
    vdir = OUT / "inputs" / "values"
    vdir.mkdir(parents=True, exist_ok=True)
    n_max = max(args.sizes)
    for i in range(n_max):
        p = vdir / f"v{i:05d}.txt"
        if not p.exists():
            p.write_text(f"value {i}\n")
    lines += ["## Scaling: small items (one file in, one out) serial vs LocalCluster "
              f"{args.workers} workers", "",
              "| work per item | items | items per task | serial s | serial ms/item | cluster start-up s | "
              "cluster s (compute) | cluster ms/item | overhead ms/task | speed-up (compute) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for work in (20.0, 0.0):
        for n in args.sizes:
            items = [{"value": str(vdir / f"v{i:05d}.txt")} for i in range(n)]
            opts = {"work_ms": work}
            s = run_batch(kind, items, _fresh(OUT / "scaling_serial"), workers=0, options=opts, progress=False)
            for chunk in sorted({1, max(1, n // (8 * args.workers))}):
                c = run_batch(kind, items, _fresh(OUT / "scaling_cluster"), workers=args.workers, options=opts,
                              chunk=chunk, progress=False)
                after = c.compute_seconds
                tasks = -(-n // chunk)
                overhead = (after - s.compute_seconds / args.workers) / tasks
                lines.append(f"| {work:.0f} ms | {n} | {chunk} | {s.compute_seconds:.2f} | "
                             f"{s.compute_seconds / n * 1e3:.1f} | {c.startup_seconds:.2f} | {after:.2f} | "
                             f"{after / n * 1e3:.1f} | {overhead * 1e3:.1f} | {s.compute_seconds / after:.2f}x |")
                print(lines[-1], file=sys.stderr)
    lines.append("")


def _cpu_probe(items, folder):
    """CPU seconds and minor page faults per transfer item in this process (after one warm-up)."""
    import resource

    from facegeo.batch.items import KINDS, Outputs, context_for

    kind = KINDS["transfer"]
    opts = dict(kind.options)
    ctx, _ = context_for(kind, opts)
    kind.run(items[0], Outputs(Path(folder) / "warm"), ctx, opts)
    r0, c0 = resource.getrusage(resource.RUSAGE_SELF), time.process_time()
    for i, it in enumerate(items):
        kind.run(it, Outputs(Path(folder) / str(i)), ctx, opts)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    return (time.process_time() - c0) / len(items), (r1.ru_minflt - r0.ru_minflt) / len(items)


def bench_worker_env(args, lines):
    """The same transfers in process, in a worker of facegeo's LocalCluster and of Dask's default one."""
    from distributed import Client, LocalCluster

    from facegeo.batch.engine import _start_cluster, _tune_allocator

    items = _inputs(args.rendered, 0)[:4]
    folder = str(_fresh(OUT / "probe"))
    rows = [("in process", _cpu_probe(items, folder))]
    client, cluster = _start_cluster(1, None, 0, sys.stderr)
    try:
        rows.append(("facegeo LocalCluster worker", client.submit(_cpu_probe, items, folder).result()))
    finally:
        client.close()
        cluster.close()
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cl, Client(cl) as c:
        rows.append(("Dask default LocalCluster worker", c.submit(_cpu_probe, items, folder).result()))
        c.run(_tune_allocator)
        rows.append(("the same worker after facegeo's allocator reset",
                     c.submit(_cpu_probe, items, folder).result()))
    lines += ["## CPU per transfer item by where it runs (4 rendered pairs, after a warm-up)", "",
              "| where | CPU ms per item | minor page faults per item |", "|---|---|---|"]
    lines += [f"| {name} | {cpu * 1e3:.0f} | {faults:.0f} |" for name, (cpu, faults) in rows]
    lines.append("")


def main(argv=None) -> int:
    from facegeo.fileio import write_report

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rendered", type=int, default=160)
    ap.add_argument("--video", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--skip-transfer", action="store_true")
    ap.add_argument("--skip-scaling", action="store_true")
    ap.add_argument("--skip-env", action="store_true", help="skip the CPU / page-fault probe of the worker environment")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    ap.add_argument("--video-edit", action="store_true", help="the video mode: batch edit-video serial vs cluster, "
                                                              "and one long edit's frame chunks (only this section)")
    ap.add_argument("--clips", type=int, default=4,
                    help="--video-edit: rendered clips (0 and --franck-frames 0: no batch of edits)")
    ap.add_argument("--clip-frames", type=int, default=32)
    ap.add_argument("--clip-size", type=int, default=144)
    ap.add_argument("--franck-frames", type=int, default=40, help="--video-edit: franck.webm excerpt (0: none)")
    ap.add_argument("--long-frames", type=int, default=96,
                    help="--video-edit: frames of the single long clip (0: none)")
    ap.add_argument("--contention", action="store_true",
                    help="--video-edit: also the CPU of the morph batch in one process alone and in two at once")
    ap.add_argument("--profile-chunks", action="store_true",
                    help="--video-edit: also a cProfile of the chunk tasks on the workers against in process")
    ap.add_argument("--chunk-frames", type=int, default=None,
                    help="--video-edit: frames per chunk task (default: 1 chunk in process, 2 per worker on a cluster)")
    ap.add_argument("--morphs", type=int, default=8, help="--video-edit: morph items (0: none)")
    ap.add_argument("--morph-size", type=int, default=192)
    args = ap.parse_args(argv)
    if args.video_edit:
        args.skip_transfer = args.skip_env = args.skip_scaling = True
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    lines = ["# bench_batch", "", f"load before: `{_load()}`", f"cores: {os.cpu_count()}", ""]
    ok = True
    if not args.skip_transfer:
        ok = bench_transfer(args, lines)
    if not args.skip_env:
        bench_worker_env(args, lines)
    if not args.skip_scaling:
        bench_scaling(args, lines)
    if args.video_edit:
        ok = bench_video_edit(args, lines)
        if args.profile_chunks:
            bench_profile_chunks(args, lines)
        if args.contention:
            bench_contention(args, lines)
    lines.append(f"load after: `{_load()}`")
    write_report(Path("out/benchmarks/bench_batch.md"), "\n".join(lines) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
