"""The car's actuation compiled: ``tasks.car.Physics._actuate`` as a MuJoCo control callback.

``Physics._actuate`` (Python, the reference) runs before every 2 ms physics step; its
numpy calls on four-element arrays cost ten times the step itself. This module compiles
the same arithmetic with numba into a C function and installs it as MuJoCo's
``mjcb_control``, so a whole control period (``mj_step(m, d, 10)``) runs without Python:

* MuJoCo calls ``mjcb_control`` inside ``mj_step`` after the position and velocity stages
  (fresh poses and hub velocities, as the Python path reads after ``mj_step1``) and before
  the actuation, acceleration and constraint stages;
* the callback is process-wide, so what it works on lives in one block of memory, written
  by :meth:`Block.arm` before each batch of steps (the car's data pointers, indices and
  parameters, its command and actuation state) and read back by :meth:`Block.disarm`
  after it; the callback does nothing unless the block is armed for the ``mjData`` it is
  called with (other models, ``mj_forward`` and ``mj_step1`` calls, other threads' data);
* the normal loads come from a touch sensor on each wheel (``mjcf/car.xml``): the contact
  solution of the step before, as the Python path reads it from ``efc_force``. The first
  step of a batch uses the loads :class:`~tasks.car.Physics` holds (its reset or the last
  batch's), so the two paths agree step for step.

The block has ``SLOTS`` rows, one per car stepping at the same time: a car arms a free row
(under a lock) and the callback finds the row armed for its ``mjData``, so several cars can
step at once on threads (MuJoCo releases the GIL inside ``mj_step``; ``tasks.batch``). A car
that steps again and finds its row as it left it writes only its command and state.

A control period is one compiled call (:meth:`Block.period`): it arms the car's row, runs
the callback, then MuJoCo's ``mj_step2``, ``mj_step`` and ``mj_step1`` through its shared
library (numba calls them as C functions; no Python runs between them), and reads the loads
and the warning counters. :meth:`Block.arm`, :meth:`Block.actuate` and :meth:`Block.disarm`
are the same period through the Python bindings, stage by stage.

Tests hold the compiled path equal to the Python one within 1e-9 over a manoeuvre in both
tyre modes, and the compiled period equal to the bindings' sequence to the bit.
"""

from __future__ import annotations

import threading

import numpy as np

from tasks.interface import STEER_RATE

# Block layout: integers (pointers and indices) and floats (parameters and state).
_I_ARMED, _I_DATA, _I_QVEL, _I_XMAT, _I_XPOS, _I_SENSOR, _I_CTRL, _I_XFRC, _I_QFRC = range(9)
_I_WHEEL_BODY, _I_SPIN_DOF, _I_DRIVE_ACT, _I_HUB_ADR, _I_TOUCH_ADR = 9, 13, 17, 21, 25
_I_STEER_ACT, _I_CHASSIS, _I_MODE, _I_FIRST = 29, 31, 32, 33
N_INT = 34
# floats: per wheel 12 tyre numbers (Bx Cx Dx Ex By Cy Dy Ey Fz0 sensitivity rolling low_speed), then scalars
_F_TYRE = 0
(_F_RADIUS, _F_DT, _F_STEER_RATE, _F_WHEELBASE, _F_TRACK, _F_DRAG, _F_DIST_X, _F_DIST_Y, _F_DELTA, _F_KAPPA,
 _F_STEER_TARGET) = range(48, 59)
_F_LOADS, _F_FLONG, _F_FLAT = 59, 63, 67
N_FLOAT = 71
SLOTS = 32  # cars that can step at the same time in one process

_compiled = None  # (callback, period, their addresses, int block, float block) once built
_kernels = {}  # the cached kernels by name, once built (their cache statistics: tests)
_owners = [None] * SLOTS  # the Block whose car each row holds now
_claim_lock = threading.Lock()


# The kernels' numba intrinsics (module globals, so that the kernels that use them can be cached:
# numba caches a function that reads module globals, not one that closes over local variables)
_F64 = _I64 = _ADDRESS_OF = _CALL = _CARRAY = None


