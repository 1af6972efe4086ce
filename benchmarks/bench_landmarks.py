"""Speed per face at 512 x 512: detection, dlib's predictor, the PDM projection, sparse registration, eye centres.

Faces: renders of unseen identities (seeds 8000+, as ``eval_occlusion.py``'s test set) at 512 px
with a hand occluder. Times are medians over the faces and ``--repeats`` runs each, wall-clock and
this process's CPU time, single-threaded OpenCV; the load average is printed beside them (the
machine is shared: compare a method with dlib's predictor in the same run).

    python benchmarks/bench_landmarks.py [--faces 10] [--repeats 5] [--model FILE] [--only eyes,registration]
    python benchmarks/bench_landmarks.py --only eyes,registration --against ../base10 [--rounds 3]

``--only`` keeps the rows whose group is named (``detect``: dlib's detector and predictor and the
PDM projection; ``registration``; ``eyes``); the detector alone takes most of a full run.
``--against TREE`` is a same-run A/B: the benchmark runs ``--rounds`` times alternately with the
``facegeo`` of ``TREE`` (another checkout, first on ``PYTHONPATH``) and with this one, each in its
own process, and prints every row's median over the rounds for both and their ratio.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from facegeo.fileio import write_report  # noqa: E402

GROUPS = {"detect": ("dlib HOG detect", "dlib 68-point predictor", "PDM projection"),
          "registration": ("registration (refine, search r=4)", "registration (refine, no search)",
                           "registration (from box, r=10)"),
          "eyes": ("eye centres (both eyes)", "eye centres, gate off (A/B)"),
          "mediapipe": ("MediaPipe detect",)}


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


def _groups(text: str) -> set:
    names = {g.strip() for g in text.split(",") if g.strip()}
    if not names or names - set(GROUPS):
        raise SystemExit(f"--only: expected a comma-separated subset of {', '.join(GROUPS)}, got {text!r}")
    return names


def _rows(args) -> dict:
    """Row name -> list of per-face ``(wall, cpu)`` medians, for the groups asked for."""
    import cv2

    from eval_occlusion import dlib_box, dlib_points, rendered, truth_box
    from facegeo.landmarks.detect import detect_faces
    from facegeo.localize.eyes import default_eye_model, locate_eye_centres
    from facegeo.localize.occluders import occlude
    from facegeo.localize.register import RegistrationParams, load_landmark_model, register
    from facegeo.localize.training import default_model

    cv2.setNumThreads(1)
    if args.only:
        groups = _groups(args.only)
    else:
        groups = set(GROUPS) if args.mediapipe else set(GROUPS) - {"mediapipe"}
    model = load_landmark_model(args.model) if args.model else default_model(progress=print)
    default_eye_model()
    faces = rendered(range(8000, 8000 + args.faces))
    rows = {k: [] for g in GROUPS if g in groups for k in GROUPS[g]}
    bare = default_eye_model().with_params(gate_ratio=float("inf"), gate_radius=float("inf"))
    p4, p0 = RegistrationParams(radius=4.0), RegistrationParams(radius=0.0)
    for name, img, lm in faces:
        img, _, _ = occlude(img, lm, "hand", seed=1)
        box = dlib_box(img)
        if box is None:
            lo, hi = lm.min(0), lm.max(0)
            box = np.r_[lo, hi]
        dl = dlib_points(img, box)
        timed = {"dlib HOG detect": lambda: detect_faces(img),
                 "dlib 68-point predictor": lambda: dlib_points(img, box),
                 "PDM projection": lambda: model.pdm.project(dl),
                 "registration (refine, search r=4)": lambda: register(img, model, init=dl, params=p4),
                 "registration (refine, no search)": lambda: register(img, model, init=dl, params=p0),
                 "registration (from box, r=10)": lambda: register(img, model, box=truth_box(lm)),
                 "eye centres (both eyes)": lambda: locate_eye_centres(img, dl),
                 "eye centres, gate off (A/B)": lambda: locate_eye_centres(img, dl, model=bare)}
        if "mediapipe" in groups:
            from facegeo.localize.facedetect import detect_faces_mediapipe

            timed["MediaPipe detect"] = lambda: detect_faces_mediapipe(img)
        for k in rows:
            rows[k].append(_median_ms(timed[k], args.repeats))
    return {k: v for k, v in rows.items() if v}


def _header(args, what: str) -> str:
    load = os.getloadavg()
    return (f"per face, 512 x 512, {args.faces} faces x {args.repeats} runs, median ms {what}"
            f"(load average {load[0]:.1f} / {load[1]:.1f} on {os.cpu_count()} CPUs); goals: registration "
            f"(refine) <= 5 ms, eye centres <= 10 ms")


def _against(args, argv) -> str:
    """The A/B of ``--against``: this script in child processes, alternately on the other tree and this one."""
    here = str(Path(__file__).resolve().parents[1])
    other = str(Path(args.against).resolve())
    if not (Path(other) / "facegeo" / "__init__.py").is_file():
        raise SystemExit(f"--against: {other} holds no facegeo package")
    child = list(argv if argv is not None else sys.argv[1:])
    i = child.index("--against")
    child = child[:i] + child[i + 2:]
    if "--rounds" in child:
        j = child.index("--rounds")
        child = child[:j] + child[j + 2:]
    got = {other: [], here: []}
    load0 = os.getloadavg()
    for _ in range(args.rounds):
        for tree in (other, here):
            env = dict(os.environ, PYTHONPATH=os.pathsep.join([tree, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
            out = subprocess.run([sys.executable, __file__, *child, "--raw"], env=env, capture_output=True,
                                 text=True, check=True).stdout
            got[tree].append({k: tuple(float(x) for x in v.split()) for k, v in
                              (line.split("\t", 1) for line in out.splitlines() if "\t" in line)})
    load1 = os.getloadavg()
    lines = [_header(args, f"over {args.rounds} alternating rounds "),
             f"load average before / after: {load0[0]:.1f} / {load1[0]:.1f}",
             f"A = {other}, B = {here}",
             f"{'':36} {'A wall':>8} {'A CPU':>8} {'B wall':>8} {'B CPU':>8} {'B/A CPU':>8}"]
    for k in got[here][0]:
        a = np.median([r[k] for r in got[other] if k in r], axis=0)
        b = np.median([r[k] for r in got[here]], axis=0)
        lines.append(f"{k:36} {a[0]:8.2f} {a[1]:8.2f} {b[0]:8.2f} {b[1]:8.2f} {b[1] / a[1]:8.2f}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--model", type=Path, default=None, help="landmark model .npz (default: the corpus model)")
    ap.add_argument("--mediapipe", action="store_true", help="also time MediaPipe's detector (imports TensorFlow)")
    ap.add_argument("--only", default=None, help=f"comma-separated row groups: {', '.join(GROUPS)}")
    ap.add_argument("--against", default=None, help="another checkout to time alternately with this one (A/B)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds of --against")
    ap.add_argument("--raw", action="store_true", help=argparse.SUPPRESS)   # for --against: tab-separated rows
    args = ap.parse_args(argv)
    if args.only:
        _groups(args.only)
    if args.against:
        write_report(Path("out/benchmarks") / "bench_landmarks_ab.txt", _against(args, argv))
        return
    rows = _rows(args)
    if args.raw:
        for k, v in rows.items():
            w, c = np.median(np.array(v), axis=0)
            print(f"{k}\t{w} {c}")
        return
    lines = [_header(args, ""), f"{'':36} {'wall':>8} {'CPU':>8}"]
    for k, v in rows.items():
        w, c = np.median(np.array(v), axis=0)
        lines.append(f"{k:36} {w:8.2f} {c:8.2f} ms")
    write_report(Path("out/benchmarks") / "bench_landmarks.txt", "\n".join(lines))


if __name__ == "__main__":
    main()
