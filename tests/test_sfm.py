"""The Surrey Face Model loader (skips when ../shared/data/sfm is absent)."""

import shutil

import numpy as np
import pytest

from facegeo.errors import InputError
from facegeo.models.sfm import SFM_EXPRESSIONS, blendshape_model, load_sfm, read_blendshapes, read_sfm_shape, sfm_dir

SFM = sfm_dir()
pytestmark = pytest.mark.skipif(SFM is None, reason="Surrey Face Model data not found (set FACEGEO_DATA or "
                                                    "provide ../shared/data/sfm)")


@pytest.fixture(scope="module")
def sfm():
    return load_sfm()


def test_known_values(sfm):
    m = sfm.shape_model
    assert (SFM / "sfm_shape_3448.bin").stat().st_size == 2_784_392
    assert m.n_vertices == 3448 and m.mean.shape == (10344,)
    assert m.n_components == 63
    assert m.eigenvalues[0] == pytest.approx(56502.4, abs=0.1)
    assert sfm.faces.shape == (6736, 3) and sfm.faces.min() == 0 and sfm.faces.max() == 3447
    assert sfm.texcoords.shape == (3448, 2)
    np.testing.assert_allclose(m.basis.T @ m.basis, np.eye(63), atol=1e-4)   # stored as float32
    assert tuple(sfm.blendshapes) == SFM_EXPRESSIONS
    assert all(b.shape == (3448, 3) for b in sfm.blendshapes.values())


def test_blendshape_model_adds_whole_blendshapes(sfm):
    """``blendshape_model``: the 63 shape columns then one per blendshape; coefficient ``1 / blend_sd`` of a
    blendshape adds exactly that blendshape to the mean, shape coefficients act as in the shape model."""
    m = blendshape_model(sfm, 2.0)
    s = sfm.shape_model
    assert m.basis.shape == (10344, 69) and m.stddev.shape == (69,)
    np.testing.assert_array_equal(m.mean, s.mean)
    np.testing.assert_array_equal(m.stddev[:63], s.stddev)
    for j, name in enumerate(SFM_EXPRESSIONS):
        c = np.zeros(69)
        c[63 + j] = 0.5
        np.testing.assert_allclose(m.shape(c), s.mean.reshape(-1, 3) + sfm.blendshapes[name], atol=1e-9)
        assert m.stddev[63 + j] == pytest.approx(2.0 * np.linalg.norm(sfm.blendshapes[name]))
    c = np.random.default_rng(1).standard_normal(63)
    np.testing.assert_allclose(m.shape(c), s.shape(c), atol=1e-9)
    with pytest.raises(InputError, match="blend_sd"):
        blendshape_model(sfm, 0.0)


def test_orientation_and_landmarks(sfm):
    mean = sfm.shape_model.mean.reshape(-1, 3)
    d = sfm.landmarks
    nose_tip, right_eye, left_eye, chin = mean[d.inner[30 - 17]], mean[d.inner[36 - 17]], mean[d.inner[45 - 17]], mean[33]
    assert nose_tip[2] == pytest.approx(mean[:, 2].max(), abs=5)          # z towards the viewer
    assert right_eye[0] < 0 < left_eye[0]                                    # subject's right = -x
    assert right_eye[1] > nose_tip[1] > chin[1]                              # y up
    assert d.contour[8].tolist() == [33]
    assert all(len(c) == 17 for j, c in enumerate(d.contour) if j != 8)
    assert all(mean[c, 0].max() < 0 for c in d.contour[:8]) and all(mean[c, 0].min() > 0 for c in d.contour[9:])
    assert sfm.mapped.sum() == 68 - 16 - 2                                   # 16 contour points, 2 inner mouth corners


def test_expression_models_and_tensor(sfm):
    assert sfm.expressions == ("neutral", *SFM_EXPRESSIONS)
    st = sfm.stack
    assert st.shape == (16, 7, 3448, 3)
    np.testing.assert_allclose(st[:, 4] - st[:, 0], np.broadcast_to(sfm.blendshapes["happiness"], st[:, 0].shape), atol=1e-9)
    m = sfm.expression_models["surprise"]
    assert m.training.shape == (16, 10344)
    np.testing.assert_allclose(m.shape(m.project(st[3, 6])), st[3, 6], atol=1e-6)


