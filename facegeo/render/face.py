"""Face renders with ground truth: albedo and shaded images, mask, depth and 68 landmarks.

The *albedo* image is the per-vertex colour interpolated through the raster buffers
(:func:`facegeo.render.interpolate`): exact, unlit and identical on every backend wherever their
rasters agree, so it is what flow tests warp. The *shaded* image is pyrender's lit render
(metallic-roughness material, vertex colours, smooth normals, a key and a fill directional light
fixed in camera space, a little ambient light) through the same image-space mapping. Mask and depth
always come from the raster (image-space convention: depth in px, smaller = nearer, inf outside).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np

from ..camera import WeakPerspective
from ..errors import BackendError, InputError, ShapeError
from ..landmarks.definition import N_JAW, LandmarkDefinition
from ..mesh import vertex_normals
from ..validate import check_array, check_faces, check_size, check_vertices
from .raster import Raster, interpolate, rasterize

__all__ = ["FaceRender", "render_face", "ground_truth_landmarks", "SHADINGS"]

SHADINGS = ("shaded", "albedo")
# Camera-space light directions (towards the light), intensities; key upper left, fill right.
_LIGHTS = (((-0.45, 0.55, 1.0), 2.6), ((0.6, -0.1, 1.0), 1.0))
_AMBIENT = 0.25


@dataclass(frozen=True)
class FaceRender:
    """A rendered face and its ground truth.

    Attributes
    ----------
    image : (H, W, 3) uint8 RGB
    mask : (H, W) bool
        Pixel centres covered by the mesh.
    depth : (H, W) float32
        Image-space depth in px (smaller = nearer), inf on background.
    landmarks : (68, 2) float64 or None
        Ground-truth landmarks (0-based pixel coordinates), if a definition was given.
    vertices_image : (n, 3) float64
        The vertices in image space (x px, y px, depth px).
    raster : Raster
        The raster buffers the mask, depth (and albedo image) come from.
    """

    image: np.ndarray
    mask: np.ndarray
    depth: np.ndarray
    landmarks: np.ndarray | None
    vertices_image: np.ndarray
    raster: Raster | None = None


def render_face(vertices, faces, colors, camera: WeakPerspective, size, *, shading: str = "shaded",
                landmarks: LandmarkDefinition | None = None, backend: str = "auto",
                background=(0, 0, 0), antialias: bool = False) -> FaceRender:
    """Render a face mesh under a weak-perspective camera.

    Parameters
    ----------
    vertices : (n, 3) float, model-space mm
    faces : (m, 3) int
    colors : (n, 3) float in [0, 1]
        Per-vertex albedo (sRGB).
    camera : WeakPerspective
    size : int or (height, width)
    shading : {"shaded", "albedo"}
    landmarks : LandmarkDefinition, optional
        If given, ``FaceRender.landmarks`` holds the 68 ground-truth points
        (:func:`ground_truth_landmarks`).
    backend : {"auto", "egl", "osmesa", "reference"}
        Raster backend; ``"shaded"`` needs a GL backend (``"reference"`` only renders albedo).
    background : 3 ints in [0, 255]
        RGB of uncovered pixels.
    antialias : bool
        Shaded only: keep pyrender's 4x multisampling (EGL; OSMesa is single-sample), with its
        blended edge pixels. Off by default: then the image is the background exactly outside
        the mask.

    Returns
    -------
    FaceRender
    """
    v = check_vertices("vertices", vertices)
    f = check_faces("faces", faces, len(v))
    c = check_array("colors", colors, (len(v), 3))
    h, w = check_size("size", size)
    if shading not in SHADINGS:
        raise InputError(f"shading must be one of {', '.join(SHADINGS)}, got {shading!r}")
    if not isinstance(camera, WeakPerspective):
        raise InputError(f"camera: expected a facegeo.camera.WeakPerspective, got {type(camera).__name__}")
    bg = np.asarray(background)
    if bg.shape != (3,) or bg.min() < 0 or bg.max() > 255:
        raise ShapeError(f"background: expected 3 values in [0, 255], got {background!r}")
    bg = bg.astype(np.uint8)
    if shading == "shaded" and backend == "reference":
        raise BackendError("shaded rendering needs a GL backend (egl / osmesa); the reference "
                           "backend renders shading='albedo' only")

    vi = camera.project(v)
    raster = rasterize(vi, f, (h, w), backend=backend)
    mask = raster.mask
    if shading == "albedo":
        image = np.empty((h, w, 3), np.uint8)
        image[:] = bg
        lin = interpolate(raster, f, np.clip(c, 0.0, 1.0))
        image[mask] = np.round(lin[mask] * 255.0).astype(np.uint8)
    else:
        image = _shaded(vi, f, np.clip(c, 0.0, 1.0), (h, w), backend, bg, antialias)
        if not antialias:  # GL and raster coverage differ at most on edge pixels: use the raster's
            image[~mask] = bg
    lms = ground_truth_landmarks(vi, f, landmarks, raster) if landmarks is not None else None
    return FaceRender(image, mask, raster.depth, lms, vi, raster)


@contextlib.contextmanager
def _no_multisample():
    """Make pyrender's renderer skip its ``glEnable(GL_MULTISAMPLE)`` for one render."""
    import pyrender.renderer as pr
    from OpenGL import GL

    original = pr.glEnable

    def enable(cap):
        if cap != GL.GL_MULTISAMPLE:
            original(cap)

    pr.glEnable = enable
    try:
        yield
    finally:
        pr.glEnable = original


