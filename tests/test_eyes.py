"""Eye centres by multiscale sparse dictionaries (facegeo.localize.eyes) on rendered faces."""

from __future__ import annotations

import numpy as np
import pytest

from facegeo.errors import InputError, ShapeError
from facegeo.localize import eyes
from facegeo.localize.eyes_synth import gaze_shift, pupil_vertices, render_eye_samples


@pytest.fixture(scope="module")
def tiny():
    """A tiny model trained on 16 rendered faces and 6 held-out faces of another generator seed."""
    train = render_eye_samples(2001, range(8), 2, backend="reference", gl=False)
    held = render_eye_samples(2002, range(3), 2, backend="reference", gl=False, landmark_noise=0.0)
    model = eyes.train_eye_model(((s.image, s.landmarks, s.centres) for s in train), spacing=(2.2, 1.0),
                                 atoms=4, augment=0, ksvd_iterations=2, ksvd_sparsity=2, sparsity=2)
    return model, held


def _start_centres(model, lm):
    return np.array([eyes.eye_frame(lm, e)[:, :2] @ model.start + eyes.eye_frame(lm, e)[:, 2] for e in range(2)])


def test_recovers_held_out_centres(tiny):
    model, held = tiny
    err, err0 = [], []
    for s in held:
        c, conf = eyes.locate_eye_centres(s.image, s.landmarks, model=model)
        assert c.shape == (2, 2) and conf.shape == (2,)
        assert np.all((conf >= 0) & (conf <= 1))
        err.append(eyes.d_eye(c, s.centres))
        err0.append(eyes.d_eye(_start_centres(model, s.landmarks), s.centres))
    err, err0 = np.array(err), np.array(err0)
    # gaze moves the pupil up to 3.5 mm off the eye's middle: the start guess (the mean centre in
    # the corner frame, what a method that ignores the image returns) misses it, the codes find it
    # (measured: mean 0.019 against 0.033)
    assert err.mean() < 0.03, err
    assert err.max() < 0.06, err
    assert err.mean() < 0.7 * err0.mean(), (err, err0)


def test_row_order_and_candidates(tiny):
    model, held = tiny
    s = held[0]
    c, _, cand = eyes.locate_eye_centres(s.image, s.landmarks, model=model, return_candidates=True)
    assert cand.shape == (2, len(model.spacing), 2)
    # row 0 is the right eye (iBUG 36-41), nearest to its own contour
    for e, idx in enumerate((range(36, 42), range(42, 48))):
        assert np.linalg.norm(c[e] - s.landmarks[list(idx)].mean(0)) < np.linalg.norm(
            c[1 - e] - s.landmarks[list(idx)].mean(0))


def test_save_load_round_trip(tiny, tmp_path):
    model, held = tiny
    path = model.save(tmp_path / "m.npz")
    back = eyes.load_eye_model(path)
    assert back.sparsity == model.sparsity and back.patch_shape == model.patch_shape
    for s in held[:2]:
        a = eyes.locate_eye_centres(s.image, s.landmarks, model=model)[0]
        b = eyes.locate_eye_centres(s.image, s.landmarks, model=back)[0]
        assert np.abs(a - b).max() < 0.5       # float16 atoms may flip a near tie by one position
    with pytest.raises(InputError):
        eyes.load_eye_model(tmp_path / "missing.npz")


def test_packaged_model(tiny):
    _, held = tiny
    model = eyes.default_eye_model()
    err = [eyes.d_eye(eyes.locate_eye_centres(s.image, s.landmarks, model=model)[0], s.centres) for s in held]
    assert np.mean(err) < 0.05, err


def test_eye_frame_is_mirrored():
    lm = np.zeros((68, 2))
    lm[36], lm[39], lm[42], lm[45] = (100, 200), (130, 200), (170, 200), (200, 200)
    for e, (outer, inner) in enumerate(((36, 39), (45, 42))):
        m = eyes.eye_frame(lm, e)
        q = eyes._to_frame(m, lm[[outer, inner]])
        assert np.allclose(q, [[-eyes.EYE_WIDTH / 2, 0], [eyes.EYE_WIDTH / 2, 0]])
        assert m[1, 1] > 0                 # normalised y points down the image for both eyes
    with pytest.raises(InputError):
        bad = lm.copy()
        bad[39] = bad[36]
        eyes.eye_frame(bad, 0)


