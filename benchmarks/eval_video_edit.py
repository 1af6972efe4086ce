"""Video expression edits against ground truth (issue 15, "Edits against truth").

Scenes: :func:`facegeo.testing.video_scenes.make_video_scene` (identities no model was built
from: corpus generator seeds 1000+ for tests, 3000+ for validation, and SFM identities drawn from
its prior), the smile trajectory (neutral -> smile -> neutral) with the head turning slowly.
Edits: magnify (alpha 1.5) and suppress (alpha 0.5) over the whole clip. Truth: the render of
the scaled trajectory (the scene's controls times alpha, neutral = 0, through ``scene_vertices``)
under the same cameras, rendered as the input (``--truth``, :data:`TRUTHS`): ``fair`` (default:
3 x 3 supersampled, each frame shaded by its own surface, teeth fixed to the head behind the
lips) or ``point`` (the first truth: the albedo point-sampled at the pixel centres).

Methods, each scored by PSNR and SSIM (:mod:`facegeo.metrics`) over the face region (pixels
that show the face in the input or in the truth), averaged over the frames where the truth
differs from the input:

- ``edit``: :func:`facegeo.apps.video_edit.edit_video` (DTW + residual expression flow +
  boundary correction + compositing), with the lips (default; ``--no-lips``: without): rigid
  teeth between the inner lips, and the mouth alone taken from the DTW source (``--whole-face``:
  the whole face from it, as the thesis), registered onto the frame's own warp
  (``--mouth-shift``, 0: not registered; ``--mouth-motion``, ``--mouth-gain``: the module's
  constants of the registration) and kept only where it agrees with it on the lips
  (``--mouth-tolerance``, inf: always; ``--mouth-shift 0 --mouth-tolerance inf`` is the synthesis
  before the registration);
- ``flow only``: the same with ``dtw=False`` (each frame warped from itself by the flow from its
  fitted mesh to its desired mesh: no DTW, no residual; the lips' rigid teeth as the edit);
- ``2d landmarks``: a thin-plate-spline warp of each frame moving its landmarks by the change of
  the projected model landmarks (frame corners and edges fixed);
- ``unedited``: the input frame itself (what doing nothing scores).

Fits: ``oracle`` (the scene's true identity, controls and cameras: scores the synthesis alone)
and ``video`` (:func:`facegeo.fit.fit_video` of the noisy track, 1 px + 2 % outliers; needs it
on the branch). The edits use the mesh with its mouth closed (``--faces closed``, default;
``open``: the lips bound a hole). ``python benchmarks/eval_video_edit.py --scenes 2 --frames 40``
prints the table.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np

BACKGROUND = (40, 90, 140)
ALPHAS = (1.5, 0.5)
METHODS = ("edit", "flow only", "2d landmarks", "unedited")


@dataclass
class SceneFit:
    """The oracle fit of a scene: true identity, per-frame controls as 'expressions' and cameras."""

    scene: object
    kind: str = "oracle"

    @property
    def identity(self):
        return np.zeros(1)

    @property
    def expressions(self):
        return self.scene.controls

    @property
    def cameras(self):
        return self.scene.cameras

    @property
    def found(self):
        return np.ones(self.scene.frames, bool)

    def vertices(self, frame, *, identity=None, expression=None):
        from facegeo.testing.video_scenes import scene_vertices

        if expression is None:
            return self.scene.vertices[frame]
        return scene_vertices(self.scene, expression)


def landmark_vertices(definition, image_vertices, landmarks):
    """``(68,)`` vertex per landmark: the inner ones, and per jaw point the candidate nearest the landmark."""
    jaw = [int(c[np.argmin(np.linalg.norm(image_vertices[c, :2] - landmarks[j], axis=1))])
           for j, c in enumerate(definition.contour)]
    return np.r_[jaw, definition.inner].astype(np.int64)


def landmark_warp(frame, landmarks, moved):
    """2D baseline: ``frame`` warped so that ``landmarks (k, 2)`` move to ``moved (k, 2)`` (thin-plate spline).

    The backward map interpolates ``landmarks - moved`` at the moved points (scipy's RBF
    interpolator, thin-plate kernel), with the frame's corners and edge midpoints held still.
    """
    from scipy.interpolate import RBFInterpolator

    from facegeo.flow.fields import identity_map
    from facegeo.imageops import warp

    h, w = frame.shape[:2]
    xs, ys = np.linspace(0, w - 1, 5), np.linspace(0, h - 1, 5)
    edge = np.array([(x, y) for x in xs for y in ys if x in (0, w - 1) or y in (0, h - 1)])
    ok = np.isfinite(landmarks).all(1) & np.isfinite(moved).all(1)
    centres = np.r_[moved[ok], edge]
    disp = np.r_[landmarks[ok] - moved[ok], np.zeros_like(edge)]
    grid = identity_map((h, w))
    field = RBFInterpolator(centres, disp, kernel="thin_plate_spline", smoothing=0.0)(grid.reshape(-1, 2))
    return warp(frame, (grid + field.reshape(h, w, 2)).astype(np.float32), border="replicate")


TRUTHS = {"point": {}, "fair": {"appearance": "expressive", "supersample": 3}}
"""How the scenes and their truth are rendered: ``point`` (the albedo point-sampled at each pixel
centre: the first truth), ``fair`` (3 x 3 supersampled, shaded by each frame's own surface and
with a mouth interior showing teeth as the mouth opens: appearance that changes with the
expression, which only another source frame can supply)."""


def render(scene, truth="fair", vertices=None):
    """The scene's frames (or those of ``vertices``) rendered as ``TRUTHS[truth]`` says (no GL)."""
    from facegeo.testing.video_scenes import render_video_scene

    return render_video_scene(scene, vertices=vertices, background=BACKGROUND, backend="reference", **TRUTHS[truth])


