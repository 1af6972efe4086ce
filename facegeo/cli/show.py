"""``facegeo show MESH [MESH2]``: a mesh or a pair in pyvista (:mod:`facegeo.inspect`)."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "inspect a mesh or a pair of meshes in pyvista (displacement as colour, landmarks)"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mesh", help="mesh file or corpus name (id03, id03_smile)")
    parser.add_argument("mesh_b", nargs="?", help="second mesh of the same topology (displacement as colour)")
    parser.add_argument("--expression", help="expression for a bare corpus identity such as id03")
    parser.add_argument("--screenshot", metavar="PNG", help="render off screen into this PNG instead of a window")
    parser.add_argument("--no-landmarks", action="store_true", help="do not highlight landmarks and contour candidates")
    parser.add_argument("--window-size", type=int, nargs=2, default=(1200, 700), metavar=("W", "H"))


def run(args) -> int:
    from ..inspect import screenshot_meshes, show_meshes
    from ..mesh import check_same_topology
    from ..meshsource import load_mesh_spec
    from ._common import refuse_inputs

    a = load_mesh_spec(args.mesh, args.expression)
    b = load_mesh_spec(args.mesh_b) if args.mesh_b else None
    if b is not None:
        check_same_topology(a.faces, b.faces, f"{a.name} and {b.name}")
    kwargs = dict(colors=a.colors, window_size=tuple(args.window_size),
                  title=a.name if b is None else f"A: {a.name}")
    if a.landmarks is not None and not args.no_landmarks:
        kwargs.update(landmarks=a.landmarks.inner, contour=a.landmarks.contour_vertices)
    if args.screenshot:
        out = Path(args.screenshot)
        refuse_inputs([out], [src.path for src in (a, b) if src is not None])   # also: writable
        screenshot_meshes(out, a.vertices, a.faces, None if b is None else b.vertices, **kwargs)
        print(out)
    else:
        show_meshes(a.vertices, a.faces, None if b is None else b.vertices, **kwargs)
    return 0
