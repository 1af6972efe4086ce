"""Fits on real annotated photos (issue 13): plausibility, held-out landmark groups, jaw silhouette.

Data: the 6 photos of ``<shared data>/faces`` with their manual iBUG-68 annotations (``.pts``,
1-based; :func:`facegeo.landmarks.io.read_landmarks` makes them 0-based). Fitters:

- ``sfm``: what ``facegeo fit --model sfm`` runs: :func:`facegeo.fit.fit_single`, "sfm" family
  defaults, on one model with the 6 blendshapes as continuous coefficients
  (:func:`facegeo.models.sfm.blendshape_model`, prior SD :data:`facegeo.fit.defaults.SFM_BLEND_SD`; ``--sfm-model
  blend:SD`` for another SD, ``discrete``: model selection over the per-expression models of 64 sampled SFM
  identities, before session 11);
- ``eos``: eos-py's ``fit_shape_and_pose`` on the SFM with its 6 blendshapes, contour fitting,
  ``--iterations`` (5) alternations, as ``benchmarks/bench_eos.py`` calls it;
- ``corpus``: what ``facegeo fit`` runs by default: the corpus's per-expression models, "corpus"
  family defaults, model selection with :data:`facegeo.fit.defaults.REAL_FACE_NEUTRAL_MARGIN`.

Figures (distances in eye-corner distances: the annotated outer eye corners, iBUG 37 and 46):

a. the Mahalanobis norm of every fit's shape coefficients (:attr:`facegeo.fit.FitResult.mahalanobis`;
   eos: its 63 SFM shape coefficients) against the norm that 99 % of faces drawn from the
   model's prior stay under (:func:`facegeo.fit.plausibility_limit`);
b. leave-one-group-out error: each group (brows, eyes, nose, mouth, jaw) is left out of the fit in
   turn (facegeo: its weights set to 0; eos: its landmarks not handed over) and scored on that
   group only (all three fitters; the corpus's inner points all have a vertex, scored over the same
   points as the SFM's). Inner groups: the distance from each annotated point to the projection of its
   model vertex, over the points the SFM maps to a vertex (``SurreyModel.mapped``; the two inner
   mouth corners have none). The jaw: the distance from each of the 17 annotated jaw points to the
   fitted mesh's projected silhouette (below), since a held-out jaw point has no vertex of its own;
c. jaw silhouette: the mean distance from the 17 annotated jaw points to the outline of the
   fitted mesh as the fitted camera sees it (the front-facing triangles, :func:`facegeo.viz.front_faces`,
   filled at 1/8 px and their outer boundary traced; point-to-polyline distance), with all
   landmarks in the fit. ``signed``: positive where the annotated point lies inside the outline,
   i.e. where the mesh runs outside the real jaw.

``--sheets DIR`` also writes, per model, a contact sheet of every photo's fit (the mesh drawn on the
photo, cropped to the face, and two pyvista views of the fitted mesh, front and turned 50 deg;
JPEG). Run::

    python benchmarks/eval_real_photos.py [--iterations 5] [--contour RULE] [--sheets docs/real_fits]
    python benchmarks/eval_real_photos.py --validate 40      # the jaw rule's validation (franck, cap12 frames)
    python benchmarks/eval_real_photos.py --validate 40 --rules session10   # session 10's outline strip
    python benchmarks/eval_real_photos.py --outline none     # the silhouette rule on the 17 jaw paths only
    python benchmarks/eval_real_photos.py --validate 40 --rules "silhouette/normal*4#3:5"   # 3 lower-face modes, SD 5 mm
    python benchmarks/eval_real_photos.py --validate 20 --validate-fitters sfm eos --sfm-prior-factor 1 0.3   # held-out error, SFM settings
    python benchmarks/eval_real_photos.py --validate 30 --validate-fitters sfm --sfm-model discrete blend:2 blend:4   # continuous blendshapes
    python benchmarks/eval_real_photos.py --jaw-modes none   # without the lower-face modes
    python benchmarks/eval_real_photos.py --jaw-residual point   # the silhouette rule with point residuals
    python benchmarks/eval_real_photos.py --timing 10        # CPU per corpus fit, point vs outline residual

The table is printed (and written with ``--output``).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout
sys.path.insert(0, str(Path(__file__).resolve().parent))         # bench_eos beside this file

from facegeo.landmarks.definition import GROUPS, N_JAW  # noqa: E402

LEFT_OUT = {"brows": ("right_brow", "left_brow"), "eyes": ("right_eye", "left_eye"), "nose": ("nose",),
            "mouth": ("mouth",), "jaw": ("jaw",)}
"""Held-out groups of figure b -> the :data:`facegeo.landmarks.definition.GROUPS` they cover."""

EYE_CORNERS = (36, 45)
"""0-based iBUG indices of the outer eye corners (1-based 37 and 46): the unit of every distance."""

SUBPIXEL = 8
"""Silhouette raster resolution: 1 / SUBPIXEL px."""


def group_points(name: str) -> np.ndarray:
    """0-based landmark indices of a held-out group of :data:`LEFT_OUT`."""
    return np.concatenate([np.asarray(GROUPS[g]) for g in LEFT_OUT[name]])


def eye_corner_distance(landmarks: np.ndarray) -> float:
    """Distance (px) between the annotated outer eye corners of ``landmarks (68, 2)``."""
    return float(np.linalg.norm(landmarks[EYE_CORNERS[0]] - landmarks[EYE_CORNERS[1]]))


def silhouette_outline(vertices_image, faces, points=None) -> np.ndarray:
    """``(p, 2)`` float64 px: the outer boundary of the projected mesh, a closed polyline.

    The boundary of the largest connected region covered by the front-facing triangles
    (:func:`facegeo.viz.front_faces`) of ``vertices_image (n, >=2)`` px, filled at ``1 / SUBPIXEL``
    px (the raster also spans ``points (k, 2)``, so that distances to them can be taken).
    """
    import cv2

    from facegeo.viz import front_faces

    v = np.asarray(vertices_image, dtype=np.float64)[:, :2]
    tri = front_faces(v, faces)
    used = v[np.unique(tri)]
    pts = used if points is None else np.concatenate([used, np.asarray(points, np.float64).reshape(-1, 2)])
    lo = np.floor(pts.min(0)) - 2.0
    size = np.ceil((pts.max(0) + 2.0 - lo) * SUBPIXEL).astype(int) + 1
    mask = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillPoly(mask, list(np.round((v[tri] - lo) * SUBPIXEL).astype(np.int32)), 1)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return max(contours, key=cv2.contourArea)[:, 0, :] / SUBPIXEL + lo


def silhouette_distances(vertices_image, faces, points) -> np.ndarray:
    """Signed distance (px) from each of ``points (k, 2)`` px to :func:`silhouette_outline`.

    Returns
    -------
    (k,) float64, px: positive inside the outline (the mesh covers the point), negative outside.
    """
    import cv2

    outline = silhouette_outline(vertices_image, faces, points)
    poly = np.round(outline * SUBPIXEL).astype(np.int32)[:, None, :]     # exact: the outline is on that grid
    q = np.asarray(points, dtype=np.float64).reshape(-1, 2) * SUBPIXEL
    return np.array([cv2.pointPolygonTest(poly, (float(x), float(y)), True) for x, y in q]) / SUBPIXEL


@dataclass
class Fit:
    """One fit: model-space vertices ``(n, 3)`` mm, their projection ``(n, 2)`` px, the shape's
    Mahalanobis norm and its 99 % limit (SD), and the chosen expression model."""

    vertices: np.ndarray
    vertices_image: np.ndarray
    sd: float
    limit: float
    model: str = ""
    landmark_vertices: np.ndarray | None = None


class Fitters:
    """The three fitters of the module docstring, each ``fit(name, landmarks, width, height, left_out)``."""

    def __init__(self, data: Path, iterations: int, contour: str | None, prior_factor: float = 1.0,
                 components: int | None = None, sfm_prior_factor: float = 1.0, sfm_contour: str | None = None,
                 sfm_model: str | None = None):
        from bench_eos import EosFitter

        from facegeo.cli._common import resolve_model
        from facegeo.corpus import MODEL_COMPONENTS, corpus_models
        from facegeo.models.sfm import load_sfm

        self.eos = EosFitter(data / "sfm", iterations)
        self.contour = contour
        self.prior_factor = float(prior_factor)          # the corpus fit's prior, times its tuned value
        self.sfm_prior_factor = float(sfm_prior_factor)  # the SFM fit's prior, times its tuned value
        self.sfm_contour = sfm_contour                   # the SFM fit's jaw rule (None: self.contour)
        self.sfm_model = sfm_cli_model() if sfm_model is None else sfm_model   # the SFM fit's model (SFM_MODELS)
        corpus = resolve_model("corpus") if components == MODEL_COMPONENTS else corpus_models(components=components)
        self.models = {"sfm": resolve_model("sfm"), "corpus": corpus}
        self.surrey = load_sfm(data / "sfm", n_identities=2)
        self.mapped = self.surrey.mapped                                   # (68,) bool: SFM points with a vertex
        self._blend = {}

    def sfm_models(self):
        """The SFM fit's models for :attr:`sfm_model`: ``"discrete"`` (``facegeo fit --model sfm``'s per-expression
        models) or ``"blend:SD"`` (:func:`facegeo.models.sfm.blendshape_model`, blendshape prior SD ``SD``)."""
        if self.sfm_model == "discrete":
            return self.models["sfm"][0]
        sd = parse_sfm_model(self.sfm_model)
        if sd not in self._blend:
            from facegeo.models.sfm import blendshape_model

            self._blend[sd] = blendshape_model(self.surrey, sd)
        return self._blend[sd]

    def faces(self, name: str) -> np.ndarray:
        return self.models["sfm" if name == "eos" else name][1]

    def definition(self, name: str):
        return self.models["sfm" if name == "eos" else name][2]

    def fit(self, name: str, landmarks, width: int, height: int, left_out: str | None = None) -> Fit:
        from facegeo.fit import fit_defaults, fit_single, plausibility_limit
        from facegeo.fit.defaults import REAL_FACE_NEUTRAL_MARGIN

        out = set(group_points(left_out).tolist()) if left_out else set()
        if name == "eos":
            keep = [i for i in range(68) if i not in out]
            vertices, camera, shape = self.eos.fit(landmarks, width, height, keep=keep)
            vi = vertices @ camera[:2, :3].T + camera[:2, 3]
            return Fit(vertices, vi, float(np.linalg.norm(shape)), plausibility_limit(shape.size), "eos")
        models, _, definition = self.models[name]
        if name == "sfm":
            models = self.sfm_models()
        weights = fit_defaults("single", name)["weights"]
        for g in LEFT_OUT.get(left_out, ()):
            weights[g] = 0.0
        margin = REAL_FACE_NEUTRAL_MARGIN if name == "corpus" else None      # as facegeo fit
        factor = self.prior_factor if name == "corpus" else self.sfm_prior_factor
        prior = fit_defaults("single", name)["prior"] * factor if factor != 1.0 else None
        rule = self.sfm_contour if name == "sfm" and self.sfm_contour is not None else self.contour
        r = fit_single(landmarks, models, definition, weights=weights, prior=prior, contour=rule, family=name,
                       neutral_margin=margin)
        return Fit(r.vertices, np.asarray(r.vertices_image)[:, :2], r.mahalanobis, r.mahalanobis_limit, r.model_name,
                   r.landmark_vertices)

    def held_out_error(self, name: str, fit: Fit, landmarks, group: str) -> float:
        """Mean distance (px) of a held-out group's annotated points from the fit (module docstring, b)."""
        idx = group_points(group)
        if group == "jaw":
            return float(np.mean(np.abs(silhouette_distances(fit.vertices_image, self.faces(name), landmarks[idx]))))
        idx = idx[self.mapped[idx]]
        verts = self.definition(name).inner[idx - N_JAW]
        return float(np.mean(np.linalg.norm(fit.vertices_image[verts] - landmarks[idx], axis=1)))


