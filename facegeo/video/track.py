"""68 landmarks through a video: detection on key frames, Lucas-Kanade tracking between, One-Euro smoothing.

The pipeline (:func:`track_video`), frame by frame in decoding order:

1. **Scene cuts**: the hue-saturation histograms of consecutive frames are compared
   (Bhattacharyya distance, ``cv2.compareHist``); above ``cut_threshold`` the frame starts a new
   shot: the track restarts there with a fresh detection and nothing is filtered across it.
2. **Tracking**: the landmarks of the previous frame are carried to this one by pyramidal
   Lucas-Kanade (``cv2.calcOpticalFlowPyrLK``) and back; a point whose forward-backward error
   exceeds ``fb_threshold`` inter-ocular distances (IOD) is lost and placed by the similarity
   transform of the others. When more than ``drift_fraction`` of the points are lost, the track
   has drifted and the detector runs on this frame.
3. **Detection** (the 68-point dlib detector, :class:`DlibDetector`) on key frames (every
   ``key_every`` frames), after a cut, on drift, and every ``lost_every`` frames while no face
   is held; on a healthy track it takes the face nearest the track (none farther than one IOD). A detection replaces the tracked landmarks (this is what keeps the track from
   drifting); when it lies more than ``disagree_threshold`` IOD from the track (the detector and
   the tracker disagree), the smoothing restarts there. A key frame whose detection finds no face
   keeps the tracked landmarks; a drifted track without a detection is lost: the frame is kept
   and flagged (``found`` False, NaN landmarks).
4. **Smoothing**: a One-Euro filter (Casiez, Roussel and Vogel, CHI 2012) on each point, causal,
   with its speed measured in IOD per second, so its parameters do not depend on the face's size.

A :class:`Track` keeps the smoothed landmarks and the raw detections side by side. Tracks are
cached in ``facegeo.paths.cache_dir()/tracks/`` under the video's content hash and the
parameters, so running again does not detect again.
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from ..errors import InputError, ShapeError
from ..fileio import atomic_open
from ..landmarks.definition import N_LANDMARKS
from .io import content_hash, iter_frames

__all__ = ["Track", "TrackParams", "OneEuroFilter", "DlibDetector", "track_video", "write_overlay", "track_cache_path",
           "acceleration_jitter", "DEFAULT_KEY_EVERY", "TRACK_FORMAT", "TRACK_VERSION"]

TRACK_FORMAT = "facegeo-track"
TRACK_VERSION = 1

DEFAULT_KEY_EVERY = 10
"""Frames between two detector runs on a healthy track (see the README's "Video: track" for the measurement)."""

_EYES = (slice(36, 42), slice(42, 48))


@dataclass(frozen=True)
class TrackParams:
    """Settings of :func:`track_video` (all part of the cache key).

    Attributes
    ----------
    key_every : int
        Frames between detector runs while the track is healthy.
    upsample : int
        Detector upsampling (as :func:`facegeo.landmarks.detect.locate_face`).
    retry : bool
        A fresh detection that finds no face retries at ``upsample + 1``.
    face_index : int
        Which face a fresh detection takes (largest first); later detections take the face
        nearest the track.
    fb_threshold : float
        Forward-backward Lucas-Kanade error (IOD) above which a point counts as lost.
    drift_fraction : float
        Share of lost points above which the track has drifted (the detector runs at once).
    disagree_threshold : float
        Mean distance (IOD) between a detection and the track above which the smoothing restarts.
    cut_threshold : float
        Bhattacharyya distance between consecutive hue-saturation histograms that marks a cut
        (franck.webm and cap12_edit.webm stay under 0.25; a real cut between them: 0.89).
    lost_every : int
        Frames between detection attempts while no face is held.
    min_cutoff : float
        One-Euro cutoff frequency at rest, Hz.
    beta : float
        One-Euro speed coefficient, Hz per (IOD/s).
    d_cutoff : float
        Cutoff of the One-Euro speed estimate, Hz.
    lk_window : float
        Lucas-Kanade window side, IOD (at least 9 px).
    lk_levels : int
        Pyramid levels of Lucas-Kanade.
    """

    key_every: int = DEFAULT_KEY_EVERY
    upsample: int = 1
    retry: bool = True
    face_index: int = 0
    fb_threshold: float = 0.05
    drift_fraction: float = 0.5
    disagree_threshold: float = 0.15
    cut_threshold: float = 0.5
    lost_every: int = 5
    min_cutoff: float = 1.0
    beta: float = 10.0
    d_cutoff: float = 1.0
    lk_window: float = 0.35
    lk_levels: int = 3

    def __post_init__(self):
        for name in ("key_every", "lost_every", "lk_levels", "upsample", "face_index"):
            v = getattr(self, name)
            lowest = 0 if name in ("upsample", "face_index", "lk_levels") else 1
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lowest:
                raise InputError(f"{name}: expected an integer >= {lowest}, got {v!r}")
        for name in ("fb_threshold", "disagree_threshold", "cut_threshold", "min_cutoff", "d_cutoff", "lk_window"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.number)) or not math.isfinite(v) or v <= 0:
                raise InputError(f"{name}: expected a positive number, got {v!r}")
        if not (isinstance(self.beta, (int, float, np.number)) and math.isfinite(self.beta) and self.beta >= 0):
            raise InputError(f"beta: expected a non-negative number, got {self.beta!r}")
        if not 0 < self.drift_fraction < 1:
            raise InputError(f"drift_fraction: expected a number in (0, 1), got {self.drift_fraction!r}")


