"""Image operations on plain arrays: warping by backward maps (resampling), Poisson blending, crops,
detail enhancement, 2D alignment, and the sparse grid Laplacian they share with :mod:`facegeo.flow`.

Operations on the map and flow fields themselves (identity map, flow <-> map, composition,
Jacobians, fold checks) are in :mod:`facegeo.flow.fields`.
"""

from .laplacian import grid_laplacian
from .warp import OUTSIDE, sample, warp

__all__ = ["warp", "sample", "OUTSIDE", "grid_laplacian"]
