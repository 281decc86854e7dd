"""Named roads: the paper's 10 training s-curves.

The paper gives only the ranges (target yaw rates -0.2 to 0.2 rad/s at 20 to
40 m/s). Our choice: ten (rho_hat, speed) pairs covering the grid of the
controller's rule centres, first turn alternating left/right, from gentle
(1.5 m/s^2 asked) to the sharp, fast curve that exceeds the 4.5 m/s^2 comfort
limit (7 m/s^2 asked), so U2 has something to slow down for.

Lengths are set by time at the nominal speed: 2 s of straight, each turn 5 s
(so a turn's heading change is ``5 rho_hat``: 0.25 to 1 rad), 2 s of straight.
One pass over all ten is 140 s of nominal driving.
"""

from __future__ import annotations

from dataclasses import dataclass

from tasks.track import Track, s_curve

STRAIGHT_TIME = 2.0  # s at nominal speed, before and after the turns
TURN_TIME = 5.0  # s at nominal speed, each of the two turns
CURVE_TIME = 2 * STRAIGHT_TIME + 2 * TURN_TIME  # s: one curve at nominal speed (a training pass per car)


@dataclass(frozen=True)
class CurveSpec:
    """An s-curve named by its first turn's target yaw rate and its nominal speed."""

    name: str
    rho_hat: float  # rad/s, signed: > 0 turns left first
    speed: float  # m/s, nominal (the target v_hat)

    @property
    def radius(self) -> float:
        return self.speed / abs(self.rho_hat)

    @property
    def lateral_acceleration(self) -> float:
        """What the turn asks for at nominal speed, m/s^2."""
        return abs(self.rho_hat) * self.speed

    @property
    def track(self) -> Track:
        return s_curve(
            self.radius,
            direction=1 if self.rho_hat > 0 else -1,
            straight=STRAIGHT_TIME * self.speed,
            arc=TURN_TIME * self.speed,
        )


_PAIRS = (  # (first-turn rho_hat rad/s, speed m/s)
    (0.05, 40.0), (-0.05, 30.0), (0.10, 20.0), (-0.10, 30.0), (0.10, 40.0),
    (-0.15, 25.0), (0.15, 35.0), (-0.20, 20.0), (0.20, 30.0), (-0.20, 35.0),
)

TRAINING_CURVES: tuple[CurveSpec, ...] = tuple(
    CurveSpec(f"s_curve_{i:02d}", rho, v) for i, (rho, v) in enumerate(_PAIRS, start=1)
)


@dataclass(frozen=True)
class RoadSpec:
    """Any named road with a nominal speed (held-out validation roads)."""

    name: str
    track: Track
    speed: float  # m/s


def _held_out() -> tuple[RoadSpec, ...]:
    def s(radius, direction, speed):
        return s_curve(radius, direction, straight=STRAIGHT_TIME * speed, arc=TURN_TIME * speed)

    multi = Track.from_segments([
        (60.0, 0.0), (150.0, 1 / 300.0), (40.0, 0.0), (120.0, -1 / 150.0), (200.0, 1 / 400.0),
        (60.0, 0.0), (150.0, -1 / 200.0), (60.0, 0.0),
    ])
    return (
        RoadSpec("held_left_r250_v32", s(250.0, +1, 32.0), 32.0),
        RoadSpec("held_right_r180_v28", s(180.0, -1, 28.0), 28.0),
        RoadSpec("held_left_r500_v38", s(500.0, +1, 38.0), 38.0),
        RoadSpec("held_right_r120_v22", s(120.0, -1, 22.0), 22.0),
        RoadSpec("held_multi_curve_v30", multi, 30.0),
    )


# Roads never used in training: other radii and speeds, both directions, and a longer
# road of several curves of different radii (up to 6 m/s^2 asked at 30 m/s).
HELD_OUT_ROADS: tuple[RoadSpec, ...] = _held_out()
