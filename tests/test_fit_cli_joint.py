"""``facegeo fit TARGET REFERENCE --joint``: the flow outputs, checked against the rendered ground truth.

Two photos of one corpus identity (smile at yaw 15 deg, neutral at yaw -12 deg, 256 x 256) with
their ground-truth landmarks as .pts files. The corpus model contains the identity and both
expressions, so the joint fit should reproduce the true flows closely in the face region.
"""

from __future__ import annotations

import numpy as np
import pytest

SIZE = 256


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from facegeo.corpus import Corpus

    corpus = Corpus.load()  # committed: a failure to load is a failure, not a skip
    from facegeo.camera import framing_camera
    from facegeo.landmarks import write_landmarks
    from facegeo.render import render_face
    from facegeo.viz import save_png

    tmp = tmp_path_factory.mktemp("joint_cli")
    ident = corpus.identities[3]
    views = []
    for name, expr, yaw in (("t", "smile", 15.0), ("r", "neutral", -12.0)):
        v = corpus.vertices(ident, expr)
        cam = framing_camera(v, SIZE, yaw=np.radians(yaw), pitch=np.radians(4.0))
        r = render_face(v, corpus.faces, corpus.colors(ident), cam, SIZE, shading="albedo",
                        landmarks=corpus.landmarks)
        save_png(tmp / f"{name}.png", r.image)
        write_landmarks(tmp / f"{name}.pts", r.landmarks)
        views.append((v, cam, r))
    return corpus, tmp, views


@pytest.mark.parametrize("fit", ["mixture", "joint"])
def test_joint_cli_writes_flows_that_match_the_truth(scene, fit):
    import json

    import cv2

    from facegeo.cli import main
    from facegeo.cli.fit import UNKNOWN_FLOW
    from facegeo.flow import alignment_flow, expression_flow, read_flo
    from facegeo.flow.fields import map_to_flow

    corpus, tmp, ((vt, ct, rt), (vr, cr, rr)) = scene
    out = tmp / f"out_{fit}"
    args = ["fit", str(tmp / "t.png"), str(tmp / "r.png"), "--joint", "--landmarks", str(tmp / "t.pts"),
            "--reference-landmarks", str(tmp / "r.pts"), "-o", str(out)]
    assert main(args + (["--fit", fit] if fit == "joint" else [])) == 0       # mixture is the default
    for name in ("fit.json", "target_model.ply", "reference_model.ply", "expression_flow.png", "alignment_flow.png",
                 "warped_reference.png", "expression_flow.flo", "alignment_flow.flo"):
        assert (out / name).is_file(), name
    meta = json.loads((out / "fit.json").read_text())
    assert meta["fit"] == fit
    assert [meta["target"]["model"], meta["reference"]["model"]] == ["smile", "neutral"]
    if fit == "joint":
        assert meta["pair"] == ["smile", "neutral"]
    else:
        assert meta["pair"] == ["mixture", "mixture"] and len(meta["style"]) == len(meta["identity"])
        for side in ("target", "reference"):
            a = np.array(meta[side]["coefficients"])
            assert len(a) == len(meta["mixture_expressions"]) and abs(a.sum() - 1) < 1e-9
        assert meta["amplified"] == {"target": False, "reference": False}
    assert meta["flows"]["unknown_value"] == UNKNOWN_FLOW

    # expression flow: against the true one (true shapes, true target camera) inside the landmark hull
    from facegeo.testing.fitscenes import hull_mask

    ef = read_flo(out / "expression_flow.flo")
    assert ef.shape == (SIZE, SIZE, 2)
    known = np.abs(ef).max(-1) < 1e9
    f_gt, m_gt = expression_flow(vt, vr, corpus.faces, ct, SIZE)
    region = m_gt & hull_mask(rt.landmarks, SIZE)
    m = region & known
    assert m.sum() > 0.95 * region.sum()               # the fitted face covers the true face region
    epe = np.linalg.norm(ef[m] - f_gt[m], axis=1).mean()
    magnitude = np.linalg.norm(f_gt[m], axis=1).mean()
    assert magnitude > 1.0                               # a real expression change to recover
    assert epe < 0.25 * magnitude, (epe, magnitude)
    assert np.all(np.abs(ef[~known]) == np.float32(UNKNOWN_FLOW))

    # alignment flow: against the true map (true reference shape moved from the true reference pose)
    af = read_flo(out / "alignment_flow.flo")
    aknown = np.abs(af).max(-1) < 1e9
    amap_gt, avalid_gt = alignment_flow(vr, corpus.faces, cr, ct, SIZE)
    both = aknown & avalid_gt & hull_mask(rt.landmarks, SIZE)
    assert both.sum() > 0.5 * (avalid_gt & hull_mask(rt.landmarks, SIZE)).sum()
    err = np.linalg.norm(af[both] - map_to_flow(amap_gt)[both], axis=1)
    assert np.median(err) < 2.0, np.median(err)

    # the pictures: coloured where known, black elsewhere; the warped reference looks like the target
    epng = cv2.imread(str(out / "expression_flow.png"))
    assert epng.shape == (SIZE, SIZE, 3)
    assert np.all(epng[~known] == 0) and np.mean(epng[known].sum(-1) > 0) > 0.99
    warped = cv2.cvtColor(cv2.imread(str(out / "warped_reference.png")), cv2.COLOR_BGR2RGB).astype(float)
    inner = aknown & hull_mask(rt.landmarks, SIZE)
    err_warped = np.abs(warped[inner] - rt.image[inner].astype(float)).mean()
    err_raw = np.abs(rr.image[inner].astype(float) - rt.image[inner].astype(float)).mean()
    assert err_warped < 0.6 * err_raw, (err_warped, err_raw)
    assert np.all(warped[~aknown] == 0)


