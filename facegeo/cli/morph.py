"""``facegeo morph A.png B.png -n 8 -o OUT.mp4``: a face morph (3D-aware, or a 2D baseline) as a video."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HELP = "morph photo A into photo B through the interpolated 3D face (or a 2D baseline); writes a video or GIF"


def register(parser: argparse.ArgumentParser) -> None:
    from ._common import add_detection_options

    parser.add_argument("a", help="first photo (the morph has its size)")
    parser.add_argument("b", help="last photo (another size is scaled to fit A's and its margins mirrored)")
    parser.add_argument("-o", "--output", required=True,
                        help="output: .mp4 (mp4v), .avi, .gif, or a path without suffix for a folder of PNG frames")
    parser.add_argument("-n", "--frames", dest="n", type=int, default=8, help="intermediate frames (default 8)")
    parser.add_argument("--method", default="3d", choices=["3d", "crossfade", "mesh", "flow"],
                        help="3d (default): fitted 3D faces + appearance optimization; crossfade, mesh, flow: 2D baselines")
    parser.add_argument("--appearance", default="full", choices=["full", "none", "temporal"],
                        help="3d method: Eq. 5.4 with sources and neighbours (default), the prewarped sources only, "
                             "or the neighbours only (the ablations of the thesis's Fig. 5.5)")
    parser.add_argument("--sweeps", type=int, default=None,
                        help="appearance sweeps (default: until the change per sweep is under the tolerance)")
    parser.add_argument("--model", default="corpus", help="corpus, sfm, or a .npz of per-expression models")
    parser.add_argument("--different-people", action="store_true",
                        help="A and B show different people: fit each with its own identity (default: one joint fit)")
    parser.add_argument("--landmarks-a", help="68 landmarks of A (.pts/.ljson); default: detector")
    parser.add_argument("--landmarks-b", help="68 landmarks of B (.pts/.ljson); default: detector")
    add_detection_options(parser, image="A", reference="B")
    parser.add_argument("--fps", type=float, default=8.0, help="frames per second of the output (default 8)")


def _check_output(args, inputs) -> Path:
    """Refuse, before any work, an output that is an input or cannot be written, or an unknown suffix."""
    from ..errors import InputError
    from ..video.io import output_kind
    from ._common import check_outputs, output_folder, same_file

    out = Path(args.output)
    for src in inputs:
        if src is not None and same_file(out, src):
            raise InputError(f"-o {out} is one of the inputs ({src}); refusing to overwrite it")
    if output_kind(out) == "frames":
        output_folder(out, inputs, create=False, what="-o")
    else:
        check_outputs([out], inputs, what="-o")
    return out


def run(args) -> int:
    from ..apps.morph import morph
    from ..errors import InputError
    from ..video.io import write_video
    from ._common import model_inputs, photo, photo_landmarks, resolve_model

    if args.n < 1:
        raise InputError(f"-n: expected at least 1 intermediate frame, got {args.n}")
    if not args.fps > 0:
        raise InputError(f"--fps: expected a positive frame rate, got {args.fps}")
    if args.sweeps is not None and args.sweeps < 0:
        raise InputError(f"--sweeps: expected a non-negative count, got {args.sweeps}")
    inputs = [args.a, args.b, args.landmarks_a, args.landmarks_b, *model_inputs(args.model)]
    out = _check_output(args, inputs)
    t0 = time.perf_counter()
    stages = {}
    a, b = photo(args.a, rgb=True), photo(args.b, rgb=True)
    stages["images"] = time.perf_counter() - t0
    detect = {"upsample": args.upsample, "retry": args.retry, "timings": stages}

    def landmarks(image, path, given, face_index, label):
        try:
            return photo_landmarks(image, given, face_index=face_index, what=f"{label} ({path})", **detect)
        except InputError as exc:   # name the photo whose face was not found
            raise InputError(f"{path}: {exc}" if str(path) not in str(exc) else str(exc)) from None

    la = landmarks(a, args.a, args.landmarks_a, args.face_index, "A")
    lb = landmarks(b, args.b, args.landmarks_b, args.reference_face_index, "B")
    if a.shape[:2] != b.shape[:2]:
        print(f"[morph] B is {b.shape[1]}x{b.shape[0]}, A {a.shape[1]}x{a.shape[0]}: B scaled to fit A's size, "
              "margins mirrored", file=sys.stderr)
    models = faces = definition = None
    if args.method == "3d":
        t1 = time.perf_counter()
        models, faces, definition = resolve_model(args.model)
        stages["models"] = time.perf_counter() - t1
        from ..models import PCAModel

        if not (isinstance(models, dict) or isinstance(models, PCAModel)):
            raise InputError(f"--model {args.model}: morph needs per-expression models or one PCA model, "
                             f"not a {type(models).__name__}")
    res = morph(a, b, la, lb, n=args.n, method=args.method, models=models, faces=faces, definition=definition,
                same_person=not args.different_people, appearance=args.appearance, sweeps=args.sweeps,
                family="sfm" if args.model == "sfm" else "corpus", progress=True)
    stages.update({f"morph.{k}": v for k, v in res.seconds.items()})
    t1 = time.perf_counter()
    write_video(out, res.frames, args.fps)
    stages["write"] = time.perf_counter() - t1
    if res.sweep_changes:
        print("[morph] appearance sweeps, mean change (grey levels): "
              + ", ".join(f"{c:.3f}" for c in res.sweep_changes), file=sys.stderr)
    print("[morph] stages (s): " + ", ".join(f"{k} {v:.3f}" for k, v in stages.items()), file=sys.stderr)
    print(f"[morph] wrote {out} ({len(res.frames)} frames, method {res.method}) in "
          f"{time.perf_counter() - t0:.2f} s", file=sys.stderr)
    return 0
