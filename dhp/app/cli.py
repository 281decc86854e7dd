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

from dhp import io
from dhp.app import tables

# dhp.surrogate.identify.DEFAULT_STEERING and DEFAULT_DRIVE_STEER, written out: the CLI starts without
# importing the models (tests/test_cli.py holds them equal)
DEFAULT_STEERING = "compliant"
DEFAULT_DRIVE_STEER = False

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)
console = Console(width=None if sys.stdout.isatty() else 140)

Out = Annotated[Path, typer.Option("--out", help="Run directory (created if missing).")]
Quick = Annotated[bool, typer.Option(help="Smoke run: a short version of the stage.")]
ResultsOut = Annotated[Path | None, typer.Option(
    "--out", help="folder for what the stage writes, created if missing [default: the --run directory]: "
                  "several settings on one run side by side")]
Tyres = Annotated[str, typer.Option(help="MuJoCo tyre mode: magic_formula or contact.")]
Steering = Annotated[str, typer.Option(
    help="the surrogate's steering: compliant (the identified servo, dead time, slew and lag, and the body's "
         "deflection of the wheels in the model), servo (the servo alone) or command (the paper's model: the "
         "command is the wheel angle)")]
Drive = Annotated[str, typer.Option(
    help="the surrogate's drive: command (the tyres see the commanded slip: the paper's model), give (the "
         "front wheels' speed servo gives way, more at low speed: its give speed fitted too), lagged (the give, "
         "and each slip command reaching the tyres a measured time into its period; needs a steering servo) or "
         "delayed (the delay without the give)")]
DriveSteer = Annotated[bool, typer.Option(
    help="the drive's steer of the front wheels in a turn in the surrogate (the slip times the yaw rate, "
         "measured from MuJoCo's wheels' answer to a slip step in a steady turn: every identification target "
         "met); --no-drive-steer, the default, is the paper's single-track model")]
VehicleOption = Annotated[str, typer.Option(
    "--vehicle", help="the MuJoCo car: paper (650 kg), sedan (1500 kg), suv (2100 kg) or a .json file of its fields")]
Video = Annotated[bool, typer.Option(help="frames of MuJoCo's chase camera in run.rrd (--no-video is faster)")]
Internals = Annotated[bool, typer.Option(help="also record the rules' firing strengths and the critic's outputs")]
Curriculum = Annotated[str | None, typer.Option(
    help="training roads: mixed (the ten curves and generated roads; the default), paper (the ten curves) or "
         "envelope (generated roads)")]
Workers = Annotated[int, typer.Option(min=1, max=64, help="MuJoCo drives (and run's candidate tunings) at once, "
                                                               "one process each (the same results)")]
RoadTags = Annotated[list[str] | None, typer.Option(
    "--roads", help="registered roads of this tag (repeatable: training, held_out, evaluation) "
                    "[default: training, held_out]")]
Settings = Annotated[list[str] | None, typer.Option(
    "--set", help="KEY=VALUE on TuneConfig's fields, DHPConfig's as dhp.KEY (repeatable; e.g. dhp.gamma=0.99)")]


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
    from dhp.learn.train import TrainingDiverged

    try:
        yield
    except (OSError, ValueError, TrainingDiverged) as e:  # OSError: missing, unreadable, unwritable paths
        console.print(f"[bold red]error:[/] {e}", soft_wrap=True)
        raise typer.Exit(code=2) from None
    except KeyboardInterrupt:
        console.print("[bold yellow]interrupted:[/] the unfinished stage wrote nothing (files are written "
                      "whole or not at all); run the command again to redo it", soft_wrap=True)
        raise typer.Exit(code=130) from None


