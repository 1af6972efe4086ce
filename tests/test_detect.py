"""dlib 68-point detector adapter against the manual 300-W annotations in the shared data."""

import importlib.util
import sys

import numpy as np
import pytest

from facegeo.errors import InputError, MissingDependencyError
from facegeo.landmarks import detect
from facegeo.landmarks.io import read_landmarks
from facegeo.paths import shared_data_dir

needs_dlib = pytest.mark.skipif(
    importlib.util.find_spec("dlib") is None or importlib.util.find_spec("face_recognition_models") is None,
    reason="dlib / face-recognition-models not installed (pip install 'facegeo[detect]')")


def _faces():
    data = shared_data_dir()
    pairs = [(p, p.with_suffix(".pts")) for p in sorted((data / "faces").glob("*.png"))] if data else []
    pairs = [(img, pts) for img, pts in pairs if pts.is_file()]
    if not pairs:
        pytest.skip("shared data faces/*.png + .pts not found (set FACEGEO_DATA)")
    return pairs


def _nme(pred, gt):
    """Mean point error over the outer-eye-corner distance (iBUG points 36 and 45, 0-based)."""
    return float(np.linalg.norm(pred - gt, axis=1).mean() / np.linalg.norm(gt[36] - gt[45]))


@pytest.fixture(scope="module")
def small_face():
    """The smallest annotated photo (RGB) and its landmarks."""
    pairs = _faces()
    img_path, pts_path = min(pairs, key=lambda p: p[0].stat().st_size)
    return detect.load_image(img_path), read_landmarks(pts_path)


@needs_dlib
def test_error_against_manual_annotations():
    found = 0
    for img_path, pts_path in _faces():
        gt = read_landmarks(pts_path)
        try:
            lm = detect.detect_landmarks(img_path, upsample=0)
        except InputError:
            continue  # no face found: allowed, but most images must have one (below)
        found += 1
        assert lm.shape == (68, 2) and lm.dtype == np.float64
        assert _nme(lm, gt) < 0.08, img_path.name
    assert found >= len(_faces()) - 1


@needs_dlib
def test_path_array_and_grayscale_inputs(small_face):
    img, gt = small_face
    lm = detect.detect_landmarks(img)
    gray = (img @ np.array([0.299, 0.587, 0.114])).round().astype(np.uint8)
    assert _nme(lm, gt) < 0.08
    assert _nme(detect.detect_landmarks(gray), gt) < 0.08
    rgba = np.dstack([img, np.full(img.shape[:2], 255, np.uint8)])
    np.testing.assert_array_equal(detect.detect_landmarks(rgba), lm)
    with pytest.raises(Exception, match="uint8"):
        detect.detect_landmarks(img.astype(np.float32))


@needs_dlib
def test_blank_image_has_no_face():
    blank = np.zeros((200, 240, 3), np.uint8)
    assert detect.detect_faces(blank).shape == (0, 4)
    with pytest.raises(InputError, match="no face found in the 240x200 image"):
        detect.detect_landmarks(blank)
    with pytest.raises(InputError, match="upsample: expected a non-negative integer"):
        detect.detect_faces(blank, upsample=-1)


@needs_dlib
def test_two_faces_largest_first(small_face):
    import cv2

    img, gt = small_face
    h, w = img.shape[:2]
    scale = 0.7
    small = cv2.resize(img, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
    canvas = np.zeros((h, w + small.shape[1], 3), np.uint8)
    canvas[:, :w] = img
    canvas[:small.shape[0], w:] = small
    boxes = detect.detect_faces(canvas)
    assert boxes.shape == (2, 4) and boxes.dtype == np.int64
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    assert areas[0] > areas[1]
    assert boxes[0, 2] < w <= boxes[1, 0]   # the big face is the left copy
    big = detect.detect_landmarks(canvas)
    assert _nme(big, gt) < 0.08
    np.testing.assert_array_equal(detect.detect_landmarks(canvas, face_index=0), big)
    other = detect.detect_landmarks(canvas, face_index=1)
    gt_small = (gt + 0.5) * np.array([small.shape[1] / w, small.shape[0] / h]) - 0.5 + [w, 0]
    assert _nme(other, gt_small) < 0.08
    with pytest.raises(InputError, match=r"face_index 2 is out of range: found 2 face\(s\)"):
        detect.detect_landmarks(canvas, face_index=2)
    with pytest.raises(InputError, match="out of range"):
        detect.detect_landmarks(canvas, face_index=-1)


def test_missing_dlib_says_what_to_install(monkeypatch):
    detect._backend.cache_clear()
    monkeypatch.setitem(sys.modules, "dlib", None)  # makes `import dlib` raise ImportError
    try:
        with pytest.raises(ImportError, match=r"facegeo\[detect\]") as info:
            detect.detect_landmarks(np.zeros((10, 10), np.uint8))
        assert isinstance(info.value, MissingDependencyError)
    finally:
        detect._backend.cache_clear()


@needs_dlib
def test_bad_image_path(tmp_path):
    with pytest.raises(InputError, match="not found"):
        detect.detect_faces(tmp_path / "missing.png")
    text = tmp_path / "notes.png"
    text.write_text("not an image")
    with pytest.raises(InputError, match="cannot read image"):
        detect.detect_faces(text)


def test_missing_model_package_says_what_to_install(monkeypatch):
    pytest.importorskip("dlib")
    detect._backend.cache_clear()
    monkeypatch.setitem(sys.modules, "face_recognition_models", None)  # find_spec then reports it missing
    try:
        with pytest.raises(MissingDependencyError, match=r"68-point model from face-recognition-models.*facegeo\[detect\]"):
            detect.load_backend()
    finally:
        detect._backend.cache_clear()


@needs_dlib
def test_backend_loads_without_pkg_resources():
    """face_recognition_models' __init__ imports pkg_resources (0.3-0.5 s): the model file is
    found without importing it, and the backend is loaded once per process."""
    import subprocess

    code = ("import sys; from facegeo.landmarks import detect; detect.load_backend(); "
            "assert detect.load_backend() < 0.05; "
            "print(sorted(m for m in ('pkg_resources', 'face_recognition_models') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
