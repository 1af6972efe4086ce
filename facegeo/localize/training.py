"""Training sets and the default model of the sparse shape registration.

- :func:`rendered_training_set`: corpus faces rendered (shaded) across poses on textured
  backgrounds, with the renderer's ground-truth landmarks;
- :func:`train_landmark_model`: point distribution model (rendered shapes across poses plus any
  real annotations) + appearance model + box calibration;
- :func:`default_model`: the model trained from the committed corpus alone (reproducible from a
  clone), cached as ``.npz`` in :func:`facegeo.paths.cache_dir` (``$FACEGEO_CACHE``, else ``~/.cache/facegeo``).

A model for real faces (shape model also on Surrey Face Model people and tracked real faces,
appearance on real video frames) is built by ``benchmarks/eval_occlusion.py --model real`` and kept
beside the benchmarks (``benchmarks/data/landmark_model_real.npz``), not in the package: the SFM and
dlib's training data carry non-commercial terms.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..landmarks.definition import N_LANDMARKS
from .pdm import eye_centres, rendered_shapes, train_pdm
from .register import LandmarkModel, load_landmark_model, save_landmark_model, train_appearance

__all__ = ["rendered_training_set", "train_landmark_model", "default_model", "small_model", "DEFAULT_MODEL_VERSION",
           "noise_background"]

DEFAULT_MODEL_VERSION = 4


def noise_background(shape, rng) -> np.ndarray:
    """``(H, W, 3)`` uint8 clutter: blurred colour noise at two scales over a colour gradient."""
    import cv2

    h, w = shape
    out = np.zeros((h, w, 3), np.float32)
    for sigma, amp in ((rng.uniform(2, 6), 60.0), (rng.uniform(12, 30), 90.0)):
        n = cv2.GaussianBlur(rng.standard_normal((h, w, 3)).astype(np.float32), (0, 0), sigma)
        out += amp * n / (n.std() + 1e-6)
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    ramp = rng.uniform(40, 200, 3)[None, None] + rng.uniform(-60, 60, 3)[None, None] * (xx + yy)[..., None]
    return np.clip(out + ramp, 0, 255).astype(np.uint8)


def rendered_training_set(corpus, n_images: int = 256, *, size: int = 320, max_yaw: float = 35.0,
                          max_pitch: float = 12.0, roll: float = 10.0, seed: int = 0, identities=None):
    """``(images, shapes)``: ``n_images`` shaded renders of random corpus faces, expressions and poses.

    Returns
    -------
    images : list of (size, size, 3) uint8 RGB
        Background replaced by :func:`noise_background`.
    shapes : (n_images, 68, 2) float64
        Ground-truth landmarks, px.
    """
    from ..camera import framing_camera
    from ..render import render_face

    rng = np.random.default_rng(seed)
    ids = list(corpus.identities if identities is None else identities)
    images, shapes = [], []
    for _ in range(int(n_images)):
        ident = ids[int(rng.integers(len(ids)))]
        expr = corpus.expressions[int(rng.integers(len(corpus.expressions)))]
        v = corpus.vertices(ident, expr)
        yaw, pitch, rl = np.radians(rng.uniform(-1, 1, 3) * [max_yaw, max_pitch, roll])
        cam = framing_camera(v, size, yaw=yaw, pitch=pitch, roll=rl, fill=float(rng.uniform(0.6, 0.85)))
        r = render_face(v, corpus.faces, corpus.colors(ident, expr), cam, size, landmarks=corpus.landmarks)
        img = noise_background((size, size), rng)
        img[r.mask] = r.image[r.mask]
        images.append(img)
        shapes.append(r.landmarks)
    return images, np.asarray(shapes)


def _box_calibration(pdm, shapes) -> tuple[float, np.ndarray]:
    """Mean eye distance / box width and (mean-shape centre - box centre) / width of the
    landmarks' own bounding boxes (the box convention of :func:`~facegeo.localize.register.box_similarity`)."""
    scale, off = [], []
    for s in shapes:
        lo, hi = s.min(0), s.max(0)
        w = hi[0] - lo[0]
        e = eye_centres(s)
        scale.append(np.linalg.norm(e[1] - e[0]) / w)
        off.append((s.mean(0) - (lo + hi) / 2) / w)
    return float(np.mean(scale)), np.mean(off, axis=0)


def train_landmark_model(images, shapes, *, pdm_shapes=None, components: int = 12, variance: float = 0.995,
                         max_components: int = 30, seed: int = 0) -> LandmarkModel:
    """Train the PDM on ``pdm_shapes`` (default: ``shapes``) and the appearance on ``images``/``shapes``.

    Parameters
    ----------
    images : sequence of uint8 images
    shapes : (s, 68, 2) float px, their true landmarks
    pdm_shapes : (t, 68, 2) float px, optional
        Shapes for the point distribution model (for example :func:`~facegeo.localize.pdm.rendered_shapes`
        plus real annotations).
    components : int
        Principal directions of each landmark's appearance model.
    variance, max_components
        The PDM's (:func:`~facegeo.localize.pdm.train_pdm`).
    """
    shapes = np.asarray(shapes, float).reshape(-1, N_LANDMARKS, 2)
    pdm = train_pdm(shapes if pdm_shapes is None else np.concatenate([pdm_shapes, shapes]), variance=variance,
                    max_components=max_components)
    app = train_appearance(images, shapes, pdm, components=components, seed=seed)
    scale, off = _box_calibration(pdm, shapes)
    return LandmarkModel(pdm, app, scale, off)


def _cache_dir() -> Path:
    from ..paths import cache_dir

    return cache_dir()


def default_model(*, rebuild: bool = False, progress=None) -> LandmarkModel:
    """The corpus-trained landmark model (built once, ~1-2 min, then read from the cache).

    Trained on :func:`rendered_training_set` (192 renders of the committed corpus) with the PDM
    over :func:`~facegeo.localize.pdm.rendered_shapes` (every identity and expression, 1 pose).
    """
    path = _cache_dir() / f"landmark_model_v{DEFAULT_MODEL_VERSION}.npz"
    if path.is_file() and not rebuild:
        return load_landmark_model(path)
    from ..corpus import Corpus

    if progress:
        progress(f"training the landmark model once (cached at {path}) ...")
    corpus = Corpus.load()
    images, shapes = rendered_training_set(corpus, 192, seed=0)
    pdm_shapes = rendered_shapes(corpus, poses=1, seed=1)
    model = train_landmark_model(images, shapes, pdm_shapes=pdm_shapes)
    save_landmark_model(path, model)
    return model


def small_model(n_images: int = 12, *, size: int = 256, seed: int = 0) -> LandmarkModel:
    """A quickly trained model (a few seconds): ``n_images`` corpus renders, PDM on their shapes plus
    one pose of 16 corpus identities. For tests and examples, not for accuracy."""
    from ..corpus import Corpus

    corpus = Corpus.load()
    images, shapes = rendered_training_set(corpus, n_images, size=size, seed=seed)
    pdm_shapes = rendered_shapes(corpus, poses=1, size=size, seed=seed + 1, identities=corpus.identities[:16],
                                 expressions=corpus.expressions[:2])
    return train_landmark_model(images, shapes, pdm_shapes=pdm_shapes, seed=seed)
