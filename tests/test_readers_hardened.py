"""Hostile inputs to the readers of images, videos, model files, the SFM files and landmark
definitions: each is refused with a facegeo error naming the file, before any large allocation."""

import io
import json
import resource
import struct
import time
import zipfile
import zlib

import cv2
import numpy as np
import pytest

from facegeo.errors import FacegeoError, InputError
from facegeo.imageio import image_header_size, load_image
from facegeo.video.io import read_video_frames
from facegeo.landmarks.definition import LandmarkDefinition
from facegeo.models import build_expression_models, build_pca, load_model, save_model
from facegeo.models.sfm import read_blendshapes, read_contours, read_ibug_mapping, read_sfm_shape
from facegeo.testing.fuzz import (_blendshapes_bytes, _contours_json, _definition_json, _mapping_text,
                                  _sfm_shape_bytes, _seed_mesh, write_npz_bomb, write_png_bomb)


def _maxrss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@pytest.fixture(scope="module")
def img():
    return (np.random.default_rng(0).random((40, 56, 3)) * 255).astype(np.uint8)


# --- images --------------------------------------------------------------------------------------

@pytest.mark.parametrize("ext", [".png", ".jpg", ".bmp", ".webp", ".tif", ".ppm"])
def test_load_image_reads_what_cv2_reads(tmp_path, img, ext):
    p = tmp_path / f"a{ext}"
    assert cv2.imwrite(str(p), img)
    out = load_image(p)
    np.testing.assert_array_equal(out, cv2.imread(str(p))[:, :, ::-1])
    assert out.flags.c_contiguous and image_header_size(p.read_bytes()) == (56, 40)


def test_png_bomb_refused_from_the_header(tmp_path):
    bomb = write_png_bomb(tmp_path / "bomb.png")  # 30000 x 30000, under 1 MB
    assert bomb.stat().st_size < 1_000_000
    rss, t = _maxrss_mb(), time.perf_counter()
    with pytest.raises(InputError, match=r"bomb\.png: image is 30000 x 30000 = 900\.0 megapixels, over the cap"):
        load_image(bomb)
    assert time.perf_counter() - t < 0.5 and _maxrss_mb() - rss < 50


def test_pixel_cap_keyword_and_environment(tmp_path, img, monkeypatch):
    p = tmp_path / "a.png"
    cv2.imwrite(str(p), img)
    with pytest.raises(InputError, match="over the cap"):
        load_image(p, max_pixels=40 * 56 - 1)
    assert load_image(p, max_pixels=40 * 56).shape == (40, 56, 3)
    monkeypatch.setenv("FACEGEO_MAX_PIXELS", "1000")
    with pytest.raises(InputError, match="FACEGEO_MAX_PIXELS"):
        load_image(p)
    assert load_image(p, max_pixels=10 ** 6).shape == (40, 56, 3)  # the keyword wins
    monkeypatch.setenv("FACEGEO_MAX_PIXELS", "lots")
    with pytest.raises(InputError, match="FACEGEO_MAX_PIXELS: expected a positive integer"):
        load_image(p)


