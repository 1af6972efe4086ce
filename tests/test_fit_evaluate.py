"""The summary of ground-truth scores (facegeo.testing.fitscenes.summarise) that the fit benchmarks print."""

import pytest

from facegeo.errors import InputError
from facegeo.testing.fitscenes import summarise


def test_summary_views_of_the_flow_error():
    rows = [{"seed": 1, "kind": "mixed", "epe": 0.5, "gtflow": 0.5, "flow": 1.0, "pose": 1.0},
            {"seed": 2, "kind": "mixed", "epe": 1.0, "gtflow": 10.0, "flow": 0.1, "pose": 3.0},
            {"seed": 3, "kind": "mixed", "epe": 0.3, "gtflow": 2.0, "flow": 0.15, "pose": 2.0}]
    s = summarise(rows, goal=0.2)
    assert s["flow"] == pytest.approx((1.0 + 0.1 + 0.15) / 3)       # mean of the per-scene fractions
    assert s["pooled"] == pytest.approx(1.8 / 12.5)                 # one small-flow scene weighs little here
    assert s["median"] == pytest.approx(0.15)
    assert s["under_goal"] == pytest.approx(2 / 3)
    assert s["pose"] == pytest.approx(2.0)
    assert "seed" not in s and "kind" not in s
    with pytest.raises(InputError):
        summarise([])


def test_scene_views_carry_their_true_expression_weights():
    from facegeo.corpus import Corpus
    from facegeo.testing.fitscenes import make_scene
    from facegeo.synth import EXPRESSION_CONTROLS, face_mesh, sample_identity

    corpus = Corpus.load()
    ident = sample_identity(5)
    for kind in ("pure", "mixed"):
        sc = make_scene(5, kind, corpus.faces, corpus.landmarks, size=128)
        for view in (sc.target, sc.reference):
            assert sum(view.weights.values()) == pytest.approx(1.0)
            assert min(view.weights.values()) > 0
            controls: dict = {}
            for name, w in view.weights.items():
                for c, v in EXPRESSION_CONTROLS[name].items():
                    controls[c] = controls.get(c, 0.0) + w * v
            # the view's mesh is the generator's at exactly those weights
            assert abs(face_mesh(ident, controls)[0] - view.vertices).max() < 1e-9
        if kind == "pure":
            assert [len(v.weights) for v in (sc.target, sc.reference)] == [1, 1]
            assert sc.target.weights != sc.reference.weights
        else:
            assert all(2 <= len(v.weights) <= 3 and "neutral" not in v.weights for v in (sc.target, sc.reference))