def truth_video(scene, alpha, truth="fair"):
    from facegeo.testing.video_scenes import scene_vertices

    verts = np.stack([scene_vertices(scene, alpha * c) for c in scene.controls])
    return render(scene, truth, verts), verts


def edit_faces(scene, faces="closed"):
    """The triangles the edits use: the scene's (``open``: the lips bound a hole) or with the
    mouth closed by :func:`facegeo.models.mouth.close_mouth` (``closed``: the map is defined
    between the lips, so an opening mouth is warped by the mesh)."""
    if faces == "open":
        return scene.faces
    from facegeo.models.mouth import close_mouth

    return close_mouth(scene.faces, scene.definition, scene.neutral)


def _face_masks(video, truth):
    bg = np.array(BACKGROUND)
    show = lambda v: np.abs(v.astype(int) - bg).sum(-1) > 0
    return show(video) | show(truth)


def score(output, truth, video):
    """Mean PSNR / SSIM of ``output`` against ``truth`` over the face region, frames where the truth differs."""
    from facegeo.metrics import psnr, ssim

    masks = _face_masks(video, truth)
    frames = [t for t in range(len(video)) if (truth[t] != video[t]).any()]
    p = [min(psnr(output[t], truth[t], masks[t]), 99.0) for t in frames]
    s = [ssim(output[t], truth[t], masks[t]) for t in frames]
    return float(np.mean(p)), float(np.mean(s)), len(frames)


def run_methods(scene, video, fit, alpha, *, landmarks, faces, neutral=None, backend="reference", options=None):
    """``{method: (H x W x 3 frames), ...}`` and the edit's report for one scene, fit and alpha.

    ``options``: more keywords of :func:`facegeo.apps.video_edit.edit_video` for the DTW edit and
    flow only (``dtw=False``: there every frame is its own source, so ``mouth_reach`` does nothing).
    """
    from facegeo.apps.video_edit import Magnify, desired_expressions, edit_video

    edits = [Magnify(alpha)]
    out = {}
    res = edit_video(video, fit, edits, faces=faces, neutral=neutral, backend=backend, **(options or {}))
    out["edit"] = res.frames
    out["flow only"] = edit_video(video, fit, edits, faces=faces, neutral=neutral, backend=backend,
                                  **dict(options or {}, dtw=False)).frames
    desired = desired_expressions(fit, edits, neutral=neutral)
    lm2d = np.empty_like(video)
    for t in range(len(video)):
        cam = fit.cameras[t]
        now = cam.project(fit.vertices(t))
        want = cam.project(fit.vertices(t, expression=desired[t]))
        lv = landmark_vertices(scene.definition, now, landmarks[t])
        lm2d[t] = landmark_warp(video[t], landmarks[t], landmarks[t] + want[lv, :2] - now[lv, :2])
    out["2d landmarks"] = lm2d
    out["unedited"] = video
    return out, res.report


def video_fit(scene, track, sfm=None, kind="auto"):
    """:func:`facegeo.fit.fit_video` of ``track`` with the scene family's model (None if not available)."""
    try:
        from facegeo.fit import fit_video
    except ImportError:
        return None
    if scene.model == "corpus":
        from facegeo.corpus import corpus_models

        models, _faces, definition = corpus_models()
        return fit_video(track, models, definition, family="corpus", kind=kind)
    return fit_video(track, sfm.expression_models, sfm.landmarks, family="sfm", kind=kind)


