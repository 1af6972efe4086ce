"""Cameras, single-image fit, joint fits (per-expression and tensor) on a toy head model."""

import numpy as np
import pytest
from scipy.optimize import approx_fprime, minimize

from facegeo.camera import WeakPerspective
from facegeo.errors import InputError, ShapeError, UnknownNameError
from facegeo.fit import (affine_to_weak_perspective, estimate_affine, estimate_camera, fit_joint, fit_joint_tensor,
                         fit_single, refine_camera)
from facegeo.fit.joint import joint_energy, solve_identity
from facegeo.fit._solver import check_weights, landmark_rows, normal_equations, prior_scale
from facegeo.fit.contour import match_jaw
from facegeo.landmarks import MOUTH2_WEIGHTS, UNIFORM_WEIGHTS, LandmarkDefinition, landmark_weights
from facegeo.models import PCAModel, build_expression_models, build_tensor

NU, NV = 41, 29
U = np.radians(np.linspace(-100, 100, NU))
V = np.radians(np.linspace(-65, 65, NV))


def _grid_index(iu, iv):
    return iv * NU + iu


def _toy_mean():
    uu, vv = np.meshgrid(U, V)
    return np.stack([75 * np.sin(uu) * np.cos(vv), 100 * np.sin(vv), 90 * np.cos(uu) * np.cos(vv)], -1).reshape(-1, 3)


def _toy_definition():
    rng = np.random.default_rng(3)
    front = [_grid_index(iu, iv) for iu in range(12, 29) for iv in range(9, 26)]
    inner = rng.choice(front, size=51, replace=False)
    contour = []
    for j in range(17):
        if j == 8:
            contour.append([_grid_index(20, iv) for iv in (4, 3, 2, 1, 0)])
            continue
        side = -1 if j < 8 else 1
        k = j if j < 8 else 16 - j                    # 0 = top of the jaw line, 7 = next to the chin
        iv = 13 - k                                    # rows below the middle
        iu0 = 20 + side * (12 - k)                     # front-most candidate
        cols = range(iu0, 0 if side < 0 else NU - 1, side)
        contour.append([_grid_index(iu, iv) for iu in cols])
    return LandmarkDefinition(inner, tuple(contour))


def _toy_model(k=10, seed=0):
    mean = _toy_mean()
    rng = np.random.default_rng(seed)
    x, y, z = (mean / np.array([75, 100, 90])).T
    # quadratic and cubic fields only: affine fields would mimic a change of camera
    mono = np.stack([x * y, y * z, x * z, x * x, y * y, z * z, x * y * z, x ** 3, y ** 3, x * x * y], 1)
    fields = [np.stack([mono @ rng.normal(size=mono.shape[1]) for _ in range(3)], 1).ravel() for _ in range(k)]
    q, _ = np.linalg.qr(np.stack(fields, 1))
    return PCAModel(mean.ravel(), q, np.linspace(12, 2, k), "toy")


DEF = _toy_definition()
MODEL = _toy_model()


def lam(mm2, models, weights=MOUTH2_WEIGHTS):
    """The fits' dimensionless prior for a solver weight of ``mm2`` (mm^2) with these models
    (PCAModel, dict of them, or a tensor) and weights (issue 13: prior = mm^2 / prior_scale)."""
    means = [m.mean for m in models.values()] if isinstance(models, dict) else [models.mean]
    return mm2 / prior_scale(means, landmark_rows(DEF), check_weights(weights))


def _landmarks(vertices, camera, definition=DEF):
    """Ground-truth landmarks: inner vertices projected; jaw = the outward-most candidate (silhouette)."""
    rows = landmark_rows(definition)
    p = camera.project(vertices)[:, :2]
    x = p[definition.frontal_vertices()]
    for _ in range(5):                       # the outward normals depend on the jaw points: iterate to a fixed point
        x[:17] = p[rows.cand[match_jaw(p[rows.cand], x, rows, "outward")]]
    return x


def _angles(cam):
    return np.degrees([cam.yaw, cam.pitch, cam.roll])


# ----------------------------------------------------------------------------- cameras

def test_camera_recovered_from_exact_projections():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(68, 3)) * 40
    for true in (WeakPerspective(2.5, 0.4, -0.2, 0.1, 250, 260), WeakPerspective(0.7, -0.9, 0.5, -2.0, -30, 400)):
        x = true.project(X)[:, :2]
        np.testing.assert_allclose(estimate_affine(x, X), true.matrix[:2], atol=1e-9)
        for cam in (estimate_camera(x, X, refine=False), estimate_camera(x, X)):
            np.testing.assert_allclose(_angles(cam), _angles(true), atol=1e-6)
            assert cam.scale == pytest.approx(true.scale, rel=1e-9)
            assert (cam.tx, cam.ty) == pytest.approx((true.tx, true.ty), abs=1e-6)
        assert affine_to_weak_perspective(true.matrix[:2]).scale == pytest.approx(true.scale)


