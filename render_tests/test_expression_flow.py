"""Rendered verification of the expression / alignment flow (thesis 3.2.3) on the synthetic corpus.

For each scene (identity, expression A -> B, pose A -> B, size) the unlit albedo render of A,
warped by the ground-truth backward map, must reproduce the albedo render of B over the pixels
visible in both views, leaving out a one-pixel band along the silhouettes and occlusion edges of
both views: PSNR >= 35 dB at 512 x 512. The full-image map (after extension outside the face)
must be fold-free in every scene. ``pytest -s`` prints the distribution; a table
``expression_flow.md`` is written to the ``report_dir`` fixture's folder (``--report-dir DIR``,
default a pytest temporary folder).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

PSNR_MIN = 35.0
SEED = 20261213
YAW, PITCH, ROLL = 30.0, 15.0, 10.0  # pose limits, degrees
TABLE = "expression_flow.md"


def _corpus():
    from facegeo.corpus import Corpus

    return Corpus.load()


def _scenes(corpus):
    """~24 scenes at 512 plus a few at 256 and 1024; same-pose and different-pose pairs."""
    rng = np.random.default_rng(SEED)
    ids = list(corpus.identities)
    others = [e for e in corpus.expressions if e != "neutral"]
    pairs = [("neutral", e) for e in others]
    non_neutral = [(a, b) for i, a in enumerate(others) for b in others[i + 1:]]
    pairs += [non_neutral[k] for k in rng.choice(len(non_neutral), size=min(5, len(non_neutral)), replace=False)]

    def pose(extreme=False):
        if extreme:
            return tuple(float(rng.choice([-lim, lim])) for lim in (YAW, PITCH, ROLL))
        return (float(rng.uniform(-YAW, YAW)), float(rng.uniform(-PITCH, PITCH)), float(rng.uniform(-ROLL, ROLL)))

    scenes = []
    for k, (a, b) in enumerate(pairs):
        ident = ids[k % len(ids)]
        p = pose(extreme=k % 4 == 0)
        scenes.append((ident, a, b, p, p, 512))  # same pose: expression flow
        q = pose(extreme=k % 3 == 0)
        while np.allclose(q, p):
            q = pose()
        scenes.append((ident, a, b, p, q, 512))  # different pose: expression + alignment flow
    scenes.append((ids[0], "neutral", "neutral", (-YAW, 0.0, 0.0), (YAW, 0.0, 0.0), 512))  # pure alignment flow
    scenes.append((ids[-1], "neutral", "smile", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 256))
    scenes.append((ids[1 % len(ids)], "smile", "surprise", (YAW, -PITCH, ROLL), (-10.0, 5.0, 0.0), 256))
    scenes.append((ids[2 % len(ids)], "neutral", "surprise", (10.0, 5.0, -5.0), (10.0, 5.0, -5.0), 1024))
    scenes.append((ids[-1], "anger", "asym_smile", (-20.0, 10.0, 5.0), (15.0, -10.0, -8.0), 1024))
    return scenes


def edge_pixels(raster, faces, vertices_model, scale, k: float = 3.0):
    """(H, W) bool: covered pixels next to the background or to a depth discontinuity.

    Two 4-neighbours are on either side of a discontinuity when their surface points lie more
    than ``k`` pixels' worth of surface (``k / scale`` mm) apart in model space.
    """
    from facegeo.render import interpolate

    pos = interpolate(raster, faces, vertices_model)
    mask = raster.mask
    edge = np.zeros_like(mask)
    lim = k / scale
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        jump = ~(mask[a] & mask[b]) | (np.linalg.norm(pos[a] - pos[b], axis=-1) > lim)
        edge[a] |= jump
        edge[b] |= jump
    return edge & mask


def _taps_ok(ok_src, m):
    """True where all four bilinear taps of the source positions ``m`` are ``ok_src`` pixels."""
    h, w = ok_src.shape
    x0 = np.floor(m[..., 0]).astype(np.int64)
    y0 = np.floor(m[..., 1]).astype(np.int64)
    good = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h)
    x0, y0 = np.clip(x0, 0, w - 2), np.clip(y0, 0, h - 2)
    for dy in (0, 1):
        for dx in (0, 1):
            good &= ok_src[y0 + dy, x0 + dx]
    return good


def psnr(a, b, mask):
    d = a[mask].astype(np.float64) - b[mask].astype(np.float64)
    mse = float(np.mean(d ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def run_scene(corpus, ident, ea, eb, pose_a, pose_b, size, backend="auto"):
    from facegeo.flow import backward_map, common_cameras, extend_map
    from facegeo.flow.fields import is_fold_free
    from facegeo.imageops import warp
    from facegeo.render import rasterize, render_face

    faces = corpus.faces
    va, vb = corpus.vertices(ident, ea), corpus.vertices(ident, eb)
    colors = corpus.colors(ident)
    ra, rb = (tuple(np.deg2rad(p)) for p in (pose_a, pose_b))
    cam_a, cam_b = common_cameras(va, vb, size, ra, rb)
    pa, pb = cam_a.project(va), cam_b.project(vb)
    t0 = time.perf_counter()
    fr_a = render_face(va, faces, colors, cam_a, size, shading="albedo", backend=backend)
    fr_b = render_face(vb, faces, colors, cam_b, size, shading="albedo", backend=backend)
    img_a, img_b = fr_a.image, fr_b.image
    rast_a = fr_a.raster if fr_a.raster is not None else rasterize(pa, faces, size, backend=backend)
    rast_b = fr_b.raster if fr_b.raster is not None else rasterize(pb, faces, size, backend=backend)
    m, valid = backward_map(pa, pb, faces, size, src_raster=rast_a, dst_raster=rast_b)
    warped = warp(img_a, m)
    full, kept = extend_map(m, valid)
    fold_free = is_fold_free(full)
    # pixels visible in both, minus the one-pixel band along silhouettes / occlusion edges of both views
    edge_a = edge_pixels(rast_a, faces, va, cam_a.scale)
    edge_b = edge_pixels(rast_b, faces, vb, cam_b.scale)
    ev = valid & ~edge_b & _taps_ok(rast_a.mask & ~edge_a, m)
    full_warp = warp(img_a, full)
    same = ev & kept
    return {"identity": ident, "a": ea, "b": eb, "pose_a": pose_a, "pose_b": pose_b, "size": size,
            "same_pose": tuple(pose_a) == tuple(pose_b), "psnr": psnr(warped, img_b, ev),
            "psnr_full": psnr(full_warp, img_b, ev),
            "kept_identical": bool(np.abs(full[kept] - m[kept]).max(initial=0) < 1e-3
                                   and np.abs(full_warp[same].astype(int) - warped[same]).max(initial=0) <= 1),
            "kept_fraction": float(same.sum() / max(ev.sum(), 1)), "pixels": int(ev.sum()), "valid": int(valid.sum()),
            "covered": int(rast_b.mask.sum()), "fold_free": fold_free, "dropped": int((valid & ~kept).sum()),
            "seconds": time.perf_counter() - t0}


@pytest.fixture(scope="module")
def results(report_dir):
    corpus = _corpus()
    out = [run_scene(corpus, *s) for s in _scenes(corpus)]
    _report(out, report_dir / TABLE)
    return out


def _stats(vals):
    v = np.asarray(vals, float)
    return f"min {v.min():.1f} / median {np.median(v):.1f} / mean {v.mean():.1f} dB (n={len(v)})"


def _report(rows, table):
    lines = ["# Expression flow: warp of the albedo render of A by the ground-truth backward map vs render of B", "",
             "PSNR over pixels visible in both views minus a 1-px band along silhouettes / occlusion edges.", "",
             "| group | PSNR |", "|---|---|"]
    groups = {"512 same pose": [r for r in rows if r["size"] == 512 and r["same_pose"]],
              "512 different pose": [r for r in rows if r["size"] == 512 and not r["same_pose"]],
              "256": [r for r in rows if r["size"] == 256], "1024": [r for r in rows if r["size"] == 1024]}
    for name, g in groups.items():
        if g:
            lines.append(f"| {name} | {_stats([r['psnr'] for r in g])} |")
    full512 = [r["psnr_full"] for r in rows if r["size"] == 512]
    lines.append(f"| full-image map (after extension), 512 | {_stats(full512)} |")
    lines += ["", f"Full-image maps fold-free: {sum(r['fold_free'] for r in rows)} / {len(rows)}; "
              f"total time {sum(r['seconds'] for r in rows):.1f} s", "",
              "| identity | A -> B | pose A (deg) | pose B (deg) | size | PSNR dB | eval px | valid / covered | "
              "fold-free | face px changed by the extension | PSNR full-image map dB |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        pa = ", ".join(f"{x:.0f}" for x in r["pose_a"])
        pb = ", ".join(f"{x:.0f}" for x in r["pose_b"])
        lines.append(f"| {r['identity']} | {r['a']} -> {r['b']} | {pa} | {pb} | {r['size']} | {r['psnr']:.1f} | "
                     f"{r['pixels']} | {r['valid']} / {r['covered']} | {r['fold_free']} | {r['dropped']} | "
                     f"{r['psnr_full']:.1f} |")
    text = "\n".join(lines) + "\n"
    print("\n" + text)
    table.parent.mkdir(parents=True, exist_ok=True)
    tmp = table.with_name(table.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(table)


@pytest.mark.slow
def test_warp_reproduces_render_at_512(results):
    rows = [r for r in results if r["size"] == 512]
    assert len(rows) >= 20
    assert any(r["same_pose"] for r in rows) and any(not r["same_pose"] for r in rows)
    bad = [(r["identity"], r["a"], r["b"], r["pose_a"], r["pose_b"], round(r["psnr"], 1)) for r in rows
           if not r["psnr"] >= PSNR_MIN]
    assert not bad, bad
    assert all(r["pixels"] > 0.5 * r["covered"] for r in rows if r["same_pose"])


@pytest.mark.slow
def test_warp_reproduces_render_at_other_sizes(results):
    rows = [r for r in results if r["size"] != 512]
    assert {256, 1024} <= {r["size"] for r in rows}
    bad = [(r["size"], r["a"], r["b"], round(r["psnr"], 1)) for r in rows if not r["psnr"] >= PSNR_MIN]
    assert not bad, bad


@pytest.mark.slow
def test_full_image_maps_are_fold_free(results):
    bad = [(r["identity"], r["a"], r["b"], r["pose_a"], r["pose_b"], r["size"]) for r in results if not r["fold_free"]]
    assert not bad, bad
    # where the extension kept the face's map, the full-image warp is the raw warp (to float32 rounding),
    # and it keeps most of the evaluated face (it trims 2 px along outlines and smooths around folds)
    assert all(r["kept_identical"] for r in results)
    assert all(r["kept_fraction"] > 0.9 for r in results if r["same_pose"])
    # and the full-image warp itself meets the PSNR bar at 512 too
    bad = [(r["a"], r["b"], r["pose_a"], r["pose_b"], round(r["psnr_full"], 1)) for r in results
           if r["size"] == 512 and not r["psnr_full"] >= PSNR_MIN]
    assert not bad, bad


def test_smoothing_reduces_flow_noise():
    """Flow from meshes with vertex noise vs the clean flow: end-point error with / without smoothing."""
    from facegeo.flow import common_cameras, forward_flow, smooth_flow

    corpus = _corpus()
    ident = corpus.identities[0]
    va, vb = corpus.vertices(ident, "neutral"), corpus.vertices(ident, "smile")
    cam, _ = common_cameras(va, vb, 512)
    rng = np.random.default_rng(SEED)
    noise = 0.3  # mm, on every vertex of both meshes
    na, nb = va + rng.normal(0, noise, va.shape), vb + rng.normal(0, noise, vb.shape)
    clean, m_clean = forward_flow(cam.project(va), cam.project(vb), corpus.faces, 512)
    noisy, m_noisy = forward_flow(cam.project(na), cam.project(nb), corpus.faces, 512)
    import cv2

    mask = m_clean & m_noisy
    inner = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    epe = {0.0: float(np.linalg.norm(noisy - clean, axis=-1)[inner].mean())}
    for sigma in (1.0, 2.0, 4.0):
        epe[sigma] = float(np.linalg.norm(smooth_flow(noisy, mask, sigma) - clean, axis=-1)[inner].mean())
    clean_s = float(np.linalg.norm(smooth_flow(clean, m_clean, 4.0) - clean, axis=-1)[inner].mean())
    print(f"\nflow EPE vs clean (noise {noise} mm per vertex, px): "
          + ", ".join(f"sigma {s:g}: {e:.3f}" for s, e in epe.items())
          + f"; smoothing the clean flow (sigma 4) costs {clean_s:.3f}")
    # the noise is linear across triangles several px wide, so it takes sigma of that order
    assert epe[1.0] < epe[0.0] and epe[2.0] < 0.85 * epe[0.0] and epe[4.0] < 0.6 * epe[0.0]
    assert clean_s < 0.1 * epe[0.0]
