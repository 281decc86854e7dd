"""The compiled road queries (tasks.road_kernels) against the numpy ones (tasks.guidance, Track)."""

import numpy as np
import pytest

from tasks.guidance import preview_curvature, road_observation, sharpness_ahead
from tasks.track import Batch, Track, s_curve


def _cars(n, seed):
    """Roads of different lengths and segment counts; arc lengths before, on, inside and past each
    road (and on its segment boundaries), speeds from standstill (either sign) to 45 m/s."""
    tracks = [s_curve(100.0), s_curve(300.0, -1, straight=20.0), Track.from_segments([(500.0, 0.0)]),
              Track.from_segments([(40.0, 0.0), (60.0, 0.02), (30.0, -0.05), (80.0, 0.0)])]
    rng = np.random.default_rng(seed)
    index = np.arange(n) % len(tracks)
    length = np.array([t.length for t in tracks])[index]
    s = rng.uniform(-0.05, 1.05, n) * length
    def boundary(i, j):  # a segment boundary of road i (the straight's middle: it has none)
        s0 = tracks[i].s0
        return s0[1 + j % (len(s0) - 1)] if len(s0) > 1 else 250.0

    boundaries = np.array([boundary(i, j) for i, j in zip(index[:60], range(60))])
    s[:20] = boundaries[:20]  # on a boundary
    s[40:60] = boundaries[40:] - rng.uniform(0.0, 0.5, 20)  # just before one: a window across it
    s[20:24] = (0.0, -5.0, length[22] + 3.0, length[23])
    v = rng.uniform(-5.0, 45.0, n)
    v[24:26] = 0.0
    return tracks, Batch(tracks, index), s, v


@pytest.mark.parametrize("previews", [(0.6, 2.0), (0.0, 2.0), (0.6, 0.0), (0.0, 0.0)])
def test_the_road_observation_equals_the_guidance_rules_and_the_track_queries(previews):
    tracks, batch, s, v = _cars(200, 0)
    v_hat = np.linspace(20.0, 40.0, len(s))
    road = road_observation(batch, s, v, v_hat, *previews)
    assert road.shape == (len(s), 5)
    k_ahead, k_sharp = preview_curvature(batch, s, v, previews[0]), sharpness_ahead(batch, s, v, previews[1])
    np.testing.assert_allclose(road[:, 0], v * k_ahead, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(road[:, 1], batch.heading_at(s), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(road[:, 2], v_hat)
    np.testing.assert_array_equal(road[:, 3], batch.curvature_at(s))
    np.testing.assert_allclose(road[:, 4], np.abs(v) * k_sharp, rtol=1e-12, atol=1e-15)
    one = tracks[3]  # and road by road, against Track itself
    cars = np.flatnonzero(batch.offset == batch.offset[3])
    np.testing.assert_allclose(road[cars, 4], np.abs(v[cars]) * sharpness_ahead(one, s[cars], v[cars], previews[1]),
                               rtol=1e-12, atol=1e-15)
    strided = np.column_stack([s, v])  # the cars' state columns, as the surrogate passes them
    np.testing.assert_array_equal(road_observation(batch, strided[:, 0], strided[:, 1], v_hat, *previews), road)


def test_the_held_curvature_and_its_derivatives_equal_the_tracks():
    from tasks import road_kernels

    _, batch, s, v = _cars(200, 1)
    ahead = np.abs(v) * 0.02
    ahead[30:34] = (0.0, -1.0, 500.0, 1e-12)  # empty, negative, past the end, tiny windows
    ahead[40:60] = 0.6  # across the boundary just ahead
    fast = road_kernels.mean_curvature_derivatives(batch.table, s, ahead)
    slow = batch.mean_curvature_derivatives(s, ahead)
    assert np.count_nonzero(slow[1][40:60]) == 15  # across a boundary: all but the five on the straight
    for a, b in zip(fast, slow):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
