"""The fitting engine shared by every fit: landmark rows, per-photo state, Levenberg-Marquardt over
cameras and coefficients, the thesis's alternation, normal equations.

Energy (coefficients ``theta``; for a PCA model the standard-normal coefficients ``c``)::

    E(cameras, theta) = 1/2 sum_p sum_k w_k |P_p(X_pk(theta)) - x_pk|^2 / s_p^2 + 1/2 |R theta - r|^2

with ``P_p`` photo ``p``'s weak-perspective projection to pixels, ``s_p`` its scale (held at its
value at the start of each solve, so the data term is in model millimetres and a prior in mm^2
does not depend on the image resolution) and the prior given as rows ``R`` and right-hand side
``r``. A fit describes its model per photo by ``linear[p]``: ``(mean_c (q, 3), jac_c (q, 3, d))``
for a model linear in ``theta`` (``X = mean_c + jac_c theta`` at the candidate rows), or a
callable ``f(theta, rows) -> (X (r, 3), dX/dtheta (r, 3, d))``. Only the landmark and
contour-candidate rows of the model (:class:`LandmarkRows`) are touched inside the loop.

Solvers (``method=`` of :func:`alternate`):

- ``"lm"``: a first Levenberg-Marquardt solve (:func:`lm_solve`) of cameras (rotation, scale, 2D
  translation) and coefficients together on the inner landmarks, from the closed-form affine
  camera of the mean shape; then the same with all landmarks, re-matching the jaw
  (:mod:`facegeo.fit.contour`) after every accepted step, until the correspondences stop
  changing (a return to an earlier correspondence ends it too).
- ``"alternate"``: the thesis's alternation (camera by LM, jaw matching, closed-form
  coefficients from :func:`normal_equations`); it converges slowly because camera scale/pose and
  shape trade off.

Prior units (issue 13). The fits take their prior weights ``lambda`` dimensionless, on
coefficients in standard deviations of the model, and hand the solver ``lambda * S`` with
``S = prior_scale(...) = W L^2``: ``W = sum_k w_k`` the total landmark weight and ``L^2`` the mean
squared distance (mm^2) of the model's mean landmark vertices from their centroid. Dividing the
whole energy by ``S`` shows what ``lambda`` means::

    E / S = 1/2 (1/W) sum_k w_k |r_k / (s L)|^2 + lambda/2 |c|^2

a weighted mean squared landmark residual measured in units of the face's landmark radius,
against the squared Mahalanobis norm of the coefficients. As a Gaussian MAP estimate,
``lambda = sigma^2 / (W L^2)`` with ``sigma`` the (noise + model misfit) residual in mm per
landmark coordinate; ``lambda`` does not change when the weights are all scaled, when the model is
given in other length units, or between models of faces of other sizes or with other numbers of
components. (The corpus's old mm^2 priors are ``lambda`` times its ``S``, about 1.6e5 with the
mouth at 2 and 1.3e5 with uniform weights.)
"""

from __future__ import annotations

import math
import warnings
import weakref

import numpy as np

from ..camera import WeakPerspective
from ..errors import InputError, UnknownNameError
from ..landmarks.definition import N_JAW, N_LANDMARKS, LandmarkDefinition, landmark_weights
from ..validate import check_array, check_point_spread, point_spread
from .cameras import camera_from_params, camera_params, estimate_camera, projection_rows, refine_camera
from . import contour as _jaw_rules
from .contour import check_contour, jaw_metric, match_jaw
from .results import FitResult, mahalanobis

__all__ = ["LandmarkRows", "landmark_rows", "prior_scale", "check_landmarks", "degenerate_camera", "MIN_SCALE_RATIO",
           "check_weights", "Photo", "normal_equations",
           "linear_shape", "solve_spd", "finish", "camera_matrix", "lm_solve", "solve_inner_first", "alternate"]

_RTOL = 1e-6     # LM stops when the cost drops by less than this fraction
_XTOL = 1e-8     # or the step is this small relative to the parameters
_MU_MAX = 1e12   # LM gives up raising the damping beyond this


# ----------------------------------------------------------------------------- rows and inputs

