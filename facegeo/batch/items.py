"""The kinds of batch item: what one item's inputs are, the function that processes it, and the
context (models, corpus) it needs, loaded once per process.

A kind's ``run(item, out, context, options)`` gets one manifest row (``item``: field -> value,
file fields as absolute paths), an :class:`Outputs` writer for the item's folder, the context
from ``load(options)`` and the options; it writes its outputs through ``out`` and returns the
figures of the result row (a flat dict of numbers and strings). It raises a
:class:`facegeo.errors.FacegeoError` when the item's inputs are at fault (recorded as failed, not
retried); any other exception is retried by the engine up to its limit.

A later application plugs in with one more :class:`ItemKind` in :data:`KINDS`.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import sys
import threading
import time
import uuid
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import InputError
from ..fileio import atomic_open

__all__ = ["ItemKind", "Outputs", "KINDS", "UNAVAILABLE", "get_kind", "context_for", "context_loads",
           "corpus_context", "warm_for", "worker_counters", "ShippedPlan", "ship_plan", "balanced_chunks"]


@dataclass(frozen=True)
class ItemKind:
    """One kind of batch item.

    Attributes
    ----------
    name : str
        As on the command line (``facegeo batch NAME``).
    fields : tuple of str
        The manifest columns it accepts (others are refused, so a typo does not pass silently).
    required : tuple of str
        Columns every row must fill.
    files : tuple of str
        Columns holding file paths: their bytes enter the item key, and relative paths are
        taken from the manifest's folder.
    run : callable ``(item, out, context, options) -> dict``
        The item function (module docstring). Must be a module-level function (it travels to
        the workers by reference).
    load : callable ``(options) -> object``, optional
        Builds the context (models, corpus); called once per process and options.
    options : dict
        Default options; the options given to a batch enter every item key.
    version : str
        Bump when the item function's outputs change: it enters the key, so old outputs are
        not taken for new ones.
    glob_field : str, optional
        The field a folder glob fills (one item per matching file); None: no globs.
    warm : callable ``(context, options) -> None``, optional
        Run once per process after the context is built, before the first item (the engine's
        worker warm-up, :func:`warm_for`): imports and GL contexts the item function would
        otherwise create in its first item.
    """

    name: str
    fields: tuple
    required: tuple
    files: tuple
    run: Callable
    load: Callable | None = None
    options: dict = field(default_factory=dict)
    version: str = "1"
    glob_field: str | None = None
    warm: Callable | None = None


class Outputs:
    """Writes an item's output files atomically into its folder and remembers their SHA-256.

    Parameters
    ----------
    folder : Path
        ``OUTDIR/items/<key>``; created if missing.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.files: dict[str, str] = {}

    def write_bytes(self, name: str, data: bytes) -> Path:
        """Write ``data`` to ``folder/name`` (a plain file name) atomically; returns the path."""
        if Path(name).name != name or name.startswith("."):
            raise InputError(f"output name {name!r}: expected a plain file name")
        path = self.folder / name
        with atomic_open(path, "wb") as fh:
            fh.write(data)
        self.files[name] = hashlib.sha256(data).hexdigest()
        return path

    def write_json(self, name: str, obj) -> Path:
        """JSON text of ``obj`` (sorted keys, floats at full precision)."""
        return self.write_bytes(name, (json.dumps(obj, sort_keys=True, indent=1) + "\n").encode())

    def write_file(self, name: str, write: Callable) -> Path:
        """``write(path)`` writes ``folder/name`` itself (atomically, e.g. :class:`facegeo.video.io.VideoWriter`
        or :meth:`facegeo.video.track.Track.save`); then its SHA-256 is taken. Returns the path."""
        if Path(name).name != name or name.startswith("."):
            raise InputError(f"output name {name!r}: expected a plain file name")
        path = self.folder / name
        write(path)
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        self.files[name] = h.hexdigest()
        return path

    def write_png(self, name: str, image) -> Path:
        """An ``(H, W, 3)`` RGB or ``(H, W)`` uint8 image as PNG."""
        import cv2

        img = np.asarray(image)
        ok, buf = cv2.imencode(".png", img[..., ::-1] if img.ndim == 3 else img)
        if not ok:
            raise InputError(f"{name}: cannot encode a {img.shape} {img.dtype} image as PNG")
        return self.write_bytes(name, buf.tobytes())


# -- per-process context -----------------------------------------------------------------------
_CONTEXTS: dict = {}
_LOADS: dict = {}
_LOCK = threading.Lock()