def test_bad_input(tiny):
    model, held = tiny
    s = held[0]
    with pytest.raises(ShapeError):
        eyes.locate_eye_centres(s.image, s.landmarks[:51], model=model)
    with pytest.raises(InputError):
        eyes.locate_eye_centres(s.image, s.landmarks, model="model")
    with pytest.raises(ShapeError):
        eyes.locate_eye_centres(s.image.astype(np.float32), s.landmarks, model=model)


def test_ksvd_learns_the_generating_atoms():
    rng = np.random.default_rng(3)
    true = np.linalg.qr(rng.standard_normal((20, 6)))[0]
    codes = np.zeros((6, 300))
    for j in range(300):
        codes[rng.choice(6, 2, replace=False), j] = rng.normal(0, 1, 2)
    y = true @ codes
    from sklearn.linear_model import orthogonal_mp

    def rel_error(d):
        return np.linalg.norm(y - d @ orthogonal_mp(d, y, n_nonzero_coefs=2)) / np.linalg.norm(y)

    d0 = eyes.ksvd(y, 6, 2, 0, rng=np.random.default_rng(0))      # the initial atoms (samples)
    d = eyes.ksvd(y, 6, 2, 40, rng=np.random.default_rng(0))
    assert np.allclose(np.linalg.norm(d, axis=0), 1.0)
    assert rel_error(d) < 0.25 * rel_error(d0)
    match = np.abs(true.T @ d).max(axis=1)
    assert match.min() > 0.9, match


def test_gaze_shift_slides_the_pupil():
    from facegeo.synth import face_mesh, sample_identity

    v, _ = face_mesh(sample_identity(0, 1))
    g = gaze_shift(v, (2.5, -1.0))
    p = pupil_vertices()
    d = g[p] - v[p]
    # along the curved eye surface of a warped identity: most of the shift shows in x and y
    assert np.all((d[:, 0] > 0.6 * 2.5) & (d[:, 0] < 1.1 * 2.5)), d
    assert np.all((d[:, 1] < -0.6) & (d[:, 1] > -1.1)), d
    from facegeo.synth import layout as L
    skin = L.layout().kind != L.KIND_EYEBALL
    assert np.array_equal(g[skin], v[skin])


def test_d_eye():
    truth = np.array([[0.0, 0.0], [10.0, 0.0]])
    assert eyes.d_eye(truth + [[0.5, 0], [0, 0]], truth) == pytest.approx(0.05)
    assert eyes.d_eye(np.full((2, 2), np.nan), truth) == np.inf


def test_confidence_drops_on_covered_eyes(tiny):
    """Eyes painted over with their mean colour (a featureless occluder) lose their confidence."""
    model, held = tiny
    clean, covered = [], []
    for s in held:
        clean += list(eyes.locate_eye_centres(s.image, s.landmarks, model=model)[1])
        img = s.image.copy()
        for idx in (range(36, 42), range(42, 48)):
            p = s.landmarks[list(idx)]
            lo = np.maximum(np.floor(p.min(0) - 16).astype(int), 0)
            hi = np.ceil(p.max(0) + 16).astype(int)
            img[lo[1]:hi[1], lo[0]:hi[0]] = img[lo[1]:hi[1], lo[0]:hi[0]].mean((0, 1))
        covered += list(eyes.locate_eye_centres(img, s.landmarks, model=model)[1])
    assert np.median(covered) < 0.3 * np.median(clean), (clean, covered)
    assert np.max(covered) < np.median(clean), (clean, covered)


def test_training_is_reproducible(tiny):
    _, held = tiny
    data = [(s.image, s.landmarks, s.centres) for s in held[:3]]
    a, b = (eyes.train_eye_model(data, spacing=(2.0,), grid=(3, 3), atoms=2, augment=1, ksvd_iterations=2, seed=5)
            for _ in range(2))
    assert np.array_equal(a.atoms[0], b.atoms[0]) and np.array_equal(a.start, b.start)


def _mirrored(image, landmarks):
    """The image flipped left-right, and its landmarks with the eyes' iBUG numbers swapped (36-41 <->
    45-42, 47-46: outer corner to outer corner); the other points are left where the flip puts them."""
    w = image.shape[1]
    lm = landmarks.copy()
    lm[:, 0] = w - 1 - lm[:, 0]
    perm = np.arange(68)
    perm[36:48] = [45, 44, 43, 42, 47, 46, 39, 38, 37, 36, 41, 40]
    return np.ascontiguousarray(image[:, ::-1]), lm[perm]


