"""The GL backward-map pass behind :func:`facegeo.render.gl_backward_map`.

:func:`gl_backward_map` computes :func:`facegeo.flow.backward_map` (``method="gl"``) in two
draws with no per-pixel numpy work. (1) The *source* mesh is drawn into a 32-bit float depth
texture and, as colour, each visible triangle's image-depth slopes ``(dz/dx, dz/dy)`` (RG16F,
from ``dFdx``/``dFdy``): its plane. (2) The *destination* mesh is drawn with the source image
position ``(x, y, depth)`` as a ``noperspective`` vertex attribute; per pixel the fragment
shader writes the interpolated source ``(x, y)`` to an RG32F target and a validity byte to an
R8UI target: inside the source image, the triangle not flipped between the views (the Jacobian
``d source / d destination`` from ``dFdx``/``dFdy`` has a positive determinant), and the point
no deeper than the plane of the source triangle visible at the nearest source pixel centre,
evaluated at the point's sub-pixel position, plus the tolerance (as the exact method does; the
half-float slopes move that plane by at most ~3e-4 x slope px). Both targets are read back with ``glReadPixels`` straight into the output arrays. These passes map image row
``i`` to window row ``i`` (no flip), so no reversal of the read-back rows is needed.

The GL context and its platform are :mod:`.gl`'s (one cached renderer per backend and size). Pass (1)
is skipped when the call's source vertices equal the last call's (the textures still hold them):
a morph maps one source into many frames.
"""

from __future__ import annotations

import ctypes

import numpy as np

from ..errors import BackendError, ShapeError
from ..imageops.warp import OUTSIDE
from ..validate import check_faces, check_size, check_vertices
from .gl import current_context, exact_raster_state, program

__all__ = ["gl_backward_map"]

_map_passes: dict = {}              # (backend, width, height) -> _MapPass

_DEPTH_VERTEX = """#version 330 core
layout(location = 0) in vec3 position;
uniform vec3 scale;
uniform vec3 offset;
noperspective out float depth;
void main() { depth = position.z; gl_Position = vec4(position * scale + offset, 1.0); }
"""
_DEPTH_FRAGMENT = """#version 330 core
noperspective in float depth;
out vec2 slope;
void main() { slope = vec2(dFdx(depth), dFdy(depth)); }
"""
_MAP_VERTEX = """#version 330 core
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 source;
uniform vec3 scale;
uniform vec3 offset;
noperspective out vec3 src;
void main() { src = source; gl_Position = vec4(position * scale + offset, 1.0); }
"""
_MAP_FRAGMENT = """#version 330 core
noperspective in vec3 src;
uniform sampler2D source_depth;
uniform sampler2D source_slope;
uniform vec2 depth_unmap;  // window depth d -> image depth px: d * depth_unmap.x + depth_unmap.y
uniform vec2 size;
uniform float tolerance;
layout(location = 0) out vec2 map;
layout(location = 1) out uint valid;
void main() {
    vec2 gx = dFdx(src.xy);
    vec2 gy = dFdy(src.xy);
    map = src.xy;
    ivec2 p = clamp(ivec2(roundEven(src.xy)), ivec2(0), ivec2(size) - 1);
    float d = texelFetch(source_depth, p, 0).r;
    float z = d * depth_unmap.x + depth_unmap.y + dot(texelFetch(source_slope, p, 0).xy, src.xy - vec2(p));
    bool ok = gx.x * gy.y - gx.y * gy.x > 0.0 && d < 1.0
        && src.x > -0.5 && src.x < size.x - 0.5 && src.y > -0.5 && src.y < size.y - 0.5;
    valid = (ok && src.z <= z + tolerance) ? 1u : 0u;
}
"""


