"""A seeded mutation fuzzer over facegeo's file readers.

Every reader gets small valid seed inputs (written by facegeo's own writers or by OpenCV, in
memory, plus copies of the SFM files of ``../shared/data/sfm`` when present), and each fuzz
input is one seed changed by one to three mutations drawn from
``numpy.random.default_rng([seed, target, index])``, so an input is reproduced from its three
numbers alone. The readers run in worker subprocesses under ``RLIMIT_AS`` (an address-space
budget above the worker's size after its imports); a reader may refuse an input only with a
:class:`facegeo.errors.FacegeoError`. Anything else is a failure, recorded with its input:

- another exception (``MemoryError`` under the cap included),
- a broken contract in what the reader returned (NaN vertices, face indices past the vertices,
  an empty model, ...): ``ContractViolation``,
- a worker killed by a signal (a crash in C code, or the kernel) or a reader still running after
  ``hang_s`` seconds: ``WorkerDied`` / ``Hang``.

Mutations: bit flips, byte insertion and deletion, truncation, chunk duplication, overwriting
with boundary values (0, 0xFF.., 0x7F.., 0x80..) in 1 to 8 bytes, numeric-token replacement with
huge, negative, NaN and infinite values, word-token swaps (PLY property types), JSON structure
mutations (deep nesting, type swaps, emptied or dropped values), TOML value mutations, PNG chunk
mutations with the CRC recomputed (so the decoder is reached), and ``.npz`` member mutations
(member bytes mutated, or a member replaced by a scalar, an array, bytes, NaNs, another dtype or
shape) with the archive rebuilt.

>>> from facegeo.testing.fuzz import run_fuzz
>>> report = run_fuzz(["image_png"], 200, seed=0)
>>> report.failures        # [] when every bad input was answered with a facegeo error
"""

from __future__ import annotations

import io
import json
import os
import re
import resource
import shutil
import signal
import struct
import tempfile
import time
import traceback
import zipfile
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["TARGETS", "OWNED", "FOREIGN", "Target", "FuzzReport", "Failure", "make_seeds", "make_input",
           "run_fuzz", "minimize", "write_npz_bomb", "write_png_bomb", "ContractViolation"]

MEMORY_LIMIT = 1 << 30  # address space a worker may add to its size after imports


class ContractViolation(AssertionError):
    """A reader returned data that breaks its documented contract."""


class _Hang(BaseException):
    """Raised in a worker by SIGALRM when a reader runs past its time."""


# ---------------------------------------------------------------------------------------------
# targets: reader calls and checks of what they return
# ---------------------------------------------------------------------------------------------

def _check(cond: bool, what: str) -> None:
    if not cond:
        raise ContractViolation(what)


def _finite(a) -> bool:
    a = np.asarray(a)
    return a.dtype.kind in "iub" or (a.dtype.kind == "f" and bool(np.all(np.isfinite(a))))


def _check_faces(faces, n: int, what: str) -> None:
    f = np.asarray(faces)
    _check(f.ndim == 2 and f.shape[1] == 3 and len(f) > 0 and f.dtype.kind in "iu", f"{what}: faces {f.shape} {f.dtype}")
    _check(bool(f.min() >= 0 and f.max() < n), f"{what}: face index outside [0, {n}): [{f.min()}, {f.max()}]")


def _read_image(d: Path, name: str):
    from facegeo.imageio import load_image

    img = load_image(d / name)
    _check(img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.size > 0, f"image {img.shape} {img.dtype}")


def _read_video(d: Path, name: str):
    from facegeo.video.io import read_video_frames

    frames = read_video_frames(d / name, [0, 2])
    _check(len(frames) == 2 and all(f.dtype == np.uint8 and f.ndim == 3 for f in frames), "video frames")


def _model_vertices(model) -> int:
    return next(iter(model.values())).n_vertices if isinstance(model, dict) else model.n_vertices


def _read_model(d: Path, name: str):
    from facegeo.models import load_model

    model, faces, definition = load_model(d / name, with_topology=True)
    _check(not isinstance(model, dict) or len(model) > 0, "empty model dict")
    n = _model_vertices(model)
    _check(n > 0, "model without vertices")
    for m in (model.values() if isinstance(model, dict) else [model]):
        for k in ("mean", "basis", "stddev", "training", "core", "expression_factors", "identity_factors"):
            if getattr(m, k, None) is not None:
                _check(_finite(getattr(m, k)), f"model {k} not finite")
    if faces is not None:
        _check_faces(faces, n, "model")
    if definition is not None:
        _check(int(definition.contour_vertices.max()) < n and int(definition.inner.max()) < n, "landmarks past the vertices")


def _read_sfm_shape(d: Path, name: str):
    from facegeo.models.sfm import read_sfm_shape

    model, faces, tc = read_sfm_shape(d / name)
    _check_faces(faces, model.n_vertices, "sfm shape")
    _check(_finite(model.basis) and _finite(model.mean) and _finite(tc), "sfm shape not finite")


def _read_blendshapes(d: Path, name: str):
    from facegeo.models.sfm import read_blendshapes

    out = read_blendshapes(d / name)
    _check(len(out) > 0 and all(_finite(v) and v.ndim == 2 and v.shape[1] == 3 for v in out.values()), "blendshapes")


def _read_mapping(d: Path, name: str):
    from facegeo.models.sfm import read_ibug_mapping

    m = read_ibug_mapping(d / name)
    _check(all(isinstance(k, int) and isinstance(v, int) and 0 <= k < 68 and v >= 0 for k, v in m.items()), "mapping")


def _read_contours(d: Path, name: str):
    from facegeo.models.sfm import read_contours

    r, l = read_contours(d / name)
    _check(r.dtype == np.int64 and l.dtype == np.int64 and r.ndim == l.ndim == 1 and len(r) and len(l), "contours")


def _read_sfm_folder(d: Path, name: str):
    from facegeo.models.sfm import load_sfm

    s = load_sfm(d, n_identities=2)
    _check_faces(s.faces, s.shape_model.n_vertices, "sfm")
    _check(int(s.landmarks.contour_vertices.max()) < s.shape_model.n_vertices, "sfm landmarks past the vertices")


