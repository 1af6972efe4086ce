"""Fit timings: single-image and joint fits on the corpus model, next to their targets.

    python benchmarks/bench_fit.py [--repeats 20] [--model corpus|sfm] [--components K|all] [--out FILE.json]

Scenes: identities the corpus does not contain (``facegeo.synth.sample_identity(1000 + k)``),
landmarks = ground-truth vertices projected (jaw: the outward-most contour candidate) + 1 px
noise, 512 x 512, yaw within +-30 deg. Prints median times (ms) over the repeats, then the
median over the scenes. "one model" / "one pair" use the scene's true expression model(s),
the ones the selection picks; "joint_mixture" is the default fit of ``facegeo fit --joint`` and
``facegeo transfer`` (``fit_joint_mixture``, its default priors and style offset).
Targets: single fit (one model) <= 5 ms, joint fit (one expression pair) <= 10 ms. Wall and
process CPU times are both printed (the CPU time is less affected by other load). numpy's BLAS
runs on one thread (``OPENBLAS_NUM_THREADS=1`` unless already set, as in ``bench_eos.py``): the
fits work on tiny matrices, where more threads only add synchronisation.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from facegeo.camera import WeakPerspective, framing_camera  # noqa: E402
from facegeo.corpus import MODEL_COMPONENTS  # noqa: E402
from facegeo.fit import fit_joint, fit_joint_mixture, fit_joint_tensor, fit_single  # noqa: E402
from facegeo.fit._solver import landmark_rows  # noqa: E402
from facegeo.fit.contour import match_jaw  # noqa: E402
from facegeo.models import build_expression_models, build_tensor  # noqa: E402


def projected_landmarks(vertices, camera: WeakPerspective, definition) -> np.ndarray:
    """Inner vertices projected; each jaw point = its outward-most candidate (iterated to a fixed point)."""
    rows = landmark_rows(definition)
    p = camera.project(vertices)[:, :2]
    x = p[definition.frontal_vertices()]
    for _ in range(5):
        x[:17] = p[rows.cand[match_jaw(p[rows.cand], x, rows, "outward")]]
    return x


def corpus_setup():
    from facegeo.corpus import Corpus
    from facegeo.synth import face_mesh, sample_identity

    corpus = Corpus.load()
    stack = corpus.stack()
    ex = list(corpus.expressions)
    plan = [("smile", "neutral", 20, -10), ("surprise", "anger", -25, 5), ("sadness", "smile", 10, 30),
            ("asym_smile", "neutral", -30, 15)]
    scenes = []
    if face_mesh(sample_identity(1000), "neutral")[0].shape[0] == corpus.n_vertices:
        for k, (et, er, yt, yr) in enumerate(plan):
            ident = sample_identity(1000 + k)
            scenes.append((face_mesh(ident, et)[0], face_mesh(ident, er)[0], yt, yr))
        return "corpus", stack, ex, corpus.landmarks, scenes, [p[:2] for p in plan]
    # the generator and the committed corpus disagree: hold out the last four corpus identities
    print("synth generator and committed corpus have different vertex counts: holding out 4 corpus identities")
    for k, (et, er, yt, yr) in enumerate(plan):
        scenes.append((stack[-4 + k, ex.index(et)], stack[-4 + k, ex.index(er)], yt, yr))
    return "corpus (12 identities, 4 held out)", stack[:-4], ex, corpus.landmarks, scenes, [p[:2] for p in plan]


def sfm_setup():
    from facegeo.models.sfm import load_sfm

    sfm = load_sfm(n_identities=64)          # as the CLI's --model sfm
    rng = np.random.default_rng(1000)
    scenes = []
    plan = [("happiness", "neutral", 20, -10), ("surprise", "anger", -25, 5)]
    for et, er, yt, yr in plan:
        ident = sfm.shape_model.shape(rng.standard_normal(63))
        blend = lambda e: ident + sfm.blendshapes[e] if e != "neutral" else ident  # noqa: E731
        scenes.append((blend(et), blend(er), yt, yr))
    return "sfm", sfm.stack, list(sfm.expressions), sfm.landmarks, scenes, [p[:2] for p in plan]


def median_ms(fn, repeats: int) -> tuple[float, float]:
    """Median (wall, CPU) milliseconds of ``fn()`` over ``repeats`` calls after one warm-up."""
    fn()                                         # warm-up (imports, caches)
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(wall) * 1e3), float(np.median(cpu) * 1e3)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--model", choices=["corpus", "sfm"], default="corpus")
    ap.add_argument("--out", help="also write the figures as JSON")
    ap.add_argument("--components", default=str(MODEL_COMPONENTS), metavar="K|all",
                    help=f"corpus model: components per expression (principal subjects; default {MODEL_COMPONENTS} "
                         "as Corpus.expression_models; 'all': every identity a subject)")
    args = ap.parse_args(argv)
    if args.components != "all" and not (args.components.isdigit() and int(args.components) >= 1):
        ap.error(f"--components: expected a positive integer or 'all', got {args.components!r}")
    components = None if args.components == "all" else int(args.components)
    try:
        name, stack, expressions, definition, scenes, pairs = corpus_setup() if args.model == "corpus" else sfm_setup()
    except Exception as exc:  # corpus not there yet
        print(f"corpus unavailable ({exc}); falling back to the SFM")
        name, stack, expressions, definition, scenes, pairs = sfm_setup()
    t0 = time.perf_counter()
    # the corpus's models as the toolkit builds them (Corpus.expression_models: principal subjects)
    models = build_expression_models(stack, expressions, components=components if name.startswith("corpus") else None)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    tensor = build_tensor(stack, expressions=expressions)
    t_tensor = time.perf_counter() - t0
    n_vertices = stack.shape[2]
    k = next(iter(models.values())).n_components
    print(f"model: {name}, {stack.shape[0]} identities x {stack.shape[1]} expressions, {n_vertices} vertices, "
          f"{k} components per expression model; build {t_build * 1e3:.0f} ms (PCA) {t_tensor * 1e3:.0f} ms (tensor)")
    fam = "sfm" if name == "sfm" else "corpus"          # whose tuned defaults (facegeo/fit/defaults.py)
    rng = np.random.default_rng(0)
    rows = []
    for (vt, vr, yt, yr), (et, er) in zip(scenes, pairs):
        ct = framing_camera(vt, 512, yaw=np.radians(yt))
        cr = framing_camera(vr, 512, yaw=np.radians(yr))
        xt = projected_landmarks(vt, ct, definition) + rng.normal(size=(68, 2))
        xr = projected_landmarks(vr, cr, definition) + rng.normal(size=(68, 2))
        one = models[et]                          # the model the selection picks for this photo
        pair = (et, er)
        rows.append({
            "single_one_model": median_ms(lambda: fit_single(xt, one, definition, family=fam), args.repeats),
            "single_select_all": median_ms(lambda: fit_single(xt, models, definition, family=fam),
                                            max(3, args.repeats // 4)),
            "joint_one_pair": median_ms(lambda: fit_joint(xt, xr, models, definition, pairs=pair, family=fam),
                                         args.repeats),
            "joint_all_pairs": median_ms(lambda: fit_joint(xt, xr, models, definition, family=fam), 3),
            "joint_tensor": median_ms(lambda: fit_joint_tensor(xt, xr, tensor, definition, family=fam),
                                       max(3, args.repeats // 4)),
            "joint_mixture": median_ms(lambda: fit_joint_mixture(xt, xr, models, definition, family=fam),
                                        max(3, args.repeats // 4)),
        })
    med = {key: [float(np.median([r[key][i] for r in rows])) for i in (0, 1)] for key in rows[0]}
    targets = {"single_one_model": 5.0, "joint_one_pair": 10.0}
    print(f"{'fit':<22}{'wall ms':>9}{'cpu ms':>9}{'target ms':>11}")
    for key, (wall, cpu) in med.items():
        tgt = targets.get(key)
        verdict = "" if tgt is None else ("  ok" if wall <= tgt else ("  over (cpu ok)" if cpu <= tgt else "  over"))
        print(f"{key:<22}{wall:>9.2f}{cpu:>9.2f}{(f'{tgt:.0f}' if tgt else '-'):>11}{verdict}")
    print("(wall = elapsed; cpu = this process's CPU time, less sensitive to other load on the machine; "
          f"load average now {os.getloadavg()[0]:.1f}; OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']})")
    n_pairs = len(models) ** 2
    print(f"(single_select_all fits {len(models)} models; joint_all_pairs tries {n_pairs} pairs)")
    if args.out:
        Path(args.out).write_text(json.dumps({"model": name, "n_vertices": n_vertices, "components": k,
                                              "median_ms": med, "targets_ms": targets, "per_scene": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
