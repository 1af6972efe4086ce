"""Does the mixture fit miss because the model lacks the person, or because of the landmarks?

    python benchmarks/fit_in_sample.py [--test 32] [--kinds mixed pure] [--noise 0 1] [--jobs N]

On the test scenes of ``benchmarks/eval_fit.py`` (seeds 1000+k) the mixture joint fit
(:func:`facegeo.fit.fit_joint_mixture`, its default priors and weights) runs twice per
scene: with the per-expression models of the committed corpus (``Corpus.expression_models()``,
the person unseen), and with models from the corpus plus the scene's own identity, its 8 corpus
expressions rendered by the generator, every identity a subject (no principal-subject
reduction, so the model holds the person exactly: one of I + 1 training subjects). Both are
scored like the benchmark (flow EPE / true flow magnitude, :func:`facegeo.testing.fitscenes.score`).

The unseen fit is then taken apart, each photo's mesh rebuilt as a linear mixture with one
ingredient swapped for the truth (cameras: the fitted ones unless said):

- *true weights, model deformations*: the scene's true expression weights with the fitted
  identity and style (:func:`facegeo.fit.mixture_vertices`);
- *fitted weights, own deformations*: the fitted weights applied to the person's own 8 corpus
  expressions (``sum_e a_e own_e``);
- *true weights, own deformations*: both true (what a linear mixture model of this person
  gets with perfect weights), and the same seen by the true cameras (only the generator's
  departure from linear mixing is left).

The in-sample figure is what the fit gets when the model can represent the person's own
expressions exactly; the gap to ``benchmarks/bound_flow_oracle.py --family expressions`` (the
person's expressions, identity and cameras known, only the mixture weights fitted) is what the
unknown identity, style and cameras cost; the gap to the unseen figure is what generalising
from the corpus's training identities costs. About 1 minute on 2 cores for 32 x 2 scenes x 2 noise levels.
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
from facegeo.testing.fitscenes import KINDS, fit_scene, make_scene, noisy_landmarks, score, summarise  # noqa: E402

GOAL = 0.20
_CTX: dict = {}


def _models_with(seed: int):
    """``(models, own)``: per-expression models of the corpus plus ``sample_identity(seed)``, and
    that person's 8 corpus expressions ``own`` (E, n, 3) mm (cached per process)."""
    from facegeo.models import build_expression_models
    from facegeo.synth import face_mesh, sample_identity

    cache = _CTX.setdefault("in_sample", {})
    if seed not in cache:
        corpus = _CTX["corpus"]
        ident = sample_identity(seed)
        own = np.stack([face_mesh(ident, e)[0] for e in corpus.expressions])
        cache.clear()                                   # one scene's models at a time
        cache[seed] = (build_expression_models(np.concatenate([corpus.stack(), own[None]]), corpus.expressions,
                                               components=None), own)
    return cache[seed]


VARIANTS = ("unseen", "in_sample", "true_weights_model", "fitted_weights_own", "true_weights_own",
            "true_weights_own_true_cameras")
HEADERS = ("unseen", "in sample", "true weights, model deformations",
           "fitted weights, own deformations", "true weights, own deformations",
           "same, true cameras")


def _true_weights(view, names) -> np.ndarray:
    """(E,) the view's true expression weights in the order ``names``."""
    return np.array([view.weights.get(n, 0.0) for n in names])


