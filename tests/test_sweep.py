"""The robustness sweep (``dhp.evaluate.sweep``): seeded cases, perturbations that act, parallel = serial."""

import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tasks
from dhp.evaluate.sweep import (
    DRIVERS,
    fixed_cases,
    make_cases,
    nominal_case,
    over_draws,
    reidentify_case,
    run_case,
    run_cases,
    run_frozen,
    summarise,
    told_lqr,
)
from tasks.car import build_model


def test_cases_are_seeded_and_span_the_ranges():
    a, b = make_cases(40, seed=5), make_cases(40, seed=5)
    assert a == b and make_cases(40, seed=6) != a
    assert a[0].mass_scale == 1.0 and a[0].gust == 0.0  # case 0 is the nominal car
    mass = [c.mass_scale for c in a[1:]]
    assert min(mass) >= 0.8 and max(mass) <= 1.2
    assert all(0.6 <= c.friction <= 1.1 and 0 <= c.steer_delay <= 0.1 for c in a)


def test_perturbations_act_on_the_car(hand_tuned):
    base = run_case(nominal_case("s_curve_04"), hand_tuned.to_dict())["metrics"]
    gusty = run_case(replace(nominal_case("s_curve_04"), gust=1500.0), hand_tuned.to_dict())["metrics"]
    delayed = run_case(replace(nominal_case("s_curve_04"), steer_delay=0.1), hand_tuned.to_dict())["metrics"]
    assert gusty["max_abs_ye"] > base["max_abs_ye"] + 0.05
    assert delayed["max_abs_ye"] > 2 * base["max_abs_ye"]  # a 100 ms dead time on the steering costs tracking
    heavy = build_model(mass_scale=1.2).find("body", "chassis").inertial
    assert heavy.mass == pytest.approx(586.0 * 1.2)


def test_parallel_sweep_matches_serial_runs(hand_tuned, monkeypatch):
    """The frozen cases drive in batches (two cars, then two, then one) on the pool: each case's
    metrics as when it drives alone, with its own delays, noise and gusts."""
    import dhp.evaluate.sweep as sweep

    monkeypatch.setattr(sweep, "FROZEN_BATCH", 2)
    cases = make_cases(5, seed=1)
    assert len({c.steer_delay for c in cases}) == 5 and any(c.gust > 0 for c in cases)
    parallel = run_cases(cases, hand_tuned, workers=2)
    serial = [run_case(c, hand_tuned.to_dict()) for c in cases]
    assert [p["case"] for p in parallel] == [s["case"] for s in serial]
    assert [p["metrics"] for p in parallel] == [s["metrics"] for s in serial]
    summary = summarise(parallel)
    assert summary["cases"] == 5 and 0.0 <= summary["pass_rate"] <= 1.0
    assert summary["worst_max_abs_ye"] == max(s["metrics"]["max_abs_ye"] for s in serial)


def test_a_ray_address_without_ray_is_a_clear_error(hand_tuned):
    try:
        import ray  # noqa: F401
        pytest.skip("ray is installed here")
    except ImportError:
        pass
    with pytest.raises(ValueError, match="ray is not installed"):
        run_cases(make_cases(1), hand_tuned, ray_address="ray://nowhere:10001")


@settings(max_examples=30, deadline=None)
@given(n=st.integers(-5, 3))
def test_case_counts_either_make_cases_or_refuse(n):
    if n < 1:
        with pytest.raises(ValueError, match="number of cases"):
            make_cases(n)
    else:
        assert len(make_cases(n)) == n


def test_cases_draw_the_roads_of_the_tags_asked():
    import tasks

    evaluation = {r.name for r in tasks.roads("evaluation")}
    cases = make_cases(30, seed=2, tags=("evaluation",))
    assert {c.road for c in cases[1:]} <= evaluation and len({c.road for c in cases[1:]}) > 10
    assert cases[0].road == "s_curve_10"  # the nominal car keeps its sharpest training curve
    default = {r.name for r in [*tasks.roads("training"), *tasks.roads("held_out")]}
    assert {c.road for c in make_cases(30, seed=2)} <= default


