"""Does the mixture fit miss because the model lacks the person, or because of the landmarks?

    python benchmarks/fit_in_sample.py [--test 32] [--kinds mixed pure] [--noise 0 1] [--jobs N]

On the test scenes of ``benchmarks/eval_fit.py`` (seeds 1000+k) the mixture joint fit
(:func:`facegeo.fit.joint.fit_joint_mixture`, its default priors and weights) runs twice per
scene: with the per-expression models of the committed corpus (16 identities, the person
unseen), and with models from the corpus plus the scene's own identity, its 8 corpus
expressions rendered by the generator (the person is one of 17 training subjects). Both are
scored like the benchmark (flow EPE / true flow magnitude, :func:`facegeo.fit.evaluate.score`).

The in-sample figure is what the fit gets when the model can represent the person's own
expressions exactly; the gap to ``benchmarks/bound_flow_oracle.py --family expressions`` (the
person's expressions, identity and cameras known, only the mixture weights fitted) is what the
unknown identity, style and cameras cost; the gap to the unseen figure is what generalising
from 16 training identities costs. About 2 minutes on 2 cores for 32 x 2 scenes x 2 noise levels.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from facegeo.fileio import write_report  # noqa: E402
from facegeo.fit.evaluate import KINDS, fit_scene, make_scene, noisy_landmarks, score, summarise  # noqa: E402

GOAL = 0.20
_CTX: dict = {}


def _models_with(seed: int):
    """Per-expression models of the corpus plus ``sample_identity(seed)`` (cached per process)."""
    from facegeo.models import build_expression_models
    from facegeo.synth import face_mesh, sample_identity

    cache = _CTX.setdefault("in_sample", {})
    if seed not in cache:
        corpus = _CTX["corpus"]
        ident = sample_identity(seed)
        own = np.stack([face_mesh(ident, e)[0] for e in corpus.expressions])
        cache.clear()                                   # one scene's models at a time
        cache[seed] = build_expression_models(np.concatenate([corpus.stack(), own[None]]), corpus.expressions)
    return cache[seed]


def fit_both(job) -> list[dict]:
    """``[unseen, in-sample]`` scores of one scene at one noise level."""
    seed, kind, sigma = job
    corpus = _CTX["corpus"]
    key = (seed, kind)
    scenes = _CTX.setdefault("scenes", {})
    if key not in scenes:
        scenes[key] = make_scene(seed, kind, corpus.faces, corpus.landmarks)
    sc = scenes[key]
    xt, xr = noisy_landmarks(sc, sigma)
    out = []
    for models in (_CTX["models"], _models_with(seed)):
        ft, fr = fit_scene("mixture", xt, xr, models, None, corpus.landmarks, {})
        out.append({"seed": seed, "kind": kind, "sigma": sigma, **score(sc, ft, fr, corpus.faces)})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--test", type=int, default=32, help="test identities per kind (seeds 1000+k, as eval_fit)")
    p.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    p.add_argument("--noise", nargs="+", type=float, default=[0.0, 1.0], help="landmark noise sigmas, px")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--output", type=Path, default=Path("out/benchmarks/fit_in_sample.md"))
    args = p.parse_args(argv)
    from facegeo.corpus import Corpus
    from facegeo.models import build_expression_models

    t0 = time.perf_counter()
    corpus = Corpus.load()
    _CTX.update(corpus=corpus, models=build_expression_models(corpus.stack(), corpus.expressions))
    # seed-major order: each worker builds one in-sample model set and reuses it across noise levels
    jobs = [(1000 + k, kind, s) for kind in args.kinds for k in range(args.test) for s in args.noise]
    rows = []
    if args.jobs > 1:           # forked before this process makes any GL context
        import multiprocessing

        with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
            for i, r in enumerate(pool.imap(fit_both, jobs, chunksize=len(args.noise)), 1):
                rows += r
                print(f"  {i}/{len(jobs)} {r[0]['kind']} {r[0]['seed']} {r[0]['sigma']:g} px: unseen "
                      f"{r[0]['flow']:.3f}, in sample {r[1]['flow']:.3f}", flush=True)
    else:
        for j in jobs:
            rows += fit_both(j)
    lines = ["# Mixture fit: the person unseen vs in the training set", "",
             f"Command: `python benchmarks/fit_in_sample.py --test {args.test} --kinds {' '.join(args.kinds)} "
             f"--noise {' '.join(f'{s:g}' for s in args.noise)}`", "",
             "Flow EPE / true flow magnitude (mean of scenes; pooled = sum EPE / sum true flow).", "",
             "| kind | noise px | unseen (16 identities) | pooled | in sample (17) | pooled |",
             "|---|---|---|---|---|---|"]
    for kind in args.kinds:
        for s in args.noise:
            sel = [r for r in rows if r["kind"] == kind and r["sigma"] == s]
            un, ins = summarise(sel[0::2], GOAL), summarise(sel[1::2], GOAL)
            lines.append(f"| {kind} | {s:g} | {un['flow']:.3f} | {un['pooled']:.3f} | {ins['flow']:.3f} | "
                         f"{ins['pooled']:.3f} |")
    lines += ["", f"Runtime {time.perf_counter() - t0:.0f} s."]
    write_report(args.output, "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
