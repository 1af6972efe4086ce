"""Train the packaged eye-centre model (multiscale sparse dictionaries) on rendered faces.

    python scripts/train_eye_model.py [--out facegeo/localize/data/eye_model.npz] [--seed 0]
    python scripts/train_eye_model.py --select     # compare training parameters on validation

Training faces: identities 0 .. TRAIN_IDENTITIES-1 of the generator seed TRAIN_SEED, 2 renders each
(random gaze, lids, pose, lighting; :mod:`facegeo.localize.eyes_synth`), landmarks with 2 % IOD
noise. The same arguments give the same model (seeded rendering, augmentation and K-SVD); the
renders are cached in ``--cache``. ``--select`` trains each variant in ``VARIANTS`` and reports
d_eye on the validation seed (VAL_SEED), never on the test seed; the packaged defaults are the
variant it chose.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

DEFAULTS = {"spacing": (3.2, 2.0, 1.2, 0.7), "patch_shape": (12, 16), "grid": (7, 5), "atoms": 12,
            "sparsity": 8, "bandwidth": 1.0, "iterations": 1, "augment": 1}
# --select (120 training faces, 60 validation faces) chose "4 scales" (mean d_eye 0.0143 against
# 0.0164 for the former 3-scale default (2.4, 1.4, 0.8), 0.0147 with 24 atoms, 0.0200 with 14x20
# patches); the localisation parameters (sparsity 8, bandwidth 1.0, 1 step per scale) are the best
# of benchmarks/eval_eyes.py --split val --select on that model.
VARIANTS = {
    "3 scales": {"spacing": (2.4, 1.4, 0.8)},
    "atoms 24": {"atoms": 24},
    "4 scales": {},
    "patch 14x20": {"patch_shape": (14, 20)},
}


def _train(samples, params, seed):
    from facegeo.localize.eyes import train_eye_model

    return train_eye_model(((s.image, s.landmarks, s.centres) for s in samples), seed=seed, **params)


def _score(model, samples):
    from facegeo.localize.eyes import d_eye, locate_eye_centres

    e = np.array([d_eye(locate_eye_centres(s.image, s.landmarks, model=model)[0], s.centres) for s in samples])
    return [float(np.mean(e < t)) for t in (0.05, 0.10, 0.25)] + [float(e.mean())]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "facegeo/localize/data/eye_model.npz"))
    ap.add_argument("--cache", default="out/eyes_cache")
    ap.add_argument("--seed", type=int, default=0, help="augmentation and K-SVD seed")
    ap.add_argument("--identities", type=int, default=None, help="training identities (default TRAIN_IDENTITIES)")
    ap.add_argument("--select", action="store_true", help="compare VARIANTS on the validation seed")
    ap.add_argument("--report", default="out/benchmarks/train_eye_select.md")
    args = ap.parse_args(argv)

    from facegeo.fileio import write_report
    from facegeo.localize import eyes_synth as es

    n = es.TRAIN_IDENTITIES if args.identities is None else args.identities
    t0 = time.perf_counter()
    train = es.cached_eye_samples(args.cache, es.TRAIN_SEED, n, 2)
    print(f"{len(train)} training faces ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    if args.select:
        val = es.cached_eye_samples(args.cache, es.VAL_SEED, es.VAL_IDENTITIES, 2)
        lines = [f"## eye model training variants, scored on validation (seed {es.VAL_SEED}, {len(val)} faces)", "",
                 "| variant | e < 0.05 | e < 0.10 | e < 0.25 | mean d_eye | train s |", "|---|---|---|---|---|---|"]
        lines[0] += f", trained on {len(train)} faces"
        for name, change in VARIANTS.items():
            t = time.perf_counter()
            model = _train(train, {**DEFAULTS, **change}, args.seed)
            dt = time.perf_counter() - t
            r = _score(model, val)
            lines.append(f"| {name} | " + " | ".join(f"{100 * x:.1f} %" for x in r[:3]) + f" | {r[3]:.4f} | {dt:.0f} |")
            print(lines[-1], file=sys.stderr)
        write_report(args.report, "\n".join(lines) + "\n")
        return 0
    t = time.perf_counter()
    model = _train(train, DEFAULTS, args.seed)
    model = model.with_params(info={**model.info, "train_seed": str(es.TRAIN_SEED),
                                    "train_identities": str(n), "faces": str(len(train))})
    path = model.save(args.out)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB, trained in {time.perf_counter() - t:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
