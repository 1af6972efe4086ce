"""Detection a user can steer (issue 13 item 6): every face reported, a face index, an upsample
option, the automatic retry, and the landmarks used written beside the outputs.

The canvases are composed from two real annotated photos of ``../shared/data/faces`` so that
dlib really detects the faces: a larger face (``image_0002``, 66 px between the eye centres)
beside a smaller one (``image_0001`` scaled down). With the small face at 45 px the plain pass
(upsample 1) finds both: clean frontal faces are found down to about 12 px at upsample 1 (see
``facegeo.landmarks.detect.SMALL_EYE_DISTANCE``), so at 45 px the retry runs because the chosen
face is small, not because it was missed. A second canvas with the small face at 10 px between
the eyes is one where the plain pass does miss it and the retry at upsample 2 finds it.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from facegeo.errors import InputError
from facegeo.landmarks import detect
from facegeo.landmarks.io import read_landmarks
from facegeo.paths import shared_data_dir

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("dlib") is None or importlib.util.find_spec("face_recognition_models") is None,
    reason="dlib / face-recognition-models not installed (pip install 'facegeo[detect]')")


def _photo(name):
    data = shared_data_dir()
    img, pts = (data / "faces" / f"{name}.png", data / "faces" / f"{name}.pts") if data else (None, None)
    if img is None or not img.is_file() or not pts.is_file():
        pytest.skip(f"shared data faces/{name}.png + .pts not found (set FACEGEO_DATA)")
    return detect.load_image(img), read_landmarks(pts)


def _canvas(small_eyes: float):
    """``(canvas, big landmarks, small landmarks, x0 of the small face's column)``: the big photo
    on the left, the other one scaled to ``small_eyes`` px between the eye centres on the right."""
    import cv2

    big, gt_big = _photo("image_0002")
    small, gt_small = _photo("image_0001")
    s = small_eyes / detect.eye_distance(gt_small)
    size = (round(small.shape[1] * s), round(small.shape[0] * s))
    small = cv2.resize(small, size, interpolation=cv2.INTER_AREA)
    h, w = big.shape[:2]
    canvas = np.full((max(h, small.shape[0]), w + small.shape[1], 3), 90, np.uint8)
    canvas[:h, :w] = big
    y0 = (canvas.shape[0] - small.shape[0]) // 2
    canvas[y0:y0 + small.shape[0], w:] = small
    scale = np.array([small.shape[1] / size[0] * s, small.shape[0] / size[1] * s])
    gt_small = (gt_small + 0.5) * scale - 0.5 + [w, y0]
    return canvas, gt_big, gt_small, w


def _nme(pred, gt):
    """Mean point error over the outer-eye-corner distance (iBUG 36 and 45)."""
    return float(np.linalg.norm(pred - gt, axis=1).mean() / np.linalg.norm(gt[36] - gt[45]))


@pytest.fixture(scope="module")
def canvas45():
    return _canvas(45.0)


@pytest.fixture(scope="module")
def canvas10():
    return _canvas(10.0)


def test_detect_all_reports_every_face_with_scores(canvas45):
    img, gt_big, gt_small, w = canvas45
    faces = detect.detect_all(img)
    assert len(faces) == 2
    assert all(isinstance(f, detect.Face) and f.score > 0 and f.upsample == 1 for f in faces)
    assert faces[0].width * faces[0].height > faces[1].width * faces[1].height
    assert faces[0].box[2] < w <= faces[1].box[0]          # the big face is the left one
    np.testing.assert_array_equal(detect.detect_faces(img), np.array([f.box for f in faces]))
    with pytest.raises(AttributeError):
        faces[0].score = 0.0                                # frozen


def test_small_face_asked_for_is_fitted_after_a_retry(canvas45):
    img, gt_big, gt_small, w = canvas45
    plain = detect.locate_face(img)                         # largest: 66 px, no retry
    assert plain.index == 0 and plain.retry is None and plain.upsample == 1
    assert _nme(plain.landmarks, gt_big) < 0.08
    found = detect.locate_face(img, face_index=1)
    assert len(found.first_faces) == 2                      # the plain pass does not miss it at 45 px
    assert found.retry is not None and "small" in found.retry and found.upsample == 2
    assert len(found.faces) == 2 and found.index == 1 and found.face.box[0] >= w
    assert abs(detect.eye_distance(found.landmarks) - 45) < 6
    assert _nme(found.landmarks, gt_small) < 0.1
    no_retry = detect.locate_face(img, face_index=1, retry=False)
    assert no_retry.retry is None and no_retry.upsample == 1 and no_retry.face.box[0] >= w


def test_retry_finds_the_face_the_plain_pass_misses(canvas10):
    img, gt_big, gt_small, w = canvas10
    assert len(detect.detect_all(img, upsample=1)) == 1     # the 10 px face is missed at upsample 1 ...
    with pytest.raises(InputError, match=r"found 1 face\(s\)"):
        detect.locate_face(img, face_index=1, retry=False)
    found = detect.locate_face(img, face_index=1)           # ... and found by the retry at upsample 2
    assert "only 1 found" in found.retry and found.upsample == 2 and len(found.faces) == 2
    centre = found.landmarks.mean(axis=0)
    box = found.face.box
    assert box[0] >= w and box[0] <= centre[0] <= box[2] and box[1] <= centre[1] <= box[3]
    assert np.linalg.norm(centre - gt_small.mean(axis=0)) < 4
    lines = found.report("image")
    assert any("retried at upsample 2" in line for line in lines)
    assert any(line.startswith("warning: image has 2 faces") for line in lines)


def test_no_face_retries_then_says_so():
    blank = np.full((120, 160, 3), 128, np.uint8)
    with pytest.raises(InputError, match=r"no face found in the 160x120 image \(upsample=1, then 2\)"):
        detect.locate_face(blank)
    with pytest.raises(InputError, match=r"\(upsample=0\)"):
        detect.locate_face(blank, upsample=0, retry=False)


def test_backend_is_loaded_once():
    detect.load_backend()
    before = detect._backend.cache_info()
    assert detect.load_backend() < 0.05
    after = detect._backend.cache_info()
    assert after.hits == before.hits + 1 and after.misses == before.misses and after.currsize == 1


@pytest.mark.slow
def test_cli_fit_reports_both_and_fits_the_one_asked_for(canvas45, tmp_path, capsys):
    from facegeo.cli import main
    from facegeo.viz import save_png

    img, gt_big, gt_small, w = canvas45
    path = save_png(tmp_path / "two.png", img)
    out = tmp_path / "fit"
    assert main(["fit", str(path), "--face-index", "1", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "chosen face is small" in err and "retried at upsample 2" in err
    assert "image: 2 face(s) found at upsample 2" in err
    assert "warning: image has 2 faces; using face 1" in err
    assert err.count("px at (") == 2
    assert [line.split("]")[0].strip() for line in err.splitlines() if "<- chosen" in line] == ["[1"]
    used = read_landmarks(out / "landmarks.pts")
    assert _nme(used, gt_small) < 0.1
    import json

    assert np.allclose(json.loads((out / "fit.json").read_text())["landmarks"], used)
    # The default: the largest face, one pass, still told that there are two.
    assert main(["fit", str(path), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "retried" not in err and "image: 2 face(s) found at upsample 1" in err and "using face 0" in err
    assert _nme(read_landmarks(out / "landmarks.pts"), gt_big) < 0.08


def test_cli_landmarks_file_given_is_not_rewritten(canvas45, tmp_path):
    """With ``--landmarks OUT/landmarks.pts`` the used-landmarks file is that input: left untouched."""
    from facegeo.cli import main
    from facegeo.landmarks import write_landmarks
    from facegeo.viz import save_png

    img, gt_big, _, _ = canvas45
    path = save_png(tmp_path / "two.png", img)
    out = tmp_path / "fit"
    out.mkdir()
    given = write_landmarks(out / "landmarks.pts", gt_big)
    text = given.read_text() + "\n"                 # a byte-level difference a rewrite would remove
    given.write_text(text)
    assert main(["fit", str(path), "--landmarks", str(given), "-o", str(out)]) == 0
    assert given.read_text() == text


@pytest.mark.gl
@pytest.mark.slow
def test_cli_transfer_face_indices_and_landmarks_beside_the_output(canvas45, tmp_path, capsys):
    from facegeo.cli import main
    from facegeo.viz import save_png

    img, gt_big, gt_small, w = canvas45
    target = save_png(tmp_path / "target.png", img)
    reference = save_png(tmp_path / "reference.png", img[:, ::-1].copy())     # the small face on the left
    out = tmp_path / "res" / "mouth.png"
    out.parent.mkdir()
    assert main(["transfer", str(target), str(reference), "--part", "mouth", "-o", str(out),
                 "--face-index", "1", "--reference-face-index", "1", "--no-retry"]) == 0
    err = capsys.readouterr().err
    assert "target: 2 face(s) found at upsample 1" in err and "reference: 2 face(s) found at upsample 1" in err
    assert "retried" not in err and "[transfer] stages (s): images" in err and "detector_load" in err
    lt = read_landmarks(out.parent / "mouth_target_landmarks.pts")
    lr = read_landmarks(out.parent / "mouth_reference_landmarks.pts")
    assert _nme(lt, gt_small) < 0.1
    assert lr[:, 0].max() < img.shape[1] - w                # the reference's small face, mirrored to the left


def test_upsampled_image_is_capped(monkeypatch):
    blank = np.full((120, 160, 3), 128, np.uint8)
    monkeypatch.setattr(detect, "MAX_DETECT_PIXELS", 160 * 120 * 4)    # upsample 1 allowed, 2 not
    with pytest.raises(InputError, match=r"upsample 2: the 160x120 image would become 0.3 Mpx"):
        detect.detect_all(blank, upsample=2)
    with pytest.raises(InputError, match=r"no face found in the 160x120 image \(upsample=1\)"):
        detect.locate_face(blank)                                     # the retry would pass the cap: skipped
