"""The Surrey Face Model (SFM, eos project) from its binary files, as facegeo objects.

Files (in ``<shared data>/sfm``, see ``../shared/data/README.md``): ``sfm_shape_3448.bin`` (cereal
binary eos ``MorphableModel``), ``expression_blendshapes_3448.bin``, ``ibug_to_sfm.txt`` (TOML,
1-based iBUG numbers -> vertex index) and ``sfm_model_contours.json`` (17 right + 17 left contour
vertices). The SFM is non-commercial: use it for tests and benchmarks only.

Landmark definition: the 51 inner iBUG points come from the mapping; the two inner mouth
corners (iBUG 61 and 65, 0-based 60 and 64) are not mapped there and use the outer corners
(49 and 55) instead (``SurreyModel.mapped`` says which points are truly mapped). The chin (iBUG 9)
is vertex 33. For each other jaw point the candidates are the 17 contour vertices of its side:
first the nominal vertex (the contour polyline right-top -> chin -> left-top split into 16 equal
arc-length steps; point ``j`` at step ``j``), then the rest of that side ordered by distance from
it on the mean shape. Model space is millimetres, x right, y up, z towards the viewer, as in facegeo.
"""

from __future__ import annotations

import json
import struct
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, ShapeError
from ..landmarks.definition import N_JAW, N_LANDMARKS, LandmarkDefinition
from ..paths import shared_data_dir
from ..validate import check_index_list
from .pca import PCAModel, build_expression_models
from .tensor import TensorModel, build_tensor

__all__ = ["SurreyModel", "sfm_dir", "load_sfm", "read_sfm_shape", "read_blendshapes",
           "read_ibug_mapping", "read_contours", "blendshape_model", "SFM_EXPRESSIONS"]

SFM_EXPRESSIONS = ("anger", "disgust", "fear", "happiness", "sadness", "surprise")
_SHAPE_FILE = "sfm_shape_3448.bin"
_BLEND_FILE = "expression_blendshapes_3448.bin"
_MAP_FILE = "ibug_to_sfm.txt"
_CONTOUR_FILE = "sfm_model_contours.json"
_MAX_FILE_BYTES = 512 << 20  # the SFM files are a few MB; refuse anything far larger before reading it
_MAX_VERTEX = 2 ** 31 - 1  # the cereal files store vertex indices as int32


class _Reader:
    """Little-endian cursor over a cereal binary archive with bounds checks."""

    def __init__(self, path: Path):
        self.path = path
        self.data = _read_bytes(path)
        self.pos = 0

    def take(self, n: int, what: str) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise InputError(f"{self.path.name}: truncated or malformed: {what} needs {n} bytes at offset "
                             f"{self.pos}, file has {len(self.data)}")
        b = self.data[self.pos:self.pos + n]
        self.pos += n
        return b

    def scalar(self, fmt: str, what: str):
        return struct.unpack("<" + fmt, self.take(struct.calcsize(fmt), what))[0]

    def matrix(self, what: str, max_elems: int = 50_000_000) -> np.ndarray:
        """Eigen float matrix: int32 rows, int32 cols, rows*cols float32 column-major -> float64."""
        rows, cols = self.scalar("i", what + " rows"), self.scalar("i", what + " cols")
        if rows < 0 or cols < 0 or rows * cols > max_elems:
            raise InputError(f"{self.path.name}: malformed {what}: {rows} x {cols} matrix")
        a = np.frombuffer(self.take(4 * rows * cols, what), dtype="<f4")
        if not np.all(np.isfinite(a)):
            raise InputError(f"{self.path.name}: malformed {what}: NaN or infinite values")
        return a.reshape(cols, rows).T.astype(np.float64)

    def count(self, what: str, item_size: int) -> int:
        n = self.scalar("Q", what + " count")
        if n * item_size > len(self.data) - self.pos:
            raise InputError(f"{self.path.name}: truncated or malformed: {what} count {n} exceeds the file")
        return n

    def triangles(self, what: str) -> np.ndarray:
        n = self.count(what, 12)
        return np.frombuffer(self.take(12 * n, what), dtype="<i4").reshape(n, 3).astype(np.int64)

    def string(self, what: str) -> str:
        n = self.count(what, 1)
        return self.take(n, what).decode("utf-8", errors="replace")

    def done(self):
        if self.pos != len(self.data):
            raise InputError(f"{self.path.name}: malformed: {len(self.data) - self.pos} bytes left after "
                             f"reading to offset {self.pos}")


