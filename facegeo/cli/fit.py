"""``facegeo fit``: fit a face model to the landmarks of a photo (or jointly to two photos)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ..errors import InputError

HELP = ("fit a 3D face model to a photo's 68 landmarks; writes fit.json, meshes and an overlay "
        "(with --joint also the expression and alignment flows and the warped reference)")

UNKNOWN_FLOW = 1e10
"""Value written to ``.flo`` files where a flow is undefined (Middlebury: |value| > 1e9 = unknown)."""


def _mesh_view(args, out: Path, vertices, vertices_b, faces, definition) -> list[str]:
    """pyvista view of the fitted mesh (or target/reference pair, displacement as colour)."""
    from ..inspect import screenshot_meshes, show_meshes

    kw = dict(landmarks=definition.inner, contour=definition.contour_vertices,
              title="fitted mesh" if vertices_b is None else "A: target fit, B: reference fit")
    written = []
    if args.mesh_screenshot:
        screenshot_meshes(out / "mesh_view.png", vertices, faces, vertices_b, **kw)
        written.append("mesh_view.png")
    if args.show:
        show_meshes(vertices, faces, vertices_b, **kw)
    return written


def register(parser) -> None:
    from ._common import add_detection_options

    parser.add_argument("image", help="photo (the target with --joint)")
    parser.add_argument("reference", nargs="?", help="second photo of the same person (with --joint)")
    parser.add_argument("--landmarks", help="68-point landmarks of IMAGE (.pts or .ljson); default: run the detector")
    parser.add_argument("--reference-landmarks", help="landmarks of REFERENCE (with --joint)")
    add_detection_options(parser, image="IMAGE", reference="REFERENCE (with --joint)")
    parser.add_argument("--model", default="corpus",
                        help="corpus (per-expression models of meshes_synth), sfm (Surrey Face Model, "
                             "non-commercial) or a .npz written by facegeo.models.save_model with faces and landmarks")
    parser.add_argument("--joint", action="store_true", help="fit IMAGE and REFERENCE jointly (one identity)")
    parser.add_argument("--contour", default=None, choices=["hull", "outward", "closest", "silhouette"],
                        help="jaw-landmark matching rule (default: the fit's own, facegeo.fit.defaults.CONTOUR for a "
                             "single fit; hull is the thesis rule)")
    parser.add_argument("--fit", default="mixture", choices=["mixture", "joint"],
                        help="with --joint and per-expression models: mixture = each photo a convex mixture of "
                             "the expression models, one identity (default, facegeo.fit.joint.fit_joint_mixture); "
                             "joint = the thesis's search over expression pairs (Algorithm 7)")
    parser.add_argument("--prior", type=float, default=None,
                        help="shape prior weight, dimensionless (facegeo.fit._solver; default: facegeo.fit.defaults)")
    parser.add_argument("-o", "--output", required=True, help="output folder")
    parser.add_argument("--show", action="store_true", help="open the fitted mesh(es) in pyvista (needs a display)")
    parser.add_argument("--mesh-screenshot", action="store_true",
                        help="write mesh_view.png: the fitted mesh(es) in pyvista, off screen")


FLOW_FILES = ("expression_flow.flo", "expression_flow.png", "alignment_flow.flo", "alignment_flow.png",
              "warped_reference.png")
"""Files :func:`write_flows` writes."""


def output_names(args) -> list[str]:
    """Every file name ``facegeo fit`` writes into ``-o`` for these arguments (checked before the fit)."""
    prefixes = ("target_", "reference_") if args.joint else ("fit_",)
    names = ["fit.json"] + [n for p in prefixes for n in _one_names(p)]
    if args.joint:
        names += FLOW_FILES
    if args.mesh_screenshot:
        names.append("mesh_view.png")
    from ._common import same_file

    given = [p for p in (args.landmarks, args.reference_landmarks) if p is not None]
    used = ["target_landmarks.pts", "reference_landmarks.pts"] if args.joint else ["landmarks.pts"]
    # the landmarks used are written beside the fit, except over the landmark file they came from
    names += [n for n in used if not any(same_file(Path(args.output) / n, g) for g in given)]
    return names


def _one_names(prefix: str) -> list[str]:
    return [f"{prefix}model.ply", f"{prefix}image.ply", f"{prefix}overlay.png" if prefix != "fit_" else "overlay.png"]


def _write_one(out: Path, prefix: str, image, result, faces, landmarks, definition) -> list[str]:
    from ..mesh import write_mesh
    from ..viz import fit_overlay, save_png

    names = _one_names(prefix)
    write_mesh(out / names[0], result.vertices, faces)
    write_mesh(out / names[1], result.vertices_image, faces)
    save_png(out / names[2], fit_overlay(image, result, faces, landmarks, definition))
    return names


def write_flows(out: Path, joint, faces: np.ndarray, target_image: np.ndarray,
                reference_image: np.ndarray) -> list[str]:
    """Write the joint fit's flows on the target image (:func:`facegeo.flow.expression.joint_fit_flows`).

    - ``expression_flow.flo`` / ``.png``: forward displacement on the target image;
    - ``alignment_flow.flo`` / ``.png``: the reference photo -> target pose, as a displacement
      (source - destination) on the target image grid, where the reference photo is sampled;
    - ``warped_reference.png``: the reference photo warped by that map into the target's pose.

    In the ``.flo`` files pixels without a flow (outside the face, hidden in the source) hold
    :data:`UNKNOWN_FLOW`; the pictures draw them black. Returns the file names written.
    """
    from ..flow import OUTSIDE, write_flo
    from ..flow.expression import joint_fit_flows
    from ..imageops import warp
    from ..viz import flow_to_color, save_png, to_rgb

    f = joint_fit_flows(joint, faces, target_image.shape[:2])
    unknown = lambda flow, mask: np.where(mask[..., None], flow, UNKNOWN_FLOW).astype(np.float32)
    write_flo(out / "expression_flow.flo", unknown(f.expression, f.expression_mask))
    write_flo(out / "alignment_flow.flo", unknown(f.alignment, f.alignment_valid))
    save_png(out / "expression_flow.png", flow_to_color(f.expression, mask=f.expression_mask))
    save_png(out / "alignment_flow.png", flow_to_color(f.alignment, mask=f.alignment_valid))
    outside = np.float32(OUTSIDE)
    warped = warp(to_rgb(reference_image), np.where(f.alignment_valid[..., None], f.alignment_map, outside),
                  border="constant")
    save_png(out / "warped_reference.png", warped)
    return list(FLOW_FILES)


def run(args) -> int:
    from ._common import model_inputs, output_folder, photo, photo_landmarks, resolve_model, write_used_landmarks

    if args.joint and not args.reference:
        raise InputError("--joint needs a REFERENCE photo")
    if args.reference and not args.joint:
        raise InputError("a second photo is only used with --joint")
    inputs = [args.image, args.reference, args.landmarks, args.reference_landmarks, *model_inputs(args.model)]
    out = output_folder(args.output, inputs, output_names(args), what="-o")
    models, faces, definition = resolve_model(args.model, single=not args.joint)
    detect = {"upsample": args.upsample, "retry": args.retry}
    image = photo(args.image)
    x = photo_landmarks(image, args.landmarks, face_index=args.face_index, what="image", **detect)
    if not args.joint:
        write_used_landmarks(out / "landmarks.pts", x, [args.image, args.landmarks])
        return _run_single(args, out, image, x, models, faces, definition)
    ref = photo(args.reference)
    xr = photo_landmarks(ref, args.reference_landmarks, face_index=args.reference_face_index, what="reference",
                         **detect)
    write_used_landmarks(out / "target_landmarks.pts", x, inputs)
    write_used_landmarks(out / "reference_landmarks.pts", xr, inputs)
    return _run_joint(args, out, (image, ref), (x, xr), models, faces, definition)


def _fit_options(args, tensor: bool) -> dict:
    """Keyword arguments of the fit from ``--contour`` and ``--prior`` (None: the fit's own defaults)."""
    kw = {"family": "sfm" if args.model == "sfm" else "corpus"}   # tuned defaults
    if args.contour is not None:
        kw["contour"] = args.contour
    if args.prior is not None:
        kw.update({"prior_identity": args.prior, "prior_expression": args.prior} if tensor else {"prior": args.prior})
    return kw


def _run_single(args, out: Path, image, x, models, faces, definition) -> int:
    from ..fit import fit_tensor
    from ..fit import fit_single
    from ..models import TensorModel
    from ._common import result_json, write_json

    tensor = isinstance(models, TensorModel)
    if tensor:
        (result,), _, _, _ = fit_tensor([x], models, definition, **_fit_options(args, True))
    else:
        from ..fit.defaults import REAL_FACE_NEUTRAL_MARGIN   # neutral unless clearly beaten (issue 13)

        margin = REAL_FACE_NEUTRAL_MARGIN if args.model == "corpus" else None
        rule = {"contour": None} if args.model in ("corpus", "sfm") else {}   # None: facegeo.fit.defaults.CONTOUR
        result = fit_single(x, models, definition, **{**rule, **_fit_options(args, False)}, neutral_margin=margin)
    data = {"image": str(args.image), "model_source": args.model, **result_json(result, x), **_plausibility(result)}
    _warn_implausible("", result)
    files = _write_one(out, "fit_", image, result, faces, x, definition)
    write_json(out / "fit.json", data)
    files += _mesh_view(args, out, result.vertices, None, faces, definition)
    print(f"model {result.model_name}: rms {result.rms:.2f} px, yaw {np.degrees(result.camera.yaw):.1f} deg, "
          f"{result.iterations} iterations; wrote fit.json {' '.join(files)} to {out}")
    return 0


def _run_joint(args, out: Path, images, landmarks, models, faces, definition) -> int:
    from ..fit import amplified_note, fit_joint, fit_joint_mixture, fit_joint_tensor
    from ..models import PCAModel, TensorModel
    from ._common import write_json

    (image, ref), (x, xr) = images, landmarks
    if isinstance(models, TensorModel):
        joint = fit_joint_tensor(x, xr, models, definition, **_fit_options(args, True))
    elif isinstance(models, PCAModel) or not all(m.training is not None for m in models.values()):
        raise InputError("--joint needs per-expression models with training shapes (corpus, sfm or such a .npz) "
                         "or a tensor model")
    else:
        fit = fit_joint_mixture if args.fit == "mixture" else fit_joint
        joint = fit(x, xr, models, definition, **_fit_options(args, False))
    fit_kind = "tensor" if isinstance(models, TensorModel) else args.fit
    files = _write_one(out, "target_", image, joint.target, faces, x, definition)
    files += _write_one(out, "reference_", ref, joint.reference, faces, xr, definition)
    files += write_flows(out, joint, faces, image, ref)
    files += _mesh_view(args, out, joint.target.vertices, joint.reference.vertices, faces, definition)
    write_json(out / "fit.json", _joint_json(args, joint, fit_kind, models, x, xr))
    names = (joint.target.model_name, joint.reference.model_name) if fit_kind == "mixture" else joint.pair
    print(f"{fit_kind} fit, {names[0]} / {names[1]}: rms {joint.rms:.2f} px; wrote fit.json {' '.join(files)} to {out}")
    _warn_implausible("target ", joint.target)
    if joint.reference.mahalanobis != joint.target.mahalanobis:    # a shared identity: warn once
        _warn_implausible("reference ", joint.reference)
    if fit_kind == "mixture":
        for label, res in (("target", joint.target), ("reference", joint.reference)):
            note = amplified_note(res.coefficients, list(models))
            if note:
                print(f"note: {label} {note}", file=sys.stderr)
    return 0


def _plausibility(result) -> dict:
    """fit.json keys of the shape's Mahalanobis norm (issue 13: :class:`facegeo.fit.FitResult`)."""
    finite = bool(np.isfinite(result.mahalanobis))
    return {"mahalanobis_sd": result.mahalanobis if finite else None,
            "mahalanobis_limit_sd": result.mahalanobis_limit if finite else None,
            "implausible": bool(result.implausible)}


def _warn_implausible(label: str, result) -> None:
    if result.implausible:
        print(f"warning: {label}shape coefficients {result.mahalanobis:.1f} standard deviations from the mean face, "
              f"beyond the {result.mahalanobis_limit:.1f} that 99% of the model's faces stay under: an implausible "
              "fit (landmarks fitted with an unlikely face)", file=sys.stderr)


def _joint_json(args, joint, fit_kind: str, models, x, xr) -> dict:
    """``fit.json`` of a joint fit."""
    from ..fit import amplified_note
    from ._common import result_json

    mixture = {}
    if fit_kind == "mixture":
        amplified = {label: amplified_note(r.coefficients, list(models)) is not None
                     for label, r in (("target", joint.target), ("reference", joint.reference))}
        mixture = {"mixture_expressions": list(models), "style": None if joint.style is None else joint.style.tolist(),
                   "coefficients": "per photo: mixture weights over mixture_expressions (sum 1, non-neutral ones "
                                   ">= 0); model: the expression of largest weight",
                   "amplified": amplified}
    return {
        "target_image": str(args.image), "reference_image": str(args.reference), "model_source": args.model,
        "fit": fit_kind, "pair": list(joint.pair), "pair_errors_px": joint.pair_errors, "rms_px": joint.rms,
        "identity": joint.identity.tolist(), "iterations": joint.iterations, "converged": joint.converged,
        **mixture,
        "target": {**result_json(joint.target, x), **_plausibility(joint.target)},
        "reference": {**result_json(joint.reference, xr), **_plausibility(joint.reference)},
        "flows": {"expression_flow": "expression_flow.flo: reference_model.ply - target_model.ply seen by the "
                                     "target camera, displacement on the target image (facegeo.flow.expression_flow)",
                  "alignment_flow": "alignment_flow.flo: reference photo -> target pose, displacement "
                                    "(source - destination) on the target image (facegeo.flow.alignment_flow)",
                  "unknown_value": UNKNOWN_FLOW}}
