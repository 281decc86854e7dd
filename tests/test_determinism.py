"""Same seed, same machine and versions: bit-identical training, metrics and recordings."""

import shutil
import subprocess

import numpy as np

import tasks
from dhp.app.record import record_run
from dhp.evaluate.validate import validate
from dhp.learn.tune import TuneConfig, tune
from dhp.surrogate.bicycle import BicycleParams


def test_same_seed_gives_bit_identical_tuning_validation_and_recording(tmp_path):
    a, b = (tune(BicycleParams(), TuneConfig(passes=0.5, seed=3)) for _ in range(2))
    np.testing.assert_array_equal(a.controller.gains, b.controller.gains)
    np.testing.assert_array_equal(a.critic.weights, b.critic.weights)
    road = [tasks.TRAINING_CURVES[4]]
    ra, rb = validate(a.controller, road), validate(b.controller, road)
    assert ra[0].metrics == rb[0].metrics
    np.testing.assert_array_equal(ra[0].mujoco.state, rb[0].mujoco.state)
    paths = []
    for name, res in (("a", ra), ("b", rb)):
        (tmp_path / name).mkdir()
        paths.append(record_run(tmp_path / name / "run.rrd", res, a.controller))
    assert all(p.stat().st_size > 0 for p in paths)
    # `rrd compare` compares the logged data (the recording ids differ: a and b).
    check = subprocess.run([shutil.which("rerun"), "rrd", "compare", str(paths[0]), str(paths[1])],
                           capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stdout + check.stderr
    c = tune(BicycleParams(), TuneConfig(passes=0.5, seed=4))
    assert not np.array_equal(c.controller.gains, a.controller.gains)  # the seed matters
