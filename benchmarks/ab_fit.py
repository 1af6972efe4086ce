"""Fit speed of this checkout against another one, side by side in one process, as a ratio.

    git worktree add /tmp/facegeo_base 57d956e
    python benchmarks/ab_fit.py /tmp/facegeo_base [--repeats 40]

The other checkout's ``facegeo`` package is copied to a temporary folder and imported under the
name ``facegeo_base`` (the package uses relative imports only), so both versions run in the same
process, interleaved call by call (order alternating between repeats) on the scenes of
``benchmarks/bench_fit.py`` (4 unseen identities, 1 px landmark noise, the corpus models of
``Corpus.expression_models()``, both versions built from the same principal subjects). Prints the
median time per fit of each version, the ratio this / base, and the largest vertex difference
between the two versions' results (a speed change should leave it at rounding level). Both
versions get the priors and landmark weights of this checkout's ``facegeo/fit/defaults.py``
explicitly, so a checkout with other library defaults runs the same fits.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))


def load_versions(base_checkout: Path, tmp: Path) -> dict:
    """``{"base": (fit module, models module, definition), "this": ...}``."""
    import facegeo

    src = Path(base_checkout) / "facegeo"
    if not (src / "__init__.py").is_file():
        raise SystemExit(f"{base_checkout}: no facegeo package there")
    shutil.copytree(src, tmp / "facegeo_base")
    sys.path.insert(0, str(tmp))
    out = {}
    corpus_dir = HERE.parent / "meshes_synth"
    for tag, name in (("base", "facegeo_base"), ("this", facegeo.__name__)):
        corpus = importlib.import_module(f"{name}.corpus").Corpus.load(corpus_dir)
        out[tag] = (importlib.import_module(f"{name}.fit"), importlib.import_module(f"{name}.models"),
                    corpus.landmarks)
    return out


def main(argv=None) -> int:
    from bench_fit import corpus_setup, projected_landmarks

    from facegeo.camera import framing_camera
    from facegeo.corpus import MODEL_COMPONENTS
    from facegeo.fit.defaults import fit_defaults
    from facegeo.models import principal_subjects

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("base", type=Path, help="the other checkout (a folder holding facegeo/)")
    p.add_argument("--repeats", type=int, default=40)
    args = p.parse_args(argv)
    _, stack, expressions, definition, scenes, pairs = corpus_setup()
    if len(stack) > MODEL_COMPONENTS + 1:           # the toolkit's corpus models: principal subjects
        stack = principal_subjects(stack, MODEL_COMPONENTS)
    rng = np.random.default_rng(0)
    jobs = []
    for (vt, vr, yt, yr), (et, er) in zip(scenes, pairs):
        ct, cr = framing_camera(vt, 512, yaw=np.radians(yt)), framing_camera(vr, 512, yaw=np.radians(yr))
        jobs.append((projected_landmarks(vt, ct, definition) + rng.normal(size=(68, 2)),
                     projected_landmarks(vr, cr, definition) + rng.normal(size=(68, 2)), et, er))
    with tempfile.TemporaryDirectory() as tmp:
        versions = load_versions(args.base, Path(tmp))
        runs = {}
        kw1, kw2 = fit_defaults("single"), fit_defaults("joint")     # the same fits in both versions
        for tag, (fit, models_mod, dfn) in versions.items():
            models = models_mod.build_expression_models(stack, expressions)
            runs[tag] = {"single": lambda x, xr, et, er, fit=fit, m=models, d=dfn: fit.fit_single(x, m[et], d, **kw1),
                         "joint": lambda x, xr, et, er, fit=fit, m=models, d=dfn: fit.fit_joint(x, xr, m, d,
                                                                                              pairs=(et, er), **kw2)}
        times = {(tag, kind): [] for tag in runs for kind in ("single", "joint")}
        diff = {"single": 0.0, "joint": 0.0}
        for rep in range(args.repeats + 1):
            for job in jobs:
                for tag in (("base", "this") if rep % 2 else ("this", "base")):
                    for kind, fn in runs[tag].items():
                        t0 = time.perf_counter()
                        fn(*job)
                        if rep:                                  # repeat 0 warms up
                            times[tag, kind].append(time.perf_counter() - t0)
            if rep == 0:
                for job in jobs:
                    for kind in ("single", "joint"):
                        a, b = runs["base"][kind](*job), runs["this"][kind](*job)
                        va = getattr(a, "target", a).vertices
                        vb = getattr(b, "target", b).vertices
                        diff[kind] = max(diff[kind], float(np.abs(va - vb).max()))
    print(f"{'fit':<8}{'base ms':>9}{'this ms':>9}{'this/base':>11}{'max vertex diff mm':>20}")
    for kind in ("single", "joint"):
        b, t = (float(np.median(times[tag, kind])) * 1e3 for tag in ("base", "this"))
        print(f"{kind:<8}{b:>9.2f}{t:>9.2f}{t / b:>11.2f}{diff[kind]:>20.1e}")
    print(f"(medians over {args.repeats} interleaved repeats x {len(jobs)} scenes; load average now "
          f"{os.getloadavg()[0]:.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