def test_jpeg_cut_in_half_is_refused(tmp_path, img):
    data = cv2.imencode(".jpg", img)[1].tobytes()
    p = tmp_path / "half.jpg"
    p.write_bytes(data[:len(data) // 2])
    assert cv2.imread(str(p)) is not None  # OpenCV alone decodes it, grey half and all
    with pytest.raises(InputError, match=r"half\.jpg: truncated JPEG"):
        load_image(p)


def test_jpeg_claiming_a_huge_frame_is_refused(tmp_path, img):
    data = bytearray(cv2.imencode(".jpg", img)[1].tobytes())
    sof = data.find(b"\xff\xc0")
    struct.pack_into(">HH", data, sof + 5, 65500, 65500)
    p = tmp_path / "huge.jpg"
    p.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"huge\.jpg: image is 65500 x 65500"):
        load_image(p)


def _chunks(data):
    pos = 8
    while pos < len(data):
        n = struct.unpack_from(">I", data, pos)[0]
        yield pos, data[pos + 4:pos + 8], n
        pos += 12 + n


def test_truncated_or_corrupt_png_is_refused(tmp_path, img):
    data = cv2.imencode(".png", img)[1].tobytes()
    cases = {"cut.png": data[:len(data) - 20], "noiend.png": data[:-12]}
    bad_crc = bytearray(data)
    pos = next(p for p, t, _ in _chunks(data) if t == b"IDAT")
    bad_crc[pos + 20] ^= 0xFF
    cases["crc.png"] = bytes(bad_crc)
    # a complete file whose image data stream is valid but too short (CRC recomputed)
    idat = zlib.compress(zlib.decompress(b"".join(data[p + 8:p + 8 + n] for p, t, n in _chunks(data) if t == b"IDAT"))[:500])
    chunk = struct.pack(">I", len(idat)) + b"IDAT" + idat + struct.pack(">I", zlib.crc32(b"IDAT" + idat))
    cases["short.png"] = data[:33] + chunk + data[-12:]
    for name, b in cases.items():
        (tmp_path / name).write_bytes(b)
        with pytest.raises(InputError, match=name.replace(".", r"\.") + ": (truncated|corrupt) PNG"):
            load_image(tmp_path / name)


def _png_chunk(t, d):
    return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))


def test_interlaced_png_read_and_its_length_checked(tmp_path, img):
    """Adam7: the expected stream length is the sum over the seven passes."""
    h, w = 11, 13
    sub = img[:h, :w]
    raw = b""
    for x0, y0, dx, dy in ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2)):
        for row in sub[y0::dy, x0::dx]:
            if row.size:
                raw += b"\x00" + row.tobytes()
    head = b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 1))
    (tmp_path / "il.png").write_bytes(head + _png_chunk(b"IDAT", zlib.compress(raw)) + _png_chunk(b"IEND", b""))
    np.testing.assert_array_equal(load_image(tmp_path / "il.png"), sub)
    too_long = _png_chunk(b"IDAT", zlib.compress(raw + bytes(10 ** 6)))
    (tmp_path / "long.png").write_bytes(head + too_long + _png_chunk(b"IEND", b""))
    with pytest.raises(InputError, match=r"long\.png: corrupt PNG: image data inflates past the \d+ bytes"):
        load_image(tmp_path / "long.png")


def test_not_an_image_empty_or_missing(tmp_path):
    (tmp_path / "text.png").write_text("hello")
    (tmp_path / "empty.jpg").write_bytes(b"")
    for name, msg in (("text.png", "not an image"), ("empty.jpg", "empty image file"), ("missing.png", "not found")):
        with pytest.raises(InputError, match=msg) as e:
            load_image(tmp_path / name)
        assert name in str(e.value)


def test_cv2_error_becomes_input_error(tmp_path, img, monkeypatch):
    p = tmp_path / "a.png"
    cv2.imwrite(str(p), img)

    def boom(*a, **k):
        raise cv2.error("OpenCV(5.1.0) loadsave.cpp: error: (-215) imdecode failed")
    monkeypatch.setattr(cv2, "imdecode", boom)
    with pytest.raises(InputError, match=r"a\.png: cannot decode image file"):
        load_image(p)


def test_video_frames_checked(tmp_path, img):
    p = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 10, (56, 40))
    for k in range(3):
        w.write(img)
    w.release()
    assert [f.shape for f in read_video_frames(p, [2, 0])] == [(40, 56, 3)] * 2
    with pytest.raises(InputError, match=r"v\.avi: image is 56 x 40 .* over the cap"):
        read_video_frames(p, [0], max_pixels=100)
    with pytest.raises(InputError, match=r"v\.avi: frame indices must be a sequence of integers"):
        read_video_frames(p, ["a"])
    with pytest.raises(InputError, match="has only 3 frames"):
        read_video_frames(p, [5])
    (tmp_path / "junk.avi").write_bytes(p.read_bytes()[:200])
    with pytest.raises(InputError, match=r"junk\.avi"):
        read_video_frames(tmp_path / "junk.avi", [0])