def _shaded(vi, faces, colors, size, backend, bg, antialias):
    """pyrender render of image-space vertices (camera at the origin looking down -z)."""
    from . import gl

    h, w = size
    r = gl.renderer(w, h, backend)
    import pyrender

    # Image (x right, y down, z away) -> camera (x right, y up, z towards the viewer): a rotation
    # of 180 deg about x, then centred so that pixel (i, j)'s centre is image point (j, i).
    zlo, zhi = float(vi[:, 2].min()), float(vi[:, 2].max())
    cam_v = np.column_stack([vi[:, 0] - (w - 1) / 2.0, (h - 1) / 2.0 - vi[:, 1], -(vi[:, 2] - zlo + 1.0)])
    normals = vertex_normals(cam_v, faces)
    prim = pyrender.Primitive(positions=cam_v.astype(np.float32), normals=normals.astype(np.float32),
                              color_0=np.column_stack([colors ** 2.2, np.ones(len(colors))]).astype(np.float32),
                              indices=faces.astype(np.uint32),
                              material=pyrender.MetallicRoughnessMaterial(
                                  baseColorFactor=(1.0, 1.0, 1.0, 1.0), metallicFactor=0.0,
                                  roughnessFactor=0.75, doubleSided=True))
    scene = pyrender.Scene(bg_color=np.append(bg / 255.0, 1.0), ambient_light=(_AMBIENT,) * 3)
    scene.add(pyrender.Mesh([prim]))
    scene.add(pyrender.OrthographicCamera(xmag=w / 2.0, ymag=h / 2.0, znear=0.5, zfar=zhi - zlo + 2.0))
    for direction, intensity in _LIGHTS:
        scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=intensity),
                  pose=_look_along(-np.asarray(direction, float)))
    flags = pyrender.RenderFlags.SKIP_CULL_FACES
    with contextlib.nullcontext() if antialias else _no_multisample():
        color, _ = r.render(scene, flags=flags)
    return np.ascontiguousarray(color[..., :3])


def _look_along(direction):
    """4x4 pose whose -z axis points along ``direction`` (how pyrender aims directional lights)."""
    z = -direction / np.linalg.norm(direction)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    return pose


