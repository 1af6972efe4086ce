"""Rendered faces with known eye centres, for training and testing :mod:`facegeo.localize.eyes`.

The generator's eyeball surfaces are polar grids whose centre vertex is the pupil centre
(:mod:`facegeo.synth.layout`: ``(+-EYE_X, PUPIL_V)``), so the true eye centre in the image is the
projection of that vertex. Per sample this module varies:

- identity (shape and albedo, ``sample_identity(seed, index)``: other seeds = unseen people);
- lids (``lid_close_*``, ``lid_raise``) and sometimes a whole expression;
- **gaze**: the generator has no gaze control, so each eyeball's vertices are slid over their own
  surface: vertex ``i`` moves to the surface point at parameter ``XV_i + w(r_i) g`` (interpolated
  linearly on the eyeball mesh), with ``g`` the gaze shift in mm and ``w = 1`` out to a radius of
  8 mm (iris and pupil move rigidly) tapering to 0 at the rim of the grid (hidden under the lids);
- pose (yaw, pitch, roll), image size, background grey;
- lighting: the renderer's ``shaded`` mode (its fixed key and fill lights), or ``albedo`` with a
  random directional light and ambient level baked into the vertex colours (Lambert);
- gain, gamma, blur and noise of the image;
- landmark noise: the 68 points handed to the eye locator are the ground truth plus Gaussian noise
  (``landmark_noise`` x inter-ocular distance per point), as a detector's would be.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["EyeSample", "pupil_vertices", "gaze_shift", "render_eye_samples", "cached_eye_samples",
           "TRAIN_SEED", "VAL_SEED", "TEST_SEED", "TRAIN_IDENTITIES", "VAL_IDENTITIES", "TEST_IDENTITIES"]


@dataclass(frozen=True)
class EyeSample:
    """One rendered face with known eye centres.

    Attributes
    ----------
    image : (H, W, 3) uint8 RGB
    landmarks : (68, 2) float64
        Ground-truth landmarks plus the sample's landmark noise, px.
    true_landmarks : (68, 2) float64
    centres : (2, 2) float64
        True pupil centres, px, in :data:`facegeo.localize.eyes.EYE_ORDER` (right eye first).
    info : dict
        The drawn parameters.
    """

    image: np.ndarray
    landmarks: np.ndarray
    true_landmarks: np.ndarray
    centres: np.ndarray
    info: dict


def pupil_vertices() -> np.ndarray:
    """Vertex indices of the pupil centres, ``(2,)``: subject's right eye (model -x), left eye (+x)."""
    from ..synth import layout as L

    lay = L.layout()
    out = []
    for sign in (-1.0, 1.0):
        idx = np.flatnonzero((lay.kind == L.KIND_EYEBALL) & (lay.XV[:, 0] == sign * L.EYE_X)
                             & (lay.XV[:, 1] == L.PUPIL_V))
        if idx.size != 1:
            raise InputError("the generator's layout has no unique pupil-centre vertex")
        out.append(int(idx[0]))
    return np.array(out, np.int64)


def gaze_shift(vertices, shift) -> np.ndarray:
    """Slide both eyeballs' vertices over their own surfaces by ``shift`` (2,) mm (x right, y up).

    Parameters
    ----------
    vertices : (n, 3) float64, model-space mm (a mesh of the generator's topology)
    shift : (2,) float, mm in the canonical parameter domain

    Returns
    -------
    (n, 3) float64 copy with the eyeball vertices moved; the pupil-centre vertices move by the full
    shift along the surface.
    """
    from scipy.interpolate import LinearNDInterpolator

    from ..synth import layout as L

    lay = L.layout()
    v = np.array(vertices, np.float64, copy=True)
    if v.shape != (lay.n, 3):
        raise InputError(f"vertices: expected the generator's ({lay.n}, 3) mesh, got {v.shape}")
    g = np.asarray(shift, np.float64).reshape(2)
    rim = L.BALL_RADII[-1]
    for st, sign in ((L.STRUCT_RIGHT_EYE, -1.0), (L.STRUCT_LEFT_EYE, 1.0)):
        sel = np.flatnonzero((lay.kind == L.KIND_EYEBALL) & (lay.struct == st))
        xv = lay.XV[sel] - np.array([sign * L.EYE_X, L.PUPIL_V])
        r = np.hypot(xv[:, 0], xv[:, 1])
        w = np.where(r <= 8.0, 1.0, 0.5 + 0.5 * np.cos(np.pi * np.clip((r - 8.0) / (rim - 8.0), 0, 1)))
        target = xv + w[:, None] * g
        interp = LinearNDInterpolator(xv, v[sel])
        moved = interp(target)
        ok = np.all(np.isfinite(moved), axis=1)
        v[sel[ok]] = moved[ok]
    return v


