"""`facegeo transfer`: a run on rendered faces, and every bad input the issue lists."""

from __future__ import annotations

import numpy as np
import pytest

from facegeo.cli import main


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """Target (neutral, frontal) and reference (surprise, 15 deg yaw) renders with .pts landmarks."""
    from facegeo.testing.pairs import write_corpus_pair

    return write_corpus_pair(tmp_path_factory.mktemp("pair"), size=256, scale=1.2, reference_yaw_deg=15.0,
                             centre_y=133, shading="shaded")


def _args(pair, out, *extra):
    return ["transfer", str(pair["target"]), str(pair["reference"]), "-o", str(out),
            "--target-landmarks", str(pair["target_pts"]), "--reference-landmarks", str(pair["reference_pts"]), *extra]


@pytest.mark.gl
def test_transfer_writes_result_and_intermediates(pair, tmp_path):
    from facegeo.imageio import load_image

    out = tmp_path / "out.png"
    inter = tmp_path / "inter"
    assert main(_args(pair, out, "--save-intermediates", str(inter))) == 0
    res, tgt = load_image(out), load_image(pair["target"])
    assert res.shape == tgt.shape
    assert np.abs(res.astype(int) - tgt).mean() > 1  # the mouth changed
    for name in ("expression_flow", "alignment_flow", "warped_target", "warped_reference", "crop", "panel"):
        assert (inter / f"{name}.png").is_file(), name


@pytest.mark.gl
def test_transfer_notes_an_amplified_mixture(pair, tmp_path, capsys):
    """Reference landmarks of a surprise four times the corpus's: the transfer runs and says the
    mixture weights no longer read as an expression (the target's do)."""
    from facegeo.camera import WeakPerspective
    from facegeo.corpus import Corpus
    from facegeo.landmarks import write_landmarks
    from facegeo.render import ground_truth_landmarks, rasterize

    c = Corpus.load()
    neutral = c.vertices("id02", "neutral")
    vi = WeakPerspective(1.0, np.radians(15.0), 0, 0, 127.5, 120).project(
        neutral + 4.0 * (c.vertices("id02", "surprise") - neutral))
    loud = write_landmarks(tmp_path / "loud.pts", ground_truth_landmarks(vi, c.faces, c.landmarks,
                                                                           rasterize(vi, c.faces, 256)))
    args = _args(pair, tmp_path / "out.png")
    args[args.index(str(pair["reference_pts"]))] = str(loud)
    capsys.readouterr()
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "[transfer] note: reference mixture weights far outside the convex region" in err, err
    assert "note: target" not in err


@pytest.mark.gl
def test_refuses_to_overwrite_an_input(pair, capsys):
    before = pair["target"].read_bytes()
    assert main(_args(pair, pair["target"])) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert pair["target"].read_bytes() == before


@pytest.mark.gl
def test_unreadable_and_non_image_inputs(pair, tmp_path, capsys):
    text = tmp_path / "notes.png"
    text.write_text("this is not an image")
    args = _args(pair, tmp_path / "o.png")
    args[1] = str(text)
    assert main(args) == 2
    assert "cannot read image" in capsys.readouterr().err
    args[1] = str(tmp_path / "missing.png")
    assert main(args) == 2
    assert "not found" in capsys.readouterr().err


@pytest.mark.gl
def test_bad_landmark_files(pair, tmp_path, capsys):
    from facegeo.landmarks import read_landmarks, write_landmarks

    lm = read_landmarks(pair["target_pts"])
    short = tmp_path / "short.pts"
    short.write_text("version: 1\nn_points: 67\n{\n" + "\n".join(f"{x + 1} {y + 1}" for x, y in lm[:67]) + "\n}\n")
    args = _args(pair, tmp_path / "o.png")
    args[6] = str(short)
    assert main(args) == 2
    assert "67" in capsys.readouterr().err
    outside = tmp_path / "outside.pts"
    moved = lm.copy()
    moved[10] = (400.0, 10.0)
    write_landmarks(outside, moved)
    args[6] = str(outside)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "target landmarks" in err and "10" in err