class LandmarkRows:
    """The small vertex set the fit works on: inner landmark vertices + jaw candidates.

    ``cand`` (q,) vertex ids; ``inner`` (51,) rows of ``cand``; ``contour_pad`` (17, kmax)
    rows (ragged lists padded with their last entry); ``contour_all`` rows of every candidate;
    ``frontal`` (68,) the rows of a frontal start (first candidate per jaw landmark);
    ``xyz`` (3q,) rows of a flattened shape. ``outline``, optional: an ordered strip of vertex paths
    (front of the face outwards, like the jaw candidates) that samples the jaw outline more densely
    (:func:`facegeo.fit.contour.outline_strip`); its vertices join ``cand`` and ``outline_pad`` (p, kmax)
    holds their rows (None without one), which the ``"silhouette"`` rule reads.
    """

    def __init__(self, definition: LandmarkDefinition, outline=None):
        if not isinstance(definition, LandmarkDefinition):
            raise InputError(f"definition: expected a LandmarkDefinition, got {type(definition).__name__}")
        self.definition = definition
        self.cand = np.unique(np.concatenate([definition.inner, *definition.contour, *(outline or ())]))
        pos = {int(v): i for i, v in enumerate(self.cand)}
        self.inner = np.array([pos[int(v)] for v in definition.inner])
        pad = lambda paths: np.stack([np.concatenate([c, np.full(max(map(len, paths)) - len(c), c[-1])]) for c in paths])
        lists = [np.array([pos[int(v)] for v in c]) for c in definition.contour]
        self.contour_pad = pad(lists)
        self.outline_pad = None if outline is None else pad([np.array([pos[int(v)] for v in c]) for c in outline])
        self.contour_all = np.unique(self.contour_pad)
        self.frontal = np.concatenate([[c[0] for c in lists], self.inner])
        self.xyz = (3 * self.cand[:, None] + np.arange(3)).ravel()

    def check_vertices(self, n_vertices: int):
        if self.cand.max() >= n_vertices:
            raise InputError(f"landmark definition uses vertex {self.cand.max()}, model has {n_vertices}")


_ROWS_CACHE: dict[int, tuple] = {}


def prior_scale(means, rows: LandmarkRows, weights) -> float:
    """``S = W L^2`` (mm^2) that turns a dimensionless prior weight into the solver's (module docstring).

    Parameters
    ----------
    means : sequence of (n, 3) or (3n,) float, mm
        Mean shapes of the models of one fit (``L^2`` is averaged over them, so every model of a
        model selection gets the same prior).
    rows : LandmarkRows
    weights : (68,) float
        Per-landmark weights of the fit (``W`` = their sum).
    """
    l2 = []
    for m in means:
        pts = np.asarray(m, dtype=np.float64).reshape(-1, 3)[rows.cand[rows.frontal]]
        l2.append(np.mean(np.sum((pts - pts.mean(0)) ** 2, axis=1)))
    return float(np.sum(weights) * np.mean(l2))


def landmark_rows(definition: LandmarkDefinition) -> LandmarkRows:
    """Cached :class:`LandmarkRows` of a definition."""
    hit = _ROWS_CACHE.get(id(definition))
    if hit is not None and hit[0]() is definition:
        return hit[1]
    rows = LandmarkRows(definition)
    _ROWS_CACHE[id(definition)] = (weakref.ref(definition), rows)
    return rows


MIN_SCALE_RATIO = 0.25
"""A fit whose projected landmarks spread less than this fraction of the given landmarks' spread
has collapsed (a degenerate camera): it is reported as not converged, with a warning."""


def check_landmarks(name: str, landmarks) -> np.ndarray:
    """``(68, 2)`` float64 landmarks, refused when degenerate (:func:`facegeo.validate.check_point_spread`)."""
    return check_point_spread(name, check_array(name, landmarks, (N_LANDMARKS, 2)))


def degenerate_camera(camera: WeakPerspective, landmarks, projected, coefficients) -> str | None:
    """Why a finished fit's camera is degenerate, or None when it is not.

    Raises :class:`InputError` for non-finite camera parameters or coefficients; returns a note
    when the projected landmark vertices ``projected (68, 2)`` spread less than
    :data:`MIN_SCALE_RATIO` of the landmarks' spread (e.g. a scale of 1e-16 px/mm).
    """
    params = [float(v) for v in (camera.scale, camera.yaw, camera.pitch, camera.roll, camera.tx, camera.ty)]
    if not (all(map(math.isfinite, params)) and np.isfinite(coefficients).all()):
        raise InputError(f"the fit diverged: non-finite camera {params} or coefficients")
    ratio = point_spread(projected)[0] / point_spread(landmarks)[0]
    if not camera.scale > 0 or ratio < MIN_SCALE_RATIO:
        return (f"degenerate camera: scale {camera.scale:.3g} px/mm puts the fitted landmarks at {ratio:.3g} x the "
                f"given landmarks' spread (at least {MIN_SCALE_RATIO:g} expected); the fit is marked not converged")
    return None


