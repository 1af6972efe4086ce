"""Shared fixtures for rendered-verification tests: GL backends and a test face mesh."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest


@pytest.fixture(scope="session")
def gl_backend() -> str:
    """The GL backend this test process uses (``egl`` or ``osmesa``); skips if none works."""
    from facegeo.errors import BackendError
    from facegeo.render import gl

    try:
        return gl.resolve_backend("auto")
    except BackendError as exc:
        pytest.skip(f"no offscreen GL backend: {exc}")


@pytest.fixture(scope="session")
def other_gl_backend(gl_backend) -> str:
    """The GL backend this process cannot load (run it via ``facegeo.testing.gl.rasterize_isolated``);
    skips if absent."""
    from facegeo.render import gl
    from facegeo.testing.gl import backend_unavailable

    other = next(b for b in gl.GL_BACKENDS if b != gl_backend)
    why = backend_unavailable(other)
    if why is not None:
        pytest.skip(f"{other} unavailable: {why}")
    return other


@dataclass(frozen=True)
class MeshCase:
    name: str
    vertices: np.ndarray            # (n, 3) model-space mm
    faces: np.ndarray               # (m, 3) int64
    colors: np.ndarray              # (n, 3) in [0, 1]
    landmarks: object               # LandmarkDefinition or None


@pytest.fixture(scope="session")
def test_meshes() -> list:
    """Corpus faces (first identity, neutral and surprise): the committed ground truth."""
    from facegeo.corpus import Corpus

    c = Corpus.load()
    ident = c.identities[0]
    return [MeshCase(f"{ident}_{e}", c.vertices(ident, e), c.faces, c.colors(ident, e), c.landmarks)
            for e in ("neutral", "surprise")]
