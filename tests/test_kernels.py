"""The compiled surrogate (dhp.surrogate.kernels) against the dual-number reference."""

from dataclasses import replace

import numpy as np
import pytest

from dhp.surrogate.bicycle import (
    BicycleParams,
    Roads,
    Surrogate,
    frenet_derivatives,
    nominal_params,
    step_world,
    world_derivatives,
)
from tasks.track import Track, s_curve

P = BicycleParams()
CARS = {"paper": P, "load-transfer": replace(P, cg_height=0.5), "suv": nominal_params("suv"),
        "drive-give": replace(P, cg_height=0.4, drive_give_speed=2.5),
        "drive-steer": replace(P, cg_height=0.4, drive_steer=0.4)}


def _states(n, seed):
    """Cars in every regime: saturated tyres, braking, low speed (below v_low), large offsets."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.normal(0, 0.1, n), rng.uniform(0.5, 45, n), rng.normal(0, 0.4, n),
                         rng.uniform(0, 400, n), rng.normal(0, 1.0, n), rng.normal(0, 0.2, n)])
    u = np.column_stack([rng.normal(0, 0.2, n), rng.uniform(-1.0, 0.5, n)])
    return X, u


def _close(a, b):
    """Equal within 1e-9 of the quantity's own scale (Jacobian entries reach 1e4)."""
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, float(np.max(np.abs(b)))))


@pytest.mark.parametrize("car", CARS)
def test_derivatives_and_their_jacobians_equal_the_reference(car):
    p = CARS[car]
    X, u = _states(300, 0)
    k = np.random.default_rng(1).normal(0, 0.01, 300)
    for f, args in ((frenet_derivatives, (X, u, k)), (world_derivatives, (X, u))):
        (fast, J_fast), (ref, J_ref) = (f(p, *args, jac=True, backend=b) for b in ("compiled", "numpy"))
        assert J_fast.shape == J_ref.shape
        _close(fast, ref)
        _close(J_fast, J_ref)


@pytest.mark.parametrize("car", CARS)
def test_plant_step_equals_the_reference(car):
    p = CARS[car]
    X, u = _states(200, 2)
    fast, ref = (step_world(p, X, u, jac=True, backend=b) for b in ("compiled", "numpy"))
    for a, b in zip(fast, ref):
        _close(a, b)
    _close(step_world(p, X, u, backend="compiled"), ref[0])


@pytest.mark.parametrize("car", CARS)
def test_road_step_equals_the_reference_across_curvature_steps(car):
    """Cars placed on and just before the segment boundaries, where the held curvature's
    tangent (its dependence on s and v) is non-zero."""
    p = CARS[car]
    tracks = [s_curve(100.0), s_curve(300.0, -1), Track.from_segments([(500.0, 0.0)])]
    X, u = _states(240, 3)
    boundaries = np.concatenate([t.s0[1:] for t in tracks[:2]])
    X[:120, 3] = np.resize(boundaries, 120) - np.random.default_rng(4).uniform(0, 0.9, 120)
    roads = Roads(tracks, np.arange(240) % 3)
    fast, ref = (Surrogate(p, roads, v_hat=30.0, backend=b) for b in ("compiled", "numpy"))
    a, b = fast.step(X, u, jac=True), ref.step(X, u, jac=True)
    assert np.any(fast._road_over_step(X)[1] != 0)  # the boundary cars exercise the tangent
    for name in ("X", "R", "dR_dR", "dR_du"):
        _close(getattr(a, name), getattr(b, name))


def test_a_drive_of_many_steps_stays_equal():
    """Errors do not grow over 6 s of driving both turns of an s-curve at 40 m/s under a steering law."""
    roads = Roads([s_curve(150.0)])
    fast, ref = (Surrogate(P, roads, 40.0, backend=b) for b in ("compiled", "numpy"))
    Xa = Xb = fast.start()
    for _ in range(300):
        k = roads.curvature(Xa[:, 3])
        u = np.column_stack([2.8 * k - 0.02 * Xa[:, 4] - 0.3 * Xa[:, 5], np.full(1, 0.02)])
        Xa, Xb = fast.step(Xa, u).X, ref.step(Xb, u).X
    assert Xa[0, 3] > 200  # through both turns
    np.testing.assert_allclose(Xa, Xb, rtol=1e-9, atol=1e-9)


def test_an_unknown_backend_is_refused():
    with pytest.raises(ValueError, match=r"backend must be one of \('compiled', 'numpy'\), got 'jax'"):
        Surrogate(P, Roads([s_curve(150.0)]), v_hat=30.0, backend="jax")
    with pytest.raises(ValueError, match="backend must be one of"):
        step_world(P, np.zeros((1, 6)), np.zeros((1, 2)), backend="fortran")


def test_a_large_batch_split_over_threads_is_the_serial_step_exactly():
    from dhp.surrogate import kernels

    n = kernels.PARALLEL_BATCH + 37  # not a multiple of the shares
    X, u = _states(n, 5)
    k, k_tangent = np.random.default_rng(6).normal(0, 0.01, n), np.random.default_rng(7).normal(0, 1e-3, (n, 8))
    for jac in (True, False):
        args = (kernels.pack(P), True, X, u, k, k_tangent, 0.02, jac)
        for serial, threaded in zip(kernels.rk4(*args), kernels.step(*args)):  # step: on threads at this size
            np.testing.assert_array_equal(serial, threaded)
    fast = step_world(P, X, u, jac=True)  # takes the threaded path at this size
    for a, b in zip(fast, step_world(P, X, u, jac=True, backend="numpy")):
        _close(a, b)