def _read_definition(d: Path, name: str):
    from facegeo.errors import InputError
    from facegeo.landmarks.definition import LandmarkDefinition

    try:  # the harness parses the JSON; from_json takes the parsed data
        data = json.loads((d / name).read_bytes())
    except (ValueError, RecursionError) as exc:
        raise InputError(f"harness: not JSON ({type(exc).__name__})") from None
    ld = LandmarkDefinition.from_json(data, n_vertices=_SEED_VERTICES, source=d / name)
    _check(int(ld.contour_vertices.max()) < _SEED_VERTICES and ld.inner.shape == (51,), "definition")


def _read_mesh(d: Path, name: str):
    from facegeo.mesh import read_mesh

    m = read_mesh(d / name)
    _check(m.vertices.ndim == 2 and m.vertices.shape[1] == 3 and len(m.vertices) > 0, f"vertices {m.vertices.shape}")
    _check(_finite(m.vertices), "NaN or infinite vertices")
    _check_faces(m.faces, len(m.vertices), "mesh")


def _read_landmarks(d: Path, name: str):
    from facegeo.landmarks.io import read_landmarks

    lm = read_landmarks(d / name)
    _check(lm.shape == (68, 2) and _finite(lm), "landmarks")


def _read_flo(d: Path, name: str):
    from facegeo.flow.flo import read_flo

    f = read_flo(d / name)
    _check(f.ndim == 3 and f.shape[2] == 2 and f.size > 0, "flow")


def _read_corpus(d: Path, name: str):
    from facegeo import corpus

    try:
        c = corpus.Corpus.load(d)
    finally:
        corpus._CACHE.clear()  # every input is a new folder: keep the worker's memory flat
    n = c.n_vertices
    _check_faces(c.faces, n, "corpus")
    top = max(int(c.landmarks.contour_vertices.max()), int(c.landmarks.inner.max()))
    _check(top < n, "corpus landmarks past the vertices")
    _check(bool(np.all((c.regions >= 0) & (c.regions < len(c.region_names)))), "corpus region index outside region_names")
    for v in c._vertices.values():
        _check(_finite(v), "corpus vertices not finite")


@dataclass(frozen=True)
class Target:
    """A reader under test: ``call(folder, main_file)``, its seed inputs and how they mutate.

    ``kind`` picks the structure-aware mutations: ``binary``, ``text``, ``json``, ``toml``,
    ``png``, ``npz``, ``ply``. ``owned``: hardened on this branch (the CI test must pass);
    the others' tests are expected failures until their readers are fixed.
    """

    name: str
    reader: str
    call: object
    kind: str
    owned: bool


TARGETS: dict[str, Target] = {t.name: t for t in [
    Target("image_png", "facegeo.imageio.load_image", _read_image, "png", True),
    Target("image_jpeg", "facegeo.imageio.load_image", _read_image, "binary", True),
    Target("image_other", "facegeo.imageio.load_image (BMP, WebP, TIFF, PPM)", _read_image, "binary", True),
    Target("video", "facegeo.video.io.read_video_frames", _read_video, "binary", True),
    Target("model_npz", "facegeo.models.load_model", _read_model, "npz", True),
    Target("sfm_shape", "facegeo.models.sfm.read_sfm_shape", _read_sfm_shape, "binary", True),
    Target("sfm_blendshapes", "facegeo.models.sfm.read_blendshapes", _read_blendshapes, "binary", True),
    Target("sfm_mapping", "facegeo.models.sfm.read_ibug_mapping", _read_mapping, "toml", True),
    Target("sfm_contours", "facegeo.models.sfm.read_contours", _read_contours, "json", True),
    Target("sfm_folder", "facegeo.models.sfm.load_sfm", _read_sfm_folder, "mixed", True),
    Target("landmark_definition", "facegeo.landmarks.LandmarkDefinition.from_json", _read_definition, "json", True),
    Target("mesh_ply", "facegeo.mesh.read_mesh (PLY)", _read_mesh, "ply", False),
    Target("mesh_obj", "facegeo.mesh.read_mesh (OBJ)", _read_mesh, "text", False),
    Target("landmarks_pts", "facegeo.landmarks.io.read_landmarks (.pts)", _read_landmarks, "text", False),
    Target("landmarks_ljson", "facegeo.landmarks.io.read_landmarks (.ljson)", _read_landmarks, "json", False),
    Target("flo", "facegeo.flow.flo.read_flo", _read_flo, "binary", False),
    Target("corpus", "facegeo.corpus.Corpus.load", _read_corpus, "mixed", False),
]}


def _selftest_memory(d: Path, name: str):
    np.ones(3 << 30, np.uint8)  # 3 GiB: over the worker's budget, a MemoryError


def _selftest_crash(d: Path, name: str):
    os.abort()  # as a crash in C code would end the worker


# targets that check the harness itself (tests/test_fuzz.py); not part of a normal run
_SELFTEST_TARGETS = {t.name: t for t in [Target("selftest_memory", "harness check", _selftest_memory, "binary", False),
                                         Target("selftest_crash", "harness check", _selftest_crash, "binary", False)]}


def _target(name: str) -> Target:
    t = TARGETS.get(name) or _SELFTEST_TARGETS.get(name)
    if t is None:
        raise KeyError(f"unknown fuzz target {name!r}; known: {', '.join(TARGETS)}")
    return t


OWNED = tuple(k for k, t in TARGETS.items() if t.owned)
FOREIGN = tuple(k for k, t in TARGETS.items() if not t.owned)

# ---------------------------------------------------------------------------------------------
# seeds: small valid inputs, made in memory
# ---------------------------------------------------------------------------------------------

_SEED_VERTICES = 70


@dataclass(frozen=True)
class Seed:
    """One valid input: ``files`` (name -> bytes) in one folder, ``main`` the file passed to the
    reader, ``mutable`` the files a mutation may change."""

    files: dict
    main: str
    mutable: tuple


def _seed_mesh(n: int = _SEED_VERTICES):
    rng = np.random.default_rng(0)
    u, v = np.meshgrid(np.linspace(-40, 40, 10), np.linspace(-50, 50, 7))
    verts = np.stack([u.ravel(), v.ravel(), 20 * np.cos(u.ravel() / 40)], 1)[:n] + rng.normal(0, 0.1, (n, 3))
    faces = []
    for r in range(6):
        for c in range(9):
            a = r * 10 + c
            faces += [[a, a + 1, a + 10], [a + 1, a + 11, a + 10]]
    return verts, np.array(faces, np.int64), rng.random((n, 3))


