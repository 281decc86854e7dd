"""The cars the testbed can drive: the paper's 650 kg car and larger ones, by name or from a file.

A :class:`Vehicle` is the few numbers a vehicle dynamicist quotes (mass, wheelbase,
weight split, track, CG height, yaw inertia, wheel radius, ride frequency and damping,
anti-roll stiffness, drag); :meth:`Vehicle.apply` turns them into the MJCF of
``mjcf/car.xml``'s two-axle car:

* unsprung masses (wheel, upright, knuckle) and the wheels' inertias scale with the
  car's mass and with the wheel radius squared; the steering and wheel servos' gains
  scale with them, so the servos keep the paper car's bandwidth;
* the chassis carries the rest of the mass, its centre of mass placed so that the whole
  car's is at the chassis origin, ``l_f = wheelbase * (1 - front_weight)`` behind the front
  axle, and its yaw inertia chosen so that the whole car's is ``yaw_inertia``;
* each corner's spring gives ``ride_frequency`` on its sprung load, its damper
  ``damping_ratio``, its preload the static ride position ``qpos = 0``;
* an anti-roll bar per axle is a fixed tendon ``susp_left - susp_right`` with stiffness
  ``roll_stiffness / track^2`` (MuJoCo's tendon spring);
* the tyres are the paper car's Magic Formula tyres with their nominal load set to the
  corner's static load (:meth:`Vehicle.tyres`): the same curves per unit load, so the
  cornering stiffness scales with the load as a tyre sized for the car would.

The paper's car is ``mjcf/car.xml`` itself, unchanged (:data:`PAPER` states its numbers,
and a test checks that ``PAPER.apply`` reproduces the file to within 1 %); the others are
derived from it. ``vehicle(name_or_path)`` gives a registered car or reads one from a
JSON file of :class:`Vehicle`'s fields.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

from tasks import files
from tasks import tyre as tyre_lib

G = 9.81
# The paper car's parts (mjcf/car.xml), the reference the others are scaled from.
_REF_MASS, _REF_RADIUS = 650.0, 0.3
_REF_PARTS = {"wheel": 12.0, "upright_front": 3.0, "knuckle": 1.0, "upright_rear": 4.0}  # kg
_REF_CORNER = _REF_PARTS["wheel"] + _REF_PARTS["upright_front"] + _REF_PARTS["knuckle"]  # = wheel + upright_rear
_REF_WHEEL_INERTIA = (0.45, 0.8, 0.45)  # kg m^2, about the wheel's x, y (spin), z
_REF_SMALL_INERTIA = {"upright_front": 0.05, "knuckle": 0.01, "upright_rear": 0.06}  # kg m^2, each axis
_REF_GAINS = {"steer_kp": 3000.0, "steer_kv": 60.0, "drive_kv": 2000.0, "steer_damping": 5.0,
              "steer_armature": 0.05, "spin_armature": 0.01}
_WHEELS = ("fl", "fr", "rl", "rr")


@dataclass(frozen=True)
class Vehicle:
    """A two-axle, front-steered, front-driven car (SI units); see the module docstring."""

    name: str
    description: str
    mass: float  # kg, the whole car
    wheelbase: float  # m
    front_weight: float  # -, share of the static weight on the front axle
    track_width: float  # m
    cg_height: float  # m, the sprung mass's centre above the ground at rest
    yaw_inertia: float  # kg m^2, the whole car about its centre of mass
    wheel_radius: float  # m
    ride_frequency: float  # Hz, each corner's sprung mass on its spring
    damping_ratio: float  # -, each corner's damper
    roll_stiffness: float  # N m/rad per axle from an anti-roll bar (0: springs only)
    drag_coefficient: float  # N s^2/m^2: 0.5 rho C_d A
    body_size: tuple[float, float, float]  # m, the body's length, width, height (drawing only)

    RANGES = {
        "mass": (100.0, 5000.0), "wheelbase": (1.5, 4.5), "front_weight": (0.3, 0.7),
        "track_width": (1.0, 2.2), "cg_height": (0.3, 1.2), "yaw_inertia": (50.0, 20000.0),
        "wheel_radius": (0.2, 0.5), "ride_frequency": (0.8, 3.0), "damping_ratio": (0.1, 1.0),
        "roll_stiffness": (0.0, 2e5), "drag_coefficient": (0.0, 5.0),
    }

    def __post_init__(self):
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise ValueError(f"vehicle name must be an identifier (letters, digits, _), got {self.name!r}")
        for name, (lo, hi) in self.RANGES.items():
            files.number(getattr(self, name), f"vehicle {self.name}: {name}", lo, hi)
        size = tuple(self.body_size)
        if len(size) != 3:
            raise ValueError(f"vehicle {self.name}: body_size must be (length, width, height), got {self.body_size!r}")
        for label, value in zip(("length", "width", "height"), size):
            files.number(value, f"vehicle {self.name}: body {label}", 0.5, 8.0)
        object.__setattr__(self, "body_size", tuple(float(x) for x in size))
        if self.wheel_radius >= self.cg_height:
            raise ValueError(f"vehicle {self.name}: cg_height {self.cg_height} m must be above the wheel "
                             f"radius {self.wheel_radius} m")
        if 4 * self.corner_parts()["total"] >= 0.5 * self.mass:
            raise ValueError(f"vehicle {self.name}: the unsprung masses would exceed half the car")
        unsprung = self.unsprung_yaw_inertia()
        if self.yaw_inertia <= 1.2 * unsprung:
            raise ValueError(f"vehicle {self.name}: yaw_inertia {self.yaw_inertia} kg m^2 is below what its "
                             f"wheels alone give ({1.2 * unsprung:.0f} with the chassis' share)")

    # -- derived geometry -----------------------------------------------------------------

    @property
    def l_f(self) -> float:
        """m, centre of mass to the front axle."""
        return self.wheelbase * (1.0 - self.front_weight)

    @property
    def l_b(self) -> float:
        """m, centre of mass to the rear axle."""
        return self.wheelbase * self.front_weight

    def axle_loads(self) -> tuple[float, float]:
        """Static front and rear axle loads, N."""
        return self.mass * G * self.front_weight, self.mass * G * (1.0 - self.front_weight)

    def tyres(self) -> tuple[tyre_lib.TyreParams, tyre_lib.TyreParams]:
        """Front and rear tyres: the paper car's curves at this car's static corner loads."""
        if self == PAPER:
            return tyre_lib.FRONT, tyre_lib.REAR
        front, rear = self.axle_loads()
        return (replace(tyre_lib.FRONT, nominal_load=front / 2), replace(tyre_lib.REAR, nominal_load=rear / 2))

    def corner_parts(self) -> dict:
        """Each corner's unsprung masses (kg), scaled from the paper car's by the car's mass."""
        s = self.mass / _REF_MASS
        parts = {k: v * s for k, v in _REF_PARTS.items()}
        parts["total"] = parts["wheel"] + parts["upright_front"] + parts["knuckle"]  # = wheel + upright_rear
        return parts

    def _inertia_scale(self) -> float:
        return self.mass / _REF_MASS * (self.wheel_radius / _REF_RADIUS) ** 2

    def unsprung_yaw_inertia(self) -> float:
        """kg m^2 of the four corners about the car's centre of mass (point masses plus own inertia)."""
        parts, si = self.corner_parts(), self._inertia_scale()
        own = 4 * _REF_WHEEL_INERTIA[2] * si + 2 * (_REF_SMALL_INERTIA["upright_front"] + _REF_SMALL_INERTIA["knuckle"]
                                                    + _REF_SMALL_INERTIA["upright_rear"]) * self.mass / _REF_MASS
        half = self.track_width / 2
        return own + 2 * parts["total"] * (self.l_f ** 2 + self.l_b ** 2 + 2 * half ** 2)

    # -- the MJCF ---------------------------------------------------------------------------

    def apply(self, root) -> None:
        """Rewrite ``root`` (``mjcf/car.xml`` parsed by ``dm_control.mjcf``) into this car."""
        parts, si, sm = self.corner_parts(), self._inertia_scale(), self.mass / _REF_MASS
        r, half = self.wheel_radius, self.track_width / 2
        m_u = parts["total"]
        m_s = self.mass - 4 * m_u
        x_s = -2 * m_u * (self.l_f - self.l_b) / m_s  # whole car's centre of mass at the chassis origin
        chassis = root.find("body", "chassis")
        chassis.pos = [0.0, 0.0, self.cg_height]
        iz = self.yaw_inertia - self.unsprung_yaw_inertia() - m_s * x_s ** 2
        scale = m_s / (_REF_MASS - 4 * _REF_CORNER)
        chassis.inertial.mass = m_s
        chassis.inertial.pos = [x_s, 0.0, 0.0]
        chassis.inertial.diaginertia = [180.0 * scale * (self.track_width / 1.5) ** 2, max(850.0 / 878.0 * iz, 1.0), iz]
        length, width, height = self.body_size
        lower = root.find("geom", "body_lower")
        lower.size = [length / 2, width / 2, height / 7]
        lower.pos = [0.0, 0.0, 0.05 * height / 1.4]
        cabin = root.find("geom", "cabin")
        cabin.size = [length / 4, 0.88 * width / 2, height / 7]
        cabin.pos = [-0.05 * length, 0.0, 0.45 * height / 1.4]
        front_load, rear_load = (load / 2 - m_u * G for load in self.axle_loads())  # sprung corner loads, N
        omega = 2 * math.pi * self.ride_frequency
        for wheel in _WHEELS:
            front = wheel[0] == "f"
            x = self.l_f if front else -self.l_b
            y = half if wheel[1] == "l" else -half
            upright = root.find("body", f"upright_{wheel}")
            upright.pos = [x, y, r - self.cg_height]
            name = "upright_front" if front else "upright_rear"
            upright.inertial.mass = parts[name]
            upright.inertial.diaginertia = [_REF_SMALL_INERTIA[name] * sm] * 3
            load = front_load if front else rear_load
            k = load / G * omega ** 2
            joint = root.find("joint", f"susp_{wheel}")
            joint.stiffness = k
            joint.damping = 2 * self.damping_ratio * math.sqrt(k * load / G)
            joint.springref = -load / k
            if front:
                knuckle = root.find("body", f"knuckle_{wheel}")
                knuckle.inertial.mass = parts["knuckle"]
                knuckle.inertial.diaginertia = [_REF_SMALL_INERTIA["knuckle"] * sm] * 3
                steer = root.find("joint", f"steer_{wheel}")
                steer.damping = _REF_GAINS["steer_damping"] * si
                steer.armature = _REF_GAINS["steer_armature"] * si
                servo = root.find("actuator", f"steer_{wheel}")
                servo.kp, servo.kv = _REF_GAINS["steer_kp"] * si, _REF_GAINS["steer_kv"] * si
            body = root.find("body", f"wheel_{wheel}")
            body.inertial.mass = parts["wheel"]
            body.inertial.diaginertia = [i * si for i in _REF_WHEEL_INERTIA]
            root.find("geom", f"tyre_{wheel}").size = [r]
            root.find("site", f"touch_{wheel}").size = [1.1 * r]  # holds the contact point below the hub
            root.find("geom", f"tyre_{wheel}_visual").size = [r, 0.1 * r / _REF_RADIUS]
            root.find("joint", f"spin_{wheel}").armature = _REF_GAINS["spin_armature"] * si
            drive = root.find("actuator", f"{'drive' if front else 'roll'}_{wheel}")
            drive.kv = _REF_GAINS["drive_kv"] * si
        if self.roll_stiffness > 0:
            stiffness = self.roll_stiffness / self.track_width ** 2
            for axle in ("f", "r"):
                bar = root.tendon.add("fixed", name=f"anti_roll_{axle}", stiffness=stiffness)
                bar.add("joint", joint=f"susp_{axle}l", coef=1.0)
                bar.add("joint", joint=f"susp_{axle}r", coef=-1.0)

    # -- files ------------------------------------------------------------------------------

    def to_dict(self) -> dict:
        d = asdict(self)
        d["body_size"] = list(self.body_size)
        return d

    @classmethod
    def from_dict(cls, d, source: str = "vehicle") -> Vehicle:
        d = files.mapping(d, source)
        known = [f.name for f in fields(cls)]
        unknown, missing = set(d) - set(known), [k for k in known if k not in d]
        if unknown:
            raise ValueError(f"{source}: unknown vehicle fields {sorted(unknown)}; known: {known}")
        if missing:
            raise ValueError(f"{source}: missing vehicle fields {missing}")
        if not isinstance(d["body_size"], (list, tuple)):
            raise ValueError(f"{source}: body_size must be a list [length, width, height], got {d['body_size']!r}")
        try:
            return cls(**d)
        except ValueError as e:  # a value out of range: name the file it came from
            raise ValueError(f"{source}: {e}") from None


