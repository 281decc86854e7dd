"""The guidance task: drive a road at a target speed, in dm_control's suite style."""

from __future__ import annotations

import collections
import math
import numbers

import dm_env
import numpy as np
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from tasks import car
from tasks import cost as cost_lib
from tasks import guidance as guidance_lib
from tasks.interface import ACTION_SPEC, CONTROL_TIMESTEP, SPEED_RANGE
from tasks.track import Track

DEFAULT_PREVIEW_TIME = guidance_lib.STEER_PREVIEW_TIME  # s, rho_hat's look-ahead (tasks.guidance)
DEFAULT_SPEED_PREVIEW_TIME = guidance_lib.SPEED_PREVIEW_TIME  # s, rho_ahead's look-ahead
_INIT_NOISE = np.array([0.2, 0.02, 1.0])  # std of y_e (m), psi_e (rad), v (m/s) at init_noise=1
_MAX_INIT_NOISE = 3.0


def make_environment(
    track: Track,
    speed: float,
    cost: str = "U2",
    tyres: str = "magic_formula",
    preview_time: float = DEFAULT_PREVIEW_TIME,
    speed_preview_time: float = DEFAULT_SPEED_PREVIEW_TIME,
    init_noise: float = 0.0,
    random=None,
    crash_lateral_error: float | None = guidance_lib.CRASH_LATERAL_ERROR,
    physics: car.Physics | None = None,
    environment_kwargs: dict | None = None,
    vehicle="paper",
    actuation: str = "compiled",
) -> Environment:
    """An :class:`Environment` driving ``track`` at nominal ``speed``; see :class:`Drive`. ``vehicle``: a
    registered car's name (``tasks.vehicles``), a JSON file of one, or a ``Vehicle``; ``actuation``:
    ``"compiled"`` or the Python reference ``"python"`` (``tasks.car.Physics.build``)."""
    task = Drive(track, speed, cost=cost, preview_time=preview_time, speed_preview_time=speed_preview_time,
                 init_noise=init_noise, random=random, crash_lateral_error=crash_lateral_error)
    physics = physics or car.Physics.build(track, tyres=tyres, vehicle=vehicle, actuation=actuation)
    nominal = track.length / speed
    kwargs = dict(time_limit=2.5 * nominal + 10.0, control_timestep=CONTROL_TIMESTEP)
    kwargs.update(environment_kwargs or {})
    return Environment(physics, task, **kwargs)


class Environment(control.Environment):
    """dm_control's ``Environment`` with its step in two public halves around the physics
    (:meth:`begin_step`, :meth:`finish_step`), so that :class:`tasks.batch.Batch` can step
    the physics of several cars at once. :meth:`step` is the two halves around
    ``physics.step``, line for line dm_control's own step (``dm-control`` is pinned)."""

    @property
    def n_sub_steps(self) -> int:
        """Physics steps per control step."""
        return self._n_sub_steps

    def begin_step(self, action) -> dm_env.TimeStep | None:
        """The task takes ``action``; returns the reset's first TimeStep instead when the last
        step ended the episode (then the physics must not be stepped)."""
        if self._reset_next_step:
            return self.reset()
        self._task.before_step(action, self._physics)
        return None

    def finish_step(self) -> dm_env.TimeStep:
        """After ``physics.step(n_sub_steps)``: the task observes, rewards and ends the episode."""
        self._task.after_step(self._physics)
        reward = self._task.get_reward(self._physics)
        observation = self._task.get_observation(self._physics)
        if self._flat_observation:
            observation = control.flatten_observation(observation)
        self._step_count += 1
        discount = 1.0 if self._step_count >= self._step_limit else self._task.get_termination(self._physics)
        if discount is not None:
            self._reset_next_step = True
            return dm_env.TimeStep(dm_env.StepType.LAST, reward, discount, observation)
        return dm_env.TimeStep(dm_env.StepType.MID, reward, 1.0, observation)

    def step(self, action) -> dm_env.TimeStep:
        first = self.begin_step(action)
        if first is not None:
            return first
        self._physics.step(self._n_sub_steps)
        return self.finish_step()


