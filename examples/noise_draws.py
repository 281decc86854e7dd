"""Is a case made worse by adapting, or by its sensor-noise draw? Each case again over several draws.

The cases an adapting sweep made worse than frozen by more than ``--over`` (default 0.03 m of max
|y_e|, below the sweep's 0.1 m rule so that cases near it are tried too), each driven again in
MuJoCo frozen and adapting (the sweep's own adapting configuration) with its sensor noise drawn from
its seed + 0, 1, ... (``--draws``, default 10; draw 0 is the sweep's own). Everything else about the
case stays as drawn. Prints, per case, both modes' max |y_e| per draw, on how many draws adapting is
more than 0.1 m worse, and the means' difference; then how many cases are worse on the mean.

    python -m examples.noise_draws --run RUN --sweep SWEEP/sweep.json [SWEEP2/sweep.json ...]
        [--draws 10] [--over 0.03]

About 20 s per case and ten draws on two cores.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from dhp import io
from dhp.app.config import from_dict
from dhp.evaluate import sweep
from dhp.evaluate.adapt import AdaptConfig
from dhp.evaluate.sweep import WORSE_BY
from dhp.learn.fuzzy import TSKController
from examples import command_line


def nearly_worse(doc: dict, over: float) -> list[sweep.Case]:
    """The cases of one sweep.json whose adapting drive ended more than ``over`` m of max |y_e| above
    its frozen one, as ``sweep.Case``s."""
    fields = [f.name for f in dataclasses.fields(sweep.Case)]
    return [sweep.Case(**{k: fr["case"][k] for k in fields})
            for fr, ad in zip(doc["cases"], doc["adapting"]["cases"])
            if ad["metrics"]["max_abs_ye"] - fr["metrics"]["max_abs_ye"] > over]


def draws(case: sweep.Case, n: int) -> list[sweep.Case]:
    """``case`` with its noise seed + 0 .. n - 1 (the first is the case itself)."""
    return [dataclasses.replace(case, seed=case.seed + k) for k in range(n)]


def verdict(frozen: list[float], adapting: list[float]) -> dict:
    """One case over its draws: on how many adapting is more than ``WORSE_BY`` worse, and the means'
    difference (m; worse on the mean where it exceeds ``WORSE_BY``)."""
    frozen, adapting = np.asarray(frozen, float), np.asarray(adapting, float)
    change = float(adapting.mean() - frozen.mean())
    return {"worse_draws": int(np.sum(adapting - frozen > WORSE_BY)), "mean_change": change,
            "worse_on_the_mean": change > WORSE_BY}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="the run directory the sweeps drove (controller.json)")
    ap.add_argument("--sweep", type=Path, nargs="+", required=True, help="sweep.json files of dhpcar sweep --adapt")
    ap.add_argument("--draws", type=int, default=10, help="sensor-noise draws per case (its seed + 0 .. N - 1)")
    ap.add_argument("--over", type=float, default=0.03, help="m: try the cases adapting ended this much worse")
    args = ap.parse_args(argv)
    if not 1 <= args.draws <= 100:
        raise SystemExit(f"--draws must be in [1, 100], got {args.draws}")
    controller = TSKController.load(args.run / "controller.json")
    worse = 0
    tried = 0
    for path in args.sweep:
        doc = io.read_json(path)
        if "adapting" not in doc:
            raise SystemExit(f"{path}: not an adapting sweep (dhpcar sweep --adapt)")
        config = from_dict(doc["adapting"]["config"], AdaptConfig)
        for case in nearly_worse(doc, args.over):
            cases = draws(case, args.draws)
            frozen = [r["metrics"]["max_abs_ye"] for r in sweep.run_cases(cases, controller)]
            adapting = [r["metrics"]["max_abs_ye"] for r in sweep.run_cases(cases, controller, adapt=config)]
            v = verdict(frozen, adapting)
            tried += 1
            worse += v["worse_on_the_mean"]
            print(f"{path} case {case.index}: frozen {' '.join(f'{x:.2f}' for x in frozen)} | adapting "
                  f"{' '.join(f'{x:.2f}' for x in adapting)} | worse by > {WORSE_BY} m on {v['worse_draws']} of "
                  f"{args.draws} draws; means {v['mean_change']:+.2f} m", flush=True)
    print(f"{worse} of {tried} cases tried more than {WORSE_BY} m worse adapting on the mean of {args.draws} draws")


if __name__ == "__main__":
    command_line(main)
