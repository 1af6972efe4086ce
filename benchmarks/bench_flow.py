"""Time raster + backward map + warp for a corpus mesh pair on each backend: exact path and GL fast path.

    python benchmarks/bench_flow.py [--sizes 512 1024 360x288] [--repeats 20] [--out out/benchmarks]

Exact path, per run: rasterize the destination and the source mesh, ``backward_map`` with its
visibility test (``method="exact"``, exact visibility: the default), and the warp of an RGB uint8
image (reused output buffer); beside it the same map with ``visibility="plane"`` (the default
before) and ``method="gl"`` as it is now by default (exact visibility on GL rasters).
Exact GL map: ``backward_map(method="gl")`` (the default on GL, :mod:`facegeo.render.glexact`) beside the GL
default before it (``method="exact"`` on the GL backend), wall and CPU ms, and how far the two differ; the
destination cache of :mod:`facegeo.render.glexact` (a second source onto the same destination) is cleared
before each run, so every run maps a fresh destination.
Fast path (GL backends): ``backward_map(method="gl", visibility="plane")`` into reused arrays (two GL draws, see
:func:`facegeo.render.gl_backward_map`) and the same warp. Both paths run alternately in the same loop, medians
over the repeats after two warm-up runs; the harmonic extension to the full image is timed beside
them (3 runs; not part of the target). The fast map's agreement with the exact one is checked on
the benchmark pair. A size is ``N`` (N x N) or ``WxH`` (e.g. ``360x288``, the video frames). EGL and the numpy reference run in this process, OSMesa in a subprocess
(PyOpenGL fixes its platform per process). Targets: <= 25 ms at 512 and <= 60 ms at 1024 on the
faster GL backend. Writes ``bench_flow.md`` and ``bench_flow.json`` to ``--out``, with the load
average (``os.getloadavg``) before and after: timings on a shared machine move with its load.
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
TARGETS_MS = {"512": 25.0, "1024": 60.0}
STAGES = ("raster_dst", "raster_src", "map", "warp", "total", "gl_map", "gl_warp", "gl_total", "map_plane",
          "gl_exact", "gl_exact_cpu", "gl_exact_old", "gl_exact_old_cpu")


def _worker(backend: str, sizes, repeats: int) -> dict:
    from facegeo.corpus import Corpus
    from facegeo.flow import OUTSIDE, backward_map, common_cameras, extend_map
    from facegeo.imageops import warp
    from facegeo.render import glexact, rasterize

    corpus = Corpus.load()
    ident = corpus.identities[0]
    va, vb = corpus.vertices(ident, "neutral"), corpus.vertices(ident, "smile")
    faces = corpus.faces
    fast = backend != "reference"
    out = {"backend": backend, "triangles": int(len(faces)), "vertices": int(len(va)),
           "pair": f"{ident} neutral -> smile, yaw 10 -> -5 deg", "sizes": {}}
    for label in sizes:
        size = _shape(label)
        cam_a, cam_b = common_cameras(va, vb, size, (np.deg2rad(10), 0.0, 0.0), (np.deg2rad(-5), 0.0, 0.0))
        pa, pb = cam_a.project(va), cam_b.project(vb)
        img = np.random.default_rng(0).integers(0, 256, (*size, 3), dtype=np.uint8)
        buf, buf_gl = np.empty_like(img), np.empty_like(img)
        maps = (np.empty((*size, 2), np.float32), np.empty(size, bool))
        times = {k: [] for k in STAGES + ("extend",)}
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
            m_plane, v_plane = backward_map(pa, pb, faces, size, dst_raster=rb, src_raster=ra, visibility="plane")
            t5 = time.perf_counter()
            row = [t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0]
            extra = [t5 - t4]
            if fast:
                g0 = time.perf_counter()
                mg, vg = backward_map(pa, pb, faces, size, backend=backend, method="gl", out=maps, visibility="plane")
                g1 = time.perf_counter()
                warp(img, mg, out=buf_gl)
                glexact._last_destination.clear()   # a fresh destination each run (as in a video edit)
                g2, c2 = time.perf_counter(), time.process_time()
                me, ve = backward_map(pa, pb, faces, size, backend=backend, method="gl")
                g3, c3 = time.perf_counter(), time.process_time()
                # the GL default before: GL ids + CPU edge fix-up of the destination, GL source ids,
                # numpy map and visible_exact (what method="exact" does on a GL backend)
                mo, vo = backward_map(pa, pb, faces, size, backend=backend, method="exact")
                g4, c4 = time.perf_counter(), time.process_time()
                row += [g1 - g0, g2 - g1, g2 - g0]
                extra += [g3 - g2, c3 - c2, g4 - g3, c4 - c3]
            else:
                row += [None] * 3
            row += extra
            if it < 3:  # the extension is slow and not part of the target: a few runs
                t5 = time.perf_counter()
                extend_map(m, valid)
                times["extend"].append((time.perf_counter() - t5) * 1e3)
            if it >= 2:
                for k, dt in zip(STAGES, row):
                    if dt is not None:
                        times[k].append(dt * 1e3)
        res = {k: float(np.median(v)) for k, v in times.items() if v}
        res["repeats"] = repeats
        res["valid_px"] = int(valid.sum())
        if fast:
            # the exact GL map (shader-flagged pixels re-decided on the CPU) against the GL default before
            cov_e, cov_o = (me != OUTSIDE).all(-1), (mo != OUTSIDE).all(-1)
            res["exact_new_old_valid_differ"] = int((ve != vo).sum())
            res["exact_new_old_covered_differ"] = int((cov_e != cov_o).sum())
            res["exact_new_old_map_max_diff"] = float(np.abs(me - mo)[ve & vo].max(initial=0.0))
            # the two GL draws against the numpy map with the same (plane) visibility test
            covered = (m_plane != OUTSIDE).all(-1) | (mg != OUTSIDE).all(-1)
            both = v_plane & vg
            res["gl_valid_agree"] = float((v_plane == vg)[covered].mean())
            res["gl_map_max_diff"] = float(np.abs(mg - m_plane)[both].max(initial=0.0))
            res["gl_map_p999_diff"] = float(np.quantile(np.abs(mg - m_plane)[both].max(-1), 0.999)) if both.any() else 0.0
            res["gl_warp_max_diff"] = int(np.abs(buf_gl.astype(int) - buf)[both].max(initial=0))
        out["sizes"][str(label)] = res
    return out


def _shape(label) -> tuple[int, int]:
    """``(H, W)`` of a size label: ``"512"`` -> (512, 512), ``"360x288"`` (W x H) -> (288, 360)."""
    text = str(label).lower()
    if "x" in text:
        w, h = (int(v) for v in text.split("x"))
        return h, w
    return int(text), int(text)


def _run_backend(backend: str, sizes, repeats: int) -> dict:
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if backend == "reference" or (backend == "egl" and platform in ("", "egl")):
        try:  # in this process
            return _worker(backend, sizes, repeats)
        except Exception as exc:  # noqa: BLE001  (reported in the table)
            return {"backend": backend, "error": f"{type(exc).__name__}: {exc}"}
    env = dict(os.environ, FACEGEO_GL_BACKEND=backend)
    env["PYOPENGL_PLATFORM"] = backend
    cmd = [sys.executable, __file__, "--worker", backend, "--repeats", str(repeats), "--sizes", *map(str, sizes)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    if res.returncode != 0:
        return {"backend": backend, "error": (res.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(res.stdout.strip().splitlines()[-1])


def _table(results, sizes, load) -> str:
    ok = [r for r in results if "error" not in r]
    ref = next((r for r in ok if r["backend"] == "reference"), None)
    gl = [r for r in ok if r["backend"] != "reference"]
    lines = ["# bench_flow: raster (dst + src) + backward map + warp, median ms", ""]
    if ok:
        lines.append(f"Mesh pair: {ok[0]['pair']}; {ok[0]['vertices']} vertices, {ok[0]['triangles']} triangles; "
                     f"median of {ok[0]['sizes'][str(sizes[0])]['repeats']} runs after 2 warm-up runs.")
    lines.append(f"Load average (1, 5, 15 min) before: {load[0]}, after: {load[1]} on {os.cpu_count()} cores.")
    lines += ["", "Exact path: two rasters + numpy map with exact visibility (the default). Fast path: "
              "`backward_map(method=\"gl\", visibility=\"plane\")` (two GL draws).", "",
              "| size | backend | raster dst | raster src | map | warp | **exact total** | vs reference | "
              "GL map | GL warp | **fast total** | exact / fast | target (fast) | extension (extra) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for size in sizes:
        for r in ok:
            t = r["sizes"][str(size)]
            ratio = "" if ref is None else f"{ref['sizes'][str(size)]['total'] / t['total']:.2f}x faster"
            target = TARGETS_MS.get(size)
            if "gl_total" in t:
                fast = (f"{t['gl_map']:.1f} | {t['gl_warp']:.1f} | **{t['gl_total']:.1f}** | "
                        f"{t['total'] / t['gl_total']:.1f}x | ")
                fast += "" if target is None else f"{target:.0f} ms: {'met' if t['gl_total'] <= target else 'missed'}"
            else:
                fast = " | | | | "
            lines.append(f"| {size} | {r['backend']} | {t['raster_dst']:.1f} | {t['raster_src']:.1f} | "
                         f"{t['map']:.1f} | {t['warp']:.1f} | **{t['total']:.1f}** | {ratio} | {fast} | "
                         f"{t['extend']:.0f} |")
        if gl:
            best = min(gl, key=lambda r: r["sizes"][str(size)]["gl_total"])
            total = best["sizes"][str(size)]["gl_total"]
            lines.append(f"| {size} | faster GL: {best['backend']} | | | | | | | | | **{total:.1f}** | | | |")
    lines += ["", "backward_map alone (rasters given), visibility test before (plane: the nearest source pixel's "
              "triangle + 1 px) and after (exact, the default); GL: `method=\"gl\"` before (two draws, plane) and "
              "after (the default: exact visibility on GL rasters, rasterizing included):", "",
              "| size | backend | map, plane (before) | map, exact (after) | **exact / plane** | GL before | GL after | "
              "GL after / before |", "|---|---|---|---|---|---|---|---|"]
    for size in sizes:
        for r in ok:
            t = r["sizes"][str(size)]
            glcols = (f"{t['gl_map']:.1f} | {t['gl_exact']:.1f} | {t['gl_exact'] / t['gl_map']:.2f}x"
                      if "gl_exact" in t else " | | ")
            lines.append(f"| {size} | {r['backend']} | {t['map_plane']:.1f} | {t['map']:.1f} | "
                         f"**{t['map'] / t['map_plane']:.2f}x** | {glcols} |")
    if gl:
        lines += ["", "Exact GL map (`backward_map(method=\"gl\")`, the default on GL: shaders flag the pixels the CPU "
                  "must re-decide, :mod:`facegeo.render.glexact`) against the GL default before (GL ids + CPU edge "
                  "fix-up over the raster, GL source ids, numpy map and visible_exact; `method=\"exact\"` on the GL "
                  "backend), rasterizing included; wall and CPU ms (this process, all threads), median:", "",
                  "| size | backend | before wall | before CPU | **after wall** | **after CPU** | CPU after / before | "
                  "valid px differ | covered px differ | max map diff, both valid (px) |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for size in sizes:
            for r in gl:
                t = r["sizes"][str(size)]
                lines.append(f"| {size} | {r['backend']} | {t['gl_exact_old']:.1f} | {t['gl_exact_old_cpu']:.1f} | "
                             f"**{t['gl_exact']:.1f}** | **{t['gl_exact_cpu']:.1f}** | "
                             f"{t['gl_exact_cpu'] / t['gl_exact_old_cpu']:.2f}x | {t['exact_new_old_valid_differ']} | "
                             f"{t['exact_new_old_covered_differ']} | {t['exact_new_old_map_max_diff']:.1e} |")
        lines += ["", "Fast map (two GL draws) vs the numpy map with the same plane visibility test, on the benchmark "
                  "pair (same backend):", "",
                  "| size | backend | same validity (covered px) | max map diff, both valid (px) | "
                  "99.9th pct (px) | max warp diff (uint8) |", "|---|---|---|---|---|---|"]
        for size in sizes:
            for r in gl:
                t = r["sizes"][str(size)]
                lines.append(f"| {size} | {r['backend']} | {100 * t['gl_valid_agree']:.3f} % | "
                             f"{t['gl_map_max_diff']:.1e} | {t['gl_map_p999_diff']:.1e} | {t['gl_warp_max_diff']} |")
    for r in results:
        if "error" in r:
            lines.append(f"\n{r['backend']}: not run ({r['error']})")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["512", "1024"], help="N (square) or WxH, e.g. 360x288")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "out" / "benchmarks")
    ap.add_argument("--worker", choices=BACKENDS, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(args.worker, args.sizes, args.repeats)))
        return 0
    before = tuple(round(x, 2) for x in os.getloadavg())
    # OSMesa first (subprocess), so that this process's EGL context does not run beside it
    order = sorted(args.backends, key=lambda b: b != "osmesa")
    results = {b: _run_backend(b, args.sizes, args.repeats) for b in order}
    results = [results[b] for b in args.backends]
    load = (before, tuple(round(x, 2) for x in os.getloadavg()))
    text = _table(results, args.sizes, load)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_flow.md").write_text(text)
    (args.out / "bench_flow.json").write_text(json.dumps({"load": load, "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