def identify_command(out: Path, seed: int, quick: bool, tyres: str, vehicle, steering: str = DEFAULT_STEERING,
                     workers: int = 1, drive: str = "command", drive_steer: bool = DEFAULT_DRIVE_STEER) -> Path:
    """``vehicle``: a ``tasks.vehicles.Vehicle``; ``workers``: processes driving the manoeuvres."""
    from dhp.app import figures
    from dhp.surrogate.identify import identify

    with progress_bar(f"identify (the {vehicle.name} car: MuJoCo manoeuvres, then the fit)") as update:
        result, doc = identify(seed=seed, quick=quick, tyres=tyres, progress=update, vehicle=vehicle,
                               steering=steering, workers=workers, drive=drive, drive_steer=drive_steer)
    path = io.write_json(out / "surrogate.json", doc)
    figures.steering_servo(doc["report"]["steering"]["example"], out / "figures" / "steering_servo.png")
    figures.drive_response(doc["report"]["drive"]["step_response"], doc["report"]["drive"]["model"],
                           out / "figures" / "drive_response.png")
    table = tables.table("Identified surrogate (95 % intervals)",
                         ("parameter", "value", "ci95", "nominal", "identified"))
    for name, e in result.estimates.items():
        table.add_row(name, f"{e['value']:.4g}", f"[{e['ci95'][0]:.4g}, {e['ci95'][1]:.4g}]", f"{e['nominal']:.4g}",
                      "yes" if e["identified"] else "[yellow]no[/]")
    console.print(table)
    rep = doc["report"]
    scores = tables.table("Held-out open-loop NRMSE (fit vs the paper's nominal model)",
                          ("signal", "fit", "paper nominal", "target"))
    targets = rep["targets"]
    for sig in ("rho", "v", "beta", "lat_acc"):
        target = f"<= {targets[sig]:.0%}" if sig in targets else ""
        scores.add_row(sig, f"{rep['held_out_nrmse'][sig]:.1%}", f"{rep['held_out_nrmse_paper_nominal'][sig]:.1%}",
                       target)
    console.print(scores)
    jac = tables.table("One-step Jacobians: surrogate vs MuJoCo (relative Frobenius error)",
                       ("operating point", "dR'/dR", "dR'/du"))
    for row in rep["jacobian_comparison"]:
        reached = round(row.get("lat_acc_reached", row["lat_acc"]), 1) + 0.0  # v rho (older files: asked); no -0.0
        jac.add_row(row["point"] + f", {reached:.1f} m/s^2", f"{row['rel_error_dR_dR']:.1%}",
                    f"{row['rel_error_dR_du']:.1%}")
    console.print(jac)
    steer = rep["steering"]
    lo, hi = steer["ci95"]
    where = "in the surrogate" if steer["in_surrogate"] else "not in the surrogate (--steering command)"
    comp = steer["compliance"]
    others = ", ".join(f"{m}: {o['yaw_inertia']:.0f}" for m, o in steer["other_models"].items())
    order = "first order" if steer.get("order", 1) == 1 else (
        f"second order, {steer['natural_frequency_rad_s']:.0f} rad/s [{steer['ci95_natural_frequency'][0]:.0f}, "
        f"{steer['ci95_natural_frequency'][1]:.0f}], damping {steer['damping_ratio']:.2f}")
    console.print(f"steering servo ({where}): {order}, lag {1e3 * steer['time_constant_s']:.1f} ms "
                  f"[{1e3 * lo:.1f}, {1e3 * hi:.1f}], dead time {1e3 * steer['dead_time_s']:.0f} ms, NRMSE "
                  f"{steer['nrmse']:.1%}; compliance (in the surrogate with --steering compliant) explains "
                  f"{comp['explained']:.0%} of the rest (NRMSE {comp['nrmse']:.1%}); yaw inertia "
                  f"{steer['yaw_inertia']:.0f} kg m^2 with the {steer['model']} model ({others}; the car's: "
                  f"{steer['car_yaw_inertia']:.0f})")
    drive = rep["drive"]
    delay = f", delay {1e3 * drive['delay_s']:.1f} ms" if "delay_s" in drive else ""
    first = ", ".join(f"{r['speed']:.0f} m/s {r['surrogate'][0]:.2f} against {r['mujoco'][0]:.2f} (then "
                      f"{r['surrogate'][1]:.2f} against {r['mujoco'][1]:.2f})" for r in drive["step_response"])
    console.print(f"drive ({drive['model']}{delay}): the speed's gain from the slip in the first period {first}")
    if "steer" in drive:
        points = ", ".join(f"{p['lat_acc']:+.0f} m/s^2 {p['angle_per_slip']:+.4f} rad"
                           for p in drive["steer"]["by_point"])
        console.print(f"drive's steer: {drive['steer']['drive_steer_s']:.3f} s (the wheels' turn per unit slip over "
                      f"the yaw rate; MuJoCo's wheels at {drive['steer']['by_point'][0]['speed']:.0f} m/s, "
                      f"{points} per unit slip)")
    console.print(f"identification time {result.wall_time:.1f} s for the fit, "
                  f"{doc['provenance']['simulated_seconds']:.0f} s of MuJoCo driving")
    return path


@app.command()
def identify(
    out: Out = None,
    seed: int = 0,
    tyres: Tyres = "magic_formula",
    quick: Quick = False,
    vehicle: VehicleOption = "paper",
    steering: Steering = DEFAULT_STEERING,
    workers: Workers = 2,
    drive: Drive = "command",
    drive_steer: DriveSteer = DEFAULT_DRIVE_STEER,
):
    """Identify the surrogate from MuJoCo manoeuvres; writes surrogate.json."""
    from dhp.surrogate.identify import check_drive_model
    from tasks import vehicles

    out = out or default_run_dir()
    with clear_errors():
        check_tyres(tyres)
        check_drive_model(drive, steering)
        car = vehicles.vehicle(vehicle)
        io.writable_dir(out)
        path = identify_command(out, seed, quick, tyres, car, steering, workers, drive, drive_steer)
    console.print(f"wrote {path}")


def tune_config(base=None, settings: list[str] | None = None, quick: bool = False, **options):
    """The tuning's configuration, checked before any work: ``base`` (default: the dataclass's
    defaults), then the options given (``None`` leaves a field as it is), then ``--set``
    settings (``dhp.app.config``); ``--quick`` trains 2 passes, once (no retry with another seed)."""
    import dataclasses

    from dhp.app import config as config_lib
    from dhp.learn.tune import TuneConfig

    config = base or TuneConfig()
    if options.get("roads") and options.get("curriculum") is None:
        options["curriculum"] = "paper"  # road files are a fixed curriculum
    config = dataclasses.replace(config, **{k: v for k, v in options.items() if v is not None})
    config = config_lib.apply(config, settings)
    return dataclasses.replace(config, passes=2.0, attempts=1, candidates=1) if quick else config


def tune_command(out: Path, surrogate: Path | None, config, label: str | None = None, workers: int = 1,
                 queued=None):
    from dhp.app.stages import load_surrogate, tune_stage

    params, provenance = load_surrogate(surrogate, label)
    with progress_bar(f"tune ({config.cost}, DHP on the surrogate)") as update:
        result = tune_stage(params, provenance, out, config, progress=update, workers=workers, queued=queued)
    return result


