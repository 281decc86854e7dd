"""The MuJoCo car on a road: model composition and the ``Physics`` with its actuation.

Physics: 2 ms step, ``implicitfast`` integrator, elliptic friction cones (see
``mjcf/car.xml``). Each physics step runs, vectorised over the four wheels:

1. the steering target slews towards the command at ``STEER_RATE`` and is split
   into left and right angles by Ackermann geometry;
2. wheel-speed servos get their targets: front wheels ``(1 + kappa) v_x / r``
   (so they hold the commanded longitudinal slip), rear wheels ``v_x / r``
   (free rolling);
3. external forces are written to ``xfrc_applied`` (world frame, at each body's
   centre of mass): aerodynamic drag ``-c_d |v| v`` on the chassis, rolling
   resistance ``f_r Fz`` at each hub, and, in ``magic_formula`` mode, the tyre
   forces at each contact point with their moment about the hub;
4. ``mj_step2`` integrates; the wheels' normal loads are read from the contact
   solution for the next step (a one-step, 2 ms lag); ``mj_step1`` brings
   positions and velocities up to date, as dm_control's legacy stepping does.

Any new MuJoCo warning during a step raises ``dm_control.rl.control.PhysicsError``
naming it: a divergence never passes as data.
"""

from __future__ import annotations

import logging
import math
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np
from dm_control import mjcf
from dm_control.mujoco import engine
from dm_control.rl import control

from tasks import actuation as actuation_lib
from tasks import tyre as tyre_lib
from tasks import vehicles
from tasks.interface import KAPPA_LIMITS, STEER_LIMIT, STEER_RATE
from tasks.track import Track
from tasks.tyre import TyreParams
from tasks.vehicles import Vehicle

MJCF_DIR = Path(__file__).resolve().parent.parent / "mjcf"
CAR_XML = MJCF_DIR / "car.xml"

TYRE_MODES = ("contact", "magic_formula")
ACTUATIONS = ("compiled", "python")
WHEELS = ("fl", "fr", "rl", "rr")
# Every MJCF element the code reads or drives, by kind (a test checks they exist).
NAMES = {
    "body": ("chassis", *(f"upright_{w}" for w in WHEELS), *(f"wheel_{w}" for w in WHEELS)),
    "joint": ("root", *(f"susp_{w}" for w in WHEELS), *(f"spin_{w}" for w in WHEELS), "steer_fl", "steer_fr"),
    "geom": ("ground", *(f"tyre_{w}" for w in WHEELS)),
    "site": ("cg", *(f"hub_{w}" for w in WHEELS), *(f"touch_{w}" for w in WHEELS)),
    "camera": ("chase", "top"),
    "actuator": ("steer_fl", "steer_fr", "drive_fl", "drive_fr", "roll_rl", "roll_rr"),
    "sensor": ("cg_pos", "cg_vel", "cg_acc", "cg_angvel", "speed_local", "gyro", "accelerometer",
               *(f"hub_vel_{w}" for w in WHEELS), *(f"wheel_speed_{w}" for w in WHEELS),
               "steer_angle_fl", "steer_angle_fr", *(f"load_{w}" for w in WHEELS)),
}
DRAG_COEFFICIENT = vehicles.PAPER.drag_coefficient  # N s^2/m^2: 0.5 * 1.2 kg/m^3 * Cd 0.32 * 2.0 m^2 frontal area
SETTLE_TIME = 1.5  # s of simulation to find the static ride height

# Road markings (visual only; the driving surface is the ground plane).
LANE_HALF_WIDTH = 1.75  # m, lane edges drawn at +/- this
ROAD_HALF_WIDTH = 2.5  # m, asphalt surface
_MAX_CHORD_ERROR = 0.02  # m, sagitta of the straight boxes that draw an arc


