"""The long fuzz run over every facegeo file reader (the bounded one is tests/test_fuzz.py).

    python scripts/fuzz_readers.py --inputs 100000 --seed 1 [--jobs 2] [--out out/fuzz]

``--inputs`` is the total, spread evenly over the targets (``--targets`` to pick some). Each
reader runs in worker processes under a 1 GiB address-space budget (``--memory-mb``); one
worker per (reader, chunk), so the max RSS printed is per reader. Printed per reader: inputs
tried, accepted, refusals by facegeo error type, failures by type (anything else: other
exceptions, MemoryError, broken contracts, crashed or hung workers), max RSS and seconds; then
each distinct failure (reader, type, innermost frame) with a reproducer folder under ``--out``
(and with ``--minimize`` a reduced input that fails the same way). ``--minutes`` stops starting
new chunks after that long. Exit status 1 when a reader failed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from facegeo.testing import fuzz  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--inputs", type=int, default=100_000, help="total inputs over all targets")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--targets", nargs="*", default=list(fuzz.TARGETS), choices=list(fuzz.TARGETS))
    ap.add_argument("--jobs", type=int, default=1, help="worker processes at once")
    ap.add_argument("--chunk", type=int, default=2000, help="inputs per worker")
    ap.add_argument("--memory-mb", type=int, default=fuzz.MEMORY_LIMIT >> 20,
                    help="address space a worker may add after its imports (MiB)")
    ap.add_argument("--hang-s", type=float, default=20.0)
    ap.add_argument("--minutes", type=float, default=None, help="start no new chunk after this long")
    ap.add_argument("--out", default="out/fuzz", help="reproducers and report.json go here")
    ap.add_argument("--minimize", action="store_true", help="reduce one reproducer per distinct failure")
    ap.add_argument("--examples", type=int, default=2, help="reproducer folders written per distinct failure")
    args = ap.parse_args(argv)

    per = {t: args.inputs // len(args.targets) + (i < args.inputs % len(args.targets))
           for i, t in enumerate(args.targets)}
    t0 = time.time()
    deadline = t0 + 60 * args.minutes if args.minutes else None
    print(f"fuzzing {sum(per.values())} inputs over {len(per)} readers, seed {args.seed}, {args.jobs} worker(s), "
          f"{args.memory_mb} MiB per worker", flush=True)
    report = fuzz.run_fuzz(list(per), per, args.seed, jobs=args.jobs, chunk=args.chunk,
                           memory_limit=args.memory_mb << 20, hang_s=args.hang_s, per_target_worker=True,
                           deadline=deadline, log=lambda s: print(f"[{time.time() - t0:6.0f} s] {s}", flush=True))
    wall = time.time() - t0
    total = sum(report.tried.values())
    print(f"\n{total} inputs in {wall:.0f} s ({total / wall:.0f} per second), seed {args.seed}\n")
    print(report.table())

    out = Path(args.out)
    distinct = report.distinct()
    rows = []
    if distinct:
        print(f"\n{len(distinct)} distinct failures (reader, type, where):")
    seeds = fuzz.make_seeds_cached()
    for (target, kind, where), fs in sorted(distinct.items()):
        owned = "owned" if fuzz._target(target).owned else "to fix after merge"
        paths = []
        for f in fs[:args.examples]:
            folder = out / "repro" / f"{target}-{f.index}"
            folder.mkdir(parents=True, exist_ok=True)
            inp = fuzz.make_input(seeds, target, args.seed, f.index)
            for name, data in inp.files.items():
                (folder / name).write_bytes(data)
            paths.append(str(folder / inp.main if inp.main != "." else folder))
        row = {"target": target, "reader": fuzz._target(target).reader, "type": kind, "where": where, "count": len(fs),
               "owned": owned == "owned", "message": fs[0].message[:300], "indices": [f.index for f in fs[:20]],
               "reproducers": paths, "mutated_file": fs[0].mutated}
        if args.minimize and kind not in ("WorkerDied", "Hang"):
            small = fuzz.minimize(fs[0], memory_limit=args.memory_mb << 20)
            p = out / "minimal" / f"{target}-{fs[0].index}-{fs[0].mutated}"
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(small)
            row["minimal"] = str(p)
            row["minimal_bytes"] = len(small)
            row["minimal_preview"] = small[:160].decode("latin-1")
        rows.append(row)
        print(f"- {target} [{owned}] {kind} at {where}: {len(fs)} x; e.g. {paths[0]}"
              + (f"; minimal {row['minimal_bytes']} bytes: {row['minimal']}" if "minimal" in row else "")
              + f"\n    {fs[0].message[:200]}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps({
        "seed": args.seed, "inputs": total, "seconds": wall, "memory_mb": args.memory_mb,
        "per_reader": {t: {"reader": fuzz._target(t).reader, "tried": report.tried[t], "accepted": report.accepted[t],
                           "refused": dict(report.refused.get(t, {})),
                           "failures": sum(1 for f in report.failures if f.target == t),
                           "max_rss_mb": round(report.max_rss.get(t, 0) / 2 ** 20, 1),
                           "seconds": round(report.seconds[t], 1)} for t in report.tried},
        "distinct_failures": rows}, indent=1))
    print(f"\nreport: {out / 'report.json'}")
    return 1 if report.failures else 0


if __name__ == "__main__":
    sys.exit(main())
