"""``facegeo batch fit|transfer MANIFEST -o OUTDIR``: many fits or transfers, resumable, on Dask."""

from __future__ import annotations

import argparse
import sys

from ..errors import InputError

HELP = "run fits or transfers over a manifest (CSV / JSONL / folder glob), resumable, on a Dask cluster or serially"

_EPILOG = """\
manifest columns:
  fit       image[,landmarks][,reference,reference_landmarks]   (or a folder / glob of images;
            NAME.pts beside an image is its landmarks; no landmarks: dlib detector)
  transfer  target,reference[,part][,target_landmarks,reference_landmarks]
outputs: OUTDIR/items/<key>/ per item (key = hash of the input bytes and options; done.json
marks it finished), OUTDIR/results.csv and results.parquet (one row per item). Rerunning the
same command resumes: finished items are not recomputed.
"""


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``facegeo batch`` to ``parser``."""
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = _EPILOG
    parser.add_argument("kind", help="fit or transfer (edit-video and morph: not available yet)")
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
    parser.add_argument("--corpus", help="corpus folder for the models (default: the packaged synthetic corpus)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _options(args) -> dict:
    opts = {}
    if args.corpus:
        opts["corpus"] = args.corpus
    if args.kind == "transfer":
        if args.part:
            opts["part"] = args.part
        if args.mode:
            opts["mode"] = args.mode
    elif args.part or args.mode:
        raise InputError(f"--part and --mode are transfer options, not {args.kind} ones")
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
