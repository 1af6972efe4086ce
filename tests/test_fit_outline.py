"""The point-to-outline jaw residual (facegeo.fit.contour.JAW_RESIDUAL, issue 13): its matrices, the exact
Gauss-Newton Jacobian, and jaw landmarks slid along the true outline that leave the fitted outline in place."""

from __future__ import annotations

import numpy as np
import pytest

from facegeo.camera import framing_camera
from facegeo.errors import UnknownNameError
from facegeo.fit import contour, fit_single
from facegeo.fit._solver import Photo, _LMProblem, check_weights, landmark_rows
from facegeo.fit.cameras import estimate_camera
from facegeo.fit.contour import JAW_RESIDUAL, jaw_metric, jaw_normals, match_jaw
from facegeo.landmarks.definition import N_JAW


@pytest.fixture(scope="module")
def corpus():
    from facegeo.corpus import Corpus

    return Corpus.load()


def _truth(corpus, ident: str, yaw: float):
    """Projected vertices (n, 2) px of a corpus face and its 68 landmarks with the jaw on the outline."""
    v = corpus.vertices(ident, "neutral")
    vi = framing_camera(v, 384, yaw=np.radians(yaw)).project(v)[:, :2]
    d = corpus.landmarks
    rows = landmark_rows(d)
    x = vi[d.frontal_vertices()].copy()
    x[:N_JAW] = vi[rows.cand[match_jaw(vi[rows.cand], x, rows, "silhouette")]]
    return vi, x


def _slide(x: np.ndarray, fraction: float) -> np.ndarray:
    """``x`` with each jaw point moved ``fraction`` of the way to its next jaw point (the last to its
    previous one): along the outline the 17 points sample, not across it."""
    out = x.copy()
    for j in range(N_JAW):
        k = j + 1 if j < N_JAW - 1 else j - 1
        out[j] = x[j] + fraction * (x[k] - x[j])
    return out


def _outline_problem(corpus, ident: str, yaw: float, seed: int):
    """The LM problem (ridge prior 1/2) of one photo of a corpus face with the outline residual: its
    landmarks ``x`` (68, 2) px with the jaw slid 30 % along the outline plus 1.5 px noise (``seed``), on
    the neutral model's candidate rows (``mean_c`` (q, 3) mm, ``jac_c`` (q, 3, d)); ``(problem, photo, x,
    (mean_c, jac_c))``."""
    _, x = _truth(corpus, ident, yaw)
    x = _slide(x, 0.3) + np.random.default_rng(seed).normal(0, 1.5, x.shape)
    rows = landmark_rows(corpus.landmarks)
    m = corpus.expression_models()["neutral"]
    mean_c = m.mean[rows.xyz].reshape(-1, 3)
    jac_c = (m.basis[rows.xyz] * m.stddev).reshape(len(rows.cand), 3, -1)
    ph = Photo(x, check_weights(None), rows, "silhouette", True)
    assert ph.metric is not None
    ph.camera = estimate_camera(x, mean_c[ph.sel], ph.w, refine=False)
    k = m.n_components
    return _LMProblem([ph], [(mean_c, jac_c)], np.sqrt(0.5) * np.eye(k), np.zeros(k), np.zeros(k)), ph, x, (mean_c, jac_c)


def test_the_silhouette_rule_uses_the_outline_residual():
    assert JAW_RESIDUAL["silhouette"][0] == "normal" and JAW_RESIDUAL["silhouette"][1] > 1.0
    # the other rules (the library default "closest" included) keep the point residual
    assert all(JAW_RESIDUAL[m] == ("point", 1.0) for m in ("hull", "outward", "closest"))


