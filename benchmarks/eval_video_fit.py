"""Ground-truth comparison of the video fit (issue 15): Algorithm 8 against per-frame fits and a first-frame identity.

    python benchmarks/eval_video_fit.py [--models corpus sfm] [--trajectories smile mixed] [--frames 80]
                                        [--test 2] [--validation 1] [--tune] [--kinds tensor mixture]
                                        [--noise 1] [--outliers 0.02] [--jobs 2] [--output out/benchmarks/eval_video_fit.md]

Scenes (:mod:`facegeo.testing.video_scenes`): one identity no model was built from per clip, a known
smooth expression trajectory (``smile``: neutral -> smile -> neutral; ``mixed``: smooth curves
through two or three expressions) and a slowly moving head (yaw within +-25 deg), ``--frames``
frames at 256 x 256; the tracks are the exact landmarks plus ``--noise`` px Gaussian noise and
``--outliers`` of the points moved by 15 px (:func:`~facegeo.testing.video_scenes.noisy_track`).
Test scenes use seeds 1000+k, validation scenes 3000+k. Models: the corpus's per-expression models
and their tensor (:func:`facegeo.fit.video.tensor_of_models`), or the SFM's (the CLI's ``--model
sfm``: 64 sampled identities), with the family's defaults of :mod:`facegeo.fit.defaults`.

Methods, each with the ``tensor`` and the ``mixture`` model (``--kinds``):

- ``video``: :func:`facegeo.fit.fit_video` (one identity, per-frame expressions and cameras,
  temporal smoothness);
- ``per-frame``: every frame fitted alone with the same model (tensor: :func:`facegeo.fit.fit_tensor`
  on one photo; mixture: :func:`facegeo.fit.fit_joint_mixture` of the frame with itself, which is one
  photo's posterior, no style offset), each frame its own identity;
- ``first-frame``: the identity fitted on frame 0 alone as above, then every frame's camera and
  expression with that identity held (``fit_video(..., identity=..., smooth=0, smooth2=0)``: no
  temporal terms), the approximation of Dale et al.

Metrics per clip (means over frames; mm, model space, no alignment: every fit and the truth share
the identity space): ``mesh`` the RMS vertex distance to the true mesh; ``expr`` the RMS distance of
the fitted change since frame 0 to the true change (the expression part; every clip starts
neutral); ``jitter`` the mean over frames and vertices of ``|v_t+1 - 2 v_t + v_t-1|`` (the truth's
own value in column ``truth``); ``rms`` the landmark RMS (px).

``--tune``: first the identity prior (per frame, :data:`IDENTITY_FACTORS` times the single-photo
fits' value) and the smoothness weights of the video fit (``smooth``, ``smooth2``, a small grid) are chosen per model family and kind on the validation scenes: the least sum of the mean mesh
and expression errors among the settings whose jitter is at most twice the true motion's own
(:func:`choose`; by the errors alone the weakest smoothing wins, with a jitter ten times the
truth's: the errors are mostly the model's misfit of an identity and expressions it does not hold), and
compared with the stored defaults (a table; the stored values change only by editing
:mod:`facegeo.fit.defaults`); the test table then uses the stored values. BLAS on one thread,
clips in ``--jobs`` processes. Seeded: the same command prints the same table (times aside).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import itertools  # noqa: E402
import multiprocessing  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from facegeo.fileio import write_report  # noqa: E402
from facegeo.fit.defaults import fit_defaults  # noqa: E402
from facegeo.testing.video_scenes import CLIP_METHODS as METHODS, clip_metrics as metrics, fit_clip  # noqa: E402
SMOOTH_GRID = tuple(itertools.product((5e-4, 5e-3, 5e-2), (0.0, 0.5)))
IDENTITY_FACTORS = (0.1, 0.3, 1.0)
JITTER_BOUND = 2.0     # tuning: only settings whose jitter is at most this times the true motion's


def choose(mean: dict):
    """The setting of least mean mesh + expr error among those whose jitter is at most
    :data:`JITTER_BOUND` times the truth's (all settings if none is); ``mean``: setting ->
    (mesh, expr, jitter, truth jitter)."""
    smooth = [k for k in mean if mean[k][2] <= JITTER_BOUND * mean[k][3]] or list(mean)
    return min(smooth, key=lambda k: mean[k][0] + mean[k][1])     # times the family's single-photo identity prior (tensor / mixture fits)
_MODELS: dict = {}


def models_of(name: str):
    """``(models dict, tensor, definition, sfm or None)`` of a model family, loaded once per process."""
    if name not in _MODELS:
        from facegeo.fit.video import tensor_of_models

        if name == "corpus":
            from facegeo.corpus import corpus_models

            models, _, definition = corpus_models()
            sfm = None
        else:
            from facegeo.models.sfm import load_sfm

            sfm = load_sfm(n_identities=64)
            models, definition = sfm.expression_models, sfm.landmarks
        _MODELS[name] = (models, tensor_of_models(models), definition, sfm)
    return _MODELS[name]


def scene_of(name: str, seed: int, trajectory: str, frames: int):
    from facegeo.testing.video_scenes import make_video_scene

    return make_video_scene(seed, name, frames=frames, trajectory=trajectory, sfm=models_of(name)[3])


def fitted_meshes(method: str, kind: str, x, name: str, params: dict | None = None):
    models, tensor, definition, _ = models_of(name)
    return fit_clip(method, kind, x, models, tensor, definition, family=name, params=params)


def run_clip(job):
    """One clip with several ``(method, kind, params)`` runs: ``[(run, metrics), ...]`` (the scene built once)."""
    name, seed, trajectory, frames, noise, outliers, runs = job
    from facegeo.testing.video_scenes import noisy_track

    scene = scene_of(name, seed, trajectory, frames)
    x = noisy_track(scene, sigma=noise, outlier_rate=outliers)
    results = []
    for method, kind, params in runs:
        t = time.perf_counter()
        meshes, rms = fitted_meshes(method, kind, x, name, params)
        out = metrics(meshes, scene)
        out.update(rms=float(np.nanmean(rms)), seconds=time.perf_counter() - t)
        results.append(((name, trajectory, kind, method, params), out))
    return results


FRANCK_CHECK = ((0, 1000), (1000, 2000))
"""franck.webm frame ranges of the real-track check of ``--bound`` (the clips of ``bench_video_fit.py --franck``)."""


def bound_grid(args, pool) -> list[str]:
    """``--bound``: the mixture kind's ``prior_bound`` over the given values on the validation clips
    (seeds 3000+k, every model family and trajectory; mean mesh / expr / jitter), then on the real
    tracks of :data:`FRANCK_CHECK` with the corpus models: iterations, converged, landmark rms, the
    mean sum of the negative weights per frame, and how well the smile weights (``smile`` +
    ``asym_smile``) separate the hand-labelled smiling from the neutral frames of the labels'
    validation half (``eval_model_selection.split``): the AUC. Returns the report's lines."""
    from eval_model_selection import LABELS, SMILES, split

    from facegeo.fit import fit_video
    from facegeo.paths import shared_data_dir

    values = [float(v) for v in args.bound]
    lines = ["## prior_bound of the mixture kind on validation clips (seeds 3000+k) and franck.webm", "",
             "| model | prior_bound | mesh | expr | jitter | truth jitter | s/clip |",
             "|---|---|---|---|---|---|---|"]
    for name in args.models:
        jobs = [(name, 3000 + k, tr, args.frames, args.noise, args.outliers,
                 [("video", "mixture", {"prior_bound": v}) for v in values])
                for tr in args.trajectories for k in range(args.validation)]
        score = {}
        for run, out in _map(pool, jobs):
            score.setdefault(run[-1]["prior_bound"], []).append(out)
        for v in values:
            m = {q: float(np.mean([o[q] for o in score[v]])) for q in ("mesh", "expr", "jitter", "truth", "seconds")}
            lines.append(f"| {name} | {v:g} | {m['mesh']:.4f} | {m['expr']:.4f} | {m['jitter']:.4f} | "
                         f"{m['truth']:.4f} | {m['seconds']:.1f} |")
            print(lines[-1], flush=True)
    data = shared_data_dir()
    if data is None or not (data / "video" / "franck.webm").is_file():
        return lines + ["", "(franck check skipped: no shared data)", ""]
    import json
    import warnings

    from facegeo.video.track import track_video

    labels = json.loads(LABELS.read_text())["labels"]
    val = set(split(labels)[0])
    models, _, definition, _ = models_of("corpus")
    lines += ["", "| franck frames | prior_bound | iterations | converged | landmark rms px | negative weight sum "
              "per frame | smile AUC (labelled validation frames) |", "|---|---|---|---|---|---|---|"]
    for start, stop in FRANCK_CHECK:
        x = track_video(data / "video" / "franck.webm", start=start, stop=stop, progress=False).landmarks
        frames = [f for f in sorted(val) if start <= f < stop]
        smile = np.array([labels[str(f)] == "smile" for f in frames])
        for v in values:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                fit = fit_video(x, models, definition, kind="mixture", prior_bound=v)
            w = sum(fit.expressions[:, fit.names.index(n)] for n in SMILES if n in fit.names)
            score = w[np.array(frames) - start]
            pos, neg = score[smile], score[~smile]
            auc = float(np.mean(pos[:, None] > neg[None, :]) + 0.5 * np.mean(pos[:, None] == neg[None, :])) \
                if len(pos) and len(neg) else float("nan")
            lines.append(f"| {start}-{stop - 1} ({int(smile.sum())} smile / {int((~smile).sum())} neutral) | {v:g} | "
                         f"{fit.iterations} | {fit.converged} | {np.nanmean(fit.rms):.3f} | "
                         f"{np.minimum(fit.expressions, 0).sum(1).mean():.3f} | {auc:.3f} |")
            print(lines[-1], flush=True)
    return lines + [""]


