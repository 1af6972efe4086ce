"""Ground-truth video sequences: one identity, a known smooth expression trajectory, a slowly moving head (issue 15).

A :class:`VideoScene` is ``F`` frames of one identity that no fitted model was built from, its
expression following a known trajectory and its head turning slowly, with each frame's exact
mesh, camera and ground-truth landmarks (:func:`facegeo.render.ground_truth_landmarks`: inner
points are their vertices projected, jaw points on the rendered silhouette; for the SFM, whose jaw
candidates are not front-to-back paths, each jaw point's nominal contour vertex moved onto the
silhouette). Two generators
(``model``):

- ``"corpus"``: the synthetic generator (:mod:`facegeo.synth`): identity
  ``sample_identity(seed)`` (the corpus's own identities are ``sample_identity(0, i)``, so seed 0 is
  refused); the trajectory lives in the generator's muscle-control space, ``controls`` (F, 15)
  over :data:`facegeo.synth.CONTROLS`;
- ``"sfm"``: the Surrey Face Model: identity coefficients drawn from the model's prior as
  :func:`facegeo.testing.sfm_scenes.sfm_identity` does (never one of the identities ``load_sfm``
  builds its models from); ``controls`` (F, 6) are the blendshape weights.

Trajectories (``weights``: (F, E) true expression weights over ``expressions``, neutral first,
summing to one; the controls are the weights' mixture of each expression's controls, or the
blendshape weights themselves):

- ``"smile"``: neutral -> smile -> neutral (``sin^2`` of the clip's phase; the SFM's smile is its
  ``happiness`` blendshape);
- ``"mixed"``: two or three non-neutral expressions (drawn from the seed), each a raised-cosine
  bump centred at evenly spread times, overlapping so the face passes smoothly through mixtures of
  neighbouring expressions; neutral at both ends.

Pose: yaw a slow sinusoid within +-``max_yaw`` deg, pitch within +-``max_pitch`` deg, roll within
+-2 deg (all about the centre of the neutral face's bounding box, which sits at the image centre
but for a shift), the scale within +-4 % and the shift within +-3 % of the size, all smooth
(at most about one cycle per clip). Seeds keep validation and test apart by convention, as in
:mod:`facegeo.testing.fitscenes`: validation 3000+k, test 1000+k.

Renders (:func:`render_video_scene`): the albedo point-sampled at the pixel centres, or
(``appearance="expressive", supersample=3``: the truth of ``benchmarks/eval_video_edit.py``)
supersampled, each frame shaded by its own surface (:func:`shade`) with teeth fixed to the head
behind the lips (:func:`mouth_interior`): appearance that changes with the expression.

>>> scene = make_video_scene(1000, frames=8, size=128)        # doctest: +SKIP
>>> scene.landmarks.shape, len(scene.cameras)                 # doctest: +SKIP
((8, 68, 2), 8)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, UnknownNameError
from ..validate import check_array

__all__ = ["VideoScene", "SceneFit", "MODELS", "TRAJECTORIES", "make_video_scene", "scene_vertices", "noisy_track",
           "render_video_scene", "sfm_colors", "CLIP_METHODS", "fit_clip", "clip_metrics", "APPEARANCES",
           "MouthInterior", "mouth_interior", "shade", "expressive_mesh", "supersampled_camera"]

MODELS = ("corpus", "sfm")
TRAJECTORIES = ("smile", "mixed")
_VIDEO_SEED = 15          # second word of the scenes' generator (issue 15)
MAX_ROLL = 2.0            # deg
SCALE_SWING = 0.04        # relative
SHIFT_SWING = 0.03        # fraction of the size


@dataclass(frozen=True)
class VideoScene:
    """One ground-truth sequence (module docstring).

    Attributes
    ----------
    seed : int
    model : "corpus" | "sfm"
    trajectory : "smile" | "mixed"
    identity : IdentityParams (corpus) or (63,) float64 SFM shape coefficients
    control_names : tuple of str
        The columns of ``controls``: :data:`facegeo.synth.CONTROLS` or the SFM's blendshape names.
    controls : (F, C) float64
        The per-frame expression in the generator's control space.
    expressions : tuple of str
        Neutral first, then the corpus expressions or the SFM blendshapes (the order of the
        per-expression models: ``Corpus.expressions`` / ``SurreyModel.expressions``).
    weights : (F, E) float64
        True expression weights over ``expressions`` (rows sum to 1).
    vertices : (F, n, 3) float64, mm
    cameras : tuple of F WeakPerspective
    landmarks : (F, 68, 2) float64, px
        Exact ground truth (no noise; :func:`noisy_track` adds it).
    size : int, px (square frames)
    faces : (m, 3) int64
    definition : LandmarkDefinition
    neutral : (n, 3) float64, mm
        The identity's neutral face.
    colors : (n, 3) float64 in [0, 1]
        Albedo for :func:`render_video_scene`.
    basis : (C, n, 3) float64 or None
        SFM: the blendshape displacements (mm per unit weight); corpus: None.
    """

    seed: int
    model: str
    trajectory: str
    identity: object
    control_names: tuple
    controls: np.ndarray
    expressions: tuple
    weights: np.ndarray
    vertices: np.ndarray
    cameras: tuple
    landmarks: np.ndarray
    size: int
    faces: np.ndarray
    definition: object
    neutral: np.ndarray
    colors: np.ndarray
    basis: np.ndarray | None = None

    @property
    def frames(self) -> int:
        return len(self.cameras)


def _bump(t: np.ndarray, centre: float, half_width: float) -> np.ndarray:
    """Raised cosine: 1 at ``centre``, 0 beyond ``half_width`` (smooth, C1)."""
    s = np.clip((t - centre) / half_width, -1.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * s))


def _trajectory_weights(trajectory: str, names: list[str], smile: str, frames: int, rng) -> np.ndarray:
    """(F, 1 + len(names)) expression weights, neutral first."""
    t = np.linspace(0.0, 1.0, frames)
    w = np.zeros((frames, 1 + len(names)))
    if trajectory == "smile":
        w[:, 1 + names.index(smile)] = np.sin(np.pi * t) ** 2
    else:
        k = int(rng.integers(2, 4))
        pick = rng.choice(len(names), size=k, replace=False)
        centres = np.linspace(0.2, 0.8, k)
        half = 0.9 / (k + 1) + 0.1            # neighbours overlap: mixtures between them
        for i, c in zip(pick, centres):
            w[:, 1 + i] += rng.uniform(0.75, 1.0) * _bump(t, c, min(half, c, 1.0 - c))
        total = w[:, 1:].sum(1)
        over = total > 1.0
        w[over, 1:] /= total[over, None]
    w[:, 0] = 1.0 - w[:, 1:].sum(1)
    return w


def _poses(frames: int, size: int, max_yaw: float, max_pitch: float, rng) -> np.ndarray:
    """(F, 6) yaw, pitch, roll (rad), relative scale, dx, dy (px): smooth, at most ~one cycle per clip."""
    t = np.linspace(0.0, 1.0, frames)

    def wave(amplitude):
        cycles, phase = rng.uniform(0.4, 1.0), rng.uniform(0.0, 2 * np.pi)
        return amplitude * np.sin(2 * np.pi * cycles * t + phase)

    return np.stack([np.radians(wave(max_yaw)), np.radians(wave(max_pitch)), np.radians(wave(MAX_ROLL)),
                     1.0 + wave(SCALE_SWING), wave(SHIFT_SWING * size), wave(SHIFT_SWING * size)], axis=1)


def sfm_colors(sfm, vertices: np.ndarray | None = None) -> np.ndarray:
    """(n, 3) float64 albedo in [0, 1] for SFM renders (the model has no colour model here).

    A skin tone with a faint smooth mottle (texture for optical flow), reddish lips and darker brows
    around the landmark vertices of the mouth (iBUG 48-59) and brows (17-26) of ``sfm.landmarks``;
    ``vertices`` (n, 3) mm: the face to place them on (default: the model's mean).
    """
    v = sfm.shape_model.mean.reshape(-1, 3) if vertices is None else np.asarray(vertices, dtype=np.float64)
    base = np.array([0.86, 0.66, 0.55])
    mottle = 1.0 + 0.05 * np.sin(v[:, 0] / 6.0) * np.cos(v[:, 1] / 7.0) + 0.03 * np.sin((v[:, 0] + v[:, 1]) / 3.0)
    col = base[None, :] * mottle[:, None]
    inner = np.asarray(sfm.landmarks.inner)

    def near(ids, radius):
        d = np.min(np.linalg.norm(v[:, None, :] - v[inner[np.asarray(ids) - 17]][None], axis=2), axis=1)
        return np.exp(-0.5 * (d / radius) ** 2)[:, None]

    lips, brows = near(range(48, 60), 3.0), near(range(17, 27), 3.5)
    col = col * (1 - lips) + np.array([0.72, 0.36, 0.36]) * lips
    col = col * (1 - brows) + np.array([0.35, 0.25, 0.2]) * brows
    return np.clip(col, 0.0, 1.0)


def _corpus_generator(seed: int):
    from ..synth import CONTROLS, EXPRESSION_CONTROLS, EXPRESSIONS, face_mesh, sample_identity, topology

    if seed == 0:
        raise InputError("seed: 0 is the corpus's own identity family (sample_identity(0, i)); use 1000+ "
                         "(test) or 3000+ (validation)")
    ident = sample_identity(int(seed))
    faces, definition, _, _ = topology()
    neutral, colors = face_mesh(ident, {})
    names = [e for e in EXPRESSIONS if e != "neutral"]
    # (E, C): each corpus expression's controls; a frame's controls are its weights' mixture of them
    table = np.array([[EXPRESSION_CONTROLS[e].get(c, 0.0) for c in CONTROLS] for e in EXPRESSIONS])
    return dict(identity=ident, faces=faces, definition=definition, neutral=neutral, colors=colors,
                names=names, smile="smile", expressions=tuple(EXPRESSIONS), control_names=tuple(CONTROLS),
                controls=lambda w: w @ table, basis=None, truth_definition=definition)


def _sfm_generator(seed: int, sfm):
    from .sfm_scenes import sfm_identity

    from ..landmarks import LandmarkDefinition

    coef, neutral = sfm_identity(sfm, seed)
    # The SFM's jaw candidates are whole contour lines sorted by distance from each point's nominal
    # vertex, not front-to-back paths: ground_truth_landmarks's "candidate nearest the outline" then
    # sends several jaw points to one vertex. The truth here takes the nominal vertex alone, which
    # ground_truth_landmarks moves straight onto the rendered outline (hidden or turned away: the same).
    truth = LandmarkDefinition(sfm.landmarks.inner, tuple(c[:1] for c in sfm.landmarks.contour))
    names = list(sfm.blendshapes)
    basis = np.stack([np.asarray(sfm.blendshapes[n], dtype=np.float64) for n in names])
    return dict(identity=coef, faces=sfm.faces, definition=sfm.landmarks, neutral=neutral,
                colors=sfm_colors(sfm, neutral), names=names, smile="happiness",
                expressions=("neutral", *names), control_names=tuple(names), controls=lambda w: w[:, 1:],
                basis=basis, truth_definition=truth)


def make_video_scene(seed: int, model: str = "corpus", *, frames: int = 120, trajectory: str = "smile",
                     max_yaw: float = 25.0, max_pitch: float = 8.0, size: int = 256, sfm=None,
                     backend: str = "reference") -> VideoScene:
    """Build one ground-truth sequence (module docstring); everything drawn from ``seed``.

    Parameters
    ----------
    seed : int
        Identity and trajectory seed (test scenes 1000+k, validation 3000+k).
    model : "corpus" | "sfm"
    frames : int, >= 3
    trajectory : "smile" | "mixed"
    max_yaw, max_pitch : float, deg
        Amplitudes of the slow head turn and nod.
    size : int, px (square frames)
    sfm : SurreyModel, optional
        Needed for ``model="sfm"``.
    backend : str
        Raster backend for the landmarks' visibility test (default the exact reference rasterizer:
        no GL needed, the same landmarks on every machine).

    Returns
    -------
    VideoScene

    Raises
    ------
    UnknownNameError
        Unknown ``model`` or ``trajectory``.
    InputError
        ``frames < 3``, seed 0 for the corpus, ``model="sfm"`` without ``sfm``.
    """
    from ..camera import WeakPerspective, framing_camera
    from ..render import ground_truth_landmarks, rasterize

    if model not in MODELS:
        raise UnknownNameError(f"model: unknown {model!r}; known: {', '.join(MODELS)}")
    if trajectory not in TRAJECTORIES:
        raise UnknownNameError(f"trajectory: unknown {trajectory!r}; known: {', '.join(TRAJECTORIES)}")
    frames = int(frames)
    if frames < 3:
        raise InputError(f"frames: expected at least 3, got {frames}")
    if model == "sfm" and sfm is None:
        raise InputError("model 'sfm' needs the SurreyModel (sfm=load_sfm())")
    gen = _corpus_generator(int(seed)) if model == "corpus" else _sfm_generator(int(seed), sfm)
    rng = np.random.default_rng([int(seed), _VIDEO_SEED, MODELS.index(model), TRAJECTORIES.index(trajectory)])
    weights = _trajectory_weights(trajectory, gen["names"], gen["smile"], frames, rng)
    controls = np.ascontiguousarray(gen["controls"](weights))
    poses = _poses(frames, int(size), float(max_yaw), float(max_pitch), rng)
    frame0 = framing_camera(gen["neutral"], int(size), fill=0.72)      # the scale; the head turns about
    centre = (gen["neutral"].min(0) + gen["neutral"].max(0)) / 2          # its bounding box's centre
    size = int(size)
    scene = VideoScene(int(seed), model, trajectory, gen["identity"], gen["control_names"], controls,
                       gen["expressions"], weights, np.empty((0,)), (), np.empty((0,)), int(size),
                       np.asarray(gen["faces"], dtype=np.int64), gen["definition"], gen["neutral"], gen["colors"],
                       gen["basis"])
    verts, cams, lms = [], [], []
    for k in range(frames):
        v = scene_vertices(scene, controls[k])
        yaw, pitch, roll, rel, dx, dy = poses[k]
        turn = WeakPerspective(frame0.scale * rel, yaw, pitch, roll).project(centre[None])[0]
        cam = WeakPerspective(frame0.scale * rel, yaw, pitch, roll, (size - 1) / 2 + dx - turn[0],
                              (size - 1) / 2 + dy - turn[1])
        vi = cam.project(v)
        lms.append(ground_truth_landmarks(vi, scene.faces, gen["truth_definition"],
                                          rasterize(vi, scene.faces, scene.size, backend=backend)))
        verts.append(v)
        cams.append(cam)
    return VideoScene(scene.seed, model, trajectory, scene.identity, scene.control_names, controls,
                      scene.expressions, weights, np.stack(verts), tuple(cams), np.stack(lms), scene.size,
                      scene.faces, scene.definition, scene.neutral, scene.colors, scene.basis)


def scene_vertices(scene: VideoScene, controls_frame) -> np.ndarray:
    """The scene identity's mesh (n, 3) mm for one frame's control vector (possibly modified).

    Parameters
    ----------
    scene : VideoScene
    controls_frame : (C,) float
        Over ``scene.control_names``: corpus muscle controls (the generator accepts each in
        [0, 1.5]; values are clipped there), or SFM blendshape weights (any real values: the
        blendshapes are linear).

    Returns
    -------
    (n, 3) float64, mm
        Corpus: ``face_mesh(identity, controls)``; SFM: neutral + sum of weight x blendshape.
    """
    c = check_array("controls_frame", controls_frame, (len(scene.control_names),))
    if scene.model == "corpus":
        from ..synth import shape          # face_mesh's geometry without its albedo (the same per identity)

        controls = shape.normalise_controls({n: float(x) for n, x in zip(scene.control_names, np.clip(c, 0.0, 1.5))})
        return shape.vertices(scene.identity, controls)
    return np.ascontiguousarray(scene.neutral + np.tensordot(c, scene.basis, axes=1))


class SceneFit:
    """A scene's true identity, expression controls and cameras in the shape of a video fit (what
    :func:`facegeo.apps.video_edit.edit_video` reads: ``expressions``, ``cameras``, ``found``,
    ``identity``, ``vertices(frame, expression=)``), for edits with an oracle fit."""

    kind = "oracle"

    def __init__(self, scene: VideoScene):
        self.scene, self.expressions, self.cameras = scene, scene.controls, scene.cameras
        self.identity, self.found = np.zeros(1), np.ones(scene.frames, bool)

    def vertices(self, frame, *, identity=None, expression=None):
        return self.scene.vertices[frame] if expression is None else scene_vertices(self.scene, expression)


def noisy_track(scene: VideoScene, sigma: float = 1.0, outlier_rate: float = 0.02, outlier_px: float = 15.0,
                seed: int = 0) -> np.ndarray:
    """The scene's landmarks as a tracker might report them: (F, 68, 2) px.

    Every point gets Gaussian noise of ``sigma`` px per axis; a fraction ``outlier_rate`` of the
    points (drawn independently) is moved in addition by ``outlier_px`` px in a uniformly random
    direction. Seeded by the scene's seed, model, trajectory and ``seed``.
    """
    if sigma < 0 or outlier_px < 0 or not 0.0 <= outlier_rate <= 1.0:
        raise InputError(f"noisy_track: need sigma >= 0, outlier_px >= 0, 0 <= outlier_rate <= 1; got "
                         f"{sigma}, {outlier_px}, {outlier_rate}")
    rng = np.random.default_rng([scene.seed, _VIDEO_SEED, MODELS.index(scene.model),
                                 TRAJECTORIES.index(scene.trajectory), int(seed)])
    lm = scene.landmarks
    out = lm + rng.normal(0.0, float(sigma), lm.shape)
    hit = rng.random(lm.shape[:2]) < outlier_rate
    angle = rng.uniform(0.0, 2 * np.pi, lm.shape[:2])
    out[hit] += float(outlier_px) * np.stack([np.cos(angle), np.sin(angle)], axis=-1)[hit]
    return out


APPEARANCES = ("albedo", "expressive")
"""What :func:`render_video_scene` draws: the albedo alone, or an appearance that changes with
the expression (:func:`expressive_mesh`)."""

LIGHT = (-0.4, 0.5, 1.0)
"""Direction towards the light in the camera's frame (x right, y up, z towards the camera): upper left, in front."""
AMBIENT = 0.45            # share of the light that does not depend on the surface's orientation
MOUTH_DEPTH = 3.0         # mm: how far the teeth lie behind the lips (in the middle; the arch curves back)
_ARCH = 0.025             # 1 / mm: the dental arch recedes by _ARCH x^2 mm at x mm from the middle
_TEETH, _GUM, _CAVITY = np.array([0.92, 0.89, 0.80]), np.array([0.62, 0.30, 0.32]), np.array([0.22, 0.05, 0.07])
# rows of the interior (mm above the closed lips' line) and their colours: gum, upper teeth, the
# dark line where the teeth meet, lower teeth, the cavity below; doubled rows give sharp edges
_ROWS = np.array([14.0, 9.6, 9.0, 0.5, 0.0, -0.5, -8.0, -8.6, -14.0])
_ROW_COLOURS = (_GUM, _GUM, _TEETH, _TEETH, _CAVITY, _TEETH, _TEETH, _CAVITY, _CAVITY)
_ACROSS = 75              # columns, over twice the mouth's width


