"""``facegeo stitch IN.webm --cut a:b [--frames N] -o OUT.mp4``: remove a clip, fill the gap with a 3D morph."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "remove frames a..b-1 of a video and fill the gap with a 3D-aware morph between the frames around it"


def register(parser: argparse.ArgumentParser) -> None:
    from ._common import add_detection_options

    parser.add_argument("video", help="input video (any format OpenCV reads: .webm, .mp4, .avi)")
    parser.add_argument("--cut", required=True, metavar="A:B",
                        help="frames to remove, half-open: A:B removes frames A .. B-1 (0-based); frames A-1 and B "
                             "must exist and become the ends of the morph")
    parser.add_argument("--frames", type=int, default=None,
                        help="length of the filler morph (default min(B-A, 8)); need not equal B-A")
    parser.add_argument("-o", "--output", required=True, help="output video: .mp4, .avi, .gif, or a folder of PNGs")
    parser.add_argument("--fps", type=float, default=None, help="output frame rate (default: the input's)")
    parser.add_argument("--model", default="corpus", help="corpus, sfm, or a .npz of per-expression models")
    parser.add_argument("--appearance", default="full", choices=["full", "none", "temporal"],
                        help="appearance optimization of the morph (see facegeo morph)")
    parser.add_argument("--landmarks-before", help="68 landmarks of frame A-1 (.pts/.ljson); default: detector")
    parser.add_argument("--landmarks-after", help="68 landmarks of frame B (.pts/.ljson); default: detector")
    add_detection_options(parser, image="each frame")


def run(args) -> int:
    import time

    from ..apps.stitch import default_filler_length, parse_cut, stitch
    from ..errors import InputError
    from ..video.io import output_kind, probe_video
    from ._common import check_outputs, model_inputs, output_folder, photo_landmarks, resolve_model

    cut = parse_cut(args.cut)
    if args.frames is not None and args.frames < 1:
        raise InputError(f"--frames: expected a filler length of at least 1, got {args.frames}")
    inputs = [args.video, args.landmarks_before, args.landmarks_after, *model_inputs(args.model)]
    out = Path(args.output)
    if output_kind(out) == "frames":
        output_folder(out, inputs, create=False, what="-o")
    else:
        check_outputs([out], inputs, what="-o")
    info = probe_video(args.video)
    a, b = cut
    t0 = time.perf_counter()
    models, faces, definition = resolve_model(args.model)
    t_model = time.perf_counter() - t0
    given = {f"frame {a - 1}": args.landmarks_before, f"frame {b}": args.landmarks_after}

    def landmarks(image, name):
        return photo_landmarks(image, given[name], face_index=args.face_index, upsample=args.upsample,
                               retry=args.retry, what=name)

    k = default_filler_length(cut) if args.frames is None else args.frames
    print(f"facegeo stitch: {args.video}: {info.width}x{info.height}, {info.fps:g} fps; removing frames {a}..{b - 1} "
          f"({b - a}), filling with {k} morph frames", file=sys.stderr)
    res = stitch(args.video, cut, frames=k, output=out, fps=args.fps, landmarks=landmarks, models=models,
                 faces=faces, definition=definition, appearance=args.appearance, progress=True)
    times = {"model": t_model, **res.seconds, **{f"morph.{s}": v for s, v in res.morph.seconds.items()}}
    print("stage seconds: " + ", ".join(f"{s} {v:.2f}" for s, v in times.items()), file=sys.stderr)
    print(f"wrote {res.output} ({res.output_frames} frames from {res.input_frames}; filler at frames "
          f"{a}..{a + k - 1})")
    return 0
