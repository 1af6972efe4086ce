"""Eye centres by multiscale sparse dictionaries (thesis section 2.3, Eqs. 2.25-2.36).

Each eye is looked at in a *normalised eye frame* fixed by its two corners from the 68 landmarks:
origin at the midpoint of the corners, x axis from the outer to the inner corner, y axis down in
the image, and :data:`EYE_WIDTH` normalised px between the corners. The left eye's frame is the
mirror image of the right eye's, so one set of dictionaries serves both eyes (the thesis trains
one per eye; mirroring doubles the training data instead).

Training (Algorithm 4): for every scale ``s`` (a patch of ``patch_shape`` samples taken
``spacing[s]`` normalised px apart, so coarse scales see more context) and every position ``p`` on
a grid of offsets around the true centre, the patches of all training eyes at that offset are
made zero-mean and unit-length and compressed by K-SVD into a few atoms ``A_{s,p}``; the
dictionary of a scale is the concatenation ``A_s = [A_{s,1}, ..., A_{s,P}]`` (Eqs. 2.26-2.29).

Localisation (Algorithm 5): start from the mean training centre ``L_0``; at each scale, from the
coarsest, take the patch at the current estimate, code it with ``k`` atoms by orthogonal matching
pursuit (scikit-learn's ``orthogonal_mp_gram``, Eqs. 2.31-2.32), compute the residual of each
position's share of the code (Eq. 2.33), take the position with the smallest residual (Eq. 2.34) and
move the estimate by minus that position's offset (Eq. 2.35). The per-scale estimates are fused by
mean shift on the kernel density of Eq. 2.36 (Gaussian kernel, bandwidth
``bandwidth * spacing[s]``).

Confidence gate (beyond the thesis; ``gate_ratio``, ``gate_radius`` of :class:`EyeModel`): the
dictionaries can lock onto an eye-like structure that is not the pupil (on real photos, the dark
lash line at the outer corner, which the rendered training eyes lack). So the fused estimate is kept
only when a patch centred on it is explained clearly better than one centred on the start: the
residual of each patch's projection onto the span of the *centred* position's atoms
(``A_{s,p0}``, offset 0), averaged over the scales, must be below ``gate_ratio`` times the start's;
otherwise the start is returned. A kept estimate moves at most ``gate_radius`` normalised px from
the start (the frame scales with the eye, so the radius is a fixed share of the eye width). Both
were chosen on validation eyes only (``benchmarks/eval_eyes.py --split val --select-gate``).

Output order: row 0 is the subject's **right** eye (iBUG points 36-41, on the image's left in a
frontal view), row 1 the subject's **left** eye (iBUG 42-47); :data:`EYE_ORDER` names them.

>>> centres, confidence = locate_eye_centres(image, landmarks)   # (2, 2) px, (2,) in [0, 1]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..validate import check_array
from .pdm import LEFT_EYE, RIGHT_EYE

__all__ = ["EYE_ORDER", "EYE_WIDTH", "EyeModel", "eye_frame", "train_eye_model", "locate_eye_centres",
           "load_eye_model", "default_eye_model", "timm_barth_centres", "d_eye", "ksvd", "gated", "GATE_RATIO",
           "GATE_RADIUS"]

EYE_ORDER = ("right_eye", "left_eye")
EYE_WIDTH = 24.0                    # normalised px between the two corners of an eye
_CORNERS = ((36, 39), (45, 42))     # (outer, inner) per row of EYE_ORDER
_CONTOURS = (RIGHT_EYE, LEFT_EYE)     # the contour-mean baseline is facegeo.localize.pdm.eye_centres
_MIRROR = (False, True)
_FORMAT = "facegeo-eye-model"
_DATA = Path(__file__).parent / "data" / "eye_model.npz"
GATE_RATIO = 0.9
"""``gate_ratio`` of the packaged model (``benchmarks/eval_eyes.py --split val --select-gate``)."""
GATE_RADIUS = 3.0
"""``gate_radius`` of the packaged model, normalised px (1/8 of the eye width)."""


def eye_frame(landmarks, eye: int) -> np.ndarray:
    """Affine map from the normalised frame of one eye to image pixels.

    Parameters
    ----------
    landmarks : (68, 2) float, px
    eye : {0, 1}
        Row of :data:`EYE_ORDER` (0 = right eye, iBUG 36-41; 1 = left eye, iBUG 42-47).

    Returns
    -------
    (2, 3) float64
        ``p_image = M[:, :2] @ q + M[:, 2]`` for a normalised point ``q``.
    """
    lm = check_array("landmarks", landmarks, (None, 2))
    if len(lm) < 48:
        raise InputError(f"landmarks: expected the 68 iBUG points, got {len(lm)}")
    return _eye_frame(lm, eye)


def _eye_frame(lm: np.ndarray, eye: int) -> np.ndarray:
    """:func:`eye_frame` of checked landmarks ``(>= 48, 2)`` float64."""
    outer, inner = lm[_CORNERS[eye][0]], lm[_CORNERS[eye][1]]
    d = float(np.hypot(*(inner - outer)))
    if not d > 1.0:
        raise InputError(f"landmarks: the corners of the {EYE_ORDER[eye]} are {d:.2f} px apart; "
                         "need more than 1 px")
    u = (inner - outer) / d
    v = np.array([u[1], -u[0]]) if _MIRROR[eye] else np.array([-u[1], u[0]])
    s = d / EYE_WIDTH
    return np.column_stack([s * u, s * v, 0.5 * (inner + outer)])


def _to_frame(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Image points ``(k, 2)`` -> normalised points of the frame ``m`` (inverse of eye_frame)."""
    return np.linalg.solve(m[:, :2], (np.atleast_2d(p) - m[:, 2]).T).T


