"""Expression editing in video (thesis 4.3-4.4, Figs. 4.5-4.9): magnify, suppress, replace, identity change.

Pipeline (Fig. 4.5), given a video fit (one identity, per-frame expression and camera,
:func:`facegeo.fit.fit_video`)::

    edits -> desired expressions beta'_t (Eq. 4.25, Fig. 4.8) and identity gamma' (Fig. 4.9)
    -> DTW (facegeo.video.dtw) picks a source frame j(t) for each edited output frame t
    -> residual expression flow (Eq. 4.24): backward map from frame j's fitted mesh in its pose to
       the desired mesh in frame t's pose (facegeo.flow.backward_map)
    -> boundary correction: optical flow frame t -> frame j outside the face, joined with the face
       map across a band by moving least squares (facegeo.flow.boundary.blend_face_map)
    -> the warp limited to ``max_warp`` beyond the optical flow (facegeo.flow.boundary.limit_displacement)
    -> frame j warped; the face region and its band pasted into frame t with Poisson's seam
       correction (membrane_blend on a coarse grid, or facegeo.imageops.blend.poisson_blend exactly),
       in a window around the region and the blending band

DTW runs separately on every maximal run of edited frames (frames whose desired expression or
identity differs from the fit) that holds a face and no scene cut; the run's first and last
frames are pinned to themselves, so an edit joins the untouched frames around it without a jump,
and the source frame always comes from the same shot, near the output frame (the thesis: "close-by
neighbourhood within the same video"). Frames that are not edited, and frames without a face,
are copied unchanged (the latter are listed in the report).

With the lips given (``lips=lip_vertices(definition)``, as ``facegeo edit-video`` does), a
frame whose source is another frame takes only its mouth from that source (the teeth it may not
show itself) and the rest of the face from its own warp: resampling a whole other frame costs
more than it brings (``docs/video_edit/README.md``, "Edits against a fairer truth"); and the
mouth's hole between the desired inner lips is mapped as teeth fixed to the head
(:func:`rigid_mouth_map`), so a suppressed smile's lips slide over the teeth instead of
squeezing them. The source's mouth is first registered onto the frame's own warp
(:func:`register_mouth`: a video fit places each frame's mesh a pixel or so off, differently in
every frame, which the frame's own warp does not see but another frame's mouth does) and is
taken only where it then agrees with it on the lips and the skin around them (``mouth_tolerance``).

The compositing region is not a per-frame graph cut (as in the photo transfer,
:mod:`facegeo.apps.transfer`): a cut chosen anew on every frame moves from frame to frame and
flickers. It is the region where the warp differs from the optical flow: the hull of the
projected source and desired meshes grown by the blending band, which follows the fitted head
smoothly because the fit does.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, ShapeError
from ..validate import check_array
from ..video.io import parse_frame_span

__all__ = ["Magnify", "Replace", "ChangeIdentity", "EditResult", "desired_expressions", "desired_identity",
           "neutral_expression", "edited_runs", "fill_face_map", "membrane_blend", "BLENDS", "choose_source_frames", "synthesize_frame", "edit_video",
           "MAX_WARP", "BAND", "REACH", "POSE_WEIGHT", "OWN_MARGIN", "MOUTH_REACH", "mouth_weight",
           "MOUTH_SHIFT", "MOUTH_GAIN", "MOUTH_MOTION", "MOUTH_TOLERANCE", "register_mouth", "mouth_ring",
           "rigid_mouth_map", "lip_vertices", "MEMBRANE_COARSE", "SegmentedFit", "fit_shots",
           "write_intermediates", "EditPlan", "ChunkResult", "plan_edit", "synthesize_chunk", "assemble_edit",
           "edits_from_options"]

MAX_WARP = 0.1
"""Largest residual displacement (fraction of the projected face width) beyond the optical flow
between the output frame and its source frame; larger residuals are clamped (thesis 4.4:
"we limit the amount of maximal warp")."""

BAND = 0.12
"""Width of the band (fraction of the projected face width) over which the face map is joined
to the optical flow outside the face (:func:`facegeo.flow.boundary.blend_face_map`)."""

POSE_WEIGHT = 3.0
"""Weight (per radian of yaw, pitch and roll) of the head-pose difference in the DTW distance:
the expression coefficients alone (the thesis's distance, ``pose_weight=0``) may pick a source
frame turned the other way, whose far cheek the warp must then invent."""

OWN_MARGIN = np.inf
"""See :func:`choose_source_frames`: a DTW source is kept where its distance to the desired
expression (and pose) is below this multiple of the frame's own distance; elsewhere the frame
is warped from itself."""

MOUTH_REACH = 0.08
"""With ``mouth`` vertices (:func:`edit_video`): how far (fraction of the projected face width)
the region taken from the DTW source reaches beyond the hull of the desired mouth; the frame's
own warp fills the rest of the face, the two joined by a soft ramp as wide as the reach."""

MOUTH_SHIFT = 0.02
"""Largest shift (fraction of the projected face width) by which the mouth taken from a DTW source
is registered onto the frame's own warp (:func:`register_mouth`; 0: not registered). A video fit
places each frame's mesh with an error of about a pixel that differs from frame to frame (the
pose and the landmarks' noise): the frame's own warp moves with its own mesh and does not see
it, but a mouth from another frame lands off by the difference of the two errors."""

MOUTH_GAIN = 0.25
"""The registration of :func:`register_mouth` is kept only where it removes at least this
fraction of the RMS difference on the ring: an error of the fit (a video fit's mouth lands off
by a pixel) explains much of the difference, while the appearance of another frame (with exact
meshes) is not a matter of position and a shift would only trade one difference for another."""

MOUTH_MOTION = "affine"
"""How :func:`register_mouth` lays the DTW mouth onto the frame's own warp: ``"affine"`` (a shift
and a linear term: the fit's errors of scale and rotation too) or ``"translation"``."""

MOUTH_TOLERANCE = 0.25
"""Largest RMS difference between the registered DTW mouth and the frame's own warp on the lips
and the skin around them (:func:`mouth_ring`), as a fraction of the contrast there (the standard
deviation of the own warp's grey levels over the ring), at which the mouth is still taken from
the DTW source; above it the frame keeps its own mouth (``inf``: always the DTW source's). A
safety net for a source that does not show the same face (a blink, an occlusion, a bad frame):
on the validation scenes the registered mouths differ by 0.04-0.12 of the contrast."""

REACH = 0.12
"""How far (fraction of the projected face width) the compositing region reaches beyond the hull
of the desired face and of the frame's own fitted face."""


# --------------------------------------------------------------------------- edits

def _frame_range(frames, n: int, what: str) -> tuple[int, int]:
    """``(a, b)`` half-open frame range checked against ``n`` frames (None: the whole clip)."""
    if frames is None:
        return 0, n
    try:
        a, b = (int(v) for v in frames)
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected a frame range (start, stop), got {frames!r}") from None
    if not 0 <= a < b <= n:
        raise InputError(f"{what}: frames {a}:{b} are outside the video ({n} frames: 0:{n})")
    return a, b


def _ramp_weights(a: int, b: int, n: int, ramp: int) -> np.ndarray:
    """``(n,)`` weights: 0 outside ``[a, b)``, 1 inside, raised-cosine ramps of ``ramp`` frames inside both ends."""
    w = np.zeros(n)
    t = np.arange(a, b)
    if ramp <= 0:
        w[a:b] = 1.0
        return w
    ends = []
    if a > 0:
        ends.append(t - a + 1)        # rises from the range's start ...
    if b < n:
        ends.append(b - t)            # ... and falls to its end, where the clip goes on
    if not ends:
        w[a:b] = 1.0
        return w
    u = np.minimum(np.minimum.reduce(ends) / (ramp + 1.0), 1.0)
    w[a:b] = 0.5 - 0.5 * np.cos(np.pi * u)
    return w


@dataclass(frozen=True)
class Magnify:
    """Scale the expression about a reference one (Eq. 4.25): ``beta' = beta0 + alpha (beta - beta0)``.

    ``alpha > 1`` exaggerates, ``alpha < 1`` suppresses (0: the reference). Over ``frames``
    (half-open ``(start, stop)``; None: the whole clip) with raised-cosine ramps of ``ramp`` frames
    inside the range's ends (where the clip goes on beyond them), so the effective factor moves
    smoothly from 1 to ``alpha``; frames outside the range are not changed.

    ``reference`` is ``beta0``: ``"neutral"`` (the model's neutral expression, as the thesis),
    ``"ends"`` (the mean fitted expression of the frames just outside the range: the person's
    resting face in this clip, so only what the range adds to it is scaled), or a frame index
    (that frame's fitted expression). Default (None): ``"ends"`` for a range that the clip
    continues beyond, ``"neutral"`` for the whole clip. A fitted face at rest is rarely the
    model's neutral exactly (on franck.webm the mixture weights of a resting face put 20-40 % on
    other expressions), and scaling that offset distorts frames that show no expression.
    """

    alpha: float
    frames: tuple | None = None
    ramp: int = 8
    reference: object = None

    def _beta0(self, a: int, b: int, n: int, neutral: np.ndarray, original: np.ndarray) -> np.ndarray:
        ref = self.reference
        if ref is None:
            ref = "ends" if (a > 0 or b < n) else "neutral"
        if isinstance(ref, str):
            if ref == "neutral":
                return neutral
            if ref == "ends":
                ends = [k for k in (a - 1, b) if 0 <= k < n]
                return original[ends].mean(0) if ends else neutral
            raise InputError(f"Magnify: reference must be 'neutral', 'ends' or a frame index, got {ref!r}")
        k = int(ref)
        if not 0 <= k < n:
            raise InputError(f"Magnify: reference frame {k} is outside the video ({n} frames: 0:{n})")
        return original[k]

    def apply(self, expressions: np.ndarray, neutral: np.ndarray, original: np.ndarray) -> np.ndarray:
        """``(F, E)`` edited ``expressions`` (``neutral`` ``(E,)`` the model's, ``original`` the fit's)."""
        if not np.isfinite(self.alpha):
            raise InputError(f"Magnify: alpha must be finite, got {self.alpha}")
        n = len(expressions)
        a, b = _frame_range(self.frames, n, "Magnify")
        beta0 = self._beta0(a, b, n, neutral, original)
        w = _ramp_weights(a, b, n, int(self.ramp))[:, None]
        factor = 1.0 + w * (float(self.alpha) - 1.0)
        out = expressions.copy()
        out[a:b] = beta0 + factor[a:b] * (expressions[a:b] - beta0)
        return out


def Suppress(alpha: float, frames=None, ramp: int = 8, reference=None) -> Magnify:
    """:class:`Magnify` with ``alpha < 1`` (a readable name for ``--suppress``)."""
    return Magnify(alpha, frames, ramp, reference)


@dataclass(frozen=True)
class Replace:
    """Replace a section by interpolation toward a chosen frame's expression at its centre (Fig. 4.8).

    The frames ``frames = (start, stop)`` (half-open) get expressions interpolated linearly from
    the frame before the section to frame ``with_frame``'s expression (of the fit) at the
    section's centre, and from there to the frame after the section.
    """

    frames: tuple
    with_frame: int

    def apply(self, expressions: np.ndarray, neutral: np.ndarray, original: np.ndarray) -> np.ndarray:
        n = len(expressions)
        a, b = _frame_range(self.frames, n, "Replace")
        k = int(self.with_frame)
        if not 0 <= k < n:
            raise InputError(f"Replace: with_frame {k} is outside the video ({n} frames: 0:{n})")
        lo, hi = max(a - 1, 0), min(b, n - 1)           # the expressions kept at both ends
        centre = 0.5 * (a + b - 1)
        out = expressions.copy()
        for t in range(a, b):
            if t <= centre:
                s = 1.0 if centre == lo else (t - lo) / (centre - lo)
                out[t] = (1 - s) * expressions[lo] + s * original[k]
            else:
                s = 1.0 if hi == centre else (hi - t) / (hi - centre)
                out[t] = (1 - s) * expressions[hi] + s * original[k]
        return out


@dataclass(frozen=True)
class ChangeIdentity:
    """Move the identity toward another (Fig. 4.9): ``gamma' = gamma + amount (gamma_g - gamma)``.

    ``identity`` is a corpus identity name (``"id07"``: its neutral mesh fitted in the model's
    identity space, :func:`facegeo.fit.identity_from_mesh`) or ``(I,)`` identity coefficients.
    """

    identity: object
    amount: float = 0.5

    def target(self, fit, model=None) -> np.ndarray:
        """``(I,)`` the guiding identity's coefficients."""
        if isinstance(self.identity, str):
            from ..corpus import Corpus
            from ..fit import identity_from_mesh

            model = model if model is not None else getattr(fit, "model", None)
            if model is None:
                raise InputError("ChangeIdentity: a named identity needs the fit's model (fit.model or model=)")
            corpus = Corpus.load()
            if self.identity not in corpus.identities:
                raise InputError(f"ChangeIdentity: unknown corpus identity {self.identity!r}; "
                                 f"known: {', '.join(corpus.identities)}")
            return np.asarray(identity_from_mesh(model, corpus.vertices(self.identity, "neutral")), float)
        g = np.asarray(self.identity, float)
        return check_array("identity", g, np.shape(fit.identity))


def neutral_expression(fit) -> np.ndarray:
    """``(E,)`` the neutral expression ``beta0`` of Eq. 4.25 for ``fit``'s model.

    Mixture fits: the weights of the neutral model alone (neutral first). Tensor fits: the
    tensor's neutral training expression (``fit.model.neutral_coefficients``).
    """
    e = np.asarray(fit.expressions).shape[1]
    if fit.kind == "mixture":
        beta0 = np.zeros(e)
        beta0[0] = 1.0
        return beta0
    model = getattr(fit, "model", None)
    if model is None or not hasattr(model, "neutral_coefficients"):
        raise InputError("neutral_expression: the tensor fit keeps no model with neutral_coefficients; pass neutral=")
    return np.asarray(model.neutral_coefficients, float)


def desired_expressions(fit, edits, *, neutral=None) -> np.ndarray:
    """``(F, E)`` float64 expression coefficients after the expression edits, applied in order.

    Parameters
    ----------
    fit : VideoFitResult (``expressions (F, E)``, ``kind``)
    edits : sequence of :class:`Magnify` / :class:`Replace` / :class:`ChangeIdentity`
        Identity edits do not change expressions (see :func:`desired_identity`).
    neutral : (E,) float, optional
        ``beta0`` of Eq. 4.25 (default :func:`neutral_expression`).
    """
    original = check_array("fit.expressions", fit.expressions, (None, None))
    beta0 = None
    out = original.copy()
    for edit in edits:
        if isinstance(edit, ChangeIdentity):
            continue
        if not hasattr(edit, "apply"):
            raise InputError(f"edits: expected Magnify, Replace or ChangeIdentity, got {type(edit).__name__}")
        if beta0 is None:
            beta0 = neutral_expression(fit) if neutral is None else check_array("neutral", neutral, (original.shape[1],))
        out = edit.apply(out, beta0, original)
    return out


def desired_identity(fit, edits, *, model=None) -> np.ndarray:
    """``(I,)`` identity coefficients after the :class:`ChangeIdentity` edits, applied in order."""
    gamma = np.asarray(fit.identity, float).copy()
    for edit in edits:
        if isinstance(edit, ChangeIdentity):
            gamma = gamma + float(edit.amount) * (edit.target(fit, model) - gamma)
    return gamma


# --------------------------------------------------------------------------- source frames

def edited_runs(edited, breaks=()) -> list[tuple[int, int]]:
    """Maximal half-open runs ``(a, b)`` of True in ``edited (F,)`` bool, split before each frame of ``breaks``."""
    e = np.asarray(edited, bool)
    cut = np.zeros(len(e) + 1, bool)
    for c in breaks:
        if 0 < int(c) < len(e):
            cut[int(c)] = True
    runs, start = [], None
    for t in range(len(e) + 1):
        if start is not None and (t == len(e) or not e[t] or cut[t]):
            runs.append((start, t))
            start = None
        if t < len(e) and e[t] and start is None:
            start = t
    return runs


def choose_source_frames(desired, source, runs, *, dtw: bool = True, poses=None,
                         pose_weight: float = POSE_WEIGHT, own_margin: float = OWN_MARGIN) -> np.ndarray:
    """``(F,)`` int source frame of every output frame: itself outside ``runs``, DTW within each run.

    Parameters
    ----------
    desired, source : (F, E) float, the desired and the fitted expressions
    runs : list of (a, b), see :func:`edited_runs`
    dtw : bool
        False: every frame is its own source (the "expression flow alone" baseline).
    poses : (F, 3) float, radians, optional
        Per-frame (yaw, pitch, roll); with ``pose_weight > 0`` the DTW distance becomes
        ``sqrt(|beta'_i - beta_j|^2 + pose_weight^2 |pose_i - pose_j|^2)`` (:data:`POSE_WEIGHT`).
    pose_weight : float, per radian
    own_margin : float, >= 0
        After DTW, an output frame keeps its DTW source ``j`` only where that source's distance
        (expression and pose, as in DTW) is below ``own_margin`` times the frame's own expression
        distance ``|beta'_t - beta_t|`` (the frame itself needs no change of pose); elsewhere the
        frame is its own source (:data:`OWN_MARGIN`; ``inf``: DTW's choice everywhere, as the thesis).
    """
    from ..video.dtw import source_frames

    index = np.arange(len(source))
    if not dtw:
        return index
    use_pose = poses is not None and pose_weight > 0
    margin = float(own_margin)
    if not margin >= 0:
        raise InputError(f"own_margin: expected a value >= 0 (inf: DTW everywhere), got {own_margin!r}")
    for a, b in runs:
        d, s = desired[a:b], source[a:b]
        if use_pose:
            p = float(pose_weight) * np.asarray(poses, float)[a:b]
            d, s = np.c_[d, p], np.c_[s, p]
        j = source_frames(d, s)
        if np.isfinite(margin):
            k = np.arange(b - a)
            other = np.linalg.norm(d - s[j], axis=1)
            own = np.linalg.norm(desired[a:b] - source[a:b], axis=1)
            j = np.where(other < margin * own, j, k)
        index[a:b] = a + j
    return index


# --------------------------------------------------------------------------- synthesis

def _hull_mask(points, size, grow: float) -> np.ndarray:
    """``(H, W)`` bool convex hull of ``points (n, 2)`` px grown by ``grow`` px."""
    import cv2

    h, w = size
    hull = cv2.convexHull(np.round(points[:, :2]).astype(np.int32))
    mask = cv2.fillConvexPoly(np.zeros((h, w), np.uint8), hull, 1)
    r = max(1, int(round(grow)))
    return cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0


def lip_vertices(definition) -> np.ndarray:
    """``(20,)`` int64 vertex ids of landmarks 48-67 (outer, then inner lips) of a LandmarkDefinition:
    the ``lips`` of :func:`edit_video`."""
    return np.asarray(definition.inner, np.int64)[48 - 17:68 - 17].copy()


def mouth_weight(mouth_points, size, reach: float) -> tuple[tuple[slice, slice], np.ndarray]:
    """Where the DTW source supplies the mouth: ``(window, weight)``, weight ``(h', w')`` float32 in [0, 1].

    1 on the convex hull of ``mouth_points (k, 2)`` px (the desired mouth in the output frame),
    falling to 0 over ``reach`` px beyond it (a raised-cosine ramp of the distance to the hull);
    ``window`` (rows, cols) holds every pixel of weight > 0.
    """
    import cv2

    pts = np.asarray(mouth_points, float)[:, :2]
    r = max(float(reach), 1.0)
    win = _window(pts.min(0) - r - 1, pts.max(0) + r + 1, size)
    off = np.array([win[1].start, win[0].start], float)
    hull = cv2.convexHull(np.round(pts - off).astype(np.int32))
    inside = cv2.fillConvexPoly(np.zeros(_shape_of(win), np.uint8), hull, 1)
    dist = cv2.distanceTransform(1 - inside, cv2.DIST_L2, 5)
    weight = 0.5 + 0.5 * np.cos(np.pi * np.clip(dist / r, 0.0, 1.0))
    return win, weight.astype(np.float32)


def mouth_ring(dst, lips, offset, weight, valid) -> np.ndarray:
    """``(h', w')`` bool: where the frame's own warp is the reference for the DTW mouth.

    The pixels of weight > 0 (:func:`mouth_weight`) where the source's map is valid, outside the
    desired inner-lip polygon (landmarks 60-67, ``dst[lips[12:]]`` px, grown by 2 px): the lips and
    the skin around them, which the frame's own warp shows as well as any source; between the
    inner lips (the teeth) only the source can be right. ``offset``: the window's corner (x, y) px.
    """
    import cv2

    inner = np.asarray(lips, np.int64)[12:]
    poly = np.round(np.asarray(dst, float)[inner, :2] - np.asarray(offset, float)).astype(np.int32)
    hole = cv2.fillPoly(np.zeros(weight.shape, np.uint8), [poly], 1)
    hole = cv2.dilate(hole, np.ones((5, 5), np.uint8)) > 0
    return (weight > 0) & valid & ~hole


def register_mouth(source, face_map, valid, reference, ring, *, limit: float, iterations: int = 5,
                   motion: str = "translation", gain: float = 0.0) -> tuple[np.ndarray, float, float, np.ndarray]:
    """The displacement of the source positions that best lays the warped DTW mouth onto the frame's own warp.

    Lucas-Kanade (Gauss-Newton) in the displacement ``d`` of the source positions: the
    least-squares ``d`` of ``source(face_map + d) - reference`` over ``ring`` (all three
    channels; gradients of the warped source by Sobel), ``d`` a translation or an affine field
    about the ring's centre (``motion``); a few iterations from 0, ``|d|`` kept within ``limit``
    on the ring. Kept only if it lowers the RMS difference by at least the fraction ``gain``
    (else 0). The frame's own warp is the reference because it moves with the frame's own fitted
    mesh: what the registration removes is the difference between the two frames' fitting errors.

    Parameters
    ----------
    source : (H, W, 3) uint8, the DTW source frame
    face_map : (h', w', 2) float32, absolute source (x, y) px of the window's pixels; valid : (h', w') bool
    reference : (h', w', 3) uint8, the frame's own synthesis in the window
    ring : (h', w') bool, the pixels compared (:func:`mouth_ring`)
    limit : float, px; iterations : int
    motion : {"translation", "affine"}
        ``affine``: also a linear term ``B (x - c)`` about the ring's centre ``c`` (``B`` 2 x 2).
    gain : float in [0, 1), the least fraction of the RMS difference the registration must remove

    Returns
    -------
    shift : (h', w', 2) float32, (x, y) px to add to the source positions (constant for a translation)
    before, after : float, RMS grey levels over ``ring`` without and with the shift
    warped : (h', w', 3) float32, ``source`` sampled at ``face_map + shift`` (whole grey levels)
    """
    import cv2

    from ..imageops.warp import warp

    if motion not in ("translation", "affine"):
        raise InputError(f"motion: expected 'translation' or 'affine', got {motion!r}")
    ref = reference.astype(np.float32)[ring]
    sample = lambda d: warp(source, np.where(valid[..., None], face_map + d, -1.0).astype(np.float32, copy=False),
                            border="replicate").astype(np.float32)
    rms = lambda img: float(np.sqrt(np.mean((img[ring] - ref) ** 2)))
    hh, ww = ring.shape
    zero = np.zeros((hh, ww, 2), np.float32)
    img = sample(zero)
    before = rms(img)
    if int(ring.sum()) < 16 or limit <= 0:
        return zero, before, before, img
    first = img
    ys, xs = np.nonzero(ring)
    cx, cy = xs.mean(), ys.mean()
    gy_, gx_ = np.mgrid[0:hh, 0:ww].astype(np.float32)
    rel = np.stack([gx_ - cx, gy_ - cy], -1)
    p = np.zeros(6 if motion == "affine" else 2)
    field = lambda q: (q[:2] + (rel @ q[2:].reshape(2, 2).T if len(q) == 6 else 0.0)).astype(np.float32) \
        * np.ones((hh, ww, 1), np.float32)
    d = zero
    for _ in range(int(iterations)):
        gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)[ring]      # (k, 3)
        gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)[ring]
        jac = np.empty(gx.shape + (len(p),))                                   # (k, 3, 2 or 6) float64
        jac[..., 0], jac[..., 1] = gx, gy
        if len(p) == 6:
            rx, ry = (xs - cx)[:, None], (ys - cy)[:, None]
            for c, (g, r) in enumerate(((gx, rx), (gx, ry), (gy, rx), (gy, ry)), 2):
                np.multiply(g, r, out=jac[..., c])
        jac = jac.reshape(-1, len(p))
        r = (img[ring] - ref).ravel()
        a = jac.T @ jac
        if np.linalg.cond(a) > 1e8:
            break
        step = -np.linalg.solve(a, jac.T @ r)
        p = p + step
        d = field(p)
        big = float(np.abs(d[ring]).max()) if ring.any() else 0.0
        if big > limit:
            p *= limit / big
            d = field(p)
        img = sample(d)
        if float(np.abs(step[:2]).max()) < 0.02:
            break
    after = rms(img)
    return (d, before, after, img) if after < (1.0 - gain) * before else (zero, before, before, first)


