"""``facegeo edit-video IN.webm --magnify 1.5 [--range A:B] -o OUT.mp4``: expression editing in video (thesis ch. 4)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HELP = "edit the expressions of a talking-face video: magnify / suppress a smile, replace a section, change the identity"

PLOTS = ("trajectory.png", "energies.png", "dtw.png")


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("video", type=Path, help="input video (WebM, MP4, AVI, ... as OpenCV's FFmpeg reads it)")
    parser.add_argument("-o", "--output", type=Path, required=True,
                        help="output video: .mp4 (mp4v), .avi (MJPG), .gif, or a folder of PNG frames; "
                             "same frame rate and size as the input")
    edit = parser.add_argument_group("edits (at least one; applied in this order)")
    edit.add_argument("--magnify", type=float, metavar="ALPHA",
                      help="scale the expression about neutral by ALPHA > 1 (Eq. 4.25)")
    edit.add_argument("--suppress", type=float, metavar="ALPHA", help="the same with ALPHA < 1 (0: neutral)")
    edit.add_argument("--range", metavar="A:B", help="frames A..B-1 for --magnify/--suppress (default: the whole clip)")
    edit.add_argument("--reference", default=None, metavar="neutral|ends|K",
                      help="the expression --magnify/--suppress scale about: the model's neutral, the mean of the "
                           "frames just outside --range (default with --range), or frame K's")
    edit.add_argument("--ramp", type=int, default=8, metavar="N",
                      help="frames of the soft ramp inside each end of --range (default 8)")
    edit.add_argument("--replace", metavar="A:B", help="replace frames A..B-1 by interpolation toward --with's expression")
    edit.add_argument("--with", dest="with_frame", type=int, metavar="K", help="the frame whose expression --replace uses")
    edit.add_argument("--identity", metavar="NAME", help="move the identity toward a corpus identity (e.g. id07)")
    edit.add_argument("--amount", type=float, default=0.5, help="how far --identity moves (0..1, default 0.5)")
    parser.add_argument("--track", type=Path, help="landmark track (.npz from facegeo track); default: track the video now")
    parser.add_argument("--model", default="corpus", help="corpus, sfm, or a .npz of per-expression models")
    parser.add_argument("--fit-kind", default="mixture", choices=["auto", "tensor", "mixture"],
                        help="video-fit model kind (default mixture: on rendered ground truth its edits scored "
                             "35.8 dB face PSNR against the tensor's 31.0 at alpha 1.5, benchmarks/eval_video_edit.py; "
                             "auto: the family's default in facegeo.fit.defaults)")
    parser.add_argument("--no-dtw", dest="dtw", action="store_false",
                        help="warp every frame from itself (no DTW choice of source frames)")
    parser.add_argument("--mouth-shift", type=float, default=None, metavar="F",
                        help="largest registration shift of a DTW source's mouth onto the frame's own warp, as a "
                             "fraction of the projected face width (0: not registered; default "
                             "facegeo.apps.video_edit.MOUTH_SHIFT)")
    parser.add_argument("--mouth-tolerance", type=float, default=None, metavar="F",
                        help="a DTW source's mouth still differing from the frame's own warp by more than this "
                             "fraction of the contrast around the lips is not taken (default "
                             "facegeo.apps.video_edit.MOUTH_TOLERANCE; inf: always taken)")
    parser.add_argument("--frames-png", type=Path, metavar="DIR", help="also write the output frames as PNGs here")
    parser.add_argument("--save-intermediates", type=Path, metavar="DIR",
                        help="write the trajectory, energy and DTW plots, side-by-side frames and report.json here")
    parser.add_argument("--report", type=Path, help="write the JSON report (frames edited, without a face, timings) here")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bars on stderr")
    parser.epilog = ("Frames without a face are kept unedited and listed in the report. A range outside the video, "
                     "an unreadable or truncated video, a video whose frame size changes, a track of another "
                     "length, and an output that is an input are refused (exit status 2) before anything is "
                     "written. A scene cut (flagged by the track) splits the fit: each shot is fitted alone and no "
                     "source frame is taken across a cut.")


#: The edit options, as keyword arguments of facegeo.apps.video_edit.edits_from_options (shared
#: with the ``facegeo batch edit-video`` manifest columns).
EDIT_OPTIONS = ("magnify", "suppress", "range", "reference", "ramp", "replace", "with_frame", "identity", "amount")


def build_edits(args, frames: int) -> list:
    """The edits the arguments ask for, checked against the video's ``frames`` (InputError)."""
    from ..apps.video_edit import edits_from_options

    return edits_from_options(frames, **{k: getattr(args, k) for k in EDIT_OPTIONS})


def _ranges_text(frames) -> str:
    """``[3, 4, 5, 9]`` -> ``"3-5, 9"``."""
    frames = list(frames)
    out, start = [], None
    for k, f in enumerate(frames):
        if start is None:
            start = f
        if k == len(frames) - 1 or frames[k + 1] != f + 1:
            out.append(f"{start}" if start == f else f"{start}-{f}")
            start = None
    return ", ".join(out)


