"""Helpers shared by the subcommands: model resolution, landmarks of a photo, output guards, JSON.

Everything here is command-line plumbing (turning arguments into library inputs, refusing unsafe
outputs, serializing results); the computations live in the library.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["resolve_model", "photo", "photo_landmarks", "add_detection_options", "write_used_landmarks", "same_file", "check_outputs", "refuse_inputs", "output_folder",
           "model_inputs", "write_json",
           "save_npy", "result_json"]


def resolve_model(spec: str, *, single: bool = False):
    """``(models, faces, definition)`` for a ``--model`` value.

    Parameters
    ----------
    spec : str
        ``corpus`` (per-expression models of the synthetic corpus), ``sfm`` (Surrey Face Model)
        or a ``.npz`` written by :func:`facegeo.models.save_model` with faces and landmarks.
    single : bool
        For a fit of one photo (``facegeo fit`` without ``--joint``): ``sfm`` is then one model with
        continuous blendshapes (:data:`facegeo.fit.defaults.SFM_BLEND_SD`) instead of its per-expression models.

    Returns
    -------
    models : dict str -> PCAModel, PCAModel or TensorModel
    faces : (m, 3) int64
    definition : LandmarkDefinition
    """
    from ..models import load_model

    if spec == "corpus":
        from ..corpus import corpus_models

        return corpus_models()
    if spec == "sfm":
        from ..models.sfm import load_sfm

        sfm = load_sfm(n_identities=64)      # 64 samples span the 63-component shape space
        from ..models.mouth import close_mouth   # SFM has no mouth interior: triangulate the inner-lip hole

        faces = close_mouth(sfm.faces, sfm.landmarks, sfm.expression_models["neutral"].mean.reshape(-1, 3))
        from ..fit.defaults import SFM_BLEND_SD

        if single and SFM_BLEND_SD is not None:
            from ..models.sfm import blendshape_model

            return blendshape_model(sfm, SFM_BLEND_SD), faces, sfm.landmarks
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


def add_detection_options(parser, *, image: str, reference: str | None = None) -> None:
    """``--face-index`` (and ``--reference-face-index``), ``--upsample`` and ``--no-retry`` of a command that detects."""
    parser.add_argument("--face-index", type=int,
                        help=f"which detected face of {image} (largest first, as listed on stderr; default 0, the largest)")
    if reference:
        parser.add_argument("--reference-face-index", type=int, help=f"which detected face of {reference}")
    parser.add_argument("--upsample", type=int, default=1,
                        help="detector upsampling steps (each doubles the image and costs ~4x the time; default 1)")
    parser.add_argument("--no-retry", dest="retry", action="store_false",
                        help="no automatic second pass at upsample+1 (it runs when no face is found, the face "
                             "index is out of range, or the chosen face has under 50 px between the eyes)")


def photo_landmarks(image: np.ndarray, path=None, *, face_index: int | None = None, upsample: int = 1,
                    retry: bool = True, what: str | None = None, timings: dict | None = None):
    """``(68, 2)`` float px landmarks of ``image``: read from ``path`` (.pts / .ljson) or detected.

    Detection (:func:`facegeo.landmarks.detect.locate_face`) prints every face found, the one
    chosen (``face_index``, largest first; default the largest) and a retry at ``upsample + 1``
    (with ``retry``) to stderr, with a warning when there are several. ``what`` (e.g.
    ``"target"``) names the photo in those lines and prefixes the message when the landmarks do
    not fit the image. ``timings`` (a dict), when given, gets the seconds of ``detector_load``
    and ``detection`` added.
    """
    from ..landmarks import check_landmarks, read_landmarks

    if path:
        lm = read_landmarks(path)
    else:
        import time

        from ..landmarks.detect import load_backend, locate_face

        load = load_backend()
        t0 = time.perf_counter()
        found = locate_face(image, face_index=face_index, upsample=upsample, retry=retry)
        if timings is not None:
            timings["detector_load"] = timings.get("detector_load", 0.0) + load
            timings["detection"] = timings.get("detection", 0.0) + time.perf_counter() - t0
        for line in found.report(what or "image"):
            print(line, file=sys.stderr)
        lm = found.landmarks
    try:
        return check_landmarks(lm, image.shape[:2])
    except InputError as exc:
        if what is None:
            raise
        raise InputError(f"{what} landmarks: {exc}") from None


def write_used_landmarks(path, landmarks, inputs=()) -> Path:
    """Write the ``(68, 2)`` landmarks a command used to ``path`` (.pts/.ljson), atomically.

    When ``path`` is one of ``inputs`` (the landmarks were read from it) nothing is written:
    an input is never overwritten. Returns ``path``.
    """
    from ..landmarks import write_landmarks

    path = Path(path)
    if any(p is not None and same_file(p, path) for p in inputs):
        return path             # the landmarks were read from this very file: leave it as it is
    return write_landmarks(path, landmarks)


def same_file(a, b) -> bool:
    """True when the paths ``a`` and ``b`` name one file: equal once resolved (symlinks followed),
    or, both existing, the same inode (hard links, bind mounts)."""
    a, b = Path(a), Path(b)
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:   # one of them does not exist (yet)
        return False


def _writable_folder(folder: Path, what: str) -> None:
    """Raise :class:`InputError` unless ``folder`` is a writable folder or can be created as one."""
    probe = folder
    while not probe.exists():
        if probe.is_symlink():
            raise InputError(f"{what}: {probe} is a dangling symbolic link")
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(f"{what}: {probe} is not a folder, so {folder} cannot be "
                         f"{'used' if probe == folder else 'created'}")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"{what}: {probe} is not writable (permission denied)"
                         + ("" if probe == folder else f", so {folder} cannot be created"))


def check_outputs(outputs, inputs=(), *, what: str = "output") -> None:
    """Refuse output files that would overwrite an input or cannot be written, before any work.

    Parameters
    ----------
    outputs : iterable of path or None
        Files the command will write (None entries skipped).
    inputs : iterable of path or None
        Files the command reads (None entries skipped); compared by :func:`same_file`.
    what : str
        Names the option in messages (``-o``, ``--save-intermediates``).

    Raises
    ------
    InputError
        When an output is an input, names an existing folder, appears twice, or lies in a folder
        that is not writable or cannot be created.
    """
    given = [Path(p) for p in inputs if p is not None]
    seen: list[Path] = []
    for out in outputs:
        if out is None:
            continue
        out = Path(out)
        for src in given:
            if same_file(out, src):
                raise InputError(f"{what} {out} is one of the inputs ({src}); refusing to overwrite it")
        if any(same_file(out, other) for other in seen):
            raise InputError(f"{what} {out} is named twice among the outputs")
        if out.is_dir():
            raise InputError(f"{what} {out} is a folder; expected a file name")
        _writable_folder(out.parent, what)
        seen.append(out)


def refuse_inputs(outputs, inputs) -> None:
    """Raise :class:`InputError` when an output path is one of the input paths or cannot be written
    (:func:`check_outputs`; None entries skipped)."""
    check_outputs(outputs, inputs)


def output_folder(out, inputs=(), names=(), *, create: bool = True, what: str = "output folder") -> Path:
    """Check (and with ``create`` make) the output folder ``out`` for the files ``names``; returns it.

    Refuses, before any work: a path that exists and is not a folder, a folder that is not
    writable or cannot be created, the folder or a file name in it that is one of ``inputs``
    (:func:`same_file`: symlinks and hard links count), and a name in it that is a folder.
    """
    out = Path(out)
    for src in (Path(p) for p in inputs if p is not None):
        if same_file(out, src):
            raise InputError(f"{what} {out} is one of the inputs; refusing to write into it")
    if out.exists() and not out.is_dir():
        raise InputError(f"{what} {out} exists and is not a folder")
    _writable_folder(out, what)
    check_outputs([out / n for n in names], inputs, what=what)
    if create:
        out.mkdir(parents=True, exist_ok=True)
    return out


def model_inputs(spec: str) -> list:
    """The files a ``--model`` value reads that an output must not replace (a ``.npz`` path; none for
    the built-in ``corpus`` and ``sfm``)."""
    return [] if spec in ("corpus", "sfm") else [Path(spec)]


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
