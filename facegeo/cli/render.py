"""``facegeo render MESH``: render a mesh file or corpus face to PNG, with ground-truth landmarks."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "render a mesh file or corpus face (id03, id03_smile) to PNG, optionally with its 68 landmarks"

_GREY = 0.7


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mesh", metavar="MESH_OR_NAME", help="mesh file, or corpus name: id03 or id03_smile")
    parser.add_argument("--expression", default=None, help="expression for a bare corpus identity (default neutral)")
    for angle in ("yaw", "pitch", "roll"):
        parser.add_argument(f"--{angle}", type=float, default=0.0, metavar="DEG",
                            help=f"head {angle} in degrees (default 0)")
    parser.add_argument("--size", type=int, default=512, help="image size in px, square (default 512)")
    parser.add_argument("--shading", choices=("shaded", "albedo"), default="shaded",
                        help="lit pyrender render or exact unlit vertex colours (default shaded)")
    parser.add_argument("--backend", default="auto", choices=("auto", "egl", "osmesa", "reference"),
                        help="raster / GL backend (default auto; reference renders albedo only)")
    parser.add_argument("--fill", type=float, default=0.8, help="fraction of the image the face spans (default 0.8)")
    parser.add_argument("--antialias", action="store_true", help="multisampled shaded render (EGL)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="output PNG")
    parser.add_argument("--landmarks", type=Path, default=None, metavar="PTS",
                        help="also write the 68 ground-truth landmarks (.pts, 1-based; or .ljson)")
    parser.epilog = ("The camera frames the posed mesh (facegeo.camera.framing_camera). Landmarks need the "
                     "corpus topology (a corpus name, or a file with the corpus faces).")


def run(args) -> int:
    import numpy as np

    from ..camera import framing_camera
    from ..errors import InputError
    from ..landmarks.io import write_landmarks
    from ..meshsource import load_mesh_spec
    from ..render.face import render_face
    from ..viz import save_png
    from ._common import refuse_inputs

    if not 16 <= args.size <= 8192:
        raise InputError(f"--size: expected 16 to 8192 px, got {args.size}")
    if not 0 < args.fill <= 1:
        raise InputError(f"--fill: expected a value in (0, 1], got {args.fill}")
    if args.output.suffix.lower() != ".png":
        raise InputError(f"-o/--output: expected a .png file, got {args.output}")
    if args.landmarks is not None and args.landmarks.suffix.lower() not in (".pts", ".ljson"):
        raise InputError(f"--landmarks: expected a .pts or .ljson file, got {args.landmarks}")
    src = load_mesh_spec(args.mesh, args.expression)
    outputs = [args.output] + ([args.landmarks] if args.landmarks is not None else [])
    if args.landmarks is not None and args.landmarks.resolve() == args.output.resolve():
        raise InputError("--landmarks and -o/--output name the same file")
    refuse_inputs(outputs, [src.path])   # also: each output writable
    if args.landmarks is not None and src.landmarks is None:
        raise InputError(f"--landmarks: {args.mesh} does not have the corpus topology, so no landmark definition")
    colors = src.colors if src.colors is not None else np.full((len(src.vertices), 3), _GREY)
    yaw, pitch, roll = (np.radians(a) for a in (args.yaw, args.pitch, args.roll))
    camera = framing_camera(src.vertices, args.size, yaw=yaw, pitch=pitch, roll=roll, fill=args.fill)
    render = render_face(src.vertices, src.faces, colors, camera, args.size, shading=args.shading,
                         landmarks=src.landmarks if args.landmarks is not None else None,
                         backend=args.backend, antialias=args.antialias)
    save_png(args.output, render.image)
    print(f"wrote {args.output}")
    if args.landmarks is not None:
        args.landmarks.parent.mkdir(parents=True, exist_ok=True)
        write_landmarks(args.landmarks, render.landmarks)
        print(f"wrote {args.landmarks}")
    return 0
