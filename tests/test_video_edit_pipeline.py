"""The map thread of facegeo.apps.video_edit.synthesize_chunk: the frames of the loop that makes each map in turn."""

import threading
from contextlib import contextmanager
from functools import partial

import numpy as np
import pytest

from facegeo.apps import video_edit as ve
from facegeo.testing.video_scenes import SceneFit, make_video_scene, render_video_scene, scene_vertices

BG = (40, 90, 140)


@pytest.fixture(scope="module")
def clip():
    scene = make_video_scene(1000, "corpus", frames=9, trajectory="smile", size=96)
    return scene, render_video_scene(scene, backend="reference", background=BG, appearance="expressive")


@contextmanager
def _in_turn(depth, on_done=None, behind=False):
    """``_behind`` without the thread: each call run at once (``behind``: what ``later.behind()`` says)."""
    def later(function, *args):
        function(*args)
        if on_done is not None:
            on_done()

    later.cpu = 0.0
    later.behind = lambda: behind
    yield later


@pytest.mark.parametrize("backend", ["reference", pytest.param("auto", marks=pytest.mark.gl)])
def test_maps_made_ahead_on_a_thread_give_the_frames_made_in_turn(clip, backend, monkeypatch):
    scene, video = clip
    kw = dict(faces=scene.faces, neutral=np.zeros(scene.controls.shape[1]), backend=backend, pose_weight=0.0,
              lips=ve.lip_vertices(scene.definition))
    ahead = ve.edit_video(video, SceneFit(scene), [ve.Magnify(0.5)], **kw)
    assert (ahead.source_index != np.arange(scene.frames)).any()      # the mouth path (maps of two sources) runs
    assert ahead.report["mouth_from_source"] or ahead.report["mouth_kept_own"]
    timings = ahead.report["timings"]
    assert timings["cpu_maps"] > 0 and timings["cpu_compose"] > 0 and timings["mouth_map"] > 0 and "wait" in timings
    monkeypatch.setattr(ve, "_behind", _in_turn)
    turn = ve.edit_video(video, SceneFit(scene), [ve.Magnify(0.5)], **kw)
    np.testing.assert_array_equal(ahead.frames, turn.frames)
    assert ahead.report["mouth_shift"] == turn.report["mouth_shift"]
    # the compositing always behind: the drawing thread finishes every map itself, the same frames
    finished = []
    real = ve._FrameMaps.maps
    monkeypatch.setattr(ve._FrameMaps, "maps", lambda self: finished.append(threading.current_thread().name)
                        or real(self))
    monkeypatch.setattr(ve, "_behind", partial(_in_turn, behind=True))
    drawer = ve.edit_video(video, SceneFit(scene), [ve.Magnify(0.5)], **kw)
    np.testing.assert_array_equal(ahead.frames, drawer.frames)
    assert ahead.report["mouth_shift"] == drawer.report["mouth_shift"]
    edited = len(drawer.report["edited"])
    assert len(finished) == 2 * edited          # once by the drawing thread, once (cached) by the compositing


def test_maps_of_other_meshes_are_not_used(clip):
    scene, video = clip
    t = 4
    cam = scene.cameras[t]
    own = cam.project(scene.vertices[t])
    dst = cam.project(scene_vertices(scene, 1.4 * scene.controls[t]))
    kw = dict(frame_image_vertices=own, same_frame=True, backend="reference")
    plain, _ = ve.synthesize_frame(video[t], video[t], own, dst, scene.faces, **kw)
    other = ve._FrameMaps.make(own, own, own, scene.faces, video.shape[1:3], ve.REACH, ve.BAND, "reference", None)
    assert not other.made_for(own, dst, own, scene.faces, video.shape[1:3], ve.REACH, ve.BAND, "reference", None)
    given, _ = ve.synthesize_frame(video[t], video[t], own, dst, scene.faces, maps=other, **kw)
    np.testing.assert_array_equal(given, plain)
    made = ve._FrameMaps.make(own, dst, own, scene.faces, video.shape[1:3], ve.REACH, ve.BAND, "reference", None)
    used, _ = ve.synthesize_frame(video[t], video[t], own, dst, scene.faces, maps=made, **kw)
    np.testing.assert_array_equal(used, plain)
    assert made._maps is not None                                     # it was the one used


def test_calls_run_in_order_and_an_error_is_raised_here():
    ran, finished = [], []

    def call(k):
        if k == 3:
            raise ValueError("the fourth call failed")
        ran.append(k)

    with pytest.raises(ValueError, match="the fourth call failed"):
        with ve._behind(2, on_done=lambda: finished.append(threading.current_thread().name)) as later:
            for k in range(50):
                later(call, k)
    assert ran == [0, 1, 2]                                        # nothing after the failed call
    assert len(finished) <= 3 and set(finished) <= {threading.current_thread().name}
    assert not any(t.name == "facegeo-compose" and t.is_alive() for t in threading.enumerate())


def test_behind_says_when_the_next_call_would_wait():
    gate = threading.Event()
    ran = []
    with ve._behind(2) as later:
        assert not later.behind()
        later(gate.wait)                  # the thread blocks on it
        later(ran.append, 1)
        later(ran.append, 2)              # returns once the thread took the first: two calls pending
        assert later.behind() and ran == []
        gate.set()
    assert ran == [1, 2] and not later.behind()


def test_all_calls_finish_on_leaving_and_an_error_here_drops_the_rest():
    ran, finished = [], []
    with ve._behind(2, on_done=lambda: finished.append(1)) as later:
        for k in range(10):
            later(ran.append, k)
    assert ran == list(range(10)) and len(finished) == 10 and later.cpu >= 0
    ran.clear()
    with pytest.raises(RuntimeError, match="the caller failed"):
        with ve._behind(2) as later:
            for k in range(10):
                later(ran.append, k)
                if k == 4:
                    raise RuntimeError("the caller failed")
    assert ran == list(range(len(ran))) and len(ran) <= 5
    assert not any(t.name == "facegeo-compose" and t.is_alive() for t in threading.enumerate())
