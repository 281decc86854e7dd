"""Command line: ``dhpcar run`` and its stages (``tune``, ``validate``, ``version``)."""

from __future__ import annotations

import datetime as _dt
import platform
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

import tasks
from dhp import io

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)
console = Console()

Out = Annotated[Path, typer.Option("--out", help="Run directory (created if missing).")]
Quick = Annotated[bool, typer.Option(help="Smoke run: a short version of the stage.")]


def default_run_dir() -> Path:
    return Path("logs") / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")


def versions() -> dict:
    import dm_control
    import mujoco
    import rerun

    return {"python": platform.python_version(), "mujoco": mujoco.__version__,
            "dm_control": getattr(dm_control, "__version__", "unknown"), "rerun": rerun.__version__}


@contextmanager
def progress_bar(description: str):
    """A rich progress bar; yields ``update(fraction)``."""
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False) as bar:
        task = bar.add_task(description, total=1.0)
        yield lambda fraction: bar.update(task, completed=fraction)


@contextmanager
def clear_errors():
    """Turn expected failures (bad files, bad values, diverged training) into one clear line."""
    from dhp.train import TrainingDiverged

    try:
        yield
    except (FileNotFoundError, ValueError, TrainingDiverged, PermissionError) as e:
        console.print(f"[bold red]error:[/] {e}")
        raise typer.Exit(code=2) from None


def tune_command(out: Path, surrogate: Path | None, cost: str, passes: float, seed: int, quick: bool):
    from dhp.stages import load_surrogate, tune_stage
    from dhp.tune import TuneConfig

    params, provenance = load_surrogate(surrogate)
    config = TuneConfig(cost=cost, passes=2.0 if quick else passes, seed=seed)
    with progress_bar(f"tune ({cost}, DHP on the surrogate)") as update:
        result = tune_stage(params, provenance, out, config, progress=update)
    return result


def print_tuning(cost: str, result) -> None:
    ctrl, _, evaluation = result
    t = ctrl.metadata["training"]
    table = Table(title=f"Tuned on the surrogate ({cost})")
    for col in ("curve", "max |y_e| m", "sust. a_y m/s^2", "min v m/s", "status"):
        table.add_column(col, justify="right")
    for name, (m, _) in evaluation.items():
        table.add_row(name, f"{m['max_abs_ye']:.3f}", f"{m['max_sustained_lat_acc']:.2f}", f"{m['min_speed']:.1f}",
                      m["status"])
    console.print(table)
    conv = t["sim_seconds_to_converge"]
    console.print(f"converged after {conv:.0f} s of simulated driving" if conv is not None
                  else "did not converge (some curve still left 0.5 m or crashed late in training)")
    console.print(f"tuning wall time {t['wall_time_s']:.1f} s")


@app.command()
def tune(
    out: Out = None,
    surrogate: Annotated[Path | None, typer.Option(help="surrogate.json from identify (default: nominal)")] = None,
    cost: Annotated[str, typer.Option(help="U1 or U2")] = "U2",
    passes: Annotated[float, typer.Option(help="training length per car, in nominal curve durations")] = 12.0,
    seed: int = 0,
    quick: Quick = False,
):
    """DHP-tune the TSK controller on the surrogate; writes controller.json and figures."""
    out = out or default_run_dir()
    with clear_errors():
        result = tune_command(out, surrogate, cost, passes, seed, quick)
    print_tuning(cost, result)
    console.print(f"wrote {out / 'controller.json'}")


@app.command()
def run(
    out: Out = None,
    tyres: Annotated[str, typer.Option(help="MuJoCo tyre mode: magic_formula or contact.")] = "magic_formula",
    quick: Quick = False,
):
    """The whole pipeline on embedded defaults: tune (U1 and U2) and validate in MuJoCo."""
    from dhp.stages import tuning_figures

    out = out or default_run_dir()
    start = time.perf_counter()
    with clear_errors():
        io.write_json(out / "config.json", {"tyres": tyres, "quick": quick, "versions": versions(),
                                             "argv": sys.argv})
        results = {}
        for cost in ("U2", "U1"):
            sub = out if cost == "U2" else out / "U1"
            results[cost] = tune_command(sub, None, cost, 12.0, 0, quick)
            print_tuning(cost, results[cost])
        tuning_figures(results, out)
        from dhp.validate import validate_stage
        from tasks.driving import CONTROL_TIMESTEP

        names = [c.name for c in tasks.TRAINING_CURVES]
        curves = {c: (r[1].y_e, r[1].kpsi_history, names, CONTROL_TIMESTEP) for c, r in results.items()}
        validate_stage(results["U2"][0], out, tyres=tyres, quick=quick, console=console, training_curves=curves)
    console.print(f"run finished in {time.perf_counter() - start:.0f} s; wrote {out}")


@app.command()
def version():
    """Print the versions of the simulation stack."""
    for k, v in versions().items():
        console.print(f"{k} {v}")


def main():
    app()


__all__ = ["app", "main", "tasks"]
