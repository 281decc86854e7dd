"""Online DHP inside MuJoCo: the tuned controller and critic keep learning while they drive.

DHP is an online method; the paper's point is that the model is needed only for its
derivatives. Here the plant *is* MuJoCo: every 20 ms control step

* the controller acts on MuJoCo's measured state ``R`` (and ``du/dR``);
* the surrogate, evaluated at that measured state and action, gives only the Jacobians
  ``dR'/dR`` and ``dR'/du``;
* MuJoCo steps, and its measured next state ``R'`` feeds the critic (``lambda(R')``);
* the critic and the controller's consequents take the same update as offline
  (:func:`dhp.learn.train.dhp_step`, with this module's :class:`MuJoCoPlant` as its model),
  at a smaller rate.

Guards (:class:`AdaptConfig`): the trust region of ``dhp_step`` caps every gain step; a
non-finite quantity or an exploding update (``TrainingDiverged``) is caught before any
gain is written; and when the running cost (mean ``U`` over the last second, once a second
has been driven) rises past
``rollback_factor`` times what the offline controller is expected to cost there (its own
drive of the same road on the surrogate, plus ``rollback_floor``), or ``|y_e|`` past
``rollback_lateral_error`` (or, with ``rollback_margin``, past the offline controller's own
expected ``|y_e|`` there plus that margin), the controller goes back to the offline gains and stops
adapting for the rest of the drive. With ``action_trust``, after every update the adapted
controller's action at the new state stays within that fraction of each action's half-range
of the offline controller's (its gains' departure scaled down where it would not). Each such event is
reported, and the gains after every update are kept (``AdaptResult.gains``) for the
recording. The offline controller passed in is never modified (adaptation works on a copy).

A dead zone (``AdaptConfig.dead_zone``, the classical robust-adaptive-control modification):
learning starts only once the surrogate's one-step prediction at the measured state misses
MuJoCo's measured next state, averaged over ``window``, by more than the zone in sideslip,
lateral error or heading error. Where the surrogate predicts the car as well as it predicts
the nominal car, the offline tuning is already its optimum, and updates driven by the
remaining noise of the Jacobians could only make it worse (README, Online DHP). The guards
above judge only a learning drive.

Estimate and switch (``AdaptConfig.bank``): online DHP on the surrogate's derivatives cannot
learn a steering dead time the surrogate does not have (docs/ROBUSTNESS.md). With a bank of
controllers tuned offline through 0-5 periods of dead time (``dhpcar bank`` writes
one), the drive logs its commands and the wheels' measured angle; after ``estimate_after``
seconds the surrogate's servo fits the dead time to them (:meth:`Servo.fit_dead_time`) and,
where it differs from the surrogate's own and is at least ``switch_from`` periods, the drive
goes on with the bank's controller ``bank_choice`` names for that dead time (the one tuned through
it, but one period short at 3), frozen (event ``switched``), where ``bank_biases`` says "offline" for
that dead time its feedback gains beside the offline controller's steering biases:
multiple-model adaptation, not a DHP update. A dead time that differs but is shorter goes back
to the offline gains and stops learning (event ``frozen``): the surrogate's derivatives do not
hold that delay.

A library of models (``AdaptConfig.library``; :mod:`dhp.evaluate.library`): controllers each with
the surrogate it was tuned on (another tyre model's, another car's). Every one of their surrogates
predicts every period beside the drive's own; when the dead zone opens, the controller whose
surrogate predicts the car best over the last window drives on, frozen (event ``switched``), if
its miss is within ``library_ratio`` of the own surrogate's: multiple-model adaptation again.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from dhp.evaluate.grip import GripEstimate
from dhp.evaluate.library import PREDICTED, ModelLibrary, ServoReading, frenet, score
from dhp.evaluate.observer import Observer
from dhp.evaluate.rls import RecursiveLeastSquares, RLSConfig
from dhp.evaluate.rollout import Recorder, Trace, drive_surrogate
from dhp.learn.cost import PaperCost
from dhp.learn.critic import TSKCritic
from dhp.learn.fuzzy import TSKController, blend, grafted
from dhp.learn.train import DHPConfig, TrainingDiverged, dhp_step
from dhp.surrogate.bicycle import BicycleParams, Roads, Surrogate, Transition
from dhp.surrogate.servo import MAX_DEAD_TIME
from tasks.interface import ACTION_SPEC

DERIVATIVES = ("surrogate", "rls")
BANK_BIASES = ("bank", "offline")


@dataclass(frozen=True)
class AdaptConfig:
    """Online learning settings (one line each)."""

    dhp: DHPConfig = field(default_factory=lambda: DHPConfig(actor_lr=2e-4, actor_lr_decay=0.0, critic_lr=0.02,
                                                             trust_gain_step=0.02))
    rollback_factor: float = 2.0  # running cost above this x the offline controller's expected: roll back, stop
    rollback_floor: float = 0.05  # added to the expected running cost (where the road asks nothing)
    rollback_lateral_error: float = 1.0  # m, |y_e| above this: the same
    # m, |y_e| this far above the offline controller's expected |y_e| there: the same (None: off)
    rollback_margin: float | None = 0.03
    # after each update the adapted action within this fraction of each action's half-range of the
    # offline one's at the new state (None: off); both guards measured on the 200-case sweep, docs/ROBUSTNESS.md
    action_trust: float | None = 0.005
    window: float = 1.0  # s, the running cost's window
    derivatives: str = "surrogate"  # dR'/dR, dR'/du: the surrogate's at the measured state, or "rls" (dhp.evaluate.rls)
    rls: RLSConfig = field(default_factory=RLSConfig)
    # a folder of controllers tuned through each dead time (dead_time_D/controller.json, D = 0-5), or None:
    # after estimate_after seconds, switch to the one of the dead time measured (module docstring)
    bank: str | None = None
    estimate_after: float = 1.0  # s of driving the dead time is fitted over
    # periods: from here the bank's controller drives; a shorter measured one (not the surrogate's) freezes.
    # 3 since the "u2" speed law became the default (2026-12-18; 4 before): its frozen controller holds
    # 50-75 ms of delay less well, and from 3 the 200-case sweep passes 185 against 166 (docs/ROBUSTNESS.md)
    switch_from: int = 3
    # the bank's controller each measured dead time of 0-5 periods switches to (by the dead time it was tuned
    # through): one period short at 3 since 2026-12-18. Through 3 periods DHP trains only at the discount 0.8
    # (tune.DEAD_TIME_DISCOUNT) and tunes a softer loop than the 2-period one (0.85), which holds 3 periods on
    # every sweep case and tracks low-grip cars better: 200 cases at seeds 0 and 1, 184 and 190 pass, none
    # more than 0.1 m worse than frozen, against 185 and 189 with 3 and 1 case (docs/ROBUSTNESS.md). Measured
    # on the main job's bank: another bank's tunings may want another choice (a --drive delayed run's did)
    bank_choice: tuple[int, ...] = (0, 1, 2, 2, 4, 5)
    # whose steering biases K0 (each rule's feedforward steer) the switched controller drives with, one per
    # measured dead time 0-5 (as bank_choice; one word sets all six): "offline" (the offline controller's,
    # the bank's feedback gains beside them) or "bank" (the bank's controller as tuned). The dead time bounds
    # the feedback loop, not the feedforward, yet the tunings through a dead time leave smaller biases and
    # track some low-grip cars wider than the offline controller. The offline ones at a measured 3 and 4
    # periods since the eighth session of 2026-12-18 (all "bank" before): of the 1000 choices of a bank
    # controller and biases at 3, 4 and 5 periods scored on six 200-case sweeps (examples.bank_choices), the
    # least harmful beside bank_choice; on the sweeps at seeds 6 and 7, not chosen on, 1 case more than
    # 0.1 m worse than frozen against 3, the same passing (docs/ROBUSTNESS.md)
    bank_biases: tuple[str, ...] = ("bank", "bank", "bank", "offline", "offline", "bank")
    # the bank controller's share of the switched drive's gains, one per measured dead time 0-5 (one number
    # sets all six): w * the bank's (its biases as bank_biases says) + (1 - w) * the offline controller's; a
    # TSK controller's actions are linear in its gains, so this blends the two control laws. 1: the bank's
    # alone (the default). Measured at 0.5 for 3 and 4 periods on the sweeps at seeds 0-7: 1347 of 1600 pass
    # against 1494, 3 cases more than 0.1 m worse as with 1, two of them new (docs/NOTES.md, Switching to a bank)
    bank_blend: tuple[float, ...] = (1.0,) * 6
    # the one-step prediction error (beta rad, y_e m, psi_e rad) the surrogate must miss by, averaged over
    # window, before learning starts (None: from the first step); about 3x the nominal car's worst over the
    # 15 validation roads (0.09 mrad, 0.11 mm, 0.021 mrad); 197 of the 200-case sweep miss by more (README)
    dead_zone: tuple[float, float, float] | None = (2.5e-4, 3.0e-4, 6.0e-5)
    # controller files, each with the surrogate it was tuned on: when the dead zone opens, the one whose
    # surrogate predicts the car best over the last window drives on, frozen, if it predicts within
    # library_ratio of the drive's own surrogate's miss (dhp.evaluate.library); None: no library
    library: tuple[str, ...] | None = None
    library_ratio: float = 0.5
    # after a switch to the bank, its speed law slows for the tyres' grip estimated while driving
    # (dhp.evaluate.grip; TSKController.grip: U2's lateral level times the grip), taking a new estimate only
    # where the car neither turns nor brakes (grip.STEADY); without a bank it does nothing. On since the
    # twelfth session: the eight 200-case sweeps pass 1507 adapting against 1494, none more than 0.1 m worse
    # than frozen against 3 (docs/ROBUSTNESS.md, "Slowing down for the grip measured")
    grip_speed: bool = True

    def __post_init__(self):
        if self.derivatives not in DERIVATIVES:
            raise ValueError(f"derivatives must be one of {DERIVATIVES}, got {self.derivatives!r}")
        if not self.rollback_factor >= 1.0:
            raise ValueError(f"rollback_factor must be >= 1, got {self.rollback_factor}")
        if not self.rollback_floor >= 0:
            raise ValueError(f"rollback_floor must be >= 0, got {self.rollback_floor}")
        if not 0 < self.rollback_lateral_error <= 1.5:
            raise ValueError(f"rollback_lateral_error must be in (0, 1.5] m (the crash line), "
                             f"got {self.rollback_lateral_error}")
        if self.rollback_margin is not None and not 0.0 < self.rollback_margin <= 1.5:
            raise ValueError(f"rollback_margin must be None or in (0, 1.5] m, got {self.rollback_margin}")
        if self.action_trust is not None and not 0.0 < self.action_trust <= 1.0:
            raise ValueError(f"action_trust must be None or in (0, 1] (a fraction of each action's half-range), "
                             f"got {self.action_trust}")
        if not 0.02 <= self.window <= 10.0:
            raise ValueError(f"window must be in [0.02, 10] s, got {self.window}")
        if not 0.2 <= self.estimate_after <= 10.0:
            raise ValueError(f"estimate_after must be in [0.2, 10] s, got {self.estimate_after}")
        if not (isinstance(self.switch_from, int) and 1 <= self.switch_from <= MAX_DEAD_TIME):
            raise ValueError(f"switch_from must be an integer number of periods in [1, {MAX_DEAD_TIME}], "
                             f"got {self.switch_from!r}")
        if not (len(self.bank_choice) == MAX_DEAD_TIME + 1 and all(
                isinstance(d, int) and 0 <= d <= MAX_DEAD_TIME for d in self.bank_choice)):
            raise ValueError(f"bank_choice must be {MAX_DEAD_TIME + 1} dead times in [0, {MAX_DEAD_TIME}] periods, one "
                             f"per measured dead time 0-{MAX_DEAD_TIME}, got {self.bank_choice!r}")
        object.__setattr__(self, "bank_biases", _per_dead_time(
            self.bank_biases, str, "bank_biases", f"one of {BANK_BIASES}", lambda b: b in BANK_BIASES))
        shares = _per_dead_time(self.bank_blend, (int, float), "bank_blend", "a share in [0, 1]",
                                lambda w: isinstance(w, (int, float)) and not isinstance(w, bool) and 0.0 <= w <= 1.0)
        object.__setattr__(self, "bank_blend", tuple(float(w) for w in shares))
        if self.dead_zone is not None and not (len(self.dead_zone) == 3 and all(
                np.isfinite(z) and z > 0 for z in self.dead_zone)):
            raise ValueError(f"dead_zone must be None or three positive errors (beta rad, y_e m, psi_e rad), "
                             f"got {self.dead_zone!r}")
        if not 0.0 < self.library_ratio <= 1.0:
            raise ValueError(f"library_ratio must be in (0, 1], got {self.library_ratio}")
        if self.library is not None:
            if self.dead_zone is None:
                raise ValueError("a library is consulted when the dead zone opens: it needs a dead_zone")
            missing = [f for f in self.library if not Path(f).is_file()]
            if missing or not self.library:
                raise ValueError(f"library: controller files needed (dhpcar run writes RUN/controller.json); "
                                 f"missing {', '.join(missing) or 'all'}")
        if not isinstance(self.grip_speed, bool):
            raise ValueError(f"grip_speed must be true or false, got {self.grip_speed!r}")
        if self.bank is not None:
            missing = [str(bank_file(self.bank, d)) for d in range(MAX_DEAD_TIME + 1)
                       if not bank_file(self.bank, d).is_file()]
            if missing:
                raise ValueError(f"bank {self.bank}: a controller per dead time 0-{MAX_DEAD_TIME} is needed; missing "
                                 f"{', '.join(missing)} (python -m examples.told_dhp --run RUN --out {self.bank})")

    def to_dict(self) -> dict:
        return asdict(self)


def _per_dead_time(value, single, name: str, allowed: str, ok: Callable[[object], bool]) -> tuple:
    """A setting given per measured dead time 0-``MAX_DEAD_TIME``, as a tuple of one entry each: a
    ``single`` one (an instance of that type) stands for all of them; refused, naming ``name`` and what
    is ``allowed``, unless every entry is ``ok``."""
    entries = (value,) if isinstance(value, single) else tuple(value)
    if len(entries) == 1:
        entries *= MAX_DEAD_TIME + 1
    if not (len(entries) == MAX_DEAD_TIME + 1 and all(ok(e) for e in entries)):
        raise ValueError(f"{name} must be {allowed}, or {MAX_DEAD_TIME + 1} of them (one per measured dead time "
                         f"0-{MAX_DEAD_TIME}), got {value!r}")
    return entries


def bank_file(bank: str, dead_time: int) -> Path:
    """A bank's controller tuned through ``dead_time`` periods."""
    return Path(bank) / f"dead_time_{dead_time}" / "controller.json"


