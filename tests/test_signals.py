"""Signals and stale temporaries (issue 14, item 7): SIGTERM is handled like SIGINT (a message,
exit status 143, no temporary left); SIGKILL in the middle of a large write leaves nothing a user
would take for a result; leftovers of a killed run are swept.

The children run the real ``facegeo`` dispatcher (:func:`facegeo.cli.main`) with the ``render``
command's ``run`` replaced by a slow writer through :func:`facegeo.fileio.atomic_open`, so the
signal lands, deterministically, in the middle of a write.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from facegeo.fileio import STALE_SECONDS, _open_unnamed, atomic_open, sweep_stale_temporaries

CHILD = r"""
import sys, time
import facegeo.cli.render as command
from facegeo.cli import main
from facegeo.fileio import atomic_open

def slow_run(args):
    with atomic_open(args.output) as fh:
        for i in range(10000):           # up to 640 MB, 64 kB at a time, 1 ms apart
            fh.write(b"x" * 65536)
            if i == 20:
                print("writing", flush=True)
            time.sleep(0.001)
    return 0

command.run = slow_run
sys.exit(main(["render", "id02", "-o", sys.argv[1]]))
"""


def _o_tmpfile(folder: Path) -> bool:
    fd = _open_unnamed(folder)
    if fd is None:
        return False
    os.close(fd)
    return True


def _start(out: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]), OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env, text=True)
    line = proc.stdout.readline()
    assert line.strip() == "writing", (line, proc.stderr.read() if proc.poll() is not None else "")
    return proc


@pytest.mark.parametrize("sig,status,word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_signal_mid_write_leaves_old_output_and_no_temporary(tmp_path, sig, status, word):
    out = tmp_path / "o.png"
    out.write_bytes(b"the previous result")
    proc = _start(out)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert word in err and "Traceback" not in err, err
    assert out.read_bytes() == b"the previous result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.png"]


def test_sigterm_mid_write_of_a_new_output_leaves_nothing(tmp_path):
    out = tmp_path / "new.png"
    proc = _start(out)
    proc.terminate()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "terminated" in err, err
    assert list(tmp_path.iterdir()) == []


def test_sigkill_mid_write_leaves_no_output(tmp_path):
    """SIGKILL cannot be handled: no file with the output's name, and with O_TMPFILE no temporary
    either; without it, the temporary is hidden (a dot name) and swept by the next write."""
    out = tmp_path / "big.png"
    proc = _start(out)
    time.sleep(0.2)               # well into the write (> 1 MB)
    proc.kill()
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()
    left = sorted(p.name for p in tmp_path.iterdir())
    if _o_tmpfile(tmp_path):
        assert left == []
    else:
        assert all(n.startswith(".big.png.") and n.endswith(".tmp") for n in left), left


def test_stale_temporaries_are_swept_and_live_ones_kept(tmp_path):
    out = tmp_path / "r.png"
    stale = tmp_path / ".r.png.dead1234.tmp"
    live = tmp_path / ".r.png.live5678.tmp"
    other = tmp_path / ".other.png.dead1234.tmp"
    for p in (stale, live, other):
        p.write_bytes(b"partial")
    old = time.time() - 10 * STALE_SECONDS
    os.utime(stale, (old, old))
    os.utime(other, (old, old))
    with atomic_open(out) as fh:
        fh.write(b"new")
    assert out.read_bytes() == b"new"
    assert not stale.exists()
    assert live.exists()          # may belong to a concurrent writer
    assert other.exists()         # another target's: left to that target's next write
    assert sweep_stale_temporaries(tmp_path / "other.png") == [other]


def test_sweep_takes_glob_characters_literally(tmp_path):
    target = tmp_path / "a[1].png"
    tmp = tmp_path / ".a[1].png.0000.tmp"
    decoy = tmp_path / ".a1.png.0000.tmp"
    for p in (tmp, decoy):
        p.write_bytes(b"x")
        os.utime(p, (0, 0))
    assert sweep_stale_temporaries(target) == [tmp]
    assert decoy.exists()


@pytest.mark.parametrize("unnamed", [True, False], ids=["O_TMPFILE", "named-temporary"])
def test_both_write_paths_give_the_same_file_and_mode(tmp_path, monkeypatch, unnamed):
    import facegeo.fileio

    if unnamed and not _o_tmpfile(tmp_path):
        pytest.skip("no O_TMPFILE on this filesystem")
    if not unnamed:
        monkeypatch.setattr(facegeo.fileio, "_open_unnamed", lambda folder: None)
    out = tmp_path / "t.txt"
    mask = os.umask(0o027)
    try:
        with atomic_open(out, "w") as fh:
            fh.write("héllo")
    finally:
        os.umask(mask)
    assert out.read_text(encoding="utf-8") == "héllo"
    assert (out.stat().st_mode & 0o777) == 0o640
    with pytest.raises(RuntimeError):
        with atomic_open(out, "w") as fh:
            fh.write("half")
            raise RuntimeError("stop")
    assert out.read_text(encoding="utf-8") == "héllo"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.txt"]
