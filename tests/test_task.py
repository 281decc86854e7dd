"""dm_control conformance of every registered task, and the task's contract."""

import numpy as np
import pytest
from dm_control.rl import control

import tasks
from dhp.evaluate.rollout import drive
from tasks.car import TYRE_MODES
from tasks.cost import primary_cost
from tasks.track import Track

SHORT = Track.from_segments([(60.0, 0.0), (40.0, 0.01)])


@pytest.fixture(scope="module", params=[(n, t) for n in tasks.TASK_NAMES for t in TYRE_MODES],
                ids=lambda p: f"{p[0]}-{p[1]}")
def env(request):
    name, tyres = request.param
    if name == "drive":
        return tasks.load("drive", track=SHORT, speed=20.0, init_noise=1.0, random=3, tyres=tyres)
    return tasks.load(name, init_noise=1.0, random=3, tyres=tyres)


def _rollout(env, steps, action=(0.0, 0.0)):
    ts = env.reset()
    out = [ts]
    for _ in range(steps):
        ts = env.step(np.array(action))
        out.append(ts)
        if ts.last():
            break
    return out


def test_observation_specs_match_observations(env):
    spec = env.observation_spec()
    ts = env.reset()
    assert list(spec) == list(ts.observation) == ["state", "road", "pose", "lateral_acceleration", "progress"]
    for name, value in ts.observation.items():
        assert value.shape == spec[name].shape and value.dtype == spec[name].dtype, name


def test_values_are_finite_and_rewards_in_unit_range(env):
    for ts in _rollout(env, 25)[1:]:
        for value in ts.observation.values():
            assert np.all(np.isfinite(value))
        assert 0.0 <= ts.reward <= 1.0


def test_same_seed_gives_the_same_episode(env):
    task = env.task
    tyres = env.physics.tyres
    make = lambda seed: tasks.load("drive", track=task.track, speed=task.speed, init_noise=1.0,  # noqa: E731
                                   random=seed, tyres=tyres)
    a, b = _rollout(make(7), 10, (0.01, 0.02)), _rollout(make(7), 10, (0.01, 0.02))
    for ta, tb in zip(a, b):
        for name in ta.observation:
            np.testing.assert_array_equal(ta.observation[name], tb.observation[name])
    c = _rollout(make(8), 0)
    assert not np.array_equal(a[0].observation["state"], c[0].observation["state"])


def test_observation_arrays_do_not_share_memory(env):
    ts = env.reset()
    arrays = list(ts.observation.values())
    again = env.step(np.zeros(2)).observation
    for i, x in enumerate(arrays):
        for y in arrays[i + 1:] + list(again.values()):
            assert not np.shares_memory(x, y)


def test_random_actions_inside_the_spec_give_a_first_step_then_rewards_and_discounts(env):
    """As dm_control's suite_test: the first time step has no reward or discount; later ones have
    a reward in [0, 1] and a discount of 1 (0 only on a crash)."""
    spec = env.action_spec()
    rng = np.random.default_rng(0)
    ts = env.reset()
    assert ts.first() and ts.reward is None and ts.discount is None
    for _ in range(15):
        ts = env.step(rng.uniform(spec.minimum, spec.maximum))
        assert 0.0 <= ts.reward <= 1.0
        assert ts.discount == (0.0 if env.task.status == "crashed" else 1.0)
        if ts.last():
            break


def test_action_spec_has_real_bounds(env):
    spec = env.action_spec()
    assert spec.shape == (2,)
    assert np.all(np.isfinite(spec.minimum)) and np.all(np.isfinite(spec.maximum))
    assert np.all(spec.minimum < 0) and np.all(spec.maximum > 0)


def test_state_road_and_cost_agree_with_the_paper_definitions():
    env = tasks.load("drive", track=SHORT, speed=20.0, cost="U2")
    ts = env.reset()
    for _ in range(60):
        ts = env.step(np.array([0.005, 0.05]))
    R, road = ts.observation["state"], ts.observation["road"]
    assert R[1] == pytest.approx(env.physics.speed())
    assert R[5] == pytest.approx(R[1] - 20.0)  # v_e = v - v_hat
    assert road[2] == 20.0
    assert env.task.cost == pytest.approx(float(primary_cost("U2", R, road[4])))
    assert ts.reward == pytest.approx(1.0 / (1.0 + env.task.cost))