@functools.lru_cache(maxsize=8)
def load_library(files: tuple[str, ...]) -> dict[str, TSKController]:
    """A library's controllers by file (read once per process)."""
    return {f: TSKController.load(f) for f in files}


@functools.lru_cache(maxsize=8)
def load_bank(bank: str) -> dict[int, TSKController]:
    """A bank's controllers by dead time (read once per process)."""
    return {d: TSKController.load(bank_file(bank, d)) for d in range(MAX_DEAD_TIME + 1)}


class MuJoCoPlant:
    """``dhp.learn.train``'s model protocol over a MuJoCo task: the states are measured, the
    Jacobians are the surrogate's at the measured state. ``applied(u)`` maps the controller's
    action to what reaches the car (a delay, for instance; default: as it is); ``sensed(R)``
    the true state to the measured one, once per step (sensor noise; default: exact). With
    ``log_steering`` (a surrogate with a servo), each step's steering command and the wheels'
    measured mean angle after it are kept (``commands``, ``angles``: what a bank measures the
    dead time from). With an ``observer`` (:class:`dhp.evaluate.observer.Observer`) the state the
    controller and DHP see is its estimate from the measurement; the surrogate's one-step miss
    (what the dead zone judges) is still the measurement's."""

    def __init__(self, env, surrogate: Surrogate, applied: Callable[[np.ndarray], np.ndarray] | None = None,
                 sensed: Callable[[np.ndarray], np.ndarray] | None = None, rls: RLSConfig | None = None,
                 log_steering: bool = False, library: ModelLibrary | None = None, observer: Observer | None = None):
        if log_steering and surrogate.servo is None:
            raise ValueError("logging the steering needs a surrogate with a servo (its measured wheel angle)")
        self.env, self.sur = env, surrogate
        self.rls_config, self.rls = rls, None  # with a config: the derivatives from a local model (dhp.evaluate.rls)
        self._previous = None  # (R, u) of the step before, for the local model's increments
        self.applied = applied or (lambda u: u)
        self.sensed = sensed or (lambda R: R)
        self.steps = 0
        self.prediction_error = np.zeros(len(PREDICTED))  # the surrogate's one-step miss of the last step
        self.commands, self.angles = ([], []) if log_steering else (None, None)
        # the servo's (and a drive delay's) states as MuJoCo has them
        self.reading = ServoReading(surrogate.servo, surrogate.params.drive_states)
        self.library = library  # other models predicting every period beside the surrogate (dhp.evaluate.library)
        self.observer = observer
        self._reached(env.reset())

    def _reached(self, ts) -> None:
        """A new time step: its measured state and the servo's states, read once."""
        self.ts = ts
        self.raw = np.asarray(self.sensed(ts.observation["state"]), dtype=float).copy()  # what the sensors read
        self.measured = self.raw if self.observer is None else self.observer.estimate(
            self.raw, ts.observation["progress"][0], self.env.physics)
        self.servo_state = self.reading.read(self.env.physics, self.measured)

    def _body(self) -> list[float]:
        R = self.measured
        return [R[0], R[1], R[2], self.ts.observation["progress"][0], R[3], R[4]]

    def frenet(self) -> np.ndarray:
        """The measured state as the surrogate's ``X`` (1, ``width``): ``[beta, v, rho, s, y_e, psi_e]``,
        then with a servo the applied angle (the wheels' now) and the servo's states."""
        return frenet(self._body(), self.servo_state)

    def _R(self) -> np.ndarray:
        return np.concatenate([self.measured, self.servo_state])[None]

    def observe(self, X, u_prev):
        return self._R(), self.ts.observation["road"][None].copy()

    def step(self, X, u, jac: bool = False) -> Transition:
        model = self.sur.step(self.frenet(), u, jac=True)  # the derivatives only
        if self.observer is not None:
            self.observer.sent(u[0])
        R_before = self._R()[0]
        self.last_applied = np.asarray(self.applied(u[0]), dtype=float)  # once per step: it may hold state
        self.reading.sent(u[0], model.X)
        if self.library is not None:
            self.library.predict(self.env.physics, self.measured, self._body(), u)
        self._reached(self.env.step(self.last_applied))
        if self.commands is not None:
            self.commands.append(float(u[0, 0]))
            self.angles.append(float(self.servo_state[1]))  # the wheels' mean angle, as the reading has it
        self.steps += 1
        R_after = self._R()
        self.prediction_error = model.R[0, PREDICTED] - self.raw[PREDICTED]
        if self.library is not None:
            self.library.measured(R_after[0])
        dR_dR, dR_du = model.dR_dR, model.dR_du
        if self.rls_config is not None:
            if self.rls is None:  # the surrogate's Jacobians at the first step are the prior
                self.rls = RecursiveLeastSquares(dR_dR[0], dR_du[0], self.rls_config)
            if self._previous is not None:
                self.rls.update(self._previous[0], R_before, R_after[0], self._previous[1], u[0])
            self._previous = (R_before, u[0].copy())
            dR_dR, dR_du = self.rls.jacobians(dR_dR, dR_du)
        return Transition(self.frenet(), R_after, dR_dR, dR_du)

    def road(self, X) -> np.ndarray:
        return self.ts.observation["road"][None].copy()

    @property
    def memory_states(self) -> tuple[int, ...]:
        """The surrogate's (``dhp.learn.train``): its ``R`` is this plant's."""
        return self.sur.memory_states


