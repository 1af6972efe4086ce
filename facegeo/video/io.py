"""Video files in and out: probing, sequential frame decoding, and atomic writers (MP4, AVI, GIF, PNG frames).

Reading goes through OpenCV's FFmpeg backend and always decodes sequentially from the first
frame (seeking in WebM is not frame-exact), so reading frames ``[a, b)`` costs the decoding of
``b`` frames; frames before ``a`` are grabbed without colour conversion. Frames come out as
``(H, W, 3)`` uint8 RGB. The frame size the container reports is checked against the pixel cap
(:func:`facegeo.imageio.max_pixels_limit`) before anything is decoded.

Frame counts: the count a container reports is not reliable (``cap12_edit.webm`` reports 1337
frames and decodes 1316), so the decoded count is what counts. A stream that ends before the
``stop`` asked for is an error (a truncated file is detected, not padded); with ``stop=None``
the iteration ends quietly and :class:`FrameReader` tells how many frames were decoded and
whether that is fewer than reported (:attr:`FrameReader.short`).

Not supported (an :class:`~facegeo.errors.InputError`): a video whose frame size changes
mid-stream. A container that gives a frame rate of 0 or NaN is read at 25 fps with a warning.

Writing: :class:`VideoWriter` / :func:`write_video` choose the output by the path's suffix:
``.mp4`` (MPEG-4 part 2, fourcc ``mp4v``), ``.avi`` (Motion JPEG), ``.gif`` (Pillow; frame
duration from the fps, looping forever), and a path without suffix or an existing folder for a
folder of ``frame_000000.png``, ``frame_000001.png``, ... Output is atomic: it is written in a
staging folder beside the target and moved into place after the last frame
(:func:`facegeo.fileio.atomic_path`, :func:`facegeo.fileio.atomic_folder`), so an exception or
an interrupt leaves no half-written video.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import re
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, ShapeError
from ..imageio import check_pixels, max_pixels_limit

__all__ = ["parse_frame_span", "VideoInfo", "probe_video", "iter_frames", "FrameReader", "read_frames", "read_video_frames",
           "VideoWriter", "write_video", "content_hash", "output_kind", "DEFAULT_FPS", "DEFAULT_MAX_VIDEO_BYTES",
           "MAX_VIDEO_BYTES_ENV", "FRAME_PATTERN", "WRITE_SUFFIXES"]

DEFAULT_FPS = 25.0
"""Frame rate (frames/s) assumed when a container gives 0 or NaN."""

DEFAULT_MAX_VIDEO_BYTES = 4 << 30
"""Largest decoded clip (bytes of ``(F, H, W, 3)`` uint8) :func:`read_frames` holds in memory: 4 GiB."""

MAX_VIDEO_BYTES_ENV = "FACEGEO_MAX_VIDEO_BYTES"

FRAME_PATTERN = "frame_{:06d}.png"
"""File names of a PNG-frame folder output (0-based frame index)."""

WRITE_SUFFIXES = (".mp4", ".avi", ".gif")
"""File suffixes :class:`VideoWriter` writes; no suffix (or an existing folder) means PNG frames."""

_MAX_FPS = 1000.0
_FRAME_NAME = re.compile(r"frame_\d{6}\.png")


@dataclass(frozen=True)
class VideoInfo:
    """What a video container says about a clip (:func:`probe_video`).

    Attributes
    ----------
    path : Path
    fps : float
        Frames per second (25 when the container gives 0 or NaN).
    width, height : int
        Frame size, px.
    reported_frames : int or None
        The frame count the container reports (None when it gives none); may differ from the
        number of frames that decode.
    """

    path: Path
    fps: float
    width: int
    height: int
    reported_frames: int | None

    @property
    def size(self) -> tuple[int, int]:
        """``(height, width)`` px."""
        return self.height, self.width


def _cv2_message(exc) -> str:
    return str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__


@contextlib.contextmanager
def _quiet_opencv():
    """OpenCV's own warnings (``can't be used to capture by name``) off while a file is opened."""
    import cv2

    try:
        previous = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    except AttributeError:
        previous = None
    try:
        yield
    finally:
        if previous is not None:
            cv2.utils.logging.setLogLevel(previous)


def _open(path, max_pixels):
    """``(cv2.VideoCapture, VideoInfo)`` of ``path``, checked; the caller releases the capture."""
    import cv2

    path = Path(path)
    cap_pixels = max_pixels_limit(max_pixels)
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a video file")
    if not path.is_file():
        raise InputError(f"{path}: video file not found")
    try:
        size = path.stat().st_size
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise InputError(f"{path}: cannot read video file ({exc.strerror or exc})") from None
    if size == 0:
        raise InputError(f"{path}: empty video file (0 bytes)")
    try:
        with _quiet_opencv():
            cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    except cv2.error as exc:
        raise InputError(f"{path}: cannot open video file ({_cv2_message(exc)})") from None
    try:
        if not cap.isOpened():
            raise InputError(f"{path}: cannot open video file (not a video, or an unsupported, corrupt or truncated one)")
        width, height = cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT)
        if not (np.isfinite(width) and np.isfinite(height)) or width < 1 or height < 1:
            raise InputError(f"{path}: the video reports a frame size of {width:g} x {height:g}: no picture to decode")
        width, height = int(width), int(height)
        check_pixels(width, height, cap_pixels, path)
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        if math.isnan(fps) or fps == 0:
            warnings.warn(f"{path}: the container gives no frame rate ({fps:g}); assuming {DEFAULT_FPS:g} fps",
                          stacklevel=3)
            fps = DEFAULT_FPS
        elif not math.isfinite(fps) or fps < 0 or fps > _MAX_FPS:
            raise InputError(f"{path}: the container gives an invalid frame rate of {fps:g} frames/s")
        count = cap.get(cv2.CAP_PROP_FRAME_COUNT)
        reported = int(count) if np.isfinite(count) and count >= 1 else None
    except BaseException:
        cap.release()
        raise
    return cap, VideoInfo(path=path, fps=fps, width=width, height=height, reported_frames=reported)


def probe_video(path, *, max_pixels: int | None = None) -> VideoInfo:
    """Frame rate, size and reported frame count of the video at ``path``, without decoding a frame.

    Parameters
    ----------
    path : str or Path
    max_pixels : int, optional
        Refuse a frame size over this many pixels (default ``$FACEGEO_MAX_PIXELS`` or 100 MP).

    Returns
    -------
    VideoInfo

    Raises
    ------
    InputError
        A missing, unreadable or empty file, one that is not a video, a frame size of zero or
        over the cap, or a negative / infinite frame rate (the message names the file). A rate of
        0 or NaN is replaced by 25 fps with a warning.
    """
    cap, info = _open(path, max_pixels)
    cap.release()
    return info


def _check_range(path, start, stop) -> tuple[int, int | None]:
    def index(name, v):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise InputError(f"{path}: {name} must be an integer frame index, got {v!r}")
        if v < 0:
            raise InputError(f"{path}: {name} must be a non-negative frame index, got {v}")
        return int(v)

    start = index("start", start)
    stop = None if stop is None else index("stop", stop)
    if stop is not None and stop <= start:
        raise InputError(f"{path}: empty frame range [{start}, {stop}): stop must be larger than start")
    return start, stop


class FrameReader:
    """Iterator over ``(index, frame)`` of a clip, decoded sequentially (:func:`iter_frames` returns one).

    Attributes
    ----------
    info : VideoInfo
    start, stop : int, int or None
        The range ``[start, stop)`` asked for.
    decoded : int
        Frames read from the stream so far (those before ``start`` included).
    ended : bool
        True once the stream has run out of frames (not merely reached ``stop``).

    Use it as a context manager (or call :meth:`close`) to release the decoder early; it is
    released when the iteration ends, too.
    """

    def __init__(self, path, start: int = 0, stop: int | None = None, *, max_pixels: int | None = None):
        self.start, self.stop = _check_range(path, start, stop)
        self._cap_pixels = max_pixels_limit(max_pixels)
        self._cap, self.info = _open(path, max_pixels)
        self.decoded = 0
        self.ended = False
        self._size = None

    @property
    def short(self) -> bool:
        """True when the stream ended with fewer frames than the container reports (a truncated file,
        or a container that miscounts)."""
        r = self.info.reported_frames
        return self.ended and r is not None and self.decoded < r

    def close(self) -> None:
        """Release the decoder (further iteration ends)."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> FrameReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        if getattr(self, "_cap", None) is not None:
            self.close()

    def __iter__(self) -> FrameReader:
        return self

    def _end(self):
        self.ended = True
        self.close()
        path, n, r = self.info.path, self.decoded, self.info.reported_frames
        why = "" if r is None or n >= r else f" (the container reports {r}: a truncated file?)"
        if n <= self.start:
            raise InputError(f"{path}: start frame {self.start} is past the end: the video has only {n} frames{why}")
        if self.stop is not None:
            raise InputError(f"{path}: has only {n} frames, frames up to {self.stop - 1} asked for{why}")
        raise StopIteration

    def __next__(self) -> tuple[int, np.ndarray]:
        import cv2

        if self._cap is None or (self.stop is not None and self.decoded >= self.stop):
            self.close()
            raise StopIteration
        path, i = self.info.path, self.decoded
        try:
            while self.decoded < self.start:
                if not self._cap.grab():
                    self._end()
                self.decoded += 1
            i = self.decoded
            ok, frame = self._cap.read()
        except cv2.error as exc:
            self.close()
            raise InputError(f"{path}: cannot decode frame {i} ({_cv2_message(exc)})") from None
        if not ok or frame is None:
            self._end()
        self.decoded += 1
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            self.close()
            raise InputError(f"{path}: frame {i} decoded to an unexpected {frame.shape} {frame.dtype} array")
        h, w = frame.shape[:2]
        if self._size is None:
            check_pixels(w, h, self._cap_pixels, path)
            self._size = (i, w, h)
        elif (w, h) != self._size[1:]:
            self.close()
            k, w0, h0 = self._size
            first = "the video started at" if k == 0 else f"frame {k} was"
            raise InputError(f"{path}: frame {i} is {w}x{h}, {first} {w0}x{h0}: variable frame size is not supported")
        return i, np.ascontiguousarray(frame[:, :, ::-1])


