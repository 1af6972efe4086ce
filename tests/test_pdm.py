"""2D point distribution model: similarity fit, Procrustes, PCA, projection."""

import numpy as np
import pytest

from facegeo.errors import InputError, ShapeError
from facegeo.localize.pdm import (REFERENCE_IOD, PointDistributionModel, Similarity, fit_similarity, interocular,
                                   procrustes, rendered_shapes, train_pdm)


def _template():
    """A face-like 68-point shape: ellipse jaw, two eye rings, nose line, mouth ring (px)."""
    t = np.linspace(0, np.pi, 17)
    jaw = np.c_[-60 * np.cos(t), 10 + 70 * np.sin(t)]
    brows = np.c_[np.linspace(-50, -10, 5), np.full(5, -30)], np.c_[np.linspace(10, 50, 5), np.full(5, -30)]
    nose = np.c_[np.zeros(4), np.linspace(-10, 20, 4)], np.c_[np.linspace(-10, 10, 5), np.full(5, 25)]
    a = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    eyes = np.c_[-30 + 10 * np.cos(a), -10 + 4 * np.sin(a)], np.c_[30 + 10 * np.cos(a), -10 + 4 * np.sin(a)]
    m = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    inner = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    mouth = np.c_[-25 * np.cos(m), 45 + 8 * np.sin(m)], np.c_[-15 * np.cos(inner), 45 + 3 * np.sin(inner)]
    return np.vstack([jaw, *brows, *nose, *eyes, *mouth])


def _shapes(n, rng):
    base = _template()
    mode1 = np.zeros_like(base)
    mode1[48:68, 1] = (base[48:68, 1] - 45) * 1.5  # mouth opening
    mode2 = np.zeros_like(base)
    mode2[:17, 0] = base[:17, 0] * 0.3  # jaw width
    out = []
    for _ in range(n):
        s = base + rng.normal() * mode1 + rng.normal() * mode2 + rng.normal(0, 0.05, base.shape)
        sim = Similarity(float(rng.uniform(0.5, 2)), float(rng.uniform(-0.5, 0.5)), rng.uniform(-100, 300, 2))
        out.append(sim.apply(s))
    return np.array(out)


def test_fit_similarity_recovers_transform():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(68, 2)) * 30
    sim = Similarity(1.7, 0.4, np.array([12.0, -30.0]))
    got = fit_similarity(a, sim.apply(a))
    assert got.scale == pytest.approx(1.7) and got.angle == pytest.approx(0.4)
    np.testing.assert_allclose(got.apply(a), sim.apply(a), atol=1e-9)
    np.testing.assert_allclose(sim.inverse().apply(sim.apply(a)), a, atol=1e-9)
    with pytest.raises(InputError):
        fit_similarity(np.zeros((68, 2)), a)


def test_procrustes_normalises_and_pca_finds_the_modes():
    shapes = _shapes(200, np.random.default_rng(1))
    mean, aligned = procrustes(shapes)
    assert interocular(mean) == pytest.approx(REFERENCE_IOD)
    np.testing.assert_allclose(mean.mean(0), 0, atol=1e-9)
    model = train_pdm(shapes, variance=0.99)
    assert 2 <= model.n_components <= 4
    # a new shape of the same family is reproduced by the projection to ~ the noise level
    test = _shapes(1, np.random.default_rng(2))[0]
    fitted, b, theta = model.project(test)
    assert np.abs(fitted - test).max() < 1.0 * theta.scale
    with pytest.raises(ShapeError):
        procrustes(shapes[:1])


def test_weighted_projection_ignores_outliers():
    shapes = _shapes(200, np.random.default_rng(3))
    model = train_pdm(shapes, variance=0.99)
    truth = _shapes(1, np.random.default_rng(4))[0]
    bad = truth.copy()
    bad[48:60] += 40.0  # outer mouth dragged away
    w = np.ones(68)
    w[48:60] = 0.0
    plain = model.project(bad)[0]
    robust = model.project(bad, w)[0]
    err = lambda p: np.linalg.norm(p[48:60] - truth[48:60], axis=1).mean()  # noqa: E731
    assert err(robust) < 0.25 * err(plain)


def test_model_arrays_round_trip_and_validation():
    model = train_pdm(_shapes(50, np.random.default_rng(5)))
    again = PointDistributionModel.from_arrays(model.to_arrays())
    np.testing.assert_array_equal(again.basis, model.basis)
    with pytest.raises(InputError):
        PointDistributionModel.from_arrays({})
    with pytest.raises(ShapeError):
        PointDistributionModel(model.mean, model.basis, -model.eigenvalues)


def test_rendered_shapes_from_the_corpus():
    from facegeo.corpus import Corpus

    c = Corpus.load()
    s = rendered_shapes(c, poses=2, identities=c.identities[:2], expressions=c.expressions[:1], size=200)
    assert s.shape == (4, 68, 2) and np.all(np.isfinite(s))
    assert np.all((s > -1) & (s < 200))
    assert len({round(float(interocular(x)), 3) for x in s}) > 1  # different poses
