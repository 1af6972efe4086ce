"""68-point landmarks (iBUG-68 order, 0-based): definition on meshes, file I/O, detection."""

from .definition import (GROUPS, LandmarkDefinition, N_JAW, N_LANDMARKS, THESIS_WEIGHTS,
                         landmark_weights)

__all__ = ["GROUPS", "LandmarkDefinition", "N_JAW", "N_LANDMARKS", "THESIS_WEIGHTS", "landmark_weights"]
