"""The testbed's cars (tasks.vehicles): each compiles to the numbers it states, rests on its
springs at its static loads, steers like a car of its size, and goes through every stage."""

import json
import math

import mujoco
import numpy as np
import pytest
from conftest import dhpcar_in_process
from dm_control import mjcf

import tasks
from dhp.surrogate.bicycle import BicycleParams, nominal_params
from tasks import vehicles
from tasks.car import CAR_XML, Physics, build_model
from tasks.driver import SpeedHold
from tasks.track import Track
from tasks.vehicles import PAPER, SEDAN, SUV, VEHICLES, Vehicle

STRAIGHT = Track.from_segments([(3000.0, 0.0)])


def yaw_inertia(physics) -> float:
    m, d = physics.model.ptr, mujoco.MjData(physics.model.ptr)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return float(M[5, 5])  # the free joint's yaw, about the chassis origin (the car's centre of mass)


@pytest.fixture(scope="module", params=sorted(VEHICLES))
def car(request):
    v = VEHICLES[request.param]
    return v, Physics.build(STRAIGHT, vehicle=v)


def test_registered_cars_are_the_paper_car_and_two_larger_ones():
    assert PAPER.mass == 650.0 and SEDAN.mass == 1500.0 and SUV.mass == 2100.0
    assert SUV.cg_height > SEDAN.cg_height > PAPER.cg_height


def test_compiled_car_has_the_stated_mass_axles_and_yaw_inertia(car):
    v, physics = car
    assert physics.total_mass == pytest.approx(v.mass, rel=1e-12)
    assert physics.wheelbase == pytest.approx(v.wheelbase, rel=1e-12)
    assert physics.l_front == pytest.approx(v.l_f, abs=1e-9)
    assert physics.track_width == pytest.approx(v.track_width, rel=1e-12)
    assert physics.wheel_radius == pytest.approx(v.wheel_radius, rel=1e-12)
    # The paper's file states its own inertia (1016 kg m^2 against m l_f l_b = 1015.6).
    assert yaw_inertia(physics) == pytest.approx(v.yaw_inertia, rel=1e-9 if v != PAPER else 1e-3)


def test_car_rests_on_its_springs_at_its_static_loads(car):
    v, physics = car
    front, rear = v.axle_loads()
    np.testing.assert_allclose(physics.wheel_loads(), [front / 2, front / 2, rear / 2, rear / 2], rtol=2e-3)
    m = physics.model.ptr
    susp = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"susp_{w}")] for w in ("fl", "fr", "rl",
                                                                                                    "rr")]
    assert np.max(np.abs(physics._rest_qpos[susp])) < 1e-3  # the preload puts the static ride at qpos = 0


def test_tyres_are_the_paper_curves_at_the_cars_corner_loads(car):
    v, physics = car
    front, rear = v.axle_loads()
    assert physics.front_tyre.nominal_load == pytest.approx(front / 2, rel=1e-3)
    assert physics.rear_tyre.nominal_load == pytest.approx(rear / 2, rel=1e-3)
    assert physics.front_tyre.lateral == tasks.tyre.FRONT.lateral
    assert physics.drag_coefficient == v.drag_coefficient


def test_paper_car_derived_from_its_numbers_reproduces_the_file():
    """PAPER states mjcf/car.xml's car: applying it to the file changes no compiled number by more than 1 %."""
    file_root, derived = mjcf.from_path(str(CAR_XML)), mjcf.from_path(str(CAR_XML))
    PAPER.apply(derived)
    a, b = (mujoco.MjModel.from_xml_string(r.to_xml_string(), r.get_assets()) for r in (file_root, derived))
    for field in ("body_mass", "body_pos", "body_ipos", "jnt_stiffness", "dof_damping", "dof_armature", "qpos_spring",
                  "actuator_gainprm", "actuator_biasprm", "geom_size"):
        np.testing.assert_allclose(getattr(b, field), getattr(a, field), rtol=0.01, atol=1e-3, err_msg=field)
    np.testing.assert_allclose(b.body_inertia[1, 2], a.body_inertia[1, 2], rtol=0.01)  # the chassis' yaw inertia


def steady_turn(vehicle, delta: float, seconds: float, speed: float = 25.0):
    """The car after ``seconds`` at a fixed steering angle, its speed held."""
    physics = Physics.build(STRAIGHT, vehicle=vehicle)
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, speed)
    hold = SpeedHold()
    for _ in range(int(round(seconds / 0.02))):
        physics.set_command(delta, hold(speed, physics.speed()))
        physics.step(10)
    return physics