@dataclass(frozen=True)
class MouthInterior:
    """Teeth behind the lips, fixed to the head (:func:`mouth_interior`).

    Attributes
    ----------
    points : (k, 3) float64, mm, model space (they do not move with the expression)
    faces : (m, 3) int64, triangles over ``points``
    colors : (k, 3) float64 in [0, 1]
    """

    points: np.ndarray
    faces: np.ndarray
    colors: np.ndarray


def mouth_interior(faces, definition, neutral) -> MouthInterior | None:
    """A mouth interior fixed to the head behind the lips: gums, upper and lower teeth, a dark cavity.

    A grid in the model's x-y plane centred on the inner lips of ``neutral`` (landmarks 60-67),
    twice as wide as the mouth (corner to corner) and 28 mm high, :data:`MOUTH_DEPTH` mm behind
    the lips in the middle and curving back as a dental arch. Rigid with the head, as teeth are
    (the jaw is taken to stay closed: a smile parts the lips over the teeth): closed lips hide it,
    parted lips show the teeth between them. Teeth get faint gaps (texture along the mouth).

    Parameters
    ----------
    faces : (m, 3) int, the face mesh's triangles
    definition : LandmarkDefinition (landmarks 60-67 give the inner lips)
    neutral : (n, 3) float, mm

    Returns
    -------
    MouthInterior or None (the lips bound no hole)
    """
    from ..models.mouth import inner_lip_loop

    v = np.asarray(neutral, np.float64)
    if inner_lip_loop(np.asarray(faces, np.int64), definition) is None:
        return None
    inner = v[np.asarray(definition.inner)[60 - 17:68 - 17]]
    centre = inner.mean(0)
    half = 1.0 * np.linalg.norm(inner[0, :2] - inner[4, :2])       # corners 60 and 64
    x = np.linspace(-half, half, _ACROSS)
    gx, gy = np.meshgrid(x, _ROWS)
    points = np.stack([centre[0] + gx, centre[1] + gy, centre[2] - MOUTH_DEPTH - _ARCH * gx ** 2], -1).reshape(-1, 3)
    gaps = 1.0 - 0.18 * (np.abs(((x / 4.5) + 0.5) % 1.0 - 0.5) < 0.08)   # a gap every 4.5 mm
    colors = np.concatenate([np.outer(gaps if c is _TEETH else np.ones_like(x), c) for c in _ROW_COLOURS])
    grid = np.arange(len(_ROWS) * _ACROSS).reshape(len(_ROWS), _ACROSS)
    a, b, c, d = grid[:-1, :-1].ravel(), grid[:-1, 1:].ravel(), grid[1:, :-1].ravel(), grid[1:, 1:].ravel()
    tris = np.concatenate([np.c_[a, b, c], np.c_[b, d, c]]).astype(np.int64)
    return MouthInterior(points, tris, colors)


