"""Weak-perspective (scaled orthographic) cameras between model space and image space.

Conventions (used everywhere in facegeo)
----------------------------------------
Model space: millimetres, x right, y up, z towards the viewer.
Image space: pixels, x right, y down, the centre of the top-left pixel is (0, 0); the third
coordinate is depth in pixel units, increasing away from the viewer (smaller = nearer).
Rotation order: ``R = Rz(roll) @ Rx(pitch) @ Ry(yaw)`` applied to model-space column vectors
(yaw first). Positive yaw turns the nose towards image right, positive pitch turns it down,
positive roll turns the face counter-clockwise in model space (clockwise as seen in the image).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .validate import check_array, check_size, check_vertices

__all__ = ["rotation_matrix", "angles_from_rotation", "WeakPerspective", "framing_camera"]

# Model (y up, z to viewer) -> image (y down, z away): a proper rotation of 180 deg about x.
_FLIP = np.diag([1.0, -1.0, -1.0])


def rotation_matrix(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """``(3, 3)`` rotation ``Rz(roll) @ Rx(pitch) @ Ry(yaw)``; angles in radians."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    rz = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return rz @ rx @ ry


def angles_from_rotation(rotation) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_matrix`: ``(yaw, pitch, roll)`` in radians, pitch in [-pi/2, pi/2]."""
    r = check_array("rotation", rotation, (3, 3))
    # R = Rz Rx Ry: R[2,1] = sin(pitch); R[2,0] = -cos(pitch) sin(yaw); R[2,2] = cos(pitch) cos(yaw)
    # R[0,1] = -sin(roll) cos(pitch); R[1,1] = cos(roll) cos(pitch)
    pitch = float(np.arcsin(min(max(r[2, 1], -1.0), 1.0)))     # clipped to [-1, 1]
    yaw = float(np.arctan2(-r[2, 0], r[2, 2]))
    roll = float(np.arctan2(-r[0, 1], r[1, 1]))
    return yaw, pitch, roll


@dataclass(frozen=True)
class WeakPerspective:
    """Scaled orthographic camera.

    Attributes
    ----------
    scale : float
        Pixels per millimetre.
    yaw, pitch, roll : float
        Head rotation in radians (order in the module docstring).
    tx, ty : float
        Image position (pixels) of the model-space origin.
    """

    scale: float
    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    tx: float = 0.0
    ty: float = 0.0

    @property
    def rotation(self) -> np.ndarray:
        """``(3, 3)`` model-space rotation (a new array each time)."""
        return self._rotation.copy()

    @property
    def matrix(self) -> np.ndarray:
        """``(3, 4)`` affine map from homogeneous model points to image space ``(x, y, depth)`` (a new array each
        time)."""
        return self._matrix.copy()

    @cached_property
    def _rotation(self) -> np.ndarray:
        """:attr:`rotation`, computed once per camera (the fits read it many times); not to be changed."""
        return rotation_matrix(self.yaw, self.pitch, self.roll)

    @cached_property
    def _matrix(self) -> np.ndarray:
        """:attr:`matrix`, computed once per camera; not to be changed."""
        m = np.zeros((3, 4))
        m[:, :3] = self.scale * (_FLIP @ self._rotation)
        m[:2, 3] = (self.tx, self.ty)
        return m

    def project(self, vertices) -> np.ndarray:
        """Model-space ``(n, 3)`` mm -> image-space ``(n, 3)`` (x px, y px, depth px)."""
        v = check_vertices("vertices", vertices)
        m = self._matrix
        return v @ m[:, :3].T + m[:, 3]

    def view_direction(self) -> np.ndarray:
        """``(3,)`` model-space unit vector pointing from the face towards the camera."""
        return self._rotation.T @ np.array([0.0, 0.0, 1.0])


def framing_camera(vertices, size, *, yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0,
                   fill: float = 0.8) -> WeakPerspective:
    """Camera that shows the posed ``vertices`` centred, their larger extent ``fill`` of the image.

    Parameters
    ----------
    vertices : (n, 3) float, mm
    size : int or (height, width), pixels
    fill : float in (0, 1]
    """
    v = check_vertices("vertices", vertices)
    h, w = check_size("size", size)
    cam = WeakPerspective(1.0, yaw, pitch, roll)
    p = cam.project(v)
    lo, hi = p[:, :2].min(0), p[:, :2].max(0)
    ext = np.maximum(hi - lo, 1e-9)
    s = fill * min(w / ext[0], h / ext[1])
    centre = (lo + hi) / 2 * s
    return WeakPerspective(float(s), yaw, pitch, roll, float((w - 1) / 2 - centre[0]), float((h - 1) / 2 - centre[1]))
