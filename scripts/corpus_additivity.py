"""How far expression is from additive on identity in the synthetic corpus.

For every expression e, the mean displacement over identities D_e = mean_i (S_ie - S_i,neutral)
is added to each identity's neutral face; the residual is S_ie - (S_i,neutral + D_e). Prints the
residual RMS, the expression displacement RMS (of S_ie - S_i,neutral) and their ratio, over all
identities, non-neutral expressions and vertices. Exit code 1 if the ratio is below 0.15.

    python scripts/corpus_additivity.py [CORPUS_DIR]
"""

from __future__ import annotations

import sys

import numpy as np

THRESHOLD = 0.15


def additivity(stack: np.ndarray) -> dict:
    """Residual and displacement RMS (mm) of an ``(I, E, n, 3)`` stack whose expression 0 is neutral."""
    s = np.asarray(stack, dtype=np.float64)
    disp = s[:, 1:] - s[:, :1]
    resid = disp - disp.mean(axis=0, keepdims=True)
    disp_rms = float(np.sqrt(np.mean(np.sum(disp ** 2, axis=-1))))
    resid_rms = float(np.sqrt(np.mean(np.sum(resid ** 2, axis=-1))))
    per_expr = {}
    for k in range(disp.shape[1]):
        d = float(np.sqrt(np.mean(np.sum(disp[:, k] ** 2, axis=-1))))
        r = float(np.sqrt(np.mean(np.sum(resid[:, k] ** 2, axis=-1))))
        per_expr[k + 1] = (r, d)
    return {"residual_rms": resid_rms, "displacement_rms": disp_rms,
            "ratio": resid_rms / disp_rms if disp_rms > 0 else 0.0, "per_expression": per_expr}


def main(argv=None) -> int:
    from facegeo.corpus import Corpus

    argv = sys.argv[1:] if argv is None else argv
    corpus = Corpus.load(argv[0] if argv else None)
    if corpus.expressions[0] != "neutral":
        print("the corpus's first expression must be neutral", file=sys.stderr)
        return 2
    res = additivity(corpus.stack())
    for k, (r, d) in res["per_expression"].items():
        print(f"{corpus.expressions[k]:>12}: residual RMS {r:6.3f} mm, displacement RMS {d:6.3f} mm, ratio {r / d:5.3f}")
    print(f"residual RMS {res['residual_rms']:.3f} mm")
    print(f"expression displacement RMS {res['displacement_rms']:.3f} mm")
    print(f"ratio {res['ratio']:.3f} (threshold {THRESHOLD})")
    return 0 if res["ratio"] >= THRESHOLD else 1


if __name__ == "__main__":
    sys.exit(main())
