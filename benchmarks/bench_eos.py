"""Side by side with eos: single-image 3DMM landmark fitting on the Surrey Face Model.

eos (PyPI ``eos-py==1.5.0``, the C++ 3DMM fitting library, extra ``facegeo[bench]``) fits the SFM
shape model (63 components) plus its 6 expression blendshapes and a scaled orthographic camera
to 68 landmarks, with contour fitting, ``num_iterations`` alternations. facegeo's single-image fit
(:func:`facegeo.fit.fit_single`, thesis Algorithm 6) runs on the same model and landmarks.

For each annotated photo in ``<shared data>/faces``, both are timed (median of ``--repeats`` runs,
after one warm-up) and scored by the RMS reprojection error, in pixels, of the *inner* landmarks:
the iBUG points that ``ibug_to_sfm.txt`` maps to a vertex (the chin and 49 inner points; the
contour points and the inner mouth corners 61 and 65 have no fixed vertex). The error is measured
the same way for both: the fitted mesh projected by the fitted camera, at the mapped vertices,
against the annotation. Both fits use all 68 landmarks; only the scoring uses the subset.
``ratio`` is eos ms / facegeo ms (above 1: facegeo is faster); the two sides are timed photo by
photo, one after the other, and the last row holds the means over the photos (ratio of the mean
times). ``SD`` columns: the Mahalanobis norm of each side's shape coefficients (standard deviations
of its model; 99 % of faces drawn from a 63-component prior stay under 9.6). The facegeo side
(``--facegeo-model``, default ``expressions``) is what ``facegeo fit --model sfm`` runs: model
selection over the per-expression models of 64 sampled identities, with the "sfm" family's tuned
defaults (the fast selection of :func:`facegeo.fit.fit_single`: one shared ranking fit, then full
fits of the :data:`facegeo.fit.defaults.SELECTION_FULL_FITS` best models; the family's real-face jaw
rule, :data:`facegeo.fit.defaults.CONTOUR`); ``shape``: the
63-component identity model alone (closest to eos's identity fit, not what the CLI runs; no
expression). Both return the full mesh. Before the table, a self-check fits
eos to exact projections of a known mesh and camera and stops if the scoring does not recover them.
After the table, the same means in CPU (process) time, with the load average: on a shared machine
wall times of both sides grow with the load, CPU times much less.

Run::

    python benchmarks/bench_eos.py [--repeats 5] [--iterations 5] [--facegeo-model expressions|shape|blend:SD] [--output table.md]

Both sides run on one thread: eos is single-threaded C++, and numpy's BLAS is set to one thread
before numpy loads (``OPENBLAS_NUM_THREADS=1`` unless already set): facegeo's fits work on small
matrices (about 140 x 70), where threaded BLAS only adds synchronisation, and on a loaded machine
makes a fit up to 10x slower.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout

from facegeo.landmarks.io import read_landmarks  # noqa: E402
from facegeo.paths import shared_data_dir  # noqa: E402


@dataclass(frozen=True)
class Subset:
    """The scored landmarks: 0-based iBUG indices and their SFM vertex indices."""

    landmarks: np.ndarray
    vertices: np.ndarray


@dataclass(frozen=True)
class SideResult:
    """One fitter on one image: median time (ms), inner-landmark RMS (px), the Mahalanobis norm
    (standard deviations) of its shape coefficients and the median CPU (process) time (ms)."""

    ms: float
    rms: float
    sd: float = float("nan")
    cpu_ms: float = float("nan")


_CPU: list = []
"""CPU ms medians of the :func:`median_ms` calls, last one last (read by the fitters' ``run``)."""


def median_ms(fn, repeats: int) -> tuple[float, object]:
    """Run ``fn`` once to warm up, then ``repeats`` times; median wall time in ms, last result.
    The median CPU (process) time in ms is appended to :data:`_CPU`."""
    out = fn()
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    _CPU.append(statistics.median(cpu))
    return statistics.median(times), out


def inner_rms(points_image: np.ndarray, landmarks: np.ndarray, subset: Subset) -> float:
    """RMS distance (px) between projected mapped vertices ``(n, >=2)`` and their landmarks."""
    d = points_image[subset.vertices, :2] - landmarks[subset.landmarks]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


# ---------------------------------------------------------------- eos side

class EosFitter:
    """The SFM with blendshapes, landmark mapper, contours and edge topology, via eos's own loaders."""

    def __init__(self, sfm: Path, iterations: int = 5):
        import eos

        self.eos = eos
        self.iterations = iterations
        mm = eos.morphablemodel
        base = mm.load_model(str(sfm / "sfm_shape_3448.bin"))
        blendshapes = mm.load_blendshapes(str(sfm / "expression_blendshapes_3448.bin"))
        self.model = mm.MorphableModel(base.get_shape_model(), blendshapes, color_model=mm.PcaModel(),
                                       vertex_definitions=None,
                                       texture_coordinates=base.get_texture_coordinates())
        self.mapper = eos.core.LandmarkMapper(str(sfm / "ibug_to_sfm.txt"))
        self.edges = mm.load_edge_topology(str(sfm / "sfm_3448_edge_topology.json"))
        self.contour_landmarks = eos.fitting.ContourLandmarks.load(str(sfm / "ibug_to_sfm.txt"))
        self.model_contour = eos.fitting.ModelContour.load(str(sfm / "sfm_model_contours.json"))
        pairs = sorted((int(k) - 1, int(v)) for k, v in self.mapper.get_mappings().items())
        self.subset = Subset(np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]))

    def fit(self, landmarks: np.ndarray, width: int, height: int, keep=None):
        """``(vertices (n, 3) model space, 3x4 affine model -> image pixels, shape coefficients (63,))``.

        ``keep``: 0-based indices of the landmarks handed to eos (default all 68)."""
        keep = range(len(landmarks)) if keep is None else keep
        lms = [self.eos.core.Landmark(str(i + 1), [float(landmarks[i, 0]), float(landmarks[i, 1])]) for i in keep]
        mesh, pose, shape, _ = self.eos.fitting.fit_shape_and_pose(
            self.model, lms, self.mapper, width, height, self.edges, self.contour_landmarks,
            self.model_contour, num_iterations=self.iterations)
        camera = self.eos.fitting.get_3x4_affine_camera_matrix(pose, width, height).astype(np.float64)
        return np.asarray(mesh.vertices, dtype=np.float64), camera, np.asarray(shape, dtype=np.float64)

    def run(self, landmarks: np.ndarray, width: int, height: int, repeats: int) -> SideResult:
        ms, (vertices, camera, shape) = median_ms(lambda: self.fit(landmarks, width, height), repeats)
        projected = vertices @ camera[:2, :3].T + camera[:2, 3]
        return SideResult(ms, inner_rms(projected, landmarks, self.subset), float(np.linalg.norm(shape)), _CPU[-1])


