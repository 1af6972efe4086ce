"""Degenerate and extreme input (issue 14, item 8): landmarks of near-zero spread refused before a
fit, fits that end in a degenerate camera flagged, and references beyond the measured pose range
warned about (API warning, result field, CLI stderr)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from facegeo.errors import InputError


@pytest.fixture(scope="module")
def corpus():
    from facegeo.corpus import Corpus

    c = Corpus.load()
    return c, c.expression_models()


def _view(c, ident, expr, yaw, size=256, scale=1.2):
    from facegeo.camera import WeakPerspective
    from facegeo.render import render_face

    cam = WeakPerspective(scale, np.radians(yaw), 0, 0, (size - 1) / 2, size / 2 + 5)
    return render_face(c.vertices(ident, expr), c.faces, c.colors(ident, expr), cam, size, shading="albedo",
                       landmarks=c.landmarks, backend="reference")


# ----------------------------------------------------------------------------- landmark spread

def _degenerate_sets():
    one_pixel = np.full((68, 2), 120.0)
    jitter = one_pixel + np.random.default_rng(0).normal(0, 0.05, (68, 2))
    t = np.linspace(0, 1, 68)
    line = np.c_[40 + 150 * t, 60 + 80 * t]
    near_line = line + np.c_[np.zeros(68), np.random.default_rng(1).normal(0, 0.3, 68)]
    return {"one pixel": (one_pixel, "one spot"), "sub-pixel jitter": (jitter, "one spot"),
            "collinear": (line, "on a line"), "nearly collinear": (near_line, "on a line")}


@pytest.mark.parametrize("case", list(_degenerate_sets()))
def test_degenerate_landmarks_refused_by_every_fit(corpus, case):
    from facegeo.fit import fit_joint_mixture, fit_single

    c, models = corpus
    x, words = _degenerate_sets()[case]
    good = _view(c, "id02", "neutral", 0).landmarks
    with pytest.raises(InputError, match=words):
        fit_single(x, models, c.landmarks)
    with pytest.raises(InputError, match=f"landmarks_reference.*{words}"):
        fit_joint_mixture(good, x, models, c.landmarks)
    with pytest.raises(InputError, match=f"landmarks_target.*{words}"):
        fit_joint_mixture(x, good, models, c.landmarks)


def test_real_landmark_sets_pass_the_spread_check(corpus):
    """Faces from frontal to 80 deg yaw, and a face only ~8 px wide, are not taken for degenerate."""
    from facegeo.validate import MIN_ASPECT, check_point_spread, point_spread

    c, _ = corpus
    for yaw in (0, 40, 80):
        lm = _view(c, "id05", "surprise", yaw).landmarks
        major, minor = point_spread(lm)
        assert minor > 4 * MIN_ASPECT * major, (yaw, major, minor)
        check_point_spread("landmarks", lm)
        tiny = (lm - lm.mean(0)) * 0.05 + 100      # about 8 px wide
        check_point_spread("landmarks", tiny)


def test_cli_fit_refuses_landmarks_on_one_pixel(tmp_path, capsys):
    from facegeo.cli import main
    from facegeo.landmarks import write_landmarks
    from facegeo.viz import save_png

    img = save_png(tmp_path / "face.png", np.full((200, 200, 3), 90, np.uint8))
    pts = write_landmarks(tmp_path / "one.pts", np.full((68, 2), 100.0))
    out = tmp_path / "out"
    assert main(["fit", str(img), "--landmarks", str(pts), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "one spot" in err and "Traceback" not in err
    assert not (out / "fit.json").exists()


# ----------------------------------------------------------------------------- degenerate camera

def test_degenerate_camera_detects_collapse_and_non_finite():
    from facegeo.camera import WeakPerspective
    from facegeo.fit._solver import degenerate_camera

    x = np.random.default_rng(2).uniform(50, 150, (68, 2))
    ok = WeakPerspective(1.0)
    assert degenerate_camera(ok, x, x + 0.5, np.zeros(3)) is None
    collapsed = (x - x.mean(0)) * 1e-16 + x.mean(0)
    note = degenerate_camera(WeakPerspective(8e-17), x, collapsed, np.zeros(3))
    assert note and "degenerate camera" in note and "8e-17" in note
    assert degenerate_camera(WeakPerspective(-1.0), x, x, np.zeros(3))   # a mirrored / negative scale
    with pytest.raises(InputError, match="non-finite"):
        degenerate_camera(WeakPerspective(float("nan")), x, x, np.zeros(3))
    with pytest.raises(InputError, match="non-finite"):
        degenerate_camera(ok, x, x, np.array([0.0, np.inf]))


def test_finish_marks_a_collapsed_fit_not_converged(corpus):
    """The fits' common last step warns and clears ``converged`` when the camera collapsed."""
    from facegeo.camera import WeakPerspective
    from facegeo.fit._solver import Photo, check_weights, finish, landmark_rows

    c, models = corpus
    lm = _view(c, "id02", "neutral", 0).landmarks
    photo = Photo(lm, check_weights(None), landmark_rows(c.landmarks), "closest", True)
    photo.camera = WeakPerspective(8e-17, tx=lm[:, 0].mean(), ty=lm[:, 1].mean())
    mean = models["neutral"].mean.reshape(-1, 3)
    with pytest.warns(RuntimeWarning, match="degenerate camera"):
        res = finish(photo, mean, np.zeros(3), "neutral", 3, True)
    assert res.converged is False