def _gray(image, box=None) -> np.ndarray:
    """Float32 gray image, or only its part ``box = (x0, y0, x1, y1)`` (px, inside the image)."""
    import cv2

    from ..imageio import load_image

    img = load_image(image)
    if box is not None:
        x0, y0, x1, y1 = box
        img = img[y0:y1, x0:x1]
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return img.astype(np.float32)


def _reach(model: "EyeModel", frames, size) -> tuple:
    """Image box ``(x0, y0, x1, y1)``, clipped to an image of ``size = (w, h)`` px and never empty,
    holding every pixel the coarse-to-fine search of ``model`` can read in the eye frames ``frames``
    (start, the largest move of every scale, half a patch, the blur's reach)."""
    reach, widest = model._reach
    box = []
    for k, n in enumerate(size):       # x, then y
        lo = hi = None
        for m in frames:
            px = math.sqrt(abs(m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]))
            r, c = reach * px + 3.0 * 0.45 * px * widest + 4.0, float(m[k, 2])
            lo, hi = (c - r, c + r) if lo is None else (min(lo, c - r), max(hi, c + r))
        box.append((lo, hi, n))
    lo = [min(max(math.floor(a), 0), n - 1) for a, _, n in box]
    hi = [min(max(math.ceil(b) + 1, x0 + 1), n) for (_, b, n), x0 in zip(box, lo)]
    return lo[0], lo[1], hi[0], hi[1]


