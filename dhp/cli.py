"""Command line: ``dhpcar run`` and its stages."""

from __future__ import annotations

import datetime as _dt
import platform
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

import tasks
from dhp import io
from dhp.metrics import road_metrics
from dhp.rollout import drive
from dhp.simple_law import SimpleLaw

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)
console = Console()


def _run_dir(logdir: Path, run_id: str | None) -> Path:
    run_id = run_id or _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    path = logdir / run_id
    path.mkdir(parents=True, exist_ok=True)
    return path


def versions() -> dict:
    import dm_control
    import mujoco
    import rerun

    return {
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "dm_control": getattr(dm_control, "__version__", "unknown"),
        "rerun": rerun.__version__,
    }


@app.command()
def run(
    logdir: Annotated[Path, typer.Option(help="Parent folder of the run directory.")] = Path("logs"),
    run_id: Annotated[str | None, typer.Option(help="Run directory name (default: a timestamp).")] = None,
    tyres: Annotated[str, typer.Option(help="MuJoCo tyre mode: magic_formula or contact.")] = "magic_formula",
    quick: Annotated[bool, typer.Option(help="Smoke run: three roads only.")] = False,
):
    """Drive the training roads in MuJoCo with the built-in law and report per-road metrics."""
    out = _run_dir(logdir, run_id)
    curves = tasks.TRAINING_CURVES[:3] if quick else tasks.TRAINING_CURVES
    law = SimpleLaw()
    rows = {}
    start = time.perf_counter()
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), console=console) as progress:
        bar = progress.add_task("validate (MuJoCo)", total=len(curves))
        for spec in curves:
            progress.update(bar, description=f"validate (MuJoCo) {spec.name}")
            env = tasks.load(spec.name, tyres=tyres)
            rows[spec.name] = road_metrics(drive(env, law), env.control_timestep())
            progress.advance(bar)
    io.write_json(out / "config.json", {"controller": "simple_law", "tyres": tyres, "quick": quick,
                                         "versions": versions()})
    io.write_json(out / "metrics.json", {"validation": {"mujoco": rows},
                                          "wall_time_s": time.perf_counter() - start})
    table = Table(title=f"MuJoCo, built-in law ({tyres} tyres)")
    for col in ("road", "max |y_e| m", "rms y_e m", "sust. a_y m/s^2", "mean v m/s", "status"):
        table.add_column(col, justify="right")
    for name, m in rows.items():
        table.add_row(name, f"{m['max_abs_ye']:.3f}", f"{m['rms_ye']:.3f}",
                      f"{m['max_sustained_lat_acc']:.2f}", f"{m['mean_speed']:.1f}", m["status"])
    console.print(table)
    console.print(f"wrote {out}")


@app.command()
def version():
    """Print the versions of the simulation stack."""
    for k, v in versions().items():
        console.print(f"{k} {v}")


def main():
    app()
