"""Video fit (thesis chapter 4, Algorithm 8): one identity for the clip, an expression and a camera per frame.

Energy over the frames ``t`` with landmarks (``found``), in mm^2 like every fit here
(:mod:`facegeo.fit._solver`)::

    E = 1/2 sum_t sum_k w_k |P_t X_tk(gamma, b_t) - x_tk|^2 / s_t^2                      (data)
      + 1/2 S F' lambda_gamma |R_gamma gamma - r_gamma|^2 + 1/2 S lambda_b sum_t |D (b_t - mu_b)|^2   (prior)
      + 1/2 S sum_t (lambda_1 |D (b_t+1 - b_t)|^2 + lambda_2 |D (b_t+1 - 2 b_t + b_t-1)|^2)      (smooth)

with ``P_t`` frame ``t``'s weak-perspective projection, ``s_t`` a fixed reference scale per frame
(its first closed-form camera's: the data term is in model millimetres and does not change its
meaning while the cameras move), ``F'`` the number of frames with landmarks (the identity prior
counts once per frame, as in :func:`facegeo.fit.fit_joint_mixture`: its weight means what it means
for one photo, whatever the clip's length), ``S = prior_scale(...)`` the factor that makes every ``lambda``
dimensionless (:func:`facegeo.fit._solver.prior_scale`), and the model bilinear in ``(gamma, b_t)``:

- ``kind="tensor"`` (Eq. 4.1): ``X_t = mean + V x_b b_t x_gamma gamma`` with ``b_t = beta_t``;
  ``R_gamma``, ``D`` the inverse standard deviations of the training identities' / expressions'
  coefficients, ``r_gamma``, ``mu_b`` their means (Eqs. 4.4-4.6 with the Gaussian priors of
  :mod:`facegeo.fit.tensor`; Eq. 4.11 with ``lambda_gamma``, as corrected);
- ``kind="mixture"`` (the parametrisation of :mod:`facegeo.fit.mixture`, no style offset):
  ``X_t = m_n + S_n gamma + sum_e d_te (m_e - m_n + (S_e - S_n) gamma)``, ``b_t = d_t`` the
  non-neutral weights (the neutral's is ``1 - sum d_t``), ``D = I`` and ``mu_b = 0`` (towards the
  neutral face), the identity prior that of :func:`facegeo.fit.fit_joint_mixture` (mean over the
  expression models of ``|Q_e^T gamma|^2`` plus its ridge). The weights are not held in the convex
  range, but the prior carries a term on the weights outside it, ``1/2 S lambda_c sum_t (sum_e
  min(d_te, 0)^2 + min(1 - sum_e d_te, 0)^2)`` (``prior_bound``, :func:`_bound_terms`): zero for every
  convex mixture, quadratic outside. Without it real tracks drive the weights far outside [0, 1]
  (franck.webm 0-999: weights from -3.4 to 3.6, a sum of -5.9 of negative weights per frame) and the
  fit of cap12_edit.webm 0-999 walked for more than 30 iterations without converging; with the stored
  ``lambda_c`` (1e-4, chosen on the validation clips of ``benchmarks/eval_video_fit.py --bound``) it
  converges in 4 and the negative sum on franck falls to -2.9, at 2.3 % more landmark rms there.

Algorithm 8 (its steps 5 and 6 name identity and expression the other way round: a misprint):
each iteration (1) fits every frame's restricted camera (rotation, scale, 2D translation) by
Levenberg-Marquardt, (2) re-matches the jaw landmarks to the contour candidates
(:func:`facegeo.fit.contour.match_jaw`, ``contour`` rule, a point moves only to a strictly
closer candidate), (3) solves the identity in closed form (normal equations summed over the
frames) and (4) all expressions together in closed form: a block-pentadiagonal system
``(F E) x (F E)`` of bandwidth ``2 E`` (first- and second-difference operators ``H1``, ``H2``),
solved as the banded matrix it is (:func:`scipy.linalg.solveh_banded`, cost linear in the frames).
Each step minimises ``E`` over its variables or, for the cameras, accepts a frame's LM step only
when it lowers that frame's term, so the recorded energies never increase. The camera step is a
Levenberg-Marquardt iteration batched over the frames (6 parameters per frame, the
parametrisation of :mod:`facegeo.fit.cameras`, translation at the landmark centroid as in
:func:`~facegeo.fit._solver.lm_solve`): one :func:`~facegeo.fit._solver.lm_solve` call per frame
costs 0.7-3 ms, the batched step about 0.1 s for a thousand frames (both measured at a load of
about 8 on 2 cores; since session 10 it works on a few weighted moments per frame, about 30 ms). Besides Algorithm 8's four steps, each iteration tries one Levenberg-Marquardt
step in all unknowns together (:func:`_joint_step`, kept only when it lowers the energy; else the
exact identity step): the alternation alone creeps along the valley where camera scale and pose
trade off against shape (30 iterations left a 60-frame clip at 4.5 mm mesh error; with the joint
step it converges in about 15-20 to 2.8 mm). After an accepted joint step, which moves every camera and expression
as well, the next iteration skips step (1) and this one skips step (4) (from the second
iteration): there they lowered the energy by less than 0.01 %, at about a third of an iteration's cost.

The jaw correspondences make the fit an ICP-like alternation: with them held the joint step
converges in two or three steps, but every re-matching moves the optimum a little, and an outer
loop of (re-match, joint step) lowered the energy only by about half of what remained per
iteration (18 iterations on a 1000-frame clip). So after each accepted joint step up to
:data:`_CHORD_ROUNDS` cheap rounds follow, each a re-matching and a *chord* step (:func:`_chord_step`):
the same linear system, with the joint step's Jacobians and Cholesky factors (banded block and
Schur complement) kept, solved for the gradient at the current state; kept only when it lowers
the energy, and the rounds stop when one gains less than ``tol``. A round costs about a tenth of a
joint step; the fits stop after 4-5 iterations at lower energies than the 16-18 iterations of
the plain alternation. The re-matching itself skips the frames whose projected jaw moved less than
:data:`_REMATCH_PX` since their last re-matching, if that re-matching moved no point (in the late
rounds only a few frames still change their correspondences).

Real tracks (franck.webm, cap12_edit.webm; ``benchmarks/profile_video_fit_steps.py TRACK --trace``)
behave otherwise than the rendered clips: the models' expressions combine there with large weights of
opposite sign (mixture weights from -3.4 to 3.6 on franck 0-999) to reach a face the models do not span,
and the identity and those weights walk a long curved valley, data traded for prior. Holding the jaw
correspondences shortens it little (19 iterations instead of 24 on franck 0-999), and neither
helped (tried on these tracks, throw-away scripts): a straight extrapolation of an iteration's move
(the energy rises steeply off the valley), a line search on the joint step, the identity
extrapolated with the cameras and expressions re-solved; nor, on a 100-frame piece solved densely,
Anderson mixing of the iterates or Newton steps with the exact Hessian (indefinite there: the
damping ate the gain). What shortens it is walking the valley on a coarser
clip: a clip of at least :data:`COARSE_MIN_FRAMES` frames with landmarks starts from the fit of
every k-th of them (about :data:`COARSE_FRAMES`, tolerance :data:`COARSE_TOL`; :func:`_coarse_start`:
its identity, its expressions and cameras interpolated), which costs a tenth per iteration; the full
fit then needs 3-5 iterations on franck where it needed 13-24, and ends at energies as low or
lower. From a coarse start :data:`COARSE_CHORD_ROUNDS` chord rounds follow each joint step (not
:data:`_CHORD_ROUNDS`): the start is near the end, where a new linearisation buys more than further
rounds on the old one (on 300-frame validation clips, seeds 3000, both families and kinds, mean mesh
+ expression error: cold start 2.0577 mm in 34 iterations, coarse start with 8 rounds 2.0512 in 22,
with 3 rounds 2.0581 in 18; on franck 1000-1999 a quarter less CPU time; on the short clips of the
tests, 80 frames, neither a coarse start nor fewer rounds apply: 3 rounds everywhere raised the
test clips' mesh error by up to 10 %). Besides the relative energy change
(``tol``) the fit stops when an iteration moved the faces' landmark and contour vertices by less than
``mesh_tol`` (:data:`MESH_TOL` mm RMS, model space): chosen on the validation clips of
``benchmarks/eval_video_fit.py`` (seeds 3000, 80 frames, both families and kinds; 0 / 0.01 / 0.03 / 0.1
mm gave mean mesh + expression errors 2.0465 / 2.0465 / 2.0460 / 2.0484 mm and 41 / 41 / 38 / 33
iterations in all: the largest within 0.5 % of the energy rule alone).

Frames without landmarks (NaN) have no data term: their expressions follow from the smoothness
terms (a smooth interpolation of the neighbours), their cameras are interpolated linearly between
the nearest frames with landmarks (held at the ends).
"""

from __future__ import annotations

import warnings
import weakref
from dataclasses import dataclass, field

import numpy as np

from ..camera import WeakPerspective
from ..errors import InputError, UnknownNameError
from ..landmarks.definition import N_JAW, N_LANDMARKS, LandmarkDefinition
from ..models.tensor import TensorModel, build_tensor
from ..validate import MIN_ASPECT, MIN_SPREAD_PX, check_array, check_point_spread
from ._solver import check_weights, landmark_rows, prior_scale
from .contour import check_contour, match_jaw
from .defaults import TUNED, VIDEO_KIND, fit_defaults, resolve

__all__ = ["VideoFitResult", "fit_video", "identity_from_mesh", "expression_system", "VIDEO_KINDS"]

VIDEO_KINDS = ("tensor", "mixture")
_FLIP2 = np.array([1.0, -1.0])
_CAMERA_ITERATIONS = 4       # LM iterations of the camera step per outer iteration
_MU0 = 1e-3
_REMATCH_PX = 0.02         # a frame's jaw is re-matched again once it moved this far (px) or its last re-matching moved points
_CHORD_ROUNDS = 8          # chord steps (jaw re-matched, Jacobians kept) after each accepted joint step
MESH_TOL = 0.1               # mm: the default mesh_tol of fit_video (chosen on validation clips, see the docstring)
COARSE_MIN_FRAMES = 300      # clips with this many frames with landmarks start from a coarse clip's fit
COARSE_FRAMES = 100          # about this many frames in the coarse clip
COARSE_TOL = 1e-3            # the coarse fit's tolerance (it is only a start)
COARSE_MESH_TOL = 0.1        # and its mesh_tol (mm)
COARSE_CHORD_ROUNDS = 3      # chord rounds per joint step of a fit from a coarse start
_UNION_ROWS = 100            # project the matched jaw rows through their union up to this many distinct rows
_BOUND_ROUNDS = 5            # active-set solves of the expression step with the mixture weights' bound
_RIDGE = 1e-9                # relative ridge if a banded system is not positive definite


# ----------------------------------------------------------------------------- result

