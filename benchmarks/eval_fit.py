"""Fair ground-truth comparison of the fits: priors chosen on validation scenes, scored on test scenes.

    python benchmarks/eval_fit.py [--model corpus|sfm] [--test 32] [--validation 16] [--jobs N] [--methods ...]
                                  [--train-identities N] [--components K|all] [--fix NAME=VALUE ...]
                                  [--stored] [--noise 0 1 2] [--output out/benchmarks/eval_fit.md]

``--model sfm`` (issue 13): the same evaluation on the Surrey Face Model
(:mod:`facegeo.testing.sfm_scenes`: SFM identities drawn from its prior, its blendshapes pure or
mixed, the same poses), with the models the CLI's ``--model sfm`` uses (per-expression models over
64 sampled identities, and their tensor) and the "sfm" family of :mod:`facegeo.fit.defaults`.
Priors are dimensionless (:mod:`facegeo.fit._solver`), so the grids below serve both models.
The report adds the pose diagnostics: cameras fitted with the true mesh and with the true
identity's neutral face (what is left of the pose error when the shape is exactly right, or right
but for the expression), and each fit's median pose error over the photos.

Models: per-expression PCA models (``Corpus.expression_models``: ``--components`` per expression) and
the tensor, built from the committed corpus. Scenes
(:mod:`facegeo.testing.fitscenes`): identities the corpus does not contain, two photos each at
512 x 512 (yaw within +-30, pitch within +-10 deg), of two kinds reported apart: ``pure`` (two
corpus expressions) and ``mixed`` (random convex mixtures of two or three corpus expressions'
control weights). Validation scenes use seeds 3000+k, test scenes 1000+k, for both kinds.

1. For each method (two independent single fits, the joint fit over every expression pair, the
   tensor joint fit, the joint fit of linear mixtures of the per-expression models) the prior
   weight (tensor: identity and expression priors; mixture: identity, mixture and style priors,
   style ``none`` = the mixture without a style offset, and the L1 ``sparsity`` of the mixture
   weights), each with three per-landmark weight
   sets (the thesis's, uniform, uniform with the mouth at 2: :data:`WEIGHT_SETS`), is chosen
   from a small grid by the mean flow error (fraction of the true flow magnitude) over all
   validation scenes at 1 px landmark noise. Never per test scene.
   The choice is compared with the values stored in :mod:`facegeo.fit.defaults` (the library's
   defaults for the corpus models): a table of every parameter that differs is printed and
   written into the report; the stored values change only by editing that module.
2. With those priors every method is scored on the test scenes at 0, 1 and 2 px noise: pose
   error (deg), mesh error after similarity alignment (mm), flow EPE / true flow magnitude in
   the face region, and the ratio joint / single of the flow error.

BLAS runs on one thread (the fits work on small matrices; on a shared machine threaded BLAS
only adds contention); scenes are fitted in ``--jobs`` worker processes. Seeded: the same
command prints the same table (fit times aside). About 25 minutes on 2 cores.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import itertools  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from facegeo.corpus import MODEL_COMPONENTS  # noqa: E402
from facegeo.fileio import write_report  # noqa: E402
from facegeo.fit.defaults import JAW_HALF_WEIGHTS, fit_defaults  # noqa: E402
from facegeo.testing.fitscenes import KINDS, METHODS, fit_scene, make_scene, noisy_landmarks, pose_diagnostics, score, summarise  # noqa: E402,E501
from facegeo.landmarks import MOUTH2_WEIGHTS, UNIFORM_WEIGHTS  # noqa: E402

NOISE = (0.0, 1.0, 2.0)
VALIDATION_NOISE = 1.0
# dimensionless priors (facegeo.fit._solver): the earlier mm^2 grids times 5.2e-6 (1 / the corpus models'
# prior_scale with the mouth at 2), to 3 digits
PCA_GRID = (1.04e-7, 5.21e-7, 2.61e-6, 1.04e-5, 4.17e-5, 1.67e-4, 6.67e-4, 2.67e-3)
TENSOR_GRID = tuple(itertools.product((5.21e-7, 5.21e-6, 5.21e-5, 5.21e-4), (5.21e-6, 5.21e-5, 5.21e-4, 5.21e-3)))
MIXTURE_GRID = tuple(itertools.product((5.21e-7, 2.02e-6, 5.21e-6), (6.75e-7, 5.21e-6), (None, 2.02e-6, 5.21e-6, 1.56e-5),
                                       (0.0, 5.21e-6, 2.02e-5, 5.21e-5)))
DEFAULT_SIZES = (32, 16)   # test, validation identities per kind
GOAL = 0.20         # flow EPE / true flow magnitude at 1 px (issue 4)


# per-landmark weights tried with every prior (None = the thesis's: brows 0.5, jaw 2, mouth 3, others 1)
WEIGHT_SETS = {"thesis": None, "uniform": UNIFORM_WEIGHTS, "uniform-mouth2": MOUTH2_WEIGHTS,
               "uniform-jaw0.5": JAW_HALF_WEIGHTS}
DEFAULT_WEIGHT_SETS = ("thesis", "uniform", "uniform-mouth2")   # the corpus's grid; jaw0.5 (issue 13: pose) on request


def grid(method: str, weight_sets=DEFAULT_WEIGHT_SETS) -> list[dict]:
    if method == "tensor":
        priors = [{"prior_identity": a, "prior_expression": b} for a, b in TENSOR_GRID]
    elif method == "mixture":
        priors = [{"prior": a, "prior_mixture": b, "prior_style": c, "sparsity": d} for a, b, c, d in MIXTURE_GRID]
    else:
        priors = [{"prior": p} for p in PCA_GRID]
    return [{**pr, "weights": WEIGHT_SETS[w]} for w in weight_sets for pr in priors]


def setup(train_identities: int | None = None, components: int | None = MODEL_COMPONENTS):
    """Corpus, per-expression models (``components`` per expression, as
    :meth:`~facegeo.corpus.Corpus.expression_models`) and tensor; built from the committed
    corpus, or with ``train_identities`` from that many generator identities (the corpus's own
    family, ``sample_identity(0, i)``: the first ones are the corpus's identities)."""
    from facegeo.corpus import Corpus
    from facegeo.models import build_expression_models, build_tensor
    from facegeo.synth import face_mesh, sample_identity

    corpus = Corpus.load()
    if train_identities is None:
        stack = corpus.stack()
    else:
        stack = []
        for i in range(train_identities):
            ident = sample_identity(0, i)
            stack.append(np.stack([face_mesh(ident, e)[0] for e in corpus.expressions]))
            print(f"  training identity {i + 1}/{train_identities}", end="\r", flush=True)
        stack = np.stack(stack)
        print()
    models = build_expression_models(stack, corpus.expressions, components=components)
    tensor = build_tensor(stack, expressions=corpus.expressions,
                          neutral_index=list(corpus.expressions).index("neutral"))
    return corpus, models, tensor


def setup_sfm():
    """The SFM as the CLI's ``--model sfm`` loads it (64 sampled identities), its tensor and scene maker."""
    from facegeo.models.sfm import load_sfm

    sfm = load_sfm(n_identities=64)
    return sfm, sfm.expression_models, sfm.tensor()


@dataclass(frozen=True)
class SceneKey:
    seed: int
    kind: str


def scenes(seeds) -> list[SceneKey]:
    return [SceneKey(s, kind) for kind in KINDS for s in seeds]


_CTX: dict = {}     # per process: corpus, models, tensor, rendered scenes (each process renders its own: no GL across fork)


def _scene(key: SceneKey):
    cache = _CTX.setdefault("scenes", {})
    if key not in cache:
        base = _CTX["corpus"]
        if _CTX.get("family") == "sfm":
            from facegeo.testing.sfm_scenes import make_sfm_scene

            cache[key] = make_sfm_scene(key.seed, key.kind, base)
        else:
            cache[key] = make_scene(key.seed, key.kind, base.faces, base.landmarks)
    return cache[key]


def _fit_one(job):
    method, priors, key, sigma = job
    base, models, tensor = _CTX["corpus"], _CTX["models"], _CTX["tensor"]
    sc = _scene(key)
    xt, xr = noisy_landmarks(sc, sigma)
    if method == "diagnostics":
        return pose_diagnostics(sc, xt, xr, base.landmarks)
    if method == "single" and _CTX.get("contour"):
        priors = {**priors, "contour": _CTX["contour"]}
    t0 = time.perf_counter()
    ft, fr = fit_scene(method, xt, xr, models, tensor, base.landmarks, priors, family=_CTX.get("family", "corpus"))
    dt = time.perf_counter() - t0
    return {**score(sc, ft, fr, base.faces), "seconds": dt, "mahalanobis": ft.mahalanobis,
            "implausible": float(ft.implausible)}


def run(method, priors, scene_list, sigma) -> list[dict]:
    """Scores of every scene, each with ``seconds``: the time of the fit alone (in the worker processes)."""
    jobs = [(method, priors, key, sigma) for key in scene_list]
    pool = _CTX.get("pool")
    return pool.map(_fit_one, jobs) if pool is not None else [_fit_one(j) for j in jobs]


def choose_priors(validation, methods=METHODS, log=print, fixed=None, weight_sets=DEFAULT_WEIGHT_SETS) -> dict:
    """method -> (priors, {priors label: mean validation flow fraction}); ``fixed`` as :func:`restrict`."""
    chosen = {}
    for method in methods:
        table = {}
        candidates = restrict(grid(method, weight_sets), fixed or {})
        for pr in candidates:
            res = run(method, pr, validation, VALIDATION_NOISE)
            table[label(pr)] = float(np.mean([r["flow"] for r in res]))
            log(f"  validation {method:<6} {label(pr):<24} flow {table[label(pr)]:.3f}")
        best = min(candidates, key=lambda pr: table[label(pr)])
        chosen[method] = (best, table)
    return chosen


def _value(k, v) -> str:
    if k == "weights":
        return next((name for name, w in WEIGHT_SETS.items() if w == v), str(v))
    return "none" if v is None else format(v, "g")


def label(priors: dict) -> str:
    return ", ".join(f"{k}={_value(k, v)}" for k, v in priors.items())


def restrict(candidates: list[dict], fixed: dict) -> list[dict]:
    """The grid entries whose values, as :func:`label` writes them, equal ``fixed`` (name -> text in
    that form) for every name they have; a SystemExit if none is left."""
    keep = [pr for pr in candidates if all(_value(k, pr[k]) == v for k, v in fixed.items() if k in pr)]
    if not keep:
        raise SystemExit(f"--fix {' '.join(f'{k}={v}' for k, v in fixed.items())}: no grid entry left")
    return keep


def stored_difference(chosen, family: str | None = None) -> list[str]:
    """Markdown lines: per method, each parameter whose chosen value (as :func:`label` writes it)
    differs from the one stored in :mod:`facegeo.fit.defaults` for ``family``, or that all agree."""
    family = family or _CTX.get("family", "corpus")
    rows = []
    for method, (pr, _) in chosen.items():
        stored = fit_defaults(method, family)
        for k, v in pr.items():
            old = _value(k, stored[k]) if k in stored else "(not stored)"
            if old != _value(k, v):
                rows.append(f"| {method} | {k} | {old} | {_value(k, v)} |")
    if not rows:
        return [f"Every chosen value equals the one stored in facegeo/fit/defaults.py ({family})."]
    return [f"Chosen values that differ from facegeo/fit/defaults.py ({family}); edit that module to adopt them:", "",
            "| method | parameter | stored | chosen |", "|---|---|---|---|", *rows]


def evaluate(test, chosen, log=print, noise=NOISE) -> tuple[dict, dict]:
    """``(table, scenes)``: (sigma, kind, method) -> :func:`~facegeo.testing.fitscenes.summarise` over the test
    scenes of that kind, and (sigma, method) -> the per-scene metrics (in the order of ``test``)."""
    table, per_scene = {}, {}
    for sigma in noise:
        for method in chosen:
            res = run(method, chosen[method][0], test, sigma)
            per_scene[sigma, method] = res
            for kind in KINDS:
                table[sigma, kind, method] = summarise([r for r, sc in zip(res, test) if sc.kind == kind], GOAL)
            log(f"  test {sigma:g} px {method:<7} " + ", ".join(
                f"{kind} {table[sigma, kind, method]['flow']:.3f}" for kind in KINDS))
    return table, per_scene


BINS = (0.0, 1.5, 3.0, np.inf)     # true flow magnitude bins (px) of the per-scene breakdown


def format_diagnostics(diag, per_scene, test, chosen) -> list[str]:
    """Markdown lines of the pose diagnostics at the validation noise (issue 13)."""
    lines = ["", f"## Where the pose error goes ({VALIDATION_NOISE:g} px, test scenes)", "",
             "Pose error (deg, largest of the yaw / pitch / roll errors; median over the photos, mean of the "
             "per-scene means) of cameras fitted to the same noisy landmarks with the true mesh, with the true "
             "identity's neutral face, and of each fit (its own fitted mesh). Mahalanobis: norm of the target's "
             "shape coefficients (SD; mean over scenes) and the share of implausible fits (above the 99 % "
             "chi limit).", "",
             "| kind | camera on | median deg | mean deg | Mahalanobis SD | implausible |", "|---|---|---|---|---|---|"]
    for kind in KINDS:
        rows = [d for d, sc in zip(diag, test) if sc.kind == kind]
        for name, key in (("true mesh", "pose_true_mesh"), ("true identity, neutral", "pose_true_neutral")):
            vals = [d[key] for d in rows if key in d]
            if vals:
                lines.append(f"| {kind} | {name} | {np.median(vals):.2f} | {np.mean(vals):.2f} | - | - |")
        for method in chosen:
            res = [r for r, sc in zip(per_scene[VALIDATION_NOISE, method], test) if sc.kind == kind]
            poses = [p for r in res for p in (r["pose_target"], r["pose_reference"])]
            lines.append(f"| {kind} | {method} fit | {np.median(poses):.2f} | {np.mean([r['pose'] for r in res]):.2f} | "
                         f"{np.mean([r['mahalanobis'] for r in res]):.2f} | "
                         f"{np.mean([r['implausible'] for r in res]):.2f} |")
    allp = {m: [p for r in per_scene[VALIDATION_NOISE, m] for p in (r["pose_target"], r["pose_reference"])]
            for m in chosen}
    lines += ["", "Median pose error over every test photo (both kinds): " + ", ".join(
        f"{m} {np.median(v):.2f} deg" for m, v in allp.items()) + "; camera on the true mesh "
        f"{np.median([d['pose_true_mesh'] for d in diag]):.2f}"
        + (f", on the true neutral identity {np.median([d['pose_true_neutral'] for d in diag]):.2f}"
           if all("pose_true_neutral" in d for d in diag) else "") + " (medians of the per-scene means)."]
    return lines


def format_report(table, per_scene, test, validation, chosen, command, training, seconds, fit_ms,
                  diag=None, noise=NOISE) -> str:
    methods = list(chosen)
    n_test, n_val = len({k.seed for k in test}), len({k.seed for k in validation})
    lines = [f"# Fit evaluation against ground truth ({n_test} test identities x {len(KINDS)} kinds, "
             f"priors from {n_val} validation identities x {len(KINDS)} kinds at {VALIDATION_NOISE:g} px; "
             f"models from {training})", "",
             f"Command: `{command}`", "",
             "## Chosen priors (mean validation flow error, fraction of the true flow magnitude)", ""]
    for method, (pr, vals) in chosen.items():
        if not pr:
            lines.append(f"- {method}: **the library defaults** ({label(fit_defaults(method, _CTX.get('family', 'corpus')))}; no validation)")
            continue
        lines.append(f"- {method}: **{label(pr)}** (grid: " + "; ".join(f"{k}: {v:.3f}" for k, v in vals.items()) + ")")
    if all(pr for pr, _ in chosen.values()):
        lines += ["", *stored_difference(chosen)]
    lines += ["", "## Test scenes", "",
              "Flow EPE / true is the mean over scenes of each scene's fraction (the issue's measure); "
              "pooled = sum of EPE / sum of true flow over the scenes; median and the share of scenes "
              f"at most {GOAL:g} are of the per-scene fractions.", "",
              "| noise px | kind | method | pose err deg | pose median deg | mesh err mm | flow EPE px | true flow px | "
              f"flow EPE / true | ratio to single | pooled | median | share <= {GOAL:g} |", "|" + "---|" * 13]
    for (sigma, kind, method), r in table.items():
        ratio = (f"{r['flow'] / table[sigma, kind, 'single']['flow']:.2f}" if "single" in chosen else "-")
        lines.append(f"| {sigma:g} | {kind} | {method} | {r['pose']:.2f} | {r['pose_median']:.2f} | {r['mesh']:.2f} | "
                     f"{r['epe']:.2f} | "
                     f"{r['gtflow']:.2f} | {r['flow']:.3f} | {ratio} | {r['pooled']:.3f} | {r['median']:.3f} | "
                     f"{r['under_goal']:.2f} |")

    def over_noise(kind, method):
        return float(np.mean([table[s, kind, method]["flow"] for s in noise]))

    if "single" in chosen:
        lines += ["", "Flow error over the noise levels, relative to the single fits (mean / mean): " + "; ".join(
            f"{kind}: " + ", ".join(f"{m} {over_noise(kind, m) / over_noise(kind, 'single'):.2f}" for m in methods
                                    if m != "single") for kind in KINDS)]
    lines += ["", f"## Flow error at {VALIDATION_NOISE:g} px by true flow magnitude", "",
              "Mean per-scene fraction (number of scenes) in bins of the scene's mean true flow: a scene "
              "whose flow is about the landmark noise cannot be measured to a small fraction of it.", "",
              "| kind | method | " + " | ".join(f"{lo:g}-{hi:g} px" for lo, hi in zip(BINS[:-1], BINS[1:])) + " |",
              "|" + "---|" * (len(BINS) + 1)]
    for kind in KINDS:
        for method in methods:
            cells = []
            rows = [r for r, sc in zip(per_scene[VALIDATION_NOISE, method], test) if sc.kind == kind]
            for lo, hi in zip(BINS[:-1], BINS[1:]):
                sel = [r["flow"] for r in rows if lo <= r["gtflow"] < hi]
                cells.append(f"{np.mean(sel):.3f} ({len(sel)})" if sel else "-")
            lines.append(f"| {kind} | {method} | " + " | ".join(cells) + " |")
    if diag is not None:
        lines += format_diagnostics(diag, per_scene, test, chosen)
    lines += ["", "Time per fit of a scene (mean over the test scenes at 1 px, fit only): " + ", ".join(
        f"{m} {1000 * fit_ms[m]:.0f} ms" for m in methods), "", f"Runtime {seconds:.0f} s."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--test", type=int, default=DEFAULT_SIZES[0], help="test identities per kind (seeds 1000+k)")
    p.add_argument("--validation", type=int, default=DEFAULT_SIZES[1],
                   help="validation identities per kind (seeds 3000+k)")
    p.add_argument("--output", type=Path, default=Path("out/benchmarks/eval_fit.md"))
    p.add_argument("--model", choices=("corpus", "sfm"), default="corpus",
                   help="corpus (the synthetic corpus's models and scenes) or sfm (Surrey Face Model scenes and "
                        "models, family 'sfm' of facegeo/fit/defaults.py)")
    p.add_argument("--weights", nargs="+", default=list(DEFAULT_WEIGHT_SETS), choices=list(WEIGHT_SETS),
                   help="per-landmark weight sets of the validation grid")
    p.add_argument("--noise", type=float, nargs="+", default=list(NOISE), help="test noise levels, px (1 is needed)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: all cores)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS,
                   help="methods to evaluate (default: all; the ratio to the single fits needs 'single')")
    p.add_argument("--train-identities", type=int, default=None, metavar="N",
                   help="build the models from N generator identities instead of the committed corpus "
                        "(how the fits scale with training data)")
    p.add_argument("--components", default=str(MODEL_COMPONENTS), metavar="K|all",
                   help=f"components per expression model (principal subjects; default {MODEL_COMPONENTS}, "
                        "as the toolkit's corpus models; 'all': every identity a subject)")
    p.add_argument("--stored", action="store_true",
                   help="no validation: score the library defaults (facegeo/fit/defaults.py, the fits called "
                        "without priors or weights) on the test scenes")
    p.add_argument("--contour", default=None, metavar="RULE",
                   help="jaw rule of the single fits (facegeo.fit.contour; default: fit_single's, 'closest'); "
                        "e.g. silhouette, what facegeo fit uses with the corpus (facegeo.fit.defaults.CONTOUR)")
    p.add_argument("--jaw-residual", default=None, metavar="RESIDUAL[*A][@T][+N]",
                   help="jaw residual of the single fits' rule (--contour, else 'closest'): point or normal, A its "
                        "weight, T the tangent weight, N the normals (landmarks, fit) (facegeo.fit.contour."
                        "JAW_RESIDUAL; default: the rule's own)")
    p.add_argument("--fix", nargs="+", default=[], metavar="NAME=VALUE",
                   help="choose only among the grid entries with these values (e.g. prior=0.3 weights=uniform; "
                        "names a method's grid lacks are ignored for it): a cheaper run, e.g. with --train-identities")
    args = p.parse_args(argv)
    if args.train_identities is not None and args.train_identities < 2:
        p.error("--train-identities: expected at least 2")
    if args.components == "all":
        components = None
    elif args.components.isdigit() and int(args.components) >= 1:
        components = int(args.components)
    else:
        p.error(f"--components: expected a positive integer or 'all', got {args.components!r}")
    fixed = {}
    for item in args.fix:
        name, eq, value = item.partition("=")
        if not eq or not value:
            p.error(f"--fix: expected NAME=VALUE, got {item!r}")
        if name != "weights" and value != "none":
            try:
                value = format(float(value), "g")           # as label() writes it
            except ValueError:
                p.error(f"--fix {item}: expected a number, 'none' or (for weights) {', '.join(WEIGHT_SETS)}")
        fixed[name] = value
    if VALIDATION_NOISE not in args.noise:
        p.error(f"--noise: must include {VALIDATION_NOISE:g}")
    t0 = time.perf_counter()
    if args.model == "sfm":
        corpus, models, tensor = setup_sfm()
    else:
        corpus, models, tensor = setup(args.train_identities, components)
    _CTX.update(corpus=corpus, models=models, tensor=tensor, family=args.model, contour=args.contour)
    if args.jaw_residual:  # set before the pool forks, so the workers inherit it
        from facegeo.fit import contour as jaw_rules

        residual, weight, tangent, normals = jaw_rules.parse_jaw_residual(args.jaw_residual)
        jaw_rules.JAW_RESIDUAL[jaw_rules.check_contour(args.contour or "closest")] = (residual, weight)
        if tangent is not None:
            jaw_rules.OUTLINE_TANGENT_WEIGHT = tangent
        if normals is not None:
            jaw_rules.OUTLINE_NORMAL = normals
    if args.jobs > 1:      # forked before any GL context exists in this process
        import multiprocessing

        _CTX["pool"] = multiprocessing.get_context("fork").Pool(args.jobs)
    validation = scenes(range(3000, 3000 + args.validation))
    test = scenes(range(1000, 1000 + args.test))
    if args.stored:        # the fits' own defaults: every keyword left out
        chosen = {m: ({}, {}) for m in args.methods}
    else:
        chosen = choose_priors(validation, args.methods, fixed=fixed, weight_sets=tuple(args.weights))
        print("\n".join(stored_difference(chosen)))
    table, per_scene = evaluate(test, chosen, noise=tuple(args.noise))
    diag = run("diagnostics", None, test, VALIDATION_NOISE)
    if "pool" in _CTX:
        _CTX.pop("pool").close()
    fit_ms = {m: float(np.mean([table[1.0, k, m]["seconds"] for k in KINDS])) for m in chosen}
    command = "python benchmarks/eval_fit.py" + "".join(f" {a}" for a in (argv if argv is not None else sys.argv[1:]))
    if args.model == "sfm":
        training = (f"the Surrey Face Model ({corpus.stack.shape[0]} sampled identities, "
                    f"{next(iter(models.values())).n_components} components per expression)")
    else:
        n_train = len(corpus.identities) if args.train_identities is None else args.train_identities
        training = (("the committed corpus" if args.train_identities is None else "generator identities")
                    + f" ({n_train} identities, {next(iter(models.values())).n_components} components per expression)")
    report = format_report(table, per_scene, test, validation, chosen, command, training, time.perf_counter() - t0,
                           fit_ms, diag, tuple(args.noise))
    write_report(args.output, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
