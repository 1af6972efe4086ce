"""Morphable models: PCA (one or one per expression), 3-mode tensor, file I/O, the SFM loader.

Shapes are flattened ``(3n,)`` xyzxyz in millimetres; PCA coefficients are standard-normal.
"""

from .io import load_model, save_model
from .pca import PCAModel, build_expression_models, build_pca, principal_subjects
from .tensor import TensorModel, build_tensor

__all__ = ["PCAModel", "build_pca", "build_expression_models", "principal_subjects", "TensorModel", "build_tensor",
           "save_model", "load_model"]
