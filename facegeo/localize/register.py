"""Sparse shape registration (thesis Sec. 2.2, Algorithms 1-3, Eqs. 2.1-2.24) with occlusion flags.

The energy (Eq. 2.15) ``E = E_b + E_S + E_Se + E_I`` is minimised by alternating

- **Algorithm 2** (landmark search, ``E_I``): around each landmark, image-gradient features are
  compared with that landmark's Gaussian appearance model (Eq. 2.13) at a grid of ``n`` candidate
  points; the landmark moves by ``k_max`` mean-shift steps (Eq. 2.24) over the candidates,
  weighted by the kernel ``G`` (normal, bandwidth ``h``) and by the candidates' appearance
  likelihood ``exp(-d^2 / 2T)``. (The thesis writes the weight as ``f = d^2``; a squared distance as
  a weight would pull a point *away* from the best match, so the likelihood it stands for is used.)
- a similarity ``theta`` (Algorithm 3 step 5) taking the found points ``S_hat'`` to the reference
  frame, ``S_hat = M_theta^-1(S_hat')``;
- **Algorithm 1** (``E_p = E_b + E_S + E_Se``, Eq. 2.16): ``k_max`` rounds of a gradient step on
  the shape coefficients ``b`` with the Lipschitz step ``1/L``, ``L`` the largest eigenvalue of
  ``Lambda^-1 / sigma^2 + I`` (Eq. 2.19; ``sigma`` the residual noise level in reference px, which
  the thesis takes as 1), then a unit gradient step on the sparse misplacement ``S_e``
  (Eq. 2.20: its Hessian is ``I``) followed by soft thresholding at ``lambda W``: the proximal
  step of the L1 term (Eq. 2.11).
- ``S_hat' = M_theta(S_bar + U b)`` (step 8), until it stops moving.

Choices beyond the thesis's text (each a parameter of :class:`RegistrationParams`):

- ``W`` (the diagonal weights of Eq. 2.11) comes from the appearance: a point whose best
  candidate still matches its appearance model poorly (``d^2`` above ``occlusion_ratio`` times the
  training median) or shows almost no gradient (energy below ``min_energy`` times the training
  median) gets ``W = 0``, so nothing holds its misplacement back; the others get 1.
- ``S_e`` is warm-started across outer iterations, and (``masked_start``) ``b^0`` (Algorithm 1 step 1) is the
  projection of the trusted points only (``W = 1`` and not yet flagged): the weighted least-squares
  fit of ``S_hat`` with the prior of ``E_b``, ``(U^T D U + sigma^2 Lambda^-1) b = U^T D (S_hat - S_bar)``.
  The plain projection of all of ``S_hat`` (the thesis's ``b^0``) starts the shape where the occluded
  points pull it, and ``k_max`` Lipschitz steps of size ``1/L`` (``L`` set by the smallest
  eigenvalue) barely move it from there (``benchmarks/eval_occlusion.py --diagnose`` measures how
  much a masked fit gains). The similarity of step 5 likewise leaves out the points the appearance
  distrusts.
- Output: the hidden shape ``S = S_hat + S_e`` (Eq. 2.4) in image coordinates, which is the found
  point where ``S_e = 0`` and the model's point where the point is flagged; per-point flags are
  the non-zero entries of ``S_e``.

Appearance features: the face is warped into the reference frame of the point distribution model
(eye distance :data:`~facegeo.localize.pdm.REFERENCE_IOD`), its grey image blurred and
differentiated (Sobel); the feature of a point is the ``(gx, gy)`` gradient sampled on a
``patch x patch`` grid with spacing ``patch_step``, divided by the frame's mean gradient magnitude.
Each landmark's model is a probabilistic PCA (mean, ``k`` principal directions with their
variances, an isotropic residual variance).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import InputError, ShapeError
from ..fileio import atomic_open
from ..validate import check_array
from ..landmarks.definition import N_LANDMARKS
from .pdm import PointDistributionModel, REFERENCE_IOD, Similarity, fit_similarity

__all__ = ["AppearanceModel", "LandmarkModel", "RegistrationParams", "Registration", "FRAME_SIZE",
           "train_appearance", "register", "box_similarity", "save_landmark_model", "load_landmark_model"]

FRAME_SIZE = 192
"""Side (px) of the square reference frame the face is warped into (the mean shape at its centre)."""

_FORMAT = "facegeo-landmark-model"


# ----------------------------------------------------------------------------------------------
# features


def _frame_matrix(theta: Similarity) -> np.ndarray:
    """``(2, 3)`` map frame pixel -> image pixel (``theta`` maps reference coordinates to the image)."""
    c = (FRAME_SIZE - 1) / 2.0
    m = theta.matrix.copy()
    m[:, 2] -= m[:, :2] @ np.array([c, c])
    return m


def _gradients(image: np.ndarray, theta: Similarity, blur: float) -> np.ndarray:
    """``(F, F, 2)`` float32 ``(gx, gy)`` of the grey face warped into the reference frame, over
    twice their mean absolute value."""
    import cv2

    def grey_of(a):
        return a if a.ndim == 2 else cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)

    m = _frame_matrix(theta)
    s = theta.scale  # image px per frame px
    grey = None
    if s > 1.5:  # shrink the region first so that the warp does not alias
        corners = m @ np.array([[0, 0, 1], [FRAME_SIZE, 0, 1], [0, FRAME_SIZE, 1], [FRAME_SIZE, FRAME_SIZE, 1]]).T
        lo = np.floor(corners.min(1)).astype(int)
        hi = np.ceil(corners.max(1)).astype(int) + 1
        h, w = image.shape[:2]
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], w), min(hi[1], h)
        if x1 - x0 >= 2 and y1 - y0 >= 2:
            crop = grey_of(image[y0:y1, x0:x1])  # only the frame's region is made grey
            f = 1.0 / s
            small = cv2.resize(crop, (max(int(round(crop.shape[1] * f)), 1), max(int(round(crop.shape[0] * f)), 1)),
                               interpolation=cv2.INTER_AREA)
            sx, sy = small.shape[1] / crop.shape[1], small.shape[0] / crop.shape[0]
            # image px -> small px: ((x - x0) * sx + 0.5 sx - 0.5)
            a = np.diag([sx, sy])
            m = np.hstack([a @ m[:, :2], (a @ (m[:, 2] - [x0, y0]) + 0.5 * np.array([sx, sy]) - 0.5)[:, None]])
            grey = small
    if grey is None:
        grey = grey_of(image)
    frame = cv2.warpAffine(grey, m, (FRAME_SIZE, FRAME_SIZE), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    if blur > 0:
        frame = cv2.GaussianBlur(frame, (0, 0), blur)
    g = np.empty((FRAME_SIZE, FRAME_SIZE, 2), np.float32)
    g[..., 0] = cv2.Sobel(frame, cv2.CV_32F, 1, 0, ksize=3)
    g[..., 1] = cv2.Sobel(frame, cv2.CV_32F, 0, 1, ksize=3)
    g *= 1.0 / (float(np.mean(np.abs(g))) * 2.0 + 1e-3)
    return g


def _patch_offsets(patch: int, step: float) -> np.ndarray:
    r = (np.arange(patch) - (patch - 1) / 2.0) * step
    return np.stack(np.meshgrid(r, r), -1).reshape(-1, 2)


_MARGIN = 24  # frame px kept clear of the border by the sampled points (search radius + patch)


def _flat(offsets: np.ndarray) -> np.ndarray:
    q = np.rint(offsets).astype(np.intp)
    return q[..., 1] * FRAME_SIZE + q[..., 0]


def _features(grads: np.ndarray, points: np.ndarray, offsets: np.ndarray, grid=None) -> np.ndarray:
    """Features at frame ``points (k, 2)`` (nearest pixels, clamped ``_MARGIN`` from the border).

    ``grads`` is ``(F, F, 2)`` float32; without ``grid`` the result is ``(k, 2 * len(offsets))``,
    with ``grid (n, 2)`` candidate offsets it is ``(k, n, 2 * len(offsets))``.
    """
    base = np.clip(np.rint(points).astype(np.intp), _MARGIN, FRAME_SIZE - 1 - _MARGIN)
    idx = base[:, 1] * FRAME_SIZE + base[:, 0]
    flat = grads.reshape(-1).view(np.complex64)  # one 8-byte (gx, gy) item per pixel: a fast take
    if grid is None:
        full = idx[:, None] + _flat(offsets)[None]
    else:
        full = idx[:, None, None] + _flat(grid)[None, :, None] + _flat(offsets)[None, None, :]
    out = np.take(flat, full).view(np.float32)
    return out.reshape(*full.shape[:-1], -1)


def _to_frame(points, theta: Similarity) -> np.ndarray:
    c = (FRAME_SIZE - 1) / 2.0
    return theta.inverse().apply(points) + c


def _from_frame(points, theta: Similarity) -> np.ndarray:
    c = (FRAME_SIZE - 1) / 2.0
    return theta.apply(np.asarray(points) - c)


# ----------------------------------------------------------------------------------------------
# models


@dataclass(frozen=True)
class AppearanceModel:
    """Per-landmark probabilistic PCA of gradient features (module docstring).

    Attributes
    ----------
    mean : (68, D) float32
    basis : (68, D, k) float32
        Orthonormal principal directions of each landmark's features.
    variances : (68, k) float32
    residual : (68,) float32
        Isotropic variance of the rest.
    median_d2 : (68,) float32
        Median squared Mahalanobis distance at the true positions in training.
    median_energy : (68,) float32
        Median squared feature norm (gradient energy) at the true positions in training.
    patch : int, patch_step : float, blur : float
        The feature geometry (frame px).
    """

    mean: np.ndarray
    basis: np.ndarray
    variances: np.ndarray
    residual: np.ndarray
    median_d2: np.ndarray
    median_energy: np.ndarray
    patch: int = 5
    patch_step: float = 2.0
    blur: float = 1.0

    @property
    def offsets(self) -> np.ndarray:
        return _patch_offsets(self.patch, self.patch_step)

    def distances(self, features: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distances ``d^2``: features ``(68, n, D)`` -> ``(68, n)``."""
        x = features - self.mean[:, None, :]
        proj = np.matmul(x, self.basis)  # (68, n, k)
        p2 = proj * proj
        rest = np.maximum(np.sum(x * x, axis=2) - p2.sum(2), 0.0)
        return np.matmul(p2, (1.0 / self.variances)[:, :, None])[..., 0] + rest / self.residual[:, None]


