"""facegeo.imageops.warp (remap wrapper, samples) and facegeo.flow.fields (map/flow conversions,
composition, fold checks)."""

import numpy as np
import pytest

from facegeo.errors import ShapeError, UnknownNameError
from facegeo.flow.fields import (compose_maps, flow_to_map, identity_map, is_fold_free, jacobian_determinant,
                                 map_to_flow)
from facegeo.imageops import sample, warp

RNG = np.random.default_rng(7)


def _smooth_image(h, w):
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    return np.stack([np.sin(x / 9) + np.cos(y / 13), np.cos((x + y) / 11), np.sin(x / 7 - y / 17)], -1)


def _affine_map(h, w, a, b):
    p = identity_map((h, w)).astype(np.float64)
    return (p @ np.asarray(a).T + b).astype(np.float32)


def test_identity_map_copies_image():
    img = RNG.integers(0, 256, (31, 47, 3), dtype=np.uint8)
    for interp in ("nearest", "bilinear", "bicubic"):
        np.testing.assert_array_equal(warp(img, identity_map((31, 47)), interpolation=interp), img)


def test_integer_shift_and_borders():
    img = RNG.integers(1, 256, (20, 30), dtype=np.uint8)
    m = identity_map((20, 30))
    m[..., 0] += 3  # sample 3 px to the right: content moves left
    out = warp(img, m, interpolation="nearest", border="constant", border_value=0)
    np.testing.assert_array_equal(out[:, :27], img[:, 3:])
    assert (out[:, 27:] == 0).all()
    rep = warp(img, m, interpolation="nearest", border="replicate")
    np.testing.assert_array_equal(rep[:, 27:], np.repeat(img[:, -1:], 3, axis=1))
    ref = warp(img, m, interpolation="nearest", border="reflect")
    np.testing.assert_array_equal(ref[:, 27:], img[:, [28, 27, 26]])


def test_nan_coordinates_give_border_value():
    img = np.full((8, 8, 3), 200, np.uint8)
    m = identity_map(8)
    m[2, 3] = np.nan
    out = warp(img, m, border_value=7)
    assert (out[2, 3] == 7).all() and (out[0, 0] == 200).all()


def test_many_channels():
    img = RNG.random((12, 14, 7)).astype(np.float32)
    m = _affine_map(12, 14, [[1, 0], [0, 1]], [1.0, 0.0])
    out = warp(img, m)
    assert out.shape == (12, 14, 7)
    np.testing.assert_allclose(out[:, :13], img[:, 1:], atol=1e-6)


def test_flow_map_round_trip():
    f = RNG.normal(size=(9, 11, 2)).astype(np.float32)
    np.testing.assert_allclose(map_to_flow(flow_to_map(f)), f, atol=1e-5)
    assert flow_to_map(np.zeros((4, 5, 2)))[3, 4].tolist() == [4.0, 3.0]


def test_compose_affine_is_exact():
    a1, b1 = np.array([[0.9, 0.1], [-0.05, 1.1]]), np.array([4.0, -3.0])
    a2, b2 = np.array([[1.05, -0.02], [0.03, 0.97]]), np.array([-2.0, 1.5])
    h, w = 40, 50
    c = compose_maps(_affine_map(h, w, a1, b1), _affine_map(h, w, a2, b2))
    p = identity_map((h, w)).astype(np.float64)
    expected = ((p @ a1.T + b1) @ a2.T + b2)
    inside = ((p @ a1.T + b1) >= 0).all(-1) & ((p @ a1.T + b1)[..., 0] <= w - 1) & ((p @ a1.T + b1)[..., 1] <= h - 1)
    np.testing.assert_allclose(c[inside], expected[inside], atol=1e-3)


