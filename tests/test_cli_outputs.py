"""Outputs of every command: checked against the inputs and for writability before any work, and
operating-system errors answered with exit 2 and a message naming the path (issue 14, item 7).

Each bad case asserts: exit status 2, a message naming the file or option, no traceback, the
inputs byte-for-byte unchanged, and nothing written (no output, no temporary).
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pytest

from facegeo.cli import main


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """Target / reference renders (reference rasterizer, 128 px) with .pts landmarks."""
    from facegeo.testing.pairs import write_corpus_pair

    return write_corpus_pair(tmp_path_factory.mktemp("inputs"), size=128, scale=0.6, reference_yaw_deg=10.0,
                             centre_y=66, shading="albedo", backend="reference")


def _snapshot(paths):
    return {k: p.read_bytes() for k, p in paths.items()}


def _refused(capsys, *needles):
    """Assert a clean refusal on stderr that names every one of ``needles``; returns the message."""
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "error:" in err
    for n in needles:
        assert str(n) in err, (n, err)
    return err


def _transfer(pair, out, *extra):
    return ["transfer", str(pair["target"]), str(pair["reference"]), "-o", str(out),
            "--target-landmarks", str(pair["target_pts"]), "--reference-landmarks", str(pair["reference_pts"]), *extra]


def _fit(pair, out, *extra):
    return ["fit", str(pair["target"]), "--landmarks", str(pair["target_pts"]), "-o", str(out), *extra]


def _files(folder):
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


# ----------------------------------------------------------------------------- inputs kept

@pytest.mark.parametrize("link", ["same", "symlink", "hardlink"])
def test_fit_refuses_overlay_over_the_input_photo(pair, tmp_path, capsys, link):
    """``fit IMG -o DIR`` with IMG = DIR/overlay.png (directly, through a symlink, a hard link)."""
    out = tmp_path / "out"
    out.mkdir()
    photo = out / "overlay.png"
    if link == "same":
        photo.write_bytes(pair["target"].read_bytes())
    elif link == "symlink":
        photo.symlink_to(pair["target"])
    else:
        os.link(pair["target"], photo)
    before = photo.read_bytes()
    image = photo if link == "same" else pair["target"]
    args = ["fit", str(image), "--landmarks", str(pair["target_pts"]), "-o", str(out)]
    assert main(args) == 2
    _refused(capsys, "overlay.png", "one of the inputs")
    assert photo.read_bytes() == before
    assert _files(out) == ["overlay.png"]     # nothing else written


def test_fit_refuses_landmarks_file_among_the_outputs(pair, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    pts = out / "fit.json"        # odd, but a landmarks file of that name must survive
    pts.write_bytes(pair["target_pts"].read_bytes())
    assert main(["fit", str(pair["target"]), "--landmarks", str(pts), "-o", str(out)]) == 2
    _refused(capsys, "fit.json")
    assert pts.read_bytes() == pair["target_pts"].read_bytes()


@pytest.mark.parametrize("name", ["crop.png", "panel.png", "warped_target.png", "result.png"])
def test_transfer_intermediates_never_replace_the_target(pair, tmp_path, capsys, name):
    inter = tmp_path / "inter"
    inter.mkdir()
    os.link(pair["target"], inter / name)         # the target, under an intermediate's name
    before = _snapshot({k: v for k, v in pair.items()})
    out = tmp_path / "o.png"
    assert main(_transfer(pair, out, "--save-intermediates", str(inter))) == 2
    err = _refused(capsys, name, "--save-intermediates")
    assert "inputs ready" not in err          # refused before reading / fitting anything
    assert _snapshot(pair) == before
    assert not out.exists() and _files(inter) == [name]


def test_transfer_output_equal_to_an_intermediate(pair, tmp_path, capsys):
    inter = tmp_path / "inter"
    assert main(_transfer(pair, inter / "crop.png", "--save-intermediates", str(inter))) == 2
    _refused(capsys, "crop.png", "twice")
    assert not inter.exists()


@pytest.mark.parametrize("which", ["target", "reference_pts"])
def test_transfer_output_is_an_input_by_hard_link(pair, tmp_path, capsys, which):
    out = tmp_path / "o.png"
    src = pair[which]
    os.link(src, out)   # the photo, or the .pts landmarks, hard-linked under the output's name
    before = src.read_bytes()
    assert main(_transfer(pair, out)) == 2
    _refused(capsys, "o.png", "one of the inputs")
    assert src.read_bytes() == before


def test_render_refuses_its_mesh_file(tmp_path, capsys):
    from facegeo.corpus import Corpus
    from facegeo.mesh import write_mesh

    c = Corpus.load()
    mesh = tmp_path / "m.ply"
    write_mesh(mesh, c.vertices("id02", "neutral"), c.faces)
    link = tmp_path / "m.png"
    link.symlink_to(mesh)
    before = mesh.read_bytes()
    assert main(["render", str(mesh), "-o", str(link), "--backend", "reference", "--shading", "albedo",
                 "--size", "32"]) == 2
    _refused(capsys, "m.png")
    assert mesh.read_bytes() == before


# ----------------------------------------------------------------------------- unwritable outputs

def test_output_under_a_file_is_refused_before_work(pair, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a folder")
    for args, option in ((_transfer(pair, blocker / "sub" / "o.png"), "-o"),
                         (_transfer(pair, tmp_path / "o.png", "--save-intermediates", str(blocker / "i")),
                          "--save-intermediates"),
                         (_fit(pair, blocker / "out"), "-o"),
                         (["render", "id02", "-o", str(blocker / "r.png"), "--backend", "reference",
                           "--shading", "albedo", "--size", "32"], "-o"),
                         (["flow", "id02_neutral", "id02_smile", "-o", str(blocker / "f"), "--backend",
                           "reference", "--size", "32"], "output folder"),
                         (["generate", "--out", str(blocker / "g"), "--identities", "1", "--quiet"], "--out"),
                         (["demo", "--out", str(blocker)], "output folder")):
        assert main(args) == 2, args
        err = _refused(capsys, "file", option)
        assert "not a folder" in err, err
        assert "inputs ready" not in err
    assert blocker.read_text() == "a file, not a folder"
    assert _files(tmp_path) == ["file"]


def test_output_that_is_a_folder(pair, tmp_path, capsys):
    out = tmp_path / "o.png"
    out.mkdir()
    assert main(_transfer(pair, out)) == 2
    _refused(capsys, "o.png", "is a folder")
    inter = tmp_path / "inter"
    (inter / "crop.png").mkdir(parents=True)
    assert main(_transfer(pair, tmp_path / "x.png", "--save-intermediates", str(inter))) == 2
    _refused(capsys, "crop.png", "is a folder")
    assert not (tmp_path / "x.png").exists()


# Root writes anywhere, so a real permission check only exists for other users (CI runs as root and
# turns skips into failures); test_unwritable_folder_message_as_any_user covers the logic as root.
if not (hasattr(os, "geteuid") and os.geteuid() == 0):

    def test_unwritable_folder_is_refused_before_work(pair, tmp_path, capsys):
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        try:
            assert main(_transfer(pair, locked / "o.png")) == 2
            err = _refused(capsys, "locked", "not writable")
            assert "inputs ready" not in err
            assert main(_fit(pair, locked / "sub")) == 2
            _refused(capsys, "locked", "not writable")
        finally:
            locked.chmod(0o700)
        assert _files(locked) == []


@pytest.mark.parametrize("code,exc", [(errno.ENOSPC, OSError), (errno.EACCES, PermissionError),
                                      (errno.ENOENT, FileNotFoundError), (errno.EEXIST, FileExistsError)])
def test_os_errors_while_writing_end_in_a_message(tmp_path, capsys, monkeypatch, code, exc):
    """An OSError raised by the write itself (a full disk, a folder removed under the run, ...)."""
    import facegeo.viz

    def failing(path, image):
        raise exc(code, os.strerror(code), str(path))

    monkeypatch.setattr(facegeo.viz, "save_png", failing)
    out = tmp_path / "r.png"
    assert main(["render", "id02", "-o", str(out), "--backend", "reference", "--shading", "albedo",
                 "--size", "32"]) == 2
    _refused(capsys, "r.png", os.strerror(code))
    assert not out.exists()


def test_a_full_disk_leaves_no_temporary(tmp_path, capsys, monkeypatch):
    """ENOSPC in the middle of atomic_open's write: the message names the file, the folder stays clean."""
    import facegeo.fileio

    real_fdopen = os.fdopen

    class Full:
        def __init__(self, fh, path):
            self.fh, self.path = fh, path

        def write(self, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), self.path)

        def __getattr__(self, name):
            return getattr(self.fh, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

    out = tmp_path / "r.png"
    monkeypatch.setattr(facegeo.fileio.os, "fdopen", lambda fd, *a, **k: Full(real_fdopen(fd, *a, **k), str(out)))
    assert main(["render", "id02", "-o", str(out), "--backend", "reference", "--shading", "albedo",
                 "--size", "32"]) == 2
    monkeypatch.undo()
    _refused(capsys, "r.png", "No space left")
    assert _files(tmp_path) == []


def test_good_outputs_still_written(pair, tmp_path, capsys):
    """The guards let a normal run through: fit into a new nested folder."""
    out = tmp_path / "a" / "b"
    assert main(_fit(pair, out)) == 0
    assert {"fit.json", "overlay.png", "fit_model.ply", "fit_image.ply"} <= set(_files(out))
    assert not [n for n in _files(out) if n.endswith(".tmp")]


def test_landmarks_overlay_never_replaces_the_photo(pair, tmp_path, capsys):
    """``facegeo landmarks IMG -o OUT.pts --overlay X``: X a hard link of IMG is refused before detecting."""
    overlay = tmp_path / "over.png"
    os.link(pair["target"], overlay)
    before = pair["target"].read_bytes()
    assert main(["landmarks", str(pair["target"]), "-o", str(tmp_path / "o.pts"), "--overlay", str(overlay)]) == 2
    _refused(capsys, "over.png", "one of the inputs")
    assert pair["target"].read_bytes() == before and not (tmp_path / "o.pts").exists()


def test_unwritable_folder_message_as_any_user(pair, tmp_path, capsys, monkeypatch):
    """The same refusal where the test runs as root (who may write anywhere): access() says no."""
    import facegeo.cli._common as common

    locked = tmp_path / "locked"
    locked.mkdir()
    real = os.access
    monkeypatch.setattr(common.os, "access", lambda p, mode: False if Path(p) == locked else real(p, mode))
    assert main(_transfer(pair, locked / "o.png")) == 2
    err = _refused(capsys, "locked", "not writable")
    assert "inputs ready" not in err
    assert main(_fit(pair, locked / "sub" / "deeper")) == 2
    _refused(capsys, "locked", "cannot be created")
    assert _files(locked) == []
