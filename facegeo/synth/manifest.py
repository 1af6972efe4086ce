"""The corpus manifest: what the committed corpus is, byte for byte, without the corpus itself.

``facegeo/data/corpus_manifest.json`` ships with the package (a few tens of KB) and holds the
generator version, seed and identity count the corpus was written with, the SHA-256 of the shared
face array (so a mesh file is recognised as corpus topology without loading the corpus) and the
SHA-256 of every file :func:`facegeo.synth.write_corpus` writes (the PLYs and ``metadata.json``).

A corpus generated on another machine is checked against it with :func:`check_corpus`; after a
deliberate change of the generator, rewrite the corpus and then the manifest::

    facegeo generate --out meshes_synth --identities 64 --seed 0
    python -m facegeo.synth.manifest meshes_synth --write
"""

from __future__ import annotations

import hashlib
import json
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = ["faces_digest", "file_digest", "load_manifest", "build_manifest", "check_corpus", "write_manifest"]

_CHUNK = 1 << 20


def faces_digest(faces) -> str:
    """SHA-256 (hex) of a face array as C-ordered little-endian int64: the same for any int dtype."""
    f = np.ascontiguousarray(np.asarray(faces), dtype="<i8")
    return hashlib.sha256(f.tobytes()).hexdigest()


def file_digest(path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()


@lru_cache(maxsize=4)
def _read(path: str) -> dict:
    from ..errors import MeshFileError

    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise MeshFileError(f"unreadable corpus manifest {path}: {exc}") from None


def load_manifest(path=None) -> dict:
    """The parsed manifest (default :func:`facegeo.paths.corpus_manifest_path`); cached, do not edit."""
    from ..paths import corpus_manifest_path

    return _read(str(Path(path) if path is not None else corpus_manifest_path()))


def build_manifest(folder) -> dict:
    """The manifest of the corpus in ``folder`` (its ``metadata.json`` and every mesh it names)."""
    from ..errors import MeshFileError
    from ..mesh import read_mesh
    from . import corpus_file_name

    folder = Path(folder)
    try:
        meta = json.loads((folder / "metadata.json").read_text(encoding="utf-8"))
        names = [corpus_file_name(i, e) for i in meta["identities"] for e in meta["expressions"]]
    except (OSError, ValueError, KeyError) as exc:
        raise MeshFileError(f"no readable corpus metadata in {folder}: {exc!r}") from None
    return {
        "generator_version": meta["generator_version"],
        "seed": meta["seed"],
        "n_identities": len(meta["identities"]),
        "resolution_mm": meta.get("resolution_mm"),
        "faces_sha256": faces_digest(read_mesh(folder / names[0]).faces),
        "sha256": {name: file_digest(folder / name) for name in ["metadata.json", *names]},
    }


def check_corpus(folder, names=None, manifest=None) -> list[str]:
    """Names of the files of ``folder`` whose bytes differ from the manifest, or that are missing.

    Parameters
    ----------
    folder : path of a corpus folder
    names : iterable of str, optional
        File names to check (default: every file the manifest lists).
    manifest : dict, optional
        Default :func:`load_manifest`.

    Returns
    -------
    list of str, empty when every checked file matches.
    """
    from ..errors import UnknownNameError

    folder = Path(folder)
    sums = (manifest or load_manifest())["sha256"]
    bad = []
    for name in (sums if names is None else names):
        if name not in sums:
            raise UnknownNameError(f"{name!r} is not a file of the corpus manifest")
        p = folder / name
        if not p.is_file() or file_digest(p) != sums[name]:
            bad.append(name)
    return bad


def write_manifest(folder, path=None) -> Path:
    """Write :func:`build_manifest` of ``folder`` to ``path`` (default: the package's manifest) atomically."""
    from ..fileio import atomic_open
    from ..paths import corpus_manifest_path

    path = Path(path) if path is not None else corpus_manifest_path()
    text = json.dumps(build_manifest(folder), indent=1, sort_keys=True) + "\n"
    with atomic_open(path, "w") as fh:
        fh.write(text)
    _read.cache_clear()
    return path


def main(argv=None) -> int:
    """``python -m facegeo.synth.manifest FOLDER [--write]``: check FOLDER (exit 1 on a mismatch) or rewrite the manifest."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m facegeo.synth.manifest", description=main.__doc__)
    ap.add_argument("folder", help="corpus folder (e.g. meshes_synth)")
    ap.add_argument("--write", action="store_true", help="rewrite facegeo/data/corpus_manifest.json from FOLDER")
    args = ap.parse_args(argv)
    if args.write:
        print(f"wrote {write_manifest(args.folder)}", file=sys.stderr)
        return 0
    bad = check_corpus(args.folder)
    if bad:
        print(f"{len(bad)} files differ from the manifest: {', '.join(bad[:8])}{' ...' if len(bad) > 8 else ''}",
              file=sys.stderr)
        return 1
    print(f"{args.folder}: every file matches the manifest", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