def _draw(rng, index):
    lid = rng.uniform(0.0, 0.45)
    controls = {"lid_close_left": float(np.clip(lid + rng.normal(0, 0.05), 0, 0.5)),
                "lid_close_right": float(np.clip(lid + rng.normal(0, 0.05), 0, 0.5))}
    if rng.uniform() < 0.25:
        controls["lid_raise"] = float(rng.uniform(0, 0.8))
    if rng.uniform() < 0.3:
        from ..synth import EXPRESSION_CONTROLS

        names = sorted(EXPRESSION_CONTROLS)
        expr = EXPRESSION_CONTROLS[names[int(rng.integers(len(names)))]]
        k = float(rng.uniform(0.3, 1.0))
        for c, w in expr.items():
            controls[c] = float(np.clip(controls.get(c, 0.0) + k * w, 0, 1.0 if c.startswith("lid_close") else 1.5))
    return {"controls": controls, "gaze": [float(rng.uniform(-3.5, 3.5)), float(rng.uniform(-1.8, 1.8))],
            "yaw": float(rng.uniform(-0.45, 0.45)), "pitch": float(rng.uniform(-0.2, 0.2)),
            "roll": float(rng.uniform(-0.25, 0.25)), "size": int(rng.integers(200, 400)),
            "fill": float(rng.uniform(0.7, 0.9)),
            "background": int(rng.integers(0, 256)), "lighting": str(rng.choice(["shaded", "lambert", "lambert", "albedo"])),
            "light": [float(rng.uniform(-0.8, 0.8)), float(rng.uniform(-0.8, 0.6)), 1.0],
            "ambient": float(rng.uniform(0.15, 0.6)), "gain": float(rng.uniform(0.7, 1.25)),
            "gamma": float(rng.uniform(0.8, 1.25)), "blur": float(rng.uniform(0.0, 1.2)),
            "noise": float(rng.uniform(0.0, 6.0))}


