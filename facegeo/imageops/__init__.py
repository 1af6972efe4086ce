"""Image operations on plain arrays: warping by backward maps, map composition, fold checks."""

from .warp import (compose_maps, flow_to_map, identity_map, is_fold_free, jacobian_determinant, map_to_flow,
                   sample, warp)

__all__ = ["warp", "identity_map", "flow_to_map", "map_to_flow", "compose_maps", "sample",
           "jacobian_determinant", "is_fold_free"]
