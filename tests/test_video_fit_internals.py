"""The video fit's fast paths (issue 15 benchmark) against their plain definitions."""

import warnings

import numpy as np
import pytest

from facegeo.corpus import corpus_models
from facegeo.errors import InputError
from facegeo.fit import video as vf
from facegeo.fit._solver import check_weights, landmark_rows, prior_scale
from facegeo.fit.cameras import affine_to_weak_perspective, camera_from_params, camera_params, estimate_affine
from facegeo.fit.defaults import TUNED, resolve
from facegeo.landmarks.definition import N_JAW
from facegeo.testing.video_scenes import make_video_scene, noisy_track

FRAMES = 24


@pytest.fixture(scope="module", params=["tensor", "mixture"])
def state(request):
    """A mid-fit state: the prior's identity moved, random expressions, start cameras, matched jaw."""
    kind = request.param
    models, _, definition = corpus_models()
    scene = make_video_scene(1001, frames=FRAMES, trajectory="mixed", size=128)
    x = noisy_track(scene, sigma=1.0, outlier_rate=0.05)
    rows = landmark_rows(definition)
    if kind == "tensor":
        m = vf._tensor_parts(vf.tensor_of_models(models), rows)
    else:
        m = vf._mixture_parts(models, ["neutral"] + [n for n in models if n != "neutral"], rows)
    lam = resolve(f"video_{kind}", "corpus", smooth=None, smooth2=None, prior_identity=None,
                  prior_expression=None, weights=TUNED)
    w = check_weights(lam["weights"])
    frames = vf._Frames(x, np.ones(FRAMES, bool), w, rows, "closest")
    rng = np.random.default_rng(0)
    gamma = m.gamma0 + rng.normal(0.0, 0.05, m.gamma0.shape)
    b = np.tile(m.b0, (FRAMES, 1)) + rng.normal(0.0, 0.1, (FRAMES, m.n_expression))
    base, mm = m.deform(gamma)
    vf._initial_cameras(frames, base + mm @ m.b0)
    vf._contour_step(frames, m, gamma, b)
    return m, frames, gamma, b, lam, prior_scale(m.means, rows, w)


def test_projections_and_energy_match_the_points(state, monkeypatch):
    m, frames, gamma, b, lam, scale = state
    pts = vf._landmark_points(m, frames, gamma, b)                           # (F, 68, 3)
    np.testing.assert_allclose(pts, vf._rows_at(m, gamma, b, frames.sel), atol=1e-9)     # gathered rows
    proj = frames.project(pts)                                               # (F, 68, 2)
    for union_rows in (vf._UNION_ROWS, 0, 10 ** 6):                          # the jaw gathered / through the union
        monkeypatch.setattr(vf, "_UNION_ROWS", union_rows)
        np.testing.assert_allclose(vf._projected(m, frames, gamma, b).transpose(0, 2, 1), proj, atol=1e-9)
        np.testing.assert_allclose(vf._projected(m, frames, gamma, b, "jaw").transpose(0, 2, 1),
                                   proj[:, :N_JAW], atol=1e-9)
        at = np.array([1, 5, 6])
        np.testing.assert_allclose(vf._projected(m, frames, gamma, b, "jaw", at=at).transpose(0, 2, 1),
                                   proj[at, :N_JAW], atol=1e-9)
    monkeypatch.undo()
    energy = vf._Energy(m, frames, lam, scale)
    data = float(np.sum(frames.data(pts)))
    assert energy(gamma, b)["data"] == pytest.approx(data, rel=1e-12)
    r = vf._weighted_residuals(m, frames, gamma, b)
    assert energy(gamma, b, r)["total"] == pytest.approx(energy(gamma, b)["total"], rel=1e-12)


