"""A 2D point distribution model (PDM) of the 68 iBUG landmarks: Procrustes alignment and PCA.

The thesis's shape model (Eqs. 2.1-2.3): a shape vector ``S = [x1, y1, ..., xN, yN]`` in a
normalised *reference frame* is the mean plus a linear combination of ``m`` principal directions,
``S = S_bar + U b``, with ``b ~ N(0, Lambda)``; an image shape is ``M_theta(S)``, a similarity
transform (scale, rotation, translation) of it.

Reference frame: the mean shape is centred on the origin and scaled so that the distance between
the two eye centres (means of points 36-41 and 42-47) is :data:`REFERENCE_IOD` units; the units
are "reference pixels" (a face warped into this frame has that eye distance in pixels).

Training shapes come from the rendered corpus across poses (:func:`rendered_shapes`: the
renderer's ground-truth landmarks of every identity and expression under a grid of yaw / pitch /
roll) and, where given, from real annotations (``.pts`` files); :func:`train_pdm` aligns them by
generalised Procrustes analysis and keeps the components that explain a fraction of the variance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ShapeError
from ..validate import check_array
from ..landmarks.definition import N_LANDMARKS

__all__ = ["REFERENCE_IOD", "LEFT_EYE", "RIGHT_EYE", "Similarity", "PointDistributionModel", "eye_centres",
           "interocular", "fit_similarity", "procrustes", "train_pdm", "rendered_shapes",
           "sfm_shapes", "SFM_SHAPE_IDENTITIES", "inner_mouth_corners"]

REFERENCE_IOD = 48.0
"""Eye-centre distance of the mean shape in the reference frame (reference pixels)."""

RIGHT_EYE = np.arange(36, 42)  # the subject's right eye: image left in a frontal photo
LEFT_EYE = np.arange(42, 48)


def eye_centres(points) -> np.ndarray:
    """``(2, 2)``: the means of points 36-41 and 42-47 of ``(68, 2)`` landmarks (px)."""
    p = check_array("points", points, (N_LANDMARKS, 2))
    return np.stack([p[RIGHT_EYE].mean(0), p[LEFT_EYE].mean(0)])


def interocular(points) -> float:
    """Distance (px) between the eye centres of ``(68, 2)`` landmarks: the thesis's error normaliser."""
    a, b = eye_centres(points)
    return float(np.linalg.norm(a - b))


@dataclass(frozen=True)
class Similarity:
    """``x' = scale * R(angle) x + t`` on ``(k, 2)`` points; ``angle`` in radians, ``t`` (2,) px."""

    scale: float
    angle: float
    t: np.ndarray

    @property
    def matrix(self) -> np.ndarray:
        """``(2, 3)`` affine matrix (as ``cv2.warpAffine`` takes it)."""
        c, s = np.cos(self.angle) * self.scale, np.sin(self.angle) * self.scale
        return np.array([[c, -s, self.t[0]], [s, c, self.t[1]]])

    def apply(self, points) -> np.ndarray:
        m = self.matrix
        return np.asarray(points, float) @ m[:, :2].T + m[:, 2]

    def inverse(self) -> "Similarity":
        m = self.matrix[:, :2]
        inv = np.linalg.inv(m)
        return Similarity(1.0 / self.scale, -self.angle, -inv @ np.asarray(self.t, float))


def fit_similarity(src, dst, weights=None) -> Similarity:
    """Least-squares similarity taking ``src`` (k, 2) to ``dst`` (k, 2), optional weights (k,) >= 0.

    Closed form (Umeyama without reflection). Raises InputError when fewer than two points carry
    weight or the weighted ``src`` points coincide.
    """
    a = check_array("src", src, (None, 2))
    b = check_array("dst", dst, (len(a), 2))
    w = np.ones(len(a)) if weights is None else check_array("weights", weights, (len(a),))
    if np.count_nonzero(w > 0) < 2 or w.min() < 0:
        raise InputError("fit_similarity: need at least two points with positive weight (and none negative)")
    w = w / w.sum()
    ca, cb = w @ a, w @ b
    da, db = a - ca, b - cb
    var = float(w @ np.sum(da ** 2, axis=1))
    if var < 1e-12:
        raise InputError("fit_similarity: the source points coincide")
    # Complex form: z_dst = k z_src with k = sum w conj(z_src) z_dst / sum w |z_src|^2.
    re = float(w @ (da[:, 0] * db[:, 0] + da[:, 1] * db[:, 1]))
    im = float(w @ (da[:, 0] * db[:, 1] - da[:, 1] * db[:, 0]))
    scale, angle = np.hypot(re, im) / var, float(np.arctan2(im, re))
    if scale <= 0:
        raise InputError("fit_similarity: degenerate correspondence")
    m = Similarity(scale, angle, np.zeros(2)).matrix[:, :2]
    return Similarity(float(scale), angle, cb - m @ ca)