def _intrinsics():
    """Pointer casts (an address, an integer, to a typed pointer for ``carray``), a pointer's
    address, and a call of a ``void f(void*, void*)`` C function by its address."""
    global _F64, _I64, _ADDRESS_OF, _CALL, _CARRAY
    from llvmlite import ir
    from numba import carray, types
    from numba.extending import intrinsic

    _CARRAY = carray

    def pointer_to(target):
        @intrinsic
        def cast(typingctx, address):
            sig = target(types.intp)

            def codegen(context, builder, signature, args):
                return builder.inttoptr(args[0], context.get_value_type(target))
            return sig, codegen
        return cast

    @intrinsic
    def address_of(typingctx, pointer):
        sig = types.intp(types.voidptr)

        def codegen(context, builder, signature, args):
            return builder.ptrtoint(args[0], context.get_value_type(types.intp))
        return sig, codegen

    @intrinsic
    def call(typingctx, function, m, d):
        sig = types.void(types.intp, types.intp, types.intp)

        def codegen(context, builder, signature, args):
            void_p = ir.IntType(8).as_pointer()
            fn = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [void_p, void_p]).as_pointer())
            builder.call(fn, [builder.inttoptr(args[1], void_p), builder.inttoptr(args[2], void_p)])
            return context.get_dummy_value()
        return sig, codegen

    _F64, _I64 = pointer_to(types.CPointer(types.float64)), pointer_to(types.CPointer(types.int64))
    _ADDRESS_OF, _CALL = address_of, call


