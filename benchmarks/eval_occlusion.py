"""Landmarks under synthetic occlusion: sparse shape registration against dlib and the plain PDM.

Data (validation and test kept apart; parameters are chosen on validation only):

- ``rendered``: faces of unseen identities (``sample_identity(seed)``, seeds 7000+ for validation,
  8000+ for test; the corpus is family 0), random corpus expression, yaw +-30 / pitch +-10 deg,
  512 px, shaded, on clutter backgrounds; truth = the renderer's landmarks;
- ``real``: the annotated photos of ``../shared/data/faces`` (validation image_0001-0002, test
  the other four; dlib was trained on these LFPW images, so its figures are optimistic);
- ``franck``: frames of ``../shared/data/video/franck.webm`` (validation frames 100-550, test
  1000-1950); truth = dlib's landmarks on the clean frame (a stand-in: it favours dlib on the
  visible points).

Masks: ``hat``, ``hand``, ``scarf`` (thesis Fig. 2.4), ``texture`` (a patch cut from another
image). Every method starts from the same face box (dlib's on the clean image; the truth's
bounding box where dlib finds none). Methods:

- ``dlib``: dlib's 68-point predictor on the occluded image in that box;
- ``pdm``: the plain PDM projection of dlib's points (:meth:`PointDistributionModel.project`);
- ``sparse``: :func:`facegeo.localize.register.register` from dlib's points (refinement);
- ``sparse_box``: the same from the box alone (mean shape in the truth's bounding box enlarged 5 %;
  search radius 10, the other parameters as chosen for ``sparse``).

Two bounds beside them (not methods: they are given the true mask): ``flags*``, the PDM's
weighted fit of dlib's points with the true visible points as weights (what perfect flags would
give), and ``visible*``, the same fit of the *true* visible points (how well the shape model alone
completes the hidden points); both with the prior ``sigma^2`` of the chosen parameters.

Figures: normalised error (point distance / true eye-centre distance) of the occluded and of the
visible points, per mask; occlusion flags' precision / recall against the mask; detection rate
of dlib's HOG and MediaPipe's detector on the occluded images; a per-mask summary (markdown) of
the refinement with the parameters chosen on validation against the defaults.

The validation grid (:data:`GRID`) covers the search radius, the L1 weight ``lam``, the flagging
thresholds (``occlusion_ratio``, ``min_energy``), ``masked_start`` and the PDM prior ``sigma``;
the criterion is the mean over masks of the refinement's mean of occluded and visible errors.

    python benchmarks/eval_occlusion.py [--quick] [--model corpus|real]   # writes out/benchmarks/
    python benchmarks/eval_occlusion.py --diagnose [--split validation|test]   # completions given the true mask
    python benchmarks/eval_occlusion.py --model real --save-model   # rebuild benchmarks/data/landmark_model_real.npz

``--diagnose`` asks where the occluded points' error comes from: dlib's points against each shape
model's completion of them (plain projection; projection of the visible points only, the true
mask as weights; projection of the *true* visible points), for a PDM on the corpus plus the tracked
real shapes of franck (frames 2200 on) and cap12, the same plus Surrey Face Model shapes
(:func:`sfm_pdm_shapes`), and the SFM shapes alone (``--pdm committed``: the committed real model's PDM
only); on the validation faces (to choose) or the test faces. Beside them, the 3D models' completion
(:func:`complete_3d`: a corpus or SFM fit to the visible points, the hidden ones projected) of the true
and of dlib's visible points, and the 3D fit of all true points (what the 3D landmarks miss with
nothing hidden).
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np

from facegeo.fileio import write_report
from facegeo.localize.occluders import MASKS, occlude
from facegeo.localize.pdm import interocular
from facegeo.localize.register import RegistrationParams, register
from facegeo.paths import shared_data_dir

OUT = Path("out/benchmarks")
FRANCK_VAL = list(range(100, 600, 50))
FRANCK_TEST = list(range(1000, 2000, 50))
FRANCK_TRAIN = list(range(2200, 3200, 25))
REAL_VAL = ["image_0001", "image_0002"]
REAL_TEST = ["image_0003", "image_0004", "image_0005", "image_0010"]
GRID = {"radius": (0.0, 4.0), "lam": (1.0, 2.0, 5.0), "occlusion_ratio": (1.5, 2.0, 3.0),
        "min_energy": (0.0, 0.05), "masked_start": (False, True), "sigma": (0.5, 1.0, 2.0, 4.0)}
"""The validation grid over :class:`~facegeo.localize.register.RegistrationParams` (per domain)."""


def rendered(seeds, size=512):
    from facegeo.camera import framing_camera
    from facegeo.corpus import Corpus
    from facegeo.localize.training import noise_background
    from facegeo.render import render_face
    from facegeo.synth import EXPRESSIONS, face_mesh, sample_identity

    c = Corpus.load()
    out = []
    for seed in seeds:
        rng = np.random.default_rng([seed, 17])
        v, col = face_mesh(sample_identity(seed), EXPRESSIONS[int(rng.integers(len(EXPRESSIONS)))])
        cam = framing_camera(v, size, yaw=np.radians(rng.uniform(-30, 30)), pitch=np.radians(rng.uniform(-10, 10)),
                             fill=float(rng.uniform(0.55, 0.8)))
        r = render_face(v, c.faces, col, cam, size, landmarks=c.landmarks)
        img = noise_background((size, size), rng)
        img[r.mask] = r.image[r.mask]
        out.append((f"r{seed}", img, r.landmarks))
    return out


def real(names):
    from facegeo.imageio import load_image
    from facegeo.landmarks.io import read_landmarks

    d = shared_data_dir() / "faces"
    return [(n, load_image(d / f"{n}.png"), read_landmarks(d / f"{n}.pts")) for n in names]


def franck(indices):
    from facegeo.video.io import read_video_frames
    from facegeo.landmarks.detect import detect_landmarks

    frames = read_video_frames(shared_data_dir() / "video" / "franck.webm", indices)
    return [(f"f{i}", f, detect_landmarks(f)) for i, f in zip(sorted(indices), frames)]


def dlib_box(img):
    from facegeo.landmarks.detect import detect_faces

    b = detect_faces(img)
    return b[0] if len(b) else None


_DLIB_MEMO: dict = {}


def dlib_points(img, box, memo=False):
    """dlib's 68 points in ``box``; with ``memo``, remembered per image object (the grid asks for the
    same case's points once per cell; timings must not use it)."""
    from facegeo.landmarks.detect import _backend

    key = (id(img), tuple(float(v) for v in box))
    hit = _DLIB_MEMO.get(key) if memo else None
    if hit is not None and hit[0] is img:
        return hit[1].copy()
    dlib, _, predictor = _backend()
    shape = predictor(img, dlib.rectangle(*[int(v) for v in box]))
    pts = np.array([(p.x, p.y) for p in shape.parts()], float)
    if memo:
        _DLIB_MEMO[key] = (img, pts)
    return pts.copy()