def _normalise(shape: np.ndarray) -> np.ndarray:
    """Centre on the origin, eye-centre distance REFERENCE_IOD, eyes level."""
    e = eye_centres(shape)
    sim = fit_similarity(np.vstack([e, e.mean(0, keepdims=True)]),
                         np.array([[-0.5, 0.0], [0.5, 0.0], [0.0, 0.0]]) * REFERENCE_IOD)
    out = sim.apply(shape)
    return out - out.mean(0)


def procrustes(shapes, *, iterations: int = 10, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Generalised Procrustes analysis of ``(s, 68, 2)`` shapes (similarity transforms).

    Returns
    -------
    mean : (68, 2) float64
        Reference-frame mean (centred, eye distance :data:`REFERENCE_IOD`, eyes level).
    aligned : (s, 68, 2) float64
        Every shape aligned to ``mean`` by its least-squares similarity.
    """
    x = check_array("shapes", shapes, (None, N_LANDMARKS, 2))
    if len(x) < 2:
        raise ShapeError(f"shapes: need at least two shapes, got {len(x)}")
    mean = _normalise(x[0])
    aligned = x
    for _ in range(int(iterations)):
        aligned = np.stack([fit_similarity(s, mean).apply(s) for s in x])
        new = _normalise(aligned.mean(0))
        done = float(np.abs(new - mean).max()) < tol
        mean = new
        if done:
            break
    aligned = np.stack([fit_similarity(s, mean).apply(s) for s in x])
    return mean, aligned


@dataclass(frozen=True)
class PointDistributionModel:
    """``S = mean + basis @ b`` in the reference frame (module docstring).

    Attributes
    ----------
    mean : (68, 2) float64, reference pixels
    basis : (136, m) float64
        Orthonormal principal directions ``U`` of the flattened ``(x1, y1, x2, ...)`` shapes.
    eigenvalues : (m,) float64
        Variance ``Lambda`` of the training shapes along each direction (reference px^2).
    """

    mean: np.ndarray
    basis: np.ndarray
    eigenvalues: np.ndarray

    def __post_init__(self):
        mean = check_array("mean", self.mean, (N_LANDMARKS, 2))
        basis = check_array("basis", self.basis, (2 * N_LANDMARKS, None))
        ev = check_array("eigenvalues", self.eigenvalues, (basis.shape[1],))
        if ev.size and ev.min() <= 0:
            raise ShapeError("eigenvalues: expected positive values")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "basis", basis)
        object.__setattr__(self, "eigenvalues", ev)

    @property
    def n_components(self) -> int:
        return int(self.basis.shape[1])

    def shape(self, b) -> np.ndarray:
        """``(68, 2)`` reference-frame shape ``mean + U b`` of coefficients ``b`` (m,)."""
        b = check_array("b", b, (self.n_components,))
        return self.mean + (self.basis @ b).reshape(N_LANDMARKS, 2)

    def coefficients(self, shape) -> np.ndarray:
        """``U^T (S - mean)`` of a reference-frame ``(68, 2)`` shape: the projection (m,)."""
        s = check_array("shape", shape, (N_LANDMARKS, 2))
        return self.basis.T @ (s - self.mean).ravel()

    def project(self, points, weights=None, *, iterations: int = 5, clamp: float = 3.0, prior: float = 1e-3):
        """Plain PDM projection of image ``points`` (68, 2): alternate similarity and coefficients.

        Parameters
        ----------
        points : (68, 2) float, px
        weights : (68,) float >= 0, optional
            Per-point weights (0 ignores a point): a weighted least-squares fit of ``b`` then.
        iterations : int
        clamp : float
            Coefficients are clipped to ``+-clamp`` standard deviations.
        prior : float
            With ``weights``: the ridge ``prior / Lambda`` of the weighted fit, i.e. the points'
            noise variance (reference px^2) of a Gaussian prior on ``b`` (the MAP estimate); the
            default is nearly a plain least-squares fit of the weighted points.

        Returns
        -------
        fitted : (68, 2) float64, px
            ``M_theta(mean + U b)``.
        b : (m,) float64
        theta : Similarity
            Reference frame -> image.
        """
        p = check_array("points", points, (N_LANDMARKS, 2))
        w = np.ones(N_LANDMARKS) if weights is None else check_array("weights", weights, (N_LANDMARKS,))
        b = np.zeros(self.n_components)
        sd = np.sqrt(self.eigenvalues)
        ww = np.repeat(w, 2)
        for _ in range(int(iterations)):
            theta = fit_similarity(self.shape(b), p, w)
            ref = theta.inverse().apply(p)
            if weights is None:
                b = self.coefficients(ref)
            else:  # weighted least squares with a small ridge towards the prior
                a = self.basis * ww[:, None]
                lhs = self.basis.T @ a + np.diag(float(prior) / self.eigenvalues)
                b = np.linalg.solve(lhs, a.T @ (ref - self.mean).ravel())
            b = np.clip(b, -clamp * sd, clamp * sd)
        theta = fit_similarity(self.shape(b), p, w)
        return theta.apply(self.shape(b)), b, theta

    def to_arrays(self, prefix: str = "pdm_") -> dict:
        return {prefix + "mean": self.mean, prefix + "basis": self.basis, prefix + "eigenvalues": self.eigenvalues}

    @classmethod
    def from_arrays(cls, z, prefix: str = "pdm_") -> "PointDistributionModel":
        try:
            return cls(z[prefix + "mean"], z[prefix + "basis"], z[prefix + "eigenvalues"])
        except KeyError as exc:
            raise InputError(f"point distribution model: missing array {exc}") from None


def train_pdm(shapes, *, variance: float = 0.995, max_components: int = 30) -> PointDistributionModel:
    """Procrustes-align ``(s, 68, 2)`` image shapes and keep the principal directions.

    Parameters
    ----------
    shapes : (s, 68, 2) float, px
    variance : float in (0, 1]
        Keep the fewest components that explain this fraction of the aligned shapes' variance.
    max_components : int

    Returns
    -------
    PointDistributionModel
    """
    if not 0 < variance <= 1:
        raise InputError(f"variance: expected a fraction in (0, 1], got {variance!r}")
    mean, aligned = procrustes(shapes)
    x = aligned.reshape(len(aligned), -1)
    x = x - x.mean(0)
    _, s, vt = np.linalg.svd(x, full_matrices=False)
    ev = s ** 2 / max(len(x) - 1, 1)
    # Directions of a similarity change of the mean carry no shape; Procrustes leaves ~none of it.
    keep = ev > 1e-10 * ev[0]
    ev, vt = ev[keep], vt[keep]
    frac = np.cumsum(ev) / ev.sum()
    m = int(min(np.searchsorted(frac, variance) + 1, max_components, len(ev)))
    return PointDistributionModel(mean, vt[:m].T.copy(), ev[:m].copy())


def _posed_landmarks(v, faces, definition, rng, size, max_yaw, max_pitch, roll) -> np.ndarray:
    """``(68, 2)`` ground-truth landmarks of mesh ``v`` (n, 3) mm at a random pose (degrees
    uniform within the limits, drawn from ``rng`` in the order yaw, pitch, roll), ``size`` px."""
    from ..camera import framing_camera
    from ..render import ground_truth_landmarks, rasterize

    yaw, pitch, rl = np.radians(rng.uniform(-1, 1, 3) * [max_yaw, max_pitch, roll])
    cam = framing_camera(v, size, yaw=yaw, pitch=pitch, roll=rl)
    vi = cam.project(v)
    return ground_truth_landmarks(vi, faces, definition, rasterize(vi, faces, size, backend="reference"))


def rendered_shapes(corpus, *, poses: int = 4, max_yaw: float = 40.0, max_pitch: float = 15.0, roll: float = 10.0,
                    size: int = 256, identities=None, expressions=None, seed: int = 0) -> np.ndarray:
    """Ground-truth 68-point landmarks of corpus faces under random poses.

    Each identity x expression is seen in ``poses`` poses, yaw / pitch / roll uniform in
    ``+-max_yaw`` / ``+-max_pitch`` / ``+-roll`` degrees (seeded); landmarks are
    :func:`facegeo.render.ground_truth_landmarks` of the reference rasterizer at ``size`` px.

    Returns
    -------
    (s, 68, 2) float64, px
    """
    rng = np.random.default_rng(seed)
    ids = list(corpus.identities if identities is None else identities)
    exprs = list(corpus.expressions if expressions is None else expressions)
    out = []
    for ident in ids:
        for expr in exprs:
            v = corpus.vertices(ident, expr)
            for _ in range(int(poses)):
                out.append(_posed_landmarks(v, corpus.faces, corpus.landmarks, rng, size, max_yaw, max_pitch, roll))
    return np.asarray(out)


SFM_SHAPE_IDENTITIES = 17
"""Second seed word of :func:`sfm_shapes`' generator (``default_rng([seed, 17])``): other
identities than the SFM fit scenes' (``[seed, 13]``) and ``load_sfm``'s (``default_rng(0)``)."""


def inner_mouth_corners(shapes, alpha: float = 0.3) -> np.ndarray:
    """Shapes ``(s, 68, 2)`` with the inner mouth corners 60 and 64 placed on the lips.

    The SFM maps no vertex to them (its definition puts them on the outer corners 48 and 54); an
    annotator puts them where the inner lips meet, ``0.06-0.24`` eye distances inside the outer
    corner on the six shared photos. Here ``p60 = p48 + alpha (m - p48)`` with ``m`` the mean of the
    inner-lip points next to the corner (61 and 67; for 64: 63 and 65). ``alpha`` 0.3: the tracked
    franck / cap12 shapes give a median of 0.23, the validation photos image_0001-0002 0.22-0.73.
    """
    out = np.array(shapes, dtype=np.float64, copy=True).reshape(-1, N_LANDMARKS, 2)
    for corner, outer, (a, b) in ((60, 48, (61, 67)), (64, 54, (63, 65))):
        m = 0.5 * (out[:, a] + out[:, b])
        out[:, corner] = out[:, outer] + float(alpha) * (m - out[:, outer])
    return out


def sfm_shapes(sfm, n: int, *, max_yaw: float = 30.0, max_pitch: float = 15.0, roll: float = 10.0,
               size: int = 256, neutral: float = 0.2, seed: int = 0) -> np.ndarray:
    """68-point landmarks of ``n`` Surrey Face Model faces: many people's shapes for the PDM.

    Each shape is a new identity drawn from the SFM's prior (63 standard-normal coefficients) with,
    unless neutral (probability ``neutral``), an expression: a Dirichlet mixture of one to three of
    the six blendshapes scaled by a strength uniform in (0.3, 1.2); seen at a pose uniform within
    ``+-max_yaw`` / ``+-max_pitch`` / ``+-roll`` degrees through :func:`facegeo.camera.framing_camera`
    (weak perspective, ``size`` px). The landmarks are the projected vertices of the SFM's iBUG
    mapping; each jaw point is its *nominal* contour vertex (the first candidate of
    ``sfm.landmarks.contour``) projected, not a silhouette point: the SFM mesh ends at the face's
    edge, so the outline of its render is not the jaw line (snapping to it piles the jaw points onto
    a few vertices). The unmapped inner mouth corners are placed by :func:`inner_mouth_corners`.
    Everything is drawn from ``default_rng([seed, SFM_SHAPE_IDENTITIES])``.

    Parameters
    ----------
    sfm : facegeo.models.sfm.SurreyModel
    n : int

    Returns
    -------
    (n, 68, 2) float64, px
    """
    from ..camera import framing_camera

    rng = np.random.default_rng([int(seed), SFM_SHAPE_IDENTITIES])
    model, names = sfm.shape_model, list(sfm.blendshapes)
    idx = np.concatenate([[c[0] for c in sfm.landmarks.contour], sfm.landmarks.inner])
    out = []
    for _ in range(int(n)):
        v = model.shape(rng.standard_normal(model.n_components))
        if rng.uniform() >= neutral:
            pick = rng.choice(len(names), size=int(rng.integers(1, 4)), replace=False)
            w = rng.dirichlet(np.ones(len(pick))) * rng.uniform(0.3, 1.2)
            v = v + sum(wi * sfm.blendshapes[names[i]] for i, wi in zip(pick, w))
        yaw, pitch, rl = np.radians(rng.uniform(-1, 1, 3) * [max_yaw, max_pitch, roll])
        cam = framing_camera(v, size, yaw=yaw, pitch=pitch, roll=rl)
        out.append(cam.project(np.ascontiguousarray(v[idx], dtype=np.float64))[:, :2])
    return inner_mouth_corners(out)
