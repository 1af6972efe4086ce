"""The crop takes no background (issue 14, item 1): rendered ground truth, contrasting background.

Target: a corpus-model identity (seed no model was built from), neutral, frontal; reference: the
same identity laughing ("surprise": open mouth) turned 25 degrees either way. Both are rendered
on a saturated blue background that no face pixel resembles, with landmarks from the renderer
plus 1 px Gaussian noise, so the fitted silhouette does not match the rendered one exactly. In
every compositing mode, no crop pixel may take background: the aligned reference there must not
be the background colour, and the crop must lie on the target's face. Nor may a result pixel
inside the target's face be black (all channels <= 8) where the truth (the reference's
expression in the target's pose) is not dark (largest channel >= 64): holes of the aligned
reference are filled. (The pupils and the mouth interior are dark in the truth, and Poisson
blending may shift a dark red mouth interior to black.)
"""

from __future__ import annotations

import numpy as np
import pytest

SIZE = 256
BACKGROUND = (20, 60, 255)


@pytest.fixture(scope="module")
def corpus():
    from facegeo.corpus import Corpus

    c = Corpus.load()
    return c, c.expression_models()


def _render(c, ident, expr, yaw_deg):
    from facegeo.camera import WeakPerspective
    from facegeo.render import render_face
    from facegeo.synth import face_mesh

    v, col = face_mesh(ident, expr)
    cam = WeakPerspective(1.2, np.radians(yaw_deg), 0.0, 0.0, (SIZE - 1) / 2, SIZE / 2 + 5)
    return render_face(v, c.faces, col, cam, SIZE, shading="shaded", landmarks=c.landmarks, background=BACKGROUND)


def _background_like(image) -> np.ndarray:
    """``(H, W)`` bool: pixels within 60 (RGB distance) of the background colour."""
    return np.linalg.norm(image.astype(float) - np.asarray(BACKGROUND, float), axis=-1) < 60


@pytest.mark.slow
@pytest.mark.gl
@pytest.mark.parametrize("yaw", [25.0, -25.0])
def test_crop_takes_no_background(corpus, yaw):
    import cv2

    from facegeo.apps.transfer import transfer
    from facegeo.synth import sample_identity

    c, models = corpus
    ident = sample_identity(6100, 0)
    tgt, ref = _render(c, ident, "neutral", 0.0), _render(c, ident, "surprise", yaw)
    truth_dark = _render(c, ident, "surprise", 0.0).image.max(-1) < 64
    rng = np.random.default_rng(14)
    lt = tgt.landmarks + rng.normal(0, 1.0, (68, 2))
    lr = ref.landmarks + rng.normal(0, 1.0, (68, 2))
    target_face = cv2.erode(tgt.mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    fit = None
    for mode in ("full", "component", "2d"):
        res = transfer(tgt.image, ref.image, lt, lr, models, c.faces, c.landmarks, part="mouth", mode=mode,
                       fit=fit, intermediates=False)
        fit = res.fit if res.fit is not None else fit
        crop = res.crop
        assert crop.sum() > 300, (mode, int(crop.sum()))
        taken = int((crop & _background_like(res.warped_reference)).sum())
        assert taken == 0, f"mode {mode}: {taken} crop pixels take the reference's background"
        off_face = int((crop & ~tgt.mask).sum())
        assert off_face == 0, f"mode {mode}: {off_face} crop pixels lie on the target's background"
        black = int(((res.result <= 8).all(-1) & target_face & ~truth_dark).sum())
        assert black == 0, f"mode {mode}: {black} black pixels in the face"