def test_compose_matches_two_remaps_exactly_for_integer_maps():
    h, w = 30, 40
    img = RNG.integers(0, 256, (h, w, 3), dtype=np.uint8)
    a = identity_map((h, w)) + RNG.integers(-3, 4, (h, w, 2)).astype(np.float32)
    b = identity_map((h, w)) + RNG.integers(-3, 4, (h, w, 2)).astype(np.float32)
    a = np.clip(a, 0, [w - 1, h - 1]).astype(np.float32)
    b = np.clip(b, 0, [w - 1, h - 1]).astype(np.float32)
    two = warp(warp(img, b, interpolation="nearest"), a, interpolation="nearest")
    one = warp(img, compose_maps(a, b), interpolation="nearest")
    np.testing.assert_array_equal(one, two)


def test_compose_matches_two_remaps_for_smooth_maps():
    h, w = 64, 80
    img = _smooth_image(h, w)
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    a = identity_map((h, w)) + np.stack([2 * np.sin(y / 10), 1.5 * np.cos(x / 12)], -1).astype(np.float32)
    b = identity_map((h, w)) + np.stack([1.5 * np.cos(y / 8), -2 * np.sin(x / 9)], -1).astype(np.float32)
    two = warp(warp(img, b, border="replicate"), a, border="replicate")
    one = warp(img, compose_maps(a, b), border="replicate")
    core = (slice(6, -6), slice(6, -6))
    err = np.abs(one - two)[core]
    assert err.max() < 0.02, err.max()
    # and the composition differs clearly from either map alone
    assert np.abs(warp(img, a)[core] - two[core]).max() > 0.3


def test_sample_bilinear():
    f = np.arange(12, dtype=np.float64).reshape(3, 4)
    assert sample(f, [[1.5, 1.0]])[0, 0] == pytest.approx(5.5)
    assert sample(f, [[1.0, 0.5]])[0, 0] == pytest.approx(3.0)


def test_jacobian_of_affine_map():
    a = np.array([[1.2, 0.3], [-0.1, 0.8]])
    m = _affine_map(20, 25, a, [1.0, 2.0])
    for scheme in ("central", "min"):
        np.testing.assert_allclose(jacobian_determinant(m, scheme=scheme), np.linalg.det(a), rtol=1e-4)
    assert np.allclose(jacobian_determinant(np.zeros((6, 7, 2)), kind="flow"), 1.0)
    assert is_fold_free(m)


def test_fold_check_catches_synthetic_fold():
    h, w = 60, 80
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    bump = np.exp(-((x - 40) ** 2) / (2 * 6.0 ** 2))
    fold = np.stack([12 * bump, np.zeros_like(x)], -1)  # d(dx)/dx reaches -1.2: folds
    gentle = np.stack([3 * bump, np.zeros_like(x)], -1)
    assert not is_fold_free(fold, kind="flow")
    assert (jacobian_determinant(fold, kind="flow") < 0).any()
    assert is_fold_free(gentle, kind="flow")
    assert is_fold_free(fold, kind="flow", mask=x < 20)
    # a one-pixel fold (two columns swapped) that central differences miss
    m = identity_map((h, w))
    m[:, [30, 31]] = m[:, [31, 30]]
    assert (jacobian_determinant(m, scheme="central") > 0).all()
    assert not is_fold_free(m)


def test_errors():
    img = np.zeros((5, 5), np.uint8)
    with pytest.raises(ShapeError, match="backward_map"):
        warp(img, np.zeros((5, 5, 3), np.float32))
    with pytest.raises(ShapeError, match="image"):
        warp(np.zeros(5), identity_map(5))
    with pytest.raises(UnknownNameError):
        warp(img, identity_map(5), interpolation="lanczos9")
    with pytest.raises(UnknownNameError):
        warp(img, identity_map(5), border="wrap")
    with pytest.raises(ShapeError):
        compose_maps(np.zeros((4, 4)), identity_map(4))
    with pytest.raises(ShapeError):
        jacobian_determinant(np.zeros((1, 4, 2)))
    with pytest.raises(ShapeError, match="mask"):
        is_fold_free(identity_map(4), mask=np.ones((3, 3), bool))
