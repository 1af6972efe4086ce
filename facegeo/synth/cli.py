"""``facegeo generate``: write the synthetic corpus (PLY meshes + metadata.json)."""

from __future__ import annotations

HELP = "generate the synthetic face corpus (identities x expressions, one topology)"


def register(parser) -> None:
    parser.add_argument("--out", default=None, help="output folder (default: the repository's meshes_synth)")
    parser.add_argument("--identities", type=int, default=16, help="number of identities (default 16)")
    parser.add_argument("--seed", type=int, default=0, help="identity family seed (default 0)")
    parser.add_argument("--force", action="store_true", help="write into a folder that holds other files")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args) -> int:
    import sys

    from ..paths import corpus_dir
    from . import EXPRESSIONS, write_corpus

    out = write_corpus(args.out or corpus_dir(), args.identities, args.seed, progress=not args.quiet,
                       force=args.force)
    print(f"wrote {args.identities * len(EXPRESSIONS)} meshes and metadata.json to {out}", file=sys.stderr)
    return 0
