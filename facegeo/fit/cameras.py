"""Camera estimation from 2D-3D correspondences (weak perspective, facegeo conventions).

``image_xy = A @ [X; 1]`` with the ``(2, 4)`` affine camera ``A``. A
:class:`facegeo.camera.WeakPerspective` has ``A = WeakPerspective.matrix[:2]`` =
``scale * diag(1, -1) @ R[:2]`` plus the translation, ``R = Rz(roll) Rx(pitch) Ry(yaw)``.
"""

from __future__ import annotations

import math

import numpy as np

from ..camera import WeakPerspective, angles_from_rotation, rotation_matrix
from ..errors import InputError
from ..validate import check_array

__all__ = ["estimate_affine", "affine_to_weak_perspective", "refine_camera", "estimate_camera",
           "camera_params", "camera_from_params", "rotation_and_derivatives", "projection_rows"]

_FLIP2 = np.array([1.0, -1.0])


def _inputs(points_2d, points_3d, weights):
    x = check_array("points_2d", points_2d, (None, 2))
    X = check_array("points_3d", points_3d, (len(x), 3))
    w = np.ones(len(x)) if weights is None else check_array("weights", weights, (len(x),))
    if (w < 0).any():
        raise InputError("weights: expected non-negative values")
    n = np.count_nonzero(w)
    if n < 4:
        raise InputError(f"camera estimation needs at least 4 weighted correspondences, got {n}")
    return x, X, w


def estimate_affine(points_2d, points_3d, weights=None) -> np.ndarray:
    """``(2, 4)`` affine camera by weighted linear least squares.

    Parameters
    ----------
    points_2d : (k, 2) float, px
    points_3d : (k, 3) float, mm
    weights : (k,) float, optional
    """
    x, X, w = _inputs(points_2d, points_3d, weights)
    sw = np.sqrt(w)[:, None]
    h = np.concatenate([X, np.ones((len(X), 1))], axis=1) * sw
    sol, *_ = np.linalg.lstsq(h, x * sw, rcond=None)
    return np.ascontiguousarray(sol.T)


def affine_to_weak_perspective(affine) -> WeakPerspective:
    """Nearest weak-perspective camera of a ``(2, 4)`` affine camera.

    The ``(2, 3)`` part is replaced by the nearest scaled matrix with orthonormal rows (SVD:
    ``U V^T``, scale = mean singular value); the third rotation row is the cross product.
    """
    a = check_array("affine", affine, (2, 4))
    m = a[:, :3] * _FLIP2[:, None]                      # = scale * R[:2]
    u, s, vt = np.linalg.svd(m, full_matrices=False)
    if s[0] <= 0:
        raise InputError("affine: degenerate camera (zero linear part)")
    (a0, a1, a2), (b0, b1, b2) = (u @ vt).tolist()
    rot = np.array([[a0, a1, a2], [b0, b1, b2], [a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0]])  # np.cross
    yaw, pitch, roll = angles_from_rotation(rot)
    return WeakPerspective(float(s.mean()), yaw, pitch, roll, float(a[0, 3]), float(a[1, 3]))


def camera_params(camera: WeakPerspective) -> np.ndarray:
    """``(6,)`` parameters ``(yaw, pitch, roll, log scale, tx, ty)`` of a camera."""
    return np.array([camera.yaw, camera.pitch, camera.roll, np.log(camera.scale), camera.tx, camera.ty])


def camera_from_params(p) -> WeakPerspective:
    """Inverse of :func:`camera_params` (angles wrapped to the canonical range).

    The angles are those :func:`~facegeo.camera.angles_from_rotation` reads off
    :func:`~facegeo.camera.rotation_matrix` of ``p[:3]``, from the five entries it reads (each one product of
    sines and cosines), without building the matrix (the fits' inner loop)."""
    cy, sy, cp, sp, cr, sr = np.cos(p[0]), np.sin(p[0]), np.cos(p[1]), np.sin(p[1]), np.cos(p[2]), np.sin(p[2])
    # R[2, 1] = sp, R[2, 0] = -cp sy, R[2, 2] = cp cy, R[0, 1] = -sr cp, R[1, 1] = cr cp
    pitch = float(np.arcsin(min(max(sp, -1.0), 1.0)))      # np.clip's bounds, without its overhead
    yaw = float(np.arctan2(cp * sy, cp * cy))
    roll = float(np.arctan2(sr * cp, cr * cp))
    return WeakPerspective(float(np.exp(p[3])), yaw, pitch, roll, float(p[4]), float(p[5]))


