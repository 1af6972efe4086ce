"""Rendered talking-face clips as ``facegeo batch edit-video`` inputs: mp4 files with their
ground-truth tracks and a manifest of edits (used by tests/test_batch_video.py and
benchmarks/bench_batch.py --video-edit). Here, above :mod:`facegeo.batch`, because it renders
with :mod:`facegeo.testing.video_scenes`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["EDIT_ROWS", "write_rendered_clips"]

#: The edits cycled over the rendered clips of :func:`write_rendered_clips` (manifest columns of
#: ``facegeo batch edit-video``; ranges are fractions of the clip, filled in per clip).
EDIT_ROWS = ({"magnify": "1.5"}, {"suppress": "0.3", "range": (0.25, 0.85)}, {"magnify": "1.8", "range": (0.2, 0.8)},
             {"replace": (0.3, 0.7), "with": 0.1})


def _edit_row(k: int, frames: int) -> dict:
    row = {}
    for col, v in EDIT_ROWS[k % len(EDIT_ROWS)].items():
        if isinstance(v, tuple):
            v = f"{int(round(v[0] * frames))}:{int(round(v[1] * frames))}"
        elif col == "with":
            v = str(int(round(v * frames)))
        row[col] = v
    return row


def write_rendered_clips(folder, n: int, *, frames: int = 24, size: int = 128, seed: int = 1000,
                         fps: float = 25.0) -> Path:
    """Render ``n`` talking-face clips (:func:`facegeo.testing.video_scenes.make_video_scene`, seeds
    ``seed + k``, albedo on a coloured background, the exact reference rasterizer: no GL) into
    ``folder`` as ``clipNNN.mp4`` with their ground-truth tracks ``clipNNN.npz``; returns the
    ``manifest.csv`` of ``facegeo batch edit-video`` (edits cycled from :data:`EDIT_ROWS`)."""
    from ..batch.samples import write_manifest, write_track
    from ..video.io import write_video
    from .video_scenes import make_video_scene, render_video_scene

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for k in range(int(n)):
        scene = make_video_scene(seed + k, frames=frames, size=size)
        bg = tuple(int(c) for c in np.random.default_rng(seed + k).integers(30, 160, 3))
        video = write_video(folder / f"clip{k:03d}.mp4", render_video_scene(scene, background=bg,
                                                                           backend="reference"), fps)
        write_track(folder / f"clip{k:03d}.npz", video, scene.landmarks, fps)
        rows.append({"video": video.name, "track": f"clip{k:03d}.npz", **_edit_row(k, frames)})
    return write_manifest(folder / "manifest.csv", rows, ("video", "track", *sorted({c for r in EDIT_ROWS for c in r})))


