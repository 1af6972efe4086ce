"""Batch processing of many items (fits, transfers) on one machine or a Dask cluster.

One item is one line of a manifest (CSV or JSONL) or one file of a folder glob; its outputs go
to ``OUTDIR/items/<key>/``, ``key`` being a content hash of its input files' bytes and the
options, and its result row to ``OUTDIR/results.csv`` / ``results.parquet``. An item counts as
finished only once its marker (``done.json``, written last and atomically) is there, so a run
that is interrupted resumes where it stopped and never recomputes a finished item.

Modules: :mod:`.manifest` (reading manifests, item keys), :mod:`.items` (the kinds: the
per-item functions and their per-process context), :mod:`.engine` (serial mode, Dask
``LocalCluster`` or an existing scheduler; retries, resume, progress, results table) and
:mod:`.command` (``facegeo batch``). Dask, pandas and pyarrow are imported only when a batch
runs (nothing heavy on import).
"""

from .engine import run_batch, stable_columns
from .items import KINDS, ItemKind
from .manifest import item_key, read_manifest

__all__ = ["KINDS", "ItemKind", "read_manifest", "item_key", "run_batch", "stable_columns"]
