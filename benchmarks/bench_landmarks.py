"""Speed per face at 512 x 512: detection, dlib's predictor, the PDM projection, sparse registration, eye centres.

Faces: renders of unseen identities (seeds 8000+, as ``eval_occlusion.py``'s test set) at 512 px
with a hand occluder. Times are medians over the faces and ``--repeats`` runs each, wall-clock and
this process's CPU time, single-threaded OpenCV; the load average is printed beside them (the
machine is shared: compare a method with dlib's predictor in the same run).

    python benchmarks/bench_landmarks.py [--faces 10] [--repeats 5] [--model FILE]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from facegeo.fileio import write_report  # noqa: E402


def _median_ms(fn, repeats):
    """``(wall, cpu)`` median ms; CPU time (this process) suffers less from a loaded machine."""
    fn()  # warm
    ts, cs = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    return 1000 * float(np.median(ts)), 1000 * float(np.median(cs))


def main(argv=None):
    import cv2

    from eval_occlusion import dlib_box, dlib_points, rendered, truth_box
    from facegeo.landmarks.detect import detect_faces
    from facegeo.localize.eyes import default_eye_model, locate_eye_centres
    from facegeo.localize.occluders import occlude
    from facegeo.localize.register import RegistrationParams, load_landmark_model, register
    from facegeo.localize.training import default_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--model", type=Path, default=None, help="landmark model .npz (default: the corpus model)")
    ap.add_argument("--mediapipe", action="store_true", help="also time MediaPipe's detector (imports TensorFlow)")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    model = load_landmark_model(args.model) if args.model else default_model(progress=print)
    default_eye_model()
    faces = rendered(range(8000, 8000 + args.faces))
    rows = {k: [] for k in ("dlib HOG detect", "dlib 68-point predictor", "PDM projection",
                            "registration (refine, search r=4)", "registration (refine, no search)",
                            "registration (from box, r=10)", "eye centres (both eyes)",
                            "eye centres, gate off (A/B)", "MediaPipe detect")}
    bare = default_eye_model().with_params(gate_ratio=float("inf"), gate_radius=float("inf"))
    for name, img, lm in faces:
        img, _, _ = occlude(img, lm, "hand", seed=1)
        box = dlib_box(img)
        if box is None:
            lo, hi = lm.min(0), lm.max(0)
            box = np.r_[lo, hi]
        dl = dlib_points(img, box)
        rows["dlib HOG detect"].append(_median_ms(lambda: detect_faces(img), args.repeats))
        rows["dlib 68-point predictor"].append(_median_ms(lambda: dlib_points(img, box), args.repeats))
        rows["PDM projection"].append(_median_ms(lambda: model.pdm.project(dl), args.repeats))
        p4, p0 = RegistrationParams(radius=4.0), RegistrationParams(radius=0.0)
        rows["registration (refine, search r=4)"].append(
            _median_ms(lambda: register(img, model, init=dl, params=p4), args.repeats))
        rows["registration (refine, no search)"].append(
            _median_ms(lambda: register(img, model, init=dl, params=p0), args.repeats))
        rows["registration (from box, r=10)"].append(
            _median_ms(lambda: register(img, model, box=truth_box(lm)), args.repeats))
        rows["eye centres (both eyes)"].append(_median_ms(lambda: locate_eye_centres(img, dl), args.repeats))
        rows["eye centres, gate off (A/B)"].append(
            _median_ms(lambda: locate_eye_centres(img, dl, model=bare), args.repeats))
        if args.mediapipe:
            from facegeo.localize.facedetect import detect_faces_mediapipe

            rows["MediaPipe detect"].append(_median_ms(lambda: detect_faces_mediapipe(img), args.repeats))
    load = os.getloadavg()
    lines = [f"per face, 512 x 512, {args.faces} faces x {args.repeats} runs, median ms "
             f"(load average {load[0]:.1f} / {load[1]:.1f} on {os.cpu_count()} CPUs); goals: registration "
             f"(refine) <= 5 ms, eye centres <= 10 ms"]
    lines.append(f"{'':36} {'wall':>8} {'CPU':>8}")
    for k, v in rows.items():
        if v:
            w, c = np.median(np.array(v), axis=0)
            lines.append(f"{k:36} {w:8.2f} {c:8.2f} ms")
    write_report(Path("out/benchmarks") / "bench_landmarks.txt", "\n".join(lines))


if __name__ == "__main__":
    main()
