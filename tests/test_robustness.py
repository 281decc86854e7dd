"""Sweep over perturbed cars, faults that must end cleanly, and property tests over inputs."""

import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dhp.evaluate.sweep import make_cases, nominal_case, run_case, run_cases, summarise
from dhp.learn.fuzzy import TSKController, prestructure
from dhp.learn.train import DHPConfig
from dhp.learn.tune import TuneConfig
from dhp.surrogate.bicycle import BicycleParams
from tasks.car import build_model
from tasks.track import Track


@pytest.fixture(scope="module")
def controller():
    ctrl = prestructure(0.0139, 0.0074)
    ctrl.gains[:, 1], ctrl.gains[:, 2], ctrl.gains[:, 4] = -0.1, -1.2, -0.01
    return ctrl


def test_cases_are_seeded_and_span_the_ranges():
    a, b = make_cases(40, seed=5), make_cases(40, seed=5)
    assert a == b and make_cases(40, seed=6) != a
    assert a[0].mass_scale == 1.0 and a[0].gust == 0.0  # case 0 is the nominal car
    mass = [c.mass_scale for c in a[1:]]
    assert min(mass) >= 0.8 and max(mass) <= 1.2
    assert all(0.6 <= c.friction <= 1.1 and 0 <= c.steer_delay <= 0.1 for c in a)


def test_perturbations_act_on_the_car(controller):
    base = run_case(nominal_case("s_curve_04"), controller.to_dict())["metrics"]
    gusty = run_case(replace(nominal_case("s_curve_04"), gust=1500.0), controller.to_dict())["metrics"]
    delayed = run_case(replace(nominal_case("s_curve_04"), steer_delay=0.1), controller.to_dict())["metrics"]
    assert gusty["max_abs_ye"] > base["max_abs_ye"] + 0.05
    assert delayed["max_abs_ye"] != base["max_abs_ye"]
    heavy = build_model(Track.from_segments([(10.0, 0.0)]), mass_scale=1.2).find("body", "chassis").inertial
    assert heavy.mass == pytest.approx(586.0 * 1.2)


def test_parallel_sweep_matches_serial_runs(controller):
    cases = make_cases(3, seed=1)
    parallel = run_cases(cases, controller, workers=2)
    serial = [run_case(c, controller.to_dict()) for c in cases]
    assert [p["metrics"] for p in parallel] == [s["metrics"] for s in serial]
    summary = summarise(parallel)
    assert summary["cases"] == 3 and 0.0 <= summary["pass_rate"] <= 1.0
    assert summary["worst_max_abs_ye"] == max(s["metrics"]["max_abs_ye"] for s in serial)


def test_a_ray_address_without_ray_is_a_clear_error(controller):
    try:
        import ray  # noqa: F401
        pytest.skip("ray is installed here")
    except ImportError:
        pass
    with pytest.raises(ValueError, match="ray is not installed"):
        run_cases(make_cases(1), controller, ray_address="ray://nowhere:10001")


def _dhpcar(*args, **kw):
    return subprocess.run([sys.executable, "-m", "dhp", *args], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "COLUMNS": "200"}, **kw)


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_a_read_only_log_directory_is_a_clear_error(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    proc = _dhpcar("tune", "--quick", "--out", str(ro / "run"))
    assert proc.returncode == 2 and "Permission denied" in proc.stdout


def test_an_unwritable_output_path_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    proc = _dhpcar("tune", "--quick", "--out", str(blocker / "run"))
    assert proc.returncode == 2 and "error:" in proc.stdout and "Traceback" not in proc.stdout + proc.stderr


def test_ctrl_c_stops_a_run_cleanly_and_a_rerun_completes(tmp_path, monkeypatch):
    """Ctrl-C in the middle of training: Python turns SIGINT into KeyboardInterrupt in the
    main thread, which is what ``_thread.interrupt_main`` does here, once training is 10 %
    done (in process: a subprocess with a timed SIGINT raced the first imports in a new venv).
    It interrupts at every progress update from then on, not once: a KeyboardInterrupt that
    lands in a finaliser run by the garbage collector is dropped by Python ("Exception
    ignored"), our likeliest reading of why the single interrupt failed in full test sessions
    (busy with earlier tests' garbage) and never alone."""
    import _thread
    from contextlib import contextmanager

    from typer.testing import CliRunner

    import dhp.app.cli as cli

    real_bar = cli.progress_bar

    @contextmanager
    def interrupting_bar(description):
        with real_bar(description) as update:
            def hook(fraction):
                update(fraction)
                if fraction > 0.1:  # again at every update: a KeyboardInterrupt that lands in a
                    _thread.interrupt_main()  # finaliser run by the GC is dropped ("Exception ignored")

            yield hook

    out = tmp_path / "run"
    monkeypatch.setattr(cli, "progress_bar", interrupting_bar)
    result = CliRunner().invoke(cli.app, ["tune", "--out", str(out), "--passes", "20"])
    assert result.exit_code == 130, result.output
    assert "interrupted" in result.output and "Traceback" not in result.output
    assert not (out / "controller.json").exists()  # nothing half-written
    assert not list(out.glob(".*tmp")) if out.exists() else True
    monkeypatch.setattr(cli, "progress_bar", real_bar)
    again = CliRunner().invoke(cli.app, ["tune", "--quick", "--out", str(out)])
    assert again.exit_code == 0, again.output
    assert (out / "controller.json").is_file()


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=60, deadline=None)
@given(mass=finite, l_f=finite, drag=finite, cg=finite)
def test_bicycle_params_either_construct_or_refuse_clearly(mass, l_f, drag, cg):
    try:
        p = BicycleParams(mass=mass, l_f=l_f, drag=drag, cg_height=cg)
    except ValueError as e:
        assert any(name in str(e) for name in ("mass", "l_f", "drag", "cg_height", "yaw_inertia"))
    else:
        assert BicycleParams.from_dict(json.loads(json.dumps(p.to_dict()))) == p


@settings(max_examples=60, deadline=None)
@given(gamma=finite, critic_lr=finite, actor_lr=finite)
def test_training_configs_either_construct_or_refuse_clearly(gamma, critic_lr, actor_lr):
    try:
        cfg = DHPConfig(gamma=gamma, critic_lr=critic_lr, actor_lr=actor_lr)
    except ValueError as e:
        assert any(name in str(e) for name in ("gamma", "critic_lr", "actor_lr"))
    else:
        assert TuneConfig(dhp=cfg).to_dict()["dhp"]["gamma"] == gamma


json_values = st.recursive(
    st.none() | st.booleans() | finite | st.text(max_size=5),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=5), kids, max_size=4),
    max_leaves=20,
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=st.dictionaries(st.sampled_from(["kind", "gains", "sigma_rho", "sigma_v", "metadata", "x"]), json_values))
def test_controller_files_either_load_or_refuse_clearly(tmp_path, doc):
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    try:
        ctrl = TSKController.load(path)
    except ValueError as e:
        assert str(path) in str(e)
    else:
        assert ctrl.gains.shape == (25, 6) and np.all(np.isfinite(ctrl.gains))


@settings(max_examples=30, deadline=None)
@given(n=st.integers(-5, 3))
def test_case_counts_either_make_cases_or_refuse(n):
    if n < 1:
        with pytest.raises(ValueError, match="number of cases"):
            make_cases(n)
    else:
        assert len(make_cases(n)) == n