def test_speed_preview_sees_a_sharp_turn_the_steering_preview_does_not_yet():
    from tasks.track import Track

    track = Track.from_segments([(10.0, 0.0), (100.0, 0.02)])  # 10 m straight, then r = 50 m
    env = tasks.load("drive", track=track, speed=20.0, cost="U2", preview_time=0.25, speed_preview_time=2.0)
    ts = env.reset()
    rho_hat, rho_ahead = ts.observation["road"][[0, 4]]
    assert rho_hat == pytest.approx(0.0, abs=1e-9)  # 5 m ahead: still the straight
    assert rho_ahead == pytest.approx(20.0 * 0.02 * 30.0 / 40.0, rel=1e-6)  # 30 of the next 40 m turn
    excess = rho_ahead * 20.0 - 4.5  # U2 penalises what the road ahead asks at this speed
    assert env.task.cost >= 5.0 * excess ** 2
    assert env.task.cost == pytest.approx(float(primary_cost("U2", ts.observation["state"], rho_ahead)))


def test_start_is_on_the_centreline_at_nominal_speed_with_wheels_rolling():
    env = tasks.load("s_curve_04")
    R = env.reset().observation["state"]
    assert R[1] == pytest.approx(30.0, abs=1e-6) and R[3] == pytest.approx(0.0, abs=1e-9)
    spin = env.physics.wheel_speeds() * env.physics.wheel_radius
    np.testing.assert_allclose(spin, 30.0, rtol=1e-6)
    ts = env.step(np.zeros(2))
    assert abs(ts.observation["state"][6]) < 1.0  # no start-up jolt in v_dot


def test_crash_ends_the_episode_with_discount_zero():
    env = tasks.load("drive", track=Track.from_segments([(400.0, 0.0)]), speed=20.0)
    steps = _rollout(env, 500, action=(0.05, 0.0))
    assert steps[-1].last() and steps[-1].discount == 0.0
    assert env.task.status == "crashed"
    assert abs(steps[-1].observation["state"][3]) > 1.5


def test_end_of_road_ends_the_episode_with_discount_one():
    env = tasks.load("drive", track=Track.from_segments([(50.0, 0.0)]), speed=25.0)
    steps = _rollout(env, 500)
    assert steps[-1].last() and steps[-1].discount == 1.0 and env.task.status == "finished"
    assert len(steps) - 1 == pytest.approx(50.0 / 25.0 / 0.02, abs=3)


@pytest.mark.parametrize("kwargs, match", [
    (dict(speed=50.0), "speed"),
    (dict(speed=2.0), "speed"),
    (dict(speed=float("nan")), "speed"),
    (dict(speed=20.0, cost="U9"), "cost"),
    (dict(speed=20.0, tyres="slicks"), "tyres"),
    (dict(speed=20.0, preview_time=-1.0), "preview_time"),
    (dict(speed=20.0, speed_preview_time=4.0), "speed_preview_time"),
    (dict(speed=20.0, init_noise=-0.5), "init_noise"),
])
def test_bad_task_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        tasks.load("drive", track=SHORT, **kwargs)


def test_unknown_names_and_missing_roads_are_refused():
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        tasks.load("nope")
    with pytest.raises(ValueError, match="track= and speed="):
        tasks.load("drive", speed=20.0)
    with pytest.raises(ValueError, match="fixes its own speed"):
        tasks.load("s_curve_01", speed=20.0)


@pytest.mark.parametrize("action, match", [
    (np.zeros(3), "shape"),
    (np.array([np.nan, 0.0]), "finite"),
    (np.array([0.0, np.inf]), "finite"),
])
def test_bad_actions_are_refused_before_reaching_mujoco(action, match):
    env = tasks.load("drive", track=SHORT, speed=20.0)
    env.reset()
    ctrl = env.physics.data.ctrl.copy()
    with pytest.raises(ValueError, match=match):
        env.step(action)
    np.testing.assert_array_equal(env.physics.data.ctrl, ctrl)
    assert np.all(np.isfinite(env.physics.data.ctrl))


def test_out_of_range_actions_are_clipped():
    env = tasks.load("drive", track=SHORT, speed=20.0)
    env.reset()
    env.step(np.array([3.0, -7.0]))
    assert env.physics.command() == (0.5, -1.0)


def test_a_physics_divergence_surfaces_as_an_error():
    env = tasks.load("drive", track=SHORT, speed=20.0)
    env.reset()
    env.physics.data.qvel[2] = 1e12
    with pytest.raises(control.PhysicsError):
        env.step(np.zeros(2))


def test_a_rendered_frame_shows_the_car_on_the_road():
    env = tasks.load("s_curve_01")
    env.reset()
    frame = env.physics.render(240, 320, camera_id="chase")
    assert frame.shape == (240, 320, 3) and frame.std() > 10  # not blank
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    assert np.mean((r > 120) & (g < 60) & (b < 60)) > 0.004  # the red car body (~0.8 % of the frame)
    asphalt = (abs(r - g) < 10) & (abs(g - b) < 12) & (r > 40) & (r < 110)
    assert asphalt.mean() > 0.05  # the grey road surface


