"""Time raster + backward map + warp for a corpus mesh pair on each raster backend, side by side.

    python benchmarks/bench_flow.py [--sizes 512 1024] [--repeats 15] [--out out/benchmarks]

Each backend runs in its own subprocess (PyOpenGL fixes its platform per process). Stages per
run: rasterize the destination and the source mesh, the backward map with its visibility test,
and the warp of an RGB uint8 image (reused output buffer); the harmonic extension to the full
image is timed beside them (3 runs; not part of the pipeline target). Medians over the repeats, after
two warm-up runs. Targets: <= 25 ms at 512 and <= 60 ms at 1024 on the faster GL backend.
Writes ``bench_flow.md`` and ``bench_flow.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

BACKENDS = ("egl", "osmesa", "reference")
TARGETS_MS = {512: 25.0, 1024: 60.0}
STAGES = ("raster_dst", "raster_src", "map", "warp")


def _worker(backend: str, sizes, repeats: int) -> dict:
    from facegeo.corpus import Corpus
    from facegeo.flow import backward_map, common_cameras, extend_map
    from facegeo.imageops import warp
    from facegeo.render import rasterize

    corpus = Corpus.load()
    ident = corpus.identities[0]
    va, vb = corpus.vertices(ident, "neutral"), corpus.vertices(ident, "smile")
    faces = corpus.faces
    out = {"backend": backend, "triangles": int(len(faces)), "vertices": int(len(va)),
           "pair": f"{ident} neutral -> smile, yaw 10 -> -5 deg", "sizes": {}}
    for size in sizes:
        cam_a, cam_b = common_cameras(va, vb, size, (np.deg2rad(10), 0.0, 0.0), (np.deg2rad(-5), 0.0, 0.0))
        pa, pb = cam_a.project(va), cam_b.project(vb)
        img = np.random.default_rng(0).integers(0, 256, (size, size, 3), dtype=np.uint8)
        buf = np.empty_like(img)
        times = {k: [] for k in STAGES + ("total", "extend")}
        for it in range(repeats + 2):
            t0 = time.perf_counter()
            rb = rasterize(pb, faces, size, backend=backend)
            t1 = time.perf_counter()
            ra = rasterize(pa, faces, size, backend=backend)
            t2 = time.perf_counter()
            m, valid = backward_map(pa, pb, faces, size, dst_raster=rb, src_raster=ra)
            t3 = time.perf_counter()
            warp(img, m, out=buf)
            t4 = time.perf_counter()
            if it < 3:  # the extension is slow and not part of the target: a few runs
                extend_map(m, valid)
                times["extend"].append((time.perf_counter() - t4) * 1e3)
            if it >= 2:
                for k, dt in zip(STAGES + ("total",), (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0)):
                    times[k].append(dt * 1e3)
        out["sizes"][str(size)] = {k: float(np.median(v)) for k, v in times.items()}
        out["sizes"][str(size)]["valid_px"] = int(valid.sum())
    return out


def _run_backend(backend: str, sizes, repeats: int) -> dict:
    env = dict(os.environ, FACEGEO_GL_BACKEND=backend)
    if backend != "reference":
        env["PYOPENGL_PLATFORM"] = backend
    cmd = [sys.executable, __file__, "--worker", backend, "--repeats", str(repeats), "--sizes", *map(str, sizes)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    if res.returncode != 0:
        return {"backend": backend, "error": (res.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(res.stdout.strip().splitlines()[-1])


def _table(results, sizes) -> str:
    ok = [r for r in results if "error" not in r]
    ref = next((r for r in ok if r["backend"] == "reference"), None)
    gl = [r for r in ok if r["backend"] != "reference"]
    lines = ["# bench_flow: raster (dst + src) + backward map + warp, median ms", ""]
    if ok:
        lines.append(f"Mesh pair: {ok[0]['pair']}; {ok[0]['vertices']} vertices, {ok[0]['triangles']} triangles.")
        lines.append("")
    lines += ["| size | backend | raster dst | raster src | map | warp | **total** | vs reference | target | "
              "extension (extra) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for size in sizes:
        for r in ok:
            t = r["sizes"][str(size)]
            ratio = "" if ref is None else f"{ref['sizes'][str(size)]['total'] / t['total']:.2f}x faster"
            target = TARGETS_MS.get(size)
            tgt = "" if target is None or r["backend"] == "reference" else (
                f"{target:.0f} ms: {'met' if t['total'] <= target else 'missed'}")
            lines.append(f"| {size} | {r['backend']} | {t['raster_dst']:.1f} | {t['raster_src']:.1f} | "
                         f"{t['map']:.1f} | "
                         f"{t['warp']:.1f} | **{t['total']:.1f}** | {ratio} | {tgt} | {t['extend']:.0f} |")
        if gl:
            best = min(gl, key=lambda r: r["sizes"][str(size)]["total"])
            total = best["sizes"][str(size)]["total"]
            lines.append(f"| {size} | faster GL: {best['backend']} | | | | | **{total:.1f}** | | | |")
    for r in results:
        if "error" in r:
            lines.append(f"\n{r['backend']}: not run ({r['error']})")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[512, 1024])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "out" / "benchmarks")
    ap.add_argument("--worker", choices=BACKENDS, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(args.worker, args.sizes, args.repeats)))
        return 0
    results = [_run_backend(b, args.sizes, args.repeats) for b in args.backends]
    text = _table(results, args.sizes)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_flow.md").write_text(text)
    (args.out / "bench_flow.json").write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