def self_check(fitter: EosFitter, width: int = 640, height: int = 520) -> tuple[float, float]:
    """Fit eos to landmarks made from a known mesh and camera; ``(inner RMS px, all-vertex RMS px)``.

    The mesh is the model's mean; the camera a facegeo :class:`~facegeo.camera.WeakPerspective`
    (2 px/mm, yaw 0.3, pitch 0.1, roll 0.05 rad). The landmarks are the projections of the mapped
    vertices and the fit runs without contour fitting (synthetic jaw points that agree with eos's
    silhouette search are not available), so eos should recover the mesh and camera exactly:
    both errors ~1e-4 px. This checks the scoring (vertex mapping, eos's 3x4 camera, image axes)
    against ground truth: a wrong axis or mapping convention shows up as pixels, not 1e-4.
    """
    from facegeo.camera import WeakPerspective

    mean = np.asarray(fitter.model.get_shape_model().get_mean(), dtype=np.float64).reshape(-1, 3)
    camera = WeakPerspective(2.0, yaw=0.3, pitch=0.1, roll=0.05, tx=width / 2, ty=height / 2)
    truth = camera.project(mean)[:, :2]
    landmarks = np.zeros((68, 2))
    landmarks[fitter.subset.landmarks] = truth[fitter.subset.vertices]
    lms = [fitter.eos.core.Landmark(str(i + 1), [float(x), float(y)])
           for i, (x, y) in zip(fitter.subset.landmarks, landmarks[fitter.subset.landmarks])]
    mesh, pose, _, _ = fitter.eos.fitting.fit_shape_and_pose(fitter.model, lms, fitter.mapper, width, height,
                                                             num_iterations=fitter.iterations)
    cam = fitter.eos.fitting.get_3x4_affine_camera_matrix(pose, width, height).astype(np.float64)
    projected = np.asarray(mesh.vertices, dtype=np.float64) @ cam[:2, :3].T + cam[:2, 3]
    inner = inner_rms(projected, landmarks, fitter.subset)
    every = float(np.sqrt(np.mean(np.sum((projected - truth) ** 2, axis=1))))
    return inner, every