def load_cases(faces: Path):
    """``[(stem, landmarks (68, 2), image (H, W, 3) uint8)]`` of the annotated photos."""
    from facegeo.imageio import load_image
    from facegeo.landmarks.io import read_landmarks

    return [(p.stem, read_landmarks(p), load_image(p.with_suffix(".png"))) for p in sorted(faces.glob("*.pts"))
            if p.with_suffix(".png").is_file()]


def evaluate(fitters: Fitters, cases) -> dict:
    """Every figure per photo: ``rows[stem][fitter]`` with ``sd``, ``limit``, ``model``, ``jaw`` (c, mean
    |distance| / eye-corner distance), ``jaw_signed`` and ``logo`` (group -> b, / eye-corner distance)."""
    rows = {}
    for stem, x, image in cases:
        h, w = image.shape[:2]
        iod = eye_corner_distance(x)
        rows[stem] = {}
        for name in ("sfm", "eos", "corpus"):
            full = fitters.fit(name, x, w, h)
            d = silhouette_distances(full.vertices_image, fitters.faces(name), x[:N_JAW]) / iod
            logo = {g: fitters.held_out_error(name, fitters.fit(name, x, w, h, g), x, g) / iod for g in LEFT_OUT}
            rows[stem][name] = {"sd": full.sd, "limit": full.limit, "model": full.model, "jaw": float(np.mean(np.abs(d))),
                                "jaw_signed": float(np.mean(d)), "logo": logo, "fit": full}
        r = rows[stem]
        print(f"{stem}: SD sfm {r['sfm']['sd']:.1f} eos {r['eos']['sd']:.1f} corpus {r['corpus']['sd']:.1f}; "
              f"jaw-silhouette sfm {r['sfm']['jaw']:.4f} eos {r['eos']['jaw']:.4f} corpus {r['corpus']['jaw']:.4f}",
              flush=True)
    return rows


