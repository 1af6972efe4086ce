"""``facegeo generate --out DIR``: write the synthetic corpus (PLY meshes + metadata.json).

The command only replaces or deletes files it wrote itself: into an existing folder it writes
only when every corpus-named file there (``idNN_<expression>.ply``, ``metadata.json``) is listed
in a ``metadata.json`` of that folder written by the generator (``"generator": "facegeo.synth"``).
"""

from __future__ import annotations

import json
from pathlib import Path

HELP = "generate the synthetic face corpus (identities x expressions, one topology) into --out"


def register(parser) -> None:
    parser.add_argument("--out", required=True, type=Path,
                        help="output folder: new, empty, or a corpus folder this command wrote (metadata.json)")
    parser.add_argument("--identities", type=int, default=16, help="number of identities (default 16)")
    parser.add_argument("--seed", type=int, default=0, help="identity family seed (default 0)")
    parser.add_argument("--force", action="store_true",
                        help="also write into a folder that holds other (non-corpus) files; they are kept")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def generator_files(folder: Path) -> set[str] | None:
    """Names of the files the generator wrote into ``folder``, from its ``metadata.json``; None if none.

    A ``metadata.json`` that is unreadable or not written by :mod:`facegeo.synth` counts as none.
    """
    try:
        meta = json.loads((folder / "metadata.json").read_text())
        if meta.get("generator") != "facegeo.synth":
            return None
        pattern = meta.get("files", "{identity}_{expression}.ply")
        return {"metadata.json"} | {pattern.format(identity=i, expression=e)
                                    for i in meta["identities"] for e in meta["expressions"]}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def check_replaceable(folder: Path) -> None:
    """Raise :class:`facegeo.errors.InputError` if generating into ``folder`` could replace or delete
    a corpus-named file that the generator's ``metadata.json`` there does not list."""
    import re

    from ..errors import InputError
    from ..synth import EXPRESSIONS

    if not folder.is_dir():
        return
    # the names write_corpus writes or deletes: idNN_<expression>.ply and metadata.json
    name = re.compile(r"^(id\d{2,}_(" + "|".join(EXPRESSIONS) + r")\.ply|metadata\.json)$")
    corpus_named = sorted(p.name for p in folder.iterdir() if name.match(p.name))
    if not corpus_named:
        return
    listed = generator_files(folder)
    foreign = corpus_named if listed is None else [n for n in corpus_named if n not in listed]
    if foreign:
        raise InputError(f"{folder} holds corpus files that no metadata.json of facegeo generate lists "
                         f"({', '.join(foreign[:5])}{' ...' if len(foreign) > 5 else ''}); refusing to replace "
                         "or delete them: choose a new or empty folder")


def run(args) -> int:
    import sys

    from ..synth import EXPRESSIONS, write_corpus
    from ._common import output_folder

    output_folder(args.out, create=False, what="--out")   # a writable folder, or one that can be made
    check_replaceable(args.out)
    out = write_corpus(args.out, args.identities, args.seed, progress=not args.quiet, force=args.force)
    print(f"wrote {args.identities * len(EXPRESSIONS)} meshes and metadata.json to {out}", file=sys.stderr)
    return 0