@dataclass(frozen=True)
class VideoFitResult:
    """Result of :func:`fit_video`.

    Attributes
    ----------
    kind : "tensor" | "mixture"
    identity : (I,) float64
        Identity coefficients (tensor ``gamma``; mixture: weights of the training identities).
    expressions : (F, E) float64
        Per frame: the tensor's ``beta_t``, or the mixture's weights of all ``E`` expressions
        (``names``, neutral first, summing to one).
    cameras : tuple of F WeakPerspective
    rms : (F,) float64, px
        Landmark RMS per frame (NaN where the frame had no landmarks).
    found : (F,) bool
        Frames that had landmarks (the others interpolated).
    energies : list of dict
        One per step and iteration: ``iteration``, ``step`` ("start", "camera", "contour",
        "identity", "expression"), ``total``, ``data``, ``smooth``, ``prior`` (mm^2, module docstring).
    iterations : int
    converged : bool
        The relative decrease of the energy over the last iteration fell below ``tol``, or its move
        of the faces below ``mesh_tol`` (:func:`fit_video`).
    model : TensorModel or dict of PCAModel
        What :meth:`vertices` rebuilds meshes with.
    names : tuple of str
        Mixture: the expressions' names in the columns' order; tensor: ().
    """

    kind: str
    identity: np.ndarray
    expressions: np.ndarray
    cameras: tuple
    rms: np.ndarray
    found: np.ndarray
    energies: list
    iterations: int
    converged: bool
    model: object = field(default=None, repr=False)
    names: tuple = ()

    def vertices(self, frame: int, *, identity=None, expression=None) -> np.ndarray:
        """Frame ``frame``'s mesh (n, 3) mm, model space; ``identity`` (I,) / ``expression`` (E,)
        replace the fitted ones (e.g. a magnified expression or another identity)."""
        f = _frame_index(frame, len(self.cameras))
        g = self.identity if identity is None else check_array("identity", identity, self.identity.shape)
        b = self.expressions[f] if expression is None else check_array("expression", expression,
                                                                        (self.expressions.shape[1],))
        base, basis = self._expression_basis(g)
        return (base + b @ basis).reshape(-1, 3)

    def _expression_basis(self, identity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(3n,)`` offset and ``(E, 3n)`` basis of the mesh for one identity: ``X(b) = base + b @ basis``.

        Both models are linear in the expression coefficients once the identity is fixed (tensor:
        the core contracted with ``gamma``; mixture: ``m_n + S_n gamma`` plus one column per
        expression, :func:`facegeo.fit.mixture_vertices`), so the basis is built once per identity
        (the clip's, and an edit's target) and every frame's mesh is one small product.
        """
        cache = self.__dict__.setdefault("_bases", {})
        key = identity.tobytes()
        if key not in cache:
            if len(cache) >= 4:
                cache.pop(next(iter(cache)))
            if self.kind == "tensor":
                m = self.model
                g = check_array("identity_coeffs", identity, (m.n_identity,))
                basis = np.einsum("vei,i->ev", m.core, g, optimize=True)
                cache[key] = (np.asarray(m.mean, float).ravel(), basis)
            else:
                from .joint import check_expression_models

                models = check_expression_models(self.model)
                neutral = models[self.names[0]]
                base = neutral.mean + neutral.training.T @ identity
                basis = np.zeros((len(self.names), base.size))
                for k, name in enumerate(self.names[1:], 1):
                    m = models[name]
                    basis[k] = m.mean - neutral.mean + (m.training - neutral.training).T @ identity
                cache[key] = (base, basis)
        return cache[key]

    def image_vertices(self, frame: int, **kw) -> np.ndarray:
        """Frame ``frame``'s mesh in image space, (n, 3): x, y px and depth (``cameras[frame].project``);
        keywords as :meth:`vertices`."""
        return self.cameras[_frame_index(frame, len(self.cameras))].project(self.vertices(frame, **kw))


def _frame_index(frame, n: int) -> int:
    try:
        f = int(frame)
    except (TypeError, ValueError):
        raise InputError(f"frame: expected an integer, got {frame!r}") from None
    if not -n <= f < n:
        raise InputError(f"frame: expected 0..{n - 1}, got {frame}")
    return f % n


# ----------------------------------------------------------------------------- the bilinear model

@dataclass
class _Bilinear:
    """``X(gamma, b) = a0 + a gamma + sum_e b_e (bb_e + c_e gamma)`` at the candidate rows, and its priors.

    ``a0 (q, 3)``, ``a (q, 3, I)`` or None, ``bb (q, 3, E)`` or None, ``c (q, 3, E, I)``;
    ``id_rows (r, I)``, ``id_rhs (r,)``: identity prior rows (dimensionless, times ``lambda S``);
    ``id_fixed (I, I)``: a prior added as is (mm^2, the mixture's ridge); ``ex_prec (E,)``,
    ``ex_mean (E,)``: expression prior precision and mean; ``gamma0``, ``b0``: the start.
    """

    a0: np.ndarray
    a: np.ndarray | None
    bb: np.ndarray | None
    c: np.ndarray
    id_rows: np.ndarray
    id_rhs: np.ndarray
    id_fixed: np.ndarray
    ex_prec: np.ndarray
    ex_mean: np.ndarray
    gamma0: np.ndarray
    b0: np.ndarray
    means: list
    bounded: bool = False
    last: tuple | None = field(default=None, repr=False)

    @property
    def n_identity(self) -> int:
        return self.c.shape[3]

    @property
    def n_expression(self) -> int:
        return self.c.shape[2]

    def deform(self, gamma):
        """``base (q, 3)`` and ``M (q, 3, E)`` with ``X = base + M b`` at this identity (the last one
        kept: the steps between two identity updates ask for the same; treat them as read-only)."""
        key = np.asarray(gamma, dtype=np.float64).tobytes()
        if self.last is None or self.last[0] != key:
            n_i = self.n_identity                  # one GEMV each (a stacked 4-D product is ~2x slower)
            base = self.a0 if self.a is None else self.a0 + (self.a.reshape(-1, n_i) @ gamma).reshape(self.a0.shape)
            m = (self.c.reshape(-1, n_i) @ gamma).reshape(self.c.shape[:3])
            self.last = (key, base, (m if self.bb is None else m + self.bb))
        return self.last[1], self.last[2]


def _tensor_parts(tensor: TensorModel, rows) -> _Bilinear:
    mean_c = tensor.mean[rows.xyz].reshape(-1, 3)
    core_c = np.ascontiguousarray(tensor.core[rows.xyz].reshape(len(rows.cand), 3, tensor.n_expression,
                                                                tensor.n_identity))
    mu_g, sd_g = tensor.identity_prior()
    mu_b, sd_b = tensor.expression_prior()
    return _Bilinear(mean_c, None, None, core_c, np.diag(1 / sd_g), mu_g / sd_g,
                     np.zeros((tensor.n_identity, tensor.n_identity)), 1 / sd_b ** 2, mu_b, mu_g.copy(),
                     tensor.neutral_coefficients, [tensor.mean])


def _mixture_parts(models: dict, names: list, rows) -> _Bilinear:
    from .joint import _RIDGE as JOINT_RIDGE, coefficient_map
    from .mixture import _mixture_parts as parts

    mdl = [models[n] for n in names]
    mean_n, jac_n, dd, gg = parts(mdl, rows)
    m = jac_n.shape[2]
    id_rows = np.vstack([np.sqrt(1.0 / len(mdl)) * coefficient_map(x).T for x in mdl])
    return _Bilinear(mean_n, jac_n, dd, np.ascontiguousarray(gg), id_rows, np.zeros(len(id_rows)),
                     JOINT_RIDGE * np.eye(m), np.ones(len(mdl) - 1), np.zeros(len(mdl) - 1), np.zeros(m),
                     np.zeros(len(mdl) - 1), [x.mean for x in mdl], bounded=True)


_TENSOR_CACHE: dict[int, tuple] = {}


def tensor_of_models(models: dict, neutral: str = "neutral") -> TensorModel:
    """The full-rank :class:`TensorModel` of per-expression models' training shapes (cached per model set).

    Row ``i`` of every model's training matrix is identity ``i`` (:func:`facegeo.models.build_expression_models`),
    so ``mean_e + training_e[i]`` rebuilds the stack the models were built from.
    """
    names = list(models)
    first = models[names[0]]
    hit = _TENSOR_CACHE.get(id(first))
    if hit is not None and hit[0]() is first and hit[1] == tuple(names):
        return hit[2]
    if any(models[n].training is None for n in names):
        raise InputError("expression models: the video fit needs the models' training shapes (build_expression_models)")
    stack = np.stack([models[n].mean[None] + models[n].training for n in names], axis=1)
    tensor = build_tensor(stack.reshape(stack.shape[0], len(names), -1, 3), expressions=names,
                          neutral_index=names.index(neutral) if neutral in names else 0, name="video_tensor")
    _TENSOR_CACHE[id(first)] = (weakref.ref(first), tuple(names), tensor)
    return tensor


# ----------------------------------------------------------------------------- expression system

def _difference_band(n: int, smooth: float, smooth2: float) -> np.ndarray:
    """``(3, n)`` upper band (offsets 0, 1, 2) of ``smooth H1^T H1 + smooth2 H2^T H2`` (n x n)."""
    import scipy.sparse as sp

    h1 = sp.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n))
    h2 = sp.diags([np.ones(n - 2), -2 * np.ones(n - 2), np.ones(n - 2)], [0, 1, 2], shape=(max(n - 2, 0), n))
    m = (smooth * (h1.T @ h1) + smooth2 * (h2.T @ h2)).todia()
    band = np.zeros((3, n))
    for k in range(3):
        d = m.diagonal(k)
        band[k, k:] = d
    return band


def expression_system(blocks: np.ndarray, prior: np.ndarray, smooth: float, smooth2: float,
                      precision: np.ndarray) -> np.ndarray:
    """The expression step's matrix as upper band storage: ``(2 E + 1, F E)`` (``scipy.linalg.solveh_banded``).

    ``A = blockdiag(blocks_t + diag(prior)) + (smooth H1^T H1 + smooth2 H2^T H2) kron diag(precision)``
    with ``blocks (F, E, E)`` the data terms' normal matrices, ``prior (E,)`` and ``precision (E,)``
    per component, ``H1`` (F-1, F) and ``H2`` (F-2, F) the first- and second-difference operators.
    Row ``2E - o`` holds diagonal ``o``: ``ab[2E + i - j, j] = A[i, j]`` for ``0 <= j - i <= 2E``;
    :func:`banded_to_sparse` turns it into a ``scipy.sparse`` matrix.
    """
    f, e, _ = blocks.shape
    n = f * e
    u = 2 * e
    ab = np.zeros((u + 1, n))
    _add_blocks(ab, blocks + np.eye(e)[None] * prior[None, :])
    band = _difference_band(f, smooth, smooth2)           # frames: offsets 0, 1, 2 -> elements 0, E, 2E
    for k in range(3):
        ab[u - k * e, :] += np.repeat(band[k], e) * np.tile(precision, f)
    return ab


def _add_blocks(ab: np.ndarray, blocks: np.ndarray) -> None:
    """Add the symmetric diagonal blocks ``(F, E, E)`` to the upper band storage ``ab (u + 1, F E)`` in place."""
    f, e, _ = blocks.shape
    u = ab.shape[0] - 1
    cols = np.arange(f * e).reshape(f, e)
    for o in range(e):                                    # diagonal o of every block
        ab[u - o, cols[:, o:].ravel()] += blocks[:, np.arange(e - o), np.arange(o, e)].ravel()


def banded_to_sparse(ab: np.ndarray):
    """``scipy.sparse`` CSR matrix (symmetric) of upper band storage ``ab`` (``(u + 1, n)``)."""
    import scipy.sparse as sp

    u = ab.shape[0] - 1
    n = ab.shape[1]
    diags, offsets = [], []
    for o in range(u + 1):
        d = ab[u - o, o:]
        if np.any(d):
            diags.append(d)
            offsets.append(o)
            if o:
                diags.append(d)
                offsets.append(-o)
    return sp.diags(diags, offsets, shape=(n, n), format="csr")


def _solve_banded(ab: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    from scipy.linalg import LinAlgError, solveh_banded

    try:
        return solveh_banded(ab, rhs, check_finite=False)
    except LinAlgError:
        ab = ab.copy()
        ab[-1] += _RIDGE * max(float(np.mean(ab[-1])), 1e-12)
        return solveh_banded(ab, rhs, check_finite=False)


def _factor_banded(ab: np.ndarray) -> np.ndarray:
    """Upper Cholesky factor (band storage) of ``ab`` (:func:`scipy.linalg.cholesky_banded`; the
    relative ridge of :func:`_solve_banded` if it is not positive definite), for :func:`_banded_solve`."""
    from scipy.linalg import LinAlgError, cholesky_banded

    try:
        return cholesky_banded(ab, check_finite=False)
    except LinAlgError:
        ab = ab.copy()
        ab[-1] += _RIDGE * max(float(np.mean(ab[-1])), 1e-12)
        return cholesky_banded(ab, check_finite=False)


def _banded_solve(factor: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    from scipy.linalg import cho_solve_banded

    return cho_solve_banded((factor, False), rhs, check_finite=False)


def _banded_forward(factor: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``U^-T rhs`` for the upper Cholesky factor ``U`` of :func:`_factor_banded` (LAPACK ``dtbtrs``):
    the first half of :func:`_banded_solve`."""
    from scipy.linalg.lapack import dtbtrs

    out, info = dtbtrs(factor, rhs, uplo="U", trans="T")
    if info != 0:
        raise np.linalg.LinAlgError(f"dtbtrs: info {info}")
    return out


def _banded_back(factor: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``U^-1 rhs`` (the second half of :func:`_banded_solve`)."""
    from scipy.linalg.lapack import dtbtrs

    out, info = dtbtrs(factor, rhs, uplo="U", trans="N")
    if info != 0:
        raise np.linalg.LinAlgError(f"dtbtrs: info {info}")
    return out


# ----------------------------------------------------------------------------- cameras, batched

def _apply(lin: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``(F, 2, 3)`` maps applied to points ``(F, k, 3)`` (or to derivatives ``(F, k, 3, d)``): ``(F, k, 2[, d])``."""
    if pts.ndim == 3:
        return pts @ lin.transpose(0, 2, 1)
    return lin[:, None] @ pts


def _linear_parts(params: np.ndarray) -> np.ndarray:
    """``(F, 2, 3)``: ``scale * diag(1, -1) @ R[:2]`` of camera parameters ``(F, 6)``.

    The two rows of ``R = Rz(roll) Rx(pitch) Ry(yaw)`` written out."""
    cy, sy = np.cos(params[:, 0]), np.sin(params[:, 0])
    cp, sp = np.cos(params[:, 1]), np.sin(params[:, 1])
    cr, sr = np.cos(params[:, 2]), np.sin(params[:, 2])
    s = np.exp(params[:, 3])
    out = np.empty((len(params), 2, 3))
    out[:, 0, 0] = cr * cy - sr * sp * sy
    out[:, 0, 1] = -sr * cp
    out[:, 0, 2] = cr * sy + sr * sp * cy
    out[:, 1, 0] = -(sr * cy + cr * sp * sy)
    out[:, 1, 1] = -cr * cp
    out[:, 1, 2] = -(sr * sy - cr * sp * cy)
    return out * s[:, None, None]


def _linear_derivatives(params: np.ndarray, lin: np.ndarray | None = None) -> np.ndarray:
    """``(F, 4, 2, 3)``: the derivatives of :func:`_linear_parts` by yaw, pitch, roll and log scale
    (the last is the map itself, ``lin`` if given), written out like it (no 3 x 3 products per frame)."""
    cy, sy = np.cos(params[:, 0]), np.sin(params[:, 0])
    cp, sp = np.cos(params[:, 1]), np.sin(params[:, 1])
    cr, sr = np.cos(params[:, 2]), np.sin(params[:, 2])
    s = np.exp(params[:, 3])
    out = np.empty((len(params), 4, 2, 3))
    d = out[:, 0]                                       # d/dyaw
    d[:, 0, 0] = -cr * sy - sr * sp * cy
    d[:, 0, 1] = 0.0
    d[:, 0, 2] = cr * cy - sr * sp * sy
    d[:, 1, 0] = sr * sy - cr * sp * cy
    d[:, 1, 1] = 0.0
    d[:, 1, 2] = -(sr * cy + cr * sp * sy)
    d = out[:, 1]                                       # d/dpitch
    d[:, 0, 0] = -sr * cp * sy
    d[:, 0, 1] = sr * sp
    d[:, 0, 2] = sr * cp * cy
    d[:, 1, 0] = -cr * cp * sy
    d[:, 1, 1] = cr * sp
    d[:, 1, 2] = cr * cp * cy
    d = out[:, 2]                                       # d/droll
    d[:, 0, 0] = -sr * cy - cr * sp * sy
    d[:, 0, 1] = -cr * cp
    d[:, 0, 2] = -sr * sy + cr * sp * cy
    d[:, 1, 0] = -(cr * cy - sr * sp * sy)
    d[:, 1, 1] = sr * cp
    d[:, 1, 2] = -(cr * sy + sr * sp * cy)
    out[:, :3] *= s[:, None, None, None]
    out[:, 3] = _linear_parts(params) if lin is None else lin
    return out


def _kron_maps(lin: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """``(F, 2, 3 C)``: per frame ``P_t kron c_t`` of the maps ``lin (F, 2, 3)`` and coefficients ``coef (F, C)``
    (a point ``X = B c_t``, ``B (3, C)``, projects to ``(P_t kron c_t) vec(B)``)."""
    return (lin[:, :, :, None] * coef[:, None, None, :]).reshape(len(lin), 2, -1)


def _identity_coefficients(m, b: np.ndarray) -> np.ndarray:
    """(F, E') the coefficients of the identity derivatives (:func:`_identity_maps`): ``b``, and 1 for ``a``."""
    return b if m.a is None else np.concatenate([b, np.ones((len(b), 1))], axis=1)


class _Frames:
    """Per-frame state: landmarks ``x (F, 68, 2)``, ``found``, weights, jaw rows ``sel (F, 68)``,
    camera parameters ``(F, 6)``, reference scales."""

    def __init__(self, x, found, w, rows, contour):
        self.x, self.found, self.w, self.rows, self.contour = x, found, w, rows, contour
        self.idx = np.flatnonzero(found)
        self.xp = np.ascontiguousarray(x[self.idx].transpose(0, 2, 1))      # (F', 2, 68) found frames, x then y
        self.jaw_ref = None          # (F', 2, 17) projected jaw at each frame's last re-matching
        self.jaw_stable = None       # (F',) that re-matching changed nothing
        self.sel = np.tile(rows.frontal, (len(x), 1))
        self.params = np.zeros((len(x), 6))
        self.sref = np.ones(len(x))
        self.sw = np.sqrt(w)

    def jaw_union(self):
        """``(u (n,), pos (F', 17))``: the distinct jaw rows of the found frames and each jaw point's
        position in ``u`` (``u[pos] == sel[idx, :17]``); cached while the jaw rows stay the same."""
        sel = self.sel[self.idx, :N_JAW]
        hit = getattr(self, "_union", None)
        if hit is None or not np.array_equal(hit[0], sel):
            u, inv = np.unique(sel, return_inverse=True)
            hit = self._union = (sel, u, inv.reshape(sel.shape))
        return hit[1], hit[2]

    def _key(self, gamma, b) -> tuple:
        idx = self.idx
        return (np.asarray(gamma).tobytes(), b[idx].tobytes(), self.params[idx].tobytes(),
                self.sel[idx, :N_JAW].tobytes())

    def last_projection(self, gamma, b):
        """The (F', 2, 68) projected landmarks :func:`_projected` kept for exactly this state
        (identity, expressions, cameras, jaw rows), or None; read-only."""
        hit = getattr(self, "_projection", None)
        if hit is None or hit[0] != self._key(gamma, b):
            return None
        return hit[1]

    def keep_projection(self, gamma, b, out) -> None:
        """Keep ``out (F', 2, 68)``, the projection at this state (the fit asks for it again: the
        energy of an accepted step, then the jaw re-matching and the residuals there)."""
        self._projection = (self._key(gamma, b), out)

    def project(self, pts, params=None):
        """``pts (F', k, 3)`` at the found frames -> (F', k, 2) px."""
        p = self.params[self.idx] if params is None else params
        return _apply(_linear_parts(p), pts) + p[:, None, 4:6]

    def data(self, pts) -> np.ndarray:
        """(F',) per found frame ``1/2 sum_k w_k |r_k|^2 / s_ref^2`` for ``pts (F', 68, 3)``."""
        r = self.project(pts) - self.x[self.idx]
        return 0.5 * (np.sum(r * r, axis=2) @ self.w) / self.sref[self.idx] ** 2


def _initial_cameras(frames: _Frames, shape_c: np.ndarray) -> None:
    """Closed-form cameras from the inner landmarks of ``shape_c (q, 3)``; their scales become the references.

    :func:`~facegeo.fit.cameras.estimate_affine` and :func:`~facegeo.fit.cameras.affine_to_weak_perspective`
    for every frame at once: the same 3D points in every frame make the affine least squares one solve
    with a right-hand side per frame, and the nearest scaled rotations one batched SVD.
    """
    inner = frames.rows.frontal[N_JAW:]
    idx = frames.idx
    sw = np.sqrt(frames.w[N_JAW:])[:, None]
    h = np.concatenate([shape_c[inner], np.ones((len(inner), 1))], axis=1) * sw          # (51, 4)
    rhs = (frames.x[idx, N_JAW:] * sw[None]).transpose(1, 0, 2).reshape(len(inner), -1)  # (51, 2 F')
    affine = np.linalg.lstsq(h, rhs, rcond=None)[0].reshape(4, len(idx), 2).transpose(1, 2, 0)    # (F', 2, 4)
    u, sv, vt = np.linalg.svd(affine[:, :, :3] * _FLIP2[None, :, None], full_matrices=False)
    if np.any(sv[:, 0] <= 0):
        raise InputError("landmarks: a degenerate start camera (zero linear part)")
    r2 = u @ vt                                                                           # (F', 2, 3)
    r3 = np.cross(r2[:, 0], r2[:, 1])
    scale = sv.mean(axis=1)
    frames.params[idx] = np.stack([np.arctan2(-r3[:, 0], r3[:, 2]), np.arcsin(np.clip(r3[:, 1], -1.0, 1.0)),
                                   np.arctan2(-r2[:, 0, 1], r2[:, 1, 1]), np.log(scale),
                                   affine[:, 0, 3], affine[:, 1, 3]], axis=1)
    frames.sref[idx] = scale


def _camera_step(frames: _Frames, pts: np.ndarray, iterations: int = _CAMERA_ITERATIONS) -> None:
    """Levenberg-Marquardt on every found frame's camera, batched; a frame's step is kept only if it
    lowers its data term. ``pts (F', 68, 3)``: the frames' landmark vertices (fixed here).

    The points do not move here, so every LM quantity is a function of a few weighted moments per
    frame, formed once: with ``omega_k = w_k / s_ref^2``, the points ``p_k`` relative to their centroid
    and the landmarks ``x_k`` relative to their weighted centroid, ``M0 = sum omega``, ``M1 = sum omega p``,
    ``M2 = sum omega p p^T``, ``X1 = sum omega x``, ``XP = sum omega x p^T``, ``X2 = sum omega |x|^2``; the
    residual ``L p_k + t - x_k`` (``L = scale diag(1, -1) R[:2]``) has the cost ``tr(L M2 L^T) + 2 t.L M1 +
    M0 |t|^2 - 2 tr(L XP^T) - 2 t.X1 + X2`` and ``J^T J``, ``J^T r`` follow likewise (no (F', 68, 2, 6) Jacobian)."""
    idx = frames.idx
    centre = pts.mean(1)                                   # translation at the centroid (as lm_solve)
    rel = pts - centre[:, None, :]
    p = frames.params[idx].copy()
    p[:, 4:6] += _apply(_linear_parts(p), centre[:, None])[:, 0]
    omega = frames.w[None, :] / frames.sref[idx][:, None] ** 2             # (F', 68)
    m0 = omega.sum(1)
    x = frames.x[idx]
    xbar = (omega[:, None, :] @ x)[:, 0] / m0[:, None]                     # (F', 2) weighted centroid
    xc = x - xbar[:, None, :]
    orel = np.ascontiguousarray((omega[:, :, None] * rel).transpose(0, 2, 1))     # (F', 3, 68)
    m1 = orel.sum(2)                                                       # (F', 3)
    m2 = orel @ rel                                                        # (F', 3, 3)
    xp = np.ascontiguousarray(xc.transpose(0, 2, 1)) @ orel.transpose(0, 2, 1)    # (F', 2, 3)
    x1 = np.zeros_like(xbar)                                               # sum omega xc = 0
    x2 = (omega * (xc * xc).sum(2)).sum(1)
    p[:, 4:6] -= xbar                                                      # t relative to the centroid

    def cost(lin, t):
        lm2 = (lin[:, :, :, None] * m2[:, None]).sum(2)                   # (F', 2, 3) L M2
        lm1 = (lin * m1[:, None]).sum(2)                                   # (F', 2)
        return ((lm2 * lin).sum((1, 2)) + (t * (2 * lm1 + m0[:, None] * t - 2 * x1)).sum(1)
                - 2 * (lin * xp).sum((1, 2)) + x2)

    lin = _linear_parts(p)
    c0 = cost(lin, p[:, 4:6])
    mu = np.full(len(idx), _MU0)
    eye6 = np.eye(6)[None]
    for _ in range(int(iterations)):
        d = _linear_derivatives(p, lin)                                    # (F', 4, 2, 3)
        f = len(idx)
        d8 = d.reshape(f, 8, 3)
        dm2 = (d8 @ m2).reshape(f, 4, 6)                                   # D_i M2, flattened
        dm1 = (d8 @ m1[:, :, None]).reshape(f, 4, 2)                       # D_i M1
        d6 = d.reshape(f, 4, 6)
        jtj = np.empty((f, 6, 6))
        jtj[:, :4, :4] = dm2 @ d6.transpose(0, 2, 1)
        jtj[:, :4, 4:] = dm1
        jtj[:, 4:, :4] = dm1.transpose(0, 2, 1)
        jtj[:, 4:, 4:] = m0[:, None, None] * np.eye(2)
        t = p[:, 4:6]
        jtr = np.empty((f, 6))
        jtr[:, :4] = (dm2 @ lin.reshape(f, 6, 1) + dm1 @ t[:, :, None] - d6 @ xp.reshape(f, 6, 1))[..., 0]
        jtr[:, 4:] = (lin * m1[:, None]).sum(2) + m0[:, None] * t - x1
        diag = np.maximum(np.diagonal(jtj, axis1=1, axis2=2), 1e-12)
        a = jtj + (mu[:, None] * diag)[:, :, None] * eye6
        step = -np.linalg.solve(a, jtr[..., None])[..., 0]
        q = p + step
        lin_q = _linear_parts(q)
        cq = cost(lin_q, q[:, 4:6])
        ok = np.isfinite(cq) & (cq < c0)
        p[ok], lin[ok], c0[ok] = q[ok], lin_q[ok], cq[ok]
        mu = np.where(ok, np.maximum(mu / 3, 1e-12), np.minimum(mu * 10, 1e12))
    p[:, 4:6] += xbar
    p[:, 4:6] -= _apply(_linear_parts(p), centre[:, None])[:, 0]
    frames.params[idx] = p


def _contour_step(frames: _Frames, m: _Bilinear, gamma, b) -> None:
    """Jaw re-matching at every found frame for the shapes at ``(gamma, b)``.

    ``"closest"`` (the default) is done for all frames at once with :func:`match_jaw`'s rule (each
    jaw point takes its nearest candidate if strictly nearer than its current one), forming only the
    contour candidates' positions; the other rules call :func:`match_jaw` frame by frame.
    """
    idx = frames.idx
    rows = frames.rows
    if frames.contour != "closest":
        proj = frames.project(_all_candidates(m, frames, gamma, b))
        for i, t in enumerate(idx):
            frames.sel[t, :N_JAW] = match_jaw(proj[i], frames.x[t], rows, frames.contour,
                                              previous=frames.sel[t, :N_JAW])
        return
    kept = frames.last_projection(gamma, b)                             # the landmarks now, if at hand
    cur = kept[:, :, :N_JAW] if kept is not None else _projected(m, frames, gamma, b, "jaw")    # (F', 2, 17)
    todo = np.arange(len(idx))
    if frames.jaw_ref is not None:                                      # re-match where the jaw moved
        moved = np.abs(cur - frames.jaw_ref).max(axis=(1, 2)) > _REMATCH_PX
        todo = np.flatnonzero(moved | ~frames.jaw_stable)
    if not len(todo):
        return
    ids = idx[todo]
    pad = rows.contour_pad                                              # (17, kmax) candidate rows
    # the nearest candidate found in float32 (half the cost of the (F', 2, 17 kmax) products); the
    # rule itself (move only to a strictly nearer row) decided on float64 distances of the two rows
    proj = _projected(m, frames, gamma, b, pad.ravel(), at=todo, dtype=np.float32).reshape(len(todo), 2, N_JAW, -1)
    xp = frames.xp[todo, :, :N_JAW]
    x32 = xp.astype(np.float32)
    proj -= x32[:, :, :, None]                                           # (n, 2, 17, kmax), in place
    proj *= proj
    d = proj[:, 0]
    d += proj[:, 1]                                                      # squared distances (n, 17, kmax)
    best = pad[np.arange(N_JAW)[None, :], np.argmin(d, axis=2)]          # (n, 17) rows
    at_best = _projected(m, frames, gamma, b, best, at=todo)             # (n, 2, 17) float64
    cur = cur[todo]

    def dist(p):
        off = p - xp
        return np.sum(off * off, axis=1)

    move = dist(at_best) < dist(cur)
    frames.sel[ids, :N_JAW] = np.where(move, best, frames.sel[ids, :N_JAW])
    ref = np.where(move[:, None], at_best, cur)
    if frames.jaw_ref is None:
        frames.jaw_ref, frames.jaw_stable = np.empty((len(idx), 2, N_JAW)), np.zeros(len(idx), bool)
    frames.jaw_ref[todo] = ref
    frames.jaw_stable[todo] = ~move.any(axis=1)
    if kept is not None:                                                # still the projection, new jaw rows
        kept = kept.copy()
        kept[todo, :, :N_JAW] = ref
        frames.keep_projection(gamma, b, kept)


def _interpolate_cameras(frames: _Frames) -> None:
    """Cameras of the frames without landmarks: linear in the parameters between the nearest found frames."""
    lost = np.flatnonzero(~frames.found)
    if not len(lost):
        return
    t = np.arange(len(frames.found))
    p = frames.params[frames.idx].copy()
    p[:, :3] = np.unwrap(p[:, :3], axis=0)
    for j in range(6):
        frames.params[lost, j] = np.interp(lost, t[frames.idx], p[:, j])


# ----------------------------------------------------------------------------- the fit

class _Energy:
    def __init__(self, model: _Bilinear, frames: _Frames, lam: dict, scale: float):
        self.m, self.fr, self.lam, self.s = model, frames, lam, scale

    def smooth_system(self, n_f: int):
        """The joint step's prior and smoothness terms over ``[camera (6), b_t]`` per frame (cached):
        band storage, the same as a sparse matrix, and the constant of its gradient (F (6 + E),)."""
        if getattr(self, "_smooth", None) is None or self._smooth[0].shape[1] != n_f * (6 + self.m.n_expression):
            m, lam, s = self.m, self.lam, self.s
            k = 6 + m.n_expression
            prec = np.concatenate([np.zeros(6), m.ex_prec])
            prior = np.concatenate([np.zeros(6), s * lam["prior_expression"] * m.ex_prec])
            ab0 = expression_system(np.zeros((n_f, k, k)), prior, s * lam["smooth"], s * lam["smooth2"], prec)
            offset = np.tile(prior * np.concatenate([np.zeros(6), m.ex_mean]), n_f)
            self._smooth = (ab0, banded_to_sparse(ab0), offset)
        return self._smooth

    def expression_band(self, n_f: int) -> np.ndarray:
        """Band storage (2 E + 1, F E) of the expressions' prior and smoothness terms (cached)."""
        if getattr(self, "_band", None) is None or self._band.shape[1] != n_f * self.m.n_expression:
            self._band = _expression_prior(self.m, self.lam, self.s, n_f)[0]
        return self._band

    def bound(self, b):
        """The mixture weights' bound term at ``b (F, E)``: ``(value, gradient (F, E), below (F, E), over (F,))``
        (:func:`_bound_terms`; value 0 and None else)."""
        weight = self.s * self.lam.get("prior_bound", 0.0) if self.m.bounded else 0.0
        if weight == 0:
            return 0.0, None, None, None
        return _bound_terms(b, weight)

    def __call__(self, gamma, b, residuals=None) -> dict:
        """The energy's terms at ``(gamma, b)`` and the current cameras and correspondences;
        ``residuals``: :func:`_weighted_residuals` there, if at hand."""
        m, lam, s, fr = self.m, self.lam, self.s, self.fr
        if residuals is None:
            r = _projected(m, fr, gamma, b) - fr.xp
            r *= r
            data = 0.5 * float(np.sum(((r[:, 0] + r[:, 1]) @ fr.w) / fr.sref[fr.idx] ** 2))
        else:
            data = 0.5 * float(np.sum(residuals * residuals))
        rg = m.id_rows @ gamma - m.id_rhs
        dev = b - m.ex_mean
        prior = 0.5 * s * (lam["prior_identity"] * float(rg @ rg) + lam["prior_expression"] *
                           float(np.sum(dev * dev * m.ex_prec))) + 0.5 * float(gamma @ m.id_fixed @ gamma)
        prior += self.bound(b)[0]
        d1, d2 = np.diff(b, 1, axis=0), np.diff(b, 2, axis=0)
        smooth = 0.5 * s * (lam["smooth"] * float(np.sum(d1 * d1 * m.ex_prec)) +
                            lam["smooth2"] * float(np.sum(d2 * d2 * m.ex_prec)))
        return {"total": data + prior + smooth, "data": data, "smooth": smooth, "prior": prior}


def _bound_terms(b: np.ndarray, weight: float):
    """``1/2 weight sum_t (sum_e min(b_te, 0)^2 + min(1 - sum_e b_te, 0)^2)``: the mixture weights outside
    the convex range (every weight, the neutral's ``1 - sum_e b_te`` included, in [0, 1]).

    Returns ``(value, gradient (F, E), below (F, E) bool, over (F,) bool)``: ``below`` the weights under 0,
    ``over`` the frames whose neutral weight is under 0; the Gauss-Newton Hessian per frame is
    ``weight (diag(below_t) + over_t 1 1^T)`` (:func:`_bound_hessian`)."""
    lo = np.minimum(b, 0.0)
    hi = np.minimum(1.0 - b.sum(axis=1), 0.0)
    value = 0.5 * weight * (float(np.sum(lo * lo)) + float(hi @ hi))
    return value, weight * (lo - hi[:, None]), lo < 0, hi < 0


def _bound_hessian(below: np.ndarray, over: np.ndarray, weight: float) -> np.ndarray:
    """(F, E, E) the bound term's Hessian per frame at the active sets of :func:`_bound_terms`."""
    e = below.shape[1]
    h = below[:, :, None] * np.eye(e)[None] + over[:, None, None] * np.ones((e, e))[None]
    return weight * h


def _landmark_points(m: _Bilinear, frames: _Frames, gamma, b) -> np.ndarray:
    """(F', 68, 3) the found frames' landmark vertices (only the matched rows are formed)."""
    basis, shape_inner = _shape_basis(m, frames, gamma)
    idx = frames.idx
    return _points(basis, shape_inner, frames.sel[idx, :N_JAW], np.concatenate([b[idx], np.ones((len(idx), 1))], 1))


def _shape_basis(m: _Bilinear, frames: _Frames, gamma):
    """``basis (q, 3, E + 1)`` (``X = basis @ [b, 1]`` at every candidate row) and its inner rows as one
    matrix ``(E + 1, 51 * 3)``, at the identity ``gamma``."""
    base, mm = m.deform(gamma)
    basis = np.concatenate([mm, base[:, :, None]], axis=2)
    return basis, basis[frames.rows.frontal[N_JAW:]].transpose(2, 0, 1).reshape(basis.shape[2], -1)


def _points(basis, shape_inner, jaw_rows, coefb) -> np.ndarray:
    """(f, 68, 3): landmark vertices of frames with coefficients ``coefb (f, E + 1)`` and jaw rows
    ``jaw_rows (f, 17)`` (the inner rows by one GEMM, the jaw by a gather)."""
    f = len(coefb)
    pts = np.empty((f, N_LANDMARKS, 3))
    pts[:, N_JAW:] = (coefb @ shape_inner).reshape(f, N_LANDMARKS - N_JAW, 3)
    pts[:, :N_JAW] = (basis[jaw_rows] @ coefb[:, None, :, None])[..., 0]
    return pts


def _rows_at(m: _Bilinear, gamma, b, rows) -> np.ndarray:
    """``(F', k, 3)``: candidate rows ``rows`` (F', k) (or (k,), the same for every frame) at
    per-frame expressions ``b (F', E)``."""
    base, mm = m.deform(gamma)
    if rows.ndim == 1:
        q = len(rows)
        return base[rows][None] + (b @ mm[rows].reshape(q * 3, -1).T).reshape(-1, q, 3)
    return base[rows] + (mm[rows] @ b[:, None, :, None])[..., 0]


def _mesh_move(m: _Bilinear, gamma0, b0, gamma1, b1) -> float:
    """RMS distance (mm) between every candidate row at ``(gamma0, b0 (F', E))`` and at ``(gamma1, b1)``.

    Frame ``t``'s move is ``[d base, M1, d M] @ [1, b1_t - b0_t, b0_t]`` (``X = base + M b``,
    :meth:`_Bilinear.deform`), so its squared norm is a quadratic form in those ``2 E + 1`` coefficients
    with the Gram matrix of the three parts: no (F', q, 3) meshes are formed."""
    base0, mm0 = (x.copy() for x in m.deform(gamma0))
    base1, mm1 = m.deform(gamma1)
    q = len(base0)
    parts = np.concatenate([(base1 - base0).reshape(-1, 1), mm1.reshape(3 * q, -1), (mm1 - mm0).reshape(3 * q, -1)],
                           axis=1)
    coef = np.concatenate([np.ones((len(b0), 1)), b1 - b0, b0], axis=1)              # (F', 2 E + 1)
    total = float(np.sum((coef @ (parts.T @ parts)) * coef))
    return float(np.sqrt(max(total, 0.0) / (len(b0) * q)))


def _projected(m: _Bilinear, frames: _Frames, gamma, b, rows=None, at=None, dtype=np.float64) -> np.ndarray:
    """(F', 2, k) px, x then y: the found frames' projected landmark vertices (``rows`` None: the
    matched rows, k = 68; ``"jaw"``: the matched jaw rows, k = 17), the rows ``rows`` (k,) in every
    frame, or per-frame rows ``rows (F', k)``; ``at``: only these of the found frames (positions in
    ``frames.idx``); ``dtype``: of the product over shared rows (float32: the contour candidates' search).

    Every point is linear in ``[b_t, 1]`` at a fixed identity, so frame ``t``'s projection of rows
    shared by every frame is one product ``(P_t kron [b_t, 1]) B`` with the (3 E', k) shape basis
    ``B``: one GEMM for all frames (the jaw rows, which differ per frame, by a gather).
    """
    if at is None and (rows is None or isinstance(rows, str)):
        hit = frames.last_projection(gamma, b)
        if hit is not None:
            return hit if rows is None else hit[:, :, :N_JAW]
        if rows is None:
            out = _projected(m, frames, gamma, b, at=np.arange(len(frames.idx)))
            frames.keep_projection(gamma, b, out)
            return out
    base, mm = m.deform(gamma)
    basis = np.concatenate([mm, base[:, :, None]], axis=2)                      # (q, 3, E + 1)
    idx = frames.idx if at is None else frames.idx[at]
    f = len(idx)
    p = frames.params[idx]
    wmat = _kron_maps(_linear_parts(p), np.concatenate([b[idx], np.ones((f, 1))], axis=1))    # (f, 2, 3 (E + 1))

    def shared(cols):
        flat = basis[cols].transpose(1, 2, 0).reshape(-1, len(cols)).astype(dtype)
        return (wmat.reshape(2 * f, -1).astype(dtype) @ flat).reshape(f, 2, len(cols))

    def per_frame(sel):
        return wmat @ basis[sel].reshape(f, sel.shape[1], -1).transpose(0, 2, 1)

    # the matched jaw rows: few distinct ones over the clip (:meth:`_Frames.jaw_union`), so all of them
    # are projected in every frame by the shared GEMM and each frame takes its own 17
    if rows is not None and not isinstance(rows, str):
        return (shared(rows) if rows.ndim == 1 else per_frame(rows)) + p[:, 4:6, None].astype(dtype)
    inner = frames.rows.frontal[N_JAW:]
    u, pos = frames.jaw_union()
    if len(u) > _UNION_ROWS:                            # many distinct rows: the gather is cheaper
        jaw = per_frame(frames.sel[idx, :N_JAW])
        if isinstance(rows, str):
            return jaw + p[:, 4:6, None]
        out = np.empty((f, 2, N_LANDMARKS))
        out[:, :, N_JAW:] = shared(inner)
        out[:, :, :N_JAW] = jaw
        return out + p[:, 4:6, None]
    pos = pos if at is None or len(at) == len(frames.idx) else pos[at]
    if isinstance(rows, str):
        return np.take_along_axis(shared(u), pos[:, None, :], axis=2) + p[:, 4:6, None]
    both = shared(np.concatenate([inner, u]))
    out = np.empty((f, 2, N_LANDMARKS))
    out[:, :, N_JAW:] = both[:, :, :len(inner)]
    out[:, :, :N_JAW] = np.take_along_axis(both[:, :, len(inner):], pos[:, None, :], axis=2)
    return out + p[:, 4:6, None]


def _all_candidates(m: _Bilinear, frames: _Frames, gamma, b) -> np.ndarray:
    """(F', q, 3): every candidate row at the found frames."""
    return _rows_at(m, gamma, b[frames.idx], np.arange(m.c.shape[0]))


def _identity_maps(m: _Bilinear, rows) -> tuple[np.ndarray, np.ndarray]:
    """The identity derivatives arranged for GEMMs per frame chunk: ``(q, 3 E', I)`` over every
    candidate row (gathered at the jaw rows) and ``(3 E', 51 I)`` over the inner rows, ``E' = E``
    (+1 for the constant ``a``); then the same two in float32 (what :func:`_linearise` forms ``A`` with)."""
    cx = m.c if m.a is None else np.concatenate([m.c, m.a[:, :, None, :]], axis=2)    # (q, 3, E', I)
    every = np.ascontiguousarray(cx.reshape(cx.shape[0], -1, cx.shape[3]))
    inner = np.ascontiguousarray(every[rows.frontal[N_JAW:]].transpose(1, 0, 2)).reshape(every.shape[1], -1)
    return every, inner, every.astype(np.float32), inner.astype(np.float32)


class _IdentityRows:
    """The data term's normal matrix and gradient in the identity for the frames ``ids`` with maps
    ``wmat (f, 2, 3 E')`` (:func:`_linearise`'s ``P_t kron b_t``) and jaw rows ``jaw (f, 17)``.

    Landmark ``k`` of frame ``t`` has the identity derivative ``A_tk = s_tk W_t C_k`` (``C_k = every[row]``,
    ``s_tk = sqrt(w_k) / s_ref,t``), so ``sum A_tk^T A_tk = sum_rows C^T (sum_(t,k) at that row w_k M_t) C``
    with the (3 E' x 3 E') moments ``M_t = W_t^T W_t / s_ref,t^2``, and ``sum A_tk^T r_tk`` likewise: the
    frames are summed before the identity dimension appears (the inner rows are the same in every
    frame; the jaw rows are grouped by row with a sparse sum), instead of forming the (f, 136, I)
    stack. The grouping is built once; :func:`_chord_step` reuses it for ``A^T r`` at new residuals.
    """

    def __init__(self, every: np.ndarray, frames: _Frames, ids, wmat: np.ndarray, jaw: np.ndarray, union=None,
                 factors=None):
        import scipy.sparse as sp

        f, _, ne = wmat.shape
        self.wmat, self.jaw, self.w, self.sw = wmat, jaw, frames.w, frames.sw
        self.factors = None if factors is None else (factors[0], factors[1], frames.sref[ids])
        self.ws = wmat / frames.sref[ids][:, None, None]                          # (f, 2, 3 E')
        self.flat_ws = self.ws.transpose(2, 0, 1).reshape(ne, 2 * f)
        self.u, inv = np.unique(jaw, return_inverse=True) if union is None else union     # union: (u, pos) of jaw
        self.inv = inv.ravel()
        self.group = sp.csr_matrix((np.ones(f * N_JAW), (self.inv, np.arange(f * N_JAW))),
                                   shape=(len(self.u), f * N_JAW))
        self.c = every[np.concatenate([frames.rows.frontal[N_JAW:], self.u])]    # (n, 3 E', I)
        self.flat = self.c.reshape(-1, self.c.shape[2])

    def gradient(self, r: np.ndarray) -> np.ndarray:
        """(I,) ``sum_t A_t^T r_t`` of weighted residuals ``r (f, 2, 68)``."""
        ws, sw = self.ws, self.sw
        f, _, ne = ws.shape
        rj = r[:, :, :N_JAW] * sw[:N_JAW]                                          # (f, 2, 17)
        v_jaw = rj.transpose(0, 2, 1) @ ws                                          # (f, 17, 3 E')
        v_in = (self.flat_ws @ r[:, :, N_JAW:].reshape(2 * f, -1)).T * sw[N_JAW:, None]       # (51, 3 E')
        return self.flat.T @ np.concatenate([v_in, self.group @ v_jaw.reshape(-1, ne)]).ravel()

    def normal(self) -> np.ndarray:
        """(I, I) ``sum_t A_t^T A_t``."""
        import scipy.sparse as sp

        ws, w = self.ws, self.w
        f, _, ne = ws.shape
        per_frame = sp.csr_matrix((np.tile(w[:N_JAW], f), (self.inv, np.repeat(np.arange(f), N_JAW))),
                                  shape=(len(self.u), f))
        if self.factors is None:
            mom = ws.transpose(0, 2, 1) @ ws                                       # (f, 3 E', 3 E')
            jaw = (per_frame @ mom.reshape(f, -1)).reshape(len(self.u), ne, ne)
        else:
            jaw = _kron_moment_sums(per_frame, *self.factors)
        s_all = np.concatenate([w[N_JAW:, None, None] * (self.flat_ws @ self.flat_ws.T)[None], jaw])
        return self.flat.T @ (s_all @ self.c).reshape(-1, self.c.shape[2])


def _kron_moment_sums(weights, lin: np.ndarray, coef: np.ndarray, sref: np.ndarray) -> np.ndarray:
    """``(n, 3 C, 3 C)``: ``weights (n, f) @ M`` of the frames' moments ``M_t = W_t^T W_t / sref_t^2`` of
    ``W_t = lin_t kron coef_t`` (:func:`_kron_maps`; ``lin (f, 2, 3)``, ``coef (f, C)``).

    ``M_t = (lin_t^T lin_t) kron (coef_t coef_t^T) / sref_t^2``: both factors symmetric, so only their
    6 x C (C + 1) / 2 distinct products are summed (a quarter of the (3 C)^2 entries)."""
    c = coef.shape[1]
    ia, ja = np.triu_indices(3)
    ic, jc = np.triu_indices(c)
    q = (lin.transpose(0, 2, 1) @ lin)[:, ia, ja] / sref[:, None] ** 2            # (f, 6)
    cc = coef[:, ic] * coef[:, jc]                                                 # (f, C (C + 1) / 2)
    sums = weights @ (q[:, :, None] * cc[:, None, :]).reshape(len(coef), -1)      # (n, 6 C (C + 1) / 2)
    pos_q, pos_c = np.zeros((3, 3), int), np.zeros((c, c), int)
    pos_q[ia, ja] = pos_q[ja, ia] = np.arange(len(ia))
    pos_c[ic, jc] = pos_c[jc, ic] = np.arange(len(ic))
    where = pos_q[:, None, :, None] * len(ic) + pos_c[None, :, None, :]           # (3, C, 3, C) -> entry
    return sums[:, where.reshape(-1)].reshape(len(sums), 3 * c, 3 * c)


def _jaw_identity_derivatives(every: np.ndarray, u: np.ndarray, pos: np.ndarray, wmat: np.ndarray) -> np.ndarray:
    """``out[t, k] = wmat[t] @ every[u[pos[t, k]]]`` ((F', 17, 2, I)) for the jaw rows ``u[pos] (F', 17)``
    (:meth:`_Frames.jaw_union`): one GEMM per distinct row over the frames that use it, instead of
    gathering the (F', 17, 3 E', I) stack of the rows' derivatives."""
    f = len(pos)
    inv = pos.ravel()
    order = np.argsort(inv, kind="stable")
    ends = np.cumsum(np.bincount(inv, minlength=len(u)))
    pairs = np.empty((f * N_JAW, 2, every.shape[2]), dtype=every.dtype)
    w_pairs = wmat[order // N_JAW]                                     # (P, 2, 3 E') in row order
    start = 0
    for j, end in enumerate(ends):
        if end > start:
            np.matmul(w_pairs[start:end], every[u[j]], out=pairs[start:end])
        start = end
    back = np.empty_like(order)
    back[order] = np.arange(len(order))
    return pairs.take(back, axis=0).reshape(f, N_JAW, 2, -1)


def _expression_jacobian(out: np.ndarray, lin: np.ndarray, mm: np.ndarray, inner, sel_jaw) -> None:
    """Write ``out (f, 2, 68, E)`` (unweighted): the projected landmarks' derivatives by the expression,
    ``lin (f, 2, 3)`` the frames' maps, ``mm (q, 3, E)`` (:meth:`_Bilinear.deform`), ``inner`` (51,) and
    ``sel_jaw`` (f, 17) the rows (the inner ones by one GEMM, the jaw by a gather)."""
    f, e = len(lin), mm.shape[2]
    out[:, :, N_JAW:] = (lin.reshape(2 * f, 3) @ mm[inner].transpose(1, 0, 2).reshape(3, -1)).reshape(f, 2, -1, e)
    out[:, :, :N_JAW] = (lin[:, None] @ mm[sel_jaw]).transpose(0, 2, 1, 3)


def _linearise(m: _Bilinear, frames: _Frames, gamma, b, maps, *, with_cameras: bool = False, chunk: int = 64,
               keep: bool = False):
    """Gauss-Newton pieces of the data term at ``(gamma, b)``, cameras and correspondences fixed.

    Returns ``h_gg (I, I)``, ``g_g (I,)``: normal matrix and gradient in the identity; ``cross (F', I, K)``:
    ``A_t^T J_t``; ``blocks (F', K, K)``, ``g_b (F', K)``: per frame (``A_t``, ``J_t`` the weighted
    projected derivatives of the landmarks by identity and by the frame's own unknowns: its
    expression, ``K = E``, or with ``with_cameras`` its camera ``(yaw, pitch, roll, log scale, tx, ty)``
    then its expression, ``K = 6 + E``). The data term is linear in the identity alone and in the
    expressions alone, so ``h_gg`` and the expression blocks are exact there. ``maps``:
    :func:`_identity_maps`. The identity derivative ``A_t = P_t sum_e b_te C_e`` is formed by GEMMs
    with the coefficients ``P_t kron b_t`` (all frames at once for the inner rows, grouped by vertex
    for the jaw rows); ``h_gg`` and ``g_g`` by :class:`_IdentityRows`. ``A`` and ``cross`` are formed in
    float32 (half the cost; ``cross`` only shapes the step, which is kept only if it lowers the energy,
    while ``h_gg``, ``g_g``, the blocks and gradients, which decide where the fit stops, are float64). ``keep``: two more outputs, the
    weighted Jacobian ``J (F', 136, K)`` itself (rows: x of the 68 landmarks, then y) and the
    :class:`_IdentityRows` that define ``A``, for :func:`_chord_step`.
    """
    every, inner, every32, inner32 = maps
    n_i, e = m.n_identity, m.n_expression
    _, mm = m.deform(gamma)
    basis, shape_inner = _shape_basis(m, frames, gamma)                # (q, 3, E + 1), (E + 1, 51 * 3)
    n_f = len(frames.idx)
    n_in = N_LANDMARKS - N_JAW
    k = e + (6 if with_cameras else 0)
    r_all = np.empty((n_f, 2, N_LANDMARKS))
    cross = np.empty((n_f, n_i, k))
    blocks = np.empty((n_f, k, k))
    g_b = np.empty((n_f, k))
    j_all = np.empty((n_f, 2 * N_LANDMARKS, k)) if keep else None
    lin_all = _linear_parts(frames.params[frames.idx])                 # (F', 2, 3)
    maps4_all = _linear_derivatives(frames.params[frames.idx], lin_all) if with_cameras else None
    coef_all = _identity_coefficients(m, b[frames.idx])
    w_all = _kron_maps(lin_all, coef_all)                                # (F', 2, 3 E')
    u, pos = frames.jaw_union()
    sel_jaw = u[pos]
    a_jaw = _jaw_identity_derivatives(every32, u, pos, w_all.astype(np.float32))  # (F', 17, 2, I), unweighted
    for start in range(0, n_f, chunk):
        part = slice(start, start + chunk)
        ids = frames.idx[part]
        f = len(ids)
        params = frames.params[ids]
        lin, wmat = lin_all[part], w_all[part]
        # A unweighted (the weights go twice onto the smaller J instead): inner rows (f, 2 * 51, I)
        a_in = (wmat.reshape(2 * f, -1).astype(np.float32) @ inner32).reshape(f, 2 * n_in, n_i)
        sw = frames.sw[None, :] / frames.sref[ids][:, None]           # (f, 68)
        coefb = np.concatenate([b[ids], np.ones((f, 1))], axis=1)      # (f, E + 1)
        pts = _points(basis, shape_inner, sel_jaw[part], coefb)
        r = lin @ pts.transpose(0, 2, 1) + params[:, 4:6, None] - frames.xp[part]        # (f, 2, 68)
        jac = (j_all[part] if keep else np.empty((f, 2 * N_LANDMARKS, k))).reshape(f, 2, N_LANDMARKS, k)
        _expression_jacobian(jac[..., k - e:], lin, mm, frames.rows.frontal[N_JAW:], sel_jaw[part])
        if with_cameras:                                               # d r / d (angles, log scale, t)
            maps4 = maps4_all[part]
            jac[..., :4] = (maps4.reshape(f, 8, 3) @ pts.transpose(0, 2, 1)).reshape(f, 4, 2, -1).transpose(0, 2, 3, 1)
            jac[..., 4:6] = np.eye(2)[None, :, None, :]
        jac *= sw[:, None, :, None]
        r *= sw[:, None, :]
        j2 = jac.reshape(f, -1, k)
        r2 = r.reshape(f, -1)
        r_all[part] = r
        j2t = j2.transpose(0, 2, 1)
        jw = (jac * sw[:, None, :, None]).astype(np.float32)          # (f, 2, 68, K)
        cross[part] = (a_in.transpose(0, 2, 1) @ jw[:, :, N_JAW:].reshape(f, 2 * n_in, k)
                       + a_jaw[part].reshape(f, 2 * N_JAW, n_i).transpose(0, 2, 1)
                       @ jw[:, :, :N_JAW].transpose(0, 2, 1, 3).reshape(f, 2 * N_JAW, k))
        blocks[part] = j2t @ j2
        g_b[part] = (j2t @ r2[:, :, None])[..., 0]
    ident = _IdentityRows(every, frames, frames.idx, w_all, sel_jaw, union=(u, pos), factors=(lin_all, coef_all))
    h, g = ident.normal(), ident.gradient(r_all)
    if keep:
        return h, g, cross, blocks, g_b, j_all, ident
    return h, g, cross, blocks, g_b


def _identity_prior(m: _Bilinear, lam, scale, gamma):
    """Normal matrix (I, I) and gradient (I,) of the identity prior at ``gamma``."""
    h = scale * lam["prior_identity"] * (m.id_rows.T @ m.id_rows) + m.id_fixed
    g = scale * lam["prior_identity"] * (m.id_rows.T @ (m.id_rows @ gamma - m.id_rhs)) + m.id_fixed @ gamma
    return h, g


def _expression_prior(m: _Bilinear, lam, scale, n_frames: int, blocks=None):
    """Band storage of prior + smoothness (+ ``blocks`` (F, E, E) on the diagonal) and the prior's right-hand side (F E,)."""
    e = m.n_expression
    prior = scale * lam["prior_expression"] * m.ex_prec
    blocks = np.zeros((n_frames, e, e)) if blocks is None else blocks
    ab = expression_system(blocks, prior, scale * lam["smooth"], scale * lam["smooth2"], m.ex_prec)
    return ab, np.tile(prior * m.ex_mean, n_frames)


class _JointSolver:
    """The damped joint system of :func:`_joint_step`, factored with every frame's camera eliminated first.

    Unknowns per frame ``[camera c_t (6), b_t (E)]`` and the identity; the cameras couple only within
    their frame (the smoothness acts on the expressions), so with the per-frame blocks ``Z_t`` (``full``,
    ``(F, 6 + E, 6 + E)``), the identity coupling ``C_t`` (``c_full``, ``(F, 6 + E, I)``, None: identity
    held) and the damping ``mu diag`` (``diag_z (F, 6 + E)``, ``diag_g (I,)``) the camera parts are solved
    out frame by frame (``Z_cc^-1``, batched 6 x 6): the expressions' system ``Z_bb - Z_bc Z_cc^-1 Z_cb`` plus
    the smoothness (``ab_b0``, band storage over ``F E``) stays banded with half the bandwidth of the
    ``(6 + E)``-blocked one, and the identity's Schur complement is formed from it as before (``Y = U^-T C_b'``,
    one forward substitution). The same solution as the blocked system, at about a third of its
    banded cost; :meth:`solve` is reused by :func:`_chord_step` for new gradients.
    """

    def __init__(self, full, ab_b0, c_full, h_gg, diag_z, diag_g, mu: float):
        from scipy.linalg import cho_factor

        n_f, k, _ = full.shape
        zcc = full[:, :6, :6] + (mu * diag_z[:, :6])[:, :, None] * np.eye(6)[None]
        try:
            self.zinv = np.linalg.inv(zcc)
        except np.linalg.LinAlgError:
            self.zinv = np.linalg.pinv(zcc)
        self.zbc = full[:, 6:, :6]                                           # Z_bc = Z_cb^T
        ab = ab_b0.copy()
        _add_blocks(ab, full[:, 6:, 6:] - self.zbc @ self.zinv @ full[:, :6, 6:])
        ab[-1] += mu * diag_z[:, 6:].ravel()
        self.factor = _factor_banded(ab)
        self.y = self.schur = self.cc = None
        if c_full is None:
            return
        self.cc = c_full[:, :6]                                              # (F, 6, I)
        t_c = self.zinv @ self.cc
        cb = c_full[:, 6:] - self.zbc @ t_c                                  # (F, E, I) C_b'
        n_i = c_full.shape[2]
        self.y = _banded_forward(self.factor, cb.reshape(-1, n_i))           # U^-T C_b'
        schur = h_gg + np.diag(mu * diag_g) - self.cc.reshape(-1, n_i).T @ t_c.reshape(-1, n_i) - self.y.T @ self.y
        self.h = 0.5 * (schur + schur.T)
        try:
            self.schur = cho_factor(self.h, check_finite=False)
        except np.linalg.LinAlgError:
            self.schur = None

    def solve(self, grad: np.ndarray, g_g: np.ndarray | None):
        """``(dz (F, 6 + E), dg (I,) or None)``: the step ``-A^-1 [grad, g_g]`` (``g_g`` None: identity held)."""
        from scipy.linalg import cho_solve

        n_f = len(grad)
        zg = (self.zinv @ grad[:, :6, None])[..., 0]                        # Z_cc^-1 g_c
        gb = (grad[:, 6:] - (self.zbc @ zg[:, :, None])[..., 0]).ravel()
        dg = None
        if self.y is None:
            db = -_banded_solve(self.factor, gb).reshape(n_f, -1)
            rest = grad[:, :6]
        else:
            zs = _banded_forward(self.factor, gb)
            rhs = -(g_g - self.cc.reshape(-1, self.cc.shape[2]).T @ zg.ravel()) + self.y.T @ zs
            dg = (cho_solve(self.schur, rhs, check_finite=False) if self.schur is not None
                  else np.linalg.lstsq(self.h, rhs, rcond=None)[0])
            db = -_banded_back(self.factor, zs + self.y @ dg).reshape(n_f, -1)
            rest = grad[:, :6] + self.cc @ dg
        dc = -(self.zinv @ (rest + (self.zbc.transpose(0, 2, 1) @ db[:, :, None])[..., 0])[:, :, None])[..., 0]
        return np.concatenate([dc, db], axis=1), dg


@dataclass
class _Chord:
    """What a later :func:`_chord_step` reuses of an accepted joint step: its identity Jacobian
    ``A`` as :class:`_IdentityRows` ``ident``, the weighted Jacobian ``j (F', 136, 6 + E)``, the factored
    damped system ``solver`` (:class:`_JointSolver`), the smoothness / prior operator ``smooth`` (sparse)
    and its constant ``offset``."""

    ident: _IdentityRows
    j: np.ndarray
    solver: _JointSolver
    smooth: object
    offset: np.ndarray


def _smooth_gradient(chord_smooth, offset, b, n_f: int) -> np.ndarray:
    """(F, 6 + E): gradient of the prior and smoothness terms in the per-frame unknowns (cameras: 0)."""
    z0 = np.concatenate([np.zeros((n_f, 6)), b], axis=1)
    return (chord_smooth @ z0.ravel() - offset).reshape(n_f, -1)


def _joint_step(m: _Bilinear, frames: _Frames, gamma, b, lam, scale, energy, current: float, mu: float,
                maps, tries: int = 6, fixed_identity: bool = False):
    """Levenberg-Marquardt steps in every camera, the identity and every expression together.

    Per frame the unknowns ``[camera (6), b_t (E)]`` form a block-banded system (smoothness couples
    the expression parts of neighbouring frames: :func:`expression_system` with blocks of ``6 + E``),
    the identity couples every frame: eliminated through the Schur complement (``I`` banded substitutions).
    A step is kept only if it lowers the energy; the damping ``mu`` grows tenfold on each refusal.
    ``fixed_identity``: the identity does not move (cameras and expressions only).
    Returns ``(gamma, b, params or None, energy dict or None, mu, (h_gg, g_g), chord)``: ``None`` when
    no step of ``tries`` lowered the energy; ``h_gg``, ``g_g`` the identity's own normal equations;
    ``chord`` the accepted step's :class:`_Chord` (None on refusal). The damped system is solved by
    :class:`_JointSolver` (the cameras eliminated frame by frame first).
    """
    n_f, e = b.shape
    k = 6 + e
    h, g, cross, blocks, g_z, j_all, ident = _linearise(m, frames, gamma, b, maps, with_cameras=True, keep=True)
    hp, gp = _identity_prior(m, lam, scale, gamma)
    h_gg, g_g = h + hp, g + gp
    full = np.zeros((n_f, k, k))
    full[frames.idx] = blocks
    lost = np.flatnonzero(~frames.found)
    full[lost, :6, :6] = np.eye(6)                    # no data: their cameras do not move here
    ab0, smooth_op, offset = energy.smooth_system(n_f)
    grad = _smooth_gradient(smooth_op, offset, b, n_f)
    grad[frames.idx] += g_z
    _, g_bound, below, over = energy.bound(b)
    if g_bound is not None:                           # the mixture weights' bound at its active sets
        grad[:, 6:] += g_bound
        full[:, 6:, 6:] += _bound_hessian(below, over, energy.s * lam["prior_bound"])
    c_full = None
    if not fixed_identity:
        c_full = np.zeros((n_f, k, m.n_identity))
        c_full[frames.idx] = cross.transpose(0, 2, 1)
    diag_z = np.maximum(ab0[-1].reshape(n_f, k) + np.diagonal(full, axis1=1, axis2=2), 1e-12)
    diag_g = np.maximum(np.diag(h_gg), 1e-12)
    ab_b0 = energy.expression_band(n_f)
    params0 = frames.params.copy()
    for _ in range(int(tries)):
        solver = _JointSolver(full, ab_b0, c_full, h_gg, diag_z, diag_g, mu)
        dz, dg = solver.solve(grad, None if fixed_identity else g_g)
        if dg is None:
            dg = np.zeros_like(gamma)
        dz[lost, :6] = 0.0
        frames.params = params0 + dz[:, :6]
        g_new, b_new = gamma + dg, b + dz[:, 6:]
        e_new = energy(g_new, b_new)
        if np.isfinite(e_new["total"]) and e_new["total"] < current:
            chord = None
            if fixed_identity or solver.schur is not None:
                chord = _Chord(ident, j_all, solver, smooth_op, offset)
            return g_new, b_new, frames.params, e_new, max(mu / 3, 1e-9), (h_gg, g_g), chord
        mu *= 10
    frames.params = params0
    return gamma, b, None, None, mu, (h_gg, g_g), None


def _weighted_residuals(m: _Bilinear, frames: _Frames, gamma, b) -> np.ndarray:
    """(F', 136): the found frames' weighted landmark residuals, rows as :func:`_linearise`'s (x, then y)."""
    r = _projected(m, frames, gamma, b) - frames.xp                                           # (F', 2, 68)
    sw = frames.sw[None, :] / frames.sref[frames.idx][:, None]
    return (r * sw[:, None, :]).reshape(len(frames.idx), -1)


def _chord_step(m: _Bilinear, frames: _Frames, chord: _Chord, gamma, b, lam, scale, energy, current: float, r):
    """One more joint step with the Jacobians and factors of the last accepted :func:`_joint_step`
    (a chord / simplified Gauss-Newton step) and the gradient at the current state.

    Cheap (one residual evaluation, the products with the kept Jacobians (``A^T r`` through
    :meth:`_IdentityRows.gradient`), one banded solve with one right-hand side): it follows the jaw correspondences that the re-matching just changed without
    a new linearisation. ``r (F', 136)``: :func:`_weighted_residuals` at the current state. Kept only
    if it lowers the energy. Returns ``(gamma, b, energy dict)`` or None.
    """
    n_f = len(b)
    grad = _smooth_gradient(chord.smooth, chord.offset, b, n_f)
    grad[frames.idx] += np.einsum("fnk,fn->fk", chord.j, r)
    g_bound = energy.bound(b)[1]
    if g_bound is not None:
        grad[:, 6:] += g_bound
    g_g = None
    if chord.solver.y is not None:
        g_g = chord.ident.gradient(r.reshape(len(r), 2, -1)) + _identity_prior(m, lam, scale, gamma)[1]
    dz, dg = chord.solver.solve(grad, g_g)
    if dg is None:
        dg = np.zeros_like(gamma)
    dz[~frames.found, :6] = 0.0
    params0 = frames.params
    frames.params = params0 + dz[:, :6]
    g_new, b_new = gamma + dg, b + dz[:, 6:]
    e_new = energy(g_new, b_new)
    if np.isfinite(e_new["total"]) and e_new["total"] < current:
        return g_new, b_new, e_new
    frames.params = params0
    return None


def _identity_only(gamma, h_gg, g_g):
    """The exact identity step (the data term is linear in the identity with the expressions fixed)."""
    from ._solver import solve_spd

    return gamma - solve_spd(h_gg, g_g)


def _expression_step(m: _Bilinear, frames: _Frames, gamma, b, lam, scale, n_frames: int, energy=None):
    """All expressions minimising the energy with the rest fixed (one banded solve); returns (F, E).

    With the mixture weights' bound (``energy.bound``, piecewise quadratic) the solve is repeated
    with the bound's active sets at the last solution until they stop changing (at most
    :data:`_BOUND_ROUNDS` solves, a semi-smooth Newton iteration); the caller keeps the result only if
    it lowers the energy."""
    e = m.n_expression
    base, mm = m.deform(gamma)
    ids = frames.idx
    f = len(ids)
    sel_jaw = frames.sel[ids, :N_JAW]
    inner = frames.rows.frontal[N_JAW:]
    lin = _linear_parts(frames.params[ids])                              # (f, 2, 3)
    sw = (frames.sw[None, :] / frames.sref[ids][:, None])[:, None, :]    # (f, 1, 68)
    jac = np.empty((f, 2, N_LANDMARKS, e))                               # rows x then y, as _linearise's
    _expression_jacobian(jac, lin, mm, inner, sel_jaw)
    jac *= sw[..., None]
    rhs = np.empty((f, 2, N_LANDMARKS))                                  # landmarks minus the b = 0 points
    rhs[:, :, N_JAW:] = (lin.reshape(2 * f, 3) @ base[inner].T).reshape(f, 2, -1)
    rhs[:, :, :N_JAW] = (base[sel_jaw] @ lin.transpose(0, 2, 1)).transpose(0, 2, 1)
    rhs = (frames.xp - frames.params[ids][:, 4:6, None] - rhs) * sw
    j2 = jac.reshape(f, -1, e)
    blocks = np.zeros((n_frames, e, e))
    g = np.zeros((n_frames, e))
    blocks[ids] = j2.transpose(0, 2, 1) @ j2
    g[ids] = (j2.transpose(0, 2, 1) @ rhs.reshape(len(ids), -1, 1))[..., 0]
    ab, prior_rhs = _expression_prior(m, lam, scale, n_frames, blocks)
    if energy is None or energy.bound(b)[1] is None:
        return _solve_banded(ab, g.ravel() + prior_rhs).reshape(n_frames, e)
    weight = scale * lam["prior_bound"]
    below, over = energy.bound(b)[2:]
    for _ in range(_BOUND_ROUNDS):
        ab_k = ab.copy()
        _add_blocks(ab_k, _bound_hessian(below, over, weight))
        b = _solve_banded(ab_k, g.ravel() + prior_rhs + np.repeat(weight * over, e)).reshape(n_frames, e)
        _, _, below_new, over_new = energy.bound(b)
        if np.array_equal(below_new, below) and np.array_equal(over_new, over):
            break
        below, over = below_new, over_new
    return b


def _cameras_of(params: np.ndarray) -> tuple:
    """``F`` WeakPerspective of parameters ``(F, 6)``, angles wrapped to the canonical range
    (:func:`~facegeo.fit.cameras.camera_from_params` for all frames at once)."""
    cy, sy = np.cos(params[:, 0]), np.sin(params[:, 0])
    cp, sp = np.cos(params[:, 1]), np.sin(params[:, 1])
    cr, sr = np.cos(params[:, 2]), np.sin(params[:, 2])
    # R = Rz Rx Ry: R[2,1] = sin(pitch), R[2,0] = -cos(pitch) sin(yaw), R[2,2] = cos(pitch) cos(yaw),
    # R[0,1] = -sin(roll) cos(pitch), R[1,1] = cos(roll) cos(pitch) (facegeo.camera.angles_from_rotation)
    pitch = np.arcsin(np.clip(sp, -1.0, 1.0))
    yaw = np.arctan2(cp * sy, cp * cy)
    roll = np.arctan2(sr * cp, cr * cp)
    scale = np.exp(params[:, 3])
    return tuple(WeakPerspective(float(s_), float(y_), float(p_), float(r_), float(tx), float(ty))
                 for s_, y_, p_, r_, tx, ty in zip(scale, yaw, pitch, roll, params[:, 4], params[:, 5]))


def _check_video_landmarks(landmarks) -> tuple[np.ndarray, np.ndarray]:
    x = check_array("landmarks", landmarks, (None, N_LANDMARKS, 2), finite=False)
    if len(x) < 3:
        raise InputError(f"landmarks: a video fit needs at least 3 frames, got {len(x)}")
    if np.isinf(x).any():
        raise InputError("landmarks: infinite coordinates (mark frames without a face with NaN)")
    found = np.isfinite(x).all(axis=(1, 2))
    if not found.any():
        raise InputError("landmarks: no frame has landmarks (all NaN)")
    # the spread of every frame at once; the frames near a limit checked one by one (the message)
    pts = x[found]
    sv = np.linalg.svd(pts - pts.mean(axis=1, keepdims=True), compute_uv=False) / np.sqrt(N_LANDMARKS)
    near = (sv[:, 0] < 1.01 * MIN_SPREAD_PX) | (sv[:, 1] < 1.01 * MIN_ASPECT * sv[:, 0])
    for t in np.flatnonzero(found)[near]:
        check_point_spread(f"landmarks[{t}]", x[t])
    return x, found


def _resolve_kind(kind: str, model, family: str) -> str:
    if kind == "auto":
        if isinstance(model, TensorModel):
            return "tensor"
        if family not in VIDEO_KIND:
            fit_defaults("video_tensor", family)           # raises the error naming the known families
        return VIDEO_KIND[family]
    if kind not in VIDEO_KINDS:
        raise UnknownNameError(f"kind: unknown {kind!r}; known: auto, {', '.join(VIDEO_KINDS)}")
    if kind == "mixture" and isinstance(model, TensorModel):
        raise InputError("kind 'mixture' needs the per-expression models (a dict of PCAModel), not a TensorModel")
    return kind


def fit_video(landmarks, model, definition: LandmarkDefinition, *, kind: str = "auto", smooth: float | None = None,
              smooth2: float | None = None, prior_identity: float | None = None,
              prior_expression: float | None = None, weights=TUNED, family: str = "corpus",
              max_iterations: int = 30, tol: float = 1e-5, contour: str = "closest", neutral: str = "neutral",
              identity=None, coarse: bool = True, mesh_tol: float | None = None,
              prior_bound: float | None = None, progress: bool = False) -> VideoFitResult:
    """Fit a video's landmark track with one identity, per-frame expressions and cameras (Algorithm 8).

    Parameters
    ----------
    landmarks : (F, 68, 2) float, px
        Per frame; a frame with any NaN has no landmarks (its expression and camera are
        interpolated). ``F >= 3``.
    model : TensorModel or dict str -> PCAModel
        A tensor (``kind="tensor"``), or per-expression models with training shapes (as
        :func:`facegeo.cli._common.resolve_model` returns): ``kind="mixture"`` uses them directly,
        ``"tensor"`` their full-rank tensor (:func:`tensor_of_models`).
    definition : LandmarkDefinition
    kind : "auto" | "tensor" | "mixture"
        ``"auto"``: a TensorModel is fitted as a tensor, a dict with the family's default kind
        (:data:`facegeo.fit.defaults.VIDEO_KIND`).
    smooth, smooth2 : float, dimensionless
        ``lambda_1`` and ``lambda_2`` of the first- and second-difference terms (module docstring).
    prior_identity, prior_expression : float, dimensionless
        ``lambda_gamma`` and ``lambda_b``.
    prior_bound : float, dimensionless
        ``lambda_c``: the mixture kind's term on weights outside the convex range (module
        docstring; 0: none). The tensor kind has none.
    weights : dict, (68,) array or None
        Per-landmark weights (as :func:`facegeo.fit.fit_single`).
    family : "corpus" | "sfm"
        Whose tuned values (``video_tensor`` / ``video_mixture`` of :mod:`facegeo.fit.defaults`)
        fill the parameters left at None / TUNED.
    max_iterations : int
        Outer iterations (each: cameras, jaw, identity, expressions).
    tol : float
        Converged when an iteration lowers the energy by less than this fraction.
    mesh_tol : float, mm, optional
        Converged also when an iteration moves the faces' landmark and contour vertices (model
        space, every frame with landmarks) by less than this RMS distance (None: :data:`MESH_TOL`;
        0: the energy rule alone).
    contour : str
        Jaw matching rule (:data:`facegeo.fit.CONTOUR_MODES`).
    neutral : str
        The neutral expression's name among the models (mixture).
    identity : (I,) float, optional
        Hold the identity at these coefficients (e.g. :func:`identity_from_mesh`, or one fitted on
        a single frame): only cameras and expressions are fitted.
    coarse : bool
        Start a clip of at least :data:`COARSE_MIN_FRAMES` frames with landmarks from the fit of
        every k-th of them (about :data:`COARSE_FRAMES` frames, the same weights, tolerance
        :data:`COARSE_TOL`): its identity, and its expressions and cameras interpolated over the
        frames (:func:`_coarse_start`); then :data:`COARSE_CHORD_ROUNDS` chord rounds follow each
        joint step. False: from the prior's identity and expressions.
    progress : bool
        A progress bar over the iterations on stderr.

    Returns
    -------
    VideoFitResult

    Raises
    ------
    ShapeError, InputError, UnknownNameError
        Bad shapes, fewer than 3 frames, no frame with landmarks, degenerate landmarks, an unknown kind.
    """
    from ..progress import progress as progress_bar

    x, found = _check_video_landmarks(landmarks)
    kind = _resolve_kind(kind, model, family)
    lam = resolve(f"video_{kind}", family, smooth=smooth, smooth2=smooth2, prior_identity=prior_identity,
                  prior_expression=prior_expression, weights=weights, prior_bound=prior_bound)
    if lam["prior_bound"] is None:                          # not stored for the tensor kind
        lam["prior_bound"] = 0.0
    for k in ("smooth", "smooth2", "prior_identity", "prior_expression", "prior_bound"):
        if not np.isfinite(lam[k]) or lam[k] < 0:
            raise InputError(f"{k}: expected a non-negative weight, got {lam[k]}")
    w = check_weights(lam["weights"])
    rows = landmark_rows(definition)
    names: tuple = ()
    if kind == "tensor":
        tensor = model if isinstance(model, TensorModel) else tensor_of_models(_check_models(model, neutral), neutral)
        rows.check_vertices(tensor.n_vertices)
        bil = _tensor_parts(tensor, rows)
        keep = tensor
    else:
        models = _check_models(model, neutral)
        names = (neutral, *[n for n in models if n != neutral])
        rows.check_vertices(models[neutral].n_vertices)
        bil = _mixture_parts(models, list(names), rows)
        keep = models
    if kind == "mixture" and lam["prior_expression"] == 0 and not found.all():
        raise InputError("prior_expression: must be positive when frames have no landmarks (mixture kind)")
    scale = prior_scale(bil.means, rows, w)
    mesh_tol = MESH_TOL if mesh_tol is None else float(mesh_tol)
    if not np.isfinite(mesh_tol) or mesh_tol < 0:
        raise InputError(f"mesh_tol: expected a non-negative distance (mm), got {mesh_tol}")
    lam_given = lam
    # the identity prior counts once per frame with landmarks, as the data term does (a clip's
    # identity is then as sure of its prior relative to each frame as a single photo's fit)
    lam = {**lam, "prior_identity": lam["prior_identity"] * int(found.sum())}
    frames = _Frames(x, found, w, rows, check_contour(contour))
    n_f = len(x)
    fixed = identity is not None
    gamma = bil.gamma0.copy() if not fixed else check_array("identity", identity, bil.gamma0.shape)
    b = np.tile(bil.b0, (n_f, 1))
    energy = _Energy(bil, frames, lam, scale)
    maps = _identity_maps(bil, rows)

    _initial_cameras(frames, bil.deform(gamma)[0] + bil.deform(gamma)[1] @ bil.b0)
    rounds = _CHORD_ROUNDS
    if coarse and len(frames.idx) >= COARSE_MIN_FRAMES:
        rounds = COARSE_CHORD_ROUNDS
        start = _coarse_start(x, frames.idx, model, definition, kind=kind, lam=lam_given, family=family,
                              contour=contour, neutral=neutral, identity=identity)
        gamma, b, frames.params[:] = start
    _contour_step(frames, bil, gamma, b)
    energies = [{"iteration": 0, "step": "start", **energy(gamma, b)}]
    converged = False
    it = 0
    mu = _MU0
    last = (gamma, b[frames.idx]) if mesh_tol > 0 else None
    with progress_bar(total=int(max_iterations), desc="video fit", unit="iteration", enabled=progress) as bar:
        joint_ok = False
        for it in range(1, int(max_iterations) + 1):
            before = energies[-1]["total"]
            # after an accepted joint step (which moves every camera and expression too) the
            # separate camera and expression steps gain next to nothing: they run only after a refusal
            if not joint_ok:
                _camera_step(frames, _landmark_points(bil, frames, gamma, b))
                energies.append({"iteration": it, "step": "camera", **energy(gamma, b)})
            _contour_step(frames, bil, gamma, b)
            energies.append({"iteration": it, "step": "contour", **energy(gamma, b)})
            gamma, b, moved, e_new, mu, (h_gg, g_g), chord = _joint_step(
                bil, frames, gamma, b, lam, scale, energy, energies[-1]["total"], mu, maps, fixed_identity=fixed)
            joint_ok = moved is not None
            if joint_ok:                                    # a joint LM step that lowered the energy
                energies.append({"iteration": it, "step": "joint", **e_new})
                for _ in range(rounds if chord is not None else 0):
                    # the jaw re-matched and a chord step in everything, both kept while they gain
                    prev = energies[-1]["total"]
                    _contour_step(frames, bil, gamma, b)
                    r = _weighted_residuals(bil, frames, gamma, b)
                    energies.append({"iteration": it, "step": "contour", **energy(gamma, b, r)})
                    step = _chord_step(bil, frames, chord, gamma, b, lam, scale, energy, energies[-1]["total"], r)
                    if step is None:
                        break
                    gamma, b, e_new = step
                    energies.append({"iteration": it, "step": "joint", **e_new})
                    if prev - e_new["total"] <= tol * prev:
                        break
            elif not fixed:                                 # else the exact identity step (Algorithm 8)
                gamma = _identity_only(gamma, h_gg, g_g)
                energies.append({"iteration": it, "step": "identity", **energy(gamma, b)})
            if it == 1 or not joint_ok:
                b_new = _expression_step(bil, frames, gamma, b, lam, scale, n_f, energy)
                e_new = energy(gamma, b_new)
                # without the bound the step is the exact minimum; with it, kept only if it gains
                if energy.bound(b)[1] is None or e_new["total"] <= energies[-1]["total"]:
                    b = b_new
                else:
                    e_new = {k: energies[-1][k] for k in ("total", "data", "smooth", "prior")}
                energies.append({"iteration": it, "step": "expression", **e_new})
            bar.update(1)
            if before - energies[-1]["total"] <= tol * max(before, 1e-30):
                converged = True
                break
            if last is not None:
                last, prev = (gamma, b[frames.idx]), last
                if _mesh_move(bil, *prev, *last) < mesh_tol:
                    converged = True
                    break
    _interpolate_cameras(frames)
    cams = _cameras_of(frames.params)
    res = _projected(bil, frames, gamma, b) - frames.xp
    rms = np.full(n_f, np.nan)
    rms[frames.idx] = np.sqrt(np.mean(np.sum(res * res, axis=1), axis=1))
    if not np.all(np.isfinite(gamma)) or not np.all(np.isfinite(b)):
        raise InputError("the video fit diverged: non-finite coefficients")
    expressions = b if kind == "tensor" else np.concatenate([1.0 - b.sum(1, keepdims=True), b], axis=1)
    if not converged:
        warnings.warn(f"fit_video: not converged after {it} iterations", RuntimeWarning, stacklevel=2)
    return VideoFitResult(kind, gamma.copy(), np.ascontiguousarray(expressions), cams, rms, found.copy(), energies,
                          it, converged, keep, names)


def _coarse_start(x, idx, model, definition, *, kind, lam, family, contour, neutral, identity):
    """``(gamma (I,), b (F, E), params (F, 6))``: a start for the fit of ``x (F, 68, 2)`` from a coarser clip.

    Every k-th of the frames with landmarks ``idx`` (k such that about :data:`COARSE_FRAMES` remain, and
    the last) is fitted with the same weights (``lam``, as resolved; the identity prior counts once per
    coarse frame, so it means the same against the data) to the looser tolerance :data:`COARSE_TOL`;
    its identity is the start's, its expressions and camera parameters (angles unwrapped) are
    interpolated linearly over all ``F`` frames (held at the ends).

    Why: on real tracks the identity and the expression weights walk a long, curved valley (the
    model's expressions combine with large weights of opposite sign to reach a face the model does
    not span, and the steps in all unknowns follow it slowly: 13-30 iterations on 1000 frames of
    franck.webm and cap12_edit.webm). The coarse clip walks the same valley at a tenth of the cost
    per iteration; from its end the full fit needs a few iterations (the frames' own cameras and
    expressions, which converge quickly once the identity is right).
    """
    from .cameras import camera_params

    sub = _coarse_frames(idx)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)             # the coarse fit's own convergence
        fit = fit_video(x[sub], model, definition, kind=kind, smooth=lam["smooth"], smooth2=lam["smooth2"],
                        prior_identity=lam["prior_identity"], prior_expression=lam["prior_expression"],
                        prior_bound=lam.get("prior_bound"), weights=lam["weights"], family=family,
                        tol=COARSE_TOL, mesh_tol=COARSE_MESH_TOL,
                        contour=contour, neutral=neutral, identity=identity, coarse=False)
    b = fit.expressions if kind == "tensor" else fit.expressions[:, 1:]
    params = np.array([camera_params(c) for c in fit.cameras])
    params[:, :3] = np.unwrap(params[:, :3], axis=0)
    t = np.arange(len(x))
    interp = np.stack([np.interp(t, sub, col) for col in np.concatenate([b, params], axis=1).T], axis=1)
    return fit.identity.copy(), np.ascontiguousarray(interp[:, :b.shape[1]]), interp[:, b.shape[1]:]


def _coarse_frames(idx) -> np.ndarray:
    """The coarse clip of :func:`_coarse_start`: every k-th of the frame indices ``idx (n,)`` (k such that
    about :data:`COARSE_FRAMES` remain) and the last."""
    idx = np.asarray(idx)
    k = max(1, int(np.ceil(len(idx) / COARSE_FRAMES)))
    sub = idx[::k]
    return sub if sub[-1] == idx[-1] else np.append(sub, idx[-1])


def _check_models(model, neutral: str) -> dict:
    from .joint import check_expression_models

    if not isinstance(model, dict):
        raise InputError(f"model: expected a TensorModel or a dict of PCAModel, got {type(model).__name__}")
    models = check_expression_models(model)
    if neutral not in models:
        raise UnknownNameError(f"neutral: unknown expression model {neutral!r}; known: {', '.join(models)}")
    return models


def identity_from_mesh(model, vertices, *, neutral: str = "neutral") -> np.ndarray:
    """Identity coefficients (I,) whose neutral face is nearest ``vertices`` (n, 3) mm (3D least squares).

    ``model``: a TensorModel (``gamma`` with the neutral expression's coefficients) or per-expression
    models (the mixture's ``gamma``: weights of the training identities in the neutral model), as
    :func:`fit_video` takes. A tiny ridge keeps the solve defined when the training set is rank-deficient.
    """
    if isinstance(model, TensorModel):
        v = check_array("vertices", vertices, (model.n_vertices, 3)).ravel()
        jac = np.einsum("vei,e->vi", model.core, model.neutral_coefficients)
        mean = model.mean
    else:
        base = _check_models(model, neutral)[neutral]
        if base.training is None:
            raise InputError(f"model {neutral!r} keeps no training shapes")
        v = check_array("vertices", vertices, (base.n_vertices, 3)).ravel()
        jac = base.training.T
        mean = base.mean
    h = jac.T @ jac
    h[np.diag_indices_from(h)] += 1e-10 * max(float(np.trace(h)) / len(h), 1e-12)
    return np.linalg.solve(h, jac.T @ (v - mean))
