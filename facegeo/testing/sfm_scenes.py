"""Ground-truth scenes of the Surrey Face Model: a second ground truth beside the corpus (issue 13).

A scene (:class:`facegeo.testing.fitscenes.Scene`) is one SFM identity drawn from the model's own
prior (63 standard-normal shape coefficients, ``default_rng([seed, 13])``: never one of the
identities the fitted per-expression models are built from, which ``load_sfm`` draws from
``default_rng(0)``), seen in two photos at poses within +-30 deg yaw and +-10 deg pitch, with the
ground-truth landmarks of :func:`facegeo.render.ground_truth_landmarks` (jaw points on the rendered
silhouette, found along the SFM's contour vertices) and the true expression flow. Kinds:

- ``"pure"``: two different of the neutral face and the six SFM blendshapes at full strength;
- ``"mixed"``: each photo a random convex mixture (Dirichlet weights) of two or three blendshapes.

Validation and test scenes are told apart by seed (``benchmarks/eval_fit.py --model sfm``:
validation 3000+k, test 1000+k), as for the corpus.
"""

from __future__ import annotations

import numpy as np

from ..errors import UnknownNameError
from .fitscenes import KINDS, Scene, render_scene

__all__ = ["SFM_SCENE_IDENTITIES", "sfm_identity", "make_sfm_scene"]

SFM_SCENE_IDENTITIES = 13
"""Second seed word of the scene identities' generator (``default_rng([seed, 13])``)."""


def sfm_identity(sfm, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(coefficients (63,), neutral vertices (n, 3) mm)`` of scene identity ``seed`` (drawn from the prior)."""
    c = np.random.default_rng([int(seed), SFM_SCENE_IDENTITIES]).standard_normal(sfm.shape_model.n_components)
    return c, sfm.shape_model.shape(c)


def make_sfm_scene(seed: int, kind: str, sfm, size: int = 512, *, max_yaw: float = 30.0,
                   max_pitch: float = 10.0) -> Scene:
    """Render one SFM scene (module docstring); everything drawn from ``seed``.

    Parameters
    ----------
    seed : int
    kind : "pure" | "mixed"
    sfm : facegeo.models.sfm.SurreyModel
    size : int, px (square images)
    max_yaw, max_pitch : float, deg
    """
    if kind not in KINDS:
        raise UnknownNameError(f"kind: unknown {kind!r}; known: {', '.join(KINDS)}")
    _, neutral = sfm_identity(sfm, seed)
    rng = np.random.default_rng([int(seed), KINDS.index(kind), SFM_SCENE_IDENTITIES])
    names = list(sfm.blendshapes)
    if kind == "pure":
        everything = ["neutral", *names]
        picks = rng.choice(len(everything), size=2, replace=False)
        exprs = [{everything[k]: 1.0} for k in picks]
    else:
        exprs = []
        for _ in range(2):
            pick = rng.choice(len(names), size=int(rng.integers(2, 4)), replace=False)
            w = rng.dirichlet(np.ones(len(pick)))
            exprs.append({names[i]: float(wi) for i, wi in zip(pick, w)})
    shapes = []
    for weights in exprs:
        v = neutral + sum(wi * sfm.blendshapes[e] for e, wi in weights.items() if e != "neutral")
        label = "+".join(f"{wi:.2f} {e}" for e, wi in weights.items()) if kind == "mixed" else next(iter(weights))
        shapes.append((np.ascontiguousarray(v, dtype=np.float64), label, weights))
    return render_scene(seed, kind, shapes, neutral, sfm.faces, sfm.landmarks, rng, size, max_yaw=max_yaw,
                        max_pitch=max_pitch)
