"""The MuJoCo car against closed forms, in both tyre modes."""

import logging
import math

import mujoco
import numpy as np
import pytest
from conftest import drive_open_loop

from tasks.car import DRAG_COEFFICIENT, NAMES, STEER_RATE, PhysicsError

G = 9.81


def test_every_named_element_used_by_code_exists(physics):
    kinds = {"body": mujoco.mjtObj.mjOBJ_BODY, "joint": mujoco.mjtObj.mjOBJ_JOINT,
             "geom": mujoco.mjtObj.mjOBJ_GEOM, "site": mujoco.mjtObj.mjOBJ_SITE,
             "camera": mujoco.mjtObj.mjOBJ_CAMERA, "actuator": mujoco.mjtObj.mjOBJ_ACTUATOR,
             "sensor": mujoco.mjtObj.mjOBJ_SENSOR}
    missing = [(k, n) for k, names in NAMES.items() for n in names
               if mujoco.mj_name2id(physics.model.ptr, kinds[k], n) < 0]
    assert not missing


def test_mass_geometry_and_yaw_inertia(physics):
    m = physics.model
    assert physics.total_mass == pytest.approx(650.0)
    assert physics.wheelbase == pytest.approx(2.5) and physics.l_front == pytest.approx(1.25)
    # Yaw inertia of the whole car about its CG, from every body's mass and inertia.
    d = mujoco.MjData(m.ptr)
    mujoco.mj_forward(m.ptr, d)
    bodies = range(1, m.nbody)
    com = sum(m.body_mass[b] * d.xipos[b] for b in bodies) / physics.total_mass
    izz = 0.0
    for b in bodies:
        rot = d.ximat[b].reshape(3, 3)
        izz += (rot @ np.diag(m.body_inertia[b]) @ rot.T)[2, 2]
        izz += m.body_mass[b] * np.sum((d.xipos[b, :2] - com[:2]) ** 2)
    assert abs(com[0]) < 1e-9 and abs(com[1]) < 1e-9  # CG at the geometric centre
    assert izz == pytest.approx(650.0 * 1.25 * 1.25, rel=0.02)


def test_static_loads_carry_the_weight(physics):
    loads = physics._rest_loads
    assert loads.sum() == pytest.approx(650.0 * G, rel=1e-3)
    assert loads[:2] == pytest.approx(loads[2:], rel=0.02)  # CG at the centre


def test_parked_car_neither_creeps_nor_jitters(physics):
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 0.0)
    start = physics.position()
    speeds = drive_open_loop(physics, 4.0, record=lambda p: p.speed())
    assert np.all(np.isfinite(speeds))
    assert np.linalg.norm(physics.position()[:2] - start[:2]) < 1e-3
    assert speeds[-50:].max() < 1e-3


def test_constant_steering_settles_on_a_circle_with_rho_equal_v_over_r(physics):
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 20.0)
    drive_open_loop(physics, 8.0, delta=0.01, hold_speed=20.0)
    rows = drive_open_loop(physics, 6.0, delta=0.01, hold_speed=20.0,
                           record=lambda p: (*p.position()[:2], p.speed(), p.yaw_rate()))
    x, y, v, rho = rows.T
    # Algebraic circle fit: x^2 + y^2 + a x + b y + c = 0.
    a, b, c = np.linalg.lstsq(np.c_[x, y, np.ones_like(x)], -(x ** 2 + y ** 2), rcond=None)[0]
    radius = math.sqrt(a * a / 4 + b * b / 4 - c)
    assert np.ptp(v) < 0.1 and np.ptp(rho) < 1e-3  # steady
    assert v.mean() / rho.mean() == pytest.approx(radius, rel=0.005)


