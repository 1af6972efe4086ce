"""Saving and loading models as ``.npz`` (no pickles).

Format (version 1): every file holds ``format = "facegeo-model"``, ``version = 1`` and ``kind``.

- ``kind = "pca"``: ``mean (3n,)``, ``basis (3n, k)``, ``stddev (k,)``, ``name`` (str), and
  ``training (s, 3n)`` when the model keeps its training shapes.
- ``kind = "expression_models"`` (a dict name -> PCAModel): ``names (E,)`` str, then for model
  ``j`` the keys above prefixed ``m{j}__`` (``m0__mean``, ...).
- ``kind = "tensor"``: ``mean (3n,)``, ``core (3n, E', I')``, ``expression_factors (E, E')``,
  ``identity_factors (I, I')``, ``expressions (E,)`` str, ``neutral_index`` int, ``name`` str.

Optional in every kind: ``faces (m, 3)`` int64 and ``landmarks`` (str, the JSON of
:meth:`facegeo.landmarks.LandmarkDefinition.to_json`), so a file is enough to fit and to write meshes.
Arrays are float64; strings are numpy unicode arrays.
"""

from __future__ import annotations

import json
import os
import struct
import tokenize
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..errors import InputError, ShapeError
from ..fileio import atomic_open
from ..landmarks.definition import LandmarkDefinition
from ..validate import check_faces
from .pca import PCAModel
from .tensor import TensorModel

__all__ = ["save_model", "load_model", "NpzArchive", "DEFAULT_MAX_MEMBER_BYTES", "MAX_MEMBER_BYTES_ENV"]

DEFAULT_MAX_MEMBER_BYTES = 1 << 30
MAX_MEMBER_BYTES_ENV = "FACEGEO_MAX_MODEL_MEMBER_BYTES"
# what reading a hostile zip or .npy header can raise (besides MemoryError, which is not caught)
_ARCHIVE_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError, TypeError,
                   KeyError, NotImplementedError, RuntimeError, SyntaxError, RecursionError, OverflowError,
                   zlib.error, struct.error, UnicodeDecodeError, tokenize.TokenError)

_PCA_KEYS = ("mean", "basis", "stddev")


def _pca_arrays(m: PCAModel, prefix: str = "") -> dict:
    d = {prefix + "mean": m.mean, prefix + "basis": m.basis, prefix + "stddev": m.stddev,
         prefix + "name": np.str_(m.name)}
    if m.training is not None:
        d[prefix + "training"] = m.training
    return d


def save_model(path, model, *, faces=None, landmarks=None) -> Path:
    """Write a PCAModel, a dict of PCAModels or a TensorModel to ``path`` (.npz), atomically.

    ``faces`` (m, 3) and ``landmarks`` (a LandmarkDefinition) are stored when given.
    """
    d = {"format": np.str_("facegeo-model"), "version": np.int64(1)}
    if faces is not None:
        d["faces"] = check_faces("faces", faces)
    if landmarks is not None:
        if not isinstance(landmarks, LandmarkDefinition):
            raise InputError(f"landmarks: expected a LandmarkDefinition, got {type(landmarks).__name__}")
        d["landmarks"] = np.str_(json.dumps(landmarks.to_json()))
    if isinstance(model, PCAModel):
        d["kind"] = np.str_("pca")
        d.update(_pca_arrays(model))
    elif isinstance(model, TensorModel):
        d["kind"] = np.str_("tensor")
        d.update(mean=model.mean, core=model.core, expression_factors=model.expression_factors,
                 identity_factors=model.identity_factors, expressions=np.array(model.expressions, dtype=str),
                 neutral_index=np.int64(model.neutral_index), name=np.str_(model.name))
    elif isinstance(model, dict) and model and all(isinstance(m, PCAModel) for m in model.values()):
        d["kind"] = np.str_("expression_models")
        d["names"] = np.array(list(model), dtype=str)
        for j, m in enumerate(model.values()):
            d.update(_pca_arrays(m, f"m{j}__"))
    else:
        raise InputError(f"save_model: expected a PCAModel, a dict of PCAModels or a TensorModel, got {type(model).__name__}")
    path = Path(path)
    with atomic_open(path) as f:
        np.savez(f, **d)
    return path