def _unflipped_transform(vertices_image: np.ndarray, w: int, h: int):
    """``scale, offset`` sending image ``(x, y)`` to window ``(x + 0.5, y + 0.5)`` and depth into (-1, 1)."""
    z = vertices_image[:, 2]
    zlo, zhi = float(z.min()), float(z.max())
    span = max(zhi - zlo, 1e-6) * 1.02
    zmid = (zlo + zhi) / 2
    return (2.0 / w, 2.0 / h, 2.0 / span), (1.0 / w - 1.0, 1.0 / h - 1.0, -2.0 * zmid / span)


class _MapPass:
    """GL objects of the backward-map pass for one context and size (see the module docstring)."""

    def __init__(self, width: int, height: int):
        from OpenGL import GL

        self.width, self.height = width, height
        self.depth_program = program(_DEPTH_VERTEX, _DEPTH_FRAGMENT)
        self.map_program = program(_MAP_VERTEX, _MAP_FRAGMENT)
        self.u_depth = {k: GL.glGetUniformLocation(self.depth_program, k) for k in ("scale", "offset")}
        self.u_map = {k: GL.glGetUniformLocation(self.map_program, k)
                      for k in ("scale", "offset", "source_depth", "source_slope", "depth_unmap", "size",
                                "tolerance")}
        # pass 1: the source view's depth buffer and depth slopes, textures read by pass 2
        self.source_depth, self.source_slope = GL.glGenTextures(2)
        for tex, fmt, layout, kind in (
                (self.source_depth, GL.GL_DEPTH_COMPONENT32F, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT),
                (self.source_slope, GL.GL_RG16F, GL.GL_RG, GL.GL_HALF_FLOAT)):
            GL.glBindTexture(GL.GL_TEXTURE_2D, tex)
            GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, fmt, width, height, 0, layout, kind, None)
            for k in (GL.GL_TEXTURE_MIN_FILTER, GL.GL_TEXTURE_MAG_FILTER):
                GL.glTexParameteri(GL.GL_TEXTURE_2D, k, GL.GL_NEAREST)
            GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_COMPARE_MODE, GL.GL_NONE)  # raw depth values
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        self.depth, self.map_rb, self.valid_rb = GL.glGenRenderbuffers(3)
        for rb, fmt in ((self.depth, GL.GL_DEPTH_COMPONENT32F), (self.map_rb, GL.GL_RG32F),
                        (self.valid_rb, GL.GL_R8UI)):
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb)
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, fmt, width, height)
        self.depth_fbo, self.map_fbo = GL.glGenFramebuffers(2)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.depth_fbo)
        GL.glFramebufferTexture2D(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_TEXTURE_2D, self.source_depth, 0)
        GL.glFramebufferTexture2D(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_TEXTURE_2D, self.source_slope, 0)
        self._check("source-depth")
        # pass 2: destination mesh -> map (RG32F) and valid (R8UI)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.map_fbo)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, self.map_rb)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT1, GL.GL_RENDERBUFFER, self.valid_rb)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, self.depth)
        GL.glDrawBuffers(2, np.array([GL.GL_COLOR_ATTACHMENT0, GL.GL_COLOR_ATTACHMENT1], np.uint32))
        self._check("map")
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        self.vbo_src, self.vbo_dst, self.ebo = GL.glGenBuffers(3)
        self.vao_depth, self.vao_map = GL.glGenVertexArrays(2)
        for vao, attributes in ((self.vao_depth, (self.vbo_src,)), (self.vao_map, (self.vbo_dst, self.vbo_src))):
            GL.glBindVertexArray(vao)
            for loc, vbo in enumerate(attributes):
                GL.glBindBuffer(GL.GL_ARRAY_BUFFER, vbo)
                GL.glEnableVertexAttribArray(loc)
                GL.glVertexAttribPointer(loc, 3, GL.GL_FLOAT, GL.GL_FALSE, 12, None)
            GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, self.ebo)
        GL.glBindVertexArray(0)
        self.n_vertices = -1
        self.faces = None
        self.depth_of = None   # the source vertices whose depth pass 1 last drew (None: none, or faces changed)
        self.clear_valid = np.zeros(4, np.uint32)
        self.clear_depth = np.ones(1, np.float32)

    @staticmethod
    def _check(name):
        from OpenGL import GL

        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            raise BackendError(f"{name} framebuffer incomplete (status {status:#x}); float render targets unsupported?")

    def _upload(self, src, dst, faces):
        from OpenGL import GL

        s = np.ascontiguousarray(src, dtype=np.float32)
        d = np.ascontiguousarray(dst, dtype=np.float32)
        for vbo, data in ((self.vbo_src, s), (self.vbo_dst, d)):
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, vbo)
            if len(data) != self.n_vertices:
                GL.glBufferData(GL.GL_ARRAY_BUFFER, data.nbytes, data, GL.GL_DYNAMIC_DRAW)
            else:
                GL.glBufferSubData(GL.GL_ARRAY_BUFFER, 0, data.nbytes, data)
        self.n_vertices = len(s)
        if self.faces is None or self.faces.shape != faces.shape or not np.array_equal(self.faces, faces):
            GL.glBindVertexArray(self.vao_map)  # the element buffer binding is VAO state; both share it
            idx = np.ascontiguousarray(faces, dtype=np.uint32)
            GL.glBufferData(GL.GL_ELEMENT_ARRAY_BUFFER, idx.nbytes, idx, GL.GL_STATIC_DRAW)
            GL.glBindVertexArray(0)
            self.faces = faces.copy()
            self.depth_of = None

    def run(self, src, dst, faces, tolerance: float, fill: float, out_map: np.ndarray, out_valid: np.ndarray):
        from OpenGL import GL
        from OpenGL.raw.GL.VERSION.GL_1_0 import glReadPixels

        w, h = self.width, self.height
        self._upload(src, dst, faces)
        GL.glViewport(0, 0, w, h)
        exact_raster_state(GL)
        GL.glDisable(GL.GL_CULL_FACE)
        scale, offset = _unflipped_transform(src, w, h)
        # window depth d = (ndc_z + 1) / 2 and ndc_z = z scale_z + offset_z, so z = (2 d - 1 - offset_z) / scale_z
        unmap = (2.0 / scale[2], (-1.0 - offset[2]) / scale[2])
        # pass 1: depth of the source view (kept from the last call if it drew the same source: a
        # morph maps one source into many frames)
        if self.depth_of is None or not np.array_equal(self.depth_of, src):
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.depth_fbo)
            GL.glClearDepth(1.0)
            GL.glClear(GL.GL_DEPTH_BUFFER_BIT)
            GL.glUseProgram(self.depth_program)
            GL.glUniform3f(self.u_depth["scale"], *scale)
            GL.glUniform3f(self.u_depth["offset"], *offset)
            GL.glBindVertexArray(self.vao_depth)
            GL.glDrawElements(GL.GL_TRIANGLES, faces.size, GL.GL_UNSIGNED_INT, None)
            self.depth_of = np.array(src, copy=True)
        # pass 2: destination mesh carrying source positions
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.map_fbo)
        GL.glClearBufferfv(GL.GL_COLOR, 0, np.array([fill, fill, 0.0, 0.0], np.float32))
        GL.glClearBufferuiv(GL.GL_COLOR, 1, self.clear_valid)
        GL.glClearBufferfv(GL.GL_DEPTH, 0, self.clear_depth)
        GL.glUseProgram(self.map_program)
        scale, offset = _unflipped_transform(dst, w, h)
        GL.glUniform3f(self.u_map["scale"], *scale)
        GL.glUniform3f(self.u_map["offset"], *offset)
        GL.glUniform2f(self.u_map["size"], float(w), float(h))
        GL.glUniform1f(self.u_map["tolerance"], float(tolerance))
        GL.glUniform2f(self.u_map["depth_unmap"], *unmap)
        GL.glUniform1i(self.u_map["source_depth"], 0)
        GL.glUniform1i(self.u_map["source_slope"], 1)
        GL.glActiveTexture(GL.GL_TEXTURE1)
        GL.glBindTexture(GL.GL_TEXTURE_2D, self.source_slope)
        GL.glActiveTexture(GL.GL_TEXTURE0)
        GL.glBindTexture(GL.GL_TEXTURE_2D, self.source_depth)
        GL.glBindVertexArray(self.vao_map)
        GL.glDrawElements(GL.GL_TRIANGLES, faces.size, GL.GL_UNSIGNED_INT, None)
        GL.glBindVertexArray(0)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
        glReadPixels(0, 0, w, h, GL.GL_RG, GL.GL_FLOAT, ctypes.c_void_p(out_map.ctypes.data))
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT1)
        glReadPixels(0, 0, w, h, GL.GL_RED_INTEGER, GL.GL_UNSIGNED_BYTE, ctypes.c_void_p(out_valid.ctypes.data))
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 4)  # the GL default, which other readers assume
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        GL.glActiveTexture(GL.GL_TEXTURE1)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        GL.glActiveTexture(GL.GL_TEXTURE0)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)


