"""Road geometry: exact projection, continuity, sign conventions, bad input."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tasks.track import Track, concatenate, s_curve


def _offset_points(track, s, offset):
    h = track.heading_at(s)
    return track.point_at(s) + offset[:, None] * np.stack([-np.sin(h), np.cos(h)], axis=-1)


@pytest.mark.parametrize("segments", [
    [(100.0, 0.0)],
    [(150.0, 1 / 80.0)],
    [(150.0, -1 / 60.0)],
    [(50.0, 0.0), (80.0, 0.01), (80.0, -0.02), (40.0, 0.0)],
])
def test_projection_is_exact_on_straights_and_arcs(segments):
    track = Track.from_segments(segments)
    rng = np.random.default_rng(0)
    s = rng.uniform(0.5, track.length - 0.5, 200)
    offset = rng.uniform(-2.0, 2.0, 200)
    q = _offset_points(track, s, offset)
    p = track.project(q[:, 0], q[:, 1])
    np.testing.assert_allclose(p.s, s, atol=1e-9)
    np.testing.assert_allclose(p.y_e, offset, atol=1e-9)
    np.testing.assert_allclose(p.psi_road, track.heading_at(s), atol=1e-12)
    np.testing.assert_array_equal(p.curvature, track.curvature_at(s))


def test_arc_geometry_matches_the_circle():
    r = 100.0
    track = Track.from_segments([(r * math.pi / 2, 1 / r)])  # quarter circle, left
    end = track.point_at(track.length)
    np.testing.assert_allclose(end, [r, r], atol=1e-9)
    assert track.heading_at(track.length) == pytest.approx(math.pi / 2)
    # Every sampled point is at distance r from the centre (0, r).
    pts = track.sample(spacing=1.0)
    np.testing.assert_allclose(np.hypot(pts[:, 0], pts[:, 1] - r), r, atol=1e-9)


def test_sign_conventions():
    track = Track.from_segments([(100.0, 0.01)])  # a left turn
    assert track.heading_at(50.0) > 0  # heading grows counter-clockwise
    p = track.project(np.array([10.0]), np.array([1.0]))  # left of the start
    assert p.y_e[0] > 0
    assert s_curve(100.0, +1).curvatures[1] > 0 and s_curve(100.0, -1).curvatures[1] < 0


def test_heading_and_position_are_continuous_across_segments():
    track = s_curve(120.0, direction=-1, straight=30.0, arc=90.0)
    for boundary in track.s0[1:]:
        eps = 1e-7
        a, b = track.point_at(np.array([boundary - eps, boundary + eps]))
        assert np.linalg.norm(a - b) < 1e-5
        assert abs(track.heading_at(boundary - eps) - track.heading_at(boundary + eps)) < 1e-7
    # An s-curve of equal opposite turns ends heading where it started.
    assert track.heading_at(track.length) == pytest.approx(0.0, abs=1e-12)


def test_vectorised_projection_agrees_with_scalar_calls():
    track = s_curve(80.0)
    rng = np.random.default_rng(1)
    x = rng.uniform(-5, 200, (4, 5))
    y = rng.uniform(-20, 60, (4, 5))
    batch = track.project(x, y)
    for i in np.ndindex(x.shape):
        one = track.project(np.array(x[i]), np.array(y[i]))
        for field in batch._fields:
            assert getattr(batch, field)[i] == pytest.approx(float(getattr(one, field)), abs=1e-12)


def test_points_beyond_the_ends_clamp_to_them():
    track = Track.from_segments([(100.0, 0.0)])
    p = track.project(np.array([-10.0, 130.0]), np.array([0.5, -0.5]))
    np.testing.assert_allclose(p.s, [0.0, 100.0])
    np.testing.assert_allclose(p.y_e, [0.5, -0.5])


def test_mean_curvature_is_the_heading_change_over_distance():
    track = Track.from_segments([(100.0, 0.0), (100.0, 0.02)])
    # [80, 120]: half straight, half arc.
    assert track.mean_curvature(np.array(80.0), np.array(40.0)) == pytest.approx(0.01)
    assert track.mean_curvature(np.array(150.0), np.array(0.0)) == pytest.approx(0.02)


def test_concatenate_continues_headings():
    a, b = s_curve(100.0), s_curve(200.0, -1)
    both = concatenate([a, b])
    assert both.length == pytest.approx(a.length + b.length)
    assert both.heading_at(both.length) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("radius", [0.0, -5.0, float("nan"), float("inf"), 0.5])
def test_bad_radius_is_refused(radius):
    with pytest.raises(ValueError, match="radius"):
        s_curve(radius)


@pytest.mark.parametrize("segments, match", [
    ([], "at least one"),
    ([(0.0, 0.0)], "length"),
    ([(10.0, float("nan"))], "curvature"),
    ([(-3.0, 0.0)], "length"),
    ([(10.0, 2.0)], "curvature"),
    ([(10.0,)], "segment 0"),
])
def test_bad_segments_are_refused(segments, match):
    with pytest.raises(ValueError, match=match):
        Track.from_segments(segments)


def test_bad_direction_and_points_are_refused():
    with pytest.raises(ValueError, match="direction"):
        s_curve(100.0, direction=0)
    with pytest.raises(ValueError, match="non-finite"):
        s_curve(100.0).project(np.array([np.nan]), np.array([0.0]))
    with pytest.raises(ValueError, match="same shape"):
        s_curve(100.0).project(np.zeros(3), np.zeros(2))


segment = st.tuples(
    st.floats(5.0, 200.0),
    st.one_of(st.just(0.0), st.floats(-0.02, 0.02).filter(lambda k: abs(k) > 1e-4)),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(segment, min_size=1, max_size=6), st.floats(0.0, 1.0), st.floats(-1.0, 1.0))
def test_projection_property_on_random_roads(segments, frac, offset):
    track = Track.from_segments(segments)
    s = np.array([frac * track.length])
    q = _offset_points(track, s, np.array([offset]))
    p = track.project(q[:, 0], q[:, 1])
    # The foot point found is at least as close as the one we offset from, and
    # |y_e| is the distance to it.
    foot = track.point_at(p.s)
    dist = np.linalg.norm(q - foot, axis=-1)
    assert dist[0] <= abs(offset) + 1e-9
    assert abs(p.y_e[0]) == pytest.approx(dist[0], abs=1e-9)
    # Roads that turn little in total cannot come back near themselves: there the
    # projection recovers the exact arc length and offset.
    if np.sum(np.abs(track.curvatures) * track.lengths) < math.pi / 2:
        assert p.s[0] == pytest.approx(s[0], abs=1e-6)
        assert p.y_e[0] == pytest.approx(offset, abs=1e-6)


def test_mean_abs_curvature_does_not_cancel_across_a_reversal():
    track = s_curve(100.0, straight=50.0, arc=100.0)
    junction = 150.0  # end of the first turn, start of the opposite one
    s = np.array(junction - 20.0)
    assert track.mean_curvature(s, np.array(40.0)) == pytest.approx(0.0, abs=1e-12)
    assert track.mean_abs_curvature(s, np.array(40.0)) == pytest.approx(0.01)
    assert track.turned_at(np.array(track.length)) == pytest.approx(2.0)  # two turns of 1 rad


def test_speed_preview_has_no_step_anywhere_on_a_road():
    """The speed law's input moves continuously: the largest change over 1 cm is the slope
    of the 10 m look-back, never a step of the road's 0.01 1/m."""
    from tasks.guidance import sharpness_ahead

    track = s_curve(100.0, straight=50.0, arc=100.0)
    s = np.arange(0.0, track.length, 0.01)
    k = sharpness_ahead(track, s, np.full_like(s, 20.0), 2.0)
    assert np.max(np.abs(np.diff(k))) < 0.01 * 0.01 / 10.0 * 1.01
    assert np.max(k) == pytest.approx(0.01) and k[0] == 0.0 and k[-1] == 0.0