PAPER = Vehicle(
    name="paper", description="the paper's 650 kg, 4 m car (mjcf/car.xml as written)",
    mass=650.0, wheelbase=2.5, front_weight=0.5, track_width=1.5, cg_height=0.5, yaw_inertia=650.0 * 1.25 * 1.25,
    wheel_radius=0.3, ride_frequency=1.86, damping_ratio=0.41, roll_stiffness=0.0, drag_coefficient=0.4,
    body_size=(4.0, 1.7, 1.4),
)
SEDAN = Vehicle(
    name="sedan", description="a 1500 kg, 4.8 m front-drive sedan, 60 % of its weight on the front axle",
    mass=1500.0, wheelbase=2.75, front_weight=0.6, track_width=1.58, cg_height=0.55, yaw_inertia=2700.0,
    wheel_radius=0.32, ride_frequency=1.4, damping_ratio=0.35, roll_stiffness=30000.0,
    drag_coefficient=0.5 * 1.2 * 0.29 * 2.25, body_size=(4.8, 1.82, 1.45),
)
SUV = Vehicle(
    name="suv", description="a 2100 kg, 4.9 m front-drive SUV with a high centre of mass",
    mass=2100.0, wheelbase=2.85, front_weight=0.56, track_width=1.65, cg_height=0.75, yaw_inertia=4300.0,
    wheel_radius=0.36, ride_frequency=1.5, damping_ratio=0.35, roll_stiffness=60000.0,
    drag_coefficient=0.5 * 1.2 * 0.36 * 2.8, body_size=(4.9, 1.93, 1.75),
)
VEHICLES = {v.name: v for v in (PAPER, SEDAN, SUV)}


def vehicle(spec: str | Path | Vehicle = "paper") -> Vehicle:
    """A registered car by name (``paper``, ``sedan``, ``suv``), a :class:`Vehicle`, or one read
    from a JSON file of its fields."""
    if isinstance(spec, Vehicle):
        return spec
    text = str(spec)
    if text in VEHICLES:
        return VEHICLES[text]
    if text.endswith(".json"):
        return Vehicle.from_dict(files.read_json(Path(text)), source=text)
    raise ValueError(f"unknown vehicle {text!r}; known: {', '.join(VEHICLES)}, or a .json file of Vehicle's fields")