def test_a_flipped_face_gives_the_same_patches(tiny):
    # the left eye is read in the mirror image of the right eye's frame, so a horizontally flipped
    # face shows the dictionaries the same patches (its right eye is the left eye seen in a mirror):
    # flipped copies would add no training data, and the centres come out mirrored
    model, held = tiny
    s = held[0]
    img_f, lm_f = _mirrored(s.image, s.landmarks)
    g, g_f = eyes._gray(s.image), eyes._gray(img_f)
    for e in range(2):
        a = eyes._EyeView(g, eyes.eye_frame(s.landmarks, e)).patch((0.5, -0.3), 1.2, (12, 16))
        b = eyes._EyeView(g_f, eyes.eye_frame(lm_f, 1 - e)).patch((0.5, -0.3), 1.2, (12, 16))
        np.testing.assert_allclose(a, b, atol=0.05)
    c = eyes.locate_eye_centres(s.image, s.landmarks, model=model)[0]
    c_f = eyes.locate_eye_centres(img_f, lm_f, model=model)[0]
    mirrored = np.c_[s.image.shape[1] - 1 - c_f[::-1, 0], c_f[::-1, 1]]
    np.testing.assert_allclose(c, mirrored, atol=1e-3)


def test_only_the_eye_regions_are_read(tiny):
    # the gray image is cut to the reach of the search: the same face inside a larger canvas, and
    # a face at the image border, give the centres the full image gives
    model, held = tiny
    s = held[1]
    canvas = np.full((s.image.shape[0] + 150, s.image.shape[1] + 90, 3), 200, np.uint8)
    canvas[100:100 + s.image.shape[0], 40:40 + s.image.shape[1]] = s.image
    c = eyes.locate_eye_centres(s.image, s.landmarks, model=model)[0]
    c_big = eyes.locate_eye_centres(canvas, s.landmarks + (40, 100), model=model)[0]
    np.testing.assert_allclose(c_big - (40, 100), c, atol=1e-6)
    box = eyes._reach(model, [eyes.eye_frame(s.landmarks, e) for e in range(2)], s.image.shape[1::-1])
    assert box[2] - box[0] < s.image.shape[1] or box[3] - box[1] < s.image.shape[0]
    far = s.landmarks + (s.image.shape[1], 0)            # eyes beyond the right border: a 1-px box
    c_far, conf_far = eyes.locate_eye_centres(s.image, far, model=model)
    assert np.all(np.isfinite(c_far)) and conf_far.shape == (2,)


def _lash_lines(image, landmarks, width=5, drop=0.02):
    """The face with a dark lash line painted along each upper lid from a little beyond the outer
    corner (iBUG 36-38 and 45-43), ``drop`` x the corner distance below the lid points: the
    eye-like structure the rendered training eyes lack and real photos show."""
    import cv2

    out = image.copy()
    iod = float(np.linalg.norm(landmarks[36] - landmarks[45]))
    for idx in ((36, 37, 38, 39), (45, 44, 43, 42)):
        p = landmarks[list(idx)]
        d = (p[0] - p[-1]) / np.linalg.norm(p[0] - p[-1])
        pts = np.vstack([p[0] + 0.08 * iod * d, p[:3]]) + [0.0, drop * iod]
        cv2.polylines(out, [np.round(pts * 16).astype(np.int32)], False, (20, 20, 20), width, cv2.LINE_AA, shift=4)
    return out


def test_gate_keeps_the_start_against_a_lash_line(tiny):
    # the packaged model's search locks onto a painted lash line (measured: mean d_eye 0.080, worst
    # 0.146 over the 6 held-out faces); the gate sees that the patch centred there is no better
    # explained by the centred dictionaries than the start's and keeps the start (mean 0.033)
    _, held = tiny
    model = eyes.default_eye_model()
    assert np.isfinite(model.gate_ratio) and np.isfinite(model.gate_radius)
    off = model.with_params(gate_ratio=np.inf, gate_radius=np.inf)
    gated, ungated = [], []
    for s in held:
        img = _lash_lines(s.image, s.landmarks)
        gated.append(eyes.d_eye(eyes.locate_eye_centres(img, s.landmarks, model=model)[0], s.centres))
        ungated.append(eyes.d_eye(eyes.locate_eye_centres(img, s.landmarks, model=off)[0], s.centres))
    gated, ungated = np.array(gated), np.array(ungated)
    assert ungated.max() > 0.09, ungated           # the distractor does fool the bare search
    assert gated.max() < 0.06, gated
    assert gated.mean() < 0.6 * ungated.mean(), (gated, ungated)