# --- model files ---------------------------------------------------------------------------------

def _pca(n=70):
    x = np.random.default_rng(1).normal(size=(8, n, 3))
    return build_pca(x, variance=1.0, keep_training=True, name="p")


def _npz(path, **arrays):
    np.savez(path, format=np.str_("facegeo-model"), version=np.int64(1), **arrays)
    return path


def test_npz_bomb_refused_before_inflating(tmp_path):
    bomb = write_npz_bomb(tmp_path / "bomb.npz")  # 'basis' inflates to 2.4 GB
    with zipfile.ZipFile(bomb) as zf:
        assert zf.getinfo("basis.npy").file_size > 2.3e9 and bomb.stat().st_size < 3e6
    rss, t = _maxrss_mb(), time.perf_counter()
    with pytest.raises(InputError, match=r"bomb\.npz: member basis inflates to 2399\d+ bytes, over the cap"):
        load_model(bomb)
    assert time.perf_counter() - t < 0.5 and _maxrss_mb() - rss < 50


def test_only_needed_members_are_read(tmp_path):
    p = save_model(tmp_path / "m.npz", _pca())
    with zipfile.ZipFile(p, "a", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("unused.npy", bytes(4 << 20))  # not even a valid .npy
    assert load_model(p, max_member_bytes=1 << 20).n_vertices == 70
    with pytest.raises(InputError, match="member training inflates to"):
        load_model(p, max_member_bytes=1000)


@pytest.mark.parametrize("key,value,msg", [
    ("version", np.array([1, 1]), "version must be an integer scalar"),
    ("version", np.float64(1.0), "version must be an integer scalar"),
    ("kind", np.array(b"pca"), "kind must be a string scalar"),
    ("kind", np.array(["pca", "pca"]), "kind must be a string scalar"),
    ("name", np.int64(3), "name must be a string scalar"),
    ("format", np.array([b"facegeo-model"]), "format must be a string scalar"),
])
def test_model_scalars_checked(tmp_path, key, value, msg):
    m = _pca()
    arrays = dict(kind=np.str_("pca"), mean=m.mean, basis=m.basis, stddev=m.stddev, name=np.str_("p"))
    arrays[key] = value
    np.savez(tmp_path / "s.npz", **{"format": np.str_("facegeo-model"), "version": np.int64(1), **arrays})
    with pytest.raises(InputError, match=r"s\.npz: " + msg):
        load_model(tmp_path / "s.npz")


def test_model_contract_checked(tmp_path):
    m = _pca()
    base = dict(kind=np.str_("pca"), mean=m.mean, basis=m.basis, stddev=m.stddev)
    nan = m.mean.copy()
    nan[5] = np.nan
    cases = {
        "nan.npz": ({**base, "mean": nan}, "NaN or infinite"),
        "shape.npz": ({**base, "basis": m.basis[:-3]}, "basis: expected shape"),
        "empty.npz": ({**base, "mean": np.zeros(0), "basis": np.zeros((0, m.n_components))}, "empty model"),
        "strings.npz": ({**base, "stddev": np.array(["a"] * m.n_components)}, "stddev must be a numeric array"),
        "faces.npz": ({**base, "faces": np.array([[0, 1, 70]])}, r"faces: vertex indices must lie in \[0, 70\)"),
        "nofaces.npz": ({**base, "faces": np.zeros((0, 3), np.int64)}, "empty face array"),
        "lm.npz": ({**base, "landmarks": np.str_(json.dumps({**_definition_json(70), "contour": [[75]] * 17}))},
                   r"vertex index 75 outside the mesh's \[0, 70\)"),
        "deep.npz": ({**base, "landmarks": np.str_("[" * 100000 + "]" * 100000)}, "RecursionError"),
        "kindless.npz": ({**base, "kind": np.str_("spline")}, "unknown model kind"),
        "noexpr.npz": ({"kind": np.str_("expression_models"), "names": np.array([], dtype=str)}, "holds no models"),
    }
    for name, (arrays, msg) in cases.items():
        _npz(tmp_path / name, **arrays)
        with pytest.raises(InputError, match=name.replace(".", r"\.") + ": .*" + msg):
            load_model(tmp_path / name, with_topology=True)


def test_model_member_header_must_match_its_size(tmp_path):
    p = save_model(tmp_path / "m.npz", build_expression_models(
        np.random.default_rng(2).normal(size=(5, 2, 70, 3)), ["neutral", "smile"]))
    with zipfile.ZipFile(p) as zf:
        members = {i.filename: zf.read(i) for i in zf.infolist()}
    basis, mean = members["m0__basis.npy"], members["m1__mean.npy"]
    bad = {"m0__basis": basis.replace(b"'shape': (210,", b"'shape': (2100000000,"),  # claims 2e9 rows
           "m1__mean": mean.replace(b"'<f8'", b"'|O'")}  # object dtype (a pickle)
    for key, data in bad.items():
        assert data != members[key + ".npy"]
        q = tmp_path / f"{key}.npz"
        with zipfile.ZipFile(q, "w") as zf:
            for k, v in members.items():
                zf.writestr(k, data if k == key + ".npy" else v)
        with pytest.raises(InputError, match=f"{key}\\.npz: cannot read member {key}"):
            load_model(q)


# --- SFM files -----------------------------------------------------------------------------------

@pytest.mark.parametrize("line,msg", [
    ("18 = \"seven\"", "expected a vertex index"),
    ("18 = 1.5", "expected a vertex index"),
    ("18 = true", "expected a vertex index"),
    ("18 = [1, 2]", "expected a vertex index"),
    ("18 = -4", "expected a vertex index"),
    ("18 = 99999999999999999999999", "expected a vertex index"),
    ("18 = " + "[" * 5000 + "]" * 5000, "RecursionError"),
    ("x = 4", "is not an iBUG point number"),
    ("99 = 4", "is not an iBUG point number"),
    ("18 = 1979-05-27", "expected a vertex index"),
    ("18 = " + "9" * 5000, "(limit|vertex index)"),
])
def test_mapping_types_checked(tmp_path, line, msg):
    text = _mapping_text(70).replace("18 = ", "#18 = ") + line + "\n"
    p = tmp_path / "map.txt"
    p.write_text(text)
    with pytest.raises(InputError, match=r"map\.txt.*" + msg):
        read_ibug_mapping(p)


def test_mapping_table_checked(tmp_path):
    for i, text in enumerate(["landmark_mappings = 3\n", "[other]\na = 1\n", "[[landmark_mappings]]\n1 = 2\n", "= =\n"]):
        p = tmp_path / f"m{i}.txt"
        p.write_text(text)
        with pytest.raises(InputError, match=f"m{i}\\.txt"):
            read_ibug_mapping(p)
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputError, match=r"bin\.txt: not UTF-8"):
        read_ibug_mapping(tmp_path / "bin.txt")


