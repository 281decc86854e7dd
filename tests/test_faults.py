"""Faults that must end cleanly (unwritable paths, Ctrl-C) and property tests over user inputs."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dhp.learn.fuzzy import TSKController
from dhp.learn.train import DHPConfig
from dhp.learn.tune import TuneConfig
from dhp.surrogate.bicycle import BicycleParams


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


def test_ctrl_c_stops_a_run_cleanly_and_a_rerun_completes(tmp_path, monkeypatch, interrupt_stage):
    """Ctrl-C in the middle of training (``conftest.interrupt_stage``), then the same command again."""
    from typer.testing import CliRunner

    import dhp.app.cli as cli

    out = tmp_path / "run"
    real_bar = cli.progress_bar
    interrupt_stage("tune")
    result = CliRunner().invoke(cli.app, ["tune", "--out", str(out), "--passes", "5"])
    assert result.exit_code == 130, result.output
    assert "interrupted" in result.output and "Traceback" not in result.output
    left = sorted(p.name for p in out.rglob("*")) if out.exists() else []
    assert left == []  # nothing written, not even a temp file
    monkeypatch.setattr(cli, "progress_bar", real_bar)
    again = CliRunner().invoke(cli.app, ["tune", "--out", str(out), "--passes", "0.5", "--set", "attempts=1",
                                         "--set", "candidates=1"])  # a short tuning: that it completes is the point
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