# ---------------------------------------------------------------- facegeo side

def parse_blend(text: str, option: str = "--facegeo-model") -> float:
    """The blendshape prior SD (whole blendshapes) of ``"blend:SD"`` (:func:`facegeo.models.sfm.blendshape_model`)."""
    from facegeo.errors import InputError

    kind, _, sd = text.partition(":")
    try:
        value = float(sd)
    except ValueError:
        value = float("nan")
    if kind != "blend" or not value > 0 or not np.isfinite(value):
        raise InputError(f"{option}: expected blend:SD with SD > 0, got {text!r}")
    return value


def cli_model() -> str:
    """The ``--facegeo-model`` value of what ``facegeo fit --model sfm`` runs on one photo
    (:data:`facegeo.fit.defaults.SFM_BLEND_SD`)."""
    from facegeo.fit.defaults import SFM_BLEND_SD

    return "expressions" if SFM_BLEND_SD is None else f"blend:{SFM_BLEND_SD:g}"


def facegeo_side(sfm: Path, subset: Subset, repeats: int, model: str = "expressions"):
    """facegeo's single-image fit on the same model and landmarks.

    Parameters
    ----------
    model : ``"expressions"`` (per-expression models with model selection: what ``facegeo fit --model sfm``
        runs), ``"shape"`` (the 63-component identity model, closest to eos's identity fit) or ``"blend:SD"``
        (the shape model with the 6 blendshapes as continuous coefficients of prior SD ``SD``, as eos fits them
        but unconstrained: :func:`facegeo.models.sfm.blendshape_model`; the family's real-face jaw rule).

    Returns
    -------
    ``run(landmarks (68, 2)) -> SideResult``, or None (after printing why) when facegeo's fit is
    not available.
    """
    try:
        from facegeo.fit import fit_single
        from facegeo.models.sfm import blendshape_model, load_sfm
    except ImportError as exc:
        print(f"facegeo fit not available yet ({exc})")
        return None
    sfm_model = load_sfm(sfm, n_identities=64)      # as the CLI's --model sfm (facegeo.cli._common)
    if model.startswith("blend"):
        models = blendshape_model(sfm_model, parse_blend(model))
    else:
        models = sfm_model.shape_model if model == "shape" else sfm_model.expression_models
    rule = {} if model == "shape" else {"contour": None}     # expressions: the real-face jaw rule, as facegeo fit

    def run(landmarks) -> SideResult:
        ms, fit = median_ms(lambda: fit_single(landmarks, models, sfm_model.landmarks, family="sfm", **rule), repeats)
        return SideResult(ms, inner_rms(np.asarray(fit.vertices_image), landmarks, subset), fit.mahalanobis, _CPU[-1])
    return run


# ---------------------------------------------------------------- driver

def load_cases(faces: Path):
    import cv2

    cases = []
    for pts in sorted(faces.glob("*.pts")):
        img = pts.with_suffix(".png")
        im = cv2.imread(str(img), cv2.IMREAD_UNCHANGED) if img.is_file() else None
        if im is None:
            print(f"skipping {pts.name}: no readable {img.name}")
            continue
        cases.append((pts.stem, read_landmarks(pts), im.shape[1], im.shape[0]))
    return cases