def _definition_json(n: int = _SEED_VERTICES) -> dict:
    return {"inner": [int(i % n) for i in range(17, 68)], "contour": [[j, (j + 20) % n, (j + 40) % n] for j in range(17)]}


def _file_bytes(write, name: str) -> bytes:
    with tempfile.TemporaryDirectory() as t:
        write(Path(t) / name)
        return (Path(t) / name).read_bytes()


def _cereal_matrix(a: np.ndarray) -> bytes:
    a = np.asarray(a, np.float32)
    a = a.reshape(-1, 1) if a.ndim == 1 else a
    return struct.pack("<ii", *a.shape) + a.T.astype("<f4").tobytes()  # column-major


def _sfm_shape_bytes(verts: np.ndarray, faces: np.ndarray) -> bytes:
    n = len(verts)
    rng = np.random.default_rng(1)
    basis = np.linalg.qr(rng.normal(size=(3 * n, 3)))[0]
    tri = struct.pack("<Q", len(faces)) + faces.astype("<i4").tobytes()
    out = struct.pack("<I", 1) + _cereal_matrix(verts.ravel()) + _cereal_matrix(basis) + _cereal_matrix([4.0, 2.0, 1.0])
    out += tri + _cereal_matrix(np.full(3 * n, 0.5)) + _cereal_matrix(np.zeros((3 * n, 0))) + _cereal_matrix(np.zeros(0))
    out += tri + struct.pack("<Q", n) + rng.random((n, 2)).astype("<f8").tobytes()
    return out


def _blendshapes_bytes(n: int, names=("anger", "happiness")) -> bytes:
    rng = np.random.default_rng(2)
    out = struct.pack("<Q", len(names))
    for name in names:
        b = name.encode()
        out += struct.pack("<Q", len(b)) + b + _cereal_matrix(rng.normal(size=3 * n))
    return out


def _mapping_text(n: int) -> str:
    lines = ["# iBUG (1-based) -> vertex", "[landmark_mappings]"]
    lines += [f"{k} = {(k * 7) % n}" for k in range(9, 69) if k not in (61, 65) and (k == 9 or k >= 18)]
    return "\n".join(lines) + "\n"


def _contours_json(n: int) -> str:
    return json.dumps({"model_contour": {"right_contour": list(range(0, 17)), "left_contour": list(range(20, 37))}})


def _png_bytes(img) -> bytes:
    import cv2

    return cv2.imencode(".png", img)[1].tobytes()


