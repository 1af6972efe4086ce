"""``facegeo landmarks IMAGE``: 68 landmarks that survive occlusion, with per-point visibility flags."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "68 landmarks of a face (dlib, refined by sparse shape registration), with per-point occlusion flags"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image", type=Path, help="input photo")
    parser.add_argument("-o", "--output", type=Path, required=True, help="output landmarks (.ljson or .pts)")
    parser.add_argument("--refine", action="store_true",
                        help="refine the detector's points by sparse shape registration (thesis Algorithm 3)")
    parser.add_argument("--occlusion-flags", action="store_true",
                        help="store per-point visibility in the .ljson (implies registration)")
    parser.add_argument("--box", type=float, nargs=4, metavar=("X", "Y", "W", "H"), default=None,
                        help="start from this face box (px) instead of a detector")
    parser.add_argument("--init", type=Path, default=None, metavar="FILE",
                        help="start from these 68 landmarks (.pts / .ljson) instead of a detector")
    parser.add_argument("--detector", choices=("auto", "dlib", "mediapipe"), default="auto",
                        help="face detector: dlib's HOG + 68-point predictor, MediaPipe's box (survives "
                             "occlusion; extra 'occlusion'), or auto: dlib, then MediaPipe when dlib finds none")
    parser.add_argument("--model", type=Path, default=None,
                        help="landmark model .npz (default: trained once from the corpus and cached)")
    parser.add_argument("--overlay", type=Path, default=None,
                        help="overlay PNG (default: OUTPUT_overlay.png); visible points green, flagged red, eye centres blue")
    parser.add_argument("--no-eyes", dest="eyes", action="store_false",
                        help="skip the eye centres (multiscale sparse dictionaries, facegeo.localize.eyes); by "
                             "default they are located from the eye corners and stored in the .ljson "
                             "('eye_centres', with a confidence per eye)")
    parser.epilog = ("Without --refine/--occlusion-flags/--box/--init the dlib detector's points are written as "
                     "they are. Points outside the image are flagged not visible. When every point is flagged "
                     "(a fully occluded face) a warning says that none is reliable.")


def _detect(img, detector: str):
    """``(init points or None, box (x, y, w, h) or None, source)``."""
    from ..errors import InputError, MissingDependencyError

    if detector in ("auto", "dlib"):
        from ..landmarks.detect import detect_landmarks

        try:
            return detect_landmarks(img), None, "dlib"
        except InputError:
            if detector == "dlib":
                raise
        except MissingDependencyError:
            if detector == "dlib":
                raise
    from ..localize.facedetect import detect_faces_mediapipe

    boxes = detect_faces_mediapipe(img)
    if not len(boxes):
        raise InputError(f"no face found in the {img.shape[1]}x{img.shape[0]} image by "
                         f"{'dlib or MediaPipe' if detector == 'auto' else 'MediaPipe'}; give --box or --init")
    left, top, right, bottom = boxes[0].astype(float)
    # MediaPipe's box spans brows to mouth-chin; widen it to the landmarks' extent (the box convention).
    w, h = right - left + 1, bottom - top + 1
    return None, (left - 0.05 * w, top - 0.05 * h, 1.1 * w, 1.15 * h), "mediapipe"


def run(args) -> int:
    import numpy as np

    from ..errors import InputError
    from ..imageio import load_image
    from ..viz import draw_landmarks, save_png
    from ..landmarks.io import read_landmarks, write_landmarks

    out = Path(args.output)
    if out.suffix.lower() not in (".ljson", ".pts"):
        raise InputError(f"-o/--output: expected a .ljson or .pts file, got {out}")
    overlay = Path(args.overlay) if args.overlay is not None else out.with_name(out.stem + "_overlay.png")
    if overlay.suffix.lower() != ".png":
        raise InputError(f"--overlay: expected a .png file, got {overlay}")
    from ._common import check_outputs

    # before any work: neither output over an input (symlinks, hard links), both writable, distinct
    check_outputs([out, overlay], [args.image, args.init, args.model], what="-o/--overlay")
    if args.box is not None and args.init is not None:
        raise InputError("give --box or --init, not both")
    img = load_image(args.image)
    h, w = img.shape[:2]
    init, box, source = None, None, None
    if args.init is not None:
        init, source = read_landmarks(args.init), "init"
    elif args.box is not None:
        box, source = tuple(args.box), "box"
        bx, by, bw, bh = box
        if bw <= 1 or bh <= 1 or bx + bw <= 0 or by + bh <= 0 or bx >= w or by >= h:
            raise InputError(f"--box {bx:g} {by:g} {bw:g} {bh:g}: empty or outside the {w}x{h} image")
    else:
        init, box, source = _detect(img, args.detector)
    registering = args.refine or args.occlusion_flags or init is None
    visible = None
    if registering:
        from ..localize.register import load_landmark_model, register
        from ..localize.training import default_model

        model = load_landmark_model(args.model) if args.model is not None else default_model(progress=print)
        res = register(img, model, init=init, box=box)
        points, visible = res.points, res.visible.copy()
    else:
        points = init
    inside = (points[:, 0] >= -0.5) & (points[:, 0] <= w - 0.5) & (points[:, 1] >= -0.5) & (points[:, 1] <= h - 0.5)
    if visible is not None or not inside.all():
        visible = inside if visible is None else visible & inside
    eyes = None
    if args.eyes:
        from ..localize.eyes import locate_eye_centres

        eyes = locate_eye_centres(img, points)
        if out.suffix.lower() == ".pts":
            print("note: .pts files have no place for eye centres; use .ljson to keep them")
    write_landmarks(out, points, visible=visible if (args.occlusion_flags or visible is not None) else None,
                    eye_centres=eyes)
    colours = np.where((visible if visible is not None else np.ones(len(points), bool))[:, None], [[0, 255, 0]],
                       [[255, 0, 0]])
    pic = img if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2)
    for c in ((0, 255, 0), (255, 0, 0)):
        sel = np.all(colours == c, axis=1)
        if sel.any():
            pic = draw_landmarks(pic, points[sel], color=c, radius=max(2, round(max(h, w) / 300)))
    if eyes is not None:
        pic = draw_landmarks(pic, eyes[0], color=(0, 128, 255), radius=max(3, round(max(h, w) / 200)))
    save_png(overlay, pic)
    n_vis = int(visible.sum()) if visible is not None else len(points)
    if eyes is not None:
        print("eye centres (x, y px; confidence): " + ", ".join(
            f"{name} ({c[0]:.1f}, {c[1]:.1f}; {q:.2f})" for name, c, q in zip(("right", "left"), *eyes)))
    print(f"{out}: 68 points from {source}{' + sparse registration' if registering else ''}; "
          f"{n_vis} visible, {len(points) - n_vis} flagged; overlay {overlay}")
    if visible is not None and not visible.any():
        print("warning: every point is flagged occluded or outside the image: none of them is reliable")
    return 0