def test_metric_measures_across_the_outline(monkeypatch):
    rng = np.random.default_rng(0)
    x = np.concatenate([np.stack([np.linspace(-60, 60, N_JAW), 40 - 0.02 * np.linspace(-60, 60, N_JAW) ** 2], 1),
                        rng.normal(0, 20, (51, 2))])
    r = rng.normal(0, 3, (N_JAW, 2))
    n = jaw_normals(x)
    u = np.stack([-n[:, 1], n[:, 0]], 1)
    for weight, tangent in ((1.0, 0.0), (4.0, 0.0), (2.0, 0.1)):
        monkeypatch.setitem(JAW_RESIDUAL, "silhouette", ("normal", weight))
        monkeypatch.setattr(contour, "OUTLINE_TANGENT_WEIGHT", tangent)
        mr = np.einsum("kij,kj->ki", jaw_metric(x, "silhouette"), r)
        want = weight * (np.sum(n * r, 1) ** 2 + tangent * np.sum(u * r, 1) ** 2)
        np.testing.assert_allclose(np.sum(mr ** 2, 1), want, rtol=1e-12)
    monkeypatch.setitem(JAW_RESIDUAL, "silhouette", ("point", 1.0))
    assert jaw_metric(x, "silhouette") is None
    monkeypatch.setitem(JAW_RESIDUAL, "silhouette", ("point", 3.0))
    np.testing.assert_allclose(jaw_metric(x, "silhouette"), np.broadcast_to(np.sqrt(3.0) * np.eye(2), (N_JAW, 2, 2)))
    monkeypatch.setitem(JAW_RESIDUAL, "silhouette", ("edge", 1.0))
    with pytest.raises(UnknownNameError):
        jaw_metric(x, "silhouette")


def test_jacobian_is_exact(corpus, monkeypatch):
    monkeypatch.setitem(JAW_RESIDUAL, "silhouette", ("normal", 3.0))
    monkeypatch.setattr(contour, "OUTLINE_TANGENT_WEIGHT", 0.1)
    # 2 J^T r of the LM problem equals the finite-difference gradient of its cost with the outline residual
    prob, ph, x, (mean_c, jac_c) = _outline_problem(corpus, "id05", 10.0, 1)
    k = jac_c.shape[2]
    p = prob.start(np.zeros(k)) + np.random.default_rng(2).normal(0, 0.01, 6 + k)
    prob.cost(p)
    _, jtr = prob.normal(p)
    eye = np.eye(len(p))
    g = np.array([(prob.cost(p + 1e-6 * e) - prob.cost(p - 1e-6 * e)) / 2e-6 for e in eye])
    assert np.max(np.abs(g - 2 * jtr)) < 1e-6 * np.max(np.abs(g))
    # the closed-form normal equations (method="alternate") minimise the same energy for a fixed camera:
    # the LM gradient in the coefficients vanishes there
    h, gg = ph.normal_equations(mean_c, jac_c)
    theta = np.linalg.solve(h + 0.5 * np.eye(k), gg)
    prob2 = _LMProblem([ph], [(mean_c, jac_c)], np.sqrt(0.5) * np.eye(k), np.zeros(k), theta)
    q = prob2.start(theta)
    prob2.cost(q)
    _, jtr2 = prob2.normal(q)
    assert np.max(np.abs(jtr2[6:])) < 1e-8 * np.max(np.abs(jtr[6:]))
    # and with the point residual they do not (the test can tell the two apart)
    ph.metric = None
    h, gg = ph.normal_equations(mean_c, jac_c)
    q = prob2.start(np.linalg.solve(h + 0.5 * np.eye(k), gg))
    ph.metric = jaw_metric(x, "silhouette")
    prob2.cost(q)
    assert np.max(np.abs(prob2.normal(q)[1][6:])) > 1e-4 * np.max(np.abs(jtr[6:]))


def test_jacobian_is_exact_on_every_call(corpus):
    # the LM Jacobian with the outline residual (the default silhouette rule) equals central finite
    # differences of the residuals on each call of one problem, not only the first: normal() reuses
    # its Jacobian array, and the outline rows mix both translation columns into every jaw row
    prob, _, _, (_, jac_c) = _outline_problem(corpus, "id03", 12.0, 3)
    k = jac_c.shape[2]
    rng = np.random.default_rng(4)
    p0 = prob.start(np.zeros(k))
    for call in range(3):
        p = p0 + rng.normal(0, 0.01, 6 + k)
        prob.cost(p)
        prob.normal(p)
        jac = prob.jac.copy()
        fd = np.empty_like(jac)
        for j in range(len(p)):
            e = np.zeros(len(p))
            e[j] = 1e-6
            prob.cost(p + e)
            r1 = prob.r.copy()
            prob.cost(p - e)
            fd[:, j] = (r1 - prob.r) / 2e-6
        err = float(np.max(np.abs(jac - fd)))
        assert err < 1e-6 * np.max(np.abs(fd)), (call, err)