def test_camera_robust_to_noise_and_lm_improves_geometric_error():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(68, 3)) * 40
    true = WeakPerspective(2.0, np.radians(25), np.radians(-10), np.radians(5), 256, 256)
    errs = []
    for trial in range(10):
        x = true.project(X)[:, :2] + rng.normal(size=(68, 2)) * 2.0
        closed = estimate_camera(x, X, refine=False)
        lm = refine_camera(x, X, closed)
        res = [np.sum((c.project(X)[:, :2] - x) ** 2) for c in (closed, lm)]
        assert res[1] <= res[0] + 1e-9                      # LM minimises the restricted geometric error
        errs.append(np.abs(_angles(lm) - _angles(true)).max())
        assert lm.scale == pytest.approx(true.scale, rel=0.02)
    assert max(errs) < 1.5 and np.median(errs) < 0.8


def test_camera_input_errors():
    with pytest.raises(ShapeError):
        estimate_affine(np.zeros((5, 2)), np.zeros((6, 3)))
    with pytest.raises(InputError):
        estimate_affine(np.zeros((3, 2)), np.zeros((3, 3)))


# ----------------------------------------------------------------------------- single fit

@pytest.mark.parametrize("yaw", [0.0, 25.0, -30.0])
def test_single_fit_recovers_pose_and_shape_from_exact_landmarks(yaw):
    rng = np.random.default_rng(int(yaw) + 100)
    c = rng.standard_normal(MODEL.n_components)
    v = MODEL.shape(c)
    cam = WeakPerspective(2.2, np.radians(yaw), np.radians(-7), np.radians(4), 250, 262)
    x = _landmarks(v, cam)
    r = fit_single(x, MODEL, DEF, prior=lam(1e-8, MODEL), contour="closest")
    assert r.converged
    assert np.abs(_angles(r.camera) - _angles(cam)).max() < 0.5
    assert np.abs(_angles(r.camera) - _angles(cam)).max() < 1e-3             # exact data: essentially exact
    assert np.sqrt(np.mean(np.sum((r.vertices - v) ** 2, 1))) < 0.05         # mm
    np.testing.assert_allclose(r.coefficients, c, atol=1e-2)
    assert r.rms < 1e-3 and r.residuals.shape == (68,)
    np.testing.assert_allclose(r.vertices_image, r.camera.project(r.vertices))
    np.testing.assert_array_equal(r.landmark_vertices[17:], DEF.inner)


@pytest.mark.parametrize("yaw", [0.0, 30.0, -30.0])
@pytest.mark.parametrize("contour", ["hull", "outward"])
def test_single_fit_silhouette_modes(contour, yaw):
    # ground truth jaw points are the outward-most candidates; "hull" picks hull vertices, which
    # need not be the same ones, so it is only close
    rng = np.random.default_rng(7)
    c = rng.standard_normal(MODEL.n_components)
    v = MODEL.shape(c)
    cam = WeakPerspective(2.0, np.radians(yaw), np.radians(5), 0.0, 256, 256)
    x = _landmarks(v, cam)
    r = fit_single(x, MODEL, DEF, prior=lam(1e-3, MODEL), contour=contour)
    tol_deg, tol_mm = (0.05, 0.05) if contour == "outward" else (1.0, 1.5)
    assert np.abs(_angles(r.camera) - _angles(cam)).max() < tol_deg
    assert np.sqrt(np.mean(np.sum((r.vertices - v) ** 2, 1))) < tol_mm


def test_single_fit_noise_and_prior():
    rng = np.random.default_rng(11)
    c = rng.standard_normal(MODEL.n_components)
    v = MODEL.shape(c)
    cam = WeakPerspective(2.0, np.radians(15), 0.0, 0.0, 256, 256)
    x = _landmarks(v, cam) + rng.normal(size=(68, 2)) * 1.5
    loose = fit_single(x, MODEL, DEF, prior=lam(1e-6, MODEL), contour="closest")
    tight = fit_single(x, MODEL, DEF, prior=lam(10.0, MODEL), contour="closest")
    assert np.linalg.norm(tight.coefficients) < np.linalg.norm(loose.coefficients)
    assert tight.rms > loose.rms
    assert np.abs(_angles(loose.camera) - _angles(cam)).max() < 2.0