def _outputs(out, h: int, w: int):
    """The caller's ``out = (map, valid)`` arrays, checked, or new ones."""
    if out is None:
        return np.empty((h, w, 2), np.float32), np.empty((h, w), bool)
    out_map, out_valid = out
    for name, a, shape, dtype in (("map", out_map, (h, w, 2), np.float32), ("valid", out_valid, (h, w), bool)):
        if a.shape != shape or a.dtype != dtype or not a.flags.c_contiguous:
            raise ShapeError(f"out {name}: expected C-contiguous {shape} {np.dtype(dtype)}, got {a.shape} {a.dtype}")
    return out_map, out_valid


def gl_backward_map(src_image_vertices, dst_image_vertices, faces, size, *, backend: str = "auto",
                    depth_tolerance: float = 1.0, fill: float = OUTSIDE, out=None) -> tuple[np.ndarray, np.ndarray]:
    """Backward map on the destination image and its validity, by two GL draws (see the module docstring).

    The GL counterpart of the numpy evaluation in :func:`facegeo.flow.backward_map`, which calls
    it for ``method="gl"`` (and documents how the two differ).

    Parameters
    ----------
    src_image_vertices, dst_image_vertices : (n, 3) float64
        The same surface in the source and destination image spaces (x px, y px, depth px).
    faces : (m, 3) int64
    size : int or (height, width)
        Size of both images.
    backend : {"auto", "egl", "osmesa"}
    depth_tolerance : float
        Depth slack (px) of the visibility test in the source view.
    fill : float
        Source coordinate written where the destination is not covered (default
        :data:`facegeo.imageops.warp.OUTSIDE`).
    out : ((H, W, 2) float32, (H, W) bool), optional
        C-contiguous output arrays to fill (no allocation).

    Returns
    -------
    backward_map : (H, W, 2) float32
        Absolute source coordinates (x, y); ``fill`` where the destination is not covered.
    valid : (H, W) bool
        Covered in the destination, inside the source image, visible there (within
        ``depth_tolerance``) and the triangle not flipped between the views.

    Raises
    ------
    BackendError
        No GL context can be made on ``backend``, or float render targets are unsupported.
    ShapeError
        Bad vertex, face or ``out`` arrays.
    """
    s = check_vertices("src_image_vertices", src_image_vertices)
    d = check_vertices("dst_image_vertices", dst_image_vertices)
    if s.shape != d.shape:
        raise ShapeError(f"dst_image_vertices: expected shape {s.shape} (same as src_image_vertices), got {d.shape}")
    f = check_faces("faces", faces, len(s))
    h, w = check_size("size", size)
    out_map, out_valid = _outputs(out, h, w)
    if len(f) == 0:
        out_map.fill(fill)
        out_valid.fill(False)
        return out_map, out_valid
    with current_context(w, h, backend) as key:
        p = _map_passes.get(key)
        if p is None:
            p = _map_passes[key] = _MapPass(w, h)
        p.run(s, d, f, float(depth_tolerance), float(fill), out_map, out_valid)
    return out_map, out_valid
