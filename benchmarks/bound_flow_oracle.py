"""How well can *any* landmark fit know the expression flow? The generator itself as the model.

    python benchmarks/bound_flow_oracle.py [--test 32] [--kinds mixed pure] [--noise 1] [--jobs N]

On the test scenes of ``benchmarks/eval_fit.py`` (seeds 1000+k, :func:`facegeo.testing.fitscenes.make_scene`)
each photo is fitted with everything but the expression known: the true identity
(:func:`facegeo.synth.sample_identity`), the true camera, and the generator
(:func:`facegeo.synth.face_mesh`) as the shape model. Only the 15 expression controls (bounded to
the generator's [0, 1.5]) are found, by least squares (scipy, trust region reflective) on the 51
inner landmarks with the same Gaussian noise as the benchmark. The flow between the two fitted
meshes is scored like the fits (:func:`facegeo.testing.fitscenes.score`'s flow fraction).

With exact landmarks this oracle recovers the flow exactly (the true controls fit); with noise
its error is what the noise alone costs a model that is right in every other respect (a least
squares fit, no prior): a reference for the fits' figures, not a strict lower bound (a prior on
the controls could do better). About 5 s per photo (finite-difference Jacobian of the generator).

``--family expressions`` narrows the unknowns to the very family the scenes are drawn from
(:func:`facegeo.testing.fitscenes.make_scene`): the controls are ``sum_i w_i C_i`` over the 7
non-neutral corpus expressions' control vectors ``C_i``, ``w_i in [0, 1]``, and for mixed scenes
``sum w = 1`` (a residual row of weight 100). A mixed scene's weights are uniform (Dirichlet(1))
on that simplex, so this least-squares fit is the maximum a-posteriori estimate under the scenes'
own prior: what a fit that knew identity, cameras, generator and scene distribution would get.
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
from facegeo.testing.fitscenes import KINDS, make_scene, noisy_landmarks, summarise  # noqa: E402

GOAL = 0.20
_CTX: dict = {}


def fit_controls(identity, camera, landmarks, inner, family: str = "controls", simplex: bool = False) -> np.ndarray:
    """(n, 3) mm: the generator's mesh of ``identity`` whose inner landmarks best match ``landmarks[17:]``.

    ``family``: ``"controls"`` (the 15 controls in [0, 1.5]) or ``"expressions"`` (weights in
    [0, 1] over the non-neutral expressions' controls, summing to one if ``simplex``)."""
    from scipy.optimize import least_squares

    from facegeo.synth import CONTROLS, EXPRESSION_CONTROLS, EXPRESSIONS, face_mesh

    if family == "controls":
        basis, upper = np.eye(len(CONTROLS)), 1.5
    else:
        basis = np.array([[EXPRESSION_CONTROLS[e].get(c, 0.0) for c in CONTROLS] for e in EXPRESSIONS
                          if e != "neutral"])
        upper = 1.0

    def mesh(x):
        c = np.clip(x @ basis, 0.0, 1.5)
        return face_mesh(identity, dict(zip(CONTROLS, c.tolist())))[0]

    def residuals(x):
        r = (camera.project(mesh(x)[inner])[:, :2] - landmarks[17:]).ravel()
        return np.append(r, 100.0 * (x.sum() - 1.0)) if simplex else r

    x0 = np.full(len(basis), 1.0 / len(basis) if simplex else 0.2)
    r = least_squares(residuals, x0, bounds=(0.0, upper), diff_step=1e-3, max_nfev=200)
    return mesh(r.x)


def oracle_scene(job) -> dict:
    """Flow metrics of the oracle on one scene: ``epe`` px, ``gtflow`` px, ``flow`` (fraction)."""
    from facegeo.flow import expression_flow
    from facegeo.synth import sample_identity

    seed, kind, sigma, family = job
    corpus = _CTX["corpus"]
    sc = make_scene(seed, kind, corpus.faces, corpus.landmarks)
    ident = sample_identity(seed)
    inner = np.asarray(corpus.landmarks.inner)
    xt, xr = noisy_landmarks(sc, sigma)
    simplex = family == "expressions" and kind == "mixed"
    vt = fit_controls(ident, sc.target.camera, xt, inner, family, simplex)
    vr = fit_controls(ident, sc.reference.camera, xr, inner, family, simplex)
    f, m = expression_flow(vt, vr, corpus.faces, sc.target.camera, sc.size)
    m &= sc.mask
    epe = float(np.linalg.norm(f[m] - sc.flow[m], axis=1).mean())
    gt = float(np.linalg.norm(sc.flow[m], axis=1).mean())
    return {"seed": seed, "kind": kind, "epe": epe, "gtflow": gt, "flow": epe / max(gt, 1e-12)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--test", type=int, default=32, help="test identities per kind (seeds 1000+k, as eval_fit)")
    p.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    p.add_argument("--noise", type=float, default=1.0, help="landmark noise sigma, px")
    p.add_argument("--family", choices=("controls", "expressions"), default="controls",
                   help="unknowns: the 15 controls, or weights over the corpus expressions (module docstring)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    p.add_argument("--output", type=Path, default=None,
                   help="report (default out/benchmarks/bound_flow_oracle[_expressions].md)")
    args = p.parse_args(argv)
    from facegeo.corpus import Corpus

    t0 = time.perf_counter()
    _CTX["corpus"] = Corpus.load()
    jobs = [(1000 + k, kind, args.noise, args.family) for kind in args.kinds for k in range(args.test)]
    if args.output is None:
        suffix = "" if args.family == "controls" else f"_{args.family}"
        args.output = Path(f"out/benchmarks/bound_flow_oracle{suffix}.md")
    if args.jobs > 1:         # forked before this process makes any GL context
        import multiprocessing

        with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
            rows = []
            for i, r in enumerate(pool.imap(oracle_scene, jobs), 1):
                rows.append(r)
                print(f"  {i}/{len(jobs)} {r['kind']} {r['seed']}: {r['flow']:.3f} ({r['gtflow']:.2f} px)", flush=True)
    else:
        rows = [oracle_scene(j) for j in jobs]
    lines = [f"# Oracle flow error at {args.noise:g} px: the generator with the true identity and cameras", "",
             f"Unknowns: {args.family} (module docstring).", "",
             f"Command: `python benchmarks/bound_flow_oracle.py --test {args.test} --kinds {' '.join(args.kinds)}"
             f" --noise {args.noise:g} --family {args.family}`", "",
             "| kind | scenes | flow EPE / true (mean of scenes) | pooled | median | share <= 0.2 | EPE px | true px |",
             "|---|---|---|---|---|---|---|---|"]
    for kind in args.kinds:
        r = [x for x in rows if x["kind"] == kind]
        m = summarise(r, GOAL)
        lines.append(f"| {kind} | {len(r)} | {m['flow']:.3f} | {m['pooled']:.3f} | {m['median']:.3f} | "
                     f"{m['under_goal']:.2f} | {m['epe']:.2f} | {m['gtflow']:.2f} |")
    lines += ["", "Per scene (seed: fraction / true flow px): " + "; ".join(
        f"{x['kind']} {x['seed']}: {x['flow']:.3f} / {x['gtflow']:.2f}" for x in rows), "",
              f"Runtime {time.perf_counter() - t0:.0f} s."]
    write_report(args.output, "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
