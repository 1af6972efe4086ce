"""Synthetic occluders placed relative to the true landmarks, as in the thesis's Sec. 2.2.3.

Three masks like the thesis's (Fig. 2.4), each built in a face frame (origin between the eye
centres, x along the eye line, unit = the eye-centre distance ``d``) so that they sit at the same
place on every face and the ground truth of the covered points stays known:

- ``"hat"``: everything above a line between the lowest eyebrow point and the highest upper-lid
  point, wider than the face: covers the brows (17-26), leaves the eyes;
- ``"hand"``: a palm (ellipse) over the mouth and the nose tip (30-35, 48-67) with four fingers
  reaching across a cheek;
- ``"scarf"``: everything below a line just above the mouth, wider than the jaw: covers the mouth
  and the chin.

Plus ``"texture"``: a rectangle or an ellipse cut from another image (``sources``), 0.7-1.5 ``d``
wide, centred on a random landmark.

:func:`occlude` returns the occluded image, the pixel mask and the per-point mask (a point is
occluded when its nearest pixel is covered).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, UnknownNameError
from ..validate import check_array
from ..landmarks.definition import N_LANDMARKS
from .pdm import eye_centres

__all__ = ["MASKS", "occluder_mask", "occlude", "points_inside"]

MASKS = ("hat", "hand", "scarf", "texture")


def _frame(landmarks):
    e = eye_centres(landmarks)
    o = e.mean(0)
    d = float(np.linalg.norm(e[1] - e[0]))
    if d < 1e-6:
        raise InputError("landmarks: the eye centres coincide")
    ux = (e[1] - e[0]) / d
    uy = np.array([-ux[1], ux[0]])  # image y down: perpendicular pointing down the face
    return o, d, ux, uy


def _to_face(points, frame):
    o, d, ux, uy = frame
    q = (np.asarray(points, float) - o) / d
    return np.stack([q @ ux, q @ uy], -1)


def _to_image(points, frame):
    o, d, ux, uy = frame
    q = np.asarray(points, float)
    return o + d * (q[..., :1] * ux + q[..., 1:2] * uy)


def _fill(mask_shape, polys, ellipses):
    import cv2

    m = np.zeros(mask_shape, np.uint8)
    for poly in polys:
        cv2.fillPoly(m, [np.round(poly * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    for centre, axes, angle in ellipses:
        cv2.ellipse(m, (int(round(centre[0] * 16)), int(round(centre[1] * 16))),
                    (max(int(round(axes[0] * 16)), 1), max(int(round(axes[1] * 16)), 1)), float(angle), 0, 360, 1,
                    -1, cv2.LINE_8, 4)
    return m.astype(bool)


def occluder_mask(kind: str, landmarks, image_shape, rng=None, *, parts: bool = False):
    """``(H, W)`` bool pixel mask of occluder ``kind`` ("hat", "hand", "scarf") for true ``landmarks (68, 2)``.

    ``rng`` (a numpy Generator) varies the hand's side; the hat and the scarf are fixed by the
    landmarks. With ``parts``, return ``(mask, [part masks])`` (the hand's palm and fingers).
    """
    lm = check_array("landmarks", landmarks, (N_LANDMARKS, 2))
    h, w = int(image_shape[0]), int(image_shape[1])
    fr = _frame(lm)
    f = _to_face(lm, fr)
    far = 50.0  # face units: far beyond any image
    if kind == "hat":
        low_brow = f[17:27, 1].max()
        high_lid = f[[37, 38, 43, 44], 1].min()
        y = low_brow + 0.45 * (high_lid - low_brow)
        x0, x1 = f[:, 0].min() - 0.6, f[:, 0].max() + 0.6
        poly = _to_image(np.array([[x0, y], [x1, y], [x1 + 0.3, -far], [x0 - 0.3, -far]]), fr)
        m = _fill((h, w), [poly], [])
        return (m, [m]) if parts else m
    if kind == "scarf":
        top_mouth = f[48:68, 1].min()
        nose_bottom = f[33, 1]
        y = top_mouth - 0.35 * max(top_mouth - nose_bottom, 0.05)
        x0, x1 = f[:17, 0].min() - 0.5, f[:17, 0].max() + 0.5
        poly = _to_image(np.array([[x0, y], [x1, y + 0.1], [x1 + 0.5, far], [x0 - 0.5, far]]), fr)
        m = _fill((h, w), [poly], [])
        return (m, [m]) if parts else m
    if kind == "hand":
        rng = rng if rng is not None else np.random.default_rng(0)
        side = 1.0 if rng.random() < 0.5 else -1.0
        top, bottom = f[30, 1] - 0.08, f[48:68, 1].max() + 0.12
        cx = 0.5 * (f[48, 0] + f[54, 0])
        half_w = 0.62 * max(f[54, 0] - f[48, 0], f[35, 0] - f[31, 0]) + 0.12
        cy = 0.5 * (top + bottom)
        centre = _to_image(np.array([cx, cy]), fr)
        angle = float(np.degrees(np.arctan2(fr[2][1], fr[2][0])))
        ellipses = [(centre, (half_w * fr[1], 0.5 * (bottom - top) * fr[1] * 1.1), angle)]
        polys = []
        fw = (bottom - top) / 4.0
        for k in range(4):  # fingers across one cheek
            y0 = top + k * fw
            x_in = cx + side * 0.2 * half_w
            x_out = cx + side * (half_w + 0.55 - 0.08 * abs(k - 1.5))
            polys.append(_to_image(np.array([[x_in, y0 + 0.1 * fw], [x_out, y0 + 0.15 * fw],
                                             [x_out, y0 + 0.85 * fw], [x_in, y0 + 0.9 * fw]]), fr))
        pieces = [_fill((h, w), [], ellipses)] + [_fill((h, w), [q], []) for q in polys]
        m = np.logical_or.reduce(pieces)
        return (m, pieces) if parts else m
    raise UnknownNameError(f"occluder: unknown kind {kind!r}; known: {', '.join(MASKS)}")


def points_inside(mask: np.ndarray, points) -> np.ndarray:
    """``(k,)`` bool: points ``(k, 2)`` px whose nearest pixel is in ``mask``; outside the image: False."""
    p = np.rint(check_array("points", points, (None, 2))).astype(np.int64)
    h, w = mask.shape
    ok = (p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)
    out = np.zeros(len(p), bool)
    out[ok] = mask[p[ok, 1], p[ok, 0]]
    return out


def _fabric(shape, rng, base):
    """Noisy, striped cloth of colour ``base`` (3,) uint8 over ``shape`` (H, W)."""
    import cv2

    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    a = rng.uniform(0, np.pi)
    period = rng.uniform(6, 18)
    stripes = 0.5 + 0.5 * np.sin((xx * np.cos(a) + yy * np.sin(a)) * 2 * np.pi / period)
    noise = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 1.5)
    tone = 0.75 + 0.25 * stripes + 0.15 * noise
    return np.clip(np.asarray(base, np.float32)[None, None] * tone[..., None], 0, 255).astype(np.uint8)


def _skin(image, reference, hand, parts, rng):
    """Hand-coloured fill: the face's mean colour (over ``reference``), shifted, shaded by the
    distance to the edge of each part of the ``hand`` (palm, fingers), with skin noise."""
    import cv2

    h, w = hand.shape
    ref = image[reference].reshape(-1, image.shape[2]).mean(0) if reference.any() else np.full(3, 180.0)
    base = np.clip(ref * rng.uniform(0.85, 1.15, 3), 30, 255)
    noise = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 1.2)
    dist = np.zeros((h, w), np.float32)
    for part in parts:  # each finger rounded on its own: creases between them
        dist = np.maximum(dist, cv2.distanceTransform(part.astype(np.uint8), cv2.DIST_L2, 3))
    shade = 0.55 + 0.45 * np.clip(dist / 5.0, 0, 1) ** 0.5 + 0.06 * noise
    return np.clip(base[None, None] * shade[..., None], 0, 255).astype(np.uint8)


def _texture_occluder(image_shape, landmarks, sources, rng):
    fr = _frame(landmarks)
    d = fr[1]
    h, w = int(image_shape[0]), int(image_shape[1])
    src = sources[int(rng.integers(len(sources)))]
    size = rng.uniform(0.7, 1.5, 2) * d
    sw, sh = int(max(4, min(size[0], src.shape[1] - 1))), int(max(4, min(size[1], src.shape[0] - 1)))
    x0, y0 = int(rng.integers(0, src.shape[1] - sw + 1)), int(rng.integers(0, src.shape[0] - sh + 1))
    patch = src[y0:y0 + sh, x0:x0 + sw]
    if patch.ndim == 2:
        patch = np.repeat(patch[..., None], 3, axis=2)
    centre = landmarks[int(rng.integers(N_LANDMARKS))] + rng.normal(0, 0.1 * d, 2)
    tx, ty = int(round(centre[0] - sw / 2)), int(round(centre[1] - sh / 2))
    canvas = np.zeros((h, w, 3), np.uint8)
    shape_mask = np.ones((sh, sw), bool)
    if rng.random() < 0.5:  # an ellipse cut from the patch
        yy, xx = np.mgrid[0:sh, 0:sw]
        shape_mask = ((xx - (sw - 1) / 2) / (sw / 2)) ** 2 + ((yy - (sh - 1) / 2) / (sh / 2)) ** 2 <= 1
    mask = np.zeros((h, w), bool)
    ys, xs = slice(max(ty, 0), min(ty + sh, h)), slice(max(tx, 0), min(tx + sw, w))
    py, px = slice(ys.start - ty, ys.stop - ty), slice(xs.start - tx, xs.stop - tx)
    if ys.stop > ys.start and xs.stop > xs.start:
        canvas[ys, xs] = patch[py, px]
        mask[ys, xs] = shape_mask[py, px]
    return mask, canvas


def occlude(image, landmarks, kind: str, *, seed: int = 0, sources=None):
    """Paste occluder ``kind`` (:data:`MASKS`) on ``image`` at the place its true ``landmarks`` give.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB (or (H, W) grey)
    landmarks : (68, 2) float px
        The true landmarks (they fix the occluder's place).
    kind : "hat" | "hand" | "scarf" | "texture"
    seed : int
        Texture, colour and (hand, texture) placement.
    sources : sequence of uint8 images, optional
        Where ``"texture"`` occluders are cut from (required for it).

    Returns
    -------
    occluded : uint8 array like ``image``
    pixels : (H, W) bool
        Covered pixels.
    points : (68,) bool
        Occluded landmarks (nearest pixel covered).
    """
    from ..imageio import load_image

    img = load_image(image)
    lm = check_array("landmarks", landmarks, (N_LANDMARKS, 2))
    rng = np.random.default_rng([int(seed), MASKS.index(kind) if kind in MASKS else 99])
    colour = img if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2)
    if kind == "texture":
        if not sources:
            raise InputError("occlude: a 'texture' occluder needs source images to cut it from")
        pixels, fill = _texture_occluder(img.shape, lm, [load_image(s) for s in sources], rng)
    else:
        pixels, pieces = occluder_mask(kind, lm, img.shape, rng, parts=True)
        fill = _skin(colour, ~pixels & _face_region(lm, img.shape), pixels, pieces, rng) if kind == "hand" else \
            _fabric(img.shape[:2], rng, rng.integers(20, 235, 3))
    out = colour.copy()
    out[pixels] = fill[pixels]
    if img.ndim == 2:
        import cv2

        out = cv2.cvtColor(out, cv2.COLOR_RGB2GRAY)
    return out, pixels, points_inside(pixels, lm)


def _face_region(landmarks, shape):
    import cv2

    hull = cv2.convexHull(np.round(landmarks).astype(np.int32))
    m = np.zeros(shape[:2], np.uint8)
    cv2.fillConvexPoly(m, hull, 1)
    return m.astype(bool)