def test_sweep_drives_each_case_frozen_and_adapting_side_by_side(tmp_path):
    from dhp.app.stages import sweep_stage
    from dhp.learn.fuzzy import TSKController

    ctrl = TSKController.load("tests/data/controller.json")
    results, summary = sweep_stage(ctrl, tmp_path, 3, seed=5, workers=1, adapt=True)
    doc = json.loads((tmp_path / "sweep.json").read_text())
    adapting = doc["adapting"]
    assert [c["case"] for c in adapting["cases"]] == [c["case"] for c in doc["cases"]]  # the same cases
    assert summary["adapting"]["cases"] == 3 and "worst_max_abs_ye_change" in summary["adapting"]
    worse = [f["case"]["index"] for f, a in zip(doc["cases"], adapting["cases"])
             if a["metrics"]["max_abs_ye"] - f["metrics"]["max_abs_ye"] > 0.1]
    assert adapting["summary"]["cases_worse"] == worse
    assert len(worse) == adapting["summary"]["cases_worse_by_over_0.1_m"]
    for mode in (doc["summary"], adapting["summary"]):
        bins = mode["by_steering_delay"]
        assert [b["steer_delay_ms"] for b in bins] == [[0, 25], [25, 50], [50, 75], [75, 100]]
        assert sum(b["cases"] for b in bins) == 3 and sum(b["passed"] for b in bins) == mode["passed"]
    # The frozen drive is the sweep's own (run_case without adapt), the adapting one differs from it.
    again = run_case(make_cases(3, 5)[0], ctrl.to_dict())["metrics"]
    assert doc["cases"][0]["metrics"] == json.loads(json.dumps(again))
    assert any(a["metrics"]["cost"] != f["metrics"]["cost"] for a, f in zip(adapting["cases"], doc["cases"]))
    # What each adapting drive did, case by case, and counted in the summary
    opened = [c["adapted"]["learning_from"] is not None for c in adapting["cases"]]
    assert adapting["summary"]["dead_zone_opened"] == sum(opened) > 0
    kinds = [{e["kind"] for e in c["adapted"]["events"]} for c in adapting["cases"]]
    assert adapting["summary"]["cases_with_event"] == {k: sum(k in ks for ks in kinds) for k in set().union(*kinds)}
    assert all(c["adapted"]["updates"] == 0 for c, o in zip(adapting["cases"], opened) if not o)


def test_a_sweep_adapting_and_re_identifying_records_the_cases_adapting_made_worse(tmp_path):
    """All three modes in one sweep, with cases adapting made worse (online DHP unguarded and fast: on
    seed 5's first three cases it takes two more than 0.1 m wide): sweep.json holds the three modes and
    the recording a tab for each worse case, the worst first. (Re-identifying once replaced the adapting
    drives' changes the recording sorts by with its own, and the stage failed after sweep.json.)"""
    import rerun.chunk as rc
    from rich.console import Console

    from dhp.app.stages import sweep_stage
    from dhp.app.tables import print_sweep, sweep_modes
    from dhp.evaluate.adapt import AdaptConfig, with_rates
    from dhp.learn.fuzzy import TSKController

    ctrl = TSKController.load("tests/data/controller.json")
    reckless = replace(with_rates(AdaptConfig(), actor_lr=5e-3, trust_gain_step=1.0), rollback_margin=None,
                       action_trust=None, dead_zone=None, rollback_factor=1e6, rollback_lateral_error=1.5)
    _, summary = sweep_stage(ctrl, tmp_path, 3, seed=5, workers=2, adapt=reckless, reidentify=1)
    doc = json.loads((tmp_path / "sweep.json").read_text())
    change = [a["metrics"]["max_abs_ye"] - f["metrics"]["max_abs_ye"] for f, a in zip(doc["cases"],
                                                                                    doc["adapting"]["cases"])]
    worse = sorted((i for i, c in enumerate(change) if c > 0.1), key=lambda i: -change[i])
    assert len(worse) >= 2 and summary["adapting"]["cases_worse"] == sorted(worse)
    assert summary["reidentified"]["cases"] + summary["reidentified"]["failed"] == 1
    modes = sweep_modes(summary)  # what the table and figure show: three modes, the re-identified one over 1 case
    assert list(modes) == ["frozen", "adapting", "re-identified"]
    assert [sum(b["cases"] for b in modes[m]) for m in modes] == [3, 3, 1]
    assert sum(b["passed"] for b in modes["re-identified"]) == summary["reidentified"]["passed"]
    console = Console(record=True, width=200)
    print_sweep(console, [], summary)
    rows = {line.replace("│", " ").split()[0]: line.replace("│", " ").split()[1:]
            for line in console.export_text().splitlines() if line.startswith("│")}
    assert rows["all"] == ["3", str(summary["passed"]), str(summary["adapting"]["passed"]),
                           f"{summary['reidentified']['passed']}/1"]
    assert rows["25-50"][0] == "1" and rows["25-50"][-1] == "-"  # case 2 (43 ms) was not re-identified
    assert (tmp_path / "figures" / "sweep_by_delay.png").exists()
    paths = {str(p) for c in rc.RrdReader(str(tmp_path / "sweep.rrd")).stream().to_chunks()
             for p in [c.entity_path] if p.endswith("_adapting/mujoco/y_e")}
    cases = doc["cases"]
    assert paths == {f"/validation/case_{i:03d}_{cases[i]['case']['road']}_adapting/mujoco/y_e" for i in worse}


