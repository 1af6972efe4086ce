"""Morphs and a stitch on real data (issue 16, must-show): the panels and the GIF of docs/morph/.

- ``franck_morph.jpg``: FGNet talking face (``../shared/data/video/franck.webm``), frame 300
  (frontal, mouth closed) to frame 4530 (turned about 25 deg, smiling), detector landmarks, 8
  intermediate frames: rows 3d method, Delaunay mesh morph, optical-flow morph (every other
  frame shown, the face region), then the middle frame of each zoomed 2x.
- ``people_morph.jpg``: two different people: ``faces/image_0002.png`` (annotated .pts landmarks)
  -> franck frame 300 cut to a 192 x 288 portrait around the face (detector landmarks), which the
  morph scales to A's size; 3d method with one identity per photo (``same_person=False``), and
  the mesh morph. (The six photos of ``faces/`` all show one person.)
- ``photos_morph.jpg``: two photos of that one person (``image_0001.png`` -> ``image_0002.png``,
  annotated landmarks, B letterboxed to A's size), 3d method with one shared identity, and the
  mesh morph.
- ``franck_stitch.jpg``: frames 4400..4529 of franck removed (130 frames, 5.2 s), the gap filled
  by 8 morph frames between frames 4399 and 4530 (:func:`facegeo.apps.stitch.stitch`).
- ``franck_morph.gif``: the 3d morph of the first panel, there and back.

The jump figures printed: mean absolute grey difference between consecutive frames, the
largest one across the stitched section against a plain cut (frame 4399 followed by 4530) and
the video's median.

    python scripts/morph_real.py [--out docs/morph]

Needs the shared data folder and the ``detect`` extra (dlib).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from transfer_real_pairs import save_jpeg, stack  # noqa: E402  (the JPEG panel helpers of the transfer panels)

FRANCK_A, FRANCK_B = 300, 4530
"""Chosen by scanning every 10th frame with the detector: 300 has a frontal pose (nose tip on the
jaw's midline) and one of the narrowest mouths; 4530 the widest mouth among the frames turned
by more than 0.2 of the jaw width."""
CUT = (4400, 4530)
PHOTOS = ("image_0001", "image_0002")
PORTRAIT_WIDTH = 192
"""Width (px) of the franck portrait of the two-people morph (the frame's full 288 px height)."""
QUALITY = 84
"""JPEG quality of the panels (each stays under 300 KB)."""


def _box(landmarks, shape, margin=0.45):
    """Slices of the box around all ``landmarks`` (k, 2) enlarged by ``margin`` of its size."""
    lo, hi = landmarks.min(0), landmarks.max(0)
    pad = margin * (hi - lo)
    (x0, y0), (x1, y1) = lo - pad, hi + pad
    y0 -= 0.4 * (hi - lo)[1]          # room for the forehead and hair
    h, w = shape[:2]
    return slice(max(0, int(y0)), min(h, int(y1) + 1)), slice(max(0, int(x0)), min(w, int(x1) + 1))


def _strip(frames, box, label, picks):
    from facegeo.viz import panel

    names = [f"{label} t={k / (len(frames) - 1):.2f}" for k in picks]
    return panel([np.ascontiguousarray(frames[k][box]) for k in picks], names)


def _zoom(image, factor=2):
    import cv2

    return cv2.resize(image, None, fx=factor, fy=factor, interpolation=cv2.INTER_NEAREST)


def _jumps(frames) -> np.ndarray:
    f = np.asarray(frames, np.float64)
    return np.abs(np.diff(f, axis=0)).mean(axis=(1, 2, 3))


def main(argv=None) -> int:
    from facegeo.apps.morph import letterbox, morph
    from facegeo.apps.stitch import stitch
    from facegeo.cli._common import resolve_model
    from facegeo.imageio import load_image
    from facegeo.imageops.morph2d import BASELINES
    from facegeo.landmarks import detect_landmarks, read_landmarks
    from facegeo.paths import shared_data_dir
    from facegeo.video.io import read_frames, read_video_frames, write_video
    from facegeo.viz import panel

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/morph")
    ap.add_argument("--n", type=int, default=8)
    args = ap.parse_args(argv)
    data = shared_data_dir()
    if data is None or not (data / "video" / "franck.webm").is_file():
        print("shared data (video/franck.webm) not found; set FACEGEO_DATA", file=sys.stderr)
        return 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    models, faces, definition = resolve_model("corpus")
    video = data / "video" / "franck.webm"
    n = args.n
    picks = list(range(0, n + 2, 2)) + ([n + 1] if (n + 1) % 2 else [])

    # 1. franck: frontal neutral -> turned smile
    a, b = read_video_frames(video, [FRANCK_A, FRANCK_B])
    la, lb = detect_landmarks(a), detect_landmarks(b)
    t0 = time.perf_counter()
    res = morph(a, b, la, lb, n=n, models=models, faces=faces, definition=definition, same_person=True)
    print(f"franck {FRANCK_A} -> {FRANCK_B}: 3d {time.perf_counter() - t0:.2f} s, sweep changes "
          + ", ".join(f"{c:.2f}" for c in res.sweep_changes)
          + "; stages " + ", ".join(f"{k} {v:.2f}" for k, v in res.seconds.items()))
    rows = {"3d": res.frames}
    for name in ("mesh", "flow"):
        rows[name] = BASELINES[name](a, b, la, lb, res.times)
    box = _box(np.vstack([la, lb]), a.shape)
    strips = [_strip(f, box, name, picks) for name, f in rows.items()]
    mid = (n + 1) // 2
    strips.append(panel([_zoom(np.ascontiguousarray(f[mid][box])) for f in rows.values()],
                        [f"{name} t={mid / (n + 1):.2f}, 2x" for name in rows]))
    save_jpeg(out / "franck_morph.jpg", stack(strips), quality=QUALITY)
    gif = [np.ascontiguousarray(f[box]) for f in res.frames]
    write_video(out / "franck_morph.gif", gif + gif[-2:0:-1], 8.0)
    print(f"jumps of the 3d morph (grey levels per step): " + ", ".join(f"{j:.1f}" for j in _jumps(res.frames)))

    # 2. two photos of one person, then two different people
    def photo(name):
        return load_image(data / "faces" / f"{name}.png"), read_landmarks(data / "faces" / f"{name}.pts")

    (pa, lpa), (pb, lpb) = photo(PHOTOS[0]), photo(PHOTOS[1])
    x0 = int(np.clip(la[:, 0].mean() - PORTRAIT_WIDTH / 2, 0, a.shape[1] - PORTRAIT_WIDTH))
    portrait, l_portrait = np.ascontiguousarray(a[:, x0:x0 + PORTRAIT_WIDTH]), la - [x0, 0]
    for file, (ia, lia), (ib, lib), same, label in (
            ("photos_morph.jpg", (pa, lpa), (pb, lpb), True, f"{PHOTOS[0]} -> {PHOTOS[1]}"),
            ("people_morph.jpg", (pb, lpb), (portrait, l_portrait), False, f"{PHOTOS[1]} -> franck {FRANCK_A}")):
        t0 = time.perf_counter()
        res_p = morph(ia, ib, lia, lib, n=n, models=models, faces=faces, definition=definition, same_person=same)
        print(f"{label} (same_person={same}): 3d {time.perf_counter() - t0:.2f} s, sweep changes "
              + ", ".join(f"{c:.2f}" for c in res_p.sweep_changes))
        ib_boxed, lib_boxed = letterbox(ib, lib, ia.shape[:2])
        mesh_p = BASELINES["mesh"](ia, ib_boxed, lia, lib_boxed, res_p.times)
        box_p = _box(np.vstack([lia, lib_boxed]), ia.shape, margin=0.25)
        save_jpeg(out / file, stack([_strip(res_p.frames, box_p, "3d", picks), _strip(mesh_p, box_p, "mesh", picks)]),
                  quality=QUALITY)

    # 3. stitch: remove CUT, fill with n frames
    lo, hi = CUT[0] - 20, CUT[1] + 20
    clip = read_frames(video, lo, hi)
    cut = (CUT[0] - lo, CUT[1] - lo)
    st = stitch(clip, cut, frames=n, landmarks=lambda image, name: detect_landmarks(image), models=models,
                faces=faces, definition=definition)
    c0 = cut[0]
    section = st.frames[c0 - 1: c0 + n + 1]               # frame a-1, the filler, frame b
    jumps = _jumps(section)
    plain = _jumps(np.stack([clip[cut[0] - 1], clip[cut[1]]]))[0]
    typical = float(np.median(_jumps(clip)))
    print(f"stitch {CUT[0]}:{CUT[1]} -> {n} frames: largest step in the filled section {jumps.max():.1f} grey levels "
          f"(steps {', '.join(f'{j:.1f}' for j in jumps)}); plain cut {plain:.1f}; median step of the clip {typical:.1f}; "
          f"morph {st.seconds['morph']:.2f} s")
    box_s = _box(np.vstack(list(st.landmarks)), clip.shape[1:])
    names = [f"frame {CUT[0] - 1}"] + [f"filler {k + 1}" for k in range(n)] + [f"frame {CUT[1]}"]
    keep = [0] + list(range(1, n + 1, 2)) + [n + 1]
    strip = panel([np.ascontiguousarray(section[k][box_s]) for k in keep], [names[k] for k in keep])
    before = panel([np.ascontiguousarray(clip[k][box_s]) for k in (cut[0] - 2, cut[0] - 1, cut[1], cut[1] + 1)],
                   [f"frame {lo + k}" for k in (cut[0] - 2, cut[0] - 1, cut[1], cut[1] + 1)])
    save_jpeg(out / "franck_stitch.jpg", stack([strip, before]), quality=QUALITY)
    for p in sorted(out.iterdir()):
        print(f"{p} {p.stat().st_size / 1024:.0f} KB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