def make_seeds() -> dict[str, list[Seed]]:
    """The valid seed inputs of every target (in memory; deterministic)."""
    import cv2

    from facegeo.flow.flo import write_flo
    from facegeo.landmarks.definition import LandmarkDefinition
    from facegeo.landmarks.io import write_landmarks
    from facegeo.mesh import write_mesh
    from facegeo.models import build_expression_models, build_pca, build_tensor, save_model

    rng = np.random.default_rng(0)
    img = np.ascontiguousarray((rng.random((24, 32, 3)) * 255).astype(np.uint8))
    grey = np.ascontiguousarray(img[:, :, 0])
    seeds: dict[str, list[Seed]] = {}

    def one(target, name, data):
        seeds.setdefault(target, []).append(Seed({name: data}, name, (name,)))

    one("image_png", "a.png", _png_bytes(img))
    one("image_png", "g.png", _png_bytes(grey))
    one("image_jpeg", "a.jpg", cv2.imencode(".jpg", img)[1].tobytes())
    one("image_jpeg", "p.jpg", cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes())
    for ext in (".bmp", ".webp", ".tif", ".ppm"):
        one("image_other", "a" + ext, cv2.imencode(ext, img)[1].tobytes())

    def video(p):
        w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
        for k in range(3):
            w.write(np.roll(img, k, axis=1))
        w.release()
    try:
        one("video", "v.avi", _file_bytes(video, "v.avi"))
    except Exception:  # no video writer in this OpenCV build: the target has no seeds
        pass

    verts, faces, colors = _seed_mesh()
    n = len(verts)
    definition = LandmarkDefinition.from_json(_definition_json())
    shapes = verts[None] + np.random.default_rng(3).normal(0, 1, (6, n, 3))
    stack = np.stack([shapes, shapes + 1.0, shapes - 0.5], axis=1)
    models = {
        "pca.npz": build_pca(shapes, variance=1.0, keep_training=True, name="p"),
        "expr.npz": build_expression_models(stack, ["neutral", "smile", "anger"]),
        "tensor.npz": build_tensor(stack, n_identity=3, expressions=["neutral", "smile", "anger"], name="t"),
    }
    for name, m in models.items():
        one("model_npz", name, _file_bytes(lambda p, m=m: save_model(p, m, faces=faces, landmarks=definition), name))

    shape_bin, blend_bin = _sfm_shape_bytes(verts, faces), _blendshapes_bytes(n)
    one("sfm_shape", "sfm_shape.bin", shape_bin)
    one("sfm_blendshapes", "blend.bin", blend_bin)
    one("sfm_mapping", "ibug_to_sfm.txt", _mapping_text(n).encode())
    one("sfm_contours", "contours.json", _contours_json(n).encode())
    from facegeo.paths import shared_data_dir

    real = shared_data_dir()
    if real is not None and (real / "sfm").is_dir():
        for target, f in (("sfm_shape", "sfm_shape_3448.bin"), ("sfm_blendshapes", "expression_blendshapes_3448.bin"),
                          ("sfm_mapping", "ibug_to_sfm.txt"), ("sfm_contours", "sfm_model_contours.json")):
            if (real / "sfm" / f).is_file():
                one(target, f, (real / "sfm" / f).read_bytes())
    sfm_files = {"sfm_shape_3448.bin": shape_bin, "expression_blendshapes_3448.bin": blend_bin,
                 "ibug_to_sfm.txt": _mapping_text(n).encode(), "sfm_model_contours.json": _contours_json(n).encode()}
    seeds["sfm_folder"] = [Seed(sfm_files, ".", tuple(sfm_files))]
    one("landmark_definition", "definition.json", json.dumps(_definition_json()).encode())

    one("mesh_ply", "m.ply", _file_bytes(lambda p: write_mesh(p, verts, faces, colors), "m.ply"))
    one("mesh_ply", "nc.ply", _file_bytes(lambda p: write_mesh(p, verts, faces), "nc.ply"))
    obj = ("".join(f"v {x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in verts)
           + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    one("mesh_obj", "m.obj", obj.encode())
    lm = np.random.default_rng(4).random((68, 2)) * 100
    one("landmarks_pts", "a.pts", _file_bytes(lambda p: write_landmarks(p, lm), "a.pts"))
    one("landmarks_ljson", "a.ljson", _file_bytes(lambda p: write_landmarks(p, lm), "a.ljson"))
    flow = np.random.default_rng(5).normal(size=(6, 8, 2)).astype(np.float32)
    one("flo", "a.flo", _file_bytes(lambda p: write_flo(p, flow), "a.flo"))

    meta = {"generator": "fuzz-seed", "n_vertices": n, "n_faces": len(faces), "identities": ["id00"],
            "expressions": ["neutral", "smile"], "region_names": ["face", "mouth", "lips"],
            "region_parts": {"mouth": ["lips"]}, "regions": [int(i % 3) for i in range(n)],
            "landmarks": _definition_json()}
    files = {"metadata.json": json.dumps(meta).encode()}
    for e, dv in (("neutral", 0.0), ("smile", 1.0)):
        files[f"id00_{e}.ply"] = _file_bytes(lambda p, dv=dv: write_mesh(p, verts + dv, faces, colors), "x.ply")
    seeds["corpus"] = [Seed(files, ".", tuple(files))]
    for t in _SELFTEST_TARGETS:
        seeds[t] = seeds["flo"]
    return seeds


# ---------------------------------------------------------------------------------------------
# mutations
# ---------------------------------------------------------------------------------------------

_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
_HOSTILE_NUMBERS = [b"1" + b"0" * 400, b"9" * 5000, b"-" + b"9" * 30, str(2 ** 63).encode(), str(2 ** 64).encode(),
                    str(-2 ** 63 - 1).encode(), b"-1", b"0", b"-0", b"1.5", b"1e999", b"-1e999", b"nan", b"NaN", b"inf",
                    b"-inf", b"Infinity", b"-Infinity", b"1e-400", b"2147483648", b"4294967296", b"65536",
                    b"true", b"null", b"\"7\"", b"[]", b"{}", b"0x10", b"1_000"]
_PLY_WORDS = [b"uchar", b"char", b"uint8", b"int8", b"short", b"ushort", b"int", b"uint", b"int32", b"uint32",
              b"float", b"double", b"float32", b"float64", b"list", b"vertex", b"face", b"binary_little_endian",
              b"binary_big_endian", b"ascii", b"element", b"property"]
_BOUNDARY = [b"\x00", b"\xff", b"\x7f", b"\x80"]


def _bitflip(rng, b: bytes) -> bytes:
    if not b:
        return b
    a = bytearray(b)
    for _ in range(int(rng.integers(1, 9))):
        i = int(rng.integers(len(a)))
        a[i] ^= 1 << int(rng.integers(8))
    return bytes(a)


def _insert(rng, b: bytes) -> bytes:
    i = int(rng.integers(len(b) + 1))
    return b[:i] + rng.bytes(int(rng.integers(1, 17))) + b[i:]


def _delete(rng, b: bytes) -> bytes:
    if not b:
        return b
    i = int(rng.integers(len(b)))
    return b[:i] + b[i + int(rng.integers(1, max(2, min(64, len(b) - i + 1)))):]


def _truncate(rng, b: bytes) -> bytes:
    return b[:int(rng.integers(len(b) + 1))]


def _duplicate(rng, b: bytes) -> bytes:
    if not b:
        return b
    i = int(rng.integers(len(b)))
    j = min(len(b), i + int(rng.integers(1, 257)))
    k = int(rng.integers(len(b) + 1))
    return b[:k] + b[i:j] * int(rng.choice([1, 2, 16, 256])) + b[k:]


def _boundary(rng, b: bytes) -> bytes:
    if not b:
        return b
    width = int(rng.choice([1, 2, 4, 8]))
    fill = _BOUNDARY[int(rng.integers(len(_BOUNDARY)))]
    value = (fill if fill in (b"\x00", b"\xff") else b"\xff" * (width - 1) + fill) if width > 1 else fill
    value = value[:width].ljust(width, fill)
    if rng.random() < 0.5:
        value = value[::-1]
    i = int(rng.integers(len(b)))
    return b[:i] + value + b[i + width:]


def _number(rng, b: bytes, limit: int | None = None) -> bytes:
    region = b if limit is None else b[:limit]
    spans = [m.span() for m in _NUMBER.finditer(region)]
    if not spans:
        return _bitflip(rng, b)
    s, e = spans[int(rng.integers(len(spans)))]
    return b[:s] + _HOSTILE_NUMBERS[int(rng.integers(len(_HOSTILE_NUMBERS)))] + b[e:]


def _word(rng, b: bytes, limit: int | None = None) -> bytes:
    region = b if limit is None else b[:limit]
    spans = [m.span() for m in re.finditer(rb"[A-Za-z_][A-Za-z_0-9]*", region)]
    if not spans:
        return _bitflip(rng, b)
    s, e = spans[int(rng.integers(len(spans)))]
    return b[:s] + _PLY_WORDS[int(rng.integers(len(_PLY_WORDS)))] + b[e:]


def _hostile_value(rng, depth_max: int = 100_000):
    r = int(rng.integers(12))
    if r == 0:
        d = int(rng.choice([50, 1000, 10_000, depth_max]))
        return ("[" * d + "]" * d)  # raw JSON text, spliced in as is
    return [None, True, 1.5, -1, 10 ** 30, "x", [], {}, [[1, 2], [3]], {"a": 1}, 2 ** 64][r - 1]


def _json_mutate(rng, b: bytes) -> bytes:
    """Replace a random node of a JSON document by a hostile value (deep nesting, type swaps)."""
    try:
        doc = json.loads(b)
    except (ValueError, RecursionError):
        return _number(rng, b)
    nodes = []  # (container, key) pairs

    def walk(x, depth=0):
        if depth > 50 or len(nodes) > 5000:
            return
        items = x.items() if isinstance(x, dict) else enumerate(x) if isinstance(x, list) else ()
        for k, v in items:
            nodes.append((x, k))
            walk(v, depth + 1)
    walk(doc)
    if not nodes:
        return _number(rng, b)
    parent, key = nodes[int(rng.integers(len(nodes)))]
    op = int(rng.integers(4))
    if op == 0 and isinstance(parent, dict):
        del parent[key]
    elif op == 1 and isinstance(parent, list):
        parent[key:key + 1] = parent[key:key + 1] * int(rng.choice([0, 2, 1000]))
    elif op == 2:  # swap list <-> dict, or wrap in a list
        v = parent[key]
        if isinstance(v, list):
            parent[key] = {str(i): x for i, x in enumerate(v)}
        else:
            parent[key] = list(v.values()) if isinstance(v, dict) else [v]
    else:
        v = _hostile_value(rng)
        if isinstance(v, str) and v.startswith("["):
            marker = "\x00FUZZ\x00"
            parent[key] = marker
            return json.dumps(doc).replace(json.dumps(marker), v).encode()
        parent[key] = v
    return json.dumps(doc).encode()


_TOML_VALUES = [b"1.5", b"-3", b"true", b"\"text\"", b"[1, 2]", b"{ a = 1 }", b"1979-05-27T07:32:00Z", b"nan",
                b"inf", b"9" * 5000, b"0x7fffffffffffffffff", b"[[[[[[[[1]]]]]]]]", b"[]", b"''"]


def _toml_mutate(rng, b: bytes) -> bytes:
    lines = b.split(b"\n")
    idx = [i for i, ln in enumerate(lines) if b"=" in ln]
    if not idx:
        return _number(rng, b)
    i = idx[int(rng.integers(len(idx)))]
    key, _, _ = lines[i].partition(b"=")
    op = int(rng.integers(5))
    if op == 0:
        d = int(rng.choice([100, 2000, 50_000]))
        lines[i] = key + b"= " + b"[" * d + b"]" * d
    elif op == 1:
        lines[i] = key + b"= " + _TOML_VALUES[int(rng.integers(len(_TOML_VALUES)))]
    elif op == 2:  # key turned into something else
        new_key = rng.choice([b"\"x\"", b"0", b"-1", b"99", b"1" * 40, b"1.5", b"a.b"]).item()
        lines[i] = new_key + b" = " + lines[i].partition(b"=")[2]
    elif op == 3:  # the table header changed
        lines = [ln.replace(b"[landmark_mappings]", rng.choice([b"[[landmark_mappings]]", b"landmark_mappings = 1",
                                                               b"[other]", b""]).item()) for ln in lines]
    else:
        lines.insert(i, lines[i])  # duplicate key
    return b"\n".join(lines)


def _png_chunk_mutate(rng, b: bytes) -> bytes:
    """Mutate one PNG chunk's data (IHDR included), then recompute its CRC so the decoder sees it."""
    pos, chunks = 8, []
    while pos + 12 <= len(b):
        n = struct.unpack_from(">I", b, pos)[0]
        if pos + 12 + n > len(b):
            break
        chunks.append([b[pos + 4:pos + 8], b[pos + 8:pos + 8 + n]])
        pos += 12 + n
    if not chunks:
        return _bitflip(rng, b)
    c = chunks[int(rng.integers(len(chunks)))]
    if c[0] == b"IHDR" and rng.random() < 0.5:  # a bomb or odd size in the header
        w, h = (int(rng.choice([0, 1, 30000, 65535, 2 ** 31 - 1, 100_000])) for _ in range(2))
        c[1] = struct.pack(">II", w, h) + c[1][8:]
    elif c[0] == b"IDAT" and rng.random() < 0.3:  # a valid stream of another length
        try:
            raw = zlib.decompress(c[1]) if rng.random() < 0.5 else b""
        except zlib.error:
            raw = b""
        c[1] = zlib.compress(_mutate_bytes(rng, raw))
    else:
        c[1] = _mutate_bytes(rng, c[1])
    out = b[:8] + b"".join(struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d)) for t, d in chunks)
    return out