def truth_box(lm, grow=0.05):
    lo, hi = lm.min(0), lm.max(0)
    w = hi - lo
    return np.array([lo[0] - grow * w[0] / 2, lo[1] - grow * w[1] / 2, w[0] * (1 + grow), w[1] * (1 + grow)])


def cases(items, sources, repeats=1):
    """Occluded variants of each item: ``(name, mask, image, truth, occluded points, box)``."""
    out = []
    for name, img, lm in items:
        box = dlib_box(img)
        if box is None:
            lo, hi = lm.min(0), lm.max(0)
            box = np.array([lo[0], lo[1], hi[0], hi[1]])
        for kind in ("none",) + MASKS:
            for rep in range(repeats if kind == "texture" else 1):
                if kind == "none":
                    out.append((name, kind, img, lm, np.zeros(68, bool), box))
                    continue
                src = [s for s in sources if s is not img] or [img]
                occ_img, _, occ = occlude(img, lm, kind, seed=zlib.crc32(f'{name}/{rep}'.encode()), sources=src)
                out.append((name, kind, occ_img, lm, occ, box))
    return out


def evaluate(model, data, params, methods=("dlib", "pdm", "sparse", "sparse_box", "oracle")):
    """Per (mask, method): lists of per-case mean errors of occluded / visible points, flags, times."""
    rows = {}
    for name, kind, img, lm, occ, box in data:
        d = interocular(lm)
        pts = {}
        dl = dlib_points(img, box, memo=True)
        pts["dlib"] = dl
        if "pdm" in methods:
            pts["pdm"] = model.pdm.project(dl)[0]
        if "oracle" in methods and occ.any():
            # bounds (module docstring): perfect flags on dlib's points, and perfect visible points
            w, prior = (~occ).astype(float), params.sigma ** 2
            pts["flags*"] = model.pdm.project(dl, w, prior=prior)[0]
            pts["visible*"] = model.pdm.project(lm, w, prior=prior)[0]
        flags = {}
        times = {}
        if "sparse" in methods:
            t = time.perf_counter()
            r = register(img, model, init=dl, params=params)
            times["sparse"] = time.perf_counter() - t
            pts["sparse"], flags["sparse"] = r.points, r.occluded
        if "sparse_box" in methods:
            t = time.perf_counter()
            r = register(img, model, box=truth_box(lm), params=replace(params, radius=10.0))
            times["sparse_box"] = time.perf_counter() - t
            pts["sparse_box"], flags["sparse_box"] = r.points, r.occluded
        for m, p in pts.items():
            e = np.linalg.norm(p - lm, axis=1) / d
            row = rows.setdefault((kind, m), {"occ": [], "vis": [], "tp": 0, "fp": 0, "fn": 0, "t": []})
            if occ.any():
                row["occ"].append(float(e[occ].mean()))
            row["vis"].append(float(e[~occ].mean()))
            if m in flags:
                f = flags[m]
                row["tp"] += int((f & occ).sum())
                row["fp"] += int((f & ~occ).sum())
                row["fn"] += int((~f & occ).sum())
                row["t"].append(times[m])
    return rows