def read_sfm_shape(path) -> tuple[PCAModel, np.ndarray, np.ndarray]:
    """Read ``sfm_shape_3448.bin``: (shape PCAModel, faces (m, 3) int64, texcoords (n, 2)).

    The PCAModel's ``stddev`` is ``sqrt(eigenvalues)``. Raises InputError for truncated or
    malformed files (every byte must be consumed).
    """
    r = _Reader(Path(path))
    version = r.scalar("I", "class version")
    if version != 1:
        raise InputError(f"{r.path.name}: unsupported MorphableModel class version {version}")
    mean = r.matrix("shape mean")
    basis = r.matrix("shape basis")
    eig = r.matrix("shape eigenvalues")
    faces = r.triangles("shape triangles")
    for what in ("colour mean", "colour basis", "colour eigenvalues"):
        r.matrix(what)
    r.triangles("colour triangles")
    ntc = r.count("texture coordinates", 16)
    tc = np.frombuffer(r.take(16 * ntc, "texture coordinates"), dtype="<f8").reshape(ntc, 2).copy()
    r.done()
    if mean.shape[1] != 1 or mean.shape[0] % 3 or basis.shape[0] != mean.shape[0] or eig.shape != (basis.shape[1], 1):
        raise InputError(f"{r.path.name}: inconsistent shapes: mean {mean.shape}, basis {basis.shape}, "
                         f"eigenvalues {eig.shape}")
    n = mean.shape[0] // 3
    if n == 0 or len(faces) == 0:
        raise InputError(f"{r.path.name}: empty model: {n} vertices, {len(faces)} triangles")
    if faces.min() < 0 or faces.max() >= n:
        raise InputError(f"{r.path.name}: triangle indices outside [0, {n})")
    if not np.all(np.isfinite(tc)):
        raise InputError(f"{r.path.name}: malformed texture coordinates: NaN or infinite values")
    try:
        model = PCAModel(mean[:, 0], basis, np.sqrt(np.maximum(eig[:, 0], 0.0)), "sfm")
    except ShapeError as exc:
        raise InputError(f"{r.path.name}: {exc}") from None
    return model, faces, tc


def read_blendshapes(path, n_vertices: int | None = None) -> dict[str, np.ndarray]:
    """Read ``expression_blendshapes_3448.bin``: name -> ``(n, 3)`` deformation (mm)."""
    r = _Reader(Path(path))
    n = r.count("blendshapes", 16)
    if n == 0:
        raise InputError(f"{r.path.name}: holds no blendshapes")
    out = {}
    for j in range(n):
        name = r.string(f"blendshape {j} name")
        if name in out:
            raise InputError(f"{r.path.name}: blendshape name {name!r} repeated")
        d = r.matrix(f"blendshape {name!r} deformation")
        if d.shape[1] != 1 or d.shape[0] % 3 or (n_vertices is not None and d.shape[0] != 3 * n_vertices):
            raise InputError(f"{r.path.name}: blendshape {name!r} has shape {d.shape}")
        out[name] = np.ascontiguousarray(d[:, 0].reshape(-1, 3))
    r.done()
    return out


def _read_bytes(path: Path) -> bytes:
    try:
        size = path.stat().st_size
        if size > _MAX_FILE_BYTES:
            raise InputError(f"{path}: {size} bytes, far larger than any SFM file (limit {_MAX_FILE_BYTES})")
        return path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None


def _read_text(path: Path, what: str) -> str:
    try:
        return _read_bytes(path).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"cannot read {what} {path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None


def read_ibug_mapping(path) -> dict[int, int]:
    """``ibug_to_sfm.txt``: 0-based iBUG landmark index -> vertex index.

    The TOML file holds a table ``[landmark_mappings]`` of ``"<1-based iBUG number>" = <vertex>``
    pairs; numbers must be decimal integers 1..68 and vertices non-negative integers (int32).

    Raises
    ------
    InputError
        Unreadable or malformed file, wrong types, numbers out of range (names the file).
    """
    path = Path(path)
    text = _read_text(path, "landmark mapping")
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError, ValueError, OverflowError) as exc:
        raise InputError(f"cannot read landmark mapping {path}: {type(exc).__name__}: {exc}") from None
    table = data.get("landmark_mappings")
    if not isinstance(table, dict):
        raise InputError(f"{path}: expected a [landmark_mappings] table, got {type(table).__name__}")
    out = {}
    for k, v in table.items():
        if not (k.isascii() and k.isdigit() and len(k) <= 3 and 1 <= int(k) <= N_LANDMARKS):
            raise InputError(f"{path}: landmark_mappings key {k[:20]!r} is not an iBUG point number 1..{N_LANDMARKS}")
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= _MAX_VERTEX:
            shown = type(v).__name__ if not isinstance(v, int) or isinstance(v, bool) or abs(v) > 10 ** 30 else v
            raise InputError(f"{path}: landmark_mappings[{k}]: expected a vertex index in [0, 2^31), got {shown}")
        out[int(k) - 1] = v
    return out