def tuning_pool(configs: dict, workers: int):
    """One :class:`~dhp.app.stages.TuningPool` for every cost's candidates when there are several
    to train on several workers, else a context that gives ``None`` (each stage as it would alone)."""
    import contextlib

    from dhp.app.stages import TuningPool

    if workers <= 1 or all(c.n_candidates <= 1 for c in configs.values()):
        return contextlib.nullcontext()
    return TuningPool(workers)


def road_specs(files: list[Path] | None, speed: float | None) -> list | None:
    """The roads of ``--road`` files (each fit reported), or ``None`` when there are none."""
    if not files:
        return None
    from tasks.road_files import load_road

    specs = []
    for f in files:
        loaded = load_road(f, speed)
        fit = "" if loaded.fit_max_error is None else (
            f", fitted to its waypoints within {loaded.fit_max_error:.3f} m (rms {loaded.fit_rms_error:.3f} m)")
        console.print(f"road {loaded.spec.name}: {loaded.spec.track.length:.0f} m, "
                      f"{len(loaded.spec.track.lengths)} segments, {loaded.spec.speed:g} m/s{fit}")
        specs.append(loaded.spec)
    return specs


def check_road_tags(tags: list[str] | None) -> None:
    """An unknown ``--roads`` tag stops the command here, before any work."""
    import tasks

    for tag in tags or ():
        tasks.roads(tag)


def check_tyres(tyres: str) -> str:
    from tasks.car import TYRE_MODES

    if tyres not in TYRE_MODES:
        raise ValueError(f"--tyres must be one of {', '.join(TYRE_MODES)}, got {tyres!r}")
    return tyres


def print_tuning(cost: str, result) -> None:
    ctrl, _, evaluation = result
    t = ctrl.metadata["training"]
    table = tables.table(f"Tuned on the surrogate ({cost})",
                         ("curve", "max |y_e| m", "sust. a_y m/s^2", "min v m/s", "status"))
    for name, (m, _) in evaluation.items():
        table.add_row(name, f"{m['max_abs_ye']:.3f}", f"{m['max_sustained_lat_acc']:.2f}", f"{m['min_speed']:.1f}",
                      m["status"])
    console.print(table)
    conv = t["sim_seconds_to_converge"]
    console.print(f"converged after {conv:.0f} s of simulated driving" if conv is not None
                  else "did not converge (some curve still left 0.5 m or crashed late in training)")
    console.print(f"tuning wall time {t['wall_time_s']:.1f} s")
    tried = t.get("attempts", [])
    if len(tried) > 1:
        def line(a):
            if "diverged" in a:
                return f"seed {a['seed']}: diverged"
            text = f"seed {a['seed']}: {'crashed' if a['crashed'] else 'worst'} {a['worst_max_abs_ye']:.2f} m"
            if "selection" in a:
                sel = a["selection"]
                text += f", J {sel['cost']:.1f} on {sel['roads']} selection roads"
                text += f" ({sel['roads_missing_goal']} off the goal)"
            return text
        kept = (f"kept the mean of seeds {', '.join(map(str, t['mean_of_seeds']))}" if "mean_of_seeds" in t
                else f"kept seed {ctrl.metadata['seed']}")
        console.print("; ".join(map(line, tried)) + f" on the surrogate; {kept}")
    if tried and not any(a.get("drives_every_road") for a in tried):
        console.print(f"[bold red]warning:[/] none of the {len(tried)} tunings drives every training road on the "
                      f"surrogate (seeds {', '.join(str(a['seed']) for a in tried)}); the least bad is kept, and it "
                      "crashes or leaves 0.5 m: try other seeds (--set seed=N) or more (--set attempts=N)")
        config = ctrl.metadata.get("config", {})
        if config.get("curriculum") == "paper" and not config.get("steering_signs", False):
            console.print("on the ten curves alone, --set steering_signs=true --set prestructure=steady keeps every "
                          "heading gain at its stabilising sign (docs/TUNING.md, \"The steering gains' sign\")")


@app.command()
def tune(
    out: Out = None,
    surrogate: Annotated[Path | None, typer.Option(help="surrogate.json from identify (default: nominal)")] = None,
    cost: Annotated[str | None, typer.Option(help="U1 or U2 [default: TuneConfig's]")] = None,
    passes: Annotated[float | None, typer.Option(
        help="training length per car, in nominal curve durations [default: TuneConfig's]")] = None,
    seed: Annotated[int | None, typer.Option(help="[default: TuneConfig's]")] = None,
    quick: Quick = False,
    curriculum: Curriculum = None,
    setting: Settings = None,
    road: Annotated[list[str] | None, typer.Option(
        "--road", help="train on road files instead of the ten curves (repeatable): FILE, or FILE@SPEED (m/s) "
                       "for a file that gives no speed (TuneConfig.roads)")] = None,
    workers: Annotated[int, typer.Option(min=1, max=64, help="candidate tunings at once, one process each (the "
                                                             "same seeds tried and the same one kept)")] = 2,
):
    """DHP-tune the TSK controller on the surrogate; writes controller.json and figures."""
    from dhp.learn.tune import training_roads

    out = out or default_run_dir()
    with clear_errors():
        config = tune_config(settings=setting, quick=quick, cost=cost, passes=passes, seed=seed, curriculum=curriculum,
                             roads=tuple(road) if road else None)
        training_roads(config)  # a bad road file stops the stage here
        io.writable_dir(out)
        result = tune_command(out, surrogate, config, workers=workers)
    print_tuning(config.cost, result)
    console.print(f"wrote {out / 'controller.json'}")


