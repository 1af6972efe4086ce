"""Sparse shape registration (Algorithms 1-3): the L1 term, occlusion flags, bad input."""

import numpy as np
import pytest

from facegeo.errors import InputError
from facegeo.localize.occluders import occlude
from facegeo.localize.pdm import interocular
from facegeo.localize.register import (RegistrationParams, _algorithm1, load_landmark_model, register,
                                        save_landmark_model)

pytestmark = pytest.mark.gl   # the fixtures render faces with GL shading


@pytest.fixture(scope="module")
def model():
    from facegeo.localize.training import small_model

    return small_model(12, size=256)


@pytest.fixture(scope="module")
def faces():
    """Two held-out renders (other seed) with their true landmarks."""
    from facegeo.corpus import Corpus
    from facegeo.localize.training import rendered_training_set

    images, shapes = rendered_training_set(Corpus.load(), 2, size=256, seed=123, max_yaw=15)
    return list(zip(images, shapes))


def test_algorithm1_puts_the_sparse_error_on_the_displaced_points(model):
    pdm = model.pdm
    b_true = 0.5 * np.sqrt(pdm.eigenvalues)
    shape = pdm.shape(b_true).ravel()
    moved = shape.copy()
    idx = np.array([48, 50, 54, 57])
    moved.reshape(-1, 2)[idx] += 15.0  # 15 reference px, far above lambda
    p = RegistrationParams(lam=2.0, k_max=2)
    s_e = np.zeros_like(moved)
    for _ in range(10):  # outer rounds warm-start S_e as register() does
        b, s_e = _algorithm1(pdm, moved, s_e, np.ones_like(moved), p)
    flagged = np.flatnonzero(np.abs(s_e.reshape(-1, 2)).sum(1) > 0)
    assert set(idx) <= set(flagged) and len(flagged) <= 10
    hidden = (moved + s_e).reshape(-1, 2)
    assert np.linalg.norm(hidden[idx] - shape.reshape(-1, 2)[idx], axis=1).max() < 5.0


def test_zero_weight_frees_the_sparse_error(model):
    pdm = model.pdm
    shape = pdm.mean.ravel() + 0.3
    w = np.ones_like(shape)
    w[:34] = 0.0  # the jaw: no L1 hold
    _, s_e = _algorithm1(pdm, shape, np.zeros_like(shape), w, RegistrationParams())
    assert np.all(np.abs(s_e.reshape(-1, 2)[:17]).sum(1) > 0)


def test_refinement_keeps_a_clean_face_and_flags_little(model, faces):
    img, truth = faces[0]
    rng = np.random.default_rng(0)
    d = interocular(truth)
    init = truth + rng.normal(0, 0.03 * d, truth.shape)
    r = register(img, model, init=init)
    err = np.linalg.norm(r.points - truth, axis=1).mean() / d
    assert err < 0.08
    assert r.occluded.mean() < 0.35
    assert r.points.shape == (68, 2) and r.occluded.dtype == bool


@pytest.mark.parametrize("kind, min_recall", [("hand", 0.8), ("hat", 0.4)])
def test_occluded_points_are_flagged(model, faces, kind, min_recall):
    img, truth = faces[1]
    occ_img, _, occ = occlude(img, truth, kind, seed=1)
    r = register(occ_img, model, init=truth)
    recall = (r.occluded & occ).sum() / occ.sum()
    assert recall >= min_recall
    assert (r.occluded & ~occ).mean() < 0.25


def test_fully_occluded_face_is_all_flagged(model, faces):
    img, truth = faces[0]
    grey = img.copy()
    lo, hi = np.floor(truth.min(0)).astype(int) - 10, np.ceil(truth.max(0)).astype(int) + 10
    grey[max(lo[1], 0):hi[1], max(lo[0], 0):hi[0]] = 128
    r = register(grey, model, init=truth)
    assert r.occluded.mean() >= 0.9


def test_bad_input(model, faces):
    img, truth = faces[0]
    with pytest.raises(InputError):
        register(img, model)
    with pytest.raises(InputError):
        register(img, model, box=(10, 10, 0, 50))
    with pytest.raises(Exception):
        register(img, model, init=truth[:60])
    # a box far outside the image still returns a result, every point of it flagged or outside
    r = register(img, model, box=(-400, -400, 100, 100))
    assert r.points.shape == (68, 2)


def test_model_file_round_trip(model, tmp_path):
    path = save_landmark_model(tmp_path / "m.npz", model)
    again = load_landmark_model(path)
    np.testing.assert_array_equal(again.appearance.basis, model.appearance.basis)
    np.testing.assert_array_equal(again.pdm.mean, model.pdm.mean)
    with pytest.raises(InputError):
        load_landmark_model(tmp_path / "missing.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError):
        load_landmark_model(tmp_path / "bad.npz")


def test_colour_and_grey_input_register_alike(model, faces):
    # the frame's region is made grey after cropping (not the whole image first): same result
    import cv2

    img, truth = faces[0]
    noisy = truth + np.random.default_rng(3).normal(0.0, 1.5, truth.shape)
    a = register(img, model, init=noisy)
    b = register(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), model, init=noisy)
    np.testing.assert_allclose(a.points, b.points, atol=1e-6)
    assert np.array_equal(a.occluded, b.occluded)