def read_contours(path) -> tuple[np.ndarray, np.ndarray]:
    """``sfm_model_contours.json``: (right (k,), left (k,)) vertex indices, ear side first.

    Raises
    ------
    InputError
        Unreadable or malformed JSON (deep nesting included), missing keys, contour lists that
        are not non-empty lists of non-negative integers (names the file).
    """
    path = Path(path)
    text = _read_text(path, "contour file")
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise InputError(f"cannot read contour file {path}: {type(exc).__name__}: {exc}") from None
    d = data.get("model_contour") if isinstance(data, dict) else None
    if not isinstance(d, dict) or "right_contour" not in d or "left_contour" not in d:
        raise InputError(f"{path}: expected {{\"model_contour\": {{\"right_contour\": [...], \"left_contour\": [...]}}}}")
    try:
        return tuple(check_index_list(f"{path}: {k}", d[k], _MAX_VERTEX + 1, min_length=1)
                     for k in ("right_contour", "left_contour"))
    except ShapeError as exc:
        raise InputError(str(exc)) from None


@dataclass(frozen=True)
class SurreyModel:
    """The SFM as facegeo objects.

    Attributes
    ----------
    shape_model : PCAModel
        63-component identity model (3448 vertices).
    blendshapes : dict str -> (n, 3)
        The six expression deformations (mm).
    faces : (6736, 3) int64
    texcoords : (n, 2) float64
    landmarks : LandmarkDefinition
    mapped : (68,) bool
        True where the iBUG point has its own vertex in ``ibug_to_sfm.txt`` (jaw points are
        contour-matched; 60 and 64 borrow the outer mouth corners).
    expression_models : dict str -> PCAModel
        ``neutral`` plus one per blendshape, over ``n_identities`` identities sampled from the
        shape model (seeded), each shape = identity + blendshape; training shapes kept.
    stack : (I, 7, n, 3)
        Those sampled shapes (identity x [neutral, *blendshapes]).
    """

    shape_model: PCAModel
    blendshapes: dict
    faces: np.ndarray
    texcoords: np.ndarray
    landmarks: LandmarkDefinition
    mapped: np.ndarray
    expression_models: dict
    stack: np.ndarray

    @property
    def expressions(self) -> tuple[str, ...]:
        return tuple(self.expression_models)

    def tensor(self, **kwargs) -> TensorModel:
        """A :class:`TensorModel` of :attr:`stack` (keywords go to :func:`build_tensor`)."""
        return build_tensor(self.stack, expressions=self.expressions, name="sfm_tensor", **kwargs)


def sfm_dir() -> Path | None:
    """``<shared data>/sfm`` if it holds the model files, else None."""
    base = shared_data_dir()
    if base is None:
        return None
    d = base / "sfm"
    return d if all((d / f).is_file() for f in (_SHAPE_FILE, _BLEND_FILE, _MAP_FILE, _CONTOUR_FILE)) else None


def _definition(mean: np.ndarray, mapping: dict[int, int], right: np.ndarray, left: np.ndarray, source=_MAP_FILE):
    inner_idx = list(range(N_JAW, N_LANDMARKS))
    substitutes = {60: 48, 64: 54}
    mapped = np.zeros(N_LANDMARKS, bool)
    inner = []
    for k in inner_idx:
        if k in mapping:
            mapped[k] = True
            inner.append(mapping[k])
        elif k in substitutes and substitutes[k] in mapping:
            inner.append(mapping[substitutes[k]])
        else:
            raise InputError(f"{source}: landmark mapping has no vertex for iBUG point {k + 1}")
    chin = mapping.get(8)
    if chin is None:
        raise InputError(f"{source}: landmark mapping has no vertex for the chin (iBUG point 9)")
    mapped[8] = True
    # nominal jaw vertices: equal arc-length steps along right-top -> chin -> left-top
    line = np.concatenate([right, [chin], left[::-1]])
    pts = mean[line]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    contour = []
    for j in range(N_JAW):
        if j == 8:
            contour.append(np.array([chin]))
            continue
        side = right if j < 8 else left
        target = arc[-1] * j / (N_JAW - 1)
        on_side = np.isin(line, side)
        nominal = line[on_side][np.argmin(np.abs(arc[on_side] - target))]
        order = np.argsort(np.linalg.norm(mean[side] - mean[nominal], axis=1), kind="stable")
        contour.append(side[order])
    return LandmarkDefinition(np.asarray(inner), tuple(contour)), mapped


