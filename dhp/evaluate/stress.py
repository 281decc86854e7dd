"""A tuning's robustness on its own surrogate: the 200-case sweep's kind of stress, in seconds.

Each perturbation scales the tyres' grip and the car's mass (and with it the yaw inertia and the
axle loads, so every axle's peak force) and delays the steering and the slip commands by whole
control periods, drawn from the ranges of ``dhp.evaluate.sweep.sample_cases`` (grip 0.6-1.1, mass
0.8-1.2, each delay 0-100 ms); the controller drives every road under every perturbation, frozen,
on the surrogate. The delays are first-in-first-out queues on the commands, outside the model, so
any length can be held (the surrogate's own drive delay is within one period); no Jacobians are
needed, as nothing learns. A CG shift can be given (``Stress.cg_shift``: the axle loads move; the
states stay the CG's, where MuJoCo's sensors stay at the geometric centre) and is not drawn; not
modelled: the sensor noise, the gusts.

Why (docs/IDENTIFICATION.md, "Why it is not the default"): over eight tunings of one surrogate
MuJoCo's frozen sweep passes 76-144 of 200 cases, and the selection roads do not tell them apart;
this score ranks those eight in nearly MuJoCo's order (16 perturbations of the 20 selection roads
of the time, ``stress_sweep``; there are 80 since).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dhp import io
from dhp.evaluate.metrics import passes_sweep, road_metrics
from dhp.evaluate.rollout import drive_surrogate
from dhp.learn.cost import PaperCost
from dhp.learn.tune import make_surrogate
from dhp.surrogate.bicycle import MAX_CG_SHIFT, BicycleParams
from tasks.interface import CONTROL_TIMESTEP

MAX_DELAY = 0.1  # s: the sweep's steering and drive delays are drawn up to this


@dataclass(frozen=True)
class Stress:
    """One perturbed car on the surrogate: grip and mass scales, a CG shift, and whole periods of delay."""

    friction: float = 1.0
    mass_scale: float = 1.0
    steer_delay: int = 0  # control periods the steering command waits
    drive_delay: int = 0  # control periods the slip command waits
    cg_shift: float = 0.0  # m, + forward (BicycleParams.scaled); the score's own draws leave it at 0

    def __post_init__(self):
        ranges = (("friction", 0.1, 2.0), ("mass_scale", 0.1, 5.0), ("cg_shift", -MAX_CG_SHIFT, MAX_CG_SHIFT))
        for name, lo, hi in ranges:
            io.number(getattr(self, name), name, lo, hi)
        for name in ("steer_delay", "drive_delay"):
            value = getattr(self, name)
            if not (isinstance(value, int) and 0 <= value <= 50):
                raise ValueError(f"{name} must be an integer number of control periods in [0, 50], got {value!r}")

    def params(self, params: BicycleParams) -> BicycleParams:
        """``params`` with this car's mass, grip and CG shift (``BicycleParams.scaled``): each axle's
        peak force scales with its load and the grip."""
        return params.scaled(grip=self.friction, mass=self.mass_scale, cg_shift=self.cg_shift)


def stresses(count: int, seed: int = 0) -> list[Stress]:
    """``count`` perturbations from the sweep's ranges, seeded."""
    if not (isinstance(count, int) and count >= 1):
        raise ValueError(f"count must be a positive integer, got {count!r}")
    rng = np.random.default_rng(seed)
    periods = MAX_DELAY / CONTROL_TIMESTEP
    return [Stress(friction=float(rng.uniform(0.6, 1.1)), mass_scale=float(rng.uniform(0.8, 1.2)),
                   steer_delay=int(round(rng.uniform(0.0, periods))), drive_delay=int(round(rng.uniform(0.0, periods))))
            for _ in range(count)]


def delayed(policy_forward, steer: int, drive: int):
    """``policy_forward`` with its steering command ``steer`` periods late and its slip command
    ``drive`` periods late (zero until the first command arrives), for a batch of cars."""
    history = []

    def forward(R, road):
        u = np.asarray(policy_forward(R, road), dtype=float)
        history.append(u)
        out = np.zeros_like(u)
        for j, lag in enumerate((steer, drive)):
            if len(history) > lag:
                out[:, j] = history[-1 - lag][:, j]
        del history[:-(max(steer, drive) + 1)]
        return out

    return forward


def stressed_drives(controller, params: BicycleParams, previews: dict, curves, stress: Stress,
                    cost: str = "U2") -> list:
    """Every road of ``curves`` driven once by ``controller`` (frozen) on the surrogate of ``params``
    perturbed by ``stress``: one ``Trace`` per road."""
    sur = make_surrogate(stress.params(params), **previews, curves=curves)
    return drive_surrogate(sur, delayed(controller.policy, stress.steer_delay, stress.drive_delay), PaperCost(cost))


def stress_sweep(controller, params: BicycleParams, previews: dict, curves, perturbations: list[Stress],
                 cost: str = "U2") -> dict:
    """Every road of ``curves`` driven by ``controller`` (frozen) under every perturbation, on the
    surrogate: ``{"drives", "passed", "by_stress": [passed per perturbation]}``; a drive passes by the
    sweep's criterion (``dhp.evaluate.metrics.passes_sweep``)."""
    by_stress = []
    for stress in perturbations:
        traces = stressed_drives(controller, params, previews, curves, stress, cost)
        by_stress.append(int(sum(passes_sweep(road_metrics(tr, CONTROL_TIMESTEP)) for tr in traces)))
    return {"drives": len(perturbations) * len(curves), "passed": int(sum(by_stress)), "by_stress": by_stress}