def test_coasting_from_40_decelerates_as_drag_and_rolling_resistance_predict(physics):
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 40.0)
    t_end = 10.0
    v = drive_open_loop(physics, t_end, kappa=0.0, record=lambda p: p.speed())
    # m_eff dv/dt = -c v^2 - f_r m g; free-spinning wheels add I/r^2 each to m_eff
    # (contact mode); with the magic formula the servos carry the wheel inertia.
    m = physics.total_mass
    free = 4 if physics.tyres == "contact" else 0
    m_eff = m + free * physics.model.body_inertia[physics._wheel_body[0], 1] / physics.wheel_radius ** 2
    c = DRAG_COEFFICIENT
    f_r = physics.front_tyre.rolling_resistance
    a = math.sqrt(f_r * m * G / c)
    expected = a * math.tan(math.atan(40.0 / a) - c * a / m_eff * t_end)
    assert v[-1] == pytest.approx(expected, rel=0.01)
    assert expected < 40.0 - 5.0  # the check is not vacuous: the car slowed a lot


def test_from_standstill_to_45_and_full_braking_back_to_rest_without_warnings(physics):
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 0.0)
    for _ in range(30 * 50):  # full traction until 45 m/s (no engine power limit is modelled)
        physics.set_command(0.0, 0.15)
        physics.step(10)
        if physics.speed() > 45.0:
            break
    assert physics.speed() > 45.0
    # Locked front wheels (the paper's car brakes at the front only): ~0.3 g.
    v = drive_open_loop(physics, 25.0, kappa=-1.0, record=lambda p: p.speed())
    assert v[-1] < 0.1
    assert abs(physics.position()[1]) < 0.5  # braked straight
    assert not physics.data.warning.number.any()


def test_sharp_turn_at_40_saturates_the_tyres_without_warnings(physics):
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 40.0)
    # Horizontal acceleration of the CG from its velocity over 0.1 s: MuJoCo's
    # friction constraint (contact mode) makes the instantaneous accelerometer
    # chatter while the tyres stick and slip.
    vel = drive_open_loop(physics, 3.0, delta=0.15, kappa=0.0, record=lambda p: p.velocity()[:2])
    acc = np.linalg.norm(vel[5:] - vel[:-5], axis=1) / 0.1
    assert np.all(np.isfinite(acc))
    assert 0.6 * G < acc.max() < 1.1 * G  # at the friction limit, not beyond it
    assert not physics.data.warning.number.any()


def test_ackermann_turns_the_inner_wheel_more_about_one_centre(physics):
    left, right = physics.ackermann(0.1)
    assert left > 0.1 > right > 0
    base, t = physics.wheelbase, physics.track_width
    # Both axles point at the same centre on the rear axle line.
    assert base / math.tan(left) + t / 2 == pytest.approx(base / math.tan(right) - t / 2)
    assert physics.ackermann(-0.1) == pytest.approx((-right, -left))


def test_steering_is_rate_limited(physics):
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 20.0)
    drive_open_loop(physics, 0.1, delta=0.3, kappa=0.0)
    assert physics._steer_target == pytest.approx(STEER_RATE * 0.1, rel=1e-6)
    assert physics.steering_angles().max() < STEER_RATE * 0.1 + 0.02


def test_non_finite_commands_never_reach_mujoco(physics):
    before = physics.command()
    with pytest.raises(ValueError, match="finite"):
        physics.set_command(float("nan"), 0.0)
    assert physics.command() == before
    assert np.all(np.isfinite(physics.data.ctrl))


def test_a_divergence_raises_instead_of_resetting_silently(physics, caplog):
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 20.0)
    physics.data.qvel[0] = 1e12
    with pytest.raises(PhysicsError, match="BADQVEL|BADQACC"):
        physics.step(10)
    with physics.reset_context():  # inside dm_control's suppress_physics_errors it is logged instead, as there
        physics.place(0.0, 0.0, 0.0, 20.0)
    physics.data.qvel[0] = 1e12
    with physics.suppress_physics_errors(), caplog.at_level(logging.WARNING):
        physics.step(10)
    assert "Physics state is invalid" in caplog.text and "BAD" in caplog.text