def load_sfm(data_dir=None, *, n_identities: int = 16, seed: int = 0) -> SurreyModel:
    """Load the SFM from ``data_dir`` (default :func:`sfm_dir`).

    Parameters
    ----------
    n_identities : int
        Identities sampled (standard-normal coefficients, ``default_rng(seed)``) for the
        per-expression models.

    Raises
    ------
    InputError
        If the folder or a file is missing, truncated or malformed.
    """
    try:
        n_identities = int(n_identities)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"n_identities: expected a positive integer, got {n_identities!r}") from None
    if n_identities < 1:
        raise InputError(f"n_identities: expected a positive integer, got {n_identities}")
    d = Path(data_dir) if data_dir is not None else sfm_dir()
    if d is None:
        raise InputError("Surrey Face Model data not found: set FACEGEO_DATA or put the files in ../shared/data/sfm")
    for f in (_SHAPE_FILE, _BLEND_FILE, _MAP_FILE, _CONTOUR_FILE):
        if not (d / f).is_file():
            raise InputError(f"Surrey Face Model file missing: {d / f}")
    model, faces, tc = read_sfm_shape(d / _SHAPE_FILE)
    n = model.n_vertices
    blend = read_blendshapes(d / _BLEND_FILE, n)
    mapping = read_ibug_mapping(d / _MAP_FILE)
    right, left = read_contours(d / _CONTOUR_FILE)
    mean = model.mean.reshape(-1, 3)
    for f, idx in [*((_MAP_FILE, i) for i in mapping.values()), *((_CONTOUR_FILE, i) for i in [*right, *left])]:
        if not 0 <= idx < n:
            raise InputError(f"{d / f}: SFM landmark/contour vertex {idx} outside the model's [0, {n})")
    definition, mapped = _definition(mean, mapping, right, left, d / _MAP_FILE)
    rng = np.random.default_rng(seed)
    ids = np.stack([model.shape(rng.standard_normal(model.n_components)) for _ in range(n_identities)])
    names = ["neutral", *blend]
    stack = np.stack([ids] + [ids + blend[b] for b in blend], axis=1)
    return SurreyModel(model, blend, faces, tc, definition, mapped,
                       build_expression_models(stack, names), stack)


def blendshape_model(sfm: SurreyModel, blend_sd: float = 1.0, name: str = "sfm_blend") -> PCAModel:
    """One linear model of the SFM with continuous expression, as eos fits it (without its NNLS).

    ``mean`` = the shape model's mean; ``basis`` = its 63 components, then one column per
    blendshape (its deformation over its norm); ``stddev`` = the shape model's, then ``blend_sd``
    times each blendshape's norm (mm). So coefficient ``1 / blend_sd`` of blendshape ``j`` (in its
    SDs) adds that whole blendshape, and coefficients are unconstrained (eos: non-negative).
    The blendshape columns are not orthogonal to the rest, so :meth:`PCAModel.project` is not the
    least-squares coefficients of this model; the fits (``basis * stddev``) do not need it.

    Parameters
    ----------
    sfm : SurreyModel
    blend_sd : float > 0
        The prior's standard deviation of each blendshape coefficient, in whole blendshapes.
    """
    blend_sd = float(blend_sd)
    if not blend_sd > 0 or not np.isfinite(blend_sd):
        raise InputError(f"blend_sd: expected a positive number of blendshapes, got {blend_sd}")
    m = sfm.shape_model
    d = np.stack([b.ravel() for b in sfm.blendshapes.values()], axis=1)     # (3n, 6) mm
    norm = np.linalg.norm(d, axis=0)
    if not np.all(norm > 0):
        raise InputError("blendshapes: a blendshape is all zeros")
    return PCAModel(m.mean, np.concatenate([m.basis, d / norm], axis=1),
                    np.concatenate([m.stddev, blend_sd * norm]), name)
