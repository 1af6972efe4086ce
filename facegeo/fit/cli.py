"""``facegeo fit``: fit a face model to the landmarks of a photo (or jointly to two photos)."""

from __future__ import annotations

import json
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
    parser.add_argument("image", help="photo (the target with --joint)")
    parser.add_argument("reference", nargs="?", help="second photo of the same person (with --joint)")
    parser.add_argument("--landmarks", help="68-point landmarks of IMAGE (.pts or .ljson); default: run the detector")
    parser.add_argument("--reference-landmarks", help="landmarks of REFERENCE (with --joint)")
    parser.add_argument("--model", default="corpus",
                        help="corpus (per-expression models of meshes_synth), sfm (Surrey Face Model, "
                             "non-commercial) or a .npz written by facegeo.models.save_model with faces and landmarks")
    parser.add_argument("--joint", action="store_true", help="fit IMAGE and REFERENCE jointly (one identity)")
    parser.add_argument("--contour", default="closest", choices=["hull", "outward", "closest"],
                        help="jaw-landmark matching rule (default: closest; hull is the thesis rule)")
    parser.add_argument("--fit", default="mixture", choices=["mixture", "joint"],
                        help="with --joint and per-expression models: mixture = each photo a convex mixture of "
                             "the expression models, one identity (default, facegeo.fit.fit_joint_mixture); "
                             "joint = the thesis's search over expression pairs (Algorithm 7)")
    parser.add_argument("--prior", type=float, default=None,
                        help="shape prior weight, mm^2 (default: the fit's own, chosen by benchmarks/eval_fit.py)")
    parser.add_argument("-o", "--output", required=True, help="output folder")
    parser.add_argument("--show", action="store_true", help="open the fitted mesh(es) in pyvista (needs a display)")
    parser.add_argument("--mesh-screenshot", action="store_true",
                        help="write mesh_view.png: the fitted mesh(es) in pyvista, off screen")


def resolve_model(spec: str):
    """``(models, faces, definition)`` for a ``--model`` value: a dict of PCAModels, a PCAModel or a TensorModel."""
    from ..models import load_model

    if spec == "corpus":
        try:
            from ..corpus import Corpus
        except ImportError as exc:
            raise InputError(f"the corpus loader is not available ({exc})") from None
        corpus = Corpus.load()
        return corpus.expression_models(), corpus.faces, corpus.landmarks
    if spec == "sfm":
        from ..models.sfm import load_sfm

        sfm = load_sfm(n_identities=64)      # 64 samples span the 63-component shape space
        return sfm.expression_models, sfm.faces, sfm.landmarks
    path = Path(spec)
    if path.suffix != ".npz":
        raise InputError(f"--model: expected corpus, sfm or a .npz file, got {spec!r}")
    model, faces, definition = load_model(path, with_topology=True)
    if faces is None or definition is None:
        raise InputError(f"{path}: the model file must hold faces and landmarks (save_model(..., faces=, landmarks=))")
    return model, faces, definition


def _landmarks_for(image: np.ndarray, path):
    from ..landmarks import check_landmarks, detect_landmarks, read_landmarks

    lm = read_landmarks(path) if path else detect_landmarks(image)
    check_landmarks(lm, image.shape[:2])
    return lm


