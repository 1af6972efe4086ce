"""Morphing against rendered ground truth (issue 16, must-show), small set.

Two scenes of :mod:`facegeo.testing.morph_scenes` (identities no model was built from, different
expressions, yaws up to 30 deg apart, shaded, textured background, landmarks with 1 px noise),
4 intermediate frames at 256 px. On each scene the 3d method (appearance "full") must beat every
2D baseline by face PSNR (mean over the intermediate frames) and flicker less than each of them,
and beat both ablations (appearance "none" and "temporal") by face PSNR.
The table of all six methods goes to ``morph_ground_truth.md`` in the ``report_dir`` folder; the
full table is ``python benchmarks/eval_morph.py``.
"""

from __future__ import annotations

import pytest

SEEDS = (1000, 1001)
N = 4
SIZE = 256


@pytest.fixture(scope="module")
def corpus():
    from facegeo.corpus import Corpus

    return Corpus.load()


@pytest.mark.slow
@pytest.mark.gl
def test_3d_morph_beats_the_2d_baselines(corpus, report_dir):
    from facegeo.testing.morph_scenes import METHODS, evaluate_scene, make_morph_scene

    c = corpus
    models = c.expression_models()
    lines = ["| scene | " + " | ".join(f"{m} PSNR / SSIM / flicker" for m in METHODS) + " |",
             "|---|" + "---|" * len(METHODS)]
    failures = []
    for seed in SEEDS:
        scene = make_morph_scene(seed, SIZE, faces=c.faces, definition=c.landmarks, noise=1.0)
        res = evaluate_scene(scene, N, models=models, definition=c.landmarks)
        lines.append(f"| {seed} | " + " | ".join(f"{res[m]['psnr_mean']:.2f} / {res[m]['ssim_mean']:.3f} / "
                                                 f"{res[m]['flicker']:.2f}" for m in METHODS) + " |")
        ours = res["3d"]
        for ablation in ("3d_none", "3d_temporal"):   # the appearance optimization earns its place
            if not ours["psnr_mean"] > res[ablation]["psnr_mean"]:
                failures.append(f"scene {seed}: 3d {ours['psnr_mean']:.2f} dB <= {ablation} "
                                f"{res[ablation]['psnr_mean']:.2f} dB")
        for base in ("crossfade", "mesh", "flow"):
            if not ours["psnr_mean"] > res[base]["psnr_mean"]:
                failures.append(f"scene {seed}: 3d {ours['psnr_mean']:.2f} dB <= {base} "
                                f"{res[base]['psnr_mean']:.2f} dB")
            if not ours["flicker"] < res[base]["flicker"]:
                failures.append(f"scene {seed}: 3d flicker {ours['flicker']:.2f} >= {base} {res[base]['flicker']:.2f}")
    (report_dir / "morph_ground_truth.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    assert not failures, "; ".join(failures)


def test_scene_and_scores_are_consistent(corpus):
    """The harness itself (no GL: unlit albedo on the reference rasterizer): the truth's ends are
    the scene's images, the poses keep their limits, and the truth scores perfectly against itself."""
    import numpy as np

    from facegeo.testing.morph_scenes import interpolate_controls, make_morph_scene, score_morph, truth_frames

    scene = make_morph_scene(1003, 96, faces=corpus.faces, definition=corpus.landmarks, shading="albedo",
                             backend="reference")
    yaw = np.degrees([c.yaw for c in scene.cameras])
    assert np.all(np.abs(yaw) <= 30.0 + 1e-9) and 5.0 - 1e-9 <= abs(yaw[1] - yaw[0]) <= 30.0 + 1e-9
    assert scene.expressions[0] != scene.expressions[1]
    truth = truth_frames(scene, [0.0, 0.5, 1.0])
    assert np.array_equal(truth.frames[0], scene.images[0]) and np.array_equal(truth.frames[2], scene.images[1])
    assert truth.masks[1].sum() > 500 and not np.array_equal(truth.frames[1], truth.frames[0])
    perfect = score_morph(truth.frames, truth)
    assert perfect["psnr_mean"] == np.inf and perfect["flicker"] == 0.0
    held = score_morph(np.stack([truth.frames[0]] * 3), truth)      # a morph that never moves
    assert held["psnr_mean"] < 30.0
    noisy = truth.frames.copy()                                      # the right frames, one of them grainy
    grain = np.random.default_rng(0).integers(-20, 21, noisy[1].shape)
    noisy[1] = np.clip(noisy[1].astype(int) + grain, 0, 255).astype(np.uint8)
    assert score_morph(noisy, truth)["flicker"] > 3.0
    mix = interpolate_controls({"smile_left": 1.0}, {"jaw_drop": 0.5}, 0.25)
    assert mix == {"jaw_drop": 0.125, "smile_left": 0.75}