def test_anti_roll_bars_reduce_body_roll_in_a_turn():
    def roll(v):
        physics = steady_turn(v, 0.025, 4.0)
        xmat = physics.named.data.xmat["chassis"].reshape(3, 3)
        return abs(math.asin(xmat[2, 1])), physics.speed() * physics.yaw_rate()

    with_bars, lat = roll(SUV)
    without, lat_without = roll(Vehicle(**{**SUV.to_dict(), "name": "suv_no_bars", "roll_stiffness": 0.0}))
    assert lat > 3.0 and lat_without > 3.0  # a real turn
    assert with_bars < 0.75 * without


@pytest.mark.parametrize("name", ["sedan", "suv"])
def test_larger_cars_steer_like_cars_of_their_size(name):
    """With tyres sized to their loads, a small steering angle turns a heavier car about as
    hard as the paper car (the same cornering stiffness per unit load): within 25 %."""
    def yaw_gain(v):
        return steady_turn(v, 0.01, 5.0).yaw_rate() / 0.01

    ref, other = yaw_gain(PAPER), yaw_gain(VEHICLES[name])
    assert other == pytest.approx(ref, rel=0.25)
    assert other < ref  # longer wheelbase, more understeer from the load-sensitive tyres


def test_tasks_load_takes_a_vehicle_by_name_or_object():
    env = tasks.load("s_curve_01", vehicle="sedan")
    assert env.physics.total_mass == pytest.approx(1500.0)
    assert env.physics.vehicle == SEDAN
    env = tasks.load("drive", track=STRAIGHT, speed=20.0, vehicle=SUV)
    ts = env.reset()
    assert ts.observation["state"][1] == pytest.approx(20.0, abs=0.05)


def test_a_vehicle_file_round_trips_and_bad_values_are_named(tmp_path):
    path = tmp_path / "my_car.json"
    path.write_text(json.dumps({**SEDAN.to_dict(), "name": "my_car", "mass": 1300.0}))
    mine = vehicles.vehicle(str(path))
    assert mine.mass == 1300.0 and mine.name == "my_car"
    assert Physics.build(STRAIGHT, vehicle=str(path)).total_mass == pytest.approx(1300.0)
    path.write_text(json.dumps({**SEDAN.to_dict(), "mass": -3}))
    with pytest.raises(ValueError, match=r"mass must be a number in \[100.0, 5000.0\], got -3"):
        vehicles.vehicle(str(path))
    path.write_text(json.dumps({**SEDAN.to_dict(), "wings": 2}))
    with pytest.raises(ValueError, match=r"my_car.json: unknown vehicle fields \['wings'\]"):
        vehicles.vehicle(str(path))
    with pytest.raises(ValueError, match="unknown vehicle 'truck'; known: paper, sedan, suv"):
        vehicles.vehicle("truck")
    with pytest.raises(ValueError, match="cg_height 0.3 m must be above the wheel radius 0.32 m"):
        Vehicle(**{**SEDAN.to_dict(), "cg_height": 0.3})


def test_nominal_surrogate_of_each_car():
    assert nominal_params(PAPER) == BicycleParams()
    p = nominal_params(SUV)
    front, rear = SUV.axle_loads()
    assert (p.mass, p.l_f, p.l_b, p.yaw_inertia) == (SUV.mass, SUV.l_f, SUV.l_b, SUV.yaw_inertia)
    assert p.front.D == pytest.approx(front) and p.rear.D == pytest.approx(rear)
    assert p.front.B == BicycleParams().front.B  # the same curves per unit load


def test_build_model_refuses_an_unknown_vehicle():
    with pytest.raises(ValueError, match="unknown vehicle 'bus'"):
        build_model(vehicle="bus")


# -- every stage, end to end, on another car ---------------------------------------------------


def _dhpcar(*args):
    proc = dhpcar_in_process(*args)
    assert proc.returncode == 0, proc.stdout[-3000:]
    return proc.stdout


def _chassis_half_sizes(rrd, entity_prefix):
    import rerun.chunk as rc

    for c in rc.RrdReader(str(rrd)).stream().to_chunks():
        path = str(c.entity_path)
        if path.startswith(entity_prefix) and path.endswith("/mujoco/chassis/geom_0"):
            batch = c.to_record_batch()
            if "Boxes3D:half_sizes" in batch.schema.names:
                return np.array(batch.column("Boxes3D:half_sizes").to_pylist()[0][0])
    raise AssertionError(f"no chassis box under {entity_prefix} in {rrd}")


@pytest.fixture(scope="module")
def suv_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("suv")
    _dhpcar("run", "--quick", "--no-video", "--vehicle", "suv", "--out", str(out))
    return out


