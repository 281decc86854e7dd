"""The tuning stage: DHP on the surrogate over the paper's ten training curves.

All ten curves are driven at once, one car each (gradients summed over the
batch). A car that crashes (``|y_e| > 1.5 m``) or stalls (below ``STALL_SPEED``: a
speed law that learned to brake too hard can otherwise park a car on the road for
good, where the single-track model is singular) restarts at the start of its curve;
one that reaches the end starts the curve again (the next pass). Every restart
draws a small random offset from the seeded generator (exploration; clipped at
``RESTART_NOISE_CLIP`` standard deviations).

The controller returned is the mean of the iterates over the last part of training
(``TuneConfig.average_from``; Polyak-Ruppert averaging), not the last iterate: the
iterates keep moving from pass to pass even with the decaying rate, and since the
controller's output is linear in its consequents, the mean of the iterates is the mean
controller (the measurements behind this are in ``docs/NOTES.md``). The critic is the
last iterate (nothing downstream acts on it).

The run is one story over :func:`dhp.learn.train.train_loop`: :class:`History` keeps
the traces, :class:`Snapshots` the heading gains and the running sum for the average,
:class:`Restarts` ends and restarts episodes.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from dhp.learn.antecedents import RHO_CENTRES, V_CENTRES
from dhp.learn.cost import PaperCost
from dhp.learn.critic import TSKCritic
from dhp.learn.critic import scales as critic_scales
from dhp.learn.fuzzy import SPEED_LAWS, TSKController, prestructure
from dhp.learn.lq import steering_gains
from dhp.learn.train import DHPConfig, train_loop
from dhp.surrogate.bicycle import MAX_CG_SHIFT, BicycleParams, Roads, Surrogate, steady_turn
from dhp.surrogate.servo import MAX_DEAD_TIME
from tasks.cost import LAT_ACC_LIMIT, check_cost
from tasks.criteria import sustained_lat_acc
from tasks.curves import CURVE_TIME, TRAINING_CURVES
from tasks.generator import SELECTION_SEED, Envelope, generate
from tasks.guidance import SPEED_PREVIEW_TIME, STEER_PREVIEW_TIME, check_preview_time, episode_end
from tasks.interface import CONTROL_TIMESTEP, SPEED_RANGE
from tasks.road_files import load_road

CONVERGED_LATERAL_ERROR = 0.5  # m: the paper's "within +/-0.5 m in the latter stages"
# Restart offsets are clipped at this many standard deviations: exploration, not a test of the
# controller (an unclipped 0.2 m std put a car 0.55 m off the line about once per 80 restarts,
# which alone broke the 0.5 m criterion below).
RESTART_NOISE_CLIP = 1.5
EXPLORING_END = 50.0  # m: an exploring start is at least this far before its road's end
CURRICULA = ("paper", "envelope", "mixed")
KEEP = ("best", "mean")  # TuneConfig.keep
PASSES_RANGE = (0.0, 1000.0)  # curve durations per car: above 0 (no training writes no controller)
SNAPSHOT_STEPS = 50  # the Kpsi history and the averaged iterates are taken every this many steps
STALL_SPEED = SPEED_RANGE[0]  # m/s, the bottom of the task's speed range; slower counts as a crash


@dataclass(frozen=True)
class TuneConfig:
    """What a tuning run does (frozen; recorded in controller.json)."""

    cost: str = "U2"  # "U1" or "U2"
    passes: float = 12.0  # simulated time per car, in nominal curve durations (tasks.curves.CURVE_TIME, 14 s)
    seed: int = 0  # owner of all randomness (restart offsets)
    preview_time: float = STEER_PREVIEW_TIME  # s, rho_hat's look-ahead, as the MuJoCo task
    speed_preview_time: float = SPEED_PREVIEW_TIME  # s, rho_ahead's look-ahead
    restart_noise: tuple[float, float] = (0.2, 0.02)  # std of y_e (m), psi_e (rad) at each restart
    average_from: float = 0.5  # the controller is the mean iterate after this fraction of training (1 = last)
    # "mixed" (the default): the paper's ten curves and ``cars`` more cars on generated roads, a new one per
    # pass; "paper": the ten curves alone (or the road files of ``roads``), as the paper trains;
    # "envelope": generated roads alone (it loses the paper's U1/U2 contrast on s_curve_10; docs/TUNING.md)
    curriculum: str = "mixed"
    cars: int = 10  # cars on generated roads (envelope and mixed curricula; the paper's: one per curve)
    attempts: int = 3  # tunings tried (seed, seed + 1, ...) until one drives every training road on the surrogate
    # tunings that drive every training road kept as candidates, the best on the selection roads on the
    # surrogate chosen (tasks.generator.selection_roads); None: 1 with the paper curriculum, else 3
    candidates: int | None = None
    # what the tune stage keeps of its candidates: "best" (the one the selection roads rank first) or "mean"
    # (their gains and critic weights averaged, where that controller drives every training road; else the
    # best): across seeds the candidates' robustness is a draw and their mean's is not
    # (docs/IDENTIFICATION.md, "Cost and robustness by seed"). Files without it keep the best, as before it existed
    keep: str = "best"
    roads: tuple[str, ...] = ()  # road files to train on, one car each, not the ten curves: PATH or PATH@SPEED
    prestructure: str = "paper"  # initial_controller's: "paper" (linear in the rule centres), "steady" or "lqr"
    # control periods of steering dead time the tuning assumes at least (a design margin against delays the
    # car may have; 0: the surrogate as identified). Needs a surrogate with a servo (design_params)
    design_dead_time: int = 0
    # the tyres' grip the tuning assumes, as a fraction of the identified grip (a design margin against
    # slippery cars: every axle's peak force scaled, BicycleParams.scaled); 1: the surrogate as identified
    design_grip: float = 1.0
    # m, the CG the tuning assumes, moved forward along the wheelbase from the identified one (a car loaded
    # nose- or tail-heavy whose CG its user knows: BicycleParams.scaled's axle loads); 0: as identified
    design_cg_shift: float = 0.0
    # the probability that a generated road's car starts again at a random point of its road (at the road's
    # target speed) rather than at its start: exploring starts, so that sharp, fast corners are driven into
    # at speed and their rules see them (U2 brakes a car out of them from the road's start); 0: never (the
    # default until it won on the evaluation set, docs/TUNING.md "Exploring starts"; files without it replay with 0)
    exploring_starts: float = 0.3
    # the critic's consequents also read the speed rules' look-ahead rho_ahead (``TSKCritic.preview``): without
    # it lambda_v on a straight cannot tell a turn ahead from none; off: the paper's (on, it tells them apart but
    # leaves the evaluation roads slowed for nothing as many: docs/TUNING.md, the envelope's droop)
    critic_preview: bool = False
    # the speed rules' structure (dhp.learn.fuzzy): "u2" (the default since 2026-12-18: the speed error measured
    # from U2's speed for the turn ahead, the gentle rule rows' slip biases held at the steady slip; it removes the
    # envelope's droop, docs/TUNING.md) or "paper"; U2's tunings only (a U1 tuning keeps the paper's)
    speed_law: str = "u2"
    # every steering rule's Ky and Kpsi held at most 0 after each step (TSKController.constrain): steered towards
    # the road, never away. Off by default: on the paper's ten curves (--curriculum paper) on the default surrogate
    # 4 of 4 U2 seeds drive every curve with it against 2 of 4, but the mixed default's evaluation set is no better
    # with it (docs/TUNING.md, "The steering gains' sign")
    steering_signs: bool = False
    dhp: DHPConfig = field(default_factory=DHPConfig)

    def __post_init__(self):
        check_cost(self.cost)
        check_prestructure(self.prestructure)
        check_preview_time(self.preview_time)  # the task's range: a controller it cannot drive is never trained
        check_preview_time(self.speed_preview_time, "speed_preview_time")
        if not (isinstance(self.design_dead_time, int) and 0 <= self.design_dead_time <= MAX_DEAD_TIME):
            raise ValueError(f"design_dead_time must be an integer number of control periods in [0, {MAX_DEAD_TIME}], "
                             f"got {self.design_dead_time!r}")
        if not (isinstance(self.design_grip, (int, float)) and 0.5 <= self.design_grip <= 1.0):
            raise ValueError(f"design_grip must be a fraction of the identified grip in [0.5, 1.0], "
                             f"got {self.design_grip!r}")
        if not (isinstance(self.design_cg_shift, (int, float)) and math.isfinite(self.design_cg_shift)
                and abs(self.design_cg_shift) <= MAX_CG_SHIFT):
            raise ValueError(f"design_cg_shift must be in [{-MAX_CG_SHIFT}, {MAX_CG_SHIFT}] m (forward "
                             f"of the identified CG), got {self.design_cg_shift!r}")
        if self.curriculum not in CURRICULA:
            raise ValueError(f"curriculum must be one of {CURRICULA}, got {self.curriculum!r}")
        for road in self.roads:
            if not (isinstance(road, str) and _road_file(road)[0].lower().endswith((".json", ".csv"))):
                raise ValueError(f"roads must be road files (.json or .csv, optionally @SPEED m/s), got {road!r}")
        if self.roads and self.curriculum != "paper":
            raise ValueError(f"roads (files to train on) replace the paper's curves: they go with curriculum='paper' "
                             f"(a fixed set of roads), not curriculum={self.curriculum!r}")
        if not (isinstance(self.attempts, int) and 1 <= self.attempts <= 20):
            raise ValueError(f"attempts must be an integer in [1, 20], got {self.attempts!r}")
        if not (self.candidates is None or (isinstance(self.candidates, int) and 1 <= self.candidates <= 20)):
            raise ValueError(f"candidates must be None or an integer in [1, 20], got {self.candidates!r}")
        if self.keep not in KEEP:
            raise ValueError(f"keep must be one of {KEEP}, got {self.keep!r}")
        if not (isinstance(self.cars, int) and 1 <= self.cars <= 1000):
            raise ValueError(f"cars must be an integer in [1, 1000], got {self.cars!r}")
        lo, hi = PASSES_RANGE
        if not (isinstance(self.passes, (int, float)) and math.isfinite(self.passes) and lo < self.passes <= hi):
            raise ValueError(f"passes must be in ({lo}, {hi}] (curve durations per car), got {self.passes!r}")
        if not (isinstance(self.exploring_starts, (int, float)) and 0.0 <= self.exploring_starts <= 1.0):
            raise ValueError(f"exploring_starts must be a probability in [0, 1], got {self.exploring_starts!r}")
        check_speed_law(self.speed_law)
        if not isinstance(self.steering_signs, bool):
            raise ValueError(f"steering_signs must be true or false, got {self.steering_signs!r}")
        if not isinstance(self.critic_preview, bool):
            raise ValueError(f"critic_preview must be true or false, got {self.critic_preview!r}")
        if not 0.0 <= self.average_from <= 1.0:
            raise ValueError(f"average_from must be in [0, 1] (fraction of training), got {self.average_from}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["restart_noise"] = list(self.restart_noise)
        d["roads"] = list(self.roads)
        return d

    @property
    def n_candidates(self) -> int:
        """``candidates``, or its default for the curriculum (1 with ``paper``, else 3)."""
        if self.candidates is not None:
            return self.candidates
        return 1 if self.curriculum == "paper" else 3

    @property
    def previews(self) -> dict:
        """The look-aheads as keyword arguments of the surrogate and the task."""
        return {"preview_time": self.preview_time, "speed_preview_time": self.speed_preview_time}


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
    visitation: np.ndarray  # (2, 25) s of full firing per rule over training: steering rules, speed rules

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


def design_params(params: BicycleParams, config: TuneConfig) -> BicycleParams:
    """The surrogate a tuning trains on: ``params``, with its servo's dead time raised to
    ``config.design_dead_time`` control periods if that is longer and its grip scaled by
    ``config.design_grip`` and its CG moved ``config.design_cg_shift`` m forward (design margins and
    a known loading; the controller records these parameters as the ones it was tuned on)."""
    if config.design_grip != 1.0 or config.design_cg_shift != 0.0:
        params = params.scaled(grip=config.design_grip, cg_shift=config.design_cg_shift)
    if config.design_dead_time == 0:
        return params
    if params.servo is None:
        raise ValueError(f"design_dead_time={config.design_dead_time} needs a surrogate with a steering servo "
                         "(identify with --steering compliant or servo); this one takes the command as the wheel angle")
    dead = max(params.servo.dead_time, config.design_dead_time)
    return dataclasses.replace(params, servo=dataclasses.replace(params.servo, dead_time=dead))


def make_surrogate(params: BicycleParams, preview_time: float = STEER_PREVIEW_TIME,
                   speed_preview_time: float = SPEED_PREVIEW_TIME, curves=TRAINING_CURVES) -> Surrogate:
    roads = Roads([c.track for c in curves], np.arange(len(curves)))
    return Surrogate(params, roads, [c.speed for c in curves], preview_time=preview_time,
                     speed_preview_time=speed_preview_time)


def _road_file(road: str) -> tuple[str, float | None]:
    """``PATH@SPEED`` -> ``(PATH, SPEED)``; a plain path -> ``(PATH, None)``."""
    path, sep, speed = road.rpartition("@")
    if sep:
        try:
            return path, float(speed)
        except ValueError:
            pass
    return road, None


def training_roads(config: TuneConfig) -> list:
    """The roads the cars drive with a fixed curriculum: ``config.roads``' files (``PATH@SPEED``
    where the file gives no nominal speed) or the paper's ten training curves."""
    specs = []
    for road in config.roads:
        path, speed = _road_file(road)
        try:
            specs.append(load_road(path, speed).spec)
        except ValueError as e:
            if "no nominal speed" in str(e):
                raise ValueError(f"{path}: the file gives no nominal speed; train on it as {path}@SPEED "
                                 f"(m/s)") from None
            raise
    return specs or list(TRAINING_CURVES)


