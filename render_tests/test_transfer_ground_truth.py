"""Component transfer against ground truth (issue: facial component transfer, chapter 3).

Target = identity i, expression e1, pose p1; reference = identity i, expression e2, pose p2 (yaw
up to 25 deg apart); truth = the render of i with e2 in pose p1. Identities are drawn from seeds
no model was built from. Landmarks are the renderer's ground truth plus 0.5 px Gaussian noise.
Composites are compared with the truth over the face region (truth mask, eroded 2 px) by PSNR
and SSIM (mouth on all 20 scenes, eyes on 10) for: full transfer, no expression flow ("component") and the 2D baseline.

Run with ``-s`` to see the table; it is also written to ``transfer_ground_truth.md`` in the
``report_dir`` fixture's folder (``--report-dir DIR``, default a pytest temporary folder).
"""

from __future__ import annotations

import numpy as np
import pytest

SIZE = 512
N_SCENES = 20
PAIRS = [("neutral", "surprise"), ("neutral", "smile"), ("sadness", "smile"), ("neutral", "fear"),
         ("anger", "surprise"), ("disgust", "smile"), ("neutral", "asym_smile"), ("sadness", "surprise")]


def _scenes():
    rng = np.random.default_rng(20261213)
    out = []
    for k in range(N_SCENES):
        e1, e2 = PAIRS[k % len(PAIRS)]
        yaw1 = rng.uniform(-15, 15)
        yaw2 = float(np.clip(yaw1 + rng.choice([-1, 1]) * rng.uniform(5, 25), -30, 30))
        out.append(dict(seed=5000 + k, e1=e1, e2=e2, yaw1=yaw1, yaw2=yaw2,
                        pitch1=rng.uniform(-8, 8), pitch2=rng.uniform(-8, 8)))
    return out


@pytest.fixture(scope="module")
def setup():
    from facegeo.corpus import Corpus

    c = Corpus.load()
    return c, c.expression_models()


def _render(c, ident, expr, yaw, pitch):
    from facegeo.camera import WeakPerspective
    from facegeo.render import render_face
    from facegeo.synth import face_mesh

    v, col = face_mesh(ident, expr)
    cam = WeakPerspective(2.4, np.radians(yaw), np.radians(pitch), 0.0, (SIZE - 1) / 2, SIZE / 2 + 10)
    return render_face(v, c.faces, col, cam, SIZE, shading="shaded", landmarks=c.landmarks)


@pytest.mark.slow
@pytest.mark.gl
def test_full_transfer_beats_component_only_and_2d_baseline(setup, report_dir):
    import cv2

    from facegeo.apps.transfer import transfer
    from facegeo.fit import fit_joint_mixture
    from facegeo.metrics import psnr, ssim
    from facegeo.synth import sample_identity

    c, models = setup
    rng = np.random.default_rng(7)
    rows = []
    for k, sc in enumerate(_scenes()):
        ident = sample_identity(sc["seed"], 0)
        tgt = _render(c, ident, sc["e1"], sc["yaw1"], sc["pitch1"])
        ref = _render(c, ident, sc["e2"], sc["yaw2"], sc["pitch2"])
        truth = _render(c, ident, sc["e2"], sc["yaw1"], sc["pitch1"])
        lt = tgt.landmarks + rng.normal(0, 0.5, (68, 2))
        lr = ref.landmarks + rng.normal(0, 0.5, (68, 2))
        face = cv2.erode(truth.mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        fit = fit_joint_mixture(lt, lr, models, c.landmarks)  # the pipeline's default fit
        for part in ("mouth", "eyes"):
            if part == "eyes" and k % 2:
                continue  # eyes on every other scene (test time)
            row = dict(scene=f"{sc['seed']} {sc['e1']}->{sc['e2']} yaw {sc['yaw1']:+.0f}/{sc['yaw2']:+.0f}", part=part)
            for mode in ("full", "component", "2d"):
                res = transfer(tgt.image, ref.image, lt, lr, models, c.faces, c.landmarks, part=part,
                               mode=mode, fit=fit, intermediates=False)
                row[mode] = (psnr(res.result, truth.image, face), ssim(res.result, truth.image, face))
            rows.append(row)

    lines = ["| scene | part | full PSNR | component PSNR | 2D PSNR | full SSIM | component SSIM | 2D SSIM |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['part']} | " + " | ".join(f"{r[m][0]:.2f}" for m in ("full", "component", "2d"))
                     + " | " + " | ".join(f"{r[m][1]:.4f}" for m in ("full", "component", "2d")) + " |")
    summary = {}
    for part in ("mouth", "eyes"):
        sel = [r for r in rows if r["part"] == part]
        summary[part] = {m: (np.mean([r[m][0] for r in sel]), np.mean([r[m][1] for r in sel])) for m in ("full", "component", "2d")}
        lines.append(f"| **mean, {len(sel)} scenes** | {part} | " + " | ".join(f"{summary[part][m][0]:.2f}" for m in ("full", "component", "2d"))
                     + " | " + " | ".join(f"{summary[part][m][1]:.4f}" for m in ("full", "component", "2d")) + " |")
    table = "\n".join(lines)
    print("\n" + table)
    (report_dir / "transfer_ground_truth.md").write_text(table + "\n")

    assert len({r["scene"] for r in rows}) >= 20
    for part in ("mouth", "eyes"):
        s = summary[part]
        assert s["full"][0] > s["component"][0] and s["full"][0] > s["2d"][0], (part, s)
        assert s["full"][1] > s["component"][1] and s["full"][1] > s["2d"][1], (part, s)