def render_eye_samples(seed: int, identities, per_identity: int = 1, *, landmark_noise: float = 0.02,
                       backend: str = "auto", gl: bool = True) -> list[EyeSample]:
    """Render faces with known pupil centres.

    Parameters
    ----------
    seed : int
        Identity family (``sample_identity(seed, i)``) and the stream of drawn parameters.
    identities : iterable of int
        Identity indices.
    per_identity : int
        Samples per identity (each with its own lids, gaze, pose, lighting).
    landmark_noise : float
        Per-point sd of the noise on the returned landmarks, as a fraction of the inter-ocular
        distance (0: exact landmarks).
    backend : str
        Raster backend (:func:`facegeo.render.render_face`).
    gl : bool
        Allow the renderer's GL ``shaded`` mode; without it those samples use the Lambert shading.

    Returns
    -------
    list of EyeSample
    """
    import cv2

    from ..camera import framing_camera
    from ..mesh import vertex_normals
    from ..render import render_face
    from ..synth import sample_identity, topology
    from ..synth import albedo, shape

    faces, lmdef, _, _ = topology()
    pupils = pupil_vertices()
    out = []
    for i in identities:
        ident = sample_identity(int(seed), int(i))
        colors = albedo.colors(ident)
        rng = np.random.default_rng([int(seed), int(i), 77])
        for _ in range(int(per_identity)):
            d = _draw(rng, i)
            v = gaze_shift(shape.vertices(ident, shape.normalise_controls(d["controls"])), d["gaze"])
            cam = framing_camera(v, d["size"], yaw=d["yaw"], pitch=d["pitch"], roll=d["roll"], fill=d["fill"])
            vi = cam.project(v)
            lighting = d["lighting"] if (gl or d["lighting"] != "shaded") else "lambert"
            c = colors
            if lighting == "lambert":
                light = np.array([d["light"][0], d["light"][1], -1.0])   # image space: z away from the viewer
                light /= np.linalg.norm(light)
                lam = np.clip(vertex_normals(vi, faces) @ light, 0.0, None)
                c = np.clip(colors * (d["ambient"] + (1.0 - d["ambient"]) * 1.3 * lam)[:, None], 0.0, 1.0)
            bg = (d["background"],) * 3
            r = render_face(v, faces, c, cam, d["size"], shading="shaded" if lighting == "shaded" else "albedo",
                            landmarks=lmdef, backend=backend, background=bg)
            img = r.image.astype(np.float32) / 255.0
            img = np.clip(d["gain"] * img, 0, 1) ** d["gamma"]
            if d["blur"] > 0.3:
                img = cv2.GaussianBlur(img, (0, 0), d["blur"])
            img = img * 255.0 + rng.normal(0, d["noise"], img.shape)
            img = np.clip(np.round(img), 0, 255).astype(np.uint8)
            centres = vi[pupils, :2].copy()
            iod = float(np.linalg.norm(centres[0] - centres[1]))
            lm = r.landmarks + rng.normal(0, landmark_noise * iod, r.landmarks.shape)
            d["identity"] = int(i)
            out.append(EyeSample(img, lm, r.landmarks.copy(), centres, d))
    return out


def cached_eye_samples(cache_dir, seed: int, identities: int, per_identity: int = 1, *,
                       landmark_noise: float = 0.02, gl: bool = True) -> list[EyeSample]:
    """:func:`render_eye_samples` for identities ``0 .. identities-1``, kept in ``cache_dir``.

    The cache file's name holds every argument, so another call renders afresh; it is written
    atomically (``.npz``, no pickles). ``cache_dir=None`` renders without caching.
    """
    import json
    from pathlib import Path

    from ..fileio import atomic_open

    args = (int(seed), int(identities), int(per_identity), float(landmark_noise), bool(gl))
    if cache_dir is not None:
        path = Path(cache_dir) / ("eyes_s{}_n{}_k{}_ln{:g}_gl{:d}.npz".format(*args))
        if path.is_file():
            with np.load(path, allow_pickle=False) as z:
                info = json.loads(str(z["info"]))
                return [EyeSample(z[f"image_{j}"], z["landmarks"][j], z["true_landmarks"][j], z["centres"][j],
                                  info[j]) for j in range(len(info))]
    samples = render_eye_samples(args[0], range(args[1]), args[2], landmark_noise=args[3], gl=args[4])
    if cache_dir is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"image_{j}": s.image for j, s in enumerate(samples)}
        with atomic_open(path, "wb") as fh:
            np.savez_compressed(fh, landmarks=np.array([s.landmarks for s in samples]),
                                true_landmarks=np.array([s.true_landmarks for s in samples]),
                                centres=np.array([s.centres for s in samples]),
                                info=np.str_(json.dumps([s.info for s in samples])), **arrays)
    return samples


# Generator seeds of the splits (the corpus uses seed 0): disjoint identity families.
TRAIN_SEED, VAL_SEED, TEST_SEED = 1001, 1002, 1003
TRAIN_IDENTITIES, VAL_IDENTITIES, TEST_IDENTITIES = 150, 30, 50