def _alpha(cutoff, rate: float):
    """Smoothing factor of a first-order low-pass at ``cutoff`` Hz sampled at ``rate`` Hz."""
    tau = 1.0 / (2.0 * np.pi * np.asarray(cutoff, dtype=np.float64))
    return 1.0 / (1.0 + tau * rate)


class OneEuroFilter:
    """One-Euro filter (Casiez et al. 2012) of a stream of point sets ``(..., 2)``, causal.

    Each sample is low-passed with a cutoff that rises with the point's speed:
    ``cutoff = min_cutoff + beta * speed``, the speed (the norm of the low-passed derivative,
    cutoff ``d_cutoff``) divided by ``scale``. At rest the filter removes jitter above
    ``min_cutoff`` Hz; in fast motion the cutoff rises and the lag shrinks.

    Parameters
    ----------
    rate : float
        Samples per second (the video's fps).
    min_cutoff : float
        Hz.
    beta : float
        Hz per (scale unit / s).
    d_cutoff : float
        Hz.

    Examples
    --------
    >>> f = OneEuroFilter(25.0, min_cutoff=1.0, beta=0.0)
    >>> [round(float(f(np.array([[x, 0.0]]))[0, 0]), 3) for x in (0.0, 1.0, 1.0)]
    [0.0, 0.201, 0.361]
    """

    def __init__(self, rate: float, min_cutoff: float = 1.0, beta: float = 0.0, d_cutoff: float = 1.0):
        if not (math.isfinite(rate) and rate > 0):
            raise InputError(f"rate: expected a positive frame rate, got {rate!r}")
        self.rate, self.min_cutoff, self.beta, self.d_cutoff = float(rate), min_cutoff, beta, d_cutoff
        self.reset()

    def reset(self) -> None:
        """Forget the past (the next sample passes unchanged)."""
        self._x = self._dx = None

    def __call__(self, x, scale: float = 1.0) -> np.ndarray:
        """The filtered value of the sample ``x (..., 2)``; ``scale`` is the speed unit (e.g. the IOD in px)."""
        x = np.asarray(x, dtype=np.float64)
        if self._x is None:
            self._x, self._dx = x.copy(), np.zeros_like(x)
            return x.copy()
        dx = (x - self._x) * self.rate
        a_d = _alpha(self.d_cutoff, self.rate)
        self._dx = a_d * dx + (1.0 - a_d) * self._dx
        speed = np.linalg.norm(self._dx, axis=-1, keepdims=True) / scale
        a = _alpha(self.min_cutoff + self.beta * speed, self.rate)
        self._x = a * x + (1.0 - a) * self._x
        return self._x.copy()


