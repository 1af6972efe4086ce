"""The "silhouette" jaw rule (facegeo.fit.contour, issue 13): facing read off the candidate strip,
matches on the occluding contour of the rendered truth, and a narrow jaw matched on the outline."""

from __future__ import annotations

import numpy as np
import pytest

from facegeo.camera import framing_camera
from facegeo.fit import fit_single
from facegeo.fit._solver import landmark_rows
from facegeo.fit.contour import CONTOUR_MODES, facing, match_jaw, outline_strip
from facegeo.fit.defaults import CONTOUR
from facegeo.landmarks.definition import N_JAW
from facegeo.mesh import vertex_normals


@pytest.fixture(scope="module")
def corpus():
    from facegeo.corpus import Corpus

    return Corpus.load()


def _on_contour(vertices_image, faces, paths, vertex_ids, steps: int = 2) -> np.ndarray:
    """(k,) bool: each vertex lies within ``steps`` candidates of where a path of ``paths`` (the jaw
    candidate paths, or the silhouette rule's outline strip) that holds it turns away from the viewer
    (its last front-facing candidate, by the mesh's true vertex normals; the path's end if it never turns)."""
    front = vertex_normals(vertices_image, faces)[:, 2] < 0
    out = []
    for v in vertex_ids:
        ok = False
        for path in paths:
            hit = np.flatnonzero(path == v)
            if hit.size:
                f = front[path]
                turn = np.flatnonzero(f[:-1] & ~f[1:])
                fold = int(turn[0]) if turn.size else len(path) - 1
                ok |= abs(int(hit[0]) - fold) <= steps
        out.append(ok)
    return np.array(out)


def test_silhouette_is_a_mode_and_the_corpus_default():
    assert "silhouette" in CONTOUR_MODES
    assert CONTOUR == {"corpus": "silhouette", "sfm": "closest"}


@pytest.mark.parametrize("yaw", [-25.0, 0.0, 15.0])
def test_facing_agrees_with_the_mesh_normals(corpus, yaw):
    v = corpus.vertices("id03", "neutral")
    cam = framing_camera(v, 512, yaw=np.radians(yaw), pitch=np.radians(5.0))
    vi = cam.project(v)
    rows = landmark_rows(corpus.landmarks)
    est = facing(vi[rows.cand, :2], rows)
    true = vertex_normals(vi, corpus.faces)[:, 2] < 0
    agree = [est[j, :len(p)] == true[p] for j, p in enumerate(corpus.landmarks.contour)]
    assert np.mean(np.concatenate(agree)) > 0.93, np.mean(np.concatenate(agree))


def test_matches_the_rendered_truth_on_its_outline(corpus):
    # validation seeds (3000+): the rendered truth puts each jaw point on the mask outline where its
    # path meets it; with the true mesh and camera the rule lands within a pixel of it on average
    from facegeo.testing.fitscenes import make_scene

    # (yaw -5, -13, 18, -26 deg; the facing estimate is a step or two off at the larger yaws: 0.4-2.5 px)
    rows = landmark_rows(corpus.landmarks)
    errors = {m: [] for m in ("silhouette", "closest", "hull")}
    for seed in (3000, 3001):
        sc = make_scene(seed, "pure", corpus.faces, corpus.landmarks, size=384)
        for view in (sc.target, sc.reference):
            p = view.camera.project(view.vertices)[rows.cand, :2]
            for mode in errors:
                sel = match_jaw(p, view.landmarks, rows, mode)
                errors[mode].append(float(np.linalg.norm(p[sel] - view.landmarks[:N_JAW], axis=1).mean()))
    assert np.median(errors["silhouette"]) < 1.0 and max(errors["silhouette"]) < 3.0, errors
    # the thesis's hull rule picks other paths' vertices across concave stretches of the outline
    assert np.mean(errors["hull"]) > 2 * np.mean(errors["silhouette"]), errors
    # "closest" is near exact here by construction (the truth sits on a candidate's outline point)
    assert np.mean(errors["closest"]) < np.mean(errors["silhouette"]), errors