def _options_key(kind: ItemKind, options: dict):
    return (kind.name, getattr(kind.load, "__module__", ""), getattr(kind.load, "__qualname__", ""),
            json.dumps(options, sort_keys=True, default=str))


def context_for(kind: ItemKind, options: dict):
    """The context of ``kind`` with ``options`` in this process: built on first use, then reused.

    Returns
    -------
    (context, seconds) : the context and the time this call spent building it (0 when cached)
    """
    if kind.load is None:
        return None, 0.0
    key = _options_key(kind, options)
    with _LOCK:
        if key not in _CONTEXTS:
            t0 = time.perf_counter()
            _CONTEXTS[key] = kind.load(options)
            _LOADS[key] = _LOADS.get(key, 0) + 1
            return _CONTEXTS[key], time.perf_counter() - t0
        return _CONTEXTS[key], 0.0


def context_loads(kind: ItemKind, options: dict) -> int:
    """How many times this process has built the context of ``kind`` with ``options``."""
    return _LOADS.get(_options_key(kind, options), 0)


#: Per-process counts of the things a worker should do once, not per item or chunk
#: (:func:`worker_counters`): kind warm-ups run, render threads started, shipped plans unpickled.
_COUNTS = {"warm": 0, "render_threads": 0, "plan_loads": 0}
_WARMED: set = set()


def warm_for(kind: ItemKind, options: dict) -> float:
    """Build the context of ``kind`` (:func:`context_for`) and run the kind's ``warm`` once per
    process and options; returns the seconds this call spent (0 when both were done before)."""
    t0 = time.perf_counter()
    context, _ = context_for(kind, options)
    key = _options_key(kind, options)
    if kind.warm is not None:
        with _LOCK:
            todo = key not in _WARMED
            _WARMED.add(key)
        if todo:
            kind.warm(context, options)
            _COUNTS["warm"] += 1
    return time.perf_counter() - t0


def worker_counters() -> dict:
    """This process's counts: ``contexts`` built (all kinds), ``warm`` (kind warm-ups run),
    ``render_threads`` started, ``plan_loads`` (shipped edit plans unpickled, one per worker and
    item, :func:`ship_plan`) and ``gl_contexts`` (offscreen GL renderers alive, one per frame size;
    0 before GL was first used). Counted, not timed: tests check that none grows per chunk."""
    gl = sys.modules.get("facegeo.render.gl")
    return {"contexts": int(sum(_LOADS.values())), **_COUNTS,
            "gl_contexts": len(getattr(gl, "_renderers", ())) if gl is not None else 0}


@dataclass(frozen=True)
class CorpusContext:
    """What the fit and transfer items share: the corpus's expression models and topology."""

    models: dict
    faces: np.ndarray
    definition: object


def corpus_context(options: dict) -> CorpusContext:
    """The synthetic corpus's per-expression models and topology (``options["corpus"]``: a folder,
    default the packaged one), through the disk cache of :func:`facegeo.corpus.corpus_models`."""
    from ..corpus import corpus_models

    return CorpusContext(*corpus_models(options.get("corpus")))


# -- helpers shared by the kinds ----------------------------------------------------------------
def _rgb(path) -> np.ndarray:
    from ..imageio import load_image

    img = load_image(path)
    return img if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2)


def _landmarks(item: dict, field_name: str, image: np.ndarray) -> tuple[np.ndarray, str]:
    """Landmarks from the item's file, else from the dlib detector (largest face)."""
    from ..landmarks import check_landmarks, detect_landmarks, read_landmarks

    path = item.get(field_name)
    lm = read_landmarks(path) if path else detect_landmarks(image)
    try:
        return check_landmarks(lm, image.shape[:2]), ("file" if path else "detector")
    except InputError as exc:
        raise InputError(f"{field_name}: {exc}") from None


def _camera(camera) -> dict:
    return {k: float(v) for k, v in asdict(camera).items()}


def _weights(fit_result, names) -> dict:
    return {e: float(a) for e, a in zip(names, np.asarray(fit_result.coefficients, float))}


def _mixture_figures(fit, names, labels=("target", "reference")) -> dict:
    """Figures of a mixture joint fit: RMS, each photo's mixture weights (JSON) and largest weight."""
    out = {"rms": float(fit.rms), "iterations": int(fit.iterations), "converged": bool(fit.converged)}
    for label, r in zip(labels, (fit.target, fit.reference)):
        w = _weights(r, names)
        out[f"rms_{label}"] = float(r.rms)
        out[f"weights_{label}"] = json.dumps(w, sort_keys=True)
        out[f"top_{label}"] = max(w, key=w.get)
    return out


