"""``facegeo transfer TARGET REFERENCE --part mouth -o OUT.png``: component transfer on photos."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import InputError

HELP = "transfer a facial part (mouth, eyes, ...) from a reference photo into a target photo of the same person"


def register(parser: argparse.ArgumentParser) -> None:
    from ._common import add_detection_options

    parser.add_argument("target", help="target photo (gets the new part; its pose is kept)")
    parser.add_argument("reference", help="reference photo of the same person (gives the part)")
    parser.add_argument("-o", "--output", required=True, help="output PNG")
    parser.add_argument("--part", default="mouth", help="mouth, eyes, left_eye, right_eye, brows, left_brow, right_brow")
    parser.add_argument("--click", type=float, nargs=2, metavar=("X", "Y"), help="select by clicking a target pixel instead of --part")
    parser.add_argument("--mask", help="selection as a mask image on the target (non-zero = selected)")
    parser.add_argument("--add", help="crop correction: mask image of pixels forced into the crop region")
    parser.add_argument("--remove", help="crop correction: mask image of pixels forced out of the crop region")
    parser.add_argument("--mode", default="full", choices=["full", "expression", "component", "2d"])
    parser.add_argument("--target-landmarks", help="68 landmarks of TARGET (.pts/.ljson); default: detector")
    parser.add_argument("--reference-landmarks", help="68 landmarks of REFERENCE; default: detector")
    add_detection_options(parser, image="TARGET", reference="REFERENCE")
    parser.add_argument("--model", default="corpus", help="corpus, sfm, or a .npz of per-expression models (see facegeo fit)")
    parser.add_argument("--detail-gain", type=float, default=1.5, help="wavelet detail gain of the crop (1 = off)")
    parser.add_argument("--fit", default="mixture", choices=["mixture", "joint"],
                        help="mixture: each photo a mixture of expression models (default); joint: the "
                             "thesis's search over expression pairs")
    parser.add_argument("--prior", type=float, default=None,
                        help="dimensionless shape prior weight of the joint fit (default: facegeo.fit.defaults "
                             "for the model's family)")
    parser.add_argument("--save-intermediates", metavar="DIR", help="write flows, warped images and the crop region here")


INTERMEDIATES = ("target_landmarks", "reference_landmarks", "expression_flow", "alignment_flow", "warped_target",
                 "warped_reference", "crop", "crop_support", "result", "panel")
"""Pictures ``--save-intermediates`` writes (``NAME.png``; the pipeline may add more, checked again when written)."""


def _check_outputs(args, inputs) -> None:
    """Refuse, before any work, outputs that would overwrite an input or cannot be written."""
    from ._common import check_outputs, output_folder

    out = Path(args.output)
    if out.suffix.lower() != ".png":
        raise InputError(f"-o {out}: the output must be a .png file")
    check_outputs([out, *used_landmark_paths(args)], inputs, what="-o")
    if args.save_intermediates:
        names = [f"{n}.png" for n in INTERMEDIATES]
        output_folder(args.save_intermediates, inputs, names, create=False, what="--save-intermediates")
        check_outputs([out, *(Path(args.save_intermediates) / n for n in names)], what="-o/--save-intermediates")


def used_landmark_paths(args) -> list[Path]:
    """The files beside ``-o`` that get the landmarks used (not over a landmark file they came from)."""
    from ._common import same_file

    out = Path(args.output)
    paths = [out.with_name(f"{out.stem}_{label}_landmarks.pts") for label in ("target", "reference")]
    given = [p for p in (args.target_landmarks, args.reference_landmarks) if p is not None]
    return [p for p in paths if not any(same_file(p, g) for g in given)]


def _mask(path, shape, what):
    from ._common import photo

    m = photo(path)
    if m.shape[:2] != shape:
        raise InputError(f"--{what} {path}: size {m.shape[1]}x{m.shape[0]} differs from the target's {shape[1]}x{shape[0]}")
    return (m if m.ndim == 2 else m.max(axis=2)) > 0


def run(args) -> int:
    from ..apps.transfer import transfer
    from ..viz import draw_landmarks, panel, save_png
    from ._common import check_outputs, model_inputs, photo, photo_landmarks, resolve_model, write_used_landmarks

    out = Path(args.output)
    inputs = [args.target, args.reference, args.target_landmarks, args.reference_landmarks, args.mask, args.add,
              args.remove, *model_inputs(args.model)]
    _check_outputs(args, inputs)
    t0 = time.perf_counter()
    stages = {}
    tgt = photo(args.target, rgb=True)
    ref = photo(args.reference, rgb=True)
    stages["images"] = time.perf_counter() - t0
    detect = {"upsample": args.upsample, "retry": args.retry, "timings": stages}
    lt = photo_landmarks(tgt, args.target_landmarks, face_index=args.face_index, what="target", **detect)
    lr = photo_landmarks(ref, args.reference_landmarks, face_index=args.reference_face_index, what="reference",
                         **detect)
    t1 = time.perf_counter()
    models, faces, definition = resolve_model(args.model)
    stages["models"] = time.perf_counter() - t1
    if not isinstance(models, dict):
        raise InputError(f"--model {args.model}: transfer needs per-expression models (a joint fit), not a single model")
    part = args.part
    if args.click:
        part = np.asarray(args.click)
    elif args.mask:
        part = _mask(args.mask, tgt.shape[:2], "mask")
    add = _mask(args.add, tgt.shape[:2], "add") if args.add else None
    remove = _mask(args.remove, tgt.shape[:2], "remove") if args.remove else None
    print(f"[transfer] inputs ready in {time.perf_counter() - t0:.2f} s; fitting and compositing", file=sys.stderr)
    res = transfer(tgt, ref, lt, lr, models, faces, definition, part=part, mode=args.mode, add=add,
                   remove=remove, detail_gain=args.detail_gain, prior=args.prior, fit_method=args.fit,
                   family="sfm" if args.model == "sfm" else "corpus")
    stages.update(res.timings)
    if args.save_intermediates:   # names the pipeline added since the check before the work
        d = Path(args.save_intermediates)
        images = {"target_landmarks": draw_landmarks(tgt, lt), "reference_landmarks": draw_landmarks(ref, lr),
                  **res.intermediates}
        check_outputs([out, *(d / f"{name}.png" for name in images)], inputs, what="--save-intermediates")
    t1 = time.perf_counter()
    save_png(out, res.result)
    for label, lm in (("target", lt), ("reference", lr)):
        write_used_landmarks(out.with_name(f"{out.stem}_{label}_landmarks.pts"), lm, inputs)
    stages["write"] = time.perf_counter() - t1
    if args.save_intermediates:
        for name, img in images.items():
            save_png(d / f"{name}.png", img)
        names = [n for n in ("target_landmarks", "reference_landmarks", "warped_target", "warped_reference",
                             "crop", "result") if n in images]
        save_png(d / "panel.png", panel([images[n] for n in names], names))
    if res.fit is not None:
        print(f"[transfer] joint fit ({args.fit}): expressions {res.fit.target.model_name} -> "
              f"{res.fit.reference.model_name}, landmark RMS {res.fit.rms:.2f} px", file=sys.stderr)
        if args.fit == "mixture":
            from ..fit import amplified_note

            for label, r in (("target", res.fit.target), ("reference", res.fit.reference)):
                note = amplified_note(r.coefficients, list(models))
                if note:
                    print(f"[transfer] note: {label} {note}", file=sys.stderr)
    print("[transfer] stages (s): " + ", ".join(f"{k} {v:.3f}" for k, v in stages.items()), file=sys.stderr)
    print(f"[transfer] wrote {out} (and the landmarks used, {out.stem}_target_landmarks.pts / "
          f"{out.stem}_reference_landmarks.pts) in {time.perf_counter() - t0:.2f} s", file=sys.stderr)
    return 0