def test_previews_ramp_the_steering_input_and_keep_the_speed_input_sharp():
    from tasks.guidance import guidance, preview_curvature, sharpness_ahead

    track = s_curve(100.0, straight=50.0, arc=100.0)
    # 0.5 s at 20 m/s = 10 m ahead: half straight, half left turn.
    assert preview_curvature(track, np.array(45.0), np.array(20.0), 0.5) == pytest.approx(0.005)
    # Across the reversal (s = 150) the steering preview ramps from +k to -k ...
    ramp = preview_curvature(track, np.array([141.0, 145.0, 149.0]), np.array(20.0), 0.5)
    np.testing.assert_allclose(ramp, [0.008, 0.0, -0.008], atol=1e-12)
    # ... while the speed preview (2 s = 40 m ahead) keeps the magnitude through the reversal
    # and sees a turn coming: a quarter of the window on it 30 m before, all of it from 40 m
    # in; its look-back (0.5 s = 10 m) holds the turn until the car leaves it at s = 250 and
    # fades it over the next 10 m.
    s = np.array([5.0, 10.0, 20.0, 30.0, 145.0, 220.0, 240.0, 249.0, 251.0, 255.0, 260.0])
    np.testing.assert_allclose(sharpness_ahead(track, s, np.array(20.0), 2.0),
                               [0.0, 0.0, 0.0025, 0.005, 0.01, 0.01, 0.01, 0.01, 0.009, 0.005, 0.0], atol=1e-12)
    assert sharpness_ahead(track, s, np.array(20.0), 0.0) == pytest.approx(np.abs(track.curvature_at(s)))
    g = guidance(track, *track.point_at(np.array(30.0)), 0.0, 20.0, preview_time=0.5, speed_preview_time=2.0)
    assert g.rho_hat == pytest.approx(0.0) and g.rho_ahead == pytest.approx(20.0 * 0.005)
    assert preview_curvature(track, np.array(160.0), np.array(20.0), 0.5) == pytest.approx(-0.01)
    assert preview_curvature(track, np.array(160.0), np.array(20.0), 0.0) == pytest.approx(-0.01)