@pytest.mark.parametrize("right,msg", [
    ("5", "expected a list of integers, got int"),
    ("[]", "at least 1"),
    ("[[1, 2], [3]]", "got a list"),
    ("[1.5, 2]", "got a float"),
    ("[true]", "got a bool"),
    ("[-1]", "outside"),
    ("[1e999]", "got a float"),
    ("[" + "9" * 40 + "]", "outside"),
    ("[" * 100000 + "]" * 100000, "RecursionError"),
    ("[" + "9" * 5000 + "]", "(limit|digits)"),
    ("\"0 1 2\"", "got str"),
])
def test_contour_lists_checked(tmp_path, right, msg):
    p = tmp_path / "c.json"
    p.write_text('{"model_contour": {"right_contour": ' + right + ', "left_contour": [1, 2]}}')
    with pytest.raises(InputError, match=r"c\.json.*" + msg):
        read_contours(p)
    p.write_text('[1, 2]')
    with pytest.raises(InputError, match=r"c\.json: expected"):
        read_contours(p)


def test_sfm_binaries_checked(tmp_path):
    verts, faces, _ = _seed_mesh()
    good = _sfm_shape_bytes(verts, faces)
    (tmp_path / "s.bin").write_bytes(good)
    model, f, tc = read_sfm_shape(tmp_path / "s.bin")
    assert model.n_vertices == 70 and f.shape == faces.shape
    nan = bytearray(good)
    nan[20:24] = struct.pack("<f", np.nan)  # inside the mean
    bad_tri = good.replace(struct.pack("<3i", *faces[0]), struct.pack("<3i", 0, 1, 7000), 1)
    for name, data, msg in (("nan.bin", bytes(nan), "NaN"), ("tri.bin", bad_tri, r"triangle indices outside \[0, 70\)")):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(InputError, match=name.replace(".", r"\.") + ".*" + msg):
            read_sfm_shape(tmp_path / name)
    blend = bytearray(_blendshapes_bytes(70))
    (tmp_path / "b.bin").write_bytes(bytes(blend))
    assert set(read_blendshapes(tmp_path / "b.bin", 70)) == {"anger", "happiness"}
    struct.pack_into("<Q", blend, 0, 2 ** 63)  # a count past the file's end
    (tmp_path / "count.bin").write_bytes(bytes(blend))
    with pytest.raises(InputError, match=r"count\.bin: truncated or malformed: blendshapes count"):
        read_blendshapes(tmp_path / "count.bin")
    (tmp_path / "dup.bin").write_bytes(_blendshapes_bytes(70, ("anger", "anger")))
    with pytest.raises(InputError, match="repeated"):
        read_blendshapes(tmp_path / "dup.bin")
    assert read_contours_ok(tmp_path)


