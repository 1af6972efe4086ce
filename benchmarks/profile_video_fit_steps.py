"""CPU cost of each step of one video-fit iteration (issue 15 benchmark goal), at the start of a fit.

    python benchmarks/profile_video_fit_steps.py TRACK.npy [--model corpus|sfm] [--kind mixture|tensor]
                                                 [--trace] [--cold] [--mesh-tol MM]

``--trace``: instead, one whole fit of the track, and per iteration its energy by term (data, smooth,
prior), the decrease bought by each kind of step (camera, contour re-matching, joint, chord,
identity, expression), the jaw points (and frames) that each re-matching moved, and the RMS move of
the faces' landmark and contour vertices (mm, model space: what ``mesh_tol`` of
:func:`facegeo.fit.fit_video` tests). ``--cold``: without the coarse start; ``--mesh-tol``: that
keyword of the fit (default: the module's); ``--coarse-clip``: instead, the fit of the coarse clip
alone (:func:`facegeo.fit.video._coarse_frames`, as the coarse start fits it: tolerances ``COARSE_TOL``,
``COARSE_MESH_TOL``).

``TRACK.npy``: a (F, 68, 2) landmark track, e.g. the one ``bench_video_fit.py --track`` saves. Each
step of :mod:`facegeo.fit.video` is called at the start state (closed-form cameras, the prior's
identity and expressions; the chord step with the factors of one joint step there) and timed in CPU seconds (``time.process_time``), min of 5 calls: on a
shared machine the minimum is the steadier figure. BLAS on one thread.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("track", type=Path)
    ap.add_argument("--model", default="corpus", choices=["corpus", "sfm"])
    ap.add_argument("--kind", default="mixture", choices=["mixture", "tensor"])
    ap.add_argument("--trace", action="store_true", help="trace one whole fit, iteration by iteration")
    ap.add_argument("--cold", action="store_true", help="with --trace: no coarse start")
    ap.add_argument("--mesh-tol", type=float, default=None, help="with --trace: fit_video's mesh_tol (mm)")
    ap.add_argument("--coarse-clip", action="store_true",
                    help="with --trace: trace the coarse clip's own fit (the start of a coarse-start fit)")
    args = ap.parse_args(argv)
    if args.trace:
        return trace(args)

    from eval_video_fit import models_of

    import facegeo.fit.video as vf
    from facegeo.fit._solver import check_weights, landmark_rows, prior_scale
    from facegeo.fit.defaults import TUNED, resolve

    models, tensor, definition, _ = models_of(args.model)
    x = np.load(args.track)
    rows = landmark_rows(definition)
    if args.kind == "mixture":
        names = ["neutral"] + [n for n in models if n != "neutral"]
        bil = vf._mixture_parts(models, names, rows)
    else:
        bil = vf._tensor_parts(tensor, rows)
    lam = resolve(f"video_{args.kind}", args.model, smooth=None, smooth2=None, prior_identity=None,
                  prior_expression=None, weights=TUNED, prior_bound=None)
    lam["prior_bound"] = lam["prior_bound"] or 0.0          # the mixture kind's stored bound; the tensor has none
    w = check_weights(lam["weights"])
    frames = vf._Frames(x, np.isfinite(x).all(axis=(1, 2)), w, rows, "closest")
    scale = prior_scale(bil.means, rows, w)
    gamma, b = bil.gamma0.copy(), np.tile(bil.b0, (len(x), 1))
    base, mm = bil.deform(gamma)
    vf._initial_cameras(frames, base + mm @ bil.b0)
    energy, maps = vf._Energy(bil, frames, lam, scale), vf._identity_maps(bil, rows)
    pts = vf._landmark_points(bil, frames, gamma, b)
    params = frames.params.copy()
    chord = vf._joint_step(bil, frames, gamma, b, lam, scale, energy, np.inf, 1e-3, maps)[-1]
    frames.params[:] = params
    r = vf._weighted_residuals(bil, frames, gamma, b)
    steps = {
        "energy": lambda: energy(gamma, b),
        "contour re-matching": lambda: vf._contour_step(frames, bil, gamma, b),
        "camera step": lambda: vf._camera_step(frames, pts),
        "linearisation": lambda: vf._linearise(bil, frames, gamma, b, maps, with_cameras=True),
        "joint step (1 try)": lambda: vf._joint_step(bil, frames, gamma, b, lam, scale, energy, -1.0, 1e-3,
                                                     maps, tries=1),
        "expression step": lambda: vf._expression_step(bil, frames, gamma, b, lam, scale, len(x), energy),
        "weighted residuals": lambda: vf._weighted_residuals(bil, frames, gamma, b),
        "chord step": lambda: vf._chord_step(bil, frames, chord, gamma, b, lam, scale, energy, -1.0, r),
        "start cameras": lambda: vf._initial_cameras(frames, base + mm @ bil.b0),
    }
    print(f"{len(x)} frames, {args.model} {args.kind}, load {os.getloadavg()[0]:.1f}")
    for name, step in steps.items():
        times = []
        for _ in range(5):
            frames.params[:] = params
            frames.jaw_ref = None              # every frame re-matched (the fit skips still frames later)
            t = time.process_time()
            step()
            times.append(time.process_time() - t)
        print(f"  {name:22s} {1e3 * min(times):8.1f} ms CPU (min of 5)")
    return 0


def trace(args) -> int:
    """One fit of the track with the re-matching and the iterations watched (module docstring)."""
    import warnings

    from eval_video_fit import models_of

    import facegeo.fit.video as vf

    models, tensor, definition, _ = models_of(args.model)
    x = np.load(args.track)
    model = tensor if args.kind == "tensor" else models
    moves, shapes, depth = [], [], {"coarse": 0}
    contour_step, coarse_start = vf._contour_step, vf._coarse_start

    def watched_contour(frames, m, gamma, b):
        before = frames.sel.copy()
        contour_step(frames, m, gamma, b)
        if not depth["coarse"]:
            changed = frames.sel != before
            moves.append((int(changed.sum()), int(changed.any(axis=1).sum())))
            shapes.append(vf._rows_at(m, gamma, b[frames.idx], np.arange(m.c.shape[0])))

    def watched_coarse(*a, **k):
        depth["coarse"] += 1
        try:
            return coarse_start(*a, **k)
        finally:
            depth["coarse"] -= 1

    vf._contour_step, vf._coarse_start = watched_contour, watched_coarse
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            t = time.process_time()
            if args.coarse_clip:                         # as _coarse_start fits it
                x = x[vf._coarse_frames(np.arange(len(x)))]
                fit = vf.fit_video(x, model, definition, kind=args.kind, family=args.model, coarse=False,
                                   tol=vf.COARSE_TOL, mesh_tol=vf.COARSE_MESH_TOL if args.mesh_tol is None
                                   else args.mesh_tol)
            else:
                fit = vf.fit_video(x, model, definition, kind=args.kind, family=args.model, coarse=not args.cold,
                                   mesh_tol=args.mesh_tol)
            cpu = time.process_time() - t
    finally:
        vf._contour_step, vf._coarse_start = contour_step, coarse_start
    start = "coarse clip, cold" if args.coarse_clip else "cold" if args.cold else "coarse"
    print(f"{len(x)} frames, {args.model} {args.kind}, {start} start: {fit.iterations} "
          f"iterations, converged {fit.converged}, energy {fit.energies[0]['total']:.6g} -> "
          f"{fit.energies[-1]['total']:.6g}, {cpu:.2f} s CPU (traced), load {os.getloadavg()[0]:.1f}")
    print("iteration  total  data  smooth  prior | decrease by step kind | jaw points (frames) moved per "
          "re-matching | face move mm RMS (since the previous iteration's first re-matching)")
    k, prev, first_shape = 1, fit.energies[0], None          # moves[0]: the re-matching before "start"
    for it in range(1, fit.iterations + 1):
        gains, jaw, move = {}, [], ""
        for e in (e for e in fit.energies if e["iteration"] == it):
            step = "chord" if e["step"] == "joint" and "joint" in gains else e["step"]    # the joint step comes first
            gains[step] = gains.get(step, 0.0) + prev["total"] - e["total"]
            if e["step"] == "contour" and k < len(moves):
                if not jaw:
                    if first_shape is not None:
                        d = shapes[k] - first_shape
                        move = f"{np.sqrt(np.mean(np.sum(d * d, axis=2))):.4f}"
                    first_shape = shapes[k]
                jaw.append(moves[k])
                k += 1
            prev = e
        print(f"{it:4d}  {prev['total']:.6g}  {prev['data']:.6g}  {prev['smooth']:.4g}  {prev['prior']:.5g} | "
              + " ".join(f"{s_} {g:.4g}" for s_, g in gains.items()) + " | "
              + " ".join(f"{a}({b_})" for a, b_ in jaw[:6]) + (" ..." if len(jaw) > 6 else "") + f" | {move}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
