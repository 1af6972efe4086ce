"""Run the benchmarks and write their figures, with the machine they came from, to docs/results.md.

    python benchmarks/results.py [--set quick|full] [--only NAME ...] [--output docs/results.md]

Each benchmark runs in its own subprocess (one GL platform per process), one after the other, with
``OPENBLAS_NUM_THREADS=1``. The report starts with the date (UTC), the git commit, the machine
(CPU model, cores, memory) and the versions of the stack, and gives per benchmark its command, its
wall time, the 1-minute load average before and after it (timings on a shared machine move with
its load) and what it printed. ``quick`` (default, about 3-6 minutes on 2 cores) holds the speed
benchmarks; ``full`` adds the fit evaluations (about 40 minutes more). The README cites this file.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# name -> (arguments after the script, which set)
BENCHMARKS = {
    "bench_raster": (["--repeats", "10"], "quick"),
    "bench_flow": (["--repeats", "10"], "quick"),
    "bench_fit": (["--repeats", "20"], "quick"),
    "bench_transfer": (["--repeats", "5"], "quick"),
    "bench_eos": (["--repeats", "5"], "quick"),
    "eval_fit": ([], "full"),
    "fit_in_sample": ([], "full"),
    "bound_flow_oracle": ([], "full"),
}
PACKAGES = ("numpy", "scipy", "opencv-contrib-python-headless", "pyrender", "PyOpenGL", "trimesh",
            "pyvista", "dlib-bin", "eos-py", "scikit-learn", "dask")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gib() -> str:
    try:
        kb = int(next(l for l in Path("/proc/meminfo").read_text().splitlines() if l.startswith("MemTotal")).split()[1])
        return f"{kb / 2 ** 20:.0f} GiB"
    except (OSError, StopIteration, ValueError):
        return "?"


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True).stdout.strip()
        return out + (" (with uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def header() -> list[str]:
    """Markdown lines: date, commit, machine, versions."""
    versions = []
    for name in PACKAGES:
        try:
            versions.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            pass
    return ["# facegeo benchmark results", "",
            f"- date: {dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC; commit {_commit()}",
            f"- machine: {_cpu_model()}, {os.cpu_count()} cores, {_memory_gib()}, {platform.platform()}",
            f"- Python {platform.python_version()}; " + ", ".join(versions),
            "- written by `python benchmarks/results.py`; each benchmark's own docstring says what it measures", ""]


def run_one(name: str, args: list[str]) -> list[str]:
    """Run ``benchmarks/<name>.py args`` and return its markdown section."""
    cmd = [sys.executable, str(ROOT / "benchmarks" / f"{name}.py"), *args]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    shown = " ".join(["python", f"benchmarks/{name}.py", *args])
    status = "ok" if proc.returncode == 0 else f"FAILED (exit {proc.returncode})"
    body = proc.stdout.strip() or "(no output)"
    if proc.returncode != 0:
        body += "\n" + proc.stderr.strip()[-3000:]
    print(f"[results] {name}: {status}, {wall:.0f} s", file=sys.stderr)
    return [f"## {name}", "", f"`{shown}`: {status}, {wall:.0f} s wall, load average {load0:.2f} -> {load1:.2f}",
            "", "```", body, "```", ""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", choices=("quick", "full"), default="quick")
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), default=None)
    ap.add_argument("--output", type=Path, default=ROOT / "docs" / "results.md")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from facegeo.fileio import write_report

    names = args.only or [n for n, (_, s) in BENCHMARKS.items() if s == "quick" or args.set == "full"]
    lines = header()
    failed = 0
    for name in names:
        section = run_one(name, BENCHMARKS[name][0])
        failed += "FAILED" in section[2]
        lines += section
    write_report(args.output, "\n".join(lines), echo=False)
    print(f"[results] wrote {args.output}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
