"""Boundary correction (facegeo.flow.boundary) and dense optical flow (facegeo.imageops.optflow)."""

import cv2
import numpy as np
import pytest

from facegeo.errors import InputError, ShapeError, UnknownNameError
from facegeo.flow.boundary import blend_face_map, blend_face_maps, boundary_band, limit_displacement
from facegeo.flow.extend import TEAR, max_jump
from facegeo.flow.fields import OUTSIDE, identity_map
from facegeo.imageops import warp
from facegeo.imageops.optflow import optical_flow_map

H, W = 160, 200


def _mask():
    m = np.zeros((H, W), np.uint8)
    cv2.ellipse(m, (100, 80), (40, 55), 0, 0, 360, 1, -1)
    return m.astype(bool)


def _far(mask, band):
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5) > band + 1


def test_face_kept_outer_kept_and_no_seam():
    mask = _mask()
    yy, _ = np.mgrid[0:H, 0:W]
    face = identity_map((H, W))
    face[..., 0] += 6 * np.sin(yy / 15.0)
    face[..., 1] += 3
    outer = identity_map((H, W))
    outer[..., 0] -= 2
    m = blend_face_map(face, mask, outer)
    far = _far(mask, boundary_band(mask))
    assert np.array_equal(m[mask], face[mask])
    assert np.array_equal(m[far], outer[far])
    raw = np.where(mask[..., None], face, outer)
    assert max_jump(raw) > 8.0
    assert max_jump(m) < TEAR         # the 8 px step at the outline is spread over the band: no tear
    d = m - identity_map((H, W))
    across = mask[:, :-1] != mask[:, 1:]
    assert np.abs(d[:, 1:] - d[:, :-1]).max(-1)[across].max() < 1.0   # the band meets the face map


def test_an_affine_field_is_reproduced_across_the_band():
    """Affine MLS reproduces an affine displacement exactly: the same field on both sides stays."""
    mask = _mask()
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    field = identity_map((H, W))
    field[..., 0] += 0.03 * xx - 0.02 * yy + 1.5
    field[..., 1] += -0.01 * xx + 0.04 * yy - 2.0
    m = blend_face_map(field, mask, field, band=12)
    assert np.abs(m - field).max() < 1e-3


def test_several_pairs_on_one_mask_give_each_pair_alone():
    mask = _mask()
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    faces, outers = [], []
    for k in range(3):
        face = identity_map((H, W))
        face[..., 0] += (k + 1) * np.sin(yy / 15.0)
        face[..., 1] += 2 - k
        outer = identity_map((H, W))
        outer[..., 0] -= 0.01 * (k + 1) * xx
        faces.append(face)
        outers.append(outer)
    together = blend_face_maps(faces, mask, outers)
    assert len(together) == 3
    for face, outer, m in zip(faces, outers, together):
        np.testing.assert_array_equal(m, blend_face_map(face, mask, outer))
    assert not np.array_equal(together[0], together[1])
    with pytest.raises(InputError):
        blend_face_maps(faces[:2], mask, outers)


def test_empty_and_full_masks_and_bad_input():
    face = identity_map((H, W)) + 2
    outer = identity_map((H, W))
    assert np.array_equal(blend_face_map(face, np.zeros((H, W), bool), outer), outer)
    assert np.array_equal(blend_face_map(face, np.ones((H, W), bool), outer), face)
    with pytest.raises(ShapeError):
        blend_face_map(face, np.zeros((H, W + 1), bool), outer)
    with pytest.raises(InputError):
        blend_face_map(face, _mask(), outer, band=0)
    bad = face.copy()
    bad[80, 100] = np.nan
    with pytest.raises(InputError):
        blend_face_map(bad, _mask(), outer)


def test_limit_displacement_clamps_and_keeps_outside():
    ref = identity_map((H, W))
    m = ref.copy()
    m[..., 0] += np.linspace(0, 10, W, dtype=np.float32)[None]
    m[0, 0] = OUTSIDE
    out = limit_displacement(m, ref, 4.0)
    d = np.hypot(*(out - ref).transpose(2, 0, 1))
    assert d[1:].max() <= 4.0 + 1e-4
    assert np.allclose(out[5, :20], m[5, :20])          # small displacements untouched
    assert np.all(out[0, 0] == OUTSIDE)
    with pytest.raises(InputError):
        limit_displacement(m, ref, -1.0)


def test_optical_flow_map_recovers_a_shift():
    rng = np.random.default_rng(3)
    src = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 3)
    src = cv2.normalize(src, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    dst = np.roll(src, (-2, 3), axis=(0, 1))          # dst(x, y) = src(x - 3, y + 2)
    m = optical_flow_map(dst, src)
    inner = (slice(20, -20), slice(20, -20))
    grid = identity_map((H, W))
    assert np.median(m[inner][..., 0] - grid[inner][..., 0]) == pytest.approx(-3, abs=0.3)
    assert np.median(m[inner][..., 1] - grid[inner][..., 1]) == pytest.approx(2, abs=0.3)
    err_before = np.abs(src.astype(float) - dst)[inner].mean()
    err_after = np.abs(warp(src, m).astype(float) - dst)[inner].mean()
    assert err_after < 0.3 * err_before
    with pytest.raises(ShapeError):
        optical_flow_map(dst, src[:-1])
    with pytest.raises(UnknownNameError):
        optical_flow_map(dst, src, preset="slow")
