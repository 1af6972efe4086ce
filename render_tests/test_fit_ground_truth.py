"""Fits against ground truth: rendered synthetic faces of identities the corpus does not contain.

Models come from the committed corpus (per-expression PCA and tensor). Four scenes, each an
unseen identity (``facegeo.synth.sample_identity(1000 + k)``) in two expressions and two poses
(yaw within +-30 deg) at 512 x 512; landmarks from the render's ground truth
(``render_face(...).landmarks``) plus Gaussian noise of 0, 1 and 2 px. Per noise level the test
prints and checks, for the single fit (model selection), the joint fit (Algorithm 7, all pairs)
and the tensor joint fit:

- pose error: largest of |yaw|, |pitch|, |roll| error (deg), mean over photos;
- mesh error: RMS vertex distance (mm) after a similarity alignment of the fit to the truth
  (beside it, that of the corpus mean neutral shape: what no fit at all gives);
- expression-flow error: mean end-point error (px) of the dense expression flow
  (``facegeo.flow.expression_flow``: reference shape - target shape, seen by the target camera,
  on the target image) of the fits against the ground-truth flow, over pixels covered in both
  and inside the hull of the target's ground-truth landmarks; for the single fit, from the two
  independent fits (the thesis's baseline). The mean true flow magnitude there is printed beside it.

Run with ``-s`` to see the table.
"""

from __future__ import annotations

import numpy as np
import pytest

SIZE = 512
SCENES = [("smile", "neutral", 20.0, -10.0), ("surprise", "anger", -25.0, 5.0), ("sadness", "smile", 10.0, 30.0),
          ("asym_smile", "neutral", -30.0, 15.0)]
NOISE = (0.0, 1.0, 2.0)


def similarity_rms(a: np.ndarray, b: np.ndarray) -> float:
    """RMS distance (mm) between ``a`` aligned to ``b`` by the best similarity (Umeyama) and ``b``."""
    ca, cb = a - a.mean(0), b - b.mean(0)
    u, s, vt = np.linalg.svd(ca.T @ cb)
    d = np.sign(np.linalg.det(u @ vt))
    e = np.diag([1.0, 1.0, d])
    rot = u @ e @ vt
    scale = np.trace(np.diag(s) @ e) / np.sum(ca ** 2)
    return float(np.sqrt(np.mean(np.sum((scale * ca @ rot - cb) ** 2, axis=1))))


def pose_error(cam, truth) -> float:
    return float(np.degrees(np.max(np.abs(np.array([cam.yaw - truth.yaw, cam.pitch - truth.pitch,
                                                    cam.roll - truth.roll])))))


@pytest.fixture(scope="module")
def setup():
    return build_scenes()


def build_scenes():
    """Corpus, per-expression models, tensor and the rendered scenes (skips if the corpus is unusable)."""
    try:
        from facegeo.corpus import Corpus

        corpus = Corpus.load()
    except Exception as exc:
        pytest.skip(f"corpus not available: {exc}")
    from facegeo.camera import framing_camera
    from facegeo.models import build_expression_models, build_tensor
    from facegeo.render import render_face
    from facegeo.synth import face_mesh, sample_identity

    if face_mesh(sample_identity(1000), "neutral")[0].shape[0] != corpus.n_vertices:
        pytest.skip("the synth generator and the committed corpus have different vertex counts (regenerate the corpus)")
    stack = corpus.stack()
    models = build_expression_models(stack, corpus.expressions)
    tensor = build_tensor(stack, expressions=corpus.expressions, neutral_index=list(corpus.expressions).index("neutral"))
    scenes = []
    for k, (et, er, yt, yr) in enumerate(SCENES):
        ident = sample_identity(1000 + k)
        photos = []
        for expr, yaw in ((et, yt), (er, yr)):
            v, colors = face_mesh(ident, expr)
            cam = framing_camera(v, SIZE, yaw=np.radians(yaw), pitch=np.radians(4.0 * (-1) ** k))
            r = render_face(v, corpus.faces, colors, cam, SIZE, shading="albedo", landmarks=corpus.landmarks)
            photos.append((v, cam, r.landmarks))
        scenes.append(photos)
    return corpus, models, tensor, scenes