@pytest.mark.slow
@pytest.mark.gl
def test_fit_cli_mesh_screenshot_shows_the_fitted_pair(scene):
    import cv2

    from facegeo.cli import main

    corpus, tmp, _ = scene
    out = tmp / "out_view"
    assert main(["fit", str(tmp / "t.png"), str(tmp / "r.png"), "--joint", "--landmarks", str(tmp / "t.pts"),
                 "--reference-landmarks", str(tmp / "r.pts"), "-o", str(out), "--mesh-screenshot"]) == 0
    img = cv2.imread(str(out / "mesh_view.png"))
    assert img is not None
    non_white = (img < 240).any(axis=2)
    assert non_white.mean() > 0.1  # two meshes on a white background
    # the right half (reference fit, coloured by displacement) is not blank either
    assert non_white[:, img.shape[1] // 2:].mean() > 0.05


def test_mixture_cli_notes_weights_far_outside_the_convex_region(scene, capsys):
    """Landmarks of a face whose anger is four times the corpus's: the mixture reaches them only by
    amplifying the model's expressions, and the CLI says so instead of just naming the largest weight."""
    import json

    from facegeo.cli import main
    from facegeo.landmarks import write_landmarks
    from facegeo.render import ground_truth_landmarks, rasterize

    corpus, tmp, ((vt, ct, rt), (vr, cr, rr)) = scene
    ident = corpus.identities[3]
    neutral = corpus.vertices(ident, "neutral")
    loud = neutral + 4.0 * (corpus.vertices(ident, "anger") - neutral)
    vi = ct.project(loud)
    write_landmarks(tmp / "loud.pts", ground_truth_landmarks(vi, corpus.faces, corpus.landmarks,
                                                             rasterize(vi, corpus.faces, SIZE)))
    out = tmp / "out_loud"
    assert main(["fit", str(tmp / "t.png"), str(tmp / "r.png"), "--joint", "--landmarks", str(tmp / "loud.pts"),
                 "--reference-landmarks", str(tmp / "r.pts"), "-o", str(out)]) == 0
    meta = json.loads((out / "fit.json").read_text())
    assert meta["amplified"] == {"target": True, "reference": False}
    err = capsys.readouterr().err
    assert "note: target mixture weights far outside the convex region" in err and "anger" in err
    assert "note: reference" not in err