@app.command()
def run(
    out: Out = None,
    tyres: Annotated[str | None, typer.Option(help="MuJoCo tyre mode: magic_formula or contact "
                                                   "[default: magic_formula, or the replayed run's]")] = None,
    quick: Quick = False,
    overwrite: Annotated[bool, typer.Option(help="replace the contents of a non-empty --out")] = False,
    video: Video = True,
    internals: Internals = False,
    curriculum: Curriculum = None,
    setting: Settings = None,
    workers: Workers = 2,
    config: Annotated[Path | None, typer.Option(
        help="replay a run: its config.json (tyres, vehicle, quick and both tunings' configurations)")] = None,
    vehicle: Annotated[str | None, typer.Option(
        help="the MuJoCo car: paper (650 kg), sedan (1500 kg), suv (2100 kg) or a .json file of its fields "
             "[default: paper, or the replayed run's]")] = None,
    steering: Annotated[str | None, typer.Option(
        help="the surrogate's steering: compliant (the servo and the body's deflection of the wheels identified "
             "into the model), servo (the servo alone) or command (the paper's model) "
             f"[default: {DEFAULT_STEERING}, or the replayed run's]")] = None,
    drive: Annotated[str | None, typer.Option(
        help="the surrogate's drive: command (the paper's), give, lagged or delayed (dhpcar identify --help) "
             "[default: command, or the replayed run's]")] = None,
    drive_steer: Annotated[bool | None, typer.Option(
        help="the drive's steer of the wheels in a turn in the surrogate (dhpcar identify --help) [default: off, or "
             "the replayed run's]")] = None,
):
    """The whole pipeline on embedded defaults: identify, tune (U2, and U1 for comparison),
    validate in MuJoCo, record for Rerun.

    The run is assembled in a temporary folder beside --out and put in place when it is
    complete: an interrupted or failed run leaves --out as it was. config.json holds the full
    configuration; --config replays it (options and --set given beside it apply on top)."""
    from dhp.app import config as config_lib
    from dhp.app.stages import load_surrogate, tuning_figures, validate_stage
    from dhp.learn.tune import training_roads
    from dhp.surrogate.identify import check_drive_model
    from tasks import vehicles
    from tasks.interface import CONTROL_TIMESTEP

    final = out or default_run_dir()
    start = time.perf_counter()
    with clear_errors():
        replayed = io.read_json(config) if config is not None else {}
        try:
            bases = {cost: config_lib.from_dict(d) for cost, d in replayed.get("tune", {}).items()}
        except ValueError as e:
            raise ValueError(f"{config}: {e}") from None
        tyres = tyres or replayed.get("tyres", "magic_formula")
        steering = steering or replayed.get("steering", DEFAULT_STEERING)
        drive = drive or replayed.get("drive", "command")
        if drive_steer is None:  # the replayed run's (a config.json from before the option: off, as it ran)
            drive_steer = bool(replayed.get("drive_steer", DEFAULT_DRIVE_STEER))
        quick = quick or bool(replayed.get("quick", False))
        check_tyres(tyres)
        check_drive_model(drive, steering)
        car = vehicles.vehicle(vehicle) if vehicle is not None else (
            vehicles.Vehicle.from_dict(replayed["vehicle"], f"{config}: vehicle") if "vehicle" in replayed
            else vehicles.PAPER)
        configs = {cost: tune_config(bases.get(cost), setting, quick, cost=cost, curriculum=curriculum)
                   for cost in ("U2", "U1")}
        with io.staged_directory(final, overwrite=overwrite) as work:
            io.write_json(work / "config.json", {
                "tyres": tyres, "steering": steering, "drive": drive, "drive_steer": drive_steer, "quick": quick,
                "video": video,
                "vehicle": car.to_dict(),
                "tune": {cost: c.to_dict() for cost, c in configs.items()},
                "versions": versions(), "argv": sys.argv})
            surrogate = identify_command(work, 0, quick, tyres, car, steering, workers, drive, drive_steer)
            results = {}
            with tuning_pool(configs, workers) as pool:  # U1's tunings start while U2's last ones run
                params = load_surrogate(surrogate)[0] if pool is not None else None
                queued = {cost: pool.queue(params, cfg) for cost, cfg in configs.items()} if pool is not None else {}
                for cost, cfg in configs.items():
                    sub = work if cost == "U2" else work / "U1"
                    results[cost] = tune_command(sub, surrogate, cfg, label=str(final / "surrogate.json"),
                                                 workers=workers, queued=queued.get(cost))
                    print_tuning(cost, results[cost])
            tuning_figures(results, work)
            names = [c.name for c in training_roads(configs["U2"])]
            curves = {c: (r[1].y_e, r[1].kpsi_history, names, CONTROL_TIMESTEP) for c, r in results.items()}
            with progress_bar("validate (MuJoCo + surrogate)") as update:
                validated = validate_stage(results["U2"][0], work, tyres=tyres, quick=quick, training_curves=curves,
                                           progress=update, name=final.name, video=video, internals=internals,
                                           workers=workers)
            tables.print_validation(console, validated)
    console.print(f"run finished in {time.perf_counter() - start:.0f} s; wrote {final}")


