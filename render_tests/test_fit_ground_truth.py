"""Fits against ground truth: rendered synthetic faces of identities the corpus does not contain.

A reduced run of ``benchmarks/eval_fit.py`` (same scenes and metrics, from
:mod:`facegeo.testing.fitscenes`): models built from the committed corpus; four test identities
(``sample_identity(1000 + k)``) in scenes of both kinds (``pure``: two corpus expressions;
``mixed``: convex mixtures of corpus expressions' controls), two photos each at 512 x 512, yaw
within +-30 and pitch within +-10 deg; the renderer's ground-truth landmarks plus Gaussian noise
of 0, 1 and 2 px. Methods: two independent single fits (model selection), the joint fit
(Algorithm 7, every expression pair), the tensor joint fit and the joint fit of convex mixtures
of the per-expression models (``fit_joint_mixture``), each with the priors the benchmark chose
on separate validation scenes (stored in :mod:`facegeo.fit.defaults`, never tuned on these
scenes; they are the library's defaults for the corpus models).

Per noise level and kind it prints pose error (deg), mesh error after similarity alignment (mm)
and the expression-flow error (mean EPE over the face region) as a fraction of the mean true
flow magnitude (written to ``fit_ground_truth.md`` in the ``report_dir`` fixture's folder:
``--report-dir``, else a temporary one), and checks, one test per claim on the same fits (a
module-scoped fixture):

- the joint fit's flow error is below that of the two independent fits, for each kind, and on
  pure corpus expressions at most 0.6 times theirs (mean over the noise levels; 0.47 here, 0.41
  on the benchmark's 32 test identities);
- pure corpus expressions: at 1 px the joint fit's flow error is at most 0.20 of the true
  magnitude (0.111 here);
- pose error below 2.5 deg and mesh error below that of the corpus mean shape, for every fit.
- mixed expressions, which no per-expression model represents: the tensor fit's flow error is
  below the per-expression joint fit's, and the mixture fit's below both and at most 0.6 times
  the single fits' (mean over the noise levels);
- the mixture fit at 1 px: at most 0.20 of the true magnitude on pure and on mixed expressions
  (0.135 / 0.180 here; 0.107 / 0.193 on the benchmark's 32 test identities; with the corpus's
  first 16 identities only, as before it grew to 64, the mixed figure was 0.235 there);
- no mixture fit here trips :func:`facegeo.fit.amplified_note` (weights far outside the
  convex region, which the CLIs warn about on real faces the corpus does not hold).

Models: ``Corpus.expression_models()`` (the 64 identities as 32 principal subjects, 31
components per expression) and the tensor of all 64.

Run with ``-s`` to see the table, or ``--report-dir DIR`` to keep it.
"""

from __future__ import annotations

import numpy as np
import pytest

TEST_SEEDS = range(1000, 1004)
NOISE = (0.0, 1.0, 2.0)


@pytest.fixture(scope="module")
def setup():
    from facegeo.corpus import Corpus

    corpus = Corpus.load()  # committed: a failure to load is a failure, not a skip
    from facegeo.models import build_tensor
    from facegeo.synth import face_mesh, sample_identity
    from facegeo.testing.fitscenes import KINDS, make_scene

    assert face_mesh(sample_identity(1000), "neutral")[0].shape[0] == corpus.n_vertices, \
        "the synth generator and the committed corpus differ in vertex count (regenerate the corpus)"
    stack = corpus.stack()
    models = corpus.expression_models()
    tensor = build_tensor(stack, expressions=corpus.expressions,
                          neutral_index=list(corpus.expressions).index("neutral"))
    scenes = [make_scene(s, kind, corpus.faces, corpus.landmarks) for kind in KINDS for s in TEST_SEEDS]
    return corpus, models, tensor, scenes