@pytest.mark.gl
def test_interrupted_write_keeps_the_old_output(pair, tmp_path, monkeypatch):
    import os

    out = tmp_path / "o.png"
    out.write_bytes(b"previous result")

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    assert main(_args(pair, out)) == 130
    monkeypatch.undo()
    assert out.read_bytes() == b"previous result"
    assert [p.name for p in tmp_path.iterdir()] == ["o.png"]  # no temporary left behind


def test_no_face_and_face_index(tmp_path, capsys):
    pytest.importorskip("dlib")
    from facegeo.viz import save_png

    blank = save_png(tmp_path / "blank.png", np.full((200, 200, 3), 128, np.uint8))
    assert main(["transfer", str(blank), str(blank), "-o", str(tmp_path / "o.png")]) == 2
    assert "no face" in capsys.readouterr().err


def test_face_index_out_of_range_on_a_real_photo(tmp_path, capsys):
    pytest.importorskip("dlib")
    from facegeo.paths import shared_data_dir

    data = shared_data_dir()
    if data is None or not (data / "faces" / "image_0010.png").is_file():
        pytest.skip("shared data (faces/image_0010.png) not available")
    img = str(data / "faces" / "image_0010.png")
    assert main(["transfer", img, img, "-o", str(tmp_path / "o.png"), "--face-index", "3"]) == 2
    assert "out of range" in capsys.readouterr().err


@pytest.mark.gl
def test_reference_of_another_size(pair, tmp_path):
    """Photos of different sizes share no pixel grid; the result has the target's size."""
    import cv2

    from facegeo.imageio import load_image
    from facegeo.landmarks import read_landmarks, write_landmarks
    from facegeo.viz import save_png

    ref = load_image(pair["reference"])
    big = cv2.copyMakeBorder(ref, 10, 54, 30, 14, cv2.BORDER_CONSTANT)  # 320 x 300, face shifted
    ref_path = save_png(tmp_path / "ref_big.png", big)
    pts = write_landmarks(tmp_path / "ref_big.pts", read_landmarks(pair["reference_pts"]) + (30, 10))
    out = tmp_path / "o.png"
    args = _args(pair, out)
    args[2], args[8] = str(ref_path), str(pts)
    assert main(args) == 0
    res, same = load_image(out), tmp_path / "same.png"
    assert res.shape == load_image(pair["target"]).shape
    assert main(_args(pair, same)) == 0
    # the same transfer as with the unpadded reference, up to resampling
    assert np.abs(res.astype(int) - load_image(same)).mean() < 1.0


def test_several_faces_largest_by_default_face_index_picks_another(tmp_path):
    pytest.importorskip("dlib")
    import cv2

    from facegeo.imageio import load_image
    from facegeo.paths import shared_data_dir
    from facegeo.viz import save_png

    data = shared_data_dir()
    if data is None or not (data / "faces" / "image_0002.png").is_file():
        pytest.skip("shared data (faces/image_0002.png) not available")
    face = load_image(data / "faces" / "image_0002.png")  # 300 x 450, one face
    small = cv2.resize(face, None, fx=0.7, fy=0.7, interpolation=cv2.INTER_AREA)
    canvas = np.full((face.shape[0], face.shape[1] + small.shape[1], 3), 200, np.uint8)
    canvas[:, : face.shape[1]] = face
    canvas[: small.shape[0], face.shape[1]:] = small
    target = save_png(tmp_path / "two.png", canvas)
    reference = save_png(tmp_path / "ref.png", np.ascontiguousarray(face[:, ::-1]))  # mirrored: another mouth
    changed = {}
    for index in (None, 1):
        out = tmp_path / f"o{index}.png"
        extra = [] if index is None else ["--face-index", str(index)]
        assert main(["transfer", str(target), str(reference), "-o", str(out), "--mode", "2d", *extra]) == 0
        diff = np.abs(load_image(out).astype(int) - canvas).sum(axis=2) > 30
        changed[index] = (diff[:, : face.shape[1]].sum(), diff[:, face.shape[1]:].sum())
    assert changed[None][0] > 50 and changed[None][1] == 0  # largest face (left) by default
    assert changed[1][1] > 50 and changed[1][0] == 0        # --face-index 1: the smaller one
