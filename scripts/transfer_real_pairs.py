"""Transfers on real video frames (issue 14): panels at 100 % and zoomed, and artifact figures.

Pairs (frame numbers as decoded sequentially from 0 with OpenCV; landmarks from the built-in
dlib detector): franck 2388 <- 4116 (same pose, neutral -> laugh), franck 1764 <- 3960
(reference turned about 27 deg), cap12_edit 372 <- 111 (mouth, and eyes), and two more
(franck 1000 <- 4500, cap12_edit 300 <- 111). Each pair is transferred with the corpus model and
with ``--model sfm`` (the mouth-interior triangulation of :mod:`facegeo.models.mouth`); the
turned pair also in mode 2d.

One JPEG per pair in ``--out``: per model (and mode) a row at 100 % (the head: target,
reference, warped target, crop outline, result) and a row zoomed 2x on the part.

Per transfer it prints: crop pixels, crop pixels taken from background (franck: blue-screen
pixels of the aligned reference, B - max(R, G) > 25; cap12: crop pixels outside the target's
landmark hull grown by 0.3 inter-ocular distances), pure black result pixels (all channels
<= 8) that are not black in the target, and the largest displacement jump between neighbouring
pixels of the expression map inside the target's landmark hull (:func:`facegeo.flow.extend.max_jump`),
and the largest jump of the alignment map between valid pixels inside the crop, as rasterized
and with its tears mended (:func:`facegeo.flow.expression.alignment_map`; the transfer mends
them when the mixture fit is amplified, which the row says).

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/transfer_real_pairs.py [--out docs/transfer_real]

Frames are cached as PNG under ``/tmp/facegeo_frames`` (decoding far into franck.webm is slow).
Needs the shared data folder and the ``detect`` extra (dlib).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

PAIRS = [  # name, video, target frame, reference frame, part, modes
    ("franck_same_pose", "franck", 2388, 4116, "mouth", ("full",)),
    ("franck_turned", "franck", 1764, 3960, "mouth", ("full", "2d")),
    ("cap12_mouth", "cap12_edit", 372, 111, "mouth", ("full",)),
    ("cap12_eyes", "cap12_edit", 372, 111, "eyes", ("full",)),
    ("franck_extra", "franck", 1000, 4500, "mouth", ("full",)),
    ("cap12_extra", "cap12_edit", 300, 111, "mouth", ("full",)),
]
CACHE = Path("/tmp/facegeo_frames")


def frames(video: str, numbers) -> dict:
    """``number -> (H, W, 3) uint8 RGB`` of ``video``, decoded sequentially and cached as PNG."""
    import cv2

    from facegeo.paths import shared_data_dir

    CACHE.mkdir(exist_ok=True)
    path = lambda n: CACHE / f"{video}_{n}.png"
    want = {n for n in numbers if not path(n).is_file()}
    if want:
        cap = cv2.VideoCapture(str(shared_data_dir() / "video" / f"{video}.webm"))
        i = 0
        while want:
            ok, bgr = cap.read()
            if not ok:
                raise SystemExit(f"{video}: frames {sorted(want)} not found")
            if i in want:
                cv2.imwrite(str(path(i)), bgr)
                want.discard(i)
            i += 1
    return {n: cv2.cvtColor(cv2.imread(str(path(n))), cv2.COLOR_BGR2RGB) for n in numbers}


def background_in_crop(video, res, landmarks) -> int:
    """Crop pixels that come from background (see the module docstring)."""
    import cv2

    from facegeo.landmarks.parts import hull_mask

    if video == "franck":
        r = res.warped_reference.astype(int)
        blue = r[..., 2] - np.maximum(r[..., 0], r[..., 1]) > 25
        return int((blue & res.crop).sum())
    iod = float(np.linalg.norm(landmarks[36] - landmarks[45]))
    k = int(round(0.3 * iod)) * 2 + 1
    face = cv2.dilate(hull_mask(landmarks, res.crop.shape), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    return int((res.crop & ~face).sum())


def expression_jump(res, faces, landmarks) -> float:
    from facegeo.flow.expression import expression_map
    from facegeo.flow.extend import max_jump
    from facegeo.landmarks.parts import hull_mask

    t, r = res.fit.target, res.fit.reference
    h, w = res.result.shape[:2]
    emap = expression_map(t.camera.project(t.vertices), t.camera.project(r.vertices), faces, (h, w))
    return max_jump(emap, hull_mask(landmarks, (h, w)) > 0)


def alignment_jumps(res, faces, shape) -> tuple[float, float]:
    """Largest jump (px) of the alignment map between valid neighbours inside the crop: as
    rasterized (``tear=None``) and with its tears mended (``tear=TEAR``; the transfer mends them
    for amplified mixture fits only, see the ``mended`` column)."""
    from facegeo.flow.expression import alignment_map
    from facegeo.flow.extend import TEAR, max_jump

    t, r = res.fit.target, res.fit.reference
    out = []
    for tear in (None, TEAR):
        m, v = alignment_map(r.camera.project(r.vertices), t.camera.project(r.vertices), faces, shape, tear=tear)
        inside = v & res.crop
        out.append(max_jump(np.where(v[..., None], m, 0).astype(np.float32), inside))
    return out[0], out[1]


def zoom_box(landmarks, part, shape, iod_factor=0.9):
    sel = {"mouth": landmarks[48:68], "eyes": landmarks[36:48]}[part]
    iod = float(np.linalg.norm(landmarks[36] - landmarks[45]))
    (x0, y0), (x1, y1) = sel.min(0) - iod_factor * iod / 2, sel.max(0) + iod_factor * iod / 2
    h, w = shape
    return slice(max(0, int(y0)), min(h, int(y1) + 1)), slice(max(0, int(x0)), min(w, int(x1) + 1))


def save_jpeg(path: Path, image, quality: int = 90) -> None:
    """Write an RGB uint8 image as JPEG, atomically (the panels stay small enough to commit)."""
    import cv2

    from facegeo.fileio import atomic_open

    ok, data = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    with atomic_open(path) as fh:
        fh.write(data.tobytes())


def stack(rows) -> np.ndarray:
    """Panels ``(h_i, w_i, 3)`` one above the other on white."""
    w = max(r.shape[1] for r in rows)
    return np.vstack([np.pad(r, [(0, 0), (0, w - r.shape[1]), (0, 0)], constant_values=255) for r in rows])


def main(argv=None) -> int:
    import cv2

    from facegeo.apps.transfer import _amplified, transfer
    from facegeo.cli._common import resolve_model
    from facegeo.landmarks import detect_landmarks
    from facegeo.viz import panel

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/transfer_real", help="folder for the panels (one PNG per pair)")
    ap.add_argument("--models", nargs="+", default=["corpus", "sfm"])
    ap.add_argument("--pairs", nargs="+", help="names of the pairs to run (default all)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    worst = dict(background=0, black=0, jump=0.0, align_raw=0.0, align=0.0)
    resolved = {m: resolve_model(m) for m in args.models}
    for name, video, nt, nr, part, modes in PAIRS:
        if args.pairs and name not in args.pairs:
            continue
        fr = frames(video, [nt, nr])
        tgt, ref = fr[nt], fr[nr]
        lt, lr = detect_landmarks(tgt), detect_landmarks(ref)
        iod = float(np.linalg.norm(lt[36] - lt[45]))
        both = np.r_[lt, lr]
        y0, x0 = (both.min(0) - 0.6 * iod)[::-1]
        y1, x1 = (both.max(0) + 0.4 * iod)[::-1]
        head = (slice(max(0, int(y0 - 0.4 * iod)), min(tgt.shape[0], int(y1) + 1)),
                slice(max(0, int(x0)), min(tgt.shape[1], int(x1) + 1)))
        rows = []
        for model_name, (models, faces, definition) in resolved.items():
            for mode in modes:
                res = transfer(tgt, ref, lt, lr, models, faces, definition, part=part, mode=mode)
                bg = background_in_crop(video, res, lt)
                black = int(((res.result <= 8).all(-1) & ~(tgt <= 8).all(-1)).sum())
                jump = expression_jump(res, faces, lt) if res.fit is not None else float("nan")
                araw, amend = alignment_jumps(res, faces, tgt.shape[:2]) if res.fit is not None else (np.nan, np.nan)
                worst["background"] = max(worst["background"], bg)
                worst["black"] = max(worst["black"], black)
                if np.isfinite(jump):
                    worst["jump"] = max(worst["jump"], jump)
                    worst["align_raw"] = max(worst["align_raw"], araw)
                    worst["align"] = max(worst["align"], amend)
                fit = "" if res.fit is None else f"{res.fit.target.model_name}->{res.fit.reference.model_name}"
                mended = ("no fit" if res.fit is None else "the transfer mends them: amplified mixture"
                          if _amplified(res.fit) else "the transfer keeps them: convex mixture")
                print(f"{model_name:6s} {name:17s} {mode:4s} {fit:22s} crop {int(res.crop.sum()):5d} px, "
                      f"background {bg:3d} px, black {black:3d} px, max jump in face {jump:6.2f} px, "
                      f"alignment jump in crop {araw:5.2f} px, mended {amend:5.2f} px ({mended})", flush=True)
                zy, zx = zoom_box(lt, part, tgt.shape[:2])
                z = lambda im: cv2.resize(np.ascontiguousarray(im[zy, zx]), None, fx=2, fy=2,
                                          interpolation=cv2.INTER_NEAREST)
                h100 = lambda im: np.ascontiguousarray(im[head])
                tag = f"{model_name}, {mode}"
                rows.append(panel([h100(im) for im in (tgt, ref, res.warped_target, res.intermediates["crop"],
                                                       res.result)],
                                  [f"target {nt}", f"reference {nr}", "warped target", "crop", f"result ({tag})"]))
                rows.append(panel([z(tgt), z(res.warped_target), z(res.intermediates["crop"]), z(res.result)],
                                  ["target x2", "warped target x2", "crop x2", f"result x2 ({tag})"]))
        save_jpeg(out / f"{name}.jpg", stack(rows))
    print(f"worst: background {worst['background']} px, black {worst['black']} px, max jump {worst['jump']:.2f} px, "
          f"alignment jump in crop {worst['align_raw']:.2f} -> {worst['align']:.2f} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
