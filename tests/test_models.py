"""PCA, per-expression and tensor models; model files."""

import numpy as np
import pytest

from facegeo.errors import InputError, ShapeError
from facegeo.models import (PCAModel, TensorModel, build_expression_models, build_pca, build_tensor, load_model,
                            principal_subjects, save_model)


def _shapes(s=12, n=40, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(n, 3)) * 50
    modes = rng.normal(size=(5, n, 3))
    coef = rng.normal(size=(s, 5)) * np.array([10, 6, 4, 2, 1])
    return base + np.einsum("sk,knd->snd", coef, modes)


def _stack(n_id=6, n_ex=4, n=30, seed=1):
    rng = np.random.default_rng(seed)
    ids = rng.normal(size=(n_id, n, 3)) * 5 + rng.normal(size=(n, 3)) * 50
    ex = rng.normal(size=(n_ex, n, 3)) * 3
    ex[0] = 0
    style = rng.normal(size=(n_id, 1, 1, 1)) * 0.3 + 1       # identity-dependent expression strength
    return ids[:, None] + style * ex[None] + rng.normal(size=(n_id, n_ex, n, 3)) * 0.2


def test_pca_reconstructs_training_shapes_and_basis_is_orthonormal():
    x = _shapes()
    m = build_pca(x, variance=1.0, keep_training=True)
    assert m.n_components == 5                              # rank of the data
    np.testing.assert_allclose(m.basis.T @ m.basis, np.eye(5), atol=1e-10)
    for s in x:
        np.testing.assert_allclose(m.shape(m.project(s)), s, atol=1e-8)
    np.testing.assert_allclose(m.training, x.reshape(len(x), -1) - m.mean, atol=1e-10)
    # stddev is the spread of the training shapes along the basis
    proj = m.training @ m.basis
    np.testing.assert_allclose(proj.std(0, ddof=1), m.stddev, rtol=1e-10)


def test_pca_variance_and_count_truncation():
    x = _shapes()
    assert build_pca(x, n_components=2).n_components == 2
    m = build_pca(x, variance=0.8)
    var = build_pca(x, variance=1.0).eigenvalues
    frac = np.cumsum(var) / var.sum()
    assert frac[m.n_components - 1] >= 0.8 and (m.n_components == 1 or frac[m.n_components - 2] < 0.8)
    with pytest.raises(ShapeError):
        build_pca(x, n_components=50)
    with pytest.raises(ShapeError):
        build_pca(x[:1])
    with pytest.raises(ShapeError):
        build_pca(np.zeros((4, 5, 2)))


def test_expression_models_keep_training_rows_per_subject():
    st = _stack()
    models = build_expression_models(st, ["neutral", "a", "b", "c"])
    assert list(models) == ["neutral", "a", "b", "c"]
    for e, m in enumerate(models.values()):
        assert m.training.shape == (6, 90)
        np.testing.assert_allclose(m.mean + m.training, st[:, e].reshape(6, -1), atol=1e-10)
        for i in range(6):                                   # full rank: each subject exactly representable
            np.testing.assert_allclose(m.shape(m.project(st[i, e])), st[i, e], atol=1e-8)
    with pytest.raises(ShapeError):
        build_expression_models(st, ["only", "three", "names"])


def test_principal_subjects_keep_the_mean_and_the_covariance_of_the_top_components():
    st = _stack()                                            # (6, 4, 30, 3)
    x = st.reshape(6, -1)
    _, sv, vt = np.linalg.svd(x - x.mean(0), full_matrices=False)
    for k in (1, 3, 5):
        p = principal_subjects(st, k)
        assert p.shape == (k + 1,) + st.shape[1:]
        y = p.reshape(k + 1, -1)
        np.testing.assert_allclose(y.mean(0), x.mean(0), atol=1e-10)
        cov = np.cov(y.T)
        top = vt[:k].T
        np.testing.assert_allclose(top.T @ cov @ top, np.diag(sv[:k] ** 2 / 5), atol=1e-9)
        np.testing.assert_allclose(cov, top @ (top.T @ cov @ top) @ top.T, atol=1e-9)   # nothing outside the span
    with pytest.raises(ShapeError):
        principal_subjects(st, 6)
    with pytest.raises(ShapeError):
        principal_subjects(st, 0)
    with pytest.raises(ShapeError, match="span fewer"):         # 3 distinct identities span 2 dimensions
        principal_subjects(np.concatenate([st[:3], st[:3]]), 3)