@dataclass(frozen=True)
class LandmarkModel:
    """Everything registration needs: the shape model, the appearance model, the box calibration.

    ``box_scale`` and ``box_offset`` place the mean shape in a face box ``(x, y, w, h)``: eye
    distance ``box_scale * w`` px, mean-shape centre at ``(x + w/2, y + h/2) + box_offset * w``.
    """

    pdm: PointDistributionModel
    appearance: AppearanceModel
    box_scale: float = 0.42
    box_offset: np.ndarray = field(default_factory=lambda: np.zeros(2))


@dataclass(frozen=True)
class RegistrationParams:
    """Parameters of :func:`register` (chosen on validation images; see the benchmark).

    k_max : int
        Iterations of Algorithms 1 and 2 (the thesis: 2).
    lam : float
        The L1 weight ``lambda`` (Eq. 2.11), reference px.
    sigma : float
        Residual noise of ``E_S`` (reference px).
    bandwidth : float
        Mean-shift kernel bandwidth ``h`` as a fraction of the search radius.
    temperature : float
        Appearance likelihood ``exp(-d^2 / (2 T))`` with ``T = temperature * median_d2``.
    radius, shrink, min_radius : float
        Candidate grid of the landmark search: a 7 x 7 grid of offsets ``-r..r`` (reference px),
        ``r = max(radius * shrink^k, min_radius)`` in outer iteration ``k = 0, 1, ...`` (coarse to
        fine); ``radius = 0`` evaluates the appearance at the given points only (no search).
        The defaults (no search, ``lam`` 5, ``occlusion_ratio`` 2, ``min_energy`` 0.05,
        ``masked_start`` off, ``sigma`` 4) are what ``benchmarks/eval_occlusion.py --model real``
        chose on the real validation photos (image_0001-0002, held out of the model since session 10)
        and frames for the refinement of dlib's points (session 10: ``lam`` 5, ``sigma`` 4,
        ``masked_start`` False; objective 0.0464 -> 0.0460, a near tie; docs/evaluations.md).
    box_radius : float
        The first search radius when starting from a box and ``radius`` is 0.
    outer : int
        Most outer iterations of Algorithm 3; it stops earlier when the shape moves less than ``tol``.
    occlusion_ratio, min_energy : float
        ``W = 0`` where the best candidate's ``d^2`` exceeds ``occlusion_ratio`` times the training
        median, or its gradient energy is below ``min_energy`` times the training median (a
        featureless patch: skin, cloth).
    clamp : float
        Shape coefficients limited to ``+-clamp`` standard deviations.
    masked_start : bool
        Algorithm 1's ``b^0`` from the trusted points only (module docstring); False: the thesis's
        projection of ``S_hat + S_e``. Chosen on validation (session 10's grid of ``eval_occlusion.py``
        preferred False with ``lam`` 5 and ``sigma`` 4; session 9's, on a model that saw the validation
        photos, True).
    starts : tuple of float
        From a box only: start the first shape mode (mostly the head's yaw) at each of these
        multiples of its standard deviation and keep the result whose unflagged points match
        their appearance best (lowest median ``d^2`` ratio). Default: the mean shape only (on
        validation faces, ``(-1.5, 0, 1.5)`` helped some faces and hurt others).
    """

    k_max: int = 2
    lam: float = 5.0
    sigma: float = 4.0
    bandwidth: float = 0.5
    temperature: float = 0.1
    radius: float = 0.0
    box_radius: float = 10.0
    shrink: float = 0.6
    min_radius: float = 3.0
    outer: int = 4
    tol: float = 0.25
    occlusion_ratio: float = 2.0
    min_energy: float = 0.05
    clamp: float = 3.0
    starts: tuple = (0.0,)
    masked_start: bool = False


