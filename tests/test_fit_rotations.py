"""The three rotation constructions agree: ``facegeo.camera.rotation_matrix`` (the camera's),
``facegeo.fit.cameras.rotation_and_derivatives`` (written out, with its derivatives, for the
Jacobians) and ``facegeo.fit._solver.camera_matrix`` (the (2, 4) camera of LM's parameters); and the shortcuts
the fits' inner loop takes (``projection_rows``, ``camera_from_params``) give the same numbers as the long way."""

from __future__ import annotations

import numpy as np
import pytest

from facegeo.camera import WeakPerspective, angles_from_rotation, rotation_matrix
from facegeo.fit._solver import camera_matrix
from facegeo.fit.cameras import camera_from_params, camera_params, projection_rows, rotation_and_derivatives

ANGLES = np.random.default_rng(7).uniform(-np.pi, np.pi, size=(12, 3))


@pytest.mark.parametrize("yaw, pitch, roll", ANGLES)
def test_rotation_and_derivatives_match_the_camera_rotation(yaw, pitch, roll):
    mats = rotation_and_derivatives(yaw, pitch, roll)
    r = rotation_matrix(yaw, pitch, roll)
    np.testing.assert_allclose(mats[3], r, atol=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    h = 1e-6                                    # the derivatives: central differences of rotation_matrix
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        fd = (rotation_matrix(*(np.array([yaw, pitch, roll]) + d))
              - rotation_matrix(*(np.array([yaw, pitch, roll]) - d))) / (2 * h)
        np.testing.assert_allclose(mats[i], fd, atol=1e-8)


@pytest.mark.parametrize("yaw, pitch, roll", ANGLES)
def test_solver_camera_matrix_is_the_weak_perspective_matrix(yaw, pitch, roll):
    cam = WeakPerspective(1.7, yaw, pitch, roll, 12.5, -3.0)
    p = np.array([yaw, pitch, roll, np.log(1.7), 12.5, -3.0])
    np.testing.assert_allclose(camera_matrix(p), cam.matrix[:2], atol=1e-12)
    # and through the parameter round trip (angles wrapped to the canonical range)
    np.testing.assert_allclose(camera_matrix(camera_params(camera_from_params(p))), cam.matrix[:2], atol=1e-10)


@pytest.mark.parametrize("yaw, pitch, roll", ANGLES)
def test_inner_loop_shortcuts_give_the_same_numbers(yaw, pitch, roll):
    scale = 1.7
    long = rotation_and_derivatives(yaw, pitch, roll)[:, :2, :] * (scale * np.array([1.0, -1.0])[:, None])
    assert np.array_equal(projection_rows(yaw, pitch, roll, scale), long)
    p = np.array([yaw, pitch, roll, np.log(scale), 12.5, -3.0])
    cam = camera_from_params(p)
    assert (cam.yaw, cam.pitch, cam.roll) == angles_from_rotation(rotation_matrix(yaw, pitch, roll))
