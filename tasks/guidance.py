"""What the paper's vision system gives the controller: road terms for a car pose.

Shared by the MuJoCo task and the surrogate so both plants see the road the same
way. For a car at ``(x, y)`` with heading ``psi`` and speed ``v``:

* ``s, y_e, psi_road, curvature``: exact projection onto the centreline;
* ``psi_e = wrap(psi - psi_road)``, the heading error (rad, in (-pi, pi]);
* ``rho_hat = v * k_ahead``, the target yaw rate (rad/s), where ``k_ahead`` is the
  signed mean curvature over the next ``preview_time * v`` metres (the steering
  rules' input). ``preview_time = 0`` is the paper (the curvature under the car); a
  short preview (0.25 s by default) turns a step in the road's curvature into a ramp
  that starts just before it, so the car begins to turn as the road does.
* ``rho_ahead = v * k_sharp``, the speed rules' input (rad/s, >= 0), where ``k_sharp``
  is the larger of the mean of ``|k|`` over the next ``speed_preview_time * v`` metres
  (2 s by default: braking from 35 to 28 m/s takes about that long; a magnitude does
  not cancel at an s-curve's reversal) and the mean of ``|k|`` over the last
  ``SPEED_HOLD_TIME * v`` metres behind the car (0.5 s). The look-back holds a turn's
  sharpness until the car has left it, then fades it out continuously, so the speed
  law does not speed up while still in the turn. ``rho_ahead * v`` is the lateral
  acceleration the road around the car asks for at the current speed (what U2 penalises).

Why two: with one preview the speed law either sees a sharp curve too late or the
steering starts turning too early (the measurements: ``docs/NOTES.md``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from tasks import track as track_lib
from tasks.track import Track

CRASH_LATERAL_ERROR = 1.5  # m: the paper's "off the road"
END_OF_ROAD_MARGIN = 0.1  # m: projection clamps s at the road's length, so "reached" is this close
MAX_PREVIEW_TIME = 3.0  # s
STEER_PREVIEW_TIME = 0.25  # s, rho_hat's look-ahead
SPEED_PREVIEW_TIME = 2.0  # s, rho_ahead's look-ahead
PREVIEW_DEFAULTS = {"preview_time": STEER_PREVIEW_TIME, "speed_preview_time": SPEED_PREVIEW_TIME}  # task keywords
SPEED_HOLD_TIME = 0.5  # s, rho_ahead's look-back (keeps a turn's sharpness until the car is out of it)
ROAD_NAMES = ("rho_hat", "psi_hat", "v_hat", "curvature", "rho_ahead")  # the task's ``road`` observation
RHO_HAT, V_HAT, RHO_AHEAD = (ROAD_NAMES.index(name) for name in ("rho_hat", "v_hat", "rho_ahead"))


class Guidance(NamedTuple):
    s: np.ndarray
    y_e: np.ndarray
    psi_e: np.ndarray
    psi_road: np.ndarray
    curvature: np.ndarray
    rho_hat: np.ndarray
    rho_ahead: np.ndarray


def check_preview_time(preview_time: float, name: str = "preview_time") -> float:
    ok = isinstance(preview_time, (int, float, np.floating, np.integer)) and not isinstance(preview_time, bool)
    if not (ok and 0.0 <= preview_time <= MAX_PREVIEW_TIME):
        raise ValueError(f"{name} must be a number in [0, {MAX_PREVIEW_TIME}] s, got {preview_time!r}")
    return float(preview_time)


def at_end(s, length):
    """Whether arc length ``s`` has reached the end of a road of ``length`` (vectorised)."""
    return np.asarray(s) >= np.asarray(length) - END_OF_ROAD_MARGIN


def episode_end(y_e, s, length, crash_lateral_error: float | None = CRASH_LATERAL_ERROR):
    """``(crashed, finished)`` for cars at lateral error ``y_e`` and arc length ``s`` on roads of
    ``length`` (vectorised): a crash is ``|y_e| > crash_lateral_error`` (never with ``None``),
    the end of the road is :func:`at_end` without a crash. The one rule for where an
    episode ends, in the task and on the surrogate (floats in, the task's case: bools out)."""
    if isinstance(y_e, float) and isinstance(s, float) and isinstance(length, float):
        crashed = crash_lateral_error is not None and abs(y_e) > crash_lateral_error
        return crashed, not crashed and s >= length - END_OF_ROAD_MARGIN
    y_e = np.asarray(y_e)
    crashed = np.zeros(y_e.shape, dtype=bool) if crash_lateral_error is None else np.abs(y_e) > crash_lateral_error
    return crashed, ~crashed & at_end(s, length)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angle wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def preview_curvature(track: Track, s, v, preview_time: float) -> np.ndarray:
    """``k_ahead``: the signed mean curvature ahead of cars at ``s`` moving at ``v``."""
    if preview_time <= 0:
        return track.curvature_at(s)
    return track.mean_curvature(s, preview_time * np.abs(v))


def sharpness_from(rho_ahead, v) -> np.ndarray:
    """``k_sharp`` back from the road observation: ``rho_ahead / |v|``, the speed floored at
    1 m/s (a standing car's ``rho_ahead`` is 0). What the speed laws that work on the turn
    ahead's curvature (the ``"u2"`` speed rules, the scheduled LQR's) read."""
    return np.asarray(rho_ahead, dtype=float) / np.maximum(np.abs(np.asarray(v, dtype=float)), 1.0)


def sharpness_ahead(track: Track, s, v, speed_preview_time: float) -> np.ndarray:
    """``k_sharp``: the mean of ``|k|`` ahead of cars at ``s`` moving at ``v``, or, where
    larger, the mean of ``|k|`` over the ``SPEED_HOLD_TIME`` behind them (>= 0).

    The larger of two continuous windows is continuous: ``k_sharp`` ramps up before a
    turn, holds through it and ramps down in the 0.5 s after it, without a step.
    """
    if speed_preview_time <= 0:
        return np.abs(track.curvature_at(s))
    s, v = np.asarray(s, dtype=float), np.abs(np.asarray(v, dtype=float))
    ahead = track.mean_abs_curvature(s, speed_preview_time * v)
    back = np.maximum(s - SPEED_HOLD_TIME * v, 0.0)
    return np.maximum(ahead, track.mean_abs_curvature(back, s - back))


def road_observation(batch: track_lib.Batch, s, v, v_hat, preview_time: float, speed_preview_time: float):
    """The task's road observation ``[rho_hat, psi_hat, v_hat, curvature, rho_ahead]`` (N, 5) per
    car of a :class:`~tasks.track.Batch` in one compiled pass (``tasks.road_kernels``): ``v`` times
    :func:`preview_curvature`, ``heading_at``, ``v_hat``, ``curvature_at`` and ``|v|`` times
    :func:`sharpness_ahead`, equal to them (tested). ``s``, ``v``, ``v_hat``: (N,) each."""
    from tasks import road_kernels

    return road_kernels.road_observation(batch.table, s, v, v_hat, float(preview_time), float(speed_preview_time),
                                         SPEED_HOLD_TIME)


def guidance(track: Track, x, y, psi, v, preview_time: float = 0.0, speed_preview_time: float = 0.0,
             near=None) -> Guidance:
    """Road terms for cars at ``(x, y, psi)`` moving at ``v`` (all broadcastable); both
    previews 0 is the paper (``rho_ahead = |rho_hat|``). ``near``: the cars' last arc
    lengths, to follow them along the road (:meth:`Track.project`). One car followed along
    the road (floats, the MuJoCo task's case) takes :func:`follow_one`."""
    if near is not None and all(isinstance(a, float) for a in (x, y, psi, v, near)):
        return follow_one(track, x, y, psi, v, preview_time, speed_preview_time, near)
    p = track.project(x, y, near=near)
    v = np.asarray(v, dtype=float)
    return Guidance(
        s=p.s,
        y_e=p.y_e,
        psi_e=wrap_angle(np.asarray(psi) - p.psi_road),
        psi_road=p.psi_road,
        curvature=p.curvature,
        rho_hat=v * preview_curvature(track, p.s, v, preview_time),
        rho_ahead=np.abs(v) * sharpness_ahead(track, p.s, v, speed_preview_time),
    )


def follow_one(track: Track, x: float, y: float, psi: float, v: float, preview_time: float,
               speed_preview_time: float, near: float) -> Guidance:
    """:func:`guidance` for one car followed from ``near`` (floats), compiled
    (``tasks.road_kernels.follow_terms``, what the MuJoCo task asks every control step): the
    batched path's formulas (:meth:`Track.project`, the previews) for one car, branch for
    branch (tested equal on the training, evaluation and waypoint roads)."""
    from tasks import road_kernels

    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(track_lib.NON_FINITE_POINT)
    if not math.isfinite(near):
        raise ValueError(track_lib.NON_FINITE_NEAR)
    table, lengths, x0, y0 = track.kernel_tables
    return Guidance(*road_kernels.follow_terms(table, lengths, x0, y0, x, y, psi, v, near, preview_time,
                                               speed_preview_time, SPEED_HOLD_TIME, track_lib.PROJECTION_REACH,
                                               track_lib.STRAIGHT_TURN))
