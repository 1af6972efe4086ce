"""Dynamic time warping of expression trajectories (facegeo.video.dtw)."""

import time

import numpy as np
import pytest

from facegeo.errors import ShapeError
from facegeo.video.dtw import accumulated_cost, dtw_path, source_frames


def _trajectory(t):
    """A smooth 3-D expression trajectory (neutral -> smile -> neutral and a second mode), t in [0, 1]."""
    return np.stack([np.sin(np.pi * t), 0.5 * np.sin(2 * np.pi * t) ** 2, 0.2 * t], axis=1)


def _brute_accumulated(c):
    m, n = c.shape
    acc = np.full((m, n), np.inf)
    for i in range(m):
        for j in range(n):
            prev = [acc[i - 1, j] if i else np.inf, acc[i, j - 1] if j else np.inf,
                    acc[i - 1, j - 1] if i and j else np.inf]
            acc[i, j] = c[i, j] + (0.0 if i == 0 and j == 0 else min(prev))
    return acc


def test_accumulated_cost_matches_the_textbook_recursion():
    c = np.random.default_rng(3).random((23, 31))
    np.testing.assert_allclose(accumulated_cost(c), _brute_accumulated(c), rtol=1e-12, atol=1e-12)


def test_equal_sequences_give_the_diagonal():
    seq = _trajectory(np.linspace(0, 1, 50))
    path, cost = dtw_path(seq, seq)
    np.testing.assert_array_equal(path, np.c_[np.arange(50), np.arange(50)])
    assert cost.shape == (50, 50)
    np.testing.assert_allclose(np.diag(cost), 0.0, atol=1e-12)
    np.testing.assert_array_equal(source_frames(seq, seq), np.arange(50))


def test_time_stretched_sequence_is_recovered():
    # the source plays the trajectory at a varying speed; the desired one at constant speed
    n = 120
    warp = np.linspace(0, 1, n) ** 1.6               # source frame j shows time warp[j]
    source = _trajectory(warp)
    times = np.linspace(0, 1, 45)                    # output frames at these times
    desired = _trajectory(times)
    frames = source_frames(desired, source)
    expected = np.abs(warp[None, :] - times[:, None]).argmin(1)
    assert frames.shape == (45,) and frames.dtype == np.int64
    assert np.all(np.diff(frames) >= 0)
    assert np.abs(frames - expected).max() <= 1
    # and the other way round: output longer than the source
    longer = source_frames(_trajectory(np.linspace(0, 1, 200)), _trajectory(np.linspace(0, 1, 40)))
    assert np.abs(longer - np.round(np.linspace(0, 39, 200))).max() <= 1


def test_path_is_monotone_continuous_and_spans_the_corners():
    rng = np.random.default_rng(0)
    path, cost = dtw_path(rng.normal(size=(37, 4)), rng.normal(size=(52, 4)))
    assert cost.shape == (37, 52)
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (36, 51)
    steps = np.diff(path, axis=0)
    assert np.all((steps >= 0) & (steps <= 1)) and np.all(steps.sum(1) >= 1)
    # its summed distance is the least accumulated cost
    assert cost[path[:, 0], path[:, 1]].sum() == pytest.approx(accumulated_cost(cost)[-1, -1])


def test_suppressed_smile_maps_to_the_first_part_of_the_smile():
    # Fig. 4.6: a smile scaled by 0.5 only uses the frames before the smile's peak and after it
    t = np.linspace(0, 1, 80)
    source = np.sin(np.pi * t)[:, None]
    frames = source_frames(0.5 * source, source)
    peak = source[frames, 0].max()
    assert 0.45 < peak < 0.65      # a half smile: the full smile (1.0) is never chosen


def test_one_dimensional_input_and_single_frames():
    assert source_frames([0.0, 1.0, 2.0], [0.0, 2.0]).tolist() in ([0, 0, 1], [0, 1, 1])
    assert source_frames(np.zeros((1, 3)), np.ones((5, 3))).tolist() == [0]
    path, _ = dtw_path(np.zeros((4, 2)), np.zeros((1, 2)))
    np.testing.assert_array_equal(path, [[0, 0], [1, 0], [2, 0], [3, 0]])


@pytest.mark.parametrize("desired, source", [
    (np.zeros((5, 3)), np.zeros((5, 2))),         # different coefficient counts
    (np.zeros((0, 3)), np.zeros((5, 3))),         # empty
    (np.zeros((2, 2, 2)), np.zeros((5, 3))),      # not 2-D
])
def test_bad_shapes(desired, source):
    with pytest.raises(ShapeError):
        dtw_path(desired, source)


def test_non_finite_input():
    bad = np.zeros((4, 2))
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="desired"):
        source_frames(bad, np.zeros((3, 2)))


def test_thousand_by_thousand_is_fast():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(1000, 8)), rng.normal(size=(1000, 8))
    dtw_path(a[:10], b[:10])
    t0 = time.perf_counter()
    path, _ = dtw_path(a, b)
    elapsed = time.perf_counter() - t0
    assert len(path) >= 1000
    assert elapsed < 1.0, f"1000 x 1000 DTW took {elapsed:.2f} s"
