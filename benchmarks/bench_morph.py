"""Time of a 3D-aware morph, 8 intermediate frames at 512x512 with appearance optimization, detection excluded
(goal 2 s), beside the Delaunay mesh-morph baseline in the same run.

    .venv/bin/python benchmarks/bench_morph.py [--size 512] [--n 8] [--repeats 5]
    .venv/bin/python benchmarks/bench_morph.py --tune    # the measurements behind two constants

Scene: :func:`facegeo.testing.morph_scenes.make_morph_scene` (seed 1000: an identity no model was
built from, two expressions, yaws 5-30 deg apart, shaded on a textured background; albedo on the
reference rasterizer without GL); landmarks are the renderer's ground truth. Each repeat runs
:func:`facegeo.apps.morph.morph` (``method="3d"``, ``appearance="full"``, sweeps until converged)
and :func:`facegeo.imageops.morph2d.mesh_morph` on the same pair. Prints the median total of
each, the ratio, the median of every 3d stage, the sweeps run and their changes, and the load
average and the process's CPU seconds (the machine is shared: compare the ratio and the CPU
seconds, not the wall clock, between runs); writes
``out/benchmarks/bench_morph.md``.

``--tune``: the measurements behind the constants of the alignment (``ALIGN_SMOOTH``,
``GATE_MARGIN``, ``ALIGN_TIME_SIGMA``, ``ALIGN_PRESET``, ``ALIGN_RESOLUTION``), the end corrections
(``ENDS_*``), the eye refinement (``FEATURE_*``), the maps' visibility test (``MAP_VISIBILITY``),
the agreement test (``AGREEMENT_GROW``, ``AGREEMENT_CHROMA``), the mouth's end correction (``ENDS_MOUTH_OPENING``), ``SWITCH_WIDTH`` and ``FRONTALITY_FLOOR`` of
:mod:`facegeo.apps.morph` on
validation scenes of :mod:`facegeo.testing.morph_scenes` (:data:`TUNE_SEEDS`, or ``--seeds``;
512 px, n=8, shaded, 1 px landmark noise; the test seeds of ``benchmarks/eval_morph.py`` are
1000-1007 and are refused): face PSNR / SSIM, image PSNR and flicker (means over the scenes) of
``appearance="none"``, ``"temporal"`` and ``"full"`` at the defaults and with one constant changed
(:data:`TUNE_RUNS`, or the rows ``--runs``), then face PSNR per scene beside the optical-flow
morph; one fit per scene for all runs; writes ``out/benchmarks/bench_morph_tune.md``. About 5 min
per scene for all rows at a load of 15 on 2 cores::

    python benchmarks/bench_morph.py --tune --runs 0,2,8,10,12,13 --seeds 2000,2001,2003,2025,2079,2199
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    from facegeo.apps.morph import interpolate_times, morph
    from facegeo.corpus import Corpus
    from facegeo.fileio import write_report
    from facegeo.imageops.morph2d import mesh_morph
    from facegeo.render import active_backend
    from facegeo.testing.morph_scenes import make_morph_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--n", type=int, default=8, help="intermediate frames")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--tune", action="store_true", help="the constants' measurements instead (see above)")
    ap.add_argument("--runs", default=None,
                    help="--tune: indices into TUNE_RUNS to run, comma-separated (default: all)")
    ap.add_argument("--seeds", default=",".join(map(str, TUNE_SEEDS)),
                    help="--tune: validation seeds, comma-separated (never the test seeds 1000-1007)")
    args = ap.parse_args(argv)
    if args.tune:
        seeds = tuple(int(x) for x in args.seeds.split(","))
        if any(1000 <= x <= 1007 for x in seeds):
            ap.error("--seeds: 1000-1007 are the test seeds of benchmarks/eval_morph.py")
        runs = None if args.runs is None else tuple(int(x) for x in args.runs.split(","))
        return tune(args.out or Path("out/benchmarks/bench_morph_tune.md"), seeds, runs=runs)
    args.out = args.out or Path("out/benchmarks/bench_morph.md")
    c = Corpus.load()
    models = c.expression_models()
    from facegeo.errors import BackendError

    try:
        sc = make_morph_scene(1000, args.size, faces=c.faces, definition=c.landmarks, shading="shaded")
    except BackendError:   # no GL: albedo on the reference rasterizer
        sc = make_morph_scene(1000, args.size, faces=c.faces, definition=c.landmarks, shading="albedo",
                              backend="reference")
    (a, b), (la, lb) = sc.images, sc.landmarks
    times = interpolate_times(args.n)
    run3d = lambda: morph(a, b, la, lb, n=args.n, models=models, faces=c.faces, definition=c.landmarks)
    run3d()   # warm-up: GL context, caches
    mesh_morph(a, b, la, lb, times)
    totals, meshes, cpus, stages, sweeps = [], [], [], {}, None
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = run3d()
        totals.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        t0, c0 = time.perf_counter(), time.process_time()
        mesh_morph(a, b, la, lb, times)
        meshes.append(time.perf_counter() - t0)
        cpus.append(-(time.process_time() - c0))
        for k, v in res.seconds.items():
            stages.setdefault(k, []).append(v)
        sweeps = res.sweep_changes
    # one more run with the stage clock on CPU time (this process's threads; GL on llvmpipe included)
    import types

    import facegeo.apps.morph as morph_module

    morph_module.time = types.SimpleNamespace(perf_counter=time.process_time)
    try:
        cpu_stages = run3d().seconds
    finally:
        morph_module.time = time
    total, mesh = statistics.median(totals), statistics.median(meshes)
    cpu3d = statistics.median([c for c in cpus if c >= 0])
    cpu_mesh = statistics.median([-c for c in cpus if c < 0])
    lines = [f"# Morph, {args.n} intermediate frames at {args.size}x{args.size}, median of {args.repeats} "
             f"(GL backend {active_backend()}, load average {os.getloadavg()[0]:.2f})", "",
             "| 3d stage | wall ms (median) | CPU ms (one run) |", "|---|---|---|"]
    lines += [f"| {k} | {1000 * statistics.median(v):.0f} | {1000 * cpu_stages.get(k, 0):.0f} |"
              for k, v in stages.items()]
    lines += [f"| **3d total** | **{1000 * total:.0f}** | **{1000 * sum(cpu_stages.values()):.0f}** |", "",
              f"mesh morph (Delaunay on 68 landmarks + border points): {1000 * mesh:.0f} ms; "
              f"3d / mesh = {total / mesh:.1f}", "",
              f"CPU seconds of this process (all its threads; on a shared machine closer to the time alone "
              f"than the wall clock): 3d {cpu3d:.2f} s, mesh {cpu_mesh:.2f} s", "",
              f"appearance sweeps: {len(sweeps)}, mean change per sweep (grey levels): "
              + ", ".join(f"{x:.3f}" for x in sweeps), "",
              f"goal 2000 ms: wall clock {'met' if total <= 2.0 else 'missed'} ({total / 2.0:.2f} x the goal), "
              f"CPU time {'met' if cpu3d <= 2.0 else 'missed'} ({cpu3d / 2.0:.2f} x the goal)"]
    write_report(args.out, "\n".join(lines) + "\n")
    return 0


TUNE_RUNS = (
    ("none", {}), ("temporal", {}), ("full", {}),
    ("full", {"ALIGN_SMOOTH": 0.015}), ("full", {"GATE_MARGIN": 0.25}), ("full", {"ALIGN_TIME_SIGMA": 0.1}),
    ("full", {"SWITCH_WIDTH": 0.35}), ("full", {"FRONTALITY_FLOOR": 0.25}),
    ("full", {"ENDS_SMOOTH": 0.0}), ("full", {"ENDS_GATE": False}), ("full", {"ENDS_GATE_MARGIN": 0.5}),
    ("full", {"ENDS_CONTRAST": True}), ("full", {"AGREEMENT_GROW": 0}), ("full", {"SWITCH_WIDTH": 0.2}),
    ("full", {"ALIGN_PRESET": "fast"}), ("full", {"ALIGN_RESOLUTION": 128}), ("full", {"MAP_VISIBILITY": "exact"}),
    ("full", {"FEATURE_SMOOTH": 0.0}), ("full", {"FEATURE_GATE": True}), ("full", {"FEATURE_SMOOTH": 0.15}),
    ("full", {"FEATURE_PASSES": 2}), ("full", {"FEATURE_BOX": 0.04}), ("full", {"AGREEMENT_CHROMA": 0.0}),
    ("full", {"ENDS_MOUTH_OPENING": 1.0}),
)
"""``--tune``: (appearance, constants of :mod:`facegeo.apps.morph` changed from their defaults)."""

TUNE_SEEDS = (2000, 2001, 2002, 2003, 2004, 2005, 2025, 2072, 2079, 2199)
"""``--tune``'s validation seeds: 2000-2005, and four with a small pose change (yaws 5-7 deg apart:
2025, 2072, 2079, 2199; two of them neutral -> anger like test scene 1007), the kind of scene where
the flow morph came closest."""


def tune(out: Path, seeds=TUNE_SEEDS, size: int = 512, n: int = 8, runs=None) -> int:
    """Write the ``--tune`` table (module docstring) to ``out``: validation seeds only (the test
    seeds of ``benchmarks/eval_morph.py`` are 1000-1007); ``runs``: indices into :data:`TUNE_RUNS`
    (default all)."""
    chosen = [TUNE_RUNS[k] for k in (range(len(TUNE_RUNS)) if runs is None else runs)]
    import numpy as np

    import facegeo.apps.morph as morph_module
    from facegeo.corpus import Corpus
    from facegeo.fileio import write_report
    from facegeo.testing.morph_scenes import _step_residuals, make_morph_scene, score_morph, truth_frames

    c = Corpus.load()
    models = c.expression_models()
    from facegeo.imageops.morph2d import flow_morph

    scores = {k: [] for k in range(len(chosen))}
    flow_scores = []
    for seed in seeds:
        sc = make_morph_scene(seed, size, faces=c.faces, definition=c.landmarks, noise=1.0, shading="shaded")
        truth = truth_frames(sc, morph_module.interpolate_times(n))
        base = _step_residuals(truth.frames, truth)
        flow_scores.append(score_morph(flow_morph(*sc.images, *sc.landmarks, truth.times), truth,
                                       truth_residuals=base)["psnr_mean"])
        fits = morph_module._fits(*sc.landmarks, models, c.landmarks, True, "corpus")
        fitted = morph_module._fits
        morph_module._fits = lambda *args, **kw: fits   # one fit per scene for every run
        try:
            for k, (appearance, changed) in enumerate(chosen):
                saved = {name: getattr(morph_module, name) for name in changed}
                for name, value in changed.items():
                    setattr(morph_module, name, value)
                try:
                    res = morph_module.morph(*sc.images, *sc.landmarks, n=n, models=models, faces=c.faces,
                                             definition=c.landmarks, appearance=appearance)
                finally:
                    for name, value in saved.items():
                        setattr(morph_module, name, value)
                s = score_morph(res.frames, truth, truth_residuals=base)
                scores[k].append((s["psnr_mean"], s["ssim_mean"], s["psnr_image"], s["flicker"],
                                  len(res.sweep_changes)))
        finally:
            morph_module._fits = fitted
        print(f"tune: scene {seed} done", file=sys.stderr, flush=True)
    lines = [f"# 3d morph constants on validation scenes ({', '.join(map(str, seeds))}; {size} px, n={n}, "
             "shaded, 1 px landmark noise; means over the scenes)", "",
             "| appearance | changed | face PSNR (dB) | face SSIM | image PSNR (dB) | flicker | sweeps run |",
             "|---|---|---|---|---|---|---|"]
    for k, (appearance, changed) in enumerate(chosen):
        m = np.mean(scores[k], axis=0)
        what = ", ".join(f"{name} = {_value(value)}" for name, value in changed.items()) or "defaults"
        lines.append(f"| {appearance} | {what} | {m[0]:.2f} | {m[1]:.4f} | {m[2]:.2f} | {m[3]:.3f} | {m[4]:.1f} |")
    names = [f"{appearance}" + "".join(f", {name} = {_value(value)}" for name, value in changed.items())
             for appearance, changed in chosen]
    lines += ["", "Face PSNR (dB) per scene, beside the optical-flow morph (the best 2D baseline); `<` marks a run "
              "at or below the flow morph.", "",
              "| seed | flow morph | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for j, seed in enumerate(seeds):
        cells = [f"{scores[k][j][0]:.2f}" + (" <" if scores[k][j][0] <= flow_scores[j] else "")
                 for k in range(len(chosen))]
        lines.append(f"| {seed} | {flow_scores[j]:.2f} | " + " | ".join(cells) + " |")
    write_report(out, "\n".join(lines) + "\n")
    return 0


def _value(value) -> str:
    """A changed constant as written in the tables (numbers in ``g`` format)."""
    return str(value) if isinstance(value, (str, bool)) else f"{value:g}"


if __name__ == "__main__":
    sys.exit(main())
