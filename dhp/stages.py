"""Pipeline stages as functions of files: each reads what an earlier stage wrote.

The CLI (``dhp.cli``) is a thin layer over these.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dhp import figures, io
from dhp.bicycle import BicycleParams
from dhp.cost import PaperCost
from dhp.fuzzy import TSKController
from dhp.metrics import road_metrics
from dhp.rollout import drive_surrogate
from dhp.train import ACTION_HIGH, ACTION_LOW
from dhp.tune import TuneConfig, TuneResult, make_surrogate, tune
from tasks.curves import TRAINING_CURVES
from tasks.driving import CONTROL_TIMESTEP

Progress = Callable[[float], None]


def params_hash(params: BicycleParams) -> str:
    text = json.dumps(params.to_dict(), sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_surrogate(path: Path | None) -> tuple[BicycleParams, dict]:
    """Parameters from ``surrogate.json`` (as ``identify`` writes it), or the nominal ones."""
    if path is None:
        return BicycleParams(), {"source": "nominal (dhp.bicycle defaults)"}
    d = io.read_json(path)
    if "params" not in d:
        raise ValueError(f"{path}: not a surrogate file (no 'params' key)")
    try:
        params = BicycleParams.from_dict(d["params"])
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: bad surrogate parameters ({e})") from None
    return params, {"source": str(path)}


def policy_of(controller: TSKController):
    return lambda R, road: np.clip(controller.forward(R, road)[0], ACTION_LOW, ACTION_HIGH)


def evaluate_on_surrogate(controller: TSKController, params: BicycleParams, previews: dict,
                          cost: str, curves=TRAINING_CURVES) -> dict:
    """Drive each curve once on the surrogate (no learning); per-curve metrics and traces.
    ``previews``: the look-aheads (``TuneConfig.previews``)."""
    sur = make_surrogate(params, **previews, curves=curves)
    traces = drive_surrogate(sur, policy_of(controller), PaperCost(cost))
    return {c.name: (road_metrics(tr, CONTROL_TIMESTEP), tr) for c, tr in zip(curves, traces)}


def kpsi_table(controller: TSKController) -> list[dict]:
    """Learned heading gain per rule, as rows ``{rho_hat, v, Kpsi}`` (the paper's Fig 5)."""
    kpsi = controller.gains[:, 2]
    a = controller.antecedents
    return [{"rho_hat": float(r), "v": float(v), "Kpsi": float(k)} for r, v, k in zip(a.rho_c, a.v_c, kpsi)]


def tune_stage(params: BicycleParams, provenance: dict, out: Path, config: TuneConfig,
               progress: Progress | None = None) -> tuple[TSKController, TuneResult, dict]:
    """Train, evaluate on the surrogate, and write ``controller.json`` (atomically)."""
    result = tune(params, config, progress=progress)
    evaluation = evaluate_on_surrogate(result.controller, params, config.previews, config.cost)
    n_cars = len(TRAINING_CURVES)
    late = result.late_episodes()
    summary = {
        "sim_seconds_to_converge": result.sim_seconds_to_converge(n_cars),
        "sim_seconds_trained": float(result.sim_seconds_per_car * n_cars),
        "wall_time_s": result.wall_time,
        "crashes": int(sum(e.crashed for e in result.episodes)),
        "crashes_last_half": int(sum(e.crashed for e in late)),
        "max_abs_ye_last_half": float(max((e.max_abs_ye for e in late), default=0.0)),
        "surrogate_evaluation": {name: m for name, (m, _) in evaluation.items()},
        "kpsi": kpsi_table(result.controller),
    }
    ctrl = result.controller
    ctrl.metadata.update({
        "trained_on": {"surrogate": provenance, "params_hash": params_hash(params), "params": params.to_dict()},
        "config": config.to_dict(),
        "seed": config.seed,
        "training": summary,
        "critic": result.critic.to_dict(),
    })
    ctrl.save(out / "controller.json")
    return ctrl, result, evaluation


def tuning_figures(results: dict[str, tuple[TSKController, TuneResult, dict]], out: Path) -> list[Path]:
    """The paper's training figures for the costs that were tuned (U1 and/or U2)."""
    paths = [
        figures.training_lateral_error({c: r[1].y_e for c, r in results.items()}, CONTROL_TIMESTEP,
                                       out / "figures" / "training_lateral_error.png"),
        figures.kpsi_by_velocity({c: r[0].gains for c, r in results.items()}, out / "figures" / "kpsi_by_velocity.png"),
    ]
    sharp, moderate = "s_curve_10", "s_curve_04"
    traces = {curve: {c: r[2][curve][1] for c, r in results.items()} for curve in (sharp, moderate)}
    paths.append(figures.lateral_acceleration(traces, out / "figures" / "lateral_acceleration.png"))
    return paths

