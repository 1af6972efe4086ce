"""Identity parameters of the synthetic face and their seeded sampling."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from ..errors import InputError

# name: (mean, standard deviation, lower clip, upper clip); shape factors are ratios to the mean face
_SPEC = {
    # geometry (ratios, 1 = mean face)
    "face_width": (1.0, 0.045, 0.9, 1.1),
    "face_depth": (1.0, 0.04, 0.9, 1.1),
    "upper_face_length": (1.0, 0.04, 0.9, 1.1),
    "lower_face_length": (1.0, 0.055, 0.88, 1.12),
    "forehead_height": (1.0, 0.06, 0.85, 1.15),
    "forehead_slope": (1.0, 0.25, 0.5, 1.5),
    "jaw_width": (1.0, 0.06, 0.86, 1.14),
    "chin_height": (1.0, 0.2, 0.6, 1.4),
    "chin_width": (1.0, 0.15, 0.7, 1.3),
    "cheekbones": (1.0, 0.25, 0.5, 1.5),
    "cheek_fullness": (1.0, 0.3, 0.4, 1.6),
    "nose_length": (1.0, 0.07, 0.85, 1.15),
    "nose_width": (1.0, 0.08, 0.82, 1.18),
    "nose_height": (1.0, 0.12, 0.75, 1.25),
    "nose_bridge": (1.0, 0.25, 0.5, 1.5),
    "eye_spacing": (0.0, 1.4, -3.0, 3.0),          # mm added to each pupil's distance from the midline
    "eye_size": (1.0, 0.05, 0.9, 1.1),
    "eye_depth": (0.0, 1.0, -2.0, 2.0),            # mm, + = deeper set eyes
    "mouth_width": (1.0, 0.06, 0.88, 1.12),
    "upper_lip": (1.0, 0.18, 0.6, 1.4),
    "lower_lip": (1.0, 0.18, 0.6, 1.4),
    "brow_ridge": (1.0, 0.3, 0.4, 1.6),
    # expression style: per-identity strength and extent of the muscle controls
    "style_smile": (1.0, 0.25, 0.55, 1.5),
    "style_jaw": (1.0, 0.26, 0.55, 1.5),
    "style_jaw_protrude": (0.0, 0.6, -1.0, 1.0),    # the jaw slides forward (+) or back as it opens
    "style_brow": (1.0, 0.3, 0.5, 1.6),
    "style_lids": (1.0, 0.15, 0.7, 1.3),
    "style_lips": (1.0, 0.3, 0.5, 1.6),
    "style_nose": (1.0, 0.25, 0.55, 1.5),
    "style_extent": (1.0, 0.15, 0.7, 1.3),
    "style_asymmetry": (0.0, 0.12, -0.25, 0.25),    # + = stronger on the subject's left
    "style_smile_open": (0.0, 0.35, -0.3, 0.8),     # how far a smile parts the lips
    # albedo
    "skin_tone": (0.45, 0.25, 0.0, 1.0),            # 0 = very light, 1 = dark
    "skin_redness": (0.0, 1.0, -2.0, 2.0),
    "lip_redness": (0.0, 1.0, -2.0, 2.0),
    "hair_darkness": (0.6, 0.3, 0.0, 1.0),
    "iris_hue": (0.5, 0.3, 0.0, 1.0),               # 0 = blue, 0.5 = green/hazel, 1 = brown
    "freckles": (0.2, 0.25, 0.0, 1.0),
}


@dataclass(frozen=True)
class IdentityParams:
    """One synthetic person: shape factors, expression style and albedo parameters (all floats).

    Shape factors are ratios to the mean face (1.0) except ``eye_spacing`` and ``eye_depth`` (mm
    offsets). ``style_*`` scale how strongly and how widely this person's muscle controls act;
    ``texture_seed`` seeds the skin noise (pores, blotches, freckles).
    """

    face_width: float = 1.0
    face_depth: float = 1.0
    upper_face_length: float = 1.0
    lower_face_length: float = 1.0
    forehead_height: float = 1.0
    forehead_slope: float = 1.0
    jaw_width: float = 1.0
    chin_height: float = 1.0
    chin_width: float = 1.0
    cheekbones: float = 1.0
    cheek_fullness: float = 1.0
    nose_length: float = 1.0
    nose_width: float = 1.0
    nose_height: float = 1.0
    nose_bridge: float = 1.0
    eye_spacing: float = 0.0
    eye_size: float = 1.0
    eye_depth: float = 0.0
    mouth_width: float = 1.0
    upper_lip: float = 1.0
    lower_lip: float = 1.0
    brow_ridge: float = 1.0
    style_smile: float = 1.0
    style_jaw: float = 1.0
    style_jaw_protrude: float = 0.0
    style_brow: float = 1.0
    style_lids: float = 1.0
    style_lips: float = 1.0
    style_nose: float = 1.0
    style_extent: float = 1.0
    style_asymmetry: float = 0.0
    style_smile_open: float = 0.0
    skin_tone: float = 0.45
    skin_redness: float = 0.0
    lip_redness: float = 0.0
    hair_darkness: float = 0.6
    iris_hue: float = 0.5
    freckles: float = 0.2
    texture_seed: int = 0

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> "IdentityParams":
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise InputError(f"unknown identity parameters: {', '.join(sorted(unknown))}")
        kw = {k: (int(v) if k == "texture_seed" else float(v)) for k, v in data.items()}
        return cls(**kw)


def sample_identity(seed: int, index: int = 0) -> IdentityParams:
    """Draw identity ``index`` of the family ``seed`` (``numpy.random.default_rng([seed, index])``)."""
    rng = np.random.default_rng([int(seed), int(index)])
    kw = {}
    for name, (mean, sd, lo, hi) in _SPEC.items():
        kw[name] = float(np.clip(mean + sd * rng.standard_normal(), lo, hi))
    kw["texture_seed"] = int(rng.integers(0, 2 ** 31 - 1))
    return IdentityParams(**kw)
