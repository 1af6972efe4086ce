"""``facegeo flow SRC DST``: expression / alignment flow between two meshes of one topology."""

from __future__ import annotations

import argparse
from pathlib import Path

from ._common import output_folder

HELP = "dense flow between two meshes (files or corpus names) with pictures and a warped render"

OUTPUTS = ("flow.flo", "flow.npy", "backward_map.npy", "valid.png", "flow_color.png", "quiver.png", "warped.png",
           "panel.png", "mesh_displacement.png")


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", help="source mesh: file or corpus name (id03_neutral)")
    parser.add_argument("dst", help="destination mesh of the same topology: file or corpus name (id03_smile)")
    for side in ("src", "dst"):
        for angle in ("yaw", "pitch", "roll"):
            parser.add_argument(f"--{side}-{angle}", type=float, default=0.0, metavar="DEG",
                                help=f"{side} head {angle} in degrees (default 0)")
    parser.add_argument("--size", type=int, default=512, help="image size in px (square, default 512)")
    parser.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    parser.add_argument("--backend", default="auto", help="raster backend: auto, egl, osmesa, reference")
    parser.add_argument("--smooth", type=float, default=0.0, metavar="SIGMA",
                        help="Gaussian smoothing of the forward flow inside the face, px (default 0: off)")
    parser.add_argument("--margin", type=float, default=None, metavar="PX",
                        help="distance over which the full-image map decays to identity "
                             "(default: max(0.2 x size, 2 x largest face flow))")
    parser.add_argument("--no-mesh-view", action="store_true", help="skip the pyvista mesh_displacement.png")
    parser.epilog = ("Writes: flow.flo / flow.npy (forward flow on the SRC image, px), backward_map.npy "
                     "(full-image map on the DST image: absolute SRC coordinates, after extension outside "
                     "the face), valid.png (DST pixels seen in both views), flow_color.png, quiver.png, "
                     "warped.png (SRC albedo render warped to DST), panel.png, mesh_displacement.png.")


def run(args) -> int:
    import numpy as np

    from ..errors import InputError
    from ..flow.expression import mesh_pair_flow
    from ..flow.fields import is_fold_free
    from ..mesh import check_same_topology
    from ..meshsource import load_mesh_spec

    if args.size < 16 or args.size > 8192:
        raise InputError(f"--size: expected 16 to 8192 px, got {args.size}")
    src = load_mesh_spec(args.src)
    dst = load_mesh_spec(args.dst)
    check_same_topology(src.faces, dst.faces, f"{args.src} and {args.dst}")
    out = output_folder(args.out, [src.path, dst.path], OUTPUTS, create=False)
    pose = {s: tuple(np.deg2rad(getattr(args, f"{s}_{a}")) for a in ("yaw", "pitch", "roll")) for s in ("src", "dst")}
    res = mesh_pair_flow(src.vertices, dst.vertices, src.faces, args.size, pose["src"], pose["dst"],
                         smooth=args.smooth, margin=args.margin, backend=args.backend)
    out.mkdir(parents=True, exist_ok=True)
    written = _write_pictures(out, res, src, dst, args.size, args.backend)
    if not args.no_mesh_view:
        try:
            from ..inspect import screenshot_meshes
        except ImportError as exc:
            raise InputError(f"mesh_displacement.png needs facegeo.inspect.screenshot_meshes ({exc}); "
                             "use --no-mesh-view") from None
        screenshot_meshes(out / "mesh_displacement.png", src.vertices, src.faces, dst.vertices, colors=src.colors)
        written.append("mesh_displacement.png")
    fmask = res.flow_mask
    mag = np.linalg.norm(res.flow[fmask], axis=1) if fmask.any() else np.zeros(1)
    print(f"flow {src.name} -> {dst.name}: {int(fmask.sum())} face px, |flow| max {mag.max():.2f} px, "
          f"mean {mag.mean():.2f} px; valid {int(res.valid.sum())} px; full map fold-free: {is_fold_free(res.full_map)}")
    print(f"wrote {len(written)} files to {out}: {', '.join(written)}")
    return 0


def _write_pictures(out: Path, res, src, dst, size: int, backend: str) -> list[str]:
    """The flow files and pictures (all of :data:`OUTPUTS` but the mesh view); returns the names written."""
    import numpy as np

    from ..flow.flo import write_flo
    from ..imageops import warp
    from ..render import render_face
    from ..viz import flow_to_color, panel, quiver, save_png
    from ._common import save_npy

    faces = src.faces
    colors = src.colors if src.colors is not None else np.full((len(src.vertices), 3), 0.75)
    render = render_face(src.vertices, faces, colors, res.camera_src, size, shading="albedo", backend=backend)
    warped = warp(render.image, res.full_map, border="replicate")
    write_flo(out / "flow.flo", res.flow)
    save_npy(out / "flow.npy", res.flow)
    save_npy(out / "backward_map.npy", res.full_map)
    save_png(out / "valid.png", res.valid)
    color = flow_to_color(res.flow, mask=res.flow_mask)
    save_png(out / "flow_color.png", color)
    save_png(out / "quiver.png", quiver(render.image, res.flow, step=max(12, size // 20), mask=res.flow_mask))
    save_png(out / "warped.png", warped)
    try:
        dst_colors = dst.colors if dst.colors is not None else colors
        target = render_face(dst.vertices, faces, dst_colors, res.camera_dst, size, shading="albedo",
                             backend=backend).image
        save_png(out / "panel.png", panel([render.image, target, warped, color],
                                          [f"src {src.name}", f"dst {dst.name}", "src warped to dst", "flow (src)"]))
    except Exception as exc:  # the panel is a convenience; the outputs above stand
        print(f"facegeo flow: panel.png skipped: {exc}")
    return [n for n in OUTPUTS[:-1] if (out / n).exists()]
