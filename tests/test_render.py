"""render_face, ground-truth landmarks and the ``facegeo render`` command."""

from pathlib import Path

import numpy as np
import pytest

from facegeo.camera import WeakPerspective, framing_camera
from facegeo.errors import BackendError, InputError, ShapeError
from facegeo.render import FaceRender, ground_truth_landmarks, interpolate, rasterize, render_face


@pytest.fixture(scope="module")
def corpus():
    from facegeo.corpus import Corpus

    return Corpus.load()  # committed: a failure to load is a failure, not a skip


@pytest.fixture(scope="module")
def gl_ok():
    from facegeo.render import gl

    try:
        return gl.resolve_backend("auto")
    except BackendError as exc:
        pytest.skip(f"no GL backend: {exc}")


def _face(corpus, expr="neutral", ident="id00"):
    return corpus.vertices(ident, expr), corpus.faces, corpus.colors(ident, expr)


def _outline_distance(mask, points):
    """Signed distance (px) of points to the mask outline: > 0 inside, < 0 outside."""
    from scipy import ndimage

    inside = ndimage.distance_transform_edt(mask) - 0.5
    outside = ndimage.distance_transform_edt(~mask) - 0.5
    ij = np.rint(points[:, ::-1]).astype(int)
    ij = np.clip(ij, 0, np.array(mask.shape) - 1)
    return np.where(mask[ij[:, 0], ij[:, 1]], inside[ij[:, 0], ij[:, 1]], -outside[ij[:, 0], ij[:, 1]])


def test_albedo_is_interpolated_vertex_colour(corpus):
    v, f, c = _face(corpus, "smile")
    cam = framing_camera(v, 160, yaw=np.radians(20))
    r = render_face(v, f, c, cam, 160, shading="albedo", backend="reference", background=(10, 20, 30))
    assert isinstance(r, FaceRender) and r.image.shape == (160, 160, 3) and r.image.dtype == np.uint8
    ras = rasterize(cam.project(v), f, 160, backend="reference")
    assert np.array_equal(r.mask, ras.mask) and np.array_equal(r.depth, ras.depth)
    expect = np.round(interpolate(ras, f, c) * 255)
    assert np.array_equal(r.image[r.mask], expect[r.mask].astype(np.uint8))
    assert (r.image[~r.mask] == (10, 20, 30)).all()
    assert np.allclose(r.vertices_image, cam.project(v))
    assert r.landmarks is None


