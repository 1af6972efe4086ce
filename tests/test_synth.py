"""The synthetic face generator (facegeo.synth): determinism, topology, anatomy, controls, errors."""

import time

import numpy as np
import pytest

from facegeo.errors import InputError, UnknownNameError
from facegeo.landmarks import LandmarkDefinition
from facegeo.mesh import face_normals
from facegeo.paths import corpus_dir
from facegeo.synth import (CONTROLS, EXPRESSION_CONTROLS, EXPRESSIONS, IdentityParams, face_mesh,
                           sample_identity, topology, write_corpus)
from facegeo.synth import layout as L

# iBUG-68 left/right mirror pairs (0-based)
MIRROR = {**{i: 16 - i for i in range(17)}, **{17 + i: 26 - i for i in range(5)},
          **{27: 27, 28: 28, 29: 29, 30: 30, 31: 35, 32: 34, 33: 33},
          36: 45, 37: 44, 38: 43, 39: 42, 40: 47, 41: 46,
          48: 54, 49: 53, 50: 52, 51: 51, 55: 59, 56: 58, 57: 57,
          60: 64, 61: 63, 62: 62, 65: 67, 66: 66}
MIRROR.update({v: k for k, v in list(MIRROR.items())})


@pytest.fixture(scope="module")
def topo():
    return topology()


@pytest.fixture(scope="module")
def fresh():
    """Identities no corpus model was built from (another seed)."""
    return [sample_identity(12345, i) for i in range(4)]


def test_names():
    assert EXPRESSIONS == ("neutral", "smile", "surprise", "anger", "disgust", "fear", "sadness", "asym_smile")
    assert set(EXPRESSION_CONTROLS) == set(EXPRESSIONS)
    assert EXPRESSION_CONTROLS["neutral"] == {}
    for weights in EXPRESSION_CONTROLS.values():
        assert set(weights) <= set(CONTROLS)


def test_regenerate_is_byte_identical_to_committed(tmp_path):
    write_corpus(tmp_path, 2, 0, progress=False)
    committed = corpus_dir()
    for ident in ("id00", "id01"):
        for expr in EXPRESSIONS:
            name = f"{ident}_{expr}.ply"
            assert (tmp_path / name).read_bytes() == (committed / name).read_bytes(), name


def test_one_identity_is_fast():
    ident = sample_identity(7, 3)
    face_mesh(ident)  # warm the layout cache
    t0 = time.perf_counter()
    for e in EXPRESSIONS:
        face_mesh(ident, e)
    assert time.perf_counter() - t0 < 2.0


def test_topology(topo):
    faces, lms, regions, names = topo
    n = len(L.layout().XV)
    assert n >= 5000
    assert faces.dtype == np.int64 and faces.shape[1] == 3 and faces.min() == 0 and faces.max() == n - 1
    assert isinstance(lms, LandmarkDefinition)
    assert regions.shape == (n,) and regions.dtype == np.int64
    assert set(np.unique(regions)) == set(range(len(names)))
    for required in ("skin", "forehead", "brows", "left_eye", "right_eye", "nose", "mouth", "lips",
                     "inner_mouth", "cheeks", "chin", "contour"):
        assert required in names
    # a 2-manifold with boundary: no edge in more than two triangles, no repeated triangle
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert counts.max() <= 2
    assert len(np.unique(np.sort(faces, axis=1), axis=0)) == len(faces)


def test_mesh_arrays(topo, fresh):
    v, c = face_mesh(fresh[0], "smile")
    n = len(topo[2])
    assert v.shape == (n, 3) and v.dtype == np.float64 and v.flags.c_contiguous
    assert c.shape == (n, 3) and c.min() >= 0 and c.max() <= 1
    v2, c2 = face_mesh(fresh[0], "smile")
    assert np.array_equal(v, v2) and np.array_equal(c, c2)


def test_adult_proportions():
    """The mean neutral face measured at its landmarks (mm)."""
    faces, lms, _, _ = topology()
    vs = np.mean([face_mesh(sample_identity(0, i))[0] for i in range(16)], axis=0)
    p = vs[lms.frontal_vertices()]
    pupils = [vs[(L.layout().kind == L.KIND_EYEBALL) & (np.sign(L.layout().XV[:, 0]) == s)] for s in (-1, 1)]
    ipd = np.linalg.norm(pupils[1][0] - pupils[0][0])
    assert 58 < ipd < 68
    assert 26 < np.linalg.norm(p[36] - p[39]) < 34           # eye fissure
    assert 42 < np.linalg.norm(p[48] - p[54]) < 58           # mouth width
    nasion_chin = p[27, 1] - vs[:, 1][L.layout().kind == L.KIND_SKIN].min()
    assert 105 < nasion_chin < 140
    assert p[30, 2] == pytest.approx(vs[L.layout().kind == L.KIND_SKIN, 2].max(), abs=3.0)  # nose tip in front
    band = (L.layout().kind == L.KIND_SKIN) & (L.layout().XV[:, 1] > 15) & (L.layout().XV[:, 1] < 35)
    assert 125 < np.ptp(vs[band, 0]) < 150                   # bizygomatic width