def test_truncated_and_padded_files_are_rejected(tmp_path):
    data = (SFM / "sfm_shape_3448.bin").read_bytes()
    (tmp_path / "short.bin").write_bytes(data[:-10])
    with pytest.raises(InputError, match="truncated"):
        read_sfm_shape(tmp_path / "short.bin")
    (tmp_path / "long.bin").write_bytes(data + b"\0")
    with pytest.raises(InputError, match="bytes left"):
        read_sfm_shape(tmp_path / "long.bin")
    (tmp_path / "ver.bin").write_bytes(b"\x07\0\0\0" + data[4:])
    with pytest.raises(InputError, match="version"):
        read_sfm_shape(tmp_path / "ver.bin")
    blend = (SFM / "expression_blendshapes_3448.bin").read_bytes()
    (tmp_path / "b.bin").write_bytes(blend[:1000])
    with pytest.raises(InputError, match="truncated"):
        read_blendshapes(tmp_path / "b.bin")
    with pytest.raises(InputError, match="shape"):
        read_blendshapes(SFM / "expression_blendshapes_3448.bin", n_vertices=100)
    partial = tmp_path / "partial"
    partial.mkdir()
    shutil.copy(SFM / "sfm_shape_3448.bin", partial)
    with pytest.raises(InputError, match="missing"):
        load_sfm(partial)


def test_single_fit_on_sfm_recovers_pose_and_expression(sfm):
    from facegeo.camera import WeakPerspective
    from facegeo.fit import fit_single

    rng = np.random.default_rng(3)
    w = rng.dirichlet(np.ones(16))
    v = np.einsum("i,ind->nd", w, sfm.stack[:, 4])               # a happy face inside the model's span
    cam = WeakPerspective(2.0, np.radians(-20), np.radians(6), np.radians(-3), 250, 260)
    x = cam.project(v)[sfm.landmarks.frontal_vertices(), :2]
    r = fit_single(x, sfm.expression_models, sfm.landmarks, prior=1e-6 / 3.6e5)   # 1e-6 mm^2 in the dimensionless units
    assert r.model_name == "happiness" == min(r.model_errors, key=r.model_errors.get)
    assert np.degrees(np.abs([r.camera.yaw - cam.yaw, r.camera.pitch - cam.pitch, r.camera.roll - cam.roll])).max() < 0.01
    assert np.sqrt(np.mean(np.sum((r.vertices - v) ** 2, 1))) < 0.05



def test_cli_single_photo_fit_uses_continuous_blendshapes(monkeypatch):
    # facegeo fit --model sfm on one photo fits the blendshape model (defaults.SFM_BLEND_SD); --joint and
    # the other commands keep the per-expression models their mixtures need
    from facegeo.cli import _common
    from facegeo.fit import defaults
    from facegeo.models import PCAModel

    single, faces, _ = _common.resolve_model("sfm", single=True)
    models, faces2, _ = _common.resolve_model("sfm")
    assert isinstance(single, PCAModel) and single.n_components == 63 + len(SFM_EXPRESSIONS)
    np.testing.assert_array_equal(faces, faces2)
    assert isinstance(models, dict) and set(models) == {"neutral", *SFM_EXPRESSIONS}
    # coefficient 1 / SD of a blendshape column adds one whole blendshape: the difference of the
    # per-expression models' means (both averaged over the same sampled identities)
    deltas = [(models[e].mean - models["neutral"].mean).reshape(-1, 3) for e in SFM_EXPRESSIONS]
    for j in range(len(SFM_EXPRESSIONS)):
        moved = single.shape(np.eye(single.n_components)[63 + j] / defaults.SFM_BLEND_SD) - single.shape()
        assert min(np.abs(moved - d).max() for d in deltas) < 1e-6
    monkeypatch.setattr(defaults, "SFM_BLEND_SD", None)
    assert isinstance(_common.resolve_model("sfm", single=True)[0], dict)