def test_a_fixed_perturbation_is_one_case_per_road_and_bad_ones_are_named():
    cases = fixed_cases({"mass_scale": 1.2, "friction": 0.8}, tags=("evaluation",))
    import tasks

    assert [c.road for c in cases] == [r.name for r in tasks.roads("evaluation")]
    assert [c.index for c in cases] == list(range(40))
    assert all(c.mass_scale == 1.2 and c.friction == 0.8 and c.steer_delay == 0.0 and c.gust == 0.0 for c in cases)
    with pytest.raises(ValueError, match=r"friction must be in \[0.3, 1.5\], got 0.1"):
        fixed_cases({"friction": 0.1})
    with pytest.raises(ValueError, match="unknown perturbation 'weight'; known: mass_scale"):
        fixed_cases({"weight": 1.2})


def test_a_heavier_car_on_less_grip_runs_wider_on_a_sharp_road(hand_tuned):
    """The fixed perturbation reaches the car: 20 % more mass on 20 % less grip drifts further out."""
    (heavy,) = fixed_cases({"mass_scale": 1.2, "friction": 0.8}, tags=("training",))[9:10]
    assert heavy.road == "s_curve_10"
    base = run_case(nominal_case("s_curve_10"), hand_tuned.to_dict())["metrics"]
    loaded = run_case(heavy, hand_tuned.to_dict())["metrics"]
    assert loaded["max_abs_ye"] > base["max_abs_ye"] + 0.02


def test_a_sweep_tab_states_the_sweeps_own_criterion_not_the_papers():
    """A sweep case passes on no crash within 1 m; its tab must not claim the paper's a_y bound."""
    from types import SimpleNamespace

    from dhp.app.record import PAPER_CRITERIA, SWEEP_CRITERION, summary_markdown
    from dhp.learn.fuzzy import TSKController

    tuned = TSKController.load("tests/data/controller.json")
    m = run_case(nominal_case("s_curve_10"), tuned.to_dict())["metrics"]
    assert m["passed"] and m["max_sustained_lat_acc"] > 4.5  # passes the sweep, not the paper's a_y bound
    text = summary_markdown(SimpleNamespace(metrics={"mujoco": m, "passed": m["passed"], "criteria": SWEEP_CRITERION}))
    assert text.endswith(f"**passes** {SWEEP_CRITERION}") and "4.5" not in text.splitlines()[-1]
    validation = summary_markdown(SimpleNamespace(metrics={"mujoco": m, "passed": False}))
    assert validation.endswith(f"**fails** {PAPER_CRITERIA}")


def test_re_identification_sees_the_perturbed_cars_grip_and_drives_with_its_own_controller():
    """The third mode: the identification manoeuvres driven on the case's car. On tyres with 20 %
    less grip the identified axle peaks come out lower than those of the surrogate the controller
    was tuned on (the nominal car's) by about the grip lost, and the case is driven by a
    controller tuned on the new surrogate."""
    from dhp.learn.fuzzy import TSKController

    ctrl = TSKController.load("tests/data/controller.json")
    case = replace(nominal_case("s_curve_04"), index=1, friction=0.8)
    slippery = reidentify_case(case, ctrl.to_dict())
    nominal = ctrl.metadata["trained_on"]["params"]
    for side in ("front", "rear"):
        ratio = slippery["identified"]["params"][side]["D"] / nominal[side]["D"]
        assert 0.7 < ratio < 0.9, (side, ratio)
    assert slippery["metrics"]["status"] == "finished" and slippery["metrics"]["max_abs_ye"] < 0.5
    assert slippery["identified"]["held_out_nrmse"]["rho"] < 0.05
    assert slippery["metrics"]["cost"] != run_case(case, ctrl.to_dict())["metrics"]["cost"]