def format_table(rows) -> str:
    """Markdown: per photo a, b (mean over the 5 groups) and c; then means, and b per group."""
    f4 = lambda v: f"{v:.4f}"
    head = ("| photo | SD sfm | SD eos | SD corpus | held-out sfm | held-out eos | held-out corpus | "
            "jaw-silhouette sfm | jaw-silhouette eos | jaw-silhouette corpus | corpus signed | corpus model |")
    lines = [head, "|" + "---|" * 12]
    col = lambda n, k: [rows[s][n][k] for s in rows]
    logo_mean = lambda n, s: float(np.mean(list(rows[s][n]["logo"].values())))
    for s, r in rows.items():
        lines.append(f"| {s} | {r['sfm']['sd']:.1f} | {r['eos']['sd']:.1f} | {r['corpus']['sd']:.1f} | "
                     f"{f4(logo_mean('sfm', s))} | {f4(logo_mean('eos', s))} | {f4(logo_mean('corpus', s))} | "
                     f"{f4(r['sfm']['jaw'])} | "
                     f"{f4(r['eos']['jaw'])} | {f4(r['corpus']['jaw'])} | {r['corpus']['jaw_signed']:+.4f} | "
                     f"{r['corpus']['model']} |")
    m = lambda v: float(np.mean(v))
    lines.append(f"| **mean** | {m(col('sfm', 'sd')):.1f} | {m(col('eos', 'sd')):.1f} | {m(col('corpus', 'sd')):.1f} | "
                 f"{f4(m([logo_mean('sfm', s) for s in rows]))} | {f4(m([logo_mean('eos', s) for s in rows]))} | "
                 f"{f4(m([logo_mean('corpus', s) for s in rows]))} | "
                 f"{f4(m(col('sfm', 'jaw')))} | {f4(m(col('eos', 'jaw')))} | {f4(m(col('corpus', 'jaw')))} | "
                 f"{m(col('corpus', 'jaw_signed')):+.4f} | |")
    first = next(iter(rows.values()))
    lines += ["", "99 % limits (SD): sfm " + f"{first['sfm']['limit']:.1f}, eos {first['eos']['limit']:.1f}, corpus "
              f"{first['corpus']['limit']:.1f}.", "",
              "| held-out group (eye-corner distances) | " + " | ".join(LEFT_OUT) + " | mean |",
              "|" + "---|" * (len(LEFT_OUT) + 2)]
    for n in ("sfm", "eos", "corpus"):
        per = [m([rows[s][n]["logo"][g] for s in rows]) for g in LEFT_OUT]
        lines.append(f"| {n} | " + " | ".join(f4(v) for v in per) + f" | {f4(m(per))} |")
    return "\n".join(lines)


