"""Single-image fit of a PCA model to 68 landmarks (thesis Algorithm 6, Eqs. 3.1-3.8).

Energy (coefficients ``c`` in standard-normal units)::

    E(camera, c) = 1/2 sum_k w_k |P(mean_k + B_k c) - x_k|^2 / s^2 + prior/2 |c|^2

with ``P`` the weak-perspective projection to pixels, ``s`` its scale and ``B = basis * stddev``.
Dividing the pixel residuals by the scale (held at its value at the start of each solve)
measures the data term in model millimetres, so ``prior`` (mm^2, roughly the landmark noise
variance in mm) does not depend on the image resolution. For a fixed camera the minimiser is
closed form (Eq. 3.6 in these units): ``(sum w A^T A + prior I) c = sum w A^T b`` with
``A_k = P' B_k``, ``b_k = (x_k - t) / s - P' mean_k``, ``P'`` the projection's linear part / s
(:func:`normal_equations`).

Two solvers (``method=``):

- ``"lm"`` (default): a first Levenberg-Marquardt solve of camera (rotation, scale, 2D
  translation) and coefficients together on the inner landmarks, from the closed-form affine
  camera of the mean shape; then the same with all landmarks, re-matching the jaw after every
  accepted step, until the correspondences stop changing (a return to an earlier
  correspondence ends it too).
- ``"alternate"``: the thesis's alternation (camera by LM, jaw matching, closed-form
  coefficients); it converges slowly because camera scale/pose and shape trade off.

Only the landmark and contour-candidate rows of the model are touched inside the loop.

Jaw matching (``contour=``): ``"hull"`` (thesis): each jaw landmark takes the nearest vertex of
the convex hull of the projected contour candidates; ``"outward"``: among its own candidates,
the one whose projection lies furthest out along the jaw line's outward normal (the
silhouette of a turned head); ``"closest"`` (default): among its own candidates, the one
projecting nearest the landmark (eos style).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field

import numpy as np

from ..camera import WeakPerspective
from ..errors import InputError, UnknownNameError
from ..landmarks.definition import N_JAW, N_LANDMARKS, LandmarkDefinition, landmark_weights
from ..models.pca import PCAModel
from ..validate import check_array
from .cameras import estimate_camera, refine_camera, rotation_and_derivatives

__all__ = ["FitResult", "fit_single", "CONTOUR_MODES"]

CONTOUR_MODES = ("hull", "outward", "closest")
_FLIP2 = np.array([1.0, -1.0])


@dataclass(frozen=True)
class FitResult:
    """Result of fitting one image.

    Attributes
    ----------
    camera : WeakPerspective
    coefficients : (k,) float64
        Standard-normal coefficients of the chosen model (tensor fits: expression coefficients).
    model_name : str
    vertices : (n, 3) float64, model space mm
    vertices_image : (n, 3) float64, ``camera.project(vertices)``
    landmark_vertices : (68,) int64
        Vertex per landmark (jaw ones from the final matching).
    residuals : (68,) float64, px
    rms : float, px (unweighted, over the 68 landmarks)
    iterations : int
    converged : bool
    model_errors : dict str -> float
        RMS (px) of every candidate model when selecting.
    """

    camera: WeakPerspective
    coefficients: np.ndarray
    model_name: str
    vertices: np.ndarray
    vertices_image: np.ndarray
    landmark_vertices: np.ndarray
    residuals: np.ndarray
    rms: float
    iterations: int
    converged: bool
    model_errors: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- shared helpers

class LandmarkRows:
    """The small vertex set the fit works on: inner landmark vertices + jaw candidates.

    ``cand`` (q,) vertex ids; ``inner`` (51,) rows of ``cand``; ``contour_pad`` (17, kmax)
    rows (ragged lists padded with their last entry); ``contour_all`` rows of every candidate;
    ``xyz`` (3q,) rows of a flattened shape.
    """

    def __init__(self, definition: LandmarkDefinition):
        if not isinstance(definition, LandmarkDefinition):
            raise InputError(f"definition: expected a LandmarkDefinition, got {type(definition).__name__}")
        self.definition = definition
        self.cand = np.unique(np.concatenate([definition.inner, *definition.contour]))
        pos = {int(v): i for i, v in enumerate(self.cand)}
        self.inner = np.array([pos[int(v)] for v in definition.inner])
        lists = [np.array([pos[int(v)] for v in c]) for c in definition.contour]
        kmax = max(len(c) for c in lists)
        self.contour_pad = np.stack([np.concatenate([c, np.full(kmax - len(c), c[-1])]) for c in lists])
        self.contour_all = np.unique(self.contour_pad)
        self.frontal = np.concatenate([[c[0] for c in lists], self.inner])
        self.xyz = (3 * self.cand[:, None] + np.arange(3)).ravel()

    def check_vertices(self, n_vertices: int):
        if self.cand.max() >= n_vertices:
            raise InputError(f"landmark definition uses vertex {self.cand.max()}, model has {n_vertices}")


_ROWS_CACHE: dict[int, tuple] = {}


def landmark_rows(definition: LandmarkDefinition) -> LandmarkRows:
    """Cached :class:`LandmarkRows` of a definition."""
    hit = _ROWS_CACHE.get(id(definition))
    if hit is not None and hit[0]() is definition:
        return hit[1]
    rows = LandmarkRows(definition)
    _ROWS_CACHE[id(definition)] = (weakref.ref(definition), rows)
    return rows


def check_landmarks(name: str, landmarks) -> np.ndarray:
    return check_array(name, landmarks, (N_LANDMARKS, 2))


def check_weights(weights) -> np.ndarray:
    if weights is None:
        return landmark_weights()
    if isinstance(weights, dict):
        return landmark_weights(weights)
    w = check_array("weights", weights, (N_LANDMARKS,))
    if np.any(w < 0):
        raise InputError("weights: expected non-negative values")
    return w


def _jaw_normals(x: np.ndarray) -> np.ndarray:
    """(17, 2) outward unit normals of the landmark jaw polyline."""
    jaw = x[:N_JAW]
    idx = np.arange(N_JAW)
    tan = jaw[np.minimum(idx + 1, N_JAW - 1)] - jaw[np.maximum(idx - 1, 0)]
    nrm = np.stack([tan[:, 1], -tan[:, 0]], axis=1)
    centre = x[N_JAW:].mean(0)
    flip = np.sum(nrm * (jaw - centre), axis=1) < 0
    nrm[flip] *= -1
    return nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)


HYSTERESIS = 0.0
_RTOL = 1e-6     # LM stops when the cost drops by less than this fraction
_XTOL = 1e-8     # or the step is this small relative to the parameters
"""px: a jaw point changes vertex only if the new one scores better by more than this."""


def match_jaw(projected: np.ndarray, landmarks: np.ndarray, rows: LandmarkRows, mode: str,
              previous: np.ndarray | None = None) -> np.ndarray:
    """(17,) rows of ``rows.cand`` for the jaw landmarks.

    Parameters
    ----------
    projected : (q, 2) px, the candidate set projected by the current camera
    landmarks : (68, 2) px
    mode : "hull" | "outward" | "closest" (module docstring)
    previous : (17,) rows, optional
        The current matches: each is kept unless the new one is better by :data:`HYSTERESIS` px
        (distance to the landmark for "hull" and "closest", outward extent for "outward").
    """
    new = _match_jaw(projected, landmarks, rows, mode)
    if previous is None:
        return new
    jaw = landmarks[:N_JAW]
    if mode == "outward":
        nrm = _jaw_normals(landmarks)
        gain = np.sum((projected[new] - projected[previous]) * nrm, axis=1)
    else:
        gain = _dist(projected[previous], jaw) - _dist(projected[new], jaw)
    return np.where(gain > HYSTERESIS, new, previous)


def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean distance of (k, 2) arrays (``np.linalg.norm(a - b, axis=1)``, less overhead)."""
    d = a - b
    return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])


