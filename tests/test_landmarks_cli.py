"""``facegeo landmarks``: the command module driven through argparse (register / run)."""

import argparse
import importlib.util

import numpy as np
import pytest

from facegeo.errors import InputError
from facegeo.cli import landmarks as command
from facegeo.landmarks.io import read_landmarks, read_visibility, write_landmarks
from facegeo.viz import save_png


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from facegeo.corpus import Corpus
    from facegeo.localize.register import save_landmark_model
    from facegeo.localize.training import rendered_training_set, small_model

    d = tmp_path_factory.mktemp("lmcli")
    model = save_landmark_model(d / "model.npz", small_model(12, size=256))
    images, shapes = rendered_training_set(Corpus.load(), 1, size=256, seed=77, max_yaw=10)
    save_png(d / "face.png", images[0])
    return d, model, shapes[0]


def _run(argv):
    parser = argparse.ArgumentParser()
    command.register(parser)
    return command.run(parser.parse_args(argv))


def _box(lm):
    lo, hi = lm.min(0), lm.max(0)
    return [str(v) for v in (lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1])]


def test_box_start_writes_ljson_with_visibility_and_overlay(setup, tmp_path, capsys):
    d, model, truth = setup
    out = tmp_path / "o.ljson"
    assert _run([str(d / "face.png"), "-o", str(out), "--box", *_box(truth), "--model", str(model),
                 "--occlusion-flags"]) == 0
    pts, vis = read_landmarks(out), read_visibility(out)
    assert pts.shape == (68, 2) and vis.shape == (68,) and vis.dtype == bool
    assert (tmp_path / "o_overlay.png").is_file()
    assert "visible" in capsys.readouterr().out


def test_init_refinement_and_pts_output(setup, tmp_path):
    d, model, truth = setup
    init = write_landmarks(tmp_path / "init.pts", truth + 1.0)
    out = tmp_path / "o.pts"
    _run([str(d / "face.png"), "-o", str(out), "--init", str(init), "--refine", "--model", str(model),
          "--overlay", str(tmp_path / "ov.png")])
    pts = read_landmarks(out)
    d_eye = np.linalg.norm(truth[36:42].mean(0) - truth[42:48].mean(0))
    assert np.linalg.norm(pts - truth, axis=1).mean() / d_eye < 0.1
    assert read_visibility(out) is None and (tmp_path / "ov.png").is_file()


def test_fewer_points_in_init_is_an_input_error(setup, tmp_path):
    d, model, truth = setup
    bad = tmp_path / "bad.pts"
    rows = "".join(f"{x} {y}\n" for x, y in truth[:60] + 1)
    bad.write_text(f"version: 1\nn_points: 60\n{{\n{rows}}}\n")
    with pytest.raises(InputError, match="60"):
        _run([str(d / "face.png"), "-o", str(tmp_path / "o.ljson"), "--init", str(bad), "--model", str(model)])


def test_bad_arguments(setup, tmp_path):
    d, model, truth = setup
    img = str(d / "face.png")
    with pytest.raises(InputError):
        _run([img, "-o", str(tmp_path / "o.txt"), "--box", "1", "1", "50", "50"])
    with pytest.raises(InputError):
        _run([img, "-o", str(tmp_path / "o.ljson"), "--box", "900", "900", "50", "50", "--model", str(model)])
    with pytest.raises(InputError):
        _run([img, "-o", img.replace(".png", ".pts"), "--overlay", img, "--box", *_box(truth)])


def test_face_at_the_border_flags_the_points_outside(setup, tmp_path):
    d, model, truth = setup
    from facegeo.imageio import load_image

    img = load_image(d / "face.png")
    cut = int(truth[:, 0].min() + 0.3 * (truth[:, 0].max() - truth[:, 0].min()))
    save_png(tmp_path / "cut.png", img[:, cut:])
    init = write_landmarks(tmp_path / "init.ljson", truth - [cut, 0])
    out = tmp_path / "o.ljson"
    _run([str(tmp_path / "cut.png"), "-o", str(out), "--init", str(init), "--model", str(model), "--occlusion-flags"])
    pts, vis = read_landmarks(out), read_visibility(out)
    outside = pts[:, 0] < -0.5
    assert outside.any() and not vis[outside].any()


def test_fully_occluded_face_says_no_point_is_reliable(setup, tmp_path, capsys):
    d, model, truth = setup
    from facegeo.imageio import load_image

    img = load_image(d / "face.png").copy()
    img[:] = 128
    save_png(tmp_path / "flat.png", img)
    init = write_landmarks(tmp_path / "init.ljson", truth)
    out = tmp_path / "o.ljson"
    _run([str(tmp_path / "flat.png"), "-o", str(out), "--init", str(init), "--model", str(model), "--occlusion-flags"])
    assert not read_visibility(out).any()
    assert "none of them is reliable" in capsys.readouterr().out


@pytest.mark.skipif(importlib.util.find_spec("dlib") is None, reason="dlib not installed (extra 'detect')")
def test_no_face_found(setup, tmp_path):
    d, model, _ = setup
    save_png(tmp_path / "blank.png", np.full((200, 200, 3), 90, np.uint8))
    with pytest.raises(InputError, match="no face"):
        _run([str(tmp_path / "blank.png"), "-o", str(tmp_path / "o.ljson"), "--detector", "dlib",
              "--model", str(model)])


def test_eye_centres_in_the_ljson_output(setup, tmp_path):
    """The command locates the eye centres from the points it writes and stores them in the .ljson."""
    from facegeo.imageio import load_image
    from facegeo.landmarks.io import read_eye_centres
    from facegeo.localize.eyes import locate_eye_centres

    d, model, truth = setup
    init = write_landmarks(tmp_path / "init.pts", truth)
    out = tmp_path / "out.ljson"
    assert _run([str(d / "face.png"), "--init", str(init), "-o", str(out)]) == 0
    centres, confidence = read_eye_centres(out)
    want, want_conf = locate_eye_centres(load_image(d / "face.png"), read_landmarks(out))
    assert np.allclose(centres, want, atol=1e-6) and np.allclose(confidence, want_conf, atol=1e-6)
    # each centre lies between its eye's corners (iBUG 36/39 and 42/45), near the contour's middle
    d_eye = np.linalg.norm(truth[36:42].mean(0) - truth[42:48].mean(0))
    for row, (a, b) in enumerate(((36, 39), (42, 45))):
        assert min(truth[a, 0], truth[b, 0]) - 2 <= centres[row, 0] <= max(truth[a, 0], truth[b, 0]) + 2
        assert np.linalg.norm(centres[row] - truth[a:b + 3].mean(0)) < 0.15 * d_eye
    out2 = tmp_path / "noeyes.ljson"
    assert _run([str(d / "face.png"), "--init", str(init), "-o", str(out2), "--no-eyes"]) == 0
    assert read_eye_centres(out2) is None
