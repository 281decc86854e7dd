"""A tuning's robustness on its surrogate (dhp.evaluate.stress): delays, grip, mass, on real rollouts."""

import dataclasses

import numpy as np
import pytest

from dhp.evaluate.stress import Stress, delayed, stress_sweep, stresses
from dhp.learn.tune import TuneConfig
from dhp.surrogate.bicycle import BicycleParams
from tasks.curves import TRAINING_CURVES


def test_the_commands_wait_their_periods_each_on_its_own_queue():
    """Period k's command reaches the car at k + steer (steering) and k + drive (slip); before
    the first arrives the car gets 0, as the sweep's queues start."""
    calls = [0]

    def policy(R, road):
        calls[0] += 1
        return np.array([[calls[0], -calls[0]], [10 * calls[0], 0.0]], dtype=float)

    forward = delayed(policy, steer=2, drive=0)
    out = [forward(None, None) for _ in range(5)]
    np.testing.assert_array_equal([o[0, 0] for o in out], [0, 0, 1, 2, 3])
    np.testing.assert_array_equal([o[1, 0] for o in out], [0, 0, 10, 20, 30])
    np.testing.assert_array_equal([o[0, 1] for o in out], [-1, -2, -3, -4, -5])


def test_a_stressed_car_has_its_grip_and_load_and_the_draws_keep_the_sweeps_ranges():
    p = BicycleParams()
    q = Stress(friction=0.7, mass_scale=1.2).params(p)
    assert q.mass == pytest.approx(1.2 * p.mass) and q.yaw_inertia == pytest.approx(1.2 * p.yaw_inertia)
    for a, b in ((q.front, p.front), (q.rear, p.rear), (q.drive, p.drive)):
        assert a.D == pytest.approx(0.84 * b.D) and a.B == b.B
    drawn = stresses(200, seed=3)
    assert drawn == stresses(200, seed=3) and drawn != stresses(200, seed=4)
    assert all(0.6 <= s.friction <= 1.1 and 0.8 <= s.mass_scale <= 1.2 for s in drawn)
    assert {s.steer_delay for s in drawn} == set(range(6)) == {s.drive_delay for s in drawn}
    with pytest.raises(ValueError, match=r"steer_delay must be an integer number of control periods .* got 1.5"):
        Stress(steer_delay=1.5)
    with pytest.raises(ValueError, match=r"friction must be a number in \[0.1, 2.0\], got 0"):
        Stress(friction=0.0)
    with pytest.raises(ValueError, match=r"mass_scale must be a number in \[0.1, 5.0\], got True"):
        Stress(mass_scale=True)


def test_delay_and_less_grip_make_a_controller_fail_roads_it_drives_unstressed(hand_tuned):
    """The hand-tuned controller drives the first training curves unstressed; five periods of
    steering delay on 0.6 of the grip make it leave the lane or crash on some of them."""
    curves = TRAINING_CURVES[:4]
    previews = TuneConfig().previews
    calm = stress_sweep(hand_tuned, BicycleParams(), previews, curves, [Stress()])
    hard = stress_sweep(hand_tuned, BicycleParams(), previews, curves, [Stress(friction=0.6, steer_delay=5)])
    assert calm == {"drives": 4, "passed": 4, "by_stress": [4]}
    assert hard["drives"] == 4 and hard["passed"] < 4
    both = stress_sweep(hand_tuned, BicycleParams(), previews, curves, [Stress(), Stress(friction=0.6, steer_delay=5)])
    assert both["by_stress"] == [calm["passed"], hard["passed"]]
    assert dataclasses.asdict(Stress()) == {"friction": 1.0, "mass_scale": 1.0, "steer_delay": 0, "drive_delay": 0,
                                            "cg_shift": 0.0}


def test_a_cg_shift_moves_the_axle_loads_with_the_cg_and_is_refused_past_half_an_arm():
    """``Stress.cg_shift`` (``BicycleParams.scaled``): 0.16 m forward shortens l_f and lengthens l_b by it,
    each axle's peak force follows its static load (front and drive x (l_b + s) / l_b, rear x (l_f - s) / l_f,
    so the total stays), the yaw inertia stays; with peak forces proportional to load, the linear understeer
    gradient does not move (a property of the bicycle model, not of the shift); a shift past half the
    shorter arm is refused by name and range."""
    p = BicycleParams()
    q = Stress(cg_shift=0.16).params(p)
    assert (q.l_f, q.l_b) == pytest.approx((p.l_f - 0.16, p.l_b + 0.16))
    assert q.front.D == pytest.approx(p.front.D * (p.l_b + 0.16) / p.l_b)
    assert q.drive.D == pytest.approx(p.drive.D * (p.l_b + 0.16) / p.l_b)
    assert q.rear.D == pytest.approx(p.rear.D * (p.l_f - 0.16) / p.l_f)
    assert q.front.D + q.rear.D == pytest.approx(p.front.D + p.rear.D)  # the car's weight, redistributed
    assert q.yaw_inertia == p.yaw_inertia and q.mass == p.mass
    assert q.understeer_gradient == pytest.approx(p.understeer_gradient)
    assert Stress(cg_shift=-0.1, friction=0.8).params(p).rear.D == pytest.approx(p.rear.D * 0.8 * 1.35 / 1.25)
    with pytest.raises(ValueError, match=r"cg_shift must be in \[-0.625, 0.625\] m .*got 0.7"):
        p.scaled(cg_shift=0.7)
    with pytest.raises(ValueError, match=r"cg_shift must be a number in \[-0.5, 0.5\], got 0.9"):
        Stress(cg_shift=0.9)