def read_contours_ok(tmp_path):
    (tmp_path / "ok.json").write_text(_contours_json(70))
    r, l = read_contours(tmp_path / "ok.json")
    return r.dtype == np.int64 and len(r) == len(l) == 17


# --- landmark definitions ------------------------------------------------------------------------

@pytest.mark.parametrize("mutate,msg", [
    (lambda d: d.update(inner=d["inner"][:-1] + [2 ** 63]), "outside"),
    (lambda d: d.update(inner=d["inner"][:-1] + [-1]), "outside"),
    (lambda d: d.update(inner=d["inner"][:-1] + [1.0]), "got a float"),
    (lambda d: d.update(inner=d["inner"][:-1] + [True]), "got a bool"),
    (lambda d: d.update(inner=d["inner"][:-1] + ["3"]), "got a str"),
    (lambda d: d.update(inner=d["inner"][:-1]), r"expected shape \(51,\)"),
    (lambda d: d.update(inner=5), "got int"),
    (lambda d: d.update(contour=d["contour"][:-1]), "expected 17 candidate lists"),
    (lambda d: d.update(contour={"a": 1}), "must be a list of 17 lists"),
    (lambda d: d["contour"].__setitem__(3, []), "at least one candidate"),
    (lambda d: d["contour"].__setitem__(3, [[1, 2]]), "got a list"),
    (lambda d: d["contour"].__setitem__(3, [69, 70]), r"outside the mesh's \[0, 70\)"),
    (lambda d: d.pop("inner"), "expected an object with 'inner' and 'contour'"),
])
def test_definition_from_json_checked(mutate, msg):
    d = _definition_json(70)
    mutate(d)
    with pytest.raises(InputError, match=r"defs\.json: landmark definition.*" + msg):
        LandmarkDefinition.from_json(d, n_vertices=70, source="defs.json")
    with pytest.raises(FacegeoError):
        LandmarkDefinition.from_json([1, 2])


def test_definition_round_trip_unchanged():
    d = LandmarkDefinition.from_json(_definition_json(70), n_vertices=70)
    assert d.to_json() == _definition_json(70)
    assert LandmarkDefinition.from_json(d.to_json()).to_json() == d.to_json()