def face_crop(image, landmarks, height: int = 260):
    """The face region of ``image`` around ``landmarks`` (a square 1.8x their extent), resized to ``height`` px."""
    import cv2

    c = (landmarks.min(0) + landmarks.max(0)) / 2
    r = 0.9 * float(np.ptp(landmarks, axis=0).max())
    h, w = image.shape[:2]
    x0, y0 = int(max(0, c[0] - r)), int(max(0, c[1] - 1.1 * r))
    x1, y1 = int(min(w, c[0] + r)), int(min(h, c[1] + 0.9 * r))
    crop = image[y0:y1, x0:x1]
    s = height / crop.shape[0]
    return cv2.resize(crop, (max(1, int(round(crop.shape[1] * s))), height), interpolation=cv2.INTER_AREA)


def mesh_views(vertices, faces, definition, height: int = 260):
    """Two pyvista views (front, turned 50 deg to the subject's left) of a model-space mesh, RGB uint8."""
    from facegeo.inspect import build_plotter

    views = []
    for azimuth in (0.0, 50.0):
        p = build_plotter(vertices, faces, landmarks=definition.inner, contour=definition.contour_vertices,
                          window_size=(height, height), title=" ")
        p.camera.azimuth = azimuth
        try:
            views.append(np.asarray(p.screenshot(return_img=True))[..., :3])
        finally:
            p.close()
    return views


def fit_picture(image, fit: Fit, faces, landmarks):
    """The fit drawn on its photo: front-facing wireframe, projected outline (magenta), annotations (green)."""
    import cv2

    from facegeo.viz import draw_landmarks, draw_wireframe, front_faces, to_rgb

    img = to_rgb(image)
    wire = draw_wireframe(img, fit.vertices_image, front_faces(fit.vertices_image, faces), color=(170, 170, 255))
    img = (0.55 * img + 0.45 * wire).astype(np.uint8)
    outline = silhouette_outline(fit.vertices_image, faces)
    thick = max(1, int(round(eye_corner_distance(landmarks) / 60)))
    cv2.polylines(img, [np.round(outline * 16).astype(np.int32)], True, (255, 0, 255), thick, cv2.LINE_AA, 4)
    return draw_landmarks(img, landmarks, color=(0, 255, 0), radius=thick + 1)


def write_sheets(folder: Path, fitters: Fitters, cases, rows) -> list[Path]:
    """One contact sheet per fitter (``sfm.jpg``, ``corpus.jpg``, ``eos.jpg``) in ``folder`` (JPEG):
    a row per photo with :func:`fit_picture` cropped to the face and :func:`mesh_views`."""
    import cv2

    from facegeo.fileio import atomic_open
    from facegeo.viz import panel

    written = []
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("sfm", "corpus", "eos"):
        faces, definition = fitters.faces(name), fitters.definition(name)
        lines = []
        for stem, x, image in cases:
            row = rows[stem][name]
            fit = row["fit"]
            label = f"{stem.split('_')[-1]} {fit.model} {fit.sd:.1f} SD jaw {row['jaw']:.3f}"
            lines.append(panel([face_crop(fit_picture(image, fit, faces, x), x),
                                *mesh_views(fit.vertices, faces, definition)],
                               [label, "fitted mesh", "turned 50 deg"]))
        width = max(im.shape[1] for im in lines)
        sheet = np.concatenate([np.pad(im, ((0, 0), (0, width - im.shape[1]), (0, 0)), constant_values=255)
                                for im in lines])
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
        path = folder / f"{name}.jpg"
        with atomic_open(path) as fh:
            fh.write(buf.tobytes())
        written.append(path)
    return written


VALIDATION_RULES = ("closest", "hull", "outward", "silhouette:0", "silhouette:1", "silhouette:2",
                    "closest/normal", "silhouette/point", "silhouette/point*2", "silhouette/point*4",
                    "silhouette/normal", "silhouette/normal*1.5", "silhouette/normal*2", "silhouette/normal*3",
                    "silhouette/normal*4", "silhouette/normal*8", "silhouette/normal*2@0.1",
                    "silhouette/normal*4@0.1", "silhouette/normal*2+fit", "silhouette/normal*4+fit")