def check_weights(weights) -> np.ndarray:
    """``(68,)`` per-landmark weights from ``None`` (the thesis's), a group -> weight dict or an array."""
    if weights is None:
        return landmark_weights()
    if isinstance(weights, dict):
        return landmark_weights(weights)
    w = check_array("weights", weights, (N_LANDMARKS,))
    if np.any(w < 0):
        raise InputError("weights: expected non-negative values")
    return w


# ----------------------------------------------------------------------------- one photo

class Photo:
    """Per-image state of a fit: landmarks ``x`` (68, 2) px, weights ``w`` (68,), camera, and ``sel``
    (68,) the row of ``rows.cand`` each landmark sits on (jaw rows from :func:`match_jaw`)."""

    def __init__(self, landmarks, weights, rows: LandmarkRows, contour: str, refine: bool):
        self.x = landmarks
        self.w = weights
        self.rows = rows
        self.contour = check_contour(contour)
        self.refine = refine
        self.sel = rows.frontal.copy()             # (68,) rows of cand per landmark
        self.seen: set = set()
        self.camera: WeakPerspective | None = None
        self.metric = jaw_metric(landmarks, contour)   # (17, 2, 2) jaw residual matrices or None (point)

    def update(self, shape_c: np.ndarray) -> bool:
        """Camera for the current ``(q, 3)`` candidate shape, then jaw matching; True if the jaw changed."""
        pts = shape_c.take(self.sel, axis=0)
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
        point keeps its vertex unless the new one is strictly better; returning to an earlier
        correspondence (a cycle) keeps the current one and counts as no change, so the outer
        loop ends.
        """
        m = self.camera.matrix if matrix is None else matrix
        proj = shape_c @ m[:2, :3].T + m[:2, 3]
        jaw = match_jaw(proj, self.x, self.rows, self.contour, previous=self.sel[:N_JAW])
        if not (jaw != self.sel[:N_JAW]).any():
            return False
        key = jaw.tobytes()
        if key in self.seen:
            return False
        self.seen.add(key)
        self.sel[:N_JAW] = jaw
        if self.metric is not None and _jaw_rules.OUTLINE_NORMAL == "fit":     # normals of the fitted outline
            self.metric = jaw_metric(np.concatenate([proj[jaw], self.x[N_JAW:]]), self.contour)
        return True

    def project(self, shape_c: np.ndarray) -> np.ndarray:
        m = self.camera.matrix
        return shape_c @ m[:2, :3].T + m[:2, 3]

    def normal_equations(self, mean_c: np.ndarray, jac_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`normal_equations` at this photo's camera and correspondences (``(q, ...)`` inputs)."""
        return normal_equations(self.camera, self.x, self.w, mean_c[self.sel], jac_c[self.sel], jaw_metric=self.metric)

    def residuals(self, shape_c: np.ndarray) -> np.ndarray:
        """(68,) px distances of the projected landmark vertices of ``shape_c`` (q, 3) to the landmarks."""
        return np.linalg.norm(self.project(shape_c).take(self.sel, axis=0) - self.x, axis=1)


# ----------------------------------------------------------------------------- linear algebra