def test_closed_form_coefficients_minimise_the_energy():
    rng = np.random.default_rng(5)
    cam = WeakPerspective(2.0, 0.3, -0.1, 0.05, 240, 250)
    lv = DEF.frontal_vertices()
    x = cam.project(MODEL.shape(rng.standard_normal(10)))[lv, :2] + rng.normal(size=(68, 2))
    w = landmark_weights()
    xyz = (3 * lv[:, None] + np.arange(3)).ravel()
    mean_sel = MODEL.mean[xyz].reshape(-1, 3)
    jac_sel = (MODEL.basis[xyz] * MODEL.stddev).reshape(68, 3, -1)
    prior = 0.7
    h, g = normal_equations(cam, x, w, mean_sel, jac_sel)
    c = np.linalg.solve(h + prior * np.eye(10), g)

    def energy(cc):
        pts = mean_sel + jac_sel @ cc
        r = (cam.project(pts)[:, :2] - x) / cam.scale
        return 0.5 * np.sum(w * np.sum(r ** 2, 1)) + 0.5 * prior * cc @ cc

    num = minimize(energy, np.zeros(10), method="BFGS", options={"gtol": 1e-10}).x
    np.testing.assert_allclose(c, num, atol=1e-5)
    assert np.abs(approx_fprime(c, energy, 1e-7)).max() < 1e-5 * np.abs(approx_fprime(np.zeros(10), energy, 1e-7)).max()


def test_model_selection_picks_the_generating_model():
    other = PCAModel(MODEL.mean + np.tile([0, 0, 6.0], MODEL.n_vertices) * np.repeat(np.linspace(-1, 1, MODEL.n_vertices), 3),
                     MODEL.basis, MODEL.stddev, "other")
    cam = WeakPerspective(2.0, 0.2, 0.0, 0.0, 256, 256)
    v = other.shape(np.random.default_rng(2).standard_normal(10) * 0.5)
    r = fit_single(_landmarks(v, cam), {"toy": MODEL, "other": other}, DEF,
                   prior=lam(1e-6, {"toy": MODEL, "other": other}), contour="closest")
    assert r.model_name == "other" and set(r.model_errors) == {"toy", "other"}
    assert r.model_errors["other"] < 1e-3 < r.model_errors["toy"]


def test_single_fit_input_errors():
    x = np.zeros((68, 2))
    with pytest.raises(ShapeError):
        fit_single(np.zeros((67, 2)), MODEL, DEF)
    with pytest.raises(UnknownNameError):
        fit_single(x + np.arange(68)[:, None], MODEL, DEF, contour="nope")
    with pytest.raises(InputError):
        fit_single(x, {}, DEF)
    with pytest.raises(InputError):
        fit_single(x, MODEL, "not a definition")


# ----------------------------------------------------------------------------- joint fits

def _toy_stack(n_id=8, seed=4):
    """(I, 3, n, 3): identities under neutral / 'open' / 'smile' with identity-dependent strength."""
    rng = np.random.default_rng(seed)
    ids = np.stack([MODEL.shape(rng.standard_normal(10)) for _ in range(n_id)])
    mean = MODEL.mean.reshape(-1, 3)
    low = np.clip(-mean[:, 1] / 100, 0, None)[:, None]
    side = (mean[:, 0] / 75)[:, None]
    open_ = np.array([0, -12.0, 2.0]) * low
    smile = np.array([6.0, 4.0, -1.0]) * side * low
    strength = rng.uniform(0.6, 1.4, size=(n_id, 1, 1))
    return np.stack([ids, ids + strength * open_, ids + strength ** 2 * smile], axis=1)


STACK = _toy_stack()
EXPR = build_expression_models(STACK, ["neutral", "open", "smile"])


def test_joint_equations_match_brute_force_minimisation():
    rng = np.random.default_rng(8)
    cams = [WeakPerspective(2.0, 0.3, 0.0, 0.0, 250, 250), WeakPerspective(1.8, -0.2, 0.1, 0.0, 260, 240)]
    lvs = [DEF.frontal_vertices()] * 2
    models = [EXPR["neutral"], EXPR["open"]]
    xs = [cams[i].project(STACK[2, i])[lvs[i], :2] + rng.normal(size=(68, 2)) for i in range(2)]
    prior = 0.5
    g = solve_identity(xs, cams, models, lvs, None, prior)
    f = lambda gg: joint_energy(gg, xs, cams, models, lvs, None, prior)
    num = minimize(f, np.zeros(8), method="BFGS", options={"gtol": 1e-10}).x
    assert f(g) <= f(num) + 1e-9
    grad = approx_fprime(g, f, 1e-6)
    assert np.abs(grad).max() < 1e-6 * np.abs(approx_fprime(np.zeros(8), f, 1e-6)).max()
    # the shapes agree (gamma has one invisible direction: the training shapes are mean-centred)
    np.testing.assert_allclose(models[0].training.T @ g, models[0].training.T @ num, atol=1e-3)


