"""Drive a policy through a dm_control task and keep every step as arrays."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tasks.interface import STATE_NAMES

Policy = Callable[[dict], np.ndarray]


@dataclass(frozen=True)
class Trace:
    """One episode, one row per control step (the reset observation is row 0)."""

    time: np.ndarray  # (T,) s
    state: np.ndarray  # (T, 7) R
    road: np.ndarray  # (T, 5) [rho_hat, psi_hat, v_hat, curvature, rho_ahead]
    pose: np.ndarray  # (T, 3) [x, y, psi]
    lateral_acceleration: np.ndarray  # (T,) m/s^2
    action: np.ndarray  # (T, 2) action applied *after* row t (last row repeats)
    cost: np.ndarray  # (T,) primary cost U at row t
    status: str  # "finished", "crashed" or "timeout"
    bodies: dict | None = None  # MuJoCo only: body name -> (T, 7) [x, y, z, qw, qx, qy, qz]
    frames: np.ndarray | None = None  # MuJoCo with a camera only: (F, H, W, 3) uint8 frames
    frame_time: np.ndarray | None = None  # (F,) s, when each frame was taken
    vehicle: object = None  # MuJoCo only: the tasks.vehicles.Vehicle that drove (its shapes are recorded)

    def __len__(self) -> int:
        return len(self.time)


RECORDED_BODIES = ("chassis", "wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr")


@dataclass(frozen=True)
class Camera:
    """Frames of one of the car's MJCF cameras, taken while driving (offscreen, EGL)."""

    name: str = "chase"
    width: int = 320
    height: int = 180
    fps: float = 5.0

    def __post_init__(self):
        if not (16 <= self.width <= 1920 and 16 <= self.height <= 1080 and 0 < self.fps <= 50):
            raise ValueError(f"camera size must be 16-1920 x 16-1080 px at 0-50 fps, got "
                             f"{self.width}x{self.height} at {self.fps}")


class Recorder:
    """The rows of one MuJoCo episode as it is driven, and the :class:`Trace` they make: every
    observation with its cost and the poses of the recorded bodies, every applied action."""

    def __init__(self, env):
        self.env = env
        physics = env.physics
        self._bodies = [physics.model.name2id(name, "body") for name in RECORDED_BODIES]
        self._xpos, self._xquat = physics.data.xpos, physics.data.xquat  # views of mjData (read every step)
        self.rows = {k: [] for k in ("state", "road", "pose", "lateral_acceleration", "action", "cost")}
        self.poses = []

    def observed(self, obs, cost: float) -> None:
        bodies = self._bodies
        self.poses.append(np.concatenate([self._xpos[bodies], self._xquat[bodies]], axis=1))
        for key in ("state", "road", "pose"):
            self.rows[key].append(obs[key])
        self.rows["lateral_acceleration"].append(obs["lateral_acceleration"][0])
        self.rows["cost"].append(cost)

    def applied(self, action) -> None:
        self.rows["action"].append(np.asarray(action, dtype=float))

    def trace(self, **extra) -> Trace:
        """The episode so far (the last action repeats on the last row); ``extra``: more Trace fields."""
        rows = self.rows
        rows["action"].append(rows["action"][-1] if rows["action"] else np.zeros(2))
        task = self.env.task
        status = task.status if task.status != "running" else "timeout"
        arrays = {k: np.asarray(v, dtype=float) for k, v in rows.items()}
        stacked = np.asarray(self.poses)  # (T, bodies, 7)
        bodies = {name: stacked[:, i] for i, name in enumerate(RECORDED_BODIES)}
        return Trace(time=self.env.control_timestep() * np.arange(len(arrays["cost"])), status=status, bodies=bodies,
                     vehicle=getattr(self.env.physics, "vehicle", None), **arrays, **extra)


def drive(env, policy: Policy, max_steps: int | None = None, camera: Camera | None = None) -> Trace:
    """Run one episode of ``env`` (a ``tasks`` environment) under ``policy``; the poses of
    the chassis and wheels are kept for the 3D recording, and with ``camera`` its frames."""
    return drive_many([env], lambda observations, cars: [policy(obs) for obs in observations], max_steps, camera)[0]


BatchPolicy = Callable[[list, list], Sequence]  # (observations, their cars' indices) -> actions