def test_the_fused_road_step_is_the_same_serial_threaded_and_against_the_reference():
    """``kernels.transition`` (DHP's whole step in one pass): threaded bitwise the serial pass,
    both equal to the numpy reference's parts, with and without Jacobians, on more cars than
    one block and across curvature steps."""
    from dhp.surrogate import kernels

    n = kernels.PARALLEL_BATCH + 37
    tracks = [s_curve(100.0), s_curve(300.0, -1), Track.from_segments([(500.0, 0.0)])]
    X, u = _states(n, 8)
    roads = Roads(tracks, np.arange(n) % 3)
    fast, ref = (Surrogate(P, roads, v_hat=np.linspace(20.0, 40.0, n), backend=b) for b in ("compiled", "numpy"))
    before = np.random.default_rng(3).uniform(-0.1, 0.1, n)  # with a drive delay: the slip before
    for drive in ((0.0, np.zeros(0)), (0.11, before)):
        args = (kernels.pack(P), roads.table, X, u, fast.v_hat, fast.dt, True, *drive)
        for serial, threaded in zip(kernels.transition_serial(*args), kernels.transition(*args)):
            np.testing.assert_array_equal(serial, threaded)
    a, b = fast.step(X, u, jac=True), ref.step(X, u, jac=True)
    for name in ("X", "R", "dR_dR", "dR_du"):
        _close(getattr(a, name), getattr(b, name))
    plain = fast.step(X, u)
    assert plain.dR_dR is None and plain.dR_du is None
    np.testing.assert_array_equal(plain.R, a.R)
    np.testing.assert_array_equal(plain.X, a.X)


@pytest.mark.parametrize("n, threads, shares", [(2037, 2, 8), (10, 3, 7), (5, 4, 16), (1, 2, None), (0, 2, None),
                                                (9, 1, 3)])
def test_work_on_threads_covers_every_item_once_in_order(n, threads, shares):
    """``kernels.on_threads``: consecutive shares, each item in exactly one, the results in order,
    and an error in a share raised to the caller (not lost on a thread)."""
    from dhp.surrogate import kernels

    seen = np.zeros(n, dtype=int)

    def run(lo, hi):
        seen[lo:hi] += 1
        return lo, hi

    parts = kernels.on_threads(n, run, threads, shares)
    assert np.all(seen == 1)
    assert [lo for lo, _ in parts] == sorted(lo for lo, _ in parts) and all(lo < hi for lo, hi in parts)
    if n:
        assert parts[0][0] == 0 and parts[-1][1] == n
    if n > 1:
        with pytest.raises(ZeroDivisionError):
            kernels.on_threads(n, lambda lo, hi: 1 / 0 if hi == n else None, threads, shares)


def test_the_compiled_open_loop_simulation_is_the_step_by_step_reference():
    """What identification fits with: every window's drive in one compiled call, equal to the
    numpy model stepped one control period at a time (the a_y from the step's first stage)."""
    from dhp.surrogate.identify import simulate

    rng = np.random.default_rng(9)
    X0 = np.column_stack([rng.normal(0, 0.02, 30), rng.uniform(10, 40, 30), rng.normal(0, 0.1, 30)])
    U = np.stack([rng.normal(0, 0.03, (30, 50)), rng.uniform(-0.05, 0.05, (30, 50))], axis=2)
    for p in (P, CARS["drive-give"]):
        fast, ref = simulate(p, X0, U), simulate(p, X0, U, backend="numpy")
        assert fast.shape == (30, 50, 4) and np.ptp(fast[:, :, 2]) > 0.05  # the cars turn
        np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="backend must be one of"):
        simulate(P, X0, U, backend="jax")


def test_the_open_loop_windows_on_every_thread_are_the_serial_drives_to_the_bit():
    """A fit's hundreds of windows run split over threads (``simulate_windows``): every
    window's drive is its own, so the numbers are the serial kernel's exactly, whatever the split."""
    from dhp.surrogate import kernels
    from dhp.surrogate.identify import CONTROL_TIMESTEP

    rng = np.random.default_rng(4)
    W = kernels.SIMULATE_PARALLEL + 37
    X0 = np.column_stack([rng.normal(0, 0.02, W), rng.uniform(10, 40, W), rng.normal(0, 0.1, W)])
    U = np.ascontiguousarray(np.stack([rng.normal(0, 0.03, (W, 50)), rng.uniform(-0.05, 0.05, (W, 50))], axis=2))
    p = kernels.pack(P)
    serial = kernels.simulate(p, X0, U, CONTROL_TIMESTEP)
    assert np.ptp(serial[:, :, 2]) > 0.05  # the cars turn
    for threads in (None, 1, 2, 3, 7):
        np.testing.assert_array_equal(kernels.simulate_windows(p, X0, U, CONTROL_TIMESTEP, threads), serial)
    # a process forked after this one's threads started (the sweep's pools fork) runs on threads of its own
    import multiprocessing

    kernels.simulate_windows(p, X0, U, CONTROL_TIMESTEP, 2)  # this process's threads, just before the fork
    pool = multiprocessing.get_context("fork").Pool(1)
    try:  # with the parent's executor the child would wait for ever: a timeout, not a hung suite
        forked = pool.apply_async(kernels.simulate_windows, (p, X0, U, CONTROL_TIMESTEP, 2)).get(timeout=60)
    finally:
        pool.terminate()
        pool.join()
    np.testing.assert_array_equal(forked, serial)