# The discount per step DHP trains with when the surrogate's steering waits ``d`` control periods
# (a servo's dead time): the longest horizon it still learned through on the nominal car's
# surrogate with that dead time added (mixed curriculum, seed 0; docs/NOTES.md). At the configured
# 0.98 a 1-period dead time crashed 51 of 110 late episodes and 3 periods stopped training; at
# 0.9 / 0.85 / 0.8 for 1 / 2 / 3 periods none crashed late; 4 and 5 periods still crash some
# (27 of 99 at 0.8, 47 of 100 at 0.7).
DEAD_TIME_DISCOUNT = {1: 0.9, 2: 0.85, 3: 0.8, 4: 0.8, 5: 0.7}

PRESTRUCTURES = ("paper", "steady", "lqr")


def check_prestructure(how: str) -> None:
    if how not in PRESTRUCTURES:
        raise ValueError(f"prestructure must be one of {PRESTRUCTURES}, got {how!r}")


def check_speed_law(kind: str) -> None:
    if kind not in SPEED_LAWS:
        raise ValueError(f"speed_law must be one of {SPEED_LAWS}, got {kind!r}")


def initial_controller(params: BicycleParams, how: str = "paper", speed_law: str = "paper") -> TSKController:
    """Pre-structuring on the surrogate: hold 0.1 rad/s at 30 m/s, scale by rule centres
    (``"paper"``); ``"steady"``: the same steering biases, and each rule's slip bias the slip
    that holds its speed on a straight (drag grows with v^2: the paper's linear scaling asks
    too little above 30 m/s, and the learned speed law droops there); ``"lqr"``: the paper's
    biases, and each steering rule's ``Ky`` and ``Kpsi`` the best feedback on ``y_e`` and
    ``psi_e`` at its speed through the surrogate's steering dead time (``dhp.learn.lq.steering_gains``,
    on the linearised body, U1's weights): a start that holds the road where zero gains
    do not, so that DHP tunes through a dead time it cannot learn from zero. ``speed_law``: the speed
    rules' structure (:func:`with_speed_law`)."""
    check_prestructure(how)
    delta, kappa, _ = steady_turn(params, 0.1, 30.0)
    slip = (lambda v: steady_turn(params, 0.0, v)[1]) if how == "steady" else None
    ctrl = prestructure(delta, kappa, slip=slip)
    ctrl.metadata["prestructure"] = {"rho": 0.1, "v": 30.0, "delta_f": delta, "kappa": kappa, "how": how}
    if how == "lqr":
        dead_time = params.servo.dead_time if params.servo is not None else 0
        speeds = np.unique(ctrl.antecedents.v_c)
        k = dict(zip(speeds.tolist(), steering_gains(params, speeds, dead_time)))
        ctrl.gains[:, 1:3] = [-k[v] for v in ctrl.antecedents.v_c.tolist()]
        ctrl.metadata["prestructure"]["dead_time"] = dead_time
    return with_speed_law(ctrl, params, speed_law)


