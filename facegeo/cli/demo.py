"""``facegeo demo --out DIR``: the main job's pictures on the synthetic corpus (:mod:`facegeo.demo`)."""

from __future__ import annotations

import argparse
import sys
import time

from ..demo import SHEET_IDENTITIES

HELP = "run the main job on the synthetic corpus: contact sheet, posed scenes, inspection views"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out/demo", help="output folder (created; existing demo files are replaced)")
    parser.add_argument("--size", type=int, default=128, help="contact-sheet cell size in pixels")
    parser.add_argument("--backend", default="auto", choices=["auto", "egl", "osmesa"])
    parser.add_argument("--sheet-identities", type=int, default=SHEET_IDENTITIES, metavar="N",
                        help=f"contact-sheet rows: the first N corpus identities (default {SHEET_IDENTITIES}; 0 = all)")


def run(args) -> int:
    from ..corpus import Corpus
    from ..demo import contact_sheet, posed_scenes, transfer_scene
    from ..errors import InputError
    from ..inspect import screenshot_meshes
    from ..viz import save_png
    from ._common import output_folder

    if args.sheet_identities < 0:
        raise InputError(f"--sheet-identities: expected 0 (all) or a positive count, got {args.sheet_identities}")
    t0 = time.perf_counter()
    out = output_folder(args.out)
    corpus = Corpus.load()
    rows = corpus.identities[:args.sheet_identities] if args.sheet_identities else corpus.identities
    written = []
    for shading, name in (("shaded", "contact_sheet.png"), ("albedo", "contact_sheet_albedo.png")):
        sheet = contact_sheet(corpus, size=args.size, shading=shading, backend=args.backend, identities=rows)
        written.append(save_png(out / name, sheet) or out / name)
    written += posed_scenes(corpus, out, backend=args.backend)
    ident = corpus.identities[0]
    written.append(screenshot_meshes(out / "inspect_neutral_smile.png", corpus.vertices(ident, "neutral"),
                                     corpus.faces, corpus.vertices(ident, "smile"),
                                     colors=corpus.colors(ident), landmarks=corpus.landmarks.inner,
                                     title=f"A: {ident}_neutral, B: {ident}_smile"))
    print("[demo] mouth transfer on an unseen identity", file=sys.stderr)
    written.append(transfer_scene(corpus, out, backend=args.backend))
    for p in written:
        print(p)
    print(f"[demo] done in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0
