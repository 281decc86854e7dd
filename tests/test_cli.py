"""The console script end to end: `run --quick` in a temporary directory, and clear failures.

The run itself is the installed console script in a new process; the commands on its
results run in this process (``conftest.dhpcar_in_process``: the same commands, without a
new interpreter's start each)."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import rerun.chunk as rc
from conftest import dhpcar_in_process as _cli
from conftest import recorded_series

from dhp.learn.fuzzy import TSKController

DHPCAR = shutil.which("dhpcar") or f"{sys.executable} -m dhp"


def _run(*args, cwd=None, timeout=900):
    return subprocess.run([*DHPCAR.split(), *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    proc = _run("run", "--quick", "--out", str(out))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc.stdout


def test_run_quick_writes_every_file_of_the_run_directory(quick_run):
    out, stdout = quick_run
    for name in ("config.json", "surrogate.json", "controller.json", "metrics.json", "run.rrd",
                 "figures/training_lateral_error.png", "figures/kpsi_by_velocity.png",
                 "figures/lateral_acceleration.png", "figures/steering_servo.png", "figures/drive_response.png",
                 "U1/controller.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 100, name
    assert not list(out.rglob("*.tmp"))
    assert "Validation" in stdout and "run finished" in stdout


def test_run_quick_files_hold_consistent_contents(quick_run):
    out, _ = quick_run
    metrics = json.loads((out / "metrics.json").read_text())
    rows = metrics["validation"]
    assert len(rows) == 3 and metrics["summary"]["roads"] == 3
    for row in rows.values():
        assert {"mujoco", "surrogate", "gap", "passed"} <= set(row)
        assert row["mujoco"]["max_abs_ye"] >= 0 and row["mujoco"]["status"] in ("finished", "crashed", "timeout")
    surrogate = json.loads((out / "surrogate.json").read_text())
    assert {"params", "estimates", "report", "provenance"} <= set(surrogate)
    # Issue 18: the steering path (slew, servo lag, dead time and the body's deflection of the wheels)
    # identified and carried by the surrogate; the paper's model fitted beside it inflates the yaw
    # inertia to stand in for them, and the servo alone still by more than the compliant model.
    steering = surrogate["report"]["steering"]
    assert 0.005 < steering["time_constant_s"] < 0.1 and steering["nrmse"] < 0.05
    assert steering["in_surrogate"] and surrogate["params"]["servo"]["time_constant"] == steering["time_constant_s"]
    assert surrogate["provenance"]["steering"] == steering["model"] == "compliant"
    comp = steering["compliance"]
    assert surrogate["params"]["servo"]["compliance"] == {k: comp[k] for k in ("now", "lagged", "decay")}
    assert comp["nrmse"] < comp["nrmse_servo_alone"] and 0.3 < comp["explained"] < 1.0
    others = steering["other_models"]
    assert set(others) == {"servo", "command"}
    car_inertia = steering["car_yaw_inertia"]
    assert abs(steering["yaw_inertia"] - car_inertia) < abs(others["servo"]["yaw_inertia"] - car_inertia)
    assert steering["yaw_inertia"] < 0.9 * others["command"]["yaw_inertia"]
    # The figure's example: the servo's angle follows MuJoCo's wheels far closer than the command does,
    # and with the compliance closer still.
    ex = {k: np.asarray(v) for k, v in steering["example"].items() if isinstance(v, list)}
    assert len(ex["time"]) == len(ex["command"]) == len(ex["measured"]) == len(ex["servo"]) > 100
    rms = {k: np.sqrt(np.mean((ex[k] - ex["measured"]) ** 2)) for k in ("compliant", "servo", "command")}
    assert rms["compliant"] < rms["servo"] < 0.5 * rms["command"]
    assert set(steering["example"]["yaw_rate"]) == {"compliant", "servo", "command"}
    assert others["command"]["yaw_inertia"] > 1.3 * car_inertia
    ctrl = TSKController.load(out / "controller.json")
    assert ctrl.metadata["trained_on"]["surrogate"]["source"] == str(out / "surrogate.json")
    assert ctrl.metadata["trained_on"]["params"] == surrogate["params"]
    config = json.loads((out / "config.json").read_text())
    assert config["quick"] is True and config["versions"]["mujoco"] == "4.0.1"
    check = subprocess.run([shutil.which("rerun"), "rrd", "verify", str(out / "run.rrd")], capture_output=True,
                           timeout=120)
    assert check.returncode == 0


def test_validate_runs_alone_from_an_earlier_controller_file(quick_run, tmp_path):
    out, _ = quick_run
    proc = _cli("validate", "--controller", str(out / "controller.json"), "--out", str(tmp_path), "--quick",
                "--no-video")  # the video frames: the run's own validation (quick_run) takes them
    assert proc.returncode == 0, proc.stdout[-2000:]
    assert (tmp_path / "metrics.json").is_file() and (tmp_path / "run.rrd").is_file()


def test_bank_tunes_one_controller_per_dead_time_with_the_runs_settings_and_adapt_takes_it(quick_run, tmp_path):
    """dhpcar bank: a controller per dead time of 0-5 periods, each tuned from the LQR start on the run's
    surrogate with that dead time (recorded as the surrogate it was tuned on) and the run's own look-aheads;
    AdaptConfig accepts the folder; a second bank into the same folder is refused, the first left whole."""
    from dhp.evaluate.adapt import AdaptConfig, bank_file
    from dhp.learn.fuzzy import TSKController

    out, _ = quick_run
    run = TSKController.load(out / "controller.json")
    bank = tmp_path / "bank"
    proc = _cli("bank", "--run", str(out), "--out", str(bank), "--quick", "--workers", "1")
    assert proc.returncode == 0, proc.stdout[-3000:]
    for d in range(6):
        ctrl = TSKController.load(bank_file(str(bank), d))
        assert ctrl.metadata["config"]["design_dead_time"] == d and ctrl.metadata["config"]["prestructure"] == "lqr"
        assert ctrl.surrogate_params().servo.dead_time == max(d, run.surrogate_params().servo.dead_time)
        assert ctrl.previews == run.previews and np.all(np.isfinite(ctrl.gains))
    assert AdaptConfig(bank=str(bank)).bank == str(bank)
    assert f"--set bank={bank}" in " ".join(proc.stdout.split())
    assert "--adapt-set bank_choice=0,1,2,3,4,5" in " ".join(proc.stdout.split())  # the choices to check
    assert "--adapt-set bank_biases=bank" in " ".join(proc.stdout.split())
    before = bank_file(str(bank), 3).read_bytes()
    again = _cli("bank", "--run", str(out), "--out", str(bank), "--quick")
    assert again.returncode == 2 and "not empty" in again.stdout
    assert bank_file(str(bank), 3).read_bytes() == before and not list(tmp_path.glob(".bank.partial-*"))
    # A run whose surrogate takes the command as the wheel angle (no servo) cannot hold a dead time: refused first
    paper = tmp_path / "paper_model"
    paper.mkdir()
    shutil.copy(out / "controller.json", paper / "controller.json")
    doc = json.loads((out / "surrogate.json").read_text())
    doc["params"]["servo"] = None
    (paper / "surrogate.json").write_text(json.dumps(doc))
    refused = _cli("bank", "--run", str(paper), "--quick")
    assert refused.returncode == 2 and "no steering servo to hold a dead time" in refused.stdout
    assert sorted(p.name for p in paper.iterdir()) == ["controller.json", "surrogate.json"]


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    ('{"params": {"mass": 650', "not valid JSON"),
    ('{"params": {"mass": -3}}', "bad surrogate parameters"),
    ('{"weights": []}', "not a surrogate file"),
])
def test_stages_fail_clearly_on_missing_or_corrupt_inputs(tmp_path, content, message):
    path = tmp_path / "surrogate.json"
    if content is not None:
        path.write_text(content)
    proc = _cli("tune", "--surrogate", str(path), "--out", str(tmp_path / "out"), "--quick")
    assert proc.returncode == 2
    assert message in proc.stdout and "Traceback" not in proc.stdout + proc.stderr
    assert not (tmp_path / "out" / "controller.json").exists()


def test_validate_fails_clearly_on_a_truncated_controller(tmp_path):
    (tmp_path / "controller.json").write_text('{"kind": "TSKController", "gains": [[0')
    proc = _cli("validate", "--controller", str(tmp_path / "controller.json"))
    assert proc.returncode == 2 and "not valid JSON" in proc.stdout
    assert not (tmp_path / "metrics.json").exists()


def test_compare_writes_the_side_by_side_table(quick_run):
    out, _ = quick_run
    proc = _cli("compare", "--run", str(out), "--quick", "--no-optimal")
    assert proc.returncode == 0, proc.stdout[-2000:]
    doc = json.loads((out / "comparison.json").read_text())
    assert doc["controllers"] == ["dhp", "untuned", "lqr"]
    for row in doc["roads"].values():
        ratio = row["dhp"]["mujoco"]["cost"] / row["lqr"]["mujoco"]["cost"]
        assert row["ratio_dhp_lqr_mujoco"] == pytest.approx(ratio)
    assert (out / "comparison.rrd").is_file()
    assert "J_dhp/J_lqr" in proc.stdout
    # The summary over the roads is the rows', counted again here; DHP's roads over the LQR's line too.
    summary = doc["summary"]
    for name in doc["controllers"]:
        ms = [row[name]["mujoco"] for row in doc["roads"].values()]
        s = summary["controllers"][name]
        assert s["total_cost"] == pytest.approx(sum(m["cost"] for m in ms))
        assert s["meet_envelope_goal"] == sum(m["meets_envelope_goal"] for m in ms)
        assert s["crashes"] == sum(m["crashed"] for m in ms) and s["roads"] == len(ms)
        assert s["worst_lat_acc_over_u2_steady"] == max(m["lat_acc_over_u2_steady"] for m in ms)
    over = [r for r, row in doc["roads"].items()
            if row["dhp"]["mujoco"]["cost"] > 2 * row["lqr"]["mujoco"]["cost"] + 0.1]
    assert summary["dhp_over_lqr_line"] == over
    assert f"J_dhp > 2 J_lqr + 0.1 on {len(over)} road" in proc.stdout
    from rich.console import Console

    from dhp.app.tables import print_comparison

    del doc["summary"]  # a comparison.json from before the summary: its table alone
    console = Console(record=True, width=200)
    print_comparison(console, doc)
    text = console.export_text()
    assert "J_dhp/J_lqr" in text and "Over the roads" not in text


def test_compare_on_one_road_with_j_star_reports_its_trajectory(quick_run):
    out, _ = quick_run
    dest = out / "one_road.json"
    proc = _cli("compare", "--run", str(out), "--road", "s_curve_04", "--knot-time", "2", "--max-iter", "2",
                "--out", str(dest))
    assert proc.returncode == 0, proc.stdout[-2000:]
    doc = json.loads(dest.read_text())
    assert list(doc["roads"]) == ["s_curve_04"]
    opt = doc["roads"]["s_curve_04"]["optimal"]
    assert opt["knot_time"] == 2.0 and max(opt["iterations"].values()) <= 2
    j_star = opt["surrogate"]
    assert j_star["cost"] <= min(doc["roads"]["s_curve_04"][n]["surrogate"]["cost"] for n in ("dhp", "lqr")) + 1e-9
    assert 0 < j_star["max_sustained_lat_acc"] < 10 and 20 < j_star["min_speed"] <= 31
    assert (out / "one_road_lateral_acceleration.png").stat().st_size > 10_000
    # The J* trajectory is in the recording beside DHP's, and is the one the document describes.
    chunks = rc.RrdReader(str(dest.with_suffix(".rrd"))).stream().to_chunks()
    entities = {str(c.entity_path) for c in chunks}
    assert "/world/dhp/s_curve_04/optimal/car" in entities
    _, y = recorded_series(chunks, "/validation/dhp/s_curve_04/optimal/y_e")
    assert np.max(np.abs(y)) == pytest.approx(j_star["max_abs_ye"])


def test_compare_names_the_roads_it_knows_when_given_an_unknown_one(quick_run):
    out, _ = quick_run
    proc = _cli("compare", "--run", str(out), "--road", "nowhere", "--no-optimal", "--out", str(out / "x.json"))
    assert proc.returncode == 2 and "nowhere" in proc.stdout and "s_curve_10" in proc.stdout
    assert not (out / "x.json").exists()


def test_the_clis_default_steering_is_the_identifications_and_a_bad_one_is_refused(tmp_path):
    from dhp.app import cli
    from dhp.surrogate import identify

    assert cli.DEFAULT_STEERING == identify.DEFAULT_STEERING and cli.DEFAULT_STEERING in identify.STEERING_MODELS
    assert cli.DEFAULT_DRIVE_STEER == identify.DEFAULT_DRIVE_STEER
    bad = _cli("identify", "--steering", "servos", "--out", str(tmp_path / "i"))
    refusal = "steering must be one of ('compliant', 'servo', 'command'), got 'servos'"
    assert bad.returncode == 2 and refusal in bad.stdout
    assert not (tmp_path / "i").exists()
    slack = "drive must be one of ('command', 'give', 'lagged', 'delayed'), got 'slack'"
    for args, refusal in ((("--drive", "slack"), slack),
                          (("--drive", "lagged", "--steering", "command"), "drive 'lagged' needs a steering servo")):
        for command in ("identify", "run"):
            bad = _cli(command, *args, "--out", str(tmp_path / "i"))
            assert bad.returncode == 2 and refusal in bad.stdout, bad.stdout
            assert not (tmp_path / "i").exists()


def test_tune_workers_train_the_candidates_on_the_pool_with_the_sequential_result(tmp_path):
    """`dhpcar tune --workers 2` (candidates on two processes) writes the controller the stage
    writes one tuning after another: the same seeds tried, the same one kept, the same gains."""
    from dhp.app.stages import tune_stage
    from dhp.learn.tune import TuneConfig
    from dhp.surrogate.bicycle import BicycleParams

    proc = _cli("tune", "--curriculum", "envelope", "--set", "passes=1.0", "--set", "attempts=2", "--set",
                "candidates=2", "--set", "cars=2", "--workers", "2", "--out", str(tmp_path / "t"))
    assert proc.returncode == 0, proc.stdout[-2000:]
    pooled = TSKController.load(tmp_path / "t" / "controller.json")
    config = TuneConfig(curriculum="envelope", passes=1.0, attempts=2, candidates=2, cars=2)
    sequential, _, _ = tune_stage(BicycleParams(), {"source": "nominal"}, tmp_path / "s", config)

    def tried(ctrl):
        return [{k: v for k, v in a.items() if k != "wall_time_s"} for a in ctrl.metadata["training"]["attempts"]]

    assert tried(pooled) == tried(sequential) and len(tried(pooled)) >= 2
    assert pooled.metadata["seed"] == sequential.metadata["seed"] and np.array_equal(pooled.gains, sequential.gains)


def test_tune_settings_come_from_the_dataclasses_themselves(tmp_path):
    proc = _cli("tune", "--quick", "--set", "dhp.gamma=0.97", "--set", "restart_noise=0.1,0.01",
                "--out", str(tmp_path / "t"))
    assert proc.returncode == 0, proc.stdout[-2000:]
    cfg = json.loads((tmp_path / "t" / "controller.json").read_text())["metadata"]["config"]
    assert cfg["dhp"]["gamma"] == 0.97 and cfg["restart_noise"] == [0.1, 0.01] and cfg["passes"] == 2.0
    bad = _cli("tune", "--set", "dhp.gama=0.9", "--out", str(tmp_path / "u"))
    assert bad.returncode == 2 and "unknown setting 'dhp.gama'; known: cost, passes" in bad.stdout
    assert not (tmp_path / "u").exists()


def test_run_writes_its_full_configuration_and_replays_it(quick_run, tmp_path):
    from dhp.app import config as config_lib
    from dhp.learn.tune import TuneConfig

    out, _ = quick_run
    written = json.loads((out / "config.json").read_text())
    assert set(written["tune"]) == {"U2", "U1"}
    assert config_lib.from_dict(written["tune"]["U1"]) == TuneConfig(cost="U1", passes=2.0, attempts=1, candidates=1)
    replay = _cli("run", "--config", str(out / "config.json"), "--no-video", "--out", str(tmp_path / "again"))
    assert replay.returncode == 0, replay.stdout[-2000:]
    again = json.loads((tmp_path / "again" / "config.json").read_text())
    assert again["tune"] == written["tune"] and again["quick"] is True
    assert written["drive"] == again["drive"] == "command"  # the paper's drive, the default, replayed
    assert written["drive_steer"] is False and again["drive_steer"] is False  # the paper's body, the default
    a = json.loads((out / "controller.json").read_text())["gains"]
    b = json.loads((tmp_path / "again" / "controller.json").read_text())["gains"]
    assert a == b  # the same configuration and seed: the same controller
    surrogate = json.loads((out / "surrogate.json").read_text())
    assert surrogate["params"]["drive_steer"] == 0.0 and "steer" not in surrogate["report"]["drive"]
    # a run with the drive's steer records it, and its config.json replays with it
    steered = {**written, "drive_steer": True}
    (tmp_path / "steered.json").write_text(json.dumps(steered))
    proc = _cli("run", "--config", str(tmp_path / "steered.json"), "--no-video", "--out", str(tmp_path / "steer"))
    assert proc.returncode == 0, proc.stdout[-2000:]
    assert json.loads((tmp_path / "steer" / "config.json").read_text())["drive_steer"] is True
    surrogate = json.loads((tmp_path / "steer" / "surrogate.json").read_text())
    assert surrogate["params"]["drive_steer"] == surrogate["report"]["drive"]["steer"]["drive_steer_s"] > 0.2
    assert "drive's steer: " in proc.stdout


def test_sweep_fixed_drives_one_perturbed_case_per_road_and_refuses_a_bad_pair(quick_run):
    out, _ = quick_run
    proc = _cli("sweep", "--run", str(out), "--roads", "held_out", "--fixed", "mass_scale=1.2",
                "--fixed", "friction=0.8")
    assert proc.returncode == 0, proc.stdout[-2000:]
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["fixed"] == {"mass_scale": 1.2, "friction": 0.8} and len(doc["cases"]) == 5
    assert all(c["case"]["mass_scale"] == 1.2 and c["case"]["friction"] == 0.8 for c in doc["cases"])
    bad = _cli("sweep", "--run", str(out), "--roads", "held_out", "--fixed", "friction=2")
    assert bad.returncode == 2 and "friction must be in [0.3, 1.5]" in bad.stdout, bad.stdout[-1000:]
    from dhp.app.cli import fixed_perturbation

    with pytest.raises(ValueError, match="--fixed takes KEY=VALUE with a number, got 'friction'"):
        fixed_perturbation(["friction"])
    assert fixed_perturbation(["mass_scale=1.2", " friction = 0.8"]) == {"mass_scale": 1.2, "friction": 0.8}


@pytest.mark.parametrize("args, message", [
    (["--noise-draws", "3"], "--noise-draws 3 judges adapting against frozen: give --adapt too"),
    (["--adapt", "--noise-draws", "1"], "--noise-draws must be 0 (off) or at least 2 draws, got 1"),
    (["--adapt", "--noise-draws", "101"], "less than or equal to 100"),
])
def test_sweep_noise_draws_are_refused_without_adapting_or_out_of_range(tmp_path, args, message):
    proc = _cli("sweep", "--run", "tests/data", "--cases", "2", "--out", str(tmp_path / "sweep"), *args)
    assert proc.returncode == 2 and message in proc.stdout + proc.stderr, proc.stdout[-1000:]
    assert not (tmp_path / "sweep" / "sweep.json").exists()


def test_sweep_out_writes_beside_the_run_and_leaves_its_own_results(quick_run, tmp_path):
    """``--out``: two settings of one run side by side; the run's own sweep.json is not touched,
    and a file as the folder is refused (sweep and adapt) before anything is driven."""
    out, _ = quick_run
    own = out / "sweep.json"
    before = own.read_bytes() if own.exists() else None
    there = tmp_path / "a" / "b"
    proc = _cli("sweep", "--run", str(out), "--cases", "1", "--workers", "1", "--out", str(there))
    assert proc.returncode == 0, proc.stdout[-2000:]
    doc = json.loads((there / "sweep.json").read_text())
    assert len(doc["cases"]) == 1 and (there / "sweep.rrd").is_file()
    assert (own.read_bytes() if own.exists() else None) == before
    afile = tmp_path / "file.txt"
    afile.write_text("x")
    for stage in ("sweep", "adapt"):
        bad = _cli(stage, "--run", str(out), "--out", str(afile))
        assert bad.returncode == 2 and f"{afile}: exists and is not a folder" in bad.stdout, bad.stdout[-1000:]
    assert afile.read_text() == "x"


def test_sweep_reidentify_drives_the_first_cases_a_third_way(quick_run):
    out, _ = quick_run
    proc = _cli("sweep", "--run", str(out), "--cases", "2", "--reidentify", "1", "--workers", "1")
    assert proc.returncode == 0, proc.stdout[-2000:]
    doc = json.loads((out / "sweep.json").read_text())
    again = doc["reidentified"]
    assert [c["case"] for c in again["cases"]] == [doc["cases"][0]["case"]]  # the first case, the same one
    assert again["summary"]["cases"] == 1 and again["summary"]["frozen_passed_on_these"] in (0, 1)
    assert again["cases"][0]["identified"]["params"] != json.loads((out / "surrogate.json").read_text())["params"]
    assert "re-identified (the first 1 cases" in proc.stdout
    bad = _cli("sweep", "--run", str(out), "--cases", "2", "--reidentify", "-1")
    assert bad.returncode == 2


def test_the_tuning_report_warns_when_no_tuning_drives_every_training_road(capsys):
    """The stage keeps the least bad tuning when none is a candidate; the report says so in words."""
    from dhp.app.cli import print_tuning
    from dhp.learn.fuzzy import TSKController

    tried = [{"seed": s, "worst_max_abs_ye": 1.55, "crashed": True, "drives_every_road": False} for s in (3, 4, 5)]
    ctrl = TSKController(metadata={"seed": 4, "training": {"sim_seconds_to_converge": None, "wall_time_s": 1.0,
                                                            "attempts": tried}})
    print_tuning("U2", (ctrl, None, {}))
    out = capsys.readouterr().out
    assert "none of the 3 tunings drives every training road" in " ".join(out.split())
    assert "steering_signs" not in out  # the hint is the ten curves' alone
    ctrl.metadata["config"] = {"curriculum": "paper"}
    print_tuning("U2", (ctrl, None, {}))
    assert "--set steering_signs=true --set prestructure=steady" in " ".join(capsys.readouterr().out.split())
    tried[1].update(crashed=False, worst_max_abs_ye=0.2, drives_every_road=True)
    print_tuning("U2", (ctrl, None, {}))
    assert "none of the" not in capsys.readouterr().out