def test_run_on_another_car_identifies_tunes_and_validates_that_car(suv_run):
    surrogate = json.loads((suv_run / "surrogate.json").read_text())
    assert surrogate["provenance"]["vehicle"] == SUV.to_dict()
    assert surrogate["params"]["mass"] == SUV.mass and surrogate["params"]["l_f"] == pytest.approx(SUV.l_f)
    # The fit moved the tyre peaks from the SUV's own static loads, not the paper car's.
    assert surrogate["params"]["front"]["D"] > 2.0 * 650 * 9.81 / 2
    controller = json.loads((suv_run / "controller.json").read_text())
    assert controller["metadata"]["trained_on"]["vehicle"]["name"] == "suv"
    metrics = json.loads((suv_run / "metrics.json").read_text())
    assert metrics["vehicle"]["name"] == "suv"
    assert json.loads((suv_run / "config.json").read_text())["vehicle"]["name"] == "suv"
    assert len(metrics["validation"]) > 0  # a --quick tuning is a smoke run: no quality asked of it
    # The recording draws the SUV's body (4.9 m long), not the paper car's (4 m).
    np.testing.assert_allclose(_chassis_half_sizes(suv_run / "run.rrd", "/world/")[:2],
                               [SUV.body_size[0] / 2, SUV.body_size[1] / 2])


def test_validate_compare_and_sweep_drive_the_controllers_car_or_the_one_asked(suv_run, tmp_path):
    ctrl = str(suv_run / "controller.json")
    _dhpcar("validate", "--controller", ctrl, "--road", "examples/roads/hairpin.json", "--no-video",
            "--out", str(tmp_path / "own"))
    assert json.loads((tmp_path / "own" / "metrics.json").read_text())["vehicle"]["name"] == "suv"
    _dhpcar("validate", "--controller", ctrl, "--road", "examples/roads/hairpin.json", "--no-video",
            "--vehicle", "sedan", "--out", str(tmp_path / "sedan"))
    sedan = json.loads((tmp_path / "sedan" / "metrics.json").read_text())
    assert sedan["vehicle"]["name"] == "sedan"
    _dhpcar("compare", "--run", str(suv_run), "--road", "s_curve_04", "--no-optimal", "--out",
            str(tmp_path / "comparison.json"))
    assert json.loads((tmp_path / "comparison.json").read_text())["vehicle"]["name"] == "suv"
    _dhpcar("sweep", "--run", str(suv_run), "--cases", "2", "--road", "examples/roads/hairpin.json",
            "--workers", "1")
    sweep = json.loads((suv_run / "sweep.json").read_text())
    assert sweep["vehicle"]["name"] == "suv"
    assert {c["case"]["road"] for c in sweep["cases"]} == {"hairpin"}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sedan", "suv"])
def test_pipeline_meets_its_own_criteria_on_each_new_car(name, tmp_path):
    """The issue's bar for a new car: identify, tune and validate on it, then no crash and
    max |y_e| <= 0.5 m in MuJoCo on every training curve (about 2.5 min per car)."""
    _dhpcar("run", "--no-video", "--vehicle", name, "--out", str(tmp_path / name))
    metrics = json.loads((tmp_path / name / "metrics.json").read_text())
    training = {road: m for road, m in metrics["validation"].items() if road.startswith("s_curve_")}
    assert len(training) == 10
    for road, m in training.items():
        assert not m["mujoco"]["crashed"], road
        assert m["mujoco"]["max_abs_ye"] <= 0.5, (road, m["mujoco"]["max_abs_ye"])


def test_the_example_vehicle_file_builds_a_car_that_drives():
    car = vehicles.vehicle("examples/vehicles/hatchback.json")
    env = tasks.load("s_curve_04", vehicle=car)
    ts = env.reset()
    for _ in range(50):
        ts = env.step(np.array([0.0, 0.01]))
    assert env.physics.total_mass == pytest.approx(1150.0)
    assert ts.observation["state"][1] == pytest.approx(30.0, abs=1.0) and env.task.status == "running"


def test_a_replayed_configuration_brings_its_car(tmp_path):
    """`run --config` reads the car from config.json (a bad one is refused naming the file and the
    field, before any work)."""
    from typer.testing import CliRunner

    import dhp.app.cli as cli

    config = tmp_path / "config.json"
    config.write_text(json.dumps({"tyres": "magic_formula", "quick": True, "vehicle": {**SUV.to_dict(), "mass": 9e9}}))
    result = CliRunner().invoke(cli.app, ["run", "--config", str(config), "--out", str(tmp_path / "run")])
    assert result.exit_code == 2
    assert "config.json: vehicle: vehicle suv: mass must be a number in [100.0, 5000.0]" in result.output
    assert not (tmp_path / "run").exists()