def build_model(tyres: str = "magic_formula", mass_scale: float = 1.0, cg_shift: float = 0.0,
                vehicle: str | Vehicle = "paper") -> mjcf.RootElement:
    """The car's MJCF with the wheel contacts set for ``tyres`` (no road: see :func:`model_xml`).

    ``vehicle`` is a registered car's name, a JSON file or a :class:`tasks.vehicles.Vehicle`
    (the paper's car is ``mjcf/car.xml`` as written; others are derived from it);
    ``mass_scale`` scales the chassis mass and inertia (a loaded or light car);
    ``cg_shift`` moves the chassis centre of mass forward (m, negative: aft).
    """
    vehicle = vehicles.vehicle(vehicle)
    if tyres not in TYRE_MODES:
        raise ValueError(f"tyres must be one of {TYRE_MODES}, got {tyres!r}")
    if not (math.isfinite(mass_scale) and 0.5 <= mass_scale <= 2.0):
        raise ValueError(f"mass_scale must be in [0.5, 2], got {mass_scale}")
    if not (math.isfinite(cg_shift) and abs(cg_shift) <= 0.5):
        raise ValueError(f"cg_shift must be in [-0.5, 0.5] m, got {cg_shift}")
    root = mjcf.from_path(str(CAR_XML))
    if vehicle != vehicles.PAPER:
        vehicle.apply(root)
    inertial = root.find("body", "chassis").inertial
    inertial.mass = inertial.mass * mass_scale
    inertial.diaginertia = [i * mass_scale for i in inertial.diaginertia]
    inertial.pos = [inertial.pos[0] + cg_shift, 0.0, 0.0]
    condim = 3 if tyres == "contact" else 1
    for wheel in WHEELS:
        root.find("geom", f"tyre_{wheel}").condim = condim
        if tyres == "contact":  # the wheels are torque-driven there (see Physics._actuate)
            root.find("actuator", f"{'drive' if wheel[0] == 'f' else 'roll'}_{wheel}").kv = 0.0
    return root


@lru_cache(maxsize=16)
def _car_xml(tyres: str, mass_scale: float, cg_shift: float, vehicle: Vehicle) -> tuple[str, tuple]:
    """:func:`build_model` as XML text and its assets, kept for the next car of the same kind:
    parsing and writing the MJCF is most of building a car (every road, every sweep case)."""
    root = build_model(tyres, mass_scale, cg_shift, vehicle)
    return root.to_xml_string(), tuple(root.get_assets().items())


def model_xml(track: Track, xml: str) -> str:
    """The car's XML (``build_model``'s, as text) with ``track``'s markings added: one flat
    mesh per strip (asphalt, lane edges, dashed centre line), visual only (no contacts).

    Written as text, not as ``mjcf`` elements, and as four meshes rather than a box per
    piece: dm_control's ``to_xml_string`` and MuJoCo's parser both take time that grows
    with the square of the number of elements, and a road fitted from waypoints has
    thousands of segments.
    """
    meshes, geoms = [], []
    for name, half_width, offset, z, material, dashed in _STRIPS:
        vertices, faces = _ribbon(track, half_width, offset, z, dashed)
        meshes.append(f'<mesh name="road_{name}" inertia="shell" vertex="{_numbers(vertices, ".9g")}" '
                      f'face="{_numbers(faces, "d")}"/>')
        geoms.append(f'<geom name="road_{name}" type="mesh" mesh="road_{name}" contype="0" conaffinity="0" '
                     f'group="0" material="{material}"/>')
    asset_end = xml.find("</asset>")
    xml = xml[:asset_end] + "\n".join(meshes) + "\n" + xml[asset_end:]
    body_end = xml.rfind("</worldbody>")
    return xml[:body_end] + "\n".join(geoms) + "\n" + xml[body_end:]


_STRIPS = (  # (name, half width m, lateral offset m, height m, material, dashed)
    ("asphalt", ROAD_HALF_WIDTH, 0.0, 0.002, "asphalt", False),
    ("edge_left", 0.06, LANE_HALF_WIDTH, 0.005, "paint_white", False),
    ("edge_right", 0.06, -LANE_HALF_WIDTH, 0.005, "paint_white", False),
    ("centre", 0.05, 0.0, 0.005, "paint_yellow", True),
)
CENTRE_DASH, CENTRE_GAP = 3.0, 6.0  # m, the centre line's dash and gap (the recording draws them alike)