def _report(table, baseline, ratios) -> str:
    lines = ["mesh error of the corpus mean neutral shape (no fit): "
             + ", ".join(f"{k} {v:.2f} mm" for k, v in baseline.items()),
             "noise px | kind  | fit    | pose err deg | mesh err mm | flow EPE px (true px) | EPE/true | / single"]
    for (sigma, kind, method), r in table.items():
        ratio = r["flow"] / table[sigma, kind, "single"]["flow"]
        lines.append(f"{sigma:8.1f} | {kind:<5} | {method:<7} | {r['pose']:12.2f} | {r['mesh']:11.2f} | "
                     f"{r['epe']:6.2f} ({r['gtflow']:5.2f})        | {r['flow']:8.3f} | {ratio:.2f}")
    lines.append("joint / single flow error (mean over noise): " + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items())
                 + f"; 0.6x goal {'holds' if ratios['pure'] <= 0.6 else 'FAILS'} on pure, "
                 f"{'holds' if ratios['mixed'] <= 0.6 else 'fails'} on mixed")
    mix = table[1.0, "mixed", "mixture"]["flow"]
    lines.append(f"mixture fit at 1 px: pure {table[1.0, 'pure', 'mixture']['flow']:.3f}, mixed {mix:.3f} "
                 f"(0.20 goal {'holds' if mix <= 0.20 else 'fails'} on mixed)")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def fits(setup, report_dir):
    """Every method on every scene at every noise level, with the tuned priors of facegeo.fit.defaults:
    ``{"table": (sigma, kind, method) -> mean metrics, "baseline": kind -> mm, "notes": [...], "ratios": ...}``."""
    from facegeo.fileio import write_report
    from facegeo.fit import amplified_note
    from facegeo.testing.fitscenes import (KINDS, METHODS, TUNED_PRIORS, fit_scene, noisy_landmarks, score,
                                           similarity_rms)

    corpus, models, tensor, scenes = setup
    mean = models["neutral"].mean.reshape(-1, 3)
    baseline = {kind: float(np.mean([(similarity_rms(mean, sc.target.vertices)
                                      + similarity_rms(mean, sc.reference.vertices)) / 2
                                     for sc in scenes if sc.kind == kind])) for kind in KINDS}
    table = {}
    notes = []
    for sigma in NOISE:
        for method in METHODS:
            res = []
            for sc in scenes:
                xt, xr = noisy_landmarks(sc, sigma)
                fitted = fit_scene(method, xt, xr, models, tensor, corpus.landmarks, TUNED_PRIORS[method])
                if method == "mixture":
                    notes += [amplified_note(f.coefficients, list(models)) for f in fitted]
                res.append((sc.kind, score(sc, *fitted, corpus.faces)))
            for kind in KINDS:
                rows = [r for k, r in res if k == kind]
                table[sigma, kind, method] = {m: float(np.mean([r[m] for r in rows])) for m in rows[0]}
    out = {"table": table, "baseline": baseline, "notes": notes}
    out["ratios"] = {kind: mean_flow(out, kind, "joint") / mean_flow(out, kind, "single") for kind in KINDS}
    write_report(report_dir / "fit_ground_truth.md", _report(table, baseline, out["ratios"]))
    return out


def mean_flow(fits, kind, method) -> float:
    """Flow error (fraction of the true magnitude) of ``method`` on ``kind``, mean over the noise levels."""
    return float(np.mean([fits["table"][s, kind, method]["flow"] for s in NOISE]))


@pytest.mark.slow
def test_pose_error_below_2_5_deg(fits):
    for key, r in fits["table"].items():
        assert r["pose"] < 2.5, (key, r)


@pytest.mark.slow
def test_every_fit_recovers_shape(fits):
    # every fit recovers shape: below the error of the mean shape (no fit at all)
    for (sigma, kind, method), r in fits["table"].items():
        assert r["mesh"] < fits["baseline"][kind], (sigma, kind, method, r, fits["baseline"])


@pytest.mark.slow
def test_no_amplified_mixture_weights(fits):
    # faces of the corpus's own family never trip the CLI's "amplified mixture" warning
    assert not any(fits["notes"]), [n for n in fits["notes"] if n]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["pure", "mixed"])
def test_joint_flow_beats_single(fits, kind):
    # the thesis's central claim: sharing the identity gives a better expression flow
    assert mean_flow(fits, kind, "joint") < mean_flow(fits, kind, "single"), (kind, fits["ratios"])


@pytest.mark.slow
def test_joint_at_most_0_6_of_single_on_pure(fits):
    assert fits["ratios"]["pure"] <= 0.6, fits["ratios"]


@pytest.mark.slow
def test_joint_pure_at_1px_within_goal(fits):
    assert fits["table"][1.0, "pure", "joint"]["flow"] <= 0.20, fits["table"][1.0, "pure", "joint"]


@pytest.mark.slow
def test_tensor_beats_joint_on_mixed(fits):
    # continuous expressions: the tensor handles mixtures no per-expression model holds
    assert mean_flow(fits, "mixed", "tensor") < mean_flow(fits, "mixed", "joint")


@pytest.mark.slow
def test_mixture_best_on_mixed(fits):
    # convex mixtures of the per-expression models: best on mixtures
    assert mean_flow(fits, "mixed", "mixture") < min(mean_flow(fits, "mixed", "tensor"),
                                                     mean_flow(fits, "mixed", "joint"))
    assert mean_flow(fits, "mixed", "mixture") <= 0.6 * mean_flow(fits, "mixed", "single")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["pure", "mixed"])
def test_mixture_at_1px_within_goal(fits, kind):
    # as good as the joint fit on pure, and within the goal on mixtures
    assert fits["table"][1.0, kind, "mixture"]["flow"] <= 0.20, fits["table"][1.0, kind, "mixture"]