def objective(rows):
    """Mean over masks of the sparse refinement's mean error over all points (validation criterion)."""
    vals = []
    for (kind, m), r in rows.items():
        if m == "sparse":
            occ = np.mean(r["occ"]) if r["occ"] else 0.0
            vals.append(0.5 * occ + 0.5 * np.mean(r["vis"]) if r["occ"] else np.mean(r["vis"]))
    return float(np.mean(vals))


def table(title, rows):
    lines = [title, f"{'mask':8} {'method':11} {'occluded':>9} {'visible':>8} {'occ/vis':>8} {'precision':>9} "
                    f"{'recall':>7} {'ms':>6}"]
    for kind in ("none",) + MASKS:
        for m in ("dlib", "pdm", "sparse", "sparse_box", "flags*", "visible*"):
            r = rows.get((kind, m))
            if r is None:
                continue
            occ = np.mean(r["occ"]) if r["occ"] else float("nan")
            vis = np.mean(r["vis"])
            prec = r["tp"] / max(r["tp"] + r["fp"], 1) if m.startswith("sparse") else float("nan")
            rec = r["tp"] / max(r["tp"] + r["fn"], 1) if m.startswith("sparse") and kind != "none" else float("nan")
            ms = 1000 * np.median(r["t"]) if r["t"] else float("nan")
            lines.append(f"{kind:8} {m:11} {occ:9.4f} {vis:8.4f} {occ / vis:8.2f} {prec:9.3f} {rec:7.3f} {ms:6.1f}")
    return "\n".join(lines)


def summary_rows(name, n, rows, before):
    """Markdown rows of the per-mask summary (the columns of ``main``'s header)."""
    def occ(r, m):
        v = r.get((kind, m))
        return float(np.mean(v["occ"])) if v and v["occ"] else float("nan")

    def vis(r, m):
        return float(np.mean(r[(kind, m)]["vis"]))

    out = []
    for j, kind in enumerate(MASKS):
        sp = rows[(kind, "sparse")]
        prec = sp["tp"] / max(sp["tp"] + sp["fp"], 1)
        rec = sp["tp"] / max(sp["tp"] + sp["fn"], 1)
        o = occ(rows, "sparse")
        cells = [f"{o:.3f}", f"{occ(rows, 'dlib'):.3f}", f"{occ(rows, 'pdm'):.3f}", f"{o / vis(rows, 'sparse'):.2f}",
                 f"{occ(rows, 'dlib') / o:.2f}", f"{occ(rows, 'pdm') / o:.2f}", f"{prec:.2f}", f"{rec:.2f}",
                 f"{occ(before, 'sparse'):.3f}", f"{occ(before, 'sparse') / vis(before, 'sparse'):.2f}",
                 f"{occ(rows, 'flags*'):.3f}", f"{occ(rows, 'visible*'):.3f}"]
        out.append(f"| {name + f' ({n} cases)' if j == 0 else ''} | {kind} | " + " | ".join(cells) + " |")
    return out


