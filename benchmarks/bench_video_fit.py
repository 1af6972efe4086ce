"""Speed of the video fit (issue 15): a 1000-frame track with given landmarks, against single fits per frame.

    python benchmarks/bench_video_fit.py [--frames 1000] [--kind both|auto|tensor|mixture] [--model corpus|sfm|both]
                                         [--single-frames 50] [--repeat 1] [--track FILE.npy] [--franck START]
                                         [--video franck|cap12_edit] [--cold]

The goal's command (both model families, each with its default kind, best of 3, tracks cached)::

    python benchmarks/bench_video_fit.py --model both --kind auto --single-frames 0 --repeat 3 --track /tmp/x.npy

The track: a ground-truth clip (:mod:`facegeo.testing.video_scenes`, seed 1000, ``mixed``
trajectory, 256 px) of ``--frames`` frames with 1 px landmark noise (building it is not timed).
Printed side by side, in the same run: the wall time of :func:`facegeo.fit.fit_video` (best of
``--repeat``), its cost per frame and per iteration, and the time per frame of one-photo fits of
the same model (:func:`facegeo.fit.fit_tensor` on one frame, or :func:`facegeo.fit.fit_joint_mixture`
of the frame with itself), measured on ``--single-frames`` of the frames (0: skipped). ``--kind both``
(the default) times the tensor and the mixture kind one after the other, ``auto`` the family's
default (:data:`facegeo.fit.defaults.VIDEO_KIND`). Wall and CPU seconds (``time.process_time``)
and the load average are printed: on a shared machine the CPU time is the steadier figure.
``--track FILE.npy``: the noisy track is read from FILE if it exists, else built and saved there
(building 1000 frames takes one to three minutes); with ``--model both`` the family's name goes before
the suffix (``/tmp/x_corpus.npy``, ``/tmp/x_sfm.npy``). ``--model both`` runs the corpus and then the
Surrey Face Model (skipped with a note when its data is absent). ``--franck START``: the track
is instead the real one of franck.webm frames START .. START + frames - 1 (:func:`facegeo.video.track.track_video`,
cached; tracking is not timed), the landmarks a user's ``facegeo edit-video`` fits; ``--video cap12_edit``
takes that video of the shared data instead of franck. ``--cold``: the fit without its coarse start
(``fit_video(..., coarse=False)``, the fit before it had one), to compare in the same run.
``--base CHECKOUT``: a same-run A/B against another checkout's video fit: that checkout's
``facegeo/fit/video.py`` is loaded as a module of this package (its relative imports then resolve to
this checkout's other modules, so it is a fair base only when the two checkouts differ in that file,
as /work/base10 and branch h29 of session 10 do, apart from defaults the base's code does not read),
and every repeat runs both fits interleaved (the order alternating); printed: both lines, the CPU
ratio this / base and the relative difference of the final energies.
Goal (issue 15): the 1000-frame video fit within 1 s. BLAS on one thread.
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
    ap.add_argument("--kind", default="both", choices=["both", "auto", "tensor", "mixture"])
    ap.add_argument("--model", default="corpus", choices=["corpus", "sfm", "both"])
    ap.add_argument("--single-frames", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--track", type=Path, default=None)
    ap.add_argument("--franck", type=int, default=None, metavar="START",
                    help="fit the real track of franck.webm frames START.. instead of a rendered clip")
    ap.add_argument("--video", default="franck", help="with --franck: another video of the shared data's video/ "
                    "folder (its name without .webm, e.g. cap12_edit)")
    ap.add_argument("--cold", action="store_true", help="fit_video(..., coarse=False): no coarse start")
    ap.add_argument("--base", type=Path, default=None, metavar="CHECKOUT",
                    help="also time CHECKOUT's facegeo/fit/video.py, interleaved (module docstring)")
    args = ap.parse_args(argv)
    args.base_fit = None if args.base is None else _base_fit_video(args.base)

    from facegeo.models.sfm import sfm_dir

    families = ["corpus", "sfm"] if args.model == "both" else [args.model]
    if args.model == "both" and sfm_dir() is None:
        print("Surrey Face Model data not found: corpus only")
        families = ["corpus"]
    met, runs = True, []
    for family in families:
        track = args.track
        if track is not None and args.model == "both":
            track = track.with_name(f"{track.stem}_{family}{track.suffix}")
        family_met, kinds = _bench_family(args, family, track)
        met &= family_met
        runs += [f"{family} {kind}" for kind in kinds]
    print(f"goal <= {GOAL_S:g} s for 1000 frames: {'met' if met else 'NOT met'} ({', '.join(runs)}; wall time)")
    return 0


def _bench_family(args, family: str, track):
    """The track of one model family (built or read) and its kinds' timings: ``(goal met, kinds)``."""
    from eval_video_fit import models_of, scene_of

    from facegeo.fit.defaults import VIDEO_KIND
    from facegeo.testing.video_scenes import noisy_track

    models, tensor, definition, _ = models_of(family)
    t = time.perf_counter()
    if args.franck is not None:
        from facegeo.paths import shared_data_dir
        from facegeo.video.track import track_video

        data = shared_data_dir()
        video = f"{args.video}.webm"
        if data is None or not (data / "video" / video).is_file():
            raise SystemExit(f"shared data (video/{video}) not found; set FACEGEO_DATA")
        x = track_video(data / "video" / video, start=args.franck, stop=args.franck + args.frames,
                        progress=False).landmarks
        if len(x) != args.frames or not np.isfinite(x).all():
            raise SystemExit(f"{video} frames {args.franck}..: {len(x)} frames, "
                             f"{int(np.isfinite(x[:, 0, 0]).sum())} with a face (expected {args.frames}, all)")
        print(f"clip ({family}): the track of {video} frames {args.franck}-{args.franck + args.frames - 1} "
              f"({time.perf_counter() - t:.1f} s, not timed below)")
    elif track is not None and track.exists():
        x = np.load(track)
        if x.shape != (args.frames, 68, 2):
            raise SystemExit(f"{track}: holds a track of shape {x.shape}, not ({args.frames}, 68, 2)")
        print(f"clip ({family}): {args.frames} frames read from {track}")
    else:
        scene = scene_of(family, 1000, "mixed", args.frames)
        x = noisy_track(scene, sigma=1.0, outlier_rate=0.0)
        if track is not None:
            np.save(track, x)
        print(f"clip ({family}): {args.frames} frames built in {time.perf_counter() - t:.1f} s (not timed below)")
    kinds = {"both": ["tensor", "mixture"], "auto": [VIDEO_KIND[family]]}.get(args.kind, [args.kind])
    met = True
    for kind in kinds:
        met &= _bench_kind(args, family, kind, x, models, tensor, definition)
    return met, kinds


