"""``facegeo batch fit|transfer|edit-video|morph MANIFEST -o OUTDIR``: many fits, transfers, video edits or
morphs, resumable, on Dask."""

from __future__ import annotations

import argparse
import sys

from ..errors import InputError

HELP = "run fits, transfers, video edits or morphs over a manifest (CSV / JSONL / folder glob), resumable, on a Dask cluster or serially"

_EPILOG = """\
manifest columns:
  fit       image[,landmarks][,reference,reference_landmarks]   (or a folder / glob of images;
            NAME.pts beside an image is its landmarks; no landmarks: dlib detector)
  transfer  target,reference[,part][,target_landmarks,reference_landmarks]
  edit-video  video[,track],magnify|suppress|replace+with|identity[,amount][,range][,reference][,ramp]
            (the options of facegeo edit-video; track: .npz of facegeo track, default: tracked now);
            writes edited.mp4, report.json, track.npz; the frames are synthesized in chunks of
            --chunk-frames frames, each a Dask task of its own (serially with --workers 0)
  morph     a,b[,n][,method][,landmarks_a,landmarks_b]   -> morph.mp4 (--format gif: morph.gif)
outputs: OUTDIR/items/<key>/ per item (key = hash of the input bytes and options; done.json
marks it finished), OUTDIR/results.csv and results.parquet (one row per item). Rerunning the
same command resumes: finished items are not recomputed.
"""


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``facegeo batch`` to ``parser``."""
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = _EPILOG
    parser.add_argument("kind", help="fit, transfer, edit-video or morph")
    parser.add_argument("manifest", help="a .csv or .jsonl manifest, or a folder / glob pattern of images (fit)")
    parser.add_argument("-o", "--out", required=True, help="output folder (created; reuse it to resume)")
    parser.add_argument("--workers", type=int, help="worker processes of the local Dask cluster (default: one per "
                                                    "CPU core); 0 runs the items serially in this process")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="join a running Dask cluster (e.g. tcp://10.0.0.5:8786) instead of starting one")
    parser.add_argument("--retries", type=int, default=2,
                        help="retries of an item after an unexpected error or a dead worker (default 2)")
    parser.add_argument("--chunk", type=int, default=1,
                        help="items per Dask task (default 1; larger for many small items: less overhead per item)")
    parser.add_argument("--retry-failed", action="store_true",
                        help="also rerun items a previous run recorded as failed")
    parser.add_argument("--part", help="transfer: the part where the manifest has no part column (default mouth)")
    parser.add_argument("--mode", choices=["full", "expression", "component", "2d"],
                        help="transfer mode (default full)")
    parser.add_argument("--chunk-frames", type=int,
                        help="edit-video: output frames per synthesis task (default: one chunk in process, 2 per "
                             "worker thread on a cluster, balanced over the edited frames)")
    parser.add_argument("--fit-kind", choices=["auto", "tensor", "mixture"],
                        help="edit-video: video-fit model kind (default mixture, as facegeo edit-video)")
    parser.add_argument("--blend", choices=["membrane", "poisson", "paste"], help="edit-video: compositing (default membrane)")
    parser.add_argument("-n", "--frames", dest="n", type=int,
                        help="morph: intermediate frames where the manifest has no n column (default 8)")
    parser.add_argument("--method", choices=["3d", "crossfade", "mesh", "flow"],
                        help="morph: method where the manifest has no method column (default 3d)")
    parser.add_argument("--appearance", choices=["full", "none", "temporal"], help="morph: 3d appearance (default full)")
    parser.add_argument("--format", choices=["mp4", "gif"], help="morph: output format (default mp4)")
    parser.add_argument("--fps", type=float, help="morph: frames per second of the output (default 8)")
    parser.add_argument("--backend", choices=["auto", "reference", "egl", "osmesa"],
                        help="edit-video, morph: raster backend of the maps (default auto)")
    parser.add_argument("--corpus", help="corpus folder for the models (default: the packaged synthetic corpus)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


#: Per-kind options of the command line: argparse destination -> the kind's option name.
_KIND_OPTIONS = {"transfer": {"part": "part", "mode": "mode"},
                 "edit-video": {"chunk_frames": "chunk_frames", "fit_kind": "fit_kind", "blend": "blend",
                                "backend": "backend"},
                 "morph": {"n": "n", "method": "method", "appearance": "appearance", "format": "format", "fps": "fps",
                           "backend": "backend"}}


def _options(args) -> dict:
    opts = {}
    if args.corpus:
        opts["corpus"] = args.corpus
    own = _KIND_OPTIONS.get(args.kind, {})
    for dest in dict.fromkeys(d for names in _KIND_OPTIONS.values() for d in names):
        value = getattr(args, dest, None)
        if value is None:
            continue
        if dest not in own:
            kinds = " and ".join(k for k, names in _KIND_OPTIONS.items() if dest in names)
            flag = "--" + dest.replace("_", "-")
            raise InputError(f"{flag} is a {kinds} option, not a {args.kind} one")
        opts[own[dest]] = value
    if opts.get("chunk_frames") is not None and opts["chunk_frames"] < 1:
        raise InputError(f"--chunk-frames: expected at least 1, got {opts['chunk_frames']}")
    if opts.get("n") is not None and opts["n"] < 1:
        raise InputError(f"-n: expected at least 1 intermediate frame, got {opts['n']}")
    if opts.get("fps") is not None and not opts["fps"] > 0:
        raise InputError(f"--fps: expected a positive frame rate, got {opts['fps']}")
    return opts


def run(args) -> int:
    """Run ``facegeo batch``; returns 0 when every item is done, 1 when some failed, 130 when interrupted."""
    from ..batch.engine import run_batch
    from ..batch.items import get_kind
    from ..batch.manifest import read_manifest

    kind = get_kind(args.kind)
    if args.workers is not None and args.scheduler:
        raise InputError("--workers and --scheduler exclude each other (the cluster's workers run the items)")
    items = read_manifest(args.manifest, kind)
    try:
        res = run_batch(kind, items, args.out, options=_options(args), workers=args.workers, scheduler=args.scheduler,
                        retries=args.retries, retry_failed=args.retry_failed, chunk=args.chunk,
                        progress=not args.no_progress)
    except KeyboardInterrupt:
        print("[batch] interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    return 1 if res.failed else 0
