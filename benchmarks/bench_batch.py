"""facegeo batch: 200 transfers serial vs a 2-worker Dask LocalCluster (identical results?), and
the engine's scaling curve (time per item, overhead per task at 10 / 100 / 1000 small items).

    .venv/bin/python benchmarks/bench_batch.py [--rendered 160] [--video 40] [--workers 2]
                                               [--sizes 10 100 1000] [--skip-transfer] [--skip-env]
                                               [--skip-scaling]
    .venv/bin/python benchmarks/bench_batch.py --video-edit [--clips 4] [--clip-frames 32] [--clip-size 144]
                                               [--franck-frames 40] [--long-frames 96] [--chunk-frames 8]

(``--video`` is the number of franck.webm frame pairs among the transfers; ``--video-edit`` is the
video mode: it runs only the section below.)

Transfers: ``--rendered`` pairs of unseen synthetic identities at 512 px (renderer landmarks +
0.5 px noise, ``facegeo.batch.samples.write_rendered_pairs``) plus ``--video`` pairs of real
frames of ``../shared/data/video/franck.webm`` (360x288, landmarks by the dlib detector inside
each item). Both runs start from empty output folders; each wall time includes its start-up
(the serial run's corpus load, the cluster's start and its workers' corpus loads). The results
of the two runs must agree on every column but the timings and the worker names.

Worker environment: CPU time and minor page faults per transfer in process, in a worker of the
LocalCluster facegeo starts, and in one of Dask's default LocalCluster (whose
MALLOC_TRIM_THRESHOLD_ turns image-sized temporaries into fresh mmaps), before and after the
allocator reset facegeo's workers do on their first item.

Video edits (``--video-edit``): ``--clips`` rendered clips (``facegeo.testing.video_batch.write_rendered_clips``:
unseen identities, ground-truth tracks, edits cycled over magnify / suppress a range / replace)
plus one ``--franck-frames`` excerpt of franck.webm (tracked by dlib inside the item, magnified
1.5x) through ``facegeo batch edit-video`` serially and on the LocalCluster: the result rows must
agree (``frames_sha256``: the edited frames byte for byte, ``video_sha256``: the mp4). Then one
``--long-frames`` rendered clip alone, serial against the cluster, where only the item's frame
chunks (``--chunk-frames`` each, one Dask task each) can run in parallel: item wall time, the
chunk stage's time and their ratios side by side.

Scaling: a ``small`` kind (one input file, ~20 ms of numpy work, one output file) and a
``trivial`` one (no work) at each size, serial and on the cluster with one item per task and with
items / (8 x workers) per task; overhead per task = (cluster compute time - serial compute
time / workers) / tasks, compute = first item started to last
result in (start-up and shut-down apart; the start-up is printed beside). Prints the machine's load (``uptime``)
before and after (and the load average around each transfer run: the kernel shares the CPU
between sessions (autogroup), so on a busy machine a batch's workers share one session's part
and parallel runs gain little), and writes ``out/benchmarks/bench_batch.md``. Inputs are cached in
``out/bench_batch/inputs``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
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
    from facegeo.batch import run_batch, stable_columns

    items = _inputs(args.rendered, args.video)
    runs = {}
    for label, workers in (("serial", 0), (f"LocalCluster {args.workers} workers", args.workers)):
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        res = run_batch("transfer", items, _fresh(OUT / f"transfer_{workers}"), workers=workers,
                        progress=not args.quiet)
        runs[label] = (time.perf_counter() - t0, res, load, os.getloadavg()[0])
    (ts, serial, *_), (tc, cluster, *_) = runs.values()
    same = stable_columns(serial.rows) == stable_columns(cluster.rows)
    n_done = sum(r["status"] == "done" for r in serial.rows)
    fails = sorted({r["error"].split(":")[0] + ": " + r["error"].split(": ", 1)[-1][:60] for r in serial.rows
                    if r["status"] != "done"})
    lines += [f"## {len(items)} transfers ({args.rendered} rendered pairs at 512 px, {args.video} franck.webm "
              "frame pairs)",
              "", "| run | wall s | start-up s | items/s | speed-up | median item wall / CPU ms | "
              "cores the items got (item CPU s / wall s) | load avg (1 min) before / after |",
              "|---|---|---|---|---|---|---|---|"]
    for label, (t, res, l0, l1) in runs.items():
        done = [r for r in res.rows if r["status"] == "done"]
        wall, cpu = (np.median([r[c] for r in done]) * 1e3 for c in ("seconds", "cpu_seconds"))
        cores = sum(r["cpu_seconds"] for r in done) / t
        lines.append(f"| {label} | {t:.1f} | {res.startup_seconds:.1f} | {len(items) / t:.2f} | {ts / t:.2f}x | "
                     f"{wall:.0f} / {cpu:.0f} | {cores:.2f} | {l0:.1f} / {l1:.1f} |")
    lines += ["", f"results identical (every column but timings / workers): **{same}**; {n_done} done, "
                  f"{len(items) - n_done} failed in both runs{': ' + '; '.join(fails) if fails else ''}", ""]
    return same


def _video_inputs(args):
    from facegeo.batch import read_manifest
    from facegeo.batch.samples import write_manifest, write_video_excerpt
    from facegeo.testing.video_batch import write_rendered_clips
    from facegeo.paths import shared_data_dir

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
    ldir = OUT / "inputs" / f"long{args.long_frames}x{args.clip_size}"
    if not (ldir / "manifest.csv").is_file():
        write_rendered_clips(ldir, 1, frames=args.long_frames, size=args.clip_size, seed=1100)
    return items, read_manifest(ldir / "manifest.csv", "edit-video")


def bench_video_edit(args, lines) -> bool:
    """The video mode (module docstring): a batch of edits serial vs cluster, then one long edit."""
    from facegeo.batch import run_batch, stable_columns

    items, long_item = _video_inputs(args)
    opts = {"chunk_frames": args.chunk_frames}
    ok = True
    for title, batch in ((f"{len(items)} video edits ({args.clips} rendered clips of {args.clip_frames} frames at "
                          f"{args.clip_size} px, {'1 franck.webm excerpt of %d frames' % args.franck_frames if args.franck_frames else 'no franck excerpt'})",
                          items),
                         (f"one {args.long_frames}-frame rendered clip at {args.clip_size} px, chunks of "
                          f"{args.chunk_frames} frames as tasks", long_item)):
        runs = {}
        for label, workers in (("serial", 0), (f"LocalCluster {args.workers} workers", args.workers)):
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            res = run_batch("edit-video", batch, _fresh(OUT / f"edit_{len(batch)}_{workers}"), workers=workers,
                            options=opts, progress=not args.quiet)
            runs[label] = (time.perf_counter() - t0, res, load, os.getloadavg()[0])
        (ts, serial, *_), (tc, cluster, *_) = runs.values()
        same = stable_columns(serial.rows) == stable_columns(cluster.rows)
        ok &= same
        chunk_s = {label: sum(r.get("seconds_chunks", 0.0) or 0.0 for r in res.rows) for label, (_, res, *_) in
                   runs.items()}
        item_s = {label: res.compute_seconds for label, (_, res, *_) in runs.items()}
        lines += [f"## {title}", "",
                  "| run | wall s | start-up s | compute s (first item in to last row out) | ratio | "
                  "chunk stage s (sum over items) | ratio | load avg (1 min) before / after |",
                  "|---|---|---|---|---|---|---|---|"]
        s0, c0 = item_s["serial"], chunk_s["serial"]
        for label, (t, res, l0, l1) in runs.items():
            lines.append(f"| {label} | {t:.1f} | {res.startup_seconds:.1f} | {item_s[label]:.1f} | "
                         f"{s0 / max(item_s[label], 1e-9):.2f}x | {chunk_s[label]:.1f} | "
                         f"{c0 / max(chunk_s[label], 1e-9):.2f}x | {l0:.1f} / {l1:.1f} |")
        status = ", ".join(f"{r['status']}" + (f" ({r['error'][:60]})" if r["error"] else "") for r in serial.rows)
        lines += ["", f"results identical (frames_sha256 and video_sha256 of every item included): **{same}**; "
                      f"items: {status}", ""]
        print("\n".join(lines[-(len(runs) + 6):]), file=sys.stderr)
    return ok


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
    ap.add_argument("--clips", type=int, default=4, help="--video-edit: rendered clips")
    ap.add_argument("--clip-frames", type=int, default=32)
    ap.add_argument("--clip-size", type=int, default=144)
    ap.add_argument("--franck-frames", type=int, default=40, help="--video-edit: franck.webm excerpt (0: none)")
    ap.add_argument("--long-frames", type=int, default=96, help="--video-edit: frames of the single long clip")
    ap.add_argument("--chunk-frames", type=int, default=8)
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
    lines.append(f"load after: `{_load()}`")
    write_report(Path("out/benchmarks/bench_batch.md"), "\n".join(lines) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