def normal_equations(camera: WeakPerspective, landmarks, weights, mean_sel, jac_sel, *, jaw_metric=None):
    """Data-term normal equations ``(H (d, d), g (d,))`` for ``X_k = mean_sel[k] + jac_sel[k] @ theta``.

    With ``P`` the camera's ``(2, 3)`` linear part divided by its scale ``s`` and ``t`` its
    translation, ``A_k = P jac_k`` and ``b_k = (x_k - t) / s - P mean_k`` (mm):
    ``H = sum_k w_k A_k^T A_k``, ``g = sum_k w_k A_k^T b_k``; the minimiser of
    ``1/2 sum_k w_k |project(X_k) - x_k|^2 / s^2 + prior terms`` solves ``(H + H_prior) theta = g + g_prior``.

    Parameters
    ----------
    landmarks : (K, 2) px; weights : (K,); mean_sel : (K, 3) mm; jac_sel : (K, 3, d) mm
    jaw_metric : (17, 2, 2) or None
        The jaw rows' residual matrices ``M_k`` (:func:`facegeo.fit.contour.jaw_metric`): ``A_k`` and
        ``b_k`` of the first 17 rows become ``M_k A_k`` and ``M_k b_k``.
    """
    m = camera.matrix[:2, :3] / camera.scale
    a = np.einsum("ij,kjd->kid", m, jac_sel)
    b = (landmarks - camera.matrix[:2, 3]) / camera.scale - mean_sel @ m.T
    if jaw_metric is not None:
        a, b = _outline_rows(jaw_metric, a), _outline_rows(jaw_metric, b)
    aw = a * np.asarray(weights)[:, None, None]
    return np.einsum("kid,kie->de", aw, a), np.einsum("kid,ki->d", aw, b)


def _outline_rows(metric: np.ndarray | None, arr: np.ndarray) -> np.ndarray:
    """``arr`` (K, 2, ...) with its first 17 rows (the jaw) multiplied by ``metric`` (17, 2, 2) (a copy),
    or ``arr`` itself when ``metric`` is None (point residuals): the point-to-outline jaw residual
    ``M_k r_k`` and its Jacobian ``M_k J_k`` (:func:`facegeo.fit.contour.jaw_metric`)."""
    if metric is None:
        return arr
    out = arr.copy()
    out[:N_JAW] = np.einsum("kij,kj...->ki...", metric, arr[:N_JAW])
    return out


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


_DPOSV: list = []


def _posv(a, b, overwrite_a=False):
    """LAPACK ``dposv`` (Cholesky solve of a symmetric positive definite system): ``(c, x, info)``."""
    if not _DPOSV:                  # scipy.linalg loads on first use (its import is slow), then stays at hand
        from scipy.linalg import lapack

        _DPOSV.append(lapack.dposv)
    return _DPOSV[0](a, b, overwrite_a=overwrite_a)


def finish(photo: Photo, vertices: np.ndarray, coefficients, name: str, iterations: int,
           converged: bool, model_errors=None, *, sd_coefficients=None) -> FitResult:
    """Build a FitResult from a photo's final state and the full ``(n, 3)`` mesh.

    ``sd_coefficients``: the shape's coefficients in standard deviations of its model, for the
    Mahalanobis norm and the implausible-fit flag (:func:`facegeo.fit.results.mahalanobis`).
    """
    rows = photo.rows
    shape_c = vertices.take(rows.cand, axis=0)
    res = photo.residuals(shape_c)
    vimg = photo.camera.project(vertices)
    note = degenerate_camera(photo.camera, photo.x, photo.project(shape_c).take(photo.sel, axis=0), coefficients)
    if note:
        warnings.warn(note, RuntimeWarning, stacklevel=3)
    norm, limit, flag = (float("nan"), float("nan"), False) if sd_coefficients is None else mahalanobis(sd_coefficients)
    return FitResult(photo.camera, np.asarray(coefficients, dtype=np.float64), name, vertices, vimg,
                     rows.cand[photo.sel].astype(np.int64), res, float(np.sqrt(np.mean(res ** 2))),
                     int(iterations), bool(converged) and note is None, dict(model_errors or {}), norm, limit, flag)


def camera_matrix(cp) -> np.ndarray:
    """``(2, 4)`` affine camera of the parameters ``(yaw, pitch, roll, log scale, tx, ty)``
    (:func:`facegeo.fit.cameras.camera_params`), as ``WeakPerspective.matrix[:2]``.

    Written out element by element: it sits in the innermost loop of :func:`lm_solve`.
    """
    cy, sy, c_p, s_p, cr, sr = (math.cos(cp[0]), math.sin(cp[0]), math.cos(cp[1]), math.sin(cp[1]),
                                math.cos(cp[2]), math.sin(cp[2]))
    s = math.exp(cp[3])
    # rows 0 and 1 of Rz Rx Ry, the second negated (image y down)
    return np.array([[s * (cr * cy - sr * s_p * sy), -s * sr * c_p, s * (cr * sy + sr * s_p * cy), cp[4]],
                     [-s * (sr * cy + cr * s_p * sy), -s * cr * c_p, -s * (sr * sy - cr * s_p * cy), cp[5]]])


