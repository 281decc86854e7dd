"""The compiled actuation (tasks.actuation) against the Python reference (Physics._actuate)."""

import subprocess
import sys

import mujoco
import numpy as np
import pytest

from tasks.car import Physics
from tasks.driver import SpeedHold
from tasks.track import Track
from tasks.vehicles import SUV

STRAIGHT = Track.from_segments([(3000.0, 0.0)])


def manoeuvre(physics, steps=400):
    """Weave at 30 m/s holding speed, then brake hard: (qpos, qvel, loads, tyre forces) per control step."""
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 30.0)
    hold = SpeedHold()
    rows = []
    for k in range(steps):
        delta = 0.04 * np.sin(0.04 * k) if k > 20 else 0.0
        kappa = hold(30.0, physics.speed()) if k < 250 else -0.15
        physics.disturbance = np.array([0.0, 800.0 if 100 <= k < 120 else 0.0])
        physics.set_command(delta, kappa)
        physics.step(10)
        rows.append((physics.data.qpos.copy(), physics.data.qvel.copy(), physics.wheel_loads(),
                     np.concatenate(physics.tyre_forces)))
    return [np.array(x) for x in zip(*rows)]


@pytest.mark.parametrize("tyres", ["magic_formula", "contact"])
@pytest.mark.parametrize("vehicle", ["paper", SUV])
def test_compiled_actuation_drives_the_car_as_the_python_reference(tyres, vehicle):
    ref = manoeuvre(Physics.build(STRAIGHT, tyres=tyres, vehicle=vehicle, actuation="python"))
    out = manoeuvre(Physics.build(STRAIGHT, tyres=tyres, vehicle=vehicle, actuation="compiled"))
    qpos, qvel, loads, forces = ref
    assert np.ptp(qvel[:, 5]) > 0.1 and np.ptp(loads) > 500  # the manoeuvre turns, shifting the loads
    np.testing.assert_allclose(out[0], qpos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out[1], qvel, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out[2], loads, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(out[3], forces, rtol=1e-9, atol=1e-6)


def test_the_callback_leaves_other_models_and_forward_passes_alone():
    physics = Physics.build(STRAIGHT)
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 30.0)
    physics.set_command(0.2, 0.0)
    physics.step(10)  # installs the callback
    target = physics._steer_target
    physics.forward()  # mj_forward calls mjcb_control too: the block is not armed for it
    assert physics._steer_target == target
    other = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint name="j" type="slide" axis="1 0 0"/><geom size="0.1"/></body></worldbody>'
        '<actuator><motor joint="j"/></actuator></mujoco>')
    data = mujoco.MjData(other)
    data.ctrl[0] = 1.5
    mujoco.mj_step(other, data, 50)
    assert data.ctrl[0] == 1.5 and np.all(data.xfrc_applied == 0)  # another model's step: untouched


def test_a_missing_compiler_is_named():
    code = ("import sys; sys.modules['numba'] = None\n"
            "from tasks.car import Physics; from tasks.track import Track\n"
            "Physics.build(Track.from_segments([(100.0, 0.0)]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "the compiled actuation needs numba" in proc.stderr and "actuation='python'" in proc.stderr
    ok = subprocess.run([sys.executable, "-c", code.replace("(100.0, 0.0)]))", "(100.0, 0.0)]), actuation='python')")],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr


def test_an_unknown_actuation_is_refused():
    with pytest.raises(ValueError, match=r"actuation must be one of \('compiled', 'python'\), got 'numpy'"):
        Physics.build(STRAIGHT, actuation="numpy")


def bindings_period(physics, nstep):
    """The compiled period's sequence through MuJoCo's Python bindings, stage by stage (what
    ``Physics.step`` did before the period was one compiled call)."""
    m, d, block = physics.model.ptr, physics.data.ptr, physics._block
    block.arm(physics._command, physics._steer_target, physics._loads, physics.drag_coefficient, physics.disturbance)
    try:
        block.actuate()
        mujoco.mj_step2(m, d)
        if nstep > 1:
            mujoco.mj_step(m, d, nstep - 1)
    finally:
        physics._steer_target, physics.tyre_forces = block.disarm()
    physics._loads = physics._sensordata[physics._touch]
    mujoco.mj_step1(m, d)


@pytest.mark.parametrize("tyres", ["magic_formula", "contact"])
def test_the_compiled_period_is_the_bindings_sequence_to_the_bit(tyres):
    """One compiled call per period calls MuJoCo's stages in C: the same car, bit for bit, as the
    same stages called one by one through the bindings; a warning still raises."""
    ref_physics = Physics.build(STRAIGHT, tyres=tyres)
    ref_physics.step = lambda nstep=1: bindings_period(ref_physics, nstep)
    ref = manoeuvre(ref_physics)
    out = manoeuvre(Physics.build(STRAIGHT, tyres=tyres))
    for a, b in zip(out, ref):
        np.testing.assert_array_equal(a, b)
    physics = Physics.build(STRAIGHT, tyres=tyres)
    with physics.reset_context():
        physics.place(0.0, 0.0, 0.0, 30.0)
    physics.data.qvel[0] = np.inf  # a diverged state: MuJoCo warns (bad qacc/qvel) on its next step
    from dm_control.rl import control
    with pytest.raises(control.PhysicsError, match="Physics state is invalid"):
        physics.step(10)


def test_a_mujoco_error_inside_the_compiled_period_ends_the_process_with_mujocos_message():
    """The price of calling MuJoCo's stages in C (``Block.period``): its *errors* skip the bindings'
    guard. Not silent, not a hang (stdin closed): MuJoCo's message and a failing exit status,
    where the bindings would raise ``mujoco.FatalError`` (checked first, same model)."""
    code = ("import mujoco\nfrom tasks.car import Physics\nfrom tasks.track import Track\n"
            "p = Physics.build(Track.from_segments([(300.0, 0.0)]))\n"
            "with p.reset_context():\n    p.place(0.0, 0.0, 0.0, 20.0)\n"
            "p.model.ptr.opt.integrator = 17\n"
            "try:\n    mujoco.mj_step(p.model.ptr, p.data.ptr, 1)\n"
            "except mujoco.FatalError as e:\n    print('raised', e)\n"
            "p.step(10)\nprint('returned')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)
    assert "raised mj_step: invalid integrator" in proc.stdout
    assert proc.returncode != 0 and "returned" not in proc.stdout
    assert "invalid integrator" in proc.stderr


def test_the_kernels_come_from_numbas_cache_in_a_new_process():
    """The tyre kernel and the period take every address as an argument, so a new process loads
    them from the on-disk cache (only the callback's one line is compiled anew): a closure over
    the block's addresses, or an address typed as a literal, would compile them in every process
    (2.2 s each, every spawned worker and CLI start) and grow the cache file by an entry a process."""
    code = ("from tasks.car import Physics; from tasks.track import Track; from tasks import actuation\n"
            "Physics.build(Track.from_segments([(100.0, 0.0)])).step(10)\n"
            "hits = {name: sum(actuation._kernels[name].stats.cache_hits.values()) "
            "for name in ('tyres', 'period')}\nprint(hits)\n")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180)
            for _ in range(2)]  # the first may fill the cache
    for run in runs:
        assert run.returncode == 0, run.stderr
    assert runs[1].stdout.strip() == "{'tyres': 1, 'period': 1}"
