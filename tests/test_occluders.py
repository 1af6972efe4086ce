"""Occluders placed relative to the true landmarks: which points they cover."""

import numpy as np
import pytest

from facegeo.errors import InputError, UnknownNameError
from facegeo.localize.occluders import MASKS, occlude, occluder_mask, points_inside


@pytest.fixture(scope="module")
def face():
    from facegeo.corpus import Corpus
    from facegeo.localize.training import rendered_training_set

    images, shapes = rendered_training_set(Corpus.load(), 1, size=256, seed=5, max_yaw=10)
    return images[0], shapes[0]


BROWS, EYES, NOSE_TIP, MOUTH = range(17, 27), range(36, 48), range(31, 36), range(48, 68)


def test_hat_covers_the_brows_not_the_eyes(face):
    img, lm = face
    out, pixels, pts = occlude(img, lm, "hat")
    assert pts[list(BROWS)].all() and not pts[list(EYES)].any() and not pts[list(MOUTH)].any()
    assert np.array_equal(pts, points_inside(pixels, lm))
    assert np.any(out[pixels] != img[pixels])


def test_hand_covers_mouth_and_nose_tip(face):
    img, lm = face
    _, _, pts = occlude(img, lm, "hand", seed=3)
    assert pts[list(MOUTH)].all() and pts[list(NOSE_TIP)].sum() >= 3 and not pts[list(EYES)].any()


def test_scarf_covers_mouth_and_chin(face):
    img, lm = face
    _, _, pts = occlude(img, lm, "scarf")
    assert pts[list(MOUTH)].all() and pts[8] and not pts[list(EYES)].any() and not pts[list(BROWS)].any()


def test_texture_needs_sources_and_is_seeded(face):
    img, lm = face
    with pytest.raises(InputError):
        occlude(img, lm, "texture")
    src = [np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)]
    a = occlude(img, lm, "texture", seed=4, sources=src)
    b = occlude(img, lm, "texture", seed=4, sources=src)
    assert np.array_equal(a[0], b[0]) and a[2].any()
    c = occlude(img, lm, "texture", seed=5, sources=src)
    assert not np.array_equal(a[1], c[1])


def test_unknown_kind_and_grey_images(face):
    img, lm = face
    with pytest.raises(UnknownNameError):
        occluder_mask("helmet", lm, img.shape)
    grey = img[..., 0].copy()
    out, _, pts = occlude(grey, lm, "hat")
    assert out.shape == grey.shape and pts.any()
    assert set(MASKS) == {"hat", "hand", "scarf", "texture"}