def _joint_json(fit, names) -> dict:
    return {"rms": float(fit.rms), "pair": list(fit.pair), "identity": np.asarray(fit.identity, float).tolist(),
            **{label: {"camera": _camera(r.camera), "model_name": r.model_name, "rms": float(r.rms),
                       "weights": _weights(r, names), "residuals": np.asarray(r.residuals, float).tolist()}
               for label, r in (("target", fit.target), ("reference", fit.reference))}}


# -- fit ----------------------------------------------------------------------------------------
def fit_item(item: dict, out: Outputs, ctx: CorpusContext, options: dict) -> dict:
    """Fit one photo (:func:`facegeo.fit.fit_single`), or a pair with ``reference`` set
    (:func:`facegeo.fit.fit_joint_mixture`). Writes ``fit.json`` and ``landmarks.json``."""
    from ..fit import fit_joint_mixture, fit_single

    t0 = time.perf_counter()
    img = _rgb(item["image"])
    lm, source = _landmarks(item, "landmarks", img)
    figures = {"landmark_source": source}
    if item.get("reference"):
        ref = _rgb(item["reference"])
        lr, _ = _landmarks(item, "reference_landmarks", ref)
        t1 = time.perf_counter()
        fit = fit_joint_mixture(lm, lr, ctx.models, ctx.definition)
        figures["seconds_fit"] = time.perf_counter() - t1
        figures.update(_mixture_figures(fit, list(ctx.models), ("image", "reference")))
        out.write_json("fit.json", _joint_json(fit, list(ctx.models)))
        out.write_json("landmarks.json", {"image": lm.tolist(), "reference": lr.tolist()})
    else:
        t1 = time.perf_counter()
        r = fit_single(lm, ctx.models, ctx.definition)
        figures["seconds_fit"] = time.perf_counter() - t1
        figures.update(rms=float(r.rms), expression=r.model_name, iterations=int(r.iterations),
                       converged=bool(r.converged), yaw_deg=float(np.degrees(r.camera.yaw)),
                       pitch_deg=float(np.degrees(r.camera.pitch)), scale=float(r.camera.scale))
        out.write_json("fit.json", {"camera": _camera(r.camera), "model_name": r.model_name, "rms": float(r.rms),
                                    "coefficients": np.asarray(r.coefficients, float).tolist(),
                                    "residuals": np.asarray(r.residuals, float).tolist(),
                                    "model_errors": {k: float(v) for k, v in r.model_errors.items()}})
        out.write_json("landmarks.json", {"image": lm.tolist()})
    figures["seconds_inputs"] = t1 - t0
    return figures


# -- transfer -----------------------------------------------------------------------------------
def transfer_item(item: dict, out: Outputs, ctx: CorpusContext, options: dict) -> dict:
    """Transfer ``part`` (column, else ``options["part"]``) from ``reference`` into ``target``
    (:func:`facegeo.apps.transfer.transfer`). Writes ``result.png`` and ``fit.json``."""
    from ..apps.transfer import transfer

    t0 = time.perf_counter()
    tgt, ref = _rgb(item["target"]), _rgb(item["reference"])
    lt, source = _landmarks(item, "target_landmarks", tgt)
    lr, _ = _landmarks(item, "reference_landmarks", ref)
    part = item.get("part") or options["part"]
    t1 = time.perf_counter()
    res = transfer(tgt, ref, lt, lr, ctx.models, ctx.faces, ctx.definition, part=part, mode=options["mode"],
                   intermediates=False)
    figures = {"landmark_source": source, "part": part, "seconds_inputs": t1 - t0,
               "seconds_transfer": time.perf_counter() - t1,
               **{f"seconds_{k}": float(v) for k, v in res.timings.items()}}
    path = out.write_png("result.png", res.result)
    figures["result_sha256"] = out.files[path.name]
    if res.crop is not None:
        figures["crop_pixels"] = int(np.count_nonzero(res.crop))
    if res.fit is not None:
        names = list(ctx.models)
        figures.update(_mixture_figures(res.fit, names))
        out.write_json("fit.json", _joint_json(res.fit, names))
    return figures


# -- edit-video ---------------------------------------------------------------------------------
#: Manifest columns of an edit-video item -> keywords of facegeo.apps.video_edit.edits_from_options
#: (the options of ``facegeo edit-video``; ``with`` is ``--with``).
EDIT_COLUMNS = {"magnify": "magnify", "suppress": "suppress", "range": "range", "reference": "reference",
                "ramp": "ramp", "replace": "replace", "with": "with_frame", "identity": "identity", "amount": "amount"}


