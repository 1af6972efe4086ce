"""Video stitching (thesis 5.5, Fig. 5.7): remove a clip and fill the gap with a 3D-aware morph.

``stitch(video, (a, b))`` drops the frames ``a .. b-1`` (the half-open range ``a:b``, as Python
slices count) and puts in their place ``k`` frames of :func:`facegeo.apps.morph.morph` (method
``3d``, same person) from frame ``a - 1`` to frame ``b``, the two frames that now meet. The
filler's length ``k`` need not equal the removed clip's ``b - a``; by default it is
``min(b - a, 8)``, a short transition. Both frames around the cut must exist: ``1 <= a < b <= F - 1``
for a video of ``F`` frames.

The video is decoded once, in order (:func:`facegeo.video.io.iter_frames`); with ``output`` the
result streams into :class:`facegeo.video.io.VideoWriter` (atomic: an error, including a cut past
the end of the stream, leaves nothing at ``output``) and only the filler is kept in memory;
without it the whole result is returned as one array.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..validate import check_array

__all__ = ["StitchResult", "stitch", "parse_cut", "default_filler_length", "DEFAULT_FILLER"]

DEFAULT_FILLER = 8
"""Longest default filler (frames): ``min(b - a, DEFAULT_FILLER)``."""


@dataclass(frozen=True)
class StitchResult:
    """Output of :func:`stitch`.

    Attributes
    ----------
    frames : (F - (b - a) + k, H, W, 3) uint8, or None
        The stitched video (None when it was written to ``output``).
    cut : (int, int)
        ``(a, b)``: frames ``a .. b-1`` of the input were removed.
    filler : (k, H, W, 3) uint8
        The morph frames put in their place (frames ``a .. a+k-1`` of the output).
    input_frames, output_frames : int
        Frame counts (the input's as decoded).
    fps : float
        Frame rate of the output (the input file's, or ``fps``; 25 for an array without it).
    landmarks : (2, 68, 2) float64
        Landmarks of frames ``a - 1`` and ``b``.
    morph : MorphResult
        The morph between the two (its ``frames[1:-1]`` is ``filler``).
    output : Path or None
    seconds : dict
        Stage -> seconds (``decode_write``, ``landmarks``, ``morph``).
    """

    frames: np.ndarray | None
    cut: tuple
    filler: np.ndarray
    input_frames: int
    output_frames: int
    fps: float
    landmarks: np.ndarray
    morph: object
    output: Path | None
    seconds: dict


def parse_cut(text: str) -> tuple[int, int]:
    """``"a:b"`` -> ``(a, b)`` (two integers, ``a < b``; frames a .. b-1 are removed); an :class:`InputError` otherwise."""
    from ..video.io import parse_frame_span

    return _check_cut(parse_frame_span(text, "cut"))


def _check_cut(cut) -> tuple[int, int]:
    try:
        a, b = cut
    except (TypeError, ValueError):
        raise InputError(f"cut: expected (a, b), got {cut!r}") from None
    if any(isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) for v in (a, b)):
        raise InputError(f"cut: expected integer frame indices, got {cut!r}")
    a, b = int(a), int(b)
    if a < 1:
        raise InputError(f"cut {a}:{b}: no frame before the cut (a must be at least 1: frame a-1 starts the morph)")
    if b <= a:
        raise InputError(f"cut {a}:{b}: empty range (b must be larger than a; frames a .. b-1 are removed)")
    return a, b


def default_filler_length(cut) -> int:
    """``min(b - a, DEFAULT_FILLER)`` frames."""
    a, b = _check_cut(cut)
    return min(b - a, DEFAULT_FILLER)


def _beyond(a, b, count, reported=None) -> InputError:
    extra = "" if reported is None or reported == count else f" (the container reports {reported})"
    return InputError(f"cut {a}:{b}: the video has {count} frames (0 .. {count - 1}){extra}; frame b = {b} after "
                      f"the cut must exist (b <= {count - 1})")


def _frame_exists(video, a, b, reported) -> None:
    """Raise :func:`_beyond` unless frame ``b`` of the file decodes (frames before it only grabbed)."""
    from ..video.io import iter_frames

    reader = iter_frames(video, b, b + 1)
    try:
        next(reader)
    except (InputError, StopIteration):
        raise _beyond(a, b, reader.decoded, reported) from None
    finally:
        reader.close()


def _landmarks_of(landmarks, before, after, a, b):
    """``(2, 68, 2)``: given, from a callable ``(image, name) -> (68, 2)``, or detected (dlib)."""
    if landmarks is None:
        from ..landmarks.detect import detect_landmarks

        landmarks = lambda image, name: detect_landmarks(image)
    if callable(landmarks):
        pair = [landmarks(before, f"frame {a - 1}"), landmarks(after, f"frame {b}")]
    else:
        pair = landmarks
    return check_array("landmarks", pair, (2, 68, 2))


def stitch(video, cut, *, frames: int | None = None, output=None, fps: float | None = None,
           landmarks: Callable | np.ndarray | None = None, models=None, faces=None, definition=None,
           appearance: str = "full", family: str = "corpus", backend: str = "auto",
           progress: bool = False) -> StitchResult:
    """Remove frames ``a .. b-1`` of a video and fill the gap with a morph from frame ``a-1`` to frame ``b``.

    Parameters
    ----------
    video : str or Path, or (F, H, W, 3) uint8 array
        A video file (read with :mod:`facegeo.video.io`) or its frames (RGB).
    cut : (int, int)
        ``(a, b)``, half-open: frames ``a`` to ``b - 1`` are removed; ``1 <= a < b <= F - 1``.
    frames : int, optional
        Filler length ``k >= 1`` (default :func:`default_filler_length`).
    output : str or Path, optional
        Write the result there (``.mp4``, ``.avi``, ``.gif`` or a PNG folder, as
        :class:`~facegeo.video.io.VideoWriter`) instead of returning it; it may not be ``video``.
    fps : float, optional
        Frame rate of the output (default: the input file's; 25 for an array).
    landmarks : (2, 68, 2) array, callable or None
        Landmarks (px) of frames ``a - 1`` and ``b``; or ``f(image, name) -> (68, 2)`` called on
        each (``name`` like ``"frame 99"``); None: :func:`facegeo.landmarks.detect.detect_landmarks`.
    models, faces, definition
        The 3d morph's models (e.g. :func:`facegeo.corpus.corpus_models`).
    appearance, family, backend
        Passed to :func:`facegeo.apps.morph.morph`.
    progress : bool
        A progress bar over the input frames on stderr.

    Returns
    -------
    StitchResult

    Raises
    ------
    InputError
        A bad cut (no frame on one side, empty, past the end: the message gives the frame count),
        ``frames < 1``, ``output`` equal to the input, an unreadable video; nothing is written then.
    """
    from ..progress import progress as progress_bar
    from ..video.io import DEFAULT_FPS, VideoWriter, iter_frames, probe_video
    from .morph import morph

    a, b = _check_cut(cut)
    k = default_filler_length((a, b)) if frames is None else frames
    if isinstance(k, (bool, np.bool_)) or not isinstance(k, (int, np.integer)) or k < 1:
        raise InputError(f"frames: expected a filler length of at least 1 frame, got {frames!r}")
    k = int(k)
    is_file = isinstance(video, (str, Path))
    if is_file:
        info = probe_video(video)
        rate = info.fps if fps is None else float(fps)
        reported = info.reported_frames
        if reported is None or b >= reported:   # check that frame b exists before writing anything
            _frame_exists(video, a, b, reported)
        source = iter_frames(video)
        total = reported
    else:
        clip = check_array("video", video, (None, None, None, 3), np.uint8)
        if b > len(clip) - 1:
            raise _beyond(a, b, len(clip))
        rate = DEFAULT_FPS if fps is None else float(fps)
        reported = None
        source = enumerate(clip)
        total = len(clip)
    out_path = None if output is None else Path(output)
    if out_path is not None and is_file and out_path.resolve() == Path(video).resolve():
        raise InputError(f"output {out_path} is the input video; refusing to overwrite it")

    seconds = {"decode_write": 0.0, "landmarks": 0.0, "morph": 0.0}
    kept: list = []
    state: dict = {}
    writer = VideoWriter(out_path, rate) if out_path is not None else None

    def put(frame):
        if writer is not None:
            writer.write(frame)
        else:
            kept.append(frame)

    def fill(before, after):
        t0 = time.perf_counter()
        lms = _landmarks_of(landmarks, before, after, a, b)
        t1 = time.perf_counter()
        res = morph(before, after, lms[0], lms[1], n=k, method="3d", models=models, faces=faces,
                    definition=definition, same_person=True, appearance=appearance, family=family,
                    backend=backend)
        seconds["landmarks"] += t1 - t0
        seconds["morph"] += time.perf_counter() - t1
        state.update(landmarks=lms, morph=res)
        for frame in res.frames[1:-1]:
            put(frame)

    start = time.perf_counter()
    count = 0
    try:
        with progress_bar(total, "stitch", enabled=progress) as bar:
            for i, frame in source:
                count = i + 1
                if i < a:
                    put(frame)
                    if i == a - 1:
                        state["before"] = frame
                elif i == b:
                    fill(state.pop("before"), frame)
                    put(frame)
                elif i > b:
                    put(frame)
                bar.update(1)
        if count <= b:
            raise _beyond(a, b, count, reported)
        if writer is not None:
            writer.close()
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        if is_file:
            source.close()
    seconds["decode_write"] = time.perf_counter() - start - seconds["landmarks"] - seconds["morph"]
    res = state["morph"]
    n_out = count - (b - a) + k
    return StitchResult(None if writer is not None else np.stack(kept), (a, b), res.frames[1:-1].copy(), count,
                        n_out, rate, state["landmarks"], res,
                        out_path, seconds)