class _EyeView:
    """One eye of one image: patches in its normalised frame at any scale (anti-aliased).

    A patch is sampled from a crop of the image around it, blurred first when its samples are
    further apart than the image's pixels (Gaussian, sd ``0.45 sqrt(r^2 - 1)`` for ``r`` image px
    per sample), so coarse scales do not alias."""

    def __init__(self, gray: np.ndarray, m: np.ndarray):
        self.gray = gray
        self.m = m
        self.px = float(np.sqrt(abs(np.linalg.det(m[:, :2]))))   # image px per normalised px
        self._lin = tuple(float(v) for v in m.ravel())     # (m00, m01, m02, m10, m11, m12)
        self._layouts: dict = {}

    def _layout(self, spacing: float, shape) -> tuple:
        """What :meth:`patches` needs of a ``shape`` patch at ``spacing``, whatever its centre
        (computed once per scale): ``(half, sigma, span, pad, warp)``, the offset (2,) from the
        patch centre to its first sample, the blur's sd, the span of the patch corners about its
        first sample (x low, y low, x high, y high) and the crop's pad, all image px, and the
        ``(2, 3)`` warp matrix with the sample axes filled in (its shift is set per patch)."""
        key = (float(spacing), tuple(shape))
        hit = self._layouts.get(key)
        if hit is None:
            ph, pw = shape
            a = self.m[:, :2] * spacing
            half = a @ np.array([(pw - 1) / 2.0, (ph - 1) / 2.0])
            r = self.px * spacing
            sigma = 0.45 * np.sqrt(max(r * r - 1.0, 0.0))
            span = a @ np.array([[0, pw - 1, 0, pw - 1], [0, 0, ph - 1, ph - 1]], float)
            warp = np.empty((2, 3))
            warp[:, :2] = a
            hit = self._layouts[key] = (tuple(float(v) for v in half), float(sigma),
                                        tuple(float(v) for v in (*span.min(1), *span.max(1))),
                                        int(np.ceil(3 * sigma)) + 2, warp)
        return hit

    def patch(self, centre, spacing: float, shape) -> np.ndarray:
        """``shape`` samples, ``spacing`` normalised px apart, centred on normalised ``centre``."""
        return self.patches(np.asarray(centre, float)[None], spacing, shape)[0]

    def patches(self, centres, spacing: float, shape) -> np.ndarray:
        """``(k, rows, cols)``: :meth:`patch` at each normalised centre of ``centres (k, 2)``, from
        one blurred crop holding them all."""
        import cv2

        ph, pw = shape
        half, sigma, (sx0, sy0, sx1, sy1), pad, warp = self._layout(spacing, shape)
        m00, m01, m02, m10, m11, m12 = self._lin   # Python floats: no numpy overhead on 2-vectors
        origins = [(m00 * cx + m01 * cy + m02 - half[0], m10 * cx + m11 * cy + m12 - half[1])
                   for cx, cy in np.asarray(centres, float).reshape(-1, 2).tolist()]
        xs, ys = [o[0] for o in origins], [o[1] for o in origins]
        h, w = self.gray.shape
        x0, y0 = min(max(math.floor(min(xs) + sx0) - pad, 0), w - 1), min(max(math.floor(min(ys) + sy0) - pad, 0), h - 1)
        x1 = min(max(math.ceil(max(xs) + sx1) + pad + 1, x0 + 1), w)
        y1 = min(max(math.ceil(max(ys) + sy1) + pad + 1, y0 + 1), h)
        crop = self.gray[y0:y1, x0:x1]
        if sigma > 0.25:
            crop = cv2.GaussianBlur(crop, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
        out = np.empty((len(origins), ph, pw), np.float32)
        for j, (ox, oy) in enumerate(origins):
            warp[0, 2], warp[1, 2] = ox - x0, oy - y0
            cv2.warpAffine(crop, warp, (pw, ph), dst=out[j], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REPLICATE)
        return out


def _unit(patches: np.ndarray) -> np.ndarray:
    """Columns (or one vector) made zero-mean and unit-length (flat ones stay zero)."""
    # the arithmetic of .mean(axis=0) and np.linalg.norm(axis=0), without their Python layers
    x = patches - np.add.reduce(patches, axis=0, keepdims=True) / len(patches)
    n = np.sqrt(np.add.reduce(x * x, axis=0, keepdims=True))
    return x / np.where(n > 1e-9, n, 1.0)


@dataclass(frozen=True)
class EyeModel:
    """Multiscale sparse eye dictionaries (both eyes share them through the mirrored frame).

    Attributes
    ----------
    spacing : (S,) float64
        Normalised px between patch samples at each scale, coarse to fine.
    patch_shape : (2,) int
        Patch rows, columns (samples).
    offsets : tuple of (P_s, 2) float64
        Per scale: patch centre minus eye centre of each position, normalised px.
    atoms : tuple of (d, P_s * K_s) float64
        Per scale: the K-SVD-compressed dictionaries ``A_{s,p}``, position after position, unit columns.
    atom_position : tuple of (P_s * K_s,) int64
        Position index of each atom.
    start : (2,) float64
        ``L_0``: mean normalised eye centre of the training eyes.
    sparsity : int
        ``k`` of Eq. 2.32.
    bandwidth : float
        Kernel bandwidth of Eq. 2.36, in units of each scale's spacing.
    iterations : int
        Coding steps per scale (1 in the thesis).
    gate_ratio : float
        Keep the search's estimate only where its centred-position residual (mean over the scales)
        is below ``gate_ratio`` times the start's; else return the start (module docstring).
        ``inf`` (the default of a new model; the packaged one has :data:`GATE_RATIO`) switches
        the gate off.
    gate_radius : float
        Most a kept estimate moves from the start, normalised px (:data:`EYE_WIDTH` per eye
        width); ``inf`` (default; the packaged model: :data:`GATE_RADIUS`): no limit.
    info : dict
        Training facts (str -> str), saved with the model.
    """

    spacing: np.ndarray
    patch_shape: tuple
    offsets: tuple
    atoms: tuple
    atom_position: tuple
    start: np.ndarray
    sparsity: int = 3
    bandwidth: float = 1.0
    iterations: int = 1
    gate_ratio: float = float("inf")
    gate_radius: float = float("inf")
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        if not (self.gate_ratio > 0 and self.gate_radius >= 0):     # also refuses NaN
            raise InputError(f"EyeModel: gate_ratio must be > 0 and gate_radius >= 0 (inf: off), got "
                             f"{self.gate_ratio} and {self.gate_radius}")

    @cached_property
    def _grams(self):
        # float32 in the solver's layout: it copies the Gram matrix for every eye it codes
        return tuple(np.asfortranarray(a.T @ a, dtype=np.float32) for a in self.atoms)

    @cached_property
    def _reach(self):
        # normalised px the search can read from the frame origin (see _reach), and the widest spacing
        half = 0.5 * np.hypot(*self.patch_shape)
        moves = sum(float(np.max(np.linalg.norm(o, axis=1))) for o in self.offsets)
        widest = float(np.max(self.spacing))
        return float(np.linalg.norm(self.start)) + moves * max(1, self.iterations) + half * widest, widest

    @cached_property
    def _centred(self):
        # per scale: an orthonormal basis (d, K) of the span of the centred position's atoms
        out = []
        for o, a, where in zip(self.offsets, self.atoms, self.atom_position):
            p0 = int(np.argmin(np.linalg.norm(o, axis=1)))
            out.append(np.linalg.qr(a[:, where == p0])[0])
        return tuple(out)

    def with_params(self, **kw) -> "EyeModel":
        """A copy with other localisation parameters (sparsity, bandwidth, iterations, gate_ratio,
        gate_radius)."""
        from dataclasses import replace

        return replace(self, **kw)

    def save(self, path) -> Path:
        """Write the model to ``path`` (``.npz``, float16 atoms, no pickles), atomically."""
        from ..fileio import atomic_open

        d = {"format": np.str_(_FORMAT), "version": np.int64(1), "spacing": np.asarray(self.spacing),
             "patch_shape": np.asarray(self.patch_shape, np.int64), "start": np.asarray(self.start),
             "sparsity": np.int64(self.sparsity), "bandwidth": np.float64(self.bandwidth),
             "iterations": np.int64(self.iterations), "gate_ratio": np.float64(self.gate_ratio),
             "gate_radius": np.float64(self.gate_radius),
             "info_keys": np.array(list(self.info), dtype=np.str_),
             "info_values": np.array([str(v) for v in self.info.values()], dtype=np.str_)}
        for s, (o, a, p) in enumerate(zip(self.offsets, self.atoms, self.atom_position)):
            d[f"offsets_{s}"] = o
            d[f"atoms_{s}"] = a.astype(np.float16)
            d[f"atom_position_{s}"] = p.astype(np.int16)
        with atomic_open(path, "wb") as fh:
            np.savez_compressed(fh, **d)
        return Path(path)


def load_eye_model(path) -> EyeModel:
    """Read a model written by :meth:`EyeModel.save`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: eye model file not found")
    with np.load(path, allow_pickle=False) as z:
        if "format" not in z or str(z["format"]) != _FORMAT:
            raise InputError(f"{path}: not a facegeo eye model")
        spacing = z["spacing"].astype(np.float64)
        n = len(spacing)
        atoms = tuple(_unit(z[f"atoms_{s}"].astype(np.float64)) for s in range(n))
        return EyeModel(spacing, tuple(int(v) for v in z["patch_shape"]),
                        tuple(z[f"offsets_{s}"].astype(np.float64) for s in range(n)), atoms,
                        tuple(z[f"atom_position_{s}"].astype(np.int64) for s in range(n)),
                        z["start"].astype(np.float64), int(z["sparsity"]), float(z["bandwidth"]),
                        int(z["iterations"]),
                        float(z["gate_ratio"]) if "gate_ratio" in z else float("inf"),    # older files: no gate
                        float(z["gate_radius"]) if "gate_radius" in z else float("inf"),
                        dict(zip(z["info_keys"].tolist(), z["info_values"].tolist())))


_DEFAULT: list = []


def default_eye_model() -> EyeModel:
    """The model shipped in ``facegeo/localize/data/eye_model.npz`` (``scripts/train_eye_model.py``)."""
    if not _DEFAULT:
        if not _DATA.is_file():
            raise InputError(f"{_DATA}: the packaged eye model is missing; run scripts/train_eye_model.py")
        _DEFAULT.append(load_eye_model(_DATA))
    return _DEFAULT[0]


def ksvd(samples, n_atoms: int, sparsity: int, iterations: int = 8, *, rng=None) -> np.ndarray:
    """K-SVD dictionary (Aharon, Elad and Bruckstein 2006) with scikit-learn's OMP for the coding.

    Parameters
    ----------
    samples : (d, N) float
        Training signals as columns.
    n_atoms : int
        Atoms to keep (``N`` or more returns the unit-length samples themselves).
    sparsity : int
        Non-zeros per signal in the coding step.
    iterations : int
    rng : numpy Generator, optional
        Picks the initial atoms (default: seed 0).

    Returns
    -------
    (d, n_atoms) float64, unit-length columns.
    """
    import warnings

    import sklearn
    from sklearn.linear_model import orthogonal_mp

    y = check_array("samples", samples, (None, None))
    rng = np.random.default_rng(0) if rng is None else rng
    n = y.shape[1]
    if n_atoms >= n:
        return _unit_norm(y.copy())
    d = _unit_norm(y[:, rng.choice(n, n_atoms, replace=False)].copy())
    k = max(1, min(int(sparsity), n_atoms))
    for _ in range(int(iterations)):
        with sklearn.config_context(skip_parameter_validation=True), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            x = np.atleast_2d(orthogonal_mp(d, y, n_nonzero_coefs=k, precompute=True))
        if x.shape[0] != n_atoms:
            x = x.reshape(n_atoms, n)
        for j in range(n_atoms):
            users = np.flatnonzero(x[j])
            if users.size == 0:      # unused atom: restart it on the worst-represented signal
                err = np.linalg.norm(y - d @ x, axis=0)
                d[:, j] = _unit_norm(y[:, [int(np.argmax(err))]])[:, 0]
                continue
            e = y[:, users] - d @ x[:, users] + np.outer(d[:, j], x[j, users])
            u, sv, vt = np.linalg.svd(e, full_matrices=False)
            d[:, j] = u[:, 0]
            x[j, users] = sv[0] * vt[0]
    return d


def _unit_norm(a: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(a, axis=0, keepdims=True)
    return a / np.where(n > 1e-12, n, 1.0)


def train_eye_model(samples, *, spacing=(2.4, 1.4, 0.8), patch_shape=(12, 16), grid=(7, 5), atoms: int = 12,
                    sparsity: int = 3, bandwidth: float = 1.0, iterations: int = 1, gate_ratio: float = float("inf"),
                    gate_radius: float = float("inf"), augment: int = 1,
                    ksvd_sparsity: int = 3, ksvd_iterations: int = 6, max_patches: int | None = 400, seed: int = 0,
                    info=None) -> EyeModel:
    """Train multiscale eye dictionaries (Algorithm 4).

    Parameters
    ----------
    samples : iterable of (image, landmarks, centres)
        ``image`` (H, W[, 3]) uint8 RGB or gray; ``landmarks`` (68, 2) px (as a detector would give
        them: noisy landmarks teach the dictionaries the corner errors they will meet);
        ``centres`` (2, 2) px, true eye centres in :data:`EYE_ORDER`.
    spacing : sequence of float
        Normalised px between patch samples per scale, coarse to fine.
    patch_shape : (rows, cols)
    grid : (nx, ny)
        Positions per scale: ``nx x ny`` offsets, ``spacing[s]`` apart, centred on the eye centre.
    atoms : int
        K-SVD atoms per scale and position.
    sparsity, bandwidth, iterations, gate_ratio, gate_radius
        Localisation parameters stored in the model (see :class:`EyeModel`).
    augment : int
        Extra copies of every eye with a randomly rotated (sd 4 deg) and scaled (sd 5 %) frame
        about the true centre (step 2 of Algorithm 4).
    ksvd_sparsity, ksvd_iterations : int
        Non-zeros per training patch in K-SVD's coding step, and its iterations.
    max_patches : int or None
        K-SVD learns each position's atoms from at most this many of its training patches (a
        seeded random subset, so every source keeps its share; None = all). Its cost grows with
        the patches (one OMP call each per iteration), and a dozen atoms in 192 dimensions need
        no more than a few hundred.
    seed : int
        Seeds augmentation and K-SVD.

    Returns
    -------
    EyeModel
    """
    rng = np.random.default_rng(seed)
    spacing = np.asarray(spacing, np.float64)
    nx, ny = grid
    unit = np.stack(np.meshgrid(np.arange(nx) - (nx - 1) / 2.0, np.arange(ny) - (ny - 1) / 2.0), -1).reshape(-1, 2)
    offsets = tuple(unit * s for s in spacing)
    ph, pw = (int(v) for v in patch_shape)
    windows = [(int(round(u[1] + (ny - 1) / 2.0)), int(round(u[0] + (nx - 1) / 2.0))) for u in unit]
    cols = [[[] for _ in unit] for _ in spacing]
    centres_n = []
    for image, landmarks, centres in samples:
        gray = _gray(image)
        lm = check_array("landmarks", landmarks, (68, 2))
        ctr = check_array("centres", centres, (2, 2))
        for e in range(2):
            m0 = eye_frame(lm, e)
            for a in range(1 + int(augment)):
                m = m0.copy()
                if a:    # rotate and scale the frame about the true centre
                    th, sc = np.radians(rng.normal(0, 4.0)), float(np.exp(rng.normal(0, 0.05)))
                    rot = sc * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
                    m = np.column_stack([m0[:, :2] @ rot, m0[:, 2]])
                    m[:, 2] = ctr[e] - m[:, :2] @ _to_frame(m0, ctr[e])[0]
                view = _EyeView(gray, m)
                q = _to_frame(m, ctr[e])[0]
                if a == 0:
                    centres_n.append(q)
                for s, sp in enumerate(spacing):
                    # the positions' patches are windows of one patch spanning the grid (offsets are
                    # whole multiples of the spacing): one blur and warp per scale, not one per position
                    big = view.patch(q, sp, (ph + ny - 1, pw + nx - 1))
                    for p, (i, j) in enumerate(windows):
                        cols[s][p].append(big[i:i + ph, j:j + pw].ravel())
    if not centres_n:
        raise InputError("samples: no training eyes")
    all_atoms, all_pos = [], []
    for s in range(len(spacing)):
        per = []
        for p in range(len(unit)):
            y = _unit(np.array(cols[s][p], np.float64).T)
            if max_patches is not None and y.shape[1] > max_patches:
                y = y[:, np.sort(rng.choice(y.shape[1], int(max_patches), replace=False))]
            per.append(ksvd(y, atoms, ksvd_sparsity, ksvd_iterations, rng=rng))
        all_atoms.append(np.concatenate(per, axis=1))
        all_pos.append(np.repeat(np.arange(len(unit)), [a.shape[1] for a in per]))
    meta = {"eyes": str(len(centres_n)), "augment": str(augment), "atoms_per_position": str(atoms),
            "ksvd_sparsity": str(ksvd_sparsity), "ksvd_iterations": str(ksvd_iterations),
            "max_patches": str(max_patches), "seed": str(seed)}
    meta.update({str(k): str(v) for k, v in (info or {}).items()})
    return EyeModel(spacing, tuple(int(v) for v in patch_shape), offsets, tuple(all_atoms), tuple(all_pos),
                    np.mean(centres_n, axis=0), int(sparsity), float(bandwidth), int(iterations),
                    float(gate_ratio), float(gate_radius), info=meta)


def _gram_solver():
    """scikit-learn's one-column OMP solver (``orthogonal_mp_gram`` calls it per column), or None in
    a scikit-learn without it (then :func:`_omp` calls the public function)."""
    try:
        from sklearn.linear_model._omp import _gram_omp
    except ImportError:
        return None
    return _gram_omp


def _omp(gram: np.ndarray, xy: np.ndarray, k: int) -> list:
    """Orthogonal matching pursuit on a Gram matrix by scikit-learn: ``orthogonal_mp_gram``'s solver,
    called per column (the public function's input checks take about as long as coding its two
    columns at sparsity 2, and the inputs are ours); it gives the public function's codes to the bit. Per
    column of ``xy (N, E)``: the atoms of its code ``(n,) int`` (ascending, ``n <= k``) and their
    non-zero coefficients ``(n,)``."""
    import warnings

    _gram_omp = _gram_solver()
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # "ended prematurely": fewer atoms suffice
        if _gram_omp is None:
            import sklearn
            from sklearn.linear_model import orthogonal_mp_gram

            with sklearn.config_context(skip_parameter_validation=True, assume_finite=True):
                x = orthogonal_mp_gram(gram, xy, n_nonzero_coefs=k).reshape(len(gram), -1)
            return [(np.flatnonzero(c), c[c != 0]) for c in x.T]
        for e in range(xy.shape[1]):   # it permutes its Gram matrix in place: copy_Gram
            c, idx = _gram_omp(gram, xy[:, e], k, copy_Gram=True, copy_Xy=True)[:2]
            order = idx.argsort()
            idx, c = idx[order], c[order]
            out.append((idx, c) if c.all() else (idx[c != 0], c[c != 0]))
    return out


def _code_step(model: EyeModel, s: int, y: np.ndarray):
    """Eqs. 2.31-2.34 for the columns of ``y`` (d, E): OMP codes on ``A_s``; per column the position
    of minimum residual (-1 if the code is empty) and that residual.

    The residual of position ``p``'s share ``x_p`` of a code is taken from the Gram matrix:
    ``||y - A_p x_p||^2 = ||y||^2 - 2 x_p . (A_p^T y) + x_p^T G_pp x_p``."""
    a, gram, where = model.atoms[s], model._grams[s], model.atom_position[s]
    xy = (a.T @ y).astype(np.float32)
    yy = np.einsum("ij,ij->j", y, y).tolist()
    best, best_r = [-1] * len(yy), [1.0] * len(yy)
    for e, (nz, c) in enumerate(_omp(gram, xy, min(model.sparsity, a.shape[1]))):
        if nz.size == 0:
            continue
        pos = where[nz]
        per_atom = c * ((gram[nz[:, None], nz] * (pos[:, None] == pos)) @ c - 2.0 * xy[nz, e])
        r = np.sqrt(np.maximum(yy[e] + np.bincount(pos, per_atom)[pos], 0.0))     # per atom: its position's
        j = int(r.argmin())
        if r[j] < best_r[e]:
            best[e], best_r[e] = int(pos[j]), float(r[j])
    return np.array(best), np.array(best_r)


def _mean_shift(points: np.ndarray, widths: np.ndarray, start: np.ndarray, steps: int = 30):
    """Modes of Eq. 2.36 (Gaussian kernel) for several point sets at once.

    ``points (n, S, 2)``, one set per row, ``widths (S,)``, ``start (n, 2)``: the mode each set's
    mean shift reaches from its start, ``(n, 2)``, and the density there, ``(n,)`` in (0, 1]."""
    q = start.copy()
    inv = 1.0 / widths ** 2
    half = -0.5 * inv               # d2 * (-0.5 inv) == (-0.5 d2) * inv: halving is exact
    for _ in range(steps):
        d = points - q[:, None]
        w = np.exp(np.add.reduce(d * d, axis=2) * half) * inv
        tot = np.add.reduce(w, axis=1)
        num = np.einsum("ns,nsk->nk", w, points)
        if tot.min() > 1e-300:
            new = num / tot[:, None]
        else:
            ok = tot > 1e-300
            new = np.where(ok[:, None], num / np.where(ok, tot, 1.0)[:, None], q)
        dq = new - q
        done = (np.hypot(dq[:, 0], dq[:, 1]) < 1e-4).all()
        q = new
        if done:
            break
    density = np.mean(np.exp(-0.5 * np.sum((points - q[:, None]) ** 2, axis=2) * inv), axis=1)
    return q, density


def _locate(model: EyeModel, views):
    """Both eyes coarse to fine in lockstep (one OMP call per step); normalised results."""
    n = len(views)
    q = np.tile(np.asarray(model.start, float), (n, 1))
    cands = []
    for s, sp in enumerate(model.spacing):
        for _ in range(max(1, model.iterations)):
            y = _unit(np.stack([v.patches(q[e:e + 1], sp, model.patch_shape).reshape(-1) for e, v in enumerate(views)],
                               axis=1).astype(np.float64))
            p, r = _code_step(model, s, y)
            ok = p >= 0
            if ok.all():
                q -= model.offsets[s][p]            # Eq. 2.35: L_s = L_{s-1} + L_0 - L_y
            else:
                q[ok] -= model.offsets[s][p[ok]]
        cands.append(q.copy())
    fit = np.where(ok, np.maximum(0.0, 1.0 - r * r), 0.0)     # of the last (finest) code
    cands = np.stack(cands, axis=1)                 # (n, S, 2)
    widths = model.bandwidth * np.asarray(model.spacing)
    out, dens = _mean_shift(cands, widths, cands[:, -1])
    return _gate(model, views, out), dens * fit, cands


def _centred_residual(model: EyeModel, views, qs) -> np.ndarray:
    """Per view ``e`` and normalised centre ``qs[j][e]``: the residual of the patches centred there
    after projection onto the span of each scale's centred-position atoms, averaged over the
    scales, ``(len(qs), n)`` in [0, 1]."""
    qs = np.asarray(qs, float)                       # (k, n, 2)
    r = np.zeros(qs.shape[:2])
    d = model.patch_shape[0] * model.patch_shape[1]
    for s, sp in enumerate(model.spacing):
        y = np.stack([v.patches(qs[:, e], sp, model.patch_shape).reshape(len(qs), -1) for e, v in enumerate(views)],
                     axis=1).reshape(-1, d).T     # (d, k * n), j-major
        y = _unit(y.astype(np.float64))
        c = model._centred[s].T @ y
        r += np.sqrt(np.maximum(np.einsum("ij,ij->j", y, y) - np.einsum("ij,ij->j", c, c), 0.0)).reshape(qs.shape[:2])
    return r / len(model.spacing)


def _gate(model: EyeModel, views, q: np.ndarray) -> np.ndarray:
    """The confidence gate of the module docstring on the fused estimates ``q (n, 2)``."""
    start = np.tile(np.asarray(model.start, float), (len(views), 1))
    if np.isfinite(model.gate_ratio):
        r_start, r_q = _centred_residual(model, views, [start, q])
    else:
        r_start = r_q = np.zeros(len(views))
    return gated(start, q, r_start, r_q, model.gate_ratio, model.gate_radius)


def gated(start, q, r_start, r_q, ratio: float, radius: float) -> np.ndarray:
    """The gate's rule, ``(n, 2)``: ``q`` where ``r_q < ratio * r_start`` (always with ``ratio =
    inf``), else ``start``; then moved at most ``radius`` from ``start`` (normalised px)."""
    start, q = np.asarray(start, float), np.asarray(q, float)
    keep = np.ones(len(q), bool) if not np.isfinite(ratio) else np.asarray(r_q) < ratio * np.asarray(r_start)
    move = np.where(keep[:, None], q - start, 0.0)
    d = np.hypot(move[:, 0], move[:, 1])
    return start + move * np.minimum(1.0, radius / np.maximum(d, 1e-12))[:, None]


def locate_eye_centres(image, landmarks, *, model: EyeModel | None = None, return_candidates: bool = False):
    """Eye centres from an image and its 68 landmarks (Algorithm 5 with kernel-density fusion and
    the confidence gate of the module docstring).

    Parameters
    ----------
    image : (H, W, 3) or (H, W) uint8, or a path
        RGB or gray.
    landmarks : (68, 2) float
        0-based px, iBUG-68 order (only the eye corners 36, 39, 42, 45 are used); points may lie
        off the image (patches there repeat the border).
    model : EyeModel, optional
        Default: :func:`default_eye_model`.
    return_candidates : bool
        Also return the per-scale estimates.

    Returns
    -------
    centres : (2, 2) float64
        ``(x, y)`` px; row 0 the right eye (iBUG 36-41), row 1 the left eye (iBUG 42-47).
    confidence : (2,) float64 in [0, 1]
        Kernel density at the fused estimate of the search (1 when all scales agree) times the
        share of the finest patch explained by its code (``1 - r**2``); near 0 for eyes the
        dictionaries do not explain (occluded, closed, off the image). It is the search's, whether
        or not the gate kept the search's estimate.
    candidates : (2, S, 2) float64, px
        Only with ``return_candidates``: the search's estimate after each scale (before the gate).

    Raises
    ------
    InputError
        Eye corners less than 1 px apart, or a model of the wrong type.
    ShapeError
        Landmarks not (68, 2) finite, or a bad image array.
    """
    model = default_eye_model() if model is None else model
    if not isinstance(model, EyeModel):
        raise InputError(f"model: expected an EyeModel, got {type(model).__name__}")
    lm = check_array("landmarks", landmarks, (68, 2))
    frames = [_eye_frame(lm, e) for e in range(2)]
    from ..imageio import load_image

    image = load_image(image)
    box = _reach(model, frames, image.shape[1::-1])     # only the eye regions are converted to gray
    gray = _gray(image, box)
    shift = np.array(box[:2], float)
    q, conf, cand = _locate(model, [_EyeView(gray, np.column_stack([m[:, :2], m[:, 2] - shift])) for m in frames])
    out = np.array([m[:, :2] @ q[e] + m[:, 2] for e, m in enumerate(frames)])
    if not return_candidates:
        return out, conf
    return out, conf, np.array([cand[e] @ m[:, :2].T + m[:, 2] for e, m in enumerate(frames)])


def timm_barth_centres(image, landmarks, *, spacing: float = 0.6, margin: float = 1.5) -> np.ndarray:
    """Eye centres by Timm and Barth's gradient method (VISAPP 2011), a baseline.

    In each eye's normalised frame (sampled ``spacing`` normalised px apart), the centre is the
    candidate ``c`` maximising ``w(c) * mean_i max(0, d_i . g_i)^2`` over the strong gradients
    ``g_i`` (magnitude above mean + 0.3 sd), with ``d_i`` the unit vector from ``c`` to gradient
    point ``i`` and ``w`` the inverted, smoothed intensity. Candidates lie inside the eye contour
    of the landmarks grown by ``margin`` normalised px.

    Returns
    -------
    (2, 2) float64 px, :data:`EYE_ORDER`.
    """
    import cv2

    gray = _gray(image)
    lm = check_array("landmarks", landmarks, (68, 2))
    half = np.array([16.0, 10.0])
    shape = tuple(int(v) for v in np.round(2 * half[::-1] / spacing) + 1)
    mid = np.array([(shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0])      # sample of the frame origin
    grid = np.stack(np.meshgrid(np.arange(shape[1]), np.arange(shape[0])), -1).reshape(-1, 2).astype(float)
    wimg_sigma = 1.0
    out = np.empty((2, 2))
    for e in range(2):
        m = eye_frame(lm, e)
        view = _EyeView(gray, m)
        img = view.patch((0.0, 0.0), spacing, shape).astype(np.float64)
        gy, gx = np.gradient(img)
        mag = np.hypot(gx, gy)
        strong = mag > mag.mean() + 0.3 * mag.std()
        pts = np.argwhere(strong)[:, ::-1].astype(float)          # (x, y) samples
        g = np.column_stack([gx[strong], gy[strong]]) / mag[strong][:, None]
        poly = _to_frame(m, lm[_CONTOURS[e]])                      # normalised px
        ctr = poly.mean(0)
        rad = np.linalg.norm(poly - ctr, axis=1, keepdims=True)
        grown = (ctr + (poly - ctr) * (1 + margin / np.maximum(rad, 1e-9))) / spacing + mid
        inside = np.zeros(shape, np.uint8)
        cv2.fillPoly(inside, [np.round(grown * 16).astype(np.int32)], 1, shift=4)
        cand = grid[inside.ravel() > 0]
        if len(cand) == 0 or len(pts) == 0:
            best_q = ctr
        else:
            dvec = pts[None] - cand[:, None]
            dn = np.linalg.norm(dvec, axis=2)
            dot = np.einsum("cgk,gk->cg", dvec, g) / np.where(dn > 0, dn, 1.0)
            score = np.mean(np.maximum(dot, 0.0) ** 2, axis=1)
            wimg = 255.0 - cv2.GaussianBlur(img.astype(np.float32), (0, 0), wimg_sigma)
            score *= wimg[cand[:, 1].astype(int), cand[:, 0].astype(int)]
            best_q = (cand[int(np.argmax(score))] - mid) * spacing
        out[e] = m[:, :2] @ best_q + m[:, 2]
    return out


def d_eye(estimated, truth) -> float:
    """Eq. 2.37: ``max(d_l, d_r) / ||C_l - C_r||`` for ``(2, 2)`` estimated and true centres."""
    est = check_array("estimated", estimated, (2, 2), finite=False)
    tru = check_array("truth", truth, (2, 2))
    if not np.all(np.isfinite(est)):
        return float("inf")
    return float(np.max(np.linalg.norm(est - tru, axis=1)) / np.linalg.norm(tru[0] - tru[1]))