def _map(pool, jobs):
    done = pool.map(run_clip, jobs, chunksize=1) if pool is not None else [run_clip(j) for j in jobs]
    return [r for clip in done for r in clip]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", default=["corpus", "sfm"], choices=["corpus", "sfm"])
    ap.add_argument("--trajectories", nargs="+", default=["smile", "mixed"], choices=["smile", "mixed"])
    ap.add_argument("--kinds", nargs="+", default=["tensor", "mixture"], choices=["tensor", "mixture"])
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--frames", type=int, default=80)
    ap.add_argument("--test", type=int, default=2, help="test clips per model and trajectory (seeds 1000+k)")
    ap.add_argument("--validation", type=int, default=1, help="validation clips per model and trajectory (3000+k)")
    ap.add_argument("--tune", action="store_true", help="choose the smoothness weights on the validation clips")
    ap.add_argument("--bound", type=float, nargs="+", default=None, metavar="W",
                    help="choose prior_bound of the mixture kind among these values on the validation clips "
                         "(and the franck check; the test table then uses the stored value)")
    ap.add_argument("--noise", type=float, default=1.0)
    ap.add_argument("--outliers", type=float, default=0.02)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--output", default="out/benchmarks/eval_video_fit.md")
    args = ap.parse_args(argv)
    if args.models == ["sfm"] or "sfm" in args.models:
        from facegeo.models.sfm import sfm_dir

        if sfm_dir() is None:
            print("Surrey Face Model data not found: --models corpus only", file=sys.stderr)
            args.models = [m for m in args.models if m != "sfm"]
    pool = multiprocessing.get_context("fork").Pool(args.jobs) if args.jobs > 1 else None
    lines = [f"# Video fit against per-frame and first-frame-identity fits ({args.frames} frames, 256 px, "
             f"{args.noise:g} px noise, {100 * args.outliers:g} % outliers of 15 px)", ""]
    t0 = time.time()
    if args.tune:
        lines += ["## Identity prior and smoothness chosen on validation clips (least mean mesh + expr error, mm, "
                  "among jitter <= 2 x the truth's)", "",
                  "| model | kind | prior_identity | smooth | smooth2 | mesh | expr | jitter | stored (same order) | "
                  "stored mesh / expr / jitter |", "|---|---|---|---|---|---|---|---|---|---|"]
        for name, kind in itertools.product(args.models, args.kinds):
            stored = fit_defaults(f"video_{kind}", name)
            single = fit_defaults("tensor" if kind == "tensor" else "mixture", name)
            base = single["prior_identity" if kind == "tensor" else "prior"]
            grid = [(float(f"{base * f:.3g}"), a, b) for f in IDENTITY_FACTORS for a, b in SMOOTH_GRID]
            key = (stored["prior_identity"], stored["smooth"], stored["smooth2"])
            if key not in grid:
                grid.append(key)
            jobs = [(name, 3000 + k, tr, args.frames, args.noise, args.outliers,
                     [("video", kind, {"prior_identity": g, "smooth": a, "smooth2": b}) for g, a, b in grid])
                    for tr in args.trajectories for k in range(args.validation)]
            score = {}
            for run, out in _map(pool, jobs):
                p = run[-1]
                score.setdefault((p["prior_identity"], p["smooth"], p["smooth2"]), []).append(out)
            mean = {k: tuple(np.mean([o[q] for o in v]) for q in ("mesh", "expr", "jitter", "truth"))
                    for k, v in score.items()}
            for k in sorted(mean):
                print(f"  {name} {kind} {k}: mesh {mean[k][0]:.3f} expr {mean[k][1]:.3f} jitter {mean[k][2]:.4f} "
                      f"truth {mean[k][3]:.4f}", flush=True)
            best = choose(mean)
            lines.append(f"| {name} | {kind} | {best[0]:g} | {best[1]:g} | {best[2]:g} | {mean[best][0]:.3f} | "
                         f"{mean[best][1]:.3f} | {mean[best][2]:.4f} | {key[0]:g} / {key[1]:g} / {key[2]:g} | "
                         f"{mean[key][0]:.3f} / {mean[key][1]:.3f} / {mean[key][2]:.4f} |")
            print(lines[-1], flush=True)
        lines.append("")
    if args.bound:
        lines += bound_grid(args, pool)
    lines += ["## Test clips (seeds 1000+k; means over clips)", "",
              "| model | trajectory | kind | method | mesh mm | expr mm | jitter mm | truth jitter | landmark rms px | s/clip |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    jobs = [(name, 1000 + k, tr, args.frames, args.noise, args.outliers,
             [(method, kind, None) for kind in args.kinds for method in args.methods])
            for name in args.models for tr in args.trajectories for k in range(args.test)]
    table: dict = {}
    for run, out in _map(pool, jobs) if args.test > 0 else ():
        table.setdefault(run[:4], []).append(out)
    verdicts = []
    for name in args.models:
        for tr in args.trajectories:
            for kind in args.kinds:
                means = {}
                for method in args.methods if args.test > 0 else ():
                    rows = table[(name, tr, kind, method)]
                    m = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
                    means[method] = m
                    lines.append(f"| {name} | {tr} | {kind} | {method} | {m['mesh']:.3f} | {m['expr']:.3f} | "
                                 f"{m['jitter']:.4f} | {m['truth']:.4f} | {m['rms']:.2f} | {m['seconds']:.1f} |")
                if "video" in means and len(means) > 1:
                    others = [k for k in means if k != "video"]
                    wins = all(means["video"][q] < means[o][q] for o in others for q in ("mesh", "jitter"))
                    verdicts.append(f"- {name} / {tr} / {kind}: the video fit "
                                    f"{'beats' if wins else 'does NOT beat'} {' and '.join(others)} on mesh error "
                                    f"and jitter")
    lines += ["", *verdicts, "", f"({time.time() - t0:.0f} s; `python benchmarks/eval_video_fit.py "
                                 f"{' '.join(argv if argv is not None else sys.argv[1:])}`)"]
    if pool is not None:
        pool.close()
    write_report(args.output, "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
