"""Each GL backend against the exact reference rasterizer, at several poses and sizes.

The backend this process loads is tested in process; the other one in a subprocess
(``facegeo.testing.gl.rasterize_isolated``), so one pytest run covers EGL and OSMesa.
"""

import numpy as np
import pytest

from facegeo.camera import framing_camera
from facegeo.render import gl, raster_from_ids, rasterize
from facegeo.testing.gl import rasterize_isolated

POSES = [(0, 0, 0), (30, 0, 0), (-30, 10, 5), (15, -20, -10)]  # yaw, pitch, roll in degrees
SIZES = [256, 512, 1024]


def _jobs(meshes):
    jobs = []
    for m in meshes:
        for k, size in enumerate(SIZES):
            for yaw, pitch, roll in POSES[k::2] if size == 1024 else POSES:
                cam = framing_camera(m.vertices, size, yaw=np.radians(yaw), pitch=np.radians(pitch),
                                     roll=np.radians(roll))
                jobs.append((f"{m.name} {size} {yaw}/{pitch}/{roll}", cam.project(m.vertices), m.faces, size))
    return jobs


def _edge_distance(raster, vi, faces):
    """(H, W) distance (px) from each pixel centre to the boundary of its raster triangle (inf on background)."""
    out = np.full(raster.triangle.shape, np.inf)
    where = raster.mask
    tri = raster.triangle[where]
    b = raster.bary[where].astype(np.float64)
    p = vi[faces[tri]][..., :2]
    e0, e1 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area2 = np.abs(e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0])
    lengths = np.stack([np.linalg.norm(p[:, 2] - p[:, 1], axis=1), np.linalg.norm(p[:, 0] - p[:, 2], axis=1),
                        np.linalg.norm(p[:, 1] - p[:, 0], axis=1)], axis=1)
    out[where] = np.abs(b * area2[:, None] / lengths).min(axis=1)
    return out


def _compare(name, ref, ids, vi, faces, min_agree=0.999):
    got = raster_from_ids(ids, vi, faces)
    covered = ref.mask | got.mask
    same = ref.triangle == got.triangle
    agree = same[covered].mean()
    assert agree >= min_agree, f"{name}: ids agree on {agree:.5f} of covered pixels"
    # Differences only next to triangle edges: each differing pixel centre lies within 0.05 px of
    # the boundary of the triangle one of the two sides claims there.
    diff = covered & ~same
    near = np.minimum(_edge_distance(ref, vi, faces), _edge_distance(got, vi, faces))[diff]
    assert not near.size or near.max() < 0.05, f"{name}: a differing pixel lies {near.max():.3f} px from edges"
    both = same & ref.mask
    assert np.abs(ref.bary[both] - got.bary[both]).max() <= 1e-4
    assert np.abs(ref.depth[both] - got.depth[both]).max() <= 1e-3
    # And the weights are right: interpolating positions gives back the pixel centres.
    ii, jj = np.nonzero(both)
    pos = np.einsum("kj,kjc->kc", got.bary[ii, jj].astype(np.float64), vi[faces[got.triangle[ii, jj]]])
    assert np.abs(pos[:, 0] - jj).max() < 1e-3 and np.abs(pos[:, 1] - ii).max() < 1e-3
    return agree


@pytest.fixture(scope="module")
def references(test_meshes):
    return {name: rasterize(vi, f, size, backend="reference") for name, vi, f, size in _jobs(test_meshes)}


@pytest.mark.slow
@pytest.mark.gl
def test_in_process_backend_matches_reference(gl_backend, test_meshes, references):
    for name, vi, f, size in _jobs(test_meshes):
        ids = rasterize(vi, f, size, backend=gl_backend).triangle
        _compare(f"{gl_backend} {name}", references[name], ids, vi, f)
        # The raw GL ids (before the exact edge refinement) already decode exactly: they differ
        # only at pixel centres within GL's sub-pixel snapping of an edge.
        raw = rasterize(vi, f, size, backend=gl_backend, exact_edges=False)
        assert np.array_equal(raw.triangle, gl.triangle_ids(vi, f, (size, size), backend=gl_backend))
        _compare(f"raw {gl_backend} {name}", references[name], raw.triangle, vi, f, min_agree=0.995)