def _is_number(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


class Drive(base.Task):
    """Follow a road's centreline at its nominal speed (Schultz, Shannon, Lendaris 2001).

    Action, shape (2,): ``[delta_f, kappa]``: front wheel angle of the single-track
    model (rad, [-0.5, 0.5]; Ackermann per wheel, slewed at 1 rad/s) and front
    longitudinal slip (-, [-1, 1]; -1 locked, 0 free rolling). Finite values outside
    the bounds are clipped; NaN/Inf or a wrong shape raises ``ValueError``.

    Observation (OrderedDict, float64 copies):
      * ``state`` (7,): ``R = [beta rad, v m/s, rho rad/s, y_e m, psi_e rad, v_e m/s, v_dot m/s^2]``
      * ``road`` (5,): ``[rho_hat rad/s, psi_hat rad, v_hat m/s, curvature 1/m, rho_ahead rad/s]``
        (``rho_hat`` previews ``preview_time``, ``rho_ahead`` ``speed_preview_time``
        seconds of road; see :mod:`tasks.guidance`)
      * ``pose`` (3,): ``[x0 m, y0 m, psi rad]`` of the CG
      * ``lateral_acceleration`` (1,): m/s^2, positive to the left
      * ``progress`` (2,): ``[s m, s / road length]``

    Reward: ``1 / (1 + U)`` in (0, 1] with ``U`` the paper's U1 or U2 (``cost``; U2's
    lateral acceleration is ``rho_ahead * v``);
    the raw cost of the last step is :attr:`cost`.

    Start: on the centreline at the road's start, heading along it, at the nominal
    speed, wheels rolling, suspension at its static ride height; with
    ``init_noise > 0`` the lateral offset, heading and speed get Gaussian
    perturbations from the task's seed (std 0.2 m, 0.02 rad, 1 m/s per unit).

    Termination: a crash (``|y_e| > 1.5 m``) ends the episode with discount 0, the
    end of the road with discount 1. :attr:`status` says which. ``crash_lateral_error=None``
    drives on off the road (open-loop identification manoeuvres).
    """

    def __init__(self, track: Track, speed: float, cost: str = "U2",
                 preview_time: float = DEFAULT_PREVIEW_TIME, speed_preview_time: float = DEFAULT_SPEED_PREVIEW_TIME,
                 init_noise: float = 0.0, random=None,
                 crash_lateral_error: float | None = guidance_lib.CRASH_LATERAL_ERROR):
        lo, hi = SPEED_RANGE
        if not (_is_number(speed) and math.isfinite(speed) and lo <= speed <= hi):
            raise ValueError(f"speed must be a number in [{lo}, {hi}] m/s, got {speed!r}")
        if not (_is_number(init_noise) and math.isfinite(init_noise) and 0.0 <= init_noise <= _MAX_INIT_NOISE):
            raise ValueError(f"init_noise must be a number in [0, {_MAX_INIT_NOISE}], got {init_noise!r}")
        if not isinstance(track, Track):
            raise TypeError(f"track must be a tasks.track.Track, got {type(track).__name__}")
        self.track = track
        self.speed = float(speed)
        self.cost_name = cost_lib.check_cost(cost)
        self.preview_time = guidance_lib.check_preview_time(preview_time)
        self.speed_preview_time = guidance_lib.check_preview_time(speed_preview_time, "speed_preview_time")
        self.init_noise = float(init_noise)
        if crash_lateral_error is not None and not (_is_number(crash_lateral_error) and crash_lateral_error > 0):
            raise ValueError(f"crash_lateral_error must be a number > 0 m or None, got {crash_lateral_error!r}")
        self.crash_lateral_error = crash_lateral_error
        self.status = "running"
        self.cost = 0.0
        self._s = 0.0  # m, arc length of the car's last projection (the road is followed from there)
        super().__init__(random=random)

    def action_spec(self, physics):
        return ACTION_SPEC

    def observation_spec(self, physics):
        shapes = (("state", 7), ("road", len(guidance_lib.ROAD_NAMES)), ("pose", 3), ("lateral_acceleration", 1),
                  ("progress", 2))
        return collections.OrderedDict(
            (name, specs.Array(shape=(n,), dtype=np.float64, name=name)) for name, n in shapes
        )

    def initialize_episode(self, physics):
        noise = self.random.normal(size=3) * _INIT_NOISE * self.init_noise
        x, y = self.track.point_at(0.0)
        h = float(self.track.heading_at(0.0))
        x, y = x - math.sin(h) * noise[0], y + math.cos(h) * noise[0]
        physics.place(x, y, h + noise[1], max(self.speed + noise[2], 0.0))
        physics.forward()  # positions and sensors of this state, before anything reads them
        self.status, self._s = "running", 0.0  # the car starts at the road's start
        super().initialize_episode(physics)  # ends in after_step, which observes the start

    def before_step(self, action, physics):
        try:
            action = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"action must be 2 numbers [delta_f, kappa], got {action!r}") from None
        if action.shape != (2,):
            raise ValueError(f"action must have shape (2,) [delta_f, kappa], got shape {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action.tolist()}")
        physics.set_command(action[0], action[1])

    def after_step(self, physics):
        self._update(physics)

    def _update(self, physics) -> None:
        x, y, _ = physics.position()
        psi, v = physics.heading(), physics.speed()
        g = guidance_lib.guidance(self.track, x, y, psi, v, self.preview_time, self.speed_preview_time,
                                  near=self._s)  # followed along the road from where it was
        v_dot, lat_acc = physics.path_accelerations()
        state = (physics.sideslip(), v, physics.yaw_rate(), float(g.y_e), float(g.psi_e), v - self.speed, v_dot)
        self._state = np.array(state)
        self._road = np.array([float(g.rho_hat), float(g.psi_road), self.speed, float(g.curvature),
                               float(g.rho_ahead)])
        self._pose = np.array([x, y, psi])
        self._lat_acc = lat_acc
        self._s = float(g.s)
        self.cost = float(cost_lib.primary_cost(self.cost_name, state, float(g.rho_ahead)))
        crashed, finished = guidance_lib.episode_end(float(g.y_e), self._s, self.track.length,
                                                     self.crash_lateral_error)
        if crashed:
            self.status = "crashed"
        elif finished:
            self.status = "finished"

    def get_observation(self, physics):
        obs = collections.OrderedDict()
        obs["state"] = self._state.copy()
        obs["road"] = self._road.copy()
        obs["pose"] = self._pose.copy()
        obs["lateral_acceleration"] = np.array([self._lat_acc])
        obs["progress"] = np.array([self._s, self._s / self.track.length])
        return obs

    def get_reward(self, physics):
        return float(cost_lib.reward_from_cost(self.cost))

    def get_termination(self, physics):
        if self.status == "crashed":
            return 0.0
        if self.status == "finished":
            return 1.0
        return None
