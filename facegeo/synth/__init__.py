"""Synthetic faces with one shared topology: identities, muscle-driven expressions, albedo, corpus.

>>> from facegeo.synth import sample_identity, face_mesh, topology
>>> faces, landmarks, regions, region_names = topology()
>>> v, colors = face_mesh(sample_identity(0, 3), "smile")          # (n, 3) mm, (n, 3) in [0, 1]
>>> v2, _ = face_mesh(sample_identity(0, 3), {"smile_left": 0.5, "jaw_drop": 0.8})   # a mixture

Model space: millimetres, x right, y up, z towards the viewer; origin on the midline at the
nose-base height, about at the depth of the ears (the head's vertical axis).
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .controls import CONTROLS, EXPRESSION_CONTROLS, EXPRESSIONS
from .identity import IdentityParams, sample_identity

__all__ = ["EXPRESSIONS", "CONTROLS", "EXPRESSION_CONTROLS", "GENERATOR_VERSION", "RESOLUTION_DECIMALS",
           "IdentityParams", "sample_identity", "topology", "face_mesh", "stored_vertices", "write_corpus",
           "identity_name", "corpus_file_name"]

# 1.1: stored coordinates rounded to RESOLUTION_DECIMALS (1.0 wrote the raw float64 -> float32 cast)
GENERATOR_VERSION = "1.1"

# Stored corpus coordinates are rounded to 10**-6 mm before the float32 cast of the PLY writer.
# The last bits of the float64 geometry depend on the CPU's BLAS/libm kernels (a midline x of
# ~5.6e-17 mm on one machine is ~5.7e-17 on another, and float32 keeps such tiny values);
# rounding snaps them to 0 and makes the written bytes the same on every machine, unless a
# value falls within ~1e-14 mm of a rounding boundary.
RESOLUTION_DECIMALS = 6

_NAME_RE = re.compile(r"^id\d{2,}_(" + "|".join(EXPRESSIONS) + r")\.ply$")
_CORPUS_EXTRA = {"metadata.json", "README.md"}


def identity_name(index: int) -> str:
    """``"id03"`` for index 3."""
    return f"id{int(index):02d}"


def corpus_file_name(identity: str, expression: str) -> str:
    return f"{identity}_{expression}.ply"


def topology():
    """The shared topology.

    Returns
    -------
    faces : (m, 3) int64
        Counter-clockwise seen from the viewer (normals towards +z on the front of the face).
    landmarks : LandmarkDefinition
    regions : (n,) int64
        Index into ``region_names`` per vertex.
    region_names : tuple of str
    """
    from . import layout as L

    lay = L.layout()
    return lay.faces.copy(), L.landmark_definition(), L.region_labels().copy(), L.REGION_NAMES


def face_mesh(identity: IdentityParams, expression: str | Mapping[str, float] = "neutral"):
    """Vertices and albedo of one face.

    Parameters
    ----------
    identity : IdentityParams
    expression : str or mapping
        One of :data:`EXPRESSIONS`, or control weights ``{control: weight}`` (weights in
        [0, 1.5], missing controls 0) for arbitrary mixtures.

    Returns
    -------
    vertices : (n, 3) float64, mm, model space
    colors : (n, 3) float64 albedo in [0, 1] (the same for every expression of an identity)
    """
    from . import albedo, shape

    if not isinstance(identity, IdentityParams):
        from ..errors import InputError
        raise InputError(f"identity: expected IdentityParams, got {type(identity).__name__}")
    controls = shape.normalise_controls(expression)
    return shape.vertices(identity, controls), albedo.colors(identity)


def stored_vertices(vertices) -> np.ndarray:
    """``(n, 3)`` float64: ``vertices`` rounded to ``10**-RESOLUTION_DECIMALS`` mm, as the corpus stores them.

    Negative zeros become positive ones, so the float32 bytes do not depend on the sign of a
    rounding residue. The PLY writer then casts to float32, whose own spacing is coarser than
    the rounding above 8 mm (2**-20 mm at 8-16 mm, 2**-17 at 64-128).
    """
    return np.round(np.asarray(vertices, dtype=np.float64), RESOLUTION_DECIMALS) + 0.0


def _check_out_dir(out: Path, force: bool) -> None:
    from ..errors import InputError

    if out.exists() and not out.is_dir():
        raise InputError(f"{out} exists and is not a folder")
    if not out.exists() or force:
        return
    other = sorted(p.name for p in out.iterdir()
                   if not (_NAME_RE.match(p.name) or p.name in _CORPUS_EXTRA))
    if other:
        raise InputError(f"{out} holds files that are not part of a corpus ({', '.join(other[:5])}"
                         f"{' ...' if len(other) > 5 else ''}); choose another folder or pass force=True (--force)")


def _atomic_write_text(path: Path, text: str) -> None:
    from ..fileio import atomic_open

    with atomic_open(path, "w") as fh:
        fh.write(text)


def metadata(n_identities: int, seed: int) -> dict:
    """The corpus metadata (what ``metadata.json`` holds)."""
    from . import layout as L

    faces, lms, regions, names = topology()
    idents = {identity_name(i): sample_identity(seed, i).to_json() for i in range(n_identities)}
    return {
        "generator": "facegeo.synth",
        "generator_version": GENERATOR_VERSION,
        "seed": int(seed),
        "n_vertices": int(L.layout().n),
        "n_faces": int(len(faces)),
        "identities": list(idents),
        "identity_params": idents,
        "expressions": list(EXPRESSIONS),
        "controls": list(CONTROLS),
        "expression_controls": EXPRESSION_CONTROLS,
        "region_names": list(names),
        "region_parts": {k: list(v) for k, v in L.REGION_PARTS.items()},
        "regions": regions.tolist(),
        "landmarks": lms.to_json(),
        "files": "{identity}_{expression}.ply",
        "units": "mm; x right, y up, z towards the viewer",
        "resolution_mm": 10.0 ** -RESOLUTION_DECIMALS,
    }


def write_corpus(out_dir, n_identities: int = 16, seed: int = 0, *, progress=True, force: bool = False) -> Path:
    """Write ``idNN_<expression>.ply`` for every identity and expression plus ``metadata.json``.

    Identity ``idNN`` is ``sample_identity(seed, NN)``; coordinates are stored as
    :func:`stored_vertices` rounds them (``10**-6`` mm), so the bytes do not depend on the
    machine. Files are written atomically. An
    existing folder is only written into if it holds nothing but corpus files (``idNN_*.ply``,
    ``metadata.json``, ``README.md``) or with ``force=True``; corpus meshes of identities beyond
    ``n_identities`` are removed. Progress goes to stderr. Returns the folder.
    """
    from ..errors import InputError
    from ..mesh import write_mesh

    if int(n_identities) < 1:
        raise InputError(f"n_identities: expected >= 1, got {n_identities}")
    out = Path(out_dir)
    _check_out_dir(out, force)
    out.mkdir(parents=True, exist_ok=True)
    faces = topology()[0]
    total = int(n_identities) * len(EXPRESSIONS)
    done = 0
    for i in range(int(n_identities)):
        ident = sample_identity(seed, i)
        name = identity_name(i)
        for expr in EXPRESSIONS:
            v, c = face_mesh(ident, expr)
            write_mesh(out / corpus_file_name(name, expr), stored_vertices(v), faces, c)
            done += 1
            if progress:
                print(f"\rfacegeo generate: {done}/{total} meshes", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    _atomic_write_text(out / "metadata.json", json.dumps(metadata(int(n_identities), seed), indent=1) + "\n")
    written = {corpus_file_name(identity_name(i), e) for i in range(int(n_identities)) for e in EXPRESSIONS}
    for p in out.iterdir():   # meshes of a former, larger corpus in this folder
        if _NAME_RE.match(p.name) and p.name not in written:
            p.unlink()
    return out
