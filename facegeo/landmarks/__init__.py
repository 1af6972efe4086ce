"""68-point landmarks (iBUG-68 order, 0-based): definition on meshes, file I/O, part masks and the
dlib detector. Localization on images (point distribution model, sparse registration with
occlusion flags, occluders, eye centres) is :mod:`facegeo.localize`."""

from .definition import (GROUPS, MOUTH2_WEIGHTS, UNIFORM_WEIGHTS, LandmarkDefinition, N_JAW, N_LANDMARKS,
                         THESIS_WEIGHTS, landmark_weights)

__all__ = ["GROUPS", "LandmarkDefinition", "MOUTH2_WEIGHTS", "UNIFORM_WEIGHTS", "N_JAW", "N_LANDMARKS",
           "THESIS_WEIGHTS", "landmark_weights"]

# File I/O and the dlib detector load on first use (dlib itself only when detection runs).
_LAZY = {"read_landmarks": "io", "write_landmarks": "io", "check_landmarks": "io", "read_visibility": "io",
         "detect_faces": "detect", "detect_landmarks": "detect"}
__all__ += list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
