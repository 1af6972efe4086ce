"""Atomic file output: the new content replaces the target only when it is complete.

Where the filesystem supports it (Linux ``O_TMPFILE``: ext4, xfs, btrfs, tmpfs), the content is
written to an unnamed file in the target's folder; on success it is linked in under a temporary
name (``.<name>.<random>.tmp``) and renamed over the target at once. A process killed even with
SIGKILL in the middle of a write leaves no file at all: the unnamed file vanishes with its last
descriptor. Elsewhere a named temporary ``.<name>.<random>.tmp`` is written and renamed; an
interrupted run (an exception, SIGINT, or SIGTERM through the ``facegeo`` command's handler)
removes it, and temporaries of the target that a killed run left (older than this process and
than :data:`STALE_SECONDS`) are swept when the same target is written again. New files get the
usual permissions (0666 less the umask).

Outputs that a library must write by name (a video through OpenCV, which picks the container
from the suffix) or that are folders (PNG frames) go through :func:`atomic_path` and
:func:`atomic_folder`: a staging folder ``.<name>.<random>.tmp`` beside the target, renamed or
moved into place on success and removed on failure (and swept like the files when left behind).
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import shutil
import tempfile
import time
from pathlib import Path

__all__ = ["atomic_open", "atomic_path", "atomic_folder", "write_report", "sweep_stale_temporaries",
           "STALE_SECONDS"]

STALE_SECONDS = 60.0
"""A temporary ``.<name>.*.tmp`` untouched this long (s), and older than this process, is a leftover."""

_STARTED = time.time()   # about when this process started (this module loads with facegeo)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def sweep_stale_temporaries(path) -> list[Path]:
    """Remove the leftover temporaries ``.<name>.*.tmp`` of the target ``path``; returns those removed.

    A temporary (a file, or a staging folder of :func:`atomic_path` / :func:`atomic_folder`)
    counts as a leftover when it was last modified before this process started and more than
    :data:`STALE_SECONDS` ago, so a concurrent writer's live temporary is kept.
    """
    path = Path(path)
    cutoff = min(_STARTED, time.time() - STALE_SECONDS)
    removed = []
    try:
        candidates = list(path.parent.glob(f".{glob_escape(path.name)}.*.tmp"))
    except OSError:
        return removed
    for tmp in candidates:
        try:
            if tmp.is_symlink() or tmp.stat().st_mtime >= cutoff:
                continue
            if tmp.is_file():
                tmp.unlink()
                removed.append(tmp)
            elif tmp.is_dir():
                shutil.rmtree(tmp)
                removed.append(tmp)
        except OSError:
            pass
    return removed


def glob_escape(name: str) -> str:
    """``name`` with the glob characters ``*?[`` taken literally."""
    import glob

    return glob.escape(name)


def _open_unnamed(folder: Path) -> int | None:
    """Descriptor of an unnamed file in ``folder`` (``O_TMPFILE``), or None where unsupported."""
    flag = getattr(os, "O_TMPFILE", None)
    if flag is None or not os.path.isdir("/proc/self/fd"):   # the link goes through /proc
        return None
    try:
        return os.open(folder, flag | os.O_WRONLY | getattr(os, "O_CLOEXEC", 0), 0o666)
    except OSError as exc:
        if exc.errno in (errno.EOPNOTSUPP, errno.EISDIR, errno.EINVAL, errno.ENOENT, errno.ENOTSUP):
            return None
        raise


def _link_unnamed(fd: int, path: Path) -> None:
    """Give the unnamed file ``fd`` the name ``path`` (replacing it) via a temporary link and a rename."""
    # linkat(AT_SYMLINK_FOLLOW) on /proc/self/fd/N; os.link calls it only when a dir_fd is given
    folder = os.open(path.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        for _ in range(16):
            name = f".{path.name}.{secrets.token_hex(4)}.tmp"
            try:
                os.link(f"/proc/self/fd/{fd}", name, dst_dir_fd=folder, follow_symlinks=True)
            except FileExistsError:
                continue
            try:
                os.replace(path.parent / name, path)
            except BaseException:
                (path.parent / name).unlink(missing_ok=True)
                raise
            return
    finally:
        os.close(folder)
    raise FileExistsError(errno.EEXIST, "no free temporary name", str(path))


@contextlib.contextmanager
def atomic_open(path, mode: str = "wb", encoding: str | None = None):
    """Context manager yielding a file object whose content replaces ``path`` on success.

    Parameters
    ----------
    path : str or Path; its folder is created if missing
    mode : "wb" or "w"
    encoding : text encoding for mode "w" (default utf-8)
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"mode must be 'wb' or 'w', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale_temporaries(path)
    text = {"encoding": encoding or "utf-8"} if mode == "w" else {}
    fd = _open_unnamed(path.parent)
    if fd is not None:
        try:
            fh = os.fdopen(fd, mode, **text)
        except BaseException:
            os.close(fd)
            raise
        with fh:
            yield fh
            fh.flush()
            _link_unnamed(fh.fileno(), path)
        return
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_umask())
        with os.fdopen(fd, mode, **text) as fh:
            yield fh
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _staging_folder(path: Path) -> Path:
    """A new empty folder ``.<name>.<random>.tmp`` beside ``path`` (its parent created if missing)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale_temporaries(path)
    staging = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    os.chmod(staging, 0o777 & ~_umask())
    return staging


@contextlib.contextmanager
def atomic_path(path):
    """Context manager yielding a temporary file path with ``path``'s name; on success it replaces ``path``.

    For writers that take a file name rather than a file object (OpenCV's ``VideoWriter``
    chooses the container from the suffix): the yielded path lies in a staging folder
    ``.<name>.<random>.tmp`` beside ``path`` and has the same name. The caller must have closed
    the file when the block ends; nothing is left behind on an exception (or SIGINT / SIGTERM
    through the ``facegeo`` command's handler).

    Raises
    ------
    FileNotFoundError
        The block ended without writing the file.
    """
    path = Path(path)
    staging = _staging_folder(path)
    try:
        staged = staging / path.name
        yield staged
        if not staged.is_file():
            raise FileNotFoundError(errno.ENOENT, "nothing was written", str(path))
        os.replace(staged, path)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


@contextlib.contextmanager
def atomic_folder(path):
    """Context manager yielding an empty temporary folder; on success it takes the place of ``path``.

    The folder ``.<name>.<random>.tmp`` beside ``path`` is filled by the caller; when the block
    ends it is renamed to ``path``. An existing folder ``path`` is replaced as a whole (moved
    aside, then deleted): callers check first that it holds nothing else worth keeping. On an
    exception the temporary folder is removed and ``path`` is left as it was.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "exists and is not a folder", str(path))
    staging = _staging_folder(path)
    try:
        yield staging
        old = None
        if path.is_dir():
            old = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
            os.replace(path, old / "previous")
        try:
            os.replace(staging, path)
        except BaseException:
            if old is not None:
                os.replace(old / "previous", path)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def write_report(path, text: str, *, echo: bool = True) -> Path:
    """Write a text report to ``path`` atomically (folder created); ``echo`` prints it too. Returns the path."""
    if echo:
        print(text)
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)