def test_linearisation_matches_the_explicit_jacobians(state):
    m, frames, gamma, b, lam, scale = state
    maps = vf._identity_maps(m, frames.rows)
    h, g, cross, blocks, g_b, j, ident = vf._linearise(m, frames, gamma, b, maps, with_cameras=True,
                                                       keep=True, chunk=7)
    wmat = ident.wmat
    np.testing.assert_array_equal(ident.jaw, frames.sel[:, :N_JAW])
    sw = frames.sw[None, :] / frames.sref[:, None]                              # (F, 68)
    a = np.einsum("tia,tkaj->tikj", wmat, maps[0][frames.sel]) * sw[:, None, :, None]    # the plain A (F, 2, 68, I)
    a = a.reshape(FRAMES, -1, a.shape[3])
    r = vf._weighted_residuals(m, frames, gamma, b)
    flat = a.reshape(-1, a.shape[2])
    np.testing.assert_allclose(h, flat.T @ flat, rtol=1e-10, atol=1e-10 * np.abs(h).max())
    np.testing.assert_allclose(g, flat.T @ r.ravel(), rtol=1e-9, atol=1e-10 * np.abs(g).max())
    # the identity-by-frame block is formed in float32 (it only shapes the step; h, g and the
    # per-frame blocks, which fix where the fit stops, are float64)
    np.testing.assert_allclose(cross, a.transpose(0, 2, 1) @ j, atol=2e-6 * np.abs(cross).max())
    np.testing.assert_allclose(blocks, j.transpose(0, 2, 1) @ j, atol=1e-10 * np.abs(blocks).max())
    np.testing.assert_allclose(g_b, np.einsum("fnk,fn->fk", j, r), atol=1e-10 * np.abs(g_b).max())
    # the identity Jacobian against a finite difference of the weighted residuals
    step = 1e-6
    d = np.zeros_like(gamma)
    d[3] = step
    num = (vf._weighted_residuals(m, frames, gamma + d, b) - vf._weighted_residuals(m, frames, gamma - d, b)) / (2 * step)
    np.testing.assert_allclose(a[:, :, 3], num, atol=1e-6 * np.abs(num).max())
    # ... and the expression columns of J
    db = np.zeros_like(b)
    db[:, 2] = step
    num = (vf._weighted_residuals(m, frames, gamma, b + db) - vf._weighted_residuals(m, frames, gamma, b - db)) / (2 * step)
    np.testing.assert_allclose(j[:, :, 6 + 2], num, atol=1e-6 * np.abs(num).max())


def test_start_and_output_cameras_match_the_per_frame_functions(state):
    m, frames, gamma, b, lam, scale = state
    base, mm = m.deform(m.gamma0)
    shape = base + mm @ m.b0
    vf._initial_cameras(frames, shape)
    inner = frames.rows.frontal[N_JAW:]
    for t in (0, 11, FRAMES - 1):
        cam = affine_to_weak_perspective(estimate_affine(frames.x[t, N_JAW:], shape[inner], frames.w[N_JAW:]))
        np.testing.assert_allclose(frames.params[t], camera_params(cam), atol=1e-9)
        assert frames.sref[t] == pytest.approx(cam.scale)
    p = np.random.default_rng(2).normal(0.0, 2.0, (40, 6))               # angles beyond the canonical range
    for fast, plain in zip(vf._cameras_of(p), (camera_from_params(q) for q in p)):
        for k in ("scale", "yaw", "pitch", "roll", "tx", "ty"):
            assert getattr(fast, k) == pytest.approx(getattr(plain, k), abs=1e-12)


def test_rematching_follows_match_jaw(state):
    from facegeo.fit.contour import match_jaw

    m, frames, gamma, b, lam, scale = state
    fresh = vf._Frames(frames.x, frames.found, frames.w, frames.rows, "closest")
    fresh.params, fresh.sref = frames.params.copy(), frames.sref.copy()
    start = fresh.sel.copy()
    vf._contour_step(fresh, m, gamma, b)
    proj = fresh.project(vf._all_candidates(m, fresh, gamma, b))            # (F, q, 2) every candidate
    for t in range(FRAMES):
        ref = match_jaw(proj[t], fresh.x[t], fresh.rows, "closest", previous=start[t, :N_JAW])
        np.testing.assert_array_equal(fresh.sel[t, :N_JAW], ref)
    assert (fresh.sel != start).any()


def test_rematching_skips_only_still_frames(state):
    m, frames, gamma, b, lam, scale = state
    vf._contour_step(frames, m, gamma, b)
    sel = frames.sel.copy()
    # the exhaustive rule (every frame) from a fresh state gives the same correspondences when nothing moved
    fresh = vf._Frames(frames.x, frames.found, frames.w, frames.rows, "closest")
    fresh.params, fresh.sref, fresh.sel = frames.params.copy(), frames.sref.copy(), sel.copy()
    vf._contour_step(fresh, m, gamma, b)
    np.testing.assert_array_equal(fresh.sel, sel)
    # a moved frame is re-matched: shift one frame's camera by 30 px, its jaw moves to other rows only there
    moved = frames.params.copy()
    moved[5, 4] += 30.0
    frames.params = moved
    vf._contour_step(frames, m, gamma, b)
    changed = np.flatnonzero((frames.sel != sel).any(axis=1))
    assert 5 in changed and set(changed) <= {5}