def detection_rates(data):
    from facegeo.landmarks.detect import detect_faces
    from facegeo.localize.facedetect import detect_faces_mediapipe

    res = {}
    for name, kind, img, lm, occ, box in data:
        c = lm.mean(0)
        for det, fn in (("dlib", detect_faces), ("mediapipe", detect_faces_mediapipe)):
            try:
                b = fn(img)
            except Exception as exc:  # noqa: BLE001 - reported in the table
                res.setdefault((kind, det), []).append(f"error {type(exc).__name__}: {exc}")
                continue
            hit = any(b0[0] <= c[0] <= b0[2] and b0[1] <= c[1] <= b0[3] for b0 in b)
            res.setdefault((kind, det), []).append(bool(hit))
    lines = ["face found (a box holding the landmarks' centre)", f"{'mask':8} {'dlib HOG':>10} {'MediaPipe':>10}"]
    for kind in ("none",) + MASKS:
        cells = []
        for det in ("dlib", "mediapipe"):
            v = res.get((kind, det), [])
            ok = [x for x in v if isinstance(x, bool)]
            cells.append(f"{sum(ok)}/{len(v)}")
        lines.append(f"{kind:8} {cells[0]:>10} {cells[1]:>10}")
    errs = {str(x) for v in res.values() for x in v if isinstance(x, str)}
    return "\n".join(lines + sorted(errs))


FRANCK_PDM = (2200, None, 4)   # tracked franck frames for the shape model: 2200 to the end, every 4th
CAP12_PDM = (0, None, 2)       # tracked cap12 frames (another person), every 2nd


def tracked_shapes():
    """Real shapes for the point distribution model: :func:`facegeo.video.track.track_video`'s smoothed
    landmarks of franck (frames from 2200 on, apart from the validation and test frames) and of cap12."""
    from facegeo.video.track import track_video

    out = []
    for name, (a, b, step) in (("franck.webm", FRANCK_PDM), ("cap12_edit.webm", CAP12_PDM)):
        t = track_video(shared_data_dir() / "video" / name, progress=False)
        lm = t.landmarks[a:b:step]
        out.append(lm[np.isfinite(lm).all(axis=(1, 2))])
    return np.concatenate(out)


SFM_PDM = 250
"""Surrey Face Model shapes in the real model's PDM (:func:`facegeo.localize.pdm.sfm_shapes`, seed 0):
chosen among 0 / 250 / 500 / 1000 / 2000 on the validation photos and frames (completion from the
true visible points, docs/evaluations.md)."""
PDM_COMPONENTS = 30


def sfm_pdm_shapes(n=SFM_PDM):
    """The first ``n`` shapes of :func:`~facegeo.localize.pdm.sfm_shapes` (seed 0; generated once,
    ~0.25 s a shape, kept in out/cache/sfm_shapes_<N>_s0.npy with N the largest count asked so far)."""
    from facegeo.localize.pdm import inner_mouth_corners, sfm_shapes
    from facegeo.models.sfm import load_sfm

    for f in sorted(Path("out/cache").glob("sfm_shapes_*_s0.npy"), key=lambda q: int(q.stem.split("_")[2])):
        if int(f.stem.split("_")[2]) >= n:
            return inner_mouth_corners(np.load(f)[:n])   # idempotent: files written before the corner rule
    s = sfm_shapes(load_sfm(n_identities=2), n, seed=0)
    np.save(Path("out/cache") / f"sfm_shapes_{n}_s0.npy", s)
    return s