def test_re_identification_puts_the_cars_steering_dead_time_into_the_surrogate(monkeypatch):
    """A car whose steering command waits 60 ms: with a controller whose surrogate carries a servo,
    re-identification finds the three periods, the new surrogate carries them, and DHP tunes a
    controller through them (at the shorter discount tune gives a dead time) that drives the case.
    A tuning that does not drive its own training roads on that surrogate is not the one used
    (here seed 0's, its steering gains zeroed): the next seed is tried, as the tune stage would."""
    import dhp.learn.tune as tune_lib
    from dhp.learn.fuzzy import TSKController
    from dhp.surrogate.servo import Servo

    real, tried = tune_lib.tune, []

    def seed_zero_cannot_steer(params, config, progress=None):
        result = real(params, config, progress)
        tried.append(config.seed)
        if config.seed == 0:
            result.controller.gains[:, :3] = 0.0
        return result

    monkeypatch.setattr(tune_lib, "tune", seed_zero_cannot_steer)
    ctrl = TSKController.load("tests/data/controller.json").to_dict()
    ctrl["metadata"]["trained_on"]["params"]["servo"] = Servo(0.0243).to_dict()
    del ctrl["metadata"]["critic"]  # its 7 components no longer match that surrogate's R (refused if kept)
    case = replace(nominal_case("s_curve_04"), index=1, steer_delay=0.06)
    late = reidentify_case(case, ctrl)
    assert late["identified"]["steering"]["dead_time_s"] == pytest.approx(0.06)
    assert late["identified"]["params"]["servo"]["dead_time"] == 3
    assert tried[0] == 0 and late["identified"]["tuning_seed"] > 0
    assert "failed" not in late and late["metrics"]["status"] == "finished"


def test_the_lqr_told_the_steering_delay_holds_the_road_where_the_plain_lqr_crashes(hand_tuned):
    """s_curve_10 with 90 ms of steering dead time and nothing else: the LQR designed without it
    loses the road, the same LQR designed through the case's dead time keeps it within 1 m."""
    (case,) = fixed_cases({"steer_delay": 0.09}, specs=[tasks.road("s_curve_10")])
    plain, told = (run_frozen([case], hand_tuned.to_dict(), driver=d)[0]["metrics"] for d in ("lqr", "lqr_told"))
    assert not plain["passed"] and told["passed"], (plain["max_abs_ye"], told["max_abs_ye"])
    lqr = told_lqr(hand_tuned.surrogate_params(), replace(case, friction=0.7))
    assert lqr.dead_time == 4 and lqr.lat_acc_limit == pytest.approx(4.5 * 0.7)
    again = told_lqr(hand_tuned.surrogate_params(), case)  # the same design, its own copy and speed law
    assert again is not lqr and again.lat_acc_limit == 4.5 and np.array_equal(again._lat, lqr._lat)
    grip = told_lqr(hand_tuned.surrogate_params(), replace(case, friction=0.7), static=True, told=("grip",))
    assert grip.dead_time == 0 and grip.static and grip.lat_acc_limit == pytest.approx(4.5 * 0.7)
    with pytest.raises(ValueError, match="knows delay, grip; got mass"):
        told_lqr(hand_tuned.surrogate_params(), case, told=("mass",))


def test_references_drive_the_same_cases_side_by_side_and_never_adapt(hand_tuned):
    cases = make_cases(3, seed=2)
    assert set(DRIVERS) == {"dhp", "lqr", "lqr_told", "lqr_told_static"}
    together = run_cases(cases, hand_tuned, workers=2, driver="lqr_told")
    assert [r["metrics"] for r in together] == [run_case(c, hand_tuned.to_dict(), driver="lqr_told")["metrics"]
                                                for c in cases]
    with pytest.raises(ValueError, match="reference controller: it does not adapt"):
        run_cases(cases, hand_tuned, workers=1, driver="lqr", adapt=True)
    with pytest.raises(ValueError, match="unknown driver 'mpc'; known: dhp, lqr, lqr_told, lqr_told_static"):
        run_cases(cases, hand_tuned, workers=1, driver="mpc")