def test_a_snapshot_restores_the_whole_plant_so_a_replay_repeats(physics):
    """Up to the constraint solver's warm start, which a snapshot does not hold (1e-13 here)."""
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 25.0)
    drive_open_loop(physics, 1.0, delta=0.02, hold_speed=25.0)
    snap = physics.snapshot()
    physics.set_command(0.05, 0.02)
    physics.step(20)
    first = physics.get_state().copy(), physics.wheel_loads()
    drive_open_loop(physics, 0.5, delta=-0.1)  # wander off
    physics.restore(snap)
    physics.set_command(0.05, 0.02)
    physics.step(20)
    np.testing.assert_allclose(physics.get_state(), first[0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(physics.wheel_loads(), first[1], rtol=1e-9)


@pytest.mark.parametrize("coordinate, h", [("sideslip", 0.01), ("speed", 0.5), ("yaw_rate", 0.02),
                                           ("lateral", 0.1), ("heading", 0.05)])
def test_perturb_moves_one_coordinate_of_the_single_track_state(physics, coordinate, h):
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.3, 20.0)
    physics.forward()
    before = {"sideslip": physics.sideslip(), "speed": physics.speed(), "yaw_rate": physics.yaw_rate(),
              "lateral": physics.position()[1], "heading": physics.heading()}
    physics.perturb(coordinate, h)
    physics.forward()
    after = {"sideslip": physics.sideslip(), "speed": physics.speed(), "yaw_rate": physics.yaw_rate(),
             "lateral": physics.position()[1], "heading": physics.heading()}
    for name in before:
        expected = before[name] + (h if name == coordinate else 0.0)
        assert after[name] == pytest.approx(expected, abs=1e-9), name
    if coordinate == "speed":  # the wheels keep rolling without slip
        np.testing.assert_allclose(physics.wheel_speeds(), 20.5 / physics.wheel_radius, rtol=1e-9)
    with pytest.raises(ValueError, match="coordinate must be one of"):
        physics.perturb("pitch", h)


def test_road_markings_are_four_meshes_whatever_the_number_of_segments():
    """The markings cost a fixed number of elements: per-piece boxes made loading grow with the
    square of the segment count (7 s at 1000 segments, 122 s at 4000)."""
    from tasks.car import Physics
    from tasks.track import Track

    short = Physics.build(Track.from_segments([(100.0, 0.0)]))
    rng = np.random.default_rng(0)
    long = Physics.build(Track.from_segments([(10.0, float(k)) for k in rng.uniform(-0.01, 0.01, 2000)]))
    assert long.model.ngeom == short.model.ngeom
    assert [long.model.mesh(i).name for i in range(long.model.nmesh)][-4:] == [
        "road_asphalt", "road_edge_left", "road_edge_right", "road_centre"]


@pytest.mark.parametrize("mesh, offset, half_width", [("road_asphalt", 0.0, 2.5), ("road_edge_left", 1.75, 0.06),
                                                      ("road_centre", 0.0, 0.05)])
def test_road_markings_lie_where_the_road_is(mesh, offset, half_width):
    from tasks.car import Physics
    from tasks.track import Track

    track = Track.from_segments([(40.0, 0.0), (120.0, 1 / 60.0), (30.0, -1 / 25.0), (50.0, 0.0)], start=(5, -3, 1))
    physics = Physics.build(track)
    m, d = physics.model, physics.data
    g = m.geom(mesh)
    i = m.mesh(mesh).id
    local = m.mesh_vert[m.mesh_vertadr[i]:m.mesh_vertadr[i] + m.mesh_vertnum[i]]
    world = local @ d.geom_xmat[g.id].reshape(3, 3).T + d.geom_xpos[g.id]
    p = track.project(world[:, 0], world[:, 1])
    np.testing.assert_allclose(np.abs(p.y_e - offset), half_width, atol=2e-3)  # float32 vertices
    assert p.s.max() == pytest.approx(track.length, abs=9.0) and p.s.min() == pytest.approx(0.0, abs=1e-3)
