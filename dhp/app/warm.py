"""Compile every numba kernel into numba's on-disk cache before it is needed (``dhpcar warm``).

A fresh install (or clone) has an empty cache: the first run compiles each kernel where it is
first called, and every process that calls it before any has written it compiles it again (a
tuning pool's spawned workers, a test suite's workers, a cluster's nodes on a shared disk each
compile the same kernels at once). Warming drives each kernel once on a tiny problem, through
the same calls the pipeline makes, so that the argument types (and with them the cached
signatures) are the pipeline's, split between two processes: the model's side (the single-track
model and its Jacobians: identification's open-loop drives, the plant alone, the body's step
along roads) and the plant's (MuJoCo's tyre callback in both tyre modes, the task's road
queries, the steering servo, then DHP's training step through the steering path, which takes
the body's step from the cache the model's side has written by then).

Nothing is written but numba's cache (``NUMBA_CACHE_DIR`` or the package's ``__pycache__``).
"""

from __future__ import annotations

import time
from multiprocessing import get_context


def _steps(params, n: int) -> None:
    """``n`` cars of ``params``' surrogate along a road, one step with the Jacobians and one without."""
    import numpy as np

    from dhp.surrogate.bicycle import Roads, Surrogate
    from tasks.track import s_curve

    sur = Surrogate(params, Roads([s_curve(150.0)], np.zeros(n, dtype=int)), v_hat=30.0)
    X, u = sur.start(s=np.linspace(0.0, 100.0, n)), np.full((n, 2), 0.01)
    sur.step(X, u, jac=True)
    sur.step(X, u)


def _warm_model() -> None:
    """The single-track model's kernels: identification's open-loop drives, the plant alone and
    the body's step along roads, each serial and on threads (``kernels.on_threads``)."""
    import numpy as np

    from dhp.surrogate.bicycle import BicycleParams, step_world
    from dhp.surrogate.identify import simulate
    from dhp.surrogate.kernels import PARALLEL_BATCH, SIMULATE_PARALLEL

    body = BicycleParams()
    for windows in (2, SIMULATE_PARALLEL):
        simulate(body, np.tile([0.0, 20.0, 0.0], (windows, 1)), np.full((windows, 5, 2), 0.01))
    for n in (2, PARALLEL_BATCH):
        step_world(body, np.tile([0.0, 20.0, 0.0, 0.0, 0.0, 0.0], (n, 1)), np.full((n, 2), 0.01), jac=True)
    for n in (2, PARALLEL_BATCH):
        _steps(body, n)


def _warm_plant() -> None:
    """MuJoCo's tyre callback (both tyre modes) and the task's road queries; the steering servo's
    own kernels; then DHP's training step through the steering path (the learn kernels), whose
    body step the other side has compiled by then (numba takes it from the cache)."""
    from dataclasses import replace

    import numpy as np

    import tasks
    from dhp.learn.tune import TuneConfig, tune
    from dhp.surrogate.bicycle import BicycleParams
    from dhp.surrogate.kernels import PARALLEL_BATCH
    from dhp.surrogate.servo import identified_example
    from tasks.car import TYRE_MODES
    from tasks.track import s_curve

    for tyres in TYRE_MODES:
        env = tasks.load("drive", track=s_curve(150.0), speed=20.0, tyres=tyres)
        env.reset()
        for _ in range(3):
            env.step([0.0, 0.01])
    servo = identified_example()
    servo.without_compliance().response(np.full((1, 5), 0.01))
    servo.step(servo.rest(2, body=np.tile([0.0, 20.0, 0.0], (2, 1))), np.full(2, 0.01), True,
               body=np.tile([0.0, 20.0, 0.0], (2, 1)))
    body = BicycleParams()
    for params in (replace(body, servo=servo), replace(body, servo=servo, drive_delay=0.0022)):
        tune(params, TuneConfig(passes=0.05, attempts=1, candidates=1, curriculum="paper"))
        for n in (2, PARALLEL_BATCH):
            _steps(params, n)


_WORK = {"model": _warm_model, "plant": _warm_plant}
SIDES = tuple(_WORK)


def _warm(side: str) -> float:
    start = time.perf_counter()
    _WORK[side]()
    return time.perf_counter() - start


def warm(workers: int = 2) -> dict[str, float]:
    """Compile (or load) every kernel: the two sides on ``workers`` spawned processes (1: here,
    one after the other). Returns each side's seconds."""
    if workers not in (1, 2):
        raise ValueError(f"workers must be 1 or 2 (one process per side), got {workers!r}")
    if workers == 1:
        return {side: _warm(side) for side in SIDES}
    from dhp.app.stages import ignore_interrupts

    # Ctrl-C is this process's to handle (as the tuning pool's): it ends the workers, whose numba
    # writes each cache entry whole (a temp file renamed): an interrupted warm-up leaves no half-written entry
    pool = get_context("spawn").Pool(2, initializer=ignore_interrupts)
    try:
        return dict(zip(SIDES, pool.map(_warm, SIDES)))
    finally:
        pool.terminate()
        pool.join()
