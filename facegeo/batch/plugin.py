"""The Dask worker plugin of the batch engine (imported only when a batch runs on Dask)."""

from __future__ import annotations

import asyncio

from distributed.diagnostics.plugin import WorkerPlugin

from .engine import _prepare

__all__ = ["WarmWorkers"]


class WarmWorkers(WorkerPlugin):
    """Every worker, those that join later included, runs the engine's ``_prepare`` for the batch's
    kind and options when it gets this plugin, before it runs an item: allocator, the kind's context
    (corpus models), its warm-up (imports, the GL context on the render thread:
    :func:`facegeo.batch.items.warm_for`).

    ``setup`` hands the work to a thread, so the worker's event loop keeps answering the scheduler;
    registering the plugin returns once every current worker is ready, so the engine counts the
    warm-up in the start-up, apart from the items' time.

    Parameters
    ----------
    kind : ItemKind; options : dict, the batch's options
    single_thread : bool
        One core per worker process (a LocalCluster facegeo started): OpenCV gets no thread pool.
    """

    def __init__(self, kind, options: dict, single_thread: bool):
        self.kind, self.options, self.single_thread = kind, options, single_thread

    async def setup(self, worker) -> None:
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, _prepare, self.kind, self.options, self.single_thread, True)