def _front_faces(vertices_image: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces whose image-space winding agrees with the majority (those facing the camera)."""
    a, b, c = (vertices_image[faces[:, i], :2] for i in range(3))
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    sign = np.sign(area.sum()) or 1.0
    return faces[area * sign > 0]


def overlay(image: np.ndarray, result, faces: np.ndarray, landmarks: np.ndarray, definition) -> np.ndarray:
    """Wireframe (front faces), projected silhouette of the contour candidates, jaw matches, landmarks."""
    import cv2
    from scipy.spatial import ConvexHull

    from ..viz import draw_landmarks, draw_wireframe, to_rgb

    img = to_rgb(image)
    vi = result.vertices_image
    img = (0.6 * img + 0.4 * draw_wireframe(img, vi, _front_faces(vi, faces), color=(170, 170, 255))).astype(np.uint8)
    cand = definition.contour_vertices
    pts = vi[cand, :2]
    try:
        hull = pts[ConvexHull(pts).vertices]
        cv2.polylines(img, [np.round(hull * 16).astype(np.int32)], True, (255, 0, 255), 1, cv2.LINE_AA, 4)
    except Exception:
        pass
    matched = vi[result.landmark_vertices, :2]
    for p, q in zip(landmarks[:17], matched[:17]):
        cv2.line(img, tuple(np.round(p * 16).astype(int)), tuple(np.round(q * 16).astype(int)), (255, 0, 0), 1,
                 cv2.LINE_AA, 4)
    img = draw_landmarks(img, matched, color=(255, 255, 0), radius=1)
    return draw_landmarks(img, landmarks, color=(0, 255, 0), radius=2)


def result_json(result, landmarks) -> dict:
    cam = result.camera
    return {
        "model": result.model_name,
        "camera": {"scale_px_per_mm": cam.scale, "yaw_deg": float(np.degrees(cam.yaw)),
                   "pitch_deg": float(np.degrees(cam.pitch)), "roll_deg": float(np.degrees(cam.roll)),
                   "tx_px": cam.tx, "ty_px": cam.ty, "matrix": cam.matrix.tolist(),
                   "rotation_order": "Rz(roll) Rx(pitch) Ry(yaw)"},
        "coefficients": result.coefficients.tolist(),
        "model_errors_px": result.model_errors,
        "residuals_px": result.residuals.tolist(),
        "rms_px": result.rms,
        "iterations": result.iterations,
        "converged": result.converged,
        "landmark_vertices": result.landmark_vertices.tolist(),
        "landmarks": np.asarray(landmarks).tolist(),
    }


def _write_json(path: Path, data) -> None:
    from ..fileio import atomic_open

    with atomic_open(path, "w") as fh:
        json.dump(data, fh, indent=1)


def _write_one(out: Path, prefix: str, image, result, faces, landmarks, definition) -> list[str]:
    from ..mesh import write_mesh
    from ..viz import save_png

    write_mesh(out / f"{prefix}model.ply", result.vertices, faces)
    write_mesh(out / f"{prefix}image.ply", result.vertices_image, faces)
    save_png(out / (f"{prefix}overlay.png" if prefix != "fit_" else "overlay.png"),
             overlay(image, result, faces, landmarks, definition))
    return [f"{prefix}model.ply", f"{prefix}image.ply", f"{prefix}overlay.png" if prefix != "fit_" else "overlay.png"]


def write_flows(out: Path, joint, faces: np.ndarray, target_image: np.ndarray,
                reference_image: np.ndarray) -> list[str]:
    """The joint fit's flows on the target image; returns the file names written.

    - ``expression_flow.flo`` / ``.png``: :func:`facegeo.flow.expression_flow` (reference shape -
      target shape seen by the target camera), forward displacement on the target image;
    - ``alignment_flow.flo`` / ``.png``: :func:`facegeo.flow.alignment_flow` (the reference shape
      moved from the reference pose to the target's), as a displacement (source - destination)
      on the target image grid, where the reference photo is sampled;
    - ``warped_reference.png``: the reference photo warped by that map into the target's pose.

    In the ``.flo`` files pixels without a flow (outside the face, hidden in the source) hold
    :data:`UNKNOWN_FLOW`; the pictures draw them black.
    """
    from ..flow import alignment_flow, expression_flow, write_flo
    from ..imageops import map_to_flow, warp
    from ..viz import flow_to_color, save_png, to_rgb

    size = target_image.shape[:2]
    t, r = joint.target, joint.reference
    eflow, emask = expression_flow(t.vertices, r.vertices, faces, t.camera, size)
    amap, avalid = alignment_flow(r.vertices, faces, r.camera, t.camera, size)
    aflow = np.where(avalid[..., None], map_to_flow(np.where(avalid[..., None], amap, 0)), 0).astype(np.float32)
    write_flo(out / "expression_flow.flo", np.where(emask[..., None], eflow, UNKNOWN_FLOW).astype(np.float32))
    write_flo(out / "alignment_flow.flo", np.where(avalid[..., None], aflow, UNKNOWN_FLOW).astype(np.float32))
    save_png(out / "expression_flow.png", flow_to_color(eflow, mask=emask))
    save_png(out / "alignment_flow.png", flow_to_color(aflow, mask=avalid))
    warped = warp(to_rgb(reference_image), np.where(avalid[..., None], amap, np.float32(-1000.0)), border="constant")
    save_png(out / "warped_reference.png", warped)
    return ["expression_flow.flo", "expression_flow.png", "alignment_flow.flo", "alignment_flow.png",
            "warped_reference.png"]


def run(args) -> int:
    from ..landmarks.detect import load_image
    from ..models import PCAModel, TensorModel
    from . import amplified_note, fit_joint, fit_joint_mixture, fit_joint_tensor, fit_single, fit_tensor

    if args.joint and not args.reference:
        raise InputError("--joint needs a REFERENCE photo")
    if args.reference and not args.joint:
        raise InputError("a second photo is only used with --joint")
    models, faces, definition = resolve_model(args.model)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    image = load_image(args.image)
    x = _landmarks_for(image, args.landmarks)
    kw = {"contour": args.contour}
    pca_kw = dict(kw, **({} if args.prior is None else {"prior": args.prior}))
    tensor_kw = dict(kw, **({} if args.prior is None else {"prior_identity": args.prior, "prior_expression": args.prior}))
    if not args.joint:
        if isinstance(models, TensorModel):
            (result,), _, _, _ = fit_tensor([x], models, definition, **tensor_kw)
        else:
            result = fit_single(x, models, definition, **pca_kw)
        data = {"image": str(args.image), "model_source": args.model, **result_json(result, x)}
        files = _write_one(out, "fit_", image, result, faces, x, definition)
        _write_json(out / "fit.json", data)
        files += _mesh_view(args, out, result.vertices, None, faces, definition)
        print(f"model {result.model_name}: rms {result.rms:.2f} px, yaw {np.degrees(result.camera.yaw):.1f} deg, "
              f"{result.iterations} iterations; wrote fit.json {' '.join(files)} to {out}")
        return 0
    ref = load_image(args.reference)
    xr = _landmarks_for(ref, args.reference_landmarks)
    if isinstance(models, TensorModel):
        joint = fit_joint_tensor(x, xr, models, definition, **tensor_kw)
    elif isinstance(models, PCAModel) or not all(m.training is not None for m in models.values()):
        raise InputError("--joint needs per-expression models with training shapes (corpus, sfm or such a .npz) "
                         "or a tensor model")
    elif args.fit == "mixture":
        joint = fit_joint_mixture(x, xr, models, definition, **pca_kw)
    else:
        joint = fit_joint(x, xr, models, definition, **pca_kw)
    fit_kind = "tensor" if isinstance(models, TensorModel) else args.fit
    files = _write_one(out, "target_", image, joint.target, faces, x, definition)
    files += _write_one(out, "reference_", ref, joint.reference, faces, xr, definition)
    files += write_flows(out, joint, faces, image, ref)
    files += _mesh_view(args, out, joint.target.vertices, joint.reference.vertices, faces, definition)
    _write_json(out / "fit.json", {
        "target_image": str(args.image), "reference_image": str(args.reference), "model_source": args.model,
        "fit": fit_kind, "pair": list(joint.pair), "pair_errors_px": joint.pair_errors, "rms_px": joint.rms,
        "identity": joint.identity.tolist(), "iterations": joint.iterations, "converged": joint.converged,
        **({"mixture_expressions": list(models), "style": None if joint.style is None else joint.style.tolist(),
            "coefficients": "per photo: mixture weights over mixture_expressions (sum 1, non-neutral ones >= 0); "
                            "model: the expression of largest weight",
            "amplified": {"target": amplified_note(joint.target.coefficients, list(models)) is not None,
                          "reference": amplified_note(joint.reference.coefficients, list(models)) is not None}}
           if fit_kind == "mixture" else {}),
        "target": result_json(joint.target, x), "reference": result_json(joint.reference, xr),
        "flows": {"expression_flow": "expression_flow.flo: reference_model.ply - target_model.ply seen by the "
                                     "target camera, displacement on the target image (facegeo.flow.expression_flow)",
                  "alignment_flow": "alignment_flow.flo: reference photo -> target pose, displacement "
                                    "(source - destination) on the target image (facegeo.flow.alignment_flow)",
                  "unknown_value": UNKNOWN_FLOW}})
    names = (joint.target.model_name, joint.reference.model_name) if fit_kind == "mixture" else joint.pair
    print(f"{fit_kind} fit, {names[0]} / {names[1]}: rms {joint.rms:.2f} px; wrote fit.json {' '.join(files)} to {out}")
    if fit_kind == "mixture":
        for label, res in (("target", joint.target), ("reference", joint.reference)):
            note = amplified_note(res.coefficients, list(models))
            if note:
                print(f"note: {label} {note}", file=sys.stderr)
    return 0