"""Jaw rules of ``--validate``: ``MODE[:W][/RESIDUAL[*A][@T][+N]][%F]``, a :data:`facegeo.fit.contour.CONTOUR_MODES`
name, with :data:`facegeo.fit.contour.SILHOUETTE_WINDOW` set to ``W``, the jaw residual
(:func:`jaw_setting`) set to ``RESIDUAL`` ("point" or "normal") with weight ``A``, tangent weight
``T`` and normals ``N`` ("landmarks" or "fit"), and :data:`facegeo.fit.contour.OUTLINE_FRACTIONS` set to
``F`` (:func:`parse_fractions`: comma-separated fractions, or ``none``); the parts left out keep the
library's values (a weight left out: 1)."""

SESSION10_RULES = ("silhouette/normal*4%none", "silhouette/normal*4%0.5", "silhouette/normal*4",
                   "silhouette/normal*4%0.25,0.5,0.75", "silhouette/normal*2", "silhouette/normal*8")
"""The rules of session 10's validation (``--rules session10``): the outline strip of
:data:`facegeo.fit.contour.OUTLINE_FRACTIONS` against none, and the jaw weight with it."""


def parse_fractions(text: str) -> tuple:
    """:data:`facegeo.fit.contour.OUTLINE_FRACTIONS` from ``"F1,F2,..."`` (each in (0, 1)) or ``"none"`` (``()``)."""
    from facegeo.errors import InputError

    if text.strip().lower() == "none":
        return ()
    try:
        out = tuple(float(f) for f in text.split(","))
    except ValueError:
        raise InputError(f"outline fractions: expected F1,F2,... or none, got {text!r}") from None
    if not all(0.0 < f < 1.0 for f in out):
        raise InputError(f"outline fractions: each must lie in (0, 1), got {text!r}")
    return out


def jaw_setting(mode: str, text: str) -> None:
    """Set the jaw residual of rule ``mode`` from ``RESIDUAL[*A][@T][+N]``
    (:func:`facegeo.fit.contour.parse_jaw_residual`:
    :data:`~facegeo.fit.contour.JAW_RESIDUAL`, :data:`~facegeo.fit.contour.OUTLINE_TANGENT_WEIGHT`,
    :data:`~facegeo.fit.contour.OUTLINE_NORMAL`); callers restore them (:func:`saved_jaw_settings`)."""
    from facegeo.fit import contour

    residual, weight, tangent, normals = contour.parse_jaw_residual(text)
    contour.JAW_RESIDUAL[contour.check_contour(mode)] = (residual, weight)
    if tangent is not None:
        contour.OUTLINE_TANGENT_WEIGHT = tangent
    if normals is not None:
        contour.OUTLINE_NORMAL = normals


def saved_jaw_settings() -> tuple:
    """The jaw-rule module settings :func:`validate_rules` and ``--jaw-residual`` change, to restore."""
    from facegeo.fit import contour, defaults

    return (dict(contour.JAW_RESIDUAL), contour.OUTLINE_TANGENT_WEIGHT, contour.SILHOUETTE_WINDOW, contour.OUTLINE_NORMAL,
            contour.OUTLINE_FRACTIONS, defaults.JAW_MODES["corpus"])


def restore_jaw_settings(saved: tuple) -> None:
    from facegeo.fit import contour, defaults

    contour.JAW_RESIDUAL.clear()
    contour.JAW_RESIDUAL.update(saved[0])
    (contour.OUTLINE_TANGENT_WEIGHT, contour.SILHOUETTE_WINDOW, contour.OUTLINE_NORMAL,
     contour.OUTLINE_FRACTIONS) = saved[1:5]
    defaults.JAW_MODES["corpus"] = saved[5]


def parse_jaw_modes(text: str):
    """:data:`facegeo.fit.defaults.JAW_MODES` of the corpus from ``"N:SD[:raw]"`` (N modes, SD mm; raw: not
    orthogonalised against the identity basis) or ``"none"``."""
    from facegeo.errors import InputError

    if text.strip().lower() == "none":
        return None
    count, _, sd = text.partition(":")
    sd, _, kind = sd.partition(":")
    if kind not in ("", "raw"):
        raise InputError(f"jaw modes: expected N[:SD[:raw]] or none, got {text!r}")
    try:
        out = (int(count), float(sd or 5.0)) + ((False,) if kind == "raw" else ())
    except ValueError:
        raise InputError(f"jaw modes: expected N[:SD[:raw]] or none, got {text!r}") from None
    if not 0 <= out[0] <= 5 or not out[1] > 0:
        raise InputError(f"jaw modes: N in 0..5 and SD > 0 (mm), got {text!r}")
    return out if out[0] else None


SFM_MODELS = ("discrete", "blend:SD")
"""``--sfm-model`` values: the per-expression models of ``facegeo fit --model sfm``, or one linear model with
the 6 blendshapes as continuous coefficients of prior SD ``SD`` blendshapes (as eos, without its NNLS)."""


def sfm_cli_model() -> str:
    """The ``--sfm-model`` of what ``facegeo fit --model sfm`` runs on one photo (``bench_eos.cli_model``)."""
    from bench_eos import cli_model

    model = cli_model()
    return "discrete" if model == "expressions" else model