def _base_fit_video(checkout: Path):
    """``fit_video`` of ``checkout``'s ``facegeo/fit/video.py``, loaded as ``facegeo.fit._video_base``."""
    import importlib.util

    import facegeo.fit

    src = Path(checkout) / "facegeo" / "fit" / "video.py"
    if not src.is_file():
        raise SystemExit(f"{checkout}: no facegeo/fit/video.py there")
    spec = importlib.util.spec_from_file_location(f"{facegeo.fit.__name__}._video_base", src)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module.fit_video


def _bench_kind(args, family, kind, x, models, tensor, definition) -> bool:
    """Time one kind's video fit and its single fits per frame; True if the wall time meets the goal."""
    from facegeo.fit import fit_joint_mixture, fit_tensor, fit_video

    model = tensor if kind == "tensor" else models
    versions = {"": fit_video} if args.base_fit is None else {"": fit_video, "base ": args.base_fit}
    best = {v: [np.inf, np.inf, None] for v in versions}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        load = os.getloadavg()[0]
        for k in range(max(args.repeat, 1)):
            for v in (list(versions) if k % 2 == 0 else list(versions)[::-1]):
                t, c = time.perf_counter(), time.process_time()
                fit = versions[v](x, model, definition, kind=kind, family=family, coarse=not args.cold)
                wall, cpu = time.perf_counter() - t, time.process_time() - c
                best[v] = [min(best[v][0], wall), min(best[v][1], cpu), fit]
        for v in versions:
            wall, cpu, fit = best[v]
            print(f"{v}video fit ({kind}, {family}, load {load:.1f}): {wall:.3f} s wall, {cpu:.3f} s CPU for "
                  f"{args.frames} frames = {1e3 * wall / args.frames:.3f} ms/frame; {fit.iterations} iterations "
                  f"({1e3 * wall / fit.iterations:.1f} ms wall, {1e3 * cpu / fit.iterations:.1f} ms CPU each), "
                  f"converged {fit.converged}, energy {fit.energies[-1]['total']:.6g}")
        if args.base_fit is not None:
            this, base = best[""], best["base "]
            print(f"  this / base: CPU {this[1] / base[1]:.2f}, wall {this[0] / base[0]:.2f}; final energy "
                  f"{this[2].energies[-1]['total'] / base[2].energies[-1]['total'] - 1:+.2e} relative "
                  f"(the mixture kind's energy includes this checkout's prior_bound term)")
        best, best_cpu, fit = best[""]
        if args.single_frames > 0:
            picks = np.linspace(0, args.frames - 1, min(args.single_frames, args.frames)).astype(int)
            t, c = time.perf_counter(), time.process_time()
            for k in picks:
                if kind == "tensor":
                    fit_tensor([x[k]], tensor, definition, family=family)
                else:
                    fit_joint_mixture(x[k], x[k], models, definition, family=family, prior_style=None)
            single, single_cpu = (time.perf_counter() - t) / len(picks), (time.process_time() - c) / len(picks)
            print(f"  single fit per frame ({'fit_tensor' if kind == 'tensor' else 'fit_joint_mixture'}): "
                  f"{1e3 * single:.1f} ms wall / {1e3 * single_cpu:.1f} ms CPU per frame -> {single * args.frames:.1f} s "
                  f"for {args.frames} frames ({single * args.frames / best:.1f}x the video fit)")
    return best * 1000 / args.frames <= GOAL_S


if __name__ == "__main__":
    raise SystemExit(main())