@dataclass(frozen=True)
class Registration:
    """Result of :func:`register`.

    points : (68, 2) float64 px
        The hidden shape ``S = S_hat + S_e`` in the image (Eq. 2.4).
    occluded : (68,) bool
        Non-zero entries of the sparse error ``S_e``: points the search could not trust.
    model_points : (68, 2) float64 px
        ``M_theta(S_bar + U b)``, the shape model's estimate of every point.
    appearance : (68,) float64
        Best candidate's ``d^2`` over the training median (about 1 on a well-matched point).
    energy : (68,) float64
        Best candidate's gradient energy over the training median.
    iterations : int
    """

    points: np.ndarray
    occluded: np.ndarray
    model_points: np.ndarray
    appearance: np.ndarray
    energy: np.ndarray
    iterations: int

    @property
    def visible(self) -> np.ndarray:
        return ~self.occluded


def _ppca(x: np.ndarray, k: int):
    mu = x.mean(0)
    xc = x - mu
    _, s, vt = np.linalg.svd(xc, full_matrices=False)
    ev = s ** 2 / max(len(x) - 1, 1)
    k = min(k, len(ev) - 1)
    rest = ev[k:].sum() / max(x.shape[1] - k, 1)
    rest = max(rest, 1e-3 * ev[0])
    return mu, vt[:k].T, np.maximum(ev[:k], rest), rest


