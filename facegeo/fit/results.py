"""Result types of the fits: :class:`FitResult` (one photo) and :class:`JointFitResult` (two photos)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..camera import WeakPerspective

__all__ = ["FitResult", "JointFitResult", "PLAUSIBLE_PROBABILITY", "plausibility_limit", "mahalanobis"]

PLAUSIBLE_PROBABILITY = 0.99
"""A fit is flagged implausible when its coefficients' Mahalanobis norm exceeds what this share of
faces drawn from the model's own prior reach."""


@lru_cache(maxsize=256)
def plausibility_limit(k: int, probability: float = PLAUSIBLE_PROBABILITY) -> float:
    """The ``probability`` quantile of the norm of ``k`` standard-normal coefficients (chi, k dof):
    ``sqrt(2 P^-1(k/2, probability))`` with the inverse regularised lower incomplete gamma function
    (the same value as ``scipy.stats.chi.ppf``, without importing scipy.stats, which costs ~0.7 s)."""
    from scipy.special import gammaincinv

    return float(math.sqrt(2.0 * gammaincinv(k / 2.0, probability))) if k > 0 else 0.0


def mahalanobis(sd_coefficients) -> tuple[float, float, bool]:
    """``(norm, limit, implausible)`` of coefficients in standard deviations of their model.

    ``norm = |c|`` (the Mahalanobis distance from the mean face), ``limit`` =
    :func:`plausibility_limit` for ``len(c)`` degrees of freedom, ``implausible = norm > limit``.
    """
    c = np.asarray(sd_coefficients, dtype=np.float64).ravel()
    norm = float(np.linalg.norm(c))
    limit = plausibility_limit(c.size)
    return norm, limit, bool(norm > limit)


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
    mahalanobis : float
        Norm of the shape's coefficients in standard deviations of the model (single fit: of
        ``coefficients``; joint fit: of the identity in the chosen model's coefficients; mixture:
        the identity in the neutral model's; tensor: identity ``(gamma - mean) / sd``); NaN if unknown.
    mahalanobis_limit : float
        What 99 % of faces drawn from the model's prior stay under (chi distribution,
        :func:`plausibility_limit`).
    implausible : bool
        ``mahalanobis > mahalanobis_limit``: the landmarks were fitted with an unlikely face.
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
    mahalanobis: float = float("nan")
    mahalanobis_limit: float = float("nan")
    implausible: bool = False


@dataclass(frozen=True)
class JointFitResult:
    """Result of a joint fit of a target and a reference photo.

    Attributes
    ----------
    target, reference : FitResult
        Per-photo results (``model_name`` = the expression model; for the tensor fit
        ``"tensor"`` and ``coefficients`` = that photo's expression coefficients).
    identity : (M,) or (I',) float64
        Shared identity coefficients (training-subject weights, or tensor identity coefficients).
    pair : (str, str)
        Expression models of (target, reference) ("tensor", "tensor" for the tensor fit).
    pair_errors : dict "target|reference" -> float
        RMS (px, over both photos' 68 landmarks) of every pair tried.
    rms : float, px
    iterations : int
    converged : bool
    style : (M,) float64 or None
        :func:`facegeo.fit.fit_joint_mixture` with ``prior_style``: the expression deformations'
        identity offset ``delta``; else None.
    """

    target: FitResult
    reference: FitResult
    identity: np.ndarray
    pair: tuple
    pair_errors: dict = field(default_factory=dict)
    rms: float = 0.0
    iterations: int = 0
    converged: bool = False
    style: np.ndarray | None = None
