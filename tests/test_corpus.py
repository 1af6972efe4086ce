"""The committed corpus (meshes_synth) and its loader (facegeo.corpus)."""

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from facegeo.corpus import Corpus
from facegeo.errors import MeshFileError, TopologyError, UnknownNameError
from facegeo.mesh import face_normals, read_mesh, write_mesh
from facegeo.paths import REPO_ROOT, corpus_dir
from facegeo.synth import EXPRESSIONS, write_corpus


@pytest.fixture(scope="module")
def corpus():
    return Corpus.load()


@pytest.fixture()
def small(tmp_path):
    """A freshly written one-identity corpus in tmp_path (safe to break)."""
    return write_corpus(tmp_path / "c", 1, 5, progress=False)


def test_committed_files(corpus):
    files = sorted(p.name for p in corpus_dir().glob("*.ply"))
    assert len(files) >= 16 * 8
    assert len(corpus.identities) >= 16 and corpus.identities[:2] == ("id00", "id01")
    assert corpus.expressions == EXPRESSIONS
    for i in corpus.identities:
        for e in corpus.expressions:
            assert f"{i}_{e}.ply" in files
    # 64 identities x 8 meshes of 227 KB (about 27 MB packed by git: the face arrays repeat)
    assert sum(p.stat().st_size for p in corpus_dir().glob("*.ply")) < 130e6
    meta = json.loads((corpus_dir() / "metadata.json").read_text())
    for key in ("generator_version", "seed", "identity_params", "expression_controls", "region_names",
                "regions", "landmarks", "n_vertices", "n_faces"):
        assert key in meta


def test_arrays(corpus):
    n = corpus.n_vertices
    assert n >= 5000
    assert corpus.faces.dtype == np.int64 and corpus.faces.shape[1] == 3 and corpus.faces.max() == n - 1
    v = corpus.vertices("id03", "smile")
    assert v.shape == (n, 3) and v.dtype == np.float64
    c = corpus.colors("id03")
    assert c.shape == (n, 3) and 0 <= c.min() and c.max() <= 1
    s = corpus.stack()
    assert s.shape == (len(corpus.identities), len(corpus.expressions), n, 3)
    assert np.array_equal(s[3, corpus.expressions.index("smile")], v)
    assert corpus.regions.shape == (n,) and corpus.regions.dtype == np.int64
    assert Corpus.load() is corpus                      # cached
    # the file really holds what the generator makes (float32-rounded)
    from facegeo.synth import face_mesh, sample_identity
    g, gc = face_mesh(sample_identity(0, 3), "smile")
    assert np.allclose(v, g, atol=1e-4) and np.allclose(c, gc, atol=0.5 / 255 + 1e-9)


def test_no_degenerate_or_flipped_triangles(corpus):
    f = corpus.faces
    for i in corpus.identities:
        n0 = face_normals(corpus.vertices(i, "neutral"), f)
        for e in corpus.expressions:
            n = face_normals(corpus.vertices(i, e), f)
            assert np.linalg.norm(n, axis=1).min() / 2 > 1e-3, (i, e)      # area, mm^2
            assert np.all(np.sum(n * n0, axis=1) > 0), (i, e)


def test_regions(corpus):
    mouth = corpus.region_mask("mouth")
    lips = corpus.region_mask("lips")
    inner = corpus.region_mask("inner_mouth")
    assert lips.any() and inner.any() and np.all(mouth >= lips) and np.all(mouth >= inner)
    assert (mouth & ~lips & ~inner).any()
    left, right = corpus.region_mask("left_eye"), corpus.region_mask("right_eye")
    v = corpus.vertices("id00", "neutral")
    assert np.all(v[left, 0] > 0) and np.all(v[right, 0] < 0)
    both = corpus.region_mask("left_eye", "right_eye")
    assert np.array_equal(both, left | right)
    with pytest.raises(UnknownNameError, match="forehead"):
        corpus.region_mask("scalp")


def test_unknown_names(corpus):
    with pytest.raises(UnknownNameError, match="id00"):
        corpus.vertices("id99", "neutral")
    with pytest.raises(UnknownNameError, match="surprise"):
        corpus.vertices("id00", "grin")
    with pytest.raises(KeyError):           # UnknownNameError is a KeyError
        corpus.colors("nobody")


def test_cache_follows_the_files(small):
    a = Corpus.load(small)
    assert Corpus.load(small) is a
    assert not a.vertices("id00", "neutral").flags.writeable
    write_corpus(small, 1, 6, progress=False)            # another identity in the same folder
    b = Corpus.load(small)
    assert b is not a and not np.array_equal(a.vertices("id00", "neutral"), b.vertices("id00", "neutral"))


def test_missing_corpus(tmp_path):
    with pytest.raises(MeshFileError, match="metadata"):
        Corpus.load(tmp_path)