def train_appearance(images, shapes, pdm: PointDistributionModel, *, components: int = 12, patch: int = 5,
                     patch_step: float = 2.0, blur: float = 1.0, jitter: int = 2, seed: int = 0) -> AppearanceModel:
    """Fit each landmark's gradient-feature model on annotated images.

    Parameters
    ----------
    images : sequence of (H, W) or (H, W, 3) uint8
    shapes : sequence of (68, 2) float px
        The true landmarks of each image.
    pdm : PointDistributionModel
        Defines the reference frame the features are taken in.
    components : int
        Principal directions per landmark.
    jitter : int
        Extra samples per image whose reference-frame similarity is perturbed (scale +-5 %,
        rotation +-4 deg, shift +-1.5 reference px), so the model tolerates an imperfect alignment.
    """
    if len(images) != len(shapes) or not len(images):
        raise InputError(f"train_appearance: expected as many shapes as images (>= 1), got {len(shapes)} and {len(images)}")
    rng = np.random.default_rng(seed)
    offsets = _patch_offsets(patch, patch_step)
    feats = []
    for img, shape in zip(images, shapes):
        s = check_array("shape", shape, (N_LANDMARKS, 2))
        theta0 = fit_similarity(pdm.mean, s)
        for j in range(1 + int(jitter)):
            if j == 0:
                theta = theta0
            else:
                theta = Similarity(theta0.scale * float(np.exp(rng.uniform(-0.05, 0.05))),
                                   theta0.angle + float(np.radians(rng.uniform(-4, 4))),
                                   theta0.t + theta0.scale * rng.uniform(-1.5, 1.5, 2))
            feats.append(_features(_gradients(img, theta, blur), _to_frame(s, theta), offsets))
    f = np.stack(feats).astype(np.float64)  # (samples, 68, D)
    image_of = np.repeat(np.arange(len(images)), 1 + int(jitter))
    model = _fit_appearance(f, components, patch, patch_step, blur)
    # Calibrate d^2 and the energy on images held out of the fit (two folds): the training
    # samples' own d^2 is biased low.
    d2 = np.empty((N_LANDMARKS, len(f)))
    folds = image_of % 2 if len(images) >= 2 else np.zeros(len(f), int)
    for k in np.unique(folds):
        held = folds == k
        fit_on = ~held if (~held).any() else held
        part = _fit_appearance(f[fit_on], components, patch, patch_step, blur)
        d2[:, held] = part.distances(f[held].transpose(1, 0, 2).astype(np.float32))
    ft = f.transpose(1, 0, 2)
    return replace(model, median_d2=np.float32(np.median(d2, axis=1)),
                   median_energy=np.float32(np.median(np.sum(ft * ft, axis=2), axis=1)))


