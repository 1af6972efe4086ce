"""Dense 2D flow between two image-space meshes with vertex correspondence, and its helpers.

- :mod:`.maps`: :func:`backward_map` (destination image -> source coordinates, with a
  visibility mask), :func:`forward_flow` (displacement on the source image), and the thesis's
  :func:`expression_flow` / :func:`alignment_flow`.
- :mod:`.extend`: :func:`extend_flow`, harmonic extension to the whole image (fold repair).
- :mod:`.smooth`: :func:`smooth_flow`, mask-aware Gaussian smoothing.
- :mod:`.fields`: the field types and operations: :func:`identity_map`, :func:`flow_to_map` /
  :func:`map_to_flow`, :func:`compose_maps`, :func:`jacobian_determinant`, :func:`is_fold_free`
  and :data:`OUTSIDE` ("no source").
- :mod:`.flo`: Middlebury ``.flo`` files.
- :mod:`.boundary`: :func:`blend_face_map`, one map for a whole frame from a face map and an outer
  (optical-flow) map, joined by moving least squares; :func:`limit_displacement`.

Warping images by a map (resampling) is :func:`facegeo.imageops.warp`.
"""

from .boundary import blend_face_map, limit_displacement
from .extend import extend_flow, extend_map, harmonic_fill
from .fields import (OUTSIDE, compose_maps, flow_to_map, identity_map, is_fold_free, jacobian_determinant,
                     map_to_flow)
from .flo import read_flo, write_flo
from .maps import alignment_flow, backward_map, common_cameras, expression_flow, forward_flow
from .smooth import smooth_flow

__all__ = ["backward_map", "forward_flow", "expression_flow", "alignment_flow", "common_cameras", "OUTSIDE",
           "extend_flow", "extend_map",
           "harmonic_fill", "smooth_flow", "read_flo", "write_flo",
           "identity_map", "flow_to_map", "map_to_flow", "compose_maps", "jacobian_determinant", "is_fold_free",
           "blend_face_map", "limit_displacement"]