def test_gate_lets_the_search_move_where_it_is_needed(tiny):
    # the held-out face whose gaze puts the pupil furthest from the start: the search is needed and
    # the gate keeps its move (measured: start 0.054, gated 0.016, ungated 0.014)
    _, held = tiny
    model = eyes.default_eye_model()
    start = [eyes.d_eye(_start_centres(model, s.landmarks), s.centres) for s in held]
    s = held[int(np.argmax(start))]
    c = eyes.locate_eye_centres(s.image, s.landmarks, model=model)[0]
    assert max(start) > 0.045
    assert eyes.d_eye(c, s.centres) < 0.5 * max(start)


def test_gated_rule():
    start = np.zeros((3, 2))
    q = np.array([[1.0, 0.0], [0.0, 5.0], [4.0, 3.0]])
    # kept where the residual drops below ratio x the start's, then at most `radius` from the start
    out = eyes.gated(start, q, [1.0, 1.0, 1.0], [0.5, 0.95, 0.5], 0.9, 2.0)
    np.testing.assert_allclose(out, [[1.0, 0.0], [0.0, 0.0], [1.6, 1.2]])
    np.testing.assert_allclose(eyes.gated(start, q, [1, 1, 1], [2, 2, 2], np.inf, np.inf), q)


def test_bad_gate_parameters(tiny):
    model, _ = tiny
    for kw in ({"gate_ratio": 0.0}, {"gate_ratio": np.nan}, {"gate_radius": -1.0}):
        with pytest.raises(InputError):
            model.with_params(**kw)


def test_older_model_files_have_no_gate(tiny, tmp_path):
    model, _ = tiny
    assert not np.isfinite(model.gate_ratio)          # a newly trained model: the gate is off
    path = model.with_params(gate_ratio=0.8, gate_radius=2.5).save(tmp_path / "g.npz")
    back = eyes.load_eye_model(path)
    assert (back.gate_ratio, back.gate_radius) == (0.8, 2.5)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if not k.startswith("gate_")}
    np.savez(tmp_path / "old.npz", **arrays)
    old = eyes.load_eye_model(tmp_path / "old.npz")
    assert not np.isfinite(old.gate_ratio) and not np.isfinite(old.gate_radius)


@pytest.mark.parametrize("solver", ["private", "public"])
def test_omp_gives_scikit_learns_codes(solver, monkeypatch):
    """``_omp`` (scikit-learn's Gram solver per column, or the public function where the solver is
    missing) gives ``orthogonal_mp_gram``'s codes to the bit, keeps its inputs, and an empty code
    for a column with nothing to explain."""
    import warnings

    from sklearn.linear_model import orthogonal_mp_gram

    model = eyes.default_eye_model()
    rng = np.random.default_rng(4)
    for a, gram in zip(model.atoms, model._grams):
        y = eyes._unit(np.column_stack([a[:, :3] @ rng.normal(size=3), rng.normal(size=(a.shape[0], 3)),
                                        np.zeros(a.shape[0])]))
        xy = (a.T @ y).astype(np.float32)
        xy0, gram0 = xy.copy(), gram.copy()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            want = orthogonal_mp_gram(gram, xy, n_nonzero_coefs=model.sparsity)
        with monkeypatch.context() as mp:
            if solver == "public":
                mp.setattr(eyes, "_gram_solver", lambda: None)
            got = eyes._omp(gram, xy, model.sparsity)
        assert len(got) == xy.shape[1]
        for e, (nz, c) in enumerate(got):
            assert np.array_equal(nz, np.flatnonzero(want[:, e])) and np.array_equal(c, want[nz, e])
            assert np.all(np.diff(nz) > 0)
        assert got[-1][0].size == 0 and 1 <= got[0][0].size <= model.sparsity
        assert np.array_equal(xy, xy0) and np.array_equal(gram, gram0)


def test_set_params_writes_only_the_localisation_parameters(tmp_path):
    """``scripts/train_eye_model.py --set-params``: the packaged file with other parameters, every
    other array (the atoms) bit for bit kept; unknown names refused."""
    import shutil
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
    from train_eye_model import set_params

    path = tmp_path / "m.npz"
    shutil.copy(eyes._DATA, path)
    set_params(path, sparsity=5, gate_ratio=0.8)
    with np.load(eyes._DATA) as a, np.load(path) as b:
        assert sorted(a.files) == sorted(b.files)
        assert [k for k in a.files if not np.array_equal(a[k], b[k])] == ["sparsity", "gate_ratio"]
    m = eyes.load_eye_model(path)
    assert (m.sparsity, m.gate_ratio, m.gate_radius) == (5, 0.8, eyes.default_eye_model().gate_radius)
    with pytest.raises(ValueError):
        set_params(path, atoms=3)
