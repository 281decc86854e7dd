"""Any controller through the transfer harness (``dhp.evaluate.policies``, ``validate --policy``)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import tasks
from dhp.evaluate.baselines import ScheduledLQR
from dhp.evaluate.policies import ObservationPolicy, resolve
from dhp.evaluate.validate import validate
from dhp.learn.fuzzy import TSKController
from dhp.surrogate.bicycle import BicycleParams

ROOT = Path(__file__).resolve().parent.parent


def test_the_baselines_are_known_by_name():
    assert isinstance(resolve("lqr", BicycleParams()), ScheduledLQR)
    assert isinstance(resolve("untuned", BicycleParams()), TSKController)


def test_a_factory_of_ones_own_drives_both_plants_with_the_same_metrics():
    policy = resolve("examples.pure_pursuit:make", BicycleParams())
    assert isinstance(policy, ObservationPolicy)
    seen = []
    inner = policy._act
    policy._act = lambda obs: seen.append(sorted(obs)) or inner(obs)
    (result,) = validate(policy, [tasks.road("s_curve_04")])
    for plant in ("mujoco", "surrogate"):
        m = result.metrics[plant]
        assert m["status"] == "finished" and m["max_abs_ye"] < 0.5 and np.isfinite(m["cost"])
    assert ["lateral_acceleration", "pose", "progress", "road", "state"] in seen  # MuJoCo: the whole observation
    assert ["road", "state"] in seen  # the surrogate: R and the road


def test_a_policy_returning_nonsense_is_stopped_by_name():
    bad = ObservationPolicy(lambda obs: [np.nan, 0.0], BicycleParams(), "mine:bad")
    with pytest.raises(ValueError, match="policy mine:bad: act\\(\\) must return 2 finite numbers"):
        bad.act({"state": np.zeros(7), "road": np.zeros(5)})


@pytest.mark.parametrize("spec, words", [
    ("nope", "expected one of lqr, untuned or package.module:factory"),
    ("no_such_module:make", "cannot import 'no_such_module'"),
    ("examples.pure_pursuit:nothing", "has no callable 'nothing'"),
    ("json:dumps", "the factory raised TypeError"),
    ("math:pi", "has no callable 'pi'"),
])
def test_bad_policy_specs_are_one_line_naming_them(spec, words):
    with pytest.raises(ValueError) as e:
        resolve(spec, BicycleParams())
    assert str(e.value).startswith(f"--policy {spec!r}: ") and words in str(e.value)


def test_validate_takes_exactly_one_controller(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "dhp", "validate", "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 2 and "exactly one of --controller FILE and --policy NAME" in proc.stdout
    assert not (tmp_path / "x").exists()