def parse_sfm_model(text: str) -> float:
    """The blendshape SD of ``"blend:SD"`` (:data:`SFM_MODELS`; :func:`bench_eos.parse_blend`)."""
    from bench_eos import parse_blend

    return parse_blend(text, "--sfm-model")


def validation_frames(video: Path, count: int) -> list:
    """``[(frame, landmarks (68, 2))]``: ``count`` frames of ``video`` evenly spread (first at 0), with
    facegeo's detector's landmarks (dlib, largest face); frames without a face are left out."""
    from facegeo.errors import InputError
    from facegeo.landmarks.detect import detect_landmarks
    from facegeo.video.io import probe_video, read_video_frames

    n = probe_video(video).reported_frames or 1000
    frames = [int(f) for f in np.linspace(0, n - 1, count, endpoint=False).round()]
    out = []
    for f, image in zip(frames, read_video_frames(video, frames)):
        try:
            out.append((f, detect_landmarks(image)))
        except InputError:        # no face in this frame
            continue
    return out


VALIDATION_VIDEOS = ("franck.webm", "cap12_edit.webm")
"""The validation videos of ``--validate`` (``<shared data>/video``): franck, the thesis's talking face,
and cap12, a second person (one person alone cannot show a jaw the model does not cover)."""


def validate_rules(fitters: Fitters, sets: dict, rules=VALIDATION_RULES, held_out: bool = True) -> dict:
    """rule -> set -> mean |jaw-silhouette distance| (eye-corner distances) of the corpus fit over the
    frames of each set (the validation data for the jaw rule: the annotated photos stay the test set), with
    ``"mean"`` the mean over the sets, and ``"eos"``: eos's SFM fit on the same frames.

    Parameters
    ----------
    sets : dict name -> ``(frames, (width, height))``
        ``frames`` as :func:`validation_frames` returns them; the size (px) is for eos's camera.

    Also printed per rule and set: the inner landmarks' mean distance to their vertices, the jaw points'
    mean distance to their matched vertices (eye-corner distances), the CPU seconds per fit and, for the
    ``"silhouette"`` rules and ``held_out``, the leave-one-group-out error (figure b of the module docstring,
    mean over the groups; the jaw rule must not make it worse).
    """
    import time

    from facegeo.fit import contour

    saved, saved_rule = saved_jaw_settings(), fitters.contour
    out = {}
    try:
        for rule in rules:
            restore_jaw_settings(saved)
            rest, _, modes = rule.partition("#")
            head, _, fractions = rest.partition("%")
            head, _, residual = head.partition("/")
            mode, _, window = head.partition(":")
            fitters.contour = mode
            if window:
                contour.SILHOUETTE_WINDOW = int(window)
            if residual:
                jaw_setting(mode, residual)
            if fractions:
                contour.OUTLINE_FRACTIONS = parse_fractions(fractions)
            if modes:
                from facegeo.fit import defaults

                defaults.JAW_MODES["corpus"] = parse_jaw_modes(modes)
            out[rule] = {}
            for set_name, (frames, _) in sets.items():
                d, inner, matched, signed, sd = [], [], [], [], []
                cpu = time.process_time()
                for _, x in frames:
                    fit = fitters.fit("corpus", x, 0, 0)
                    iod = eye_corner_distance(x)
                    signed.append(silhouette_distances(fit.vertices_image, fitters.faces("corpus"), x[:N_JAW]) / iod)
                    d.append(np.mean(np.abs(signed[-1])))
                    sd.append(fit.sd)
                    proj = fit.vertices_image[fit.landmark_vertices]
                    dist = np.linalg.norm(proj - x, axis=1) / iod
                    inner.append(dist[N_JAW:].mean())
                    matched.append(dist[:N_JAW].mean())
                cpu = (time.process_time() - cpu) / max(len(frames), 1)
                out[rule][set_name] = float(np.mean(d))
                held = ""
                if mode == "silhouette" and held_out:
                    logo = [fitters.held_out_error("corpus", fitters.fit("corpus", x, 0, 0, g), x, g)
                            / eye_corner_distance(x) for _, x in frames for g in LEFT_OUT]
                    held = f", held-out {np.mean(logo):.4f}"
                print(f"validation {rule} {set_name}: corpus jaw-silhouette {out[rule][set_name]:.4f}, inner "
                      f"{np.mean(inner):.4f}, jaw to matched vertex {np.mean(matched):.4f}{held} over {len(d)} frames; "
                      f"{cpu * 1e3:.0f} ms CPU per fit; SD mean {np.mean(sd):.1f} max {np.max(sd):.1f}; signed per jaw "
                      "point 0..16: " + " ".join(f"{v:+.3f}" for v in np.mean(signed, axis=0)), flush=True)
            out[rule]["mean"] = float(np.mean([out[rule][n] for n in sets]))
            print(f"validation {rule} mean over {', '.join(sets)}: {out[rule]['mean']:.4f}", flush=True)
    finally:
        restore_jaw_settings(saved)
        fitters.contour = saved_rule
    out["eos"] = {}
    for set_name, (frames, size) in sets.items():      # for comparison: eos's SFM fit
        d = []
        for _, x in frames:
            fit = fitters.fit("eos", x, *size)
            d.append(np.mean(np.abs(silhouette_distances(fit.vertices_image, fitters.faces("eos"), x[:N_JAW])))
                     / eye_corner_distance(x))
        out["eos"][set_name] = float(np.mean(d))
        print(f"validation eos (SFM, for comparison) {set_name}: jaw-silhouette {out['eos'][set_name]:.4f} over "
              f"{len(d)} frames", flush=True)
    out["eos"]["mean"] = float(np.mean([out["eos"][n] for n in sets]))
    print(f"validation eos mean over {', '.join(sets)}: {out['eos']['mean']:.4f}", flush=True)
    return out