def _iod(landmarks: np.ndarray) -> float:
    """Inter-ocular distance (px) of ``(68, 2)`` landmarks: between the means of iBUG 36-41 and 42-47."""
    return float(np.linalg.norm(landmarks[_EYES[0]].mean(axis=0) - landmarks[_EYES[1]].mean(axis=0)))


class DlibDetector:
    """The 68-point dlib detector as :func:`track_video` uses it (extra ``detect``).

    ``find(image, near)``: with ``near`` None a fresh detection
    (:func:`facegeo.landmarks.detect.locate_face`: the ``face_index``-th face, largest first, one
    retry at ``upsample + 1``); with ``near`` (the track's ``(68, 2)`` landmarks) the face whose
    box centre is nearest theirs, at the upsampling the last fresh detection needed, and none when
    that face lies more than an inter-ocular distance away. Returns ``(68, 2)`` landmarks or None.
    """

    def __init__(self, upsample: int = 1, *, retry: bool = True, face_index: int = 0):
        self.upsample, self.retry, self.face_index = upsample, retry, face_index
        self.calls = 0
        self._used = upsample     # the upsampling the last fresh detection needed
        self.first = None         # the first fresh Detection (its report() lists the faces found)

    @property
    def name(self) -> str:
        """Identifies the detector in the cache key."""
        return "dlib-hog-68"

    def find(self, image: np.ndarray, near: np.ndarray | None = None) -> np.ndarray | None:
        from ..landmarks.detect import detect_all, locate_face, predict_landmarks

        self.calls += 1
        if near is None:
            try:
                found = locate_face(image, face_index=self.face_index, upsample=self.upsample, retry=self.retry)
            except InputError:
                return None       # no face, or fewer faces than face_index
            self._used = found.upsample
            if self.first is None:
                self.first = found
            return found.landmarks
        faces = detect_all(image, upsample=self._used)
        centre = near.mean(axis=0)

        def gap(b):
            return float(np.hypot((b[0] + b[2]) / 2 - centre[0], (b[1] + b[3]) / 2 - centre[1]))

        box = min((f.box for f in faces), key=gap, default=None)
        if box is None or gap(box) > _iod(near):
            return None           # no face, or only other faces (more than an inter-ocular distance away)
        return predict_landmarks(image, box)


