"""``alignment_map`` mends tears: no jump above ``tear`` between valid pixels, the valid mask kept.

A sheet lies in front of a larger one in the destination view and 24 px to the right in the
source view, where both are seen whole: every destination pixel is valid, and across the front
sheet's outline the map jumps by 24 px (warping a photo by it draws that outline as a pixel
staircase). With ``tear`` the jump is spread over a band; far from the outline the map is the
exact one.
"""

import numpy as np

from facegeo.flow.expression import alignment_map
from facegeo.flow.extend import TEAR, max_jump
from test_flow import grid_mesh

SIZE = 96


def test_alignment_map_mends_the_jump_at_an_occluding_outline():
    (back, fb), (front, ff) = grid_mesh(9, (4.0, 4.0), 11.0, depth=20.0), grid_mesh(4, (30.0, 30.0), 8.0, depth=5.0)
    dst, faces = np.r_[back, front], np.r_[fb, ff + len(back)]
    # in the source the front sheet moves off the part of the back sheet it hides
    src = dst + (np.arange(len(dst)) >= len(back))[:, None] * np.array([40.0, -20.0, 0.0])
    raw, valid = alignment_map(src, dst, faces, SIZE, backend="reference", tear=None)
    mended, valid2 = alignment_map(src, dst, faces, SIZE, backend="reference", tear=TEAR)
    assert np.array_equal(valid, valid2) and valid.sum() > 5000
    assert max_jump(np.where(valid[..., None], raw, 0), valid) > 20
    assert max_jump(np.where(valid[..., None], mended, 0), valid) <= TEAR + 1e-3
    # far from the front sheet's outline the map is the exact one; invalid pixels are untouched
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    far = valid & ((np.abs(xx - 42) > 40) | (np.abs(yy - 42) > 40))
    assert far.sum() > 300
    np.testing.assert_allclose(mended[far], raw[far], atol=1e-4)
    np.testing.assert_array_equal(mended[~valid], raw[~valid])


def test_the_transfer_mends_alignment_tears_for_amplified_mixture_fits_only():
    from types import SimpleNamespace

    from facegeo.apps.transfer import _amplified

    photo = lambda *w: SimpleNamespace(coefficients=np.array(w))
    fit = lambda a, b, pair=("mixture", "mixture"): SimpleNamespace(pair=pair, target=a, reference=b)
    assert not _amplified(fit(photo(0.7, 0.3, 0.0), photo(0.1, 0.9, 0.0)))
    assert _amplified(fit(photo(0.7, 0.3, 0.0), photo(-4.67, 2.53, 3.14)))     # franck 3960's weights
    assert not _amplified(fit(photo(0.7, 0.3), photo(-4.67, 2.53), pair=("smile", "anger")))