def _mouth_maps(src, dst, own, faces, lips, reach: float, backend: str, size, *, defer: bool = False):
    """The geometry of :func:`_mouth_from_source` (meshes only, no image): ``(win, weight, offset,
    face_map, valid)``, the map in absolute source coordinates (holes filled, the teeth rigid).
    ``defer``: a function of no arguments that returns it, the face map drawn already and the
    rest (hole filling, rigid teeth) left to the call."""
    width = max(float(np.ptp(dst[:, 0])), 1.0)
    win, wgt = mouth_weight(dst[lips], size, reach * width)
    off = np.array([win[1].start, win[0].start], np.float32)
    with _triangles_near(src, dst, faces, win) as (near, extent):
        drawn = _window_face_map(src, dst, near, size, win, backend, extent=extent, defer=True, defer_cpu=defer)

    def finish():
        face_map, valid = rigid_mouth_map(*drawn(), src, dst, own, lips, off, size)
        return win, wgt, off, face_map + off, valid

    return finish if defer else finish()


def _mouth_from_source(image, source, src, dst, own, faces, lips, reach: float, backend: str, *,
                       shift: float = MOUTH_SHIFT, tolerance: float = MOUTH_TOLERANCE,
                       maps=None) -> tuple[np.ndarray, dict]:
    """``image`` (the frame's own synthesis) with the mouth replaced by ``source`` warped to the desired mouth.

    In the window of :func:`mouth_weight` (``reach`` a fraction of the desired face's width) the
    face map from ``src`` to ``dst`` (holes filled, the teeth rigid: :func:`rigid_mouth_map`)
    resamples ``source``, registered onto ``image`` by :func:`register_mouth` (a shift of at most
    ``shift`` times the face width); the result enters ``image`` by the mouth weight, only where
    the map is valid, and only if it then differs from ``image`` on :func:`mouth_ring` by at most
    ``tolerance`` times the ring's contrast, RMS (else ``image`` is returned: the frame keeps its
    own mouth). No optical flow is needed: the window lies inside the face.

    Returns
    -------
    image : (H, W, 3) uint8
    info : dict, ``shift`` ((x, y) px, the mean over the ring), ``rms_before`` / ``rms_after``
        (grey levels on the ring, without / with the registration), ``contrast`` (standard
        deviation of ``image``'s grey levels there), ``used`` (bool: the DTW mouth was taken)

    ``maps``: :func:`_mouth_maps` of the same arguments (or its deferred form), if already made (the
    chunk loop draws them before handing the frame to its compositing thread).
    """
    h, w = image.shape[:2]
    width = max(float(np.ptp(dst[:, 0])), 1.0)
    if maps is None:
        maps = _mouth_maps(src, dst, own, faces, lips, reach, backend, (h, w))
    win, wgt, off, face_map, valid = maps() if callable(maps) else maps
    ring = mouth_ring(dst, lips, off, wgt, valid)
    d, before, after, warped = register_mouth(source, face_map, valid, image[win], ring,
                                              limit=float(shift) * width, motion=MOUTH_MOTION, gain=MOUTH_GAIN)
    contrast = float(image[win][ring].astype(np.float32).std()) if ring.any() else 0.0
    info = {"shift": d[ring].mean(0).tolist() if ring.any() else [0.0, 0.0], "rms_before": before,
            "rms_after": after, "contrast": contrast, "used": bool(after <= float(tolerance) * contrast)}
    if not info["used"]:
        return image, info
    a = (wgt * valid)[..., None]
    out = image.copy()
    out[win] = np.clip(np.rint(image[win] + a * (warped - image[win])), 0, 255).astype(np.uint8)
    return out, info