def pdm_variants(sfm_counts=(SFM_PDM, 500, 1000, 2000), max_components=(30,)):
    """The shape models compared by :func:`diagnose`: corpus plus tracked real shapes (session 8's
    model), the same plus ``n`` SFM shapes for each of ``sfm_counts`` and each ``max_components``,
    and the SFM shapes alone. Returns ``(pdms, counts)``."""
    from facegeo.corpus import Corpus
    from facegeo.localize.pdm import rendered_shapes, train_pdm

    corpus = rendered_shapes(Corpus.load(), poses=2, seed=1)
    tracked = tracked_shapes()
    base = np.concatenate([corpus, tracked])
    pdms = {"corpus+tracked": train_pdm(base)}
    for n in sfm_counts:
        sfm = sfm_pdm_shapes(n)
        for m in max_components:
            pdms[f"+sfm{n} (<={m})"] = train_pdm(np.concatenate([base, sfm]), max_components=m)
    pdms[f"sfm{sfm_counts[-1]} alone"] = train_pdm(sfm_pdm_shapes(sfm_counts[-1]), max_components=max_components[-1])
    return pdms, {"corpus": len(corpus), "tracked": len(tracked), "sfm": max(sfm_counts)}


THREE_D = (("corpus", "closest", "rule"), ("corpus", "closest", "outward"), ("sfm", "closest", "rule"),
           ("sfm", "closest", "outward"))
"""``(family, contour, hidden_jaw)`` of the 3D completions :func:`diagnose` adds (:func:`complete_3d`)."""

_MODELS_3D: dict = {}


def complete_3d(points, visible, *, family="corpus", contour="closest", passes=1, prior_factor=1.0,
                hidden_jaw="rule"):
    """Hidden landmarks completed by a 3D face model fitted to the visible ones (a diagnostic).

    :func:`facegeo.fit.fit_single` of each of ``family``'s expression models (``resolve_model``: corpus
    or SFM; tuned weights set to 0 on the hidden points, tuned prior times ``prior_factor``) to
    ``points (68, 2)`` px; the hidden points become the projected landmark vertices of the fit with
    the smallest RMS over the visible points. A hidden jaw point's vertex
    is matched to its current position (the ``contour`` rule); with ``passes`` > 1 the fit is repeated
    from the last projection; with ``hidden_jaw="outward"`` a hidden jaw point then takes its
    candidate furthest out (the outline) instead. ``visible (68,)`` bool. Returns ``(68, 2)`` px.
    """
    from facegeo.cli._common import resolve_model
    from facegeo.fit import fit_defaults, fit_single
    from facegeo.fit._solver import landmark_rows
    from facegeo.fit.contour import match_jaw
    from facegeo.landmarks.definition import N_JAW, landmark_weights

    x = np.array(points, float)
    vis = np.asarray(visible, bool)
    if family not in _MODELS_3D:
        _MODELS_3D[family] = resolve_model(family)
    models, _, definition = _MODELS_3D[family]
    tuned = fit_defaults("single", family)
    w = landmark_weights(tuned["weights"]) * vis
    for _ in range(max(int(passes), 1) if not vis.all() else 1):
        # each model by itself, the best by its RMS over the visible points (fit_single's own model
        # selection ranks by the RMS over all 68 points, the hidden guesses included)
        fits = [fit_single(x, m, definition, weights=w, family=family, contour=contour,
                           prior=tuned["prior"] * prior_factor) for m in models.values()]
        r = min(fits, key=lambda f: float(np.mean(f.residuals[vis] ** 2)))
        proj = np.asarray(r.vertices_image)[r.landmark_vertices, :2]
        x[~vis] = proj[~vis]
    if hidden_jaw == "outward" and not vis[:N_JAW].all():   # the outline, whatever the guess
        rows = landmark_rows(definition)
        cand = np.asarray(r.vertices_image)[rows.cand, :2]
        jaw = cand[match_jaw(cand, x, rows, "outward")]
        x[:N_JAW][~vis[:N_JAW]] = jaw[~vis[:N_JAW]]
    return proj if vis.all() else x


