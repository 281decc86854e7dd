"""Several cars stepped together: each task's Python in turn, all their physics at once.

A validation, a comparison or a sweep drives many cars, each on its own road or with its
own car. :class:`Batch` steps a list of this package's environments
(:class:`tasks.driving.Environment`) in lockstep: every car's task takes its action, then
the physics of all of them runs on ``threads`` threads (MuJoCo releases the GIL inside
``mj_step``; the compiled actuation, :mod:`tasks.actuation`, has a row per car stepping at
once), then every task observes. Each car's physics is its own, so a batch gives the same
time steps, bit for bit, as stepping the environments one after another
(``tests/test_batch.py``).

    with Batch(envs, threads=2) as batch:
        steps = batch.reset()
        steps = batch.step(actions)               # one action per car
        steps = batch.step(actions, which=[0, 2])  # only these cars
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import dm_env

from tasks.actuation import SLOTS

MAX_THREADS = 16


class Batch:
    """Step ``envs`` (``tasks.load``'s environments) together; see the module's text."""

    def __init__(self, envs: Sequence, threads: int = 1):
        envs = list(envs)
        if not envs:
            raise ValueError("a batch needs at least one environment, got none")
        if not (isinstance(threads, int) and 1 <= threads <= MAX_THREADS):
            raise ValueError(f"threads must be an integer in [1, {MAX_THREADS}], got {threads!r}")
        for i, env in enumerate(envs):
            if not hasattr(env, "begin_step"):
                raise TypeError(f"envs[{i}] is a {type(env).__name__}, not a tasks.driving.Environment "
                                "(build it with tasks.load or tasks.make_environment)")
        self.envs = envs
        self.threads = min(threads, len(envs), SLOTS)
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    def __len__(self) -> int:
        return len(self.envs)

    def __enter__(self) -> Batch:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop the threads (the environments stay usable one by one)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def reset(self) -> list[dm_env.TimeStep]:
        """Every car's first time step."""
        return [env.reset() for env in self.envs]

    def step(self, actions, which: Sequence[int] | None = None) -> list[dm_env.TimeStep]:
        """Step the cars ``which`` (default: all) with ``actions`` (one per car, in that order);
        returns their time steps in the same order. A car whose last step ended its episode is
        reset instead, as ``env.step`` does. An error of a car's physics is raised with the car's
        index as its ``car`` attribute."""
        which = range(len(self.envs)) if which is None else list(which)
        if len(actions) != len(which):
            raise ValueError(f"need one action per car stepped ({len(which)}), got {len(actions)}")
        steps: dict[int, dm_env.TimeStep] = {}
        moving = []
        for i, action in zip(which, actions):
            first = self.envs[i].begin_step(action)
            if first is None:
                moving.append(i)
            else:
                steps[i] = first
        self._physics(moving)
        for i in moving:
            steps[i] = self.envs[i].finish_step()
        return [steps[i] for i in which]

    def _physics(self, cars: list[int]) -> None:
        if self._pool is None or len(cars) < 2:
            self._run(cars)
            return
        n = min(self.threads, len(cars))
        chunks = [cars[k::n] for k in range(n)]  # one chunk per thread: a future per car costs as much as its step
        for future in [self._pool.submit(self._run, chunk) for chunk in chunks]:
            future.result()

    def _run(self, cars: list[int]) -> None:
        for i in cars:
            env = self.envs[i]
            try:
                env.physics.step(env.n_sub_steps)
            except Exception as e:  # a car's physics failed (dm_control's PhysicsError): say which car
                e.car = i
                raise