def _fit_appearance(f, components, patch, patch_step, blur) -> AppearanceModel:
    """PPCA per landmark of samples ``f (s, 68, D)``; calibration left at 1."""
    means, bases, variances, residual = [], [], [], []
    for i in range(N_LANDMARKS):
        mu, u, ev, rest = _ppca(f[:, i], components)
        means.append(mu), bases.append(u), variances.append(ev), residual.append(rest)
    k = min(b.shape[1] for b in bases)
    return AppearanceModel(np.float32(means), np.float32([b[:, :k] for b in bases]),
                           np.float32([v[:k] for v in variances]), np.float32(residual),
                           np.ones(N_LANDMARKS, np.float32), np.ones(N_LANDMARKS, np.float32), int(patch),
                           float(patch_step), float(blur))


def save_landmark_model(path, model: LandmarkModel):
    """Write a :class:`LandmarkModel` as ``.npz`` (no pickles), atomically. Returns the path."""
    a = model.appearance
    d = {"format": np.str_(_FORMAT), "version": np.int64(1), **model.pdm.to_arrays(),
         "app_mean": a.mean, "app_basis": a.basis, "app_variances": a.variances, "app_residual": a.residual,
         "app_median_d2": a.median_d2, "app_median_energy": a.median_energy, "app_geometry": np.array([a.patch, a.patch_step, a.blur]),
         "box": np.array([model.box_scale, *model.box_offset])}
    with atomic_open(path) as f:
        np.savez_compressed(f, **d)
    return path


