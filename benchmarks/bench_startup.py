"""Cold-process start-up of ``facegeo transfer`` on a 360x288 pair (issue 14 goal: <= 3 s wall).

    .venv/bin/python benchmarks/bench_startup.py [--repeats 3] [--frames 2388 4116] [--model corpus]
                                                 [--compare-tree ../main]

Two frames of ``../shared/data/video/franck.webm`` (decoded sequentially with cv2.VideoCapture,
cached as PNG in ``$TMPDIR/facegeo_bench_startup``) are transferred (``--part mouth``) by fresh
``python -m facegeo transfer`` processes, twice over: with the built-in detector, and with the
landmarks given (``--target-landmarks/--reference-landmarks``, the ones the detector run wrote);
the detected case also with ``$FACEGEO_DETECT_INLINE=1`` (dlib loaded and run in the command's
own process instead of a second process beside the imports and model loading), and the ratios
of both to the landmarks-given run.
For each it prints the median wall and CPU time (user + system; on a machine shared with other
jobs the wall time is mostly waiting) of ``--repeats`` cold processes, the median of each stage
the command reports on stderr (``[transfer] stages``: image reading, detector loading, detection,
model loading, then the stages :func:`facegeo.apps.transfer.transfer` times), the rest (interpreter
start, imports before the command runs, exit), and from one more run under ``python -X importtime``
the imports that cost most (cumulative, all of them, also those made lazily inside a stage).

``--compare-tree DIR`` also times another checkout's ``facegeo`` (first on ``PYTHONPATH``) on the
same commands, alternating with this one run by run, wall and CPU only (an older command may
print no stages).

Last, what a cache of the models on disk would give (``--model corpus`` only; facegeo has no such
cache yet): cold processes time ``resolve_model("corpus")`` (reads the 512 corpus meshes, then
``Corpus.expression_models()``) against :func:`facegeo.models.load_model` of the same models
written once by :func:`facegeo.models.save_model`.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_S = 3.0


def cached_frames(video: Path, frames, folder: Path) -> list[Path]:
    """PNG files of ``frames`` (0-based, decoded sequentially) of ``video``, decoded once into ``folder``."""
    import cv2

    paths = [folder / f"{video.stem}_{n}.png" for n in frames]
    if all(p.is_file() for p in paths):
        return paths
    folder.mkdir(parents=True, exist_ok=True)
    want = {n: p for n, p in zip(frames, paths)}
    cap = cv2.VideoCapture(str(video))
    index = 0
    while want and index <= max(frames):
        ok, frame = cap.read()
        if not ok:
            break
        if index in want:
            cv2.imwrite(str(want.pop(index)), frame)
        index += 1
    cap.release()
    if want:
        raise SystemExit(f"{video}: could not decode frame(s) {sorted(want)} (the video has {index})")
    return paths


def parse_stages(stderr: str) -> dict:
    """Stage -> seconds from the ``[transfer] stages (s): name t, ...`` line."""
    for line in stderr.splitlines():
        if line.startswith("[transfer] stages (s):"):
            items = line.split(":", 1)[1].split(",")
            return {k: float(v) for k, v in (item.split() for item in items)}
    raise SystemExit("no '[transfer] stages' line on stderr:\n" + stderr[-3000:])


def parse_importtime(stderr: str) -> list:
    """``[(cumulative s, module)]`` of the top-level imports in ``python -X importtime`` output, largest first."""
    rows = []
    for line in stderr.splitlines():
        if not line.startswith("import time:") or "[us]" in line:
            continue
        _, cumulative, name = line[len("import time:"):].split("|")
        if not name[1:].startswith(" "):          # nested imports are indented under their parent
            rows.append((int(cumulative) / 1e6, name.strip()))
    return sorted(rows, reverse=True)


def run_once(cmd, env, importtime: bool = False):
    """``(wall s, CPU s (user + system), stderr)`` of one cold process."""
    full = [sys.executable, *(["-X", "importtime"] if importtime else []), "-m", "facegeo", *cmd]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # from a neutral folder: ``-m`` puts the working directory first on sys.path, which would
    # shadow PYTHONPATH's checkout (and make --compare-tree time this checkout twice)
    proc = subprocess.run(full, env=env, capture_output=True, text=True, cwd=tempfile.gettempdir())
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(full)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return wall, after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime, proc.stderr


def measure(label: str, cmd, env, repeats: int) -> dict:
    walls, cpus, stages = [], [], []
    for _ in range(repeats):
        wall, cpu, err = run_once(cmd, env)
        walls.append(wall)
        cpus.append(cpu)
        stages.append(parse_stages(err))
    _, _, err = run_once(cmd, env, importtime=True)
    imports = parse_importtime(err)
    wall = statistics.median(walls)
    med = {k: statistics.median(s[k] for s in stages) for k in stages[0]}
    print(f"\n## {label}: wall {wall:.2f} s (median of {repeats}; runs {', '.join(f'{w:.2f}' for w in walls)}; "
          f"goal {GOAL_S:.0f} s: {'met' if wall <= GOAL_S else 'NOT met'}); CPU (user + system) "
          f"{statistics.median(cpus):.2f} s: the wall time of an idle machine, roughly")
    print(f"  {'outside the stages (interpreter, imports before run, exit)':58s} {wall - sum(med.values()):6.2f} s")
    for k, v in med.items():
        print(f"  {k:58s} {v:6.2f} s")
    total = sum(t for t, _ in imports)
    print(f"  imports under -X importtime (one run; includes lazy imports inside the stages): {total:.2f} s; largest:")
    for t, name in imports[:8]:
        print(f"    {name:56s} {t:6.2f} s")
    return {"wall": wall, "cpu": statistics.median(cpus), "stages": med, "imports": total}


def cache_figure(env, folder: Path) -> None:
    """Cold ``resolve_model("corpus")`` vs a cold ``load_model`` of the same models saved as ``.npz``."""
    cache = folder / "expression_models.npz"
    build = ("from facegeo.cli._common import resolve_model; from facegeo.models import save_model; "
             f"m, f, d = resolve_model('corpus'); save_model({str(cache)!r}, m, faces=f, landmarks=d)")
    subprocess.run([sys.executable, "-c", build], env=env, check=True)
    timed = ("import time; t, c = time.perf_counter(), time.process_time(); {stmt}; "
             "print(f'{{time.perf_counter() - t:.2f}} wall {{time.process_time() - c:.2f}} CPU')")
    cases = {"resolve_model('corpus') (meshes + expression_models)":
             "from facegeo.cli._common import resolve_model; resolve_model('corpus')",
             f"load_model of the saved .npz ({cache.stat().st_size / 2**20:.0f} MiB)":
             f"from facegeo.models import load_model; load_model({str(cache)!r}, with_topology=True)"}
    print("\n## models: now vs a cache on disk (cold process each, 2 runs)")
    for label, stmt in cases.items():
        runs = [subprocess.run([sys.executable, "-c", timed.format(stmt=stmt)], env=env, check=True,
                               capture_output=True, text=True).stdout.strip() for _ in range(2)]
        print(f"  {label:58s} {' / '.join(runs)} s")
    cache.unlink()


def compare(cmds: dict, env, other: Path, repeats: int) -> None:
    """Median wall / CPU of each command with this checkout and with ``other``, alternating runs."""
    here = env["PYTHONPATH"]
    env_other = dict(env, PYTHONPATH=os.pathsep.join([str(other.resolve()), os.environ.get("PYTHONPATH", "")]))
    print(f"\n## this checkout vs {other} (alternating cold runs, median of {repeats})")
    for label, cmd in cmds.items():
        times = {"this": [], "other": []}
        for _ in range(repeats):
            for key, e in (("other", env_other), ("this", dict(env, PYTHONPATH=here))):
                wall, cpu, _ = run_once(cmd, e)
                times[key].append((wall, cpu))
        row = {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v)) for k, v in times.items()}
        print(f"  {label:22s} {other}: wall {row['other'][0]:.2f} s, CPU {row['other'][1]:.2f} s;  "
              f"this: wall {row['this'][0]:.2f} s, CPU {row['this'][1]:.2f} s")


def main(argv=None) -> int:
    from facegeo.paths import shared_data_dir

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="cold processes per case (median)")
    ap.add_argument("--frames", type=int, nargs=2, default=(2388, 4116), metavar=("TARGET", "REFERENCE"))
    ap.add_argument("--model", default="corpus")
    ap.add_argument("--compare-tree", type=Path, metavar="DIR", help="another checkout to time alongside")
    args = ap.parse_args(argv)
    data = shared_data_dir()
    if data is None or not (data / "video" / "franck.webm").is_file():
        raise SystemExit("../shared/data/video/franck.webm not found (set FACEGEO_DATA)")
    folder = Path(tempfile.gettempdir()) / "facegeo_bench_startup"
    target, reference = cached_frames(data / "video" / "franck.webm", args.frames, folder)
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.png"
        base = ["transfer", str(target), str(reference), "--part", "mouth", "-o", str(out), "--model", args.model]
        print(f"cold `facegeo transfer` on franck frames {args.frames[0]} <- {args.frames[1]} (360x288), "
              f"--model {args.model}; python {sys.executable}; {os.cpu_count()} CPUs, load average "
              f"{os.getloadavg()[0]:.1f}")
        detected = measure("landmarks detected", base, env, args.repeats)
        inline = measure("landmarks detected, in this process ($FACEGEO_DETECT_INLINE=1)", base,
                         dict(env, FACEGEO_DETECT_INLINE="1"), args.repeats)
        lt = Path(tmp) / "target.pts"
        lr = Path(tmp) / "reference.pts"
        lt.write_bytes((Path(tmp) / "out_target_landmarks.pts").read_bytes())
        lr.write_bytes((Path(tmp) / "out_reference_landmarks.pts").read_bytes())
        given = [*base, "--target-landmarks", str(lt), "--reference-landmarks", str(lr)]
        given_row = measure("landmarks given", given, env, args.repeats)
        print(f"\n## ratios to the landmarks-given run (same invocation, load average now "
              f"{os.getloadavg()[0]:.1f}): detected {detected['wall'] / given_row['wall']:.2f}x wall, "
              f"{detected['cpu'] / given_row['cpu']:.2f}x CPU; detected in this process "
              f"{inline['wall'] / given_row['wall']:.2f}x wall, {inline['cpu'] / given_row['cpu']:.2f}x CPU")
        if args.compare_tree:
            compare({"landmarks detected": base, "landmarks given": given}, env, args.compare_tree, args.repeats)
    if args.model == "corpus":
        cache_figure(env, folder)
    return 0


if __name__ == "__main__":
    sys.exit(main())