# ----------------------------------------------------------------------------- Levenberg-Marquardt

class _LMProblem:
    """Residuals, normal equations and jaw re-matching of :func:`lm_solve` over the parameter vector
    ``p = [camera_1 (6), ..., camera_P (6), theta (d)]``.

    The cameras' translations are solved for as the image position of each photo's landmark
    centroid (at the start), not of the model origin: a pitch about the origin (near the ears)
    moves the face almost like a vertical shift, a near-degenerate pair that makes the solve
    creep along a valley. Points relative to the centroid decouple them; the optimum is the same.
    """

    def __init__(self, photos: list, linear: list, prior_rows, prior_rhs, theta0: np.ndarray):
        self.photos, self.linear = photos, linear
        n_p = len(photos)
        self.npar = 6 * n_p + len(theta0)
        self.theta = slice(6 * n_p, self.npar)
        # per-photo residual weights sqrt(w) / s as (k, 2), the scale held at its value at the start
        self.sws = [np.repeat(np.sqrt(ph.w) / ph.camera.scale, 2).reshape(-1, 2) for ph in photos]
        self.offsets = [0]
        for ph in photos:
            self.offsets.append(self.offsets[-1] + 2 * len(ph.x))
        n_data = self.offsets[-1]
        self.every = np.arange(len(photos[0].rows.cand)) if photos else None
        # the prior enters through its normal equations (the same J^T J and J^T r as its rows would give)
        self.prior_rows = np.asarray(prior_rows, dtype=np.float64)
        self.prior_rhs = np.asarray(prior_rhs, dtype=np.float64)
        # a square diagonal prior (the single fits' ridge) gives a diagonal J^T J block: kept as its diagonal
        pr = self.prior_rows
        d = np.diagonal(pr) if pr.ndim == 2 and pr.shape[0] == pr.shape[1] else None
        self.prior_diag = None
        if d is not None and np.count_nonzero(pr) == np.count_nonzero(d):
            self.prior_diag = d
            self.hp_diag = d * d
            self.hp = None                           # not needed: normal() adds hp_diag
            self.gp = d * self.prior_rhs
        else:
            self.hp_diag = None
            self.hp = pr.T @ pr
            self.gp = pr.T @ self.prior_rhs
        self.jac = np.zeros((n_data, self.npar))     # data rows; every photo fills only its own blocks
        for i, sw in enumerate(self.sws):            # the translation columns: constant (normal() redoes outline rows)
            blk = self.jac[self.offsets[i]:self.offsets[i + 1]].reshape(-1, 2, self.npar)
            blk[:, 0, 6 * i + 4] = sw[:, 0]
            blk[:, 1, 6 * i + 5] = sw[:, 1]
        self.r = np.empty(n_data)
        self.cache: dict = {}
        self.last = (None, None, None, None)
        th0 = np.asarray(theta0, dtype=np.float64)
        self.centres = [self._raw_model_at(i, th0, ph.sel)[0].mean(0) for i, ph in enumerate(photos)]

    def _raw_model_at(self, i, th, rows):
        lin = self.linear[i]
        if callable(lin):
            return lin(th, self.every if rows is None else rows)
        key = (i, None if rows is None else rows.tobytes())   # None: every candidate (jaw re-matching)
        hit = self.cache.get(key)
        if hit is None:
            mean, jx = (lin[0], lin[1]) if rows is None else (lin[0].take(rows, axis=0), lin[1].take(rows, axis=0))
            jx = np.ascontiguousarray(jx)
            hit = self.cache[key] = (mean, jx, jx.reshape(-1, jx.shape[2]))   # 2-D: faster matrix-vector
        return hit[0] + (hit[2] @ th).reshape(hit[0].shape), hit[1]

    def model_at(self, i, th, rows):
        """Photo ``i``'s model points at ``rows`` (None: every candidate) relative to its centroid, and dX/dtheta."""
        X, jx = self._raw_model_at(i, th, rows)
        return X - self.centres[i], jx

    def start(self, theta0) -> np.ndarray:
        """The parameter vector of the photos' cameras (translation of the centroid) and ``theta0``."""
        p = np.concatenate([*(camera_params(ph.camera) for ph in self.photos), theta0])
        for i in range(len(self.photos)):
            p[6 * i + 4:6 * i + 6] += camera_matrix(p[6 * i:6 * i + 6])[:, :3] @ self.centres[i]
        return p

    def cost(self, p) -> float:
        """Data residuals (into ``self.r``) and the total cost at ``p``."""
        th = p[self.theta]
        points, cams = [], []
        for i, ph in enumerate(self.photos):
            X, jx = self.model_at(i, th, ph.sel)
            points.append((X, jx))
            m = camera_matrix(p[6 * i:6 * i + 6])
            cams.append(m)
            res = (X @ m[:, :3].T + m[:, 3] - ph.x) * self.sws[i]
            self.r[self.offsets[i]:self.offsets[i + 1]] = (res if ph.metric is None else _outline_rows(ph.metric, res)).ravel()
        # normal() and rematch() at this p reuse the points and cameras
        self.last = (p, [ph.sel.tobytes() for ph in self.photos], points, cams)
        rp = (self.prior_rows @ th if self.prior_diag is None else self.prior_diag * th) - self.prior_rhs
        return float(self.r @ self.r + rp @ rp)

    def normal(self, p):
        """``(J^T J, J^T r)`` at ``p`` (``self.r`` must hold the residuals at ``p``)."""
        th, tb, npar = p[self.theta], self.theta, self.npar
        last_p, last_sel, points, _ = self.last
        for i, ph in enumerate(self.photos):
            cp = p[6 * i:6 * i + 6]
            if last_p is p and last_sel[i] == ph.sel.tobytes():
                X, jx = points[i]                  # the model points of the last cost() call, at this p
            else:
                X, jx = self.model_at(i, th, ph.sel)
            k = len(X)
            mats = projection_rows(cp[0], cp[1], cp[2], math.exp(cp[3]))
            xm = (X @ mats.reshape(8, 3).T).reshape(k, 4, 2)   # d/dangles, and R X (= d/dlog s)
            sw = self.sws[i]
            blk = self.jac[self.offsets[i]:self.offsets[i + 1]].reshape(k, 2, npar)
            blk[:, :, 6 * i:6 * i + 4] = xm.transpose(0, 2, 1) * sw[:, :, None]
            blk[:, :, tb] = self._theta_block(i, ph.sel, jx, mats[3], sw)
            if ph.metric is not None:                # the outline rows mix the two rows, translations included:
                blk[:N_JAW, 0, 6 * i + 4] = sw[:N_JAW, 0]   # restore the unmixed columns (the last call mixed them)
                blk[:N_JAW, 1, 6 * i + 4] = 0.0
                blk[:N_JAW, 0, 6 * i + 5] = 0.0
                blk[:N_JAW, 1, 6 * i + 5] = sw[:N_JAW, 1]
                blk[:N_JAW] = _outline_rows(ph.metric, blk[:N_JAW])
        jtj = self.jac.T @ self.jac
        if self.hp_diag is None:
            jtj[tb, tb] += self.hp
        else:
            jtj.ravel()[(npar + 1) * tb.start::npar + 1] += self.hp_diag   # the theta block's diagonal (a view)
        jtr = self.jac.T @ self.r
        jtr[tb] += (self.hp @ th if self.hp_diag is None else self.hp_diag * th) - self.gp
        return jtj, jtr

    def _theta_block(self, i, rows, jx, rot, sw):
        """``(k, 2, d)`` coefficient columns of photo ``i``'s Jacobian, ``rot (2, 3) @ jx (k, 3, d)`` weighted by
        ``sw (k, 2)``; for a linear model one ``(2, 3) x (3, k d)`` product on a cached weighted layout."""
        if callable(self.linear[i]):
            return np.matmul(rot, jx) * sw[:, :, None]
        key = ("theta", i, rows.tobytes())
        jt = self.cache.get(key)
        if jt is None:          # sw's two columns are equal (one weight per landmark)
            jt = self.cache[key] = np.ascontiguousarray((jx * sw[:, :1, None]).transpose(1, 0, 2)).reshape(3, -1)
        return (rot @ jt).reshape(2, len(jx), -1).transpose(1, 0, 2)

    def rematch(self, p) -> bool:
        """Every photo's jaw re-matched at ``p``; True if any changed."""
        th = p[self.theta]
        changed = False
        for i, ph in enumerate(self.photos):
            m = self.last[3][i] if self.last[0] is p else camera_matrix(p[6 * i:6 * i + 6])
            changed |= ph.rematch(self.model_at(i, th, None)[0], m)
        return changed

    def store(self, p) -> np.ndarray:
        """Write the cameras of ``p`` back into the photos (translation of the origin again); ``theta``."""
        for i, ph in enumerate(self.photos):
            cp = p[6 * i:6 * i + 6].copy()
            cp[4:6] -= camera_matrix(cp)[:, :3] @ self.centres[i]
            ph.camera = camera_from_params(cp)
        return p[self.theta]


