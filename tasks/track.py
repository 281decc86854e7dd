"""Planar roads built from segments of constant curvature.

Conventions (tested in ``tests/test_track.py``):

* The road starts at the origin heading along +x unless told otherwise.
* Curvature ``k > 0`` turns left (counter-clockwise), ``k < 0`` right, ``k = 0``
  is a straight. Units: metres, radians, 1/m.
* Arc length ``s`` runs from 0 at the start to ``Track.length`` at the end.
* The lateral error ``y_e`` is positive to the *left* of the centreline,
  measured perpendicular to it.
* ``psi_road`` is the centreline heading at ``s`` (continuous, not wrapped).

Projection onto the centreline is exact: a point is projected onto each segment in
closed form (line or circle) and the nearest foot point wins. Points beyond either
end are clamped to that end. A car is *followed* along the road (``project(...,
near=last_s)``): only foot points within ``PROJECTION_REACH`` of its last arc length
count, so a road that turns through more than a circle or passes near itself never
hands the car another part of the road.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

_MIN_SEGMENT_M = 1e-3  # shorter segments are almost certainly a mistake
_MAX_ABS_CURVATURE = 1.0  # 1/m: a 1 m radius is already far beyond a car's turning circle
# rad: a segment that turns less projects as a straight. Past it the arc's centre (1/k away) is
# known to ~1e-16/k m, worse than the arc's own departure from its chord (k L^2 / 8): both ~1e-8 L.
STRAIGHT_TURN = 1e-7
PROJECTION_REACH = 25.0  # m of road either side of the last arc length that a followed car may move to
# what a projection says of a non-finite point or last arc length (the batched path and the one-car one)
NON_FINITE_POINT = "cannot project a non-finite point onto the track"
NON_FINITE_NEAR = "near must be finite arc lengths"


class Projection(NamedTuple):
    """Result of :meth:`Track.project`; each field has the input's batch shape."""

    s: np.ndarray  # arc length of the foot point, m
    y_e: np.ndarray  # signed lateral offset, m, positive to the left
    psi_road: np.ndarray  # centreline heading at s, rad
    curvature: np.ndarray  # centreline curvature at s, 1/m


