"""Per-vertex albedo of the synthetic face: skin tone, lips, brows, eyes, inner mouth, skin noise."""

from __future__ import annotations

import numpy as np

from . import layout as L
from .identity import IdentityParams

_LIGHT = np.array([0.94, 0.78, 0.68])
_DARK = np.array([0.42, 0.28, 0.20])


def _value_noise(rng, XV, cell):
    """Smooth lattice noise in [-1, 1] at parameter points (bicubic-smoothed bilinear)."""
    lo = np.array([-L.X_MAX - cell, L.V_MIN - cell])
    nx = int(np.ceil((2 * L.X_MAX + 2 * cell) / cell)) + 2
    ny = int(np.ceil((L.V_MAX - L.V_MIN + 2 * cell) / cell)) + 2
    lat = rng.uniform(-1, 1, (ny, nx))
    u = (XV - lo) / cell
    i, j = np.floor(u[:, 0]).astype(int), np.floor(u[:, 1]).astype(int)
    fx, fy = u[:, 0] - i, u[:, 1] - j
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    i, j = np.clip(i, 0, nx - 2), np.clip(j, 0, ny - 2)
    return ((lat[j, i] * (1 - fx) + lat[j, i + 1] * fx) * (1 - fy)
            + (lat[j + 1, i] * (1 - fx) + lat[j + 1, i + 1] * fx) * fy)


def _smooth(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0, 1)
    return t * t * (3 - 2 * t)


def _mix(c, target, w):
    w = np.clip(w, 0, 1)[:, None]
    return c * (1 - w) + np.asarray(target) * w


