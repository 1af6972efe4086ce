"""3-mode (vertices x expression x identity) multilinear face model (thesis Eq. 4.1).

``s = mean + core x_2 beta x_3 gamma``: ``core`` is ``(3n, E', I')``, ``beta`` ``(E',)`` expression
coefficients, ``gamma`` ``(I',)`` identity coefficients. Built by N-mode SVD (HOSVD) of the
mean-centred data tensor, truncating the expression and identity modes; the vertex mode is kept
whole (the core is the data projected on the two factor matrices). The training subject ``i``
under expression ``e`` is ``shape(identity_factors[i], expression_factors[e])`` (exact at full
ranks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ShapeError
from ..validate import check_array

__all__ = ["TensorModel", "build_tensor"]


def _stats(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mu = rows.mean(0)
    sd = rows.std(0, ddof=1) if len(rows) > 1 else np.ones(rows.shape[1])
    return mu, np.maximum(sd, 1e-6 * max(float(sd.max(initial=0.0)), 1e-12))


@dataclass(frozen=True)
class TensorModel:
    """Multilinear model.

    Attributes
    ----------
    mean : (3n,) float64
        Mean of all training shapes, xyzxyz, mm.
    core : (3n, E', I') float64
        Core tensor (mm).
    expression_factors : (E, E') float64
        Expression coefficients of the training expressions (orthonormal columns).
    identity_factors : (I, I') float64
        Identity coefficients of the training identities (orthonormal columns).
    expressions : tuple of str
        Names of the E training expressions.
    neutral_index : int
        Which training expression is neutral.
    name : str
    """

    mean: np.ndarray
    core: np.ndarray
    expression_factors: np.ndarray
    identity_factors: np.ndarray
    expressions: tuple = ()
    neutral_index: int = 0
    name: str = ""

    def __post_init__(self):
        mean = check_array("mean", self.mean, (None,))
        core = check_array("core", self.core, (mean.size, None, None))
        ue = check_array("expression_factors", self.expression_factors, (None, core.shape[1]))
        ui = check_array("identity_factors", self.identity_factors, (None, core.shape[2]))
        names = tuple(str(e) for e in self.expressions) or tuple(f"e{j}" for j in range(len(ue)))
        if len(names) != len(ue):
            raise ShapeError(f"expressions: expected {len(ue)} names, got {len(names)}")
        if not 0 <= int(self.neutral_index) < len(ue):
            raise ShapeError(f"neutral_index: expected 0..{len(ue) - 1}, got {self.neutral_index}")
        for k, v in (("mean", mean), ("core", core), ("expression_factors", ue), ("identity_factors", ui),
                     ("expressions", names), ("neutral_index", int(self.neutral_index))):
            object.__setattr__(self, k, v)

    @property
    def n_vertices(self) -> int:
        return self.mean.size // 3

    @property
    def n_expression(self) -> int:
        return self.core.shape[1]

    @property
    def n_identity(self) -> int:
        return self.core.shape[2]

    @property
    def neutral_coefficients(self) -> np.ndarray:
        """``(E',)`` expression coefficients of the neutral training expression."""
        return self.expression_factors[self.neutral_index].copy()

    def identity_prior(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation ``(I',)`` of the training identities' coefficients."""
        return _stats(self.identity_factors)

    def expression_prior(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation ``(E',)`` of the training expressions' coefficients."""
        return _stats(self.expression_factors)

    def shape(self, identity_coeffs, expression_coeffs) -> np.ndarray:
        """``(n, 3)`` shape (mm) for ``(I',)`` identity and ``(E',)`` expression coefficients."""
        g = check_array("identity_coeffs", identity_coeffs, (self.n_identity,))
        b = check_array("expression_coeffs", expression_coeffs, (self.n_expression,))
        return (self.mean + np.einsum("vei,e,i->v", self.core, b, g, optimize=True)).reshape(-1, 3)


def build_tensor(stack, *, n_identity: int | None = None, n_expression: int | None = None,
                 neutral_index: int = 0, expressions=None, name: str = "") -> TensorModel:
    """HOSVD of an ``(I, E, n, 3)`` stack (identity ``i`` under expression ``e``, mm).

    Parameters
    ----------
    n_identity, n_expression : int, optional
        Ranks kept in the identity and expression modes (default: all, ``I`` and ``E``).
    neutral_index : int
        Index of the neutral expression in the stack.
    expressions : sequence of E str, optional
    """
    arr = check_array("stack", stack, (None, None, None, 3))
    n_i, n_e = arr.shape[:2]
    if n_i < 2 or n_e < 1:
        raise ShapeError(f"stack: expected at least 2 identities and 1 expression, got {arr.shape}")
    ri = n_i if n_identity is None else int(n_identity)
    re = n_e if n_expression is None else int(n_expression)
    if not 1 <= ri <= n_i:
        raise ShapeError(f"n_identity: expected 1..{n_i}, got {n_identity}")
    if not 1 <= re <= n_e:
        raise ShapeError(f"n_expression: expected 1..{n_e}, got {n_expression}")
    x = arr.reshape(n_i, n_e, -1)
    mean = x.mean((0, 1))
    t = x - mean                                      # (I, E, 3n)
    # mode unfoldings through their small Gram matrices
    gi = np.einsum("iev,jev->ij", t, t)
    ge = np.einsum("iev,ifv->ef", t, t)
    ui = np.linalg.eigh(gi)[1][:, ::-1][:, :ri]
    ue = np.linalg.eigh(ge)[1][:, ::-1][:, :re]
    core = np.einsum("iev,ea,ib->vab", t, ue, ui, optimize=True)
    return TensorModel(mean, np.ascontiguousarray(core), np.ascontiguousarray(ue), np.ascontiguousarray(ui),
                       tuple(expressions) if expressions is not None else (), neutral_index, name)