def test_albedo_of_a_linear_colour_field_is_exact():
    # Two triangles covering the image, colours linear in x: the render reproduces the ramp.
    v = np.array([[-1, -1, 0], [65, -1, 0], [65, 65, 0], [-1, 65, 0.0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    colors = np.column_stack([(v[:, 0] + 1) / 66, np.full(4, 0.5), 1 - (v[:, 0] + 1) / 66])
    cam = WeakPerspective(1.0, np.pi, 0.0, np.pi)  # rotation of pi about y then z: image = model (x, y)
    vi = cam.project(v)
    assert np.allclose(vi[:, :2], v[:, :2])
    r = render_face(v, f, colors, cam, 64, shading="albedo", backend="reference")
    jj = np.arange(64)
    assert np.abs(r.image[:, :, 0].astype(int) - np.round((jj + 1) / 66 * 255)).max() <= 1
    assert r.mask.all()


@pytest.mark.parametrize("yaw", [0, 30, -30])
def test_ground_truth_landmarks_on_the_face(corpus, yaw):
    for expr in ("neutral", "surprise"):
        v, f, c = _face(corpus, expr, "id03")
        cam = framing_camera(v, 256, yaw=np.radians(yaw))
        r = render_face(v, f, c, cam, 256, shading="albedo", landmarks=corpus.landmarks, backend="reference")
        lm = r.landmarks
        assert lm.shape == (68, 2) and lm.dtype == np.float64
        d = _outline_distance(r.mask, lm)
        assert d.min() >= -1.0, f"{expr} yaw {yaw}: a landmark lies {-d.min():.2f} px outside the face"
        # Jaw points sit on the outline (both sides: the far one via the silhouette).
        assert np.abs(d[:17]).max() <= 1.5, f"{expr} yaw {yaw}: jaw off the outline by {np.abs(d[:17]).max():.2f}"
        # Inner points are their vertices projected.
        assert np.allclose(lm[17:], r.vertices_image[corpus.landmarks.inner, :2])
        # Left-right order in the image: jaw 0 on the image left, 16 on the right.
        assert lm[0, 0] < lm[8, 0] < lm[16, 0]


def test_ground_truth_landmarks_from_depth_equals_from_raster(corpus):
    v, f, _ = _face(corpus)
    cam = framing_camera(v, 128, yaw=np.radians(25))
    vi = cam.project(v)
    ras = rasterize(vi, f, 128, backend="reference")
    a = ground_truth_landmarks(vi, f, corpus.landmarks, ras)
    b = ground_truth_landmarks(vi, f, corpus.landmarks, ras.depth)
    assert np.array_equal(a, b)
    with pytest.raises(InputError):
        ground_truth_landmarks(vi, f, "not a definition", ras)


@pytest.mark.gl
def test_shaded_render(corpus, gl_ok):
    v, f, c = _face(corpus)
    cam = framing_camera(v, 128)
    r = render_face(v, f, c, cam, 128, shading="shaded", landmarks=corpus.landmarks)
    albedo = render_face(v, f, c, cam, 128, shading="albedo", landmarks=corpus.landmarks)
    assert np.array_equal(r.mask, albedo.mask) and np.array_equal(r.landmarks, albedo.landmarks)
    assert (r.image[~r.mask] == 0).all()
    lit = r.image[r.mask].astype(float)
    assert lit.std() > 5 and (lit.sum(1) > 0).mean() > 0.99  # lit, and covered pixels are drawn
    # The key light is upper left: the left half of the face is brighter than the right half.
    ii, jj = np.nonzero(r.mask)
    mid = np.median(jj)
    lum = r.image.astype(float).sum(2)
    assert lum[ii[jj < mid], jj[jj < mid]].mean() > lum[ii[jj > mid], jj[jj > mid]].mean()


def test_render_face_bad_input(corpus):
    v, f, c = _face(corpus)
    cam = framing_camera(v, 64)
    with pytest.raises(InputError, match="shading"):
        render_face(v, f, c, cam, 64, shading="toon", backend="reference")
    with pytest.raises(InputError, match="camera"):
        render_face(v, f, c, "frontal", 64, backend="reference")
    with pytest.raises(ShapeError, match="colors"):
        render_face(v, f, c[:10], cam, 64, backend="reference")
    with pytest.raises(ShapeError, match="background"):
        render_face(v, f, c, cam, 64, shading="albedo", backend="reference", background=(0, 0, 300))
    with pytest.raises(BackendError, match="albedo"):
        render_face(v, f, c, cam, 64, shading="shaded", backend="reference")


def test_cli_render_writes_png_and_pts(corpus, tmp_path):
    import cv2

    from facegeo.cli import main
    from facegeo.landmarks.io import read_landmarks

    out, pts = tmp_path / "face.png", tmp_path / "face.pts"
    rc = main(["render", "id02", "--expression", "smile", "--yaw", "20", "--size", "96", "--shading", "albedo",
               "--backend", "reference", "-o", str(out), "--landmarks", str(pts)])
    assert rc == 0
    img = cv2.imread(str(out))[..., ::-1]
    v, f, c = _face(corpus, "smile", "id02")
    cam = framing_camera(v, 96, yaw=np.radians(20))
    r = render_face(v, f, c, cam, 96, shading="albedo", backend="reference", landmarks=corpus.landmarks)
    assert np.array_equal(img, r.image)
    assert np.allclose(read_landmarks(pts), r.landmarks)
    text = pts.read_text().split("\n")
    assert text[:3] == ["version: 1", "n_points: 68", "{"]
    assert np.allclose([float(s) for s in text[3].split()], r.landmarks[0] + 1)  # 1-based on disk
    # Same picture from the suffixed name.
    out2 = tmp_path / "b.png"
    assert main(["render", "id02_smile", "--yaw", "20", "--size", "96", "--shading", "albedo",
                 "--backend", "reference", "-o", str(out2)]) == 0
    assert out2.read_bytes() == out.read_bytes()


def test_cli_render_mesh_file_and_refusals(corpus, tmp_path, capsys):
    from facegeo.cli import main
    from facegeo.mesh import write_mesh

    v, f, _ = _face(corpus)
    ply = tmp_path / "plain.ply"
    write_mesh(ply, v, f)  # no colours: rendered grey
    out = tmp_path / "plain.png"
    assert main(["render", str(ply), "--size", "64", "--shading", "albedo", "--backend", "reference",
                 "-o", str(out)]) == 0
    assert out.stat().st_size > 0
    assert main(["render", str(ply), "--backend", "reference", "--shading", "albedo", "-o", str(ply)]) == 2
    assert main(["render", "id00", "--backend", "reference", "-o", str(tmp_path / "x.jpg")]) == 2
    assert main(["render", "id00_smile", "--expression", "anger", "-o", str(tmp_path / "y.png")]) == 2
    assert main(["render", "id77", "-o", str(tmp_path / "z.png")]) == 2
    assert "unknown identity" in capsys.readouterr().err
    assert ply.exists() and not (tmp_path / "y.png").exists()


def _package_dir() -> Path:
    import facegeo

    return Path(facegeo.__file__).resolve().parent


def _imports(path, root):
    """Absolute names of the modules a source file under ``root`` imports (top level and inside functions)."""
    import ast

    package = list(path.relative_to(root.parent).parts[:-1])
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            names.add(mod)
            names.update(f"{mod}.{a.name}" for a in node.names)
    return names


def test_gl_modules_do_not_import_the_raster_and_the_library_not_the_harness():
    # the raster <-> gl cycle is gone (gl's old subprocess harness imported raster), and test
    # harnesses (facegeo.testing) are used by tests and benchmarks only
    pkg = _package_dir()
    for name in ("gl.py", "glmap.py"):
        assert not any(n.startswith("facegeo.render.raster") for n in _imports(pkg / "render" / name, pkg)), name
    files = [p for p in pkg.rglob("*.py") if "testing" not in p.relative_to(pkg).parts]
    assert len(files) > 30
    for path in files:
        assert not any(n.startswith("facegeo.testing") for n in _imports(path, pkg)), path


def test_importing_flow_and_render_loads_no_gl_and_no_opencv():
    import subprocess
    import sys

    code = ("import sys, facegeo.flow, facegeo.render, facegeo.imageops\n"
            "print(sorted(m for m in ('pyrender', 'OpenGL', 'cv2', 'pyvista') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