def test_a_narrow_jaw_is_matched_on_the_outline(corpus):
    # a face whose jaw is narrower than the model's: the jaw points of a frontal corpus face pulled
    # 12 % towards the nose. "closest" takes inner cheek vertices; "silhouette" keeps the matched
    # vertices on the fitted mesh's occluding contour, so the fit's outline is pulled in.
    v = corpus.vertices("id05", "neutral")
    cam = framing_camera(v, 512)
    vi = cam.project(v)
    d = corpus.landmarks
    x = vi[d.frontal_vertices(), :2].copy()
    rows = landmark_rows(d)
    x[:N_JAW] = vi[rows.cand[match_jaw(vi[rows.cand, :2], x, rows, "silhouette")], :2]
    centre = x[30]
    x[:N_JAW] = centre + 0.88 * (x[:N_JAW] - centre)
    models = {"neutral": corpus.expression_models()["neutral"]}
    share = {}
    width = {}
    for mode in ("closest", "silhouette"):
        r = fit_single(x, models, d, contour=mode)
        paths = outline_strip(d, models["neutral"].mean) if mode == "silhouette" else d.contour   # what each matched on
        share[mode] = float(np.mean(_on_contour(r.vertices_image, corpus.faces, paths, r.landmark_vertices[:N_JAW])))
        width[mode] = float(np.ptp(r.vertices_image[r.landmark_vertices[:N_JAW], 0]))
    # measured: 11 of 17 within 2 steps of the true fold, 0 for "closest"; the misses are the chin paths
    # (7, 9: the estimate turns before the path ends) and the long under-jaw paths (5, 11)
    assert share["silhouette"] >= 0.6 and share["closest"] <= 0.2, share
    # the matched outline is the landmarks' width (within 5 %), not the model's wider one
    target = float(np.ptp(x[:N_JAW, 0]))
    assert abs(width["silhouette"] - target) < 0.05 * target, (width, target)


def test_contour_none_uses_the_family_rule(corpus):
    v = corpus.vertices("id03", "smile")
    cam = framing_camera(v, 384, yaw=np.radians(12.0))
    vi = cam.project(v)
    rows = landmark_rows(corpus.landmarks)
    x = vi[corpus.landmarks.frontal_vertices(), :2].copy()
    x[:N_JAW] = vi[rows.cand[match_jaw(vi[rows.cand, :2], x, rows, "outward")], :2] + 1.5
    models = corpus.expression_models()
    pick = {m: models[m] for m in ("neutral", "smile")}
    a = fit_single(x, pick, corpus.landmarks, contour=None)              # the family's rule for real faces
    b = fit_single(x, pick, corpus.landmarks, contour="silhouette")
    c = fit_single(x, pick, corpus.landmarks)                             # the library default: "closest"
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert not np.array_equal(a.vertices, c.vertices)
    # model selection ranks by "closest" fits (facegeo.fit.single.SELECTION_CONTOUR): same errors
    assert a.model_errors == c.model_errors and a.model_name == c.model_name


def test_the_outline_strip_lies_between_the_jaw_paths(corpus):
    from facegeo.fit.contour import OUTLINE_FRACTIONS, outline_strip

    d = corpus.landmarks
    mean = corpus.expression_models()["neutral"].mean.reshape(-1, 3)
    strip = outline_strip(d, mean, (0.5,))
    assert len(strip) == 2 * N_JAW - 1
    for j in range(N_JAW):                                   # the jaw paths themselves, in order
        np.testing.assert_array_equal(strip[2 * j], d.contour[j])
    for j in range(N_JAW - 1):                               # each added path starts between its neighbours
        a, m, b = (mean[strip[k][0]] for k in (2 * j, 2 * j + 1, 2 * j + 2))
        assert np.linalg.norm(m - (a + b) / 2) < 0.35 * np.linalg.norm(b - a) + 1.0, j
        assert len(np.unique(strip[2 * j + 1])) == len(strip[2 * j + 1])
    assert len(outline_strip(d, mean, ())) == N_JAW
    assert len(outline_strip(d, mean)) == N_JAW + (N_JAW - 1) * len(OUTLINE_FRACTIONS)
    # the facing estimate reads the denser strip as well as the 17 paths (turned 20 deg)
    from facegeo.fit._solver import LandmarkRows

    v = corpus.vertices("id03", "neutral")
    vi = framing_camera(v, 512, yaw=np.radians(20.0)).project(v)
    rows = LandmarkRows(d, outline=outline_strip(d, mean))
    est = facing(vi[rows.cand, :2], rows)
    true = vertex_normals(vi, corpus.faces)[:, 2] < 0
    paths = outline_strip(d, mean)
    agree = np.concatenate([est[j, :len(p)] == true[p] for j, p in enumerate(paths)])
    assert est.shape[0] == len(paths) and np.mean(agree) > 0.93, np.mean(agree)


