"""Compositing stages: graph-cut crop (Eqs. 3.16-3.17), wavelet detail enhancement, Poisson blending."""

import numpy as np
import pytest

from facegeo.errors import InputError
from facegeo.imageops.blend import poisson_blend
from facegeo.imageops.crop import crop_likelihood, graph_cut_crop
from facegeo.imageops.detail import enhance_details


def _scene(h=120, w=160, seed=0):
    """Smooth target; the reference equals it except for a textured ellipse (the 'mouth')."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([0.5 + 0.2 * np.sin(xx / 40), 0.4 + 0.1 * np.cos(yy / 30), 0.3 + 0 * xx], -1)
    blob = ((xx - 80) / 30.0) ** 2 + ((yy - 60) / 18.0) ** 2 < 1
    ref = base.copy()
    ref[blob] += rng.uniform(-0.1, 0.1, (blob.sum(), 1))  # grey texture, like pores
    return (np.clip(base, 0, 1) * 255).astype(np.uint8), (np.clip(ref, 0, 1) * 255).astype(np.uint8), blob


def test_likelihood_is_eq_3_16():
    _, ref, _ = _scene()
    seeds = np.zeros(ref.shape[:2], bool)
    seeds[60, 80] = True
    c = crop_likelihood(seeds, ref, alpha=1.0, sigma_d=10.0)
    assert np.isclose(c[60, 80], 1.0) and np.isclose(c[60, 90], np.exp(-1.0), atol=2e-3)
    c0 = crop_likelihood(seeds, np.zeros_like(ref), alpha=0.0)
    assert np.allclose(c0, 0.0)  # no gradient, no distance weight


def test_graph_cut_covers_the_differing_region_only():
    tgt, ref, blob = _scene()
    seeds = np.zeros(blob.shape, bool)
    seeds[58:62, 78:82] = True
    region = graph_cut_crop(tgt, ref, seeds)
    covered = (region & blob).sum() / blob.sum()
    spill = (region & ~blob).sum() / blob.sum()
    assert covered > 0.95, covered
    assert spill < 0.6, spill  # the seam runs where images agree, just outside the blob
    assert not region[0].any() and not region[:, 0].any()


def test_user_strokes_and_allowed_region():
    tgt, ref, blob = _scene()
    seeds = np.zeros(blob.shape, bool)
    seeds[60, 80] = True
    add = np.zeros_like(seeds)
    add[100:110, 20:30] = True
    remove = np.zeros_like(seeds)
    remove[50:70, 95:115] = True
    region = graph_cut_crop(tgt, ref, seeds, add=add, remove=remove)
    assert region[add].all() and not region[remove].any()
    allowed = np.zeros_like(seeds)
    allowed[:, :85] = True
    assert not graph_cut_crop(tgt, ref, seeds, allowed=allowed)[:, 85:].any()
    with pytest.raises(InputError, match="no pixel"):
        graph_cut_crop(tgt, ref, np.zeros_like(seeds))
    with pytest.raises(InputError, match="shape"):
        graph_cut_crop(tgt, ref[:-1], seeds)


def test_detail_enhancement_boosts_high_frequencies_only_in_mask():
    _, ref, blob = _scene()
    out = enhance_details(ref, gain=2.0, mask=blob, feather=0)
    lap = lambda im: np.abs(np.diff(im.astype(float), axis=1)).mean(axis=2)
    assert lap(out)[blob[:, 1:]].mean() > 1.5 * lap(ref)[blob[:, 1:]].mean()
    far = np.ones_like(blob)
    far[30:90, 40:120] = False
    assert np.abs(out.astype(int) - ref.astype(int))[far].max() <= 1
    np.testing.assert_allclose(enhance_details(ref, gain=1.0).astype(int), ref.astype(int), atol=2)


def test_poisson_blend_keeps_gradients_and_boundary():
    import cv2

    tgt, ref, blob = _scene()
    shifted = (ref.astype(int) + 40).astype(np.uint8)  # same gradients, brighter (no clipping here)
    assert shifted.max() < 255
    out = poisson_blend(shifted, tgt, blob)
    inner = cv2.erode(blob.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    # gradients of the result inside the region are the source's (up to uint8 rounding)
    g_out = np.diff(out.astype(float), axis=1)[inner[:, :-1]]
    g_src = np.diff(ref.astype(float), axis=1)[inner[:, :-1]]
    assert np.abs(g_out - g_src).mean() < 1.5
    # the brightness offset is gone: values match the target's level, not the source's
    assert abs(out[blob].astype(float).mean() - ref[blob].astype(float).mean()) < 6
    assert (out[~blob] == tgt[~blob]).mean() > 0.97
    edge = np.zeros_like(blob)
    edge[0:30, 0:30] = True  # a mask touching the image border still works
    assert poisson_blend(shifted, tgt, edge).shape == tgt.shape


def test_graph_cut_drops_islands_not_grown_from_the_selection():
    tgt, ref, blob = _scene()
    ref = ref.copy()
    rng = np.random.default_rng(3)
    ref[5:25, 5:25] = rng.integers(0, 255, (20, 20, 3))  # strong texture far from the selection
    seeds = np.zeros(blob.shape, bool)
    seeds[58:62, 78:82] = True
    region = graph_cut_crop(tgt, ref, seeds, alpha=0.2)
    assert region[60, 80] and not region[5:25, 5:25].any()