def _damped_step(problem: _LMProblem, p, cost, mu, jtj, jtr):
    """One accepted (or the last tried) damped Gauss-Newton step: ``(step, p + step, its cost, mu)``.

    The damping ``mu`` grows tenfold while the system is not positive definite or the step does not
    lower the cost, up to :data:`_MU_MAX`; afterwards ``problem.r`` holds the residuals at ``p + step``.
    """
    n = len(jtj)
    diag = np.maximum(jtj.diagonal(), 1e-12)
    while True:
        a = jtj.copy()
        a.ravel()[::n + 1] += mu * diag                     # the diagonal (a view)
        _, step, info = _posv(a, -jtr, overwrite_a=True)   # Cholesky: a is positive definite
        if info != 0 or not math.isfinite(float(step @ step)):
            if mu > _MU_MAX:                                  # give up: no step
                step = np.zeros(len(diag))
            else:
                mu *= 10
                continue
        q = p + step
        cq = problem.cost(q)
        if cq <= cost or mu > _MU_MAX:
            return step, q, cq, mu
        mu *= 10


def _gain_damping(mu, cost, new_cost, step, jtj, jtr) -> float:
    """Damping after an accepted step from the gain ratio (actual / predicted decrease, Nielsen's rule).

    Near-degenerate directions (pitch, vertical shift and shape trade off) otherwise make
    Gauss-Newton steps overshoot and oscillate, accepted but with little gain.
    """
    predicted = -float(step @ (2 * jtr + jtj @ step))
    rho = (cost - new_cost) / predicted if predicted > 0 else 0.0
    return max(mu * max(1 / 3, 1 - (2 * rho - 1) ** 3), 1e-12)


