"""Sample batches to try the engine on: rendered transfer pairs of unseen synthetic identities, and
frame pairs of a real video (landmarks left to the detector). Used by the tests and benchmarks."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_open

__all__ = ["write_rendered_pairs", "write_video_pairs", "write_manifest", "EXPRESSION_PAIRS", "write_track",
           "write_video_excerpt"]

#: (target expression, reference expression) cycled over the rendered pairs.
EXPRESSION_PAIRS = (("neutral", "surprise"), ("neutral", "smile"), ("sadness", "smile"), ("neutral", "fear"),
                    ("anger", "surprise"), ("disgust", "smile"), ("neutral", "asym_smile"), ("sadness", "surprise"))


def write_manifest(path, rows: list[dict], columns) -> Path:
    """Write ``rows`` as a CSV manifest with ``columns`` (paths relative to its folder), atomically."""
    path = Path(path)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: r.get(c, "") for c in columns})
    with atomic_open(path, "w") as fh:
        fh.write(buf.getvalue())
    return path


def _save_png(path: Path, image) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))
    with atomic_open(path, "wb") as fh:
        fh.write(buf.tobytes())


def write_rendered_pairs(folder, n: int, *, seed: int = 9000, size: int = 512, noise: float = 0.5,
                         part: str = "mouth") -> Path:
    """Render ``n`` transfer pairs of unseen identities into ``folder``; returns its ``manifest.csv``.

    Pair ``k``: identity ``sample_identity(seed + k, 0)`` (a seed no corpus identity comes from),
    expressions from :data:`EXPRESSION_PAIRS`, target yaw in [-15, 15] deg and the reference 5-25
    deg apart, pitch in [-8, 8]; landmarks are the renderer's ground truth plus ``noise`` px of
    Gaussian noise (``.pts``). Columns: target, reference, part, target_landmarks, reference_landmarks.
    Needs an offscreen GL backend (shaded renders).
    """
    from ..camera import WeakPerspective
    from ..corpus import Corpus
    from ..landmarks import write_landmarks
    from ..render import render_face
    from ..synth import face_mesh, sample_identity

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    c = Corpus.load()
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(int(n)):
        e1, e2 = EXPRESSION_PAIRS[k % len(EXPRESSION_PAIRS)]
        yaw1 = rng.uniform(-15, 15)
        yaw2 = float(np.clip(yaw1 + rng.choice([-1, 1]) * rng.uniform(5, 25), -30, 30))
        pitches = rng.uniform(-8, 8, 2)
        ident = sample_identity(seed + k, 0)
        row = {"part": part}
        for role, expr, yaw, pitch in (("target", e1, yaw1, pitches[0]), ("reference", e2, yaw2, pitches[1])):
            v, col = face_mesh(ident, expr)
            cam = WeakPerspective(2.4 * size / 512, np.radians(yaw), np.radians(pitch), 0.0, (size - 1) / 2,
                                  size / 2 + 10 * size / 512)
            r = render_face(v, c.faces, col, cam, size, shading="shaded", landmarks=c.landmarks)
            name = f"pair{k:04d}_{role}"
            _save_png(folder / f"{name}.png", r.image)
            write_landmarks(folder / f"{name}.pts", r.landmarks + rng.normal(0, noise, (68, 2)))
            row[role] = f"{name}.png"
            row[f"{role}_landmarks"] = f"{name}.pts"
        rows.append(row)
    return write_manifest(folder / "manifest.csv", rows,
                          ("target", "reference", "part", "target_landmarks", "reference_landmarks"))


def write_video_pairs(video, folder, pairs, *, part: str = "mouth") -> Path:
    """Decode the frames of ``pairs`` ((target index, reference index), ...) from ``video`` into
    ``folder`` as PNG and write a transfer manifest without landmarks (the item runs the
    detector); returns the manifest path."""
    from ..video.io import read_video_frames

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    pairs = [(int(a), int(b)) for a, b in pairs]
    if not pairs:
        raise InputError("pairs: expected at least one (target, reference) frame pair")
    wanted = sorted({i for p in pairs for i in p})
    for i, frame in zip(wanted, read_video_frames(video, wanted)):
        _save_png(folder / f"frame{i:05d}.png", frame)
    rows = [{"target": f"frame{a:05d}.png", "reference": f"frame{b:05d}.png", "part": part} for a, b in pairs]
    return write_manifest(folder / "manifest.csv", rows, ("target", "reference", "part"))


def write_track(path, video, landmarks, fps: float) -> Path:
    """A :class:`facegeo.video.track.Track` of exact ``landmarks (F, 68, 2)`` px (every frame found and a
    key frame) for ``video``, saved to ``path``: the ground-truth track of a rendered clip."""
    from ..video.io import content_hash, probe_video
    from ..video.track import Track

    lm = np.asarray(landmarks, float)
    n = len(lm)
    size = probe_video(video).size
    track = Track(landmarks=lm, raw=lm.copy(), detected=np.ones(n, bool), found=np.ones(n, bool),
                  key_frames=np.arange(n), cuts=[], fps=float(fps), size=size, video_hash=content_hash(video),
                  params={"detector": "ground truth"})
    return track.save(path)


def write_video_excerpt(video, folder, start: int, stop: int, *, name: str = "excerpt") -> Path:
    """Frames ``[start, stop)`` of ``video`` written to ``folder/NAME.mp4`` (for a short real edit)."""
    from ..video.io import probe_video, read_frames, write_video

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return write_video(folder / f"{name}.mp4", read_frames(video, start, stop), probe_video(video).fps)