def test_front_faces_point_to_viewer(topo):
    faces = topo[0]
    lay = L.layout()
    v, _ = face_mesh(sample_identity(0, 0))
    n = face_normals(v, faces)
    xv = lay.XV[faces].mean(axis=1)
    kind = lay.kind[faces].max(axis=1)
    front = (kind == L.KIND_SKIN) & (np.abs(xv[:, 0]) < 45) & (xv[:, 1] > -60) & (xv[:, 1] < 100)
    assert front.sum() > 3000
    assert np.all(n[front, 2] > 0)
    for k in (L.KIND_EYEBALL, L.KIND_CAVITY):
        assert np.all(n[lay.kind[faces[:, 0]] == k, 2] > 0)


@pytest.mark.parametrize("expr", [{"jaw_drop": 1.5, "smile_left": 1.5, "brow_lower": 1.5},
                                  {"lid_close_left": 1.0, "lid_raise": 1.0, "smile_right": 1.0},
                                  {"lip_funnel": 1.5, "lip_press": 1.5, "nose_wrinkle": 1.5}])
def test_mixtures_keep_triangles(topo, fresh, expr):
    faces = topo[0]
    for ident in fresh:
        n0 = face_normals(face_mesh(ident)[0], faces)
        n = face_normals(face_mesh(ident, expr)[0], faces)
        assert np.all(np.sum(n * n0, axis=1) > 0)
        assert np.linalg.norm(n, axis=1).min() / 2 > 1e-4


def test_surprise_parts_the_lips(topo, fresh):
    lms = topo[1]
    up, lo = lms.inner[62 - 17], lms.inner[66 - 17]
    for ident in fresh + [sample_identity(0, 0)]:
        v0, _ = face_mesh(ident)
        v, _ = face_mesh(ident, "surprise")
        assert np.linalg.norm(v0[up] - v0[lo]) < 1.5
        assert v[up, 1] - v[lo, 1] > 8.0
        # the cavity shows through: it lies behind the opening
        cav = L.layout().kind == L.KIND_CAVITY
        mid = cav & (np.abs(v[:, 0]) < 5) & (v[:, 1] < v[up, 1]) & (v[:, 1] > v[lo, 1])
        assert mid.any() and np.all(v[mid, 2] < min(v[up, 2], v[lo, 2]))


def test_lid_closure_closes_the_eyes(fresh):
    lay = L.layout()
    for s, key in ((L.STRUCT_LEFT_EYE, "left"), (L.STRUCT_RIGHT_EYE, "right")):
        rim = (lay.struct == s) & (lay.ring == 0)
        up = np.flatnonzero(rim & (lay.side > 0))
        lo = np.flatnonzero(rim & (lay.side < 0))
        lo = lo[np.argsort(lay.t[lo])]
        pair = lo[np.searchsorted(lay.t[lo], lay.t[up]).clip(0, len(lo) - 1)]
        for ident in fresh:
            v0, _ = face_mesh(ident)
            v, _ = face_mesh(ident, {f"lid_close_{key}": 1.0})
            centre = np.argmin(np.abs(lay.t[up]))
            assert v0[up[centre], 1] - v0[pair[centre], 1] > 7.0
            assert np.max(np.linalg.norm(v[up] - v[pair], axis=1)) < 1.2
            # the rims sit in front of the eye surface
            ball = np.flatnonzero((lay.kind == L.KIND_EYEBALL) & (np.sign(lay.XV[:, 0]) == (1 if key == "left" else -1)))
            behind = ball[np.argmin(np.linalg.norm(v[ball, :2] - v[up[centre], :2], axis=1))]
            assert np.linalg.norm(v[behind, :2] - v[up[centre], :2]) < 2.0
            assert v[up[centre], 2] > v[behind, 2] + 0.5


def test_identity_variation_is_real():
    lay = L.layout()
    band = (lay.kind == L.KIND_SKIN) & (lay.XV[:, 1] > 15) & (lay.XV[:, 1] < 35)
    vs = [face_mesh(sample_identity(0, i))[0] for i in range(16)]
    assert np.ptp([np.ptp(v[band, 0]) for v in vs]) > 10.0
    lms = topology()[1]
    jaw = [np.ptp(v[lms.frontal_vertices()[[8, 27]], 1]) for v in vs]
    assert np.ptp(jaw) > 6.0