@contextmanager
def _triangles_near(src, dst, faces, win):
    """The triangles that decide the face map on the pixels of a small window ``win``, and where they lie in the source.

    A pixel of ``win`` sees a triangle whose destination bounding box meets ``win``; its source
    position lies in the source bounding box ``extent`` of those triangles, and only triangles
    whose source box meets ``extent`` can hide it there. The map of ``faces[near]`` is thus the
    map of all ``faces`` on ``win`` (up to the GL rasterizer's tie decisions) at a fraction of the
    drawing cost (the mouth: ~2,100 of the 10,628 corpus triangles). A context manager: while it
    is open, the GL pass's edge neighbours of the kept triangles are those of ``faces``
    renumbered (:func:`facegeo.render.glexact.faces_subset`).

    Yields
    ------
    near : (m', 3) int64
    extent : ((2,), (2,)) float, lowest and highest source (x, y) px, or None (nothing meets ``win``:
        ``faces`` itself)
    """
    from ..render import glexact

    lo = np.array([win[1].start, win[0].start], float) - 1.0
    hi = np.array([win[1].stop, win[0].stop], float)
    hit = _boxes_meet(dst, faces, lo, hi)
    if not hit.any():
        yield faces, None
        return
    seen = src[faces[hit].ravel(), :2]
    slo, shi = seen.min(0) - 1.0, seen.max(0) + 1.0
    hit |= _boxes_meet(src, faces, slo, shi)
    with glexact.faces_subset(faces, hit) as near:
        yield near, (slo, shi)


def _boxes_meet(v, faces, lo, hi) -> np.ndarray:
    """``(m,)`` bool: the bounding box of triangle ``faces[i]`` (positions ``v (n, 2+)`` px) meets the box
    ``lo``-``hi`` ((x, y) px): no side of the box has all three corners beyond it (outcodes per vertex)."""
    x, y = v[:, 0], v[:, 1]
    code = ((x < lo[0]) | ((x > hi[0]) << 1) | ((y < lo[1]) << 2) | ((y > hi[1]) << 3)).astype(np.uint8)
    c = code[faces]
    return (c[:, 0] & c[:, 1] & c[:, 2]) == 0


def _window(lo, hi, size) -> tuple[slice, slice]:
    """``(rows, cols)`` slices of the pixels from ``lo`` to ``hi`` ((x, y) px, floored / ceiled), within ``size``."""
    h, w = size
    (x0, y0), (x1, y1) = np.floor(lo), np.ceil(hi)
    return np.s_[int(max(y0, 0)):int(min(y1 + 1, h)), int(max(x0, 0)):int(min(x1 + 1, w))]


def _shape_of(win) -> tuple[int, int]:
    """``(rows, cols)`` of a window from :func:`_window`."""
    return win[0].stop - win[0].start, win[1].stop - win[1].start


_REGION_PAD = 6
"""Pixels (px) around a window that its GL face map also covers, so that holes near the window's edge take
the same nearest valid pixel as on the whole map."""


def _window_face_map(src, dst, faces, size, win, backend: str, extent=None, defer: bool = False,
                     defer_cpu: bool = False):
    """The face backward map (holes filled, :func:`fill_face_map`) on the pixels of ``win``, in ``win``'s coordinates.

    ``(h', w', 2)`` float32 source coordinates relative to the window's corner and ``(h', w')``
    bool validity: the full-frame map cropped and shifted. The exact map is rasterized only in a
    window holding ``win`` and the source face (a surface point outside that lies outside the
    frame, so the map's inside-the-image test is the frame's); the GL map keeps one GL context
    per size, so it is drawn on the whole frame but only inside ``win`` (``region``, grown by
    :data:`_REGION_PAD`). ``extent`` ((x, y) lowest, highest px), optional: where the
    source positions of ``win``'s pixels can lie (default: the source mesh's box). ``defer``: a
    function of no arguments returning the pair, the map drawn already and the hole filling left
    to the call (so that another thread may do it); with ``defer_cpu`` too, the GL map's own CPU
    part (its re-decisions and visibility tests, ``backward_map(defer=True)``).
    """
    from ..flow.expression import map_method
    from ..flow.maps import backward_map

    h, w = size
    method = map_method(backend)
    slo, shi = (src[:, :2].min(0), src[:, :2].max(0)) if extent is None else extent
    map_win = np.s_[0:h, 0:w] if method == "gl" else _window(
        np.minimum([win[1].start, win[0].start], slo - 2),
        np.maximum([win[1].stop - 1, win[0].stop - 1], shi + 2), (h, w))
    map_off = np.array([map_win[1].start, map_win[0].start], float)
    shift = np.r_[map_off, 0.0]
    # GL: only the window (grown by _REGION_PAD for the hole filling's nearest valid pixels) is drawn
    region = np.s_[max(win[0].start - _REGION_PAD, 0):win[0].stop + _REGION_PAD,
                   max(win[1].start - _REGION_PAD, 0):win[1].stop + _REGION_PAD] if method == "gl" else None
    mapped = backward_map(src - shift, dst - shift, faces, _shape_of(map_win), backend=backend, method=method,
                          region=region, defer=bool(defer and defer_cpu))
    inner = np.s_[win[0].start - map_win[0].start:win[0].stop - map_win[0].start,
                  win[1].start - map_win[1].start:win[1].stop - map_win[1].start]
    off = np.array([win[1].start, win[0].start], float)

    def finish():
        face_map, face_valid = mapped() if callable(mapped) else mapped
        filled, filled_valid = fill_face_map(face_map, face_valid)
        return filled[inner] + (map_off - off).astype(np.float32), filled_valid[inner]

    return finish if defer else finish()


