"""facegeo.batch: manifests and keys, serial vs Dask LocalCluster vs a separately started cluster,
failures recorded, resume, SIGINT and a killed worker (issue 18)."""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from facegeo.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent


# -- a test kind: slow, two outputs written apart (so an interrupt can fall between them) -------
def _slow_item(item, out, ctx, options):
    text = Path(item["value"]).read_text()
    with open(options["log"], "a") as fh:  # one line per start: which items ran, how often
        fh.write(f"{Path(item['value']).name} {os.getpid()}\n")
    mark = options.get("kill_mark")
    if mark and Path(item["value"]).name == "v03.txt" and not Path(mark).exists():
        Path(mark).write_text("killed once")
        os.kill(os.getpid(), signal.SIGKILL)  # the worker process dies in the middle of the item
    if text.startswith("bad"):
        raise InputError(f"{item['value']}: bad content")
    out.write_bytes("part1.txt", text.encode())
    time.sleep(options["sleep"])
    out.write_bytes("result.txt", text[::-1].encode())
    return {"length": len(text), "upper": text.upper()}


def _slow_kind():
    from facegeo.batch.items import ItemKind

    return ItemKind("slow", fields=("value",), required=("value",), files=("value",), run=_slow_item,
                    options={"log": None, "sleep": 0.0, "kill_mark": None}, glob_field="value")


def _values(folder, n, bad=()):
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        (folder / f"v{i:02d}.txt").write_text(("bad" if i in bad else "value") + f" number {i}")
    return sorted(str(p) for p in folder.glob("v*.txt"))


def batch_main(values_dir, outdir, log, workers, sleep):
    """Entry of the SIGINT test's subprocess."""
    from facegeo.batch import read_manifest, run_batch

    kind = _slow_kind()
    try:
        run_batch(kind, read_manifest(values_dir, kind), outdir, workers=workers, progress=False,
                  options={"log": log, "sleep": sleep})
    except KeyboardInterrupt:
        sys.exit(130)


def _log(path):
    p = Path(path)
    return [ln.split()[0] for ln in p.read_text().splitlines()] if p.exists() else []


def _check_outputs(outdir):
    """Every item folder: no temporaries; a done marker's outputs all match their hashes."""
    from facegeo.batch.engine import DONE, read_marker

    for folder in (Path(outdir) / "items").iterdir():
        assert not [p for p in folder.iterdir() if p.name.endswith(".tmp")], folder
        if (folder / DONE).exists():
            m = read_marker(folder)
            assert m is not None and m["row"]["status"] == "done", folder
            assert set(m["outputs"]) == {"part1.txt", "result.txt"}


# -- fixtures: rendered pairs (transfer) and their targets (fit) --------------------------------
@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    pytest.importorskip("distributed")
    pytest.importorskip("pyarrow")
    from facegeo.batch.samples import write_rendered_pairs

    folder = tmp_path_factory.mktemp("pairs")
    try:
        return write_rendered_pairs(folder, 3, size=256)
    except Exception as exc:  # noqa: BLE001
        from facegeo.errors import BackendError

        if isinstance(exc, BackendError):
            pytest.skip(f"no offscreen GL backend: {exc}")
        raise


@pytest.fixture(scope="module")
def fit_manifest(pairs):
    from facegeo.batch.manifest import read_manifest
    from facegeo.batch.samples import write_manifest

    rows = read_manifest(pairs, "transfer")
    fit_rows = [{"image": r[role], "landmarks": r[f"{role}_landmarks"]}
                for r in rows for role in ("target", "reference")]
    fit_rows.append({"image": rows[0]["target"], "landmarks": rows[0]["target_landmarks"],  # a joint fit
                     "reference": rows[0]["reference"], "reference_landmarks": rows[0]["reference_landmarks"]})
    corrupt = pairs.parent / "corrupt.png"
    corrupt.write_bytes(b"\x89PNG\r\n\x1a\n" + b"not really a png" * 10)
    fit_rows.append({"image": str(corrupt), "landmarks": fit_rows[0]["landmarks"]})
    return write_manifest(pairs.parent / "fit.csv", fit_rows,
                          ("image", "landmarks", "reference", "reference_landmarks"))