def shade(mesh, faces, albedo, camera) -> np.ndarray:
    """``(n, 3)`` per-vertex colours in [0, 1]: ``albedo`` lit by a Lambertian light fixed to the camera.

    ``albedo * (AMBIENT + (1 - AMBIENT) * max(0, n . l))``, ``n`` the area-weighted vertex normals of
    ``mesh (n, 3)`` mm (turned to face +z, the model's front), ``l`` :data:`LIGHT` seen from the
    model (the camera's rotation undone): the shading follows the surface's bends (an expression
    changes it) and the head's turn.
    """
    from ..mesh import vertex_normals

    n = vertex_normals(mesh, faces)
    if n[:, 2].sum() < 0:                      # the triangles wind the other way: face the front
        n = -n
    light = np.asarray(LIGHT, float) / np.linalg.norm(LIGHT)
    diffuse = np.clip(n @ (camera.rotation.T @ light), 0.0, 1.0)
    return np.clip(np.asarray(albedo, float) * (AMBIENT + (1.0 - AMBIENT) * diffuse)[:, None], 0.0, 1.0)


def expressive_mesh(scene: VideoScene, mesh, camera, interior: MouthInterior | None = None):
    """``(vertices, faces, colors)`` of one frame with appearance that depends on the expression.

    The face shaded by :func:`shade` for ``mesh (n, 3)`` mm under ``camera``, and the mouth
    interior (:func:`mouth_interior`, default built from the scene) behind the lips, dimmed to
    the ambient light and a half.
    """
    if interior is None:
        interior = mouth_interior(scene.faces, scene.definition, scene.neutral)
    colors = shade(mesh, scene.faces, scene.colors, camera)
    if interior is None:
        return np.asarray(mesh, float), scene.faces, colors
    n = len(mesh)
    return (np.r_[np.asarray(mesh, float), interior.points], np.r_[scene.faces, interior.faces + n],
            np.r_[colors, interior.colors * (0.5 + 0.5 * AMBIENT)])