@dataclass
class _Clock:
    timings: dict = field(default_factory=dict)
    t: float = field(default_factory=time.perf_counter)

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + now - self.t
        self.t = now


BLENDS = ("membrane", "poisson", "paste")


MEMBRANE_COARSE = 6
"""Grid step (px) of :func:`membrane_blend`'s membrane (it was 4): the membrane solve takes less
than half the time, and the output frames change by a small fraction of a grey level on average
(``python benchmarks/bench_video_edit.py --frames 60 --blend membrane --membrane 4`` measures both)."""


def membrane_blend(source, target, mask, *, coarse: int | None = None) -> np.ndarray:
    """``source`` pasted into ``target`` inside ``mask``, its seam removed by a membrane (Poisson's correction).

    Poisson blending with the source's own gradients as guidance equals the source plus the
    harmonic interpolation, over the mask, of the mismatch ``target - source`` on the mask's
    boundary. The mismatch of two aligned video frames varies slowly (light, a residual of the
    optical flow), so the membrane is solved on a grid ``coarse`` times coarser
    (:func:`facegeo.flow.extend.harmonic_fill`) and upsampled: about ``coarse ** 2`` times
    fewer unknowns than :func:`facegeo.imageops.blend.poisson_blend`.

    Parameters
    ----------
    source, target : (H, W, 3) uint8 RGB, aligned
    mask : (H, W) bool
    coarse : int, >= 1, optional
        Grid step of the membrane (default :data:`MEMBRANE_COARSE`).

    Returns
    -------
    (H, W, 3) uint8
    """
    import cv2

    from ..flow.extend import harmonic_fill

    src = check_array("source", source, (None, None, 3), np.uint8)
    dst = check_array("target", target, src.shape, np.uint8)
    m = check_array("mask", mask, src.shape[:2], np.bool_)
    h, w = m.shape
    if not m.any():
        return dst.copy()
    if not ((src != dst).any(-1) & ~m).any():          # no mismatch outside the mask: the membrane is 0
        return np.where(m[..., None], src, dst)
    diff = dst.astype(np.float32) - src.astype(np.float32)
    s = max(1, int(MEMBRANE_COARSE if coarse is None else coarse))
    wc, hc = max(1, -(-w // s)), max(1, -(-h // s))
    cover = cv2.resize(m.astype(np.float32), (wc, hc), interpolation=cv2.INTER_AREA)
    dc = cv2.resize(np.where(m[..., None], 0, diff), (wc, hc), interpolation=cv2.INTER_AREA)
    outside = cover < 1e-6
    dc = dc / np.maximum(1 - cover, 1e-6)[..., None]    # mean mismatch of the pixels outside the mask
    known = outside.copy()
    known[[0, -1], :] = True                            # the window's edge bounds the membrane
    known[:, [0, -1]] = True
    dc[known & ~outside] = 0.0
    mem = harmonic_fill(dc.astype(np.float64), known, ~known).astype(np.float32)
    up = cv2.resize(mem, (w, h), interpolation=cv2.INTER_LINEAR).reshape(h, w, 3)
    out = np.where(m[..., None], src.astype(np.float32) + up, dst)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def fill_face_map(face_map, face_valid) -> tuple[np.ndarray, np.ndarray]:
    """Give the covered but invalid pixels of a face backward map their nearest valid pixel's displacement.

    Pixels where the desired face is seen but its surface point is hidden, flipped or off the
    image in the source view (slivers at the outline when the head turned, the far side of the
    nose) would otherwise take the optical flow of the background; the displacement of the
    nearest valid pixel keeps them on the face (stretched skin, the best a single source frame
    can give).

    Parameters
    ----------
    face_map : (H, W, 2) float32 backward map (:data:`facegeo.flow.OUTSIDE` where not covered)
    face_valid : (H, W) bool

    Returns
    -------
    face_map : (H, W, 2) float32, face_valid : (H, W) bool (now every covered pixel)
    """
    from scipy.ndimage import distance_transform_edt

    from ..flow.fields import OUTSIDE

    covered = face_map[..., 0] > OUTSIDE / 2
    holes = covered & ~face_valid
    if not holes.any() or not face_valid.any():
        return face_map, face_valid
    h, w = holes.shape
    hy, hx = np.divmod(np.flatnonzero(holes), w)
    # the nearest valid pixels searched in the holes' box grown by _FILL_REACH (a few holes, a
    # small box); the whole covered box where one is farther than that (then a pixel beyond the
    # grown box could be as near)
    r = _FILL_REACH
    win = np.s_[max(hy.min() - r, 0):hy.max() + r + 1, max(hx.min() - r, 0):hx.max() + r + 1]
    dist, (iy, ix) = distance_transform_edt(~face_valid[win], return_indices=True)
    ly, lx = hy - win[0].start, hx - win[1].start
    if not (dist[ly, lx] <= r).all():
        ys, xs = np.nonzero(covered)
        win = np.s_[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
        _, (iy, ix) = distance_transform_edt(~face_valid[win], return_indices=True)
        ly, lx = hy - win[0].start, hx - win[1].start
    ny, nx = iy[ly, lx] + win[0].start, ix[ly, lx] + win[1].start
    out = face_map.copy()
    out[hy, hx, 0] = face_map[ny, nx, 0] + (hx - nx)
    out[hy, hx, 1] = face_map[ny, nx, 1] + (hy - ny)
    return out, face_valid | holes


_FILL_REACH = 8
"""px: :func:`fill_face_map` looks for the holes' nearest valid pixels within this distance of
the holes' box first (the face maps of a video have a few to a few tens of holes next to valid
pixels: 5.3 -> 1.5 ms per map at 360x288, the same result)."""


def rigid_mouth_map(face_map, face_valid, src, dst, own, lips, offset, size) -> tuple[np.ndarray, np.ndarray]:
    """The backward map of the mouth's hole (between the desired inner lips) given by teeth fixed to the head.

    The head's motion from the output frame to the source frame is the affine map (least squares
    over all vertices) from ``own`` (the output frame's fitted mesh, x, y and depth px) to
    ``src``'s image positions: exact for a rigid head under weak perspective, and the identity
    when the source is the frame itself. A pixel inside the desired inner-lip polygon (``dst`` at
    ``lips[12:]``, landmarks 60-67) that the mesh leaves uncovered (``face_valid`` False: the
    hole of a mesh whose lips bound one) is sent through it at the lips' mean depth; where it
    lands inside the source's inner-lip polygon (the source shows the mouth's inside there) it
    takes that position. Elsewhere (the desired mouth opens beyond the source's) the map is kept;
    a mesh with a closed mouth (:func:`facegeo.models.mouth.close_mouth`) covers the hole, so
    nothing changes there (its triangles stretch the mouth's inside between the lips).

    Parameters
    ----------
    face_map : (h', w', 2) float32, face_valid : (h', w') bool
        The face map of a window (coordinates relative to its corner ``offset`` (x, y) px).
    src, dst, own : (n, 3) float, px, the source's fitted, the desired and the output frame's fitted mesh
    lips : (20,) int, vertex ids of landmarks 48-67
    offset : (2,) float, the window's corner; size : (H, W) of the frame

    Returns
    -------
    face_map, face_valid : as given, changed inside the mouth
    """
    import cv2

    inner = np.asarray(lips, np.int64)[12:]
    hh, ww = face_valid.shape
    off = np.asarray(offset, float)
    poly = np.round(dst[inner, :2] - off).astype(np.int32)
    mask = cv2.fillPoly(np.zeros((hh, ww), np.uint8), [poly], 1) > 0
    if not mask.any():
        return face_map, face_valid
    mask &= ~face_valid            # the mesh's own surface (the lips, a closed mouth's triangles) keeps its map
    if not mask.any():
        return face_map, face_valid
    design = np.c_[own, np.ones(len(own))]
    motion, *_ = np.linalg.lstsq(design, src[:, :2], rcond=None)           # (4, 2)
    ys, xs = np.nonzero(mask)
    depth = float(dst[inner, 2].mean())
    q = np.c_[xs + off[0], ys + off[1], np.full(len(xs), depth), np.ones(len(xs))] @ motion
    h, w = size
    opening = cv2.fillPoly(np.zeros((h, w), np.uint8), [np.round(src[inner, :2]).astype(np.int32)], 1) > 0
    qi = np.clip(np.round(q).astype(int), 0, [w - 1, h - 1])
    use = opening[qi[:, 1], qi[:, 0]]
    out_map, out_valid = face_map.copy(), face_valid.copy()
    out_map[ys[use], xs[use]] = (q[use] - off).astype(np.float32)
    out_valid[ys[use], xs[use]] = True
    return out_map, out_valid


_DEFER_FACE_CPU = True
"""Whether the CPU part of the face map (re-decisions, visibility tests) may be left to the compositing
thread too (:func:`synthesize_chunk`), as the mouth map's is. The drawing thread does it itself
(and the mouth map's) whenever the compositing thread is behind, instead of waiting for it, so the
two threads balance on any machine; ``False``: always on the drawing thread. The drawing thread's
own critical path is its CPU plus its waits on the rasterizer (about 25 ms per frame at 360x288):
with the face map's part always on it (``False``) the range bench's threads took 45 / 46 CPU ms
per frame and the drawing thread bounded the wall time."""


class _FrameMaps:
    """The geometry of :func:`synthesize_frame` (meshes only, no image): the window ``win``, its
    corner ``off`` ((x, y) px), the ``hull`` points of the region, the face map (drawn by
    :meth:`make`; :meth:`maps` fills its holes and lays the rigid teeth, once) and the inputs it
    was made from."""

    def __init__(self, win, off, hull, finish, inputs):
        self.win, self.off, self.hull, self.inputs = win, off, hull, inputs
        self._finish, self._maps = finish, None

    @classmethod
    def make(cls, src, dst, own, faces, size, reach, band, backend, lips) -> "_FrameMaps":
        width = max(float(np.ptp(dst[:, 0])), 1.0)
        hull = np.r_[dst[:, :2], own[:, :2]]
        # everything happens in a window holding the region and the blending band (beyond the
        # band the joined map is the optical flow, and nothing outside the region is pasted)
        grow = max(reach, band) * width + 4
        win = _window(hull.min(0) - grow, hull.max(0) + grow, size)
        off = np.array([win[1].start, win[0].start], np.float32)      # maps are absolute: shift to the window
        drawn = _window_face_map(src, dst, faces, size, win, backend, defer=True, defer_cpu=_DEFER_FACE_CPU)

        def finish():
            face_map, face_valid = drawn()
            if lips is not None:
                face_map, face_valid = rigid_mouth_map(face_map, face_valid, src, dst, own, lips, off, size)
            return face_map, face_valid

        return cls(win, off, hull, finish, (src, dst, own, faces, tuple(size), float(reach), float(band), backend,
                                            lips))

    def maps(self) -> tuple[np.ndarray, np.ndarray]:
        """``(h', w', 2)`` float32 face map in window coordinates (holes filled, rigid teeth with
        ``lips``) and ``(h', w')`` bool validity."""
        if self._maps is None:
            self._maps = self._finish()
        return self._maps

    def made_for(self, src, dst, own, faces, size, reach, band, backend, lips) -> bool:
        """Whether these maps were made from these very arrays (``is``) and parameters."""
        s, d, o, f, sz, r, b, bk, lp = self.inputs
        return (s is src and d is dst and o is own and f is faces and lp is lips and sz == tuple(size)
                and r == float(reach) and b == float(band) and bk == backend)


def synthesize_frame(frame, source, src_image_vertices, dst_image_vertices, faces, *, frame_image_vertices=None,
                     same_frame: bool = False, max_warp: float = MAX_WARP, band: float = BAND,
                     reach: float = REACH, blend: str = "membrane",
                     backend: str = "auto", lips=None, clock=None, maps=None) -> tuple[np.ndarray, dict]:
    """One edited output frame: ``source`` warped to the desired face in ``frame``'s pose, pasted into ``frame``.

    Parameters
    ----------
    frame, source : (H, W, 3) uint8 RGB
        The output frame ``t`` and the source frame ``j`` that DTW chose (may be the same frame).
    src_image_vertices : (n, 3) float, px
        The fitted mesh of frame ``j`` projected by frame ``j``'s camera.
    dst_image_vertices : (n, 3) float, px
        The desired mesh (desired expression and identity) projected by frame ``t``'s camera.
    faces : (m, 3) int
    frame_image_vertices : (n, 3) float, px, optional
        The fitted mesh of frame ``t`` in its pose: the compositing region covers it too, so no
        part of the frame's own face is left beside a smaller desired face.
    same_frame : bool
        ``source`` is ``frame`` itself: the optical flow outside the face is the identity (not computed).
    max_warp, band, reach : float
        Fractions of the projected face width, see :data:`MAX_WARP`, :data:`BAND` and :data:`REACH`.
    blend : {"membrane", "poisson", "paste"}
        How the face region enters the frame: :func:`membrane_blend` (the default: Poisson's
        boundary correction on a coarse grid), exact Poisson blending
        (:func:`facegeo.imageops.blend.poisson_blend`, slower), or a hard paste (for comparisons).
    backend : str
        Raster backend of the backward map (:func:`facegeo.flow.backward_map`).
    lips : (20,) int, optional
        Vertex ids of landmarks 48-67: the pixels between the desired inner lips (60-67) whose
        rigid counterpart lies between the source's inner lips are mapped as a surface fixed to
        the head (:func:`rigid_mouth_map`): teeth keep their size while the lips move over them,
        instead of being squeezed or stretched between the lips (a smaller opening shows less of
        the teeth, as a smaller smile does).
    clock : object with ``lap(stage)``, optional
        Collects the stage timings (face_map, optical_flow, boundary, warp, blend).
    maps : _FrameMaps, optional
        The face map of these meshes, if already drawn (the chunk loop of :func:`synthesize_chunk`
        draws it before handing the frame to its compositing thread); used only if it was made from
        the same arrays and parameters (else made here).

    Returns
    -------
    image : (H, W, 3) uint8
    info : dict
        ``clamped`` (fraction of the region's pixels whose warp was limited), ``region`` (pixels
        composited), ``max_residual_px`` (largest residual before the limit).
    """
    from ..flow.boundary import blend_face_map, limit_displacement
    from ..flow.fields import identity_map
    from ..imageops.blend import poisson_blend
    from ..imageops.optflow import optical_flow_map
    from ..imageops.warp import warp

    clock = clock if clock is not None else _Clock()
    h, w = frame.shape[:2]
    if source.shape != frame.shape:
        raise ShapeError(f"source: expected shape {frame.shape} (as frame), got {source.shape}")
    dst = np.asarray(dst_image_vertices, float)
    src = np.asarray(src_image_vertices, float)
    width = max(float(np.ptp(dst[:, 0])), 1.0)
    band_px = band * width
    own = src if same_frame else (dst if frame_image_vertices is None else np.asarray(frame_image_vertices, float))
    made = maps if maps is not None and maps.made_for(src, dst, own, faces, (h, w), reach, band, backend, lips) \
        else _FrameMaps.make(src, dst, own, faces, (h, w), reach, band, backend, lips)
    win, off, hull = made.win, made.off, made.hull
    face_map, face_valid = made.maps()
    clock.lap("face_map")
    outer_w = identity_map(_shape_of(win)) if same_frame else optical_flow_map(frame, source)[win] - off
    clock.lap("optical_flow")
    region_w = _hull_mask(hull - off, _shape_of(win), reach * width)
    full = blend_face_map(face_map, face_valid, outer_w, band=band_px)
    limit = max_warp * width
    gap = full - outer_w
    residual = np.sqrt(gap[..., 0] * gap[..., 0] + gap[..., 1] * gap[..., 1])    # |gap| (as np.linalg.norm, faster)
    full = limit_displacement(full, outer_w, limit) + off
    clock.lap("boundary")
    warped = warp(source, full, border="replicate")
    clock.lap("warp")
    out = frame.copy()
    if blend == "poisson":
        out[win] = poisson_blend(warped, frame[win], region_w)
    elif blend == "membrane":
        out[win] = membrane_blend(warped, frame[win], region_w)
    elif blend == "paste":
        out[win] = np.where(region_w[..., None], warped, frame[win])
    else:
        raise InputError(f"blend: expected one of {', '.join(BLENDS)}, got {blend!r}")
    clock.lap("blend")
    inside = int(region_w.sum())
    info = {"clamped": float((residual[region_w] > limit).sum() / max(inside, 1)), "region": inside,
            "max_residual_px": float(residual[region_w].max()) if inside else 0.0}
    return out, info


def _frame_identities(fit, edits, model) -> np.ndarray:
    """``(F, I)`` desired identity of every frame (a :class:`SegmentedFit`: per segment)."""
    n = len(fit.cameras)
    if isinstance(fit, SegmentedFit):
        rows = [np.broadcast_to(desired_identity(f, edits, model=model), (b - a, len(f.identity)))
                for (a, b), f in zip(fit.ranges, fit.parts)]
        return np.concatenate(rows)
    return np.broadcast_to(desired_identity(fit, edits, model=model), (n, len(np.asarray(fit.identity)))).copy()


class SegmentedFit:
    """Video fits of the shots between scene cuts, seen as one fit of the whole clip.

    :func:`facegeo.fit.fit_video` smooths over all frames it is given, so a clip with cuts is
    fitted shot by shot (:func:`fit_shots`); this joins the results: ``expressions``,
    ``cameras``, ``found`` and ``rms`` concatenated, ``vertices(frame, ...)`` answered by the
    frame's shot, ``identity`` the first shot's (each shot keeps its own: ``parts``).

    Parameters
    ----------
    parts : list of VideoFitResult, one per shot, in order
    ranges : list of (start, stop), the shots' half-open frame ranges (contiguous from 0)
    """

    def __init__(self, parts, ranges):
        if not parts or len(parts) != len(ranges):
            raise InputError("SegmentedFit: one fit per range needed")
        self.parts, self.ranges = list(parts), [tuple(map(int, r)) for r in ranges]
        self.kind = parts[0].kind
        self.model = getattr(parts[0], "model", None)
        self.names = getattr(parts[0], "names", ())
        self.identity = np.asarray(parts[0].identity, float)
        self.expressions = np.concatenate([np.asarray(f.expressions, float) for f in parts])
        self.cameras = tuple(c for f in parts for c in f.cameras)
        self.found = np.concatenate([np.asarray(f.found, bool) for f in parts])
        self.rms = np.concatenate([np.asarray(f.rms, float) for f in parts])
        self.energies = list(parts[0].energies)
        self.segment = np.concatenate([np.full(b - a, k) for k, (a, b) in enumerate(self.ranges)])

    def vertices(self, frame: int, *, identity=None, expression=None) -> np.ndarray:
        """``(n, 3)`` mm mesh of ``frame`` by its shot's fit (keywords as VideoFitResult.vertices)."""
        k = int(self.segment[int(frame)])
        return self.parts[k].vertices(int(frame) - self.ranges[k][0], identity=identity, expression=expression)


def fit_shots(landmarks, model, definition, *, cuts=(), **kwargs):
    """:func:`facegeo.fit.fit_video` of every shot between ``cuts`` (frame indices that start a shot).

    Returns the VideoFitResult itself when there is one shot, else a :class:`SegmentedFit`.
    A shot of fewer than 3 frames, or one without any landmarks, is fitted with its neighbours'
    frames marked lost (``fit_video`` needs 3 frames and one with landmarks), so it is kept unedited.
    """
    from ..fit import fit_video

    lm = np.asarray(landmarks, float)
    n = len(lm)
    edges = [0] + sorted({int(c) for c in cuts if 0 < int(c) < n}) + [n]
    ranges = [(a, b) for a, b in zip(edges[:-1], edges[1:])]
    # merge shots too short to fit alone into the previous one, their landmarks dropped
    merged, blank = [], []
    for a, b in ranges:
        seen = np.isfinite(lm[a:b].reshape(b - a, -1)).all(1).any()
        if merged and (b - a < 3 or not seen):
            merged[-1] = (merged[-1][0], b)
            blank.append((a, b))
        else:
            merged.append((a, b))
    lm = lm.copy()
    for a, b in blank:
        lm[a:b] = np.nan
    parts = [fit_video(lm[a:b], model, definition, **kwargs) for a, b in merged]
    return parts[0] if len(parts) == 1 else SegmentedFit(parts, merged)


@dataclass(frozen=True)
class EditResult:
    """Output of :func:`edit_video`.

    Attributes
    ----------
    frames : (F, H, W, 3) uint8, the edited video (same size and frame count as the input)
    source_index : (F,) int, the source frame each output frame was warped from (itself if unedited)
    desired : (F, E) float, the desired expression coefficients
    identity : (F, I) float, the desired identity coefficients of every frame (one per shot when
        the fit is a :class:`SegmentedFit`)
    report : dict
        ``frames``, ``edited`` (list of frame indices), ``without_face`` (frames kept unedited
        because they have no face), ``runs`` (the DTW runs), ``clamped`` (mean fraction of
        composited pixels whose warp was limited), ``timings`` (stage -> s), ``frames_per_second``;
        with the lips' mouth path: ``mouth_from_source`` / ``mouth_kept_own`` (frames whose DTW
        source supplied the mouth / whose mouth disagreed beyond ``mouth_tolerance`` and stayed
        their own) and ``mouth_shift`` (``[frame, dx, dy]`` px: the registration of each DTW mouth).
    fit : the video fit passed in
    """

    frames: np.ndarray
    source_index: np.ndarray
    desired: np.ndarray
    identity: np.ndarray
    report: dict
    fit: object = None


def _video_frames(video) -> np.ndarray:
    if isinstance(video, (str, bytes)) or hasattr(video, "__fspath__"):
        from ..video.io import read_frames

        return read_frames(video)
    return check_array("video", video, (None, None, None, 3), np.uint8)


def _found_and_cuts(fit, landmarks, n: int) -> tuple[np.ndarray, list]:
    found = np.ones(n, bool) if getattr(fit, "found", None) is None else np.asarray(fit.found, bool).copy()
    cuts = []
    if landmarks is not None:
        lm = getattr(landmarks, "landmarks", landmarks)
        lm = np.asarray(lm, float)
        if lm.shape[:1] != (n,):
            raise ShapeError(f"landmarks: expected {n} frames (as the video), got shape {lm.shape}")
        found &= np.isfinite(lm.reshape(n, -1)).all(1)
        if getattr(landmarks, "found", None) is not None:
            found &= np.asarray(landmarks.found, bool)
        cuts = [int(c) for c in getattr(landmarks, "cuts", ()) or ()]
    return found, cuts


def edit_video(video, fit, edits, *, landmarks=None, faces=None, neutral=None, model=None, dtw: bool = True,
               pose_weight: float = POSE_WEIGHT, own_margin: float = OWN_MARGIN, max_warp: float = MAX_WARP,
               band: float = BAND, reach: float = REACH, blend: str = "membrane", backend: str = "auto",
               lips=None, mouth_reach: float | None = MOUTH_REACH, mouth_shift: float = MOUTH_SHIFT,
               mouth_tolerance: float = MOUTH_TOLERANCE, progress: bool = False) -> EditResult:
    """Edit the expressions (and identity) of a fitted video (thesis Fig. 4.5).

    Parameters
    ----------
    video : (F, H, W, 3) uint8 RGB frames, or a path (read with :func:`facegeo.video.io.read_frames`)
    fit : VideoFitResult
        :func:`facegeo.fit.fit_video` of the video's landmarks: ``identity (I,)``, ``expressions
        (F, E)``, ``cameras`` (F), ``found (F,)``, ``kind``, ``vertices(frame, identity=,
        expression=)`` (mm).
    edits : sequence of :class:`Magnify` / :class:`Replace` / :class:`ChangeIdentity`
    landmarks : (F, 68, 2) float or a Track, optional
        Frames whose landmarks are NaN (or not ``found``) count as without a face; a Track's
        ``cuts`` split the DTW runs (no source frame is taken across a cut).
    faces : (m, 3) int, optional
        The model's triangles (default ``fit.faces``).
    neutral : (E,) float, optional
        ``beta0`` of Eq. 4.25 (default :func:`neutral_expression`).
    model : optional
        The model (for a named :class:`ChangeIdentity`; default ``fit.model``).
    dtw : bool
        False: every frame is warped from itself (the "expression flow alone" baseline).
    pose_weight : float, per radian
        Head-pose term of the DTW distance (:data:`POSE_WEIGHT`; 0: expressions alone, as the thesis).
    own_margin : float
        Where a frame is its own source after all (:func:`choose_source_frames`, :data:`OWN_MARGIN`).
    lips : (20,) int, optional
        Vertex ids of landmarks 48-67 (outer and inner lips, iBUG order). Given: (1) between the
        desired inner lips the source is sampled as teeth fixed to the head
        (:func:`synthesize_frame`), not stretched between the lips; (2) with ``mouth_reach``, a
        frame whose DTW source is another frame takes only its mouth from that source (the teeth
        the frame itself may not show) and the rest of the face from its own warp (the
        expression flow alone, which resamples only what moves), joined by :func:`mouth_weight`.
        None: neither (the whole face from the DTW source, as the thesis).
    mouth_reach : float or None, fraction of the projected face width
        :data:`MOUTH_REACH`; None: the whole face from the DTW source even with ``lips``.
    mouth_shift : float, fraction of the projected face width
        With ``mouth_reach``: the DTW source's mouth is registered onto the frame's own warp by a
        shift of at most this much (:data:`MOUTH_SHIFT`, :func:`register_mouth`; 0: not registered).
    mouth_tolerance : float, fraction of the contrast on the lips and the skin around them
        With ``mouth_reach``: the frame keeps its own mouth where the registered DTW mouth still
        differs from its own warp there by more than this RMS (:data:`MOUTH_TOLERANCE`; ``inf``:
        the DTW mouth always).
    max_warp, band, reach : float
        :data:`MAX_WARP`, :data:`BAND`, :data:`REACH` (fractions of the projected face width).
    blend : {"membrane", "poisson", "paste"}
        See :func:`synthesize_frame`.
    backend : str
        Raster backend of the backward maps.
    progress : bool
        A progress bar on stderr (:func:`facegeo.progress.progress`).

    Returns
    -------
    EditResult
        Frames without a face and frames the edits leave unchanged are the input's, byte for byte.
    """
    from ..progress import progress as progress_bar

    t_start = time.perf_counter()
    frames = _video_frames(video)
    n = len(frames)
    if len(fit.expressions) != n or len(fit.cameras) != n:
        raise ShapeError(f"fit: expected {n} frames (as the video), got {len(fit.expressions)} expressions and "
                         f"{len(fit.cameras)} cameras")
    plan = plan_edit(fit, edits, landmarks=landmarks, faces=faces, neutral=neutral, model=model, dtw=dtw,
                     pose_weight=pose_weight, own_margin=own_margin, max_warp=max_warp, band=band, reach=reach,
                     blend=blend, backend=backend, lips=lips, mouth_reach=mouth_reach, mouth_shift=mouth_shift,
                     mouth_tolerance=mouth_tolerance)
    with progress_bar(total=len(plan.work), desc="edit-video", enabled=progress) as bar:
        part = synthesize_chunk(plan, frames, (0, n), on_frame=lambda: bar.update(1))
    return assemble_edit(plan, [part], time.perf_counter() - t_start, frames=part.frames)


# --------------------------------------------------------------------------- pictures

def _trajectory_axes(expressions: np.ndarray, desired: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both trajectories in the 3 principal directions of the fitted one (Fig. 4.3)."""
    mean = expressions.mean(0)
    _u, _s, vt = np.linalg.svd(expressions - mean, full_matrices=False)
    basis = vt[:3].T
    if basis.shape[1] < 3:
        basis = np.c_[basis, np.zeros((basis.shape[0], 3 - basis.shape[1]))]
    return (expressions - mean) @ basis, (desired - mean) @ basis


def write_intermediates(folder, video, result: EditResult, *, frames=None, fit=None, jpeg: bool = False) -> list:
    """The pictures of an edit in ``folder``: trajectory (Fig. 4.3), energies (Fig. 4.4), DTW (Fig. 4.6), side by side.

    Files: ``trajectory.png`` (the fitted and desired expression trajectories in the fitted one's
    3 principal directions, and the coefficient of largest variance over time),
    ``energies.png`` (``fit.energies``: the total and its terms after each step),
    ``dtw.png`` (the longest DTW run: its path over the distance matrix), and
    ``side_by_side_NNNNNN.png`` (input | output, with the source frame) for ``frames`` (default:
    five frames spread over the edited ones). ``jpeg``: ``.jpg`` (quality 90) instead of PNG.

    Returns
    -------
    list of Path written
    """
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..fileio import atomic_open
    from ..video.dtw import dtw_path
    from ..viz import panel

    fit = fit if fit is not None else result.fit
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    ext = ".jpg" if jpeg else ".png"
    written = []

    def save_figure(fig, name):
        path = out / f"{name}{ext}"
        with atomic_open(path, "wb") as fh:
            fig.savefig(fh, format="jpeg" if jpeg else "png", dpi=100, **({"pil_kwargs": {"quality": 90}} if jpeg else {}))
        plt.close(fig)
        written.append(path)

    def save_image(image, name):
        import cv2

        path = out / f"{name}{ext}"
        ok, buf = cv2.imencode(ext, np.ascontiguousarray(image[..., ::-1]),
                               [cv2.IMWRITE_JPEG_QUALITY, 90] if jpeg else [])
        with atomic_open(path, "wb") as fh:
            fh.write(buf.tobytes())
        written.append(path)

    expressions = np.asarray(fit.expressions, float)
    desired = result.desired
    a, b = _trajectory_axes(expressions, desired)
    fig = plt.figure(figsize=(10, 4))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(*a.T, color="tab:green", label="fitted")
    ax.plot(*b.T, color="tab:blue", label="desired")
    ax.scatter(*a[:1].T, color="k", s=12)
    ax.set_title("expression trajectory (3 principal directions)")
    ax.legend(loc="upper left", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.plot(a[:, 0], color="tab:green", label="fitted")
    ax2.plot(b[:, 0], color="tab:blue", label="desired")
    ax2.plot(a[result.source_index, 0], color="tab:red", lw=0.8, label="source frame (DTW)")
    ax2.set_xlabel("frame")
    ax2.set_ylabel("first principal coefficient")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, "trajectory")

    energies = list(getattr(fit, "energies", []) or [])
    if energies:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        keys = [k for k in ("total", "data", "smooth", "prior") if k in energies[0]]
        for k in keys:      # a term that is still 0 (the fit's start) has no place on a log axis
            ax.plot([e[k] if e[k] > 0 else np.nan for e in energies], marker=".", label=k)
        ax.set_yscale("log")
        ax.set_xlabel("step (camera, contour, identity, expression per iteration)")
        ax.set_ylabel("energy (mm$^2$)")
        ax.set_title("video fit energies after each step")
        ax.legend(fontsize=8)
        fig.tight_layout()
        save_figure(fig, "energies")

    runs = result.report.get("runs", [])
    if runs:
        r0, r1 = max(runs, key=lambda r: r[1] - r[0])
        path, cost = dtw_path(desired[r0:r1], expressions[r0:r1])
        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        ax.imshow(cost, origin="lower", cmap="gray", extent=(r0 - 0.5, r1 - 0.5, r0 - 0.5, r1 - 0.5))
        ax.plot(r0 + path[:, 1], r0 + path[:, 0], color="red", lw=1)
        ax.plot(result.source_index[r0:r1], np.arange(r0, r1), color="yellow", lw=0.8, ls="--")
        ax.set_xlabel("source frame")
        ax.set_ylabel("output frame")
        ax.set_title("DTW path over |desired - source|")
        fig.tight_layout()
        save_figure(fig, "dtw")

    edited = result.report.get("edited", [])
    pick = frames if frames is not None else (
        [edited[int(k)] for k in np.linspace(0, len(edited) - 1, min(5, len(edited)))] if edited else [])
    for t in pick:
        t = int(t)
        j = int(result.source_index[t])
        save_image(panel([video[t], result.frames[t]], [f"input {t}", f"output {t} (from {j})"]),
                   f"side_by_side_{t:06d}")
    return written


# --------------------------------------------------------------------------- plan and chunks

@dataclass(frozen=True)
class EditPlan:
    """The global part of a video edit (:func:`plan_edit`): everything the per-frame synthesis needs.

    Picklable (arrays of a few numbers per frame, the fit and the triangles), so that
    :func:`synthesize_chunk` can run on another process with the frames read from the video file
    there; :meth:`for_chunk` cuts it to what one chunk needs.

    Attributes
    ----------
    fit : the video fit (``cameras``, ``vertices(frame, identity=, expression=)``)
    faces : (m, 3) int, the model's triangles
    index : (F,) int, the source frame of every output frame (itself where not edited)
    desired : (F, E) float, desired expressions; identity : (F, I) float, desired identities
    edited : (F,) bool, frames synthesized (changed and with a face)
    found : (F,) bool, frames with a face; changed : (F,) bool, frames the edits change
    runs : list of (a, b), the DTW runs; cuts : list of int, scene cuts of the track
    dtw : bool
    params : dict, ``max_warp``, ``band``, ``reach``, ``blend``, ``backend`` of :func:`synthesize_frame`
    seconds : float, time the plan took
    meshes : dict or None
        A plan cut to one chunk (:meth:`for_chunk`): ``{"fitted": {k: (n, 3)}, "desired": {t: (n, 3)}}``
        image-space meshes (px) of the frames the chunk needs, and ``fit`` None.

    Notes
    -----
    The fit keeps its model (the per-expression models: tens of MB for the corpus), so a plan
    sent to other processes is first cut to each chunk's meshes (:meth:`for_chunk`: a few MB).
    """

    fit: object
    faces: np.ndarray
    index: np.ndarray
    desired: np.ndarray
    identity: np.ndarray
    edited: np.ndarray
    found: np.ndarray
    changed: np.ndarray
    runs: list
    cuts: list
    dtw: bool
    params: dict
    seconds: float = 0.0
    meshes: dict | None = None

    def _fitted(self, k: int) -> np.ndarray:
        """``(n, 3)`` px frame ``k``'s fitted mesh in its pose."""
        if self.meshes is not None:
            return self.meshes["fitted"][k]
        return self.fit.cameras[k].project(self.fit.vertices(k))

    def _desired(self, t: int) -> np.ndarray:
        """``(n, 3)`` px the desired mesh (expression and identity) of frame ``t`` in frame ``t``'s pose."""
        if self.meshes is not None:
            return self.meshes["desired"][t]
        return self.fit.cameras[t].project(self.fit.vertices(t, identity=self.identity[t],
                                                             expression=self.desired[t]))

    def for_chunk(self, chunk) -> EditPlan:
        """This plan cut to the output frames ``chunk = (a, b)``: the meshes they need computed
        here, the fit dropped (small enough to send to another process per task)."""
        from dataclasses import replace

        a, b = _frame_range(chunk, self.frames, "chunk")
        work = [int(t) for t in np.flatnonzero(self.edited[a:b]) + a]
        fitted = {k: self._fitted(k) for k in sorted({*work, *(int(self.index[t]) for t in work)})}
        desired = {t: self._desired(t) for t in work}
        return replace(self, fit=None, meshes={"fitted": fitted, "desired": desired, "chunk": (a, b)})

    @property
    def frames(self) -> int:
        """Number of frames of the clip."""
        return len(self.index)

    @property
    def work(self) -> np.ndarray:
        """``(k,)`` int64 the edited frames, ascending."""
        return np.flatnonzero(self.edited)

    def chunks(self, size: int) -> list[tuple[int, int]]:
        """Half-open output-frame ranges of ``size`` frames (the last may be shorter) covering the clip."""
        size = int(size)
        if size < 1:
            raise InputError(f"chunk size: expected at least 1 frame, got {size}")
        return [(a, min(a + size, self.frames)) for a in range(0, self.frames, size)]

    def source_range(self, chunk) -> tuple[int, int]:
        """Half-open range of input frames that the output frames ``chunk`` read (their own and their sources)."""
        a, b = _frame_range(chunk, self.frames, "chunk")
        sources = self.index[a:b][self.edited[a:b]]
        return (min(a, int(sources.min())), max(b, int(sources.max()) + 1)) if sources.size else (a, b)


@dataclass(frozen=True)
class ChunkResult:
    """Output of :func:`synthesize_chunk`: ``frames (b - a, H, W, 3)`` uint8 of output frames
    ``chunk = (a, b)``, ``clamped`` (one value per edited frame of the chunk, in order; see
    :func:`synthesize_frame`), the stage ``timings`` (s) and ``mouths`` (one dict per frame whose
    mouth was offered by its DTW source: ``frame`` and the ``info`` of the mouth's registration,
    see ``_mouth_from_source``)."""

    chunk: tuple
    frames: np.ndarray
    clamped: list
    timings: dict
    mouths: list = field(default_factory=list)


def plan_edit(fit, edits, *, landmarks=None, faces=None, neutral=None, model=None, dtw: bool = True,
              pose_weight: float = POSE_WEIGHT, own_margin: float = OWN_MARGIN, max_warp: float = MAX_WARP,
              band: float = BAND, reach: float = REACH, blend: str = "membrane", backend: str = "auto",
              lips=None, mouth_reach: float | None = MOUTH_REACH, mouth_shift: float = MOUTH_SHIFT,
              mouth_tolerance: float = MOUTH_TOLERANCE) -> EditPlan:
    """The global part of :func:`edit_video`: desired expressions and identities, edited frames, DTW source frames.

    Parameters are those of :func:`edit_video` without the video: the clip's length is the fit's.

    Returns
    -------
    EditPlan
    """
    t0 = time.perf_counter()
    expressions = check_array("fit.expressions", fit.expressions, (None, None))
    n = len(expressions)
    if len(fit.cameras) != n:
        raise ShapeError(f"fit: expected {n} cameras (one per frame of its expressions), got {len(fit.cameras)}")
    faces = faces if faces is not None else getattr(fit, "faces", None)
    if faces is None:
        raise InputError("edit_video: pass faces= (the fit keeps no triangles)")
    desired = desired_expressions(fit, edits, neutral=neutral)
    gamma0 = _frame_identities(fit, [], model)
    gammas = _frame_identities(fit, edits, model)
    identity_changed = not np.array_equal(gammas, gamma0)
    found, cuts = _found_and_cuts(fit, landmarks, n)
    changed = identity_changed | np.any(desired != expressions, axis=1)
    edited = changed & found
    runs = edited_runs(edited, cuts)
    poses = np.array([(c.yaw, c.pitch, c.roll) for c in fit.cameras], float)
    index = choose_source_frames(desired, expressions, runs, dtw=dtw, poses=poses, pose_weight=pose_weight,
                                 own_margin=own_margin)
    params = {"max_warp": float(max_warp), "band": float(band), "reach": float(reach), "blend": blend,
              "backend": backend}
    if lips is not None:
        ids = np.asarray(lips, np.int64).ravel()
        if ids.shape != (20,) or ids.min() < 0 or ids.max() >= len(fit.vertices(0)):
            raise InputError(f"lips: expected the 20 vertex ids of landmarks 48-67, got {ids.size} ids in "
                             f"{ids.min() if ids.size else 0}..{ids.max() if ids.size else 0}")
        params["lips"] = ids
        if mouth_reach is not None:
            params["mouth_reach"] = float(mouth_reach)
            if not (float(mouth_shift) >= 0 and float(mouth_tolerance) >= 0):
                raise InputError(f"mouth_shift and mouth_tolerance: expected values >= 0, got {mouth_shift!r} and "
                                 f"{mouth_tolerance!r}")
            params["mouth_shift"] = float(mouth_shift)
            params["mouth_tolerance"] = float(mouth_tolerance)
    return EditPlan(fit, np.asarray(faces), index, desired, gammas, edited, found, changed, runs, cuts, bool(dtw),
                    params, time.perf_counter() - t0)


def _chunk_frames(plan: EditPlan, frames_or_path, chunk) -> tuple[np.ndarray, int]:
    """The input frames a chunk needs and the clip index of the first: a slice of an array, or
    the range :meth:`EditPlan.source_range` decoded from a video file."""
    lo, hi = plan.source_range(chunk)
    if isinstance(frames_or_path, (str, bytes)) or hasattr(frames_or_path, "__fspath__"):
        from ..video.io import read_frames

        frames = read_frames(frames_or_path, lo, hi)
        if len(frames) != hi - lo:
            raise InputError(f"{frames_or_path}: frames {lo}:{hi} needed, only {len(frames)} decoded from frame {lo} "
                             f"(the fit has {plan.frames} frames)")
        return frames, lo
    frames = check_array("video", frames_or_path, (None, None, None, 3), np.uint8)
    if len(frames) != plan.frames:
        raise ShapeError(f"video: expected {plan.frames} frames (as the fit), got {len(frames)}")
    return frames, 0


def synthesize_chunk(plan: EditPlan, frames_or_path, chunk, *, on_frame=None) -> ChunkResult:
    """The output frames ``chunk = (a, b)`` of an edit: the per-frame loop of :func:`edit_video` over a range.

    Parameters
    ----------
    plan : EditPlan, from :func:`plan_edit`
    frames_or_path : (F, H, W, 3) uint8 RGB frames of the whole clip, or the video's path (then only
        the frames the chunk needs are decoded: :meth:`EditPlan.source_range`)
    chunk : (a, b), half-open output frame range
    on_frame : callable, optional
        Called after every synthesized frame (a progress bar's update).

    Returns
    -------
    ChunkResult
        Its frames are those of :func:`edit_video` over the range, byte for byte.

    Notes
    -----
    The meshes and the face maps (GL draws, exact re-decisions) of the edited frames are made on
    this thread, the compositing (hole filling, boundary join, warps, blends, the mouth's
    registration) on a second thread, up to :data:`_COMPOSE_BEHIND` frames behind (the GL draws
    and most numpy / OpenCV work release the GIL, so the two overlap on a multi-core machine; GL
    stays on the calling thread, where pyrender leaves its context current); the frames are those
    of a loop that does both in turn, and ``on_frame`` is called on this thread. ``timings``: the
    stages of both threads (``meshes``, ``face_map`` (the draws), ``mouth_map``, ``wait`` (time
    this thread waited for the compositing) here; ``face_map`` (hole filling), ``optical_flow`` ..
    ``mouth`` there), so they add up to more than the wall time; ``cpu_maps`` / ``cpu_compose``:
    CPU seconds of this thread's loop / of the compositing thread.
    """
    a, b = _frame_range(chunk, plan.frames, "chunk")
    if plan.meshes is not None and not (plan.meshes["chunk"][0] <= a and b <= plan.meshes["chunk"][1]):
        raise InputError(f"chunk {a}:{b}: the plan was cut to frames {plan.meshes['chunk']} (EditPlan.for_chunk)")
    frames, base = _chunk_frames(plan, frames_or_path, (a, b))
    mouth_keys = ("mouth_reach", "mouth_shift", "mouth_tolerance")
    params = {k: v for k, v in plan.params.items() if k not in mouth_keys}
    lips = plan.params.get("lips")
    reach_mouth = plan.params.get("mouth_reach")
    mouth_opts = {"shift": plan.params.get("mouth_shift", MOUTH_SHIFT),
                  "tolerance": plan.params.get("mouth_tolerance", MOUTH_TOLERANCE)}
    mouths = []
    out = frames[a - base:b - base].copy()
    clamped = []
    size = frames.shape[1:3]
    maker = _Clock()       # this thread's stages: meshes and face maps
    clock = _Clock()       # the compositing thread's stages (they overlap the maps of the next frames)
    cache: dict = {}

    def fitted(k: int) -> np.ndarray:
        """Frame ``k``'s fitted mesh in its pose (a source frame is usually needed again soon)."""
        if k not in cache:
            if len(cache) > 64:
                cache.pop(max(cache, key=lambda key: abs(key - k)))      # the farthest frame
            cache[k] = plan._fitted(k)
        return cache[k]

    def compose(t, j, src, own, dst, maps, mouth_maps):
        """The images of output frame ``t`` from its maps (no GL: the compositing thread's part)."""
        clock.t = time.perf_counter()
        if mouth_maps is not None:
            # the face from the frame itself, the mouth from the DTW source (edit_video's ``lips``)
            out[t - a], info = synthesize_frame(frames[t - base], frames[t - base], own, dst, plan.faces,
                                                frame_image_vertices=own, same_frame=True, clock=clock,
                                                maps=maps, **params)
            out[t - a], mouth = _mouth_from_source(out[t - a], frames[j - base], src, dst, own, plan.faces, lips,
                                                   reach_mouth, params["backend"], maps=mouth_maps, **mouth_opts)
            mouths.append({"frame": t, **mouth})
            clock.lap("mouth")
        else:
            out[t - a], info = synthesize_frame(frames[t - base], frames[j - base], src, dst, plan.faces,
                                                frame_image_vertices=own, same_frame=(j == t), clock=clock,
                                                maps=maps, **params)
        clamped.append(info["clamped"])

    cpu = time.thread_time()
    with _behind(_COMPOSE_BEHIND, on_done=on_frame) as later:
        for t in (int(t) for t in np.flatnonzero(plan.edited[a:b]) + a):
            j = int(plan.index[t])
            src, own = fitted(j), fitted(t)
            dst = plan._desired(t)
            maker.lap("meshes")
            mouth = reach_mouth is not None and j != t
            maps = _FrameMaps.make(own if mouth else src, dst, own, plan.faces, size, params["reach"],
                                   params["band"], params["backend"], params.get("lips"))
            maker.lap("face_map")
            mouth_maps = None
            if mouth:
                mouth_maps = _mouth_maps(src, dst, own, plan.faces, lips, reach_mouth, params["backend"], size,
                                         defer=True)
                maker.lap("mouth_map")
            # the compositing thread behind: the maps' deferred CPU parts here rather than wait for it
            if mouth_maps is not None and later.behind():
                mouth_maps = mouth_maps()
                maker.lap("mouth_map")
            if later.behind():
                maps.maps()
                maker.lap("face_map")
            later(compose, t, j, src, own, dst, maps, mouth_maps)
            maker.lap("wait")
        maker.timings["cpu_maps"] = time.thread_time() - cpu
    maker.lap("wait")
    timings = dict(maker.timings, cpu_compose=later.cpu)
    for k, v in clock.timings.items():
        timings[k] = timings.get(k, 0.0) + v
    return ChunkResult((a, b), out, clamped, timings, mouths)


_COMPOSE_BEHIND = 2
"""Edited frames whose maps :func:`synthesize_chunk` may have made before their compositing (on a
second thread) has finished: the thread composites frame ``t`` while the GL maps of the next
frames are drawn."""


@contextmanager
def _behind(depth: int, on_done=None):
    """A second thread that runs the calls handed to it, in order, at most ``depth`` calls behind.

    A context manager yielding ``later(function, *args)``: queues the call (waiting while ``depth``
    calls are pending) and returns. ``on_done`` (optional, no arguments) is called on this thread
    once per finished call, in order. On leaving the block the pending calls are finished (or,
    when the block raised, dropped); the first exception of a call is raised on this thread, by
    the next ``later`` or on leaving the block. ``later.cpu``: the thread's CPU seconds, once
    the block is left. ``later.behind()``: whether the next ``later`` would wait (``depth`` calls
    pending). The calls must not use GL (a context stays current in the thread that
    used it last: the face maps are drawn on this thread).
    """
    import queue
    import threading

    tasks: queue.Queue = queue.Queue(maxsize=max(1, int(depth)))
    done: queue.Queue = queue.Queue()
    failed: list = []
    stop = object()

    def run():
        cpu = time.thread_time()
        while True:
            task = tasks.get()
            if task is stop:
                break
            if failed:
                continue                          # after an error: drain without running
            try:
                task[0](*task[1:])
            except BaseException as exc:          # noqa: BLE001  (raised on the caller's thread)
                failed.append(exc)
                continue
            done.put(True)
        later.cpu = time.thread_time() - cpu

    def report():
        while True:
            try:
                done.get_nowait()
            except queue.Empty:
                break
            if on_done is not None:
                on_done()
        if failed:
            raise failed[0]

    def later(function, *args):
        report()
        tasks.put((function, *args))

    later.cpu = 0.0
    later.behind = tasks.full
    thread = threading.Thread(target=run, name="facegeo-compose", daemon=True)
    thread.start()
    try:
        yield later
    except BaseException:
        failed.append(None)                      # the pending calls are dropped
        raise
    finally:
        tasks.put(stop)
        thread.join()
    if failed and failed[0] is None:
        return
    report()


def assemble_edit(plan: EditPlan, parts, seconds: float, *, frames=None) -> EditResult:
    """The :class:`EditResult` of a plan and its chunks.

    Parameters
    ----------
    plan : EditPlan
    parts : list of ChunkResult, covering the clip in order
    seconds : float, wall time of the whole edit (for the report)
    frames : (F, H, W, 3) uint8, optional
        The output frames when already joined (default: the parts' frames concatenated). A
        caller that wrote the frames itself (a batch item streams them to the video file) passes
        an empty ``(0, H, W, 3)`` array.
    """
    covered = [p.chunk for p in parts]
    if not covered or covered[0][0] != 0 or covered[-1][1] != plan.frames or any(
            x[1] != y[0] for x, y in zip(covered[:-1], covered[1:])):
        raise InputError(f"assemble_edit: the chunks {covered} do not cover frames 0:{plan.frames} in order")
    if frames is None:
        frames = np.concatenate([p.frames for p in parts])
    clamped = [c for p in parts for c in p.clamped]
    mouths = [m for p in parts for m in p.mouths]
    timings: dict = {}
    for p in parts:
        for k, v in p.timings.items():
            timings[k] = timings.get(k, 0.0) + v
    timings = {"plan": plan.seconds, **timings}
    work = plan.work
    size = parts[0].frames.shape[1:3]
    report = {"frames": plan.frames, "size": [int(size[1]), int(size[0])],
              "edited": [int(t) for t in work], "without_face": [int(t) for t in np.flatnonzero(~plan.found)],
              "changed_without_face": [int(t) for t in np.flatnonzero(plan.changed & ~plan.found)],
              "runs": [list(r) for r in plan.runs], "cuts": list(plan.cuts), "dtw": plan.dtw,
              "clamped": float(np.mean(clamped)) if clamped else 0.0,
              "mouth_from_source": [m["frame"] for m in mouths if m["used"]],
              "mouth_kept_own": [m["frame"] for m in mouths if not m["used"]],
              "mouth_shift": [[m["frame"], round(m["shift"][0], 3), round(m["shift"][1], 3)] for m in mouths],
              "timings": {k: round(v, 4) for k, v in timings.items()}, "seconds": round(seconds, 3),
              "frames_per_second": round(len(work) / seconds, 2) if len(work) and seconds > 0 else None}
    return EditResult(frames, plan.index, plan.desired, plan.identity, report, plan.fit)


# --------------------------------------------------------------------------- edits from options

def edits_from_options(frames: int, *, magnify=None, suppress=None, range=None, reference=None, ramp: int = 8,
                       replace=None, with_frame=None, identity=None, amount: float = 0.5,
                       prefix: str = "--") -> list:
    """The edits that ``facegeo edit-video``'s options (or a batch manifest row's columns) ask for.

    Parameters
    ----------
    frames : int, the video's frame count (ranges are checked against it)
    magnify, suppress : float, optional (> 1; in [0, 1))
    range : str ``"A:B"``, optional, the frames of ``magnify`` / ``suppress``
    reference : ``"neutral"``, ``"ends"`` or a frame index (int or its text), optional
    ramp : int, frames of the soft ramp
    replace : str ``"A:B"``, optional, with ``with_frame`` (int)
    identity : str, optional, a corpus identity name; amount : float in [0, 1]
    prefix : str
        Put before option names in error messages (``"--"`` for the command line, ``""`` for columns).

    Returns
    -------
    list of Magnify / Replace / ChangeIdentity, in the order magnify, suppress, replace, identity

    Raises
    ------
    InputError
        Bad values, ranges outside the video, options that need one another, no edit at all.
    """
    def name(option):
        return prefix + ("with" if option == "with_frame" else option)

    def number(value, option, kind=float):
        if value is None or isinstance(value, kind):
            return value
        try:
            return kind(value)
        except (TypeError, ValueError):
            raise InputError(f"{name(option)} {value!r}: expected a {'number' if kind is float else 'frame index'}") \
                from None

    magnify, suppress, amount = number(magnify, "magnify"), number(suppress, "suppress"), number(amount, "amount")
    ramp, with_frame = number(ramp, "ramp", int), number(with_frame, "with_frame", int)
    edits = []
    span = None if range is None else _frame_range(parse_frame_span(range, name("range")), frames, name("range"))
    for option, alpha in (("magnify", magnify), ("suppress", suppress)):
        if alpha is None:
            continue
        if option == "magnify" and not alpha > 1:
            raise InputError(f"{name('magnify')} {alpha}: expected a factor above 1 (use {name('suppress')} below 1)")
        if option == "suppress" and not 0 <= alpha < 1:
            raise InputError(f"{name('suppress')} {alpha}: expected a factor in [0, 1)")
        ref = reference
        if ref is not None and ref not in ("neutral", "ends"):
            try:
                ref = int(ref)
            except (TypeError, ValueError):
                raise InputError(f"{name('reference')} {ref!r}: expected neutral, ends or a frame index") from None
        edits.append(Magnify(alpha, span, ramp=ramp, reference=ref))
    if range is not None and magnify is None and suppress is None:
        raise InputError(f"{name('range')} applies to {name('magnify')} / {name('suppress')}; give one of them")
    if (replace is None) != (with_frame is None):
        raise InputError(f"{name('replace')} A:B and {name('with_frame')} K go together")
    if replace is not None:
        edit = Replace(_frame_range(parse_frame_span(replace, name("replace")), frames, name("replace")), with_frame)
        if not 0 <= edit.with_frame < frames:
            raise InputError(f"{name('with_frame')} {edit.with_frame}: outside the video ({frames} frames: 0:{frames})")
        edits.append(edit)
    if identity is not None:
        if not 0 <= amount <= 1:
            raise InputError(f"{name('amount')} {amount}: expected a value in [0, 1]")
        from ..corpus import Corpus

        known = Corpus.load().identities
        if identity not in known:
            raise InputError(f"{name('identity')} {identity!r}: not a corpus identity; known: {', '.join(known)}")
        edits.append(ChangeIdentity(identity, amount))
    if not edits:
        raise InputError(f"nothing to do: give {name('magnify')}, {name('suppress')}, {name('replace')}/"
                         f"{name('with_frame')} or {name('identity')}")
    return edits