def colors(ident: IdentityParams) -> np.ndarray:
    """``(n, 3)`` float64 albedo in [0, 1] for every vertex of the layout (same for all expressions)."""
    lay = L.layout()
    X, V = lay.XV[:, 0], lay.XV[:, 1]
    ax = np.abs(X)
    rng = np.random.default_rng([int(ident.texture_seed), 7])
    n = lay.n
    tone = ident.skin_tone
    skin = _LIGHT * (1 - tone) + _DARK * tone
    u = ident.skin_redness     # undertone: + pink, - olive/yellow
    skin = skin * (1 + 0.02 * max(u, 0.0) * np.array([1.0, -0.5, -0.3])
                   + 0.02 * max(-u, 0.0) * np.array([0.2, 0.1, -1.2]))
    c = np.tile(skin, (n, 1))
    # blotches, redness on cheeks and nose, pores
    blot = 0.6 * _value_noise(rng, lay.XV, 18.0) + 0.4 * _value_noise(rng, lay.XV, 7.0)
    c *= (1 + 0.05 * blot)[:, None]
    red = 0.5 * sum(np.exp(-0.5 * (((X - s * 40) / 14) ** 2 + ((V - 10) / 12) ** 2)) for s in (-1, 1))
    red += 0.35 * np.exp(-0.5 * ((X / 8) ** 2 + ((V - 10) / 8) ** 2))
    c = _mix(c, c * np.array([1.05, 0.86, 0.84]), red * (0.6 + 0.15 * ident.skin_redness))
    fine = _value_noise(rng, lay.XV, 2.2)
    c *= (1 + 0.05 * fine + 0.035 * rng.standard_normal(n))[:, None]
    # freckles: sparse darker spots, denser on nose and cheeks
    fdens = ident.freckles * (0.3 + np.exp(-0.5 * ((X / 45) ** 2 + ((V - 20) / 22) ** 2)))
    spots = rng.uniform(0, 1, n) < 0.12 * fdens
    c[spots] *= np.array([0.88, 0.82, 0.79])
    # brows
    hair = np.array([0.42, 0.30, 0.20]) * (1 - 0.8 * ident.hair_darkness) + 0.02
    d = np.abs(V - L.brow_curve(X))
    s = np.clip((ax - L.BROW_IN) / (L.BROW_OUT - L.BROW_IN), 0, 1)
    thick = 3.6 * (1 - 0.45 * s) + 0.5
    bw = 1 - np.clip((d - thick + 2.0) / 2.6, 0, 1)
    bw *= np.clip((ax - L.BROW_IN + 2.5) / 3.5, 0, 1) * np.clip((L.BROW_OUT + 2.0 - ax) / 5.0, 0, 1)
    bw *= 0.75 + 0.25 * rng.uniform(0, 1, n)
    c = _mix(c, hair, 0.9 * bw)
    # hair above the hairline and at the temples/sideburns
    hl = 101.0 - 7.0 * np.clip((ax - 20) / 45, 0, 1) ** 2 - 72.0 * _smooth(96.0, 126.0, ax)
    hl += 2.5 * _value_noise(rng, lay.XV, 6.0)
    hw = np.clip((V - hl) / 3.5, 0, 1)
    c = _mix(c, hair * (0.9 + 0.2 * rng.uniform(0, 1, (n, 1))), hw)
    # lips (vermilion) with a soft border, and the lid margins/lash line
    m = lay.struct == L.STRUCT_MOUTH
    rv = V - L.MOUTH_V
    rr = np.where(rv >= 0, rv / L.upper_lip_height(X), -rv / L.lower_lip_height(X))
    lipw = m * np.clip((1.08 - rr) / 0.16, 0, 1)
    lip = skin * np.array([0.86, 0.56, 0.56]) * (1 + 0.06 * ident.lip_redness * np.array([1.0, -0.5, -0.3]))
    c = _mix(c, lip * (1 + 0.04 * fine[:, None]), lipw)
    for st in (L.STRUCT_LEFT_EYE, L.STRUCT_RIGHT_EYE):
        e = lay.struct == st
        lash = e & (lay.ring <= 1) & (lay.side >= 0) & (lay.t > -0.9)
        c[lash] = _mix(c[lash], hair * 0.45, np.where(lay.ring[lash] == 0, 0.95, 0.55))
        lower = e & (lay.ring == 0) & (lay.side < 0)
        c[lower] = _mix(c[lower], skin * np.array([0.8, 0.55, 0.55]), np.full(lower.sum(), 0.5))
        crease = e & (lay.side > 0) & (lay.ring == 3)
        c[crease] *= 0.88
    # nostrils
    for sgn in (-1, 1):
        nos = np.exp(-0.5 * (((X - sgn * 6.0) / 2.6) ** 2 + ((V - 2.6) / 1.6) ** 2))
        c = _mix(c, np.array([0.16, 0.08, 0.07]), 0.9 * nos * (lay.kind == L.KIND_SKIN))
    # eyes: sclera, iris, limbus, pupil
    eb = lay.kind == L.KIND_EYEBALL
    ex = X[eb] - np.sign(X[eb]) * L.EYE_X
    r = np.hypot(ex, V[eb] - L.PUPIL_V)
    hue = ident.iris_hue
    iris = (np.array([0.30, 0.45, 0.62]) * (1 - hue) ** 2 + np.array([0.42, 0.46, 0.26]) * 2 * hue * (1 - hue)
            + np.array([0.33, 0.20, 0.10]) * hue ** 2)
    ang = np.arctan2(V[eb] - L.PUPIL_V, ex)
    streak = 1 + 0.18 * np.sin(ang * 23.0 + rng.uniform(0, 6)) * np.sin(ang * 7.0)
    sclera = np.array([0.93, 0.91, 0.87]) * (1 - 0.08 * np.clip((r - 9.0) / 8, 0, 1))[:, None]
    ce = np.where((r < 5.9)[:, None], iris * streak[:, None], sclera)
    ce = np.where(((r >= 5.2) & (r < 6.2))[:, None], iris * 0.55, ce)
    ce = np.where((r < 2.55)[:, None], np.array([0.03, 0.03, 0.03]), ce)
    hl = np.hypot(ex - 1.3, V[eb] - L.PUPIL_V - 1.6) < 0.95
    ce[hl] = 0.97
    c[eb] = ce
    # inner mouth: dark, with an upper and a lower band of teeth and a tongue
    cav = lay.kind == L.KIND_CAVITY
    cv, cx = V[cav] - L.MOUTH_V, X[cav]
    inner = np.tile([0.22, 0.05, 0.05], (cav.sum(), 1))
    inner = np.where(((cv < -9) & (np.abs(cx) < 20))[:, None], np.array([0.52, 0.22, 0.22]), inner)
    teeth = (((cv > 1.8) & (cv < 9.0)) | ((cv < -2.8) & (cv > -8.5))) & (np.abs(cx) < 20)
    tw = np.where(teeth, 1 - 0.45 * (np.abs(cx) / 20) ** 2, 0.0)
    inner = _mix(inner, np.array([0.80, 0.77, 0.70]), tw)
    c[cav] = inner
    return np.clip(c, 0.0, 1.0)
