"""A rendered target / reference pair of one corpus face as files, for command-line tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_corpus_pair(folder, *, size: int, scale: float, reference_yaw_deg: float, centre_y: float,
                      shading: str = "albedo", backend: str = "auto", identity: str = "id02") -> dict:
    """Render ``identity`` neutral and frontal (target) and surprised at ``reference_yaw_deg``
    (reference) and write ``target.png``, ``reference.png`` and their ``.pts`` landmarks.

    Parameters
    ----------
    folder : str or Path
    size : int, px (square images)
    scale : float, px per mm of the weak-perspective camera
    reference_yaw_deg : float, degrees
    centre_y : float, px: the image row of the model origin (the column is the image centre)
    shading, backend : as in :func:`facegeo.render.render_face`

    Returns
    -------
    dict
        ``target``, ``reference`` (PNG paths) and ``target_pts``, ``reference_pts``.
    """
    from ..camera import WeakPerspective
    from ..corpus import Corpus
    from ..landmarks import write_landmarks
    from ..render import render_face
    from ..viz import save_png

    d = Path(folder)
    c = Corpus.load()
    paths = {}
    for name, expr, yaw in (("target", "neutral", 0.0), ("reference", "surprise", reference_yaw_deg)):
        cam = WeakPerspective(scale, np.radians(yaw), 0, 0, (size - 1) / 2, centre_y)
        r = render_face(c.vertices(identity, expr), c.faces, c.colors(identity, expr), cam, size,
                        shading=shading, landmarks=c.landmarks, backend=backend)
        paths[name] = save_png(d / f"{name}.png", r.image)
        paths[name + "_pts"] = write_landmarks(d / f"{name}.pts", r.landmarks)
    return paths
