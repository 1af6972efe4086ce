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

from .identity import IdentityParams, sample_identity

__all__ = ["EXPRESSIONS", "CONTROLS", "EXPRESSION_CONTROLS", "GENERATOR_VERSION", "IdentityParams",
           "sample_identity", "topology", "face_mesh", "write_corpus", "identity_name", "corpus_file_name"]

GENERATOR_VERSION = "1.0"

EXPRESSIONS: tuple[str, ...] = ("neutral", "smile", "surprise", "anger", "disgust", "fear", "sadness",
                                "asym_smile")

CONTROLS: tuple[str, ...] = (
    "smile_left", "smile_right",            # zygomatic major: lip corner up and out, cheek up
    "jaw_drop",                             # mouth opens (jaw rotation)
    "brow_raise_left", "brow_raise_right",  # frontalis
    "brow_inner_raise",                     # inner frontalis (sadness, fear)
    "brow_lower",                           # corrugator: brows down and together
    "lid_close_left", "lid_close_right",    # orbicularis oculi: 1 = eye fully closed
    "lid_raise",                            # levator palpebrae: eyes wide
    "lip_corner_depress",                   # depressor anguli oris
    "lip_stretch",                          # risorius / platysma
    "lip_press",                            # orbicularis oris: lips thin and pressed
    "lip_funnel",                           # lips pushed forward, mouth narrower
    "nose_wrinkle",                         # levator labii superioris / nasalis
)

EXPRESSION_CONTROLS: dict[str, dict[str, float]] = {
    "neutral": {},
    "smile": {"smile_left": 1.0, "smile_right": 1.0, "lid_close_left": 0.18, "lid_close_right": 0.18,
              "jaw_drop": 0.12},
    "surprise": {"brow_raise_left": 1.0, "brow_raise_right": 1.0, "lid_raise": 0.9, "jaw_drop": 1.0,
                 "lip_funnel": 0.2},
    "anger": {"brow_lower": 1.0, "lid_close_left": 0.35, "lid_close_right": 0.35, "lip_press": 1.0,
              "nose_wrinkle": 0.25, "lid_raise": 0.2},
    "disgust": {"nose_wrinkle": 1.0, "brow_lower": 0.55, "lid_close_left": 0.6, "lid_close_right": 0.6,
                "lip_corner_depress": 0.45, "jaw_drop": 0.08},
    "fear": {"brow_raise_left": 0.55, "brow_raise_right": 0.55, "brow_inner_raise": 0.8, "brow_lower": 0.35,
             "lid_raise": 1.0, "lip_stretch": 1.0, "jaw_drop": 0.35},
    "sadness": {"brow_inner_raise": 1.0, "brow_lower": 0.25, "lip_corner_depress": 1.0,
                "lid_close_left": 0.25, "lid_close_right": 0.25, "lip_press": 0.25},
    "asym_smile": {"smile_left": 1.0, "brow_raise_right": 0.9, "lid_close_left": 0.15},
}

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
    }


def write_corpus(out_dir, n_identities: int = 16, seed: int = 0, *, progress=True, force: bool = False) -> Path:
    """Write ``idNN_<expression>.ply`` for every identity and expression plus ``metadata.json``.

    Identity ``idNN`` is ``sample_identity(seed, NN)``. Files are written atomically. An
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
            write_mesh(out / corpus_file_name(name, expr), v, faces, c)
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
