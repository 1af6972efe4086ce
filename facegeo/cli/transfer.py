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


REFERENCE_MAX_SIDE = 512
"""px: photos up to this size are rasterized by the exact numpy reference, not GL. For a one-shot
process this is faster: importing pyrender and making a GL context cost more than the reference
rasterizer's few rasters at this size (``benchmarks/bench_startup.py``), and both give the same
result (GL ids are re-decided by the exact rule where they could differ)."""


def _raster_backend(*images) -> str:
    """``"reference"`` for small photos unless ``$FACEGEO_GL_BACKEND`` names a backend, else ``"auto"``."""
    import os

    if os.environ.get("FACEGEO_GL_BACKEND", "").strip():
        return "auto"
    return "reference" if max(max(im.shape[:2]) for im in images) <= REFERENCE_MAX_SIDE else "auto"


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


def _detection_jobs(args) -> list:
    """The photos whose landmarks are detected: ``photo_landmarks`` keywords (JSON-able) per photo."""
    jobs = [dict(image=args.target, face_index=args.face_index, what="target"),
            dict(image=args.reference, face_index=args.reference_face_index, what="reference")]
    return [dict(job, upsample=args.upsample, retry=args.retry)
            for job, given in zip(jobs, (args.target_landmarks, args.reference_landmarks)) if not given]


def _detect_child() -> int:
    """Entry of the detection process: ``argv[1]`` the JSON jobs; writes a pickle to stdout.

    The pickle is ``{"landmarks": {what: (68, 2)}, "timings": {...}, "stderr": text}``, or
    ``{"error": exc, "stderr": text}`` for a facegeo error (re-raised by the parent).
    """
    import contextlib
    import io
    import json
    import pickle

    from ..errors import FacegeoError
    from ._common import photo, photo_landmarks

    text = io.StringIO()
    result = {"landmarks": {}, "timings": {}}
    try:
        with contextlib.redirect_stderr(text):
            for job in json.loads(sys.argv[1]):
                img = photo(job.pop("image"), rgb=True)
                result["landmarks"][job["what"]] = photo_landmarks(img, None, timings=result["timings"], **job)
    except FacegeoError as exc:
        result = {"error": exc}
    result["stderr"] = text.getvalue()
    sys.stdout.buffer.write(pickle.dumps(result))
    return 0


def _start_detection(jobs):
    """The detection process for ``jobs`` (see :func:`_detect_child`), or None to detect here.

    dlib loads its detector and 68-point predictor (1.5-3 s) holding the GIL, so a thread would
    not overlap them with the imports and model loading of this process; a second process does.
    ``$FACEGEO_DETECT_INLINE=1`` detects in this process instead (``benchmarks/bench_startup.py``
    compares the two).
    """
    import json
    import os
    import subprocess

    if not jobs or os.environ.get("FACEGEO_DETECT_INLINE", "").strip() not in ("", "0"):
        return None
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    code = "import sys; from facegeo.cli.transfer import _detect_child; sys.exit(_detect_child())"
    try:
        return subprocess.Popen([sys.executable, "-c", code, json.dumps(jobs)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, env=env)
    except OSError:
        return None


def _detected(proc, jobs, images, stages) -> dict:
    """``what -> (68, 2)`` landmarks of ``jobs``: collected from ``proc``, or detected here without one."""
    import pickle

    from ._common import photo_landmarks

    result = None
    if proc is not None:
        t0 = time.perf_counter()
        try:
            out, err = proc.communicate()
        finally:
            if proc.poll() is None:
                proc.kill()
        stages["detection_wait"] = time.perf_counter() - t0
        try:
            result = pickle.loads(out) if proc.returncode == 0 else None
        except (pickle.UnpicklingError, EOFError, ValueError):
            result = None
        if result is None:   # the process failed (not a facegeo error): detect here
            print(f"[transfer] detection process failed ({err.decode(errors='replace').strip()[-300:]}); "
                  "detecting in this process", file=sys.stderr)
    if result is None:
        timings = {}
        found = {job["what"]: photo_landmarks(images[job["what"]], None, timings=timings,
                                              **{k: v for k, v in job.items() if k != "image"}) for job in jobs}
        result = {"landmarks": found, "timings": timings, "stderr": ""}
    sys.stderr.write(result["stderr"])
    if "error" in result:
        raise result["error"]
    for k, v in result["timings"].items():
        stages[k] = stages.get(k, 0.0) + v
    return result["landmarks"]


def run(args) -> int:
    from ._common import photo, photo_landmarks

    t0 = time.perf_counter()
    jobs = _detection_jobs(args)
    from ._common import model_inputs

    inputs = [args.target, args.reference, args.target_landmarks, args.reference_landmarks, args.mask, args.add,
              args.remove, *model_inputs(args.model)]
    _check_outputs(args, inputs)
    proc = _start_detection(jobs)    # dlib loads beside the work below
    try:
        from ..apps.transfer import transfer
        from ..viz import draw_landmarks, panel, save_png
        from ._common import check_outputs, resolve_model, write_used_landmarks

        out = Path(args.output)
        stages = {}
        t1 = time.perf_counter()
        tgt = photo(args.target, rgb=True)
        ref = photo(args.reference, rgb=True)
        stages["images"] = time.perf_counter() - t1
        lm = {"target": args.target_landmarks and photo_landmarks(tgt, args.target_landmarks, what="target"),
              "reference": args.reference_landmarks and photo_landmarks(ref, args.reference_landmarks,
                                                                          what="reference")}
        t1 = time.perf_counter()
        models, faces, definition = resolve_model(args.model)
        stages["models"] = time.perf_counter() - t1
        if jobs:
            lm.update(_detected(proc, jobs, {"target": tgt, "reference": ref}, stages))
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
    lt, lr = lm["target"], lm["reference"]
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
                   family="sfm" if args.model == "sfm" else "corpus", backend=_raster_backend(tgt, ref))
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