def ground_truth_landmarks(vertices_image, faces, definition: LandmarkDefinition, raster_or_depth, *,
                           depth_tolerance: float = 1.0) -> np.ndarray:
    """The 68 landmarks of a rendered view, from the mesh and its raster.

    Inner points 17..67 are their vertices projected. Jaw point ``j`` is on the face outline (the
    boundary of the rendered mask) where its candidate path meets it:

    1. the *usable* candidates are those that face the viewer (vertex normal towards the camera)
       and are visible (depth test below);
    2. among them, take the one nearest to the outline (distance transform of the mask; ties go
       to the later, outer candidate): on the far side of a turned head that is the last
       candidate before the path turns away, on the near side the outermost one;
    3. move it straight to the nearest outline point (the last covered point on the way to the
       nearest background pixel). Usually that is a fraction of the candidate spacing; where the
       path dives under the jaw before reaching the outline (the outline at that height is
       formed by the cheek) it is further.

    A path with no usable candidate uses its first candidate in step 3. A candidate is visible if its
    depth is at most the raster depth at its nearest pixel plus ``depth_tolerance`` px plus the
    depth range of the covered pixels in that pixel's 3x3 neighbourhood (steep surfaces near the
    silhouette), or if it projects onto background or outside the image.

    Parameters
    ----------
    vertices_image : (n, 3) float64
        Image-space vertices.
    faces : (m, 3) int64
        For the vertex normals.
    definition : LandmarkDefinition
    raster_or_depth : Raster or (H, W) float depth
    depth_tolerance : float, px

    Returns
    -------
    (68, 2) float64
        0-based pixel coordinates, iBUG-68 order.
    """
    from scipy import ndimage

    vi = check_vertices("vertices_image", vertices_image)
    f = check_faces("faces", faces, len(vi))
    if not isinstance(definition, LandmarkDefinition):
        raise InputError(f"definition: expected a LandmarkDefinition, got {type(definition).__name__}")
    depth = raster_or_depth.depth if isinstance(raster_or_depth, Raster) else \
        check_array("raster_or_depth", raster_or_depth, (None, None), np.float64, finite=False)
    used = np.concatenate([definition.inner, *definition.contour])
    if used.max() >= len(vi) or used.min() < 0:
        raise ShapeError(f"definition: vertex indices must lie in [0, {len(vi)}), got [{used.min()}, {used.max()}]")
    h, w = depth.shape
    mask = np.isfinite(depth)
    # Distance of each covered pixel centre to the nearest background one, and which one.
    to_bg, (bg_i, bg_j) = ndimage.distance_transform_edt(mask, return_indices=True)
    # Image space is a proper rotation of model space (z away from the viewer): a vertex faces
    # the camera where its outward normal has negative z.
    facing = vertex_normals(vi, f)[:, 2]

    def pixel(k):
        i, j = int(np.rint(vi[k, 1])), int(np.rint(vi[k, 0]))
        return (i, j) if 0 <= i < h and 0 <= j < w else None

    def visible(k):
        ij = pixel(k)
        if ij is None or not mask[ij]:
            return True
        i, j = ij
        win = depth[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2]
        win = win[np.isfinite(win)]
        return bool(vi[k, 2] <= depth[i, j] + depth_tolerance + (win.max() - win.min()))

    out = np.empty((68, 2))
    out[N_JAW:] = vi[definition.inner, :2]
    for n, path in enumerate(definition.contour):
        best, best_key = None, None
        for order, k in enumerate(path):
            if facing[k] >= 0.0 or not visible(k):
                continue
            ij = pixel(k)
            key = (to_bg[ij] if ij is not None else 0.0, -order)
            if best_key is None or key < best_key:
                best, best_key = k, key
        if best is None:
            best = path[0]
        point = vi[best, :2]
        ij = pixel(best)
        if ij is not None and mask[ij]:
            point = _march_to_outline(point, np.array([bg_j[ij], bg_i[ij]], float), depth)
        out[n] = point
    return out


def _march_to_outline(start, end, depth):
    """Last point on the segment start -> end (0.25 px steps) whose nearest pixel is covered."""
    h, w = depth.shape
    length = float(np.hypot(*(end - start)))
    best = start
    for t in np.arange(0.25, length + 1e-9, 0.25) / max(length, 1e-12):
        q = start + t * (end - start)
        i, j = int(np.rint(q[1])), int(np.rint(q[0]))
        if not (0 <= i < h and 0 <= j < w) or not np.isfinite(depth[i, j]):
            break
        best = q
    return best