def validate_held_out(fitters: Fitters, sets: dict, names=("sfm", "eos"), settings=((1.0, None),)) -> dict:
    """The leave-one-group-out error (figure b of the module docstring, eye-corner distances) of each fitter
    in ``names`` on the validation frames: ``out[label][set][group]`` with ``"mean"`` over the groups, and
    ``out[label]["all"]`` over the frames of every set. ``label``: the fitter's name; for ``"sfm"`` one row
    per ``(prior factor, jaw rule[, model])`` of ``settings`` (:class:`Fitters`' ``sfm_prior_factor``, ``sfm_contour``
    (None: the family's rule), ``sfm_model`` (default ``"discrete"``)), labelled ``sfm*F/RULE`` (``sfm*F/RULE/MODEL``
    for another model).

    Parameters
    ----------
    sets : dict name -> ``(frames, (width, height))``, as :func:`validate_rules` takes them.
    """
    saved = fitters.sfm_prior_factor, fitters.sfm_contour, fitters.sfm_model
    runs = []
    for f, rule, *model in (settings if "sfm" in names else ()):
        model = model[0] if model else "discrete"
        runs.append((f"sfm*{f:g}/{rule or 'default'}" + ("" if model == "discrete" else f"/{model}"), "sfm",
                     (f, rule, model)))
    runs += [(n, n, None) for n in names if n != "sfm"]
    out = {}
    try:
        for label, name, setting in runs:
            if name == "sfm":
                fitters.sfm_prior_factor, fitters.sfm_contour, fitters.sfm_model = setting
            out[label], every = {}, {g: [] for g in LEFT_OUT}
            for set_name, (frames, size) in sets.items():
                per = {g: [] for g in LEFT_OUT}
                for _, x in frames:
                    iod = eye_corner_distance(x)
                    for g in LEFT_OUT:
                        per[g].append(fitters.held_out_error(name, fitters.fit(name, x, *size, g), x, g) / iod)
                        every[g].append(per[g][-1])
                row = {g: float(np.mean(v)) for g, v in per.items()}
                row["mean"] = float(np.mean(list(row.values())))
                out[label][set_name] = row
                print(f"held-out {label} {set_name} ({len(frames)} frames): "
                      + " ".join(f"{g} {v:.4f}" for g, v in row.items()), flush=True)
            row = {g: float(np.mean(v)) for g, v in every.items()}
            row["mean"] = float(np.mean(list(row.values())))
            out[label]["all"] = row
            print(f"held-out {label} all: " + " ".join(f"{g} {v:.4f}" for g, v in row.items()), flush=True)
    finally:
        fitters.sfm_prior_factor, fitters.sfm_contour, fitters.sfm_model = saved
    return out