# -- manifests and keys --------------------------------------------------------------------------
def test_manifest_formats_and_content_keys(tmp_path):
    from facegeo.batch import item_key, read_manifest
    from facegeo.batch.samples import write_manifest

    (tmp_path / "a.png").write_bytes(b"image a")
    (tmp_path / "a.pts").write_bytes(b"landmarks a")
    (tmp_path / "b.png").write_bytes(b"image b")
    csv_items = read_manifest(write_manifest(tmp_path / "m.csv", [{"image": "a.png", "landmarks": "a.pts"},
                                                                   {"image": "b.png"}], ("image", "landmarks")), "fit")
    (tmp_path / "m.jsonl").write_text('{"image": "a.png", "landmarks": "a.pts"}\n\n{"image": "b.png"}\n')
    assert read_manifest(tmp_path / "m.jsonl", "fit") == csv_items
    assert read_manifest(str(tmp_path / "*.png"), "fit") == csv_items  # a.pts beside a.png: its landmarks
    assert csv_items[0]["image"] == str(tmp_path / "a.png")
    opts = {"corpus": None}
    k = [item_key("fit", it, opts) for it in csv_items]
    assert k[0] != k[1] and len(k[0]) == 24
    (tmp_path / "sub").mkdir()
    os.replace(tmp_path / "b.png", tmp_path / "sub" / "moved.png")  # moved: same bytes, same key
    assert item_key("fit", {"image": str(tmp_path / "sub" / "moved.png")}, opts) == k[1]
    (tmp_path / "sub" / "moved.png").write_bytes(b"image b!")  # edited: new key
    assert item_key("fit", {"image": str(tmp_path / "sub" / "moved.png")}, opts) != k[1]
    assert item_key("fit", csv_items[0], {"corpus": "other"}) != k[0]  # options enter the key
    with pytest.raises(InputError, match="unknown column"):
        read_manifest(write_manifest(tmp_path / "x.csv", [{"imgae": "a.png"}], ("imgae",)), "fit")
    with pytest.raises(InputError, match="no reference"):
        read_manifest(write_manifest(tmp_path / "y.csv", [{"target": "a.png"}], ("target",)), "transfer")
    with pytest.raises(InputError, match="not a folder glob"):
        read_manifest(str(tmp_path / "*.png"), "transfer")
    for name in ("edit-video", "morph"):  # the kinds exist now: another kind's manifest is refused by its columns
        with pytest.raises(InputError, match="unknown column"):
            read_manifest(tmp_path / "m.csv", name)