def _stations(track: Track) -> np.ndarray:
    """Arc lengths where the markings' outlines bend: every segment's ends and, on arcs, points
    close enough that a chord strays at most ``_MAX_CHORD_ERROR`` from the arc."""
    k, length = np.abs(track.curvatures), track.lengths
    chord = np.where(k > 0, np.sqrt(8.0 * _MAX_CHORD_ERROR / np.where(k > 0, k, 1.0)), length)
    n = np.maximum(1, np.ceil(length / chord)).astype(int)  # pieces per segment
    seg = np.repeat(np.arange(len(n)), n)
    j = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)  # index of the piece within its segment
    return np.append(track.s0[seg] + length[seg] * j / n[seg], track.length)


def _ribbon(track: Track, half_width: float, offset: float, z: float, dashed: bool):
    """Vertices (V, 3) and upward-facing triangles (F, 3) of a strip ``half_width`` either side
    of the line ``offset`` metres left of the centreline, solid or dashed."""
    s = _stations(track)
    if dashed:  # each dash its own run of quads, split where the road bends
        starts = np.arange(0.0, track.length - CENTRE_DASH, CENTRE_DASH + CENTRE_GAP)
        inner = zip(np.searchsorted(s, starts, side="right"), np.searchsorted(s, starts + CENTRE_DASH, side="left"))
        runs = [np.concatenate([[a], s[lo:hi], [a + CENTRE_DASH]]) for a, (lo, hi) in zip(starts, inner)]
    else:
        runs = [s]
    c = np.concatenate(runs)
    joined = np.concatenate([np.append(np.ones(len(r) - 1, dtype=bool), False) for r in runs])[:-1]
    h = track.heading_at(c)
    normal = np.stack([-np.sin(h), np.cos(h)], axis=1)
    line = track.point_at(c) + offset * normal
    vertices = np.empty((2 * len(c), 3))
    vertices[0::2, :2], vertices[1::2, :2], vertices[:, 2] = line + half_width * normal, line - half_width * normal, z
    i = 2 * np.flatnonzero(joined)  # left vertex of each quad's first station
    return vertices, np.concatenate([np.stack([i, i + 1, i + 2], axis=1), np.stack([i + 1, i + 3, i + 2], axis=1)])


def _numbers(a: np.ndarray, fmt: str) -> str:
    return " ".join(format(x, fmt) for x in a.ravel().tolist())


