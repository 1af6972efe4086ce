"""Morphing against rendered ground truth: the 3d method, its ablations and the 2D baselines (issue 16).

Scenes (:mod:`facegeo.testing.morph_scenes`): identities no model was built from
(``sample_identity(seed)``, seeds 1000+; the corpus is family 0), two different corpus
expressions, yaws within +-30 deg and 5-30 deg apart, pitch, roll, scale and position changing
too, shaded renders on a static textured background. The truth of every intermediate frame is
the render of the interpolated state (camera parameters and expression controls linear in t,
as the 3d method interpolates its fits). Landmarks: the renderer's ground truth plus
``--noise`` px Gaussian noise.

Methods: ``3d`` (:func:`facegeo.apps.morph.morph`, appearance "full"), ``3d_none`` and
``3d_temporal`` (the ablations of Fig. 5.5), ``crossfade``, ``mesh``, ``flow``
(:mod:`facegeo.imageops.morph2d`). Figures per method: PSNR and SSIM over the truth's face mask
(eroded 2 px), mean over the intermediate frames and scenes; whole-image PSNR; flicker (grey
levels: frame-to-frame difference after motion compensation with the true motion, minus the
truth's own); seconds per morph. Per-scene tables of face PSNR, SSIM and flicker mark every
scene where another method (a baseline or an ablation) matches or beats the 3d method.

    python benchmarks/eval_morph.py [--scenes 8] [--n 8] [--size 512] [--noise 1.0] [--quick]
    # writes out/benchmarks/eval_morph.md (and .json)
    python benchmarks/eval_morph.py --from-json out/benchmarks/eval_morph.json   # the markdown again
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

OUT = Path("out/benchmarks")


def main(argv=None) -> int:
    from facegeo.corpus import Corpus
    from facegeo.fileio import atomic_open, write_report
    from facegeo.testing.morph_scenes import METHODS, evaluate_scene, make_morph_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--n", type=int, default=8, help="intermediate frames per morph")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--noise", type=float, default=1.0, help="landmark noise, px")
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--shading", default="shaded", choices=("shaded", "albedo"))
    ap.add_argument("--quick", action="store_true", help="2 scenes, n=4, 256 px")
    ap.add_argument("--out", type=Path, default=OUT / "eval_morph.md")
    ap.add_argument("--from-json", type=Path, default=None,
                    help="only rewrite the markdown (--out) from the JSON of an earlier run")
    args = ap.parse_args(argv)
    if args.from_json is not None:
        return from_json(args.from_json, args.out)
    if args.quick:
        args.scenes, args.n, args.size = 2, 4, 256
    c = Corpus.load()
    models = c.expression_models()
    rows = []
    for k in range(args.scenes):
        seed = args.first_seed + k
        scene = make_morph_scene(seed, args.size, faces=c.faces, definition=c.landmarks, noise=args.noise,
                                 shading=args.shading)
        res = evaluate_scene(scene, args.n, models=models, definition=c.landmarks)
        yaws = [float(np.degrees(cam.yaw)) for cam in scene.cameras]
        rows.append({"seed": seed, "expressions": list(scene.expressions), "yaw": yaws,
                     "scores": {m: {key: (v.tolist() if isinstance(v, np.ndarray) else v) for key, v in r.items()}
                                for m, r in res.items()}})
        line = " ".join(f"{m} {r['psnr_mean']:.2f}" for m, r in res.items())
        print(f"scene {seed} {scene.expressions[0]}->{scene.expressions[1]} yaw {yaws[0]:.0f}->{yaws[1]:.0f}: {line}",
              file=sys.stderr, flush=True)
    text = report(rows, METHODS, args)
    write_report(args.out, text)
    with atomic_open(args.out.with_suffix(".json"), "w") as fh:
        json.dump({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows}, fh, indent=1)
    return 0


PER_SCENE = (("psnr_mean", "Face PSNR (dB)", max), ("ssim_mean", "Face SSIM", max),
             ("flicker", "Flicker (grey levels)", min))
"""The per-scene tables: score key, title, which end is better."""


def report(rows, methods, args) -> str:
    """Markdown: the summary table over all scenes, then face PSNR, SSIM and flicker per scene, each
    marking (``<``) every other method (baseline or ablation) at or better than the 3d method."""
    mean = lambda m, key: float(np.mean([r["scores"][m][key] for r in rows]))
    lines = [f"# Morphing against ground truth ({len(rows)} scenes, n={args.n}, {args.size} px, "
             f"{args.shading}, landmark noise {args.noise} px)", "",
             "| method | PSNR face (dB) | SSIM face | PSNR image (dB) | flicker (grey levels) | s / morph |",
             "|---|---|---|---|---|---|"]
    for m in methods:
        lines.append(f"| {m} | {mean(m, 'psnr_mean'):.2f} | {mean(m, 'ssim_mean'):.4f} | {mean(m, 'psnr_image'):.2f} "
                     f"| {mean(m, 'flicker'):.3f} | {mean(m, 'seconds'):.2f} |")
    best = []
    for key, title, better in PER_SCENE:
        top = better(methods, key=lambda m: mean(m, key))
        best.append(f"{title}: {'3d' if top == '3d' else top + ' (not 3d)'}")
    lines += ["", "Best mean per column: " + "; ".join(best)]
    for key, title, better in PER_SCENE:
        fmt = "{:.4f}" if key == "ssim_mean" else "{:.2f}" if key == "psnr_mean" else "{:.3f}"
        lines += ["", f"{title} per scene (mean over the intermediate frames); `<` marks a method at or better "
                  "than the 3d method (appearance full).", "",
                  "| scene | expressions | yaw (deg) | " + " | ".join(methods) + " |",
                  "|---|---|---|" + "---|" * len(methods)]
        lost = []
        for r in rows:
            s = r["scores"]
            ours = s["3d"][key]
            cells = []
            for m in methods:
                v = s[m][key]
                matched = v >= ours if better is max else v <= ours
                flag = " <" if m != "3d" and matched else ""
                if flag:
                    lost.append(f"{r['seed']}:{m}")
                cells.append(fmt.format(v) + flag)
            lines.append(f"| {r['seed']} | {r['expressions'][0]} -> {r['expressions'][1]} | "
                         f"{r['yaw'][0]:.0f} -> {r['yaw'][1]:.0f} | " + " | ".join(cells) + " |")
        lines += ["", f"3d method (appearance full) matched or beaten on {title.lower()} by: "
                  + (", ".join(lost) if lost else "none")]
    return "\n".join(lines) + "\n"


def from_json(path: Path, out: Path) -> int:
    """Rewrite the markdown report ``out`` from a JSON file written by :func:`main`."""
    from types import SimpleNamespace

    from facegeo.fileio import write_report
    from facegeo.testing.morph_scenes import METHODS

    data = json.loads(Path(path).read_text())
    a = data["args"]
    args = SimpleNamespace(n=int(a["n"]), size=int(a["size"]), shading=a["shading"], noise=float(a["noise"]))
    write_report(out, report(data["rows"], METHODS, args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
