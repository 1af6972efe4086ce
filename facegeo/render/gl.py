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

The backward-map pass (:func:`facegeo.render.gl_backward_map`) lives in :mod:`.glmap`; the
harness that rasterizes with the other backend in a subprocess is ``facegeo.testing.gl``.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import sys

import numpy as np

from ..errors import BackendError, UnknownNameError

__all__ = ["GL_BACKENDS", "resolve_backend", "active_backend", "renderer", "current_context", "triangle_ids"]

GL_BACKENDS = ("egl", "osmesa")
ENV_VAR = "FACEGEO_GL_BACKEND"
_DEBIAN = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1", "osmesa": "libosmesa6"}

_active: str | None = None          # platform this process committed to
_renderers: dict = {}               # (backend, width, height) -> OffscreenRenderer
_id_passes: dict = {}               # (backend, width, height) -> _IdPass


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


@contextlib.contextmanager
def current_context(width: int, height: int, backend: str = "auto"):
    """Make the cached :func:`renderer`'s GL context of ``width x height`` current for the block.

    Yields the cache key ``(backend, width, height)`` under which a pass may keep GL objects
    created in that context; the context is released on leaving the block.
    """
    r = renderer(width, height, backend)
    r._platform.make_current()
    try:
        yield (_active, int(width), int(height))
    finally:
        r._platform.make_uncurrent()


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


def program(vertex: str, fragment: str):
    """A linked GLSL program from vertex and fragment shader sources (a GL context must be current)."""
    from OpenGL import GL
    from OpenGL.GL import shaders

    return shaders.compileProgram(shaders.compileShader(vertex, GL.GL_VERTEX_SHADER),
                                  shaders.compileShader(fragment, GL.GL_FRAGMENT_SHADER), validate=False)


def exact_raster_state(GL) -> None:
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

        self.width, self.height = width, height
        self.program = program(_VERTEX, _FRAGMENT)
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
        exact_raster_state(GL)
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
    with current_context(w, h, backend) as key:
        p = _id_passes.get(key)
        if p is None:
            p = _id_passes[key] = _IdPass(w, h)
        if len(faces) == 0:
            return np.full((h, w), -1, np.int32)
        return p.run(vertices_image, faces, cull_back)
