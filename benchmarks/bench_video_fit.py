"""Speed of the video fit (issue 15): a 1000-frame track with given landmarks, against single fits per frame.

    python benchmarks/bench_video_fit.py [--frames 1000] [--kind tensor|mixture] [--model corpus|sfm]
                                         [--single-frames 50] [--repeat 1]

The track: a ground-truth clip (:mod:`facegeo.testing.video_scenes`, seed 1000, ``mixed``
trajectory, 256 px) of ``--frames`` frames with 1 px landmark noise (building it is not timed).
Printed side by side, in the same run: the wall time of :func:`facegeo.fit.fit_video` (best of
``--repeat``), its cost per frame and per iteration, and the time per frame of one-photo fits of
the same model (:func:`facegeo.fit.fit_tensor` on one frame, or :func:`facegeo.fit.fit_joint_mixture`
of the frame with itself), measured on ``--single-frames`` of the frames. Goal (issue 15): the
1000-frame video fit within 1 s. BLAS on one thread.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

GOAL_S = 1.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--kind", default="tensor", choices=["tensor", "mixture"])
    ap.add_argument("--model", default="corpus", choices=["corpus", "sfm"])
    ap.add_argument("--single-frames", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args(argv)

    from eval_video_fit import models_of, scene_of

    from facegeo.fit import fit_joint_mixture, fit_tensor, fit_video
    from facegeo.testing.video_scenes import noisy_track

    models, tensor, definition, _ = models_of(args.model)
    t = time.perf_counter()
    scene = scene_of(args.model, 1000, "mixed", args.frames)
    x = noisy_track(scene, sigma=1.0, outlier_rate=0.0)
    print(f"clip: {args.frames} frames built in {time.perf_counter() - t:.1f} s (not timed below)")
    model = tensor if args.kind == "tensor" else models
    best, fit = np.inf, None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for _ in range(max(args.repeat, 1)):
            t = time.perf_counter()
            fit = fit_video(x, model, definition, kind=args.kind, family=args.model)
            best = min(best, time.perf_counter() - t)
        picks = np.linspace(0, args.frames - 1, min(args.single_frames, args.frames)).astype(int)
        t = time.perf_counter()
        for k in picks:
            if args.kind == "tensor":
                fit_tensor([x[k]], tensor, definition, family=args.model)
            else:
                fit_joint_mixture(x[k], x[k], models, definition, family=args.model, prior_style=None)
        single = (time.perf_counter() - t) / len(picks)
    print(f"video fit ({args.kind}, {args.model}): {best:.3f} s for {args.frames} frames = {1e3 * best / args.frames:.3f} "
          f"ms/frame; {fit.iterations} iterations ({1e3 * best / fit.iterations:.1f} ms each), converged {fit.converged}")
    print(f"single fit per frame ({'fit_tensor' if args.kind == 'tensor' else 'fit_joint_mixture'}): "
          f"{1e3 * single:.1f} ms/frame -> {single * args.frames:.1f} s for {args.frames} frames "
          f"({single * args.frames / best:.1f}x the video fit)")
    print(f"goal <= {GOAL_S:g} s for 1000 frames: {'met' if best * 1000 / args.frames <= GOAL_S else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