@dataclass
class AdaptResult:
    trace: Trace  # the adapting drive in MuJoCo
    gains: np.ndarray  # (T, 25, 6) the controller's gains after each update
    events: list[dict]  # rollbacks and caught divergences: {"time", "kind", "detail"}
    controller: TSKController  # the adapted controller at the end (a copy)
    updates: int  # gain updates made
    critic: TSKCritic  # the critic at the end (to go on from in a later drive)
    learning_from: float | None = None  # s, when the dead zone let learning start (None: it never did)
    # (T,) the tyres' grip estimated after each step (NaN before it is); None without grip_speed and a bank
    grip: np.ndarray | None = None


def adapt_drive(env, controller: TSKController, params: BicycleParams | None = None, cost: str = "U2",
                config: AdaptConfig = AdaptConfig(), applied=None, critic: TSKCritic | None = None,
                reference: TSKController | None = None, sensed=None, observer: float | None = None) -> AdaptResult:
    """Drive one episode of ``env`` (a ``tasks`` environment) with ``controller`` learning online
    (see the module docstring); ``params``: the surrogate for the derivatives (default: the one
    the controller was tuned on). To go on from an earlier drive, pass its ``controller`` and
    ``critic`` with ``reference`` the offline controller (what a rollback returns to and what
    the running cost is compared with; default: ``controller``). ``observer``: the gain of an
    observer (:class:`dhp.evaluate.observer.Observer`, on the same surrogate) between the sensors
    and the controller, or None: the measurement as it is."""
    reference = reference or controller
    offline = reference.gains.copy()
    ctrl = TSKController(controller.gains.copy(), controller.antecedents, dict(controller.metadata))
    critic = copy.deepcopy(critic) if critic is not None else controller.critic()
    params = params or controller.surrogate_params()
    if config.bank is not None and params.servo is None:
        raise ValueError("AdaptConfig.bank measures the dead time with the surrogate's servo: this surrogate has none")
    spec_track, speed = env.task.track, env.task.speed
    sur = Surrogate(params, Roads([spec_track]), v_hat=speed, **controller.previews)
    pc = PaperCost(cost)
    dt = env.control_timestep()
    window = max(1, int(round(config.window / dt)))
    # What the offline controller is expected to cost along this road, step by step: its own
    # drive on the surrogate, as a running mean (the rollback's reference).
    ahead = drive_surrogate(sur, reference.policy, pc, max_time=2.5 * spec_track.length / speed + 10.0)[0]
    expected = np.convolve(ahead.cost, np.ones(window) / window)[:len(ahead.cost)]
    expected_ye = np.abs(ahead.state[:, 3])
    library = _library(config, controller.previews, spec_track, speed, window)
    plant = MuJoCoPlant(env, sur, applied, sensed, rls=config.rls if config.derivatives == "rls" else None,
                        log_steering=config.bank is not None, library=library,
                        observer=None if observer is None else Observer(params, spec_track, speed,
                                                                        controller.previews, observer))
    recorder = Recorder(env)
    gains, events, recent, missed = [], [], [], []
    adapting, updates, step = True, 0, 0
    learning_from = 0.0 if config.dead_zone is None else None
    estimate_at = int(round(config.estimate_after / dt)) if config.bank is not None else None
    grip = GripEstimate(params) if config.grip_speed and config.bank is not None else None
    grips, banked = [], False  # the estimate after each step; whether the bank's controller drives

    recorder.observed(plant.ts.observation, env.task.cost)
    while not plant.ts.last():
        X = plant.frenet()
        stepped_before = plant.steps
        learning = adapting and learning_from is not None
        if learning:
            before = ctrl.gains.copy()
            try:
                dhp_step(ctrl, critic, pc, plant, X, np.zeros((1, 2)), config.dhp, step=step)
                updates += 1
            except TrainingDiverged as e:  # caught before any gain is written: roll back, drive on frozen
                ctrl.gains[:] = offline
                adapting = False
                events.append({"time": step * dt, "kind": "diverged", "detail": str(e)})
            if not np.all(np.isfinite(ctrl.gains)):  # never a non-finite gain
                ctrl.gains[:] = before
            elif config.action_trust is not None and adapting:
                _hold_near(ctrl, reference, *plant.observe(plant.frenet(), None), config.action_trust)
        if plant.steps == stepped_before:  # frozen (or diverged before the plant stepped): act without learning
            R, road = plant.observe(X, None)
            plant.step(X, ctrl.policy(R, road))
        if plant.rls is not None and plant.rls.failed and not any(e["kind"] == "local model" for e in events):
            events.append({"time": step * dt, "kind": "local model",
                           "detail": f"{plant.rls.failed}: the surrogate's derivatives from here on"})
        recorder.applied(plant.last_applied)
        recorder.observed(plant.ts.observation, env.task.cost)
        if plant.steps == estimate_at and not any(e["kind"] == "switched" for e in events):
            kind, chosen, detail = _measured(params.servo, plant, config, reference)
            if kind == "switched":
                ctrl, offline, reference = _taken(chosen)
                banked = True
            elif kind == "frozen":  # the surrogate's derivatives lack this dead time: learning on them would mislead
                ctrl.gains[:] = offline
            if kind is not None:
                adapting = False
                events.append({"time": step * dt, "kind": kind, "detail": detail})
                if kind == "switched" and plant.observer is not None:  # its model takes the dead time measured
                    plant.observer = plant.observer.with_dead_time(measured_dead_time(events[-1]))
        if grip is not None:  # (a bank: the plant logs the wheels' angle each step)
            grip.add(plant.raw, plant.angles[-1], float(plant.last_applied[1]), env.physics.path_accelerations())
            estimate = grip.value
            grips.append(np.nan if estimate is None else estimate)
            if banked and estimate is not None and grip.steady:  # a new speed asks no margin of the tyres here
                if not any(e["kind"] == "grip" for e in events):
                    events.append({"time": step * dt, "kind": "grip",
                                   "detail": f"tyre grip {estimate:.2f} of the surrogate's estimated: the bank's "
                                             f"speed law holds U2's lateral level times it from here"})
                ctrl.grip = estimate
        gains.append(ctrl.gains.copy())
        step += 1
        recent.append(env.task.cost)
        recent = recent[-window:]
        if learning_from is None:
            missed = (missed + [plant.prediction_error])[-window:]
            if len(missed) == window and np.any(np.abs(np.mean(missed, axis=0)) > config.dead_zone):
                learning_from = step * dt
                chosen, detail = _recognised(library, missed, config) if adapting else (None, None)
                if chosen is not None:
                    ctrl, offline, reference, adapting = *_taken(chosen), False
                    events.append({"time": step * dt, "kind": "switched", "detail": detail})
        y_e = float(plant.ts.observation["state"][3])
        limit = config.rollback_factor * (expected[min(step, len(expected) - 1)] + config.rollback_floor)
        full = len(recent) == window  # the running cost is judged over a whole window, not its first steps
        ye_limit = config.rollback_lateral_error
        if config.rollback_margin is not None:  # the offline controller's expected |y_e| here, plus the margin
            ye_limit = min(ye_limit, expected_ye[min(step, len(expected_ye) - 1)] + config.rollback_margin)
        learning = adapting and learning_from is not None
        if learning and ((full and np.mean(recent) > limit) or abs(y_e) > ye_limit):
            ctrl.gains[:] = offline
            adapting = False
            events.append({"time": step * dt, "kind": "rollback",
                           "detail": f"running cost {np.mean(recent):.3g} (limit {limit:.3g}), "
                                     f"|y_e| {abs(y_e):.3g} m (limit {ye_limit:.3g})"})
    trace = recorder.trace()
    adapted = TSKController(ctrl.gains.copy(), ctrl.antecedents,
                            {**controller.metadata, "adapted": {"updates": updates, "events": events,
                                                                "learning_from": learning_from,
                                                                "config": config.to_dict()}})
    return AdaptResult(trace, np.asarray(gains), events, adapted, updates, critic, learning_from,
                       None if grip is None else np.asarray(grips))