def _build():
    """The callback, the period and the blocks. The two kernels take the blocks' and MuJoCo's
    addresses as arguments and are cached on disk; only the callback itself, which MuJoCo calls
    with ``(m, d)`` alone and so carries the blocks' addresses in its code, is compiled in every
    process (a line)."""
    import ctypes

    import mujoco
    from numba import cfunc, njit, types

    _intrinsics()

    @njit(nogil=True, cache=True)
    def tyres(int_address, float_address, here):
        table = _CARRAY(_I64(int_address), (SLOTS, N_INT))
        row = -1
        for s in range(SLOTS):
            if table[s, _I_ARMED] != 0 and table[s, _I_DATA] == here:
                row = s
                break
        if row < 0:
            return
        b = table[row]
        p = _CARRAY(_F64(float_address), (SLOTS, N_FLOAT))[row]
        qvel = _CARRAY(_F64(b[_I_QVEL]), 64)
        xmat = _CARRAY(_F64(b[_I_XMAT]), 9 * 64)
        xpos = _CARRAY(_F64(b[_I_XPOS]), 3 * 64)
        sensor = _CARRAY(_F64(b[_I_SENSOR]), 256)
        ctrl = _CARRAY(_F64(b[_I_CTRL]), 16)
        xfrc = _CARRAY(_F64(b[_I_XFRC]), 6 * 64)
        qfrc = _CARRAY(_F64(b[_I_QFRC]), 64)

        # 1. the steering target slews towards the command; Ackermann splits it per wheel
        step = p[_F_STEER_RATE] * p[_F_DT]
        target = p[_F_STEER_TARGET]
        target += min(max(p[_F_DELTA] - target, -step), step)
        p[_F_STEER_TARGET] = target
        t = np.tan(target)
        base = p[_F_WHEELBASE]
        half = 0.5 * p[_F_TRACK] * t
        ctrl[b[_I_STEER_ACT]] = np.arctan(base * t / (base - half))
        ctrl[b[_I_STEER_ACT + 1]] = np.arctan(base * t / (base + half))

        kappa_cmd = p[_F_KAPPA]
        r = p[_F_RADIUS]
        first = b[_I_FIRST] == 1
        b[_I_FIRST] = 0
        for w in range(4):
            body = b[_I_WHEEL_BODY + w]
            a1, a4 = xmat[9 * body + 1], xmat[9 * body + 4]
            norm = np.hypot(a1, a4)
            fx, fy = a4 / norm, -a1 / norm
            hub = b[_I_HUB_ADR + w]
            v_x = sensor[hub] * fx + sensor[hub + 1] * fy
            v_y = sensor[hub + 1] * fx - sensor[hub] * fy
            spin = qvel[b[_I_SPIN_DOF + w]]
            if not first:  # the contact solution of the step before
                p[_F_LOADS + w] = sensor[b[_I_TOUCH_ADR + w]]
            load = p[_F_LOADS + w]
            k = _F_TYRE + 12 * w
            nominal, sensitivity, rolling, low = p[k + 8], p[k + 9], p[k + 10], p[k + 11]
            f_long = -rolling * load * np.tanh(v_x / 0.5)
            f_lat = 0.0
            clipped = max(load, 0.0)
            peak = max(1.0 + (sensitivity / nominal) * (clipped - nominal), 0.1) * clipped
            if b[_I_MODE] == 1:  # magic_formula: the slip command as a rim speed, the tyre forces applied
                slip = kappa_cmd if w < 2 else 0.0
                if kappa_cmd < 0:
                    speed = abs(v_x)
                    rim = np.sign(v_x) * max(speed + slip * max(speed, low), 0.0)
                else:
                    rim = v_x + slip * max(abs(v_x), low)
                ctrl[b[_I_DRIVE_ACT + w]] = rim / r
                denom = max(abs(v_x), low)
                kappa = (spin * r - v_x) / denom
                alpha = -np.arctan2(v_y, denom)
                bx = p[k] * kappa
                by = p[k + 4] * alpha
                ux = np.sin(p[k + 1] * np.arctan(bx - p[k + 3] * (bx - np.arctan(bx))))
                uy = np.sin(p[k + 5] * np.arctan(by - p[k + 7] * (by - np.arctan(by))))
                scale = min(1.0, 1.0 / np.sqrt(ux * ux + uy * uy + 1e-300))
                tx = ux * (p[k + 2] * (scale * peak))
                ty = uy * (p[k + 6] * (scale * peak))
                height = xpos[3 * body + 2]
                xfrc[6 * body + 3] = height * (tx * fy + ty * fx)
                xfrc[6 * body + 4] = -height * (tx * fx - ty * fy)
                f_long += tx
                f_lat = ty
            elif w < 2:  # contact: MuJoCo's friction is the tyre; the slip command becomes a torque
                bx = p[k] * kappa_cmd
                force = peak * p[k + 2] * np.sin(p[k + 1] * np.arctan(bx - p[k + 3] * (bx - np.arctan(bx))))
                if kappa_cmd < 0:
                    force = force * np.tanh(max(spin, 0.0) / 2.0)
                qfrc[b[_I_SPIN_DOF + w]] = force * r
            xfrc[6 * body] = f_long * fx - f_lat * fy
            xfrc[6 * body + 1] = f_long * fy + f_lat * fx
            p[_F_FLONG + w] = f_long
            p[_F_FLAT + w] = f_lat
        vx, vy = qvel[0], qvel[1]
        speed = np.hypot(vx, vy)
        chassis = b[_I_CHASSIS]
        xfrc[6 * chassis] = -p[_F_DRAG] * speed * vx + p[_F_DIST_X]
        xfrc[6 * chassis + 1] = -p[_F_DRAG] * speed * vy + p[_F_DIST_Y]

    ints = np.zeros((SLOTS, N_INT), dtype=np.int64)
    floats = np.zeros((SLOTS, N_FLOAT))
    int_address, float_address = ints.ctypes.data, floats.ctypes.data

    # read from an array, not as closure ints (numba types those as literals): so that the callback
    # calls the cached tyres with its cached signature instead of compiling it for this process' addresses
    blocks = np.array([int_address, float_address], dtype=np.int64)

    @cfunc(types.void(types.voidptr, types.voidptr), nopython=True, cache=False)
    def control(m, d):
        tyres(blocks[0], blocks[1], _ADDRESS_OF(d))

    @njit(nogil=True, cache=True)
    def period(addresses, m_address, d_address, row, nstep, delta, kappa, drag, dist_x, dist_y, state, warnings,
               before):
        """A whole control period (no Python between MuJoCo's stages): arm this car's row with its
        command and state, run the callback (the last period ended with ``mj_step1``),
        ``mj_step2``, ``mj_step`` for the rest, read the loads, disarm, ``mj_step1``. MuJoCo's
        functions are called through its shared library, as its Python bindings call them but
        without their error guard (see :meth:`Block.period`). ``addresses``: the int block's,
        the float block's, the callback's, ``mj_step``'s, ``mj_step1``'s and ``mj_step2``'s."""
        int_address, float_address, callback, mj_step, mj_step1, mj_step2 = addresses
        b = _CARRAY(_I64(int_address), (SLOTS, N_INT))[row]
        p = _CARRAY(_F64(float_address), (SLOTS, N_FLOAT))[row]
        p[_F_DRAG], p[_F_DIST_X], p[_F_DIST_Y] = drag, dist_x, dist_y
        p[_F_DELTA], p[_F_KAPPA] = delta, kappa
        p[_F_STEER_TARGET] = state[0]
        for w in range(4):
            p[_F_LOADS + w] = state[1 + w]
        b[_I_FIRST] = 1
        b[_I_ARMED] = 1
        for i in range(len(warnings)):  # mjData's warning counters (a strided view), before the period
            before[i] = warnings[i]
        _CALL(callback, m_address, d_address)
        _CALL(mj_step2, m_address, d_address)
        for _ in range(nstep - 1):
            _CALL(mj_step, m_address, d_address)
        b[_I_ARMED] = 0
        sensor = _CARRAY(_F64(b[_I_SENSOR]), 256)
        for w in range(4):
            state[1 + w] = sensor[b[_I_TOUCH_ADR + w]]  # this step's contact solution, for the next
        _CALL(mj_step1, m_address, d_address)  # positions and velocities up to date, as after the Python path
        state[0] = p[_F_STEER_TARGET]
        for w in range(4):
            state[5 + w] = p[_F_FLONG + w]
            state[9 + w] = p[_F_FLAT + w]
        new = False
        for i in range(len(warnings)):
            if warnings[i] > before[i]:
                new = True
        return new

    library = ctypes.CDLL(_libmujoco(mujoco))  # the library the bindings loaded: the same mjcb_control
    stages = tuple(ctypes.cast(getattr(library, name), ctypes.c_void_p).value
                   for name in ("mj_step", "mj_step1", "mj_step2"))
    addresses = (int_address, float_address, control.address, *stages)
    _kernels.update(tyres=tyres, period=period)
    return control, period, addresses, ints, floats