def _frames_digest(digest, frames) -> None:
    """Feed ``(k, H, W, 3)`` uint8 frames into a running SHA-256 (the ``frames_sha256`` figure)."""
    digest.update(np.ascontiguousarray(frames, np.uint8).tobytes())


def _on_dask_worker() -> bool:
    """Running inside a Dask task (distributed's worker context is set in this thread)."""
    if "distributed" not in sys.modules:      # not imported: no worker here (and no import for the check)
        return False
    from distributed import get_worker

    try:
        get_worker()
    except ValueError:
        return False
    return True


_RENDER_THREAD: list = []
#: Set by the engine's worker warm-up (:func:`mark_worker_process`): this process is a Dask worker,
#: so GL work goes to the render thread also outside a task (the warm-up runs outside any task).
_WORKER_PROCESS: list = []


def mark_worker_process() -> None:
    """Say that this process is a Dask worker (called by the engine's worker plugin)."""
    if not _WORKER_PROCESS:
        _WORKER_PROCESS.append(True)


def render_thread(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` on this process's one render thread (created on first use) when on a
    Dask worker; directly elsewhere.

    An EGL context is current in one thread at a time, and pyrender leaves the context it creates
    current in the creating thread. A worker whose item secedes (:func:`run_chunks`) runs its
    later tasks on new threads, which then could not make the cached context current
    (``EGL_BAD_ACCESS``): every GL use of the batch kinds on a worker goes through this one thread
    (the worker warm-up's first GL context included, :func:`warm_render`).
    """
    if not (_WORKER_PROCESS or _on_dask_worker()):
        return fn(*args, **kwargs)
    with _LOCK:
        if not _RENDER_THREAD:
            from concurrent.futures import ThreadPoolExecutor

            _RENDER_THREAD.append(ThreadPoolExecutor(max_workers=1, thread_name_prefix="facegeo-render"))
            _COUNTS["render_threads"] += 1
    return _RENDER_THREAD[0].submit(fn, *args, **kwargs).result()


WARM_SIZE = 64  # px, the frame of the warm-up's backward map


def _warm_map(ctx: CorpusContext, backend: str) -> None:
    """One small backward map of the corpus's mean face by ``backend``'s method: PyOpenGL,
    pyrender and trimesh imported, the GL context, shaders and id pass created (GL backends)."""
    from ..camera import framing_camera
    from ..flow.expression import map_method
    from ..flow.maps import backward_map

    mesh = np.asarray(next(iter(ctx.models.values())).mean, float).reshape(-1, 3)
    image = framing_camera(mesh, (WARM_SIZE, WARM_SIZE)).project(mesh)
    backward_map(image, image + [0.5, 0.5, 0.0], ctx.faces, (WARM_SIZE, WARM_SIZE), backend=backend,
                 method=map_method(backend))


def warm_render(ctx: CorpusContext, options: dict) -> None:
    """The ``warm`` of the kinds that render on the :func:`render_thread` (edit-video, morph):
    their modules and OpenCV's video I/O imported, and one small backward map on the render thread
    (with a GL backend: the process's first GL context). A backend that does not work here is left
    for the items to report."""
    import cv2  # noqa: F401

    from ..apps import morph, video_edit  # noqa: F401
    from ..errors import FacegeoError
    from ..video import io  # noqa: F401

    try:
        render_thread(_warm_map, ctx, options.get("backend", "auto"))
    except (FacegeoError, RuntimeError, OSError):
        pass


def warm_imports(ctx, options: dict) -> None:
    """The ``warm`` of the transfer kind: PyOpenGL and pyrender imported (about 1 s of CPU in a fresh
    process), no GL context (a transfer creates its own in its task's thread)."""
    from ..errors import FacegeoError
    from ..render import gl

    from ..apps import transfer  # noqa: F401

    try:
        gl.resolve_backend("auto")
    except FacegeoError:
        pass


# -- an edit plan shipped once per worker -------------------------------------------------------
def _context_refs(ctx: CorpusContext) -> dict:
    """Persistent ids of the context's objects that a plan holds (the fit's models, the triangles)."""
    refs = {"models": ctx.models, "faces": ctx.faces, "definition": ctx.definition}
    refs.update({f"model:{name}": m for name, m in ctx.models.items()})
    return refs


class _RefPickler(pickle.Pickler):
    """Pickles a reference in place of every object of ``refs`` (by identity)."""

    def __init__(self, file, refs: dict):
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self._ids = {id(obj): (pid, obj) for pid, obj in refs.items()}

    def persistent_id(self, obj):
        entry = self._ids.get(id(obj))
        return entry[0] if entry is not None and entry[1] is obj else None


class _RefUnpickler(pickle.Unpickler):
    def __init__(self, file, refs: dict):
        super().__init__(file)
        self._refs = refs

    def persistent_load(self, pid):
        try:
            return self._refs[pid]
        except KeyError:
            raise pickle.UnpicklingError(f"shipped plan: unknown context reference {pid!r}") from None


@dataclass(frozen=True)
class ShippedPlan:
    """An :class:`facegeo.apps.video_edit.EditPlan` as it travels to the workers, once per worker.

    ``blob`` is the plan pickled with the worker context's objects (the fit's corpus models, the
    triangles: :func:`corpus_context`, tens of MB) left out as references; a worker unpickles it
    once (:func:`shipped_plan`, cached by ``token``) with its own context in their place, and its
    chunk tasks compute the meshes they need from the fit themselves.

    Attributes
    ----------
    token : str, unique per item run; blob : bytes; options : dict, the kind's options (they pick
    the context); kind : str
    """

    token: str
    blob: bytes
    options: dict
    kind: str = "edit-video"


_PLANS: dict = {}     # token -> plan, this process's shipped plans (the few latest)
_PLANS_KEPT = 4


def _keep_plan(token: str, plan) -> None:
    with _LOCK:
        _PLANS[token] = plan
        while len(_PLANS) > _PLANS_KEPT:
            _PLANS.pop(next(iter(_PLANS)))


def ship_plan(plan, context: CorpusContext, options: dict, *, kind: str = "edit-video") -> ShippedPlan:
    """``plan`` as a :class:`ShippedPlan` (context objects as references); this process keeps
    ``plan`` itself under the token, so its own chunk tasks unpickle nothing."""
    import io

    buf = io.BytesIO()
    _RefPickler(buf, _context_refs(context)).dump(plan)
    shipped = ShippedPlan(uuid.uuid4().hex, buf.getvalue(), dict(options), kind)
    _keep_plan(shipped.token, plan)
    return shipped


def shipped_plan(shipped: ShippedPlan):
    """The plan of ``shipped`` in this process: unpickled with this process's context on first use
    (counted in :func:`worker_counters` ``plan_loads``), then taken from the cache."""
    import io

    with _LOCK:
        plan = _PLANS.get(shipped.token)
    if plan is None:
        context, _ = context_for(get_kind(shipped.kind), shipped.options)
        plan = _RefUnpickler(io.BytesIO(shipped.blob), _context_refs(context)).load()
        _COUNTS["plan_loads"] += 1
        _keep_plan(shipped.token, plan)
    return plan


def _drop_plan(token: str) -> None:
    with _LOCK:
        _PLANS.pop(token, None)


#: Chunks per worker thread of an edit on a cluster (``chunk_frames`` None), the fewest edited
#: frames a chunk gets (each chunk decodes its frames once and pays one task's overhead), and the
#: most chunks of one clip: a chunk's reader decodes and drops every frame before its range
#: (:class:`facegeo.video.io.FrameReader` reads in order), so k chunks decode about k / 2 clips'
#: worth of frames for nothing (a big cluster gets its parallelism from many items instead).
CHUNKS_PER_WORKER, MIN_CHUNK_WORK, MAX_CHUNKS = 2, 4, 16
#: Dask priority of chunk tasks (items have 0): the chunks of started edits run before queued items.
CHUNK_PRIORITY = 10


def balanced_chunks(plan, n: int) -> list[tuple[int, int]]:
    """At most ``n`` half-open output-frame ranges covering the clip, each with about the same
    number of edited frames (:attr:`EditPlan.work`; frames left as they are cost next to nothing),
    at least :data:`MIN_CHUNK_WORK` each (one chunk if there are fewer), :data:`MAX_CHUNKS` at most."""
    work = plan.work
    n = max(1, min(int(n), MAX_CHUNKS, len(work) // MIN_CHUNK_WORK))
    if n == 1:
        return [(0, plan.frames)]
    starts = [0] + [int(g[0]) for g in np.array_split(work, n)[1:]] + [plan.frames]
    return list(zip(starts[:-1], starts[1:]))


def _cluster_threads() -> int:
    """Worker threads of the cluster this task runs on (0 outside a Dask task)."""
    if not _on_dask_worker():
        return 0
    from distributed import get_client

    return int(sum(get_client().nthreads().values()))


def chunk_task(plan, video: str, chunk) -> tuple:
    """One chunk of a video edit: :func:`facegeo.apps.video_edit.synthesize_chunk` of ``chunk``
    with its frames decoded from ``video`` here, on the :func:`render_thread`.

    ``plan``: an EditPlan, or a :class:`ShippedPlan` (what a Dask task gets). Returns
    ``(ChunkResult, worker_name(), cpu_seconds, worker_counters())``: ``cpu_seconds`` is this
    process's CPU time over the chunk (the plan's first load, decoding and synthesis; all threads, so a GL driver's
    rasterizer threads count too: Mesa's llvmpipe runs its own unless ``LP_NUM_THREADS=1``, as
    on facegeo's LocalCluster workers).
    """
    from ..apps.video_edit import synthesize_chunk

    def timed():
        c0 = time.process_time()
        part = synthesize_chunk(shipped_plan(plan) if isinstance(plan, ShippedPlan) else plan, video, chunk)
        return part, time.process_time() - c0

    part, cpu = render_thread(timed)
    return part, worker_name(), cpu, worker_counters()


def run_chunks(plan, video, chunks, *, context: CorpusContext | None = None, options: dict | None = None):
    """The chunks of an edit in order, as an iterator of :func:`chunk_task` results.

    Inside a Dask task (a batch item on a cluster) every chunk is a task of its own, submitted
    through :func:`distributed.worker_client` (the item's thread leaves the worker's thread pool
    while it waits, so a small cluster does not deadlock on items waiting for their chunks), each
    preferring the next worker thread in turn (a loose restriction: the scheduler may still move
    it), at a higher priority than queued items. The plan travels once per worker: scattered as a
    :class:`ShippedPlan` (the fit without the context's models, which every worker has;
    ``context`` and ``options`` name them), one Dask future that every chunk task depends on. The frames do not travel (each task decodes its range
    from ``video``). Elsewhere (``--workers 0``) the chunks run here one after the other.
    """
    video = str(video)
    if len(chunks) < 2 or not _on_dask_worker():
        for c in chunks:
            yield chunk_task(plan, video, c)
        return
    from distributed import worker_client

    shipped = ship_plan(plan, context, options or {}) if context is not None else None
    try:
        with worker_client() as client:
            ref = client.scatter(shipped, hash=False) if shipped is not None else None
            # spread over the worker threads in turn (a loose preference): else the scheduler puts the
            # chunks beside the one worker holding the plan; and before queued items (the priority):
            # a worker finishes the edits it started before it fits the next clip
            slots = [w for w, n in sorted(client.nthreads().items()) for _ in range(int(n))]
            first = int(uuid.uuid4().hex[:8], 16)
            futures = [client.submit(chunk_task, ref if ref is not None else plan.for_chunk(c), video, c, pure=False,
                                     priority=CHUNK_PRIORITY, workers=[slots[(first + i) % len(slots)]],
                                     allow_other_workers=True) for i, c in enumerate(chunks)]
            try:
                for fut in futures:
                    yield fut.result()
                    fut.release()
            finally:
                client.cancel([f for f in futures if not f.done()])
                if ref is not None:
                    ref.release()
    finally:
        if shipped is not None:
            _drop_plan(shipped.token)


def _edit_track(item: dict):
    from ..video.track import Track, track_video

    if item.get("track"):
        track = Track.load(item["track"])
        if int(getattr(track, "start", 0)) != 0:
            raise InputError(f"track {item['track']}: it starts at frame {track.start}; track the whole video")
        return track, "file"
    return track_video(item["video"], progress=False), "tracker"


def edit_video_item(item: dict, out: Outputs, ctx: CorpusContext, options: dict) -> dict:
    """Edit one video (:func:`facegeo.apps.video_edit.plan_edit`, then the frame chunks of
    :func:`run_chunks`). Columns mirror ``facegeo edit-video`` (:data:`EDIT_COLUMNS`); ``track``:
    a ``.npz`` of ``facegeo track`` (default: tracked now with the dlib detector). Writes
    ``edited.mp4``, ``report.json`` (with ``chunk_ranges``, ``chunk_workers``, ``chunk_cpu_seconds``
    and each worker's :func:`worker_counters` after each of its chunks) and ``track.npz``.

    Chunks: ``options["chunk_frames"]`` frames each, or (None) one chunk in process and
    :data:`CHUNKS_PER_WORKER` per worker thread of the cluster, balanced over the edited frames
    (:func:`balanced_chunks`); the frames do not depend on the split."""
    import warnings

    from ..apps.video_edit import assemble_edit, edits_from_options, fit_shots, lip_vertices, plan_edit
    from ..video.io import VideoWriter, iter_frames, probe_video

    t0 = time.perf_counter()
    video = item["video"]
    info = probe_video(video)
    track, source = _edit_track(item)
    n = len(track.landmarks)
    edits = edits_from_options(n, prefix="", **{kw: item[col] for col, kw in EDIT_COLUMNS.items() if col in item})
    figures = {"frames": n, "landmark_source": source, "seconds_inputs": time.perf_counter() - t0}
    out.write_file("track.npz", track.save)
    digest = hashlib.sha256()
    workers: list = []
    t1 = time.perf_counter()
    if not np.asarray(track.found).any():
        warnings.warn(f"{video}: no face in any frame; the output is the input unedited", UserWarning)

        def write(path):
            with VideoWriter(path, info.fps) as w, iter_frames(video) as reader:
                count = 0
                for _, frame in reader:
                    w.write(frame)
                    _frames_digest(digest, frame[None])
                    count += 1
            if count != n:
                raise InputError(f"{video}: {count} frames decoded, the track has {n}")

        out.write_file("edited.mp4", write)
        report = {"frames": n, "edited": [], "without_face": list(range(n)), "chunks": 0}
    else:
        fit = fit_shots(track.landmarks, ctx.models, ctx.definition, cuts=getattr(track, "cuts", ()),
                        kind=options["fit_kind"], family="corpus", progress=False)
        figures["seconds_fit"] = time.perf_counter() - t1
        model = fit.model if getattr(fit, "model", None) is not None else ctx.models
        plan = plan_edit(fit, edits, landmarks=track, faces=ctx.faces, model=model, blend=options["blend"],
                         backend=options["backend"], lips=lip_vertices(ctx.definition))  # as `facegeo edit-video`
        if options["chunk_frames"]:
            chunks = plan.chunks(options["chunk_frames"])
        else:  # one chunk in process; on a cluster CHUNKS_PER_WORKER per worker thread, balanced
            chunks = balanced_chunks(plan, CHUNKS_PER_WORKER * _cluster_threads() or 1)
        parts, chunk_cpu, counters = [], [], {}
        t2 = time.perf_counter()

        def write(path):
            with VideoWriter(path, info.fps) as w:
                for part, where, cpu, count in run_chunks(plan, video, chunks, context=ctx, options=options):
                    for frame in part.frames:
                        w.write(frame)
                    _frames_digest(digest, part.frames)
                    workers.append(where)
                    chunk_cpu.append(cpu)
                    counters.setdefault(where, []).append(count)
                    parts.append(replace(part, frames=part.frames[:0].copy()))   # the frames are written

        out.write_file("edited.mp4", write)
        figures["seconds_chunks"] = time.perf_counter() - t2
        figures["seconds_chunks_cpu"] = float(sum(chunk_cpu))
        empty = np.zeros((0, *parts[0].frames.shape[1:]), np.uint8)
        report = assemble_edit(plan, parts, time.perf_counter() - t1, frames=empty).report
        report.update(chunks=len(chunks), chunk_ranges=[list(c) for c in chunks], chunk_cpu_seconds=chunk_cpu,
                      worker_counters=counters)
        figures["seconds_plan"] = plan.seconds
    report.update({"input": video, "fps": info.fps, "reported_frames": info.reported_frames,
                   "edits": [repr(e) for e in edits], "chunk_workers": workers,
                   "cuts": [int(c) for c in getattr(track, "cuts", ())]})
    out.write_json("report.json", report)
    figures.update(edited=len(report["edited"]), without_face=len(report["without_face"]),
                   clamped=float(report.get("clamped", 0.0)), chunks=int(report["chunks"]),
                   runs=json.dumps(report.get("runs", [])), frames_sha256=digest.hexdigest(),
                   video_sha256=out.files["edited.mp4"])
    return figures


# -- morph --------------------------------------------------------------------------------------
def morph_item(item: dict, out: Outputs, ctx: CorpusContext, options: dict) -> dict:
    """Morph photo ``a`` into ``b`` (:func:`facegeo.apps.morph.morph`) in ``n`` intermediate frames
    (column, else ``options["n"]``) by ``method`` (column, else ``options["method"]``); landmarks
    from ``landmarks_a`` / ``landmarks_b`` or the detector. Writes ``morph.mp4`` (or ``morph.gif``
    with ``options["format"] = "gif"``)."""
    from ..apps.morph import METHODS, morph
    from ..video.io import write_video

    t0 = time.perf_counter()
    if options["format"] not in ("mp4", "gif"):
        raise InputError(f"batch morph: format must be mp4 or gif, got {options['format']!r}")
    try:
        n = int(item.get("n") or options["n"])
    except ValueError:
        raise InputError(f"n {item.get('n')!r}: expected a whole number of intermediate frames") from None
    method = item.get("method") or options["method"]
    if method not in METHODS:
        raise InputError(f"method {method!r}: expected one of {', '.join(METHODS)}")
    a, b = _rgb(item["a"]), _rgb(item["b"])
    la, source = _landmarks(item, "landmarks_a", a)
    lb, _ = _landmarks(item, "landmarks_b", b)
    t1 = time.perf_counter()
    use_3d = method == "3d"
    res = render_thread(morph, a, b, la, lb, n=n, method=method, models=ctx.models if use_3d else None,
                faces=ctx.faces if use_3d else None, definition=ctx.definition if use_3d else None,
                appearance=options["appearance"], backend=options["backend"])
    figures = {"landmark_source": source, "method": res.method, "n": n, "frames": int(len(res.frames)),
               "seconds_inputs": t1 - t0, "seconds_morph": time.perf_counter() - t1,
               "sweeps": len(res.sweep_changes),
               "last_sweep_change": float(res.sweep_changes[-1]) if res.sweep_changes else float("nan"),
               **{f"seconds_{k}": float(v) for k, v in res.seconds.items()}}
    name = f"morph.{options['format']}"
    out.write_file(name, lambda path: write_video(path, res.frames, float(options["fps"])))
    digest = hashlib.sha256()
    _frames_digest(digest, res.frames)
    figures.update(frames_sha256=digest.hexdigest(), video_sha256=out.files[name])
    return figures


KINDS = {
    "fit": ItemKind("fit", fields=("image", "landmarks", "reference", "reference_landmarks"), required=("image",),
                    files=("image", "landmarks", "reference", "reference_landmarks"), run=fit_item,
                    load=corpus_context, options={"corpus": None}, glob_field="image"),
    "transfer": ItemKind("transfer", fields=("target", "reference", "part", "target_landmarks", "reference_landmarks"),
                         required=("target", "reference"),
                         files=("target", "reference", "target_landmarks", "reference_landmarks"), run=transfer_item,
                         load=corpus_context, warm=warm_imports,
                         options={"corpus": None, "part": "mouth", "mode": "full"}),
    "edit-video": ItemKind("edit-video", fields=("video", "track", *EDIT_COLUMNS), required=("video",),
                           files=("video", "track"), run=edit_video_item, load=corpus_context, warm=warm_render,
                           options={"corpus": None, "fit_kind": "mixture", "chunk_frames": None, "blend": "membrane",
                                    "backend": "auto"}),
    "morph": ItemKind("morph", fields=("a", "b", "n", "method", "landmarks_a", "landmarks_b"), required=("a", "b"),
                      files=("a", "b", "landmarks_a", "landmarks_b"), run=morph_item, load=corpus_context,
                      warm=warm_render,
                      options={"corpus": None, "n": 8, "method": "3d", "appearance": "full", "fps": 8.0,
                               "format": "mp4", "backend": "auto"}),
}

#: Kinds named by the batch design whose applications have not landed yet (none now).
UNAVAILABLE: dict = {}


def get_kind(name) -> ItemKind:
    """The :class:`ItemKind` called ``name`` (an ItemKind is returned as it is).

    Raises
    ------
    InputError
        A kind listed in :data:`UNAVAILABLE`, or an unknown name.
    """
    if isinstance(name, ItemKind):
        return name
    if name in UNAVAILABLE:
        raise InputError(f"batch kind {name!r} is not available yet: {UNAVAILABLE[name]} has not landed in facegeo; "
                         f"available: {', '.join(KINDS)}")
    if name not in KINDS:
        raise InputError(f"unknown batch kind {name!r}; available: {', '.join(KINDS)}")
    return KINDS[name]


def worker_name() -> str:
    """``host:pid`` of this process (the result rows say where an item ran)."""
    import socket

    return f"{socket.gethostname()}:{os.getpid()}"