def _taken(chosen: TSKController) -> tuple[TSKController, np.ndarray, TSKController]:
    """A switch to ``chosen``: the drive's controller (a copy), its gains as the new offline ones
    (what a rollback returns to) and the new reference."""
    return TSKController(chosen.gains.copy(), chosen.antecedents, dict(chosen.metadata)), chosen.gains.copy(), chosen


def _library(config: AdaptConfig, previews: dict, track, speed: float, window: int) -> ModelLibrary | None:
    """The drive's library of models (``AdaptConfig.library``), or None."""
    if config.library is None:
        return None
    controllers = load_library(tuple(config.library))
    for name, c in controllers.items():
        if c.previews != previews:
            raise ValueError(f"the library's {name} looks ahead {c.previews}, the drive's task {previews}: "
                             f"tune it with the run's own settings")
    return ModelLibrary(controllers, track, speed, previews, config.dead_zone, window)


def _recognised(library: ModelLibrary | None, own: list, config: AdaptConfig):
    """The library's controller whose surrogate predicts the car within ``library_ratio`` of the
    drive's own surrogate's miss (``own``: its one-step misses over the last window), and the
    event's detail; ``(None, None)`` if none does."""
    if library is None:
        return None, None
    name, best = library.best()
    mine = score(own, config.dead_zone)
    if not best < config.library_ratio * mine:
        return None, None
    return library.controllers[name], (f"the library's {name} predicts the car: miss {best:.3g} against the "
                                       f"surrogate's {mine:.3g} (squared, in dead-zone widths, over the last "
                                       f"{config.window:g} s); it drives on, frozen")