@pytest.mark.parametrize("ident,yaw", [("id05", 0.0), ("id03", 12.0)])
def test_jaw_points_slid_along_the_outline_leave_it_in_place(corpus, monkeypatch, ident, yaw):
    # the true landmarks of a corpus face, then the jaw points slid 45 % of the way to their neighbours
    # along the outline: with the point residual they drag their vertices (and the face) sideways; with
    # the outline residual the fitted outline hardly moves (method "lm"; "alternate" fits its camera with
    # point residuals, facegeo.fit.cameras, and gains nothing). Measured: point 7.4 / 5.4 px mean move of
    # the contour candidates, outline residual 1.7 / 1.6 px at weight 1 and 4.4 / 2.0 px at the default 4.
    # On the 17 jaw paths (no outline strip, contour.OUTLINE_FRACTIONS): slid points between two paths'
    # samples are the case the residual is for; the strip samples the outline between them (its own test).
    # Without the lower-face modes (facegeo.fit.defaults.JAW_MODES, their own test): with them the slid
    # points also move the jaw corners (id03: normal x1 2.7 px against point 5.3)
    from facegeo.fit import defaults

    monkeypatch.setattr(contour, "OUTLINE_FRACTIONS", ())
    monkeypatch.setitem(defaults.JAW_MODES, "corpus", None)
    vi, x = _truth(corpus, ident, yaw)
    slid = _slide(x, 0.45)
    d = corpus.landmarks
    rows = landmark_rows(d)
    models = {"neutral": corpus.expression_models()["neutral"]}
    move, mesh = {}, {}
    for residual in (("point", 1.0), ("normal", 1.0), JAW_RESIDUAL["silhouette"]):
        monkeypatch.setitem(JAW_RESIDUAL, "silhouette", residual)
        a = fit_single(x, models, d, contour="silhouette")
        b = fit_single(slid, models, d, contour="silhouette")
        ids = rows.cand[rows.contour_all]
        move[residual] = float(np.linalg.norm(a.vertices_image[ids, :2] - b.vertices_image[ids, :2], axis=1).mean())
        mesh[residual] = float(np.linalg.norm(b.vertices_image[:, :2] - vi, axis=1).mean())
    point, normal, default = move.values()
    assert normal < 0.4 * point and default < 0.7 * point, move
    assert list(mesh.values())[1] < 0.6 * list(mesh.values())[0], mesh


def test_fit_normals_follow_the_matched_outline(corpus, monkeypatch):
    # OUTLINE_NORMAL "fit": when the correspondences change, the normals become those of the polyline of
    # the projected matched jaw vertices; "landmarks" (the default) keeps the landmark polyline's
    _, x = _truth(corpus, "id03", 12.0)
    x = _slide(x, 0.3)
    d = corpus.landmarks
    rows = landmark_rows(d)
    m = corpus.expression_models()["neutral"]
    shape_c = m.mean[rows.xyz].reshape(-1, 3)
    seen = {}
    for normals in ("landmarks", "fit"):
        monkeypatch.setattr(contour, "OUTLINE_NORMAL", normals)
        ph = Photo(x, check_weights(None), rows, "silhouette", True)
        ph.camera = estimate_camera(x, shape_c[ph.sel], ph.w, refine=False)
        np.testing.assert_array_equal(ph.metric, jaw_metric(x, "silhouette"))
        assert ph.rematch(shape_c)
        proj = ph.project(shape_c)
        seen[normals] = ph.metric
        want = x if normals == "landmarks" else np.concatenate([proj[ph.sel[:N_JAW]], x[N_JAW:]])
        np.testing.assert_allclose(ph.metric, jaw_metric(want, "silhouette"))
    assert not np.allclose(seen["landmarks"], seen["fit"])
    assert contour.parse_jaw_residual("normal*4@0.1+fit") == ("normal", 4.0, 0.1, "fit")
    assert contour.parse_jaw_residual("point") == ("point", 1.0, None, None)
    with pytest.raises(UnknownNameError):
        contour.parse_jaw_residual("normal+mesh")
