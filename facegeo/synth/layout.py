"""The canonical layout of the synthetic face: one parameter-domain point per vertex, and the faces.

Every vertex has a fixed position ``(X, V)`` in millimetres in a frontal parameter domain
(``X`` ~ model x near the front of the face, ``V`` ~ model y; ``V = 0`` at the nose base) and a
kind (skin, eyeball, mouth cavity). Identities and expressions only move these points and lift
them onto a head-shaped surface (:mod:`facegeo.synth.shape`), so every mesh shares one topology.

The skin is a graded grid with three ring structures cut into it: two almond-shaped eye openings
whose innermost rings are the eyelid margins, and a lens-shaped mouth slit whose two rims (upper
and lower inner lip) are separate vertices that part when the jaw drops. The rings are
triangulated as strips; the grid and the outermost rings are joined by a Delaunay triangulation.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

# --- canonical anatomy (mm, parameter domain) ------------------------------------------------
X_MAX = 132.0                    # half-width of the domain (about 106 deg around the head)
V_MIN, V_MAX = -105.0, 112.0     # under the chin .. hairline
V_CHIN = -62.0                   # chin front; below it the surface curls under the jaw
EYE_X, EYE_V = 34.0, 40.0        # pupil centres (+-EYE_X)
EYE_HALF_W, EYE_UP, EYE_LO, EYE_TILT = 15.0, 6.0, 3.8, 1.2
PUPIL_V = EYE_V + 1.0            # pupil centre (the lens axis of the opening is at EYE_V)
EYE_OFFSETS = (0.0, 1.1, 2.4, 3.9, 5.6, 7.6)
EYE_N = 32                       # points per eye ring (even)
MOUTH_V, MOUTH_HALF_W = -23.0, 25.0
BROW_IN, BROW_OUT = 14.0, 56.0   # brow extent in |X|
MOUTH_GAP = 0.45                 # half-height of the canonical slit at its centre
MOUTH_OFFSETS = (0.0, 0.9, 2.0, 3.4, 5.1, 7.1, 9.4, 12.0)
MOUTH_N = 56
UPPER_LIP_H, LOWER_LIP_H = 8.5, 10.0   # vermilion heights at the centre (canonical)
BALL_A, BALL_B = 19.0, 13.0      # eye-surface ellipsoid half-axes in X and V
BALL_RADII = (0.0, 1.2, 2.5, 3.5, 4.6, 5.5, 6.2, 7.6, 9.4, 11.6, 14.1, 16.8)
BALL_N = 24
CAVITY_X, CAVITY_V = (-37.0, 37.0), (MOUTH_V - 30.0, MOUTH_V + 13.0)

KIND_SKIN, KIND_EYEBALL, KIND_CAVITY = 0, 1, 2
STRUCT_NONE, STRUCT_RIGHT_EYE, STRUCT_LEFT_EYE, STRUCT_MOUTH = 0, 1, 2, 3

REGION_NAMES = ("skin", "forehead", "brows", "left_eye", "right_eye", "nose", "mouth", "lips",
                "inner_mouth", "cheeks", "chin", "contour")
# region_mask(name) also selects these sub-regions
REGION_PARTS = {"mouth": ("lips", "inner_mouth")}


@dataclass(frozen=True)
class Layout:
    """Per-vertex canonical data (all arrays length ``n`` unless said otherwise).

    Attributes
    ----------
    XV : (n, 2) float64
        Canonical parameter-domain position, mm.
    kind : (n,) int64
        KIND_SKIN / KIND_EYEBALL / KIND_CAVITY.
    struct : (n,) int64
        Ring structure of a skin vertex (STRUCT_*), 0 for grid vertices.
    ring : (n,) int64
        Ring index inside its structure (0 = rim), -1 otherwise.
    lam : (n,) float64
        Ring offset normalised to [0, 1] (0 at the rim, 1 at the outermost ring), 1 otherwise.
    t : (n,) float64
        Position along a ring in [-1, 1] (eyes: +1 = outer corner; mouth: +1 = left corner, +x).
    side : (n,) int64
        +1 upper half of a ring, -1 lower half, 0 at a corner or elsewhere.
    faces : (m, 3) int64
    """

    XV: np.ndarray
    kind: np.ndarray
    struct: np.ndarray
    ring: np.ndarray
    lam: np.ndarray
    t: np.ndarray
    side: np.ndarray
    faces: np.ndarray

    @property
    def n(self) -> int:
        return len(self.XV)


def _ring_params(n: int):
    """Ring positions ``t`` and sides: upper half from t=-1 to +1, then lower half back."""
    half = n // 2
    j = np.arange(half + 1) / half
    tu = -(0.6 * np.cos(np.pi * j) + 0.4 * (1 - 2 * j))
    tl = tu[1:-1][::-1]
    t = np.concatenate([tu, tl])
    side = np.concatenate([np.ones(half + 1), -np.ones(half - 1)]).astype(np.int64)
    side[0] = side[half] = 0
    return t, side


def eye_ring(offset: float, t: np.ndarray, side: np.ndarray, sign: float) -> np.ndarray:
    """Canonical ring points of the eye at +-EYE_X (``sign`` = +1 left eye, -1 right eye)."""
    lamk = offset / EYE_OFFSETS[-1]
    p = 0.8 - 0.3 * min(lamk, 1.0)
    env = (1.0 - t * t) ** p
    up = (EYE_UP + offset) * env
    lo = (EYE_LO + offset) * env
    y = np.where(side > 0, up, np.where(side < 0, -lo, 0.0)) + EYE_TILT * np.sin(0.5 * np.pi * t)
    x = sign * (EYE_X + (EYE_HALF_W + offset) * t)
    return np.stack([x, EYE_V + y], axis=1)


def mouth_ring(offset: float, t: np.ndarray, side: np.ndarray) -> np.ndarray:
    """Canonical ring points of the mouth (``t`` = +1 at the left corner, +x)."""
    lamk = offset / MOUTH_OFFSETS[-1]
    p = 0.55 - 0.1 * min(lamk, 1.0)
    env = (1.0 - t * t) ** p
    up = (MOUTH_GAP + offset) * env
    lo = (MOUTH_GAP + 1.1 * offset) * env
    y = np.where(side > 0, up, np.where(side < 0, -lo, 0.0))
    x = (MOUTH_HALF_W + 0.8 * offset) * t
    return np.stack([x, MOUTH_V + y], axis=1)


def upper_lip_height(X) -> np.ndarray:
    """Canonical vermilion height of the upper lip above the slit, with a cupid's bow."""
    s = np.clip(np.abs(X) / MOUTH_HALF_W, 0, 1)
    return UPPER_LIP_H * (1 - s * s) ** 0.7 * (1 - 0.13 * np.exp(-(np.asarray(X) / 3.0) ** 2)) + 0.3


