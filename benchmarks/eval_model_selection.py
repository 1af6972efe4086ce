"""Model selection on real frames (issue 13): does ``facegeo fit`` tell a neutral face from a smile?

Data: the frames of ``<shared data>/video/franck.webm`` listed in
``benchmarks/data/franck_expression_labels.json``, hand-labelled by eye as clearly ``neutral`` or
clearly ``smile`` (the file's note says how they were chosen). Landmarks: facegeo's detector
(:func:`facegeo.landmarks.detect.detect_landmarks`, dlib, largest face). Fit: what ``facegeo fit``
runs by default: :func:`facegeo.fit.fit_single` over the corpus's per-expression models with the
"corpus" family defaults; ``model_errors`` holds every model's landmark RMS.

Split: within each label, frames in time order go alternately to validation (1st, 3rd, ...) and
test (2nd, 4th, ...); neighbouring frames are 1-2 s apart, so the halves are not independent.
Rules, each scored as the fraction of frames whose label it gets right (a chosen ``smile`` or
``asym_smile`` counts as smile, ``neutral`` as neutral, any other expression is wrong for both):

- ``as stored``: ``facegeo fit``'s own choice: neutral unless another model's RMS beats it by more
  than :data:`facegeo.fit.defaults.REAL_FACE_NEUTRAL_MARGIN` landmark radii
  (:func:`facegeo.fit.single.select_model`);
- ``smallest RMS``: the library's default selection (``neutral_margin=None``);
- ``neutral margin``: the margin chosen here on validation (the middle of the widest interval of
  best validation accuracy; the stored value is this choice), scored on test;
- ``smile margin``: a two-class rule for comparison: smile when ``rms(neutral) - min(rms(smile),
  rms(asym_smile))`` divided by the outer eye-corner distance exceeds a threshold chosen on validation.

Run::

    python benchmarks/eval_model_selection.py [--labels benchmarks/data/franck_expression_labels.json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout

from facegeo.paths import shared_data_dir  # noqa: E402

LABELS = Path(__file__).resolve().parent / "data" / "franck_expression_labels.json"
SMILES = ("smile", "asym_smile")
"""Corpus expression models that count as a smile."""


def split(labels: dict) -> tuple[list[int], list[int]]:
    """``(validation frames, test frames)``: per label, time-ordered frames alternately to each."""
    val, test = [], []
    for label in sorted(set(labels.values())):
        frames = sorted(int(f) for f, v in labels.items() if v == label)
        val += frames[0::2]
        test += frames[1::2]
    return sorted(val), sorted(test)


def selection_label(model_name: str) -> str | None:
    """``"smile"``, ``"neutral"`` or None (another expression) for the fit's chosen model."""
    return "smile" if model_name in SMILES else ("neutral" if model_name == "neutral" else None)


def smile_margin(model_errors: dict, landmarks: np.ndarray) -> float:
    """``(rms neutral - smallest smile rms) / outer eye-corner distance``: positive when a smile model fits better."""
    iod = float(np.linalg.norm(landmarks[36] - landmarks[45]))
    return (model_errors["neutral"] - min(model_errors[s] for s in SMILES)) / iod


def choose_threshold(margins: np.ndarray, is_smile: np.ndarray) -> tuple[float, float]:
    """``(threshold, validation accuracy)``: the middle of the widest run of cut points of best accuracy."""
    cuts = np.sort(margins)
    mids = np.concatenate([[cuts[0] - 1e-3], (cuts[:-1] + cuts[1:]) / 2, [cuts[-1] + 1e-3]])
    acc = np.array([np.mean((margins > t) == is_smile) for t in mids])
    best = np.flatnonzero(acc == acc.max())
    runs = np.split(best, np.flatnonzero(np.diff(best) > 1) + 1)      # consecutive cut points
    run = max(runs, key=lambda r: mids[r[-1]] - mids[r[0]])
    return float((mids[run[0]] + mids[run[-1]]) / 2), float(acc.max())


def neutral_excess(model_errors: dict, landmarks: np.ndarray) -> float:
    """``(rms(neutral) - smallest rms) / landmark radius``: how much better than neutral the best model
    fits (0 when neutral is best), in the units of :func:`facegeo.fit.single.select_model`'s margin."""
    from facegeo.validate import point_spread

    return (model_errors["neutral"] - min(model_errors.values())) / float(np.hypot(*point_spread(landmarks)))