def test_a_sweep_with_references_writes_and_prints_each_drivers_pass_rate_per_delay(tmp_path):
    from rich.console import Console

    from dhp.app.stages import sweep_stage
    from dhp.app.tables import print_sweep
    from dhp.learn.fuzzy import TSKController

    ctrl = TSKController.load("tests/data/controller.json")
    results, summary = sweep_stage(ctrl, tmp_path, 3, seed=5, workers=1, references=True)
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert set(doc["references"]) == {"lqr", "lqr_told", "lqr_told_static"}
    for name, ref in doc["references"].items():
        assert [c["case"] for c in ref["cases"]] == [c["case"] for c in doc["cases"]]
        assert ref["about"] == DRIVERS[name] and summary["references"][name] == ref["summary"]
    import matplotlib.image

    figure = matplotlib.image.imread(tmp_path / "figures" / "sweep_by_delay.png")
    assert figure.shape[0] > 200 and figure.shape[1] > 600  # the four drivers' bars per delay bin
    console = Console(record=True, width=200)
    print_sweep(console, results, summary)
    text = console.export_text()
    assert "frozen / lqr / lqr_told / lqr_told_static" in text
    passed = [summary["passed"], *(summary["references"][name]["passed"] for name in ("lqr", "lqr_told",
                                                                                       "lqr_told_static"))]
    row = next(line for line in text.splitlines() if line.strip("│ ").startswith("all"))
    assert [int(x) for x in row.replace("│", " ").split()[1:]] == [3, *passed]


def test_a_case_adapting_made_worse_is_recorded_with_its_frozen_drive_beside(tmp_path):
    """The sweep's recording shows each case adapting made worse (``stages.side_by_side``): the adapting
    drive as the car and its frozen drive beside it, each the drive the sweep measured."""
    import rerun.chunk as rc

    from dhp.app.record import record_run
    from dhp.app.stages import side_by_side
    from dhp.learn.fuzzy import TSKController
    from tests.conftest import recorded_series

    ctrl = TSKController.load("tests/data/controller.json")
    case = make_cases(3, 5)[1]
    judged = over_draws([0.5, 0.6], [0.75, 0.85])  # the case judged over two noise draws, as the stage passes it
    (result,) = side_by_side([case], ctrl, True, tasks.road, draws={case.index: judged})
    assert result.group == "adapting worse than frozen" and "learning_from" in result.metrics
    frozen = run_case(case, ctrl.to_dict())["metrics"]
    adapted = run_case(case, ctrl.to_dict(), adapt=True)["metrics"]
    assert abs(adapted["max_abs_ye"] - frozen["max_abs_ye"]) > 1e-3  # two drives to tell apart
    assert result.metrics["mujoco"]["max_abs_ye"] == pytest.approx(adapted["max_abs_ye"])
    path = record_run(tmp_path / "sweep.rrd", [result], ctrl)
    chunks = rc.RrdReader(str(path)).stream().to_chunks()
    name = f"case_{case.index:03d}_{case.road}_adapting"
    _, y_adapting = recorded_series(chunks, f"/validation/{name}/mujoco/y_e")
    _, y_frozen = recorded_series(chunks, f"/validation/{name}/frozen/y_e")
    assert np.max(np.abs(y_adapting)) == pytest.approx(adapted["max_abs_ye"])
    assert np.max(np.abs(y_frozen)) == pytest.approx(frozen["max_abs_ye"])
    from dhp.app.record import summary_markdown

    header = summary_markdown(result).splitlines()
    table = next(i for i, line in enumerate(header) if line.startswith("| |"))
    assert header[table] == "| | adapting, MuJoCo | frozen controller, MuJoCo |"  # both drives, one panel
    assert f"{adapted['max_abs_ye']:.2f} | {frozen['max_abs_ye']:.2f} |" in header[table + 2]
    summary = next(c for c in chunks if str(c.entity_path) == f"/summary/{name}").to_record_batch()
    (text,) = summary.column("TextDocument:text").to_pylist()[0]
    assert text.startswith("**worse on the mean of 2 sensor-noise draws** (+0.25 m): frozen 0.50-0.60 m, adapting "
                           "0.75-0.85 m, more than 0.1 m worse on 2 of them\n")  # first: the tab's verdict
    from dhp.app.record import blueprint
    from tests.test_recording_views import views

    names = [v.name for v in views(blueprint([result], []).root_container)]
    plots = [str(n) for n in names if str(n).startswith("y_e")]
    assert plots and all("adapting, MuJoCo red, frozen controller, MuJoCo orange" in n for n in plots), names


