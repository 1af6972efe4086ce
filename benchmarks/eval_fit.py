"""Fair ground-truth comparison of the fits: priors chosen on validation scenes, scored on test scenes.

    python benchmarks/eval_fit.py [--test 8] [--validation 4] [--output out/benchmarks/eval_fit.md]

Models: per-expression PCA models and the tensor built from the committed corpus. Scenes
(:mod:`facegeo.fit.evaluate`): identities the corpus does not contain, two photos each at
512 x 512 (yaw within +-30, pitch within +-10 deg), of two kinds reported apart: ``pure`` (two
corpus expressions) and ``mixed`` (random convex mixtures of two or three corpus expressions'
control weights). Validation scenes use seeds 3000+k, test scenes 1000+k, for both kinds.

1. For each method (two independent single fits, the joint fit over every expression pair, the
   tensor joint fit, the joint fit of linear mixtures of the per-expression models) the prior
   weight (tensor: identity and expression priors; mixture: identity and mixture priors) is chosen from a
   small grid by the mean flow error (fraction of the true flow magnitude) over all validation
   scenes at 1 px landmark noise. Never per test scene.
2. With those priors every method is scored on the test scenes at 0, 1 and 2 px noise: pose
   error (deg), mesh error after similarity alignment (mm), flow EPE / true flow magnitude in
   the face region, and the ratio joint / single of the flow error.

BLAS runs on one thread (the fits work on small matrices; on a shared machine threaded BLAS
only adds contention). Seeded: the same command prints the same table.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import itertools  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from facegeo.fit.evaluate import KINDS, METHODS, fit_scene, make_scene, noisy_landmarks, score  # noqa: E402

NOISE = (0.0, 1.0, 2.0)
VALIDATION_NOISE = 1.0
PCA_GRID = (0.02, 0.1, 0.5, 2.0, 8.0, 32.0, 128.0, 512.0)
TENSOR_GRID = tuple(itertools.product((0.1, 1.0, 10.0, 100.0), (1.0, 10.0, 100.0, 1000.0)))
MIXTURE_GRID = tuple(itertools.product((0.03, 0.1, 0.3, 1.0), (0.01, 0.1, 1.0, 10.0)))


def grid(method: str) -> list[dict]:
    if method == "tensor":
        return [{"prior_identity": a, "prior_expression": b} for a, b in TENSOR_GRID]
    if method == "mixture":
        return [{"prior": a, "prior_mixture": b} for a, b in MIXTURE_GRID]
    return [{"prior": p} for p in PCA_GRID]


def setup():
    from facegeo.corpus import Corpus
    from facegeo.models import build_expression_models, build_tensor

    corpus = Corpus.load()
    stack = corpus.stack()
    models = build_expression_models(stack, corpus.expressions)
    tensor = build_tensor(stack, expressions=corpus.expressions,
                          neutral_index=list(corpus.expressions).index("neutral"))
    return corpus, models, tensor


def scenes(corpus, seeds) -> list:
    return [make_scene(s, kind, corpus.faces, corpus.landmarks) for kind in KINDS for s in seeds]


def run(method, priors, scene_list, sigma, corpus, models, tensor) -> list[dict]:
    """Scores of every scene, each with ``seconds``: the time of the fit alone."""
    out = []
    for sc in scene_list:
        xt, xr = noisy_landmarks(sc, sigma)
        t0 = time.perf_counter()
        ft, fr = fit_scene(method, xt, xr, models, tensor, corpus.landmarks, priors)
        dt = time.perf_counter() - t0
        out.append({**score(sc, ft, fr, corpus.faces), "seconds": dt})
    return out


def choose_priors(validation, corpus, models, tensor, log=print) -> dict:
    """method -> (priors, {priors label: mean validation flow fraction})."""
    chosen = {}
    for method in METHODS:
        table = {}
        for pr in grid(method):
            res = run(method, pr, validation, VALIDATION_NOISE, corpus, models, tensor)
            table[label(pr)] = float(np.mean([r["flow"] for r in res]))
            log(f"  validation {method:<6} {label(pr):<24} flow {table[label(pr)]:.3f}")
        best = min(grid(method), key=lambda pr: table[label(pr)])
        chosen[method] = (best, table)
    return chosen


def label(priors: dict) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in priors.items())


def evaluate(test, chosen, corpus, models, tensor) -> dict:
    """(sigma, kind, method) -> mean metrics over the test scenes of that kind."""
    table = {}
    for sigma in NOISE:
        for method in METHODS:
            res = run(method, chosen[method][0], test, sigma, corpus, models, tensor)
            for kind in KINDS:
                rows = [r for r, sc in zip(res, test) if sc.kind == kind]
                table[sigma, kind, method] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    return table


def format_report(table, chosen, n_test, n_val, seconds, fit_ms) -> str:
    lines = [f"# Fit evaluation against ground truth ({n_test} test identities x {len(KINDS)} kinds, "
             f"priors from {n_val} validation identities x {len(KINDS)} kinds at {VALIDATION_NOISE:g} px)", "",
             "Command: `python benchmarks/eval_fit.py" + (f" --test {n_test} --validation {n_val}`" if
                                                          (n_test, n_val) != (8, 4) else "`"), "",
             "## Chosen priors (mean validation flow error, fraction of the true flow magnitude)", ""]
    for method, (pr, vals) in chosen.items():
        lines.append(f"- {method}: **{label(pr)}** (grid: " + "; ".join(f"{k}: {v:.3f}" for k, v in vals.items()) + ")")
    lines += ["", "## Test scenes", "",
              "| noise px | kind | method | pose err deg | mesh err mm | flow EPE px | true flow px | "
              "flow EPE / true | ratio to single |", "|" + "---|" * 9]
    for (sigma, kind, method), r in table.items():
        ratio = r["flow"] / table[sigma, kind, "single"]["flow"]
        lines.append(f"| {sigma:g} | {kind} | {method} | {r['pose']:.2f} | {r['mesh']:.2f} | {r['epe']:.2f} | "
                     f"{r['gtflow']:.2f} | {r['flow']:.3f} | {ratio:.2f} |")
    def over_noise(kind, method):
        return float(np.mean([table[s, kind, method]["flow"] for s in NOISE]))

    lines += ["", "Flow error over the noise levels, relative to the single fits (mean / mean): " + "; ".join(
        f"{kind}: " + ", ".join(f"{m} {over_noise(kind, m) / over_noise(kind, 'single'):.2f}" for m in METHODS
                                if m != "single") for kind in KINDS),
        "", "Time per fit of a scene (mean over the test scenes at 1 px, fit only): " + ", ".join(
            f"{m} {1000 * fit_ms[m]:.0f} ms" for m in METHODS), "", f"Runtime {seconds:.0f} s."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--test", type=int, default=8, help="test identities per kind (seeds 1000+k)")
    p.add_argument("--validation", type=int, default=4, help="validation identities per kind (seeds 3000+k)")
    p.add_argument("--output", type=Path, default=Path("out/benchmarks/eval_fit.md"))
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    corpus, models, tensor = setup()
    validation = scenes(corpus, range(3000, 3000 + args.validation))
    test = scenes(corpus, range(1000, 1000 + args.test))
    chosen = choose_priors(validation, corpus, models, tensor)
    table = evaluate(test, chosen, corpus, models, tensor)
    fit_ms = {m: float(np.mean([table[1.0, k, m]["seconds"] for k in KINDS])) for m in METHODS}
    report = format_report(table, chosen, args.test, args.validation, time.perf_counter() - t0, fit_ms)
    print(report)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