class _Archive:
    """The members of a model ``.npz`` (or another facegeo ``.npz``, named by ``what`` in messages) read one
    at a time, each checked before it is inflated.

    A member's uncompressed size comes from the zip directory and must stay under ``cap``; its
    ``.npy`` header must describe exactly the bytes that follow (no object dtypes, no pickles).
    """

    def __init__(self, path: Path, cap: int, what: str = "model file"):
        self.path, self.cap, self.what = path, cap, what
        try:
            self.zf = zipfile.ZipFile(path)
            self.members = {i.filename[:-4]: i for i in self.zf.infolist() if i.filename.endswith(".npy")}
        except _ARCHIVE_ERRORS as exc:
            raise InputError(f"cannot read {what} {path}: {type(exc).__name__}: {exc}") from None
        self.total = 0

    def __contains__(self, key: str) -> bool:
        return key in self.members

    def close(self):
        self.zf.close()

    def array(self, key: str) -> np.ndarray:
        info = self.members.get(key)
        if info is None:
            raise InputError(f"{self.path}: {self.what} lacks {key}")
        if info.file_size > self.cap or self.total + info.file_size > 4 * self.cap:
            raise InputError(f"{self.path}: member {key} inflates to {info.file_size} bytes, over the cap of "
                             f"{self.cap} (raise it with max_member_bytes= or ${MAX_MEMBER_BYTES_ENV})")
        self.total += info.file_size
        try:
            with self.zf.open(info) as f:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
                elif version in ((2, 0), (3, 0)):
                    shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
                else:
                    raise ValueError(f"unsupported .npy version {version}")
                if dtype.hasobject or dtype.kind not in "biufUS" or dtype.subdtype is not None or dtype.itemsize == 0:
                    raise ValueError(f"unsupported dtype {dtype}")
                count = 1
                for s in shape:
                    count *= int(s)
                nbytes = count * dtype.itemsize
                if nbytes != info.file_size - f.tell():
                    raise ValueError(f"header says {shape} {dtype} = {nbytes} bytes, member holds "
                                     f"{info.file_size - f.tell()}")
                data = bytearray(nbytes)  # writable, like np.load's arrays
                got = f.readinto(data)
        except _ARCHIVE_ERRORS as exc:
            raise InputError(f"{self.path}: cannot read member {key}: {type(exc).__name__}: {exc}") from None
        if got != nbytes:
            raise InputError(f"{self.path}: member {key} is truncated")
        try:
            return np.frombuffer(data, dtype).reshape(shape, order="F" if fortran else "C")
        except ValueError as exc:
            raise InputError(f"{self.path}: cannot read member {key}: {exc}") from None

    def string(self, key: str, default: str | None = None) -> str:
        """A 0-d unicode member as str (``default`` when absent and a default is given)."""
        if key not in self and default is not None:
            return default
        a = self.array(key)
        if a.shape != () or a.dtype.kind != "U":
            raise InputError(f"{self.path}: {key} must be a string scalar, got a {a.dtype} array of shape {a.shape}")
        return str(a[()])

    def integer(self, key: str) -> int:
        a = self.array(key)
        if a.shape != () or a.dtype.kind not in "iu":
            raise InputError(f"{self.path}: {key} must be an integer scalar, got a {a.dtype} array of shape {a.shape}")
        return int(a[()])

    def strings(self, key: str) -> tuple[str, ...]:
        a = self.array(key)
        if a.ndim != 1 or a.dtype.kind != "U":
            raise InputError(f"{self.path}: {key} must be a 1-d string array, got a {a.dtype} array of shape {a.shape}")
        return tuple(str(x) for x in a)

    def floats(self, key: str) -> np.ndarray:
        a = self.array(key)
        if a.dtype.kind not in "fiu":
            raise InputError(f"{self.path}: {key} must be a numeric array, got dtype {a.dtype}")
        return a


NpzArchive = _Archive
"""The hardened ``.npz`` reader, for other facegeo file kinds (tracks): ``NpzArchive(path, cap, what)``."""


def _member_cap(max_member_bytes) -> int:
    source = "max_member_bytes"
    if max_member_bytes is None:
        env = os.environ.get(MAX_MEMBER_BYTES_ENV, "").strip()
        if not env:
            return DEFAULT_MAX_MEMBER_BYTES
        max_member_bytes, source = env, MAX_MEMBER_BYTES_ENV
    try:
        cap = int(max_member_bytes)
    except (TypeError, ValueError, OverflowError):
        cap = 0
    if cap <= 0:
        raise InputError(f"{source}: expected a positive integer byte count, got {max_member_bytes!r}")
    return cap