def test_expression_models_with_components_reduce_the_subjects():
    st = _stack()
    names = ["neutral", "a", "b", "c"]
    full = build_expression_models(st, names)
    red = build_expression_models(st, names, components=3)
    for name in names:
        assert red[name].training.shape == (4, 90) and red[name].n_components == 3
        np.testing.assert_allclose(red[name].mean, full[name].mean, atol=1e-10)
        # the reduced model's shapes lie in the full model's span
        resid = red[name].basis - full[name].basis @ (full[name].basis.T @ red[name].basis)
        assert np.abs(resid).max() < 1e-8
    # all identities, or more components than they have: the identities themselves
    for k in (None, 5, 9):
        same = build_expression_models(st, names, components=k)
        np.testing.assert_array_equal(same["a"].training, full["a"].training)
    with pytest.raises(ShapeError):
        build_expression_models(st, names, components=0)


def test_tensor_full_rank_reconstructs_and_truncation_degrades_gracefully():
    st = _stack()
    t = build_tensor(st, expressions=["n", "a", "b", "c"])
    assert t.core.shape == (90, 4, 6)
    for i in range(6):
        for e in range(4):
            np.testing.assert_allclose(t.shape(t.identity_factors[i], t.expression_factors[e]), st[i, e], atol=1e-8)
    np.testing.assert_allclose(t.neutral_coefficients, t.expression_factors[0])
    errs = []
    for ri in (2, 4, 6):
        tt = build_tensor(st, n_identity=ri, n_expression=3)
        rec = np.array([[tt.shape(tt.identity_factors[i], tt.expression_factors[e]) for e in range(4)] for i in range(6)])
        errs.append(np.sqrt(np.mean((rec - st) ** 2)))
    assert errs[0] > errs[1] > errs[2] > 0
    with pytest.raises(ShapeError):
        build_tensor(st, n_identity=7)


def test_save_load_round_trip(tmp_path):
    x = _shapes()
    pca = build_pca(x, variance=1.0, keep_training=True, name="p")
    models = build_expression_models(_stack(), ["neutral", "a", "b", "c"])
    tensor = build_tensor(_stack(), n_identity=4, expressions=["neutral", "a", "b", "c"], name="t")
    lp = load_model(save_model(tmp_path / "p.npz", pca))
    assert isinstance(lp, PCAModel) and lp.name == "p"
    for k in ("mean", "basis", "stddev", "training"):
        np.testing.assert_array_equal(getattr(lp, k), getattr(pca, k))
    lm = load_model(save_model(tmp_path / "m.npz", models))
    assert list(lm) == list(models)
    for name in models:
        np.testing.assert_array_equal(lm[name].training, models[name].training)
        assert lm[name].name == name
    lt = load_model(save_model(tmp_path / "t.npz", tensor))
    assert isinstance(lt, TensorModel) and lt.expressions == tensor.expressions and lt.name == "t"
    np.testing.assert_array_equal(lt.core, tensor.core)
    g, b = lt.identity_factors[1], lt.expression_factors[2]
    np.testing.assert_array_equal(lt.shape(g, b), tensor.shape(g, b))


def test_model_file_keeps_topology(tmp_path):
    from facegeo.landmarks import LandmarkDefinition

    pca = build_pca(_shapes(n=68), variance=1.0)  # the definition below uses vertices up to 67
    faces = np.array([[0, 1, 2], [2, 3, 0]])
    d = LandmarkDefinition(np.arange(51), tuple([j + 51, 59] for j in range(17)))
    model, f, lm = load_model(save_model(tmp_path / "p.npz", pca, faces=faces, landmarks=d), with_topology=True)
    np.testing.assert_array_equal(f, faces)
    assert lm.to_json() == d.to_json()
    assert load_model(save_model(tmp_path / "q.npz", pca), with_topology=True)[1:] == (None, None)


def test_load_model_rejects_bad_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_model(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(InputError, match="not a facegeo model"):
        load_model(tmp_path / "other.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="cannot read"):
        load_model(tmp_path / "junk.npz")
    with pytest.raises(InputError):
        save_model(tmp_path / "x.npz", "not a model")


def test_pca_model_validates_shapes():
    with pytest.raises(ShapeError):
        PCAModel(np.zeros(7), np.zeros((7, 1)), np.ones(1))
    with pytest.raises(ShapeError):
        PCAModel(np.zeros(6), np.zeros((6, 2)), np.ones(3))