def with_speed_law(ctrl: TSKController, params: BicycleParams, kind: str) -> TSKController:
    """``ctrl`` (changed in place) with the speed law ``kind`` (``dhp.learn.fuzzy``'s docstring):
    for ``"u2"`` the rule rows whose turn U2 never slows for, ``rho_hat_i * max(v_i) <= 4.5 m/s²``,
    hold their slip bias at the slip that keeps their centre speed ``v_i`` in a steady turn of
    ``max(rho_hat_i, 0)`` on ``params`` (the speed rules fire on ``rho_ahead >= 0``: the rows at
    negative ``rho_hat_i`` fire only near a straight), recorded as fixed."""
    check_speed_law(kind)
    if kind == "paper":
        return ctrl
    a = ctrl.antecedents
    rows = a.rho_c * np.max(a.v_c) <= LAT_ACC_LIMIT
    rules = np.flatnonzero(rows)
    ctrl.gains[rules, 3] = [steady_turn(params, max(float(a.rho_c[r]), 0.0), float(a.v_c[r]))[1] for r in rules]
    ctrl.metadata["speed_law"] = {"kind": kind, "fixed_slip_rules": rules.tolist()}
    return ctrl


class History:
    """Observer: every car's lateral error, lateral acceleration and speed at every step (the
    lateral acceleration from the kept states and actions when asked, in one call for many
    steps: per step it cost a tenth of the training)."""

    def __init__(self, sur: Surrogate, steps: int):
        self.sur = sur
        n = len(sur.v_hat)
        self.y_e, self.speed = np.zeros((steps, n)), np.zeros((steps, n))
        self._X, self._u = np.zeros((steps, n, sur.width)), np.zeros((steps, n, 2))

    def __call__(self, k: int, res) -> None:
        X = res.transition.X
        self.y_e[k], self.speed[k] = X[:, 4], X[:, 1]
        self._X[k], self._u[k] = X, res.u

    def lateral_acceleration(self, steps: slice, car: int) -> np.ndarray:
        """Car ``car``'s lateral acceleration over ``steps``, m/s^2."""
        return self.sur.lateral_acceleration(self._X[steps, car], self._u[steps, car])

    @property
    def lat_acc(self) -> np.ndarray:
        """Every car's lateral acceleration at every step (steps, cars), m/s^2."""
        steps, n, width = self._X.shape
        return self.sur.lateral_acceleration(self._X.reshape(-1, width), self._u.reshape(-1, 2)).reshape(steps, n)


