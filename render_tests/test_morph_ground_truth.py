"""Morphing against rendered ground truth (issue 16, must-show), small set.

Two scenes of :mod:`facegeo.testing.morph_scenes` (identities no model was built from, different
expressions, yaws up to 30 deg apart, shaded, textured background, landmarks with 1 px noise),
4 intermediate frames at 256 px. On each scene the 3d method (appearance "full") must beat every
2D baseline by face PSNR (mean over the intermediate frames) and flicker less than each of them.
The table of all six methods goes to ``morph_ground_truth.md`` in the ``report_dir`` folder; the
full table is ``python benchmarks/eval_morph.py``.
"""

from __future__ import annotations

import pytest

SEEDS = (1000, 1001)
N = 4
SIZE = 256


@pytest.mark.slow
@pytest.mark.gl
def test_3d_morph_beats_the_2d_baselines(report_dir):
    from facegeo.corpus import Corpus
    from facegeo.testing.morph_scenes import METHODS, evaluate_scene, make_morph_scene

    c = Corpus.load()
    models = c.expression_models()
    lines = ["| scene | " + " | ".join(f"{m} PSNR / flicker" for m in METHODS) + " |", "|---|" + "---|" * len(METHODS)]
    failures = []
    for seed in SEEDS:
        scene = make_morph_scene(seed, SIZE, faces=c.faces, definition=c.landmarks, noise=1.0)
        res = evaluate_scene(scene, N, models=models, definition=c.landmarks)
        lines.append(f"| {seed} | " + " | ".join(f"{res[m]['psnr_mean']:.2f} / {res[m]['flicker']:.2f}"
                                                 for m in METHODS) + " |")
        ours = res["3d"]
        for base in ("crossfade", "mesh", "flow"):
            if not ours["psnr_mean"] > res[base]["psnr_mean"]:
                failures.append(f"scene {seed}: 3d {ours['psnr_mean']:.2f} dB <= {base} {res[base]['psnr_mean']:.2f} dB")
            if not ours["flicker"] < res[base]["flicker"]:
                failures.append(f"scene {seed}: 3d flicker {ours['flicker']:.2f} >= {base} {res[base]['flicker']:.2f}")
    (report_dir / "morph_ground_truth.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    assert not failures, "; ".join(failures)