MEASURED = "dead time {} periods measured"  # how a bank event's detail begins (measured_dead_time reads it)


def measured_dead_time(event: dict) -> int | None:
    """The dead time a bank's ``switched`` or ``frozen`` event (``AdaptResult.events``, as a sweep.json
    keeps them) measured, in periods; None for any other event (a library's switch, a rollback)."""
    head, _, tail = MEASURED.partition("{}")
    detail = event.get("detail", "")
    if event.get("kind") not in ("switched", "frozen") or not detail.startswith(head):
        return None
    digits = detail[len(head):].partition(tail)[0]
    return int(digits) if digits.isdigit() else None


def bank_controller(config: AdaptConfig, dead: int, offline: TSKController) -> tuple[TSKController, str]:
    """The controller a bank switch takes for a measured dead time of ``dead`` periods: the bank's
    controller ``config.bank_choice`` names for it, with the ``offline`` controller's steering biases
    if ``config.bank_biases`` says so for that dead time, blended with the ``offline`` controller by
    ``config.bank_blend``'s share for it; and the words saying which."""
    tuned_through = config.bank_choice[dead]
    chosen = load_bank(config.bank)[tuned_through]
    if chosen.previews != offline.previews:
        raise ValueError(f"the bank's controller for {tuned_through} periods looks ahead {chosen.previews}, the "
                         f"drive's task {offline.previews}: tune the bank with the run's own settings")
    detail = str(bank_file(config.bank, tuned_through))
    if config.bank_biases[dead] == "offline":
        chosen = grafted(chosen, offline, ("K0",))
        detail += ", with the offline controller's steering biases"
    share = config.bank_blend[dead]
    if share < 1.0:  # the two control laws blended (the actions are linear in the gains)
        chosen = blend([chosen, offline], [share, 1.0 - share])
        detail += f", blended {share:g} of it with {1.0 - share:g} of the offline controller"
    return chosen, detail


