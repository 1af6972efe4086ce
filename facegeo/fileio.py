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
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import tempfile
import time
from pathlib import Path

__all__ = ["atomic_open", "write_report", "sweep_stale_temporaries", "STALE_SECONDS"]

STALE_SECONDS = 60.0
"""A temporary ``.<name>.*.tmp`` untouched this long (s), and older than this process, is a leftover."""

_STARTED = time.time()   # about when this process started (this module loads with facegeo)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def sweep_stale_temporaries(path) -> list[Path]:
    """Remove the leftover temporaries ``.<name>.*.tmp`` of the target ``path``; returns those removed.

    A temporary counts as a leftover when it was last modified before this process started and
    more than :data:`STALE_SECONDS` ago, so a concurrent writer's live temporary is kept.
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
            if tmp.is_file() and not tmp.is_symlink() and tmp.stat().st_mtime < cutoff:
                tmp.unlink()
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


def write_report(path, text: str, *, echo: bool = True) -> Path:
    """Write a text report to ``path`` atomically (folder created); ``echo`` prints it too. Returns the path."""
    if echo:
        print(text)
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)