def fit_both(job) -> dict:
    """Scores of one scene at one noise level, one per entry of :data:`VARIANTS`."""
    from dataclasses import replace

    from facegeo.fit import fit_joint_mixture, mixture_vertices

    seed, kind, sigma = job
    corpus = _CTX["corpus"]
    key = (seed, kind)
    scenes = _CTX.setdefault("scenes", {})
    if key not in scenes:
        scenes[key] = make_scene(seed, kind, corpus.faces, corpus.landmarks)
    sc = scenes[key]
    xt, xr = noisy_landmarks(sc, sigma)
    models, own_models, own = _CTX["models"], *_models_with(seed)
    names = list(models)
    j_in = fit_joint_mixture(xt, xr, own_models, corpus.landmarks)
    j = fit_joint_mixture(xt, xr, models, corpus.landmarks)          # unseen: the one taken apart below
    out = {"in_sample": score(sc, j_in.target, j_in.reference, corpus.faces),
           "unseen": score(sc, j.target, j.reference, corpus.faces)}

    def rebuilt(fits, meshes, cameras=None):
        cams = cameras or [f.camera for f in fits]
        return score(sc, *[replace(f, vertices=v, vertices_image=c.project(v), camera=c)
                           for f, v, c in zip(fits, meshes, cams)], corpus.faces)

    fits = (j.target, j.reference)
    true_w = [_true_weights(v, names) for v in (sc.target, sc.reference)]
    mix_own = [np.tensordot(a, own, 1) for a in true_w]
    out["true_weights_model"] = rebuilt(fits, [mixture_vertices(models, a, j.identity, j.style) for a in true_w])
    out["fitted_weights_own"] = rebuilt(fits, [np.tensordot(f.coefficients, own, 1) for f in fits])
    out["true_weights_own"] = rebuilt(fits, mix_own)
    out["true_weights_own_true_cameras"] = rebuilt(fits, mix_own, [sc.target.camera, sc.reference.camera])
    return {k: {"seed": seed, "kind": kind, "sigma": sigma, **out[k]} for k in VARIANTS}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--test", type=int, default=32, help="test identities per kind (seeds 1000+k, as eval_fit)")
    p.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    p.add_argument("--noise", nargs="+", type=float, default=[0.0, 1.0], help="landmark noise sigmas, px")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--output", type=Path, default=Path("out/benchmarks/fit_in_sample.md"))
    args = p.parse_args(argv)
    from facegeo.corpus import Corpus

    t0 = time.perf_counter()
    corpus = Corpus.load()
    _CTX.update(corpus=corpus, models=corpus.expression_models())
    # seed-major order: each worker builds one in-sample model set and reuses it across noise levels
    jobs = [(1000 + k, kind, s) for kind in args.kinds for k in range(args.test) for s in args.noise]
    rows = []
    if args.jobs > 1:           # forked before this process makes any GL context
        import multiprocessing

        with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
            for i, r in enumerate(pool.imap(fit_both, jobs, chunksize=len(args.noise)), 1):
                rows.append(r)
                print(f"  {i}/{len(jobs)} {r['unseen']['kind']} {r['unseen']['seed']} {r['unseen']['sigma']:g} px: "
                      f"unseen {r['unseen']['flow']:.3f}, in sample {r['in_sample']['flow']:.3f}", flush=True)
    else:
        rows = [fit_both(j) for j in jobs]
    lines = ["# Mixture fit: the person unseen vs in the training set, and the unseen fit taken apart", "",
             f"Command: `python benchmarks/fit_in_sample.py --test {args.test} --kinds {' '.join(args.kinds)} "
             f"--noise {' '.join(f'{s:g}' for s in args.noise)}`", "",
             f"Unseen: the corpus's models ({len(corpus.identities)} identities, "
             f"{next(iter(_CTX['models'].values())).n_components} components per expression); in sample: "
             f"{len(corpus.identities) + 1} identities, every one a subject.", "",
             "Flow EPE / true flow magnitude, mean of the scenes (pooled = sum EPE / sum true flow). The last four "
             "columns rebuild the unseen fit's meshes with one part swapped for the truth (module docstring).", "",
             "| kind | noise px | " + " | ".join(HEADERS) + " |", "|---|---|" + "---|" * len(HEADERS)]
    for kind in args.kinds:
        for s in args.noise:
            sel = [r for r in rows if r["unseen"]["kind"] == kind and r["unseen"]["sigma"] == s]
            cells = []
            for v in VARIANTS:
                m = summarise([r[v] for r in sel], GOAL)
                cells.append(f"{m['flow']:.3f} ({m['pooled']:.3f})")
            lines.append(f"| {kind} | {s:g} | " + " | ".join(cells) + " |")
    lines += ["", f"Runtime {time.perf_counter() - t0:.0f} s."]
    write_report(args.output, "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
