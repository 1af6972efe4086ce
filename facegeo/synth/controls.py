"""The names the generator knows: corpus expressions and the muscle controls that make them.

A leaf module (no imports from the rest of :mod:`facegeo.synth`), so that the package's
``__init__`` and :mod:`facegeo.synth.shape` both import it without a cycle.
"""

from __future__ import annotations

__all__ = ["EXPRESSIONS", "CONTROLS", "EXPRESSION_CONTROLS"]

EXPRESSIONS: tuple[str, ...] = ("neutral", "smile", "surprise", "anger", "disgust", "fear", "sadness",
                                "asym_smile")

CONTROLS: tuple[str, ...] = (
    "smile_left", "smile_right",            # zygomatic major: lip corner up and out, cheek up
    "jaw_drop",                             # mouth opens (jaw rotation)
    "brow_raise_left", "brow_raise_right",  # frontalis
    "brow_inner_raise",                     # inner frontalis (sadness, fear)
    "brow_lower",                           # corrugator: brows down and together
    "lid_close_left", "lid_close_right",    # orbicularis oculi: 1 = eye fully closed
    "lid_raise",                            # levator palpebrae: eyes wide
    "lip_corner_depress",                   # depressor anguli oris
    "lip_stretch",                          # risorius / platysma
    "lip_press",                            # orbicularis oris: lips thin and pressed
    "lip_funnel",                           # lips pushed forward, mouth narrower
    "nose_wrinkle",                         # levator labii superioris / nasalis
)

EXPRESSION_CONTROLS: dict[str, dict[str, float]] = {
    "neutral": {},
    "smile": {"smile_left": 1.0, "smile_right": 1.0, "lid_close_left": 0.18, "lid_close_right": 0.18,
              "jaw_drop": 0.12},
    "surprise": {"brow_raise_left": 1.0, "brow_raise_right": 1.0, "lid_raise": 0.9, "jaw_drop": 1.0,
                 "lip_funnel": 0.2},
    "anger": {"brow_lower": 1.0, "lid_close_left": 0.35, "lid_close_right": 0.35, "lip_press": 1.0,
              "nose_wrinkle": 0.25, "lid_raise": 0.2},
    "disgust": {"nose_wrinkle": 1.0, "brow_lower": 0.55, "lid_close_left": 0.6, "lid_close_right": 0.6,
                "lip_corner_depress": 0.45, "jaw_drop": 0.08},
    "fear": {"brow_raise_left": 0.55, "brow_raise_right": 0.55, "brow_inner_raise": 0.8, "brow_lower": 0.35,
             "lid_raise": 1.0, "lip_stretch": 1.0, "jaw_drop": 0.35},
    "sadness": {"brow_inner_raise": 1.0, "brow_lower": 0.25, "lip_corner_depress": 1.0,
                "lid_close_left": 0.25, "lid_close_right": 0.25, "lip_press": 0.25},
    "asym_smile": {"smile_left": 1.0, "brow_raise_right": 0.9, "lid_close_left": 0.15},
}
