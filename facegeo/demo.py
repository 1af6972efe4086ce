"""The main job on the embedded default (the synthetic corpus, no downloads): its pictures.

The command ``facegeo demo --out DIR`` (:mod:`facegeo.cli.demo`) writes, into DIR:

- ``contact_sheet.png``: the first 16 corpus identities (rows; ``--sheet-identities``, 0 = all)
  x expressions (columns), shaded, frontal, plus a column "eyes closed*" from the generator
  (lids closed; not a corpus expression);
- ``contact_sheet_albedo.png``: the same, unlit albedo;
- ``posed_*.png``: a few posed scenes with the ground-truth landmarks drawn on them;
- ``inspect_neutral_smile.png``: pyvista view of neutral vs smile (displacement as colour);
- ``transfer_panel.png``: mouth transfer between two renders of an identity no model was built
  from (target neutral and frontal, reference open-mouthed and turned), beside the ground truth
  and the 2D baseline, with PSNR against the truth.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

SHEET_IDENTITIES = 16      # contact-sheet rows by default (the corpus has more: a 64-row sheet is 8k px tall)
POSES_DEG = [(0, 0, 0), (-30, 0, 0), (30, 10, 0), (20, -15, 8)]


def label_grid(images, row_labels, col_labels, *, pad: int = 4) -> np.ndarray:
    """Tile ``images[r][c]`` (each ``(h, w, 3)`` uint8, same size) into one labelled uint8 image."""
    import cv2

    rows, cols = len(images), len(images[0])
    h, w = images[0][0].shape[:2]
    left = 12 + 9 * max(len(s) for s in row_labels)
    top = 28
    sheet = np.full((top + rows * (h + pad), left + cols * (w + pad), 3), 255, np.uint8)
    for c, name in enumerate(col_labels):
        cv2.putText(sheet, name, (left + c * (w + pad) + 4, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for r in range(rows):
        y = top + r * (h + pad)
        cv2.putText(sheet, row_labels[r], (4, y + h // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        for c in range(cols):
            x = left + c * (w + pad)
            sheet[y:y + h, x:x + w] = images[r][c]
    return sheet


EYES_CLOSED = {"lid_close_left": 1.0, "lid_close_right": 1.0}


def contact_sheet(corpus, *, size: int = 128, shading: str = "shaded", backend: str = "auto",
                  identities=None, eyes_closed: bool = True, progress: bool = True) -> np.ndarray:
    """Render every (identity, expression) of ``corpus`` frontally; returns the labelled sheet (uint8 RGB).

    All cells share one camera (the mean neutral face framed at ``fill=0.9``), so sizes compare.
    With ``eyes_closed`` a last column shows each identity with both lids closed, made by the
    generator from the identity's parameters (not a corpus expression; labelled with a star).
    """
    from .camera import framing_camera
    from .render import render_face
    from .synth import IdentityParams, face_mesh

    identities = list(identities or corpus.identities)
    mean_neutral = np.mean([corpus.vertices(i, "neutral") for i in identities], axis=0)
    camera = framing_camera(mean_neutral, size, fill=0.9)
    rows = []
    for k, ident in enumerate(identities):
        row = []
        for expr in corpus.expressions:
            r = render_face(corpus.vertices(ident, expr), corpus.faces, corpus.colors(ident, expr),
                            camera, size, shading=shading, backend=backend, background=(255, 255, 255))
            row.append(r.image)
        if eyes_closed:
            params = IdentityParams.from_json(corpus.metadata["identity_params"][ident])
            v, col = face_mesh(params, EYES_CLOSED)
            row.append(render_face(v, corpus.faces, col, camera, size, shading=shading, backend=backend,
                                   background=(255, 255, 255)).image)
        rows.append(row)
        if progress:
            print(f"\r[demo] contact sheet ({shading}): {k + 1}/{len(identities)} identities", end="", file=sys.stderr)
    if progress:
        print(file=sys.stderr)
    return label_grid(rows, identities, list(corpus.expressions) + (["eyes closed*"] if eyes_closed else []))


def posed_scenes(corpus, out: Path, *, size: int = 512, backend: str = "auto") -> list[Path]:
    """Render a few posed scenes with ground-truth landmarks drawn; returns the written paths."""
    from .camera import framing_camera
    from .render import render_face
    from .viz import draw_landmarks, save_png

    paths = []
    ident = corpus.identities[min(3, len(corpus.identities) - 1)]
    for (yaw, pitch, roll), expr in zip(POSES_DEG, ["neutral", "smile", "surprise", "asym_smile"]):
        v = corpus.vertices(ident, expr)
        cam = framing_camera(v, size, yaw=np.radians(yaw), pitch=np.radians(pitch), roll=np.radians(roll), fill=0.8)
        r = render_face(v, corpus.faces, corpus.colors(ident, expr), cam, size, shading="shaded",
                        landmarks=corpus.landmarks, backend=backend)
        img = draw_landmarks(r.image, r.landmarks)
        p = out / f"posed_{ident}_{expr}_yaw{yaw:+d}_pitch{pitch:+d}_roll{roll:+d}.png"
        save_png(p, img)
        paths.append(p)
    return paths


def transfer_scene(corpus, out: Path, *, size: int = 512, backend: str = "auto") -> Path:
    """Mouth transfer on an unseen identity vs the ground truth and the 2D baseline; writes the panel."""
    from .apps.transfer import transfer
    from .camera import WeakPerspective
    from .metrics import psnr
    from .render import render_face
    from .synth import face_mesh, sample_identity
    from .viz import panel, save_png

    ident = sample_identity(4242, 0)
    s = size / 512

    def render(expr, yaw):
        v, col = face_mesh(ident, expr)
        cam = WeakPerspective(2.4 * s, np.radians(yaw), 0.0, 0.0, (size - 1) / 2, size / 2 + 10 * s)
        return render_face(v, corpus.faces, col, cam, size, shading="shaded", landmarks=corpus.landmarks, backend=backend)

    tgt, ref, truth = render("neutral", 0.0), render("surprise", 20.0), render("surprise", 0.0)
    models = corpus.expression_models()
    full = transfer(tgt.image, ref.image, tgt.landmarks, ref.landmarks, models, corpus.faces, corpus.landmarks,
                    backend=backend)
    base = transfer(tgt.image, ref.image, tgt.landmarks, ref.landmarks, models, corpus.faces, corpus.landmarks,
                    mode="2d", backend=backend)
    q = lambda im: f"{psnr(im, truth.image, truth.mask):.1f} dB"
    images = [tgt.image, ref.image, full.intermediates["expression_flow"], full.warped_target,
              full.warped_reference, full.intermediates["crop"], full.result, base.result, truth.image]
    labels = ["target", "reference (yaw 20)", "expression flow", "warped target", "warped reference",
              "crop region", f"result {q(full.result)}", f"2D baseline {q(base.result)}", "ground truth"]
    return save_png(out / "transfer_panel.png", panel(images, labels))
