"""Batch video edits and morphs (facegeo.batch kinds edit-video / morph) and the plan / chunk split
of facegeo.apps.video_edit.edit_video that lets the frames of one edit run as parallel tasks."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from facegeo.batch.engine import run_batch, stable_columns
from facegeo.batch.manifest import read_manifest
from facegeo.batch.samples import write_manifest
from facegeo.testing.video_batch import write_rendered_clips

FRAMES, SIZE = 12, 96            # tiny clips keep the module fast (no GL: the reference rasterizer)
OPTIONS = {"backend": "reference", "chunk_frames": 5}


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    """Two rendered clips (mp4) with their ground-truth tracks, and a manifest of one edit each."""
    folder = tmp_path_factory.mktemp("clips")
    return write_rendered_clips(folder, 2, frames=FRAMES, size=SIZE, seed=1000)


@pytest.fixture(scope="module")
def serial(clips, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return out, run_batch("edit-video", read_manifest(clips, "edit-video"), out, workers=0, options=OPTIONS,
                          progress=False)


def _report(outdir, row) -> dict:
    return json.loads((Path(outdir) / "items" / row["key"] / "report.json").read_text())


@pytest.mark.filterwarnings("ignore:fit_video. not converged")
def test_plan_and_chunks_equal_edit_video(clips):
    from facegeo.apps.video_edit import (Magnify, assemble_edit, edit_video, fit_shots, plan_edit,
                                         synthesize_chunk)
    from facegeo.corpus import corpus_models
    from facegeo.video.io import read_frames
    from facegeo.video.track import Track

    models, faces, definition = corpus_models()
    video, track = clips.parent / "clip000.mp4", Track.load(clips.parent / "clip000.npz")
    fit = fit_shots(track.landmarks, models, definition, kind="mixture", max_iterations=5)
    frames = read_frames(video)
    edits = [Magnify(1.6, (2, 10), ramp=2)]
    whole = edit_video(frames, fit, edits, landmarks=track, faces=faces, backend="reference")
    plan = plan_edit(fit, edits, landmarks=track, faces=faces, backend="reference")
    assert plan.chunks(5) == [(0, 5), (5, 10), (10, 12)]
    # each chunk decodes only the frames it needs from the file, in any order
    parts = {c: synthesize_chunk(plan, video, c) for c in reversed(plan.chunks(5))}
    joined = assemble_edit(plan, [parts[c] for c in plan.chunks(5)], 1.0)
    assert len(whole.report["edited"]) > 0 and np.any(whole.frames != frames)
    assert np.array_equal(joined.frames, whole.frames)         # byte for byte
    assert np.array_equal(joined.source_index, whole.source_index)
    volatile = ("timings", "seconds", "frames_per_second")
    assert {k: v for k, v in joined.report.items() if k not in volatile} == \
           {k: v for k, v in whole.report.items() if k not in volatile}
    # the plan cut to one chunk (what a Dask task gets): its meshes, not the fit's models
    import pickle

    cut = plan.for_chunk((5, 10))
    assert cut.fit is None and len(pickle.dumps(cut)) < len(pickle.dumps(plan)) / 5
    assert np.array_equal(synthesize_chunk(cut, video, (5, 10)).frames, whole.frames[5:10])
    # frames given as an array: the same; chunks that do not cover the clip are refused
    assert np.array_equal(synthesize_chunk(plan, frames, (5, 10)).frames, whole.frames[5:10])
    from facegeo.errors import InputError

    with pytest.raises(InputError, match="do not cover"):
        assemble_edit(plan, [parts[(0, 5)], parts[(10, 12)]], 1.0)
    with pytest.raises(InputError, match="outside the video"):
        synthesize_chunk(plan, video, (8, 13))
    with pytest.raises(InputError, match="cut to frames"):
        synthesize_chunk(cut, video, (0, 5))


def test_serial_items_write_the_edit(serial, clips):
    from facegeo.video.io import read_frames

    out, res = serial
    assert res.failed == 0 and [r["status"] for r in res.rows] == ["done", "done"]
    for row in res.rows:
        folder = out / "items" / row["key"]
        assert {"edited.mp4", "report.json", "track.npz", "done.json"} <= {p.name for p in folder.iterdir()}
        report = _report(out, row)
        assert row["edited"] == len(report["edited"]) > 0 and row["chunks"] == report["chunks"] == 3
        assert report["frames"] == FRAMES and len(read_frames(folder / "edited.mp4")) == FRAMES
        assert len(set(report["chunk_workers"])) == 1           # serially: all in this process
    # the second clip suppresses frames 3:10 only: frames outside the range are not edited
    assert _report(out, res.rows[1])["edited"] == list(range(3, 10))


@pytest.mark.slow
def test_local_cluster_equals_serial(serial, clips, tmp_path):
    out0, res0 = serial
    res = run_batch("edit-video", read_manifest(clips, "edit-video"), tmp_path, workers=2, options=OPTIONS,
                    progress=False)
    assert res.workers == 2 and res.failed == 0
    assert stable_columns(res.rows) == stable_columns(res0.rows)   # frames_sha256 and video_sha256 included
    for row, row0 in zip(res.rows, res0.rows):
        assert row["frames_sha256"] == row0["frames_sha256"] and row["video_sha256"] == row0["video_sha256"]
        workers = _report(tmp_path, row)["chunk_workers"]
        assert len(workers) == 3 and row["worker"]                # every chunk ran as a task on a worker
        assert str(os.getpid()) not in {w.split(":")[-1] for w in workers}


def test_a_corrupt_video_fails_and_the_others_go_on(clips, tmp_path, capsys):
    from facegeo.cli import main

    bad = tmp_path / "corrupt.mp4"
    bad.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 8)
    good = clips.parent / "clip001.mp4"
    manifest = write_manifest(tmp_path / "m.csv", [{"video": str(bad), "magnify": "1.5"},
                                                   {"video": str(good), "track": str(clips.parent / "clip001.npz"),
                                                    "suppress": "0.3", "range": "3:10"},
                                                   {"video": str(good), "track": str(clips.parent / "clip001.npz"),
                                                    "magnify": "0.5"}],
                              ("video", "track", "magnify", "suppress", "range"))
    out = tmp_path / "out"
    code = main(["batch", "edit-video", str(manifest), "-o", str(out), "--workers", "0", "--no-progress",
                 "--backend", "reference", "--chunk-frames", "5"])
    assert code == 1
    import pandas as pd

    table = pd.read_csv(out / "results.csv")
    assert list(table["status"]) == ["failed", "done", "failed"]
    assert "corrupt.mp4" in table["error"][0]
    assert "magnify 0.5: expected a factor above 1" in table["error"][2]       # the CLI's check, by column name
    assert not (out / "items" / table["key"][0] / "edited.mp4").exists()
    assert "2 failed" in capsys.readouterr().err
    # an option of another kind is refused before anything runs
    assert main(["batch", "edit-video", str(manifest), "-o", str(out), "--method", "crossfade"]) == 2


def test_morph_kind_runs(tmp_path):
    from facegeo.landmarks import write_landmarks
    from facegeo.testing.morph_scenes import make_morph_scene
    from facegeo.video.io import read_frames
    from facegeo.viz import save_png

    sc = make_morph_scene(1001, 96, shading="albedo", backend="reference")
    a, b = sc.images
    paths = {"a": save_png(tmp_path / "a.png", a), "b": save_png(tmp_path / "b.png", b),
             "landmarks_a": write_landmarks(tmp_path / "a.pts", sc.landmarks[0]),
             "landmarks_b": write_landmarks(tmp_path / "b.pts", sc.landmarks[1])}
    rows = [{**paths, "n": "2", "method": "3d"}, {**paths, "n": "3", "method": "crossfade"},
            {**paths, "method": "warp"}]
    manifest = write_manifest(tmp_path / "m.csv", rows, ("a", "b", "n", "method", "landmarks_a", "landmarks_b"))
    res = run_batch("morph", read_manifest(manifest, "morph"), tmp_path / "out", workers=0,
                    options={"backend": "reference", "appearance": "none"}, progress=False)
    assert [r["status"] for r in res.rows] == ["done", "done", "failed"]
    assert "method 'warp'" in res.rows[2]["error"]
    for row, n in zip(res.rows[:2], (2, 3)):
        frames = read_frames(tmp_path / "out" / "items" / row["key"] / "morph.mp4")
        assert row["frames"] == len(frames) == n + 2 and frames.shape[1:] == (96, 96, 3)
    assert res.rows[0]["method"] == "3d" and res.rows[0]["frames_sha256"] != res.rows[1]["frames_sha256"]


# -- video at scale: the plan shipped once per worker, chunks balanced, workers warmed once ---------
def _clip_plan(clips, options):
    """The edit plan of clip000 (magnify 1.5 over the whole clip) and the kind's context."""
    from facegeo.apps.video_edit import Magnify, fit_shots, plan_edit
    from facegeo.batch.items import KINDS, context_for
    from facegeo.video.track import Track

    kind = KINDS["edit-video"]
    ctx, _ = context_for(kind, {**kind.options, **options})
    track = Track.load(clips.parent / "clip000.npz")
    fit = fit_shots(track.landmarks, ctx.models, ctx.definition, kind="mixture", max_iterations=5)
    return plan_edit(fit, [Magnify(1.5)], landmarks=track, faces=ctx.faces, backend="reference"), ctx