def _libmujoco(mujoco) -> str:
    """The path of the MuJoCo shared library the ``mujoco`` package carries."""
    import glob
    import os

    here = os.path.dirname(mujoco.__file__)
    found = sorted(p for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll")
                   for p in glob.glob(os.path.join(here, pattern)))
    if not found:
        raise ImportError(f"no MuJoCo shared library beside {mujoco.__file__}")
    return found[0]


def compiled():
    """The compiled callback and its blocks (built once per process, on first use)."""
    global _compiled
    if _compiled is None:
        try:
            _compiled = _build()
        except ImportError as e:  # numba or llvmlite missing or broken
            raise ImportError(f"the compiled actuation needs numba ({e}); pip install 'numba==0.68.1', "
                              "or build the car with actuation='python'") from None
    return _compiled


class Block:
    """One car's view of the process-wide block: what to write before a batch of steps and
    read after it. ``data``: the car's ``mujoco.MjData``; ``indices``: ``wheel_body``,
    ``spin_dof``, ``drive_act``, ``hub_vel`` (first sensor address of each wheel's hub
    velocity), ``touch`` (each wheel's load sensor), ``steer_act`` and ``chassis``;
    ``wheelset``: the four tyres (``tasks.tyre.WheelSet``); ``slip_curve``: the front
    tyre's longitudinal curve (the contact mode's torque)."""

    def __init__(self, model, data, indices: dict, wheelset, slip_curve, mode: str, radius: float,
                 wheelbase: float, track_width: float):
        import mujoco

        self.callback, self._period, self._kernel_addresses, self.ints, self.floats = compiled()
        self._callback_object = self.callback.ctypes  # what mujoco.set_mjcb_control takes (not the cfunc itself)
        self._mujoco = mujoco
        self._addresses = (model._address, data._address)
        if model.nv > 64 or model.nbody > 64 or model.nu > 16 or model.nsensordata > 256:
            raise ValueError(f"the compiled actuation is sized for this car's model (nv <= 64, nbody <= 64, "
                             f"nu <= 16, nsensordata <= 256), got nv={model.nv} nbody={model.nbody} nu={model.nu} "
                             f"nsensordata={model.nsensordata}")
        ints = np.zeros(N_INT, dtype=np.int64)
        ints[_I_DATA] = data._address
        for slot, array in ((_I_QVEL, data.qvel), (_I_XMAT, data.xmat), (_I_XPOS, data.xpos),
                            (_I_SENSOR, data.sensordata), (_I_CTRL, data.ctrl), (_I_XFRC, data.xfrc_applied),
                            (_I_QFRC, data.qfrc_applied)):
            ints[slot] = array.ctypes.data
        for slot, name, n in ((_I_WHEEL_BODY, "wheel_body", 4), (_I_SPIN_DOF, "spin_dof", 4),
                              (_I_DRIVE_ACT, "drive_act", 4), (_I_HUB_ADR, "hub_vel", 4), (_I_TOUCH_ADR, "touch", 4),
                              (_I_STEER_ACT, "steer_act", 2), (_I_CHASSIS, "chassis", 1)):
            ints[slot:slot + n] = np.ravel(indices[name])
        ints[_I_MODE] = 1 if mode == "magic_formula" else 0
        self._ints = ints
        ws = wheelset
        floats = np.zeros(N_FLOAT)
        for w in range(4):
            k = _F_TYRE + 12 * w
            floats[k:k + 4] = ws.B[0, w], ws.C[0, w], ws.D[0, w], ws.E[0, w]
            floats[k + 4:k + 8] = ws.B[1, w], ws.C[1, w], ws.D[1, w], ws.E[1, w]
            if mode != "magic_formula" and w < 2:  # the contact mode's slip curve: the front tyre's
                floats[k:k + 4] = slip_curve.B, slip_curve.C, slip_curve.D, slip_curve.E
            floats[k + 8:k + 12] = ws.nominal_load[w], ws.load_sensitivity[w], ws.rolling_resistance[w], ws.low_speed[w]
        floats[_F_RADIUS], floats[_F_DT] = radius, model.opt.timestep
        floats[_F_STEER_RATE] = STEER_RATE
        floats[_F_WHEELBASE], floats[_F_TRACK] = wheelbase, track_width
        self._floats = floats
        self._row = None  # the block's row this car last armed

    def arm(self, command: tuple[float, float], steer_target: float, loads: np.ndarray, drag: float,
            disturbance: np.ndarray) -> None:
        """Write this car's row of the block, its command and actuation state; install the callback."""
        row = self._claim()
        f, ints = self.floats[row], self.ints[row]
        f[_F_DRAG] = drag
        f[_F_DIST_X], f[_F_DIST_Y] = disturbance
        f[_F_DELTA], f[_F_KAPPA] = command
        f[_F_STEER_TARGET] = steer_target
        f[_F_LOADS:_F_LOADS + 4] = loads
        ints[_I_FIRST] = 1
        ints[_I_ARMED] = 1

    def actuate(self) -> None:
        """Run the callback for this (armed) car now, as ``mj_step1`` runs it at its end: for a
        step that starts with ``mj_step2`` on positions and velocities already up to date."""
        self._callback_object(*self._addresses)

    def period(self, nstep: int, command: tuple[float, float], drag: float, disturbance, state: np.ndarray,
               warnings: np.ndarray, before: np.ndarray) -> bool:
        """``nstep`` physics steps of this car in one compiled call (the period :func:`_build` compiles);
        ``state`` (13,) carries the steering target and the four loads in, and the target, the
        loads and the last step's tyre forces (longitudinal, lateral) out; ``warnings``: mjData's
        warning counters (a view), copied into ``before`` first. Returns whether a count rose.

        MuJoCo's stages are called in C, not through the Python bindings, so a MuJoCo *error*
        inside them (not a warning: an arena too small for the model, say) ends the process
        with MuJoCo's message instead of raising ``mujoco.FatalError``; this car's model never
        comes near one."""
        row = self._claim()
        m, d = self._addresses
        return self._period(self._kernel_addresses, m, d, row, nstep, command[0], command[1], drag, disturbance[0],
                            disturbance[1], state, warnings, before)

    def _claim(self) -> int:
        """A row for this car, reserved (armed) before the lock is let go, so that no other
        car's thread can take it in between: its own if no other car took it since, else a
        free one (all of this car's numbers written to it). When every row has an owner, a
        free row is taken from its owner, which claims another at its next step."""
        with _claim_lock:
            row = self._row
            if row is not None and _owners[row] is self and not self.ints[row, _I_ARMED]:
                self.ints[row, _I_ARMED] = 1
                return row
            free = [s for s in range(SLOTS) if not self.ints[s, _I_ARMED]]
            if not free:
                raise RuntimeError(f"more than {SLOTS} cars stepping at once in one process (tasks.actuation.SLOTS)")
            row = next((s for s in free if _owners[s] is None), free[0])
            if self._mujoco.get_mjcb_control() is not self._callback_object:
                self._mujoco.set_mjcb_control(self._callback_object)
            self.floats[row] = self._floats
            self.ints[row] = self._ints
            self.ints[row, _I_ARMED] = 1
            _owners[row], self._row = self, row
            return row

    def disarm(self) -> tuple[float, tuple[np.ndarray, np.ndarray]]:
        """The callback goes idle for this car; returns the slewed steering target and the last
        step's tyre forces ``(longitudinal, lateral)`` per wheel."""
        row = self._row
        self.ints[row, _I_ARMED] = 0
        f = self.floats[row]
        return float(f[_F_STEER_TARGET]), (f[_F_FLONG:_F_FLONG + 4].copy(), f[_F_FLAT:_F_FLAT + 4].copy())
