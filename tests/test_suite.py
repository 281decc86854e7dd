"""The tagged task registry (``tasks.suite``): every named road loads by name, tags list them in order."""

import pytest

import tasks
from tasks.curves import HELD_OUT_ROADS, TRAINING_CURVES


def test_tags_list_their_roads_in_registration_order():
    assert [r.name for r in tasks.roads("training")] == [c.name for c in TRAINING_CURVES]
    assert [r.name for r in tasks.roads("held_out")] == [r.name for r in HELD_OUT_ROADS]
    assert set(tasks.SUITE.tags()) == {"training", "held_out", "evaluation"}


def test_every_registered_road_loads_by_name_with_its_own_road_and_speed():
    for spec in [*tasks.roads("training"), *tasks.roads("held_out")]:
        assert tasks.road(spec.name) is spec
    env = tasks.load("held_right_r120_v22")
    assert env.task.speed == 22.0 and env.task.track is tasks.road("held_right_r120_v22").track


def test_unknown_names_and_tags_are_refused_with_what_is_known():
    with pytest.raises(ValueError, match="unknown road tag.*known"):
        tasks.roads("nope")
    with pytest.raises(ValueError, match="known roads: s_curve_01"):
        tasks.road("nope")
    with pytest.raises(ValueError, match="fixes its own speed"):
        tasks.load("held_multi_curve_v30", speed=20.0)


def test_the_light_modules_import_without_mujoco():
    """The surrogate's side of the contract (roads, guidance, costs, the interface) does not load MuJoCo."""
    import subprocess
    import sys

    code = ("import sys, tasks.interface, tasks.guidance, tasks.cost, tasks.suite, dhp.surrogate.bicycle, "
            "dhp.learn.tune; print(any(m == 'mujoco' or m.startswith('dm_control.mujoco') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