def _corner_face(corpus, ident: str, narrow: float = 0.9):
    """Landmarks of a frontal corpus face whose jaw points 6 and 10 sit on its outline at the lower jaw
    corners (halfway between points 5 and 7, 9 and 11, where annotators put them on a real face, and where
    no jaw candidate path meets the corpus's outline), the jaw then pulled ``narrow`` towards the nose."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    from eval_real_photos import silhouette_outline

    v = corpus.vertices(ident, "neutral")
    vi = framing_camera(v, 384).project(v)[:, :2]
    d = corpus.landmarks
    rows = landmark_rows(d)
    x = vi[d.frontal_vertices()].copy()
    x[:N_JAW] = vi[rows.cand[match_jaw(vi[rows.cand], x, rows, "silhouette")]]
    outline = silhouette_outline(vi, corpus.faces)
    for j in (6, 10):
        mid = (x[j - 1] + x[j + 1]) / 2
        x[j] = outline[np.argmin(np.linalg.norm(outline - mid, axis=1))]
    x[:N_JAW] = x[30] + narrow * (x[:N_JAW] - x[30])
    return x


@pytest.mark.parametrize("ident", ["id05", "id12"])
def test_the_outline_strip_pulls_in_the_jaw_corners(corpus, ident, monkeypatch):
    # with the 17 jaw paths only, points 6 and 10 have no contour candidate near them and the fitted
    # outline stays outside them; the strip's paths between 6 and 7 (9 and 10) sample the corner.
    # Measured (px, points 6 and 10): id05 3.56 -> 1.52, id12 2.82 -> 0.79; all 17: 4.09 -> 2.93, 1.72 -> 0.87
    import sys
    from pathlib import Path

    from facegeo.fit import contour

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    from eval_real_photos import silhouette_distances

    x = _corner_face(corpus, ident)
    models = {"neutral": corpus.expression_models()["neutral"]}
    dist = {}
    for fractions in ((), contour.OUTLINE_FRACTIONS):
        monkeypatch.setattr(contour, "OUTLINE_FRACTIONS", fractions)
        r = fit_single(x, models, corpus.landmarks, contour="silhouette")
        dist[fractions] = np.abs(silhouette_distances(r.vertices_image[:, :2], corpus.faces, x[:N_JAW]))
    before, after = dist[()], dist[contour.OUTLINE_FRACTIONS]
    assert after[[6, 10]].mean() < 0.6 * before[[6, 10]].mean(), (before, after)
    assert after.mean() < 0.8 * before.mean(), (before.mean(), after.mean())


@pytest.mark.parametrize("model, rule", [("corpus", None), ("sfm", None), ("face.npz", "absent")])
def test_fit_cli_single_fit_uses_the_real_face_rule(monkeypatch, tmp_path, model, rule):
    """``facegeo fit`` hands ``contour=None`` (facegeo.fit.defaults.CONTOUR) to the corpus and SFM single
    fits; a model file keeps fit_single's own default (no ``contour`` keyword)."""
    import argparse

    import facegeo.fit
    from facegeo.cli import fit as cli_fit

    seen = {}

    class Stop(Exception):
        pass

    def fake(x, models, definition, **kw):
        seen.update(kw)
        raise Stop

    monkeypatch.setattr(facegeo.fit, "fit_single", fake)
    args = argparse.Namespace(model=model, contour=None, prior=None)
    with pytest.raises(Stop):
        cli_fit._run_single(args, tmp_path, None, np.zeros((68, 2)), {"neutral": object()}, None, None)
    assert seen.get("contour", "absent") == rule
    assert seen["family"] == ("sfm" if model == "sfm" else "corpus")


def test_validate_held_out_rows_per_sfm_setting_and_fitter():
    """``eval_real_photos.validate_held_out``: one row per SFM (prior factor, rule) and per other fitter, each
    group scored on its own left-out fit, means over groups and frames; the fitters' settings restored."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    from eval_real_photos import LEFT_OUT, validate_held_out

    class Fake:
        sfm_prior_factor, sfm_contour, sfm_model = 1.0, None, "discrete"

        def fit(self, name, x, w, h, left_out=None):
            return (name, self.sfm_prior_factor, self.sfm_contour, left_out, w, self.sfm_model)

        def held_out_error(self, name, fit, x, group):
            assert fit[0] == name and fit[3] == group and fit[4] == 64
            scale = fit[1] * (1.0 if fit[5] == "discrete" else 10.0) if name == "sfm" else 7.0
            return scale * (1 + list(LEFT_OUT).index(group)) * x[0, 0]

    x = np.zeros((68, 2))
    x[36], x[45] = (0.0, 0.0), (2.0, 0.0)          # eye-corner distance 2
    a, b = x.copy(), x.copy()
    a[0, 0], b[0, 0] = 1.0, 3.0
    fake = Fake()
    out = validate_held_out(fake, {"s": ([(0, a), (1, b)], (64, 48))}, ("sfm", "eos"), [(1.0, None), (0.5, "silhouette")])
    assert list(out) == ["sfm*1/default", "sfm*0.5/silhouette", "eos"]
    assert out["sfm*0.5/silhouette"]["s"]["brows"] == pytest.approx(0.5 * 1 * 2 / 2)
    assert out["sfm*0.5/silhouette"]["s"]["jaw"] == pytest.approx(0.5 * 5 * 2 / 2)
    assert out["eos"]["all"]["mean"] == pytest.approx(7.0 * 3 * 2 / 2)
    assert (fake.sfm_prior_factor, fake.sfm_contour) == (1.0, None)
    out = validate_held_out(fake, {"s": ([(0, a)], (64, 48))}, ("sfm",), [(0.5, None, "blend:2")])
    assert list(out) == ["sfm*0.5/default/blend:2"]
    assert out["sfm*0.5/default/blend:2"]["s"]["brows"] == pytest.approx(0.5 * 10 * 1 * 1 / 2)
    assert fake.sfm_model == "discrete"