@dataclass(frozen=True, eq=False)
class Track:
    """Landmarks of one face through a clip (:func:`track_video`); row ``k`` is video frame ``start + k``.

    Attributes
    ----------
    landmarks : (F, 68, 2) float64
        Smoothed landmarks, px (0-based, iBUG-68 order); NaN rows where no face is held.
    raw : (F, 68, 2) float64
        The detector's landmarks on the frames where it ran and found a face; NaN elsewhere.
    detected : (F,) bool
        The detector ran and found a face.
    found : (F,) bool
        A face is held (detected or tracked).
    key_frames : (K,) int64
        Rows where the detector ran (found a face or not), ascending.
    cuts : list of int
        Rows that start a new shot (a scene cut); the track restarts there.
    fps : float
    size : (height, width)
        Frame size, px.
    video_hash : str
        SHA-256 of the video file (:func:`facegeo.video.io.content_hash`).
    params : dict
        The :class:`TrackParams` used, and ``detector`` (its name).
    start : int
        Video frame of row 0.
    resets : list of int
        Rows where the smoothing restarted (cuts, a face found again, drift or disagreement).
    from_cache : bool
        Loaded from the cache (not saved).
    """

    landmarks: np.ndarray
    raw: np.ndarray
    detected: np.ndarray
    found: np.ndarray
    key_frames: np.ndarray
    cuts: list
    fps: float
    size: tuple
    video_hash: str
    params: dict
    start: int = 0
    resets: list = field(default_factory=list)
    from_cache: bool = field(default=False, compare=False)

    def __post_init__(self):
        _check_track(self, "track")

    def __eq__(self, other) -> bool:
        """Same arrays (NaN rows equal), indices, rate, size, video and parameters."""
        if not isinstance(other, Track):
            return NotImplemented
        return (all(np.array_equal(getattr(self, n), getattr(other, n), equal_nan=n in ("landmarks", "raw"))
                    for n in ("landmarks", "raw", "detected", "found", "key_frames"))
                and (list(self.cuts), list(self.resets), self.fps, tuple(self.size), self.video_hash, self.params,
                     self.start) == (list(other.cuts), list(other.resets), other.fps, tuple(other.size),
                                     other.video_hash, other.params, other.start))

    __hash__ = None

    @property
    def n_frames(self) -> int:
        """Number of frames (rows)."""
        return len(self.landmarks)

    def save(self, path) -> Path:
        """Write the track to ``path`` (.npz, compressed, atomically); returns the path."""
        path = Path(path)
        data = {"format": np.str_(TRACK_FORMAT), "version": np.int64(TRACK_VERSION),
                "landmarks": self.landmarks, "raw": self.raw, "detected": self.detected, "found": self.found,
                "key_frames": np.asarray(self.key_frames, np.int64), "cuts": np.asarray(self.cuts, np.int64),
                "resets": np.asarray(self.resets, np.int64), "fps": np.float64(self.fps),
                "size": np.asarray(self.size, np.int64), "start": np.int64(self.start),
                "video_hash": np.str_(self.video_hash), "params": np.str_(json.dumps(self.params, sort_keys=True))}
        with atomic_open(path) as fh:
            np.savez_compressed(fh, **data)
        return path

    @classmethod
    def load(cls, path, *, max_member_bytes: int | None = None) -> Track:
        """Read a track written by :meth:`save`, checking every member (shapes, flags against NaNs, indices).

        Raises
        ------
        InputError
            A missing, truncated or malformed file, or one whose members disagree (the message names it).
        """
        from ..models.io import NpzArchive, _member_cap

        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: track file not found")
        z = NpzArchive(path, _member_cap(max_member_bytes), "track file")
        try:
            if z.string("format") != TRACK_FORMAT:
                raise InputError(f"{path}: not a facegeo track file (format {z.string('format')!r})")
            if z.integer("version") != TRACK_VERSION:
                raise InputError(f"{path}: track file version {z.integer('version')}, this facegeo reads {TRACK_VERSION}")
            try:
                params = json.loads(z.string("params"))
            except json.JSONDecodeError as exc:
                raise InputError(f"{path}: params is not JSON ({exc})") from None
            if not isinstance(params, dict):
                raise InputError(f"{path}: params must be a JSON object")
            size = z.floats("size")
            fps = z.floats("fps")
            if size.shape != (2,) or fps.shape != ():
                raise InputError(f"{path}: size must hold 2 integers and fps be a scalar")
            track = cls(landmarks=z.floats("landmarks"), raw=z.floats("raw"), detected=z.array("detected"),
                        found=z.array("found"), key_frames=z.floats("key_frames"),
                        cuts=[int(c) for c in _indices(z.floats("cuts"), path, "cuts")],
                        fps=float(fps), size=(int(size[0]), int(size[1])), video_hash=z.string("video_hash"),
                        params=params, start=z.integer("start"),
                        resets=[int(c) for c in _indices(z.floats("resets"), path, "resets")])
        except (InputError, ShapeError) as exc:
            msg = str(exc)
            raise InputError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
        finally:
            z.close()
        return track


def _indices(a: np.ndarray, path, name: str) -> np.ndarray:
    if a.ndim != 1 or a.dtype.kind not in "iu":
        raise InputError(f"{path}: {name} must be a 1-d integer array, got {a.dtype} {a.shape}")
    return a