def test_chord_step_lowers_the_energy_after_a_joint_step(state):
    m, frames, gamma, b, lam, scale = state
    energy = vf._Energy(m, frames, lam, scale)
    maps = vf._identity_maps(m, frames.rows)
    start = energy(gamma, b)["total"]
    g1, b1, moved, e1, _, _, chord = vf._joint_step(m, frames, gamma, b, lam, scale, energy, start, 1e-3, maps)
    assert moved is not None and chord is not None and e1["total"] < start
    vf._contour_step(frames, m, g1, b1)
    r = vf._weighted_residuals(m, frames, g1, b1)
    current = energy(g1, b1, r)["total"]
    out = vf._chord_step(m, frames, chord, g1, b1, lam, scale, energy, current, r)
    assert out is not None
    assert out[2]["total"] < current
    params = frames.params.copy()
    assert vf._chord_step(m, frames, chord, *out[:2], lam, scale, energy, -1.0,
                          vf._weighted_residuals(m, frames, *out[:2])) is None     # refused: nothing moves
    np.testing.assert_array_equal(frames.params, params)


@pytest.fixture(scope="module")
def clip():
    """A 40-frame noisy track with an outlier or two (the corpus), for the coarse start."""
    models, _, definition = corpus_models()
    scene = make_video_scene(1002, frames=40, trajectory="mixed", size=128)
    return models, definition, noisy_track(scene, sigma=1.0, outlier_rate=0.02)


@pytest.mark.parametrize("kind", ["tensor", "mixture"])
def test_coarse_start_interpolates_the_fit_of_every_kth_frame(clip, kind, monkeypatch):
    models, definition, x = clip
    monkeypatch.setattr(vf, "COARSE_FRAMES", 10)               # 40 frames -> every 4th, and the last
    lam = resolve(f"video_{kind}", "corpus", smooth=None, smooth2=None, prior_identity=None,
                  prior_expression=None, weights=TUNED)
    gamma, b, params = vf._coarse_start(x, np.arange(len(x)), models, definition, kind=kind, lam=lam,
                                        family="corpus", contour="closest", neutral="neutral", identity=None)
    sub = np.r_[np.arange(0, 40, 4), 39]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref = vf.fit_video(x[sub], models, definition, kind=kind, tol=vf.COARSE_TOL, coarse=False)
    np.testing.assert_allclose(gamma, ref.identity, atol=1e-12)
    ex = ref.expressions if kind == "tensor" else ref.expressions[:, 1:]
    np.testing.assert_allclose(b[sub], ex, atol=1e-12)
    np.testing.assert_allclose(b[2], 0.5 * (ex[0] + ex[1]), atol=1e-12)        # linear between
    for i, t in enumerate(sub):
        cam = camera_from_params(params[t])
        assert cam.scale == pytest.approx(ref.cameras[i].scale, rel=1e-12)
        assert cam.yaw == pytest.approx(ref.cameras[i].yaw, abs=1e-12)
        assert cam.tx == pytest.approx(ref.cameras[i].tx, abs=1e-9)


def test_coarse_frames_take_every_kth_frame_with_landmarks_and_the_last(monkeypatch):
    monkeypatch.setattr(vf, "COARSE_FRAMES", 100)
    np.testing.assert_array_equal(vf._coarse_frames(np.arange(1000)), np.r_[np.arange(0, 1000, 10), 999])
    idx = np.r_[np.arange(0, 500), np.arange(600, 1005)]                 # 905 frames: every 10th
    np.testing.assert_array_equal(vf._coarse_frames(idx), np.r_[idx[::10], 1004])
    np.testing.assert_array_equal(vf._coarse_frames(np.arange(3, 60)), np.arange(3, 60))   # under 100: all


def test_coarse_start_is_a_better_start_and_the_energies_stay_monotone(clip, monkeypatch):
    models, definition, x = clip
    cold = vf.fit_video(x, models, definition, kind="mixture", coarse=False)
    monkeypatch.setattr(vf, "COARSE_MIN_FRAMES", 30)
    monkeypatch.setattr(vf, "COARSE_FRAMES", 10)
    warm = vf.fit_video(x, models, definition, kind="mixture")
    assert vf.fit_video(x, models, definition, kind="mixture", coarse=False).energies == cold.energies
    total = np.array([e["total"] for e in warm.energies])
    assert np.all(np.diff(total) <= 1e-9 * total[:-1])
    assert warm.energies[0]["total"] < cold.energies[0]["total"]          # a better start than the prior
    assert warm.converged and warm.energies[-1]["total"] <= 1.01 * cold.energies[-1]["total"]