def _load_track(args, n: int):
    from ..errors import InputError
    from ..video.track import Track, track_video

    if args.track is None:
        return track_video(args.video, progress=args.progress)
    track = Track.load(args.track)
    if len(track.landmarks) != n or int(getattr(track, "start", 0)) != 0:
        raise InputError(f"--track {args.track}: it holds {len(track.landmarks)} frames from frame "
                         f"{getattr(track, 'start', 0)}, the video {n} frames from 0 (track the whole video)")
    return track


def run(args) -> int:
    import warnings

    import numpy as np

    from ..apps.video_edit import ChangeIdentity, edit_video, fit_shots, lip_vertices, write_intermediates
    from ..errors import InputError
    from ..video.io import probe_video, read_frames, write_video
    from ._common import check_outputs, model_inputs, output_folder, resolve_model, same_file, write_json

    clock = {}
    t0 = time.perf_counter()
    inputs = [args.video] + ([args.track] if args.track else []) + model_inputs(args.model)
    if same_file(args.output, args.video):
        raise InputError(f"-o {args.output}: that is the input video")
    outputs = [args.output, args.report]
    if args.save_intermediates:
        output_folder(args.save_intermediates, inputs, [*PLOTS, "report.json"], create=False,
                      what="--save-intermediates")
        outputs += [args.save_intermediates / n for n in (*PLOTS, "report.json")]
    if args.frames_png:
        if same_file(args.frames_png, args.output):
            raise InputError("--frames-png: the same path as -o")
        output_folder(args.frames_png, inputs, create=False, what="--frames-png")
    check_outputs(outputs, inputs, what="-o")
    for flag, value in (("--mouth-shift", args.mouth_shift), ("--mouth-tolerance", args.mouth_tolerance)):
        if value is not None and not value >= 0:
            raise InputError(f"{flag} {value}: expected a fraction >= 0")
    info = probe_video(args.video)
    frames = read_frames(args.video)
    n = len(frames)
    if info.reported_frames and n < info.reported_frames:
        print(f"facegeo edit-video: {args.video}: {n} frames decoded of {info.reported_frames} reported",
              file=sys.stderr)
    edits = build_edits(args, n)
    if any(isinstance(e, ChangeIdentity) for e in edits) and args.model != "corpus":
        raise InputError("--identity names a corpus identity: it needs --model corpus")
    clock["read"] = time.perf_counter() - t0
    track = _load_track(args, n)
    clock["track"] = time.perf_counter() - t0 - sum(clock.values())
    models, faces, definition = resolve_model(args.model)
    family = "sfm" if args.model == "sfm" else "corpus"
    if not np.asarray(track.found).any():
        warnings.warn(f"{args.video}: no face in any frame; the output is the input unedited", UserWarning)
        result = None
    else:
        fit = fit_shots(track.landmarks, models, definition, cuts=getattr(track, "cuts", ()), kind=args.fit_kind,
                        family=family, progress=args.progress)
        clock["fit"] = time.perf_counter() - t0 - sum(clock.values())
        model = fit.model if getattr(fit, "model", None) is not None else models
        mouth = {k: v for k, v in (("mouth_shift", args.mouth_shift), ("mouth_tolerance", args.mouth_tolerance))
                 if v is not None}
        result = edit_video(frames, fit, edits, landmarks=track, faces=faces, model=model, dtw=args.dtw,
                            lips=lip_vertices(definition), progress=args.progress, **mouth)
        clock["edit"] = time.perf_counter() - t0 - sum(clock.values())
    out_frames = frames if result is None else result.frames
    write_video(args.output, out_frames, info.fps, progress=args.progress)
    if args.frames_png:
        write_video(args.frames_png, out_frames, info.fps)
    clock["write"] = time.perf_counter() - t0 - sum(clock.values())
    report = dict(result.report) if result is not None else {
        "frames": n, "edited": [], "without_face": list(range(n))}
    report.update({"input": str(args.video), "output": str(args.output), "fps": info.fps,
                   "decoded_frames": n, "reported_frames": info.reported_frames,
                   "cuts": [int(c) for c in getattr(track, "cuts", ())],
                   "stage_seconds": {k: round(v, 3) for k, v in clock.items()},
                   "edits": [repr(e) for e in edits]})
    if args.save_intermediates:
        if result is not None:
            write_intermediates(args.save_intermediates, frames, result)
        write_json(args.save_intermediates / "report.json", report)
    if args.report:
        write_json(args.report, report)
    lost = report.get("without_face", [])
    print(f"facegeo edit-video: {len(report['edited'])} of {n} frames edited"
          + (f"; kept unedited without a face: {_ranges_text(lost)}" if lost else "")
          + f"; {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0
