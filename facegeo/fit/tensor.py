"""Fits with a 3-mode tensor model (thesis chapter 4): shared identity, continuous expressions.

Shared identity coefficients ``gamma``, continuous expression coefficients ``beta_p`` per photo
(so mixtures of expressions are representable). Alternating least squares first (gamma with the
betas fixed, then each beta with gamma fixed, each step jointly with the cameras, see
:func:`facegeo.fit._solver.lm_solve`), then, because ALS converges slowly, Levenberg-Marquardt
on all coefficients and cameras together with jaw re-matching. Priors are Gaussian on the
coefficients with the mean and spread of the training identities / expressions (Eqs. 4.4-4.5
with the correction of Eq. 4.11: ``+ lambda_gamma`` on the identity block); their weights and
the landmark weights default to :mod:`facegeo.fit.defaults`.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..landmarks.definition import LandmarkDefinition
from ..models.tensor import TensorModel
from ._solver import Photo, check_landmarks, check_weights, finish, landmark_rows, lm_solve, prior_scale
from .defaults import TUNED, resolve
from .results import JointFitResult

__all__ = ["fit_tensor", "fit_joint_tensor"]


def _tensor_priors(tensor: TensorModel, prior_identity: float, prior_expression: float, n_p: int):
    """Prior rows and right-hand sides: identity ``(rows, rhs)``, expression ``(rows, rhs)`` and
    both for the joint vector ``theta = [gamma, beta_1, ..., beta_P]``."""
    mu_g, sd_g = tensor.identity_prior()
    mu_b, sd_b = tensor.expression_prior()
    pr_g = np.sqrt(prior_identity) * np.diag(1 / sd_g), np.sqrt(prior_identity) * mu_g / sd_g
    pr_b = np.sqrt(prior_expression) * np.diag(1 / sd_b), np.sqrt(prior_expression) * mu_b / sd_b
    n_g, n_b = tensor.n_identity, tensor.n_expression
    prior_rows = np.zeros((n_g + n_p * n_b, n_g + n_p * n_b))
    prior_rows[:n_g, :n_g] = pr_g[0]
    prior_rhs = np.concatenate([pr_g[1]] + [pr_b[1]] * n_p)
    for i in range(n_p):
        sl = slice(n_g + i * n_b, n_g + (i + 1) * n_b)
        prior_rows[sl, sl] = pr_b[0]
    return pr_g, pr_b, (prior_rows, prior_rhs)


def _bilinear(mean_c, core_c, n_g, n_b, i):
    """Photo ``i``'s shape as a function of ``theta = [gamma, beta_1, ...]`` for :func:`lm_solve`."""
    blk = slice(n_g + i * n_b, n_g + (i + 1) * n_b)

    def f(theta, sel):
        g = theta[:n_g]
        b = theta[blk]
        c = core_c[sel]
        cg = np.einsum("kdei,i->kde", c, g)
        jac = np.zeros((len(sel), 3, len(theta)))
        jac[:, :, :n_g] = np.einsum("kdei,e->kdi", c, b)
        jac[:, :, blk] = cg
        return mean_c[sel] + cg @ b, jac
    return f


