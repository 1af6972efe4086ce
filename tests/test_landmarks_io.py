"""Landmark files: the real 300-W .pts files, round trips, menpo ljson layouts, bad files."""

import json

import numpy as np
import pytest

from facegeo.errors import InputError, ShapeError
from facegeo.landmarks.definition import GROUPS
from facegeo.landmarks.io import check_landmarks, read_landmarks, write_landmarks
from facegeo.paths import shared_data_dir


def _real_pts():
    data = shared_data_dir()
    files = sorted((data / "faces").glob("*.pts")) if data else []
    if not files:
        pytest.skip("shared data faces/*.pts not found (set FACEGEO_DATA)")
    return files


def _random_landmarks(seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 400, size=(68, 2))


def test_real_pts_files_are_read_0_based():
    for path in _real_pts():
        lm = read_landmarks(path)
        assert lm.shape == (68, 2) and lm.dtype == np.float64 and lm.flags.c_contiguous
        lines = path.read_text().splitlines()
        start = next(i for i, s in enumerate(lines) if s.strip() == "{")
        raw = np.array([[float(v) for v in s.split()] for s in lines[start + 1:start + 69]])
        np.testing.assert_array_equal(lm, raw - 1.0)
        # iBUG order: outer eye corners 36 (image left) and 45 (image right), chin 8 below the nose tip 30.
        assert lm[36, 0] < lm[45, 0] and lm[8, 1] > lm[30, 1]


def test_real_pts_lie_inside_their_images():
    import cv2

    for path in _real_pts():
        img = cv2.imread(str(path.with_suffix(".png")))
        out = check_landmarks(read_landmarks(path), img.shape)
        assert out.shape == (68, 2)


@pytest.mark.parametrize("ext", [".pts", ".ljson"])
def test_round_trip(tmp_path, ext):
    lm = _random_landmarks()
    path = write_landmarks(tmp_path / f"a{ext}", lm)
    np.testing.assert_allclose(read_landmarks(path), lm, rtol=0, atol=1e-10)
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_pts_written_1_based(tmp_path):
    lm = _random_landmarks()
    lines = write_landmarks(tmp_path / "a.pts", lm).read_text().splitlines()
    assert lines[:3] == ["version: 1", "n_points: 68", "{"] and lines[-1] == "}"
    np.testing.assert_allclose(np.array([[float(v) for v in s.split()] for s in lines[3:71]]), lm + 1, atol=1e-10)


def test_ljson_written_as_menpo_v2_in_y_x_order(tmp_path):
    lm = _random_landmarks()
    data = json.loads(write_landmarks(tmp_path / "a.ljson", lm).read_text())
    assert data["version"] == 2
    np.testing.assert_allclose(np.array(data["landmarks"]["points"]), lm[:, ::-1], atol=1e-12)
    labels = {d["label"]: d["mask"] for d in data["labels"]}
    assert labels == {k: list(r) for k, r in GROUPS.items()}


def test_ljson_hand_written_versions(tmp_path):
    lm = _random_landmarks(1)
    yx = lm[:, ::-1].tolist()
    v2 = {"version": 2, "landmarks": {"points": yx, "connectivity": [[0, 1]]}, "labels": []}
    v3 = {"version": 3, "groups": {"PTS": {"landmarks": {"points": yx}, "labels": []},
                                   "eyes": {"landmarks": {"points": yx[:12]}, "labels": []}}}
    v1 = {"version": 1, "groups": [{"label": "jaw", "landmarks": [{"point": p} for p in yx[:17]]},
                                   {"label": "rest", "landmarks": [{"point": p} for p in yx[17:]]}]}
    for i, d in enumerate((v1, v2, v3)):
        path = tmp_path / f"v{i}.ljson"
        path.write_text(json.dumps(d))
        np.testing.assert_array_equal(read_landmarks(path), lm)


