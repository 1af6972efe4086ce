import numpy as np
import pytest

from facegeo.camera import WeakPerspective, angles_from_rotation, framing_camera, rotation_matrix
from facegeo.errors import ShapeError


def test_rotation_round_trip_and_orthonormal():
    rng = np.random.default_rng(0)
    for _ in range(50):
        yaw, pitch, roll = rng.uniform(-1.4, 1.4, 3)
        r = rotation_matrix(yaw, pitch, roll)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(r), 1.0)
        np.testing.assert_allclose(angles_from_rotation(r), (yaw, pitch, roll), atol=1e-9)


def test_rotation_order_is_roll_pitch_yaw():
    yaw, pitch, roll = 0.3, -0.2, 0.1
    ry = rotation_matrix(yaw, 0, 0)
    rx = rotation_matrix(0, pitch, 0)
    rz = rotation_matrix(0, 0, roll)
    np.testing.assert_allclose(rotation_matrix(yaw, pitch, roll), rz @ rx @ ry, atol=1e-12)


def test_projection_conventions():
    cam = WeakPerspective(scale=2.0, tx=100.0, ty=50.0)
    p = cam.project([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]])
    np.testing.assert_allclose(p[0], [100, 50, 0])
    np.testing.assert_allclose(p[1], [120, 50, 0])   # x right
    np.testing.assert_allclose(p[2], [100, 30, 0])   # model y up -> image y down
    np.testing.assert_allclose(p[3], [100, 50, -20])  # towards the viewer = nearer = smaller depth


def test_positive_yaw_turns_nose_right_and_pitch_down():
    nose = np.array([[0.0, 0.0, 100.0]])
    assert WeakPerspective(1.0, yaw=0.3).project(nose)[0, 0] > 0
    assert WeakPerspective(1.0, pitch=0.3).project(nose)[0, 1] > 0  # image y down
    np.testing.assert_allclose(WeakPerspective(1.0, yaw=0.3).view_direction(),
                               rotation_matrix(0.3, 0, 0).T @ [0, 0, 1])


def test_framing_camera_centres_and_fills():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(200, 3)) * [60, 80, 40]
    cam = framing_camera(v, (300, 400), yaw=0.2, fill=0.5)
    p = cam.project(v)
    lo, hi = p[:, :2].min(0), p[:, :2].max(0)
    np.testing.assert_allclose((lo + hi) / 2, [199.5, 149.5], atol=1e-9)
    assert np.isclose(max((hi - lo)[0] / 400, (hi - lo)[1] / 300), 0.5)


def test_bad_input_named():
    with pytest.raises(ShapeError, match=r"vertices: expected shape \(\*, 3\), got \(4, 2\)"):
        WeakPerspective(1.0).project(np.zeros((4, 2)))


def test_camera_matrix_and_rotation_are_fresh_arrays():
    """Both are computed once per camera and handed out as copies: changing one changes nothing else."""
    cam = WeakPerspective(2.0, 0.3, -0.1, 0.05, 10.0, 20.0)
    m = cam.matrix
    m[:] = 0.0
    r = cam.rotation
    r[:] = 0.0
    np.testing.assert_array_equal(cam.matrix[:, :3], 2.0 * np.diag([1.0, -1.0, -1.0]) @ rotation_matrix(0.3, -0.1, 0.05))
    np.testing.assert_array_equal(cam.matrix[:2, 3], [10.0, 20.0])
    np.testing.assert_array_equal(cam.rotation, rotation_matrix(0.3, -0.1, 0.05))