def fit_tensor(landmarks_list, tensor: TensorModel, definition: LandmarkDefinition, *, weights=TUNED,
               prior_identity: float | None = None, prior_expression: float | None = None,
               max_iterations: int = 30, tol: float = 1e-3, contour: str = "closest", als_sweeps: int = 2,
               family: str = "corpus"):
    """Fit any number of photos of one person with a tensor model (shared identity).

    ``prior_identity`` / ``prior_expression`` (dimensionless, times
    :func:`facegeo.fit._solver.prior_scale` of the tensor's mean) weigh ``|(gamma - mean) / sd|^2`` and
    ``|(beta_p - mean) / sd|^2`` over the training identities' / expressions' coefficients;
    ``None`` (default): the tuned values of :mod:`facegeo.fit.defaults` (``weights`` as in :func:`facegeo.fit.fit_single`).
    ``als_sweeps`` alternating sweeps (identity with the expressions fixed, then each photo's
    expression with the identity fixed, cameras refined in each) start the fit; then every
    pass solves all coefficients and cameras together and re-matches the jaw, until the
    correspondences stop changing.

    Returns ``(results, identity, iterations, converged)``: a list of FitResult (coefficients
    = expression coefficients ``(E',)``), the ``(I',)`` identity coefficients.
    """
    tuned = resolve("tensor", family, weights=weights, prior_identity=prior_identity,
                    prior_expression=prior_expression)
    if not isinstance(tensor, TensorModel):
        raise InputError(f"tensor: expected a TensorModel, got {type(tensor).__name__}")
    xs = [check_landmarks(f"landmarks[{i}]", x) for i, x in enumerate(landmarks_list)]
    if not xs:
        raise InputError("landmarks_list: expected at least one (68, 2) landmark array")
    w = check_weights(tuned["weights"])
    rows = landmark_rows(definition)
    rows.check_vertices(tensor.n_vertices)
    mean_c = tensor.mean[rows.xyz].reshape(-1, 3)
    core_c = tensor.core[rows.xyz].reshape(len(rows.cand), 3, tensor.n_expression, tensor.n_identity)
    n_g, n_b, n_p = tensor.n_identity, tensor.n_expression, len(xs)
    scale = prior_scale([tensor.mean], rows, w)               # dimensionless weights -> mm^2
    pr_g, pr_b, (prior_rows, prior_rhs) = _tensor_priors(tensor, tuned["prior_identity"] * scale,
                                                         tuned["prior_expression"] * scale, n_p)
    gamma = tensor.identity_prior()[0].copy()
    betas = [tensor.neutral_coefficients for _ in xs]
    photos = [Photo(x, w, rows, contour, True) for x in xs]

    def shape_c(b, g):
        return mean_c + np.einsum("qdei,e,i->qd", core_c, b, g)

    shapes = [shape_c(b, gamma) for b in betas]
    for ph, sc in zip(photos, shapes):
        ph.update(sc)
    converged = False
    it = 0
    for it in range(1, int(max_iterations) + 1):
        if it <= als_sweeps:            # alternating least squares: identity, then expressions
            lin_g = [(mean_c, np.einsum("qdei,e->qdi", core_c, b)) for b in betas]
            gamma = lm_solve(photos, lin_g, pr_g[0], pr_g[1], gamma)
            jac_b = np.einsum("qdei,i->qde", core_c, gamma)
            betas = [lm_solve([ph], [(mean_c, jac_b)], pr_b[0], pr_b[1], b) for ph, b in zip(photos, betas)]
        else:                           # then all coefficients and cameras together
            theta = lm_solve(photos, [_bilinear(mean_c, core_c, n_g, n_b, i) for i in range(n_p)], prior_rows,
                             prior_rhs, np.concatenate([gamma, *betas]))
            gamma = theta[:n_g]
            betas = [theta[n_g + i * n_b:n_g + (i + 1) * n_b] for i in range(n_p)]
        new = [shape_c(b, gamma) for b in betas]
        step = max(float(np.max(np.abs(a - c))) for a, c in zip(new, shapes))
        shapes = new
        changed = False
        for ph, sc in zip(photos, shapes):
            changed |= ph.rematch(sc)
        if it > als_sweeps and (not changed or step < tol):
            converged = not changed
            break
    mu_g, sd_g = tensor.identity_prior()
    results = [finish(ph, tensor.shape(gamma, b), b, tensor.name or "tensor", it, converged,
                      sd_coefficients=(gamma - mu_g) / sd_g) for ph, b in zip(photos, betas)]
    return results, gamma, it, converged


def fit_joint_tensor(landmarks_target, landmarks_reference, tensor: TensorModel, definition: LandmarkDefinition,
                     **kwargs) -> JointFitResult:
    """Joint fit of two photos with a :class:`TensorModel` (keywords as :func:`fit_tensor`)."""
    (t, r), gamma, it, conv = fit_tensor([landmarks_target, landmarks_reference], tensor, definition, **kwargs)
    rms = float(np.sqrt((t.rms ** 2 + r.rms ** 2) / 2))
    return JointFitResult(t, r, gamma, (t.model_name, r.model_name), {f"{t.model_name}|{r.model_name}": rms},
                          rms, it, conv)