def _measured(servo, plant: MuJoCoPlant, config: AdaptConfig, offline: TSKController):
    """What the dead time the drive so far measures asks for: ``(kind, controller, detail)`` with
    ``kind`` None (the surrogate's own dead time: the drive goes on as it was), ``"switched"``
    (at least ``config.switch_from`` periods: :func:`bank_controller`) or ``"frozen"``
    (another dead time below ``switch_from``: the offline gains, learning stopped)."""
    dead, errors = servo.fit_dead_time(np.array(plant.commands), np.array(plant.angles))
    detail = (f"{MEASURED.format(dead)} ({errors[dead] * 1e3:.2f} mrad rms; "
              f"{errors[servo.dead_time] * 1e3:.2f} at the surrogate's {servo.dead_time})")
    if dead == servo.dead_time:
        return None, None, detail
    if dead < config.switch_from:
        return "frozen", None, detail + (f": below switch_from {config.switch_from}, the offline gains, "
                                         f"learning stopped")
    chosen, which = bank_controller(config, dead, offline)
    return "switched", chosen, f"{detail}: {which}"


_HALF_RANGE = (np.asarray(ACTION_SPEC.maximum) - np.asarray(ACTION_SPEC.minimum)) / 2.0


def _hold_near(ctrl: TSKController, reference: TSKController, R, road, trust: float) -> None:
    """The trust region on the action: where the adapted controller's action at ``(R, road)``
    differs from the offline one's by more than ``trust`` of an action's half-range, its gains'
    departure from the offline gains is scaled down until it does not (the action is linear in
    the gains, so the scaling is exact)."""
    gap = np.abs(ctrl.forward(R, road)[0][0] - reference.forward(R, road)[0][0]) / (trust * _HALF_RANGE)
    worst = float(np.max(gap))
    if worst > 1.0:
        ctrl.gains[:] = reference.gains + (ctrl.gains - reference.gains) / worst


