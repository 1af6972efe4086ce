"""3D fitting: cameras from 2D-3D correspondences, single-image and joint fits of face models.

Single image: :func:`fit_single` (thesis Algorithm 6, model selection over per-expression
models). Two photos of one person: :func:`fit_joint` (Algorithm 7, shared identity over the
training subjects), :func:`fit_joint_tensor` (3-mode tensor model, continuous expressions) and
:func:`fit_joint_mixture` (a convex mixture of the per-expression models per photo, shared identity).
"""

from .cameras import affine_to_weak_perspective, estimate_affine, estimate_camera, refine_camera
from .joint import JointFitResult, fit_joint, fit_joint_mixture, fit_joint_tensor, fit_tensor, mixture_vertices
from .single import FitResult, fit_single

__all__ = ["FitResult", "fit_single", "JointFitResult", "fit_joint", "fit_joint_tensor", "fit_joint_mixture", "fit_tensor",
           "mixture_vertices", "estimate_affine", "affine_to_weak_perspective", "estimate_camera", "refine_camera"]