def diagnose(data, pdms, priors=(1.0, 4.0), three_d=THREE_D):
    """Where the occluded points' error comes from, per mask: dlib's points; each PDM's plain
    projection of them; its projection of dlib's *visible* points only (the true mask as weights:
    what the sparse error would give with perfect flags); and its projection of the *true* visible
    points (how well the shape model alone can complete a face), at each ``prior`` of the
    weighted fit; then, for each ``three_d`` entry, the 3D model's completion (:func:`complete_3d`)
    of the true visible points and of dlib's visible points (the hidden ones started at the first
    PDM's completion, prior ``priors[-1]``), and its fit of *all* true points (the floor: how far the
    3D model's landmarks lie from the truth when nothing is hidden). Rows ``(mask, method) ->
    [per-case mean occluded error]``; ``dlib (visible points)`` holds dlib's error on the visible
    points (the level to reach)."""
    rows = {}
    for name, kind, img, lm, occ, box in data:
        if not occ.any():
            continue
        d = interocular(lm)
        dl = dlib_points(img, box, memo=True)
        pts = {"dlib": dl}
        w = (~occ).astype(float)
        for pn, pdm in pdms.items():
            pts[f"{pn}: project(dlib)"] = pdm.project(dl)[0]
            for pr in priors:
                pts[f"{pn}: dlib visible, prior {pr:g}"] = pdm.project(dl, w, prior=pr)[0]
                pts[f"{pn}: truth visible, prior {pr:g}"] = pdm.project(lm, w, prior=pr)[0]
        first = next(iter(pdms))
        for fam, rule, jaw in three_d:
            for src, p0 in (("truth", lm), ("dlib", dl)):
                start = np.where(occ[:, None], pts[f"{first}: {src} visible, prior {priors[-1]:g}"], p0)
                pts[f"3D {fam} ({rule}, hidden jaw {jaw}): {src} visible"] = complete_3d(
                    start, ~occ, family=fam, contour=rule, hidden_jaw=jaw)
        for fam in dict.fromkeys(f for f, _, _ in three_d):
            pts[f"3D {fam}: fit of all true points (floor)"] = complete_3d(lm, np.ones(68, bool), family=fam)
        for m, p in pts.items():
            e = np.linalg.norm(p - lm, axis=1) / d
            rows.setdefault((kind, m), []).append(float(e[occ].mean()))
        e = np.linalg.norm(dl - lm, axis=1) / d
        rows.setdefault((kind, "dlib (visible points)"), []).append(float(e[~occ].mean()))
    return rows


def diagnose_table(title, rows):
    kinds = [k for k in MASKS if any(r[0] == k for r in rows)]
    methods = list(dict.fromkeys(m for _, m in rows))
    lines = [title, f"{'method':52} " + " ".join(f"{k:>8}" for k in kinds)]
    for m in methods:
        lines.append(f"{m:52} " + " ".join(f"{np.mean(rows[(k, m)]):8.4f}" for k in kinds))
    return "\n".join(lines)


CAP12_TRAIN = list(range(10, 1310, 25))
"""cap12 frames (another person than franck) for the real model's appearance, dlib's points as truth."""


def cap12(indices):
    from facegeo.video.io import read_video_frames
    from facegeo.landmarks.detect import detect_faces, detect_landmarks

    frames = read_video_frames(shared_data_dir() / "video" / "cap12_edit.webm", indices)
    return [(f"c{i}", f, detect_landmarks(f)) for i, f in zip(sorted(indices), frames) if len(detect_faces(f))]


def build_model(kind, progress=print):
    """``corpus``: :func:`facegeo.localize.training.default_model`. ``real``: appearance on 256 corpus
    renders, franck frames 2200-3175 (every 25th, twice) and cap12 frames (:data:`CAP12_TRAIN`, twice)
    with dlib's points; PDM on those plus corpus shapes in 2 poses, the tracked real shapes and
    :data:`SFM_PDM` SFM shapes. None of the six photos (validation or test) and no validation or test
    frame enters it."""
    from facegeo.localize.training import default_model, rendered_training_set, train_landmark_model

    if kind == "corpus":
        return default_model(progress=progress)
    from facegeo.corpus import Corpus
    from facegeo.localize.pdm import rendered_shapes

    c = Corpus.load()
    images, shapes = rendered_training_set(c, 256, seed=0)
    vids = franck(FRANCK_TRAIN) + cap12(CAP12_TRAIN)
    images += [f for _, f, _ in vids] * 2
    shapes = np.concatenate([shapes, [lm for _, _, lm in vids] * 2])
    # the shape model also learns the tracked real shapes and many SFM people (see --diagnose)
    pdm_shapes = np.concatenate([rendered_shapes(c, poses=2, seed=1), tracked_shapes(), sfm_pdm_shapes()])
    return train_landmark_model(images, shapes, pdm_shapes=pdm_shapes, max_components=PDM_COMPONENTS)


