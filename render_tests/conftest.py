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
    """The GL backend this process cannot load (run it via ``gl.rasterize_isolated``); skips if absent."""
    from facegeo.render import gl

    other = next(b for b in gl.GL_BACKENDS if b != gl_backend)
    why = gl._PROBES[other]()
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


def _corpus_meshes():
    try:
        from facegeo.corpus import Corpus

        c = Corpus.load()
    except Exception:
        return None
    ident = c.identities[0]
    return [MeshCase(f"{ident}_{e}", c.vertices(ident, e), c.faces, c.colors(ident, e), c.landmarks)
            for e in ("neutral", "surprise") if e in c.expressions]


def _stand_in():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=5)
    rng = np.random.default_rng(0)
    v = m.vertices * 80.0 * (1.0 + 0.03 * rng.standard_normal((len(m.vertices), 1)))
    colors = 0.5 + 0.45 * np.sin(v / np.array([7.0, 9.0, 11.0]))
    return [MeshCase("noisy_icosphere", v, np.asarray(m.faces, np.int64), colors, None)]


@pytest.fixture(scope="session")
def test_meshes() -> list:
    """Corpus faces (first identity, neutral and surprise) or, without a corpus, a noisy icosphere."""
    return _corpus_meshes() or _stand_in()
