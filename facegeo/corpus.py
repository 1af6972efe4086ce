"""The committed synthetic corpus (``meshes_synth/``): identities x expressions on one topology.

>>> from facegeo.corpus import Corpus
>>> c = Corpus.load()                       # $FACEGEO_CORPUS, <repo>/meshes_synth or the cache
>>> v = c.vertices("id03", "smile")         # (n, 3) float64 mm (float32-rounded, as stored)
>>> mouth = c.region_mask("mouth")          # lips and inner mouth included
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import MeshFileError, TopologyError, UnknownNameError
from .landmarks import LandmarkDefinition

__all__ = ["Corpus", "corpus_models", "generate_cached_corpus", "MODEL_COMPONENTS"]

# Components per expression model of :meth:`Corpus.expression_models`: the 64 identities reduced
# to 32 principal subjects. `python benchmarks/eval_fit.py --components K` measures the choice
# (K = 31: flow error within 0.003 of all 63 components, the joint fit 1.2x the time of 15, not 1.7x).
MODEL_COMPONENTS = 31


@dataclass(frozen=True, eq=False)
class Corpus:
    """A folder of ``idNN_<expression>.ply`` meshes sharing one face array, plus ``metadata.json``.

    Attributes
    ----------
    path : Path
    faces : (m, 3) int64, shared by every mesh
    identities : tuple of str, e.g. ``("id00", ...)``
    expressions : tuple of str, neutral first
    landmarks : LandmarkDefinition
    regions : (n,) int64, index into ``region_names`` per vertex
    region_names : tuple of str
    metadata : dict, the parsed ``metadata.json``
    """

    path: Path
    faces: np.ndarray
    identities: tuple
    expressions: tuple
    landmarks: LandmarkDefinition
    regions: np.ndarray
    region_names: tuple
    metadata: dict = field(repr=False)
    _vertices: dict = field(repr=False)
    _colors: dict = field(repr=False)

    @classmethod
    def load(cls, path=None) -> "Corpus":
        """Read every mesh of the corpus at ``path`` (default :func:`facegeo.paths.corpus_dir`).

        Without ``path`` and outside a source checkout (an installed package, no
        ``$FACEGEO_CORPUS``), the corpus is generated on first use into
        :func:`facegeo.paths.corpus_cache_dir` by :func:`generate_cached_corpus`.

        The arrays are read once and cached (keyed by the folder and its files' sizes and
        modification times); the arrays handed out are read-only views, copy before editing.

        Raises
        ------
        MeshFileError
            Missing folder, metadata or mesh file, or a malformed one.
        TopologyError
            A mesh whose faces differ from the shared ones, or whose vertex count differs.
        """
        from .mesh import check_same_topology, read_mesh
        from .paths import corpus_cache_dir, corpus_dir

        root = Path(path) if path is not None else corpus_dir()
        meta_path = root / "metadata.json"
        if path is None and not meta_path.is_file() and root == corpus_cache_dir():
            generate_cached_corpus(root)
        if not meta_path.is_file():
            raise MeshFileError(f"no corpus at {root}: metadata.json not found")
        key = _cache_key(root)
        if key in _CACHE:
            return _CACHE[key]
        meta, identities, expressions, region_names, regions, landmarks, n_vertices = _read_metadata(meta_path)
        faces = None
        verts, cols = {}, {}
        for ident in identities:
            for expr in expressions:
                p = root / f"{ident}_{expr}.ply"
                m = read_mesh(p)
                if faces is None:
                    faces = m.faces
                    if meta.get("n_faces", len(faces)) != len(faces):
                        raise TopologyError(f"{p}: {len(faces)} faces, metadata says {meta['n_faces']!r}")
                else:
                    check_same_topology(faces, m.faces, f"{p.name} and {identities[0]}_{expressions[0]}.ply")
                if len(m.vertices) != n_vertices:
                    raise TopologyError(f"{p}: {len(m.vertices)} vertices, metadata says {n_vertices}")
                if m.colors is None:
                    raise MeshFileError(f"{p} has no vertex colours")
                m.vertices.setflags(write=False)
                m.colors.setflags(write=False)
                verts[ident, expr] = m.vertices
                cols[ident, expr] = m.colors
        if len(regions) != n_vertices:
            raise MeshFileError(f"malformed {meta_path}: {len(regions)} region labels for {n_vertices} vertices")
        faces.setflags(write=False)
        regions.setflags(write=False)
        corpus = cls(root, faces, identities, expressions, landmarks, regions, region_names, meta, verts, cols)
        _CACHE[key] = corpus
        return corpus

    # -- names ----------------------------------------------------------------------------
    def _check(self, identity: str, expression: str) -> None:
        if identity not in self.identities:
            raise UnknownNameError(f"unknown identity {identity!r}; known: {', '.join(self.identities)}")
        if expression not in self.expressions:
            raise UnknownNameError(f"unknown expression {expression!r}; known: {', '.join(self.expressions)}")

    @property
    def n_vertices(self) -> int:
        return len(self.regions)

    def region_mask(self, *names) -> np.ndarray:
        """``(n,)`` bool: vertices in any of the named regions.

        A region's parts are included (metadata ``region_parts``; ``"mouth"`` includes
        ``"lips"`` and ``"inner_mouth"``).
        """
        parts = self.metadata.get("region_parts", {})
        wanted = set()
        for name in names:
            if name not in self.region_names:
                raise UnknownNameError(f"unknown region {name!r}; known: {', '.join(self.region_names)}")
            wanted.add(name)
            wanted.update(parts.get(name, ()))
        idx = [self.region_names.index(n) for n in sorted(wanted)]
        return np.isin(self.regions, idx)

    def vertices(self, identity: str, expression: str) -> np.ndarray:
        """``(n, 3)`` float64 mm (a read-only view of the cached array)."""
        self._check(identity, expression)
        return self._vertices[identity, expression]

    def colors(self, identity: str, expression: str = "neutral") -> np.ndarray:
        """``(n, 3)`` float64 albedo in [0, 1] (read-only)."""
        self._check(identity, expression)
        return self._colors[identity, expression]

    def expression_models(self, components: int | None = MODEL_COMPONENTS) -> dict:
        """The corpus's per-expression PCA models (str -> PCAModel, training shapes kept):
        :func:`facegeo.models.build_expression_models` with ``components`` (``None``: every
        identity a subject; so is a corpus with at most ``components + 1`` identities)."""
        from .models import build_expression_models

        return build_expression_models(self.stack(), self.expressions, components=components)

    def stack(self) -> np.ndarray:
        """``(I, E, n, 3)`` float64 copy: identities x expressions in the order of the attributes."""
        return np.stack([np.stack([self._vertices[i, e] for e in self.expressions]) for i in self.identities])


_CACHE: dict = {}


def _cache_key(root: Path):
    """The folder and the size and modification time of its files: a rewritten corpus reloads."""
    files = sorted(p for p in root.iterdir() if p.suffix in (".ply", ".json"))
    return (str(root.resolve()),) + tuple((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in files)


def generate_cached_corpus(root=None, *, progress: bool = True) -> Path:
    """Write the corpus the package's manifest describes into ``root`` and check its bytes.

    ``root`` defaults to :func:`facegeo.paths.corpus_cache_dir`. The files are written into a
    temporary sibling folder and renamed into place, so concurrent first uses leave one
    complete corpus. Every file is compared with the manifest's SHA-256; a mismatch (a
    generator run with other numpy/scipy versions than the pinned ones) keeps the corpus and
    warns with the names of the files that differ. Returns ``root``.
    """
    from .paths import corpus_cache_dir
    from .synth import write_corpus
    from .synth.manifest import check_corpus, load_manifest

    root = Path(root) if root is not None else corpus_cache_dir()
    if (root / "metadata.json").is_file():
        return root
    manifest = load_manifest()
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = root.parent / f".{root.name}.{os.getpid()}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    if progress:
        print(f"facegeo: generating the synthetic corpus into {root} (once)", file=sys.stderr)
    try:
        write_corpus(tmp, manifest["n_identities"], manifest["seed"], progress=progress)
        bad = check_corpus(tmp, manifest=manifest)
        try:
            os.rename(tmp, root)
        except OSError:            # another process was first: keep its corpus
            if not (root / "metadata.json").is_file():
                raise
            return root
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if bad:
        import numpy
        import scipy

        warnings.warn(f"the corpus generated in {root} differs from the committed one in {len(bad)} files "
                      f"({', '.join(bad[:4])}{' ...' if len(bad) > 4 else ''}); numpy {numpy.__version__}, "
                      f"scipy {scipy.__version__}: figures may differ from the published ones in the last digits",
                      RuntimeWarning, stacklevel=2)
    return root


_NAME = re.compile(r"[A-Za-z0-9_+-]{1,64}")


def _names(meta: dict, key: str, meta_path: Path, *, pattern: bool = True) -> tuple:
    value = meta[key]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise MeshFileError(f"malformed {meta_path}: {key!r} must be a non-empty list of names")
    if pattern and not all(_NAME.fullmatch(v) for v in value):
        raise MeshFileError(f"malformed {meta_path}: {key!r} holds a name that is not 1-64 letters, digits, _ + -")
    if len(set(value)) != len(value):
        raise MeshFileError(f"malformed {meta_path}: {key!r} repeats a name")
    return tuple(value)


def _read_metadata(meta_path: Path):
    """The corpus metadata, checked: names, region labels within the region names, a landmark
    definition within the vertex count. Raises MeshFileError naming the file."""
    from .validate import check_index_list

    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise MeshFileError(f"cannot read {meta_path}: {type(exc).__name__}: {str(exc)[:200]}") from None
    if not isinstance(meta, dict):
        raise MeshFileError(f"malformed {meta_path}: expected a JSON object")
    try:
        identities = _names(meta, "identities", meta_path)
        expressions = _names(meta, "expressions", meta_path)
        region_names = _names(meta, "region_names", meta_path, pattern=False)
        n_vertices = meta["n_vertices"]
        if not isinstance(n_vertices, int) or isinstance(n_vertices, bool) or not 3 <= n_vertices <= 10_000_000:
            raise MeshFileError(f"malformed {meta_path}: n_vertices must be an integer from 3 to 1e7, got {n_vertices!r}")
        n_faces = meta.get("n_faces", 1)
        if not isinstance(n_faces, int) or isinstance(n_faces, bool) or n_faces < 1:
            raise MeshFileError(f"malformed {meta_path}: n_faces must be a positive integer, got {n_faces!r}")
        regions = check_index_list("regions", meta["regions"], len(region_names))
        landmarks = LandmarkDefinition.from_json(meta["landmarks"], n_vertices=n_vertices, source=meta_path)
    except KeyError as exc:
        raise MeshFileError(f"malformed {meta_path}: missing {exc}") from None
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        if isinstance(exc, MeshFileError):
            raise
        raise MeshFileError(f"malformed {meta_path}: {type(exc).__name__}: {str(exc)[:200]}") from None
    return meta, identities, expressions, region_names, regions, landmarks, n_vertices


_MODELS_CACHE_VERSION = 1


def corpus_models(path=None, components: int | None = MODEL_COMPONENTS, *, cache: bool = True):
    """``(models, faces, definition)`` of the corpus: :meth:`Corpus.expression_models` with its
    topology, read from a disk cache when one was written for the same corpus files.

    Building the models reads every mesh (and imports trimesh) and takes a second or more; the
    cache (``facegeo.paths.cache_dir()/models/``, a :func:`facegeo.models.save_model` file with
    faces and landmarks) makes a command's start-up short. It is keyed by the corpus folder, the
    names, sizes and modification times of its files, ``components`` and the cache version, so a
    rewritten corpus never reads stale models. The arrays equal the built ones bit for bit.

    Parameters
    ----------
    path : str or Path, optional
        The corpus folder (default :func:`facegeo.paths.corpus_dir`).
    components : int or None
        As in :meth:`Corpus.expression_models`.
    cache : bool
        False: build, and neither read nor write the cache.

    Returns
    -------
    models : dict str -> PCAModel
    faces : (m, 3) int64
    definition : LandmarkDefinition
    """
    import hashlib

    from .models import load_model, save_model
    from .paths import cache_dir, corpus_cache_dir, corpus_dir

    root = Path(path) if path is not None else corpus_dir()
    if path is None and not (root / "metadata.json").is_file() and root == corpus_cache_dir():
        generate_cached_corpus(root)
    target = None
    if cache and (root / "metadata.json").is_file():
        key = repr((_MODELS_CACHE_VERSION, components, _cache_key(root))).encode()
        target = cache_dir() / "models" / f"corpus-{hashlib.sha256(key).hexdigest()[:20]}.npz"
        if target.is_file():
            try:
                models, faces, definition = load_model(target, with_topology=True)
                if isinstance(models, dict) and faces is not None and definition is not None:
                    return models, faces, definition
            except (OSError, ValueError):   # a damaged cache file: rebuild it below
                pass
    corpus = Corpus.load(root)
    models = corpus.expression_models(components)
    if target is not None:
        try:
            save_model(target, models, faces=corpus.faces, landmarks=corpus.landmarks)
        except OSError as exc:   # a read-only cache is no reason to fail
            warnings.warn(f"cannot cache the corpus models in {target}: {exc}", RuntimeWarning, stacklevel=2)
    return models, corpus.faces, corpus.landmarks
