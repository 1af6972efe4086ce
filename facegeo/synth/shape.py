"""Geometry of the synthetic face: identity warp, muscle-control slides, height fields, head surface.

Pipeline for every vertex of :func:`facegeo.synth.layout.layout`:

1. identity warp of the canonical parameter position (eye spacing and size, mouth width, face
   lengths) -> ``q``;
2. expression slides ``q -> q2`` (skin moving over the skull: lids, brows, lip corners, cheeks);
3. a height ``h`` over the head surface at ``q2`` (nose, brow ridge, sockets, cheekbones, lids over
   the eye surface, lips, chin) plus expression bulges and wrinkles;
4. the head surface: ``(X, V)`` -> angle around an elliptic cross-section whose width, depth
   and front profile follow ``V``; rows below the chin curl under the jaw; ``h`` is added along
   the cross-section normal;
5. the jaw rotates the lower face about the temporo-mandibular axis (lower lip, chin, cavity).
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache

import numpy as np
from scipy.interpolate import PchipInterpolator

from . import layout as L
from .controls import CONTROLS, EXPRESSION_CONTROLS
from .identity import IdentityParams

THETA_MAX = 1.85  # radians around the head at |X| = X_MAX

# canonical front profile, half width and half depth of the head cross-section against V
_Z_KNOTS = ((-62, 67), (-48, 70.5), (-30, 73.5), (-10, 76), (10, 77), (30, 77), (45, 77.5),
            (58, 80), (70, 80), (90, 75), (112, 63))
_A_KNOTS = ((-105, 42), (-85, 48), (-68, 53), (-50, 57), (-30, 61), (-10, 64.5), (10, 67.5),
            (25, 69), (40, 70), (60, 69.5), (90, 66), (112, 59))
_B_KNOTS = ((-105, 55), (-68, 70), (-40, 72), (0, 76), (40, 78), (60, 82), (90, 90), (112, 92))
_NOSE_KNOTS = ((-2, 0.0), (0.5, 2.0), (3, 9.0), (6, 18.0), (9, 22.5), (12, 22.0), (18, 18.0),
               (28, 12.0), (38, 7.5), (46, 4.5), (52, 3.0), (60, 0.0))


@lru_cache(maxsize=None)
def _pchip(knots):
    k = np.asarray(knots, float)
    return PchipInterpolator(k[:, 0], k[:, 1], extrapolate=True)


def _ss(e0, e1, x):
    """Smoothstep from 0 at ``e0`` to 1 at ``e1`` (either order)."""
    t = np.clip((np.asarray(x, float) - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _sat(d, dmax):
    """Soft cap of an amplitude: about ``d`` for small values, never above ``dmax``."""
    return d / (1.0 + (d / dmax) ** 4) ** 0.25


def _g(dx, dy, sx, sy):
    return np.exp(-0.5 * ((dx / sx) ** 2 + (dy / sy) ** 2))


# --- identity warp ----------------------------------------------------------------------------
def _vscale(ident: IdentityParams, V):
    """Canonical V -> identity V (monotone, 1D)."""
    V = np.asarray(V, float)
    su, sl, sf = ident.upper_face_length, ident.lower_face_length, ident.forehead_height
    out = np.where(V >= 0, V * su, V * sl)
    top = 60.0 * su
    return np.where(V > 60, top + (V - 60) * su * sf, out)


def _vscale_inv(ident: IdentityParams, V):
    su, sl, sf = ident.upper_face_length, ident.lower_face_length, ident.forehead_height
    V = np.asarray(V, float)
    top = 60.0 * su
    return np.where(V > top, 60 + (V - top) / (su * sf), np.where(V >= 0, V / su, V / sl))


def warp(ident: IdentityParams, XV) -> np.ndarray:
    """Identity warp of canonical parameter points ``(k, 2)`` mm -> ``(k, 2)`` mm."""
    XV = np.asarray(XV, float)
    X, V = XV[:, 0].copy(), XV[:, 1].copy()
    # eye size about each pupil, then eye spacing (a smooth sideways shift of the eye band)
    for s in (-1.0, 1.0):
        dx, dy = X - s * L.EYE_X, V - L.EYE_V
        w = _g(dx, dy, 16.0, 12.0)
        X += (ident.eye_size - 1) * dx * w
        V += (ident.eye_size - 1) * dy * w
    X += ident.eye_spacing * np.tanh(X / 7.0) * np.exp(-0.5 * ((V - L.EYE_V) / 18.0) ** 2)
    # mouth width about the mouth centre
    dm = (ident.mouth_width - 1) * X * np.exp(-0.5 * (X / 38.0) ** 2) * np.exp(-0.5 * ((V - L.MOUTH_V) / 13.0) ** 2)
    X += dm
    return np.stack([X, _vscale(ident, V)], axis=1)


class _Anchors:
    """Feature anchors of one identity, in its parameter space."""

    def __init__(self, ident: IdentityParams):
        pts = np.array([[-L.EYE_X, L.EYE_V], [L.EYE_X, L.EYE_V],
                        [-L.MOUTH_HALF_W, L.MOUTH_V], [L.MOUTH_HALF_W, L.MOUTH_V], [0.0, L.MOUTH_V],
                        [-L.EYE_X, L.PUPIL_V], [L.EYE_X, L.PUPIL_V]])
        w = warp(ident, pts)
        self.pupil = {-1: w[5], 1: w[6]}
        self.eye = {-1: w[0], 1: w[1]}
        self.corner = {-1: w[2], 1: w[3]}
        self.mouth = w[4]
        self.mouth_half_w = 0.5 * (w[3, 0] - w[2, 0])
        self.eye_scale = ident.eye_size
        self.V = lambda v: float(_vscale(ident, v))


# --- control weights with identity style ------------------------------------------------------
def _side_factor(ident, X):
    return 1.0 + ident.style_asymmetry * np.tanh(X / 10.0)


def jaw_weight(lay: L.Layout, q: np.ndarray, A: _Anchors) -> np.ndarray:
    """How much of the jaw rotation each vertex follows, in [0, 1]."""
    X, V = q[:, 0], q[:, 1]
    vm = A.mouth[1]
    ax = np.abs(X)
    lat = _ss(A.mouth_half_w, A.mouth_half_w + 70.0, ax)
    vline = vm + (A.V(14.0) - vm) * lat
    sig = 5.0 + 9.0 * lat
    wg = 0.5 * (1 + np.tanh((vline - V) / sig))
    w = wg.copy()
    m = (lay.struct == L.STRUCT_MOUTH)
    wr = 0.5 - 0.5 * lay.side[m] * (1 - np.abs(lay.t[m]) ** 1.5)
    lam = lay.lam[m]
    w[m] = (1 - lam) * wr + lam * wg[m]
    w[lay.kind == L.KIND_EYEBALL] = 0.0
    c = lay.kind == L.KIND_CAVITY
    w[c] = 0.5 * (1 + np.tanh((vm - V[c]) / 2.5))
    return w


def _slides(lay, q, A, ident, c, wjaw0):
    """Expression slides in parameter space: ``(n, 2)`` mm."""
    X, V = q[:, 0], q[:, 1]
    d = np.zeros_like(q)
    ext = ident.style_extent
    skin = lay.kind == L.KIND_SKIN
    upper = 1.0 - wjaw0
    for s in (-1, 1):
        sf = 1.0 + s * ident.style_asymmetry
        key = "left" if s > 0 else "right"
        # zygomatic major: corner up and out, cheek up
        sm = c[f"smile_{key}"] * ident.style_smile * sf
        if sm:
            C = A.corner[s]
            sig = 12.5 * ext * (A.mouth_half_w / L.MOUTH_HALF_W)
            g = _g(X - C[0], V - C[1], sig, sig)
            amp = _sat(sm * 11.5, 1.15 * sig)
            d[:, 0] += amp * 0.55 * s * g
            d[:, 1] += amp * 0.83 * g
            d[:, 1] += _sat(sm * 3.5, 8.0) * _g(X - s * 42, V - A.V(8), 16 * ext, 14 * ext)
        # lip corner depressor, lip stretcher
        dep = c["lip_corner_depress"] * ident.style_lips * sf
        st = c["lip_stretch"] * ident.style_lips * sf
        if dep or st:
            C = A.corner[s]
            g = _g(X - C[0], V - C[1], 11.0 * ext, 11.0 * ext)
            d[:, 0] += _sat(dep * 1.5 + st * 5.5, 9.0 * ext) * s * g
            d[:, 1] += -_sat(dep * 6.0 + st * 1.5, 9.0 * ext) * g
        # frontalis: brow raise
        br = c[f"brow_raise_{key}"] * ident.style_brow * sf
        bi = c["brow_inner_raise"] * ident.style_brow * sf
        if br or bi:
            gv = _ss(A.V(43.0), A.V(56.0), V) * np.exp(-0.5 * (np.maximum(0, V - A.V(58.0)) / 24.0) ** 2)
            gx = np.exp(-0.5 * ((X - s * 30.0) / (22.0 * ext)) ** 2) * _ss(-14.0, 6.0, s * X)
            gi = np.exp(-0.5 * ((X - s * 14.0) / (10.0 * ext)) ** 2) * _ss(-8.0, 4.0, s * X)
            d[:, 1] += (_sat(br * 5.5, 8.0) * gx + _sat(bi * 4.5, 6.5) * gi) * gv
        # lids
        lc = min(c[f"lid_close_{key}"], 1.0) ** (1.0 / ident.style_lids)   # 1 = closed for everyone
        lr = c["lid_raise"] * ident.style_lids * sf
        eye = lay.struct == (L.STRUCT_LEFT_EYE if s > 0 else L.STRUCT_RIGHT_EYE)
        if lc or lr or sm:
            # upper and lower rims meet on the lens axis (through both corners): never cross
            t, lam, side = lay.t[eye], lay.lam[eye], lay.side[eye]
            env = (1 - t * t) ** 0.8 * A.eye_scale
            up, lo = side > 0, side < 0
            # (closed, each rim stops GAP mm short of the axis, so no triangle collapses)
            f_up = min(lc, 1.0)
            f_lo = min(1.0, min(lc, 1.0) + 0.15 * min(sm, 1.0))
            gap = 0.12
            dv = np.zeros(len(t))
            dv[up] += -f_up * np.maximum(L.EYE_UP * env[up] - gap, 0) * (1 - lam[up]) ** 1.3
            dv[up] += (1 - f_up) * min(lr, 1.3) * 2.2 * (1 - t[up] ** 2) * (1 - lam[up]) ** 1.5
            dv[lo] += f_lo * np.maximum(L.EYE_LO * env[lo] - gap, 0) * (1 - lam[lo]) ** 1.3
            d[eye, 1] += dv
    # corrugator: brows down and together
    bl = c["brow_lower"] * ident.style_brow
    if bl:
        for s in (-1, 1):
            g = _g(X - s * 20.0, V - A.V(55.0), 13.0 * ext, 8.0 * ext) * _side_factor(ident, X)
            d[:, 0] += -s * _sat(bl * 2.5, 3.5) * g
            d[:, 1] += -_sat(bl * 5.5, 7.0) * g
    # levator labii / nasalis: upper lip up, nose sides up
    nw = c["nose_wrinkle"] * ident.style_nose
    if nw:
        g = _g(X - A.mouth[0], V - (A.mouth[1] + 5.0), 13.0 * ext, 8.0) * upper ** 2
        d[:, 1] += nw * 4.0 * g * _side_factor(ident, X)
        for s in (-1, 1):
            d[:, 1] += nw * 2.2 * _g(X - s * 13.0, V - A.V(22.0), 8.0, 8.0)
            d[:, 0] += nw * 1.2 * s * _g(X - s * 14.0, V - A.V(5.0), 6.0, 5.0)
    # lip press (lips thin towards the slit) and funnel (mouth narrows)
    m = (lay.struct == L.STRUCT_MOUTH)
    lp = c["lip_press"] * ident.style_lips
    if lp:
        rv = q[m, 1] - A.mouth[1]
        d[m, 1] += -0.4 * lp * rv * (1 - lay.lam[m] ** 2)
    fu = c["lip_funnel"] * ident.style_lips
    if fu:
        g = _g(X - A.mouth[0], V - A.mouth[1], 30.0 * ext, 14.0 * ext)
        d[:, 0] += -0.28 * fu * (X - A.mouth[0]) * g
    d[~skin & (lay.kind == L.KIND_EYEBALL)] = 0.0
    return d


# --- heights ------------------------------------------------------------------------------------
def _ball(ident, A, X, V):
    """Eye-surface height and normalised elliptic radius for the nearer eye."""
    h = np.full(len(X), -1e9)
    rho = np.full(len(X), 1e9)
    a, b, cz = L.BALL_A * A.eye_scale, L.BALL_B * A.eye_scale, 11.0
    e0 = -3.0 - ident.eye_depth
    for s in (-1, 1):
        E = A.pupil[s]
        r = np.sqrt(((X - E[0]) / a) ** 2 + ((V - E[1]) / b) ** 2)
        hb = e0 - cz + cz * np.sqrt(np.clip(1 - r * r, 0, None))
        closer = r < rho
        rho = np.where(closer, r, rho)
        h = np.where(closer, hb, h)
    return h, rho


def _soft_height(ident, A, X, V, Vc):
    """Soft-tissue height (nose, muzzle, chin, cheeks) at the identity position ``(X, V)`` of a vertex.

    Evaluated before the expression slides, so it travels with the skin."""
    h = np.zeros(len(X))
    # nose: a ridge with a rounded tip and alar wings
    nl = ident.nose_length
    vn = Vc / nl if nl else Vc
    ridge = _pchip(_NOSE_KNOTS)(np.clip(vn, -2, 60)) * (vn > -2) * (vn < 60)
    bridge = 1.0 + (ident.nose_bridge - 1.0) * _ss(10, 30, vn)
    ridge = ridge * bridge * ident.nose_height
    width = (6.0 + 3.0 * np.exp(-0.5 * ((vn - 9) / 6.0) ** 2) - 1.2 * _ss(20, 45, vn)) * (0.85 + 0.15 * ident.nose_width)
    h += ridge * np.exp(-0.5 * (X / width) ** 2) ** 1.0
    nwid = ident.nose_width
    for s in (-1, 1):
        h += 7.0 * ident.nose_height ** 0.5 * _g(X - s * 13.0 * nwid, vn - 5.0, 5.5 * nwid, 4.5)
    h += 3.0 * ident.nose_height * _g(X, vn - 9.5, 5.0, 4.0)
    # muzzle (teeth arch), chin, labiomental fold, philtrum, cheek fat
    vm = A.mouth[1]
    h += 8.0 * np.exp(-0.5 * (X / (31.0 * A.mouth_half_w / L.MOUTH_HALF_W)) ** 2) * _ss(-62, -40, Vc) * (1 - _ss(-14, 4, Vc))
    h += 2.0 * _g(X, V - vm - 8, 16.0, 9.0)
    cw = ident.chin_width
    h += 6.0 * ident.chin_height * _g(X, Vc + 53.0, 15.0 * cw, 7.5)
    h += -2.0 * _g(X, V - vm + 17.0, 13.0, 3.5)
    h += -0.8 * _g(X, Vc + 8.0, 2.5, 4.5) + 0.4 * sum(_g(X - s * 5.0, Vc + 8.0, 1.8, 4.5) for s in (-1, 1))
    for s in (-1, 1):
        h += 3.5 * ident.cheek_fullness * _g(X - s * 38.0, Vc + 4.0, 15.0, 13.0)
    return h


def _bone_height(ident, A, X, V, Vc):
    """Height of the features over bone (brow ridge, sockets, temples, cheekbones) at ``(X, V)``.

    Evaluated after the expression slides: skin slides over these."""
    h = np.zeros(len(X))
    br = ident.brow_ridge
    h += 3.5 * br * np.exp(-0.5 * ((Vc - 57.0) / 6.0) ** 2) * np.exp(-0.5 * (X / 34.0) ** 2)
    h += 1.5 * br * _g(X, Vc - 53.0, 9.0, 6.0)
    for s in (-1, 1):
        E = A.eye[s]
        h += -(6.0 + ident.eye_depth) * _g(X - E[0], V - E[1], 15.0, 11.0)
        h += -2.5 * _g(X - s * 60.0, Vc - 52.0, 10.0, 12.0)
        h += 4.5 * ident.cheekbones * _g(X - s * 47.0, Vc - 24.0, 13.0, 9.0)
    return h


def _lip_height(lay, ident, c):
    """Heights attached to the mouth-ring vertices (vermilion bulge and rolled-in rims)."""
    m = lay.struct == L.STRUCT_MOUTH
    X, V = lay.XV[m, 0], lay.XV[m, 1]
    rv = V - L.MOUTH_V
    up = rv >= 0
    r = np.where(up, rv / (L.upper_lip_height(X) + 1.5), -rv / (L.lower_lip_height(X) + 1.5))
    amp = np.where(up, 2.8 * ident.upper_lip, 3.6 * ident.lower_lip)
    lat = (1 - np.clip(np.abs(X) / (L.MOUTH_HALF_W + 2), 0, 1) ** 2) ** 0.35
    bulge = amp * np.clip(1 - ((r - 0.45) / 0.9) ** 2, 0, None) ** 1.5 * lat * (0.3 + 0.7 * _ss(0.0, 0.35, r))
    offset = lay.lam[m] * L.MOUTH_OFFSETS[-1]
    roll = 3.6 * np.exp(-(offset / 1.0) ** 2) * (0.4 + 0.6 * lat)
    press, funnel = c["lip_press"] * ident.style_lips, c["lip_funnel"] * ident.style_lips
    smile = 0.5 * (c["smile_left"] + c["smile_right"]) * ident.style_smile
    bulge = bulge * (1 - 0.45 * min(press, 1.5)) * (1 + 0.3 * funnel) * (1 - 0.15 * min(smile, 1.5))
    roll = roll * (1 + 0.5 * press) * (1 - 0.6 * min(funnel, 1.0))
    out = np.zeros(lay.n)
    out[m] = bulge - roll
    return out


def _expr_heights(lay, q0, q, A, ident, c):
    """Expression bulges and wrinkles (mm) at slid positions ``q`` (wrinkles attach to ``q0``)."""
    X, V = q[:, 0], q[:, 1]
    X0, V0 = q0[:, 0], q0[:, 1]
    h = np.zeros(len(X))
    ext = ident.style_extent
    for s in (-1, 1):
        key = "left" if s > 0 else "right"
        sm = c[f"smile_{key}"] * ident.style_smile * (1 + s * ident.style_asymmetry)
        if sm:
            C = A.corner[s]
            h += sm * 4.0 * ident.cheek_fullness ** 0.5 * _g(X - s * 40.0, V - A.V(2.0), 13.0 * ext, 12.0 * ext)
            # nasolabial fold: a groove on the segment from the ala to beyond the corner
            p0 = np.array([s * 17.0, A.V(5.0)])
            p1 = np.array([C[0] + s * 9.0, C[1] - 8.0])
            seg = p1 - p0
            tt = np.clip(((X - p0[0]) * seg[0] + (V - p0[1]) * seg[1]) / (seg @ seg), 0, 1)
            dist = np.hypot(X - (p0[0] + tt * seg[0]), V - (p0[1] + tt * seg[1]))
            h += -sm * 2.8 * np.exp(-0.5 * (dist / 2.5) ** 2) * np.sin(np.pi * tt) ** 0.5
        br = c[f"brow_raise_{key}"] * ident.style_brow
        if br:
            win = _ss(A.V(64.0), A.V(70.0), V0) * (1 - _ss(A.V(92.0), A.V(100.0), V0))
            h += -br * 0.75 * (0.5 + 0.5 * np.cos(2 * np.pi * (V0 - A.V(70.0)) / 8.5)) * win * \
                np.exp(-0.5 * ((X0 - s * 24.0) / 24.0) ** 2)
    bl = c["brow_lower"] * ident.style_brow
    if bl:
        h += -bl * 0.9 * (0.5 + 0.5 * np.cos(2 * np.pi * X0 / 7.0)) * _g(X0, V0 - A.V(53.0), 7.0, 5.5)
        h += bl * 1.2 * sum(_g(X - s * 18, V - A.V(55.0), 10.0, 6.0) for s in (-1, 1))
    nw = c["nose_wrinkle"] * ident.style_nose
    if nw:
        h += -nw * 0.8 * (0.5 + 0.5 * np.cos(2 * np.pi * (V0 - A.V(38.0)) / 4.5)) * _g(X0, V0 - A.V(38.0), 9.0, 5.0)
        h += nw * 1.5 * sum(_g(X - s * 30, V - A.V(27.0), 10.0, 6.0) for s in (-1, 1))
    dep = c["lip_corner_depress"] * ident.style_lips
    if dep:
        h += dep * 1.8 * _g(X, V - A.V(-52.0), 12.0, 8.0)
    fu = c["lip_funnel"] * ident.style_lips
    if fu:
        h += fu * 4.0 * _g(X - A.mouth[0], V - A.mouth[1], 18.0 * ext, 10.0 * ext)
    return h


# --- the head surface ----------------------------------------------------------------------------
def _surface(ident, X, V, Vc, h):
    a = _pchip(_A_KNOTS)(Vc) * ident.face_width
    a = a * (1 + (ident.jaw_width - 1) * _ss(0.0, -55.0, Vc))
    b = _pchip(_B_KNOTS)(Vc) * ident.face_depth
    k = np.clip(L.X_MAX / (a * THETA_MAX), 0.8, 1.45)
    xi = X / L.X_MAX
    theta = THETA_MAX * (k * xi + (1 - k) * xi ** 3)
    vchin = float(_vscale(ident, L.V_CHIN))
    zf = _pchip(_Z_KNOTS)(np.maximum(Vc, L.V_CHIN))
    zf = zf - (ident.forehead_slope - 1.0) * 10.0 * _ss(60, 112, Vc) ** 1.5
    # under the chin the profile curls backwards (arc of radius rho, then straight)
    rho, gend = 9.0, np.deg2rad(84.0)
    s = np.maximum(vchin - V, 0.0)
    g = np.minimum(s / rho, gend)
    rest = np.maximum(s - rho * gend, 0.0)
    y = np.where(V >= vchin, V, vchin - rho * np.sin(g) - rest * np.cos(gend))
    zf = zf - np.where(V >= vchin, 0.0, rho * (1 - np.cos(g)) + rest * np.sin(gend))
    lift = 29.0 * ident.lower_face_length * _ss(-5.0, -60.0, Vc) * (1 - np.cos(theta)) ** 1.2
    st, ct = np.sin(theta), np.cos(theta)
    x = a * st
    z = zf - b * (1 - ct)
    n = np.stack([st / a, np.zeros_like(st), ct / b], axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    P = np.stack([x, y + lift, z], axis=1) + h[:, None] * n
    return P


def normalise_controls(expression) -> dict:
    from ..errors import InputError, UnknownNameError

    if isinstance(expression, str):
        if expression not in EXPRESSION_CONTROLS:
            raise UnknownNameError(f"unknown expression {expression!r}; known: {', '.join(EXPRESSION_CONTROLS)}")
        weights = EXPRESSION_CONTROLS[expression]
    elif isinstance(expression, Mapping):
        weights = expression
    else:
        raise InputError(f"expression: expected a name or a mapping of control weights, got {type(expression).__name__}")
    c = dict.fromkeys(CONTROLS, 0.0)
    for k, v in weights.items():
        if k not in c:
            raise UnknownNameError(f"unknown control {k!r}; known: {', '.join(CONTROLS)}")
        v = float(v)
        if not np.isfinite(v) or v < 0 or v > 1.5:
            raise InputError(f"control {k!r}: weight must lie in [0, 1.5], got {v}")
        c[k] = v
    return c


def vertices(ident: IdentityParams, controls: dict) -> np.ndarray:
    """``(n, 3)`` float64 model-space vertices (mm) of ``ident`` under normalised ``controls``."""
    lay = L.layout()
    A = _Anchors(ident)
    q0 = warp(ident, lay.XV)
    wj0 = jaw_weight(lay, q0, A)
    q = q0 + _slides(lay, q0, A, ident, controls, wj0)
    Vc0 = _vscale_inv(ident, q0[:, 1])
    hs = _soft_height(ident, A, q0[:, 0], q0[:, 1], Vc0)
    X, V = q[:, 0], q[:, 1]
    Vc = _vscale_inv(ident, V)
    hf = _bone_height(ident, A, X, V, Vc) + hs
    ball, rho = _ball(ident, A, X, V)
    wl = 1.0 - _ss(0.92, 1.3, rho)
    h = hf + wl * np.maximum(0.0, ball + 1.3 - hf)
    h += _lip_height(lay, ident, controls) + _expr_heights(lay, q0, q, A, ident, controls)
    # upper-lid crease and a slightly thicker lid margin (attached to the eye rings)
    eye = (lay.struct == L.STRUCT_LEFT_EYE) | (lay.struct == L.STRUCT_RIGHT_EYE)
    off = lay.lam[eye] * L.EYE_OFFSETS[-1]
    env = (1 - lay.t[eye] ** 2) ** 0.5
    h[eye] += (-0.8 * np.exp(-((off - 4.4) / 1.2) ** 2) * (lay.side[eye] > 0) + 0.35 * np.exp(-(off / 0.8) ** 2)) * env
    eb = lay.kind == L.KIND_EYEBALL
    h[eb] = ball[eb]
    cav = lay.kind == L.KIND_CAVITY
    h[cav] = hf[cav] - 12.0
    P = _surface(ident, X, V, Vc, h)
    # jaw rotation about the temporo-mandibular axis
    smile_open = ident.style_smile_open * 0.5 * (controls["smile_left"] + controls["smile_right"])
    jaw = controls["jaw_drop"] * ident.style_jaw + max(0.0, 0.22 * smile_open)
    if jaw:
        wj = wj0   # attached to the tissue (computed before the slides)
        ang = np.deg2rad(_sat(12.0 * jaw, 20.0)) * wj
        py, pz = float(_vscale(ident, -8.0)), 10.0   # instantaneous centre of the opening jaw
        y, z = P[:, 1] - py, P[:, 2] - pz
        ca, sa = np.cos(ang), np.sin(ang)
        P[:, 1] = py + y * ca - z * sa
        P[:, 2] = pz + y * sa + z * ca + 3.0 * ident.style_jaw_protrude * min(jaw, 1.2) * wj
    return np.ascontiguousarray(P)