def drive_many(envs, policy: BatchPolicy, max_steps: int | None = None, camera: Camera | None = None,
               threads: int = 1, progress: Callable[[float], None] | None = None) -> list[Trace]:
    """One episode of every environment of ``envs`` at once (:class:`tasks.batch.Batch`, the
    physics on ``threads`` threads): each control step ``policy(observations, cars)`` gets the
    observations of the cars still driving and their indices in ``envs``, in order, and
    returns their actions. The traces
    are those :func:`drive` gives car by car, bit for bit (``tests/test_batch.py``).
    ``progress(fraction)``: called as cars end their episodes (the fraction ended)."""
    from tasks.batch import Batch

    dt = envs[0].control_timestep()
    recorders = [Recorder(env) for env in envs]
    frames = [([], []) for _ in envs]
    every = max(1, int(round(1.0 / (camera.fps * dt)))) if camera is not None else 0

    def film(i, step):
        if camera is not None and step % every == 0:
            frames[i][0].append(envs[i].physics.render(camera.height, camera.width, camera_id=camera.name))
            frames[i][1].append(step)

    with Batch(envs, threads=threads) as batch:
        steps = batch.reset()
        for i, (recorder, ts) in enumerate(zip(recorders, steps)):
            recorder.observed(ts.observation, envs[i].task.cost)
            film(i, 0)
        driving = [i for i, ts in enumerate(steps) if not ts.last()]
        observations = [ts.observation for ts in steps]
        k = 0
        while driving and (max_steps is None or k < max_steps):
            actions = [np.asarray(a, dtype=float) for a in policy([observations[i] for i in driving], driving)]
            for i, action in zip(driving, actions):
                recorders[i].applied(action)
            k += 1
            still = []
            for i, ts in zip(driving, batch.step(actions, which=driving)):
                recorders[i].observed(ts.observation, envs[i].task.cost)
                observations[i] = ts.observation
                film(i, k)
                if not ts.last():
                    still.append(i)
            if progress is not None and len(still) < len(driving):
                progress(1.0 - len(still) / len(envs))
            driving = still
    traces = []
    for recorder, (shots, shot_steps) in zip(recorders, frames):
        film_arrays = {"frames": np.asarray(shots, dtype=np.uint8), "frame_time": dt * np.asarray(shot_steps)} \
            if camera is not None else {}
        traces.append(recorder.trace(**film_arrays))
    return traces


def drive_surrogate(surrogate, policy_forward, cost, max_time: float = 60.0) -> list[Trace]:
    """Drive every car of ``surrogate`` once along its road (no learning), batched.

    ``policy_forward(R, road) -> u`` (N, 2); ``cost`` is a ``dhp.learn.cost`` object. A car's
    episode ends at the end of its road or on a crash, as in the MuJoCo task.
    """
    from tasks.guidance import CRASH_LATERAL_ERROR, at_end

    dt = surrogate.dt
    X = surrogate.start()
    n = X.shape[0]
    u = np.zeros((n, 2))
    length = surrogate.roads.length()
    rows = {k: [] for k in ("state", "road", "pose", "lateral_acceleration", "action", "cost")}
    status = np.array(["running"] * n, dtype=object)
    last = np.zeros(n, dtype=int)
    for k in range(int(round(max_time / dt)) + 1):
        R, road = surrogate.observe(X, u)
        u_next = np.asarray(policy_forward(R, road), dtype=float)
        rows["state"].append(R[:, :len(STATE_NAMES)])  # the task's R (a servo's states are the model's)
        rows["road"].append(road)
        rows["pose"].append(surrogate.pose(X))
        rows["lateral_acceleration"].append(surrogate.lateral_acceleration(X, u))
        rows["cost"].append(cost.evaluate(R, u, road)[0])
        rows["action"].append(u_next)
        running = status == "running"
        crashed = running & (np.abs(X[:, 4]) > CRASH_LATERAL_ERROR)
        finished = running & ~crashed & at_end(X[:, 3], length)
        status[crashed], status[finished] = "crashed", "finished"
        last[running] = k
        if not np.any(status == "running"):
            break
        X, u = surrogate.step(X, u_next).X, u_next
    arrays = {key: np.asarray(v, dtype=float) for key, v in rows.items()}
    traces = []
    for i in range(n):
        T = last[i] + 1
        traces.append(Trace(time=dt * np.arange(T), status=str(status[i]) if status[i] != "running" else "timeout",
                            **{key: a[:T, i] for key, a in arrays.items()}))
    return traces
