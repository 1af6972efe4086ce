"""Time of a whole mouth transfer of a 1024x1024 pair, landmark detection excluded (target 1.5 s).

    .venv/bin/python benchmarks/bench_transfer.py [--size 1024] [--repeats 7]

Scene: an identity no model was built from, target neutral and frontal, reference open-mouthed
(surprise) at 20 deg yaw; landmarks are the renderer's ground truth. Prints the median total
and the median of each stage, and writes ``out/benchmarks/bench_transfer.md``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    from facegeo.apps.transfer import transfer
    from facegeo.camera import WeakPerspective
    from facegeo.corpus import Corpus
    from facegeo.render import active_backend, render_face
    from facegeo.synth import face_mesh, sample_identity

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    size = args.size
    c = Corpus.load()
    models = c.expression_models()
    ident = sample_identity(4242, 0)

    def render(expr, yaw):
        v, col = face_mesh(ident, expr)
        cam = WeakPerspective(2.4 * size / 512, np.radians(yaw), 0, 0, (size - 1) / 2, size / 2 + 10 * size / 512)
        return render_face(v, c.faces, col, cam, size, shading="shaded", landmarks=c.landmarks)

    tgt, ref = render("neutral", 0.0), render("surprise", 20.0)
    run = lambda: transfer(tgt.image, ref.image, tgt.landmarks, ref.landmarks, models, c.faces, c.landmarks,
                           intermediates=False)
    run()  # warm-up: GL context, caches
    totals, stages = [], {}
    for _ in range(args.repeats):
        r = run()
        totals.append(sum(r.timings.values()))
        for k, v in r.timings.items():
            stages.setdefault(k, []).append(v)
    load = os.getloadavg()[0]
    lines = [f"# Mouth transfer, {size}x{size} pair, median of {args.repeats} (GL backend {active_backend()}, "
             f"load average {load:.2f})", "", "| stage | ms |", "|---|---|"]
    lines += [f"| {k} | {1000 * statistics.median(v):.0f} |" for k, v in stages.items()]
    total = statistics.median(totals)
    lines += [f"| **total** | **{1000 * total:.0f}** |", "",
              f"target 1500 ms: {'met' if total <= 1.5 else 'missed'} ({total / 1.5:.2f} x the target)"]
    text = "\n".join(lines)
    print(text)
    out = Path("out/benchmarks")
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_transfer.md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