def iter_frames(path, start: int = 0, stop: int | None = None, *,
                max_pixels: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """The frames ``[start, stop)`` of a video as ``(index, (H, W, 3) uint8 RGB)``, decoded in order.

    Parameters
    ----------
    path : str or Path
    start : int
        First frame (0-based); frames before it are decoded and dropped.
    stop : int, optional
        One past the last frame; None: to the end of the stream.
    max_pixels : int, optional
        Pixel cap of the frame size (as :func:`probe_video`).

    Returns
    -------
    FrameReader
        An iterator; after it ends, ``decoded`` is the number of frames decoded and ``short`` says
        whether that is fewer than the container reports.

    Raises
    ------
    InputError
        At the call: as :func:`probe_video`, or a negative / empty range. While iterating: a
        ``start`` past the end (the message gives the number of frames), a stream that ends
        before ``stop`` (a truncated file), a frame whose size differs from the first
        ("variable frame size is not supported"), or a decoding error.
    """
    return FrameReader(path, start, stop, max_pixels=max_pixels)


def max_video_bytes() -> int:
    """The in-memory clip cap: ``$FACEGEO_MAX_VIDEO_BYTES`` or :data:`DEFAULT_MAX_VIDEO_BYTES`."""
    env = os.environ.get(MAX_VIDEO_BYTES_ENV, "").strip()
    if not env:
        return DEFAULT_MAX_VIDEO_BYTES
    try:
        value = int(env)
    except ValueError:
        value = 0
    if value <= 0:
        raise InputError(f"${MAX_VIDEO_BYTES_ENV}: expected a positive integer number of bytes, got {env!r}")
    return value


def read_frames(path, start: int = 0, stop: int | None = None, *, max_pixels: int | None = None,
                max_bytes: int | None = None) -> np.ndarray:
    """The frames ``[start, stop)`` of a video as one ``(F, H, W, 3)`` uint8 RGB array.

    Parameters
    ----------
    path, start, stop, max_pixels
        As :func:`iter_frames`.
    max_bytes : int, optional
        Refuse a clip larger than this in memory (default ``$FACEGEO_MAX_VIDEO_BYTES`` or 4 GiB);
        checked before decoding from the range (or the reported count) and again while decoding.

    Raises
    ------
    InputError
        As :func:`iter_frames`, or a clip over the memory cap (use :func:`iter_frames` then).
    """
    cap = max_video_bytes() if max_bytes is None else int(max_bytes)
    with iter_frames(path, start, stop, max_pixels=max_pixels) as reader:
        info = reader.info
        frame_bytes = info.width * info.height * 3
        expected = (stop - reader.start) if stop is not None else (
            None if info.reported_frames is None else max(info.reported_frames - reader.start, 1))

        def refuse(n):
            raise InputError(f"{info.path}: {n} frames of {info.width}x{info.height} take {n * frame_bytes / 2**30:.2f} "
                             f"GiB, over the cap of {cap / 2**30:.2f} GiB (read a shorter range, iterate with "
                             f"iter_frames, or raise ${MAX_VIDEO_BYTES_ENV})")

        if expected is not None and expected * frame_bytes > cap:
            refuse(expected)
        frames = []
        for _, frame in reader:
            if (len(frames) + 1) * frame.nbytes > cap:
                refuse(len(frames) + 1)
            frames.append(frame)
    return np.stack(frames)


def read_video_frames(path, indices, *, max_pixels: int | None = None) -> list[np.ndarray]:
    """Frames ``indices`` (0-based, any order, repeats allowed) of a video as ``(H, W, 3)`` uint8 RGB arrays.

    Decodes sequentially up to the largest index (:func:`iter_frames`), keeping only the frames
    asked for.

    Raises
    ------
    InputError
        As :func:`iter_frames`; indices that are not non-negative integers; a video with fewer
        frames than the largest index needs.
    """
    path = Path(path)
    try:
        indices = [_frame_index(i) for i in indices]
    except TypeError:
        raise InputError(f"{path}: frame indices must be a sequence of integers, got {indices!r}") from None
    wanted = set(indices)
    if not wanted or min(wanted) < 0:
        raise InputError(f"{path}: frame indices must be non-negative, got {indices}")
    frames = {}
    with iter_frames(path, min(wanted), max(wanted) + 1, max_pixels=max_pixels) as reader:
        for i, frame in reader:
            if i in wanted:
                frames[i] = frame
    return [frames[k] for k in indices]


def _frame_index(i) -> int:
    if isinstance(i, (bool, np.bool_)) or not isinstance(i, (int, np.integer)):
        if isinstance(i, (float, np.floating)) and float(i).is_integer():
            return int(i)
        raise TypeError
    return int(i)


def content_hash(path) -> str:
    """SHA-256 of the bytes of the file at ``path`` (hex, 64 characters), read in 1 MiB pieces.

    Raises
    ------
    InputError
        A missing or unreadable file.
    """
    path = Path(path)
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    except OSError as exc:
        raise InputError(f"{path}: cannot read file ({exc.strerror or exc})") from None
    return digest.hexdigest()


def output_kind(path) -> str:
    """``"mp4"``, ``"avi"``, ``"gif"`` or ``"frames"`` (a PNG folder) for an output path; InputError otherwise."""
    path = Path(path)
    if path.is_dir() or path.suffix == "":
        return "frames"
    suffix = path.suffix.lower()
    if suffix not in WRITE_SUFFIXES:
        raise InputError(f"{path}: cannot write {suffix} video; use one of {', '.join(WRITE_SUFFIXES)} or a folder "
                         "(a path without suffix) of PNG frames")
    return suffix[1:]


def _check_frame_folder(path: Path) -> None:
    """An existing folder output may hold only frames of an earlier run (it is replaced as a whole)."""
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: exists and is not a folder")
    if path.is_dir():
        others = sorted(p.name for p in path.iterdir() if not (_FRAME_NAME.fullmatch(p.name) and p.is_file()))
        if others:
            shown = ", ".join(others[:3]) + (", ..." if len(others) > 3 else "")
            raise InputError(f"{path}: the folder holds other files than frame_NNNNNN.png ({shown}); refusing to "
                             "replace it (name an empty or new folder)")


class VideoWriter:
    """Context manager writing RGB frames to a video file or a folder of PNG frames, atomically.

    Parameters
    ----------
    path : str or Path
        Output; its suffix picks the format (:data:`WRITE_SUFFIXES`; none, or an existing folder:
        PNG frames ``frame_000000.png``, ...). An existing folder may hold only such frames; it
        is replaced as a whole.
    fps : float
        Frames per second (finite, > 0). A GIF stores each frame's duration in hundredths of a
        second, so its rate is rounded to that.
    size : (height, width), optional
        Frame size, px; default the first frame's.

    Notes
    -----
    Frames are ``(H, W, 3)`` uint8 RGB, all one size. The output appears at ``path`` when the
    block ends without an exception (or :meth:`close` is called); before that it lives in a
    staging folder beside ``path``, removed on any error. A GIF keeps its frames in memory until
    then (about ``H * W`` bytes each, palette-quantized), and Pillow merges identical consecutive
    frames into one of summed duration.

    Examples
    --------
    >>> import numpy as np, tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "clip.avi"
    >>> with VideoWriter(out, 10) as w:
    ...     for k in range(3):
    ...         w.write(np.full((48, 64, 3), 40 * k, np.uint8))
    >>> w.count, out.is_file()
    (3, True)
    """

    def __init__(self, path, fps: float, *, size=None):
        from ..validate import check_size

        self.path = Path(path)
        self.kind = output_kind(self.path)
        try:
            fps = float(fps)
        except (TypeError, ValueError):
            raise InputError(f"{self.path}: fps must be a number, got {fps!r}") from None
        if not math.isfinite(fps) or fps <= 0 or fps > _MAX_FPS:
            raise InputError(f"{self.path}: fps must be a finite frame rate in (0, {_MAX_FPS:g}], got {fps:g}")
        self.fps = fps
        self.size = None if size is None else check_size("size", size)
        if self.kind == "frames":
            _check_frame_folder(self.path)
        self.count = 0
        self._stack = contextlib.ExitStack()
        self._target = None      # staged file path or folder
        self._writer = None      # cv2.VideoWriter
        self._gif = []
        self._done = False

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _begin(self, h: int, w: int) -> None:
        import cv2

        if self.kind == "frames":
            from ..fileio import atomic_folder

            self._target = self._stack.enter_context(atomic_folder(self.path))
            return
        from ..fileio import atomic_path

        self._target = self._stack.enter_context(atomic_path(self.path))
        if self.kind == "gif":
            return
        fourcc = cv2.VideoWriter_fourcc(*("mp4v" if self.kind == "mp4" else "MJPG"))
        with _quiet_opencv():
            self._writer = cv2.VideoWriter(str(self._target), cv2.CAP_FFMPEG, fourcc, self.fps, (w, h))
        if not self._writer.isOpened():
            raise InputError(f"{self.path}: OpenCV cannot open a {self.kind} writer for {w}x{h} frames")

    def write(self, frame) -> None:
        """Append one ``(H, W, 3)`` uint8 RGB frame.

        Raises
        ------
        InputError
            A frame of another size than the first (or ``size``), or a writer already closed.
        ShapeError
            Not an ``(H, W, 3)`` uint8 array.
        """
        if self._done:
            raise InputError(f"{self.path}: the video writer is closed")
        arr = np.asarray(frame)
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3 or min(arr.shape[:2]) == 0:
            self.abort()
            raise ShapeError(f"frame {self.count}: expected an (H, W, 3) uint8 RGB array, got {arr.shape} {arr.dtype}")
        h, w = arr.shape[:2]
        try:
            if self.size is None:
                self.size = (h, w)
            if (h, w) != self.size:
                raise InputError(f"{self.path}: frame {self.count} is {w}x{h}, the video is "
                                 f"{self.size[1]}x{self.size[0]}: all frames must have one size")
            if self._target is None:
                self._begin(h, w)
            self._put(arr)
        except BaseException:
            self.abort()
            raise
        self.count += 1

    def _put(self, rgb: np.ndarray) -> None:
        import cv2

        if self.kind == "gif":
            from PIL import Image

            self._gif.append(Image.fromarray(np.ascontiguousarray(rgb)).quantize(256))
        elif self.kind == "frames":
            name = self._target / FRAME_PATTERN.format(self.count)
            ok, data = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
            if not ok:
                raise InputError(f"{self.path}: cannot encode frame {self.count} as PNG")
            name.write_bytes(data.tobytes())
        else:
            self._writer.write(np.ascontiguousarray(rgb[:, :, ::-1]))

    def close(self) -> Path:
        """Finish the output and move it into place; returns its path.

        Raises
        ------
        InputError
            No frame was written (nothing is left at ``path``).
        """
        if self._done:
            return self.path
        if self.count == 0:
            self.abort()
            raise InputError(f"{self.path}: no frames to write")
        try:
            if self._writer is not None:
                self._writer.release()
                self._writer = None
            if self.kind == "gif":
                duration = max(int(round(1000.0 / self.fps)), 10)
                first, *rest = self._gif
                first.save(self._target, format="GIF", save_all=True, append_images=rest, duration=duration,
                           loop=0, optimize=False)
                self._gif = []
        except BaseException:
            self.abort()
            raise
        self._done = True
        self._stack.close()   # the staged output replaces the target
        return self.path

    def abort(self) -> None:
        """Drop everything written so far (nothing appears at ``path``); the writer is closed."""
        if self._done:
            return
        self._done = True
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        self._gif = []
        self._stack.__exit__(InputError, InputError("aborted"), None)


def write_video(path, frames: Iterable, fps: float, *, progress: bool = False) -> Path:
    """Write ``frames`` (``(F, H, W, 3)`` uint8 RGB, or an iterable of ``(H, W, 3)``) to ``path`` (:class:`VideoWriter`).

    Parameters
    ----------
    path : str or Path
        ``.mp4``, ``.avi``, ``.gif``, or a folder for PNG frames.
    frames : array or iterable of arrays
    fps : float
    progress : bool
        A progress bar on stderr (:func:`facegeo.progress.progress`).

    Returns
    -------
    Path
        ``path``.
    """
    from ..progress import progress as bar

    total = len(frames) if hasattr(frames, "__len__") else None
    with VideoWriter(path, fps) as writer, bar(total, "write", enabled=progress) as shown:
        for frame in frames:
            writer.write(frame)
            shown.update(1)
    return writer.path


def parse_frame_span(text, what: str = "range", *, open_ends: bool = False) -> tuple[int, int | None]:
    """``"A:B"`` -> ``(A, B)``: frame indices, ``B`` exclusive (the one parser of every ``A:B`` option).

    Parameters
    ----------
    text : str
    what : str
        The option's name for the message (``"--range"``, ``"cut"``).
    open_ends : bool
        ``A`` or ``B`` may be left out (``":20"`` -> ``(0, 20)``, ``"50:"`` -> ``(50, None)``).

    Raises
    ------
    InputError
        Not two integers separated by one colon. Ranges are checked against the video elsewhere.
    """
    parts = str(text).split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        a = 0 if open_ends and not parts[0].strip() else int(parts[0])
        b = None if open_ends and not parts[1].strip() else int(parts[1])
    except ValueError:
        hint = " (A or B may be left out)" if open_ends else ""
        raise InputError(f"{what}: expected A:B with integer frame indices{hint}, got {text!r}") from None
    return a, b
