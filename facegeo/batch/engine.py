"""The batch engine: runs a kind's item function over many items, serially or on Dask distributed.

Every item runs through :func:`run_item`, in process (``workers=0``) or as one Dask task
(a ``LocalCluster`` that facegeo starts and stops, or an existing cluster's scheduler: the same
code path). An item's folder ``OUTDIR/items/<key>/`` gets its outputs (each written atomically)
and then, last and atomically, its marker: ``done.json`` (the result row and the SHA-256 of every
output) or ``failed.json``. Only a ``done.json`` whose outputs all match their hashes counts as
finished: a resumed batch skips those (and the failed ones unless ``retry_failed``) and reruns
the rest, so partial outputs never count and no finished item runs twice.

Failures: an item function raising a :class:`facegeo.errors.FacegeoError` is the input's fault,
recorded at once; any other exception, or the death of the worker running it, is retried up to
``retries`` times (Dask's ``allowed-failures`` on a cluster facegeo starts, and a resubmission of
the item), then recorded as failed while the other items go on.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from ..errors import FacegeoError, InputError
from ..fileio import atomic_open
from .items import ItemKind, Outputs, context_for, context_loads, get_kind, mark_worker_process, warm_for, worker_name

__all__ = ["run_batch", "run_item", "run_chunk", "read_marker", "stable_columns", "BatchResult", "VOLATILE_COLUMNS",
           "DONE", "FAILED"]

DONE, FAILED = "done.json", "failed.json"
#: Result columns that differ between two runs of the same items (timings, where and when).
VOLATILE_COLUMNS = ("seconds", "cpu_seconds", "load_seconds", "context_loads", "worker", "run_id", "finished_at",
                    "attempt", "chunks")
_BASE_COLUMNS = ("index", "key", "status", "error")


def _folder(outdir, key) -> Path:
    return Path(outdir) / "items" / key


def read_marker(folder) -> dict | None:
    """The marker of an item folder, or None when it has none that counts.

    A ``done.json`` counts only when every output it lists exists with the listed SHA-256;
    else ``failed.json`` if there is one. Returns ``{"row": ..., "outputs": ...}``.
    """
    from .manifest import file_digest

    folder = Path(folder)
    for name in (DONE, FAILED):
        try:
            data = json.loads((folder / name).read_text(encoding="utf-8"))
            row, outputs = data["row"], data.get("outputs", {})
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if name == DONE and any(file_digest(folder / f) != h for f, h in outputs.items()):
            continue
        return data
    return None


def _write_marker(folder: Path, name: str, row: dict, outputs: dict, item: dict) -> None:
    with atomic_open(folder / name, "w") as fh:
        json.dump({"row": row, "outputs": outputs, "item": item}, fh, sort_keys=True, indent=1, default=str)
    other = folder / (FAILED if name == DONE else DONE)
    if name == DONE:
        other.unlink(missing_ok=True)


def _clean(folder: Path) -> None:
    """Remove what an interrupted attempt may have left: temporaries and a stale marker."""
    if not folder.is_dir():
        return
    for p in folder.iterdir():
        if p.name.startswith(".") and p.name.endswith(".tmp"):
            p.unlink(missing_ok=True)
    (folder / DONE).unlink(missing_ok=True)
    (folder / FAILED).unlink(missing_ok=True)


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".strip()


def run_item(kind: ItemKind, key: str, item: dict, options: dict, outdir, run_id: str = "", attempt: int = 1) -> dict:
    """Process one item into ``OUTDIR/items/<key>/`` and return its result row.

    An item already finished there (a valid ``done.json``) is not run again: its row is
    returned. Raises what the item function raises unless it is a
    :class:`facegeo.errors.FacegeoError` (then the row says ``status="failed"`` and the error).
    """
    folder = _folder(outdir, key)
    prior = read_marker(folder)
    if prior is not None and prior["row"].get("status") == "done":
        return prior["row"]
    _clean(folder)
    context, load_seconds = context_for(kind, options)
    out = Outputs(folder)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        figures = kind.run(dict(item), out, context, options)
        status, error, name = "done", "", DONE
    except FacegeoError as exc:
        figures, status, error, name = {}, "failed", _error_text(exc), FAILED
    row = {"key": key, "status": status, "error": error, "attempt": attempt, "seconds": time.perf_counter() - t0,
           "cpu_seconds": time.process_time() - c0, "load_seconds": load_seconds,
           "context_loads": context_loads(kind, options), "worker": worker_name(),
           "run_id": run_id, "finished_at": time.time(), **(figures or {})}
    _write_marker(folder, name, row, out.files if status == "done" else {}, item)
    return row


def _give_up_row(kind, key, item, outdir, run_id, attempts, exc) -> dict:
    """Row and ``failed.json`` of an item whose retries are spent (written by the client)."""
    error = exc if isinstance(exc, str) else _error_text(exc)
    row = {"key": key, "status": "failed", "error": error, "attempt": attempts, "seconds": float("nan"),
           "load_seconds": float("nan"), "context_loads": 0, "worker": "", "run_id": run_id, "finished_at": time.time()}
    folder = _folder(outdir, key)
    folder.mkdir(parents=True, exist_ok=True)
    _write_marker(folder, FAILED, row, {}, item)
    return row


@dataclass
class BatchResult:
    """What :func:`run_batch` did.

    Attributes
    ----------
    rows : list of dict, one per manifest item in manifest order (``status`` done / failed /
        pending for items an interrupted run did not reach)
    computed : int, items run in this call (done or failed); skipped : int, taken from markers
    failed : int, items whose row says failed; seconds : float, wall time of the call
    workers : int, worker threads used (0 = serial); csv, parquet : Path of the results tables
    interrupted : bool; startup_seconds : float, time until the workers were ready: the cluster's
        start and every worker's warm-up (:class:`facegeo.batch.plugin.WarmWorkers`); serially the
        same warm-up in process
    compute_seconds : float, from the first item started to the last row received (no start-up,
        no shut-down)
    cpu_seconds : float, CPU time of this process and its child processes over the compute span
        (serially: the items'; on a LocalCluster everything the batch ran on this machine: client,
        scheduler and nannies, which run in this process, and the worker processes)
    worker_cpu_seconds : dict, worker address -> CPU seconds of that worker process over the compute
        span (all its threads; empty serially)
    """

    rows: list
    computed: int
    skipped: int
    failed: int
    seconds: float
    workers: int
    csv: Path
    parquet: Path
    interrupted: bool = False
    startup_seconds: float = 0.0
    compute_seconds: float = 0.0
    cpu_seconds: float = 0.0
    worker_cpu_seconds: dict = None


class _Progress:
    """A :func:`facegeo.progress.progress` bar with done / failed counts and the rate."""

    def __init__(self, total, initial, desc, enabled, stream):
        self.done = self.failed = 0
        self.bar = None
        self.enabled = enabled
        if enabled:
            from ..progress import progress

            self.bar = progress(total, desc, unit="item", stream=stream, initial=initial)

    def update(self, row):
        if row.get("status") == "done":
            self.done += 1
        else:
            self.failed += 1
        if self.bar is not None:
            self.bar.set_postfix(done=self.done, failed=self.failed, refresh=False)
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _workers_default() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def _say(stream, text):
    print(f"[batch] {text}", file=stream, flush=True)


def run_chunk(kind: ItemKind, entries, options: dict, outdir, run_id: str = "", worker: bool = False) -> list[dict]:
    """Run several items in a row (one Dask task): ``entries`` is a list of ``(key, item, attempt)``.

    Returns one row per entry; an item whose function raised something other than a
    FacegeoError gets ``{"key": key, "retry": "Type: message"}`` instead, for the engine to retry.
    ``worker``: this is a Dask worker process (its allocator gets :func:`_tune_allocator`).
    """
    if worker:
        _tune_allocator()
    rows = []
    for key, item, attempt in entries:
        try:
            rows.append(run_item(kind, key, item, options, outdir, run_id, attempt))
        except Exception as exc:  # noqa: BLE001 - not the input's fault: the engine retries it
            rows.append({"key": key, "retry": _error_text(exc)})
    return rows


class _Driver:
    """The retry bookkeeping shared by the serial and the Dask paths: which keys run next (in
    chunks), how often each was tried, and when to give up on one."""

    def __init__(self, kind, todo, options, outdir, run_id, retries, chunk, record):
        self.kind, self.items, self.options, self.outdir, self.run_id = kind, dict(todo), options, outdir, run_id
        self.retries, self.chunk, self.record = retries, max(1, int(chunk)), record
        self.queue = [k for k, _ in todo][::-1]  # popped from the end: manifest order
        self.attempts = {}

    def next_chunk(self):
        """The next ``(key, item, attempt)`` entries to run, or None when none are left."""
        if not self.queue:
            return None
        entries = []
        while self.queue and len(entries) < self.chunk:
            k = self.queue.pop()
            self.attempts[k] = self.attempts.get(k, 0) + 1
            entries.append((k, self.items[k], self.attempts[k]))
        return entries

    def _failed(self, key, error):
        if self.attempts[key] <= self.retries:
            self.queue.append(key)  # retried next, in a chunk of its own if others follow
        else:
            self.record(key, _give_up_row(self.kind, key, self.items[key], self.outdir, self.run_id,
                                          self.attempts[key], error))

    def finished(self, entries, rows=None, error=None):
        """Account for a chunk: its rows, or the exception that lost it (a dead worker)."""
        if rows is None:
            for k, _, _ in entries:
                self._failed(k, error)
            return
        for row in rows:
            if "retry" in row:
                self._failed(row["key"], row["retry"])
            else:
                self.record(row["key"], row)


def _run_serial(driver: _Driver, timing):
    t0 = time.perf_counter()
    _prepare(driver.kind, driver.options, False)   # the workers' warm-up, here: start-up, not item time
    timing["startup"] = time.perf_counter() - t0
    timing["t_start"], timing["c_start"] = time.perf_counter(), time.process_time()
    while (entries := driver.next_chunk()) is not None:
        driver.finished(entries, run_chunk(driver.kind, entries, driver.options, driver.outdir, driver.run_id))
        timing["t_last"], timing["c_last"] = time.perf_counter(), time.process_time()


_TUNED = []


def _tune_allocator() -> None:
    """Once per worker process: glibc's mmap threshold to 64 MB and its trim threshold to 256 MB.

    Dask's nanny puts ``MALLOC_TRIM_THRESHOLD_`` into its workers' environment, which also pins
    the mmap threshold at 128 kB: every image-sized temporary is then a fresh mmap, and a
    transfer took ~12x the minor page faults and ~1.5x the CPU time it takes in process
    (``benchmarks/bench_batch.py``). Done in the worker itself, so it holds for workers started
    by hand (``dask worker``) too. No-op where glibc is not there.
    """
    if _TUNED:
        return
    _TUNED.append(True)
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 64 << 20)  # M_MMAP_THRESHOLD
        libc.mallopt(-1, 256 << 20)  # M_TRIM_THRESHOLD
    except (OSError, AttributeError):
        pass


def _prepare(kind: ItemKind, options: dict, single_thread: bool, worker: bool = False) -> float:
    """Run once per process before the items: allocator, the kind's context (models, corpus) and its
    warm-up (imports, the GL context on the render thread: :func:`facegeo.batch.items.warm_for`).
    ``single_thread``: one core per worker process, so OpenCV gets no thread pool; ``worker``: this
    is a Dask worker process (GL goes to its render thread). Returns the seconds it took."""
    t0 = time.perf_counter()
    if worker:
        mark_worker_process()
        _tune_allocator()
    if single_thread:
        import cv2

        cv2.setNumThreads(1)
    warm_for(kind, options)
    return time.perf_counter() - t0


def _cpu_now() -> float:
    """This process's CPU seconds (all threads): what the engine samples on every worker."""
    return time.process_time()