def _check_track(t: Track, what: str) -> None:
    """Every field of a track consistent with the others (shapes, NaN rows against the flags, indices)."""
    from ..validate import check_array

    lm = check_array("landmarks", t.landmarks, (None, N_LANDMARKS, 2), finite=False)
    n = len(lm)
    raw = check_array("raw", t.raw, (n, N_LANDMARKS, 2), finite=False)
    flags = {}
    for name in ("detected", "found"):
        a = np.asarray(getattr(t, name))
        if a.shape != (n,) or a.dtype != np.bool_:
            raise InputError(f"{what}: {name} must be a ({n},) bool array, got {a.dtype} {a.shape}")
        flags[name] = a
    for name, arr, flag in (("landmarks", lm, flags["found"]), ("raw", raw, flags["detected"])):
        finite = np.isfinite(arr).all(axis=(1, 2))
        nan = np.isnan(arr).all(axis=(1, 2))
        if not np.array_equal(finite, flag) or not np.array_equal(nan, ~flag):
            bad = int(np.flatnonzero(finite != flag)[0]) if not np.array_equal(finite, flag) else \
                int(np.flatnonzero(nan == flag)[0])
            raise InputError(f"{what}: {name} row {bad} disagrees with its flag (finite rows exactly where "
                             f"{'found' if name == 'landmarks' else 'detected'})")
    if np.any(flags["detected"] & ~flags["found"]):
        raise InputError(f"{what}: a detected frame must be found")
    for name in ("key_frames", "cuts", "resets"):
        idx = np.asarray(getattr(t, name))
        if idx.ndim != 1 or (idx.size and (idx.dtype.kind not in "iu" or idx.min() < 0 or idx.max() >= n
                                           or np.any(np.diff(idx) <= 0))):
            raise InputError(f"{what}: {name} must be ascending row indices in [0, {n})")
    if not set(np.flatnonzero(flags["detected"]).tolist()) <= set(np.asarray(t.key_frames).tolist()):
        raise InputError(f"{what}: a detected frame is not among the key frames")
    if not (isinstance(t.fps, float) and math.isfinite(t.fps) and t.fps > 0):
        raise InputError(f"{what}: fps must be a positive number, got {t.fps!r}")
    if len(t.size) != 2 or min(t.size) < 1:
        raise InputError(f"{what}: size must be (height, width) > 0, got {t.size}")
    if not isinstance(t.start, int) or t.start < 0:
        raise InputError(f"{what}: start must be a non-negative frame index, got {t.start!r}")
    object.__setattr__(t, "landmarks", lm)
    object.__setattr__(t, "raw", raw)
    object.__setattr__(t, "key_frames", np.asarray(t.key_frames, dtype=np.int64))


def acceleration_jitter(points) -> float:
    """Mean frame-to-frame acceleration ``|x[t+1] - 2 x[t] + x[t-1]|`` (px) of ``(F, k, 2)`` points.

    Triples with a NaN are skipped; NaN when there is none.
    """
    p = np.asarray(points, dtype=np.float64)
    acc = np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=-1)
    acc = acc[np.isfinite(acc)]
    return float(acc.mean()) if acc.size else float("nan")


def track_cache_path(video_hash: str, key: dict) -> Path:
    """Where the track of a video (content hash) with the settings ``key`` (JSON-able) is cached."""
    from ..paths import cache_dir

    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
    return cache_dir() / "tracks" / f"{video_hash[:16]}-{digest[:16]}.npz"


def _hist(rgb: np.ndarray) -> np.ndarray:
    """Normalized 30 x 32 hue-saturation histogram of a frame (subsampled to at most ~320 px wide)."""
    import cv2

    step = max(1, rgb.shape[1] // 320)
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb[::step, ::step]), cv2.COLOR_RGB2HSV)
    h = cv2.calcHist([hsv], [0, 1], None, [30, 32], [0, 180, 0, 256])
    return cv2.normalize(h, h, 1.0, 0.0, cv2.NORM_L1)


def _lucas_kanade(prev_gray, gray, pts: np.ndarray, iod: float, p: TrackParams) -> np.ndarray | None:
    """``pts (68, 2)`` carried from ``prev_gray`` to ``gray``, or None when the track has drifted."""
    import cv2

    win = max(9, int(round(p.lk_window * iod)) | 1)
    lk = {"winSize": (win, win), "maxLevel": p.lk_levels,
          "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)}
    p0 = pts.astype(np.float32).reshape(-1, 1, 2)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev_gray, gray, p0, None, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(gray, prev_gray, p1, None, **lk)
    fb = np.linalg.norm(back - p0, axis=2).ravel()
    good = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < p.fb_threshold * iod)
    if good.mean() < 1.0 - p.drift_fraction:
        return None
    new = p1.reshape(-1, 2).astype(np.float64)
    if not good.all():
        m, _ = cv2.estimateAffinePartial2D(pts[good], new[good])
        if m is None:
            return None
        new[~good] = pts[~good] @ m[:, :2].T + m[:, 2]
    h, w = gray.shape
    centre = new.mean(axis=0)
    if not (0 <= centre[0] < w and 0 <= centre[1] < h):
        return None          # the face has left the frame
    return new