@pytest.mark.slow
@pytest.mark.gl
def test_other_backend_in_subprocess_matches_reference(other_gl_backend, test_meshes, references):
    jobs = _jobs(test_meshes)
    results = rasterize_isolated([(vi, f, size) for _, vi, f, size in jobs], other_gl_backend)
    for (name, vi, f, _), res in zip(jobs, results):
        _compare(f"{other_gl_backend} {name}", references[name], res["triangle"], vi, f)


@pytest.mark.gl
def test_cull_back_matches_reference(gl_backend, test_meshes):
    m = test_meshes[0]
    cam = framing_camera(m.vertices, 256, yaw=np.radians(40))
    vi = cam.project(m.vertices)
    ref = rasterize(vi, m.faces, 256, backend="reference", cull_back=True)
    got = rasterize(vi, m.faces, 256, backend=gl_backend, cull_back=True)
    _compare("cull_back", ref, got.triangle, vi, m.faces)
    assert ref.mask.any()


@pytest.mark.gl
def test_ids_exact_after_a_multisampled_pyrender_render(gl_backend, test_meshes):
    # pyrender enables GL_MULTISAMPLE and renders into a 4x MSAA framebuffer (EGL); the id pass
    # that follows in the same context must still decode exact ids.
    from facegeo.render import render_face

    m = test_meshes[0]
    cam = framing_camera(m.vertices, 256, yaw=np.radians(20))
    render_face(m.vertices, m.faces, m.colors, cam, 256, shading="shaded", backend=gl_backend, antialias=True)
    vi = cam.project(m.vertices)
    ids = rasterize(vi, m.faces, 256, backend=gl_backend).triangle
    _compare("after pyrender", rasterize(vi, m.faces, 256, backend="reference"), ids, vi, m.faces)


@pytest.mark.gl
def test_switching_platform_in_process_is_refused(gl_backend):
    from facegeo.errors import BackendError

    other = next(b for b in gl.GL_BACKENDS if b != gl_backend)
    with pytest.raises(BackendError, match="subprocess"):
        rasterize(np.zeros((3, 3)), [[0, 1, 2]], 8, backend=other)
    assert gl.active_backend() == gl_backend


# ---------------------------------------------------------------- face renders across backends

_FACE_SNIPPET = """
import sys, numpy as np
from facegeo.render import render_face
from facegeo.camera import framing_camera
d = np.load(sys.argv[1])
out = {}
for k in range(int(d["n"])):
    v, f, c, size, yaw = d[f"v{k}"], d[f"f{k}"], d[f"c{k}"], int(d["size"]), float(d[f"yaw{k}"])
    cam = framing_camera(v, size, yaw=yaw)
    for shading in ("albedo", "shaded"):
        r = render_face(v, f, c, cam, size, shading=shading)
        out[f"{shading}{k}"] = r.image
    out[f"tri{k}"] = r.raster.triangle
np.savez(sys.argv[2], **out)
"""

FACE_YAWS = (0.0, np.radians(30))


