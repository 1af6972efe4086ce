"""Where facegeo finds its synthetic corpus, its package data, its cache and the optional shared real data."""

from __future__ import annotations

import json
import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_DIR.parent
DATA_DIR = PACKAGE_DIR / "data"


def corpus_manifest_path() -> Path:
    """The corpus manifest shipped with the package (``facegeo/data/corpus_manifest.json``)."""
    return DATA_DIR / "corpus_manifest.json"


def cache_dir() -> Path:
    """facegeo's cache folder: ``$FACEGEO_CACHE``, else ``$XDG_CACHE_HOME/facegeo``, else ``~/.cache/facegeo``."""
    env = os.environ.get("FACEGEO_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "facegeo"


def corpus_cache_dir() -> Path:
    """Where an installed package generates the corpus: ``cache_dir()/corpus-<generator version>``.

    The version is the one the shipped manifest records, so a package whose generator changed
    never reads a corpus an older one wrote.
    """
    version = json.loads(corpus_manifest_path().read_text(encoding="utf-8"))["generator_version"]
    return cache_dir() / f"corpus-{version}"


def checkout_corpus_dir() -> Path | None:
    """``<repo>/meshes_synth`` when facegeo runs from a source checkout that holds the corpus, else None."""
    path = REPO_ROOT / "meshes_synth"
    return path if (path / "metadata.json").is_file() else None


def corpus_dir() -> Path:
    """The synthetic corpus folder: ``$FACEGEO_CORPUS``, else the checkout's ``meshes_synth``,
    else :func:`corpus_cache_dir` (which :meth:`facegeo.corpus.Corpus.load` fills on first use)."""
    env = os.environ.get("FACEGEO_CORPUS")
    if env:
        return Path(env)
    return checkout_corpus_dir() or corpus_cache_dir()


def shared_data_dir() -> Path | None:
    """Real data folder: ``$FACEGEO_DATA`` or ``../shared/data`` beside the checkout; None if absent."""
    env = os.environ.get("FACEGEO_DATA")
    path = Path(env) if env else REPO_ROOT.parent / "shared" / "data"
    return path if path.is_dir() else None
