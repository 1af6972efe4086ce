"""Where facegeo finds its committed corpus and the optional shared real data."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent


def corpus_dir() -> Path:
    """The synthetic corpus folder: ``$FACEGEO_CORPUS`` or ``<repo>/meshes_synth``."""
    return Path(os.environ.get("FACEGEO_CORPUS", REPO_ROOT / "meshes_synth"))


def shared_data_dir() -> Path | None:
    """Real data folder: ``$FACEGEO_DATA`` or ``../shared/data`` beside the checkout; None if absent."""
    env = os.environ.get("FACEGEO_DATA")
    path = Path(env) if env else REPO_ROOT.parent / "shared" / "data"
    return path if path.is_dir() else None