class Visitation:
    """Observer: each rule's firing strength summed over every car and step (seconds of full
    firing: how much of the training each rule's consequents saw), steering and speed rules."""

    def __init__(self, dt: float):
        self.dt = dt
        self.seconds = np.zeros((2, 25))

    def __call__(self, k: int, res) -> None:
        self.seconds += res.firing.sum(axis=0) * self.dt


class EnvelopeCurriculum:
    """Generated roads (``tasks.generator``, the paper's envelope) from training seeds only: each
    car starts on its own, and a car that reaches the end of one goes on to a new one.

    Each road's sharpest turn is placed near a rule centre ``(|rho_hat_i|, v_i)`` (within half
    the grid spacing, inside the envelope), the centres taken in turn in a shuffled cycle, so
    that every rule's consequents see roads that ask for them (uniform draws over the envelope
    rarely reach its sharp, fast corner)."""

    def __init__(self, seed: int, envelope: Envelope | None = None):
        self.rng = np.random.default_rng([seed, 16])  # its own stream: the restart offsets keep theirs
        self.envelope = envelope or Envelope()
        self.cycle: list[tuple[float, float]] = []

    def next_road(self):
        if not self.cycle:
            cells = [(abs(r), v) for r in RHO_CENTRES for v in V_CENTRES]
            self.cycle = [cells[i] for i in self.rng.permutation(len(cells))]
        rho_c, v_c = self.cycle.pop()
        e = self.envelope
        v = float(np.clip(v_c + self.rng.uniform(-2.5, 2.5), *e.speed))
        rho = float(np.clip(rho_c + self.rng.uniform(-0.025, 0.025), e.rho_hat[0], e.rho_limit(v)))
        return generate(int(self.rng.integers(SELECTION_SEED)), e, sharpest=(rho, v))