@app.command()
def validate(
    controller: Annotated[Path | None, typer.Option(help="controller.json from tune")] = None,
    policy: Annotated[str | None, typer.Option(
        help="any controller instead: lqr, untuned, or package.module:factory (returns act(observation))")] = None,
    surrogate: Annotated[Path | None, typer.Option(
        help="with --policy: surrogate.json for the surrogate and the baselines [default: nominal]")] = None,
    out: Out = None,
    tyres: Tyres = "magic_formula",
    quick: Quick = False,
    video: Video = True,
    internals: Internals = False,
    roads: RoadTags = None,
    road: Annotated[list[Path] | None, typer.Option(
        "--road", help="a road file instead (repeatable): .json segments or .csv waypoints")] = None,
    speed: Annotated[float | None, typer.Option(help="nominal speed (m/s) for road files that give none")] = None,
    vehicle: Annotated[str | None, typer.Option(
        help="the MuJoCo car: paper, sedan, suv or a .json file [default: the one the controller's surrogate "
             "was identified on; with --policy, --surrogate's, else paper]")] = None,
    workers: Workers = 2,
):
    """Drive a controller in MuJoCo and on its surrogate; writes metrics.json and run.rrd."""
    from dhp.app.stages import load_surrogate, validate_stage
    from dhp.evaluate import policies
    from dhp.evaluate.validate import DEFAULT_TAGS
    from dhp.learn.fuzzy import TSKController
    from tasks import vehicles

    with clear_errors():
        if (controller is None) == (policy is None):
            raise ValueError("give exactly one of --controller FILE and --policy NAME")
        out = out or (controller.parent if controller is not None else default_run_dir())
        check_tyres(tyres)
        io.writable_dir(out)
        check_road_tags(roads)
        specs = road_specs(road, speed)
        car = vehicles.vehicle(vehicle) if vehicle is not None else None
        if controller is not None:
            ctrl = TSKController.load(controller)
        else:
            params, provenance = load_surrogate(surrogate)
            ctrl = policies.resolve(policy, params)
            if car is None and "vehicle" in provenance:
                car = vehicles.Vehicle.from_dict(provenance["vehicle"])
        with progress_bar("validate (MuJoCo + surrogate)") as update:
            results = validate_stage(ctrl, out, tyres=tyres, quick=quick, progress=update, video=video,
                                     internals=internals and controller is not None,
                                     tags=tuple(roads or DEFAULT_TAGS), specs=specs, vehicle=car, workers=workers)
        tables.print_validation(console, results)
    console.print(f"wrote {out / 'metrics.json'} and {out / 'run.rrd'}")


@app.command()
def compare(
    run_dir: Annotated[Path, typer.Option("--run", help="a run directory (controller.json, surrogate.json)")],
    quick: Quick = False,
    optimal: Annotated[bool, typer.Option(help="compute the optimal reference J* (slow)")] = True,
    road: Annotated[list[str] | None, typer.Option(
        help="compare on this road only: a registered name or a .json/.csv road file "
             "(repeatable; default: all)")] = None,
    roads: RoadTags = None,
    knot_time: Annotated[float | None, typer.Option(min=0.02, max=10.0,
                                                    help="J*: seconds between correction knots [default: 1]")] = None,
    max_iter: Annotated[int | None, typer.Option(min=1, help="J*: L-BFGS-B iterations per warm start "
                                                            "[default: 10, 3 with --quick]")] = None,
    out: Annotated[Path | None, typer.Option(help="where to write [default: RUN/comparison.json]; "
                                                  "the recording goes beside it (.rrd)")] = None,
    vehicle: Annotated[str | None, typer.Option(
        help="drive another MuJoCo car: paper, sedan, suv or a .json file [default: the controller's own]")] = None,
    workers: Workers = 2,
):
    """DHP beside the untuned start, a scheduled LQR and J*; writes comparison.json and comparison.rrd.

    A finer J* on one road (what the cost's optimum holds there), e.g.
    `dhpcar compare --run RUN --road s_curve_10 --knot-time 0.25 --max-iter 200 --out RUN/optimum_10.json`.
    """
    from dhp.app.stages import compare_stage, comparison_figure_path, default_comparison
    from dhp.evaluate.validate import DEFAULT_TAGS
    from tasks import vehicles

    out = default_comparison(run_dir) if out is None else out
    with clear_errors():
        check_road_tags(roads)
        car = vehicles.vehicle(vehicle) if vehicle is not None else None
    with clear_errors(), progress_bar("compare controllers (MuJoCo + surrogate, J*)") as update:
        doc = compare_stage(run_dir, quick=quick, optimal=optimal, progress=update, road_names=road,
                            tags=tuple(roads or DEFAULT_TAGS),
                            knot_time=knot_time, max_iter=max_iter, out=out, vehicle=car, workers=workers)
    tables.print_comparison(console, doc)
    figure = comparison_figure_path(out)
    console.print(f"wrote {out}, {out.with_suffix('.rrd')}" + (f" and {figure}" if optimal else ""))


