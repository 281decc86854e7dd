"""Several cars stepped together (tasks.batch, dhp.evaluate.rollout.drive_many) against one by one."""

import numpy as np
import pytest
from dm_control.rl import control

import tasks
from dhp.evaluate.rollout import drive, drive_many
from dhp.evaluate.validate import batch_policy, drive_many_mujoco, drive_mujoco
from dhp.learn.fuzzy import TSKController
from tasks.batch import Batch
from tasks.curves import RoadSpec
from tasks.driving import Drive

CONTROLLER = "tests/data/controller.json"


def short_road(sign: float, length: float = 60.0) -> tasks.Track:
    return tasks.Track.from_segments([(40.0, 0.0), (length, sign / 120.0), (30.0, 0.0)])


def cars():
    """Three different cars on three roads: another road, another vehicle, the contact tyres."""
    return [tasks.load("drive", track=short_road(1.0), speed=25.0),
            tasks.load("drive", track=short_road(-1.0, 90.0), speed=30.0, vehicle="suv"),
            tasks.load("drive", track=short_road(1.0, 40.0), speed=22.0, tyres="contact")]


@pytest.mark.parametrize("threads", [1, 2])
def test_a_batch_drives_every_car_as_it_drives_alone(threads):
    ctrl = TSKController.load(CONTROLLER)
    alone = [drive(env, ctrl.act) for env in cars()]
    together = drive_many(cars(), batch_policy(ctrl), threads=threads)
    assert len({len(t) for t in alone}) == 3  # the episodes end at different steps
    for a, b in zip(alone, together):
        assert a.status == b.status == "finished"
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.bodies["wheel_fl"], b.bodies["wheel_fl"])
    assert np.ptp(together[1].state[:, 2]) > 0.1  # the cars turn


def test_the_split_step_is_dm_controls_step():
    """tasks' Environment steps as dm_control's own Environment on the same physics and task."""
    spec = RoadSpec("straight", tasks.Track.from_segments([(300.0, 0.0)]), 28.0)
    ours = tasks.load("drive", track=spec.track, speed=spec.speed)
    physics = tasks.driving.car.Physics.build(spec.track)
    theirs = control.Environment(physics, Drive(spec.track, spec.speed), time_limit=3.0,
                                 control_timestep=tasks.CONTROL_TIMESTEP)
    ours = tasks.driving.Environment(ours.physics, ours.task, time_limit=3.0, control_timestep=tasks.CONTROL_TIMESTEP)
    a, b = ours.reset(), theirs.reset()
    k = 0
    while True:
        action = np.array([0.004 * np.sin(0.1 * k), 0.01])
        a, b = ours.step(action), theirs.step(action)
        assert a.step_type == b.step_type and a.reward == b.reward and a.discount == b.discount
        for key in a.observation:
            np.testing.assert_array_equal(a.observation[key], b.observation[key])
        k += 1
        if a.last():
            break
    assert k == 150  # the time limit, 3 s of 20 ms steps
    assert ours.step(np.zeros(2)).first() and theirs.step(np.zeros(2)).first()  # both start anew


def test_a_car_whose_episode_ended_is_reset_by_its_next_step():
    with Batch(cars()[:2], threads=2) as batch:
        batch.reset()
        batch.envs[0].task.status = "finished"  # its next step ends the episode with discount 1
        last = batch.step([np.zeros(2)] * 2)
        assert last[0].last() and last[0].discount == 1.0 and last[1].mid()
        again = batch.step([np.zeros(2)] * 2)
        assert again[0].first() and again[1].mid()


def test_validation_roads_driven_together_are_those_driven_one_by_one():
    ctrl = TSKController.load(CONTROLLER)
    specs = [tasks.road("s_curve_03"), tasks.road("held_right_r180_v28")]
    args = ("U2", "magic_formula", ctrl.vehicle, ctrl.previews)
    together = drive_many_mujoco(ctrl, specs, *args, threads=2)
    for spec, b in zip(specs, together):
        a = drive_mujoco(ctrl, spec, *args)
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.cost, b.cost)


@pytest.mark.parametrize("envs, threads, match", [
    ([], 1, "at least one environment"),
    (None, 0, r"threads must be an integer in \[1, 16\], got 0"),
    (None, 2.0, r"threads must be an integer in \[1, 16\], got 2.0"),
])
def test_bad_batches_are_refused(envs, threads, match):
    with pytest.raises(ValueError, match=match):
        Batch(cars()[:1] if envs is None else envs, threads=threads)


def test_a_batch_refuses_other_environments_and_a_wrong_number_of_actions():
    env = cars()[0]
    plain = control.Environment(env.physics, env.task, control_timestep=tasks.CONTROL_TIMESTEP)
    with pytest.raises(TypeError, match=r"envs\[1\] is a Environment, not a tasks.driving.Environment"):
        Batch([env, plain])
    with Batch([env]) as batch:
        batch.reset()
        with pytest.raises(ValueError, match=r"one action per car stepped \(1\), got 2"):
            batch.step([np.zeros(2)] * 2)


class Integrating:
    """A user's controller that keeps state: a steering law with an integral of y_e."""

    def __init__(self):
        self.integral = 0.0

    def __call__(self, observation):
        R = observation["state"]
        self.integral += 0.02 * R[3]
        return np.array([-0.02 * R[3] - 0.3 * R[4] - 0.01 * self.integral, 0.02 * (-R[5])])


def test_a_controller_that_keeps_state_gets_a_copy_per_car_in_a_batch():
    """Anyone's controller (dhp.evaluate.policies) driving several roads at once: each car's copy
    sees only its own observations, so each road drives as it does alone with a fresh controller."""
    from dhp.evaluate.policies import ObservationPolicy
    from dhp.surrogate.bicycle import BicycleParams

    policy = ObservationPolicy(Integrating(), BicycleParams(), "integrating")
    specs = [RoadSpec("a", short_road(1.0), 22.0), RoadSpec("b", short_road(-1.0, 80.0), 25.0)]
    args = ("U2", "magic_formula", "paper", policy.previews)
    together = drive_many_mujoco(policy, specs, *args)
    for spec, b in zip(specs, together):
        fresh = ObservationPolicy(Integrating(), BicycleParams(), "integrating")
        a = drive_mujoco(fresh, spec, *args)
        np.testing.assert_array_equal(a.action, b.action)
    assert policy._act.integral == 0.0  # the given controller itself is not driven


def test_cars_on_threads_drive_as_alone_when_every_row_of_the_block_has_an_owner():
    """The compiled actuation's block has ``SLOTS`` rows; once earlier cars own them all, a car
    takes a free row from its owner. Two threads claiming at once must never share one (they
    did, once a test run had built 32 cars: found in the full suite, not alone)."""
    from tasks import actuation
    from tasks.car import Physics

    idle = [Physics.build(short_road(1.0)) for _ in range(actuation.SLOTS)]
    for physics in idle:
        physics.step(1)  # each owns a row now
    assert all(owner is not None for owner in actuation._owners)
    ctrl = TSKController.load(CONTROLLER)
    alone = [drive(env, ctrl.act) for env in cars()]
    for _ in range(3):
        together = drive_many(cars(), batch_policy(ctrl), threads=2)
        for a, b in zip(alone, together):
            np.testing.assert_array_equal(a.state, b.state)
