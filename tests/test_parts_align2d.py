import numpy as np
import pytest

from facegeo.errors import InputError, UnknownNameError
from facegeo.imageops.align2d import align_2d, similarity_from_landmarks
from facegeo.landmarks.parts import click_mask, part_mask


def _landmarks():
    """A crude frontal 68-point layout in a 200x200 image (eyes at y=80, mouth at y=140)."""
    lm = np.zeros((68, 2))
    lm[:17] = np.c_[np.linspace(40, 160, 17), 100 + 60 * np.sin(np.linspace(0, np.pi, 17))]
    lm[17:27] = np.c_[np.r_[np.linspace(55, 90, 5), np.linspace(110, 145, 5)], np.full(10, 62)]
    lm[27:36] = np.c_[np.full(9, 100), np.linspace(80, 120, 9)]
    t = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    lm[36:42] = np.c_[75 - 12 * np.cos(t), 80 + 5 * np.sin(t)]
    lm[42:48] = np.c_[125 - 12 * np.cos(t), 80 + 5 * np.sin(t)]
    t = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    lm[48:60] = np.c_[100 - 25 * np.cos(t), 140 + 10 * np.sin(t)]
    lm[60:68] = np.c_[100 - 18 * np.cos(t[::3].repeat(2)[:8]), np.full(8, 140.0)]
    return lm


def test_part_masks_cover_their_landmarks_only():
    lm = _landmarks()
    mouth = part_mask(lm, "mouth", 200)
    assert mouth[140, 100] and not mouth[80, 75]
    eyes = part_mask(lm, "eyes", 200)
    assert eyes[80, 75] and eyes[80, 125] and not eyes[140, 100]
    left = part_mask(lm, "left_eye", 200)
    assert left[80, 125] and not left[80, 75]
    assert part_mask(lm, "brows", 200)[62, 70]
    with pytest.raises(UnknownNameError, match="nose"):
        part_mask(lm, "nose", 200)
    with pytest.raises(InputError, match="outside"):
        part_mask(lm + 1000, "mouth", 200)
    assert click_mask((10, 20), 50)[20, 10]
    with pytest.raises(InputError, match="outside"):
        click_mask((60, 20), 50)


def test_similarity_recovers_known_transform():
    lm = _landmarks()
    a = 0.3
    m = np.array([[1.2 * np.cos(a), -1.2 * np.sin(a), 5.0], [1.2 * np.sin(a), 1.2 * np.cos(a), -7.0]])
    dst = lm @ m[:, :2].T + m[:, 2]
    np.testing.assert_allclose(similarity_from_landmarks(lm, dst), m, atol=1e-9)


def test_align_2d_with_ecc_refines_a_perturbed_start():
    import cv2

    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (200, 200, 3)).astype(np.uint8), (0, 0), 3)
    true = np.array([[1.0, 0.0, 4.0], [0.0, 1.0, -3.0]])
    target = cv2.warpAffine(img, true, (200, 200), borderMode=cv2.BORDER_REFLECT)
    lm = _landmarks()
    noisy = lm @ true[:, :2].T + true[:, 2] + rng.normal(0, 1.5, lm.shape)
    mask = np.zeros((200, 200), bool)
    mask[30:170, 30:170] = True
    _, warp0 = align_2d(img, target, lm, noisy, refine=False)
    warped, warp = align_2d(img, target, lm, noisy, mask=mask)
    assert np.abs(warp - true).max() < 0.5 * np.abs(warp0 - true).max() + 1e-3
    assert np.abs(warp[:, 2] - true[:, 2]).max() < 0.2
    assert np.abs(warped[40:160, 40:160].astype(int) - target[40:160, 40:160]).mean() < 2
