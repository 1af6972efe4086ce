"""Mesh inspection in pyvista: one mesh or a pair (displacement as colour), landmarks highlighted.

:func:`screenshot_meshes` renders off screen (no display needed: VTK's EGL or OSMesa window);
the command is ``facegeo show MESH [MESH2] [--screenshot out.png]`` (:mod:`facegeo.cli.show`).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from .errors import BackendError
from .validate import check_faces, check_vertices

__all__ = ["to_polydata", "build_plotter", "screenshot_meshes", "show_meshes"]


def _pyvista(off_screen: bool):
    if off_screen and "VTK_DEFAULT_OPENGL_WINDOW" not in os.environ and not os.environ.get("DISPLAY"):
        # Skip VTK's failing X attempt on a machine without a display.
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"
    try:
        import pyvista as pv
    except Exception as exc:  # pragma: no cover - pyvista is a core dependency
        raise BackendError(f"pyvista is not importable: {exc}") from None
    return pv


def to_polydata(vertices, faces, colors=None):
    """``pyvista.PolyData`` of a triangle mesh; ``colors (n, 3)`` in [0, 1] become point data ``"rgb"``."""
    pv = _pyvista(True)
    v = check_vertices("vertices", vertices)
    f = check_faces("faces", faces, len(v))
    cells = np.hstack([np.full((len(f), 1), 3, np.int64), f]).ravel()
    poly = pv.PolyData(v, cells)
    if colors is not None:
        poly.point_data["rgb"] = np.round(np.clip(np.asarray(colors), 0, 1) * 255).astype(np.uint8)
    return poly


def build_plotter(vertices, faces, vertices_b=None, *, colors=None, landmarks=None, contour=None,
                  off_screen=True, window_size=(1200, 700), title=None):
    """A ``pyvista.Plotter`` showing one mesh, or two side by side with the displacement as colour.

    Parameters
    ----------
    vertices : (n, 3) float, mm
        First (or only) mesh.
    faces : (m, 3) int
    vertices_b : (n, 3) float, optional
        Second mesh of the same topology; shown right, coloured by ``|b - a|`` in mm, with the
        displacement vectors as arrows on a subsample of vertices.
    colors : (n, 3) float in [0, 1], optional
        Vertex colours of the first mesh (albedo).
    landmarks : (k,) int, optional
        Vertex indices highlighted as red spheres (on both meshes).
    contour : (c,) int, optional
        Contour-candidate vertex indices highlighted as small yellow points.
    """
    pv = _pyvista(off_screen)
    v = check_vertices("vertices", vertices)
    f = check_faces("faces", faces, len(v))
    vb = None if vertices_b is None else check_vertices("vertices_b", vertices_b, len(v))
    shape = (1, 2) if vb is not None else (1, 1)
    p = pv.Plotter(off_screen=off_screen, shape=shape, window_size=window_size, border=False)
    p.set_background("white")
    scale = float(np.ptp(v, axis=0).max())

    def decorate(points):
        if landmarks is not None:
            lm = np.asarray(landmarks, dtype=np.int64)
            p.add_mesh(pv.PolyData(points[lm]).glyph(geom=pv.Sphere(radius=0.012 * scale), scale=False, orient=False),
                       color="red")
        if contour is not None:
            p.add_points(points[np.asarray(contour, dtype=np.int64)], color="gold", point_size=6,
                         render_points_as_spheres=True)
        p.camera_position = "xy"
        p.camera.zoom(1.3)

    p.subplot(0, 0)
    mesh_a = to_polydata(v, f, colors)
    if colors is not None:
        p.add_mesh(mesh_a, scalars="rgb", rgb=True, smooth_shading=True)
    else:
        p.add_mesh(mesh_a, color="#d9b8a0", smooth_shading=True)
    p.add_text(title or ("mesh A" if vb is not None else "mesh"), font_size=10, color="black")
    decorate(v)
    if vb is not None:
        p.subplot(0, 1)
        mesh_b = to_polydata(vb, f)
        disp = vb - v
        mesh_b.point_data["displacement (mm)"] = np.linalg.norm(disp, axis=1)
        p.add_mesh(mesh_b, scalars="displacement (mm)", cmap="viridis", smooth_shading=True,
                   scalar_bar_args={"color": "black", "title": "displacement (mm)"})
        step = max(1, len(v) // 600)
        arrows = pv.PolyData(v[::step])
        arrows["vectors"] = disp[::step]
        if np.abs(disp).max() > 0:
            p.add_mesh(arrows.glyph(orient="vectors", scale="vectors", factor=1.0), color="black")
        p.add_text("mesh B, colour = displacement from A", font_size=10, color="black")
        decorate(vb)
        p.link_views()
    return p


def _gl_in_use() -> bool:
    """Whether this process already holds a pyrender GL context (facegeo.render)."""
    gl = sys.modules.get("facegeo.render.gl")
    return gl is not None and gl.active_backend() is not None


def _screenshot_isolated(path: Path, vertices, faces, vertices_b, kwargs) -> Path:
    """Run :func:`screenshot_meshes` in a child process.

    VTK's EGL window terminates the process-wide EGL display when it closes, which breaks a
    pyrender context living in the same process; a child process keeps them apart.
    """
    import json
    import subprocess
    import tempfile

    arrays = {"vertices": vertices, "faces": faces}
    if vertices_b is not None:
        arrays["vertices_b"] = vertices_b
    opts = {}
    for k, v in kwargs.items():
        if isinstance(v, np.ndarray) or k in ("colors", "landmarks", "contour"):
            if v is not None:
                arrays[k] = np.asarray(v)
        else:
            opts[k] = v
    with tempfile.TemporaryDirectory() as d:
        np.savez(Path(d) / "job.npz", **arrays)
        (Path(d) / "job.json").write_text(json.dumps({"path": str(path), "options": opts}))
        r = subprocess.run([sys.executable, "-m", "facegeo.inspect", d], capture_output=True, text=True)
    if r.returncode != 0:
        raise BackendError(f"pyvista screenshot failed in a child process: {r.stderr.strip()[-800:]}")
    return path


def screenshot_meshes(path, vertices, faces, vertices_b=None, **kwargs) -> Path:
    """Render :func:`build_plotter`'s view off screen into a PNG at ``path``; returns the path.

    If this process already renders with pyrender, the screenshot is taken in a child process
    (VTK and pyrender cannot share EGL in one process).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if _gl_in_use():
        return _screenshot_isolated(path, vertices, faces, vertices_b, kwargs)
    p = build_plotter(vertices, faces, vertices_b, off_screen=True, **kwargs)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    try:
        p.screenshot(str(tmp))
        os.replace(tmp, path)
    finally:
        p.close()
        tmp.unlink(missing_ok=True)
    return path


def show_meshes(vertices, faces, vertices_b=None, **kwargs) -> None:
    """Open an interactive pyvista window (needs a display)."""
    if not os.environ.get("DISPLAY") and os.name != "nt":
        raise BackendError("no display for an interactive window (DISPLAY is unset); use --screenshot out.png")
    build_plotter(vertices, faces, vertices_b, off_screen=False, **kwargs).show()


if __name__ == "__main__":  # child-process worker of _screenshot_isolated
    import json

    job = Path(sys.argv[1])
    spec = json.loads((job / "job.json").read_text())
    with np.load(job / "job.npz") as z:
        arrays = {k: z[k] for k in z.files}
    opts = spec["options"]
    if "window_size" in opts:
        opts["window_size"] = tuple(opts["window_size"])
    screenshot_meshes(spec["path"], arrays.pop("vertices"), arrays.pop("faces"), arrays.pop("vertices_b", None),
                      **arrays, **opts)
