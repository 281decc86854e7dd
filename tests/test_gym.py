"""Gymnasium access through shimmy's dm_control wrapper (``tasks.gym``)."""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
pytest.importorskip("shimmy")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import tasks  # noqa: E402
import tasks.gym  # noqa: E402, F401  (registers the ids)


def test_every_registered_task_has_a_gymnasium_id():
    assert tasks.gym.IDS == [f"dhpcar/{name}-v0" for name in tasks.TASK_NAMES]


def test_a_training_curve_made_by_id_passes_gymnasiums_environment_checker():
    env = gymnasium.make("dhpcar/s_curve_04-v0")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert set(obs) == {"state", "road", "pose", "lateral_acceleration", "progress"}
    np.testing.assert_allclose(env.action_space.low, tasks.ACTION_SPEC.minimum)
    total = 0.0
    for _ in range(50):
        obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.01]))
        total += reward
        assert env.observation_space.contains(obs) and 0.0 < reward <= 1.0 and not terminated
    assert obs["progress"][0] > 20.0  # it drove a second along the road


def test_keyword_arguments_reach_the_task():
    track = tasks.Track.from_segments([(300.0, 0.0)], start=(5.0, 5.0, 1.0))
    env = gymnasium.make("dhpcar/drive-v0", track=track, speed=25.0, cost="U1")
    obs, _ = env.reset()
    task = env.unwrapped._env.task  # shimmy keeps the dm_control environment here
    assert task.speed == 25.0 and task.cost_name == "U1"
    np.testing.assert_allclose(obs["pose"][:2], [5.0, 5.0], atol=1e-6)
