"""Train the packaged eye-centre model (multiscale sparse dictionaries) on rendered and real eyes.

    python scripts/train_eye_model.py [--out facegeo/localize/data/eye_model.npz] [--seed 0]
    python scripts/train_eye_model.py --select     # compare training mixes on validation
    python scripts/train_eye_model.py --real franck=2,cap12=2    # + real eyes from the videos
    python scripts/train_eye_model.py --set-params    # only write DEFAULTS' sparsity and gate into --out

Rendered training faces: identities 0 .. TRAIN_IDENTITIES-1 of the generator seed TRAIN_SEED, 2
renders each (random gaze, lids, pose, lighting; :mod:`facegeo.localize.eyes_synth`), landmarks
with 2 % IOD noise, truth = the projected pupil centres. Real training eyes: :data:`VIDEOS` frames
spread evenly over franck.webm and cap12_edit.webm (read from ``../shared/data`` at training time
only), dlib's landmarks, truth = the mean of dlib's six eye-contour points of each eye (a stand-in:
the videos have no annotated pupils), :data:`REAL` noisy-landmark copies of each frame. No
horizontally flipped copies: the left eye is read in the mirror image of the right eye's frame,
so a flipped face shows the dictionaries the very patches its unflipped other eye does
(``tests/test_eyes.py::test_a_flipped_face_gives_the_same_patches``). The 6 annotated photos of
``../shared/data/faces`` are never trained on: they are the real test set of
``benchmarks/eval_eyes.py``.

The same arguments give the same model (seeded rendering, noise, augmentation and K-SVD); renders
and detected frames are cached in ``--cache``. ``--select`` trains each mix of :data:`VARIANTS` on
the rendered training faces plus franck frames and scores it on cap12 frames (another person and
camera) and on the rendered validation seed (VAL_SEED), never on a test set; the packaged model
takes the chosen mix with both videos.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from facegeo.localize.eyes import GATE_RADIUS, GATE_RATIO   # chosen by benchmarks/eval_eyes.py --select-gate

DEFAULTS = {"spacing": (3.2, 2.0, 1.2, 0.7), "patch_shape": (12, 16), "grid": (7, 5), "atoms": 12,
            "sparsity": 2, "bandwidth": 1.0, "iterations": 1, "augment": 1, "ksvd_iterations": 4, "max_patches": 200,
            "gate_ratio": GATE_RATIO, "gate_radius": GATE_RADIUS}
# Session 6 (rendered eyes only; 120 training faces, 60 validation faces) chose "4 scales" (mean d_eye
# 0.0143 against 0.0164 for the 3-scale (2.4, 1.4, 0.8), 0.0147 with 24 atoms, 0.0200 with 14x20
# patches); the localisation parameters (sparsity 8, bandwidth 1.0, 1 step per scale) are the best
# of benchmarks/eval_eyes.py --split val --select on that model. Session 11 (issue 17's speed): on
# the packaged model with its gate, the --select-gate objective is flat in the sparsity (1, 2, 5:
# 95.83 % / 99.88 % / 0.02536-0.02539; 3, 4, 8: 95.71 %, one franck frame of 200 fewer; eval_eyes.py
# --split val --select-gate --sparsity K); 2 (tied with 1 to the last digit) keeps a code of more
# than one atom at about a fifth of the OMP time of 8.
REAL = {"franck": 0, "cap12": 0}
"""Real training eyes of the packaged model: noisy-landmark copies of every video frame of
:data:`VIDEOS` (0 = left out). ``--select`` (below) kept them out; ``--real franck=2,cap12=2``
trains the mix that was measured beside it."""
# --select trains on the rendered training faces plus franck frames only, and scores on cap12 frames
# (another person, another camera) and the rendered validation seed; the packaged model then takes
# the chosen mix with both videos. Each variant: (training-parameter changes, franck copies).
VARIANTS = {
    "rendered only": ({}, 0),
    "rendered + franck x2": ({}, 2),
    "franck x2 only": ({}, -2),
    "rendered + franck x6": ({}, 6),
}


# Real eyes from the two videos (../shared/data/video): frames spread evenly over each clip, dlib's 68
# landmarks, stand-in truth = mean of dlib's six eye-contour points of each eye (the videos have no
# annotated pupils; the real test photos use the same stand-in on their annotations). The 6 photos in
# ../shared/data/faces are never used here: they stay the test set.
VIDEOS = {"franck": ("video/franck.webm", 4998, 200), "cap12": ("video/cap12_edit.webm", 1316, 160)}
"""name -> (file under the shared data folder, decodable frames, frames taken by default)."""


def real_eye_frames(name, cache="out/eyes_cache", frames=None):
    """Face crops of ``frames`` frames spread over the video ``name`` of :data:`VIDEOS`, with dlib's landmarks.

    Returns
    -------
    list of (image (h, w, 3) uint8 RGB, landmarks (68, 2) px in the crop, centres (2, 2) px)
        Frames where dlib finds no face are left out. Cached in ``cache`` (``.npz``, written atomically).
    """
    from facegeo.fileio import atomic_open
    from facegeo.landmarks import detect_landmarks
    from facegeo.localize.pdm import eye_centres
    from facegeo.paths import shared_data_dir
    from facegeo.video.io import read_video_frames

    rel, total, default_n = VIDEOS[name]
    n = default_n if frames is None else int(frames)
    path = Path(cache) / f"real_{name}_{n}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            return [(z[f"image_{j}"], z["landmarks"][j], z["centres"][j]) for j in range(len(z["landmarks"]))]
    video = Path(shared_data_dir()) / rel
    idx = np.unique(np.linspace(0, total - 1, n).round().astype(int))
    out, kept = [], []
    for i, frame in zip(idx, read_video_frames(video, idx)):
        try:
            lm = detect_landmarks(frame)
        except Exception:   # no face in this frame (dlib raises InputError)
            continue
        h, w = frame.shape[:2]
        lo, hi = lm.min(0), lm.max(0)
        pad = 0.4 * (hi - lo)
        x0, y0 = np.maximum(np.floor(lo - pad).astype(int), 0)
        x1, y1 = np.minimum(np.ceil(hi + pad).astype(int), (w, h))
        crop = np.ascontiguousarray(frame[y0:y1, x0:x1])
        lmc = lm - (x0, y0)
        out.append((crop, lmc, eye_centres(lmc)))
        kept.append(int(i))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as fh:
        np.savez_compressed(fh, landmarks=np.array([o[1] for o in out]), centres=np.array([o[2] for o in out]),
                            frames=np.array(kept), **{f"image_{j}": o[0] for j, o in enumerate(out)})
    return out


def noisy_copies(frames, copies, noise=0.02, seed=0):
    """``copies`` copies of every real frame with Gaussian landmark noise (``noise`` x IOD per point),
    as the rendered training faces get; the stand-in centres stay those of the clean landmarks."""
    rng = np.random.default_rng(seed)
    out = []
    for image, lm, ctr in frames:
        iod = float(np.linalg.norm(ctr[0] - ctr[1]))
        out += [(image, lm + rng.normal(0.0, noise * iod, lm.shape), ctr) for _ in range(int(copies))]
    return out


def set_params(path, **params):
    """Write localisation parameters (default: DEFAULTS' ``sparsity``, ``gate_ratio``, ``gate_radius``)
    into the model file ``path`` and keep every other array as it is (no re-quantised atoms: the
    dictionaries stay bit for bit the trained ones)."""
    from facegeo.fileio import atomic_open
    from facegeo.localize.eyes import load_eye_model

    params = params or {k: DEFAULTS[k] for k in ("sparsity", "gate_ratio", "gate_radius")}
    load_eye_model(path)                      # a facegeo eye model, or InputError
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in params.items():
        if k not in ("sparsity", "bandwidth", "iterations", "gate_ratio", "gate_radius"):
            raise ValueError(f"set_params: {k!r} is not a localisation parameter")
        arrays[k] = np.int64(v) if k in ("sparsity", "iterations") else np.float64(v)
    with atomic_open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return Path(path)


def _train(samples, params, seed):
    from facegeo.localize.eyes import train_eye_model

    return train_eye_model(samples, seed=seed, **params)


def _score(model, samples):
    from facegeo.localize.eyes import d_eye, locate_eye_centres

    e = np.array([d_eye(locate_eye_centres(im, lm, model=model)[0], c) for im, lm, c in samples])
    return [float(np.mean(e < t)) for t in (0.05, 0.10, 0.25)] + [float(np.median(e)), float(e.mean())]


def _rendered(samples):
    return [(s.image, s.landmarks, s.centres) for s in samples]


def training_set(cache, identities, real, seed=0):
    """The rendered training faces plus ``real[name]`` noisy copies of every frame of each video."""
    from facegeo.localize import eyes_synth as es

    data = _rendered(es.cached_eye_samples(cache, es.TRAIN_SEED, identities, 2))
    for k, (name, copies) in enumerate(real.items()):
        if copies:
            data += noisy_copies(real_eye_frames(name, cache), copies, seed=seed + 1 + k)
    return data


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "facegeo/localize/data/eye_model.npz"))
    ap.add_argument("--cache", default="out/eyes_cache")
    ap.add_argument("--seed", type=int, default=0, help="augmentation, landmark-noise and K-SVD seed")
    ap.add_argument("--identities", type=int, default=None, help="training identities (default TRAIN_IDENTITIES)")
    ap.add_argument("--select", action="store_true", help="compare VARIANTS on validation (cap12 frames, VAL_SEED)")
    ap.add_argument("--real", default=None, metavar="NAME=COPIES,...",
                    help="real training eyes, copies per video frame (default REAL), e.g. franck=2,cap12=2")
    ap.add_argument("--only", default=None, help="with --select: comma-separated VARIANTS names (default all)")
    ap.add_argument("--report", default="out/benchmarks/train_eye_select.md")
    ap.add_argument("--set-params", action="store_true",
                    help="only write DEFAULTS' sparsity, GATE_RATIO and GATE_RADIUS into the model file --out (no training)")
    args = ap.parse_args(argv)
    if args.set_params:
        path = set_params(args.out)
        print(f"wrote sparsity {DEFAULTS['sparsity']} and the gate (ratio {GATE_RATIO}, radius {GATE_RADIUS}) into {path}")
        return 0

    from facegeo.fileio import write_report
    from facegeo.localize import eyes_synth as es

    n = es.TRAIN_IDENTITIES if args.identities is None else args.identities
    if args.select:
        val_real = noisy_copies(real_eye_frames("cap12", args.cache), 1, seed=args.seed + 100)
        val_rend = _rendered(es.cached_eye_samples(args.cache, es.VAL_SEED, es.VAL_IDENTITIES, 2))
        lines = [f"## eye model training variants: {n} rendered training identities x 2 (seed {es.TRAIN_SEED}) "
                 f"plus franck frames; validation: {len(val_real)} cap12 frames (dlib landmarks + 2 % IOD noise, "
                 f"truth = dlib's eye-contour mean) and {len(val_rend)} rendered faces (seed {es.VAL_SEED})", "",
                 "| variant | cap12 < 0.05 | < 0.10 | < 0.25 | median | mean | rendered < 0.05 | < 0.10 | median "
                 "| train s |", "|---|---|---|---|---|---|---|---|---|---|"]
        names = list(VARIANTS) if args.only is None else [v.strip() for v in args.only.split(",")]
        for name in names:
            change, copies = VARIANTS[name]
            t = time.perf_counter()
            data = training_set(args.cache, n if copies >= 0 else 0, {"franck": abs(copies)}, args.seed)
            model = _train(data, {**DEFAULTS, **change}, args.seed)
            dt = time.perf_counter() - t
            a, b = _score(model, val_real), _score(model, val_rend)
            lines.append(f"| {name} | " + " | ".join(f"{100 * x:.1f} %" for x in a[:3])
                         + f" | {a[3]:.4f} | {a[4]:.4f} | "
                         + " | ".join(f"{100 * x:.1f} %" for x in b[:2]) + f" | {b[3]:.4f} | {dt:.0f} |")
            print(lines[-1], file=sys.stderr)
        write_report(args.report, "\n".join(lines) + "\n")
        return 0
    real = dict(REAL) if args.real is None else {k: int(v) for k, v in (x.split("=") for x in args.real.split(","))}
    real = {k: c for k, c in real.items() if c}
    t = time.perf_counter()
    data = training_set(args.cache, n, real, args.seed)
    model = _train(data, DEFAULTS, args.seed)
    model = model.with_params(info={**model.info, "train_seed": str(es.TRAIN_SEED), "train_identities": str(n),
                                    "rendered_faces": str(2 * n),
                                    "real": ", ".join(f"{k} {VIDEOS[k][2]} frames x {c}" for k, c in real.items()),
                                    "real_truth": "mean of dlib's six eye-contour points (stand-in)"})
    path = model.save(args.out)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB, {len(data)} training faces, "
          f"trained in {time.perf_counter() - t:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