class Restarts:
    """Ends a car's episode on a crash, a stall or the end of its road, keeps its record, and
    starts the car again from the start of its road with a small seeded offset (with a
    curriculum, from the start of its next road when it finished this one)."""

    def __init__(self, sur: Surrogate, history: History, rng: np.random.Generator, noise: tuple[float, float],
                 curriculum: EnvelopeCurriculum | None = None, first_generated: int = 0, exploring: float = 0.0):
        self.sur, self.history, self.rng, self.noise = sur, history, rng, np.array(noise)
        self.curriculum, self.first_generated = curriculum, first_generated  # cars before it keep their road
        self.exploring = exploring  # TuneConfig.exploring_starts (for the cars on generated roads)
        self.length = sur.roads.length()
        self.started = np.zeros(len(sur.v_hat), dtype=int)  # step at which each car's episode began
        self.episodes: list[Episode] = []

    def __call__(self, k: int, X: np.ndarray, u: np.ndarray):
        crashed, finished = episode_end(X[:, 4], X[:, 3], self.length)
        crashed |= X[:, 1] < STALL_SPEED
        done = crashed | finished
        dt = self.sur.dt
        for i in np.flatnonzero(done):
            sl = slice(self.started[i], k + 1)
            self.episodes.append(Episode(
                car=int(i), start=self.started[i] * dt, end=(k + 1) * dt,
                max_abs_ye=float(np.max(np.abs(self.history.y_e[sl, i]))),
                max_sustained_lat_acc=sustained_lat_acc(self.history.lateral_acceleration(sl, i), dt),
                crashed=bool(crashed[i]),
            ))
            self.started[i] = k + 1
            if self.curriculum is not None and finished[i] and not crashed[i] and i >= self.first_generated:
                road = self.curriculum.next_road()
                self.sur.assign(int(i), road.track, road.speed)
                self.length[i] = road.track.length
        if done.any():  # new arrays, the given ones untouched (train_loop tells a restart by them)
            offset = np.clip(self.rng.normal(size=(len(X), 2)), -RESTART_NOISE_CLIP, RESTART_NOISE_CLIP) * self.noise
            X, u = X.copy(), u.copy()
            X[done] = self.sur.start(y_e=offset[:, 0], psi_e=offset[:, 1])[done]
            if self.exploring > 0 and self.curriculum is not None:
                cars = np.flatnonzero(done)
                cars = cars[cars >= self.first_generated]
                cars = cars[self.rng.random(len(cars)) < self.exploring]
                X[cars, 3] = self.rng.random(len(cars)) * np.maximum(self.length[cars] - EXPLORING_END, 0.0)
            u[done] = 0.0
        return X, u