def test_missing_file(small):
    (small / "id00_fear.ply").unlink()
    with pytest.raises(MeshFileError, match="id00_fear"):
        Corpus.load(small)


def test_malformed_file(small):
    p = small / "id00_smile.ply"
    p.write_bytes(p.read_bytes()[:500])
    with pytest.raises(MeshFileError):
        Corpus.load(small)


def test_malformed_metadata(small):
    (small / "metadata.json").write_text("{not json")
    with pytest.raises(MeshFileError, match="metadata"):
        Corpus.load(small)


def test_mismatched_topology(tmp_path, corpus):
    """A copy of (part of) the committed corpus with one mesh re-triangulated."""
    dst = tmp_path / "copy"
    dst.mkdir()
    meta = json.loads((corpus_dir() / "metadata.json").read_text())
    meta["identities"] = meta["identities"][:1]
    (dst / "metadata.json").write_text(json.dumps(meta))
    for e in corpus.expressions:
        shutil.copy(corpus_dir() / f"id00_{e}.ply", dst)
    assert Corpus.load(dst).vertices("id00", "anger").shape == (corpus.n_vertices, 3)
    dst2 = tmp_path / "copy2"
    shutil.copytree(dst, dst2)
    m = read_mesh(dst2 / "id00_anger.ply")
    faces = m.faces.copy()
    faces[[0, 1]] = faces[[1, 0]]
    write_mesh(dst2 / "id00_anger.ply", m.vertices, faces, m.colors)
    with pytest.raises(TopologyError, match="id00_anger"):
        Corpus.load(dst2)


def test_readable_by_pyvista():
    pv = pytest.importorskip("pyvista")
    mesh = pv.read(str(corpus_dir() / "id00_surprise.ply"))
    m = read_mesh(corpus_dir() / "id00_surprise.ply")
    assert mesh.n_points == len(m.vertices) and mesh.n_cells == len(m.faces)


