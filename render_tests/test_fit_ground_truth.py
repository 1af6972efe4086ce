"""Fits against ground truth: rendered synthetic faces of identities the corpus does not contain.

A reduced run of ``benchmarks/eval_fit.py`` (same scenes and metrics, from
:mod:`facegeo.fit.evaluate`): models built from the committed corpus; four test identities
(``sample_identity(1000 + k)``) in scenes of both kinds (``pure``: two corpus expressions;
``mixed``: convex mixtures of corpus expressions' controls), two photos each at 512 x 512, yaw
within +-30 and pitch within +-10 deg; the renderer's ground-truth landmarks plus Gaussian noise
of 0, 1 and 2 px. Methods: two independent single fits (model selection), the joint fit
(Algorithm 7, every expression pair), the tensor joint fit and the joint fit of convex mixtures
of the per-expression models (``fit_joint_mixture``), each with the priors the benchmark chose
on separate validation scenes (constants below, never tuned on these scenes).

Per noise level and kind it prints pose error (deg), mesh error after similarity alignment (mm)
and the expression-flow error (mean EPE over the face region) as a fraction of the mean true
flow magnitude, and checks:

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
- no mixture fit here trips :func:`facegeo.fit.joint.amplified_note` (weights far outside the
  convex region, which the CLIs warn about on real faces the corpus does not hold).

Models: ``Corpus.expression_models()`` (the 64 identities as 32 principal subjects, 31
components per expression) and the tensor of all 64.

Run with ``-s`` to see the table.
"""

from __future__ import annotations

import numpy as np
import pytest

from facegeo.landmarks import MOUTH2_WEIGHTS, UNIFORM_WEIGHTS

TEST_SEEDS = range(1000, 1004)
NOISE = (0.0, 1.0, 2.0)
# chosen by `python benchmarks/eval_fit.py` (validation seeds 3000-3015, both kinds, 1 px noise;
# weights None = the thesis's, MOUTH2 = uniform with the mouth at 2, UNIFORM = all 1):
PRIORS = {"single": {"prior": 8.0, "weights": MOUTH2_WEIGHTS}, "joint": {"prior": 0.02, "weights": UNIFORM_WEIGHTS},
          "tensor": {"prior_identity": 1.0, "prior_expression": 1.0, "weights": MOUTH2_WEIGHTS},
          "mixture": {"prior": 0.3, "prior_mixture": 0.1, "prior_style": 0.3, "sparsity": 3.0,
                      "weights": UNIFORM_WEIGHTS}}


@pytest.fixture(scope="module")
def setup():
    from facegeo.corpus import Corpus

    corpus = Corpus.load()  # committed: a failure to load is a failure, not a skip
    from facegeo.fit.evaluate import KINDS, make_scene
    from facegeo.models import build_tensor
    from facegeo.synth import face_mesh, sample_identity

    assert face_mesh(sample_identity(1000), "neutral")[0].shape[0] == corpus.n_vertices, \
        "the synth generator and the committed corpus differ in vertex count (regenerate the corpus)"
    stack = corpus.stack()
    models = corpus.expression_models()
    tensor = build_tensor(stack, expressions=corpus.expressions,
                          neutral_index=list(corpus.expressions).index("neutral"))
    scenes = [make_scene(s, kind, corpus.faces, corpus.landmarks) for kind in KINDS for s in TEST_SEEDS]
    return corpus, models, tensor, scenes


@pytest.mark.slow
def test_fits_against_ground_truth(setup):
    from facegeo.fit.evaluate import KINDS, METHODS, fit_scene, noisy_landmarks, score, similarity_rms
    from facegeo.fit.joint import amplified_note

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
                fits = fit_scene(method, xt, xr, models, tensor, corpus.landmarks, PRIORS[method])
                if method == "mixture":
                    notes += [amplified_note(f.coefficients, list(models)) for f in fits]
                res.append((sc.kind, score(sc, *fits, corpus.faces)))
            for kind in KINDS:
                rows = [r for k, r in res if k == kind]
                table[sigma, kind, method] = {m: float(np.mean([r[m] for r in rows])) for m in rows[0]}
    print("\nmesh error of the corpus mean neutral shape (no fit): "
          + ", ".join(f"{k} {v:.2f} mm" for k, v in baseline.items()))
    print("noise px | kind  | fit    | pose err deg | mesh err mm | flow EPE px (true px) | EPE/true | / single")
    for (sigma, kind, method), r in table.items():
        ratio = r["flow"] / table[sigma, kind, "single"]["flow"]
        print(f"{sigma:8.1f} | {kind:<5} | {method:<7} | {r['pose']:12.2f} | {r['mesh']:11.2f} | "
              f"{r['epe']:6.2f} ({r['gtflow']:5.2f})        | {r['flow']:8.3f} | {ratio:.2f}")

    def mean_flow(kind, method):
        return float(np.mean([table[s, kind, method]["flow"] for s in NOISE]))

    ratios = {kind: mean_flow(kind, "joint") / mean_flow(kind, "single") for kind in KINDS}
    print("joint / single flow error (mean over noise): " + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items())
          + f"; 0.6x goal {'holds' if ratios['pure'] <= 0.6 else 'FAILS'} on pure, "
          f"{'holds' if ratios['mixed'] <= 0.6 else 'fails'} on mixed")
    for (sigma, kind, method), r in table.items():
        assert r["pose"] < 2.5, (sigma, kind, method, r)
        # every fit recovers shape: below the error of the mean shape (no fit at all)
        assert r["mesh"] < baseline[kind], (sigma, kind, method, r, baseline)
    # faces of the corpus's own family never trip the CLI's "amplified mixture" warning
    assert not any(notes), [n for n in notes if n]
    for kind in KINDS:
        # the thesis's central claim: sharing the identity gives a better expression flow
        assert mean_flow(kind, "joint") < mean_flow(kind, "single"), (kind, ratios)
    assert ratios["pure"] <= 0.6, ratios
    assert table[1.0, "pure", "joint"]["flow"] <= 0.20, table[1.0, "pure", "joint"]
    # continuous expressions: the tensor handles mixtures no per-expression model holds
    assert mean_flow("mixed", "tensor") < mean_flow("mixed", "joint")
    # convex mixtures of the per-expression models: best on mixtures, as good as the joint fit on pure
    mix = table[1.0, "mixed", "mixture"]["flow"]
    print(f"mixture fit at 1 px: pure {table[1.0, 'pure', 'mixture']['flow']:.3f}, mixed {mix:.3f} "
          f"(0.20 goal {'holds' if mix <= 0.20 else 'fails'} on mixed)")
    assert mean_flow("mixed", "mixture") < min(mean_flow("mixed", "tensor"), mean_flow("mixed", "joint"))
    assert mean_flow("mixed", "mixture") <= 0.6 * mean_flow("mixed", "single")
    assert table[1.0, "pure", "mixture"]["flow"] <= 0.20, table[1.0, "pure", "mixture"]
    assert mix <= 0.20, table[1.0, "mixed", "mixture"]