class Snapshots:
    """Observer, every ``SNAPSHOT_STEPS``: the heading gains (the Kpsi history) and, from step
    ``average_from``, the running sum of the gains for the averaged controller."""

    def __init__(self, controller: TSKController, average_from: float,
                 progress: Callable[[float], None] | None, steps: int):
        self.controller, self.average_from, self.progress, self.steps = controller, average_from, progress, steps
        self.kpsi: list[np.ndarray] = []
        self.gain_sum, self.averaged = np.zeros_like(controller.gains), 0

    def __call__(self, k: int, res) -> None:
        if k % SNAPSHOT_STEPS:
            return
        self.kpsi.append(self.controller.gains[:, 2].copy())
        if k >= self.average_from:
            self.gain_sum += self.controller.gains
            self.averaged += 1
        if self.progress is not None:
            self.progress(k / self.steps)

    def mean_gains(self) -> np.ndarray | None:
        return self.gain_sum / self.averaged if self.averaged else None


def tune(params: BicycleParams, config: TuneConfig = TuneConfig(),
         controller: TSKController | None = None,
         progress: Callable[[float], None] | None = None) -> TuneResult:
    """Train a controller on ``params``' surrogate (:func:`design_params`'); ``progress(fraction)``
    is called as it goes."""
    params = design_params(params, config)
    rng = np.random.default_rng(config.seed)
    curriculum = EnvelopeCurriculum(config.seed) if config.curriculum in ("envelope", "mixed") else None
    fixed = training_roads(config) if config.curriculum in ("paper", "mixed") else []
    curves = fixed + ([curriculum.next_road() for _ in range(config.cars)] if curriculum is not None else [])
    sur = make_surrogate(params, **config.previews, curves=curves)
    dhp = config.dhp
    dead = params.servo.dead_time if params.servo is not None else 0
    if dead:  # DHP learns through the waiting commands only over a shorter horizon (DEAD_TIME_DISCOUNT)
        dhp = dataclasses.replace(dhp, gamma=min(dhp.gamma, DEAD_TIME_DISCOUNT[dead]))
    if config.curriculum == "mixed":
        # DHP's updates are summed over the cars: with the generated roads' cars beside the ten curves,
        # each rate is scaled so that a step moves the gains as far as the ten curves' alone would
        share = len(fixed) / len(curves)
        dhp = dataclasses.replace(dhp, actor_lr=dhp.actor_lr * share, critic_lr=dhp.critic_lr * share)
    # the "u2" speed law measures speed from U2's optimum: a U1 tuning (no such optimum) keeps the paper's
    speed_law = config.speed_law if config.cost == "U2" else "paper"
    controller = controller or initial_controller(params, config.prestructure, speed_law)
    controller.metadata["steering_signs"] = config.steering_signs
    critic = TSKCritic(controller.antecedents, r_scale=critic_scales(sur.extra_state_names),
                       preview=config.critic_preview)
    steps = int(round(config.passes * CURVE_TIME / CONTROL_TIMESTEP))

    history = History(sur, steps)
    restarts = Restarts(sur, history, rng, config.restart_noise, curriculum, first_generated=len(fixed),
                        exploring=config.exploring_starts)
    snapshots = Snapshots(controller, config.average_from * steps, progress, steps)
    visitation = Visitation(sur.dt)
    t0 = time.perf_counter()
    train_loop(controller, critic, PaperCost(config.cost), sur, sur.start(), steps, dhp,
               restart=restarts, observers=(history, snapshots, visitation))
    controller.metadata["discount"] = dhp.gamma  # the one trained with (DEAD_TIME_DISCOUNT may shorten it)
    mean = snapshots.mean_gains()
    if mean is not None:
        controller.gains[:] = mean
        controller.metadata["averaged_iterates"] = snapshots.averaged
    if progress is not None:
        progress(1.0)
    return TuneResult(controller, critic, restarts.episodes, history.y_e, history.lat_acc, history.speed,
                      np.array(snapshots.kpsi), time.perf_counter() - t0, visitation.seconds)