@pytest.mark.parametrize("method", ["lm", "alternate"])
def test_joint_fit_recovers_identity_expression_pair_and_displacement(method):
    rng = np.random.default_rng(9)
    w = rng.dirichlet(np.ones(8))                      # a new identity inside the span of the subjects
    vt = np.einsum("i,ind->nd", w, STACK[:, 1])
    vr = np.einsum("i,ind->nd", w, STACK[:, 2])
    ct = WeakPerspective(2.0, np.radians(20), 0.05, 0.0, 250, 256)
    cr = WeakPerspective(2.3, np.radians(-15), -0.05, 0.02, 262, 250)
    xt, xr = _landmarks(vt, ct), _landmarks(vr, cr)
    pairs = "all" if method == "lm" else ("open", "smile")
    r = fit_joint(xt, xr, EXPR, DEF, prior=lam(1e-8, EXPR, UNIFORM_WEIGHTS), contour="closest", method=method, pairs=pairs,
                  max_iterations=30 if method == "lm" else 300)
    assert r.pair == ("open", "smile")
    if method == "lm":
        assert len(r.pair_errors) == 9 and min(r.pair_errors, key=r.pair_errors.get) == "open|smile"
        tol_deg, tol_mm = 1e-3, 0.05
    else:                                              # the thesis alternation converges slowly
        tol_deg, tol_mm = 0.5, 1.0
    for res, cam in ((r.target, ct), (r.reference, cr)):
        assert np.abs(_angles(res.camera) - _angles(cam)).max() < tol_deg
    disp = (r.target.vertices - r.reference.vertices) - (vt - vr)
    assert np.sqrt(np.mean(np.sum(disp ** 2, 1))) < tol_mm
    assert np.sqrt(np.mean(np.sum((r.target.vertices - vt) ** 2, 1))) < tol_mm


def test_joint_tensor_fit_recovers_mixed_expressions():
    t = build_tensor(STACK, expressions=["neutral", "open", "smile"])
    rng = np.random.default_rng(10)
    g = t.identity_factors.T @ rng.dirichlet(np.ones(8))
    bt = 0.6 * t.expression_factors[1] + 0.4 * t.expression_factors[2]         # a mixture
    br = t.expression_factors[0]
    vt, vr = t.shape(g, bt), t.shape(g, br)
    ct = WeakPerspective(2.0, np.radians(-20), 0.0, 0.0, 250, 256)
    cr = WeakPerspective(2.1, np.radians(10), 0.05, 0.0, 262, 250)
    r = fit_joint_tensor(_landmarks(vt, ct), _landmarks(vr, cr), t, DEF, prior_identity=lam(1e-8, t),
                         prior_expression=lam(1e-8, t), contour="closest")
    assert r.converged
    for res, cam, v in ((r.target, ct, vt), (r.reference, cr, vr)):
        assert np.abs(_angles(res.camera) - _angles(cam)).max() < 0.05
        assert np.sqrt(np.mean(np.sum((res.vertices - v) ** 2, 1))) < 0.1
    disp = (r.target.vertices - r.reference.vertices) - (vt - vr)
    assert np.sqrt(np.mean(np.sum(disp ** 2, 1))) < 0.1


def test_joint_input_errors():
    x = _landmarks(STACK[0, 0], WeakPerspective(2.0, 0.0, 0.0, 0.0, 256, 256))
    with pytest.raises(InputError, match="training"):
        fit_joint(x, x, {"a": MODEL}, DEF)
    with pytest.raises(UnknownNameError):
        fit_joint(x, x, EXPR, DEF, pairs=("open", "nope"))
    with pytest.raises(InputError):
        fit_joint_tensor(x, x, MODEL, DEF)


# ----------------------------------------------------------------------------- command line

def _grid_faces():
    f = []
    for iv in range(NV - 1):
        for iu in range(NU - 1):
            a, b, c, d = _grid_index(iu, iv), _grid_index(iu + 1, iv), _grid_index(iu + 1, iv + 1), _grid_index(iu, iv + 1)
            f += [[a, b, c], [a, c, d]]
    return np.array(f)