def test_expression_is_not_additive():
    """Expression displacement depends on identity (style and geometry)."""
    ids = [sample_identity(3, i) for i in range(6)]
    d = np.array([face_mesh(i, "smile")[0] - face_mesh(i)[0] for i in ids])
    resid = d - d.mean(axis=0)
    assert np.sqrt(np.mean(np.sum(resid ** 2, -1))) > 0.15 * np.sqrt(np.mean(np.sum(d ** 2, -1)))


def test_sample_identity_seeding():
    a, b = sample_identity(0, 1), sample_identity(0, 1)
    assert a == b
    assert a != sample_identity(0, 2) and a != sample_identity(1, 1)
    assert IdentityParams.from_json(a.to_json()) == a
    with pytest.raises(InputError):
        IdentityParams.from_json({"nose_size": 1.0})


def test_albedo_features():
    lay = L.layout()
    _, c = face_mesh(sample_identity(0, 4))
    eb = lay.kind == L.KIND_EYEBALL
    r = np.hypot(np.abs(lay.XV[:, 0]) - L.EYE_X, lay.XV[:, 1] - L.PUPIL_V)
    assert c[eb & (r < 1.0)].max() < 0.1                          # pupils
    assert c[eb & (r > 9.0)].mean() > 0.75                        # sclera
    cav = lay.kind == L.KIND_CAVITY
    assert np.median(c[cav].mean(axis=1)) < 0.3                   # dark inner mouth
    lips = topology()[2] == topology()[3].index("lips")
    assert c[lips, 0].mean() / c[lips, 1].mean() > c[lay.kind == 0, 0].mean() / c[lay.kind == 0, 1].mean()
    tones = [face_mesh(sample_identity(0, i))[1][lay.kind == 0].mean() for i in range(8)]
    assert np.ptp(tones) > 0.05


def test_bad_inputs():
    ident = sample_identity(0, 0)
    with pytest.raises(UnknownNameError, match="neutral"):
        face_mesh(ident, "grin")
    with pytest.raises(UnknownNameError, match="jaw_drop"):
        face_mesh(ident, {"jaw_dorp": 0.5})
    with pytest.raises(InputError):
        face_mesh(ident, {"jaw_drop": -1.0})
    with pytest.raises(InputError):
        face_mesh("id00")


def test_write_corpus_guards_foreign_folders(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="notes.txt"):
        write_corpus(tmp_path, 1, progress=False)
    out = write_corpus(tmp_path, 1, progress=False, force=True)
    assert (out / "id00_neutral.ply").is_file() and (tmp_path / "notes.txt").read_text() == "mine"
    write_corpus(tmp_path / "sub", 2, progress=False)
    write_corpus(tmp_path / "sub", 1, progress=False)   # a corpus folder may be rewritten
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == sorted(
        [f"id00_{e}.ply" for e in EXPRESSIONS] + ["metadata.json"])


def test_cli_generate(tmp_path, capsys):
    from facegeo.cli import main

    assert main(["generate", "--out", str(tmp_path / "c"), "--identities", "1", "--seed", "4"]) == 0
    assert len(list((tmp_path / "c").glob("id00_*.ply"))) == len(EXPRESSIONS)
    assert "8/8" in capsys.readouterr().err
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "x.png").write_bytes(b"")
    assert main(["generate", "--out", str(tmp_path / "d"), "--identities", "1"]) == 2


def test_landmark_placement(topo):
    faces, lms, regions, names = topo
    lay = L.layout()
    inner = lms.inner
    lab = lambda k: names[regions[inner[k - 17]]]
    for k, s in ((36, L.STRUCT_RIGHT_EYE), (39, L.STRUCT_RIGHT_EYE), (42, L.STRUCT_LEFT_EYE), (45, L.STRUCT_LEFT_EYE)):
        i = inner[k - 17]
        assert lay.struct[i] == s and lay.ring[i] == 0 and abs(lay.t[i]) == 1.0   # eye corners
    for k in range(36, 48):
        assert lay.ring[inner[k - 17]] == 0 and lab(k) == ("right_eye" if k < 42 else "left_eye")
    for k in range(60, 68):
        assert lay.struct[inner[k - 17]] == L.STRUCT_MOUTH and lay.ring[inner[k - 17]] == 0
    for k in range(48, 68):
        assert lab(k) in ("mouth", "lips")
    for k in range(17, 27):
        assert lab(k) == "brows"
    for k in range(27, 36):
        assert lab(k) == "nose"
    contour = names.index("contour")
    for cand in lms.contour:
        assert len(cand) >= 5 and np.all(regions[cand] == contour) and len(np.unique(cand)) == len(cand)


