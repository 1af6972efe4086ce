"""facegeo.viz: colour wheel, quiver, panels, overlays, PNG writing."""

import cv2
import numpy as np
import pytest

from facegeo.errors import InputError, ShapeError
from facegeo.viz import (color_wheel, draw_landmarks, draw_wireframe, flow_to_color, panel, quiver, save_png,
                         to_rgb)


def _dir_flow(angle_deg, mag=1.0):
    a = np.deg2rad(angle_deg)
    return np.array([[[mag * np.cos(a), mag * np.sin(a)]]])


def test_zero_is_white_and_unit_directions():
    assert flow_to_color(np.zeros((3, 4, 2))).tolist() == [[[255, 255, 255]] * 4] * 3
    right = flow_to_color(_dir_flow(0), 1.0)[0, 0]
    left = flow_to_color(_dir_flow(180), 1.0)[0, 0]
    down = flow_to_color(_dir_flow(90), 1.0)[0, 0]
    up = flow_to_color(_dir_flow(270), 1.0)[0, 0]
    assert right.tolist() == [255, 0, 0]
    assert left[2] > 200 and left[0] < 30  # cyan-blue
    assert down[0] == 255 and down[1] > 150 and down[2] < 30  # orange-yellow (y is down)
    assert up[2] > 200 and up[1] < 30  # blue-violet


def test_hue_follows_direction_continuously():
    angles = np.arange(0, 360, 2.0)
    f = np.stack([np.cos(np.deg2rad(angles)), np.sin(np.deg2rad(angles))], -1)[None]
    col = flow_to_color(f, 1.0)[0].astype(int)
    steps = np.abs(np.diff(np.concatenate([col, col[:1]]), axis=0)).max(1)
    assert steps.max() <= 40  # no jumps around the wheel
    hsv = cv2.cvtColor(col[None].astype(np.uint8), cv2.COLOR_RGB2HSV)[0]
    assert len(np.unique(hsv[:, 0] // 10)) >= 12  # many distinct hues
    assert (hsv[:, 1] > 240).all()  # fully saturated at max magnitude


def test_saturation_and_overflow():
    half = flow_to_color(_dir_flow(0, 0.5), 1.0)[0, 0]
    assert half.tolist() == [255, 128, 128]
    over = flow_to_color(_dir_flow(0, 3.0), 1.0)[0, 0]
    assert over.tolist() == [191, 0, 0]
    f = np.concatenate([_dir_flow(0, 2.0), _dir_flow(90, 1.0)], 1)
    auto = flow_to_color(f)
    assert auto[0, 0].tolist() == [255, 0, 0]  # default max = largest magnitude
    masked = flow_to_color(f, mask=np.array([[False, True]]))
    assert masked[0, 0].tolist() == [0, 0, 0]
    assert color_wheel().shape == (55, 3)
    with pytest.raises(ShapeError):
        flow_to_color(np.zeros((3, 3)))


def test_save_png_round_trip(tmp_path):
    img = np.random.default_rng(1).integers(0, 256, (13, 17, 3), dtype=np.uint8)
    p = save_png(tmp_path / "sub" / "a.png", img)
    back = cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(back, img)
    save_png(tmp_path / "m.png", np.eye(5, dtype=bool))
    assert cv2.imread(str(tmp_path / "m.png"), cv2.IMREAD_GRAYSCALE)[2, 2] == 255
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.png", "sub"]  # no temporary files left
    assert [x.name for x in (tmp_path / "sub").iterdir()] == ["a.png"]


def test_panel_and_labels():
    a = np.zeros((20, 30, 3), np.uint8)
    b = np.full((10, 15), 255, np.uint8)
    out = panel([a, b], ["A", "B"], pad=4)
    assert out.dtype == np.uint8 and out.shape[1] == 30 + 15 + 3 * 4
    assert out.shape[0] > 24
    assert (out[:, :4] == 255).all()
    dark_text = (out[: out.shape[0] - 24].min(-1) < 100).sum()
    assert dark_text > 0  # labels drawn in the header
    with pytest.raises(InputError):
        panel([a, b], ["only one"])
    with pytest.raises(InputError):
        panel([])


def test_quiver_draws_only_where_asked():
    img = np.zeros((64, 64), np.uint8)
    flow = np.zeros((64, 64, 2))
    flow[..., 0] = 6
    mask = np.zeros((64, 64), bool)
    mask[:, :32] = True
    out = quiver(img, flow, step=16, mask=mask)
    assert out.shape == (64, 64, 3)
    assert out[:, :32, 0].sum() > 0
    assert out[:, 40:].sum() == 0
    with pytest.raises(InputError):
        quiver(img, flow, step=0)
    with pytest.raises(ShapeError):
        quiver(img, flow[:10])


def test_landmarks_and_wireframe():
    img = np.zeros((40, 40, 3), np.uint8)
    out = draw_landmarks(img, [[10, 10], [30, 20]], color=(0, 255, 0), radius=2)
    assert out[10, 10].tolist() == [0, 255, 0] and out[20, 30].tolist() == [0, 255, 0]
    assert img.sum() == 0  # input untouched
    v = np.array([[5.0, 5.0, 0.0], [35.0, 5.0, 0.0], [5.0, 35.0, 0.0]])
    wf = draw_wireframe(img, v, [[0, 1, 2]], color=(255, 0, 0))
    assert wf[5, 20, 0] > 100 and wf[20, 5, 0] > 100 and wf[20, 20, 0] > 100 and wf[12, 12].sum() == 0
    assert to_rgb(np.ones((2, 2), np.float32)).tolist() == [[[255] * 3] * 2] * 2