def test_the_low_grip_example_picks_the_cases_adapting_made_worse_and_refuses_unknown_ones(tmp_path):
    """examples.switch_at_low_grip: its default cases are those the sweep recorded as more than 0.1 m
    worse adapting than frozen (not those worse by less, nor better); a case the sweep lacks is refused
    by index."""
    from dataclasses import asdict

    from dhp.evaluate.sweep import nominal_case
    from examples.switch_at_low_grip import main, worse_cases

    def case(i, ye):
        return {"case": {"index": i}, "metrics": {"max_abs_ye": ye}}

    doc = {"cases": [case(0, 0.2), case(1, 0.3), case(2, 0.5)],
           "adapting": {"cases": [case(0, 0.31), case(1, 0.39), case(2, 0.2)],
                        "summary": {"cases_worse_by_over_0.1_m": 1, "cases_worse": [0]}}}
    assert worse_cases(doc) == [0]
    assert worse_cases({"cases": doc["cases"]}) == []  # a frozen sweep: nothing to explain
    real = tmp_path / "sweep.json"
    real.write_text(json.dumps({"cases": [{"case": asdict(nominal_case()), "metrics": {}}]}))
    with pytest.raises(SystemExit, match=r"cases \[7\] are not in .*sweep.json \(0-0\)"):
        main(["--run", str(tmp_path), "--bank", str(tmp_path), "--sweep", str(real), "--cases", "7"])


def test_the_low_grip_example_takes_one_perturbation_away_at_a_time():
    """examples.switch_at_low_grip --without: each variant is the case with that one perturbation at the
    nominal car's value and every other as drawn; an unknown one is refused by name."""
    from examples.switch_at_low_grip import without

    case = make_cases(3, seed=4)[2]
    for field, nominal in (("gust", 0.0), ("friction", 1.0), ("cg_shift", 0.0)):
        taken = without(case, field)
        assert getattr(taken, field) == nominal != getattr(case, field)
        assert replace(taken, **{field: getattr(case, field)}) == case
    with pytest.raises(SystemExit, match="unknown perturbation 'grip'; known: mass_scale, cg_shift, friction"):
        without(case, "grip")


def test_the_prediction_example_reads_the_bank_switches_and_scores_its_rule():
    """examples.predict_the_switch: only a bank's switches count (not a library's, not a freeze), with
    the dead time their event measured; the rule switches where the predicted bank beats the predicted
    frozen drive by the margin, and is scored by MuJoCo's adapting drive where it switches, by the
    frozen one where not."""
    import math

    from dhp.evaluate.adapt import MEASURED
    from examples.predict_the_switch import Switched, crash_table, score, switched_cases

    def case(i, events=()):
        return {"case": {"index": i}, "metrics": {}, "adapted": {"events": list(events)}}

    doc = {"cases": [case(0), case(1), case(2)],
           "adapting": {"cases": [
               case(0, [{"kind": "switched", "detail": MEASURED.format(3) + " (0.2 mrad rms): bank/dead_time_2"}]),
               case(1, [{"kind": "switched", "detail": "the library's c.json predicts the car"}]),
               case(2, [{"kind": "frozen", "detail": MEASURED.format(1) + ": below switch_from 3"}])]}}
    (picked,) = switched_cases(doc)
    assert picked[0]["case"]["index"] == 0 and picked[2] == 3
    inf = math.inf
    rows = [Switched("s", 0, 0.7, 3, 0.5, 0.2, 0.25, 0.40, True, True, True),  # switched, MuJoCo 0.15 m worse
            Switched("s", 1, 0.9, 4, inf, 0.3, inf, 0.30, False, True, False),  # switched, rescued
            Switched("s", 2, 0.7, 3, 0.3, 0.6, 0.2, 1.20, True, False, True)]  # switched only with a 0.4 m margin
    assert score(rows, 0.0) == {"switched": 2, "passed": 3, "worse": 1}
    assert score(rows, 0.4) == {"switched": 3, "passed": 2, "worse": 2}
    assert crash_table(rows) == {(True, True): 1, (True, False): 0, (False, True): 0, (False, False): 2}