def lm_solve(photos: list, linear: list, prior_rows: np.ndarray, prior_rhs: np.ndarray,
             theta0: np.ndarray, *, rematch: bool = False, max_iterations: int = 100, rtol: float = _RTOL) -> np.ndarray:
    """Levenberg-Marquardt over every photo's camera (rotation, scale, translation) and the
    shared coefficients ``theta``.

    Minimises ``sum_p sum_k w_k |P_p(X_pk) - x_pk|^2 / s_p^2 + |prior_rows theta - prior_rhs|^2``
    with ``X_p`` from ``linear[p]`` (module docstring) at each photo's correspondences, ``s_p`` the
    photo's camera scale at the start, held fixed (so the data term is in mm). With ``rematch``
    the jaw correspondences are re-matched after every accepted step (:meth:`Photo.rematch`), else
    they stay fixed. Stops when the cost drops by less than a fraction ``rtol`` (default 1e-6) or the step is
    tiny. Updates ``photo.camera`` in place and returns ``theta``.
    """
    problem = _LMProblem(photos, linear, prior_rows, prior_rhs, theta0)
    p = problem.start(theta0)
    cost = problem.cost(p)
    mu = 1e-3
    for _ in range(max_iterations):
        # problem.r holds the residuals at p here: the last cost call was at p (start, accepted
        # try, or after re-matching)
        jtj, jtr = problem.normal(p)
        step, q, cq, mu = _damped_step(problem, p, cost, mu, jtj, jtr)
        if cq > cost:
            break
        done = (cost - cq) <= rtol * max(cost, 1e-30) or math.sqrt(step @ step) <= _XTOL * (math.sqrt(p @ p) + _XTOL)
        mu = _gain_damping(mu, cost, cq, step, jtj, jtr)
        p, cost = q, cq
        if rematch and problem.rematch(p):
            cost = problem.cost(p)
            done = False
        if done:
            break
    return problem.store(p)


# ----------------------------------------------------------------------------- outer loops