class Physics(engine.Physics):
    """The car's physics with named accessors (all return copies) and its actuation."""

    @classmethod
    def build(
        cls,
        track: Track,
        tyres: str = "magic_formula",
        front_tyre: TyreParams | None = None,
        rear_tyre: TyreParams | None = None,
        drag_coefficient: float | None = None,
        mass_scale: float = 1.0,
        cg_shift: float = 0.0,
        vehicle: str | Vehicle = "paper",
        actuation: str = "compiled",
    ) -> Physics:
        """The car ``vehicle`` on ``track``; tyres and drag default to the vehicle's own.
        ``actuation``: ``"compiled"`` (the tyres and servos as a compiled MuJoCo callback,
        :mod:`tasks.actuation`) or ``"python"`` (the reference, :meth:`_actuate`)."""
        if actuation not in ACTUATIONS:
            raise ValueError(f"actuation must be one of {ACTUATIONS}, got {actuation!r}")
        vehicle = vehicles.vehicle(vehicle)
        front, rear = vehicle.tyres()
        front_tyre, rear_tyre = front_tyre or front, rear_tyre or rear
        drag_coefficient = vehicle.drag_coefficient if drag_coefficient is None else drag_coefficient
        if not (math.isfinite(drag_coefficient) and 0.0 <= drag_coefficient <= 5.0):
            raise ValueError(f"drag_coefficient must be in [0, 5] N s^2/m^2, got {drag_coefficient}")
        xml, assets = _car_xml(tyres, float(mass_scale), float(cg_shift), vehicle)
        physics = cls.from_xml_string(model_xml(track, xml), assets=dict(assets))
        physics.vehicle = vehicle
        physics._configure(tyres, front_tyre, rear_tyre, drag_coefficient, actuation)
        return physics

    def _configure(self, tyres: str, front: TyreParams, rear: TyreParams, drag_coefficient: float,
                   actuation: str = "compiled") -> None:
        m = self.model
        self.tyres = tyres
        self.front_tyre, self.rear_tyre = front, rear
        self._wheelset = tyre_lib.WheelSet.of([front, front, rear, rear])
        self.drag_coefficient = drag_coefficient
        ids = lambda kind, names: np.array([mujoco.mj_name2id(m.ptr, kind, n) for n in names])  # noqa: E731
        self._wheel_body = ids(mujoco.mjtObj.mjOBJ_BODY, [f"wheel_{w}" for w in WHEELS])
        self._tyre_geom = ids(mujoco.mjtObj.mjOBJ_GEOM, [f"tyre_{w}" for w in WHEELS])
        self._chassis = mujoco.mj_name2id(m.ptr, mujoco.mjtObj.mjOBJ_BODY, "chassis")
        self._spin_dof = m.jnt_dofadr[ids(mujoco.mjtObj.mjOBJ_JOINT, [f"spin_{w}" for w in WHEELS])]
        self._steer_act = ids(mujoco.mjtObj.mjOBJ_ACTUATOR, ["steer_fl", "steer_fr"])
        self._drive_act = ids(mujoco.mjtObj.mjOBJ_ACTUATOR, ["drive_fl", "drive_fr", "roll_rl", "roll_rr"])
        sensor = lambda name: m.sensor_adr[mujoco.mj_name2id(m.ptr, mujoco.mjtObj.mjOBJ_SENSOR, name)]  # noqa: E731
        self._hub_vel = np.array([sensor(f"hub_vel_{w}") + np.arange(3) for w in WHEELS])
        self._touch = np.array([sensor(f"load_{w}") for w in WHEELS])
        # The chassis' sensors as slices of sensordata: the accessors below run every control step.
        self._cg_pos, self._cg_vel, self._cg_acc = (slice(sensor(n), sensor(n) + 3) for n in ("cg_pos", "cg_vel",
                                                                                             "cg_acc"))
        self._cg_yaw_rate = sensor("cg_angvel") + 2
        self.wheel_radius = float(m.geom_size[self._tyre_geom[0], 0])
        fl, rl = (m.body_pos[m.body(f"upright_{w}").id] for w in ("fl", "rl"))
        self.wheelbase = float(fl[0] - rl[0])
        self.track_width = float(2 * fl[1])
        rest = mujoco.MjData(m.ptr)  # the model's reference pose: the whole car's centre of mass
        mujoco.mj_kinematics(m.ptr, rest)
        mujoco.mj_comPos(m.ptr, rest)
        self.l_front = float(fl[0] - (rest.subtree_com[self._chassis, 0] - rest.xpos[self._chassis, 0]))
        self.total_mass = float(m.body_subtreemass[self._chassis])
        self._wheel_of_geom = np.full(m.ngeom, -1)
        self._wheel_of_geom[self._tyre_geom] = np.arange(4)
        # Views into mjData's memory (valid for this Physics' lifetime), so the 2 ms
        # hot path skips dm_control's attribute wrappers.
        raw = self.data.ptr
        self._ctrl, self._xmat, self._xpos = raw.ctrl, raw.xmat, raw.xpos
        self._sensordata, self._qvel = raw.sensordata, raw.qvel
        self._xfrc, self._qfrc_applied = raw.xfrc_applied, raw.qfrc_applied
        self._timestep = float(m.opt.timestep)
        self.disturbance = np.zeros(2)  # N, extra horizontal world-frame force on the chassis (gusts)
        self.actuation = actuation
        self._period_state = np.zeros(13)  # the compiled period's state in and out (Physics.step)
        self._period_loads = self._period_state[1:5]
        self._block = None if actuation == "python" else actuation_lib.Block(
            m.ptr, raw, {"wheel_body": self._wheel_body, "spin_dof": self._spin_dof, "drive_act": self._drive_act,
                         "hub_vel": self._hub_vel[:, 0], "touch": self._touch, "steer_act": self._steer_act,
                         "chassis": self._chassis},
            self._wheelset, front.longitudinal, tyres, self.wheel_radius, self.wheelbase, self.track_width)
        self._settle()

    # -- commands -----------------------------------------------------------------------

    def set_command(self, delta_f: float, kappa: float) -> None:
        """Front wheel angle (rad) and front longitudinal slip; clipped to their limits."""
        if not (math.isfinite(delta_f) and math.isfinite(kappa)):
            raise ValueError(f"command must be finite, got delta_f={delta_f}, kappa={kappa}")
        self._command = (
            min(max(float(delta_f), -STEER_LIMIT), STEER_LIMIT),  # np.clip, without its cost per call
            min(max(float(kappa), KAPPA_LIMITS[0]), KAPPA_LIMITS[1]),
        )

    def ackermann(self, delta_f: float) -> tuple[float, float]:
        """Left and right road-wheel angles for the single-track angle ``delta_f``."""
        # Both wheels' axles meet on the rear axle line at the turn centre; the
        # inner wheel steers more. Exact for either sign of delta_f.
        t = math.tan(delta_f)
        half = 0.5 * self.track_width * t
        return (
            math.atan(self.wheelbase * t / (self.wheelbase - half)),
            math.atan(self.wheelbase * t / (self.wheelbase + half)),
        )

    # -- stepping -----------------------------------------------------------------------

    def step(self, nstep: int = 1) -> None:
        """``nstep`` physics steps at the current command. Like dm_control's legacy stepping it
        assumes positions and velocities up to date (every step, reset and :meth:`restore` ends
        with them so): after writing ``qpos`` or ``qvel`` by hand, call :meth:`forward` first."""
        if self._block is not None:  # the whole period in one compiled call: no Python between MuJoCo's stages
            # dm_control's legacy stepping: the last step (or the reset) ended with mj_step1, so
            # positions and velocities are current and only its control callback is run again,
            # with this period's command; then mj_step2, mj_step for the rest, mj_step1.
            state = self._period_state  # [steering target, 4 loads, 4 + 4 tyre forces], in and out
            state[0] = self._steer_target
            if self._loads is not self._period_loads:  # set by a reset or a restore since the last period
                state[1:5] = self._loads
            warned = self._block.period(nstep, self._command, self.drag_coefficient, self.disturbance, state,
                                        self._warnings, self._warnings_before)
            self._steer_target = float(state[0])
            self._loads = self._period_loads  # a view of state[1:5]: read only between periods
            self._tyre_forces = None  # in state[5:13] until asked for
            if warned:
                self._raise_new_warnings()
            return
        m, d = self.model.ptr, self.data.ptr
        with self.check_invalid_state():
            for _ in range(nstep):
                self._actuate()
                mujoco.mj_step2(m, d)
                self._read_loads()
                mujoco.mj_step1(m, d)
                if np.any(self._warnings > self._warnings_before):  # stop at the first bad step
                    break

    @property
    def tyre_forces(self) -> tuple[np.ndarray, np.ndarray]:
        """The last physics step's tyre forces per wheel (N): ``(longitudinal, lateral)``."""
        if self._tyre_forces is None:  # the compiled period left them in its state
            state = self._period_state
            self._tyre_forces = (state[5:9].copy(), state[9:13].copy())
        return self._tyre_forces

    @tyre_forces.setter
    def tyre_forces(self, value: tuple[np.ndarray, np.ndarray]) -> None:
        self._tyre_forces = value

    def _raise_new_warnings(self) -> None:
        """What dm_control's ``check_invalid_state`` does on its exit, for the compiled step
        that checks the warnings inline (the context manager costs ~4 % of a period)."""
        new = self._warnings > self._warnings_before
        names = ", ".join(np.compress(new, list(mujoco.mjtWarning.__members__)))
        message = f"Physics state is invalid. Warning(s) raised: {names}"
        if self._warnings_cause_exception:
            raise control.PhysicsError(message)
        logging.warning(message)

    def after_reset(self) -> None:
        """dm_control's reset ends with ``mj_forward`` with actuation disabled, which leaves the
        implicit integrator's velocity derivatives without the servos' damping; the first
        ``mj_step2`` after it then kicks the wheels (100 to 183 rad/s at 30 m/s). One
        ``mj_step1`` with actuation on brings them back, as every later step has them."""
        super().after_reset()
        mujoco.mj_step1(self.model.ptr, self.data.ptr)

    def _actuate(self) -> None:
        # Hot path (every 2 ms): four-element numpy ops on cached views of mjData.
        tp, r, ctrl, xfrc = self._wheelset, self.wheel_radius, self._ctrl, self._xfrc
        delta_cmd, kappa_cmd = self._command
        step = STEER_RATE * self._timestep
        self._steer_target += min(max(delta_cmd - self._steer_target, -step), step)
        ctrl[self._steer_act] = self.ackermann(self._steer_target)

        fx, fy, v_x, v_y = self._wheel_frames()
        spin = self._qvel[self._spin_dof]
        load = self._loads
        f_long = -tp.rolling_resistance * load * np.tanh(v_x / 0.5)
        if self.tyres == "magic_formula":
            # Rim speed that makes the measured slip (tasks.tyre) equal the command; a
            # brake only slows the wheel (never spins it backwards), so near standstill a
            # locked wheel's force fades with speed and the car comes to rest.
            slip = np.array([kappa_cmd, kappa_cmd, 0.0, 0.0])
            if kappa_cmd < 0:
                speed = np.abs(v_x)
                rim = np.sign(v_x) * np.maximum(speed + slip * np.maximum(speed, tp.low_speed), 0.0)
            else:
                rim = v_x + slip * np.maximum(np.abs(v_x), tp.low_speed)
            ctrl[self._drive_act] = rim / r
            kappa, alpha = tp.slips(v_x, v_y, spin * r)
            tx, ty = tp.forces(kappa, alpha, load)
            height = self._xpos[self._wheel_body, 2]  # the contact point is on the flat ground below the hub
            xfrc[self._wheel_body, 3] = height * (tx * fy + ty * fx)
            xfrc[self._wheel_body, 4] = -height * (tx * fx - ty * fy)
            f_long, f_lat = f_long + tx, ty
        else:
            # MuJoCo friction is the tyre: the slip command becomes the front wheel
            # torque that the configured slip curve asks for; braking fades as the
            # wheel stops so it never spins backwards. Rear wheels roll free.
            tyre = self.front_tyre
            force = tyre.longitudinal(kappa_cmd, tyre.peak(load[:2]))
            if kappa_cmd < 0:
                force = force * np.tanh(np.maximum(spin[:2], 0.0) / 2.0)
            self._qfrc_applied[self._spin_dof[:2]] = force * r
            f_lat = np.zeros(4)
        xfrc[self._wheel_body, 0] = f_long * fx - f_lat * fy
        xfrc[self._wheel_body, 1] = f_long * fy + f_lat * fx
        vel = self._qvel[:2]  # free joint: world-frame linear velocity of the chassis origin (the CG)
        xfrc[self._chassis, :2] = -self.drag_coefficient * math.hypot(vel[0], vel[1]) * vel + self.disturbance
        self.tyre_forces = (f_long, f_lat)

    def _wheel_frames(self):
        """Each wheel's horizontal forward unit vector ``(fx, fy)`` and its hub velocity
        ``(v_x, v_y)`` along and across it, world frame, (4,) each."""
        axle = self._xmat[self._wheel_body]  # (4, 9) row-major; column 1 is the axle (local y)
        norm = np.hypot(axle[:, 1], axle[:, 4])
        fx, fy = axle[:, 4] / norm, -axle[:, 1] / norm
        hub = self._sensordata[self._hub_vel]
        return fx, fy, hub[:, 0] * fx + hub[:, 1] * fy, hub[:, 1] * fx - hub[:, 0] * fy

    def slip_angles(self) -> np.ndarray:
        """Slip angle of each wheel fl, fr, rl, rr, rad (the Magic Formula's alpha)."""
        _, _, v_x, v_y = self._wheel_frames()
        return -np.arctan2(v_y, np.abs(v_x))

    def _read_loads(self) -> None:
        raw = self.data.ptr  # contact and efc arrays change size every step: no cached views
        con = raw.contact
        wheel = self._wheel_of_geom[con.geom].max(axis=1)
        ok = (wheel >= 0) & (con.efc_address >= 0)
        # First efc row of a contact is its normal force (elliptic cones).
        self._loads = np.bincount(wheel[ok], weights=raw.efc_force[con.efc_address[ok]], minlength=4)

    def _settle(self) -> None:
        """Find the static ride position once, at rest, for every later episode start."""
        with self.reset_context():
            pass
        self._reset_actuation(np.full(4, self.total_mass * 9.81 / 4))
        mujoco.mj_step1(self.model.ptr, self.data.ptr)
        self.step(int(round(SETTLE_TIME / self.model.opt.timestep)))
        self._rest_qpos = self.data.qpos.copy()
        self._rest_loads = self._loads.copy()

    def _reset_actuation(self, loads: np.ndarray) -> None:
        self._command = (0.0, 0.0)
        self._steer_target = 0.0
        self._loads = np.array(loads, dtype=float)
        self.tyre_forces = (np.zeros(4), np.zeros(4))

    def place(self, x: float, y: float, heading: float, speed: float,
              lateral_speed: float = 0.0, yaw_rate: float = 0.0) -> None:
        """Put the car at rest height on the ground, moving at ``speed`` along ``heading``.

        Call inside ``reset_context()`` (the task's ``initialize_episode`` is).
        """
        d = self.data
        d.qpos[:] = self._rest_qpos
        d.qpos[:2] = x, y
        d.qpos[3:7] = math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2)
        d.qvel[:] = 0.0
        c, s = math.cos(heading), math.sin(heading)
        d.qvel[:3] = speed * c - lateral_speed * s, speed * s + lateral_speed * c, 0.0
        d.qvel[5] = yaw_rate  # free joint angular velocity is in the body frame
        d.qvel[self._spin_dof] = speed / self.wheel_radius
        d.ctrl[:] = 0.0
        if self.tyres == "magic_formula":
            d.ctrl[self._drive_act] = speed / self.wheel_radius  # servos already rolling
        d.xfrc_applied[:] = 0.0
        d.qfrc_applied[:] = 0.0
        self.disturbance = np.zeros(2)
        self._reset_actuation(self._rest_loads)

    # -- named accessors (copies) ---------------------------------------------------------

    def position(self) -> np.ndarray:
        """CG position in the world, m (3,)."""
        return self._sensordata[self._cg_pos].copy()

    def velocity(self) -> np.ndarray:
        """CG velocity in the world, m/s (3,)."""
        return self._sensordata[self._cg_vel].copy()

    def acceleration(self) -> np.ndarray:
        """CG acceleration in the world, m/s^2 (3,), gravity included on z (as MuJoCo reports)."""
        return self._sensordata[self._cg_acc].copy()

    def heading(self) -> float:
        """Yaw angle of the body x axis, rad, in (-pi, pi]."""
        xmat = self._xmat[self._chassis]
        return math.atan2(float(xmat[3]), float(xmat[0]))

    def speed(self) -> float:
        """Horizontal speed of the CG, m/s."""
        v = self._sensordata[self._cg_vel]
        return math.hypot(float(v[0]), float(v[1]))

    def yaw_rate(self) -> float:
        """World z angular velocity of the chassis, rad/s."""
        return float(self._sensordata[self._cg_yaw_rate])

    def sideslip(self) -> float:
        """Angle from the body x axis to the horizontal CG velocity, rad."""
        vx, vy = self._sensordata[self._cg_vel][:2].tolist()
        h = self.heading()
        return math.atan2(-math.sin(h) * vx + math.cos(h) * vy, math.cos(h) * vx + math.sin(h) * vy)

    def path_accelerations(self) -> tuple[float, float]:
        """(tangential, normal) horizontal acceleration along the CG's velocity, m/s^2.

        The tangential one is ``v_dot``; the normal one (positive to the left) is the
        lateral acceleration ``v (beta_dot + rho)`` of the single-track model.
        """
        vx, vy = self._sensordata[self._cg_vel][:2].tolist()
        ax, ay = self._sensordata[self._cg_acc][:2].tolist()
        speed = math.hypot(vx, vy)
        if speed < 1e-6:
            return 0.0, 0.0
        tx, ty = vx / speed, vy / speed
        return ax * tx + ay * ty, tx * ay - ty * ax

    def wheel_speeds(self) -> np.ndarray:
        """Wheel spin rates fl, fr, rl, rr, rad/s."""
        return np.array([self.named.data.sensordata[f"wheel_speed_{w}"][0] for w in WHEELS])

    def steering_angles(self) -> np.ndarray:
        """Road-wheel angles fl, fr, rad."""
        return np.array([self.named.data.sensordata[f"steer_angle_{w}"][0] for w in ("fl", "fr")])

    def steering_rates(self) -> np.ndarray:
        """Road-wheel steering rates fl, fr, rad/s."""
        return np.array([self.named.data.qvel[f"steer_{w}"][0] for w in ("fl", "fr")])

    def wheel_loads(self) -> np.ndarray:
        """Normal loads fl, fr, rl, rr from the contact solution, N."""
        return self._loads.copy()

    def command(self) -> tuple[float, float]:
        return self._command

    def steer_target(self) -> float:
        """The slewed single-track steering target the servo is following, rad."""
        return float(self._steer_target)

    # -- snapshots and perturbations (finite differences of the whole plant) --------------

    def snapshot(self) -> Snapshot:
        """Everything a later :meth:`restore` needs to continue exactly from here: MuJoCo's
        state and the actuation's own (the slewed steering target, the last normal loads)."""
        return Snapshot(self.get_state().copy(), self._steer_target, self._loads.copy())

    def restore(self, snapshot: Snapshot) -> None:
        """Return to ``snapshot`` (positions, velocities, actuation) and bring derived quantities up to date."""
        self.set_state(snapshot.state)
        self._steer_target, self._loads = snapshot.steer_target, snapshot.loads.copy()
        self.forward()

    PERTURBATIONS = ("sideslip", "speed", "yaw_rate", "lateral", "heading")

    def perturb(self, coordinate: str, h: float) -> None:
        """Move the car by ``h`` along one coordinate of the single-track state, the rest held:

        * ``sideslip`` (rad): turn the chassis velocity;
        * ``speed`` (m/s): scale the chassis velocity and the wheel spins together;
        * ``yaw_rate`` (rad/s); ``lateral`` (m, world y);
        * ``heading`` (rad): turn the body about z, its velocity with it (sideslip unchanged).

        Call :meth:`forward` afterwards: a step starts from the derived quantities of the last
        ``mj_step1``, as dm_control's legacy stepping does.
        """
        d = self.data
        vel = d.qvel[:2].copy()

        def turn_velocity(angle):
            c, s = np.cos(angle), np.sin(angle)
            d.qvel[:2] = [c * vel[0] - s * vel[1], s * vel[0] + c * vel[1]]

        if coordinate == "sideslip":
            turn_velocity(h)
        elif coordinate == "speed":
            scale = 1.0 + h / np.hypot(*vel)
            d.qvel[:2] *= scale
            d.qvel[self._spin_dof] *= scale
        elif coordinate == "yaw_rate":  # the free joint's angular velocity is in the body frame
            d.qvel[5] += h
        elif coordinate == "lateral":
            d.qpos[1] += h
        elif coordinate == "heading":
            turned = np.empty(4)
            mujoco.mju_mulQuat(turned, np.array([np.cos(h / 2), 0.0, 0.0, np.sin(h / 2)]), d.qpos[3:7].copy())
            d.qpos[3:7] = turned
            turn_velocity(h)
        else:
            raise ValueError(f"coordinate must be one of {self.PERTURBATIONS}, got {coordinate!r}")


class Snapshot(NamedTuple):
    """A :class:`Physics` state to return to (:meth:`Physics.snapshot`)."""

    state: np.ndarray  # MuJoCo's physics state (dm_control's get_state)
    steer_target: float  # rad, the slewed single-track steering angle
    loads: np.ndarray  # (4,) N, the normal loads the next step's tyres use


PhysicsError = control.PhysicsError
