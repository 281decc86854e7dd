"""Is a case made worse by adapting, or by its sensor-noise draw? Each case again over several draws.

The cases an adapting sweep made worse than frozen by more than ``--over`` (default 0.03 m of max
|y_e|, below the sweep's 0.1 m rule so that cases near it are tried too), each driven again in
MuJoCo frozen and adapting (the sweep's own adapting configuration) with its sensor noise drawn from
its seed + 0, 1, ... (``--draws``, default 10; draw 0 is the sweep's own). Everything else about the
case stays as drawn (``dhp.evaluate.sweep.judge_over_draws``; ``dhpcar sweep --adapt --noise-draws N``
does the same within a new sweep). Prints, per case, both modes' max |y_e| per draw, on how many draws adapting is
more than 0.1 m worse, and the means' difference; then how many cases are worse on the mean.

    python -m examples.noise_draws --run RUN --sweep SWEEP/sweep.json [SWEEP2/sweep.json ...]
        [--draws 10] [--over 0.03]

About 20 s per case and ten draws on two cores.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dhp import io
from dhp.app.config import from_dict
from dhp.evaluate.adapt import AdaptConfig
from dhp.evaluate.sweep import NEARLY_WORSE, WORSE_BY, judge_over_draws
from dhp.learn.fuzzy import TSKController
from examples import command_line


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="the run directory the sweeps drove (controller.json)")
    ap.add_argument("--sweep", type=Path, nargs="+", required=True, help="sweep.json files of dhpcar sweep --adapt")
    ap.add_argument("--draws", type=int, default=10, help="sensor-noise draws per case (its seed + 0 .. N - 1)")
    ap.add_argument("--over", type=float, default=NEARLY_WORSE, help="m: try the cases adapting ended this much worse")
    args = ap.parse_args(argv)
    controller = TSKController.load(args.run / "controller.json")
    worse = tried = 0
    for path in args.sweep:
        doc = io.read_json(path)
        if "adapting" not in doc:
            raise SystemExit(f"{path}: not an adapting sweep (dhpcar sweep --adapt)")
        config = from_dict(doc["adapting"]["config"], AdaptConfig)
        judged = judge_over_draws(doc["cases"], doc["adapting"]["cases"], controller, config, args.draws, args.over,
                                  observer=doc.get("observer"))  # the sweep's (none in files from before it)
        for row in judged["cases"]:
            print(f"{path} case {row['index']}: frozen {' '.join(f'{x:.2f}' for x in row['frozen'])} | adapting "
                  f"{' '.join(f'{x:.2f}' for x in row['adapting'])} | worse by > {WORSE_BY} m on "
                  f"{row['worse_draws']} of {args.draws} draws; means {row['mean_change']:+.2f} m", flush=True)
        tried += len(judged["cases"])
        worse += len(judged["worse"])
    print(f"{worse} of {tried} cases tried more than {WORSE_BY} m worse adapting on the mean of {args.draws} draws")


if __name__ == "__main__":
    command_line(main)
