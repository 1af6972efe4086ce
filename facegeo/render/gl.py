"""Offscreen OpenGL contexts (EGL or OSMesa through pyrender) and the triangle-id pass.

Choosing a backend
------------------
``backend="egl"`` or ``"osmesa"`` names one; ``"auto"`` means ``$FACEGEO_GL_BACKEND`` if set,
else the platform an already-set ``$PYOPENGL_PLATFORM`` names, else EGL if its library
initialises a display, else OSMesa. PyOpenGL fixes its platform when it is first imported, so a
process uses one GL platform for its whole life: asking for the other one afterwards raises
:class:`~facegeo.errors.BackendError` (run that work in a subprocess with
``FACEGEO_GL_BACKEND`` / ``PYOPENGL_PLATFORM`` set instead).

Renderers (``pyrender.OffscreenRenderer``, one GL context each) are cached per
``(backend, width, height)``.

Triangle-id pass
----------------
A GLSL 3.30 program draws the indexed mesh once with ``gl_PrimitiveID + 1`` as a flat 24-bit RGB
colour into this module's own single-sample framebuffer (RGBA8 + 32-bit float depth), so
pyrender's 4x multisampled EGL framebuffer never blends ids. An orthographic map sends image
point ``(x, y)`` to window ``(x + 0.5, H - 0.5 - y)``: GL samples pixel ``(i, j)`` at image point
``(x=j, y=i)``, the facegeo pixel-centre convention. Vertex and index buffers are reused between
calls (indices re-uploaded only when the face array changes).

Backward-map pass
-----------------
:func:`backward_map_pass` computes :func:`facegeo.flow.backward_map` (``method="gl"``) in two
draws with no per-pixel numpy work. (1) The *source* mesh is drawn into a 32-bit float depth
texture and, as colour, each visible triangle's image-depth slopes ``(dz/dx, dz/dy)`` (RG16F,
from ``dFdx``/``dFdy``): its plane. (2) The *destination* mesh is drawn with the source image
position ``(x, y, depth)`` as a ``noperspective`` vertex attribute; per pixel the fragment
shader writes the interpolated source ``(x, y)`` to an RG32F target and a validity byte to an
R8UI target: inside the source image, the triangle not flipped between the views (the Jacobian
``d source / d destination`` from ``dFdx``/``dFdy`` has a positive determinant), and the point
no deeper than the plane of the source triangle visible at the nearest source pixel centre,
evaluated at the point's sub-pixel position, plus the tolerance (as the exact method does; the
half-float slopes move that plane by at most ~3e-4 x slope px). Both targets
are read back with ``glReadPixels`` straight into the output arrays. These passes map image row
``i`` to window row ``i`` (no flip), so no reversal of the read-back rows is needed.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

import numpy as np

from ..errors import BackendError, ShapeError, UnknownNameError

__all__ = ["GL_BACKENDS", "resolve_backend", "active_backend", "renderer", "triangle_ids", "backward_map_pass"]

GL_BACKENDS = ("egl", "osmesa")
ENV_VAR = "FACEGEO_GL_BACKEND"
_DEBIAN = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1", "osmesa": "libosmesa6"}

_active: str | None = None          # platform this process committed to
_renderers: dict = {}               # (backend, width, height) -> OffscreenRenderer
_id_passes: dict = {}               # (backend, width, height) -> _IdPass
_map_passes: dict = {}              # (backend, width, height) -> _MapPass


def active_backend() -> str | None:
    """The GL backend this process uses (``"egl"`` / ``"osmesa"``), or None before the first GL use."""
    return _active


# ---------------------------------------------------------------- choosing and loading a platform

def _probe_egl() -> str | None:
    """None if libEGL initialises a display (device platform or default), else the reason."""
    name = ctypes.util.find_library("EGL") or "libEGL.so.1"
    try:
        lib = ctypes.CDLL(name)
    except OSError as exc:
        return f"cannot load libEGL ({exc})"
    lib.eglGetProcAddress.restype = ctypes.c_void_p
    lib.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    lib.eglGetDisplay.restype = ctypes.c_void_p
    lib.eglGetDisplay.argtypes = [ctypes.c_void_p]
    lib.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    lib.eglTerminate.argtypes = [ctypes.c_void_p]
    display = None
    query = lib.eglGetProcAddress(b"eglQueryDevicesEXT")
    get_platform = lib.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
    if query and get_platform:
        query_fn = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p),
                                    ctypes.POINTER(ctypes.c_int))(query)
        get_fn = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p)(get_platform)
        devices = (ctypes.c_void_p * 16)()
        count = ctypes.c_int(0)
        if query_fn(16, devices, ctypes.byref(count)) and count.value > 0:
            index = int(os.environ.get("EGL_DEVICE_ID", "0"))
            if index >= count.value:
                return f"EGL_DEVICE_ID={index} but only {count.value} EGL devices"
            display = get_fn(0x313F, devices[index], None)  # EGL_PLATFORM_DEVICE_EXT
    if not display:
        display = lib.eglGetDisplay(None)
    if not display:
        return "no EGL display (eglGetPlatformDisplayEXT / eglGetDisplay failed)"
    major, minor = ctypes.c_int(), ctypes.c_int()
    if not lib.eglInitialize(display, ctypes.byref(major), ctypes.byref(minor)):
        return "eglInitialize failed"
    lib.eglTerminate(display)
    return None


def _probe_osmesa() -> str | None:
    """None if libOSMesa loads and has OSMesaCreateContextAttribs, else the reason."""
    names = [ctypes.util.find_library("OSMesa"), "libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"]
    errors = []
    for name in filter(None, names):
        try:
            lib = ctypes.CDLL(name)
        except OSError as exc:
            errors.append(str(exc))
            continue
        if not hasattr(lib, "OSMesaCreateContextAttribs"):
            return f"{name} lacks OSMesaCreateContextAttribs (too old for a core-profile context)"
        return None
    return "cannot load libOSMesa (" + "; ".join(errors or ["not found"]) + ")"


_PROBES = {"egl": _probe_egl, "osmesa": _probe_osmesa}
_probed: dict = {}                  # backend -> None (works) or the reason it does not


def resolve_backend(backend: str = "auto") -> str:
    """The GL backend to use for ``backend`` (see the module docstring), loading PyOpenGL on first use.

    Raises
    ------
    UnknownNameError
        ``backend`` (or ``$FACEGEO_GL_BACKEND``) is not ``auto``, ``egl`` or ``osmesa``.
    BackendError
        The requested platform differs from the one this process already uses, or none works.
    """
    if backend not in ("auto",) + GL_BACKENDS:
        raise UnknownNameError(f"unknown GL backend {backend!r}; known: auto, {', '.join(GL_BACKENDS)}")
    source = "argument"
    if backend == "auto":
        env = os.environ.get(ENV_VAR, "").strip().lower()
        if env and env not in ("auto", "reference"):
            if env not in GL_BACKENDS:
                raise UnknownNameError(f"${ENV_VAR}={env!r} is not one of auto, {', '.join(GL_BACKENDS)}")
            backend, source = env, f"${ENV_VAR}"
    committed = _active or _committed_platform()
    if committed is not None:
        if backend not in ("auto", committed):
            raise BackendError(
                f"GL backend {backend!r} requested ({source}) but this process already uses {committed!r}: "
                "PyOpenGL fixes its platform when first imported, so one process can use only one. "
                f"Run the {backend} work in a subprocess with {ENV_VAR}={backend} (or PYOPENGL_PLATFORM={backend}) "
                "set in its environment.")
        if _active is None:
            _load(committed)
        return committed
    candidates = GL_BACKENDS if backend == "auto" else (backend,)
    reasons = []
    for name in candidates:
        if name not in _probed:  # a probe's answer holds for the process's life
            _probed[name] = _PROBES[name]()
        why = _probed[name]
        if why is None:
            _load(name)
            return name
        reasons.append(f"{name}: {why} (Debian: apt-get install {_DEBIAN[name]})")
    raise BackendError("no offscreen GL backend works; tried " + "; ".join(reasons))


def _committed_platform() -> str | None:
    """The platform PyOpenGL is (or will be, via $PYOPENGL_PLATFORM) fixed to, if any."""
    env = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower() or None
    if "OpenGL" in sys.modules or env is not None:
        if env not in GL_BACKENDS:
            raise BackendError(
                f"PyOpenGL is set to platform {env or 'default (GLX)'!r}, not egl or osmesa; unset "
                f"PYOPENGL_PLATFORM or set it to egl / osmesa before OpenGL is imported")
        return env
    return None


def _load(name: str) -> None:
    global _active
    os.environ["PYOPENGL_PLATFORM"] = name
    if not hasattr(np, "infty"):
        np.infty = np.inf  # pyrender 0.1.45 uses np.infty, removed in numpy 2
    try:
        import OpenGL.GL  # noqa: F401  (fixes the platform)
        import pyrender  # noqa: F401
    except Exception as exc:
        raise BackendError(f"cannot import PyOpenGL / pyrender for {name}: {exc}") from None
    _active = name


def renderer(width: int, height: int, backend: str = "auto"):
    """A cached ``pyrender.OffscreenRenderer`` of ``width x height`` pixels on ``backend``.

    Raises
    ------
    BackendError
        If the context cannot be created (the message names the backend and the reason).
    """
    name = resolve_backend(backend)
    key = (name, int(width), int(height))
    r = _renderers.get(key)
    if r is None:
        import pyrender

        try:
            r = pyrender.OffscreenRenderer(int(width), int(height))
        except Exception as exc:
            raise BackendError(
                f"cannot create a {name} offscreen context ({type(exc).__name__}: {exc}); "
                f"Debian packages: {_DEBIAN[name]}; or choose the other backend with {ENV_VAR} in a new process"
            ) from None
        _renderers[key] = r
    return r


# ---------------------------------------------------------------- triangle-id pass

_VERTEX = """#version 330 core
layout(location = 0) in vec3 position;
uniform vec3 scale;
uniform vec3 offset;
void main() { gl_Position = vec4(position * scale + offset, 1.0); }
"""
_FRAGMENT = """#version 330 core
out vec4 color;
void main() {
    int id = gl_PrimitiveID + 1;
    color = vec4(float(id & 255), float((id >> 8) & 255), float((id >> 16) & 255), 255.0) / 255.0;
}
"""
MAX_TRIANGLES = (1 << 24) - 2


def _exact_raster_state(GL) -> None:
    """GL state for exact single-sample passes: no multisampling, blending or dithering; z-test LESS."""
    GL.glDisable(GL.GL_MULTISAMPLE)
    GL.glDisable(GL.GL_BLEND)
    GL.glDisable(GL.GL_DITHER)
    GL.glEnable(GL.GL_DEPTH_TEST)
    GL.glDepthFunc(GL.GL_LESS)
    GL.glDepthMask(GL.GL_TRUE)


class _IdPass:
    """GL objects of the id pass for one context and size (created with that context current)."""

    def __init__(self, width: int, height: int):
        from OpenGL import GL
        from OpenGL.GL import shaders

        self.width, self.height = width, height
        self.program = shaders.compileProgram(shaders.compileShader(_VERTEX, GL.GL_VERTEX_SHADER),
                                              shaders.compileShader(_FRAGMENT, GL.GL_FRAGMENT_SHADER),
                                              validate=False)
        self.u_scale = GL.glGetUniformLocation(self.program, "scale")
        self.u_offset = GL.glGetUniformLocation(self.program, "offset")
        self.fbo = GL.glGenFramebuffers(1)
        self.color, self.depth = GL.glGenRenderbuffers(2)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self.color)
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_RGBA8, width, height)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self.depth)
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT32F, width, height)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, self.color)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, self.depth)
        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            raise BackendError(f"id framebuffer incomplete (status {status:#x})")
        self.vao = GL.glGenVertexArrays(1)
        self.vbo, self.ebo = GL.glGenBuffers(2)
        GL.glBindVertexArray(self.vao)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self.vbo)
        GL.glEnableVertexAttribArray(0)
        GL.glVertexAttribPointer(0, 3, GL.GL_FLOAT, GL.GL_FALSE, 12, None)
        GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, self.ebo)
        GL.glBindVertexArray(0)
        self.n_vertices = -1
        self.faces = None
        self.out = np.empty((height, width), np.uint32)

    def run(self, vertices_image: np.ndarray, faces: np.ndarray, cull_back: bool) -> np.ndarray:
        from OpenGL import GL

        w, h = self.width, self.height
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        GL.glViewport(0, 0, w, h)
        _exact_raster_state(GL)
        if cull_back:
            # Positive image-space area (y down) turns clockwise in window space (y up).
            GL.glEnable(GL.GL_CULL_FACE)
            GL.glFrontFace(GL.GL_CW)
            GL.glCullFace(GL.GL_BACK)
        else:
            GL.glDisable(GL.GL_CULL_FACE)
        GL.glClearColor(0.0, 0.0, 0.0, 0.0)
        GL.glClearDepth(1.0)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        GL.glUseProgram(self.program)
        z = vertices_image[:, 2]
        zlo, zhi = float(z.min()), float(z.max())
        span = max(zhi - zlo, 1e-6) * 1.02
        zmid = (zlo + zhi) / 2
        GL.glUniform3f(self.u_scale, 2.0 / w, -2.0 / h, 2.0 / span)
        GL.glUniform3f(self.u_offset, 1.0 / w - 1.0, 1.0 - 1.0 / h, -2.0 * zmid / span)
        GL.glBindVertexArray(self.vao)
        pos = np.ascontiguousarray(vertices_image, dtype=np.float32)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self.vbo)
        if len(pos) != self.n_vertices:
            GL.glBufferData(GL.GL_ARRAY_BUFFER, pos.nbytes, pos, GL.GL_DYNAMIC_DRAW)
            self.n_vertices = len(pos)
        else:
            GL.glBufferSubData(GL.GL_ARRAY_BUFFER, 0, pos.nbytes, pos)
        if self.faces is None or self.faces.shape != faces.shape or not np.array_equal(self.faces, faces):
            idx = np.ascontiguousarray(faces, dtype=np.uint32)
            GL.glBufferData(GL.GL_ELEMENT_ARRAY_BUFFER, idx.nbytes, idx, GL.GL_STATIC_DRAW)
            self.faces = faces.copy()
        GL.glDrawElements(GL.GL_TRIANGLES, faces.size, GL.GL_UNSIGNED_INT, None)
        GL.glBindVertexArray(0)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 4)
        from OpenGL.raw.GL.VERSION.GL_1_0 import glReadPixels

        glReadPixels(0, 0, w, h, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE, ctypes.c_void_p(self.out.ctypes.data))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        rgba = self.out[::-1]
        # RGBA8 read as little-endian uint32: R + G << 8 + B << 16 (+ alpha << 24).
        return (rgba & 0xFFFFFF).astype(np.int32) - 1


def triangle_ids(vertices_image, faces, size, *, backend: str = "auto", cull_back: bool = False) -> np.ndarray:
    """Visible triangle per pixel centre by an offscreen GL pass (see the module docstring).

    Parameters
    ----------
    vertices_image : (n, 3) float64
        Image-space vertices (already validated by the caller).
    faces : (m, 3) int64
    size : (height, width)
    backend : {"auto", "egl", "osmesa"}
    cull_back : bool
        Drop triangles of negative image-space area.

    Returns
    -------
    (H, W) int32
        Triangle index, -1 for background.
    """
    h, w = size
    if len(faces) > MAX_TRIANGLES:
        raise BackendError(f"the GL id pass encodes 24-bit ids: at most {MAX_TRIANGLES} triangles, got {len(faces)}")
    r = renderer(w, h, backend)
    key = (_active, w, h)
    r._platform.make_current()
    try:
        p = _id_passes.get(key)
        if p is None:
            p = _id_passes[key] = _IdPass(w, h)
        if len(faces) == 0:
            return np.full((h, w), -1, np.int32)
        return p.run(vertices_image, faces, cull_back)
    finally:
        r._platform.make_uncurrent()


# ---------------------------------------------------------------- backward-map pass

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


def _program(vertex: str, fragment: str):
    from OpenGL import GL
    from OpenGL.GL import shaders

    return shaders.compileProgram(shaders.compileShader(vertex, GL.GL_VERTEX_SHADER),
                                  shaders.compileShader(fragment, GL.GL_FRAGMENT_SHADER), validate=False)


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
        self.depth_program = _program(_DEPTH_VERTEX, _DEPTH_FRAGMENT)
        self.map_program = _program(_MAP_VERTEX, _MAP_FRAGMENT)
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

    def run(self, src, dst, faces, tolerance: float, fill: float, out_map: np.ndarray, out_valid: np.ndarray):
        from OpenGL import GL
        from OpenGL.raw.GL.VERSION.GL_1_0 import glReadPixels

        w, h = self.width, self.height
        self._upload(src, dst, faces)
        GL.glViewport(0, 0, w, h)
        _exact_raster_state(GL)
        GL.glDisable(GL.GL_CULL_FACE)
        # pass 1: depth of the source view
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.depth_fbo)
        GL.glClearDepth(1.0)
        GL.glClear(GL.GL_DEPTH_BUFFER_BIT)
        GL.glUseProgram(self.depth_program)
        scale, offset = _unflipped_transform(src, w, h)
        GL.glUniform3f(self.u_depth["scale"], *scale)
        GL.glUniform3f(self.u_depth["offset"], *offset)
        # window depth d = (ndc_z + 1) / 2 and ndc_z = z scale_z + offset_z, so z = (2 d - 1 - offset_z) / scale_z
        unmap = (2.0 / scale[2], (-1.0 - offset[2]) / scale[2])
        GL.glBindVertexArray(self.vao_depth)
        GL.glDrawElements(GL.GL_TRIANGLES, faces.size, GL.GL_UNSIGNED_INT, None)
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


def backward_map_pass(src_image_vertices, dst_image_vertices, faces, size, *, backend: str = "auto",
                      depth_tolerance: float = 1.0, fill: float = -1000.0, out=None):
    """Backward map and validity by two GL draws (see the module docstring); inputs already validated.

    Parameters
    ----------
    src_image_vertices, dst_image_vertices : (n, 3) float64
        The same surface in the source and destination image spaces (x px, y px, depth px).
    faces : (m, 3) int64
    size : (height, width)
    backend : {"auto", "egl", "osmesa"}
    depth_tolerance : float
        Depth slack (px) of the visibility test in the source view.
    fill : float
        Source coordinate written where the destination is not covered.
    out : ((H, W, 2) float32, (H, W) bool), optional
        C-contiguous output arrays to fill (no allocation).

    Returns
    -------
    backward_map : (H, W, 2) float32
    valid : (H, W) bool
    """
    h, w = size
    if out is None:
        out_map, out_valid = np.empty((h, w, 2), np.float32), np.empty((h, w), bool)
    else:
        out_map, out_valid = out
        for name, a, shape, dtype in (("map", out_map, (h, w, 2), np.float32), ("valid", out_valid, (h, w), bool)):
            if a.shape != shape or a.dtype != dtype or not a.flags.c_contiguous:
                raise ShapeError(f"out {name}: expected C-contiguous {shape} {np.dtype(dtype)}, "
                                   f"got {a.shape} {a.dtype}")
    if len(faces) == 0:
        out_map.fill(fill)
        out_valid.fill(False)
        return out_map, out_valid
    r = renderer(w, h, backend)
    key = (_active, w, h)
    r._platform.make_current()
    try:
        p = _map_passes.get(key)
        if p is None:
            p = _map_passes[key] = _MapPass(w, h)
        p.run(src_image_vertices, dst_image_vertices, faces, depth_tolerance, fill, out_map, out_valid)
    finally:
        r._platform.make_uncurrent()
    return out_map, out_valid


# ---------------------------------------------------------------- the other backend, in a subprocess

def rasterize_isolated(jobs, backend: str, *, repeats: int = 0, timeout: float = 300.0):
    """Rasterize in a fresh Python process that uses ``backend`` (the one this process cannot load).

    Parameters
    ----------
    jobs : list of (vertices_image (n, 3), faces (m, 3), size)
    backend : {"egl", "osmesa", "reference"}
    repeats : int
        If > 0, time that many further :func:`~facegeo.render.rasterize` calls per job (and, for a
        GL backend, as many with ``exact_edges=False`` and bare :func:`triangle_ids` passes).

    Returns
    -------
    list of dict
        Per job: ``"triangle"`` (H, W) int32, and (repeats,) float64 seconds ``"raster_s"``,
        ``"fast_s"`` (``exact_edges=False``) and ``"ids_s"`` (the last two empty for the reference).

    Raises
    ------
    BackendError
        If the subprocess fails (its stderr tail is in the message).
    """
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory(prefix="facegeo-gl-") as tmp:
        src, dst = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        arrays = {"backend": np.array(backend), "repeats": np.array(int(repeats))}
        for k, (v, f, size) in enumerate(jobs):
            arrays[f"v{k}"], arrays[f"f{k}"] = np.asarray(v, np.float64), np.asarray(f, np.int64)
            arrays[f"s{k}"] = np.broadcast_to(np.asarray(size, np.int64), (2,))
        np.savez(src, n=np.array(len(jobs)), **arrays)
        env = dict(os.environ)
        env.pop("PYOPENGL_PLATFORM", None)
        env[ENV_VAR] = backend
        if backend in GL_BACKENDS:
            env["PYOPENGL_PLATFORM"] = backend
        proc = subprocess.run([sys.executable, "-m", "facegeo.render.gl", src, dst], env=env,
                              capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0:
            raise BackendError(f"{backend} subprocess failed (exit {proc.returncode}): {proc.stderr[-2000:]}")
        with np.load(dst) as out:
            return [{"triangle": out[f"ids{k}"], "raster_s": out[f"t{k}"], "fast_s": out[f"q{k}"],
                     "ids_s": out[f"g{k}"]} for k in range(len(jobs))]


def _timed(fn, n: int) -> np.ndarray:
    import time

    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return np.asarray(times)


def _main(src: str, dst: str) -> None:
    from .raster import rasterize

    with np.load(src) as data:
        backend, repeats = str(data["backend"]), int(data["repeats"])
        out = {}
        for k in range(int(data["n"])):
            v, f, size = data[f"v{k}"], data[f"f{k}"], tuple(int(s) for s in data[f"s{k}"])
            r = rasterize(v, f, size, backend=backend)
            gl_repeats = repeats if backend in GL_BACKENDS else 0
            out[f"t{k}"] = _timed(lambda: rasterize(v, f, size, backend=backend), repeats)
            out[f"q{k}"] = _timed(lambda: rasterize(v, f, size, backend=backend, exact_edges=False), gl_repeats)
            out[f"g{k}"] = _timed(lambda: triangle_ids(v, f, size, backend=backend), gl_repeats)
            out[f"ids{k}"] = r.triangle
    np.savez(dst, **out)


if __name__ == "__main__":
    _main(sys.argv[1], sys.argv[2])