def lower_lip_height(X) -> np.ndarray:
    s = np.clip(np.abs(X) / MOUTH_HALF_W, 0, 1)
    return LOWER_LIP_H * (1 - s * s) ** 0.6 + 0.3


def _grid_axes():
    nx, kappa = 61, 0.55
    u = np.linspace(-1.0, 1.0, nx)
    xs = X_MAX * (u + kappa * u ** 3) / (1 + kappa)
    xs[nx // 2] = 0.0
    mid = np.arange(-78.1, 80.0 + 1e-9, 2.75)
    below, v, step = [], mid[0], 3.0
    while v - step > V_MIN + 1.0:
        v -= step
        below.append(v)
        step = min(step + 0.6, 6.0)
    below.append(V_MIN)
    above, v, step = [], mid[-1], 3.0
    while v + step < V_MAX - 1.0:
        v += step
        above.append(v)
        step = min(step + 0.6, 6.0)
    above.append(V_MAX)
    vs = np.concatenate([below[::-1], mid, above])
    return xs, vs


def _inside(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test, vectorised over points."""
    x, y = points[:, 0:1], points[:, 1:2]
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    cond = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (cond & (x < xc)).sum(axis=1) % 2 == 1


def _strip(first: int, n_per: int, n_rings: int) -> list:
    tris = []
    for k in range(n_rings - 1):
        a0, b0 = first + k * n_per, first + (k + 1) * n_per
        for i in range(n_per):
            j = (i + 1) % n_per
            tris.append((a0 + i, a0 + j, b0 + j))
            tris.append((a0 + i, b0 + j, b0 + i))
    return tris


def _orient(faces: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = xy[faces]
    area = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
            - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))
    faces = faces.copy()
    neg = area < 0
    faces[neg] = faces[neg][:, [0, 2, 1]]
    return faces


@lru_cache(maxsize=1)
def layout() -> Layout:
    """The canonical layout (computed once, deterministic)."""
    from scipy.spatial import Delaunay

    XV, kind, struct, ring, lam, tt, side = [], [], [], [], [], [], []

    def add(pts, k, s, r, l, t_, sd):
        n = len(pts)
        XV.append(np.asarray(pts, float))
        kind.append(np.full(n, k))
        struct.append(np.full(n, s))
        ring.append(np.full(n, r) if np.isscalar(r) else np.asarray(r))
        lam.append(np.full(n, l, float) if np.isscalar(l) else np.asarray(l, float))
        tt.append(np.zeros(n) if t_ is None else np.asarray(t_, float))
        side.append(np.zeros(n, np.int64) if sd is None else np.asarray(sd, np.int64))

    # ring structures
    rings = []  # (struct, offsets, points-per-ring, function)
    te, se = _ring_params(EYE_N)
    tm, sm = _ring_params(MOUTH_N)
    structs = [
        (STRUCT_RIGHT_EYE, EYE_OFFSETS, te, se, lambda o: eye_ring(o, te, se, -1.0)),
        (STRUCT_LEFT_EYE, EYE_OFFSETS, te, se, lambda o: eye_ring(o, te, se, 1.0)),
        (STRUCT_MOUTH, MOUTH_OFFSETS, tm, sm, lambda o: mouth_ring(o, tm, sm)),
    ]
    # grid, minus the points inside (a margin around) the outermost rings
    xs, vs = _grid_axes()
    gx, gv = np.meshgrid(xs, vs)
    grid = np.stack([gx.ravel(), gv.ravel()], axis=1)
    keep = np.ones(len(grid), bool)
    for s, offs, t_, sd, fn in structs:
        margin = 1.4 if s == STRUCT_MOUTH else 1.2
        keep &= ~_inside(grid, fn(offs[-1] + margin))
    grid = grid[keep]
    add(grid, KIND_SKIN, STRUCT_NONE, -1, 1.0, None, None)
    n_grid = len(grid)

    first = n_grid
    ring_tris, outer_ranges = [], []
    for s, offs, t_, sd, fn in structs:
        npr = len(t_)
        for k, o in enumerate(offs):
            add(fn(o), KIND_SKIN, s, k, o / offs[-1], t_, sd)
        ring_tris += _strip(first, npr, len(offs))
        last = first + (len(offs) - 1) * npr
        outer_ranges.append((last, last + npr))
        first += len(offs) * npr
    n_skin = first

    skin_xy = np.concatenate(XV)
    # Delaunay between grid and outermost rings
    outer_idx = np.concatenate([np.arange(n_grid)] + [np.arange(a, b) for a, b in outer_ranges])
    tri = Delaunay(skin_xy[outer_idx]).simplices
    tri = outer_idx[tri]
    drop = np.zeros(len(tri), bool)
    for a, b in outer_ranges:
        drop |= np.all((tri >= a) & (tri < b), axis=1)
    tri = tri[~drop]
    faces = [tri, np.asarray(ring_tris, np.int64)]

    # eye surfaces: elliptic polar grids centred on the pupils
    base = n_skin
    phi = 2 * np.pi * np.arange(BALL_N) / BALL_N
    for s, sign in ((STRUCT_RIGHT_EYE, -1.0), (STRUCT_LEFT_EYE, 1.0)):
        pts = [(sign * EYE_X, PUPIL_V)]
        for r in BALL_RADII[1:]:
            ry = r * (1 - (1 - BALL_B / BALL_A) * np.clip((r - 6.0) / 10.8, 0, 1) ** 1.5)
            pts += list(zip(sign * EYE_X + r * np.cos(phi), PUPIL_V + ry * np.sin(phi)))
        add(pts, KIND_EYEBALL, s, -1, 1.0, None, None)
        tris = [(base, base + 1 + i, base + 1 + (i + 1) % BALL_N) for i in range(BALL_N)]
        tris += _strip(base + 1, BALL_N, len(BALL_RADII) - 1)
        faces.append(np.asarray(tris, np.int64))
        base += len(pts)

    # mouth cavity: a graded grid behind the lips
    cx = np.linspace(*CAVITY_X, 19)
    w = np.linspace(-1, 1, 15)
    cv = MOUTH_V + np.where(w < 0, -w * (CAVITY_V[0] - MOUTH_V), w * (CAVITY_V[1] - MOUTH_V)) * np.abs(w) ** 0.3
    gx, gv = np.meshgrid(cx, cv)
    add(np.stack([gx.ravel(), gv.ravel()], axis=1), KIND_CAVITY, STRUCT_NONE, -1, 1.0, None, None)
    ncx, ncv = len(cx), len(cv)
    tris = []
    for j in range(ncv - 1):
        for i in range(ncx - 1):
            a = base + j * ncx + i
            tris += [(a, a + 1, a + ncx + 1), (a, a + ncx + 1, a + ncx)]
    faces.append(np.asarray(tris, np.int64))

    XVa = np.ascontiguousarray(np.concatenate(XV))
    F = np.concatenate(faces).astype(np.int64)
    F = _orient(F, XVa)
    return Layout(XVa, np.concatenate(kind).astype(np.int64), np.concatenate(struct).astype(np.int64),
                  np.concatenate(ring).astype(np.int64), np.concatenate(lam), np.concatenate(tt),
                  np.concatenate(side).astype(np.int64), np.ascontiguousarray(F))


# --- landmarks ----------------------------------------------------------------------------------
def brow_curve(X) -> np.ndarray:
    """Canonical V of the brow centre line at ``X`` (brows span BROW_IN <= |X| <= BROW_OUT)."""
    s = np.clip((np.abs(np.asarray(X, float)) - BROW_IN) / (BROW_OUT - BROW_IN), 0, 1)
    return 56.0 + 5.5 * np.sin(np.pi * s ** 1.5) - 1.0 * s


def _nearest(lay: Layout, target, mask) -> int:
    idx = np.flatnonzero(mask)
    d = np.sum((lay.XV[idx] - np.asarray(target, float)) ** 2, axis=1)
    return int(idx[np.argmin(d)])


def _ring_vertex(lay: Layout, struct: int, ring: int, t: float, side: int) -> int:
    m = (lay.struct == struct) & (lay.ring == ring) & (lay.kind == KIND_SKIN)
    if side:
        m &= lay.side == side
    idx = np.flatnonzero(m)
    return int(idx[np.argmin(np.abs(lay.t[idx] - t))])


CONTOUR_START = (48.0, 60.0)   # semi-axes of the inner ellipse where contour paths start
CONTOUR_CENTRE_V = 8.0


@lru_cache(maxsize=1)
def landmark_definition():
    """The :class:`facegeo.landmarks.LandmarkDefinition` of the layout."""
    from ..landmarks import LandmarkDefinition

    lay = layout()
    grid = (lay.kind == KIND_SKIN) & (lay.struct == STRUCT_NONE)
    inner = []
    # brows 17-21 (right, outer -> inner), 22-26 (left, inner -> outer)
    for s in (1.0, 0.75, 0.5, 0.25, 0.0):
        x = -(BROW_IN + (BROW_OUT - BROW_IN) * s)
        inner.append(_nearest(lay, (x, brow_curve(x)), grid))
    for s in (0.0, 0.25, 0.5, 0.75, 1.0):
        x = BROW_IN + (BROW_OUT - BROW_IN) * s
        inner.append(_nearest(lay, (x, brow_curve(x)), grid))
    # nose bridge 27-30 and base 31-35
    col = grid & (np.abs(lay.XV[:, 0]) < 1e-9)
    for v in (49.0, 38.0, 27.0, 10.0):
        inner.append(_nearest(lay, (0.0, v), col))
    for x, v in ((-9.5, 3.0), (-5.0, 1.5), (0.0, 0.8), (5.0, 1.5), (9.5, 3.0)):
        inner.append(_nearest(lay, (x, v), grid))
    # eyes: generic t (+1 = outer corner)
    R, Le = STRUCT_RIGHT_EYE, STRUCT_LEFT_EYE
    inner += [_ring_vertex(lay, R, 0, 1.0, 0), _ring_vertex(lay, R, 0, 1 / 3, 1), _ring_vertex(lay, R, 0, -1 / 3, 1),
              _ring_vertex(lay, R, 0, -1.0, 0), _ring_vertex(lay, R, 0, -1 / 3, -1), _ring_vertex(lay, R, 0, 1 / 3, -1)]
    inner += [_ring_vertex(lay, Le, 0, -1.0, 0), _ring_vertex(lay, Le, 0, -1 / 3, 1), _ring_vertex(lay, Le, 0, 1 / 3, 1),
              _ring_vertex(lay, Le, 0, 1.0, 0), _ring_vertex(lay, Le, 0, 1 / 3, -1), _ring_vertex(lay, Le, 0, -1 / 3, -1)]
    # outer lip 48-59, inner lip 60-67
    M = STRUCT_MOUTH
    mouth = (lay.struct == M) & (lay.ring > 0)
    m = MOUTH_HALF_W
    inner.append(_ring_vertex(lay, M, 1, -1.0, 0))
    for x in (-0.6 * m, -0.24 * m, 0.0, 0.24 * m, 0.6 * m):
        inner.append(_nearest(lay, (x, MOUTH_V + upper_lip_height(x)), mouth))
    inner.append(_ring_vertex(lay, M, 1, 1.0, 0))
    for x in (0.6 * m, 0.3 * m, 0.0, -0.3 * m, -0.6 * m):
        inner.append(_nearest(lay, (x, MOUTH_V - lower_lip_height(x)), mouth))
    inner += [_ring_vertex(lay, M, 0, -1.0, 0), _ring_vertex(lay, M, 0, -0.45, 1), _ring_vertex(lay, M, 0, 0.0, 1),
              _ring_vertex(lay, M, 0, 0.45, 1), _ring_vertex(lay, M, 0, 1.0, 0), _ring_vertex(lay, M, 0, 0.45, -1),
              _ring_vertex(lay, M, 0, 0.0, -1), _ring_vertex(lay, M, 0, -0.45, -1)]
    contour = tuple(contour_path(lay, j) for j in range(17))
    return LandmarkDefinition(np.asarray(inner, np.int64), contour)


def contour_path(lay: Layout, j: int) -> np.ndarray:
    """Grid vertices along jaw landmark ``j``'s path, from the front of the face outwards."""
    grid = np.flatnonzero((lay.kind == KIND_SKIN) & (lay.struct == STRUCT_NONE))
    ang = np.pi - 0.36 + (np.pi + 0.72) * j / 16.0
    sx, sv = CONTOUR_START
    start = np.array([sx * np.cos(ang), CONTOUR_CENTRE_V + sv * np.sin(ang)])
    if abs(np.cos(ang)) > 0.3:      # side points: across the cheek towards the ear
        direction = np.array([np.cos(ang), 0.25 * np.sin(ang)])
    else:                           # chin points: down and under the jaw
        direction = np.array([0.6 * np.cos(ang), np.sin(ang)])
    direction /= np.linalg.norm(direction)
    out = []
    for step in np.arange(0.0, 200.0, 1.0):
        p = start + step * direction
        if abs(p[0]) > X_MAX or p[1] < V_MIN:
            break
        d = np.sum((lay.XV[grid] - p) ** 2, axis=1)
        v = int(grid[np.argmin(d)])
        if not out or out[-1] != v:
            if v not in out:
                out.append(v)
    return np.asarray(out, np.int64)


# --- regions ----------------------------------------------------------------------------------
@lru_cache(maxsize=1)
def region_labels() -> np.ndarray:
    """``(n,)`` int64 index into :data:`REGION_NAMES` for every vertex (canonical layout)."""
    lay = layout()
    X, V = lay.XV[:, 0], lay.XV[:, 1]
    ax = np.abs(X)
    R = {name: i for i, name in enumerate(REGION_NAMES)}
    lab = np.full(lay.n, R["skin"], np.int64)
    skin = lay.kind == KIND_SKIN
    lab[skin & (V > 62) & (V < 108) & (ax < 62)] = R["forehead"]
    lab[skin & (ax > 20) & (ax < 78) & (V > -32) & (V < 34)] = R["cheeks"]
    lab[skin & (ax < 32) & (V < -36) & (V > V_CHIN - 10)] = R["chin"]
    nose_half = np.interp(V, [-2, 6, 20, 50], [13, 22, 12, 9])
    lab[skin & (V > -2) & (V < 50) & (ax < nose_half)] = R["nose"]
    for s, name in ((-1, "right_eye"), (1, "left_eye")):
        r = np.sqrt(((X - s * EYE_X) / (EYE_HALF_W + 9.0)) ** 2 + ((V - EYE_V) / 13.0) ** 2)
        lab[skin & (r < 1.0)] = R[name]
        lab[(lay.kind == KIND_EYEBALL) & (X * s > 0)] = R[name]
    brow = skin & (ax > BROW_IN - 3) & (ax < BROW_OUT + 4) & (np.abs(V - brow_curve(X)) < 5.0)
    lab[brow] = R["brows"]
    mouth = skin & (((X / 40.0) ** 2 + ((V - MOUTH_V) / 15.0) ** 2) < 1.0)
    lab[mouth] = R["mouth"]
    rv = V - MOUTH_V
    lips = (lay.struct == STRUCT_MOUTH) & (((rv >= 0) & (rv <= upper_lip_height(X))) | ((rv < 0) & (-rv <= lower_lip_height(X))))
    lab[lips] = R["lips"]
    lab[lay.kind == KIND_CAVITY] = R["inner_mouth"]
    cont = np.zeros(lay.n, bool)
    for j in range(17):
        cont[contour_path(lay, j)] = True
    cont |= skin & (lay.struct == STRUCT_NONE) & (V < V_CHIN - 8)
    lab[cont] = R["contour"]
    return lab