def test_landmarks_on_the_neutral_face(topo):
    faces, lms, regions, names = topo
    vs = np.mean([face_mesh(sample_identity(0, i))[0] for i in range(16)], axis=0)
    p = vs[lms.frontal_vertices()]
    # left/right symmetry of the mean face at the landmarks (the grid is symmetric)
    for a, b in MIRROR.items():
        assert np.allclose(p[a] * [-1, 1, 1], p[b], atol=2.0), (a, b)
    # mirror symmetry of the whole skin surface: every mirrored vertex lies near the surface
    from scipy.spatial import cKDTree
    skin = vs[L.layout().kind == L.KIND_SKIN]
    d, _ = cKDTree(skin).query(skin * [-1, 1, 1])
    assert d.max() < 3.0
    assert p[0, 0] < 0 < p[16, 0]                          # point 0 on the subject's right
    assert p[8, 1] < p[57, 1] < p[51, 1] < p[33, 1] < p[30, 1] < p[27, 1] < p[19, 1]
    assert p[36, 0] < p[39, 0] < p[42, 0] < p[45, 0]
    # jaw paths go from the front of the face outwards, across the frontal silhouette, backwards
    for j, cand in enumerate(lms.contour):
        q = vs[cand]
        assert q[-1, 2] < q[0, 2] - 30
        if j in (7, 8, 9):
            assert q[:, 1].min() < q[0, 1] - 15
        else:
            assert np.abs(q[:, 0]).max() > abs(q[0, 0]) + 10


def test_stored_vertices_round_to_the_stated_resolution():
    from facegeo.synth import RESOLUTION_DECIMALS, stored_vertices

    assert RESOLUTION_DECIMALS == 6
    v = np.array([[5.6e-17, -3.0e-16, 41.30513760000049], [-4.9e-7, 5.1e-7, -0.0]])
    s = stored_vertices(v)
    assert s.dtype == np.float64 and s.shape == v.shape
    assert np.array_equal(s, [[0.0, 0.0, 41.305138], [0.0, 1e-6, 0.0]])
    assert not np.signbit(s).any()                                   # no negative zeros
    assert np.array_equal(stored_vertices(v + np.array([1e-17, -2e-17, 3e-15])), s)   # last-bit noise


@pytest.mark.parametrize("index", [0, 63])
def test_committed_corpus_is_the_generator_at_the_stated_resolution(index):
    """Every stored coordinate is float32(round(face_mesh, 6)): within 5e-7 mm + one float32 step."""
    from facegeo.mesh import read_mesh

    for expr in EXPRESSIONS:
        v, _ = face_mesh(sample_identity(0, index), expr)
        stored = read_mesh(corpus_dir() / f"id{index:02d}_{expr}.ply").vertices
        step = np.spacing(np.abs(stored).astype(np.float32)).astype(np.float64)
        assert np.all(np.abs(stored - v) <= 0.5e-6 + 0.5 * step), expr
        tiny = np.abs(v) < 0.5e-6
        assert tiny.any() and np.all(stored[tiny] == 0) and not np.signbit(stored[tiny]).any()


@pytest.mark.slow
def test_full_regeneration_matches_the_manifest(tmp_path):
    """All 64 identities (512 PLYs + metadata.json) regenerate to the manifest's SHA-256."""
    from facegeo.synth.manifest import check_corpus, load_manifest

    m = load_manifest()
    out = write_corpus(tmp_path / "c", m["n_identities"], m["seed"], progress=False)
    assert check_corpus(out) == []
    assert (out / "metadata.json").read_bytes() == (corpus_dir() / "metadata.json").read_bytes()


def test_synth_submodules_do_not_import_the_package():
    """No cycle through ``facegeo/synth/__init__``: its submodules import only sibling modules."""
    import ast
    from pathlib import Path

    import facegeo.synth as synth

    pkg = Path(synth.__file__).parent
    modules = {p.stem for p in pkg.glob("*.py")} - {"__init__"}
    for path in pkg.glob("*.py"):
        if path.stem in ("__init__", "cli", "manifest"):   # entry points, imported by nothing in synth
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level == 1 and node.module is None:
                    bad = [a.name for a in node.names if a.name not in modules]
                    assert not bad, f"{path.name} imports {bad} from facegeo.synth"
                assert not (node.level == 2 and node.module == "synth"), path.name
                assert node.module != "facegeo.synth", path.name