def _npz_member_mutate(rng, b: bytes) -> bytes:
    """Change one member of an .npz (its bytes, or a replacement array) and rebuild the archive."""
    try:
        with zipfile.ZipFile(io.BytesIO(b)) as zf:
            members = [(i.filename, zf.read(i)) for i in zf.infolist()]
    except Exception:
        return _bitflip(rng, b)
    if not members:
        return b
    j = int(rng.integers(len(members)))
    name, data = members[j]
    op = int(rng.integers(4))
    if op == 0:
        data = _mutate_bytes(rng, data)
    elif op == 1:  # npy header changed: shape or dtype
        m = re.search(rb"\{.*\}", data[:256])
        if m:
            h = data[m.start():m.end()]
            h = _number(rng, h) if rng.random() < 0.5 else re.sub(rb"'descr': '[^']*'", rng.choice(
                [b"'descr': '|O'", b"'descr': '<U3'", b"'descr': '|S3'", b"'descr': '<c16'", b"'descr': '|b1'",
                 b"'descr': '<f2'", b"'descr': '<i8'", b"'descr': '[('a', '<f8')]'", b"'descr': '>f8'",
                 b"'descr': '<U0'", b"'descr': '|V0'"]).item(), h)
            data = data[:m.start()] + h + data[m.end():]
    else:
        cands = [np.array("text"), np.array(b"bytes"), np.int64(2 ** 62), np.array([1, 2, 3]), np.zeros((0,)),
                 np.zeros((0, 3)), np.full(5, np.nan), np.array([np.inf, 1.0, 2.0]), np.array(["a", "b"]),
                 np.float64(1.5), np.array(True), np.zeros((2, 3), np.int8), np.array([[0, 1, 10 ** 6]]),
                 np.array([[-1, 0, 1]]), np.array([[0, 1, 2]] * 3, np.float64) + 0.5, np.array(2 ** 63, np.uint64)]
        buf = io.BytesIO()
        np.save(buf, cands[int(rng.integers(len(cands)))], allow_pickle=False)
        data = buf.getvalue()
        if op == 3 and rng.random() < 0.5:  # or a member of the same name under another key
            name = members[int(rng.integers(len(members)))][0]
    members[j] = (name, data)
    if rng.random() < 0.1:
        del members[int(rng.integers(len(members)))]
    import warnings

    out = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # duplicate member names are one of the mutations
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED if rng.random() < 0.5 else zipfile.ZIP_STORED) as zf:
            for n, d in members:
                zf.writestr(n, d)
    return out.getvalue()


