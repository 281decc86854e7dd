"""Seeded random roads of the paper's family and beyond, inside an envelope of turns and speeds.

A generated road is driven at one nominal speed ``v``: a lead-in straight, 2 to 5 turns
with straights between them, a lead-out straight. Each turn asks a target yaw rate
``rho`` (rad/s, the paper's ``rho_hat = v k``), so its radius is ``v / |rho|`` and it asks
``|rho| v`` m/s^2 of lateral acceleration at the nominal speed. Two kinds:

* ``s_curve``: the paper's road, two equal turns the other way round each other;
* ``multi``: 2-5 turns of unequal radii, either direction first, each direction drawn.

Curvature steps between straights and turns, as the paper's roads have, or, with
``Envelope.transition_time > 0``, curvature-continuous transitions: the curvature ramps
linearly over that many seconds (a clothoid, approximated by ``_TRANSITION_STEPS``
constant-curvature pieces). Same seed and envelope, same road; every road it returns is
a valid ``Track`` at a speed inside the task's range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tasks.curves import RoadSpec
from tasks.interface import SPEED_RANGE
from tasks.track import Track

_TRANSITION_STEPS = 8  # constant-curvature pieces per curvature ramp
FRICTION_LIMIT = 9.0  # m/s^2: about what the car's tyres hold (tasks/tyre.py: peak mu about 0.95)


@dataclass(frozen=True)
class Envelope:
    """Where generated roads lie (units in the comments); the defaults are the paper's training envelope."""

    rho_hat: tuple[float, float] = (0.03, 0.2)  # rad/s, range of |target yaw rate| of a turn
    speed: tuple[float, float] = (20.0, 40.0)  # m/s, range of the nominal speed
    max_lat_acc: float = 8.0  # m/s^2, the most a turn may ask at nominal speed (below the friction limit)
    turns: tuple[int, int] = (2, 5)  # range of the number of turns (multi-curve roads)
    turn_time: tuple[float, float] = (3.0, 6.0)  # s at nominal speed, range of a turn's length
    straight_time: tuple[float, float] = (0.5, 3.0)  # s at nominal speed, range of a straight between turns
    lead_time: float = 2.0  # s of straight before the first turn and after the last
    s_curve_share: float = 0.3  # fraction of roads that are the paper's s-curve
    transition_time: float = 0.0  # s over which curvature ramps between pieces (0: steps, as the paper's)

    def __post_init__(self):
        def check_range(name, lo_ok, hi_ok, integer=False):
            lo, hi = getattr(self, name)
            kind = int if integer else (int, float)
            if not (isinstance(lo, kind) and isinstance(hi, kind) and math.isfinite(lo) and math.isfinite(hi)
                    and lo_ok <= lo <= hi <= hi_ok):
                raise ValueError(f"{name} must be a range ({lo_ok} <= low <= high <= {hi_ok}), got {(lo, hi)}")

        check_range("rho_hat", 0.0, 1.0)
        check_range("speed", *SPEED_RANGE)
        check_range("turns", 2, 5, integer=True)
        check_range("turn_time", 0.5, 30.0)
        check_range("straight_time", 0.0, 30.0)
        if self.rho_hat[1] <= 0:
            raise ValueError(f"rho_hat must reach above 0 rad/s, got {self.rho_hat}")
        if not (isinstance(self.max_lat_acc, (int, float)) and 0 < self.max_lat_acc <= FRICTION_LIMIT):
            raise ValueError(f"max_lat_acc must be in (0, {FRICTION_LIMIT}] m/s^2, got {self.max_lat_acc}")
        least = self.rho_hat[0] * self.speed[0]
        if least > self.max_lat_acc:
            raise ValueError(f"the envelope asks at least {least:.2f} m/s^2 (rho_hat {self.rho_hat[0]} at "
                             f"{self.speed[0]} m/s), above max_lat_acc {self.max_lat_acc}")
        for name, lo, hi in (("lead_time", 0.0, 30.0), ("s_curve_share", 0.0, 1.0), ("transition_time", 0.0, 5.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and lo <= value <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {value!r}")

    def rho_limit(self, speed: float) -> float:
        """The largest |rho_hat| a turn may ask at ``speed``: the envelope's, capped by ``max_lat_acc``."""
        return min(self.rho_hat[1], self.max_lat_acc / speed)


@dataclass(frozen=True)
class Turn:
    rho_hat: float  # rad/s, signed: > 0 turns left
    duration: float  # s at nominal speed


def generate(seed: int, envelope: Envelope = Envelope(), name: str | None = None,
             sharpest: tuple[float, float] | None = None) -> RoadSpec:
    """The road of ``seed`` in ``envelope``. ``sharpest``: ``(|rho_hat|, speed)`` of its sharpest
    turn and its speed, instead of drawing them (to lay a set of roads evenly over the envelope)."""
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    rng = np.random.default_rng(seed)
    e = envelope
    speed = float(rng.uniform(*e.speed)) if sharpest is None else float(sharpest[1])
    if not e.speed[0] <= speed <= e.speed[1]:
        raise ValueError(f"sharpest turn's speed must be in {e.speed} m/s, got {speed}")
    top = e.rho_limit(speed)
    low = min(e.rho_hat[0], top)
    peak = float(rng.uniform(low, top)) if sharpest is None else float(sharpest[0])
    if not 0 < peak <= top + 1e-12:
        raise ValueError(f"sharpest turn's |rho_hat| must be in (0, {top:.4g}] rad/s at {speed} m/s, got {peak}")
    side = 1.0 if rng.random() < 0.5 else -1.0
    if rng.random() < e.s_curve_share:
        duration = float(rng.uniform(*e.turn_time))
        turns, kind = [Turn(side * peak, duration), Turn(-side * peak, duration)], "scurve"
    else:
        n = int(rng.integers(e.turns[0], e.turns[1] + 1))
        rhos = rng.uniform(low, peak, n)
        rhos[int(rng.integers(n))] = peak  # one turn is the sharpest
        signs = np.where(rng.random(n) < 0.5, 1.0, -1.0)
        signs[0] = side
        turns, kind = [Turn(float(r * s), float(rng.uniform(*e.turn_time))) for r, s in zip(rhos, signs)], "multi"
    gaps = [float(rng.uniform(*e.straight_time)) for _ in range(len(turns) - 1)]
    track = _track(turns, gaps, speed, e)
    return RoadSpec(name or f"gen_{seed:05d}_{kind}", track, speed)  # kind: scurve or multi


def _track(turns: list[Turn], gaps: list[float], speed: float, e: Envelope) -> Track:
    """Pieces of constant curvature: straights and turns, with ramps between them if asked."""
    plan = [(e.lead_time, 0.0)]
    for i, turn in enumerate(turns):
        plan.append((turn.duration, turn.rho_hat / speed))
        if i < len(gaps) and gaps[i] > 0:
            plan.append((gaps[i], 0.0))
    plan.append((e.lead_time, 0.0))
    segments = []
    for i, (duration, k) in enumerate(plan):
        length = duration * speed
        if e.transition_time > 0 and i > 0:
            ramp = min(e.transition_time * speed, 0.5 * length, 0.5 * plan[i - 1][0] * speed)
            before = plan[i - 1][1]
            step = ramp / _TRANSITION_STEPS
            for j in range(_TRANSITION_STEPS):  # mean curvature of each piece of a linear ramp
                segments.append((step, before + (k - before) * (j + 0.5) / _TRANSITION_STEPS))
            length -= ramp
        if length > 1e-3:
            segments.append((length, k))
    return Track.from_segments(segments)


def sharpest_turn(spec: RoadSpec) -> tuple[float, float]:
    """``(|rho_hat| rad/s, speed m/s)`` of a road's sharpest turn at its nominal speed."""
    return float(np.max(np.abs(spec.track.curvatures))) * spec.speed, spec.speed


def turns_of(spec: RoadSpec) -> list[tuple[float, float]]:
    """``(rho_hat, speed)`` of every curved piece of a road at its nominal speed (for coverage plots)."""
    return [(float(k) * spec.speed, spec.speed) for k in spec.track.curvatures if k != 0]


EVALUATION_SEED = 100_000  # evaluation roads draw seeds from here on; training draws below it
EVALUATION_GRID = (8, 5)  # |rho_hat| x speed cells, one road each (40 roads)
SELECTION_SEED = 90_000  # selection roads (training side) draw seeds from here; curricula draw below it
SELECTION_GRID = (8, 10)  # 80 roads (20 did not tell tunings apart: docs/TUNING.md, "Choosing between tunings")


def _grid_roads(first_seed: int, grid: tuple[int, int], prefix: str, envelope: Envelope) -> tuple[RoadSpec, ...]:
    """One road per cell of ``grid`` over the envelope (|rho_hat| x speed), its sharpest turn
    drawn within the cell (speed first, then |rho_hat| between the envelope's floor and what
    the cell allows at that speed), from seeds ``first_seed, first_seed + 1, ...``."""
    n_rho, n_v = grid
    roads = []
    for i in range(n_rho * n_v):
        rng = np.random.default_rng(first_seed + 10_000 + i)
        iv, ir = divmod(i, n_rho)
        v_lo, v_hi = np.interp([iv, iv + 1], [0, n_v], envelope.speed)
        speed = float(rng.uniform(v_lo, v_hi))
        top = envelope.rho_limit(speed)
        r_lo, r_hi = np.interp([ir, ir + 1], [0, n_rho], [envelope.rho_hat[0], top])
        rho = float(rng.uniform(r_lo, r_hi))
        spec = generate(first_seed + i, envelope, sharpest=(rho, speed))
        roads.append(RoadSpec(f"{prefix}_{i:02d}_{spec.name.rsplit('_', 1)[1]}", spec.track, spec.speed))
    return tuple(roads)


def evaluation_roads(envelope: Envelope = Envelope()) -> tuple[RoadSpec, ...]:
    """The fixed evaluation set: one road per cell of an ``EVALUATION_GRID`` over the envelope,
    seeds from ``EVALUATION_SEED``, disjoint from every training seed."""
    return _grid_roads(EVALUATION_SEED, EVALUATION_GRID, "eval", envelope)


def selection_roads(envelope: Envelope = Envelope()) -> tuple[RoadSpec, ...]:
    """Training-side roads to choose between tunings on (the surrogate drives them, never
    MuJoCo): one per cell of a ``SELECTION_GRID``, seeds from ``SELECTION_SEED``, disjoint from
    the evaluation set's and from the curricula's (which draw below ``SELECTION_SEED``)."""
    return _grid_roads(SELECTION_SEED, SELECTION_GRID, "select", envelope)


def training_roads(first_seed: int, count: int, envelope: Envelope = Envelope()) -> list[RoadSpec]:
    """``count`` generated roads from seeds ``first_seed ...``, all below ``SELECTION_SEED``."""
    if not (0 <= first_seed and first_seed + count <= SELECTION_SEED):
        raise ValueError(f"training seeds must lie in [0, {SELECTION_SEED}), got {first_seed}..{first_seed + count}")
    return [generate(s, envelope) for s in range(first_seed, first_seed + count)]
