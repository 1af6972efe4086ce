"""SFM ground-truth scenes (issue 13): identities from the prior, blendshapes, silhouette landmarks, flows."""

import numpy as np
import pytest

from facegeo.landmarks import UNIFORM_WEIGHTS
from facegeo.models.sfm import load_sfm, sfm_dir
from facegeo.render import rasterize
from facegeo.testing.fitscenes import camera_for_mesh, noisy_landmarks, pose_diagnostics, pose_error
from facegeo.testing.sfm_scenes import make_sfm_scene, sfm_identity

pytestmark = pytest.mark.skipif(sfm_dir() is None, reason="Surrey Face Model data not found")


@pytest.fixture(scope="module")
def sfm():
    return load_sfm(n_identities=4)


@pytest.fixture(scope="module")
def scenes(sfm):
    return {kind: make_sfm_scene(3000, kind, sfm, size=256) for kind in ("pure", "mixed")}


def test_identities_come_from_the_prior_and_seeds_differ(sfm):
    c0, v0 = sfm_identity(sfm, 3000)
    c1, _ = sfm_identity(sfm, 1000)
    assert c0.shape == (63,) and not np.allclose(c0, c1)
    np.testing.assert_allclose(v0, sfm.shape_model.shape(c0))
    # never one of the identities the fitted models are built from (load_sfm draws them from default_rng(0))
    assert np.abs(sfm.stack[:, 0] - v0).max() > 1.0


def test_expressions_are_the_blendshapes(sfm, scenes):
    pure, mixed = scenes["pure"], scenes["mixed"]
    for view in (pure.target, pure.reference, mixed.target, mixed.reference):
        assert sum(view.weights.values()) == pytest.approx(1.0)
        expect = pure.neutral + sum(w * sfm.blendshapes[e] for e, w in view.weights.items() if e != "neutral")
        np.testing.assert_allclose(view.vertices, expect)
    assert pure.target.expression != pure.reference.expression
    assert all(2 <= len(v.weights) <= 3 and "neutral" not in v.weights for v in (mixed.target, mixed.reference))
    # poses within the ranges, the flow nonzero inside the face
    for sc in scenes.values():
        for v in (sc.target, sc.reference):
            assert abs(np.degrees(v.camera.yaw)) <= 30 and abs(np.degrees(v.camera.pitch)) <= 10
        assert sc.mask.sum() > 1000 and np.linalg.norm(sc.flow[sc.mask], axis=1).mean() > 0.2


def test_landmarks_inner_on_vertices_jaw_on_the_silhouette(sfm, scenes):
    d = sfm.landmarks
    for sc in scenes.values():
        v = sc.target
        vi = v.camera.project(v.vertices)
        np.testing.assert_allclose(v.landmarks[17:], vi[d.inner, :2], atol=1e-9)
        covered = rasterize(vi, sfm.faces, sc.size).triangle >= 0
        for x, y in v.landmarks[:17]:
            ix, iy = int(round(x)), int(round(y))
            window = covered[max(iy - 2, 0):iy + 3, max(ix - 2, 0):ix + 3]
            assert window.any() and not window.all()          # on the outline: face and background beside it


def test_pose_diagnostics(sfm, scenes):
    sc = scenes["pure"]
    xt, xr = noisy_landmarks(sc, 0.0)
    # the true mesh and exact inner landmarks, jaw left out: the camera comes back exactly
    cam = camera_for_mesh(xt, sc.target.vertices, sfm.landmarks, {**UNIFORM_WEIGHTS, "jaw": 0.0})
    assert pose_error(cam, sc.target.camera) < 1e-3
    diag = pose_diagnostics(sc, xt, xr, sfm.landmarks)
    assert set(diag) == {"pose_true_mesh", "pose_true_neutral"} and all(np.isfinite(list(diag.values())))


def test_scenes_are_reproducible(sfm, scenes):
    again = make_sfm_scene(3000, "mixed", sfm, size=256)
    np.testing.assert_array_equal(again.target.landmarks, scenes["mixed"].target.landmarks)
    np.testing.assert_array_equal(again.flow, scenes["mixed"].flow)
