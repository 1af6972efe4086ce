"""The GL fast path of the backward map (``backward_map(method="gl")``) against the exact one, on corpus scenes.

Scenes at 256, 512 and 1024 with poses up to +-30 deg yaw (plus pitch / roll), on this process's
GL backend and, in a subprocess, on the other one. Per scene:

- coverage and validity agree on >= 99.5 % of the pixels either map covers;
- where both are valid, the maps agree to 1e-3 px of *destination* position:
  ``|map_gl - map_exact| <= 1e-3 * max(1, J)`` with ``J`` the largest entry of the triangle's
  Jacobian ``d source / d destination``. At grazing triangles (J up to ~50) float32 evaluation
  alone moves either map by more than 1e-3 px of source (the exact method's own error against a
  float64 evaluation reaches ~1e-2 px there); >= 99.9 % of the pixels meet 1e-3 px outright.
  The only pixels allowed to miss are those where GL's raster chooses another triangle than the
  exact rule (pixel centres within GL's 1/256 px snapping of an edge): at most 0.05 %.
- warping the albedo render of the source by either map gives the same PSNR against the
  destination render within 0.1 dB (pixels valid in both maps, away from silhouettes).

``python render_tests/test_flow_gl_render.py OUT.json`` is the subprocess worker (backend from
``$FACEGEO_GL_BACKEND``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

VALID_AGREE = 0.995
MAP_TOL = 1e-3
MAP_STRICT_FRACTION = 0.999
MAP_MISS_FRACTION = 5e-4
PSNR_TOL = 0.1
SCENES = [  # identity index, expression A -> B, pose A, pose B (yaw, pitch, roll deg), size
    (0, "neutral", "smile", (10.0, 0.0, 0.0), (-5.0, 0.0, 0.0), 256),
    (1, "neutral", "surprise", (-30.0, 10.0, 5.0), (30.0, -5.0, 0.0), 256),
    (2, "anger", "asym_smile", (30.0, -15.0, 10.0), (0.0, 0.0, 0.0), 512),
    (3, "smile", "sadness", (-20.0, 5.0, -10.0), (-20.0, 5.0, -10.0), 512),
    (4, "neutral", "neutral", (-30.0, 0.0, 0.0), (30.0, 0.0, 0.0), 512),
    (5, "fear", "disgust", (15.0, 10.0, 0.0), (-25.0, -10.0, 5.0), 1024),
]
SUBPROCESS_SCENES = [SCENES[1], SCENES[2], SCENES[5]]


def _psnr(a, b, mask):
    d = a[mask].astype(np.float64) - b[mask].astype(np.float64)
    mse = float(np.mean(d ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def compare_scene(corpus, scene, backend="auto") -> dict:
    """Metrics of the GL map against the exact map (same backend) for one scene."""
    from scipy import ndimage

    from facegeo.flow import OUTSIDE, backward_map, common_cameras
    from facegeo.flow.maps import _affine_table
    from facegeo.imageops import warp
    from facegeo.render import rasterize, render_face

    k, ea, eb, pose_a, pose_b, size = scene
    ident = corpus.identities[k % len(corpus.identities)]
    faces = corpus.faces
    va, vb = corpus.vertices(ident, ea), corpus.vertices(ident, eb)
    cam_a, cam_b = common_cameras(va, vb, size, tuple(np.deg2rad(pose_a)), tuple(np.deg2rad(pose_b)))
    pa, pb = cam_a.project(va), cam_b.project(vb)
    ra, rb = rasterize(pa, faces, size, backend=backend), rasterize(pb, faces, size, backend=backend)
    m_e, v_e = backward_map(pa, pb, faces, size, src_raster=ra, dst_raster=rb)
    m_g, v_g = backward_map(pa, pb, faces, size, backend=backend, method="gl")
    cov_e, cov_g = (m_e != OUTSIDE).all(-1), (m_g != OUTSIDE).all(-1)
    either = cov_e | cov_g
    both = v_e & v_g
    # largest Jacobian entry of each pixel's (exact) triangle, destination -> source
    table, _ = _affine_table(pb, faces, pa[:, :2])
    jac = np.abs(table[:2, :2]).max(axis=(0, 1))
    j = np.where(rb.triangle >= 0, jac[np.maximum(rb.triangle, 0)], 1.0)
    err = np.abs(m_g - m_e).max(-1)
    scaled_miss = both & (err > MAP_TOL * np.maximum(1.0, j))
    gl_ids = rasterize(pb, faces, size, backend=backend, exact_edges=False).triangle
    other_triangle = ndimage.binary_dilation(gl_ids != rb.triangle, np.ones((3, 3), bool))
    img_a = render_face(va, faces, corpus.colors(ident), cam_a, size, shading="albedo", backend=backend).image
    img_b = render_face(vb, faces, corpus.colors(ident), cam_b, size, shading="albedo", backend=backend).image
    inner = ndimage.binary_erosion(rb.mask, np.ones((3, 3), bool))
    ev = both & inner
    return {"scene": [k, ea, eb, list(pose_a), list(pose_b), size], "covered": int(either.sum()),
            "both_valid": int(both.sum()),
            "coverage_agree": float((cov_e == cov_g)[either].mean()),
            "valid_agree": float((v_e == v_g)[either].mean()),
            "strict_fraction": float((err[both] <= MAP_TOL).mean()),
            "max_err": float(err[both].max()), "max_err_over_j": float((err / np.maximum(1.0, j))[both].max()),
            "scaled_miss": int(scaled_miss.sum()), "scaled_miss_off_edge": int((scaled_miss & ~other_triangle).sum()),
            "psnr_exact": _psnr(warp(img_a, m_e), img_b, ev), "psnr_gl": _psnr(warp(img_a, m_g), img_b, ev)}


def _corpus():
    from facegeo.corpus import Corpus

    return Corpus.load()


def _check(rows):
    for r in rows:
        s = r["scene"]
        assert r["both_valid"] > 0.3 * r["covered"], s
        assert r["coverage_agree"] >= VALID_AGREE, (s, r["coverage_agree"])
        assert r["valid_agree"] >= VALID_AGREE, (s, r["valid_agree"])
        assert r["strict_fraction"] >= MAP_STRICT_FRACTION, (s, r["strict_fraction"])
        assert r["scaled_miss"] <= MAP_MISS_FRACTION * r["both_valid"], (s, r["scaled_miss"])
        assert r["scaled_miss_off_edge"] == 0, (s, r["scaled_miss_off_edge"])
        assert abs(r["psnr_gl"] - r["psnr_exact"]) <= PSNR_TOL, (s, r["psnr_gl"], r["psnr_exact"])


@pytest.fixture(scope="module")
def corpus():
    return _corpus()


@pytest.mark.gl
@pytest.mark.parametrize("scene", SCENES, ids=lambda s: f"{s[1]}-{s[2]}-{s[5]}")
def test_gl_map_matches_exact(gl_backend, corpus, scene):
    r = compare_scene(corpus, scene, backend=gl_backend)
    print(json.dumps(r))
    _check([r])


@pytest.mark.slow
@pytest.mark.gl
def test_gl_map_matches_exact_on_other_backend(other_gl_backend, tmp_path):
    out = tmp_path / "rows.json"
    env = dict(os.environ, FACEGEO_GL_BACKEND=other_gl_backend, PYOPENGL_PLATFORM=other_gl_backend)
    proc = subprocess.run([sys.executable, __file__, str(out)], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = json.loads(out.read_text())
    assert len(rows) == len(SUBPROCESS_SCENES) and all(r["backend"] == other_gl_backend for r in rows)
    _check(rows)


if __name__ == "__main__":
    from facegeo.render import gl

    backend = gl.resolve_backend("auto")
    corpus_ = _corpus()
    result = [dict(compare_scene(corpus_, s, backend=backend), backend=backend) for s in SUBPROCESS_SCENES]
    with open(sys.argv[1], "w") as fh:
        json.dump(result, fh)