def _hull_mask(points: np.ndarray) -> np.ndarray:
    """(SIZE, SIZE) bool: pixel centres inside the convex hull of ``points`` (px)."""
    import cv2
    from scipy.spatial import ConvexHull

    hull = points[ConvexHull(points).vertices]
    mask = np.zeros((SIZE, SIZE), np.uint8)
    cv2.fillConvexPoly(mask, np.round(hull * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    return mask.astype(bool)


def _flow_error(corpus, fit_t, fit_r, truth):
    """Mean EPE (px) of the fits' expression flow against ``truth = (flow, mask)`` and the mean true magnitude."""
    from facegeo.flow import expression_flow

    f_gt, m_gt = truth
    f_fit, m_fit = expression_flow(fit_t.vertices, fit_r.vertices, corpus.faces, fit_t.camera, SIZE)
    m = m_gt & m_fit
    epe = np.linalg.norm(f_fit[m] - f_gt[m], axis=1)
    return float(epe.mean()), float(np.linalg.norm(f_gt[m], axis=1).mean())


def test_fits_against_ground_truth(setup):
    from facegeo.fit import fit_joint, fit_joint_tensor, fit_single

    from facegeo.flow import expression_flow

    corpus, models, tensor, scenes = setup
    d = corpus.landmarks
    rng = np.random.default_rng(2024)
    truths = []                 # ground-truth flow, restricted to the target landmarks' hull
    for (vt, ct, lt), (vr, cr, lr) in scenes:
        f, m = expression_flow(vt, vr, corpus.faces, ct, SIZE)
        truths.append((f, m & _hull_mask(lt)))
    table = {}
    for sigma in NOISE:
        acc = {m: {"pose": [], "mesh": [], "flow": [], "gtflow": []} for m in ("single", "joint", "tensor")}
        baseline = []
        for ((vt, ct, lt), (vr, cr, lr)), truth in zip(scenes, truths):
            mean = models["neutral"].mean.reshape(-1, 3)
            baseline += [similarity_rms(mean, vt), similarity_rms(mean, vr)]
            xt = lt + rng.normal(0, sigma, lt.shape) if sigma else lt
            xr = lr + rng.normal(0, sigma, lr.shape) if sigma else lr
            single = (fit_single(xt, models, d), fit_single(xr, models, d))
            joint = fit_joint(xt, xr, models, d)
            ten = fit_joint_tensor(xt, xr, tensor, d)
            for name, (ft, fr) in (("single", single), ("joint", (joint.target, joint.reference)),
                                   ("tensor", (ten.target, ten.reference))):
                a = acc[name]
                a["pose"] += [pose_error(ft.camera, ct), pose_error(fr.camera, cr)]
                a["mesh"] += [similarity_rms(ft.vertices, vt), similarity_rms(fr.vertices, vr)]
                e, g = _flow_error(corpus, ft, fr, truth)
                a["flow"].append(e)
                a["gtflow"].append(g)
        table[sigma] = {m: {k: float(np.mean(v)) for k, v in a.items()} for m, a in acc.items()}
    mean_shape = float(np.mean(baseline))
    print(f"\nmesh error of the corpus mean neutral shape (no fit): {mean_shape:.2f} mm")
    print("noise px | fit    | pose err deg | mesh err mm | flow EPE px (gt flow px)")
    for sigma, rows in table.items():
        for m, r in rows.items():
            print(f"{sigma:8.1f} | {m:<6} | {r['pose']:12.2f} | {r['mesh']:11.2f} | {r['flow']:6.2f} ({r['gtflow']:.2f})")
    for sigma, rows in table.items():
        for m, r in rows.items():
            assert r["pose"] < 2.5, (sigma, m, r)
            # the fits recover shape the model can express: well below the mean shape's error
            assert r["mesh"] < 0.8 * mean_shape, (sigma, m, r, mean_shape)
        # sharing the identity: the fitted expression flow explains most of the true motion and
        # is much better than the flow of two independent fits (the thesis's point)
        for m in ("joint", "tensor"):
            assert rows[m]["flow"] < 0.35 * rows[m]["gtflow"], (sigma, m, rows[m])
            assert rows[m]["flow"] < rows["single"]["flow"], (sigma, m, rows)
        assert rows["joint"]["flow"] < 0.8 * rows["single"]["flow"], (sigma, rows)
