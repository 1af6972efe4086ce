"""Isolated-GL harness for tests and benchmarks: rasterize with the backend this process cannot load.

PyOpenGL fixes its platform (EGL or OSMesa) when first imported, so one process can use one GL
backend only. :func:`rasterize_isolated` runs the other backend's rasterization (and, on demand,
timings) in a fresh Python process (``python -m facegeo.testing.gl IN.npz OUT.npz``).

Nothing in the library imports this module.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from ..errors import BackendError
from ..render import gl, rasterize

__all__ = ["rasterize_isolated", "backend_unavailable"]


def backend_unavailable(backend: str) -> str | None:
    """Why GL ``backend`` (``"egl"`` / ``"osmesa"``) cannot work on this machine, or None if it can.

    Probes the library without loading PyOpenGL, so it answers for the backend this process
    does not use too.
    """
    return gl._PROBES[backend]()


def rasterize_isolated(jobs, backend: str, *, repeats: int = 0, timeout: float = 300.0):
    """Rasterize in a fresh Python process that uses ``backend`` (the one this process cannot load).

    Parameters
    ----------
    jobs : list of (vertices_image (n, 3), faces (m, 3), size)
    backend : {"egl", "osmesa", "reference"}
    repeats : int
        If > 0, time that many further :func:`~facegeo.render.rasterize` calls per job (and, for a
        GL backend, as many with ``exact_edges=False`` and bare
        :func:`facegeo.render.gl.triangle_ids` passes).
    timeout : float
        Seconds the subprocess may take.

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
        env[gl.ENV_VAR] = backend
        if backend in gl.GL_BACKENDS:
            env["PYOPENGL_PLATFORM"] = backend
        proc = subprocess.run([sys.executable, "-m", "facegeo.testing.gl", src, dst], env=env,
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
    with np.load(src) as data:
        backend, repeats = str(data["backend"]), int(data["repeats"])
        out = {}
        for k in range(int(data["n"])):
            v, f, size = data[f"v{k}"], data[f"f{k}"], tuple(int(s) for s in data[f"s{k}"])
            r = rasterize(v, f, size, backend=backend)
            gl_repeats = repeats if backend in gl.GL_BACKENDS else 0
            out[f"t{k}"] = _timed(lambda: rasterize(v, f, size, backend=backend), repeats)
            out[f"q{k}"] = _timed(lambda: rasterize(v, f, size, backend=backend, exact_edges=False), gl_repeats)
            out[f"g{k}"] = _timed(lambda: gl.triangle_ids(v, f, size, backend=backend), gl_repeats)
            out[f"ids{k}"] = r.triangle
    np.savez(dst, **out)


if __name__ == "__main__":
    _main(sys.argv[1], sys.argv[2])