def load_landmark_model(path) -> LandmarkModel:
    """Read a file of :func:`save_landmark_model`; InputError when missing or malformed."""
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise InputError(f"landmark model file not found: {path}")
    try:
        z = dict(np.load(path, allow_pickle=False))
    except Exception as exc:
        raise InputError(f"cannot read landmark model file {path}: {exc}") from None
    if str(z.get("format", "")) != _FORMAT or int(z.get("version", -1)) != 1:
        raise InputError(f"{path}: not a version-1 {_FORMAT} file")
    try:
        g = z["app_geometry"]
        app = AppearanceModel(z["app_mean"], z["app_basis"], z["app_variances"], z["app_residual"],
                              z["app_median_d2"], z["app_median_energy"], int(g[0]), float(g[1]), float(g[2]))
        box = z["box"]
        return LandmarkModel(PointDistributionModel.from_arrays(z), app, float(box[0]), np.asarray(box[1:3], float))
    except (KeyError, IndexError, ShapeError) as exc:
        raise InputError(f"{path}: malformed landmark model ({exc})") from None


# ----------------------------------------------------------------------------------------------
# registration


def box_similarity(model: LandmarkModel, box) -> Similarity:
    """Reference frame -> image similarity that puts the mean shape in face ``box (x, y, w, h)`` px."""
    b = check_array("box", box, (4,))
    if b[2] <= 1 or b[3] <= 1:
        raise InputError(f"box: expected a positive width and height, got {tuple(b)}")
    scale = model.box_scale * b[2] / REFERENCE_IOD
    centre = b[:2] + b[2:] / 2 + np.asarray(model.box_offset) * b[2]
    return Similarity(float(scale), 0.0, centre - scale * model.pdm.mean.mean(0))


def _drifted(a: Similarity, b: Similarity) -> bool:
    """Whether the frame warped with ``a`` no longer fits ``b`` (scale off by 8 %, angle by 5 deg, or
    the origin moved by 6 reference px)."""
    return (abs(np.log(b.scale / a.scale)) > 0.08 or abs(b.angle - a.angle) > np.radians(5)
            or float(np.linalg.norm(np.asarray(b.t) - a.t)) / a.scale > 6.0)


_GRIDS: dict = {}


def _grid(radius: float) -> np.ndarray:
    """``(n, 2)`` candidate offsets of the search: a 7 x 7 grid over ``[-radius, radius]^2`` (one
    point, the origin, for ``radius <= 0``), made once per radius."""
    hit = _GRIDS.get(radius)
    if hit is None:
        r = np.linspace(-radius, radius, 7) if radius > 0 else np.zeros(1)
        hit = np.stack(np.meshgrid(r, r), -1).reshape(-1, 2)
        hit.flags.writeable = False
        if len(_GRIDS) < 64:
            _GRIDS[radius] = hit
    return hit


def _search(app: AppearanceModel, grads, start: np.ndarray, p: RegistrationParams, radius: float):
    """Algorithm 2 on frame points ``start (68, 2)``.

    Returns ``found (68, 2)`` frame px, and at each landmark's best candidate its ``d^2`` over the
    training median and its gradient energy over the training median (both (68,))."""
    grid = _grid(radius)  # (n, 2)
    start = np.clip(np.rint(start), _MARGIN, FRAME_SIZE - 1 - _MARGIN)  # as _features samples
    feats = _features(grads, start, app.offsets, grid)
    ratio = app.distances(feats) / app.median_d2[:, None]
    best = ratio.argmin(axis=1)
    rows = np.arange(N_LANDMARKS)
    fb = feats[rows, best]
    energy = np.add.reduce(fb * fb, axis=1) / app.median_energy
    x = start.copy()
    if radius > 0 and int(p.k_max) > 0:  # mean shift, Eq. 2.24 (without a search the points stay)
        cand = start[:, None, :] + grid  # (68, n, 2)
        like = np.exp(-0.5 * (ratio - ratio.min(1, keepdims=True)) / p.temperature)
        h = max(p.bandwidth * radius, 0.5)
        for _ in range(int(p.k_max)):
            g = like * np.exp(-0.5 * np.sum((cand - x[:, None, :]) ** 2, axis=2) / h ** 2)
            x = np.einsum("ln,lnc->lc", g, cand) / np.maximum(g.sum(1), 1e-300)[:, None]
    return x, ratio[rows, best].astype(np.float64), energy.astype(np.float64)