def _tree_cpu() -> float:
    """CPU seconds of this process and its live descendants (a LocalCluster's worker processes)."""
    import psutil  # a dependency of distributed

    total = time.process_time()
    for child in psutil.Process().children(recursive=True):
        try:
            t = child.cpu_times()
        except psutil.Error:  # gone meanwhile
            continue
        total += t.user + t.system
    return total


def _has_bokeh() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def _start_cluster(workers, scheduler, retries, stream):
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        return client, None
    dashboard = ":0" if _has_bokeh() else None
    # one single-threaded worker process per core: no thread pools inside them (BLAS, OpenMP,
    # Mesa's llvmpipe rasterizer threads) to oversubscribe the cores; and no MALLOC_TRIM_THRESHOLD_
    # (see _tune_allocator).
    environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ", {}).items()
               if k != "MALLOC_TRIM_THRESHOLD_"}
    environ.update(OMP_NUM_THREADS=1, OPENBLAS_NUM_THREADS=1, MKL_NUM_THREADS=1, LP_NUM_THREADS=1)
    # the statistical profiler samples the task thread's stack every 10 ms (with the GIL): off. The
    # event loops' health tick (20 ms) and the resource and memory monitors (0.1-0.5 s) slowed: an
    # idle 2-worker cluster then takes 0.015 of a core instead of 0.078 (client, scheduler and
    # nannies 0.045 -> 0.008, each worker 0.016 -> 0.004), CPU that batch items on a small machine
    # share; memory limits are checked every 2 s.
    with dask.config.set({"distributed.scheduler.allowed-failures": int(retries),
                          "distributed.nanny.pre-spawn-environ": environ,
                          "distributed.worker.profile.enabled": False,
                          "distributed.admin.tick.interval": "1s",
                          "distributed.admin.system-monitor.interval": "2s",
                          "distributed.worker.memory.monitor-interval": "2s",
                          "distributed.nanny.memory.monitor-interval": "2s"}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=dashboard,
                               silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _run_dask(driver: _Driver, workers, scheduler, stream, timing):
    from distributed import as_completed

    t0 = time.perf_counter()
    client, cluster = _start_cluster(workers, scheduler, driver.retries, stream)
    plugin_name = None
    try:
        nthreads = sum(client.nthreads().values())
        if scheduler:
            client.wait_for_workers(1, timeout=60)
            nthreads = sum(client.nthreads().values())
        where = f"scheduler {scheduler}" if scheduler else f"LocalCluster of {workers} worker processes"
        t_up = time.perf_counter() - t0
        _say(stream, f"{where}, {nthreads} threads, up in {t_up:.1f} s; warming every worker up for "
                     f"{driver.kind.name} (context, imports, GL)")
        from .plugin import WarmWorkers

        # a plugin: workers joining later warm up when they join, before their first task
        plugin_name = f"facegeo-warm-{driver.kind.name}-{driver.run_id}"
        client.register_plugin(WarmWorkers(driver.kind, driver.options, cluster is not None), name=plugin_name)
        timing["startup"] = time.perf_counter() - t0
        _say(stream, f"workers ready in {timing['startup']:.1f} s (cluster {t_up:.1f} s, warm-up "
                     f"{timing['startup'] - t_up:.1f} s)")
        if scheduler:
            _say(stream, f"dashboard (if the scheduler has bokeh): {client.dashboard_link}")
        elif cluster.scheduler.services.get("dashboard") and _has_bokeh():
            _say(stream, f"dashboard: {client.dashboard_link}")
        else:
            _say(stream, "dashboard: not available (bokeh is not installed: pip install bokeh)")
        # results travel with the completion notices (no round trip per item); errors come back
        # as (type, exception, traceback) with the future's status "error"
        ac = as_completed(with_results=True, raise_errors=False)
        owner, live = {}, {}
        serial = [0]

        def submit():
            entries = driver.next_chunk()
            if entries is None:
                return False
            serial[0] += 1
            fut = client.submit(run_chunk, driver.kind, entries, driver.options, str(driver.outdir), driver.run_id,
                                True, key=f"facegeo-{driver.kind.name}-{driver.run_id}-{serial[0]}", pure=False)
            owner[fut.key] = entries
            live[fut.key] = fut
            ac.add(fut)
            return True

        cpu0 = client.run(_cpu_now)
        timing["t_start"], timing["c_start"] = time.perf_counter(), _tree_cpu()
        window = max(64, 8 * max(1, nthreads))  # tasks in flight: bounded, so memory and Ctrl-C stay small
        while len(owner) < window and submit():
            pass
        while owner:
            for fut, result in ac.next_batch(block=True):
                entries = owner.pop(fut.key)
                live.pop(fut.key, None)
                if fut.status == "finished":
                    driver.finished(entries, result)
                else:  # the task was lost (KilledWorker after Dask's own retries) or cancelled
                    exc = result[1] if isinstance(result, tuple) and len(result) == 3 else result
                    driver.finished(entries, error=exc)
                fut.release()
                timing["t_last"] = time.perf_counter()
            while len(owner) < window and submit():
                pass
        timing["c_last"] = _tree_cpu()
        cpu1 = client.run(_cpu_now)
        timing["workers_cpu"] = {w: cpu1[w] - cpu0[w] for w in cpu1 if w in cpu0}
        return nthreads
    except BaseException:  # Ctrl-C: the queued tasks do not start; the running ones end with the workers
        if live:
            client.cancel(list(live.values()))
        raise
    finally:
        if scheduler and plugin_name is not None:  # leave a cluster we did not start as we found it
            try:
                client.unregister_worker_plugin(plugin_name)
            except Exception:  # noqa: BLE001 - the scheduler may be gone; nothing to undo then
                pass
        client.close()
        if cluster is not None:
            cluster.close()


def run_batch(kind, items, outdir, *, options: dict | None = None, workers: int | None = None,
              scheduler: str | None = None, retries: int = 2, retry_failed: bool = False, chunk: int = 1,
              progress: bool = True, stream=None) -> BatchResult:
    """Run ``kind`` over ``items`` into ``outdir``; resumable, failures recorded.

    Parameters
    ----------
    kind : str or ItemKind
        ``"fit"``, ``"transfer"`` (see :data:`facegeo.batch.items.KINDS`) or an ItemKind.
    items : list of dict
        As from :func:`facegeo.batch.manifest.read_manifest`.
    outdir : str or Path
        Gets ``items/<key>/`` per item and ``results.csv`` / ``results.parquet`` (one row per
        item, written atomically, also when interrupted: unfinished items say ``pending``).
    options : dict, optional
        Overrides of the kind's default options (they enter the item keys).
    workers : int, optional
        0: serial, in this process. N: a ``LocalCluster`` of N single-threaded worker
        processes started and stopped here. Default: one per CPU core of this machine.
        Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://HOST:PORT``) whose workers run the items;
        they must be able to import facegeo and read the inputs and ``outdir`` at the same paths.
    retries : int
        How often an item is retried after an unexpected error or a dead worker.
    chunk : int
        Items per Dask task (run one after the other by one worker): larger chunks spread the
        per-task overhead of small items; an interrupted or lost chunk reruns only its unfinished items.
    retry_failed : bool
        Also rerun items recorded as failed by an earlier run (done ones are never rerun).
    progress : bool
        Progress bar on ``stream`` (default stderr).

    Returns
    -------
    BatchResult

    Raises
    ------
    InputError
        Unknown options, a negative ``workers`` / ``retries``, an unreachable scheduler.
    KeyboardInterrupt
        After the results table of what finished has been written and the cluster stopped.
    """
    from .manifest import item_key

    stream = sys.stderr if stream is None else stream
    kind = get_kind(kind)
    unknown = sorted(set(options or {}) - set(kind.options))
    if unknown:
        raise InputError(f"batch {kind.name}: unknown option(s) {', '.join(unknown)}; known: {', '.join(kind.options)}")
    options = {**kind.options, **(options or {})}
    if retries < 0 or chunk < 1 or (workers is not None and workers < 0):
        raise InputError(f"expected retries >= 0, chunk >= 1, workers >= 0; got {retries}, {chunk}, {workers}")
    if not items:
        raise InputError("no items to run")
    workers = _workers_default() if workers is None else int(workers)
    outdir = Path(outdir)
    (outdir / "items").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    digests = {}
    keys = [item_key(kind, it, options, digests=digests) for it in items]
    unique = list(dict.fromkeys(keys))
    first = {}
    for k, it in zip(keys, items):
        first.setdefault(k, it)
    rows_by_key, todo = {}, []
    for k in unique:
        marker = read_marker(_folder(outdir, k))
        if marker is not None and (marker["row"].get("status") == "done" or not retry_failed):
            rows_by_key[k] = marker["row"]
        else:
            todo.append((k, first[k]))
    run_id = uuid.uuid4().hex[:12]
    _say(stream, f"{kind.name}: {len(items)} items ({len(unique)} distinct), {len(rows_by_key)} finished earlier, "
                 f"{len(todo)} to run -> {outdir}")
    bar = _Progress(len(unique), len(rows_by_key), kind.name, progress, stream)
    computed = [0]

    def record(key, row):
        rows_by_key[key] = row
        computed[0] += 1
        bar.update(row)

    interrupted, used, timing = False, 0, {"startup": 0.0}
    try:
        driver = _Driver(kind, todo, options, outdir, run_id, retries, chunk, record)
        if todo and (workers == 0 and not scheduler):
            _run_serial(driver, timing)
        elif todo:
            used = _run_dask(driver, workers, scheduler, stream, timing)
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        bar.close()
        if interrupted:  # items a worker finished after the interrupt still have their marker
            for k, _ in todo:
                marker = None if k in rows_by_key else read_marker(_folder(outdir, k))
                if marker is not None:
                    rows_by_key[k] = marker["row"]
        rows = []
        for i, (k, it) in enumerate(zip(keys, items)):
            row = rows_by_key.get(k, {"key": k, "status": "pending", "error": ""})
            rows.append({"index": i, **{f: it.get(f) for f in kind.fields}, **row})
        csv_path, pq_path = write_results(outdir, rows)
        n_failed = sum(r["status"] == "failed" for r in rows)
        seconds = time.perf_counter() - t0
        _say(stream, f"{'interrupted: ' if interrupted else ''}{computed[0]} run, {len(unique) - len(todo)} skipped, "
                     f"{n_failed} failed, {seconds:.1f} s; results {csv_path}")
    return BatchResult(rows, computed[0], len(unique) - len(todo), n_failed, seconds, used, csv_path, pq_path,
                       interrupted, timing["startup"], timing.get("t_last", 0.0) - timing.get("t_start", 0.0),
                       timing.get("c_last", 0.0) - timing.get("c_start", 0.0), timing.get("workers_cpu", {}))


def _uniform(values):
    """A column pyarrow can type: mixed non-null types become strings."""
    kinds = {type(v) for v in values if v is not None and v == v}
    if len(kinds) <= 1 or kinds <= {int, float} or kinds <= {bool}:
        return values
    return [None if v is None or v != v else str(v) for v in values]


def write_results(outdir, rows) -> tuple[Path, Path]:
    """``results.csv`` and ``results.parquet`` in ``outdir`` (atomically): one row per item."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = list(_BASE_COLUMNS)
    for r in rows:
        columns += [c for c in r if c not in columns]
    df = pd.DataFrame({c: _uniform([r.get(c) for r in rows]) for c in columns})
    csv_path, pq_path = Path(outdir) / "results.csv", Path(outdir) / "results.parquet"
    with atomic_open(csv_path, "w") as fh:
        df.to_csv(fh, index=False)
    with atomic_open(pq_path, "wb") as fh:
        pq.write_table(pa.Table.from_pandas(df, preserve_index=False), fh)
    return csv_path, pq_path


def stable_columns(rows) -> list[dict]:
    """Result rows without the columns that differ between runs of the same items
    (:data:`VOLATILE_COLUMNS` and every ``seconds_*`` timing): what two runs must agree on."""
    return [{k: v for k, v in r.items() if k not in VOLATILE_COLUMNS and not k.startswith("seconds_")} for r in rows]

