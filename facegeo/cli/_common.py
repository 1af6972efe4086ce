"""Helpers shared by the subcommands: model resolution, landmarks of a photo, output guards, JSON.

Everything here is command-line plumbing (turning arguments into library inputs, refusing unsafe
outputs, serializing results); the computations live in the library.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["resolve_model", "photo", "photo_landmarks", "refuse_inputs", "output_folder", "write_json",
           "save_npy", "result_json"]


def resolve_model(spec: str):
    """``(models, faces, definition)`` for a ``--model`` value.

    Parameters
    ----------
    spec : str
        ``corpus`` (per-expression models of the synthetic corpus), ``sfm`` (Surrey Face Model)
        or a ``.npz`` written by :func:`facegeo.models.save_model` with faces and landmarks.

    Returns
    -------
    models : dict str -> PCAModel, PCAModel or TensorModel
    faces : (m, 3) int64
    definition : LandmarkDefinition
    """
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
        from ..models.mouth import close_mouth   # SFM has no mouth interior: triangulate the inner-lip hole

        faces = close_mouth(sfm.faces, sfm.landmarks, sfm.expression_models["neutral"].mean.reshape(-1, 3))
        return sfm.expression_models, faces, sfm.landmarks
    path = Path(spec)
    if path.suffix != ".npz":
        raise InputError(f"--model: expected corpus, sfm or a .npz file, got {spec!r}")
    model, faces, definition = load_model(path, with_topology=True)
    if faces is None or definition is None:
        raise InputError(f"{path}: the model file must hold faces and landmarks (save_model(..., faces=, landmarks=))")
    return model, faces, definition


def photo(path, *, rgb: bool = False) -> np.ndarray:
    """The image at ``path`` (:func:`facegeo.imageio.load_image`); with ``rgb`` grey becomes ``(H, W, 3)``."""
    from ..imageio import load_image

    image = load_image(path)
    return np.repeat(image[..., None], 3, 2) if rgb and image.ndim == 2 else image


def photo_landmarks(image: np.ndarray, path=None, *, face_index: int | None = None, what: str | None = None):
    """``(68, 2)`` float px landmarks of ``image``: read from ``path`` (.pts / .ljson) or detected.

    ``face_index`` picks a detected face (largest first); ``what`` (e.g. ``"target"``) prefixes
    the message when the landmarks do not fit the image.
    """
    from ..landmarks import check_landmarks, detect_landmarks, read_landmarks

    lm = read_landmarks(path) if path else detect_landmarks(image, face_index=face_index)
    try:
        return check_landmarks(lm, image.shape[:2])
    except InputError as exc:
        if what is None:
            raise
        raise InputError(f"{what} landmarks: {exc}") from None


def refuse_inputs(outputs, inputs) -> None:
    """Raise :class:`InputError` when an output path is one of the input paths (None entries skipped)."""
    given = {Path(p).resolve(): Path(p) for p in inputs if p is not None}
    for out in outputs:
        if out is not None and Path(out).resolve() in given:
            raise InputError(f"{out} is one of the inputs; refusing to overwrite the input "
                             f"{given[Path(out).resolve()]}")


def output_folder(out, inputs=(), names=(), *, create: bool = True) -> Path:
    """Check (and with ``create`` make) the output folder ``out`` for the files ``names``; returns it.

    Refuses a path that exists and is not a folder, and a folder or file name in it that is one
    of ``inputs``.
    """
    out = Path(out)
    refuse_inputs([out, *(out / n for n in names)], inputs)
    if out.exists() and not out.is_dir():
        raise InputError(f"output folder {out} exists and is not a folder")
    if create:
        out.mkdir(parents=True, exist_ok=True)
    return out


def write_json(path: Path, data) -> None:
    """Write ``data`` as indented JSON, atomically."""
    from ..fileio import atomic_open

    with atomic_open(path, "w") as fh:
        json.dump(data, fh, indent=1)


def save_npy(path: Path, array) -> None:
    """Write ``array`` as ``.npy``, atomically."""
    from ..fileio import atomic_open

    with atomic_open(path) as fh:
        np.save(fh, array)


def result_json(result, landmarks) -> dict:
    """JSON-ready record of a :class:`facegeo.fit.FitResult` and the ``(68, 2)`` landmarks it fitted."""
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