def test_cli_single_and_joint(tmp_path):
    import json

    from facegeo.cli import main
    from facegeo.landmarks import write_landmarks
    from facegeo.mesh import read_mesh
    from facegeo.models import save_model
    from facegeo.viz import save_png

    model = save_model(tmp_path / "toy.npz", EXPR, faces=_grid_faces(), landmarks=DEF)
    ct = WeakPerspective(2.0, np.radians(20), 0.0, 0.0, 256, 256)
    cr = WeakPerspective(2.0, np.radians(-10), 0.0, 0.0, 256, 256)
    for name, v, cam in (("t", STACK[1, 1], ct), ("r", STACK[1, 2], cr)):
        save_png(tmp_path / f"{name}.png", np.full((512, 512, 3), 90, np.uint8))
        write_landmarks(tmp_path / f"{name}.pts", _landmarks(v, cam))
    out = tmp_path / "single"
    # exact landmarks of a toy model: a weak prior (the library default is tuned for the corpus models)
    assert main(["fit", str(tmp_path / "t.png"), "--landmarks", str(tmp_path / "t.pts"), "--model", str(model),
                 "-o", str(out), "--prior", str(lam(0.5, EXPR))]) == 0
    data = json.loads((out / "fit.json").read_text())
    assert data["model"] == "open" and len(data["residuals_px"]) == 68 and data["rms_px"] < 0.5
    assert abs(data["camera"]["yaw_deg"] - 20) < 0.5
    assert set(data["model_errors_px"]) == {"neutral", "open", "smile"}
    # issue 13: the shape's Mahalanobis norm and the implausible-fit flag
    assert data["mahalanobis_sd"] == pytest.approx(np.linalg.norm(data["coefficients"]))
    assert data["mahalanobis_limit_sd"] > 0 and data["implausible"] is False
    assert read_mesh(out / "fit_model.ply").vertices.shape == (NU * NV, 3)
    assert (out / "overlay.png").stat().st_size > 0 and (out / "fit_image.ply").is_file()
    out = tmp_path / "joint"
    assert main(["fit", str(tmp_path / "t.png"), str(tmp_path / "r.png"), "--joint", "--landmarks",
                 str(tmp_path / "t.pts"), "--reference-landmarks", str(tmp_path / "r.pts"), "--model", str(model),
                 "-o", str(out), "--fit", "joint"]) == 0
    data = json.loads((out / "fit.json").read_text())
    assert data["fit"] == "joint" and data["pair"] == ["open", "smile"] and len(data["identity"]) == 8
    assert all((out / f).is_file() for f in ("target_model.ply", "reference_image.ply", "reference_overlay.png"))
    assert main(["fit", str(tmp_path / "t.png"), "--joint", "--landmarks", str(tmp_path / "t.pts"),
                 "--model", str(model), "-o", str(out)]) == 2            # no reference photo: clear error
    assert main(["fit", str(tmp_path / "t.png"), "--landmarks", str(tmp_path / "t.pts"), "--model",
                 str(tmp_path / "missing.npz"), "-o", str(out)]) == 2


def test_cli_with_a_tensor_model(tmp_path):
    import json

    from facegeo.cli import main
    from facegeo.landmarks import write_landmarks
    from facegeo.models import save_model
    from facegeo.viz import save_png

    t = build_tensor(STACK, expressions=["neutral", "open", "smile"])
    model = save_model(tmp_path / "tensor.npz", t, faces=_grid_faces(), landmarks=DEF)
    for name, v, yaw in (("t", STACK[2, 1], 15), ("r", STACK[2, 0], -15)):
        save_png(tmp_path / f"{name}.png", np.full((512, 512, 3), 90, np.uint8))
        write_landmarks(tmp_path / f"{name}.pts", _landmarks(v, WeakPerspective(2.0, np.radians(yaw), 0.0, 0.0, 256, 256)))
    out = tmp_path / "o"
    assert main(["fit", str(tmp_path / "t.png"), "--landmarks", str(tmp_path / "t.pts"), "--model", str(model),
                 "-o", str(out)]) == 0
    data = json.loads((out / "fit.json").read_text())
    assert len(data["coefficients"]) == 3 and abs(data["camera"]["yaw_deg"] - 15) < 1.0
    assert main(["fit", str(tmp_path / "t.png"), str(tmp_path / "r.png"), "--joint", "--landmarks",
                 str(tmp_path / "t.pts"), "--reference-landmarks", str(tmp_path / "r.pts"), "--model", str(model),
                 "-o", str(out)]) == 0
    data = json.loads((out / "fit.json").read_text())
    assert len(data["identity"]) == 8 and data["rms_px"] < 1.0