def test_the_start_of_a_road_that_turns_through_a_full_circle_is_its_start():
    """410 m at k = 0.02569 turns through 10.5 rad: the nearest point anywhere to the start is
    244.6 m along; the car is followed from s = 0."""
    env = tasks.load("drive", track=Track.from_segments([(410.561, 0.02569)]), speed=25.0)
    assert env.reset().observation["progress"][0] == pytest.approx(0.0, abs=1e-6)


def test_a_road_that_circles_back_is_driven_to_its_end():
    """A 565 m arc of radius 30 m between two straights: it used to end "finished" after about
    104 m of 665, where the arc passes the start again."""
    track = Track.from_segments([(50.0, 0.0), (565.5, 1 / 30), (50.0, 0.0)])
    env = tasks.load("drive", track=track, speed=12.0)
    progress = []

    def lane_keeping(obs):
        R, road = obs["state"], obs["road"]
        progress.append(obs["progress"][0])
        return [2.5 * road[3] - 0.1 * R[3] - 0.8 * R[4], 0.01 + 0.05 * (12.0 - R[1])]

    trace = drive(env, lane_keeping)
    assert trace.status == "finished"
    assert trace.time[-1] == pytest.approx(track.length / 12.0, rel=0.05)
    assert np.all(np.diff(progress) > 0) and np.max(np.diff(progress)) < 2 * 12.0 * 0.02


@pytest.mark.parametrize("start", [(0.0, 10.0, 0.0), (-250.0, 40.0, 2.5), (1e4, -3e3, -1.0)])
def test_a_road_may_start_anywhere_heading_anywhere(start):
    """The first observation is taken after the car is placed (it was taken on the zeroed
    reset state: a road not starting at the origin crashed at reset)."""
    env = tasks.load("drive", track=Track.from_segments([(200.0, 0.0), (100.0, 0.01)], start=start), speed=20.0)
    ts = env.reset()
    assert env.task.status == "running"
    np.testing.assert_allclose(ts.observation["pose"][:2], start[:2], atol=1e-6)
    np.testing.assert_allclose(ts.observation["state"][3:5], 0.0, atol=1e-6)
    ts = env.step([0.0, 0.0])
    assert ts.mid() and ts.discount == 1.0 and env.task.status == "running"


def test_flat_observations_and_environment_kwargs_pass_through():
    """``environment_kwargs`` reach dm_control's Environment: a flattened observation, a time limit."""
    env = tasks.load("s_curve_01", environment_kwargs={"flat_observation": True, "time_limit": 1.0})
    ts = env.reset()
    assert list(ts.observation) == ["observations"] and ts.observation["observations"].shape == (7 + 5 + 3 + 1 + 2,)
    steps = 0
    while not ts.last():
        ts = env.step(np.zeros(2))
        steps += 1
    assert steps == 50 and ts.discount == 1.0  # a time limit ends the episode, not a crash


@pytest.mark.parametrize("heading", [0.0, 1.0, np.pi, -2.5])
def test_a_road_heading_anywhere_is_driven_the_same(heading):
    """The same road, placed anywhere and heading anywhere, gives the same state at every step."""
    segments = [(80.0, 0.0), (60.0, 0.02)]
    here = tasks.load("drive", track=Track.from_segments(segments), speed=20.0)
    there = tasks.load("drive", track=Track.from_segments(segments, start=(-300.0, 700.0, heading)), speed=20.0)
    a, b = _rollout(here, 60, (0.02, 0.01)), _rollout(there, 60, (0.02, 0.01))
    for ta, tb in zip(a, b):
        np.testing.assert_allclose(ta.observation["state"], tb.observation["state"], atol=2e-6)
        np.testing.assert_allclose(ta.observation["progress"], tb.observation["progress"], atol=1e-5)


@pytest.mark.parametrize("tyres", ["magic_formula", "contact"])
def test_wheel_speeds_are_continuous_across_the_first_step_after_a_reset(tyres):
    """dm_control's reset ends with a forward pass with actuation off; the first step after it
    once kicked all four wheels from 100 to 183 rad/s at 30 m/s."""
    env = tasks.load("drive", track=Track.from_segments([(500.0, 0.0)]), speed=30.0, tyres=tyres)
    for _ in range(2):  # the first episode and a later one
        env.reset()
        physics = env.physics
        before = physics.wheel_speeds()
        physics.set_command(0.0, 0.0)
        physics.step(1)
        np.testing.assert_allclose(physics.wheel_speeds(), before, rtol=1e-3)
        physics.step(1)
        np.testing.assert_allclose(physics.wheel_speeds(), before, rtol=1e-3)