def format_table(cases, eos_res, fg_res) -> str:
    """Markdown table; ``SD``: Mahalanobis norm of the shape coefficients (eos: its 63 SFM shape
    coefficients; facegeo: the chosen model's, :attr:`facegeo.fit.FitResult.mahalanobis`)."""
    head = "| image | eos ms | facegeo ms | ratio | eos inner RMS px | facegeo inner RMS px | eos SD | facegeo SD |"
    lines = [head, "|" + "---|" * 8]
    for name, *_ in cases:
        e = eos_res[name]
        f = fg_res.get(name) if fg_res else None
        fg_ms = f"{f.ms:.1f}" if f else "n/a"
        ratio = f"{e.ms / f.ms:.1f}" if f and f.ms > 0 else "n/a"
        fg_rms = f"{f.rms:.2f}" if f else "n/a"
        fg_sd = f"{f.sd:.1f}" if f else "n/a"
        lines.append(f"| {name} | {e.ms:.1f} | {fg_ms} | {ratio} | {e.rms:.2f} | {fg_rms} | {e.sd:.1f} | {fg_sd} |")
    if fg_res:
        e_ms, f_ms = (float(np.mean([r[n].ms for n, *_ in cases])) for r in (eos_res, fg_res))
        e_rms, f_rms = (float(np.mean([r[n].rms for n, *_ in cases])) for r in (eos_res, fg_res))
        e_sd, f_sd = (float(np.mean([r[n].sd for n, *_ in cases])) for r in (eos_res, fg_res))
        lines.append(f"| **mean** | {e_ms:.1f} | {f_ms:.1f} | {e_ms / f_ms:.1f} | {e_rms:.2f} | {f_rms:.2f} | "
                     f"{e_sd:.1f} | {f_sd:.1f} |")
        e_cpu, f_cpu = (float(np.mean([r[n].cpu_ms for n, *_ in cases])) for r in (eos_res, fg_res))
        lines += ["", f"CPU (process) time, means of the per-photo medians: eos {e_cpu:.1f} ms, facegeo "
                      f"{f_cpu:.1f} ms, ratio {e_cpu / f_cpu:.1f}; load average {os.getloadavg()[0]:.2f}"]
    return "\n".join(lines)


def eos_data(given: Path | None) -> Path | None:
    """The shared data folder (``given`` or :func:`facegeo.paths.shared_data_dir`) when it holds ``sfm/``
    and ``faces/`` and eos imports; else None, after saying why on stderr."""
    data = given or shared_data_dir()
    why = None
    if data is None or not (data / "sfm").is_dir() or not (data / "faces").is_dir():
        why = "shared data (sfm/, faces/) not found: set FACEGEO_DATA"
    else:
        try:
            import eos  # noqa: F401
        except ImportError:
            why = "eos is not installed: pip install 'facegeo[bench]'"
    if why:
        print(why, file=sys.stderr)
        return None
    return data


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=None, help="shared data folder (default: facegeo.paths)")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per fit (median reported)")
    p.add_argument("--iterations", type=int, default=5, help="eos num_iterations")
    p.add_argument("--facegeo-model", default=cli_model(), metavar="expressions|shape|blend:SD",
                   help=f"default {cli_model()}: what facegeo fit --model sfm runs (facegeo.fit.defaults.SFM_BLEND_SD); "
                        "expressions: model selection over the per-expression models; shape: the identity model alone; "
                        "blend:SD: the shape model with continuous blendshapes of prior SD SD (blendshapes)")
    p.add_argument("--output", type=Path, default=None, help="also write the table (markdown) here")
    args = p.parse_args(argv)
    if args.facegeo_model not in ("expressions", "shape"):
        from facegeo.errors import InputError

        try:
            parse_blend(args.facegeo_model)
        except InputError as exc:
            p.error(str(exc))
    data = eos_data(args.data)
    if data is None:
        return 2
    cases = load_cases(data / "faces")
    fitter = EosFitter(data / "sfm", args.iterations)
    inner, every = self_check(fitter)
    print(f"self-check (eos on landmarks of a known mesh and camera): inner RMS {inner:.1e} px, "
          f"all-vertex RMS {every:.1e} px")
    if inner > 0.01 or every > 0.01:
        print("self-check FAILED: the eos side's scoring is not trustworthy", file=sys.stderr)
        return 1
    print(f"eos {args.iterations} iterations, {fitter.subset.landmarks.size} inner landmarks scored, "
          f"median of {args.repeats}")
    fg_run = facegeo_side(data / "sfm", fitter.subset, args.repeats, args.facegeo_model)
    eos_res, fg_res = {}, ({} if fg_run else None)
    for name, lm, w, h in cases:              # both sides on one photo, then the next: same machine state
        eos_res[name] = r = fitter.run(lm, w, h, args.repeats)
        print(f"eos      {name} ({w}x{h}): {r.ms:7.1f} ms  inner RMS {r.rms:6.2f} px  shape {r.sd:5.1f} SD")
        if fg_run:
            fg_res[name] = r = fg_run(lm)
            print(f"facegeo  {name} ({w}x{h}): {r.ms:7.1f} ms  inner RMS {r.rms:6.2f} px  shape {r.sd:5.1f} SD")
    table = format_table(cases, eos_res, fg_res)
    print(table)
    if args.output:
        args.output.write_text(table + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