def choose_margin(excess: np.ndarray, best: list, truth: list) -> tuple[float, float]:
    """``(margin, validation accuracy)`` of "neutral unless the best model beats it by more than
    margin": the middle of the widest run of best accuracy over the cut points of ``excess``."""
    cuts = np.sort(np.unique(np.concatenate([[0.0], excess])))
    mids = np.concatenate([(cuts[:-1] + cuts[1:]) / 2, [cuts[-1] + 1e-3]]) if len(cuts) > 1 else cuts + 1e-3
    acc = np.array([np.mean([("neutral" if e <= m else selection_label(b)) == t for e, b, t in zip(excess, best, truth)])
                    for m in mids])
    top = np.flatnonzero(acc == acc.max())
    runs = np.split(top, np.flatnonzero(np.diff(top) > 1) + 1)
    run = max(runs, key=lambda r: mids[r[-1]] - mids[r[0]])
    print(f"validation accuracy {acc.max():.3f} for neutral margins from {cuts[run[0]]:.5f} to "
          f"{cuts[min(run[-1] + 1, len(cuts) - 1)]:.5f} landmark radii")
    return float((mids[run[0]] + mids[run[-1]]) / 2), float(acc.max())


def fit_frames(video: Path, frames: list[int]) -> dict:
    """``frame -> (model_name, model_errors, landmarks (68, 2))`` of ``facegeo fit``'s default fit (corpus models,
    :data:`facegeo.fit.defaults.REAL_FACE_NEUTRAL_MARGIN`)."""
    from facegeo.corpus import corpus_models
    from facegeo.fit import fit_single
    from facegeo.fit.defaults import REAL_FACE_NEUTRAL_MARGIN
    from facegeo.video.io import read_video_frames
    from facegeo.landmarks.detect import detect_landmarks

    models, _, definition = corpus_models()
    out = {}
    for f, image in zip(frames, read_video_frames(video, frames)):
        x = detect_landmarks(image)
        r = fit_single(x, models, definition, neutral_margin=REAL_FACE_NEUTRAL_MARGIN)   # as ``facegeo fit``
        out[f] = (r.model_name, r.model_errors, x)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--labels", type=Path, default=LABELS, help="hand labels (JSON: labels frame -> neutral|smile)")
    p.add_argument("--data", type=Path, default=None, help="shared data folder (default: facegeo.paths)")
    args = p.parse_args(argv)
    data = args.data or shared_data_dir()
    spec = json.loads(args.labels.read_text())
    video = (data / spec["video"].split()[0]) if data is not None else None
    if video is None or not video.is_file():
        print("shared data (video/franck.webm) not found: set FACEGEO_DATA", file=sys.stderr)
        return 2
    labels = {int(f): v for f, v in spec["labels"].items()}
    val, test = split(spec["labels"])
    fits = fit_frames(video, sorted(labels))
    counts = {}
    for f in sorted(labels):
        name, errors, x = fits[f]
        counts.setdefault((labels[f], name), []).append(f)
        print(f"frame {f:5d} {labels[f]:<8} chose {name:<11} margin {smile_margin(errors, x):+.4f}  "
              + " ".join(f"{k} {v:.2f}" for k, v in sorted(errors.items(), key=lambda t: t[1])[:3]))
    print("\nchosen model per label (all frames): "
          + "; ".join(f"{lab} -> {name}: {len(fr)}" for (lab, name), fr in sorted(counts.items())))
    rows = []
    for part, frames in (("validation", val), ("test", test)):
        sel = np.mean([selection_label(fits[f][0]) == labels[f] for f in frames])
        rows.append((part, frames, sel))
    margins = {f: smile_margin(fits[f][1], fits[f][2]) for f in labels}
    is_smile = lambda frames: np.array([labels[f] == "smile" for f in frames])
    t, val_acc = choose_threshold(np.array([margins[f] for f in val]), is_smile(val))
    test_acc = float(np.mean((np.array([margins[f] for f in test]) > t) == is_smile(test)))
    # the margin of fit_single's model selection, chosen on validation from the raw RMS of every model
    excess = {f: neutral_excess(fits[f][1], fits[f][2]) for f in labels}
    raw_best = {f: min(fits[f][1], key=fits[f][1].get) for f in labels}
    m, m_val = choose_margin(np.array([excess[f] for f in val]), [raw_best[f] for f in val], [labels[f] for f in val])
    with_raw = lambda frames: float(np.mean([selection_label(raw_best[f]) == labels[f] for f in frames]))
    with_m = lambda frames: float(np.mean([("neutral" if excess[f] <= m else selection_label(raw_best[f])) == labels[f]
                                           for f in frames]))
    n_s = lambda frames: int(is_smile(frames).sum())
    print(f"\n| rule | validation ({len(val)} frames, {n_s(val)} smiles) | test ({len(test)} frames, {n_s(test)} smiles) |")
    print("|---|---|---|")
    print(f"| facegeo fit's model selection, as stored (smile / asym_smile = smile) | {rows[0][2]:.3f} | {rows[1][2]:.3f} |")
    print(f"| smallest RMS (no neutral margin) | {with_raw(val):.3f} | {with_raw(test):.3f} |")
    print(f"| neutral unless beaten by > {m:.5f} landmark radii (margin chosen on validation) | {m_val:.3f} | "
          f"{with_m(test):.3f} |")
    print(f"| margin > {t:+.4f} eye-corner distances (threshold chosen on validation) | {val_acc:.3f} | {test_acc:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
