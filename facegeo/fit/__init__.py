"""3D fitting: cameras from 2D-3D correspondences, single-image and joint fits of face models.

Single image: :func:`fit_single` (thesis Algorithm 6, model selection over per-expression
models). Two photos of one person: :func:`fit_joint` (Algorithm 7, shared identity over the
training subjects; :func:`joint_fit_pruned` searches only the pairs of each photo's best single
fits), :func:`fit_joint_tensor` (3-mode tensor model, continuous expressions) and
:func:`fit_joint_mixture` (a convex mixture of the per-expression models per photo, shared identity).
A video: :func:`fit_video` (Algorithm 8: one identity, per-frame expressions and cameras, temporal
smoothness; :mod:`~facegeo.fit.video`).

One module per step (as eos's ``include/eos/fitting``): :mod:`~facegeo.fit.cameras` (affine and
weak-perspective cameras), :mod:`~facegeo.fit.contour` (jaw correspondences),
:mod:`~facegeo.fit._solver` (rows, per-photo state, Levenberg-Marquardt, alternation, normal
equations), :mod:`~facegeo.fit.single`, :mod:`~facegeo.fit.joint`, :mod:`~facegeo.fit.tensor`,
:mod:`~facegeo.fit.mixture`; the tuned priors and landmark weights of every fit live in
:mod:`~facegeo.fit.defaults`. Priors are dimensionless, on coefficients in standard deviations of
the model (:mod:`~facegeo.fit._solver` derives the units); every result reports its shape's
Mahalanobis norm and flags an implausible fit (:func:`mahalanobis`).
"""

from .cameras import affine_to_weak_perspective, estimate_affine, estimate_camera, refine_camera
from .contour import CONTOUR_MODES
from .defaults import TUNED, fit_defaults
from .joint import fit_joint, joint_fit_pruned
from .mixture import AMPLIFIED, amplified_note, fit_joint_mixture, mixture_vertices
from .results import FitResult, JointFitResult, mahalanobis, plausibility_limit
from .single import fit_single
from .tensor import fit_joint_tensor, fit_tensor
from .video import VideoFitResult, fit_video, identity_from_mesh

__all__ = ["FitResult", "fit_single", "JointFitResult", "fit_joint", "joint_fit_pruned", "fit_joint_tensor",
           "fit_joint_mixture", "fit_tensor", "mixture_vertices", "amplified_note", "AMPLIFIED", "CONTOUR_MODES",
           "TUNED", "fit_defaults", "estimate_affine", "affine_to_weak_perspective", "estimate_camera",
           "refine_camera", "mahalanobis", "plausibility_limit", "VideoFitResult", "fit_video", "identity_from_mesh"]
