"""Batch manifests (CSV, JSONL or a folder glob) and the content-hash keys of their items."""

from __future__ import annotations

import csv
import glob
import hashlib
import json
from pathlib import Path

from ..errors import InputError
from .items import ItemKind, get_kind

__all__ = ["read_manifest", "item_key", "file_digest", "LANDMARK_SUFFIXES"]

#: A glob item's landmarks are the file beside the image with the same stem and one of these.
LANDMARK_SUFFIXES = (".pts", ".ljson")
_GLOB_CHARS = set("*?[")


def _rows_csv(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        if not reader.fieldnames:
            raise InputError(f"{path}: empty manifest (a CSV needs a header line naming its columns)")
        rows = []
        for row in reader:
            if None in row:
                raise InputError(f"{path}, line {reader.line_num}: more values than header columns")
            rows.append({k.strip(): (v.strip() if isinstance(v, str) else v) for k, v in row.items()})
    return rows


def _rows_jsonl(path: Path) -> list[dict]:
    rows = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError as exc:
            raise InputError(f"{path}, line {n}: not JSON ({exc})") from None
        if not isinstance(row, dict):
            raise InputError(f"{path}, line {n}: expected a JSON object, got {type(row).__name__}")
        rows.append({str(k): (None if v is None else str(v)) for k, v in row.items()})
    return rows


def _rows_glob(pattern: str, kind: ItemKind) -> list[dict]:
    if kind.glob_field is None:
        raise InputError(f"batch {kind.name} takes a manifest (CSV or JSONL with columns "
                         f"{', '.join(kind.fields)}), not a folder glob")
    p = Path(pattern)
    if p.is_dir():
        pattern = str(p / "*")
    files = sorted(f for f in glob.glob(pattern)
                   if Path(f).is_file() and Path(f).suffix.lower() not in LANDMARK_SUFFIXES)
    rows = []
    for f in files:
        row = {kind.glob_field: f}
        side = [Path(f).with_suffix(s) for s in LANDMARK_SUFFIXES]
        side = [s for s in side if s.is_file()]
        if side and "landmarks" in kind.fields:
            row["landmarks"] = str(side[0])
        rows.append(row)
    return rows


def read_manifest(source, kind) -> list[dict]:
    """The items of a manifest, in order.

    Parameters
    ----------
    source : str or Path
        A ``.csv`` file (a header line naming the columns, then one item per line), a
        ``.jsonl`` file (one JSON object per line), or a folder / glob pattern (one item per
        matching file, for kinds with a ``glob_field``: ``fit`` takes ``photos/*.png``, with
        ``NAME.pts`` / ``NAME.ljson`` beside an image as its landmarks).
    kind : str or ItemKind

    Returns
    -------
    list of dict
        One per item: field -> value (empty cells dropped); file fields as absolute paths
        (relative ones taken from the manifest's folder).

    Raises
    ------
    InputError
        A missing manifest, an unknown column, a row without a required column, no items.
    """
    kind = get_kind(kind)
    text = str(source)
    path = Path(source)
    if path.is_file() and path.suffix.lower() == ".csv":
        rows, base = _rows_csv(path), path.parent
    elif path.is_file() and path.suffix.lower() in (".jsonl", ".ndjson"):
        rows, base = _rows_jsonl(path), path.parent
    elif path.is_dir() or _GLOB_CHARS & set(text):
        rows, base = _rows_glob(text, kind), Path.cwd()
    elif path.is_file():
        raise InputError(f"{path}: a manifest must be .csv or .jsonl (or give a folder / glob pattern)")
    else:
        raise InputError(f"{path}: manifest not found")
    items = []
    for n, row in enumerate(rows, 1):
        row = {k: v for k, v in row.items() if v not in (None, "")}
        unknown = sorted(set(row) - set(kind.fields))
        if unknown:
            raise InputError(f"{source}, item {n}: unknown column(s) {', '.join(unknown)}; "
                             f"batch {kind.name} takes {', '.join(kind.fields)}")
        missing = [f for f in kind.required if f not in row]
        if missing:
            raise InputError(f"{source}, item {n}: no {', '.join(missing)}")
        for f in kind.files:
            if f in row:
                p = Path(row[f]).expanduser()
                row[f] = str(p if p.is_absolute() else (base / p).resolve())
        items.append(row)
    if not items:
        raise InputError(f"{source}: no items")
    return items


def file_digest(path) -> str:
    """SHA-256 of a file's bytes (hex), or ``"missing"`` when it cannot be read."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    except OSError:
        return "missing"
    return h.hexdigest()


def item_key(kind, item: dict, options: dict, *, digests: dict | None = None) -> str:
    """The item's key: a hash of the kind (name, version), the options, the file fields' bytes
    and the other fields' values. Moving or renaming an input keeps the key; editing one changes it.

    Parameters
    ----------
    kind : str or ItemKind
    item : dict, as from :func:`read_manifest`
    options : dict, the batch's options (defaults of the kind filled in)
    digests : dict, optional
        path -> :func:`file_digest`, a cache shared over the items (one read per file).

    Returns
    -------
    str, 24 hex digits (a missing input file hashes by its path, so the item fails once, keyed)
    """
    kind = get_kind(kind)
    digests = {} if digests is None else digests
    content = {}
    for f, v in sorted(item.items()):
        if f in kind.files:
            if v not in digests:
                digests[v] = file_digest(v)
            content[f] = digests[v] if digests[v] != "missing" else f"missing:{v}"
        else:
            content[f] = v
    blob = json.dumps({"kind": kind.name, "version": kind.version, "options": options, "inputs": content},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]