REAL_MODEL_PATH = Path(__file__).parent / "data" / "landmark_model_real.npz"
"""``build_model("real")`` as committed (0.2 MB; not in the package: the SFM and dlib's training
data carry non-commercial terms). ``--save-model`` rewrites it."""


def cached_model(kind):
    """``build_model(kind)``: the real model from :data:`REAL_MODEL_PATH` when present, else kept in
    out/cache between runs (delete the file to retrain)."""
    from facegeo.localize.register import load_landmark_model, save_landmark_model

    if kind == "corpus":
        return build_model(kind)
    path = REAL_MODEL_PATH if kind == "real" and REAL_MODEL_PATH.is_file() else \
        Path("out/cache") / f"landmark_model_eval_{kind}_sfm.npz"
    if path.is_file():
        return load_landmark_model(path)
    model = build_model(kind)
    save_landmark_model(path, model)
    return model


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer images (a smoke run)")
    ap.add_argument("--model", choices=("corpus", "real"), default="corpus",
                    help="corpus: trained on the committed corpus only; real: appearance also on franck (from "
                         "frame 2200) and cap12 frames (dlib's points), shape model also on the tracked franck / cap12 "
                         "shapes and SFM_PDM Surrey Face Model people; none of the six photos (build_model)")
    ap.add_argument("--no-search", action="store_true", help="skip the validation grid; use the defaults")
    ap.add_argument("--params", default=None, metavar="JSON",
                    help='skip the grid and use these parameters, per domain: \'{"rendered": {"radius": 4}, '
                         '"real": {...}}\' (for example the ones an earlier run chose on validation)')
    ap.add_argument("--diagnose", action="store_true",
                    help="only the shape-model diagnosis (how well each shape model completes the occluded "
                         "points given the true mask) on the faces of --split")
    ap.add_argument("--pdm", choices=("variants", "committed"), default="variants",
                    help="with --diagnose: the shape models compared (pdm_variants; committed: only the PDM of "
                         "benchmarks/data/landmark_model_real.npz, which needs no tracking or SFM sampling)")
    ap.add_argument("--save-model", action="store_true",
                    help="with --model real: rebuild the model (build_model) into benchmarks/data/landmark_model_real.npz "
                         "(what later runs read) and stop")
    ap.add_argument("--split", choices=("validation", "test"), default="validation",
                    help="with --diagnose: the faces to diagnose on (choose on validation; score test once)")
    args = ap.parse_args(argv)
    nv, nt = (4, 6) if args.quick else (16, 40)
    have_data = shared_data_dir() is not None
    t0 = time.time()
    if args.diagnose:
        if args.pdm == "committed":
            pdms = {"committed real model": cached_model("real").pdm}
            head = f"shape model: the PDM of {REAL_MODEL_PATH.name} ({pdms['committed real model'].n_components} components)"
        else:
            pdms, counts = pdm_variants()
            head = (f"shape models: corpus {counts['corpus']} shapes, tracked real {counts['tracked']} shapes (franck "
                    f"{FRANCK_PDM}, cap12 {CAP12_PDM} as (start, stop, step)), SFM up to {counts['sfm']} shapes; "
                    "components " + ", ".join(f"{k} {v.n_components}" for k, v in pdms.items()))
        report = [head, "mean normalised error (by the true eye-centre distance) of the occluded points"]
        if args.split == "validation":
            items = {"rendered": rendered(range(7000, 7000 + nv)), "real": real(REAL_VAL),
                     "franck": franck(FRANCK_VAL[:3] if args.quick else FRANCK_VAL)}
        else:
            items = {"rendered": rendered(range(8000, 8000 + nt)), "real": real(REAL_TEST),
                     "franck": franck(FRANCK_TEST[:10] if args.quick else FRANCK_TEST)}
        for k, v in items.items():
            others = [img for kk, vv in items.items() if kk != k for _, img, _ in vv][:12]
            data = cases(v, others, 3 if k == "real" else 2)
            report += ["", diagnose_table(f"== {k} {args.split} ({len(data)} cases)", diagnose(data, pdms))]
        write_report(OUT / f"eval_occlusion_diagnose_{args.split}{'_quick' if args.quick else ''}.txt",
                     "\n".join(report))
        print("\n".join(report))
        return
    if args.save_model:
        from facegeo.localize.register import save_landmark_model

        if args.model != "real":
            ap.error("--save-model needs --model real")
        save_landmark_model(REAL_MODEL_PATH, build_model("real"))
        print(f"wrote {REAL_MODEL_PATH} ({REAL_MODEL_PATH.stat().st_size / 1e6:.2f} MB)")
        return
    model = cached_model(args.model)
    print(f"model ready ({time.time() - t0:.0f} s): {model.pdm.n_components} shape components")
    val_items = {"rendered": rendered(range(7000, 7000 + nv))}
    test_items = {"rendered": rendered(range(8000, 8000 + nt))}
    if have_data:
        val_items["real"], test_items["real"] = real(REAL_VAL), real(REAL_TEST)
        fv, ft = (FRANCK_VAL[:3], FRANCK_TEST[:4]) if args.quick else (FRANCK_VAL, FRANCK_TEST)
        val_items["franck"], test_items["franck"] = franck(fv), franck(ft)
    # texture sources: images of the other sets
    def sources(kind, items):
        return [img for k, v in items.items() if k != kind for _, img, _ in v][:12] or [v[1] for v in items[kind]]

    val = {k: cases(v, sources(k, val_items), 2) for k, v in val_items.items()}
    test = {k: cases(v, sources(k, test_items), 2 if k != "real" else 3) for k, v in test_items.items()}
    print(f"cases: validation {sum(map(len, val.values()))}, test {sum(map(len, test.values()))}")

    report = [f"model: {args.model}, {model.pdm.n_components} shape components"]
    # Parameters per domain (synthetic / real), each chosen on that domain's validation cases.
    domains = {"rendered": ["rendered"], "real": [k for k in ("real", "franck") if k in val]}
    chosen = {}
    for dom, keys in domains.items():
        params = RegistrationParams()
        if args.params is not None:
            params = replace(params, **json.loads(args.params).get(dom, {}))
        elif not args.no_search and keys:
            grid = GRID
            allval = [c for k in keys for c in val[k]]
            scores = []
            for vals in itertools.product(*grid.values()):
                p = replace(params, **dict(zip(grid, vals)))
                scores.append((objective(evaluate(model, allval, p, methods=("sparse",))), vals))
            scores.sort()
            best = dict(zip(grid, scores[0][1]))
            base = objective(evaluate(model, allval, params, methods=("sparse",)))
            params = replace(params, **best)
            report.append(f"validation grid on {'+'.join(keys)} ({len(allval)} cases) {grid}: best {best} "
                          f"(objective {scores[0][0]:.4f}; worst {scores[-1][0]:.4f}; the defaults {base:.4f})")
        report.append(f"params for {dom}: {params}")
        if keys and params != RegistrationParams():
            per = {k: (objective(evaluate(model, val[k], RegistrationParams(), methods=("sparse",))),
                       objective(evaluate(model, val[k], params, methods=("sparse",)))) for k in keys}
            report.append("validation objective per set, defaults -> these: "
                          + "; ".join(f"{k} ({len(val[k])} cases) {a:.5f} -> {b:.5f}" for k, (a, b) in per.items()))
        for k in keys:
            chosen[k] = params
    summary = ["| set | mask | refinement | dlib | PDM | occ / vis | dlib / ref. | PDM / ref. | precision | recall "
               "| defaults: ref. | occ / vis | flags* | visible* |", "|" + "---|" * 14]
    for k, data in test.items():
        report.append("")
        rows = evaluate(model, data, chosen[k])
        report.append(table(f"== test: {k} ({len(data)} cases)", rows))
        before = rows if chosen[k] == RegistrationParams() else evaluate(model, data, RegistrationParams(),
                                                                          methods=("sparse",))
        summary += summary_rows(k, len(data), rows, before)
    report += ["", "== summary (markdown): occluded points' mean error; ratios of the refinement "
               "(chosen on validation) to dlib and to the plain PDM; defaults = RegistrationParams()", ""] + summary
    if have_data:
        report.append("")
        report.append("== detection on the real photos + franck test frames, occluded")
        report.append(detection_rates(test["real"] + test["franck"]))
    write_report(OUT / f"eval_occlusion_{args.model}{'_quick' if args.quick else ''}.txt", "\n".join(report))
    print(f"total {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
