"""Lower-face shape modes (facegeo.fit.jaw_modes, issue 13): orthogonal columns beside the identity basis,
used only by the silhouette rule's fit behind facegeo.fit.defaults.JAW_MODES, and a jaw whose corners are
pulled in beyond the corpus's identity space reached with them and not without."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from facegeo.camera import framing_camera
from facegeo.errors import InputError
from facegeo.fit import defaults, fit_single
from facegeo.fit._solver import landmark_rows
from facegeo.fit.contour import match_jaw
from facegeo.fit.jaw_modes import MODE_NAMES, jaw_mode_fields, path_anchors, with_jaw_modes
from facegeo.landmarks.definition import N_JAW

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))


@pytest.fixture(scope="module")
def corpus():
    from facegeo.corpus import Corpus

    return Corpus.load()


@pytest.fixture(scope="module")
def neutral(corpus):
    return corpus.expression_models()["neutral"]


def test_the_modes_are_orthogonal_columns_beside_the_basis(corpus, neutral):
    m = with_jaw_modes(neutral, corpus.landmarks, len(MODE_NAMES), 5.0)
    k = neutral.n_components
    assert m.n_components == k + len(MODE_NAMES)
    np.testing.assert_array_equal(m.basis[:, :k], neutral.basis)
    np.testing.assert_array_equal(m.stddev[:k], neutral.stddev)
    np.testing.assert_allclose(m.basis.T @ m.basis, np.eye(m.n_components), atol=1e-10)
    # a coefficient of 1 moves each mode's region by at most its SD (5 mm), the identity space's share removed
    peak = np.linalg.norm((m.basis[:, k:] * m.stddev[k:]).reshape(-1, 3, len(MODE_NAMES)), axis=1).max(axis=0)
    assert np.all(peak > 1.0) and np.all(peak <= 5.0 + 1e-9), peak
    assert with_jaw_modes(neutral, corpus.landmarks, 3, 5.0) is with_jaw_modes(neutral, corpus.landmarks, 3, 5.0)
    assert with_jaw_modes(neutral, corpus.landmarks, 0, 5.0) is neutral
    # not orthogonalised: the raw fields themselves, a coefficient of 1 moving each peak by the SD
    raw = with_jaw_modes(neutral, corpus.landmarks, 2, 5.0, orthogonal=False)
    fields = jaw_mode_fields(corpus.landmarks, neutral.mean.reshape(-1, 3), 2).reshape(2, -1).T
    np.testing.assert_allclose(raw.basis[:, k:] * raw.stddev[k:], 5.0 * fields, atol=1e-12)
    with pytest.raises(InputError):
        with_jaw_modes(neutral, corpus.landmarks, 6, 5.0)
    with pytest.raises(InputError):
        with_jaw_modes(neutral, corpus.landmarks, 2, 0.0)


def test_the_fields_stay_on_the_lower_face(corpus, neutral):
    v = neutral.mean.reshape(-1, 3)
    d = corpus.landmarks
    f = jaw_mode_fields(d, v, len(MODE_NAMES))
    peak = np.linalg.norm(f, axis=2)                      # (5, n) mm per 1 mm peak
    np.testing.assert_allclose(peak.max(axis=1), 1.0)
    anchors = v[path_anchors(d, v)]
    assert np.all(anchors[[5, 6], 0] < -40) and np.all(anchors[[10, 11], 0] > 40) and anchors[8, 1] < -60
    # eyes, brows and nose tip do not move; the mouth corners by at most 2 % of the peak
    still = d.inner[np.r_[0:10, 13, 19:31]]              # brows, nose bridge and tip, eyes (iBUG 17-26, 30, 36-47)
    assert peak[:, still].max() < 1e-3
    assert peak[:, d.inner[[48 - N_JAW, 54 - N_JAW]]].max() < 0.02
    # the corner-width modes move their own side only, towards the midline
    assert np.all(f[0, v[:, 0] >= 0] == 0) and f[0, :, 0].min() >= 0
    assert np.all(f[1, v[:, 0] <= 0] == 0) and f[1, :, 0].max() <= 0


def _landmarks(corpus, vertices):
    """68 landmarks of a frontal view of ``vertices``: inner points on their vertices, the jaw points on the
    projected outline (each path's silhouette candidate, points 6 and 10 at the lower jaw corners halfway
    between their neighbours, as on a real face), and the image-space vertices."""
    from eval_real_photos import silhouette_outline

    vi = framing_camera(vertices, 384).project(vertices)
    d = corpus.landmarks
    rows = landmark_rows(d)
    x = vi[d.frontal_vertices(), :2].copy()
    x[:N_JAW] = vi[rows.cand[match_jaw(vi[rows.cand, :2], x, rows, "silhouette")], :2]
    outline = silhouette_outline(vi[:, :2], corpus.faces)
    for j in (5, 6, 10, 11):
        x[j] = outline[np.argmin(np.linalg.norm(outline - x[j], axis=1))]
    return x


@pytest.mark.parametrize("ident", ["id06", "id12"])
def test_jaw_corners_pulled_in_beyond_the_identity_space_are_reached(corpus, neutral, ident, monkeypatch):
    # the true mesh: a corpus face with both lower jaw corners moved 7 mm towards the midline and 4 mm up
    # (the raw corner fields); the corpus identity space does not hold that, the modes do.
    # Measured (px, mean distance of jaw points 5, 6, 10, 11 to the fitted outline; all 17):
    # id06 11.1 -> 2.09, 6.26 -> 1.50; id12 3.11 -> 1.50, 1.33 -> 0.72 (3 modes, SD 5 mm, orthogonalised);
    # stored (3 raw modes, SD 15 mm): id06 1.33, 1.88; id12 1.20, 0.72. (id05, the earlier case, is reached
    # without the modes since the outline rows' Jacobian is exact on every LM call: 1.60, 1.71; it was 10.6,
    # 6.04 with the stale translation entries)
    from eval_real_photos import silhouette_distances

    v = corpus.vertices(ident, "neutral")
    f = jaw_mode_fields(corpus.landmarks, neutral.mean.reshape(-1, 3), 3)
    true = v + 7.0 * (f[0] + f[1]) + 4.0 * f[2]
    x = _landmarks(corpus, true)
    models = {"neutral": neutral}
    dist, closest = {}, {}
    stored = defaults.JAW_MODES["corpus"]
    settings = (None, (3, 5.0), stored)
    for modes in settings:
        monkeypatch.setitem(defaults.JAW_MODES, "corpus", modes)
        r = fit_single(x, models, corpus.landmarks, contour="silhouette")
        dist[modes] = np.abs(silhouette_distances(r.vertices_image[:, :2], corpus.faces, x[:N_JAW]))
        closest[modes] = fit_single(x, models, corpus.landmarks)             # the library default
        assert r.coefficients.size == neutral.n_components + (modes[0] if modes else 0)
    before = dist[None]
    corners = [5, 6, 10, 11]
    for modes in settings[1:]:
        after = dist[modes]
        assert after[corners].mean() < 0.6 * before[corners].mean(), (modes, before, after)
        assert after.mean() < 0.8 * before.mean(), (modes, before.mean(), after.mean())
        # "closest" (and every other fit) never sees the modes: digit-identical
        np.testing.assert_array_equal(closest[None].vertices, closest[modes].vertices)