_ALG1: dict = {}


def _algorithm1_constants(pdm: PointDistributionModel, p: RegistrationParams) -> tuple:
    """What Algorithm 1 takes from the shape model and the parameters alone, made once per pair:
    ``Lambda^-1 / sigma^2``, the Lipschitz constant, the clamp bounds on ``b`` and ``U^T``."""
    key = (id(pdm), float(p.sigma), float(p.clamp))
    hit = _ALG1.get(key)
    if hit is None or hit[0] is not pdm:
        inv = 1.0 / (pdm.eigenvalues / p.sigma ** 2)
        sd = np.sqrt(pdm.eigenvalues)
        hit = (pdm, inv, float(np.max(inv + 1.0)), -p.clamp * sd, p.clamp * sd, np.diag(inv), pdm.basis.T)
        if len(_ALG1) > 16:
            _ALG1.clear()
        _ALG1[key] = hit
    return hit[1:]


def _algorithm1(pdm: PointDistributionModel, s_hat: np.ndarray, s_e: np.ndarray, w: np.ndarray,
                p: RegistrationParams):
    """Algorithm 1: ``(b, S_e)`` for the reference-frame shape estimate ``s_hat (136,)``."""
    u, mean = pdm.basis, pdm.mean.ravel()
    inv, L, lo, hi, prior, ut = _algorithm1_constants(pdm, p)  # L: largest eigenvalue of the Hessian, Eq. 2.19
    trusted = np.where(np.abs(s_e) > 0, 0.0, w)
    ub = None
    if p.masked_start and trusted.sum() >= 0.25 * trusted.size:   # step 1 on the trusted points (module docstring)
        a = u * trusted[:, None]
        b = np.linalg.solve(ut @ a + prior, a.T @ (s_hat - mean))
        # and S_e^0 to match where W = 0: the hidden shape starts on the model's points there (with
        # S_e = 0 the first gradient step, nearly a full least-squares step when L ~ 1, would pull b
        # straight back to where those points lie)
        ub = u @ b
        s_e = np.where(w == 0, ub + mean - s_hat, s_e)
    else:                                        # (nearly) everything distrusted: the thesis's projection
        b = ut @ (s_hat + s_e - mean)
    thr = p.lam * w
    for _ in range(int(p.k_max) + 1):  # k = 0 .. k_max
        if ub is None:
            ub = u @ b
        grad_b = inv * b - ut @ (s_hat + s_e - ub - mean)  # Eq. 2.17
        b = np.minimum(np.maximum(b - grad_b / L, lo), hi)      # np.clip's arithmetic
        ub = u @ b
        half = s_e - (s_hat + s_e - ub - mean)  # Eq. 2.18, unit step (Eq. 2.20)
        s_e = np.sign(half) * np.maximum(np.abs(half) - thr, 0.0)
    return b, s_e