def test_the_bank_choice_example_scores_every_choice_per_dead_time():
    """examples.bank_choices: a choice names a controller per measured dead time of 3-5 periods; its
    cases pass and are made worse as that controller drove them, the cases no switch touched as their
    sweep drove them; the ranking puts the fewest cases worse first, then the most passing."""
    from examples.bank_choices import ranked, tally

    def m(ye, passed=True):
        return {"max_abs_ye": ye, "passed": passed, "crashed": not passed}

    sweeps = {"s": {"own": {"3": "b2", "4": "b4", "5": "b5"},
                    "rows": [{"index": 1, "dead": 3, "frozen": m(0.3), "adapting": m(0.5),
                              "b2": m(0.5), "b3": m(0.35), "b4": m(1.6, False), "b5": m(0.2)},
                             {"index": 2, "dead": 5, "frozen": m(1.6, False), "adapting": m(0.4),
                              "b2": m(1.6, False), "b3": m(1.55, False), "b4": m(0.6), "b5": m(0.4)}],
                    "others": [{"frozen": m(0.2), "adapting": m(0.4)}, {"frozen": m(0.9), "adapting": m(0.8)}]}}
    assert tally(sweeps, {3: "b2", 4: "b4", 5: "b5"}) == [(4, 2)]  # case 1 and the first other worse
    assert tally(sweeps, {3: "b3", 4: "b2", 5: "b2"}) == [(3, 1)]  # case 2 crashes as frozen does: not worse
    best = ranked(sweeps, ["b2", "b3", "b4", "b5"])
    assert best[0][:2] == (1, 4) and best[0][2][0] in ("b3", "b5") and best[0][2][2] in ("b4", "b5")
    assert [r[0] for r in best] == sorted(r[0] for r in best) and len(best) == 4 ** 3


def test_the_switched_by_car_example_bins_each_bank_switch_by_cg_shift_and_grip():
    """examples.switched_by_car: only bank switches count; each lands in its CG bin (shifts beyond
    the draw in the end bins) and grip class; made worse and better by the sweep's 0.1 m rule, both
    ways, and only the worse ones listed."""
    from dhp.evaluate.adapt import MEASURED
    from examples.switched_by_car import CG_BINS, bins, cg_bin

    assert [cg_bin(s) for s in (-0.5, -0.2, -0.05, 0.0, 0.1, 0.199, 0.2, 0.5)] == [0, 0, 1, 2, 3, 3, 3, 3]

    def case(i, cg, grip, ye, passed=True, switched=None):
        events = [{"kind": "switched", "detail": MEASURED.format(switched) + ": bank/dead_time_2"}] if switched else []
        return {"case": {"index": i, "cg_shift": cg, "friction": grip, "gust": 500.0},
                "metrics": {"max_abs_ye": ye, "passed": passed}, "adapted": {"events": events}}

    frozen = [case(0, 0.15, 0.7, 0.5), case(1, 0.15, 0.7, 1.55, False), case(2, -0.15, 0.9, 0.3),
              case(3, 0.0, 0.7, 0.3)]
    adapting = [case(0, 0.15, 0.7, 0.65, switched=3), case(1, 0.15, 0.7, 0.4, switched=4),
                case(2, -0.15, 0.9, 0.35, switched=3), case(3, 0.0, 0.7, 0.9)]  # 3 not switched: not counted
    table, worse = bins({"s": {"cases": frozen, "adapting": {"cases": adapting}}})
    assert len(table) == 2 * len(CG_BINS) and sum(b.switched for b in table) == 3
    forward_low = next(b for b in table if b.cg == (0.1, 0.2) and b.low_grip)
    assert (forward_low.switched, forward_low.frozen_passed, forward_low.adapting_passed) == (2, 1, 2)
    assert (forward_low.worse, forward_low.better) == (1, 1)
    rear_high = next(b for b in table if b.cg == (-0.2, -0.1) and not b.low_grip)
    assert (rear_high.switched, rear_high.worse, rear_high.better) == (1, 0, 0)
    assert [(w[0], w[1], w[5]) for w in worse] == [("s", 0, 3)]


@pytest.mark.parametrize("example, args", [
    ("switched_by_car", ["MISSING/sweep.json"]),
    ("bank_choices", ["--run", "MISSING", "--drives", "MISSING/drives.json"]),
    ("predict_the_switch", ["--run", "MISSING", "--sweep", "MISSING/sweep.json"]),
    ("switch_at_low_grip", ["--run", "MISSING", "--bank", "MISSING/bank", "--sweep", "MISSING/sweep.json"]),
    ("noise_draws", ["--run", "MISSING", "--sweep", "MISSING/sweep.json"]),
])
def test_the_sweep_examples_answer_a_missing_file_with_its_name(tmp_path, example, args):
    """Run as a user runs them (``python -m examples.NAME``): a missing file ends the example with exit
    status 1 and one line naming the file, no traceback (``examples.command_line``)."""
    import subprocess
    import sys

    missing = str(tmp_path / "nowhere")
    done = subprocess.run([sys.executable, "-m", f"examples.{example}", *[a.replace("MISSING", missing) for a in args]],
                          capture_output=True, text=True, cwd=Path(__file__).parents[1], timeout=300)
    assert done.returncode == 1, done.stderr
    assert done.stderr.startswith("error: ") and missing in done.stderr and "Traceback" not in done.stderr


