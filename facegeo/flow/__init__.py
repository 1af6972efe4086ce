"""Dense 2D flow between two image-space meshes with vertex correspondence, and its helpers.

- :mod:`.maps`: :func:`backward_map` (destination image -> source coordinates, with a
  visibility mask), :func:`forward_flow` (displacement on the source image), and the thesis's
  :func:`expression_flow` / :func:`alignment_flow`.
- :mod:`.extend`: :func:`extend_flow`, harmonic extension to the whole image (fold repair).
- :mod:`.smooth`: :func:`smooth_flow`, mask-aware Gaussian smoothing.
- :mod:`.flo`: Middlebury ``.flo`` files.

Warping, map composition and fold checks are in :mod:`facegeo.imageops`.
"""

from .extend import extend_flow, extend_map, harmonic_fill
from .flo import read_flo, write_flo
from .maps import OUTSIDE, alignment_flow, backward_map, common_cameras, expression_flow, forward_flow
from .smooth import smooth_flow

__all__ = ["backward_map", "forward_flow", "expression_flow", "alignment_flow", "common_cameras", "OUTSIDE",
           "extend_flow", "extend_map",
           "harmonic_fill", "smooth_flow", "read_flo", "write_flo"]