def test_write_replaces_existing_and_failed_write_keeps_it(tmp_path):
    path = tmp_path / "a.pts"
    write_landmarks(path, _random_landmarks(0))
    lm1 = _random_landmarks(1)
    write_landmarks(path, lm1)
    np.testing.assert_allclose(read_landmarks(path), lm1, atol=1e-10)
    before = path.read_bytes()
    with pytest.raises(ShapeError, match="landmarks: expected shape"):
        write_landmarks(path, np.zeros((67, 2)))
    assert path.read_bytes() == before and list(tmp_path.iterdir()) == [path]


def _pts(body: str, n_header=68) -> str:
    return f"version: 1\nn_points: {n_header}\n{body}"


def _points_text(n):
    return "".join(f"{i + 1}.5 {2 * i + 1}.25\n" for i in range(n))


@pytest.mark.parametrize("name, text, pattern", [
    ("count.pts", _pts("{\n" + _points_text(67) + "}\n", n_header=67), r"found 67 .*expected 68"),
    ("header.pts", _pts("{\n" + _points_text(67) + "}\n"), r"n_points: 68 but found 67"),
    ("number.pts", _pts("{\n" + _points_text(10) + "1.0 abc\n" + _points_text(57) + "}\n"),
     r"line 14: malformed number"),
    ("fields.pts", _pts("{\n" + _points_text(10) + "1.0 2.0 3.0\n" + _points_text(57) + "}\n"),
     r"line 14: expected two numbers"),
    ("open.pts", _pts(_points_text(68) + "}\n"), r"missing opening brace"),
    ("close.pts", _pts("{\n" + _points_text(68)), r"missing closing brace"),
    ("count.ljson", json.dumps({"version": 2, "landmarks": {"points": [[1, 2]] * 66}, "labels": []}),
     r"found 66 .*expected 68"),
    ("null.ljson", json.dumps({"version": 2, "landmarks": {"points": [[1, 2]] * 5 + [[None, None]] + [[1, 2]] * 62},
                               "labels": []}), r"point 5 is missing"),
    ("number.ljson", json.dumps({"version": 2, "landmarks": {"points": [[1, "x"]] * 68}, "labels": []}),
     r"point 0: malformed number"),
    ("groups.ljson", json.dumps({"version": 3, "groups": {
        g: {"landmarks": {"points": [[1, 2]] * 68}, "labels": []} for g in ("a", "b")}}),
     r"groups \['a', 'b'\]; cannot tell which"),
    ("version.ljson", json.dumps({"version": 7, "points": []}), r"unknown ljson version 7"),
    ("keys.ljson", json.dumps({"version": 2, "points": []}), r"malformed ljson version 2"),
    ("json.ljson", "{not json", r"not valid JSON"),
    ("a.txt", "1 2\n", r"unknown landmark file extension '.txt'"),
])
def test_bad_files(tmp_path, name, text, pattern):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(InputError, match=pattern):
        read_landmarks(path)


def test_hand_written_good_pts_parses_values(tmp_path):
    path = tmp_path / "ok.pts"
    path.write_text(_pts("{\n" + _points_text(68) + "}\n"))
    lm = read_landmarks(path)
    i = np.arange(68)
    np.testing.assert_array_equal(lm, np.stack([i + 0.5, 2 * i + 0.25], axis=1))


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        read_landmarks(tmp_path / "nope.pts")


def test_check_landmarks_names_points_outside():
    lm = np.full((68, 2), 50.0)
    assert check_landmarks(lm, (100, 120, 3)).shape == (68, 2)
    lm[[3, 40], 0] = [-0.6, 119.6]   # just outside the left / right image edges
    lm[7, 1] = 99.4                  # just inside the bottom edge
    with pytest.raises(InputError, match=r"2 point\(s\) outside the 120x100 image.*3 \(-0\.6, 50\.0\), 40 "):
        check_landmarks(lm, (100, 120))
    with pytest.raises(ShapeError, match=r"expected shape \(68, 2\)"):
        check_landmarks(np.zeros((5, 2)), (10, 10))
    with pytest.raises(ShapeError, match="NaN"):
        check_landmarks(np.full((68, 2), np.nan), (10, 10))
