"""Shapes of many people for the point distribution model: Surrey Face Model shapes, inner mouth corners."""

import numpy as np
import pytest

from facegeo.localize.pdm import inner_mouth_corners, interocular, sfm_shapes, train_pdm
from facegeo.models.sfm import load_sfm, sfm_dir

needs_sfm = pytest.mark.skipif(sfm_dir() is None, reason="Surrey Face Model data not found")


@pytest.fixture(scope="module")
def sfm():
    return load_sfm(n_identities=2)


def test_inner_mouth_corners_sit_between_the_outer_corner_and_the_inner_lips():
    rng = np.random.default_rng(0)
    s = rng.normal(size=(3, 68, 2)) * 20
    out = inner_mouth_corners(s, alpha=0.25)
    for c, o, (a, b) in ((60, 48, (61, 67)), (64, 54, (63, 65))):
        want = s[:, o] + 0.25 * ((s[:, a] + s[:, b]) / 2 - s[:, o])
        np.testing.assert_allclose(out[:, c], want)
    untouched = np.setdiff1d(np.arange(68), [60, 64])
    np.testing.assert_array_equal(out[:, untouched], s[:, untouched])
    np.testing.assert_allclose(inner_mouth_corners(out, alpha=0.25), out)  # idempotent
    np.testing.assert_allclose(inner_mouth_corners(s, alpha=0.0)[:, 60], s[:, 48])


@needs_sfm
def test_sfm_shapes_are_seeded_posed_faces(sfm):
    a = sfm_shapes(sfm, 4, size=160, seed=3)
    b = sfm_shapes(sfm, 4, size=160, seed=3)
    c = sfm_shapes(sfm, 4, size=160, seed=4)
    assert a.shape == (4, 68, 2) and np.all(np.isfinite(a))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1.0
    assert np.all((a > -1) & (a < 160))
    d = np.array([interocular(x) for x in a])
    assert np.all(d > 20) and len(set(np.round(d, 3))) == 4
    # the unmapped inner corners are off the outer corners, towards the mouth's centre
    for x in a:
        inner = np.linalg.norm(x[60] - x[48]) / interocular(x)
        assert 0.02 < inner < 0.3
        assert np.linalg.norm(x[60] - x[62]) < np.linalg.norm(x[48] - x[62])
    # the jaw lies below the eyes and the chin below the mouth (image y down) in every pose
    assert np.all(a[:, 8, 1] > a[:, 57, 1]) and np.all(a[:, 57, 1] > a[:, 36:48, 1].mean(1))


@needs_sfm
def test_a_pdm_of_sfm_people_completes_a_hidden_mouth_of_a_new_person(sfm):
    """The mouth and chin of held-out SFM faces, from the other points: the model trained on other
    SFM people does better than the mean shape (its coefficients carry the person)."""
    train = sfm_shapes(sfm, 400, seed=10)  # ~2 s: projection only
    test = sfm_shapes(sfm, 20, seed=11)
    pdm = train_pdm(train)
    hidden = np.zeros(68, bool)
    hidden[5:12] = hidden[48:68] = True
    w = (~hidden).astype(float)
    err_model, err_mean = [], []
    for x in test:
        d = interocular(x)
        fitted = pdm.project(x, w, prior=4.0)[0]
        err_model.append(np.linalg.norm(fitted[hidden] - x[hidden], axis=1).mean() / d)
        mean_only = pdm.project(x, w, iterations=1, clamp=0.0)[0]   # b clipped to 0: the mean, placed
        err_mean.append(np.linalg.norm(mean_only[hidden] - x[hidden], axis=1).mean() / d)
    # measured: 0.047 against 0.135 (400 training people, 20 new ones)
    assert np.mean(err_model) < 0.5 * np.mean(err_mean)


def test_committed_real_model_spans_a_held_out_photo():
    """The committed real-face model of benchmarks/eval_occlusion.py (no photo of shared/data/faces
    in its training) reproduces the validation photos' annotations and completes their hidden mouth
    and chin better than its mean."""
    from pathlib import Path

    from facegeo.landmarks.io import read_landmarks
    from facegeo.localize.register import load_landmark_model
    from facegeo.paths import shared_data_dir

    model = load_landmark_model(Path(__file__).parents[1] / "benchmarks" / "data" / "landmark_model_real.npz")
    assert model.pdm.n_components >= 20
    assert model.appearance.mean.shape[0] == 68
    data = shared_data_dir()
    if data is None:
        pytest.skip("shared data not found")
    hidden = np.zeros(68, bool)
    hidden[5:12] = hidden[48:68] = True
    w = (~hidden).astype(float)
    for name in ("image_0001", "image_0002"):
        x = read_landmarks(data / "faces" / f"{name}.pts")
        d = interocular(x)
        full = np.linalg.norm(model.pdm.project(x)[0] - x, axis=1).mean() / d
        fitted = model.pdm.project(x, w, prior=4.0)[0]
        mean_only = model.pdm.project(x, w, iterations=1, clamp=0.0)[0]
        err = np.linalg.norm(fitted[hidden] - x[hidden], axis=1).mean() / d
        err_mean = np.linalg.norm(mean_only[hidden] - x[hidden], axis=1).mean() / d
        assert full < 0.04            # measured 0.030 / 0.027
        assert err < 0.8 * err_mean   # measured 0.080 vs 0.121, 0.066 vs 0.099