def _pca_from(z: _Archive, prefix: str) -> PCAModel:
    missing = [k for k in _PCA_KEYS if prefix + k not in z]
    if missing:
        raise InputError(f"{z.path}: model file lacks {', '.join(prefix + k for k in missing)}")
    training = z.floats(prefix + "training") if prefix + "training" in z else None
    name = z.string(prefix + "name", "")
    return PCAModel(z.floats(prefix + "mean"), z.floats(prefix + "basis"), z.floats(prefix + "stddev"), name, training)


def load_model(path, *, with_topology: bool = False, max_member_bytes: int | None = None):
    """Read a file written by :func:`save_model`: a PCAModel, a dict of PCAModels or a TensorModel.

    Only the members the model's kind needs are read (``faces`` and ``landmarks`` only with
    ``with_topology``); each member's uncompressed size is taken from the zip directory and
    refused above ``max_member_bytes`` before anything is inflated.

    Parameters
    ----------
    with_topology : bool
        Return ``(model, faces (m, 3) int64 or None, LandmarkDefinition or None)``.
    max_member_bytes : int, optional
        Largest uncompressed member accepted (default ``$FACEGEO_MAX_MODEL_MEMBER_BYTES`` or
        1 GiB); the members read may total four times this.

    Raises
    ------
    InputError
        Missing file, not a facegeo model, unknown version/kind, missing, oversized or malformed
        members, scalars of the wrong type, or data that breaks the contract: non-finite arrays,
        inconsistent shapes, an empty model, faces or landmarks outside the model's vertices.
        The message names the file.
    """
    path = Path(path)
    cap = _member_cap(max_member_bytes)
    if not path.is_file():
        raise InputError(f"model file not found: {path}")
    z = _Archive(path, cap)
    try:
        if "format" not in z or z.string("format") != "facegeo-model":
            raise InputError(f"{path}: not a facegeo model file (no format='facegeo-model')")
        version = z.integer("version") if "version" in z else None
        if version != 1:
            raise InputError(f"{path}: unsupported model file version {version}")
        try:
            model = _model_from(z)
        except ShapeError as exc:
            raise InputError(f"{path}: {exc}") from None
        if not with_topology:
            return model
        n = model.n_vertices if not isinstance(model, dict) else next(iter(model.values())).n_vertices
        faces = None
        if "faces" in z:
            try:
                faces = check_faces("faces", z.floats("faces"), n)
            except ShapeError as exc:
                raise InputError(f"{path}: {exc}") from None
            if len(faces) == 0:
                raise InputError(f"{path}: faces: the model file holds an empty face array")
        landmarks = None
        if "landmarks" in z:
            try:
                data = json.loads(z.string("landmarks"))
            except (ValueError, RecursionError) as exc:
                raise InputError(f"{path}: malformed landmark definition: {type(exc).__name__}: {exc}") from None
            landmarks = LandmarkDefinition.from_json(data, n_vertices=n, source=path)
        return model, faces, landmarks
    finally:
        z.close()


def _model_from(z: _Archive):
    kind = z.string("kind", "")
    if kind == "pca":
        model = _pca_from(z, "")
        if model.n_vertices == 0:
            raise InputError(f"{z.path}: empty model (no vertices)")
        return model
    if kind == "expression_models":
        if "names" not in z:
            raise InputError(f"{z.path}: model file lacks names")
        names = z.strings("names")
        if not names:
            raise InputError(f"{z.path}: expression model file holds no models (names is empty)")
        if len(set(names)) != len(names):
            raise InputError(f"{z.path}: repeated expression names in {list(names)}")
        models = {n: _pca_from(z, f"m{j}__") for j, n in enumerate(names)}
        sizes = {m.n_vertices for m in models.values()}
        if len(sizes) != 1 or 0 in sizes:
            raise InputError(f"{z.path}: the expression models must share one non-zero vertex count, got "
                             f"{sorted(sizes)}")
        return models
    if kind == "tensor":
        keys = ("mean", "core", "expression_factors", "identity_factors", "expressions", "neutral_index")
        missing = [k for k in keys if k not in z]
        if missing:
            raise InputError(f"{z.path}: tensor model file lacks {', '.join(missing)}")
        model = TensorModel(z.floats("mean"), z.floats("core"), z.floats("expression_factors"),
                            z.floats("identity_factors"), z.strings("expressions"), z.integer("neutral_index"),
                            z.string("name", ""))
        if model.n_vertices == 0 or len(model.expressions) == 0:
            raise InputError(f"{z.path}: empty tensor model ({model.n_vertices} vertices, "
                             f"{len(model.expressions)} expressions)")
        return model
    raise InputError(f"{z.path}: unknown model kind {kind!r}")