def _rotation_terms(yaw, pitch, roll) -> list:
    """Nested lists ``(4, 3, 3)`` of floats: dR/dyaw, dR/dpitch, dR/droll and R (see :func:`rotation_and_derivatives`)."""
    cy, sy, cp, sp, cr, sr = (math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch),
                              math.cos(roll), math.sin(roll))
    return [
        [[-cr * sy - sr * sp * cy, 0.0, cr * cy - sr * sp * sy],
         [-sr * sy + cr * sp * cy, 0.0, sr * cy + cr * sp * sy],
         [-cp * cy, 0.0, -cp * sy]],
        [[-sr * cp * sy, sr * sp, sr * cp * cy],
         [cr * cp * sy, -cr * sp, -cr * cp * cy],
         [sp * sy, cp, -sp * cy]],
        [[-sr * cy - cr * sp * sy, -cr * cp, -sr * sy + cr * sp * cy],
         [cr * cy - sr * sp * sy, -sr * cp, cr * sy + sr * sp * cy],
         [0.0, 0.0, 0.0]],
        [[cr * cy - sr * sp * sy, -sr * cp, cr * sy + sr * sp * cy],
         [sr * cy + cr * sp * sy, cr * cp, sr * sy - cr * sp * cy],
         [-cp * sy, sp, cp * cy]]]


def rotation_and_derivatives(yaw, pitch, roll) -> np.ndarray:
    """``(4, 3, 3)``: dR/dyaw, dR/dpitch, dR/droll and R, for ``R = Rz(roll) Rx(pitch) Ry(yaw)``.

    Written out element by element (one small array per call: this sits in the fits' inner loop).
    """
    return np.array(_rotation_terms(yaw, pitch, roll))


def projection_rows(yaw, pitch, roll, scale) -> np.ndarray:
    """``(4, 2, 3)``: the image rows of :func:`rotation_and_derivatives` times ``scale`` (px/mm), the second
    negated (image y down): ``rotation_and_derivatives(...)[:, :2] * (scale * [1, -1])[:, None]``, the same
    numbers, built without the intermediate arrays (the fits' inner loop)."""
    s, n = float(scale), -float(scale)
    return np.array([f * v for m in _rotation_terms(yaw, pitch, roll) for f, row in ((s, m[0]), (n, m[1]))
                     for v in row]).reshape(4, 2, 3)


def _residuals(p, x, X, sw):
    r = rotation_matrix(p[0], p[1], p[2])[:2] * _FLIP2[:, None]
    pred = np.exp(p[3]) * (X @ r.T) + p[4:6]
    return ((pred - x) * sw).ravel()


def _jacobian(p, x, X, sw):
    """Analytic derivatives of ``exp(log s) F R(yaw, pitch, roll)[:2] X + t`` (``(2k, 6)``, weighted)."""
    mats = projection_rows(p[0], p[1], p[2], np.exp(p[3]))
    k = len(X)
    j = np.zeros((k, 2, 6))
    j[:, :, :4] = np.einsum("kj,mij->kim", X, mats)
    j[:, 0, 4] = 1.0
    j[:, 1, 5] = 1.0
    return (j * sw[:, :, None]).reshape(2 * k, 6)


def refine_camera(points_2d, points_3d, camera: WeakPerspective, weights=None, *,
                  max_nfev: int = 50) -> WeakPerspective:
    """Restricted camera (rotation, scale, 2D translation) by Levenberg-Marquardt.

    Minimises ``sum_k w_k |project(X_k) - x_k|^2`` (``scipy.optimize.least_squares``, method
    ``"lm"``) starting from ``camera``.
    """
    from scipy.optimize import least_squares

    x, X, w = _inputs(points_2d, points_3d, weights)
    if camera.scale <= 0:
        raise InputError(f"camera: scale must be positive, got {camera.scale}")
    sw = np.repeat(np.sqrt(w)[:, None], 2, axis=1)
    p0 = camera_params(camera)
    res = least_squares(_residuals, p0, jac=_jacobian, method="lm", args=(x, X, sw), max_nfev=max_nfev,
                        xtol=1e-10, ftol=1e-10)
    return camera_from_params(res.x)


def estimate_camera(points_2d, points_3d, weights=None, *, refine: bool = True) -> WeakPerspective:
    """Closed-form affine camera -> nearest weak perspective, optionally refined by LM."""
    cam = affine_to_weak_perspective(estimate_affine(points_2d, points_3d, weights))
    return refine_camera(points_2d, points_3d, cam, weights) if refine else cam