def supersampled_camera(camera, factor: int):
    """``camera`` for an image ``factor`` times larger whose ``factor x factor`` blocks are the original's pixels.

    Pixel ``i`` of the original image covers ``[i - 1/2, i + 1/2]``; the block of pixels
    ``factor i .. factor i + factor - 1`` covers the same, so ``X = factor x + (factor - 1) / 2``.
    """
    from dataclasses import replace

    k = int(factor)
    return replace(camera, scale=camera.scale * k, tx=camera.tx * k + (k - 1) / 2, ty=camera.ty * k + (k - 1) / 2)


def render_video_scene(scene: VideoScene, *, shading: str = "albedo", background=(0, 0, 0), backend: str = "auto",
                       vertices=None, frames=None, progress: bool = False, appearance: str = "albedo",
                       supersample: int = 1) -> np.ndarray:
    """The scene's frames rendered with :func:`facegeo.render.render_face`: (F', size, size, 3) uint8.

    Parameters
    ----------
    shading : "albedo" | "shaded"
        ``"shaded"`` needs GL (as does ``backend="egl"/"osmesa"``).
    background : 3 ints in [0, 255]
    backend : str
        As :func:`~facegeo.render.render_face`.
    vertices : (F, n, 3) float, mm, optional
        Other meshes to render under the scene's cameras (e.g. a magnified trajectory through
        :func:`scene_vertices`); default the scene's own.
    frames : sequence of int, optional
        Which frames (default all, ``F' = F``).
    progress : bool
        A progress bar on stderr (:mod:`facegeo.progress`).
    appearance : "albedo" | "expressive"
        ``"expressive"``: each frame's colours shaded by its own surface (:func:`shade`) and a mouth
        interior with teeth behind the lips (:func:`expressive_mesh`), rendered as albedo (no GL);
        needs ``shading="albedo"``.
    supersample : int, >= 1
        Render ``supersample`` times larger and average each block of pixels (an antialiased
        image, the same camera: :func:`supersampled_camera`). Edge pixels then mix the face and
        the background.
    """
    from ..progress import progress as progress_bar
    from ..render import render_face

    verts = scene.vertices if vertices is None else check_array(
        "vertices", vertices, (scene.frames, scene.vertices.shape[1], 3))
    picks = range(scene.frames) if frames is None else [int(k) for k in frames]
    if any(not 0 <= k < scene.frames for k in picks):
        raise InputError(f"frames: expected indices in 0..{scene.frames - 1}")
    if appearance not in APPEARANCES:
        raise UnknownNameError(f"appearance: unknown {appearance!r}; known: {', '.join(APPEARANCES)}")
    if appearance == "expressive" and shading != "albedo":
        raise InputError("appearance 'expressive' shades the colours itself: use shading='albedo'")
    k = int(supersample)
    if k < 1:
        raise InputError(f"supersample: expected an integer >= 1, got {supersample!r}")
    interior = mouth_interior(scene.faces, scene.definition, scene.neutral) if appearance == "expressive" else None
    size = scene.size * k
    out = np.empty((len(picks), scene.size, scene.size, 3), np.uint8)
    with progress_bar(total=len(picks), desc="render", enabled=progress) as bar:
        for i, t in enumerate(picks):
            cam = scene.cameras[t] if k == 1 else supersampled_camera(scene.cameras[t], k)
            if appearance == "expressive":
                v, f, c = expressive_mesh(scene, verts[t], scene.cameras[t], interior)
            else:
                v, f, c = verts[t], scene.faces, scene.colors
            image = render_face(v, f, c, cam, size, shading=shading, backend=backend, background=background).image
            if k > 1:
                image = np.rint(image.reshape(scene.size, k, scene.size, k, 3).mean((1, 3))).astype(np.uint8)
            out[i] = image
            bar.update(1)
    return out