def time_fits(fitters: Fitters, cases, repeats: int, residuals=("point", None)) -> dict:
    """residual -> (CPU ms, wall ms) per corpus fit (as ``facegeo fit``: 8 models, selection, refit) over
    the photos, ``repeats`` times each; ``None``: the library's residual of the rule."""
    import time

    from facegeo.fit.defaults import CONTOUR

    mode = fitters.contour or CONTOUR["corpus"]
    saved = saved_jaw_settings()
    out = {}
    try:
        for residual in residuals:
            restore_jaw_settings(saved)
            if residual is not None:
                jaw_setting(mode, residual)
            from facegeo.fit import contour

            label = residual or "library ({}*{:g})".format(*contour.JAW_RESIDUAL[mode])
            fitters.fit("corpus", cases[0][1], 0, 0)                          # warm caches
            cpu, wall = time.process_time(), time.perf_counter()
            for _ in range(repeats):
                for _, x, _ in cases:
                    fitters.fit("corpus", x, 0, 0)
            n = repeats * len(cases)
            out[label] = ((time.process_time() - cpu) / n * 1e3, (time.perf_counter() - wall) / n * 1e3)
            print(f"timing {mode} {label}: {out[label][0]:.1f} ms CPU, {out[label][1]:.1f} ms wall per fit "
                  f"({n} fits; load average {os.getloadavg()[0]:.1f})", flush=True)
    finally:
        restore_jaw_settings(saved)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=None, help="shared data folder (default: facegeo.paths)")
    p.add_argument("--iterations", type=int, default=5, help="eos num_iterations")
    p.add_argument("--contour", default=None,
                   help="facegeo's jaw matching rule (facegeo.fit.contour; default: each family's, "
                        "facegeo.fit.defaults.CONTOUR)")
    p.add_argument("--jaw-residual", default=None, metavar="RESIDUAL[*A][@T][+N]",
                   help="the jaw residual of facegeo's rule for the corpus (point, normal; A: its weight, T: the "
                        "tangent weight, N: the normals, landmarks or fit; default: facegeo.fit.contour.JAW_RESIDUAL)")
    p.add_argument("--output", type=Path, default=None, help="also write the table (markdown) here")
    p.add_argument("--sheets", type=Path, default=None, help="write the contact sheets into this folder")
    p.add_argument("--timing", type=int, default=0, metavar="N",
                   help="only time the corpus fit on the photos, N repeats, point vs the library's jaw residual")
    p.add_argument("--validate", type=int, default=0, metavar="N",
                   help="only the jaw-rule validation: N frames of each validation video (franck, cap12) with "
                        "detected landmarks")
    p.add_argument("--videos", nargs="+", default=list(VALIDATION_VIDEOS),
                   help="the validation videos of --validate (files in <data>/video; default: franck and cap12)")
    p.add_argument("--rules", nargs="+", default=None,
                   help="the jaw rules of --validate (MODE[:W][/RESIDUAL[*A][@T][+N]][%%F][#N:SD[:raw]]; 'session10': "
                        "SESSION10_RULES; default: every rule of VALIDATION_RULES)")
    p.add_argument("--no-held-out", dest="held_out", action="store_false",
                   help="--validate without the leave-one-group-out fits (5 more fits per frame)")
    p.add_argument("--validate-fitters", nargs="+", default=None, choices=("sfm", "eos", "corpus"),
                   help="with --validate: instead of the jaw rules, the leave-one-group-out error of these fitters "
                        "(per group and mean) on the validation frames")
    p.add_argument("--sfm-prior-factor", type=float, nargs="+", default=[1.0],
                   help="the SFM fit's prior times this (with --validate-fitters sfm: one row per value)")
    p.add_argument("--sfm-contour", nargs="+", default=[None],
                   help="the SFM fit's jaw rule (facegeo.fit.contour; default: the family's; with --validate-fitters "
                        "sfm: one row per value and prior factor)")
    p.add_argument("--sfm-model", nargs="+", default=[sfm_cli_model()], metavar="discrete|blend:SD",
                   help="the SFM fit's model (SFM_MODELS; default discrete, what facegeo fit --model sfm runs; with "
                        "--validate-fitters sfm: one row per value, prior factor and rule)")
    p.add_argument("--prior-factor", type=float, default=1.0,
                   help="the corpus fit's prior times this (diagnosis: can a freer fit reach the jaw?)")
    p.add_argument("--components", default="31", metavar="K|all",
                   help="components of the corpus's per-expression models (default 31, what facegeo fit uses; "
                        "all: every identity, 63)")
    p.add_argument("--outline", default=None, metavar="F1,F2|none",
                   help="facegeo.fit.contour.OUTLINE_FRACTIONS for the silhouette rule (none: the 17 jaw paths only)")
    p.add_argument("--jaw-modes", default=None, metavar="N[:SD[:raw]]|none",
                   help="facegeo.fit.defaults.JAW_MODES of the corpus (N lower-face modes of SD mm; raw: not orthogonalised; "
                        "none: without)")
    args = p.parse_args(argv)
    from bench_eos import eos_data

    data = eos_data(args.data)
    if data is None:
        return 2
    components = None if args.components == "all" else int(args.components)
    from facegeo.errors import InputError

    try:
        for m in args.sfm_model:
            if m != "discrete":
                parse_sfm_model(m)
    except InputError as exc:
        p.error(str(exc))
    fitters = Fitters(data, args.iterations, args.contour, args.prior_factor, components, args.sfm_prior_factor[0],
                      args.sfm_contour[0], args.sfm_model[0])
    if args.jaw_residual:
        from facegeo.fit.defaults import CONTOUR

        jaw_setting(args.contour or CONTOUR["corpus"], args.jaw_residual)
    if args.outline is not None:
        from facegeo.fit import contour

        contour.OUTLINE_FRACTIONS = parse_fractions(args.outline)
    if args.jaw_modes is not None:
        from facegeo.fit import defaults

        defaults.JAW_MODES["corpus"] = parse_jaw_modes(args.jaw_modes)
    if args.validate:
        from facegeo.video.io import probe_video

        sets = {}
        for name in args.videos:
            info = probe_video(data / "video" / name)
            sets[Path(name).stem] = (validation_frames(data / "video" / name, args.validate), (info.width, info.height))
        if args.validate_fitters:
            settings = [(f, r, m) for m in args.sfm_model for f in args.sfm_prior_factor for r in args.sfm_contour]
            validate_held_out(fitters, sets, args.validate_fitters, settings)
            return 0
        rules = SESSION10_RULES if args.rules == ["session10"] else tuple(args.rules or VALIDATION_RULES)
        validate_rules(fitters, sets, rules, held_out=args.held_out)
        return 0
    cases = load_cases(data / "faces")
    if args.timing:
        time_fits(fitters, cases, args.timing)
        return 0
    rows = evaluate(fitters, cases)
    table = format_table(rows)
    print(table)
    if args.output:
        args.output.write_text(table + "\n")
    if args.sheets:
        for path in write_sheets(args.sheets, fitters, cases, rows):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
