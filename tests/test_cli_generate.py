"""``facegeo generate``: --out is required, and only files the generator listed are replaced."""

import json
import os
import subprocess
import sys

import pytest

from facegeo.synth import EXPRESSIONS


def _tree(folder):
    return {p.relative_to(folder).as_posix(): p.stat().st_mtime_ns for p in folder.rglob("*")}


def test_generate_without_out_exits_2_and_touches_nothing(tmp_path):
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    (corpus / "id00_neutral.ply").write_text("committed")
    before = _tree(tmp_path)
    env = dict(os.environ, FACEGEO_CORPUS=str(corpus))
    r = subprocess.run([sys.executable, "-m", "facegeo", "generate", "--identities", "1"], cwd=tmp_path, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "--out" in r.stderr
    assert _tree(tmp_path) == before
    assert (corpus / "id00_neutral.ply").read_text() == "committed"


def test_generate_replaces_only_what_its_metadata_lists(tmp_path, capsys):
    from facegeo.cli import main

    out = tmp_path / "c"
    assert main(["generate", "--out", str(out), "--identities", "2", "--quiet"]) == 0
    # a corpus folder this command wrote may be rewritten (smaller: id01 was listed, so it may go)
    assert main(["generate", "--out", str(out), "--identities", "1", "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted([f"id00_{e}.ply" for e in EXPRESSIONS] + ["metadata.json"])

    # a mesh with a corpus name that the metadata does not list is neither replaced nor deleted
    stray = out / "id07_smile.ply"
    stray.write_text("not written by facegeo generate")
    before = _tree(out)
    capsys.readouterr()
    for extra in ([], ["--force"]):
        assert main(["generate", "--out", str(out), "--identities", "8", "--quiet", *extra]) == 2
        assert "id07_smile.ply" in capsys.readouterr().err
        assert _tree(out) == before

    # corpus-named files without a generator's metadata.json: refused too
    foreign = tmp_path / "f"
    foreign.mkdir()
    (foreign / "id00_neutral.ply").write_text("mine")
    (foreign / "metadata.json").write_text(json.dumps({"generator": "someone else"}))
    assert main(["generate", "--out", str(foreign), "--identities", "1", "--quiet"]) == 2
    assert (foreign / "id00_neutral.ply").read_text() == "mine"


@pytest.mark.parametrize("content", ["", "{not json"])
def test_generate_refuses_an_unreadable_metadata(tmp_path, content, capsys):
    from facegeo.cli import main

    (tmp_path / "metadata.json").write_text(content)
    assert main(["generate", "--out", str(tmp_path), "--identities", "1", "--quiet"]) == 2
    assert "metadata.json" in capsys.readouterr().err
    assert (tmp_path / "metadata.json").read_text() == content