_JAW_ROWS = np.arange(N_JAW)


def _match_jaw(projected, landmarks, rows, mode):
    jaw = landmarks[:N_JAW]
    if mode == "hull":
        from scipy.spatial import ConvexHull

        pts = projected[rows.contour_all]
        try:
            hull = rows.contour_all[ConvexHull(pts).vertices]
        except Exception:  # degenerate (collinear) candidate set
            hull = rows.contour_all
        d = np.linalg.norm(projected[hull][None, :, :] - jaw[:, None, :], axis=2)
        return hull[np.argmin(d, axis=1)]
    pad = rows.contour_pad
    px, py = projected[pad, 0], projected[pad, 1]            # (17, kmax) each
    if mode == "closest":
        dx, dy = px - jaw[:, :1], py - jaw[:, 1:]
        pick = np.argmin(dx * dx + dy * dy, axis=1)
    elif mode == "outward":
        nrm = _jaw_normals(landmarks)
        pick = np.argmax(px * nrm[:, :1] + py * nrm[:, 1:], axis=1)
    else:
        raise UnknownNameError(f"contour: unknown mode {mode!r}; known: {', '.join(CONTOUR_MODES)}")
    return pad[_JAW_ROWS, pick]


class Photo:
    """Per-image state of an alternating fit: landmarks, weights, camera, correspondences."""

    def __init__(self, landmarks, weights, rows: LandmarkRows, contour: str, refine: bool):
        if contour not in CONTOUR_MODES:
            raise UnknownNameError(f"contour: unknown mode {contour!r}; known: {', '.join(CONTOUR_MODES)}")
        self.x = landmarks
        self.w = weights
        self.rows = rows
        self.contour = contour
        self.refine = refine
        self.sel = rows.frontal.copy()             # (68,) rows of cand per landmark
        self.seen: set = set()
        self.camera: WeakPerspective | None = None

    def update(self, shape_c: np.ndarray) -> bool:
        """Camera for the current ``(q, 3)`` candidate shape, then jaw matching; True if the jaw changed."""
        pts = shape_c[self.sel]
        if self.camera is None:                    # first pass: inner landmarks, closed form
            w = self.w.copy()
            w[:N_JAW] = 0.0
            self.camera = estimate_camera(self.x, pts, w, refine=False)
        elif self.refine:
            self.camera = refine_camera(self.x, pts, self.camera, self.w)
        else:
            self.camera = estimate_camera(self.x, pts, self.w, refine=False)
        return self.rematch(shape_c)

    def rematch(self, shape_c: np.ndarray, matrix: np.ndarray | None = None) -> bool:
        """Jaw matching for the current camera; True if it changed to a correspondence not seen before.

        ``matrix``: the ``(2, 4)`` camera to project with (default the photo's camera). A jaw
        point keeps its vertex unless the new one is better by more than ``HYSTERESIS`` px;
        returning to an earlier correspondence (a cycle) keeps the current one and counts as
        no change, so the outer loop ends.
        """
        m = self.camera.matrix if matrix is None else matrix
        proj = shape_c @ m[:2, :3].T + m[:2, 3]
        jaw = match_jaw(proj, self.x, self.rows, self.contour, previous=self.sel[:N_JAW])
        if not np.any(jaw != self.sel[:N_JAW]):
            return False
        key = jaw.tobytes()
        if key in self.seen:
            return False
        self.seen.add(key)
        self.sel[:N_JAW] = jaw
        return True

    def project(self, shape_c: np.ndarray) -> np.ndarray:
        m = self.camera.matrix
        return shape_c @ m[:2, :3].T + m[:2, 3]

    def normal_equations(self, mean_c: np.ndarray, jac_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`normal_equations` at this photo's camera and correspondences (``(q, ...)`` inputs)."""
        return normal_equations(self.camera, self.x, self.w, mean_c[self.sel], jac_c[self.sel])

    def residuals(self, shape_c: np.ndarray) -> np.ndarray:
        return np.linalg.norm(self.project(shape_c)[self.sel] - self.x, axis=1)

    def energy(self, shape_c: np.ndarray) -> float:
        r = self.residuals(shape_c) / self.camera.scale
        return 0.5 * float(np.sum(self.w * r ** 2))


def normal_equations(camera: WeakPerspective, landmarks, weights, mean_sel, jac_sel):
    """Data-term normal equations ``(H (d, d), g (d,))`` for ``X_k = mean_sel[k] + jac_sel[k] @ theta``.

    With ``P`` the camera's ``(2, 3)`` linear part divided by its scale ``s`` and ``t`` its
    translation, ``A_k = P jac_k`` and ``b_k = (x_k - t) / s - P mean_k`` (mm):
    ``H = sum_k w_k A_k^T A_k``, ``g = sum_k w_k A_k^T b_k``; the minimiser of
    ``1/2 sum_k w_k |project(X_k) - x_k|^2 / s^2 + prior terms`` solves ``(H + H_prior) theta = g + g_prior``.

    Parameters
    ----------
    landmarks : (K, 2) px; weights : (K,); mean_sel : (K, 3) mm; jac_sel : (K, 3, d) mm
    """
    m = camera.matrix[:2, :3] / camera.scale
    a = np.einsum("ij,kjd->kid", m, jac_sel)
    b = (landmarks - camera.matrix[:2, 3]) / camera.scale - mean_sel @ m.T
    aw = a * np.asarray(weights)[:, None, None]
    return np.einsum("kid,kie->de", aw, a), np.einsum("kid,ki->d", aw, b)


def linear_shape(mean_c: np.ndarray, jac_c: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """``mean_c + jac_c @ theta``, ``(q, 3)`` from ``(q, 3)``, ``(q, 3, d)``, ``(d,)`` (as one 2-D
    matrix-vector product: several times faster than numpy's batched 3-D ``@`` at these sizes)."""
    return mean_c + (jac_c.reshape(-1, jac_c.shape[-1]) @ theta).reshape(mean_c.shape)


def solve_spd(h: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Solve ``h x = g`` for a symmetric positive semi-definite ``h`` (tiny ridge if singular)."""
    try:
        return np.linalg.solve(h, g)
    except np.linalg.LinAlgError:
        eps = 1e-10 * max(float(np.trace(h)) / len(h), 1e-12)
        return np.linalg.solve(h + eps * np.eye(len(h)), g)


def finish(photo: Photo, vertices: np.ndarray, coefficients, name: str, iterations: int,
           converged: bool, model_errors=None) -> FitResult:
    """Build a FitResult from a photo's final state and the full ``(n, 3)`` mesh."""
    rows = photo.rows
    shape_c = vertices[rows.cand]
    res = photo.residuals(shape_c)
    vimg = photo.camera.project(vertices)
    return FitResult(photo.camera, np.asarray(coefficients, dtype=np.float64), name, vertices, vimg,
                     rows.cand[photo.sel].astype(np.int64), res, float(np.sqrt(np.mean(res ** 2))),
                     int(iterations), bool(converged), dict(model_errors or {}))


def _matrix(cp) -> np.ndarray:
    """``(2, 4)`` affine camera of the parameters ``(yaw, pitch, roll, log scale, tx, ty)``."""
    cy, sy, c_p, s_p, cr, sr = (math.cos(cp[0]), math.sin(cp[0]), math.cos(cp[1]), math.sin(cp[1]),
                                math.cos(cp[2]), math.sin(cp[2]))
    s = math.exp(cp[3])
    # rows 0 and 1 of Rz Rx Ry, the second negated (image y down)
    return np.array([[s * (cr * cy - sr * s_p * sy), -s * sr * c_p, s * (cr * sy + sr * s_p * cy), cp[4]],
                     [-s * (sr * cy + cr * s_p * sy), -s * cr * c_p, -s * (sr * sy - cr * s_p * cy), cp[5]]])


def _posv(a, b, overwrite_a=False):
    """LAPACK ``dposv`` (Cholesky solve of a symmetric positive definite system): ``(c, x, info)``."""
    from scipy.linalg import lapack

    return lapack.dposv(a, b, overwrite_a=overwrite_a)


def lm_solve(photos: list, linear: list, prior_rows: np.ndarray, prior_rhs: np.ndarray,
             theta0: np.ndarray, *, rematch: bool = False, max_iterations: int = 100) -> np.ndarray:
    """Levenberg-Marquardt over every photo's camera (rotation, scale, translation) and the
    shared coefficients ``theta``.

    Minimises ``sum_p sum_k w_k |P_p(X_pk) - x_pk|^2 / s_p^2 + |prior_rows theta - prior_rhs|^2``
    with ``X_p = mean_p + jac_p theta`` at each photo's correspondences, ``s_p`` the photo's
    camera scale at the start, held fixed (so the data term is in mm). With ``rematch`` the jaw
    correspondences are re-matched after every accepted step (:meth:`Photo.rematch`), else they
    stay fixed. Updates ``photo.camera`` in place and returns ``theta``.

    ``linear[p]`` is ``(mean_c (q, 3), jac_c (q, 3, d))`` or, for models that are not linear in
    ``theta``, a callable ``f(theta, rows) -> (X (r, 3), dX/dtheta (r, 3, d))`` at candidate rows.
    """
    from .cameras import camera_from_params, camera_params

    n_p = len(photos)
    d = len(theta0)
    npar = 6 * n_p + d
    # per-photo residual weights sqrt(w) / s as (k, 2), the scale held at its value at the start
    sws = [np.repeat(np.sqrt(ph.w) / ph.camera.scale, 2).reshape(-1, 2) for ph in photos]
    sizes = [len(ph.x) for ph in photos]
    offsets = np.concatenate([[0], np.cumsum(sizes)]) * 2
    n_data = int(offsets[-1])
    every = np.arange(len(photos[0].rows.cand)) if photos else None
    # the prior enters through its normal equations (the same J^T J and J^T r as its rows would give)
    prior_rows = np.asarray(prior_rows, dtype=np.float64)
    prior_rhs = np.asarray(prior_rhs, dtype=np.float64)
    hp = prior_rows.T @ prior_rows
    gp = prior_rows.T @ prior_rhs
    jac = np.zeros((n_data, npar))          # data rows; every photo fills only its own blocks
    r = np.empty(n_data)
    th_block = slice(6 * n_p, npar)

    cache: dict = {}

    def raw_model_at(i, th, rows):
        lin = linear[i]
        if callable(lin):
            return lin(th, every if rows is None else rows)
        key = (i, None if rows is None else rows.tobytes())   # None: every candidate (jaw re-matching)
        hit = cache.get(key)
        if hit is None:
            mean, jx = (lin[0], lin[1]) if rows is None else (lin[0][rows], lin[1][rows])
            jx = np.ascontiguousarray(jx)
            hit = cache[key] = (mean, jx, jx.reshape(-1, jx.shape[2]))   # 2-D: a matrix-vector product is faster
        return hit[0] + (hit[2] @ th).reshape(hit[0].shape), hit[1]

    # The cameras' translations are solved for as the image position of each photo's landmark
    # centroid (at the start), not of the model origin: a pitch about the origin (near the ears)
    # moves the face almost like a vertical shift, a near-degenerate pair that makes the solve
    # creep along a valley. Points relative to the centroid decouple them; the optimum is the same.
    centres = [raw_model_at(i, np.asarray(theta0, dtype=np.float64), ph.sel)[0].mean(0)
               for i, ph in enumerate(photos)]

    def model_at(i, th, rows):
        X, jx = raw_model_at(i, th, rows)
        return X - centres[i], jx

    def cost_of(p):
        """Data residuals (into ``r``) and the total cost at ``p``."""
        th = p[th_block]
        for i, ph in enumerate(photos):
            X, _ = model_at(i, th, ph.sel)
            m = _matrix(p[6 * i:6 * i + 6])
            proj = X @ m[:, :3].T + m[:, 3]
            r[offsets[i]:offsets[i + 1]] = ((proj - ph.x) * sws[i]).ravel()
        rp = prior_rows @ th - prior_rhs
        return float(r @ r + rp @ rp)

    def normal(p):
        """``(J^T J, J^T r)`` at ``p`` (``r`` must hold the residuals at ``p``)."""
        th = p[th_block]
        for i, ph in enumerate(photos):
            cp = p[6 * i:6 * i + 6]
            X, jx = model_at(i, th, ph.sel)
            k = len(X)
            mats = rotation_and_derivatives(cp[0], cp[1], cp[2])[:, :2, :] * (math.exp(cp[3]) * _FLIP2[:, None])
            xm = (X @ mats.reshape(8, 3).T).reshape(k, 4, 2)   # d/dangles, and R X (= d/dlog s)
            sw = sws[i]
            blk = jac[offsets[i]:offsets[i + 1]].reshape(k, 2, npar)
            blk[:, :, 6 * i:6 * i + 4] = xm.transpose(0, 2, 1) * sw[:, :, None]
            blk[:, 0, 6 * i + 4] = sw[:, 0]
            blk[:, 1, 6 * i + 5] = sw[:, 1]
            blk[:, :, th_block] = np.matmul(mats[3], jx) * sw[:, :, None]
        jtj = jac.T @ jac
        jtj[th_block, th_block] += hp
        jtr = jac.T @ r
        jtr[th_block] += hp @ th - gp
        return jtj, jtr

    def do_rematch(p):
        th = p[th_block]
        changed = False
        for i, ph in enumerate(photos):
            changed |= ph.rematch(model_at(i, th, None)[0], _matrix(p[6 * i:6 * i + 6]))
        return changed

    diag_idx = np.diag_indices(npar)
    p = np.concatenate([*(camera_params(ph.camera) for ph in photos), theta0])
    for i in range(n_p):                                   # translation of the centroid
        p[6 * i + 4:6 * i + 6] += _matrix(p[6 * i:6 * i + 6])[:, :3] @ centres[i]
    cost = cost_of(p)
    mu = 1e-3
    for _ in range(max_iterations):
        # ``r`` holds the residuals at ``p`` here: the last cost_of call was at p (start, accepted
        # try, or after re-matching)
        jtj, jtr = normal(p)
        diag = np.maximum(np.diag(jtj), 1e-12)
        while True:
            a = jtj.copy()
            a[diag_idx] += mu * diag
            _, step, info = _posv(a, -jtr, overwrite_a=True)   # Cholesky: a is positive definite
            if info != 0 or not np.all(np.isfinite(step)):
                if mu > 1e12:                                    # give up: no step
                    step = np.zeros(npar)
                else:
                    mu *= 10
                    continue
            q = p + step
            cq = cost_of(q)
            if cq <= cost or mu > 1e12:
                break
            mu *= 10
        if cq > cost:
            break
        done = (cost - cq) <= _RTOL * max(cost, 1e-30) or np.linalg.norm(step) <= _XTOL * (np.linalg.norm(p) + _XTOL)
        # damping from the gain ratio (actual / predicted decrease, Nielsen's rule): near-degenerate
        # directions (pitch, vertical shift and shape trade off) otherwise make Gauss-Newton
        # steps overshoot and oscillate, accepted but with little gain
        predicted = -float(step @ (2 * jtr + jtj @ step))
        rho = (cost - cq) / predicted if predicted > 0 else 0.0
        mu = max(mu * max(1 / 3, 1 - (2 * rho - 1) ** 3), 1e-12)
        p, cost = q, cq
        if rematch and do_rematch(p):
            cost = cost_of(p)
            done = False
        if done:
            break
    for i, ph in enumerate(photos):
        cp = p[6 * i:6 * i + 6].copy()
        cp[4:6] -= _matrix(cp)[:, :3] @ centres[i]
        ph.camera = camera_from_params(cp)
    return p[th_block]


def alternate(photos: list, linear: list, prior_rows: np.ndarray, prior_rhs: np.ndarray,
              theta0: np.ndarray, *, max_iterations: int, tol: float, method: str):
    """Outer loop shared by every fit: cameras, jaw correspondences, coefficients.

    ``method="lm"``: a solve on the inner landmarks, then passes of :func:`lm_solve` with jaw
    re-matching after each accepted step; converged when a pass ends with the correspondences
    unchanged. ``method="alternate"`` (thesis Algorithm 6): camera by LM, jaw matching,
    closed-form coefficients, one after the other; converged when the correspondences stop
    changing and no candidate vertex moves more than ``tol`` mm.
    Returns ``(theta, iterations, converged)``.
    """
    if method not in ("lm", "alternate"):
        raise UnknownNameError(f"method: unknown {method!r}; known: lm, alternate")
    theta = np.asarray(theta0, dtype=np.float64).copy()
    shapes = [linear_shape(m, j, theta) for m, j in linear]
    for ph, sc in zip(photos, shapes):
        ph.update(sc)                               # closed-form camera from the inner points + jaw
    hp = prior_rows.T @ prior_rows
    gp = prior_rows.T @ prior_rhs
    converged = False
    it = 0
    if method == "lm":
        # a first solve on the inner landmarks alone, so the jaw is matched on a sensible shape
        # (else a wrong first match can pull the shape onto itself and stay, as in ICP)
        full_w = [ph.w for ph in photos]
        for ph in photos:
            ph.w = ph.w.copy()
            ph.w[:N_JAW] = 0.0
        theta = lm_solve(photos, linear, prior_rows, prior_rhs, theta, max_iterations=5)
        for ph, w in zip(photos, full_w):
            ph.w = w
        shapes = [linear_shape(m, j, theta) for m, j in linear]
        for ph, sc in zip(photos, shapes):
            ph.rematch(sc)
    for it in range(1, max_iterations + 1):
        if method == "lm":
            theta = lm_solve(photos, linear, prior_rows, prior_rhs, theta, rematch=True)
        else:
            if it > 1:
                for ph, sc in zip(photos, shapes):
                    ph.update(sc)
            h, g = hp.copy(), gp.copy()
            for ph, (m, j) in zip(photos, linear):
                hh, gg = ph.normal_equations(m, j)
                h += hh
                g += gg
            theta = solve_spd(h, g)
        new = [linear_shape(m, j, theta) for m, j in linear]
        step = max(float(np.max(np.abs(a - b))) for a, b in zip(new, shapes))
        shapes = new
        changed = False
        for ph, sc in zip(photos, shapes):
            if method == "lm":
                changed |= ph.rematch(sc)
        # lm solved exactly for these correspondences: unchanged correspondences = converged
        if not changed and (method == "lm" or step < tol):
            converged = True
            break
    if method == "alternate":
        for ph, sc in zip(photos, shapes):
            if ph.refine:
                ph.camera = refine_camera(ph.x, sc[ph.sel], ph.camera, ph.w)
    return theta, it, converged


# ----------------------------------------------------------------------------- the fit

def _fit_pca(x, model: PCAModel, rows: LandmarkRows, w, prior, max_iterations, tol, contour, refine, method):
    rows.check_vertices(model.n_vertices)
    mean_c = model.mean[rows.xyz].reshape(-1, 3)
    jac_c = (model.basis[rows.xyz] * model.stddev).reshape(len(rows.cand), 3, -1)
    k = model.n_components
    photo = Photo(x, w, rows, contour, refine)
    c, it, conv = alternate([photo], [(mean_c, jac_c)], np.sqrt(prior) * np.eye(k), np.zeros(k), np.zeros(k),
                            max_iterations=max_iterations, tol=tol, method=method)
    return photo, c, it, conv, linear_shape(mean_c, jac_c, c)


def fit_single(landmarks, models, definition: LandmarkDefinition, *, weights=None, prior: float = 0.5,
               max_iterations: int = 30, tol: float = 1e-3, contour: str = "closest",
               refine_camera: bool = True, method: str = "lm") -> FitResult:
    """Fit a PCA model (or choose among several) to 68 landmarks of one image.

    Parameters
    ----------
    landmarks : (68, 2) float, px, iBUG order
    models : PCAModel or dict str -> PCAModel
        With several, each is fitted and the one with the smallest RMS is returned;
        ``model_errors`` holds every model's RMS (px).
    definition : LandmarkDefinition
    weights : (68,) float or dict group -> weight, optional
        Per-landmark weights (default :func:`facegeo.landmarks.landmark_weights`).
    prior : float, mm^2
        Tikhonov weight on the standard-normal coefficients (see module docstring).
    max_iterations : int
    tol : float, mm
        Converged when no landmark/candidate vertex moves more than ``tol`` and the jaw
        correspondences did not change.
    contour : "hull" | "outward" | "closest"
        Jaw matching rule (module docstring). Default ``"closest"``: on the rendered ground
        truth of ``render_tests/test_fit_ground_truth.py`` it gave the smallest residuals.
    refine_camera : bool
        Restricted camera by Levenberg-Marquardt (else closed-form affine -> nearest rotation);
        only for ``method="alternate"``.
    method : "lm" | "alternate"
        ``"lm"``: per pass, cameras and coefficients jointly by Levenberg-Marquardt (fast
        convergence); ``"alternate"``: the thesis's alternation (camera, jaw, closed form),
        which converges slowly because camera scale/pose and shape trade off.
    """
    x = check_landmarks("landmarks", landmarks)
    w = check_weights(weights)
    rows = landmark_rows(definition)
    if isinstance(models, PCAModel):
        models = {models.name or "model": models}
    if not isinstance(models, dict) or not models or not all(isinstance(m, PCAModel) for m in models.values()):
        raise InputError("models: expected a PCAModel or a non-empty dict of PCAModels")
    if prior < 0:
        raise InputError(f"prior: expected a non-negative weight, got {prior}")
    best = None
    errors = {}
    for name, model in models.items():
        photo, c, it, conv, shape_c = _fit_pca(x, model, rows, w, float(prior), int(max_iterations),
                                               float(tol), contour, refine_camera, method)
        rms = float(np.sqrt(np.mean(photo.residuals(shape_c) ** 2)))
        errors[name] = rms
        if best is None or rms < best[0]:
            best = (rms, name, model, photo, c, it, conv)
    _, name, model, photo, c, it, conv = best
    return finish(photo, model.shape(c), c, name, it, conv, errors)