@app.command()
def sweep(
    run_dir: Annotated[Path, typer.Option("--run", help="a run directory (controller.json)")],
    cases: Annotated[int, typer.Option(help="number of random cases (case 0 is nominal)")] = 24,
    seed: int = 0,
    workers: Annotated[int, typer.Option(help="process-pool workers (without Ray)")] = 2,
    ray_address: Annotated[str | None, typer.Option(help="Ray cluster address (needs the [ray] extra)")] = None,
    roads: RoadTags = None,
    road: Annotated[list[Path] | None, typer.Option(
        "--road", help="road files instead (repeatable): .json segments or .csv waypoints")] = None,
    speed: Annotated[float | None, typer.Option(help="nominal speed (m/s) for road files that give none")] = None,
    vehicle: Annotated[str | None, typer.Option(
        help="perturb another MuJoCo car: paper, sedan, suv or a .json file [default: the controller's own]")] = None,
    adapt: Annotated[bool, typer.Option(help="drive every case again with online DHP (dhpcar adapt), side by side")]
    = False,
    adapt_set: Annotated[list[str] | None, typer.Option(
        "--adapt-set", help="KEY=VALUE (repeatable) for --adapt's online learning, as `dhpcar adapt --set` "
                            "(e.g. derivatives=rls)")] = None,
    reidentify: Annotated[int, typer.Option(
        min=0, max=1000, help="the first N cases also re-identified: their car identified (quick manoeuvres), a "
                              "controller tuned on it and driven, side by side")] = 0,
    references: Annotated[bool, typer.Option(
        help="drive every case also with the scheduled LQR and with the LQR told the case's car (designed "
             "through its steering delay, lateral limit scaled by its friction), side by side")] = False,
    noise_draws: Annotated[int, typer.Option(
        min=0, max=100, help="with --adapt: the cases adapting ended more than 0.03 m worse driven again both ways "
                             "over N sensor-noise draws, 'worse than frozen' judged on the mean (0: off)")] = 0,
    fixed: Annotated[list[str] | None, typer.Option(
        "--fixed", help="KEY=VALUE (repeatable): one case per road, all with this perturbation, instead of random "
                        "cases; keys mass_scale, cg_shift, friction, steer_delay, drive_delay, sensor_noise, gust "
                        "(e.g. --fixed mass_scale=1.2 --fixed friction=0.8)")] = None,
    observer: Annotated[float | None, typer.Option(
        help="every drive sees its state through a state observer of this gain in (0, 1]: the surrogate's "
             "prediction plus the gain times the sensors' miss of it (1: the sensors as they read) [default: "
             "none]")] = None,
    out: ResultsOut = None,
):
    """Robustness sweep over perturbed MuJoCo cars and roads; writes sweep.json and sweep.rrd."""
    from dhp.app import config as config_lib
    from dhp.app.stages import sweep_stage
    from dhp.evaluate.adapt import AdaptConfig
    from dhp.evaluate.observer import check_gain, described
    from dhp.evaluate.validate import DEFAULT_TAGS
    from dhp.learn.fuzzy import TSKController
    from tasks import vehicles

    with clear_errors():
        check_road_tags(roads)
        specs = road_specs(road, speed)
        car = vehicles.vehicle(vehicle) if vehicle is not None else None
        perturbation = fixed_perturbation(fixed)
        if adapt_set and not adapt:
            raise ValueError("--adapt-set configures --adapt's online learning: give --adapt too")
        if noise_draws and not adapt:
            raise ValueError(f"--noise-draws {noise_draws} judges adapting against frozen: give --adapt too")
        if noise_draws == 1:
            raise ValueError("--noise-draws must be 0 (off) or at least 2 draws, got 1")
        if observer is not None:
            check_gain(observer)
        adapting = config_lib.apply(AdaptConfig(), adapt_set) if adapt else False
        ctrl = TSKController.load(run_dir / "controller.json")
        out = results_folder(out, run_dir)
        with progress_bar("sweep (one case per road)" if perturbation else f"sweep ({cases} cases)") as update:
            results, summary = sweep_stage(ctrl, out, cases, seed, workers=workers, ray_address=ray_address,
                                           progress=update, tags=tuple(roads or DEFAULT_TAGS), specs=specs,
                                           vehicle=car, adapt=adapting, fixed=perturbation, reidentify=reidentify,
                                           references=references, noise_draws=noise_draws, observer=observer)
    tables.print_sweep(console, results, summary)
    through = "" if observer is None else f" ({described(observer)})"
    console.print(f"pass rate {summary['pass_rate']:.0%}{through}; worst max |y_e| {summary['worst_max_abs_ye']:.2f} "
                  f"m, worst sustained a_y {summary['worst_sustained_lat_acc']:.1f} m/s^2; wrote {out / 'sweep.json'}")