def test_import_facegeo_batch_stays_light():
    code = ("import sys, facegeo, facegeo.batch, facegeo.cli.batch; "
            "print(sorted(m for m in ('dask', 'distributed', 'pandas', 'pyarrow', 'tqdm', 'cv2') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.stdout.strip() == "[]"


# -- serial vs LocalCluster, failures, resume ------------------------------------------------------
@pytest.mark.gl   # rendered inputs
def test_transfer_serial_equals_local_cluster_and_corrupt_input_is_recorded(pairs, tmp_path):
    import pandas as pd

    from facegeo.batch import read_manifest, run_batch, stable_columns
    from facegeo.batch.samples import write_manifest

    items = read_manifest(pairs, "transfer")[:2]
    bad = tmp_path / "truncated.png"
    bad.write_bytes(Path(items[0]["target"]).read_bytes()[:200])  # a cut-off PNG
    items.append({**items[1], "target": str(bad)})
    manifest = write_manifest(tmp_path / "m.csv", items, ("target", "reference", "part", "target_landmarks",
                                                          "reference_landmarks"))
    items = read_manifest(manifest, "transfer")
    serial = run_batch("transfer", items, tmp_path / "serial", workers=0, progress=False)
    cluster = run_batch("transfer", items, tmp_path / "cluster", workers=2, progress=False)
    assert [r["status"] for r in serial.rows] == ["done", "done", "failed"]
    assert "truncated.png" in serial.rows[2]["error"] and serial.rows[2]["error"].startswith("InputError")
    assert stable_columns(serial.rows) == stable_columns(cluster.rows)
    assert serial.rows[0]["result_sha256"] != serial.rows[1]["result_sha256"]
    assert all(r["context_loads"] == 1 for r in cluster.rows if r["status"] == "done")  # models once per worker
    assert {r["worker"] for r in serial.rows} == {f"{socket.gethostname()}:{os.getpid()}"}
    for res, d in ((serial, "serial"), (cluster, "cluster")):
        df = pd.read_parquet(tmp_path / d / "results.parquet")
        assert list(df["status"]) == ["done", "done", "failed"]
        assert np.allclose(df["rms"][:2], [r["rms"] for r in res.rows[:2]], rtol=0, atol=0)
        weights = json.loads(df["weights_target"][0])
        assert set(weights) >= {"neutral", "smile"} and abs(sum(weights.values()) - 1) < 1e-9
        csv = pd.read_csv(tmp_path / d / "results.csv")
        assert list(csv["key"]) == list(df["key"])
    for r in serial.rows[:2]:
        assert (tmp_path / "serial" / "items" / r["key"] / "result.png").stat().st_size > 1000


@pytest.mark.gl   # rendered inputs
def test_fit_resume_recomputes_nothing_and_partial_outputs_do_not_count(fit_manifest, tmp_path):
    from facegeo.batch import read_manifest, run_batch
    from facegeo.batch.engine import DONE

    items = read_manifest(fit_manifest, "fit")
    items.append(dict(items[0]))  # a duplicate line: one key, run once, two rows
    first = run_batch("fit", items, tmp_path, workers=0, progress=False)
    assert [r["status"] for r in first.rows] == ["done"] * 7 + ["failed", "done"]
    assert first.computed == 8 and first.rows[0]["key"] == first.rows[-1]["key"]
    assert all(r["rms"] < 5 for r in first.rows if r["status"] == "done")
    assert first.rows[0]["expression"] == "neutral" and first.rows[1]["expression"] == "surprise"
    weights = json.loads(first.rows[6]["weights_image"])  # the joint mixture fit of pair 0
    assert max(weights, key=weights.get) == first.rows[6]["top_image"] and first.rows[6]["top_reference"] != "neutral"
    again = run_batch("fit", items, tmp_path, workers=0, progress=False)
    assert again.computed == 0 and again.skipped == 8
    assert [r["run_id"] for r in again.rows] == [r["run_id"] for r in first.rows]
    # an item whose output was damaged, and one with outputs but no marker (interrupted), rerun
    (tmp_path / "items" / first.rows[1]["key"] / "fit.json").write_text("{}")
    (tmp_path / "items" / first.rows[2]["key"] / DONE).unlink()
    third = run_batch("fit", items, tmp_path, workers=0, progress=False)
    assert third.computed == 2
    changed = [i for i, (a, b) in enumerate(zip(first.rows, third.rows)) if a["run_id"] != b["run_id"]]
    assert changed == [1, 2]
    assert [r["rms"] for r in third.rows[:7]] == [r["rms"] for r in first.rows[:7]]
    assert run_batch("fit", items, tmp_path, workers=0, progress=False, retry_failed=True).computed == 1


# -- interruption and a dead worker ---------------------------------------------------------------
SLEEP = 0.6  # s per item of the SIGINT test


def test_sigint_then_resume_every_item_once(tmp_path):
    pytest.importorskip("distributed")
    values = tmp_path / "values"
    _values(values, 12, bad=(5,))
    out, log = tmp_path / "out", tmp_path / "runs.log"
    code = (f"import sys; sys.path[:0] = [{str(TESTS)!r}, {str(ROOT)!r}]; import test_batch; "
            f"test_batch.batch_main({str(values)!r}, {str(out)!r}, {str(log)!r}, 2, {SLEEP})")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": f"{TESTS}{os.pathsep}{ROOT}"})
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(list(out.glob("items/*/done.json"))) < 3:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()[-2000:]
    import pandas as pd

    table = pd.read_csv(out / "results.csv")  # written on the way out: finished rows and pending ones
    finished = set(table["value"][table["status"].isin(["done", "failed"])].map(lambda p: Path(p).name))
    assert 3 <= len(finished) < 12 and "pending" in set(table["status"])
    started_before = _log(log)
    log.unlink()
    from facegeo.batch import read_manifest, run_batch

    kind = _slow_kind()
    res = run_batch(kind, read_manifest(values, kind), out, workers=0, progress=False,
                    options={"log": str(log), "sleep": SLEEP})  # the same options: the same keys
    rerun = _log(log)
    assert not finished & set(rerun)  # the resume recomputes nothing that finished
    assert len(rerun) == len(set(rerun)) == 12 - len(finished)
    assert set(started_before) | set(rerun) == {f"v{i:02d}.txt" for i in range(12)}
    assert [r["status"] for r in res.rows] == ["done"] * 5 + ["failed"] + ["done"] * 6
    assert res.computed == 12 - len(finished)
    _check_outputs(out)
    for r in res.rows:
        if r["status"] == "done":
            text = Path(r["value"]).read_text()
            assert (out / "items" / r["key"] / "result.txt").read_text() == text[::-1]


def test_worker_killed_mid_run_still_completes(tmp_path):
    pytest.importorskip("distributed")
    from facegeo.batch import read_manifest, run_batch

    values = _values(tmp_path / "values", 8)
    log, mark = tmp_path / "runs.log", tmp_path / "killed"
    kind = _slow_kind()
    res = run_batch(kind, read_manifest(tmp_path / "values", kind), tmp_path / "out", workers=2, progress=False,
                    retries=2, options={"log": str(log), "sleep": 0.05, "kill_mark": str(mark)})
    assert mark.exists()  # a worker did die
    assert [r["status"] for r in res.rows] == ["done"] * 8 and res.computed == 8
    starts = _log(log)
    assert starts.count("v03.txt") >= 2 and set(starts) == {Path(v).name for v in values}
    _check_outputs(tmp_path / "out")


# -- a cluster started by hand: dask scheduler + dask worker on loopback -----------------------------
def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.gl   # rendered inputs
def test_separately_started_scheduler_and_workers_give_the_same_results(fit_manifest, tmp_path):
    pytest.importorskip("distributed")
    from facegeo.batch import read_manifest, run_batch, stable_columns

    items = read_manifest(fit_manifest, "fit")
    port = _free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    dask_cli = [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen(dask_cli + ["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        procs.append(subprocess.Popen(dask_cli + ["worker", f"tcp://127.0.0.1:{port}", "--nworkers", "1",
                                                  "--nthreads", "2", "--host", "127.0.0.1", "--no-dashboard"],
                                      env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        cluster = run_batch("fit", items, tmp_path / "cluster", scheduler=f"tcp://127.0.0.1:{port}", progress=False)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
    serial = run_batch("fit", items, tmp_path / "serial", workers=0, progress=False)
    assert [r["status"] for r in serial.rows] == ["done"] * 7 + ["failed"]
    assert stable_columns(cluster.rows) == stable_columns(serial.rows)
    assert {r["worker"] for r in cluster.rows if r["worker"]} - {r["worker"] for r in serial.rows}


# -- the command ------------------------------------------------------------------------------
@pytest.mark.gl   # rendered inputs
def test_command_register_and_run(pairs, tmp_path, capsys):
    from facegeo.cli import batch as command
    from facegeo.cli import main

    parser = argparse.ArgumentParser()
    command.register(parser)
    # a folder glob of images: NAME.pts beside each is its landmarks
    args = parser.parse_args(["fit", str(pairs.parent / "pair0000_*.png"), "-o", str(tmp_path / "o"), "--workers", "0"])
    assert command.run(args) == 0
    err = capsys.readouterr().err
    assert "2 items" in err and "0 failed" in err
    assert command.run(args) == 0 and "2 skipped" in capsys.readouterr().err
    for bad in (["morph", str(pairs), "-o", str(tmp_path / "m")],
                ["transfer", str(pairs), "-o", str(tmp_path / "t"), "--workers", "1", "--scheduler", "tcp://x:1"],
                ["fit", str(tmp_path / "nothing.csv"), "-o", str(tmp_path / "n")]):
        with pytest.raises(InputError):
            command.run(parser.parse_args(bad))
    assert main(["batch", "edit-video", str(pairs), "-o", str(tmp_path / "e")]) == 2
    assert "unknown column" in capsys.readouterr().err
    assert command.HELP