def solve_inner_first(photos: list, linear: list, prior_rows, prior_rhs, theta, rtol: float = _RTOL) -> np.ndarray:
    """A short :func:`lm_solve` (5 iterations) on the inner landmarks alone (jaw weights 0), so the jaw
    is then matched on a sensible shape (else a wrong first match can pull the shape onto itself and
    stay, as in ICP). The photos keep their full weights afterwards; returns ``theta``."""
    full_w = [ph.w for ph in photos]
    for ph in photos:
        ph.w = ph.w.copy()
        ph.w[:N_JAW] = 0.0
    theta = lm_solve(photos, linear, prior_rows, prior_rhs, theta, max_iterations=5, rtol=rtol)
    for ph, w in zip(photos, full_w):
        ph.w = w
    return theta


def _closed_form(photos: list, linear: list, hp: np.ndarray, gp: np.ndarray) -> np.ndarray:
    """The coefficients for the photos' current cameras and correspondences (normal equations)."""
    h, g = hp.copy(), gp.copy()
    for ph, (m, j) in zip(photos, linear):
        hh, gg = ph.normal_equations(m, j)
        h += hh
        g += gg
    return solve_spd(h, g)


def alternate(photos: list, linear: list, prior_rows: np.ndarray, prior_rhs: np.ndarray,
              theta0: np.ndarray, *, max_iterations: int, tol: float, method: str, warm: bool = False,
              rtol: float = _RTOL):
    """Outer loop of the linear-model fits: cameras, jaw correspondences, coefficients.

    ``method="lm"``: a solve on the inner landmarks (:func:`solve_inner_first`), then one
    :func:`lm_solve` with jaw re-matching after each accepted step: it ends with the correspondences
    of its final parameters, solved for exactly, so converged. ``method="alternate"`` (thesis Algorithm 6): camera by
    LM, jaw matching, closed-form coefficients, one after the other; converged when the
    correspondences stop changing and no candidate vertex moves more than ``tol`` mm.
    ``warm``: the photos already hold cameras and jaw correspondences (an earlier fit's) and
    ``theta0`` is a start near the optimum: the first closed-form camera and the inner-landmark
    solve are skipped (``method="lm"`` only; a model selection's warm-started candidates).
    ``rtol``: :func:`lm_solve`'s relative cost tolerance (``method="lm"``). Returns ``(theta, iterations, converged)``.
    """
    if method not in ("lm", "alternate"):
        raise UnknownNameError(f"method: unknown {method!r}; known: lm, alternate")
    theta = np.asarray(theta0, dtype=np.float64).copy()
    warm = bool(warm) and method == "lm" and all(ph.camera is not None for ph in photos)
    if not warm:
        shapes = [linear_shape(m, j, theta) for m, j in linear]
        for ph, sc in zip(photos, shapes):
            ph.update(sc)                           # closed-form camera from the inner points + jaw
    if method == "alternate":
        hp = prior_rows.T @ prior_rows
        gp = prior_rows.T @ prior_rhs
    converged = False
    it = 0
    if method == "lm" and not warm:
        theta = solve_inner_first(photos, linear, prior_rows, prior_rhs, theta, rtol)
        shapes = [linear_shape(m, j, theta) for m, j in linear]
        for ph, sc in zip(photos, shapes):
            ph.rematch(sc)
    for it in range(1, max_iterations + 1):
        if method == "lm":
            # lm_solve re-matches the jaw after every accepted step, so it ends with every photo's
            # correspondences those of its final camera and coefficients, which it solved for exactly:
            # converged (re-matching again here changed nothing but rounding)
            theta = lm_solve(photos, linear, prior_rows, prior_rhs, theta, rematch=True, rtol=rtol)
            converged = True
            break
        if it > 1:
            for ph, sc in zip(photos, shapes):
                ph.update(sc)
        theta = _closed_form(photos, linear, hp, gp)
        new = [linear_shape(m, j, theta) for m, j in linear]
        step = max(float(np.max(np.abs(a - b))) for a, b in zip(new, shapes))
        shapes = new
        if step < tol:
            converged = True
            break
    if method == "alternate":
        for ph, sc in zip(photos, shapes):
            if ph.refine:
                ph.camera = refine_camera(ph.x, sc[ph.sel], ph.camera, ph.w)
    return theta, it, converged
