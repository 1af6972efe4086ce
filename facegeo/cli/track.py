"""``facegeo track VIDEO -o track.npz``: 68 landmarks through a video (detector on key frames, optical flow between)."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "68 landmarks through a video: dlib on key frames, Lucas-Kanade between, One-Euro smoothing (.npz track)"


def register(parser: argparse.ArgumentParser) -> None:
    from ._common import add_detection_options

    parser.add_argument("video", type=Path, help="input video (anything OpenCV's FFmpeg reads: WebM, MP4, AVI, ...)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="output track (.npz; Track.load reads it)")
    parser.add_argument("--key-every", type=int, default=None, metavar="N",
                        help="frames between detector runs while the track is healthy (default 10)")
    parser.add_argument("--range", default=None, metavar="A:B",
                        help="track frames A to B-1 only (0-based; A or B may be left out)")
    parser.add_argument("--overlay", type=Path, default=None,
                        help="also write the landmarks drawn on the frames (.mp4, .avi, .gif, or a folder of PNGs)")
    parser.add_argument("--no-cache", dest="cache", action="store_false",
                        help="track again even when the cache holds this video's track with these settings")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar on stderr")
    add_detection_options(parser, image="the first frame (later detections follow the tracked face)")
    parser.epilog = ("A video without any face gives an all-lost track (a warning, exit status 0). A range beyond "
                     "the video's end, an unreadable or truncated file, and an output that is the input are "
                     "refused (exit status 2). Tracks are cached under the cache folder (tracks/), keyed by the "
                     "video's SHA-256 and the settings.")


def _parse_range(text: str | None) -> tuple[int, int | None]:
    from ..errors import InputError
    from ..video.io import parse_frame_span

    if text is None:
        return 0, None
    start, stop = parse_frame_span(text, "--range", open_ends=True)
    if start < 0 or (stop is not None and stop <= start):
        raise InputError(f"--range {text}: expected 0 <= A < B")
    return start, stop


def run(args) -> int:
    import sys

    from ..errors import InputError
    from ..video.io import output_kind, probe_video
    from ..video.track import DEFAULT_KEY_EVERY, DlibDetector, track_video, write_overlay
    from ._common import check_outputs, output_folder

    out = Path(args.output)
    if out.suffix.lower() != ".npz":
        raise InputError(f"-o/--output: expected a .npz file, got {out}")
    start, stop = _parse_range(args.range)
    check_outputs([out], [args.video], what="-o/--output")
    if args.overlay is not None:
        if output_kind(args.overlay) == "frames":
            output_folder(args.overlay, [args.video, out], create=False, what="--overlay")
        else:
            check_outputs([out, args.overlay], [args.video], what="--overlay")
    info = probe_video(args.video)
    options = {"upsample": args.upsample, "retry": args.retry,
               "face_index": 0 if args.face_index is None else args.face_index}
    detector = DlibDetector(options["upsample"], retry=options["retry"], face_index=options["face_index"])
    key_every = DEFAULT_KEY_EVERY if args.key_every is None else args.key_every
    track = track_video(args.video, key_every=key_every, start=start, stop=stop, progress=args.progress,
                        cache=args.cache, detector=detector, **options)
    if detector.first is not None:
        for line in detector.first.report("first face"):
            print(line, file=sys.stderr)
    track.save(out)
    n = track.n_frames
    print(f"facegeo track: {args.video}: {n} frames ({track.start}-{track.start + n - 1}) at {info.fps:g} fps"
          + (" (from the cache)" if track.from_cache else "") + f"; face found on {int(track.found.sum())}, lost on "
          f"{int((~track.found).sum())}; detector on {len(track.key_frames)} frames (found the face on "
          f"{int(track.detected.sum())}); {len(track.cuts)} cut(s) -> {out}", file=sys.stderr)
    if args.overlay is not None:
        write_overlay(args.video, track, args.overlay, progress=args.progress)
        print(f"facegeo track: overlay -> {args.overlay}", file=sys.stderr)
    return 0
