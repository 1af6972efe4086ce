"""Video fit (Algorithm 8, issue 15): monotone energies, lost frames, a short trajectory, the banded system, bad input."""

import numpy as np
import pytest

from facegeo.corpus import corpus_models
from facegeo.errors import InputError, ShapeError, UnknownNameError
from facegeo.fit import fit_video, identity_from_mesh
from facegeo.fit.video import banded_to_sparse, expression_system, tensor_of_models
from facegeo.testing.video_scenes import make_video_scene, noisy_track

FRAMES = 30


@pytest.fixture(scope="module")
def corpus():
    return corpus_models()


@pytest.fixture(scope="module")
def scene():
    return make_video_scene(1000, frames=FRAMES, trajectory="smile", size=128)


@pytest.fixture(scope="module")
def clean_fits(corpus, scene):
    models, _, definition = corpus
    return {kind: fit_video(scene.landmarks, models, definition, kind=kind) for kind in ("tensor", "mixture")}


def mesh_error(fit, scene, frame):
    return float(np.sqrt(np.mean(np.sum((fit.vertices(frame) - scene.vertices[frame]) ** 2, axis=1))))


@pytest.mark.filterwarnings("ignore:fit_video. not converged")
def test_energies_never_increase(corpus, scene):
    models, _, definition = corpus
    x = noisy_track(scene, sigma=1.0, outlier_rate=0.05)
    for kind in ("tensor", "mixture"):
        fit = fit_video(x, models, definition, kind=kind, max_iterations=8)
        total = np.array([e["total"] for e in fit.energies])
        assert np.all(np.diff(total) <= 1e-9 * total[:-1]), kind
        assert total[-1] < 0.8 * total[0]             # (5 % outliers keep much of the data term)
        steps = {e["step"] for e in fit.energies}
        assert {"start", "camera", "contour", "expression"} <= steps and steps & {"joint", "identity"}
        for e in fit.energies:
            assert e["total"] == pytest.approx(e["data"] + e["smooth"] + e["prior"])


def test_recovers_a_short_noiseless_trajectory(clean_fits, scene):
    smile = scene.weights[:, scene.expressions.index("smile")]
    true_motion = np.linalg.norm(scene.vertices - scene.neutral, axis=2).mean(1)      # (F,) mm
    for kind, fit in clean_fits.items():
        assert fit.converged and fit.found.all()
        assert np.nanmax(fit.rms) < 0.5                                               # px
        errors = [mesh_error(fit, scene, k) for k in range(FRAMES)]
        assert max(errors) < 3.0, kind                                                # mm, same identity space
        neutral = fit.vertices(0)
        motion = np.array([np.linalg.norm(fit.vertices(k) - neutral, axis=1).mean() for k in range(FRAMES)])
        assert np.corrcoef(motion, true_motion)[0, 1] > 0.95, kind
        yaw = np.degrees([abs(c.yaw - t.yaw) for c, t in zip(fit.cameras, scene.cameras)])
        assert yaw.max() < 3.0
    mix = clean_fits["mixture"]
    assert mix.names[0] == "neutral" and mix.expressions.shape == (FRAMES, len(mix.names))
    np.testing.assert_allclose(mix.expressions.sum(1), 1.0)
    assert np.corrcoef(mix.expressions[:, mix.names.index("smile")], smile)[0, 1] > 0.9


def test_a_lost_stretch_is_interpolated(corpus, scene, clean_fits):
    models, _, definition = corpus
    x = scene.landmarks.copy()
    lost = slice(10, 16)
    x[lost] = np.nan
    x[3, 5] = np.nan                                  # one missing point: the frame counts as lost
    fit = fit_video(x, models, definition, kind="mixture")
    assert fit.found.sum() == FRAMES - 7 and not fit.found[3] and np.isnan(fit.rms[lost]).all()
    assert np.isfinite(fit.rms[fit.found]).all()
    ref = clean_fits["mixture"]
    for k in range(10, 16):
        assert mesh_error(fit, scene, k) < mesh_error(ref, scene, k) + 0.5          # mm
        assert abs(np.degrees(fit.cameras[k].yaw - scene.cameras[k].yaw)) < 6.0
    # the lost frames' expressions lie between their neighbours' (smooth, no jump to the prior mean)
    w = fit.expressions[:, fit.names.index("smile")]
    assert w[9:17].min() >= min(w[9], w[16]) - 0.1 and w[9:17].max() <= max(w[9], w[16]) + 0.15


