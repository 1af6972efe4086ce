"""The 2D morph baselines (facegeo.imageops.morph2d): endpoints, shapes, motion, bad input."""

import numpy as np
import pytest

from facegeo.errors import InputError, ShapeError
from facegeo.imageops import morph2d
from facegeo.imageops.morph2d import BASELINES, crossfade_morph, flow_morph, mesh_morph

SIZE = 128
SHIFT = (6, -10)   # (dx, dy) px of image b against image a; the middle frame is half of it


def _texture(seed=0, size=SIZE + 40):
    import cv2

    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 256, (size, size, 3)).astype(np.uint8)
    return cv2.GaussianBlur(noise, (0, 0), 2.0)


def _crop(base, dx, dy):
    """The SIZE x SIZE window of ``base`` whose content appears moved by (dx, dy)."""
    return base[20 - dy:20 - dy + SIZE, 20 - dx:20 - dx + SIZE].copy()


@pytest.fixture(scope="module")
def pair():
    base = _texture()
    rng = np.random.default_rng(1)
    la = rng.uniform(0.3 * SIZE, 0.7 * SIZE, (68, 2))
    return base, _crop(base, 0, 0), _crop(base, *SHIFT), la, la + SHIFT


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_endpoints_shapes_dtype(pair, name):
    _, a, b, la, lb = pair
    times = np.linspace(0.0, 1.0, 5)
    frames = BASELINES[name](a, b, la, lb, times)
    assert frames.shape == (5, SIZE, SIZE, 3) and frames.dtype == np.uint8
    assert np.array_equal(frames[0], a) and np.array_equal(frames[-1], b)
    # the in-between frames differ from both ends (something happens)
    assert not np.array_equal(frames[2], a) and not np.array_equal(frames[2], b)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_translation_morphs_to_the_midpoint(pair, name):
    base, a, b, la, lb = pair
    mid = BASELINES[name](a, b, la, lb, [0.5])[0].astype(float)
    truth = _crop(base, SHIFT[0] // 2, SHIFT[1] // 2).astype(float)
    # inside the landmarks' box every baseline moves the content by exactly half the shift
    box = (slice(int(0.4 * SIZE), int(0.6 * SIZE)),) * 2
    assert np.abs(mid[box] - truth[box]).mean() < 0.5
    # while a plain average of the two ends (no motion) is far off
    blur = 0.5 * (a.astype(float) + b)
    assert np.abs(blur[box] - truth[box]).mean() > 5.0


def test_flow_morph_without_landmarks_finds_the_translation(pair):
    base, a, b, _, _ = pair
    mid = flow_morph(a, b, None, None, [0.5])[0].astype(float)
    truth = _crop(base, SHIFT[0] // 2, SHIFT[1] // 2).astype(float)
    inner = (slice(24, SIZE - 24),) * 2
    assert np.abs(mid[inner] - truth[inner]).mean() < 3.0


def test_crossfade_rotates_by_half_the_angle():
    import cv2

    a = _texture(2, SIZE)
    centre = (SIZE / 2 - 0.5, SIZE / 2 - 0.5)
    rot = lambda deg: cv2.getRotationMatrix2D(centre, deg, 1.0)
    b = cv2.warpAffine(a, rot(20.0), (SIZE, SIZE), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    half = np.random.default_rng(3).uniform(-0.2 * SIZE, 0.2 * SIZE, (34, 2))
    la = np.vstack([half, -half]) + centre     # centroid on the rotation centre: no arc to cut short
    lb = la @ rot(20.0)[:, :2].T + rot(20.0)[:, 2]
    m = morph2d.interpolate_similarity(la, lb, 0.5)
    assert np.allclose(m, rot(10.0), atol=1e-9)
    mid = crossfade_morph(a, b, la, lb, [0.5])[0].astype(float)
    truth = cv2.warpAffine(a, rot(10.0), (SIZE, SIZE), flags=cv2.INTER_LINEAR).astype(float)
    box = (slice(40, SIZE - 40),) * 2
    assert np.abs(mid[box] - truth[box]).mean() < 3.0


def test_mesh_maps_interpolated_landmarks_onto_each_image():
    """The piecewise affine map of frame t sends its landmarks (pixel centres) to a's and b's."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(4)
    size = (90, 120)
    pts = np.vstack([np.round(rng.uniform(20, 80, (20, 2))), morph2d.border_points(size)])
    pts2 = pts.copy()
    pts2[:20] += np.round(rng.uniform(-4, 4, (20, 2)))
    tri = Delaunay(pts).simplices
    labels = morph2d._triangle_labels(pts, tri, size)
    assert (labels >= 0).all()            # the border points make the mesh cover the whole frame
    bmap = morph2d._label_map(labels, morph2d._piecewise_affine(pts, pts2, tri))
    xy = pts[:20].astype(int)
    assert np.allclose(bmap[xy[:, 1], xy[:, 0]], pts2[:20], atol=1e-3)


def test_mesh_morph_moves_features_with_their_landmarks():
    """A dot at each landmark of a and b sits at the interpolated landmark in the middle frame."""
    size = 96
    rng = np.random.default_rng(5)
    la = np.array([[30.0, 30.0], [66.0, 30.0], [48.0, 60.0], [30.0, 70.0], [66.0, 70.0]])
    lb = la + rng.integers(-6, 7, la.shape)
    a = np.zeros((size, size, 3), np.uint8)
    b = a.copy()
    for img, pts in ((a, la), (b, lb)):
        for x, y in pts.astype(int):
            img[y - 1:y + 2, x - 1:x + 2] = 255
    mid = mesh_morph(a, b, la, lb, [0.5])[0]
    want = 0.5 * (la + lb)
    for x, y in np.round(want).astype(int):
        assert mid[y, x].mean() > 150      # both dots land on the same place: bright, not a double ghost


def test_bad_input():
    a = np.zeros((32, 32, 3), np.uint8)
    la = np.random.default_rng(0).uniform(5, 25, (68, 2))
    for f in BASELINES.values():
        with pytest.raises(InputError, match="differ in size"):
            f(a, np.zeros((32, 40, 3), np.uint8), la, la, [0.5])
        with pytest.raises(InputError, match="times"):
            f(a, a, la, la, [0.5, 1.5])
        with pytest.raises(InputError, match="times"):
            f(a, a, la, la, [])
        with pytest.raises(ShapeError):
            f(a[..., 0], a, la, la, [0.5])
        with pytest.raises(ShapeError):
            f(a, a, la, la[:60], [0.5])
    for f in (crossfade_morph, mesh_morph):
        with pytest.raises(InputError, match="landmarks"):
            f(a, a, None, None, [0.5])
    with pytest.raises(InputError, match="both images"):
        flow_morph(a, a, la, None, [0.5])