def results_folder(out: Path | None, run_dir: Path) -> Path:
    """Where a stage that reads a run writes its results (``--out``, default the run itself), checked
    (``io.writable_dir``) and created."""
    out = io.writable_dir(run_dir if out is None else out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def fixed_perturbation(pairs: list[str] | None) -> dict[str, float]:
    """``--fixed KEY=VALUE`` options as a dict of floats (checked by ``dhp.evaluate.sweep.fixed_cases``)."""
    out = {}
    for pair in pairs or ():
        key, _, value = pair.partition("=")  # without "=", value is "": not a number either
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--fixed takes KEY=VALUE with a number, got {pair!r}") from None
    return out


@app.command()
def adapt(
    run_dir: Annotated[Path, typer.Option("--run", help="a run directory (controller.json with its critic)")],
    roads: RoadTags = None,
    road: Annotated[list[Path] | None, typer.Option(
        "--road", help="road files instead (repeatable): .json segments or .csv waypoints")] = None,
    speed: Annotated[float | None, typer.Option(help="nominal speed (m/s) for road files that give none")] = None,
    tyres: Tyres = "magic_formula",
    vehicle: Annotated[str | None, typer.Option(
        help="the MuJoCo car: paper, sedan, suv or a .json file [default: the controller's own]")] = None,
    quick: Quick = False,
    setting: Annotated[list[str] | None, typer.Option(
        "--set", help="KEY=VALUE on AdaptConfig's fields, its DHPConfig's as dhp.KEY (e.g. dhp.actor_lr=1e-3)")] = None,
    drives: Annotated[int, typer.Option(min=1, max=100, help="adapting drives per road, learning carried from "
                                                             "one to the next")] = 1,
    out: ResultsOut = None,
):
    """Online DHP in MuJoCo: each road driven frozen, then learning while it drives; writes adapt.json and adapt.rrd."""
    from dhp.app import config as config_lib
    from dhp.app.stages import adapt_stage
    from dhp.evaluate.adapt import AdaptConfig
    from dhp.evaluate.validate import DEFAULT_TAGS
    from dhp.evaluate.validate import roads as validation_roads
    from dhp.learn.fuzzy import TSKController
    from tasks import vehicles

    with clear_errors():
        check_tyres(tyres)
        check_road_tags(roads)
        settings = config_lib.apply(AdaptConfig(), setting)
        specs = road_specs(road, speed) or validation_roads(quick, tuple(roads or DEFAULT_TAGS))
        car = vehicles.vehicle(vehicle) if vehicle is not None else None
        ctrl = TSKController.load(run_dir / "controller.json")
        if ctrl.critic() is None:
            raise ValueError(f"{run_dir / 'controller.json'} has no critic to adapt with (tune writes one)")
        out = results_folder(out, run_dir)
        with progress_bar(f"adapt ({len(specs)} roads, frozen and learning, MuJoCo)") as update:
            doc = adapt_stage(ctrl, out, specs, tyres=tyres, vehicle=car, config=settings, progress=update,
                              drives=drives)
    tables.print_adapt(console, doc)
    console.print(f"wrote {out / 'adapt.json'} and {out / 'adapt.rrd'}")


@app.command()
def bank(
    run_dir: Annotated[Path, typer.Option("--run", help="a run directory (controller.json, surrogate.json)")],
    out: Annotated[Path | None, typer.Option("--out", help="the bank's folder [default: RUN/bank]")] = None,
    overwrite: Annotated[bool, typer.Option(help="replace the contents of a non-empty --out")] = False,
    quick: Quick = False,
    setting: Settings = None,
    workers: Annotated[int, typer.Option(min=1, max=64, help="candidate tunings at once, one process each")] = 2,
):
    """Controllers tuned through each steering dead time of 0-5 control periods on a run's surrogate
    (the run's own U2 settings, from the LQR pre-structuring): the bank that adapt and sweep --adapt
    switch to when they measure the car's dead time (--set bank=DIR, --adapt-set bank=DIR).

    The bank is assembled in a temporary folder beside --out and put in place whole."""
    import dataclasses

    from dhp.app import config as config_lib
    from dhp.app.stages import load_surrogate
    from dhp.evaluate.adapt import bank_file
    from dhp.learn.fuzzy import TSKController
    from dhp.surrogate.servo import MAX_DEAD_TIME

    final = out or run_dir / "bank"
    start = time.perf_counter()
    with clear_errors():
        ctrl = TSKController.load(run_dir / "controller.json")
        try:
            base = config_lib.from_dict(ctrl.metadata["config"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{run_dir / 'controller.json'}: metadata.config: {e} (a controller tune wrote)") from None
        configs = [tune_config(dataclasses.replace(base, prestructure="lqr", design_dead_time=d), setting, quick)
                   for d in range(MAX_DEAD_TIME + 1)]
        surrogate = run_dir / "surrogate.json"
        if load_surrogate(surrogate)[0].servo is None:  # refused before any tuning
            raise ValueError(f"{surrogate}: the surrogate has no steering servo to hold a dead time (identified with "
                             f"--steering command); a bank needs --steering compliant or servo")
        with io.staged_directory(final, overwrite=overwrite) as work:
            for d, config in enumerate(configs):
                console.print(f"dead time {d} periods ({d * 20} ms):")
                result = tune_command(bank_file(str(work), d).parent, surrogate, config, label=str(surrogate),
                                      workers=workers)
                print_tuning("U2", result)
    console.print(f"bank finished in {time.perf_counter() - start:.0f} s; wrote {final} (use it with "
                  f"dhpcar adapt --run {run_dir} --set bank={final}, or sweep --adapt --adapt-set bank={final}; "
                  f"which controller each measured dead time takes, AdaptConfig.bank_choice, and with whose "
                  f"steering biases, bank_biases, were chosen on the main job's bank: compare yours with "
                  f"--adapt-set bank_choice=0,1,2,3,4,5 --adapt-set bank_biases=bank --out DIR, or score every "
                  f"choice with python -m examples.bank_choices)")


@app.command()
def view(recording: Annotated[Path, typer.Argument(help="a run.rrd")]):
    """Open a recording in the Rerun viewer."""
    import shutil
    import subprocess

    if not recording.is_file():
        console.print(f"[bold red]error:[/] {recording}: no such file")
        raise typer.Exit(code=2)
    viewer = shutil.which("rerun")
    if viewer is None:
        console.print("[bold red]error:[/] the 'rerun' viewer is not on PATH (it comes with rerun-sdk)")
        raise typer.Exit(code=2)
    raise typer.Exit(code=subprocess.call([viewer, str(recording)]))


@app.command("plant-check")
def plant_check(
    out: Annotated[Path, typer.Option("--out", help="Folder for cornering_sweep.png")] = Path("."),
    tyres: Tyres = "magic_formula",
    vehicle: VehicleOption = "paper",
):
    """Steady cornering sweep of the MuJoCo car (20, 30, 40 m/s): plot and understeer gradient."""
    import numpy as np

    from dhp.app import figures
    from tasks import plant_check as pc
    from tasks import vehicles

    with clear_errors(), console.status("cornering sweep in MuJoCo"):
        car = vehicles.vehicle(vehicle)
        front, rear = car.tyres()
        points = pc.cornering_sweep(tyres=tyres, lat_targets=np.linspace(0.5, 9.0, 8), vehicle=car)
        path = out / "cornering_sweep.png"
        figures.cornering_sweep(points, front, rear, path)
    measured = pc.understeer_gradient(points, car.wheelbase)
    predicted = pc.predicted_understeer_gradient(front, rear, car.mass, car.l_f, car.l_b)
    console.print(f"understeer gradient: measured {measured * 1e3:.3f}e-3, single-track prediction "
                  f"{predicted * 1e3:.3f}e-3 rad s^2/m ({measured / predicted - 1:+.1%})")
    console.print(f"wrote {path}")


@app.command("speed-law")
def speed_law(
    controller: Annotated[Path, typer.Option("--controller", help="controller.json from tune")],
    fit: Annotated[Path | None, typer.Option(
        "--fit", help="also write the controller with its slip biases refitted to U2's steady optimum here "
                      "(a diagnosis: DHP does not produce it)")] = None,
):
    """What the speed rules hold in steady driving against U2's own optimum, over the envelope
    (rho_hat 0-0.2 rad/s x 20-40 m/s): the steady speed's error, and what the rule base could hold."""
    from dhp.learn import speed_law as sl
    from dhp.learn.fuzzy import TSKController

    with clear_errors():
        ctrl = TSKController.load(controller)
        if fit is not None:
            io.writable_dir(fit.parent)
        with console.status("steady speeds on the surrogate"):
            rows = {"the controller": sl.steady_speed_error(ctrl)}
            fitted = sl.fit_speed_biases(ctrl)
            rows["its slip biases refitted"] = sl.steady_speed_error(fitted)
        table = tables.table("steady speed - U2's optimum (m/s), on the surrogate it was tuned on",
                             ("speed law", "worst, U2 keeps the target", "rms there", "worst, asking <= 4 m/s^2",
                              "worst, U2 slows", "no steady speed"))
        for label, result in rows.items():
            f = sl.summary(result)
            table.add_row(label, f"{f['worst_where_u2_keeps_target']:.2f}", f"{f['rms_where_u2_keeps_target']:.2f}",
                          f"{f['worst_asking_up_to_4']:.2f}", f"{f['worst_where_u2_slows']:.2f}",
                          str(f["no_steady_speed"]))
        console.print(table)
        result = rows["the controller"]
        grid = tables.table("the controller's steady speed - U2's optimum (m/s) by rho_hat (rows) and target speed",
                            ("rho_hat", *(f"{v:g}" for v in result["v_hat"][::4])))
        for i in range(0, len(result["rho_hat"]), 4):
            grid.add_row(f"{result['rho_hat'][i]:.2f}", *(f"{e:+.2f}" for e in result["error"][i, ::4]))
        console.print(grid)
        if fit is not None:
            fitted.save(fit)
            console.print(f"wrote {fit}")


@app.command()
def roads(
    out: Annotated[Path, typer.Option("--out", help="Folder for evaluation_coverage.png")] = Path("."),
    tag: Annotated[str, typer.Option(help="training, held_out or evaluation")] = "evaluation",
):
    """The registered roads of a tag (default: the evaluation set), and the set's coverage of the envelope."""
    import tasks
    from dhp.app import figures
    from tasks.generator import sharpest_turn

    with clear_errors():
        io.writable_dir(out)
        specs = tasks.roads(tag)
        table = tables.table(f"{len(specs)} roads tagged {tag!r}",
                             ("road", "speed m/s", "sharpest |rho_hat| rad/s", "asks m/s^2", "length m", "segments"))
        for r in specs:
            rho, v = sharpest_turn(r)
            table.add_row(r.name, f"{v:.1f}", f"{rho:.3f}", f"{rho * v:.2f}", f"{r.track.length:.0f}",
                          str(len(r.track.lengths)))
        console.print(table)
        path = figures.evaluation_coverage(tasks.roads("evaluation"), tasks.roads("training"),
                                           out / "evaluation_coverage.png")
    console.print(f"wrote {path}")


@app.command()
def warm():
    """Compile every numba kernel into numba's cache now (two processes), so that no later run,
    pool worker or test process waits for it: for a fresh install or a cluster image."""
    from dhp.app.warm import warm as warm_kernels

    with clear_errors(), console.status("compiling the kernels (20-30 s from an empty cache)"):
        seconds = warm_kernels()
    console.print("kernels ready: " + ", ".join(f"{side} {t:.1f} s" for side, t in seconds.items()))


@app.command()
def version():
    """Print the versions of the simulation stack."""
    for k, v in versions().items():
        console.print(f"{k} {v}")


def main():
    try:
        app()
    except KeyboardInterrupt:  # outside a stage (while parsing or importing): nothing was started
        console.print("[bold yellow]interrupted[/] before a stage wrote anything", soft_wrap=True)
        raise SystemExit(130) from None

