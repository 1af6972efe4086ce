"""Why the DTW edit loses to "flow only" on the rendered truth: the source frame's pose, or the residual warp?

Oracle fits only (true meshes and cameras: the synthesis alone), the scenes and truth of
``benchmarks/eval_video_edit.py`` (imported from it). For every edited frame ``t`` the edit
(DTW: source frame ``j``) and the flow-only synthesis (source ``t``) are scored against the
truth (face-region PSNR); the frames are grouped by how far the source's head pose is from the
output frame's (max over yaw, pitch and roll, degrees). Frames whose source is themselves score
the same in both (the same computation); if the loss grows with the pose difference and vanishes
near zero, the pose difference is at fault, and a loss at small pose differences points at the
residual warp (the source frame's expression is farther from the desired one) and the boundary.

A ceiling for any other-source frame: frame ``j`` warped to frame ``t``'s own (unedited) geometry
by the exact map between the true meshes, scored against frame ``t`` over the map's valid pixels
("j -> t warp"): what resampling another rendered frame costs when nothing is edited.

``--variants``: the DTW edit again with one part of the synthesis replaced, to see which part
costs the loss: ``paste`` (the face region pasted, no membrane), ``still`` (the optical flow
between the output and the source frame replaced by the identity map: exact here, where the
background does not move), ``otherpath`` (flow only, each frame its own source, but through the
code path of another source frame: optical flow outside the face, the frame's own hull in the
region; ``same_frame=False``). Each is scored on the other-source frames.

Then the remedy the brief proposes: ``choose_source_frames`` followed by a fallback to the frame
itself where the DTW source's pose differs by more than ``X`` degrees, for each ``--fallbacks``
value (``inf``: DTW as is), scored over all the frames where the truth differs.

``--fit video``: the same with the video fit of the noisy track (``fit_video``, mixture kind, as
``eval_video_edit.py --fits video``) instead of the oracle; ``--model sfm``: an SFM scene;
``--lips``: the edit and flow only with the lips (rigid teeth; the DTW edit takes only the mouth
from its source, as ``facegeo edit-video``). ``--shifts`` (``mouth_shift`` values, with the lips:
0 leaves the DTW mouth where the fitted meshes put it) and ``--tolerances`` (``mouth_tolerance``)
are scored like the margins, with the frames whose DTW mouth was taken and the mean registration.

Two more remedies, each scored over the same frames: ``--margins`` (``own_margin`` of
``choose_source_frames``: a frame keeps its DTW source only where that source is nearer the
desired expression than the frame itself by the factor) and ``--mouths`` (``mouth_reach`` with
the lips: the DTW source supplies the mouth only, the rest of the face is the frame's own warp;
-1: the lips' rigid teeth but the whole face from the source). ``--truth`` / ``--faces`` as
``eval_video_edit.py`` (default the fair truth and the closed mouth).

    python benchmarks/eval_video_edit_sources.py [--seeds 3000,3001] [--frames 60] [--size 160] [--alpha 1.5]
        [--fallbacks inf,4,2,1] [--variants paste,still,otherpath] [--margins 1,0.5] [--mouths=-1,0.08]
        [--truth fair|point] [--faces closed|open] [--fit oracle|video] [--model corpus|sfm] [--lips]
        [--shifts 0,0.02] [--tolerances inf,0.25]

Validation seeds are 3000+, test seeds 1000+ (``eval_video_edit.py``'s).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

BINS = (0.0, 0.5, 1.0, 2.0, 4.0, np.inf)   # pose difference bins, degrees


def _eval_module():
    path = Path(__file__).resolve().parent / "eval_video_edit.py"
    spec = importlib.util.spec_from_file_location("eval_video_edit", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["eval_video_edit"] = mod                       # its dataclass needs the module registered
    spec.loader.exec_module(mod)
    return mod


def _frame_psnr(output, truth, masks, t) -> float:
    from facegeo.metrics import psnr

    return min(psnr(output[t], truth[t], masks[t]), 99.0)


def _variant(name, run_edit):
    """``run_edit()`` with one part of the synthesis replaced (see the module docstring)."""
    if name == "paste":
        return run_edit(blend="paste")
    if name == "still":
        import facegeo.imageops.optflow as optflow
        from facegeo.flow.fields import identity_map

        keep = optflow.optical_flow_map
        optflow.optical_flow_map = lambda dst, src, **kw: identity_map(np.shape(dst)[:2])
        try:
            return run_edit()
        finally:
            optflow.optical_flow_map = keep
    if name == "otherpath":
        import facegeo.apps.video_edit as ve

        keep = ve.synthesize_frame
        ve.synthesize_frame = lambda *a, **kw: keep(*a, **dict(kw, same_frame=False))
        try:
            return run_edit(dtw=False)
        finally:
            ve.synthesize_frame = keep
    raise ValueError(f"unknown variant {name!r}")


def _unedited_warp_psnr(scene, video, j, t, faces=None) -> float:
    """PSNR of frame ``j`` warped to frame ``t``'s true geometry against frame ``t``, over the valid pixels (99 if j == t)."""
    from facegeo.flow.maps import backward_map
    from facegeo.imageops.warp import warp
    from facegeo.metrics import psnr

    if j == t:
        return 99.0
    project = lambda k: scene.cameras[k].project(scene.vertices[k])
    m, valid = backward_map(project(j), project(t), scene.faces if faces is None else faces, video.shape[1:3], backend="reference", method="exact")
    warped = warp(video[j], np.where(valid[..., None], m, 0).astype(np.float32), border="replicate")
    return min(psnr(warped, video[t], valid), 99.0)


