"""The occlusion diagnostic's 3D completion (benchmarks/eval_occlusion.py ``complete_3d``): a corpus
fit to the visible landmarks of a rendered face puts its hidden mouth back near the truth, and leaves
the visible points as they were."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))


def test_complete_3d_moves_hidden_points_towards_the_truth():
    from eval_occlusion import complete_3d

    from facegeo.camera import framing_camera
    from facegeo.corpus import Corpus
    from facegeo.render import render_face

    c = Corpus.load()
    v = c.vertices("id03", "smile")
    view = render_face(v, c.faces, c.colors("id03"), framing_camera(v, 256, yaw=np.radians(20)), 256,
                       shading="albedo", landmarks=c.landmarks, backend="reference")
    truth = view.landmarks
    hidden = np.zeros(68, bool)
    hidden[48:68] = hidden[6:11] = True              # a scarf: mouth and chin
    start = truth.copy()
    start[hidden] += np.array([6.0, 9.0])            # a poor guess of the hidden points (px)
    out = complete_3d(start, ~hidden, family="corpus")
    err_in = np.linalg.norm(start[hidden] - truth[hidden], axis=1).mean()
    err_out = np.linalg.norm(out[hidden] - truth[hidden], axis=1).mean()
    assert err_out < 0.5 * err_in                    # measured 1.85 px against 10.8 px
    np.testing.assert_array_equal(out[~hidden], start[~hidden])