def evaluate(seeds, *, model="corpus", frames=60, size=192, fits=("oracle", "video"), sfm=None, kind="auto",
             truth="fair", faces="closed", alphas=ALPHAS, options=None, log=print):
    """Rows ``(model, fit, alpha, method, psnr, ssim, frames)`` over the scenes of ``seeds``.

    ``truth``: a key of :data:`TRUTHS`; ``faces``: :func:`edit_faces`; ``options``: more keywords
    of the edits (:func:`run_methods`; ``lips="scene"``: :func:`facegeo.apps.video_edit.lip_vertices` of the scene).
    """
    from facegeo.testing.video_scenes import make_video_scene, noisy_track

    rows = []
    for seed in seeds:
        t0 = time.perf_counter()
        scene = make_video_scene(seed, model, frames=frames, trajectory="smile", size=size, sfm=sfm)
        video = render(scene, truth)
        tris = edit_faces(scene, faces)
        opts = dict(options or {})
        if isinstance(opts.get("lips"), str):               # "scene": the scene's lip vertices
            from facegeo.apps.video_edit import lip_vertices

            opts["lips"] = lip_vertices(scene.definition)
        track = noisy_track(scene, sigma=1.0, outlier_rate=0.02)
        for fit_name in fits:
            if fit_name == "oracle":
                fit, neutral = SceneFit(scene), np.zeros(scene.controls.shape[1])
            else:
                fit, neutral = video_fit(scene, track, sfm, kind), None
                if fit is None:
                    log("  (no facegeo.fit.fit_video on this branch: video-fit rows skipped)")
                    continue
            for alpha in alphas:
                target, _ = truth_video(scene, alpha, truth)
                outputs, report = run_methods(scene, video, fit, alpha, landmarks=track, faces=tris,
                                              neutral=neutral, options=opts)
                for method in METHODS:
                    p, s, n = score(outputs[method], target, video)
                    rows.append((model, fit_name, alpha, method, p, s, n))
        log(f"  scene {seed} ({model}) done in {time.perf_counter() - t0:.0f} s")
    return rows


def table(rows) -> str:
    """Markdown table of the mean PSNR / SSIM per (model, fit, alpha, method)."""
    keys = sorted({r[:4] for r in rows}, key=lambda k: (k[0], k[1], -k[2], METHODS.index(k[3])))
    lines = ["| model | fit | alpha | method | PSNR dB | SSIM | scenes |", "|---|---|---|---|---|---|---|"]
    for k in keys:
        sel = [r for r in rows if r[:4] == k]
        lines.append(f"| {k[0]} | {k[1]} | {k[2]} | {k[3]} | {np.mean([r[4] for r in sel]):.2f} | "
                     f"{np.mean([r[5] for r in sel]):.4f} | {len(sel)} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=3, help="test scenes per model (seeds 1000+k)")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", type=int, default=192)
    ap.add_argument("--models", default="corpus,sfm")
    ap.add_argument("--fits", default="oracle,video")
    ap.add_argument("--kind", default="auto", choices=["auto", "tensor", "mixture"], help="video-fit model kind")
    ap.add_argument("--truth", default="fair", choices=sorted(TRUTHS), help="how scenes and truth are rendered")
    ap.add_argument("--faces", default="closed", choices=["open", "closed"], help="the edits' triangles (mouth)")
    ap.add_argument("--seeds", default=None, help="comma-separated seeds instead of --scenes (validation: 3000+)")
    ap.add_argument("--alphas", default="1.5,0.5")
    ap.add_argument("--whole-face", action="store_true",
                    help="the DTW edit takes the whole face from its source (the thesis), not only the mouth")
    ap.add_argument("--no-lips", action="store_true",
                    help="edits without the lips (no rigid teeth, the whole face from the DTW source)")
    ap.add_argument("--own-margin", type=float, default=None, help="own_margin of the DTW edit (default edit_video's)")
    ap.add_argument("--mouth-shift", type=float, default=None,
                    help="mouth_shift of the edits (default edit_video's MOUTH_SHIFT; 0: the DTW mouth not registered)")
    ap.add_argument("--mouth-tolerance", type=float, default=None,
                    help="mouth_tolerance of the edits (default edit_video's MOUTH_TOLERANCE; inf: the DTW mouth always)")
    ap.add_argument("--mouth-motion", default=None, choices=["translation", "affine"],
                    help="MOUTH_MOTION of the registration (default the module's)")
    ap.add_argument("--mouth-gain", type=float, default=None, help="MOUTH_GAIN of the registration (default the module's)")
    args = ap.parse_args(argv)
    import facegeo.apps.video_edit as ve

    if args.mouth_motion is not None:
        ve.MOUTH_MOTION = args.mouth_motion
    if args.mouth_gain is not None:
        ve.MOUTH_GAIN = args.mouth_gain
    rows = []
    for model in args.models.split(","):
        sfm = None
        if model == "sfm":
            from facegeo.models.sfm import load_sfm

            sfm = load_sfm(n_identities=64)
        seeds = [int(x) for x in args.seeds.split(",")] if args.seeds else [1000 + k for k in range(args.scenes)]
        rows += evaluate(seeds, model=model, frames=args.frames, size=args.size,
                         fits=tuple(args.fits.split(",")), sfm=sfm, kind=args.kind, truth=args.truth,
                         faces=args.faces, alphas=tuple(float(a) for a in args.alphas.split(",")),
                         options=dict({} if args.no_lips else {"lips": "scene"},
                                      **({"mouth_reach": None} if args.whole_face else {}),
                                      **({} if args.own_margin is None else {"own_margin": args.own_margin}),
                                      **({} if args.mouth_shift is None else {"mouth_shift": args.mouth_shift}),
                                      **({} if args.mouth_tolerance is None else
                                         {"mouth_tolerance": args.mouth_tolerance})),
                         log=lambda m: print(m, file=sys.stderr))
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