def test_refinement_without_search_reads_the_given_points(model, faces):
    # radius 0: the appearance is read once per warp at the given points; more outer rounds only
    # let the shape settle, they never move the observation (so the flags cannot change)
    img, truth = faces[1]
    occ_img, _, _ = occlude(img, truth, "hand", seed=2)
    one = register(occ_img, model, init=truth, params=RegistrationParams(radius=0.0, outer=1))
    more = register(occ_img, model, init=truth, params=RegistrationParams(radius=0.0, outer=4, tol=0.0))
    np.testing.assert_allclose(one.appearance, more.appearance)
    assert more.iterations == 4


def test_projection_prior_pulls_masked_fits_towards_the_mean(model):
    # half the points hidden and the rest noisy: a tiny ridge fits the noise, a larger prior keeps
    # the coefficients nearer the mean (MAP); the unweighted projection ignores the prior
    pdm = model.pdm
    rng = np.random.default_rng(5)
    shape = pdm.shape(0.8 * np.sqrt(pdm.eigenvalues) * rng.choice([-1, 1], pdm.n_components))
    noisy = shape + rng.normal(0.0, 3.0, shape.shape)
    w = np.ones(68)
    w[27:68] = 0.0
    _, b_tiny, _ = pdm.project(noisy, w)
    _, b_prior, _ = pdm.project(noisy, w, prior=25.0)
    z = lambda b: float(np.sum(b * b / pdm.eigenvalues))  # noqa: E731 - squared Mahalanobis norm
    assert z(b_prior) < z(b_tiny)
    np.testing.assert_allclose(pdm.project(noisy, prior=25.0)[1], pdm.project(noisy)[1])


def test_masked_start_keeps_occluded_points_from_pulling_the_shape(model):
    # Algorithm 1 alone: the mouth (W = 0) displaced far away; started from the trusted points the
    # rest of the shape stays on the truth, started from the plain projection the mouth pulls it off
    pdm = model.pdm
    shape = pdm.shape(np.zeros(pdm.n_components)).ravel()
    moved = shape.copy()
    idx = np.arange(48, 68)
    moved.reshape(-1, 2)[idx] += (0.0, 25.0)
    w = np.ones(136)
    w.reshape(-1, 2)[idx] = 0.0
    errs = {}
    for masked in (False, True):
        b, _ = _algorithm1(pdm, moved, np.zeros(136), w, RegistrationParams(masked_start=masked))
        errs[masked] = float(np.abs(pdm.shape(b).ravel() - shape).reshape(-1, 2)[:48].mean())
    assert errs[True] < 0.5 * errs[False], errs


def test_algorithm1_constants_follow_the_model_and_parameters(model):
    # Algorithm 1 keeps what it takes from the shape model and the parameters between calls: a call
    # with another sigma or clamp, or with another shape model, must not get stale ones, and a
    # repeated call must give the same result to the bit
    from dataclasses import replace

    pdm = model.pdm
    shape = pdm.shape(0.4 * np.sqrt(pdm.eigenvalues)).ravel() + 0.7
    s_e, w = np.zeros_like(shape), np.ones_like(shape)
    w[:10] = 0.0
    first = _algorithm1(pdm, shape, s_e, w, RegistrationParams(sigma=1.0))
    other_sigma = _algorithm1(pdm, shape, s_e, w, RegistrationParams(sigma=3.0))
    other_clamp = _algorithm1(pdm, shape, s_e, w, RegistrationParams(sigma=1.0, clamp=0.1))
    again = _algorithm1(pdm, shape, s_e, w, RegistrationParams(sigma=1.0))
    wider = replace(pdm, eigenvalues=pdm.eigenvalues * 4.0)
    other_model = _algorithm1(wider, shape, s_e, w, RegistrationParams(sigma=1.0))
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    for b, _ in (other_sigma, other_clamp, other_model):
        assert not np.allclose(b, first[0])
    assert np.all(np.abs(other_clamp[0]) <= 0.1 * np.sqrt(pdm.eigenvalues) + 1e-12)


def test_without_a_search_the_points_stay_and_read_their_own_appearance(model, faces):
    # radius 0 (the refinement default): the found points are the given ones (on the pixel grid the
    # features are read on) and the appearance figures are those of the features there
    from facegeo.localize.pdm import fit_similarity
    from facegeo.localize.register import _features, _gradients, _search, _to_frame

    img, truth = faces[0]
    app = model.appearance
    theta = fit_similarity(model.pdm.mean, truth)
    grads = _gradients(img, theta, app.blur)
    pts = _to_frame(truth, theta) + 0.3
    found, ratio, energy = _search(app, grads, pts, RegistrationParams(radius=0.0), 0.0)
    on_grid = np.clip(np.rint(pts), 24, 192 - 1 - 24)
    np.testing.assert_array_equal(found, on_grid)
    f = _features(grads, on_grid, app.offsets)
    np.testing.assert_allclose(ratio, app.distances(f[:, None])[:, 0] / app.median_d2, rtol=1e-6)
    np.testing.assert_allclose(energy, np.sum(f * f, axis=1) / app.median_energy, rtol=1e-6)
    moved, _, _ = _search(app, grads, pts, RegistrationParams(radius=4.0), 4.0)
    assert np.abs(moved - on_grid).max() > 0.5          # with a radius the search does move them