def test_expression_system_is_banded_and_solves_the_dense_system():
    rng = np.random.default_rng(0)
    for f, e in ((7, 3), (40, 8)):
        g = rng.standard_normal((f, 2 * e + 4, e))
        blocks = np.einsum("fki,fkj->fij", g, g)
        prior, prec = rng.uniform(0.1, 1.0, e), rng.uniform(0.5, 2.0, e)
        ab = expression_system(blocks, prior, 0.7, 1.3, prec)
        assert ab.shape == (2 * e + 1, f * e)                      # storage linear in the frames
        a = banded_to_sparse(ab)
        rows, cols = a.nonzero()
        assert np.abs(rows - cols).max() <= 2 * e
        assert a.nnz <= f * e * (4 * e + 1)
        if f == 7:
            dense = np.zeros((f * e, f * e))
            for t in range(f):
                dense[t * e:(t + 1) * e, t * e:(t + 1) * e] = blocks[t] + np.diag(prior)
            h1, h2 = np.diff(np.eye(f), axis=0), np.diff(np.eye(f), 2, axis=0)
            dense += np.kron(0.7 * h1.T @ h1 + 1.3 * h2.T @ h2, np.diag(prec))
            np.testing.assert_allclose(a.toarray(), dense, atol=1e-12)
            from scipy.linalg import solveh_banded

            rhs = rng.standard_normal(f * e)
            np.testing.assert_allclose(solveh_banded(ab, rhs), np.linalg.solve(dense, rhs), rtol=1e-9, atol=1e-12)


def test_result_meshes_and_identity_from_mesh(corpus, clean_fits):
    models, _, definition = corpus
    fit = clean_fits["tensor"]
    np.testing.assert_allclose(fit.image_vertices(4), fit.cameras[4].project(fit.vertices(4)))
    bigger = fit.vertices(15, expression=2.0 * fit.expressions[15])
    assert np.abs(bigger - fit.vertices(15)).max() > 1.0
    with pytest.raises(InputError):
        fit.vertices(FRAMES)
    tensor = tensor_of_models(models)
    k = 5                                                       # a training identity's neutral face
    neutral = models["neutral"].mean.reshape(-1, 3) + models["neutral"].training[k].reshape(-1, 3)
    np.testing.assert_allclose(identity_from_mesh(tensor, neutral), tensor.identity_factors[k], atol=1e-6)
    gamma = identity_from_mesh(models, neutral)          # training rows are centred: unique up to a constant
    weights = np.array([1.0 if n == "neutral" else 0.0 for n in models])
    from facegeo.fit import mixture_vertices

    np.testing.assert_allclose(mixture_vertices(models, weights, gamma), neutral, atol=1e-6)


def test_bad_input(corpus, scene):
    models, _, definition = corpus
    x = scene.landmarks
    with pytest.raises(ShapeError):
        fit_video(x[:, :67], models, definition)
    with pytest.raises(ShapeError):
        fit_video(x[0], models, definition)
    with pytest.raises(InputError):
        fit_video(x[:2], models, definition)                     # F < 3
    with pytest.raises(InputError):
        fit_video(np.full_like(x, np.nan), models, definition)   # no frame has landmarks
    bad = x.copy()
    bad[2, 0, 0] = np.inf
    with pytest.raises(InputError):
        fit_video(bad, models, definition)
    flat = x.copy()
    flat[4] = flat[4, :1]                                        # all 68 points on one pixel
    with pytest.raises(InputError):
        fit_video(flat, models, definition)
    with pytest.raises(UnknownNameError):
        fit_video(x, models, definition, kind="pca")
    with pytest.raises(InputError):
        fit_video(x, tensor_of_models(models), definition, kind="mixture")
    with pytest.raises(InputError):
        fit_video(x, models, definition, smooth=-1.0)
    with pytest.raises(InputError):
        fit_video(x, "corpus", definition)


@pytest.mark.filterwarnings("ignore:fit_video. not converged")
def test_prior_bound_pulls_the_mixture_weights_into_the_convex_range(corpus, scene):
    models, _, definition = corpus
    x = noisy_track(scene, sigma=2.0, outlier_rate=0.05)
    free = fit_video(x, models, definition, kind="mixture", prior_bound=0.0, max_iterations=8)
    bound = fit_video(x, models, definition, kind="mixture", prior_bound=1e-2, max_iterations=8)

    def outside(fit):
        w = fit.expressions                                     # (F, E) with the neutral's column
        return float(np.sum(np.minimum(w, 0.0) ** 2))

    assert outside(free) > 0 and outside(bound) < 0.2 * outside(free)
    total = np.array([e["total"] for e in bound.energies])
    assert np.all(np.diff(total) <= 1e-9 * total[:-1])
    for e in bound.energies:
        assert e["total"] == pytest.approx(e["data"] + e["smooth"] + e["prior"])
    assert fit_video(x, models, definition, kind="tensor", prior_bound=1e-2,
                     max_iterations=2).energies == fit_video(x, models, definition, kind="tensor",
                                                             max_iterations=2).energies      # tensor: no bound
    with pytest.raises(InputError):
        fit_video(x, models, definition, kind="mixture", prior_bound=-1.0)