@dataclass(frozen=True)
class Track:
    """A centreline of constant-curvature segments, with exact geometry queries.

    Build with :meth:`from_segments`; the arrays below are derived there.
    """

    lengths: np.ndarray  # (M,) m
    curvatures: np.ndarray  # (M,) 1/m
    s0: np.ndarray  # (M,) arc length at each segment start
    x0: np.ndarray  # (M,) segment start x, m
    y0: np.ndarray  # (M,) segment start y, m
    h0: np.ndarray  # (M,) heading at segment start, rad

    @classmethod
    def from_segments(
        cls,
        segments: Iterable[tuple[float, float]],
        start: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> Track:
        """Road from ``[(length_m, curvature_1_per_m), ...]`` starting at ``(x, y, heading)``."""
        segs = [tuple(seg) for seg in segments]
        if not segs:
            raise ValueError("a track needs at least one segment, got none")
        lengths, curvatures = [], []
        for i, seg in enumerate(segs):
            if len(seg) != 2:
                raise ValueError(f"segment {i} must be (length_m, curvature_1_per_m), got {seg!r}")
            length, k = float(seg[0]), float(seg[1])
            if not math.isfinite(length) or length < _MIN_SEGMENT_M:
                raise ValueError(f"segment {i} length must be finite and >= {_MIN_SEGMENT_M} m, got {length}")
            if not math.isfinite(k) or abs(k) > _MAX_ABS_CURVATURE:
                raise ValueError(
                    f"segment {i} curvature must be finite with |k| <= {_MAX_ABS_CURVATURE} 1/m, got {k}"
                )
            lengths.append(length)
            curvatures.append(k)
        x, y, h = (float(v) for v in start)
        if not all(math.isfinite(v) for v in (x, y, h)):
            raise ValueError(f"start must be finite (x, y, heading), got {start!r}")
        s0, x0, y0, h0 = [], [], [], []
        s = 0.0
        for length, k in zip(lengths, curvatures):
            s0.append(s), x0.append(x), y0.append(y), h0.append(h)
            x, y = _advance(x, y, h, k, length)
            h += k * length
            s += length
        arr = lambda v: np.asarray(v, dtype=float)  # noqa: E731
        return cls(arr(lengths), arr(curvatures), arr(s0), arr(x0), arr(y0), arr(h0))

    # -- queries along the centreline -------------------------------------------------

    @cached_property
    def kernel_tables(self) -> tuple:
        """The road as ``tasks.road_kernels.follow_terms`` takes it: a one-road :class:`Batch`
        table, then the segments' lengths and start points."""
        floats = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        return (Batch([self], np.zeros(1, dtype=int)).table, floats(self.lengths), floats(self.x0), floats(self.y0))

    @cached_property
    def length(self) -> float:
        return float(self.s0[-1] + self.lengths[-1])

    @cached_property
    def _turned_before(self) -> np.ndarray:
        """Absolute heading change before each segment (M + 1,)."""
        return np.concatenate([[0.0], np.cumsum(np.abs(self.curvatures) * self.lengths)])

    def _clamp(self, s) -> np.ndarray:
        """Arc lengths clamped to the road (like ``np.clip``, a few times faster on small arrays:
        these queries run per car and step)."""
        return np.minimum(np.maximum(np.asarray(s, dtype=float), 0.0), self.length)

    @property
    def segments(self) -> list[tuple[float, float]]:
        return [(float(L), float(k)) for L, k in zip(self.lengths, self.curvatures)]

    def segment_index(self, s: np.ndarray) -> np.ndarray:
        """Index of the segment holding arc length ``s`` (clamped to the road)."""
        idx = np.searchsorted(self.s0, np.asarray(s, dtype=float), side="right") - 1
        return np.minimum(np.maximum(idx, 0), len(self.lengths) - 1)  # np.clip, without its overhead

    def curvature_at(self, s: np.ndarray) -> np.ndarray:
        return self.curvatures[self.segment_index(s)]

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        s = self._clamp(s)
        i = self.segment_index(s)
        return self.h0[i] + self.curvatures[i] * (s - self.s0[i])

    def mean_curvature(self, s: np.ndarray, ahead: np.ndarray) -> np.ndarray:
        """Mean curvature over ``[s, s + ahead]``: heading change over distance (exact).

        With ``ahead <= 0`` this is the curvature at ``s``.
        """
        return self._window_mean(s, ahead, self.heading_at, self.curvature_at)

    def turned_at(self, s: np.ndarray) -> np.ndarray:
        """Total absolute heading change from the start to ``s`` (rad, non-decreasing)."""
        s = self._clamp(s)
        i = self.segment_index(s)
        before = self._turned_before[i]
        return before + np.abs(self.curvatures[i]) * (s - self.s0[i])

    def mean_abs_curvature(self, s: np.ndarray, ahead: np.ndarray) -> np.ndarray:
        """Mean of ``|curvature|`` over ``[s, s + ahead]`` (exact); ``|k(s)|`` for ``ahead <= 0``."""
        return self._window_mean(s, ahead, self.turned_at, lambda s: np.abs(self.curvature_at(s)))

    def _window_mean(self, s, ahead, integral, at_point) -> np.ndarray:
        """Mean over ``[s, far = min(s + ahead, L)]`` of a quantity whose running integral
        along the road is ``integral``: ``(integral(far) - integral(s)) / (far - s)``, or
        ``at_point(s)`` where that span is empty."""
        s = np.asarray(s, dtype=float)
        ahead = np.broadcast_to(np.asarray(ahead, dtype=float), s.shape)
        far = np.minimum(s + np.maximum(ahead, 0.0), self.length)
        span = far - np.minimum(s, self.length)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = (integral(far) - integral(s)) / span
        return np.where(span > 1e-9, mean, at_point(s))

    def mean_curvature_derivatives(self, s: np.ndarray, ahead: np.ndarray):
        """:meth:`mean_curvature` and its partial derivatives w.r.t. ``s`` and ``ahead``.

        With ``far = min(s + ahead, L)`` and ``span = far - s`` the mean is
        ``(psi(far) - psi(s)) / span``; where ``far`` is clamped to the road's end it
        no longer moves with ``s`` or ``ahead``. Zero span gives zero derivatives.
        """
        s = np.asarray(s, dtype=float)
        ahead = np.broadcast_to(np.asarray(ahead, dtype=float), s.shape)
        mean = self.mean_curvature(s, ahead)
        far = np.minimum(s + np.maximum(ahead, 0.0), self.length)
        span = far - np.minimum(s, self.length)
        free = (s + ahead < self.length) & (ahead > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            k_s = self.curvature_at(s)
            d_s = np.where(free, self.curvature_at(far) - k_s, mean - k_s) / span
            d_ahead = np.where(free, (self.curvature_at(far) - mean) / span, 0.0)
        ok = span > 1e-9
        return mean, np.where(ok, d_s, 0.0), np.where(ok, d_ahead, 0.0)

    def point_at(self, s: np.ndarray) -> np.ndarray:
        """Centreline points ``(..., 2)`` at arc lengths ``s`` (clamped to the road)."""
        s = self._clamp(s)
        i = self.segment_index(s)
        px, py = _advance(self.x0[i], self.y0[i], self.h0[i], self.curvatures[i], s - self.s0[i])
        return np.stack([px, py], axis=-1)

    def sample(self, spacing: float = 1.0, offset: float = 0.0) -> np.ndarray:
        """Points ``(N, 2)`` every ``spacing`` metres, shifted ``offset`` metres to the left."""
        if not spacing > 0:
            raise ValueError(f"spacing must be > 0 m, got {spacing}")
        s = np.linspace(0.0, self.length, max(2, int(math.ceil(self.length / spacing)) + 1))
        h = self.heading_at(s)
        return self.point_at(s) + offset * np.stack([-np.sin(h), np.cos(h)], axis=-1)

    # -- projection ---------------------------------------------------------------------

    def project(self, x: np.ndarray, y: np.ndarray, near: np.ndarray | None = None,
                reach: float = PROJECTION_REACH) -> Projection:
        """Exact projection of points ``(x, y)`` (any matching shapes) onto the centreline.

        Without ``near``: the nearest foot point anywhere on the road. With ``near`` (arc
        lengths, broadcastable to ``x``): the nearest foot point within ``reach`` metres of
        road either side of ``near``, so that a car followed along the road (``near`` its
        last ``s``) stays on its own part of a road that turns through more than a circle
        or comes back near itself.
        """
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if x.shape != y.shape:
            raise ValueError(f"x and y must have the same shape, got {x.shape} and {y.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError(NON_FINITE_POINT)
        shape = x.shape
        qx, qy = x.reshape(-1, 1), y.reshape(-1, 1)
        n, m = qx.shape[0], len(self.lengths)
        if near is None:  # every segment, each over its whole length, branch nearest its middle
            seg = np.broadcast_to(np.arange(m), (n, m))
            lo, hi, hint = np.zeros((n, m)), self.lengths[seg], 0.5 * self.lengths[seg]
        else:
            near = np.broadcast_to(np.asarray(near, dtype=float), shape).reshape(-1, 1)
            if not np.all(np.isfinite(near)):
                raise ValueError(NON_FINITE_NEAR)
            window_lo, window_hi = self._clamp(near - reach), self._clamp(near + reach)
            first, last = self.segment_index(window_lo), self.segment_index(window_hi)
            seg = first + np.arange(int(np.max(last - first)) + 1)  # (N, K) candidate segments
            valid = seg <= last
            seg = np.minimum(seg, m - 1)
            start = self.s0[seg]
            lo = np.clip(window_lo - start, 0.0, self.lengths[seg])
            hi = np.where(valid, np.clip(window_hi - start, 0.0, self.lengths[seg]), lo)
            hint = np.clip(near - start, lo, hi)
        local = _foot_on_segments(self, qx, qy, seg, lo, hi, hint)  # (N, K) arc length within each
        fx, fy = _advance(self.x0[seg], self.y0[seg], self.h0[seg], self.curvatures[seg], local)
        dist2 = (qx - fx) ** 2 + (qy - fy) ** 2
        if near is not None:
            dist2 = np.where(valid, dist2, np.inf)
        best = np.argmin(dist2, axis=1)
        rows = np.arange(n)
        i, s_local = seg[rows, best], local[rows, best]
        heading = self.h0[i] + self.curvatures[i] * s_local
        dx, dy = qx[:, 0] - fx[rows, best], qy[:, 0] - fy[rows, best]
        y_e = np.cos(heading) * dy - np.sin(heading) * dx  # cross(tangent, q - foot)
        return Projection(
            s=(self.s0[i] + s_local).reshape(shape),
            y_e=y_e.reshape(shape),
            psi_road=heading.reshape(shape),
            curvature=self.curvatures[i].reshape(shape),
        )


class Batch:
    """Several roads queried together: car ``i`` drives ``tracks[index[i]]``.

    The segments of every road are laid end to end in one table, so each query is one
    vectorised pass over all cars (not one per road); every arc length is the car's own
    road's and is clamped to that road, so the answers are :class:`Track`'s, road by road
    (tests hold them equal). It has the queries ``tasks.guidance`` previews with
    (``curvature_at``, ``mean_curvature``, ``mean_abs_curvature``), so the one guidance
    rule serves a road and a batch alike.
    """

    def __init__(self, tracks: Sequence[Track], index: np.ndarray):
        index = np.asarray(index, dtype=int)
        starts = np.cumsum([0.0] + [t.length for t in tracks])[:-1]
        first = np.cumsum([0] + [len(t.lengths) for t in tracks])[:-1]
        # Track's arrays, concatenated: each segment's s0 stays its own road's (Track's formulas read it)
        for name in ("lengths", "curvatures", "s0", "x0", "y0", "h0"):
            setattr(self, name, np.concatenate([getattr(t, name) for t in tracks]))
        self._turned_before = np.concatenate([t._turned_before[:-1] for t in tracks])
        self.table_s0 = np.concatenate([t.s0 + a for t, a in zip(tracks, starts)])  # along the whole table
        self.offset = starts[index]  # per car: where its road starts in the table
        self.length = np.array([t.length for t in tracks])[index]  # per car: its road's length
        self.first = first[index]
        self.last = (first + np.array([len(t.lengths) for t in tracks]) - 1)[index]

    @cached_property
    def table(self) -> tuple:
        """The table as the compiled queries take it (``tasks.road_kernels``)."""
        floats = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        ints = lambda a: np.ascontiguousarray(a, dtype=np.int64)  # noqa: E731
        return (floats(self.table_s0), ints(self.first), ints(self.last), floats(self.offset), floats(self.length),
                floats(self.curvatures), floats(self.s0), floats(self.h0), floats(self._turned_before))

    def segment_index(self, s) -> np.ndarray:
        """Index into the table of the segment holding each car's ``s`` (clamped to its road)."""
        idx = np.searchsorted(self.table_s0, np.asarray(s, dtype=float) + self.offset, side="right") - 1
        return np.minimum(np.maximum(idx, self.first), self.last)

    # Every other query is Track's own, on the table: its clamp takes the per-car lengths and
    # its segment lookup is the one above.
    _clamp = Track._clamp
    curvature_at = Track.curvature_at
    heading_at = Track.heading_at
    turned_at = Track.turned_at
    point_at = Track.point_at
    _window_mean = Track._window_mean
    mean_curvature = Track.mean_curvature
    mean_abs_curvature = Track.mean_abs_curvature
    mean_curvature_derivatives = Track.mean_curvature_derivatives


def _advance(x, y, h, k, ds):
    """Position after driving ``ds`` along a constant-curvature arc (vectorised).

    Uses ``sin(k ds)/k`` and ``(1 - cos(k ds))/k`` written with half angles so that
    ``k -> 0`` is exact without a branch.
    """
    x, y, h, k, ds = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, h, k, ds)))
    half = 0.5 * k * ds
    sinc = np.sinc(half / np.pi)  # sin(half)/half, 1 at 0
    chord = ds * sinc  # chord length of the arc
    mid = h + half  # the chord points along the mid-arc heading
    return x + chord * np.cos(mid), y + chord * np.sin(mid)


