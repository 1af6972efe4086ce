"""The facegeo command line and `facegeo show` (pyvista, off screen)."""

import subprocess
import sys

import numpy as np
import pytest

from facegeo.cli import main


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for name in ("demo", "show", "generate", "render", "flow"):
        assert name in out


@pytest.mark.slow
@pytest.mark.gl
def test_show_screenshot_pair_is_not_blank(tmp_path):
    import cv2

    out = tmp_path / "pair.png"
    assert main(["show", "id01_neutral", "id01_smile", "--screenshot", str(out), "--window-size", "800", "450"]) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape == (450, 800, 3)
    # a white background with a face on it: plenty of non-white pixels with varied colour
    non_white = (img < 240).any(axis=2)
    assert non_white.mean() > 0.1
    assert len(np.unique(img.reshape(-1, 3)[non_white.ravel()], axis=0)) > 200


def test_show_errors_exit_2_with_message(tmp_path, capsys):
    assert main(["show", str(tmp_path / "nope.ply"), "--screenshot", str(tmp_path / "x.png")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["show", "id99_neutral", "--screenshot", str(tmp_path / "x.png")]) == 2
    assert "id99" in capsys.readouterr().err
    assert main(["show", "id01_frown", "--screenshot", str(tmp_path / "x.png")]) == 2
    assert "frown" in capsys.readouterr().err


def test_show_refuses_to_overwrite_input(tmp_path, capsys):
    import shutil

    from facegeo.paths import corpus_dir

    src = tmp_path / "m.ply"
    shutil.copy(corpus_dir() / "id00_neutral.ply", src)
    before = src.read_bytes()
    assert main(["show", str(src), "--screenshot", str(src)]) == 2
    assert "overwrite" in capsys.readouterr().err
    assert src.read_bytes() == before


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "facegeo", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and "facegeo" in r.stdout


@pytest.mark.gl
def test_screenshot_between_pyrender_renders_keeps_gl_working(tmp_path):
    """VTK's EGL window would terminate pyrender's EGL display: screenshots run in a child then."""
    from facegeo.camera import framing_camera
    from facegeo.corpus import Corpus
    from facegeo.inspect import screenshot_meshes
    from facegeo.render import render_face

    c = Corpus.load()
    v = c.vertices("id00", "neutral")
    cam = framing_camera(v, 128)
    first = render_face(v, c.faces, c.colors("id00"), cam, 128, shading="shaded")
    screenshot_meshes(tmp_path / "s.png", v, c.faces, colors=c.colors("id00"), landmarks=c.landmarks.inner,
                      window_size=(320, 240))
    assert (tmp_path / "s.png").stat().st_size > 1000
    again = render_face(v, c.faces, c.colors("id00"), cam, 128, shading="shaded")
    np.testing.assert_array_equal(first.image, again.image)