@pytest.mark.filterwarnings("ignore:fit_video. not converged")
def test_mesh_rule_stops_the_same_fit_early(clip):
    models, definition, x = clip
    strict = vf.fit_video(x, models, definition, kind="tensor", mesh_tol=0.0, max_iterations=12)
    assert strict.iterations > 2
    loose = vf.fit_video(x, models, definition, kind="tensor", mesh_tol=1e3)
    assert loose.converged and loose.iterations == 1
    for tol in (vf.MESH_TOL, 0.3):
        fit = vf.fit_video(x, models, definition, kind="tensor", mesh_tol=tol, max_iterations=12)
        assert fit.iterations <= strict.iterations
        assert fit.energies == strict.energies[:len(fit.energies)]          # the same steps, stopped sooner
    with pytest.raises(InputError, match="mesh_tol"):
        vf.fit_video(x, models, definition, kind="tensor", mesh_tol=-1.0)


def test_banded_halves_compose_the_banded_solve():
    from scipy.linalg import solve_triangular

    rng = np.random.default_rng(4)
    blocks = rng.standard_normal((9, 10, 4))
    ab = vf.expression_system(np.einsum("fki,fkj->fij", blocks, blocks), np.full(4, 0.3), 0.5, 0.7, np.ones(4))
    factor = vf._factor_banded(ab)
    dense_u = np.zeros((36, 36))
    u = factor.shape[0] - 1
    for j in range(36):
        for i in range(max(0, j - u), j + 1):
            dense_u[i, j] = factor[u + i - j, j]
    rhs = rng.standard_normal((36, 3))
    y = vf._banded_forward(factor, rhs)
    np.testing.assert_allclose(y, solve_triangular(dense_u, rhs, trans="T"), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(vf._banded_back(factor, y), vf._banded_solve(factor, rhs), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dense_u.T @ dense_u, vf.banded_to_sparse(ab).toarray(), atol=1e-10)


def test_camera_step_from_moments_reaches_each_frames_least_squares_camera(state):
    from scipy.optimize import least_squares

    m, frames, gamma, b, lam, scale = state
    pts = vf._landmark_points(m, frames, gamma, b)
    start = frames.params.copy()
    before = frames.data(pts)
    vf._camera_step(frames, pts)
    after = frames.data(pts)
    assert np.all(after <= before) and np.any(after < 0.99 * before)
    vf._camera_step(frames, pts, iterations=40)                 # to convergence
    for t in (0, 9, FRAMES - 1):
        def res(q, t=t):
            lin = vf._linear_parts(q[None])[0]
            r = pts[t] @ lin.T + q[4:6] - frames.x[t]
            return (r * (frames.sw / frames.sref[t])[:, None]).ravel()
        ref = least_squares(res, start[t], xtol=1e-14, ftol=1e-14, gtol=1e-14).x
        np.testing.assert_allclose(frames.params[t], ref, atol=1e-6)
    frames.params = start


def test_bound_terms_are_zero_inside_and_their_gradient_is_exact():
    rng = np.random.default_rng(5)
    inside = rng.dirichlet(np.ones(8), size=6)[:, 1:]          # non-neutral weights of convex mixtures
    value, grad, below, over = vf._bound_terms(inside, 3.0)
    assert value == 0.0 and not grad.any() and not below.any() and not over.any()
    b = rng.normal(0.2, 0.8, (6, 7))
    value, grad, below, over = vf._bound_terms(b, 3.0)
    assert value > 0 and below.any() and over.any()
    num = np.zeros_like(b)
    for i, j in np.ndindex(*b.shape):
        d = np.zeros_like(b)
        d[i, j] = 1e-6
        num[i, j] = (vf._bound_terms(b + d, 3.0)[0] - vf._bound_terms(b - d, 3.0)[0]) / 2e-6
    np.testing.assert_allclose(grad, num, atol=1e-6)
    h = vf._bound_hessian(below, over, 3.0)                     # exact where no weight sits at a kink
    num_h = np.stack([(vf._bound_terms(b + e, 3.0)[1] - vf._bound_terms(b - e, 3.0)[1])[:, None] / 2e-6
                      for e in (1e-6 * np.eye(7)[k][None].repeat(6, 0) for k in range(7))], axis=2)[:, 0]
    np.testing.assert_allclose(h, num_h, atol=1e-5)


def test_linear_derivatives_match_a_finite_difference():
    rng = np.random.default_rng(7)
    params = rng.normal(0.0, 1.0, (5, 6))
    d = vf._linear_derivatives(params)                                  # (5, 4, 2, 3)
    np.testing.assert_array_equal(d[:, 3], vf._linear_parts(params))
    step = 1e-6
    for i in range(4):
        dp = np.zeros(6)
        dp[i] = step
        num = (vf._linear_parts(params + dp) - vf._linear_parts(params - dp)) / (2 * step)
        np.testing.assert_allclose(d[:, i], num, atol=1e-8)


def test_mesh_move_is_the_rms_move_of_every_candidate_row(state):
    m, frames, gamma, b, lam, scale = state
    rows = np.arange(m.c.shape[0])
    rng = np.random.default_rng(8)
    for size in (0.1, 1e-4):
        g1, b1 = gamma + rng.normal(0.0, size, gamma.shape), b + rng.normal(0.0, size, b.shape)
        ref = np.sqrt(np.mean(np.sum((vf._rows_at(m, g1, b1, rows) - vf._rows_at(m, gamma, b, rows)) ** 2, axis=2)))
        assert ref > 0
        assert vf._mesh_move(m, gamma, b, g1, b1) == pytest.approx(ref, rel=1e-8)
    assert vf._mesh_move(m, gamma, b, gamma, b) == 0.0


def test_kept_projection_follows_the_rematching(state):
    m, frames, gamma, b, lam, scale = state
    sel, ref, stable = frames.sel.copy(), frames.jaw_ref, frames.jaw_stable
    b2 = b + 0.3                                                           # jaw points move to other rows
    kept = vf._projected(m, frames, gamma, b2)
    assert frames.last_projection(gamma, b2) is kept
    assert frames.last_projection(gamma, b) is None                        # another state: not kept
    vf._contour_step(frames, m, gamma, b2)
    assert np.any(frames.sel != sel)
    fresh = vf._projected(m, frames, gamma, b2, at=np.arange(FRAMES))     # computed, not looked up
    np.testing.assert_allclose(frames.last_projection(gamma, b2), fresh, rtol=0, atol=1e-9)
    frames.sel[:], frames.jaw_ref, frames.jaw_stable = sel, ref, stable


@pytest.mark.parametrize("with_identity", [True, False])
def test_joint_solver_matches_the_dense_damped_system(with_identity):
    import scipy.linalg as sla

    rng = np.random.default_rng(9)
    n_f, e, n_i, mu = 7, 3, 4, 0.3
    k = 6 + e
    rows = rng.standard_normal((n_f, 12, k))
    full = rows.transpose(0, 2, 1) @ rows                                 # per-frame blocks, cameras coupled to b
    prior, prec = rng.uniform(0.5, 1.0, e), rng.uniform(0.5, 2.0, e)
    ab0 = vf.expression_system(np.zeros((n_f, k, k)), np.concatenate([np.zeros(6), prior]), 0.4, 0.2,
                               np.concatenate([np.zeros(6), prec]))
    ab_b0 = vf.expression_system(np.zeros((n_f, e, e)), prior, 0.4, 0.2, prec)
    z = vf.banded_to_sparse(ab0).toarray() + sla.block_diag(*full)
    diag_z = np.maximum(np.diag(z).reshape(n_f, k), 1e-12)
    z += mu * np.diag(diag_z.ravel())
    grad, g_g = rng.standard_normal((n_f, k)), rng.standard_normal(n_i)
    c_full = h_gg = diag_g = None
    a, rhs = z, grad.ravel()
    if with_identity:
        c_full = rng.standard_normal((n_f, k, n_i))
        q = rng.standard_normal((n_i, n_i))
        h_gg = q @ q.T + 50 * np.eye(n_i)
        diag_g = np.diag(h_gg).copy()
        c = c_full.reshape(-1, n_i)
        a = np.block([[z, c], [c.T, h_gg + mu * np.diag(diag_g)]])
        rhs = np.concatenate([rhs, g_g])
    dense = -np.linalg.solve(a, rhs)
    dz, dg = vf._JointSolver(full, ab_b0, c_full, h_gg, diag_z, diag_g, mu).solve(grad, g_g if with_identity else None)
    np.testing.assert_allclose(dz.ravel(), dense[:n_f * k], rtol=1e-9, atol=1e-11)
    if with_identity:
        np.testing.assert_allclose(dg, dense[n_f * k:], rtol=1e-9, atol=1e-11)
    else:
        assert dg is None
