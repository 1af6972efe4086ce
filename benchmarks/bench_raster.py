"""Time one raster (triangle id, barycentrics, depth) per backend, side by side.

    python benchmarks/bench_raster.py [--sizes 512 1024] [--repeats 15] [--out out/benchmarks]

Mesh: the first corpus identity (neutral, yaw 20 deg) or, without a corpus, a ~13k-triangle
noisy hemisphere. Each backend runs in its own subprocess (PyOpenGL fixes its platform per
process): egl, osmesa and the numpy reference. ``raster`` is a full :func:`facegeo.render.rasterize`
call (GL id pass + exact barycentrics/depth + exact edge refinement), ``fast`` the same with
``exact_edges=False``; ``id pass`` is the bare GL triangle-id render and decode (target <= 12 ms
at 512 on EGL). Wall-clock times: on a shared machine, note its load. Medians over the repeats after one
warm-up call; ratios are relative to the reference. Writes ``bench_raster.md`` and
``bench_raster.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

BACKENDS = ("egl", "osmesa", "reference")


def _mesh():
    try:
        from facegeo.corpus import Corpus

        c = Corpus.load()
        ident = c.identities[0]
        return f"corpus {ident} neutral", c.vertices(ident, "neutral"), c.faces
    except Exception:
        import trimesh

        m = trimesh.creation.icosphere(subdivisions=5)
        f = np.asarray(m.faces, np.int64)
        f = f[m.vertices[f].mean(1)[:, 2] > -0.3]
        rng = np.random.default_rng(0)
        v = m.vertices * 80.0 * (1 + 0.02 * rng.standard_normal((len(m.vertices), 1)))
        return "noisy hemisphere", v, f


def main(argv=None) -> int:
    from facegeo.camera import framing_camera
    from facegeo.errors import BackendError
    from facegeo.render import rasterize
    from facegeo.testing.gl import rasterize_isolated

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[512, 1024])
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--out", type=Path, default=Path("out/benchmarks"))
    args = p.parse_args(argv)

    name, v, f = _mesh()
    jobs = []
    for size in args.sizes:
        cam = framing_camera(v, size, yaw=np.radians(20))
        jobs.append((cam.project(v), f, size))
    results = {}
    for backend in BACKENDS:
        try:
            results[backend] = rasterize_isolated(jobs, backend, repeats=args.repeats, timeout=1200)
        except BackendError as exc:
            print(f"{backend}: unavailable ({str(exc).splitlines()[-1][:200]})")
    rows, table = [], []
    for k, (vi, _, size) in enumerate(jobs):
        ref_ms = np.median(results["reference"][k]["raster_s"]) * 1e3 if "reference" in results else None
        ref_ids = rasterize(vi, f, size, backend="reference").triangle
        for backend, res in results.items():
            r = res[k]
            ms = float(np.median(r["raster_s"]) * 1e3)
            ids_ms = float(np.median(r["ids_s"]) * 1e3) if len(r["ids_s"]) else None
            fast_ms = float(np.median(r["fast_s"]) * 1e3) if len(r["fast_s"]) else None
            covered = (r["triangle"] >= 0) | (ref_ids >= 0)
            agree = float((r["triangle"] == ref_ids)[covered].mean())
            row = {"size": size, "backend": backend, "raster_ms": ms, "fast_raster_ms": fast_ms, "id_pass_ms": ids_ms,
                   "vs_reference": (ref_ms / ms) if ref_ms else None, "ids_agree_with_reference": agree}
            rows.append(row)
            fmt = lambda x: "-" if x is None else f"{x:.1f}"  # noqa: E731
            table.append(f"| {size} | {backend} | {ms:.1f} | {fmt(fast_ms)} | {fmt(ids_ms)} | "
                         f"{'-' if ref_ms is None else f'{ref_ms / ms:.1f}x'} | {agree * 100:.3f} % |")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    header = [f"# Raster backends: {name}, {len(f)} triangles, yaw 20 deg, median of {args.repeats} "
              f"(load average {load:.1f} on {os.cpu_count()} CPUs)", "",
              "| size | backend | raster ms | fast raster ms | id pass ms | speed-up vs reference | ids = reference |",
              "| ---: | --- | ---: | ---: | ---: | ---: | ---: |"]
    text = "\n".join(header + table) + "\n"
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_raster.md").write_text(text)
    (args.out / "bench_raster.json").write_text(json.dumps({"mesh": name, "triangles": int(len(f)),
                                                            "repeats": args.repeats, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