def _additivity_module():
    spec = importlib.util.spec_from_file_location("corpus_additivity", REPO_ROOT / "scripts" / "corpus_additivity.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_expression_is_not_additive(corpus, capsys):
    mod = _additivity_module()
    res = mod.additivity(corpus.stack())
    assert res["ratio"] >= mod.THRESHOLD
    assert res["displacement_rms"] > 1.0
    assert mod.main([str(corpus_dir())]) == 0
    out = capsys.readouterr().out
    assert "residual RMS" in out and "displacement RMS" in out and "ratio" in out


def test_additivity_measure_detects_additive_models():
    mod = _additivity_module()
    rng = np.random.default_rng(0)
    neutral = rng.normal(size=(5, 1, 40, 3))
    expr = rng.normal(size=(1, 3, 40, 3))
    additive = np.concatenate([neutral, neutral + expr], axis=1)
    assert mod.additivity(additive)["ratio"] < 1e-12
    scaled = np.concatenate([neutral, neutral + expr * rng.uniform(0.5, 1.5, (5, 1, 1, 1))], axis=1)
    assert mod.additivity(scaled)["ratio"] > 0.1


def test_manifest_matches_the_committed_corpus(corpus):
    from facegeo.synth import GENERATOR_VERSION, RESOLUTION_DECIMALS, topology
    from facegeo.synth.manifest import build_manifest, check_corpus, faces_digest, load_manifest

    m = load_manifest()
    assert m["generator_version"] == GENERATOR_VERSION == corpus.metadata["generator_version"]
    assert m["n_identities"] == len(corpus.identities) and m["seed"] == corpus.metadata["seed"]
    assert m["resolution_mm"] == corpus.metadata["resolution_mm"] == 10.0 ** -RESOLUTION_DECIMALS
    assert m["faces_sha256"] == faces_digest(corpus.faces) == faces_digest(topology()[0])
    assert check_corpus(corpus_dir()) == []
    assert build_manifest(corpus_dir()) == m
    assert len(m["sha256"]) == len(corpus.identities) * len(corpus.expressions) + 1


def test_check_corpus_names_changed_and_missing_files(small):
    from facegeo.synth.manifest import build_manifest, check_corpus

    m = build_manifest(small)
    assert check_corpus(small, manifest=m) == []
    p = small / "id00_smile.ply"
    data = bytearray(p.read_bytes())
    data[-1] ^= 1
    p.write_bytes(bytes(data))
    (small / "id00_fear.ply").unlink()
    assert sorted(check_corpus(small, manifest=m)) == ["id00_fear.ply", "id00_smile.ply"]
    with pytest.raises(UnknownNameError):
        check_corpus(small, ["id00_grin.ply"], manifest=m)


@pytest.fixture()
def installed(tmp_path, monkeypatch):
    """As an installed package sees it: no checkout corpus, no $FACEGEO_CORPUS, a cache in tmp_path,
    and a manifest of a one-identity corpus (so that generating it is quick)."""
    from facegeo import paths
    from facegeo.synth.manifest import write_manifest

    ref = write_corpus(tmp_path / "ref", 1, 0, progress=False)
    manifest = write_manifest(ref, tmp_path / "manifest.json")
    monkeypatch.delenv("FACEGEO_CORPUS", raising=False)
    monkeypatch.setenv("FACEGEO_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(paths, "checkout_corpus_dir", lambda: None)
    monkeypatch.setattr(paths, "corpus_manifest_path", lambda: manifest)
    return tmp_path


def test_installed_package_generates_the_corpus_on_first_use(installed, capsys):
    import warnings

    from facegeo.paths import corpus_cache_dir

    root = corpus_cache_dir()
    assert root == installed / "cache" / "corpus-1.1" and corpus_dir() == root and not root.exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        c = Corpus.load()
    assert c.path == root and c.identities == ("id00",)
    assert "generating the synthetic corpus" in capsys.readouterr().err
    assert (root / "metadata.json").read_bytes() == (installed / "ref" / "metadata.json").read_bytes()
    assert [p.name for p in root.parent.iterdir()] == ["corpus-1.1"]       # no temporary left
    assert Corpus.load() is c                                              # generated once


def test_generated_corpus_that_differs_from_the_manifest_warns(installed, monkeypatch):
    import json

    from facegeo import paths

    m = json.loads(paths.corpus_manifest_path().read_text())
    m["sha256"]["id00_anger.ply"] = "0" * 64
    (installed / "changed.json").write_text(json.dumps(m))
    monkeypatch.setattr(paths, "corpus_manifest_path", lambda: installed / "changed.json")
    with pytest.warns(RuntimeWarning, match="id00_anger.ply"):
        c = Corpus.load()
    assert c.identities == ("id00",)


def test_mesh_file_with_corpus_topology_gets_the_landmarks_without_loading_the_corpus(tmp_path, corpus,
                                                                                         monkeypatch):
    from facegeo.meshsource import is_corpus_topology, load_mesh_spec

    assert is_corpus_topology(corpus.faces) and is_corpus_topology(corpus.faces.astype(np.int32))
    other = corpus.faces.copy()
    other[[0, 1]] = other[[1, 0]]
    assert not is_corpus_topology(other) and not is_corpus_topology(corpus.faces[:-1])
    assert not is_corpus_topology(np.zeros((0, 3), np.int64))
    mine = write_mesh(tmp_path / "mine.ply", corpus.vertices("id05", "fear") + 1.0, corpus.faces)
    foreign = write_mesh(tmp_path / "foreign.ply", corpus.vertices("id05", "fear"), other)

    def no_corpus(*a, **k):
        raise AssertionError("load_mesh_spec loaded the corpus for a mesh file")

    monkeypatch.setattr(Corpus, "load", no_corpus)
    src = load_mesh_spec(str(mine))
    assert src.landmarks is not None and src.landmarks.to_json() == corpus.landmarks.to_json()
    assert load_mesh_spec(str(foreign)).landmarks is None


def test_corpus_models_cache_equals_built_and_follows_the_files(tmp_path, monkeypatch):
    """corpus_models: the cached models equal the built ones bit for bit; a changed corpus misses."""
    import dataclasses
    import os
    import shutil

    from facegeo.corpus import corpus_models

    monkeypatch.setenv("FACEGEO_CACHE", str(tmp_path / "cache"))
    root = tmp_path / "corpus"
    root.mkdir()
    src = Corpus.load()
    for ident in src.identities[:3]:
        for expr in src.expressions:
            shutil.copy(src.path / f"{ident}_{expr}.ply", root)
    meta = dict(src.metadata, identities=list(src.identities[:3]))
    (root / "metadata.json").write_text(json.dumps(meta))
    built = Corpus.load(root).expression_models(None)
    first = corpus_models(root, None)
    cached = list((tmp_path / "cache" / "models").glob("*.npz"))
    assert len(cached) == 1
    second = corpus_models(root, None)
    for models in (first[0], second[0]):
        assert list(models) == list(built)
        for name, m in built.items():
            for f in dataclasses.fields(m):
                a, b = getattr(m, f.name), getattr(models[name], f.name)
                assert (np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b), (name, f.name)
    assert np.array_equal(second[1], src.faces) and second[2].to_json() == src.landmarks.to_json()
    # a rewritten mesh (new modification time) gets a new cache entry, never the stale one
    p = root / f"{src.identities[0]}_neutral.ply"
    os.utime(p, ns=(p.stat().st_atime_ns, p.stat().st_mtime_ns + 10 ** 9))
    corpus_models(root, None)
    assert len(list((tmp_path / "cache" / "models").glob("*.npz"))) == 2
