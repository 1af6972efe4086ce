"""The video fit against ground truth (issue 15): a reduced run of ``benchmarks/eval_video_fit.py``.

One test clip per model (seed 1000, never a validation seed): the corpus with the ``smile``
trajectory and the Surrey Face Model with the ``mixed`` one, 40 frames at 256 px, the exact
landmarks plus 1 px noise and 2 % outliers of 15 px (:mod:`facegeo.testing.video_scenes`). Each is
fitted with the family's default kind by the video fit (Algorithm 8), by one-photo fits of every
frame, and with the identity of the first frame held (Dale et al.), through
:func:`facegeo.testing.video_scenes.fit_clip`. The video fit must have the lowest mesh error and the
lowest temporal jitter (mm), and its jitter must stay within a small multiple of the true motion's.
The table goes to ``video_fit_ground_truth.md`` in the ``report_dir`` folder.
"""

import numpy as np
import pytest

from facegeo.fit.defaults import VIDEO_KIND
from facegeo.testing.video_scenes import CLIP_METHODS, clip_metrics, fit_clip, make_video_scene, noisy_track

pytestmark = pytest.mark.slow

CASES = (("corpus", "smile"), ("sfm", "mixed"))
FRAMES = 40


def _models(name):
    from facegeo.fit.video import tensor_of_models

    if name == "corpus":
        from facegeo.corpus import corpus_models

        models, _, definition = corpus_models()
        sfm = None
    else:
        from facegeo.models.sfm import load_sfm, sfm_dir

        if sfm_dir() is None:
            pytest.skip("Surrey Face Model data not found")
        sfm = load_sfm(n_identities=64)
        models, definition = sfm.expression_models, sfm.landmarks
    return models, tensor_of_models(models), definition, sfm


@pytest.fixture(scope="module", params=CASES, ids=["-".join(c) for c in CASES])
def scores(request, report_dir):
    name, trajectory = request.param
    models, tensor, definition, sfm = _models(name)
    scene = make_video_scene(1000, name, frames=FRAMES, trajectory=trajectory, sfm=sfm)
    x = noisy_track(scene, sigma=1.0, outlier_rate=0.02)
    kind = VIDEO_KIND[name]
    out = {m: clip_metrics(fit_clip(m, kind, x, models, tensor, definition, family=name)[0], scene)
           for m in CLIP_METHODS}
    lines = [f"## {name} / {trajectory} / {kind} ({FRAMES} frames, 1 px + 2 % outliers)", "",
             "| method | mesh mm | expr mm | jitter mm |", "|---|---|---|---|"]
    lines += [f"| {m} | {o['mesh']:.3f} | {o['expr']:.3f} | {o['jitter']:.4f} |" for m, o in out.items()]
    lines.append(f"| truth | | | {out['video']['truth']:.4f} |")
    path = report_dir / "video_fit_ground_truth.md"
    with open(path, "a") as fh:
        fh.write("\n".join(lines) + "\n\n")
    print("\n".join(lines))
    return out


def test_video_fit_has_the_lowest_mesh_error(scores):
    for method in ("per-frame", "first-frame"):
        assert scores["video"]["mesh"] < scores[method]["mesh"], method


def test_video_fit_has_the_lowest_jitter(scores):
    for method in ("per-frame", "first-frame"):
        assert scores["video"]["jitter"] < scores[method]["jitter"], method
    assert scores["video"]["jitter"] < 3.0 * scores["video"]["truth"]
    assert np.isfinite(scores["video"]["expr"])