_BYTE_MUTATORS = (_bitflip, _insert, _delete, _truncate, _duplicate, _boundary)


def _mutate_bytes(rng, b: bytes) -> bytes:
    return _BYTE_MUTATORS[int(rng.integers(len(_BYTE_MUTATORS)))](rng, b)


def _ply_header_end(b: bytes) -> int:
    k = b.find(b"end_header")
    return len(b) if k < 0 else k


def _mutate(rng, kind: str, name: str, b: bytes) -> bytes:
    kind = _kind_of(name) if kind == "mixed" else kind
    r = rng.random()
    if kind == "png" and r < 0.6:
        return _png_chunk_mutate(rng, b)
    if kind == "npz" and r < 0.7:
        return _npz_member_mutate(rng, b)
    if kind == "ply" and r < 0.5:
        return (_number if rng.random() < 0.6 else _word)(rng, b, _ply_header_end(b))
    if kind == "json" and r < 0.5:
        return _json_mutate(rng, b)
    if kind == "toml" and r < 0.5:
        return _toml_mutate(rng, b)
    if kind in ("json", "toml", "text") and r < 0.8:
        return _number(rng, b)
    return _mutate_bytes(rng, b)


def _kind_of(name: str) -> str:
    ext = Path(name).suffix.lower()
    return {".json": "json", ".txt": "toml", ".ply": "ply", ".png": "png", ".npz": "npz"}.get(ext, "binary")


@dataclass(frozen=True)
class FuzzInput:
    """One generated input: the folder's files, the file given to the reader, the file changed."""

    target: str
    index: int
    files: dict
    main: str
    mutated: str


def make_input(seeds: dict, target: str, seed: int, index: int) -> FuzzInput:
    """The fuzz input ``index`` of ``target`` under ``seed`` (a pure function of the three)."""
    names = [*TARGETS, *_SELFTEST_TARGETS]
    rng = np.random.default_rng([int(seed), names.index(target), int(index)])
    s = seeds[target][int(rng.integers(len(seeds[target])))]
    files = dict(s.files)
    name = s.mutable[int(rng.integers(len(s.mutable)))]
    data = files[name]
    for _ in range(int(rng.choice([1, 1, 1, 2, 3]))):
        data = _mutate(rng, _target(target).kind, name, data)
    files[name] = data
    return FuzzInput(target, int(index), files, s.main, name)


# ---------------------------------------------------------------------------------------------
# running: workers under a memory limit
# ---------------------------------------------------------------------------------------------

@dataclass
class Failure:
    """A reader's answer that is not a facegeo error (or a broken contract, a crash, a hang)."""

    target: str
    index: int
    type: str
    message: str
    where: str
    mutated: str = ""
    data: bytes = field(default=b"", repr=False)

    @property
    def signature(self) -> tuple:
        return (self.target, self.type, self.where)


@dataclass
class FuzzReport:
    """Per target: inputs tried, refusals by facegeo error type, failures, max RSS (bytes), time."""

    seed: int
    tried: Counter = field(default_factory=Counter)
    accepted: Counter = field(default_factory=Counter)
    refused: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)
    max_rss: dict = field(default_factory=dict)
    seconds: Counter = field(default_factory=Counter)

    def failures_of(self, targets) -> list:
        return [f for f in self.failures if f.target in set(targets)]

    def distinct(self, targets=None) -> dict:
        """Failures grouped by (target, exception type, innermost frame): signature -> list."""
        out: dict = {}
        for f in self.failures if targets is None else self.failures_of(targets):
            out.setdefault(f.signature, []).append(f)
        return out

    def table(self) -> str:
        lines = [f"{'target':20} {'reader':48} {'inputs':>7} {'ok':>6} {'failures':>8} {'max RSS MB':>10} "
                 f"{'s':>6}  refusals / failures by type"]
        for t in self.tried:
            fails = Counter(f.type for f in self.failures if f.target == t)
            ref = ", ".join(f"{k} {v}" for k, v in sorted(self.refused.get(t, {}).items()))
            bad = ", ".join(f"{k} {v}" for k, v in sorted(fails.items()))
            lines.append(f"{t:20} {_target(t).reader[:48]:48} {self.tried[t]:7d} {self.accepted[t]:6d} "
                         f"{sum(fails.values()):8d} {self.max_rss.get(t, 0) / 2 ** 20:10.0f} {self.seconds[t]:6.1f}  "
                         f"refused: {ref or '-'}" + (f"; FAILED: {bad}" if bad else ""))
        return "\n".join(lines)


def _where(exc: BaseException) -> str:
    if isinstance(exc, ContractViolation):  # where: which contract (numbers left out)
        return "contract: " + re.sub(r"-?\d+", "N", str(exc))[:70]
    tb = traceback.extract_tb(exc.__traceback__)
    frames = [f for f in tb if "facegeo/testing/fuzz.py" not in f.filename] or tb
    if not frames:
        return "?"
    f = frames[-1]
    return f"{Path(f.filename).name}:{f.lineno} {f.name}"


def _set_limits(memory_limit: int) -> None:
    try:
        with open("/proc/self/status") as fh:
            vm = next(int(ln.split()[1]) * 1024 for ln in fh if ln.startswith("VmSize"))
    except (OSError, StopIteration):
        vm = 0
    resource.setrlimit(resource.RLIMIT_AS, (vm + memory_limit, resource.RLIM_INFINITY))


def _quiet() -> None:
    """Silence a worker: decoders (libpng, FFmpeg, OpenCV) write to fd 2, Python warns."""
    import warnings

    warnings.simplefilter("ignore")
    os.environ.setdefault("OPENCV_LOG_LEVEL", "SILENT")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    os.close(devnull)


def _import_readers() -> None:
    import cv2  # noqa: F401  (imports before the memory limit: the limit is for the readers)
    import trimesh  # noqa: F401

    import facegeo.corpus  # noqa: F401
    import facegeo.flow.flo  # noqa: F401
    import facegeo.imageio  # noqa: F401
    import facegeo.landmarks.io  # noqa: F401
    import facegeo.mesh  # noqa: F401
    import facegeo.models  # noqa: F401
    import facegeo.models.sfm  # noqa: F401


