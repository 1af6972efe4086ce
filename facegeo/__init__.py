"""facegeo: 3D-aware facial expression transfer with rendered verification.

Stages (one direction, plain arrays and small frozen dataclasses between them)::

    image(s) -> landmarks (68, 2) -> fit (camera + coefficients) -> meshes in image space
             -> raster (triangle id, barycentrics, depth) -> flow / backward map -> warp

``import facegeo`` stays light: GL (pyrender), pyvista and dlib load lazily inside the
functions that need them.
"""

__version__ = "0.1.0"
