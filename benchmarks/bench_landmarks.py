"""Speed per face at 512 x 512: detection, dlib's predictor, the PDM projection, sparse registration, eye centres.

Faces: renders of unseen identities (seeds 8000+, as ``eval_occlusion.py``'s test set) at 512 px
with a hand occluder. Times are medians over the faces and ``--repeats`` runs each, wall-clock and
this process's CPU time, single-threaded OpenCV; the load average is printed beside them (the
machine is shared: compare a method with dlib's predictor in the same run).

    python benchmarks/bench_landmarks.py [--faces 10] [--repeats 5] [--model FILE] [--only eyes,registration]
    python benchmarks/bench_landmarks.py --only eyes,registration --against ../base10 [--rounds 3]

``--only`` keeps the rows whose group is named (``detect``: dlib's detector and predictor and the
PDM projection; ``registration``; ``eyes``); the detector alone takes most of a full run.
``--against TREE`` is a same-run A/B of the ``facegeo`` of ``TREE`` (another checkout, put first on
``PYTHONPATH``) against this one: two worker processes, one per tree, prepare the same faces and
then time face after face in turn (A then B, then B then A, ...; ``--rounds`` passes), so both see
the same load; it prints every row's median for both, the median of the per-face CPU ratios
B / A (the figure that survives a loaded machine) and on how many faces the two trees' results
are the same to the bit.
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


def _row_names(args) -> list:
    """The rows of the groups asked for (all but MediaPipe's unless ``--mediapipe``), in table order."""
    if args.only:
        groups = _groups(args.only)
    else:
        groups = set(GROUPS) if args.mediapipe else set(GROUPS) - {"mediapipe"}
    return [k for g in GROUPS if g in groups for k in GROUPS[g]]


def _prepare(args):
    """``(rows, faces)``: the row names asked for, and per face a dict row -> function to time."""
    import cv2

    from eval_occlusion import dlib_box, dlib_points, rendered, truth_box
    from facegeo.landmarks.detect import detect_faces
    from facegeo.localize.eyes import default_eye_model, locate_eye_centres
    from facegeo.localize.occluders import occlude
    from facegeo.localize.register import RegistrationParams, load_landmark_model, register
    from facegeo.localize.training import default_model

    cv2.setNumThreads(1)
    rows = _row_names(args)
    model = load_landmark_model(args.model) if args.model else default_model(progress=None if args.raw else print)
    default_eye_model()
    bare = default_eye_model().with_params(gate_ratio=float("inf"), gate_radius=float("inf"))
    p4, p0 = RegistrationParams(radius=4.0), RegistrationParams(radius=0.0)
    faces = []
    for name, img, lm in rendered(range(8000, 8000 + args.faces)):
        img, _, _ = occlude(img, lm, "hand", seed=1)
        box = dlib_box(img)
        if box is None:
            lo, hi = lm.min(0), lm.max(0)
            box = np.r_[lo, hi]
        dl = dlib_points(img, box)
        timed = {"dlib HOG detect": lambda img=img: detect_faces(img),
                 "dlib 68-point predictor": lambda img=img, box=box: dlib_points(img, box),
                 "PDM projection": lambda dl=dl: model.pdm.project(dl),
                 "registration (refine, search r=4)": lambda img=img, dl=dl: register(img, model, init=dl, params=p4),
                 "registration (refine, no search)": lambda img=img, dl=dl: register(img, model, init=dl, params=p0),
                 "registration (from box, r=10)": lambda img=img, lm=lm: register(img, model, box=truth_box(lm)),
                 "eye centres (both eyes)": lambda img=img, dl=dl: locate_eye_centres(img, dl),
                 "eye centres, gate off (A/B)": lambda img=img, dl=dl: locate_eye_centres(img, dl, model=bare)}
        if "MediaPipe detect" in rows:
            from facegeo.localize.facedetect import detect_faces_mediapipe

            timed["MediaPipe detect"] = lambda img=img: detect_faces_mediapipe(img)
        faces.append(timed)
    return rows, faces


def _rows(args) -> dict:
    """Row name -> list of per-face ``(wall, cpu)`` medians, for the groups asked for."""
    rows, faces = _prepare(args)
    return {k: [_median_ms(f[k], args.repeats) for f in faces] for k in rows}


def _digest(result) -> str:
    """A hash of every array in a result (a tuple, a dataclass or an array), to the bit."""
    import dataclasses
    import hashlib

    if dataclasses.is_dataclass(result):
        result = [getattr(result, f.name) for f in dataclasses.fields(result)]
    h = hashlib.sha1()
    for v in result if isinstance(result, (tuple, list)) else [result]:
        a = np.ascontiguousarray(v)
        h.update(str((a.dtype, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def _serve(args):
    """Worker of ``--against``: prepare the faces, say how many rows and faces, then answer each
    line ``ROW_INDEX FACE_INDEX`` with that face's ``wall cpu`` medians (ms) and a digest of its
    result."""
    rows, faces = _prepare(args)
    print(f"ready {len(rows)} {len(faces)}", flush=True)
    for line in sys.stdin:
        k, i = (int(v) for v in line.split())
        w, c = _median_ms(faces[i][rows[k]], args.repeats)
        print(f"{w} {c} {_digest(faces[i][rows[k]]())}", flush=True)


def _header(args, what: str) -> str:
    load = os.getloadavg()
    return (f"per face, 512 x 512, {args.faces} faces x {args.repeats} runs, median ms {what}"
            f"(load average {load[0]:.1f} / {load[1]:.1f} on {os.cpu_count()} CPUs); goals: registration "
            f"(refine) <= 5 ms, eye centres <= 10 ms")


def _against(args, argv) -> str:
    """The A/B of ``--against`` (module docstring)."""
    here = str(Path(__file__).resolve().parents[1])
    other = str(Path(args.against).resolve())
    if not (Path(other) / "facegeo" / "__init__.py").is_file():
        raise SystemExit(f"--against: {other} holds no facegeo package")
    child = list(argv if argv is not None else sys.argv[1:])
    for opt in ("--against", "--rounds"):
        if opt in child:
            i = child.index(opt)
            del child[i:i + 2]
    workers = []
    for tree in (other, here):
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(v for v in (tree, os.environ.get("PYTHONPATH")) if v))
        workers.append(subprocess.Popen([sys.executable, __file__, *child, "--raw", "--serve"], env=env, text=True,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE))
    try:
        sizes = []
        for w in workers:
            head = w.stdout.readline().split()
            if not head or head[0] != "ready":
                raise SystemExit("--against: a worker failed to start (run it without --against to see why)")
            sizes.append((int(head[1]), int(head[2])))
        if sizes[0] != sizes[1]:
            raise SystemExit(f"--against: the trees time different rows or faces: {sizes}")
        n_rows, n_faces = sizes[0]
        got = np.zeros((2, n_rows, args.rounds * n_faces, 2))
        same = np.ones((n_rows, args.rounds * n_faces), bool)
        digests = [[None] * (args.rounds * n_faces) for _ in range(n_rows)]
        load0 = os.getloadavg()
        for r in range(args.rounds):
            for i in range(n_faces):
                for k in range(n_rows):
                    for j in ((0, 1) if (r + i + k) % 2 == 0 else (1, 0)):
                        workers[j].stdin.write(f"{k} {i}\n")
                        workers[j].stdin.flush()
                        w, c, d = workers[j].stdout.readline().split()
                        got[j, k, r * n_faces + i] = float(w), float(c)
                        if digests[k][r * n_faces + i] is None:
                            digests[k][r * n_faces + i] = d
                        else:
                            same[k, r * n_faces + i] = digests[k][r * n_faces + i] == d
        load1 = os.getloadavg()
    finally:
        for w in workers:
            w.stdin.close()
            w.wait()
    rows = _row_names(args)
    lines = [_header(args, f"x {args.rounds} rounds, A and B in turn "),
             f"load average before / after: {load0[0]:.1f} / {load1[0]:.1f}",
             f"A = {other}, B = {here}",
             f"{'':36} {'A wall':>8} {'A CPU':>8} {'B wall':>8} {'B CPU':>8} {'B/A CPU':>8}  same result"]
    for k, name in enumerate(rows):
        a, b = np.median(got[0, k], axis=0), np.median(got[1, k], axis=0)
        ratio = float(np.median(got[1, k, :, 1] / got[0, k, :, 1]))
        lines.append(f"{name:36} {a[0]:8.2f} {a[1]:8.2f} {b[0]:8.2f} {b[1]:8.2f} {ratio:8.2f}  "
                     f"{int(same[k].sum())}/{same.shape[1]}")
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
    ap.add_argument("--raw", action="store_true", help=argparse.SUPPRESS)     # workers of --against
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.only:
        _groups(args.only)
    if args.serve:
        _serve(args)
        return
    if args.against:
        write_report(Path("out/benchmarks") / "bench_landmarks_ab.txt", _against(args, argv))
        return
    rows = _rows(args)
    lines = [_header(args, ""), f"{'':36} {'wall':>8} {'CPU':>8}"]
    for k, v in rows.items():
        w, c = np.median(np.array(v), axis=0)
        lines.append(f"{k:36} {w:8.2f} {c:8.2f} ms")
    write_report(Path("out/benchmarks") / "bench_landmarks.txt", "\n".join(lines))


if __name__ == "__main__":
    main()
