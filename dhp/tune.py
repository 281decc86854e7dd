"""The tuning stage: DHP on the surrogate over the paper's ten training curves.

All ten curves are driven at once, one car each (gradients summed over the
batch). A car that crashes (``|y_e| > 1.5 m``) or stalls (below ``STALL_SPEED``: a
speed law that learned to brake too hard can otherwise park a car on the road for
good, where the single-track model is singular) restarts at the start of its curve;
one that reaches the end starts the curve again (the next pass). Every restart
draws a small random offset from the seeded generator (exploration; clipped at
``RESTART_NOISE_CLIP`` standard deviations).

The controller returned is the mean of the iterates over the last part of training
(``TuneConfig.average_from``; Polyak-Ruppert averaging), not the last iterate. The
iterates keep moving from pass to pass even with the decaying rate: evaluated at the
end of each of 24 passes (seed 0), the summed U2 cost over the ten curves ranged
49-100 after pass 6, and the worst curve's sustained lateral acceleration 4.95-9.7
m/s^2. The controller's output is linear in its consequents, so the mean of the
iterates is the mean controller; averaging the second half of 12 passes cut the cost
summed over the 15 validation roads on the surrogate by a third (104 -> 64 and 69,
seeds 0 and 1). The critic is the last iterate (nothing downstream acts on it).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from dhp.bicycle import BicycleParams, Roads, Surrogate, steady_turn
from dhp.cost import PaperCost
from dhp.critic import TSKCritic
from dhp.fuzzy import TSKController, prestructure
from dhp.metrics import sustained_lat_acc
from dhp.train import DHPConfig, dhp_step
from tasks.curves import TRAINING_CURVES
from tasks.driving import CONTROL_TIMESTEP, DEFAULT_PREVIEW_TIME, DEFAULT_SPEED_PREVIEW_TIME, SPEED_RANGE
from tasks.guidance import CRASH_LATERAL_ERROR, at_end

CONVERGED_LATERAL_ERROR = 0.5  # m: the paper's "within +/-0.5 m in the latter stages"
# Restart offsets are clipped at this many standard deviations: exploration, not a test of the
# controller (an unclipped 0.2 m std put a car 0.55 m off the line about once per 80 restarts,
# which alone broke the 0.5 m criterion below).
RESTART_NOISE_CLIP = 1.5
SNAPSHOT_STEPS = 50  # the Kpsi history and the averaged iterates are taken every this many steps
STALL_SPEED = SPEED_RANGE[0]  # m/s, the bottom of the task's speed range; slower counts as a crash


@dataclass(frozen=True)
class TuneConfig:
    """What a tuning run does (frozen; recorded in controller.json)."""

    cost: str = "U2"  # "U1" or "U2"
    passes: float = 12.0  # simulated time per car, in nominal curve durations (14 s)
    seed: int = 0  # owner of all randomness (restart offsets)
    preview_time: float = DEFAULT_PREVIEW_TIME  # s, rho_hat's look-ahead, as the MuJoCo task
    speed_preview_time: float = DEFAULT_SPEED_PREVIEW_TIME  # s, rho_ahead's look-ahead
    restart_noise: tuple[float, float] = (0.2, 0.02)  # std of y_e (m), psi_e (rad) at each restart
    average_from: float = 0.5  # the controller is the mean iterate after this fraction of training (1 = last)
    dhp: DHPConfig = field(default_factory=DHPConfig)

    def __post_init__(self):
        if not 0.0 <= self.average_from <= 1.0:
            raise ValueError(f"average_from must be in [0, 1] (fraction of training), got {self.average_from}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["restart_noise"] = list(self.restart_noise)
        return d

    @property
    def previews(self) -> dict:
        """The look-aheads as keyword arguments of the surrogate and the task."""
        return {"preview_time": self.preview_time, "speed_preview_time": self.speed_preview_time}


def previews_of(controller: TSKController) -> dict:
    """The look-aheads ``controller`` was tuned with (its ``controller.json`` config)."""
    cfg = controller.metadata.get("config", {})
    return {name: float(cfg.get(name, default)) for name, default in TuneConfig().previews.items()}


@dataclass
class Episode:
    car: int
    start: float  # s of simulated time (per car)
    end: float
    max_abs_ye: float
    max_sustained_lat_acc: float
    crashed: bool


@dataclass
class TuneResult:
    controller: TSKController
    critic: TSKCritic
    episodes: list[Episode]
    y_e: np.ndarray  # (steps, cars)
    lat_acc: np.ndarray  # (steps, cars)
    speed: np.ndarray  # (steps, cars)
    kpsi_history: np.ndarray  # (snapshots, 25)
    wall_time: float

    @property
    def sim_seconds_per_car(self) -> float:
        return self.y_e.shape[0] * CONTROL_TIMESTEP

    def late_episodes(self) -> list[Episode]:
        """Episodes that started in the second half of training (the paper's "latter stages")."""
        return [e for e in self.episodes if e.start >= 0.5 * self.sim_seconds_per_car]

    def sim_seconds_to_converge(self, n_cars: int) -> float | None:
        """Total simulated driving (all cars) until every later episode stays within
        0.5 m without a crash; ``None`` if training never got there."""
        bad = [e.end for e in self.episodes if e.crashed or e.max_abs_ye > CONVERGED_LATERAL_ERROR]
        last = max(bad, default=0.0)
        after = [e for e in self.episodes if e.start >= last]
        if len({e.car for e in after}) < n_cars:  # some curve was never driven clean after that
            return None
        return last * n_cars


def make_surrogate(params: BicycleParams, preview_time: float = DEFAULT_PREVIEW_TIME,
                   speed_preview_time: float = DEFAULT_SPEED_PREVIEW_TIME, curves=TRAINING_CURVES) -> Surrogate:
    roads = Roads([c.track for c in curves], np.arange(len(curves)))
    return Surrogate(params, roads, [c.speed for c in curves], preview_time=preview_time,
                     speed_preview_time=speed_preview_time)


def initial_controller(params: BicycleParams) -> TSKController:
    """Pre-structuring on the surrogate: hold 0.1 rad/s at 30 m/s, scale by rule centres."""
    delta, kappa, _ = steady_turn(params, 0.1, 30.0)
    ctrl = prestructure(delta, kappa)
    ctrl.metadata["prestructure"] = {"rho": 0.1, "v": 30.0, "delta_f": delta, "kappa": kappa}
    return ctrl


def tune(params: BicycleParams, config: TuneConfig = TuneConfig(),
         controller: TSKController | None = None,
         progress: Callable[[float], None] | None = None) -> TuneResult:
    """Train a controller on ``params``' surrogate; ``progress(fraction)`` is called as it goes."""
    rng = np.random.default_rng(config.seed)
    sur = make_surrogate(params, **config.previews)
    n = len(sur.v_hat)
    controller = controller or initial_controller(params)
    critic = TSKCritic(controller.antecedents)
    cost = PaperCost(config.cost)
    dt = CONTROL_TIMESTEP
    steps = int(round(config.passes * 14.0 / dt))
    length = sur.roads.length()

    X = sur.start()
    u_prev = np.zeros((n, 2))
    y_hist, lat_hist, v_hist = (np.zeros((steps, n)) for _ in range(3))
    kpsi = []
    gain_sum, n_averaged = np.zeros_like(controller.gains), 0
    episodes: list[Episode] = []
    ep_start = np.zeros(n, dtype=int)
    t0 = time.perf_counter()
    for k in range(steps):
        res = dhp_step(controller, critic, cost, sur, X, u_prev, config.dhp, step=k)
        X, u_prev = res.transition.X, res.u
        y_hist[k], v_hist[k] = X[:, 4], X[:, 1]
        lat_hist[k] = sur.lateral_acceleration(X, u_prev)
        crashed = (np.abs(X[:, 4]) > CRASH_LATERAL_ERROR) | (X[:, 1] < STALL_SPEED)
        done = crashed | at_end(X[:, 3], length)
        for i in np.flatnonzero(done):
            sl = slice(ep_start[i], k + 1)
            episodes.append(Episode(
                car=int(i), start=ep_start[i] * dt, end=(k + 1) * dt,
                max_abs_ye=float(np.max(np.abs(y_hist[sl, i]))),
                max_sustained_lat_acc=sustained_lat_acc(lat_hist[sl, i], dt),
                crashed=bool(crashed[i]),
            ))
            ep_start[i] = k + 1
        if done.any():
            noise = np.clip(rng.normal(size=(n, 2)), -RESTART_NOISE_CLIP, RESTART_NOISE_CLIP) * np.array(
                config.restart_noise)
            X[done] = sur.start(y_e=noise[:, 0], psi_e=noise[:, 1])[done]
            u_prev[done] = 0.0
        if k % SNAPSHOT_STEPS == 0:
            kpsi.append(controller.gains[:, 2].copy())
            if k >= config.average_from * steps:
                gain_sum += controller.gains
                n_averaged += 1
            if progress is not None:
                progress(k / steps)
    if n_averaged:
        controller.gains[:] = gain_sum / n_averaged
        controller.metadata["averaged_iterates"] = n_averaged
    if progress is not None:
        progress(1.0)
    return TuneResult(controller, critic, episodes, y_hist, lat_hist, v_hist, np.array(kpsi),
                      time.perf_counter() - t0)
