"""Offscreen rendering and exact rasterization.

- :func:`rasterize` / :func:`interpolate`: per-pixel triangle id, barycentrics and depth of an
  image-space mesh (exact numpy reference, or EGL / OSMesa triangle-id passes), and attribute
  interpolation through them.
- :func:`render_face`: albedo and shaded renders of a face with mask, depth and ground-truth
  landmarks (:func:`ground_truth_landmarks`).
- :func:`gl_backward_map`: the backward map between two image-space views of one mesh, and its
  validity, in two GL draws (the fast path of :func:`facegeo.flow.backward_map`).
- :mod:`.glexact`: the exact backward map with its per-pixel work on GL (shaders flag the pixels
  the CPU must re-decide; ``backward_map(method="gl")``, the default on GL).

GL (pyrender, PyOpenGL) is imported lazily, on first use of a GL backend.
"""

from .raster import BACKENDS, Raster, interpolate, raster_from_ids, rasterize

__all__ = ["BACKENDS", "Raster", "interpolate", "raster_from_ids", "rasterize",
           "FaceRender", "render_face", "ground_truth_landmarks", "active_backend", "gl_backward_map"]


def __getattr__(name):
    if name in ("FaceRender", "render_face", "ground_truth_landmarks"):
        from . import face

        return getattr(face, name)
    if name == "active_backend":
        from .gl import active_backend

        return active_backend
    if name == "gl_backward_map":
        from .glmap import gl_backward_map

        return gl_backward_map
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