# -- a car followed along the road (issue 21: progress on roads that turn through a circle) -----


def test_a_followed_point_keeps_its_own_part_of_a_road_that_circles_back():
    """The arc after 30 m of straight turns through 7.4 rad and passes (31, 0) again near
    s = 293 m; the nearest point anywhere is there, the followed car's is at 31 m."""
    track = Track.from_segments([(30.0, 0.0), (309.225, 0.02395)])
    assert track.project(np.array(31.0), np.array(0.0), near=30.0).s == pytest.approx(31.0, abs=1e-3)
    assert track.project(np.array(31.0), np.array(0.0), near=290.0).s == pytest.approx(293.3, abs=0.1)


@pytest.mark.parametrize("k", [1e-20, 1e-16, 1e-12, 1e-309, -1e-18])
def test_near_zero_curvature_projects_as_a_straight(k):
    track = Track.from_segments([(100.0, k)])
    with np.errstate(over="raise", divide="raise", invalid="raise"):  # no overflow: no circle centre 1/k away
        p = track.project(np.array(50.0), np.array(0.5))
    assert p.s == pytest.approx(50.0, abs=1e-9) and p.y_e == pytest.approx(0.5, abs=1e-8)  # 1e-8: the arc itself


def _drive_kinematic(track: Track, speed: float = 20.0, dt: float = 0.1):
    """A kinematic car on ``track`` under a lane-keeping law (curvature feed-forward plus a
    critically damped correction), followed along the road as the task follows its car.
    Returns per step: arc length, lateral error, heading error, curvature, distance driven."""
    from tasks.guidance import guidance

    x, y = track.point_at(0.0)
    psi, s = float(track.heading_at(0.0)), 0.0
    rows = []
    for _ in range(int(2 * track.length / (speed * dt)) + 20):
        g = guidance(track, np.array(x), np.array(y), np.array(psi), np.array(speed), near=s)
        s, y_e, psi_e, k = float(g.s), float(g.y_e), float(g.psi_e), float(g.curvature)
        rows.append((s, y_e, psi_e, k))
        if s >= track.length - 0.1:
            break
        c = k - (y_e + 2.0 * speed * math.sin(psi_e)) / speed ** 2  # y_e'' = -y_e - 2 y_e'
        half = psi + 0.5 * c * speed * dt
        x, y, psi = x + speed * dt * math.cos(half), y + speed * dt * math.sin(half), psi + c * speed * dt
    return np.array(rows)