def _face_renders_isolated(backend, meshes, size):
    import os
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        arrays = {"n": np.array(len(meshes) * len(FACE_YAWS)), "size": np.array(size)}
        k = 0
        for m in meshes:
            for yaw in FACE_YAWS:
                arrays.update({f"v{k}": m.vertices, f"f{k}": m.faces, f"c{k}": m.colors, f"yaw{k}": np.array(yaw)})
                k += 1
        src, dst = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        np.savez(src, **arrays)
        env = dict(os.environ, FACEGEO_GL_BACKEND=backend, PYOPENGL_PLATFORM=backend)
        proc = subprocess.run([sys.executable, "-c", _FACE_SNIPPET, src, dst], env=env, capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        with np.load(dst) as d:
            return [{key: d[f"{key}{j}"] for key in ("albedo", "shaded", "tri")} for j in range(k)]


@pytest.mark.gl
def test_face_renders_agree_across_backends(gl_backend, other_gl_backend, test_meshes):
    from facegeo.render import render_face

    size = 256
    others = _face_renders_isolated(other_gl_backend, test_meshes, size)
    k = 0
    for m in test_meshes:
        for yaw in FACE_YAWS:
            cam = framing_camera(m.vertices, size, yaw=yaw)
            ref = rasterize(cam.project(m.vertices), m.faces, size, backend="reference")
            here = {s: render_face(m.vertices, m.faces, m.colors, cam, size, shading=s) for s in ("albedo", "shaded")}
            there = others[k]
            k += 1
            name = f"{m.name} yaw {np.degrees(yaw):.0f}"
            same = (here["albedo"].raster.triangle == there["tri"]) & (ref.triangle == there["tri"])
            covered = ref.mask | here["albedo"].mask
            assert same[covered].mean() >= 0.999, name
            # Albedo: exactly equal where the rasters agree.
            assert np.array_equal(here["albedo"].image[same], there["albedo"][same]), name
            # Mask and depth match the reference raster where the ids agree.
            assert np.array_equal(here["albedo"].mask[same], ref.mask[same])
            assert np.abs(here["albedo"].depth[same & ref.mask] - ref.depth[same & ref.mask]).max() <= 1e-3
            # Shaded: both llvmpipe, same lights; small mean difference on the face.
            diff = np.abs(here["shaded"].image.astype(int) - there["shaded"].astype(int))[same & ref.mask]
            assert diff.mean() < 1.0 and np.percentile(diff, 99) <= 8, f"{name}: shaded differs by {diff.mean():.2f}"


@pytest.mark.gl
def test_shaded_coverage_matches_raster(gl_backend, test_meshes):
    # pyrender's own coverage (before the mask is applied) is the raster's, up to edge pixels: the
    # shaded render uses the same pixel-centre mapping.
    from facegeo.render import face

    m = test_meshes[0]
    for yaw in FACE_YAWS:
        cam = framing_camera(m.vertices, 256, yaw=yaw)
        vi = cam.project(m.vertices)
        magenta = np.array([255, 0, 255], np.uint8)
        img = face._shaded(vi, m.faces, m.colors, (256, 256), gl_backend, magenta, False)
        drawn = ~(img == magenta).all(axis=2)
        mask = rasterize(vi, m.faces, 256, backend="reference").mask
        assert (drawn != mask).sum() <= 0.002 * mask.sum(), f"yaw {yaw}: {(drawn != mask).sum()} pixels differ"


@pytest.mark.gl
def test_gl_samples_pixel_centres(gl_backend):
    # Tiny triangles (0.3 px) around chosen pixel centres light exactly those pixels; shifted by
    # half a pixel they light none. Checks the orthographic pixel-centre mapping and row order.
    centres = [(0, 0), (5, 7), (63, 0), (0, 47), (63, 47), (20, 31)]  # (x, y) on a 64 x 48 image
    tri = np.array([[-0.15, -0.1, 0.0], [0.15, -0.1, 0.0], [0.0, 0.2, 0.0]])
    for shift, expect_hit in ((0.0, True), (0.5, False)):
        v = np.concatenate([tri + [x + shift, y + shift, 0.0] for x, y in centres])
        f = np.arange(len(v)).reshape(-1, 3)
        ids = gl.triangle_ids(v, f, (48, 64), backend=gl_backend)  # raw GL, no edge refinement
        if expect_hit:
            assert (ids >= 0).sum() == len(centres)
            for k, (x, y) in enumerate(centres):
                assert ids[y, x] == k
        else:
            assert (ids < 0).all()
