"""Pose range over which a mouth transfer helps: reference yaw 0-75 deg, target frontal.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/eval_pose_range.py [--identities 8]

Scenes as in ``render_tests/test_transfer_ground_truth.py``: identities drawn from seeds no model
was built from (:func:`facegeo.synth.sample_identity`), shaded renders at 512 px; the target is
frontal with expression e1, the reference shows e2 at yaw Y, the truth is e2 rendered frontal.
Landmarks are the renderer's ground truth plus 0.5 px Gaussian noise (seeded). For every Y the
script compares, against the truth, the transfer's PSNR with the untouched target's PSNR over the
face (truth mask eroded 2 px) and over the mouth (hull of the truth's mouth landmarks dilated
15 px). A yaw "helps" when the mouth-region gain (transfer - untouched) is at least ``--min-gain``
dB (default 1 dB: a gain one can see, above the scatter between scenes) on every scene of that yaw;
the range is the run of helping yaws from 0 up. Writes ``out/benchmarks/eval_pose_range.md``; the largest helping yaw is what
:data:`facegeo.apps.transfer.POSE_RANGE_DEG` states.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

SIZE = 512
YAWS = (0, 15, 30, 45, 50, 55, 60, 75)
PAIRS = [("neutral", "surprise"), ("neutral", "smile"), ("sadness", "smile"), ("neutral", "fear")]


def main(argv=None) -> int:
    import cv2

    from facegeo.apps.transfer import transfer
    from facegeo.camera import WeakPerspective
    from facegeo.corpus import Corpus
    from facegeo.landmarks.parts import hull_mask
    from facegeo.metrics import psnr
    from facegeo.render import render_face
    from facegeo.synth import face_mesh, sample_identity

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--identities", type=int, default=8, help="scenes per yaw (one identity each)")
    ap.add_argument("--yaws", type=float, nargs="+", default=YAWS, help="reference yaws, deg (default 0 15 30 45 50 55 60 75)")
    ap.add_argument("--min-gain", type=float, default=1.0, help="mouth-region gain that counts as help, dB")
    ap.add_argument("--out", type=Path, default=Path("out/benchmarks/eval_pose_range.md"))
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", "the reference is turned", UserWarning)   # what this script measures
    c = Corpus.load()
    models = c.expression_models()
    rng = np.random.default_rng(20261216)

    def render(ident, expr, yaw):
        v, col = face_mesh(ident, expr)
        cam = WeakPerspective(2.4, np.radians(yaw), 0.0, 0.0, (SIZE - 1) / 2, SIZE / 2 + 10)
        return render_face(v, c.faces, col, cam, SIZE, shading="shaded", landmarks=c.landmarks)

    rows = []
    for k in range(args.identities):
        ident = sample_identity(7000 + k, 0)
        e1, e2 = PAIRS[k % len(PAIRS)]
        tgt, truth = render(ident, e1, 0.0), render(ident, e2, 0.0)
        face = cv2.erode(truth.mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        mouth = cv2.dilate(hull_mask(truth.landmarks[48:68], (SIZE, SIZE)), np.ones((31, 31), np.uint8)) > 0
        lt = tgt.landmarks + rng.normal(0, 0.5, (68, 2))
        for yaw in args.yaws:
            ref = render(ident, e2, float(yaw))
            lr = ref.landmarks + rng.normal(0, 0.5, (68, 2))
            res = transfer(tgt.image, ref.image, lt, lr, models, c.faces, c.landmarks, part="mouth",
                           intermediates=False)
            fitted = abs(np.degrees(res.fit.reference.camera.yaw - res.fit.target.camera.yaw))
            row = dict(scene=f"{7000 + k} {e1}->{e2}", yaw=yaw, fitted=fitted,
                       face_t=psnr(res.result, truth.image, face), face_u=psnr(tgt.image, truth.image, face),
                       mouth_t=psnr(res.result, truth.image, mouth), mouth_u=psnr(tgt.image, truth.image, mouth))
            rows.append(row)
            print(f"{row['scene']} yaw {yaw:4.1f} (fitted {fitted:5.1f}): face {row['face_t']:.2f} vs "
                  f"{row['face_u']:.2f} dB, mouth {row['mouth_t']:.2f} vs {row['mouth_u']:.2f} dB", file=sys.stderr)

    lines = ["| reference yaw (deg) | fitted yaw difference, mean (deg) | face PSNR transfer | face PSNR untouched "
             "| mouth PSNR transfer | mouth PSNR untouched | mouth gain, mean (dB) | mouth gain, min over scenes (dB) |",
             "|---|---|---|---|---|---|---|---|"]
    helping = []
    for yaw in args.yaws:
        sel = [r for r in rows if r["yaw"] == yaw]
        mean = lambda key: float(np.mean([r[key] for r in sel]))
        gains = [r["mouth_t"] - r["mouth_u"] for r in sel]
        if min(gains) >= args.min_gain:
            helping.append(yaw)
        lines.append(f"| {yaw:g} | {mean('fitted'):.1f} | {mean('face_t'):.2f} | {mean('face_u'):.2f} | "
                     f"{mean('mouth_t'):.2f} | {mean('mouth_u'):.2f} | {np.mean(gains):+.2f} | {min(gains):+.2f} |")
    # the range is the run of helping yaws from 0 up
    limit = 0
    for yaw in sorted(args.yaws):
        if yaw not in helping:
            break
        limit = yaw
    lines += ["", f"{args.identities} scenes per yaw; the transfer gains >= {args.min_gain:g} dB in the mouth region "
              f"on every scene up to {limit:g} deg reference yaw "
              f"(next measured yaw: {next((y for y in YAWS if y > limit), 'none')})."]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from facegeo.fileio import write_report

    write_report(args.out, text + "\n", echo=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