def _params(key_every, options) -> TrackParams:
    names = {f.name for f in fields(TrackParams)}
    unknown = sorted(set(options) - names)
    if unknown:
        raise InputError(f"track_video: unknown option(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")
    return TrackParams(key_every=key_every, **options)


def track_video(path, *, key_every: int = DEFAULT_KEY_EVERY, start: int = 0, stop: int | None = None,
                progress: bool = True, cache: bool = True, detector=None, max_pixels: int | None = None,
                **options) -> Track:
    """Track 68 landmarks of one face through the frames ``[start, stop)`` of a video.

    Parameters
    ----------
    path : str or Path
        The video (:func:`facegeo.video.io.iter_frames` reads it).
    key_every : int
        Frames between detector runs on a healthy track.
    start, stop : int, int or None
        Frame range (0-based, ``stop`` exclusive; None: to the end).
    progress : bool
        A progress bar on stderr.
    cache : bool
        Read the track from, and write it to, ``cache_dir()/tracks/`` (keyed by the video's
        content hash, the range, the parameters and the detector's name).
    detector : object, optional
        ``find(image, near) -> (68, 2) or None`` and ``name`` (default :class:`DlibDetector`
        with the ``upsample``, ``retry`` and ``face_index`` options).
    max_pixels : int, optional
        Pixel cap of the frames.
    **options
        Other :class:`TrackParams` fields (``fb_threshold``, ``min_cutoff``, ``beta``, ...).

    Returns
    -------
    Track

    Raises
    ------
    InputError
        As :func:`facegeo.video.io.iter_frames` (a range outside the video, a truncated file),
        or bad options. A clip without any face is not an error: every frame is flagged lost
        and a warning says so.
    MissingDependencyError
        The default detector needs the ``detect`` extra.
    """
    p = _params(key_every, options)
    reader = iter_frames(path, start, stop, max_pixels=max_pixels)
    info = reader.info
    if detector is None:
        detector = DlibDetector(p.upsample, retry=p.retry, face_index=p.face_index)
    video_hash = content_hash(info.path)
    params = {**asdict(p), "detector": detector.name}
    key = {"version": TRACK_VERSION, "start": reader.start, "stop": reader.stop, **params}
    cached = track_cache_path(video_hash, key)
    if cache and cached.is_file():
        try:
            track = Track.load(cached)
        except InputError:
            pass          # a damaged cache entry: track again and replace it
        else:
            reader.close()
            object.__setattr__(track, "from_cache", True)
            return track
    track = _run_tracker(reader, detector, p, params, video_hash, progress)
    if reader.short:
        warnings.warn(f"{info.path}: decoded {reader.decoded} frames, the container reports {info.reported_frames} "
                      "(a truncated file, or a container that miscounts); the track covers the decoded ones",
                      stacklevel=2)
    if not track.found.any():
        warnings.warn(f"{info.path}: no face found in any of the {track.n_frames} frames; every frame is flagged "
                      "lost", stacklevel=2)
    if cache:
        track.save(cached)
    return track