def test_a_good_fit_is_not_flagged(corpus):
    from facegeo.fit import fit_joint_mixture, fit_single

    c, models = corpus
    a, b = _view(c, "id03", "neutral", 0).landmarks, _view(c, "id03", "smile", 20).landmarks
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        single = fit_single(a, models, c.landmarks)
        joint = fit_joint_mixture(a, b, models, c.landmarks)
    assert single.converged and joint.target.converged and joint.reference.converged


# ----------------------------------------------------------------------------- pose range

def test_transfer_warns_beyond_the_measured_pose_range(corpus):
    from facegeo.apps.transfer import POSE_RANGE_DEG, transfer

    c, models = corpus
    tgt = _view(c, "id04", "neutral", 0)
    results = {}
    for yaw in (20.0, POSE_RANGE_DEG + 20):
        ref = _view(c, "id04", "surprise", yaw)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            results[yaw] = transfer(tgt.image, ref.image, tgt.landmarks, ref.landmarks, models, c.faces,
                                    c.landmarks, intermediates=False, backend="reference")
        results[yaw] = (results[yaw], [str(w.message) for w in caught if issubclass(w.category, UserWarning)])
    near, far = results[20.0], results[POSE_RANGE_DEG + 20]
    assert near[0].warnings == () and not [m for m in near[1] if "turned" in m]
    assert len(far[0].warnings) == 1 and "turned" in far[0].warnings[0]
    assert f"{POSE_RANGE_DEG:.0f} deg" in far[0].warnings[0]
    assert far[0].warnings[0] in far[1]


def test_cli_transfer_prints_the_pose_warning(corpus, tmp_path, capsys):
    from facegeo.apps.transfer import POSE_RANGE_DEG
    from facegeo.cli import main
    from facegeo.landmarks import write_landmarks
    from facegeo.viz import save_png

    c, _ = corpus
    paths = []
    for name, expr, yaw in (("t", "neutral", 0.0), ("r", "surprise", POSE_RANGE_DEG + 20)):
        v = _view(c, "id04", expr, yaw, size=160, scale=0.75)
        paths += [save_png(tmp_path / f"{name}.png", v.image), write_landmarks(tmp_path / f"{name}.pts", v.landmarks)]
    out = tmp_path / "o.png"
    rc = main(["transfer", str(paths[0]), str(paths[2]), "-o", str(out), "--target-landmarks", str(paths[1]),
               "--reference-landmarks", str(paths[3]), "--detail-gain", "1"])
    err = capsys.readouterr().err
    assert rc == 0 and out.is_file(), err
    assert "facegeo transfer: warning: the reference is turned" in err