segment_21 = st.tuples(st.floats(1.0, 500.0), st.one_of(st.just(0.0), st.floats(-1 / 30, 1 / 30)))


@settings(max_examples=40, deadline=None)
@given(st.lists(segment_21, min_size=1, max_size=50))
def test_progress_follows_the_car_on_random_roads(segments):
    """Random roads of 1-50 segments (1-500 m, |k| <= 1/30: full circles, roads that cross and
    pass near themselves): progress never goes back, never jumps, and reaches the end."""
    track = Track.from_segments(segments)
    speed, dt = 20.0, 0.1
    rows = _drive_kinematic(track, speed, dt)
    s, y_e, psi_e, k = rows.T
    ds = np.diff(s)
    # Along the road a car moves v cos(psi_e) / (1 - k y_e) per unit time; its lateral error is
    # small under this law, so progress per step stays close to v dt.
    assert np.all(ds >= 0.0), f"progress went back by {-ds.min():.3f} m at s = {s[np.argmin(ds)]:.1f}"
    assert np.all(ds <= 1.2 * speed * dt), f"progress jumped by {ds.max():.1f} m at s = {s[np.argmax(ds)]:.1f}"
    assert s[-1] >= track.length - 0.1 and np.max(np.abs(y_e)) < 1.0


def test_one_car_followed_compiled_matches_the_batched_projection_and_previews():
    """tasks.guidance.follow_one (compiled: the MuJoCo task's path) against the numpy path, on
    the training curves, generated roads and the fitted waypoint road, from points on and off
    the road."""
    import tasks
    from tasks import guidance as guidance_lib
    from tasks.road_files import load_road

    rng = np.random.default_rng(7)
    roads = [r.track for r in tasks.roads("training")] + [r.track for r in tasks.roads("evaluation")[::8]]
    roads.append(load_road("examples/roads/circuit.csv", 20.0).spec.track)
    worst = 0.0
    for track in roads:
        for _ in range(60):
            s = float(rng.uniform(-5.0, track.length + 5.0))
            h = float(track.heading_at(s))
            off = float(rng.normal() * 2.0)
            px, py = track.point_at(s)
            x, y = float(px - np.sin(h) * off + rng.normal() * 0.3), float(py + np.cos(h) * off + rng.normal() * 0.3)
            psi, v = float(h + rng.normal() * 0.1), float(rng.uniform(-1.0, 45.0))
            near = float(np.clip(s + rng.normal() * 3.0, 0.0, track.length))
            for preview, speed_preview in ((0.25, 2.0), (0.0, 0.0), (0.5, 0.0)):
                a = guidance_lib.follow_one(track, x, y, psi, v, preview, speed_preview, near)
                b = guidance_lib.guidance(track, np.array(x), y, psi, v, preview, speed_preview, near=np.array(near))
                worst = max(worst, *(abs(float(getattr(a, f)) - float(getattr(b, f))) for f in a._fields))
    assert worst < 1e-9
    # Floats in take the plain path (what the task passes), and give floats.
    g = guidance_lib.guidance(roads[0], 10.0, 0.5, 0.0, 20.0, 0.25, 2.0, near=10.0)
    assert isinstance(g.y_e, float) and g.y_e == pytest.approx(0.5)
