"""Linear (PCA) morphable models of shapes with vertex correspondence.

Shapes are flattened to ``(3n,)`` in xyzxyz order (model space, millimetres). Coefficients are
in standard-normal units: ``shape = mean + basis @ (stddev * c)``, so the prior of a
coefficient vector is ``exp(-|c|^2 / 2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ShapeError, UnknownNameError
from ..validate import check_array

__all__ = ["PCAModel", "build_pca", "build_expression_models", "principal_subjects", "flatten_shapes"]


def flatten_shapes(name: str, shapes) -> np.ndarray:
    """``(s, n, 3)`` shapes -> ``(s, 3n)`` float64 rows (xyzxyz)."""
    arr = check_array(name, shapes, (None, None, 3))
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ShapeError(f"{name}: expected at least one shape with at least one vertex, got {arr.shape}")
    return arr.reshape(arr.shape[0], -1)


@dataclass(frozen=True)
class PCAModel:
    """A PCA shape model.

    Attributes
    ----------
    mean : (3n,) float64
        Mean shape, xyzxyz, mm.
    basis : (3n, k) float64
        Orthonormal principal directions.
    stddev : (k,) float64
        Standard deviation (mm) of the training shapes along each direction.
    name : str
    training : (s, 3n) float64 or None
        Mean-centred training shapes (kept by per-expression models for the joint fit).
    """

    mean: np.ndarray
    basis: np.ndarray
    stddev: np.ndarray
    name: str = ""
    training: np.ndarray | None = None

    def __post_init__(self):
        mean = check_array("mean", self.mean, (None,))
        if mean.size % 3:
            raise ShapeError(f"mean: expected length 3n, got {mean.size}")
        basis = check_array("basis", self.basis, (mean.size, None))
        stddev = check_array("stddev", self.stddev, (basis.shape[1],))
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "basis", basis)
        object.__setattr__(self, "stddev", stddev)
        if self.training is not None:
            object.__setattr__(self, "training", check_array("training", self.training, (None, mean.size)))

    @property
    def n_vertices(self) -> int:
        return self.mean.size // 3

    @property
    def n_components(self) -> int:
        return self.basis.shape[1]

    @property
    def eigenvalues(self) -> np.ndarray:
        """``(k,)`` variances (mm^2)."""
        return self.stddev ** 2

    def shape(self, coefficients=None) -> np.ndarray:
        """``(n, 3)`` shape for ``(k,)`` standard-normal coefficients (None or fewer = zeros after)."""
        c = np.zeros(self.n_components)
        if coefficients is not None:
            given = check_array("coefficients", coefficients, (None,))
            if given.size > self.n_components:
                raise ShapeError(f"coefficients: expected at most {self.n_components} values, got {given.size}")
            c[:given.size] = given
        return (self.mean + self.basis @ (self.stddev * c)).reshape(-1, 3)

    def project(self, shape) -> np.ndarray:
        """``(k,)`` standard-normal coefficients of the orthogonal projection of an ``(n, 3)`` shape."""
        v = check_array("shape", shape, (self.n_vertices, 3)).ravel()
        sd = np.where(self.stddev > 0, self.stddev, 1.0)
        return (self.basis.T @ (v - self.mean)) / sd


def build_pca(shapes, *, n_components: int | None = None, variance: float = 0.99,
              keep_training: bool = False, name: str = "") -> PCAModel:
    """PCA of corresponding shapes.

    Parameters
    ----------
    shapes : (s, n, 3) float, mm
    n_components : int, optional
        Number of components to keep (at most ``s - 1``); overrides ``variance``.
    variance : float in (0, 1]
        Otherwise keep the fewest components explaining this fraction of the variance.
    keep_training : bool
        Store the ``(s, 3n)`` mean-centred training shapes in the model.
    """
    x = flatten_shapes("shapes", shapes)
    s = x.shape[0]
    if s < 2:
        raise ShapeError(f"shapes: PCA needs at least 2 shapes, got {s}")
    mean = x.mean(0)
    centred = x - mean
    # thin SVD of the (s, 3n) data: right singular vectors are the principal directions
    _, sv, vt = np.linalg.svd(centred, full_matrices=False)
    var = sv ** 2 / (s - 1)
    rank = int(np.sum(sv > sv[0] * 1e-10)) if sv[0] > 0 else 0
    if n_components is None:
        if not 0 < variance <= 1:
            raise ShapeError(f"variance: expected a fraction in (0, 1], got {variance}")
        total = var[:rank].sum()
        k = rank if total == 0 else int(np.searchsorted(np.cumsum(var[:rank]) / total, variance - 1e-12) + 1)
        k = min(max(k, 1), max(rank, 1))
    else:
        k = int(n_components)
        if not 1 <= k <= min(s - 1, x.shape[1]):
            raise ShapeError(f"n_components: expected 1..{min(s - 1, x.shape[1])}, got {n_components}")
    return PCAModel(mean, np.ascontiguousarray(vt[:k].T), np.sqrt(var[:k]), name,
                    centred if keep_training else None)


def principal_subjects(stack, k: int) -> np.ndarray:
    """The identities of ``stack`` reduced to ``k + 1`` principal subjects, ``(k + 1, E, n, 3)`` mm.

    Each identity is one vector (all its expressions together); the principal subjects have
    the identities' mean and, in the span of their top ``k`` principal components, the same
    sample covariance (nothing outside it): ``mean + sqrt(k) H diag(sigma) V^T`` with ``V``,
    ``sigma`` the components and their standard deviations and ``H`` the ``(k + 1, k)``
    Helmert basis (orthonormal columns summing to zero). Expression models built from them are
    the identities' models truncated to ``k`` components of joint identity variation, with
    ``k + 1`` "subjects" for the joint fit's shared identity instead of ``I``.

    Parameters
    ----------
    stack : (I, E, n, 3) float, mm
    k : int, 1 .. I - 1
    """
    arr = check_array("stack", stack, (None, None, None, 3))
    n_id = arr.shape[0]
    if not 1 <= int(k) <= n_id - 1:
        raise ShapeError(f"k: expected 1..{n_id - 1} principal subjects' components for {n_id} identities, got {k}")
    k = int(k)
    x = arr.reshape(n_id, -1)
    mean = x.mean(0)
    centred = x - mean
    # top components from the (I, I) Gram matrix: much cheaper than an SVD of the (I, 3nE) data
    lam, u = np.linalg.eigh(centred @ centred.T)
    order = np.argsort(lam)[::-1][:k]
    sv = np.sqrt(np.maximum(lam[order], 0.0))
    if sv[-1] <= sv[0] * 1e-6:
        raise ShapeError(f"k: the identities span fewer than {k} dimensions")
    vt = (u[:, order] / sv).T @ centred
    helmert = np.zeros((k + 1, k))
    for j in range(1, k + 1):
        helmert[:j, j - 1] = 1.0 / np.sqrt(j * (j + 1))
        helmert[j, j - 1] = -j / np.sqrt(j * (j + 1))
    rows = mean + np.sqrt(k) * (helmert * (sv[:k] / np.sqrt(n_id - 1))) @ vt[:k]
    return rows.reshape(k + 1, *arr.shape[1:])


def build_expression_models(stack, expressions, *, components: int | None = None) -> dict[str, PCAModel]:
    """One PCA per expression over the identities, all components and training shapes kept.

    Parameters
    ----------
    stack : (I, E, n, 3) float, mm
        Identity ``i`` under expression ``e``; row ``i`` of every model's training matrix is
        the same subject, which the joint fit relies on.
    expressions : sequence of E str
    components : int, optional
        With ``k`` below ``I - 1``, the identities are first reduced to ``k + 1``
        :func:`principal_subjects` (``k`` components per model; the fits' cost grows with it);
        ``None`` or at least ``I - 1``: the identities themselves.
    """
    arr = check_array("stack", stack, (None, None, None, 3))
    names = [str(e) for e in expressions]
    if len(names) != arr.shape[1]:
        raise ShapeError(f"expressions: expected {arr.shape[1]} names, got {len(names)}")
    if len(set(names)) != len(names):
        raise UnknownNameError(f"expressions: duplicate names in {names}")
    if components is not None:
        if int(components) < 1:
            raise ShapeError(f"components: expected at least 1, got {components}")
        if int(components) < arr.shape[0] - 1:
            arr = principal_subjects(arr, int(components))
    return {name: build_pca(arr[:, e], variance=1.0, keep_training=True, name=name)
            for e, name in enumerate(names)}
