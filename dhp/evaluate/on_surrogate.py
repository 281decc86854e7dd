"""A controller driven once over roads on its surrogate (no learning): the tune stage's check of a
candidate and the selection roads' score, and the sweep's check of a re-identified tuning."""

from __future__ import annotations

from dhp.evaluate.metrics import road_metrics
from dhp.evaluate.rollout import drive_surrogate
from dhp.learn.cost import PaperCost
from dhp.learn.tune import CONVERGED_LATERAL_ERROR, make_surrogate
from dhp.surrogate.bicycle import BicycleParams
from tasks.curves import TRAINING_CURVES
from tasks.interface import CONTROL_TIMESTEP


def evaluate_on_surrogate(controller, params: BicycleParams, previews: dict, cost: str,
                          curves=TRAINING_CURVES) -> dict:
    """Drive each curve once on the surrogate (no learning); per-curve metrics and traces.
    ``previews``: the look-aheads (``TuneConfig.previews``)."""
    sur = make_surrogate(params, **previews, curves=curves)
    traces = drive_surrogate(sur, controller.policy, PaperCost(cost))
    return {c.name: (road_metrics(tr, CONTROL_TIMESTEP), tr) for c, tr in zip(curves, traces)}


def drives_every_road(evaluation: dict) -> tuple[bool, float, bool]:
    """``(good, worst max |y_e|, crashed)`` of an :func:`evaluate_on_surrogate` result: a tuning is
    good when no road crashes and every one stays within ``CONVERGED_LATERAL_ERROR``."""
    worst = max(m["max_abs_ye"] for m, _ in evaluation.values())
    crashed = any(m["crashed"] for m, _ in evaluation.values())
    return (not crashed and worst <= CONVERGED_LATERAL_ERROR), worst, crashed