CLIP_METHODS = ("video", "per-frame", "first-frame")
"""The fits :func:`fit_clip` compares (``benchmarks/eval_video_fit.py``, ``render_tests/test_video_fit_ground_truth.py``)."""


def fit_clip(method: str, kind: str, track, models: dict, tensor, definition, *, family: str = "corpus",
             params: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(meshes (F, n, 3) mm, landmark rms (F,) px)`` of one method on a track ``(F, 68, 2)`` px.

    ``method``: ``"video"`` (:func:`facegeo.fit.fit_video`, ``params`` its keywords);
    ``"per-frame"`` (every frame alone with the same model: ``kind="tensor"``
    :func:`facegeo.fit.fit_tensor` on one photo, ``"mixture"`` :func:`facegeo.fit.fit_joint_mixture`
    of the frame with itself, one photo's posterior, no style offset); ``"first-frame"`` (the identity
    of frame 0 fitted alone as above, then every frame's camera and expression with that identity
    held and no temporal terms: the approximation of Dale et al.). ``models``: per-expression models,
    ``tensor`` their tensor (:func:`facegeo.fit.video.tensor_of_models`).
    """
    import warnings

    from ..fit import fit_joint_mixture, fit_tensor, fit_video

    if method not in CLIP_METHODS:
        raise UnknownNameError(f"method: unknown {method!r}; known: {', '.join(CLIP_METHODS)}")
    model = tensor if kind == "tensor" else models
    x = np.asarray(track, dtype=np.float64)

    def one_frame(xt):
        if kind == "tensor":
            res, gamma, _, _ = fit_tensor([xt], tensor, definition, family=family)
            return res[0], gamma
        j = fit_joint_mixture(xt, xt, models, definition, family=family, prior_style=None)
        return j.target, j.identity

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)      # not-converged notes: the metrics say how it went
        if method == "per-frame":
            out = [one_frame(xt)[0] for xt in x]
            return np.stack([r.vertices for r in out]), np.array([r.rms for r in out])
        if method == "video":
            fit = fit_video(x, model, definition, kind=kind, family=family, **(params or {}))
        else:
            fit = fit_video(x, model, definition, kind=kind, family=family, identity=one_frame(x[0])[1],
                            smooth=0.0, smooth2=0.0)
    return np.stack([fit.vertices(k) for k in range(len(x))]), fit.rms


def clip_metrics(meshes: np.ndarray, scene: VideoScene) -> dict:
    """Errors of fitted meshes ``(F, n, 3)`` mm against the scene (means over frames, mm, no alignment).

    ``mesh``: RMS vertex distance to the true mesh; ``expr``: RMS distance of the fitted change since
    frame 0 to the true change (the expression part: every clip starts neutral); ``jitter``: mean over
    frames and vertices of ``|v_t+1 - 2 v_t + v_t-1|``; ``truth``: the true meshes' own jitter.
    """
    truth = scene.vertices
    m = check_array("meshes", meshes, truth.shape)

    def rms(d):
        return np.sqrt(np.mean(np.sum(d ** 2, axis=2), axis=1))

    def jitter(v):
        return float(np.linalg.norm(np.diff(v, 2, axis=0), axis=2).mean())

    return {"mesh": float(rms(m - truth).mean()), "expr": float(rms((m - m[:1]) - (truth - truth[:1])).mean()),
            "jitter": jitter(m), "truth": jitter(truth)}