def _run_tracker(reader, detector, p: TrackParams, params: dict, video_hash: str, show: bool) -> Track:
    import cv2

    from ..progress import progress

    info = reader.info
    total = (reader.stop - reader.start) if reader.stop is not None else (
        None if info.reported_frames is None else max(info.reported_frames - reader.start, 0))
    rows_lm, rows_raw, detected, found = [], [], [], []
    key_frames, cuts, resets = [], [], []
    smooth = OneEuroFilter(info.fps, p.min_cutoff, p.beta, p.d_cutoff)
    nan = np.full((N_LANDMARKS, 2), np.nan)
    prev_gray = prev_hist = pts = None
    iod, last_key, last_try = 1.0, -(10 ** 9), -(10 ** 9)
    with reader, progress(total, "track", enabled=show) as bar:
        for k, (_, frame) in enumerate(reader):
            gray = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
            hist = _hist(frame)
            cut = prev_hist is not None and cv2.compareHist(prev_hist, hist, cv2.HISTCMP_BHATTACHARYYA) > p.cut_threshold
            if cut:
                cuts.append(k)
                pts = None
                last_try = -(10 ** 9)
            tracked, drift = None, False
            if pts is not None:
                tracked = _lucas_kanade(prev_gray, gray, pts, iod, p)
                drift = tracked is None
            if pts is None:
                need = k - last_try >= p.lost_every
            else:
                need = drift or k - last_key >= p.key_every
            raw, restart = None, False
            if need:
                key_frames.append(k)
                last_try = last_key = k     # a miss on a healthy track waits for the next key frame
                raw = detector.find(frame, tracked if tracked is not None else pts)
                if raw is not None:
                    raw = np.asarray(raw, dtype=np.float64).reshape(N_LANDMARKS, 2)
                    restart = tracked is None or \
                        float(np.linalg.norm(raw - tracked, axis=1).mean()) > p.disagree_threshold * _iod(raw)
                    iod = max(_iod(raw), 1.0)
            current = raw if raw is not None else tracked
            if current is None:
                pts = None
                smooth.reset()
                rows_lm.append(nan)
            else:
                if restart or pts is None:
                    smooth.reset()
                    resets.append(k)
                pts = current
                rows_lm.append(smooth(current, scale=iod))
            rows_raw.append(raw if raw is not None else nan)
            detected.append(raw is not None)
            found.append(current is not None)
            prev_gray, prev_hist = gray, hist
            bar.update(1)
    n = len(found)
    shape = (n, N_LANDMARKS, 2)
    return Track(landmarks=np.array(rows_lm).reshape(shape), raw=np.array(rows_raw).reshape(shape),
                 detected=np.array(detected, dtype=bool), found=np.array(found, dtype=bool),
                 key_frames=np.array(key_frames, dtype=np.int64), cuts=cuts, fps=float(info.fps),
                 size=(info.height, info.width), video_hash=video_hash, params=params, start=reader.start,
                 resets=sorted(set(resets)))


def write_overlay(video, track: Track, out, *, progress: bool = False, max_pixels: int | None = None) -> Path:
    """A video of the tracked landmarks drawn on the frames of ``video``, to check a track by eye.

    Tracked frames get green dots, frames where the detector found the face orange ones; lost
    frames say ``no face`` and cuts ``cut``. Written with :func:`facegeo.video.io.write_video`
    (any of its outputs, by suffix).

    Raises
    ------
    InputError
        ``video`` is not the file the track was made from (content hashes differ).
    """
    import cv2

    from ..viz import draw_landmarks
    from .io import VideoWriter

    if content_hash(video) != track.video_hash:
        raise InputError(f"{video}: not the video this track was made from (content hashes differ)")
    cuts = set(track.cuts)

    def label(img, text, y):
        cv2.putText(img, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 0), 1, cv2.LINE_AA)

    from ..progress import progress as bar

    with VideoWriter(out, track.fps) as writer, bar(track.n_frames, "overlay", enabled=progress) as shown:
        for i, frame in iter_frames(video, track.start, track.start + track.n_frames, max_pixels=max_pixels):
            k = i - track.start
            img = frame.copy()
            if track.found[k]:
                radius = max(1, int(round(_iod(track.landmarks[k]) / 30)))
                colour = (255, 140, 0) if track.detected[k] else (0, 255, 0)
                img = draw_landmarks(img, track.landmarks[k], color=colour, radius=radius)
            else:
                label(img, "no face", 18)
            if k in cuts:
                label(img, "cut", img.shape[0] - 8)
            writer.write(img)
            shown.update(1)
    return Path(out)