def _run_one(inp: FuzzInput, folder: Path, hang_s: float):
    """Write ``inp`` into ``folder``, run its reader; return (outcome, exception or None)."""
    from facegeo.errors import FacegeoError

    for p in folder.iterdir():
        p.unlink()
    for n, d in inp.files.items():
        (folder / n).write_bytes(d)
    signal.setitimer(signal.ITIMER_REAL, hang_s)
    try:
        _target(inp.target).call(folder, inp.main)
        return "ok", None
    except FacegeoError as exc:
        return "refused", exc
    except BaseException as exc:  # noqa: B036 - everything else is the finding
        return "failed", exc
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)


def _worker(conn, jobs, seed, memory_limit, hang_s, progress, keep_data, seeds):
    """Child process: run ``jobs`` [(target, start, stop)], send one result dict per job."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    _quiet()
    _import_readers()

    def on_alarm(signum, frame):
        raise _Hang()
    signal.signal(signal.SIGALRM, on_alarm)
    _set_limits(memory_limit)
    folder = Path(tempfile.mkdtemp(prefix="facegeo-fuzz-"))
    try:
        for target, start, stop in jobs:
            t0 = time.perf_counter()
            res = {"target": target, "tried": 0, "accepted": 0, "refused": Counter(), "failures": []}
            for i in range(start, stop):
                progress.value = i
                if target not in seeds:
                    break
                try:
                    inp = make_input(seeds, target, seed, i)
                except Exception as exc:  # a bug of the harness, not of the reader: reported as such
                    res["tried"] += 1
                    res["failures"].append(Failure(target, i, f"harness {type(exc).__name__}", str(exc)[:300], _where(exc)))
                    continue
                outcome, exc = _run_one(inp, folder, hang_s)
                res["tried"] += 1
                if outcome == "ok":
                    res["accepted"] += 1
                elif outcome == "refused":
                    res["refused"][type(exc).__name__] += 1
                else:
                    kind = "Hang" if isinstance(exc, _Hang) else type(exc).__name__
                    res["failures"].append(Failure(target, i, kind, str(exc)[:300] if kind != "Hang" else f"over {hang_s} s",
                                                   _where(exc), inp.mutated, inp.files[inp.mutated] if keep_data else b""))
                    del exc
            res["seconds"] = time.perf_counter() - t0
            res["max_rss"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
            conn.send(res)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
        conn.close()


def _spawn(ctx, jobs, seed, memory_limit, hang_s, keep_data):
    parent, child = ctx.Pipe(duplex=False)
    progress = ctx.Value("q", -1, lock=False)
    p = ctx.Process(target=_worker, args=(child, jobs, seed, memory_limit, hang_s, progress, keep_data,
                                          make_seeds_cached()), daemon=True)
    p.start()
    child.close()
    return p, parent, progress


def run_fuzz(targets, inputs, seed: int = 0, *, jobs: int = 1, chunk: int | None = None,
             memory_limit: int = MEMORY_LIMIT, hang_s: float = 20.0, keep_data: bool = True,
             per_target_worker: bool = False, deadline: float | None = None, log=None) -> FuzzReport:
    """Fuzz ``targets`` with ``inputs`` inputs each (a dict target -> count is accepted too).

    Parameters
    ----------
    seed : int
        Master seed; input ``i`` of target ``t`` depends on ``(seed, t, i)`` only.
    jobs : int
        Worker processes running at once.
    chunk : int, optional
        Inputs per worker job (default: all of a target in one job).
    memory_limit : int
        Bytes of address space a worker may take beyond its size after importing the readers.
    hang_s : float
        A reader still running after this long is a failure (``Hang``); the worker is killed
        after ``2 * hang_s + 30`` s without progress (``WorkerDied``).
    per_target_worker : bool
        One worker per (target, chunk), so ``max_rss`` is per reader; otherwise one worker runs
        all jobs in turn (faster start, ``max_rss`` then includes earlier targets).
    deadline : float, optional
        ``time.time()`` after which no new job starts.
    log : callable, optional
        Called with a line of progress after each job.
    """
    import multiprocessing as mp

    counts = dict(inputs) if isinstance(inputs, dict) else {t: int(inputs) for t in targets}
    work = []
    for t in counts:
        _target(t)
        step = chunk or max(1, counts[t])
        work += [(t, a, min(a + step, counts[t])) for a in range(0, counts[t], step)]
    groups = [[w] for w in work] if per_target_worker or chunk else [work]
    ctx = mp.get_context("spawn")
    report = FuzzReport(seed)
    running = []  # (process, conn, progress, remaining jobs, last index, last change)
    pending = list(groups)
    while pending or running:
        while pending and len(running) < max(1, jobs) and (deadline is None or time.time() < deadline):
            g = pending.pop(0)
            p, conn, prog = _spawn(ctx, g, seed, memory_limit, hang_s, keep_data)
            running.append([p, conn, prog, list(g), -1, time.time(), False])
        if deadline is not None and time.time() >= deadline:
            pending.clear()
        if not running:
            break
        for r in list(running):
            p, conn, prog, jobs_left, last, since, eof = r
            while not r[6] and conn.poll(0):
                try:
                    res = conn.recv()
                except EOFError:  # the worker has closed its end (it ended, or died)
                    r[6] = True
                    break
                _merge(report, res)
                jobs_left.pop(0)
                if log:
                    log(f"{res['target']}: {res['tried']} inputs in {res['seconds']:.1f} s, "
                        f"{len(res['failures'])} failures")
            if prog.value != last:
                r[4], r[5] = prog.value, time.time()
            dead = not p.is_alive() and (r[6] or not conn.poll(0))
            stuck = time.time() - r[5] > 2 * hang_s + 30
            if (dead or stuck) and jobs_left:
                if stuck:
                    p.kill()
                p.join()
                t, start, stop = jobs_left[0]
                i = max(int(prog.value), start)
                inp = make_input(make_seeds_cached(), t, seed, i)
                report.failures.append(Failure(t, i, "Hang" if stuck else "WorkerDied",
                                               f"worker exit code {p.exitcode}", "worker", inp.mutated,
                                               inp.files[inp.mutated] if keep_data else b""))
                report.tried[t] += 1
                rest = ([(t, i + 1, stop)] if i + 1 < stop else []) + jobs_left[1:]
                running.remove(r)
                if rest:
                    pending.insert(0, rest)
            elif not jobs_left:
                p.join()
                running.remove(r)
        time.sleep(0.02)
    return report


_SEEDS_CACHE: dict = {}


def make_seeds_cached() -> dict:
    if "s" not in _SEEDS_CACHE:
        _SEEDS_CACHE["s"] = make_seeds()
    return _SEEDS_CACHE["s"]


def _merge(report: FuzzReport, res: dict) -> None:
    t = res["target"]
    report.tried[t] += res["tried"]
    report.accepted[t] += res["accepted"]
    report.refused.setdefault(t, Counter()).update(res["refused"])
    report.failures += res["failures"]
    report.max_rss[t] = max(report.max_rss.get(t, 0), res["max_rss"])
    report.seconds[t] += res["seconds"]


# ---------------------------------------------------------------------------------------------
# reproducers
# ---------------------------------------------------------------------------------------------

def _outcome_in_child(args):
    target, files, main, mutated, data, memory_limit, hang_s = args
    _set_limits(memory_limit)
    signal.signal(signal.SIGALRM, lambda s, f: (_ for _ in ()).throw(_Hang()))
    folder = Path(tempfile.mkdtemp(prefix="facegeo-fuzz-min-"))
    try:
        outcome, exc = _run_one(FuzzInput(target, 0, {**files, mutated: data}, main, mutated), folder, hang_s)
        return (type(exc).__name__, _where(exc)) if outcome == "failed" else None
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def minimize(failure: Failure, *, budget: int = 300, memory_limit: int = MEMORY_LIMIT, hang_s: float = 10.0) -> bytes:
    """A smaller input that fails the same way (same exception type and innermost frame).

    Greedy chunk removal (halves, quarters, ... single bytes), each candidate run in a worker
    process under the memory limit; at most ``budget`` reader calls.
    """
    import multiprocessing as mp

    seeds = make_seeds_cached()
    t = failure.target
    s = next(s for s in seeds[t] if failure.mutated in s.files)
    files, main = dict(s.files), s.main
    want = (failure.type, failure.where)
    data = failure.data
    calls = 0
    with mp.get_context("spawn").Pool(1, initializer=_import_readers, maxtasksperchild=50) as pool:
        def fails(d):
            nonlocal calls
            calls += 1
            return pool.apply(_outcome_in_child, ((t, files, main, failure.mutated, d, memory_limit, hang_s),)) == want
        if not fails(data):
            return data
        n = max(1, len(data) // 2)
        while n >= 1 and calls < budget:
            i, changed = 0, False
            while i < len(data) and calls < budget:
                cand = data[:i] + data[i + n:]
                if cand != data and fails(cand):
                    data, changed = cand, True
                else:
                    i += n
            if not changed:
                n //= 2
    return data


# ---------------------------------------------------------------------------------------------
# decompression bombs (for the tests)
# ---------------------------------------------------------------------------------------------

def write_png_bomb(path, width: int = 30000, height: int = 30000) -> Path:
    """A valid greyscale PNG of ``width x height`` black pixels (30000^2: about 0.9 MB on disk)."""
    row = b"\x00" * (width + 1)  # filter byte 0, then the row's pixels
    c = zlib.compressobj(9)
    body = []
    for _ in range(height // 64):
        body.append(c.compress(row * 64))
    body += [c.compress(row * (height % 64)), c.flush()]

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))
    data = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", b"".join(body)) + chunk(b"IEND", b""))
    Path(path).write_bytes(data)
    return Path(path)


def write_npz_bomb(path, nbytes: int = 2_400_000_000) -> Path:
    """A facegeo ``pca`` model .npz whose ``basis`` member inflates to about ``nbytes`` zeros.

    Written without compressing ``nbytes`` (seconds, not minutes): the deflate stream is one
    full-flushed block of 16 MiB of zeros repeated, which is valid deflate. The member's CRC is
    left 0 (a reader that inflates everything finds out only at the end); the sizes in the zip
    directory are the true ones (zip64).
    """
    block_raw = 1 << 24
    k = max(1, nbytes // block_raw)
    n_elems = k * block_raw // 8
    hdr = io.BytesIO()
    np.lib.format.write_array_header_1_0(hdr, {"descr": "<f8", "fortran_order": False, "shape": (n_elems // 20, 20)})
    header = hdr.getvalue()
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    head = c.compress(header) + c.flush(zlib.Z_FULL_FLUSH)
    block = c.compress(bytes(block_raw)) + c.flush(zlib.Z_FULL_FLUSH)
    tail = c.flush()
    deflated_size = len(head) + k * len(block) + len(tail)
    size = len(header) + k * block_raw

    small = {}
    for key, v in {"format": np.str_("facegeo-model"), "version": np.int64(1), "kind": np.str_("pca"),
                   "mean": np.zeros(60), "stddev": np.ones(20)}.items():
        b = io.BytesIO()
        np.save(b, v)
        small[key + ".npy"] = b.getvalue()
    out = bytearray()
    central = bytearray()

    def member(name: bytes, crc: int, csize: int, usize: int, zip64: bool, write_data):
        offset = len(out)
        extra = struct.pack("<HHQQ", 1, 16, usize, csize) if zip64 else b""
        cs, us = (0xFFFFFFFF, 0xFFFFFFFF) if zip64 else (csize, usize)
        out.extend(struct.pack("<IHHHHHIIIHH", 0x04034B50, 45, 0, 8, 0, 0x21, crc, cs, us, len(name), len(extra)))
        out.extend(name + extra)
        write_data()
        central.extend(struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 45, 45, 0, 8, 0, 0x21, crc, cs, us, len(name),
                                   len(extra), 0, 0, 0, 0, offset) + name + extra)

    for name, raw in small.items():
        comp = zlib.compressobj(9, zlib.DEFLATED, -15)
        d = comp.compress(raw) + comp.flush()
        member(name.encode(), zlib.crc32(raw), len(d), len(raw), False, lambda d=d: out.extend(d))

    def big():
        out.extend(head)
        for _ in range(k):
            out.extend(block)
        out.extend(tail)
    member(b"basis.npy", 0, deflated_size, size, True, big)
    cd_offset = len(out)
    out.extend(central)
    out.extend(struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(small) + 1, len(small) + 1, len(central), cd_offset, 0))
    Path(path).write_bytes(bytes(out))
    return Path(path)