def run(seeds, *, frames=60, size=160, alpha=1.5, fallbacks=(np.inf,), variants=(), truth="fair", faces="closed",
        margins=(), mouths=(), fit_name="oracle", model="corpus", lips=False, shifts=(), tolerances=(), log=print):
    """Per-frame rows ``(seed, t, j, pose difference deg, psnr edit, psnr flow only, psnr per variant...)``
    and per-fallback means."""
    import facegeo.apps.video_edit as ve
    from facegeo.testing.video_scenes import make_video_scene

    ev = _eval_module()
    from facegeo.testing.video_scenes import noisy_track

    rows, by_fallback, by_margin = [], {x: [] for x in fallbacks}, {m: [] for m in margins}
    by_mouth = {m: [] for m in mouths}
    by_shift = {("shift", x): [] for x in shifts} | {("tolerance", x): [] for x in tolerances}
    sfm = None
    if model == "sfm":
        from facegeo.models.sfm import load_sfm

        sfm = load_sfm(n_identities=64)
    for seed in seeds:
        t0 = time.perf_counter()
        scene = make_video_scene(seed, model, frames=frames, trajectory="smile", size=size, sfm=sfm)
        video = ev.render(scene, truth)
        tris = ev.edit_faces(scene, faces)
        if fit_name == "oracle":
            fit, neutral = ev.SceneFit(scene), np.zeros(scene.controls.shape[1])
        else:
            fit, neutral = ev.video_fit(scene, noisy_track(scene, sigma=1.0, outlier_rate=0.02), sfm, "mixture"), None
        lip_kw = {"lips": ve.lip_vertices(scene.definition)} if lips else {}
        target, _ = ev.truth_video(scene, alpha, truth)
        masks = ev._face_masks(video, target)
        scored = [t for t in range(len(video)) if (target[t] != video[t]).any()]
        edits = [ve.Magnify(alpha)]
        poses = np.degrees([(c.yaw, c.pitch, c.roll) for c in fit.cameras])
        flow = ve.edit_video(video, fit, edits, faces=tris, neutral=neutral, backend="reference", dtw=False, **lip_kw)
        dtw = ve.edit_video(video, fit, edits, faces=tris, neutral=neutral, backend="reference", **lip_kw)
        index = dtw.source_index
        extra = [_variant(v, lambda **kw: ve.edit_video(video, fit, edits, faces=tris, neutral=neutral,
                                                         backend="reference", **dict(lip_kw, **kw))) for v in variants]
        for t in scored:
            j = int(index[t])
            rows.append((seed, t, j, float(np.abs(poses[j] - poses[t]).max()),
                         _frame_psnr(dtw.frames, target, masks, t), _frame_psnr(flow.frames, target, masks, t),
                         _unedited_warp_psnr(scene, video, j, t, tris) if fit_name == "oracle" else np.nan,
                         *[_frame_psnr(e.frames, target, masks, t) for e in extra]))
        choose = ve.choose_source_frames
        for x in fallbacks:
            if np.isinf(x):
                out = dtw
            else:
                def limited(*a, _x=x, **k):
                    idx = choose(*a, **k)
                    far = np.abs(poses[idx] - poses).max(1) > _x
                    idx[far] = np.flatnonzero(far)
                    return idx

                ve.choose_source_frames = limited
                try:
                    out = ve.edit_video(video, fit, edits, faces=tris, neutral=neutral, backend="reference")
                finally:
                    ve.choose_source_frames = choose
            by_fallback[x].append(float(np.mean([_frame_psnr(out.frames, target, masks, t) for t in scored])))
        for m in mouths:
            out = ve.edit_video(video, fit, edits, faces=tris, neutral=neutral, backend="reference",
                                lips=ve.lip_vertices(scene.definition), mouth_reach=None if m < 0 else m)
            by_mouth[m].append(float(np.mean([_frame_psnr(out.frames, target, masks, t) for t in scored])))
        for m in margins:
            out = ve.edit_video(video, fit, edits, faces=tris, neutral=neutral, backend="reference", own_margin=m)
            by_margin[m].append((float(np.mean([_frame_psnr(out.frames, target, masks, t) for t in scored])),
                                 float(np.mean(out.source_index[scored] != np.asarray(scored)))))
        for (what, x), v in by_shift.items():
            key = "mouth_shift" if what == "shift" else "mouth_tolerance"
            out = ve.edit_video(video, fit, edits, faces=tris, neutral=neutral, backend="reference",
                                lips=ve.lip_vertices(scene.definition), **{key: x})
            moved = [np.hypot(dx, dy) for _f, dx, dy in out.report["mouth_shift"]]
            v.append((float(np.mean([_frame_psnr(out.frames, target, masks, t) for t in scored])),
                      len(out.report["mouth_from_source"]), len(out.report["mouth_shift"]),
                      float(np.mean(moved)) if moved else 0.0))
        log(f"  scene {seed} done in {time.perf_counter() - t0:.0f} s")
    return rows, by_fallback, by_margin, by_mouth, by_shift


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="3000,3001")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", type=int, default=160)
    ap.add_argument("--alpha", type=float, default=1.5)
    ap.add_argument("--fallbacks", default="inf,4,2,1", help="pose differences (deg) above which a frame is its own source")
    ap.add_argument("--variants", default="", help="comma-separated of paste, still, otherpath")
    ap.add_argument("--mouths", default="", help="mouth_reach values with lips (rigid teeth): the DTW source supplies only the mouth; "
                         "-1: lips but the whole face from the DTW source")
    ap.add_argument("--margins", default="", help="own_margin values of choose_source_frames to score")
    ap.add_argument("--truth", default="fair", choices=["point", "fair"], help="eval_video_edit.TRUTHS")
    ap.add_argument("--faces", default="closed", choices=["open", "closed"], help="eval_video_edit.edit_faces")
    ap.add_argument("--fit", default="oracle", choices=["oracle", "video"], help="true meshes, or fit_video of the track")
    ap.add_argument("--model", default="corpus", choices=["corpus", "sfm"])
    ap.add_argument("--lips", action="store_true", help="edit and flow only with the lips (as facegeo edit-video)")
    ap.add_argument("--shifts", default="", help="mouth_shift values to score (with the lips)")
    ap.add_argument("--tolerances", default="", help="mouth_tolerance values to score (with the lips)")
    args = ap.parse_args(argv)
    variants = tuple(v for v in args.variants.split(",") if v)
    seeds = [int(s) for s in args.seeds.split(",")]
    fallbacks = tuple(float(x) for x in args.fallbacks.split(","))
    margins = tuple(float(x) for x in args.margins.split(",") if x)
    mouths = tuple(float(x) for x in args.mouths.split(",") if x)
    floats = lambda text: tuple(float(x) for x in text.split(",") if x)
    rows, by_fallback, by_margin, by_mouth, by_shift = run(
        seeds, margins=margins, mouths=mouths, frames=args.frames, size=args.size, alpha=args.alpha, fallbacks=fallbacks,
        variants=variants, truth=args.truth, faces=args.faces, fit_name=args.fit, model=args.model, lips=args.lips,
        shifts=floats(args.shifts), tolerances=floats(args.tolerances), log=lambda m: print(m, file=sys.stderr))
    r = np.array([row[2:] for row in rows], float)
    same = np.array([row[1] == row[2] for row in rows])
    print(f"seeds {args.seeds} ({args.model}), {args.frames} frames, {args.size} px, alpha {args.alpha}, {args.fit} fits, "
          f"truth {args.truth}, faces {args.faces}, lips {args.lips}")
    print("| source | pose difference deg | frames | PSNR edit | PSNR flow only | edit - flow only | j -> t warp, unedited |")
    print("|---|---|---|---|---|---|---|")
    print(f"| itself | 0 | {same.sum()} | {r[same, 2].mean():.2f} | {r[same, 3].mean():.2f} | "
          f"{(r[same, 2] - r[same, 3]).mean():+.2f} | |" if same.any() else "| itself | 0 | 0 | | | | |")
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        sel = ~same & (r[:, 1] >= lo) & (r[:, 1] < hi)
        if sel.any():
            print(f"| other | {lo:g}-{hi:g} | {sel.sum()} | {r[sel, 2].mean():.2f} | {r[sel, 3].mean():.2f} | "
                  f"{(r[sel, 2] - r[sel, 3]).mean():+.2f} | {r[sel, 4].mean():.2f} |")
    frame_gap = np.array([abs(row[1] - row[2]) for row in rows])
    print(f"other-source frames: {int((~same).sum())} of {len(rows)}, mean |t - j| "
          f"{frame_gap[~same].mean() if (~same).any() else 0:.1f} frames")
    for k, v in enumerate(variants):
        print(f"other-source frames, edit with {v}: PSNR {r[~same, 5 + k].mean():.2f} "
              f"(edit {r[~same, 2].mean():.2f}, flow only {r[~same, 3].mean():.2f})")
    print("| fallback to itself above (deg) | PSNR (mean over scenes) |")
    print("|---|---|")
    for x, v in by_fallback.items():
        print(f"| {x:g} | {np.mean(v):.2f} |")
    if mouths:
        print("| mouth_reach (mouth from the DTW source, the rest from the frame) | PSNR (mean over scenes) |")
        print("|---|---|")
        for m, v in by_mouth.items():
            print(f"| {'whole face' if m < 0 else f'{m:g}'} | {np.mean(v):.2f} |")
    if by_shift:
        print("| mouth_shift / mouth_tolerance | PSNR (mean over scenes) | DTW mouths taken / offered | mean registration px |")
        print("|---|---|---|---|")
        for (what, x), v in by_shift.items():
            print(f"| {what} {x:g} | {np.mean([e[0] for e in v]):.3f} | {sum(e[1] for e in v)} / {sum(e[2] for e in v)} | "
                  f"{np.mean([e[3] for e in v]):.2f} |")
    if margins:
        print("| own_margin | PSNR (mean over scenes) | frames from another source |")
        print("|---|---|---|")
        for m, v in by_margin.items():
            print(f"| {m:g} | {np.mean([x[0] for x in v]):.2f} | {np.mean([x[1] for x in v]):.0%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