@pytest.mark.filterwarnings("ignore:fit_video. not converged")
def test_shipped_plan_leaves_the_models_out_and_gives_the_same_frames(clips, monkeypatch):
    import pickle

    from facegeo.apps.video_edit import synthesize_chunk
    from facegeo.batch import items as batch_items
    from facegeo.batch.items import ShippedPlan, balanced_chunks, ship_plan, shipped_plan, worker_counters

    options = {**batch_items.KINDS["edit-video"].options, **OPTIONS}
    plan, ctx = _clip_plan(clips, OPTIONS)
    shipped = ship_plan(plan, ctx, options)
    assert shipped_plan(shipped) is plan                      # the shipping process keeps its own plan
    whole = len(pickle.dumps(plan))
    assert len(shipped.blob) < whole / 10 and whole > 20e6     # the corpus models (tens of MB) stay home
    batch_items._drop_plan(shipped.token)                      # as on another worker: nothing cached
    loads = worker_counters()["plan_loads"]
    remote = shipped_plan(pickle.loads(pickle.dumps(shipped)))
    assert remote is not plan and remote.fit.model is ctx.models and remote.faces is ctx.faces
    assert shipped_plan(shipped) is remote and worker_counters()["plan_loads"] == loads + 1   # once, then cached
    video = clips.parent / "clip000.mp4"
    for chunk in ((0, 5), (7, 12)):
        here, there = synthesize_chunk(plan, video, chunk), synthesize_chunk(remote, video, chunk)
        assert np.array_equal(there.frames, here.frames)
    bad = ShippedPlan("x" * 32, shipped.blob.replace(b"models", b"modelz"), options)
    with pytest.raises(pickle.UnpicklingError, match="modelz"):
        shipped_plan(bad)
    # chunks balanced over the edited frames, contiguous, at least MIN_CHUNK_WORK edited frames each
    work = set(plan.work.tolist())
    assert len(work) == FRAMES
    for n, expected in ((1, 1), (2, 2), (3, 3), (8, FRAMES // batch_items.MIN_CHUNK_WORK)):
        chunks = balanced_chunks(plan, n)
        assert len(chunks) == expected and chunks[0][0] == 0 and chunks[-1][1] == FRAMES
        assert all(a[1] == b[0] for a, b in zip(chunks[:-1], chunks[1:]))
        counts = [len(work & set(range(a, b))) for a, b in chunks]
        assert max(counts) - min(counts) <= 1 and min(counts) >= min(batch_items.MIN_CHUNK_WORK, FRAMES)
    monkeypatch.setattr(batch_items, "MAX_CHUNKS", 2)         # a long clip on a big cluster: capped
    assert len(balanced_chunks(plan, 3)) == 2


@pytest.mark.gl
@pytest.mark.slow
def test_cluster_warms_every_worker_once_and_ships_each_plan_once(clips, tmp_path):
    """GL maps on the workers: each worker builds its context, runs the warm-up, starts its render
    thread and creates its GL contexts once, however many chunks it runs (counted, not timed)."""
    from facegeo.batch.items import CHUNKS_PER_WORKER, MIN_CHUNK_WORK, WARM_SIZE

    items = read_manifest(clips, "edit-video")
    options = {"backend": "auto"}                    # chunk_frames None: 1 chunk in process, balanced on a cluster
    serial = run_batch("edit-video", items, tmp_path / "serial", workers=0, options=options, progress=False)
    res = run_batch("edit-video", items, tmp_path / "cluster", workers=2, options=options, progress=False)
    assert res.failed == 0 and res.startup_seconds > 0 and set(res.worker_cpu_seconds) and res.cpu_seconds > 0
    assert stable_columns(res.rows) == stable_columns(serial.rows)        # frames_sha256, video_sha256
    assert [r["chunks"] for r in serial.rows] == [1, 1]
    edited = [len(_report(tmp_path / "serial", r)["edited"]) for r in serial.rows]
    assert [r["chunks"] for r in res.rows] == [max(1, min(CHUNKS_PER_WORKER * 2, e // MIN_CHUNK_WORK)) for e in edited]
    assert res.rows[0]["chunks"] >= 3                 # more chunks than workers: a worker runs several
    per_worker: dict = {}
    for row in res.rows:
        report = _report(tmp_path / "cluster", row)
        assert len(report["chunk_cpu_seconds"]) == row["chunks"] and min(report["chunk_cpu_seconds"]) > 0
        for worker, snaps in report["worker_counters"].items():
            assert len({s["plan_loads"] for s in snaps}) == 1           # this item's plan: unpickled once there
            per_worker.setdefault(worker, []).extend(snaps)
    assert len(per_worker) == 2
    size = {WARM_SIZE, SIZE}
    for worker, snaps in per_worker.items():
        for s in snaps:
            assert (s["contexts"], s["warm"], s["render_threads"]) == (1, 1, 1), (worker, s)
            assert s["gl_contexts"] == len(size), (worker, s)           # the warm-up's and the clips' size
        assert max(s["plan_loads"] for s in snaps) <= len(items)