def _foot_on_segments(track: Track, qx, qy, seg, lo, hi, hint) -> np.ndarray:
    """Arc length within segments ``seg`` (N, K) of the foot point of q, clamped to ``[lo, hi]``.

    On an arc the foot is where q's angle about the centre falls; the angle repeats every
    turn, so the branch nearest ``hint`` (an arc length within the segment) is taken. A
    segment that turns by less than ``STRAIGHT_TURN`` is projected as a straight: there
    the circle's centre is too far away to locate q's angle precisely.
    """
    k, h0, L = track.curvatures[seg], track.h0[seg], track.lengths[seg]
    dx, dy = qx - track.x0[seg], qy - track.y0[seg]
    along = dx * np.cos(h0) + dy * np.sin(h0)  # straight: projection on the tangent
    curved = np.abs(k) * L > STRAIGHT_TURN
    safe_k = np.where(curved, k, 1.0)
    # Circle centre is 1/k along the left normal; the foot point's heading follows
    # from the angle of q seen from the centre.
    cx = track.x0[seg] - np.sin(h0) / safe_k
    cy = track.y0[seg] + np.cos(h0) / safe_k
    phi = np.arctan2(qy - cy, qx - cx)
    turned = (phi + np.sign(safe_k) * np.pi / 2 - h0) * np.sign(safe_k)  # >= 0 along the arc
    mid = 0.5 * np.abs(k) * L
    turned = np.mod(turned - mid + np.pi, 2 * np.pi) + mid - np.pi  # the turn nearest the arc's middle,
    turned += 2 * np.pi * np.round((np.abs(safe_k) * hint - turned) / (2 * np.pi))  # then the one nearest hint
    arc = turned / np.abs(safe_k)
    return np.clip(np.where(curved, arc, along), lo, hi)


def s_curve(
    radius: float,
    direction: int = +1,
    straight: float = 50.0,
    arc: float | None = None,
    exit_straight: float | None = None,
) -> Track:
    """The paper's s-curve: straight, turn of ``radius``, equal opposite turn, straight.

    ``direction`` +1 turns left first, -1 right first. ``arc`` is each turn's length
    (default: a quarter of the circle's circumference times 1/2, i.e. 45 degrees).
    """
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be > 0 m and finite, got {radius}")
    if radius < 1.0 / _MAX_ABS_CURVATURE:
        raise ValueError(f"radius must be >= {1.0 / _MAX_ABS_CURVATURE} m, got {radius}")
    if direction not in (-1, 1):
        raise ValueError(f"direction must be +1 (left first) or -1 (right first), got {direction}")
    arc = radius * math.pi / 4 if arc is None else float(arc)
    exit_straight = straight if exit_straight is None else exit_straight
    k = direction / radius
    return Track.from_segments([(straight, 0.0), (arc, k), (arc, -k), (exit_straight, 0.0)])


def concatenate(tracks: Sequence[Track]) -> Track:
    """One road that drives ``tracks`` one after the other (headings continue)."""
    return Track.from_segments([seg for t in tracks for seg in t.segments])