def adapt_drives(make_env, controller: TSKController, drives: int, params: BicycleParams | None = None,
                 cost: str = "U2", config: AdaptConfig = AdaptConfig(), applied=None) -> list[AdaptResult]:
    """The same road ``drives`` times, learning carried from drive to drive: each drive starts
    from the controller and critic the last clean drive (no rollback, no divergence) ended
    with; a drive that rolled back is not carried on from. Every drive's rollback reference is
    ``controller`` itself. ``make_env()``: a fresh environment of the road."""
    if not (isinstance(drives, int) and 1 <= drives <= 100):
        raise ValueError(f"drives must be an integer in [1, 100], got {drives!r}")
    out, ctrl, critic = [], controller, None
    for _ in range(drives):
        res = adapt_drive(make_env(), ctrl, params, cost, config, applied, critic=critic, reference=controller)
        out.append(res)
        if not res.events:
            ctrl, critic = res.controller, res.critic
    return out


def keep_best(runs: list[AdaptResult], costs: list[float],
              frozen_cost: float) -> tuple[int | None, TSKController | None]:
    """The controller worth keeping after carried drives: the one a clean drive (no rollback, no
    divergence) ended with at the lowest J (``costs``, one per drive), if that J is below
    ``frozen_cost``; ``(None, None)`` when no drive improved on the frozen controller."""
    clean = [(cost, i) for i, (r, cost) in enumerate(zip(runs, costs)) if not r.events]
    if not clean or min(clean)[0] >= frozen_cost:
        return None, None
    best = min(clean)[1]
    return best, runs[best].controller


def with_rates(config: AdaptConfig, **dhp_changes) -> AdaptConfig:
    """``config`` with some of its DHP settings changed (e.g. ``actor_lr``)."""
    return replace(config, dhp=replace(config.dhp, **dhp_changes))