def test_judged_over_noise_draws_a_case_is_worse_only_on_the_mean():
    """sweep.over_draws: a case is worse on the mean of its draws only where the means differ by more
    than the sweep's 0.1 m, however many single draws are; sweep.noise_draws changes the noise seed
    alone, the first draw being the case itself; case_of reads a result's case back."""
    from dhp.evaluate.sweep import case_of, noise_draws, over_draws

    noisy = over_draws([0.6, 0.9, 0.6], [0.75, 0.75, 0.75])  # worse by > 0.1 on two draws, +0.05 on the mean
    assert noisy["worse_draws"] == 2 and noisy["mean_change"] == pytest.approx(0.05) and not noisy["worse_on_the_mean"]
    assert over_draws([0.6, 0.6], [0.8, 0.65])["worse_on_the_mean"]
    case = make_cases(3, 5)[2]
    assert case_of(json.loads(json.dumps({"case": asdict(case)}))) == case
    draws = noise_draws(case, 3)
    assert draws[0] == case and [c.seed for c in draws] == [case.seed, case.seed + 1, case.seed + 2]
    assert {replace(c, seed=case.seed) for c in draws} == {case}


def test_a_sweep_judges_its_nearly_worse_cases_again_over_noise_draws(tmp_path):
    """judge_over_draws in MuJoCo: the picked cases are those adapting ended more than ``over`` worse;
    draw 0 of each is the sweep's own drive, to the bit, both ways; another draw drives another noise;
    sweep_stage(noise_draws=N) writes the judgement into sweep.json and the summary, and refuses it
    without adapting."""
    from dhp.app.stages import sweep_stage
    from dhp.evaluate.adapt import AdaptConfig
    from dhp.evaluate.sweep import judge_over_draws
    from dhp.learn.fuzzy import TSKController

    ctrl = TSKController.load("tests/data/controller.json")
    cases = [c for c in make_cases(4, 5) if c.sensor_noise > 0.1][:2]
    frozen = run_cases(cases, ctrl, workers=2)
    adapting = run_cases(cases, ctrl, workers=2, adapt=AdaptConfig())
    judged = judge_over_draws(frozen, adapting, ctrl, AdaptConfig(), 2, over=-10.0, workers=2)  # every case
    assert [c["index"] for c in judged["cases"]] == [c.index for c in cases]
    for row, f, a in zip(judged["cases"], frozen, adapting):
        assert row["frozen"][0] == f["metrics"]["max_abs_ye"] and row["adapting"][0] == a["metrics"]["max_abs_ye"]
        assert row["mean_change"] == pytest.approx(np.mean(row["adapting"]) - np.mean(row["frozen"]))
    assert any(row["frozen"][1] != row["frozen"][0] for row in judged["cases"])  # the noise moved a drive
    assert judge_over_draws(frozen, adapting, ctrl, AdaptConfig(), 2, over=10.0)["cases"] == []
    with pytest.raises(ValueError, match=r"noise draws must be an integer in \[2, 100\], got 1"):
        judge_over_draws(frozen, adapting, ctrl, AdaptConfig(), 1)
    with pytest.raises(ValueError, match="noise_draws=3 judges adapting against frozen over noise draws: it needs"):
        sweep_stage(ctrl, tmp_path, 2, noise_draws=3)
    with pytest.raises(ValueError, match=r"noise draws must be an integer in \[2, 100\], got 1"):
        sweep_stage(ctrl, tmp_path, 2, adapt=True, noise_draws=1)  # refused up front: nothing written
    assert not (tmp_path / "sweep.json").exists()
    _, summary = sweep_stage(ctrl, tmp_path, 2, seed=5, workers=2, adapt=True, noise_draws=2)
    doc = json.loads((tmp_path / "sweep.json").read_text())
    over = summary["adapting"]["over_noise_draws"]
    picked = [f["case"]["index"] for f, a in zip(doc["cases"], doc["adapting"]["cases"])
              if a["metrics"]["max_abs_ye"] - f["metrics"]["max_abs_ye"] > 0.03]
    assert [c["index"] for c in doc["adapting"]["noise_draws"]["cases"]] == picked
    assert over["draws"] == 2 and over["judged"] == len(picked)
    assert over == doc["adapting"]["summary"]["over_noise_draws"]
