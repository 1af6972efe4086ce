"""Backward-map validity against an independent exact visibility test, on rendered scenes of both models.

    python benchmarks/eval_visibility.py [--scenes 16] [--size 512] [--max-yaw 15] [--out out/benchmarks]

Scenes: :func:`facegeo.testing.fitscenes.make_scene` (corpus generator, seeds 7000+k) and
:func:`facegeo.testing.sfm_scenes.make_sfm_scene` (Surrey Face Model, seeds 7000+k, if
``../shared/data`` has it), kinds alternating pure / mixed, each photo's yaw within
``+-max_yaw`` (so the two views are at most ``2 max_yaw`` = 30 deg apart) and pitch within
+-10 deg. The map goes from the reference photo (source) to the target photo (destination):
expression and pose change together.

Truth: :func:`facegeo.testing.visibility.visibility_truth` (float64 source positions, a ray
against every triangle near each point, found by a k-d tree; shares only the reference's
inside test with the code under test). Scored per scene (:func:`~facegeo.testing.visibility.compare_maps`):
validity disagreement over the face pixels with the destination's 1 px silhouette band excluded
(and over all face pixels), and the largest map difference on pixels valid in both. Maps:

- ``exact``: ``backward_map(backend="reference")``, the default (exact visibility);
- ``gl``: ``backward_map(method="gl")``, the default on GL (transfer's maps);
- ``plane``: ``visibility="plane"`` (the test before; 1 px depth slack), for comparison;
- ``gl-plane``: ``method="gl", visibility="plane"`` (the two GL draws).

Also the GL raster of both views (:func:`facegeo.render.rasterize`, GL ids with pixels near
edges re-decided by the exact rule) against the reference's ids: pixels that differ.

Goals (issue 14): disagreement <= 0.1 % in every scene for ``exact`` and ``gl``; the ``gl`` map
within 0.5 px of the exact one on every pixel valid in both. Writes ``eval_visibility.md`` and
``.json`` to ``--out``; exits 1 if a goal is missed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

GOAL_DISAGREE = 1e-3
GOAL_MAP_PX = 0.5
METHODS = {"exact": dict(backend="reference"), "gl": dict(method="gl"),
           "plane": dict(backend="reference", visibility="plane"), "gl-plane": dict(method="gl", visibility="plane")}
GOALS_FOR = ("exact", "gl")


def scene_pairs(model: str, n: int, size: int, max_yaw: float, seed0: int = 7000):
    """``(name, src (n, 3) px, dst (n, 3) px, faces)`` of ``n`` scenes of ``model`` ("corpus" / "sfm")."""
    from facegeo.testing.fitscenes import KINDS, make_scene

    if model == "sfm":
        from facegeo.models.sfm import load_sfm
        from facegeo.testing.sfm_scenes import make_sfm_scene

        sfm = load_sfm(n_identities=4)
        make = lambda seed, kind: make_sfm_scene(seed, kind, sfm, size, max_yaw=max_yaw)
        faces = sfm.faces
    else:
        from facegeo.corpus import Corpus

        corpus = Corpus.load()
        faces = corpus.faces
        make = lambda seed, kind: make_scene(seed, kind, faces, corpus.landmarks, size, max_yaw=max_yaw)
    for k in range(n):
        seed, kind = seed0 + k, KINDS[k % 2]
        sc = make(seed, kind)
        r, t = sc.reference, sc.target
        yaw = np.degrees(abs(r.camera.yaw - t.camera.yaw))
        yield (f"{model} {seed} {kind} ({yaw:.0f} deg apart)", r.camera.project(r.vertices),
               t.camera.project(t.vertices), np.asarray(faces, np.int64))


def evaluate(src, dst, faces, size, methods=METHODS) -> dict:
    """Scores of each map method against the truth on one view pair, with their times (s)."""
    from facegeo.flow import backward_map
    from facegeo.testing.visibility import compare_maps, visibility_truth

    from facegeo.render import rasterize
    from facegeo.render.reference import reference_triangle_ids

    truth = visibility_truth(src, dst, faces, (size, size))
    row = {}
    # the GL raster (ids re-decided near edges) against the reference, both views
    row["raster_id_mismatch"] = int(sum((rasterize(v, faces, size).triangle
                                         != reference_triangle_ids(v, faces, size, size)).sum() for v in (src, dst)))
    for name, kw in methods.items():
        t0 = time.perf_counter()
        m, v = backward_map(src, dst, faces, size, **kw)
        row[name] = dict(compare_maps(truth, m, v), seconds=time.perf_counter() - t0)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=16, help="scenes per model")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--max-yaw", type=float, default=15.0)
    ap.add_argument("--models", nargs="+", default=["corpus", "sfm"], choices=["corpus", "sfm"])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "out" / "benchmarks")
    args = ap.parse_args(argv)
    from facegeo.models.sfm import sfm_dir

    load0 = tuple(round(x, 2) for x in os.getloadavg())
    rows = []
    for model in args.models:
        if model == "sfm" and sfm_dir() is None:
            print("sfm: Surrey Face Model data not found, skipped", file=sys.stderr)
            continue
        for name, s, d, f in scene_pairs(model, args.scenes, args.size, args.max_yaw):
            row = evaluate(s, d, f, args.size)
            rows.append({"scene": name, **row})
            print(name, " ".join(f"{m}: {100 * row[m]['disagree']:.3f} % / {row[m]['map_max']:.2g} px" for m in METHODS),
                  f"GL raster ids differing from the reference: {row['raster_id_mismatch']}", file=sys.stderr)
    lines = ["# eval_visibility: backward-map validity vs an independent exact visibility test", "",
             f"{args.scenes} scenes per model at {args.size} px, yaw within +-{args.max_yaw:g} deg per view; "
             f"load average before {load0}, after {tuple(round(x, 2) for x in os.getloadavg())}.",
             "Disagreement: % of face pixels (1 px destination silhouette band excluded; all face pixels in "
             "brackets); map: largest |map - truth| (px) on pixels valid in both.", "",
             "| scene | face px | " + " | ".join(f"{m} disagree | {m} map" for m in METHODS) + " | GL raster ids != reference |",
             "|---|---|" + "---|---|" * len(METHODS) + "---|"]
    for r in rows:
        cells = [f"{100 * r[m]['disagree']:.3f} % ({100 * r[m]['disagree_all']:.3f} %) | {r[m]['map_max']:.2g}"
                 for m in METHODS]
        lines.append(f"| {r['scene']} | {r['exact']['face_px']} | " + " | ".join(cells) + f" | {r['raster_id_mismatch']} |")
    ok = True
    lines += ["", "| map | worst disagreement | mean | worst map px | mean time (s) | goal |", "|---|---|---|---|---|---|"]
    for m in METHODS:
        worst = max(r[m]["disagree"] for r in rows) if rows else 0.0
        worst_map = max(r[m]["map_max"] for r in rows) if rows else 0.0
        met = worst <= GOAL_DISAGREE and (m != "gl" or worst_map <= GOAL_MAP_PX)
        if m in GOALS_FOR:
            ok &= met
        goal = ("met" if met else "MISSED") if m in GOALS_FOR else "(comparison)"
        lines.append(f"| {m} | {100 * worst:.3f} % | {100 * np.mean([r[m]['disagree'] for r in rows]):.3f} % | "
                     f"{worst_map:.2g} | {np.mean([r[m]['seconds'] for r in rows]):.2f} | {goal} |")
    mismatch = sum(r["raster_id_mismatch"] for r in rows)
    lines += ["", f"GL raster (edge fix-up) vs reference ids, both views of every scene: {mismatch} pixels differ."]
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "eval_visibility.md").write_text(text)
    (args.out / "eval_visibility.json").write_text(json.dumps({"args": vars(args) | {"out": str(args.out)},
                                                               "rows": rows}, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
