"""Video expression edits against ground truth: a small run of ``benchmarks/eval_video_edit.py``.

One unseen corpus identity (test seed 1000) smiling through 40 frames at 144 px, the head turning;
magnify (1.5) and suppress (0.5) over the whole clip, scored against the render of the scaled
trajectory (same cameras) by PSNR / SSIM over the face region. The truth is the fair one
(``TRUTHS["fair"]``: 3 x 3 supersampled, shaded by each frame's surface, teeth behind the lips);
the edits use the closed mouth and the lips (rigid teeth; the DTW edit takes only the mouth from
its source). The oracle fit (true meshes and cameras) isolates the synthesis; the video fit
(mixture kind, 1 px noise + 2 % outliers) is the whole pipeline. Everything renders with the
reference rasterizer (no GL).

Run with ``-s`` to see the table.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("eval_video_edit", ROOT / "benchmarks" / "eval_video_edit.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module          # its dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def rows():
    ev = _bench()
    out = ev.evaluate([1000], model="corpus", frames=40, size=144, fits=("oracle", "video"), kind="mixture",
                      truth="fair", faces="closed", options={"lips": "scene"}, log=lambda m: None)
    print("\n" + ev.table(out))
    return {(r[1], r[2], r[3]): (r[4], r[5]) for r in out}


@pytest.mark.parametrize("alpha", [1.5, 0.5])
def test_oracle_synthesis_beats_doing_nothing_and_the_2d_warp(rows, alpha):
    flow, none, lm2d = rows["oracle", alpha, "flow only"], rows["oracle", alpha, "unedited"], \
        rows["oracle", alpha, "2d landmarks"]
    assert flow[0] > none[0] + 1.0 and flow[1] > none[1]
    assert flow[0] > lm2d[0] and flow[1] > lm2d[1]
    edit = rows["oracle", alpha, "edit"]
    assert edit[1] > 0.9 and np.isfinite(edit[0])


@pytest.mark.parametrize("alpha", [1.5, 0.5])
def test_oracle_dtw_edit_beats_flow_only(rows, alpha):
    # the teeth of another frame's mouth are worth more than resampling it costs
    edit, flow = rows["oracle", alpha, "edit"], rows["oracle", alpha, "flow only"]
    assert edit[0] > flow[0] and edit[1] > flow[1]


@pytest.mark.parametrize("alpha", [1.5, 0.5])
def test_video_fit_edit_beats_the_2d_warp(rows, alpha):
    edit, lm2d = rows["video", alpha, "edit"], rows["video", alpha, "2d landmarks"]
    assert edit[0] > lm2d[0] and edit[1] > lm2d[1]