def register(image, model: LandmarkModel, *, init=None, box=None, params: RegistrationParams | None = None) -> Registration:
    """Sparse shape registration (Algorithm 3) of one face.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8 (or a path)
    model : LandmarkModel
    init : (68, 2) float px, optional
        Starting landmarks (for example dlib's): the refinement mode. Finite; points may lie
        outside the image (they read as featureless there and are flagged).
    box : (4,) float, optional
        ``(x, y, w, h)`` face box px when there is no ``init``: the mean shape is placed in it
        (see ``RegistrationParams.starts``; the search starts at ``box_radius`` when ``radius`` is 0).
    params : RegistrationParams, optional

    Returns
    -------
    Registration

    Raises
    ------
    InputError
        Neither ``init`` nor ``box``, or a degenerate one.
    """
    from ..imageio import load_image

    img = load_image(image)
    p = params or RegistrationParams()
    pdm, app = model.pdm, model.appearance
    mean = pdm.mean
    if init is not None:
        s_img = s_init = check_array("init", init, (N_LANDMARKS, 2))
        theta = fit_similarity(mean, s_img)
    elif box is not None:
        if p.radius <= 0:
            p = replace(p, radius=p.box_radius)
        theta = box_similarity(model, box)
        if len(p.starts) > 1:
            runs = []
            for k in p.starts:
                b0 = np.zeros(pdm.n_components)
                b0[0] = k * np.sqrt(pdm.eigenvalues[0])
                start = theta.apply(pdm.shape(b0))
                r = register(img, model, init=start, params=replace(p, starts=(0.0,)))
                score = np.median(r.appearance[r.visible]) if r.visible.any() else np.inf
                runs.append((score, r.occluded.sum(), k, r))
            return min(runs, key=lambda t: (t[0], t[1]))[3]
        s_img = theta.apply(mean)
    else:
        raise InputError("register: give init landmarks or a face box")
    if not 1e-3 < theta.scale < 1e3:
        raise InputError(f"register: implausible face scale {theta.scale:.3g} px per reference px")
    n = 2 * N_LANDMARKS
    s_e = np.zeros(n)
    ratio, energy = np.ones(N_LANDMARKS), np.ones(N_LANDMARKS)
    b = np.zeros(pdm.n_components)
    shape_b = pdm.shape(b)  # the reference-frame shape of b, kept with it
    frame_theta, grads = None, None
    searched, warps = None, 0
    it = 0
    for it in range(1, int(p.outer) + 1):
        if frame_theta is None or _drifted(frame_theta, theta):  # warp once; again only if theta drifts
            frame_theta = theta
            grads = _gradients(img, frame_theta, app.blur)
            warps += 1
        radius = max(p.radius * p.shrink ** (it - 1), p.min_radius) if p.radius > 0 else 0.0
        # No search (radius 0): the given points stay the observation, only their appearance is read.
        start = s_img if radius > 0 or init is None else s_init
        # without a search from given points, the same points in the same frame read the same
        if radius > 0 or init is None or searched != warps:
            # Algorithm 2, frame px
            found, ratio, energy = _search(app, grads, _to_frame(start, frame_theta), p, radius)
            found_img = _from_frame(found, frame_theta)
            searched = warps
        unlike = (ratio > p.occlusion_ratio) | (energy < p.min_energy)
        distrusted = (np.abs(s_e.reshape(-1, 2)).sum(1) > 0) | (unlike if p.masked_start else False)
        trusted = np.where(distrusted, 1e-3, 1.0) if (~distrusted).sum() >= 8 else np.ones(N_LANDMARKS)
        theta = fit_similarity(shape_b, found_img, trusted)  # step 5, distrusted points nearly ignored
        s_hat = theta.inverse().apply(found_img).ravel()  # step 6
        w = np.repeat(np.where(unlike, 0.0, 1.0), 2)
        b, s_e = _algorithm1(pdm, s_hat, s_e, w, p)  # step 7
        shape_b = pdm.shape(b)
        new = theta.apply(shape_b)  # step 8
        moved = float(np.sqrt(np.mean(np.sum((new - s_img) ** 2, axis=1)))) / theta.scale
        s_img = new
        if moved < p.tol:
            break
    hidden = theta.apply((s_hat + s_e).reshape(-1, 2))
    occluded = np.abs(s_e.reshape(-1, 2)).sum(1) > 0
    return Registration(hidden, occluded, s_img, ratio, energy, it)
