"""What the paper's vision system gives the controller: road terms for a car pose.

Shared by the MuJoCo task and the surrogate so both plants see the road the same
way. For a car at ``(x, y)`` with heading ``psi`` and speed ``v``:

* ``s, y_e, psi_road, curvature``: exact projection onto the centreline;
* ``psi_e = wrap(psi - psi_road)``, the heading error (rad, in (-pi, pi]);
* ``rho_hat = v * k_ahead``, the target yaw rate (rad/s), where ``k_ahead`` is the
  curvature previewed over the next ``preview_time * v`` metres: the mean of
  ``|k|`` over that stretch, signed like the mean of ``k``. ``preview_time = 0`` is
  the paper (the curvature under the car); a camera sees ahead, and a short
  preview lets the speed law slow down *before* a sharp turn rather than in it.
  The magnitude is the mean of ``|k|`` so that at an s-curve's reversal, where a
  signed mean would cancel to "straight", the preview still says "sharp".
  ``rho_hat * v`` is then the lateral acceleration the road asks for (U2).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tasks.track import Track

CRASH_LATERAL_ERROR = 1.5  # m: the paper's "off the road"
END_OF_ROAD_MARGIN = 0.1  # m: projection clamps s at the road's length, so "reached" is this close
MAX_PREVIEW_TIME = 3.0  # s


class Guidance(NamedTuple):
    s: np.ndarray
    y_e: np.ndarray
    psi_e: np.ndarray
    psi_road: np.ndarray
    curvature: np.ndarray
    rho_hat: np.ndarray


def check_preview_time(preview_time: float) -> float:
    if not 0.0 <= preview_time <= MAX_PREVIEW_TIME:
        raise ValueError(f"preview_time must be in [0, {MAX_PREVIEW_TIME}] s, got {preview_time}")
    return float(preview_time)


def at_end(s, length):
    """Whether arc length ``s`` has reached the end of a road of ``length`` (vectorised)."""
    return np.asarray(s) >= np.asarray(length) - END_OF_ROAD_MARGIN


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angle wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def preview_curvature(track: Track, s, v, preview_time: float) -> np.ndarray:
    """``k_ahead`` for cars at arc length ``s`` moving at ``v`` (see the module docstring)."""
    if preview_time <= 0:
        return track.curvature_at(s)
    ahead = preview_time * np.abs(v)
    return np.sign(track.mean_curvature(s, ahead)) * track.mean_abs_curvature(s, ahead)


def guidance(track: Track, x, y, psi, v, preview_time: float = 0.0) -> Guidance:
    """Road terms for cars at ``(x, y, psi)`` moving at ``v`` (all broadcastable)."""
    p = track.project(x, y)
    v = np.asarray(v, dtype=float)
    k_ahead = preview_curvature(track, p.s, v, preview_time)
    return Guidance(
        s=p.s,
        y_e=p.y_e,
        psi_e=wrap_angle(np.asarray(psi) - p.psi_road),
        psi_road=p.psi_road,
        curvature=p.curvature,
        rho_hat=v * k_ahead,
    )
