"""Roads from files: a JSON list of segments, or CSV centreline waypoints fitted to a curvature profile.

JSON (``.json``)::

    {"name": "hairpin", "speed": 18.0, "start": [0, 0, 0],
     "segments": [[60, 0], [94.25, 0.0333], [60, 0]]}

``segments`` are ``[length m, curvature 1/m]`` as ``Track.from_segments`` takes them;
``start`` (``[x m, y m, heading rad]``, default the origin heading +x) and ``name``
(default: the file's stem) are optional; ``speed`` (m/s, the nominal speed) is required
unless given to :func:`load_road`.

CSV (``.csv``): one waypoint ``x,y`` (m) per line, along the road, an optional header
line. A smoothing spline through them (``scipy.interpolate.make_splprep``, smoothing
``n * WAYPOINT_NOISE**2``) gives the heading along the road; the road is that heading
profile cut into ``FIT_SPACING`` pieces of constant curvature (each piece turns exactly
as the spline does between its ends). :class:`RoadFile` reports the fit: the largest and
the RMS distance of the waypoints from the fitted centreline.

A bad file is one ``ValueError`` naming the file and what is wrong.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import make_splprep

from tasks.curves import RoadSpec
from tasks.files import array, mapping, number, read_json, read_text
from tasks.interface import SPEED_RANGE
from tasks.track import Track

FIT_SPACING = 2.0  # m, the pieces of constant curvature a waypoint road is cut into
WAYPOINT_NOISE = 0.05  # m, the scatter the smoothing spline allows the waypoints
MAX_WAYPOINTS = 200_000


@dataclass(frozen=True)
class RoadFile:
    """A road read from a file, and how well a waypoint road's fit follows its waypoints."""

    spec: RoadSpec
    fit_max_error: float | None = None  # m, waypoints' largest distance from the fitted centreline
    fit_rms_error: float | None = None  # m


def load_road(path: str | Path, speed: float | None = None) -> RoadFile:
    """The road in ``path`` (``.json`` segments or ``.csv`` waypoints) at nominal ``speed``
    (m/s), unless a JSON file gives its own."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".json":
            return _from_json(path, speed)
        if path.suffix.lower() == ".csv":
            return _from_csv(path, speed)
        raise ValueError("a road file must be .json (segments) or .csv (waypoints)")
    except ValueError as e:
        message = str(e)
        raise ValueError(message if message.startswith(f"{path}: ") else f"{path}: {message}") from None


def _speed(given, speed: float | None) -> float:
    """The file's own speed, else ``speed``."""
    if given is not None:
        return number(given, "speed", *SPEED_RANGE)
    if speed is None:
        raise ValueError("no nominal speed: give \"speed\" (m/s) in the file or --speed")
    return number(speed, "speed", *SPEED_RANGE)


def _from_json(path: Path, speed: float | None) -> RoadFile:
    d = mapping(read_json(path), "the file")
    unknown = set(d) - {"name", "speed", "start", "segments"}
    if unknown:
        raise ValueError(f"unknown keys {sorted(unknown)}; known: name, speed, start, segments")
    if "segments" not in d:
        raise ValueError("no \"segments\" ([[length m, curvature 1/m], ...])")
    segments = d["segments"]
    if not isinstance(segments, list) or not segments:
        raise ValueError("segments must be a non-empty list of [length m, curvature 1/m]")
    seg = array(segments, "segments", (len(segments), 2))
    start = tuple(array(d.get("start", [0.0, 0.0, 0.0]), "start", (3,)))
    name = d.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    track = Track.from_segments([tuple(s) for s in seg], start=start)
    return RoadFile(RoadSpec(name, track, _speed(d.get("speed"), speed)))


def _waypoints(path: Path) -> np.ndarray:
    text = read_text(path, "CSV")
    rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
    if rows and not _is_number(rows[0][0]):
        rows = rows[1:]  # a header
    if len(rows) > MAX_WAYPOINTS:
        raise ValueError(f"at most {MAX_WAYPOINTS} waypoints, got {len(rows)}")
    points = []
    for i, row in enumerate(rows, start=1):
        if len(row) < 2 or not (_is_number(row[0]) and _is_number(row[1])):
            raise ValueError(f"waypoint {i} must be two numbers x,y (m), got {','.join(row)[:40]!r}")
        points.append((float(row[0]), float(row[1])))
    p = np.array(points)
    if len(p) < 4:
        raise ValueError(f"a waypoint road needs at least 4 waypoints, got {len(p)}")
    if not np.all(np.isfinite(p)):
        raise ValueError("waypoints must be finite")
    return p


def _is_number(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def _from_csv(path: Path, speed: float | None) -> RoadFile:
    p = _waypoints(path)
    steps = np.hypot(*np.diff(p, axis=0).T)
    if np.any(steps < 1e-6):
        i = int(np.argmax(steps < 1e-6)) + 1
        raise ValueError(f"waypoints {i} and {i + 1} are the same point")
    chord = np.concatenate([[0.0], np.cumsum(steps)])
    spline, _ = make_splprep(p.T, u=chord, s=len(p) * WAYPOINT_NOISE ** 2)
    u = np.linspace(0.0, chord[-1], max(3, int(math.ceil(chord[-1] / (FIT_SPACING / 4))) + 1))
    d = spline(u, nu=1)
    xy = spline(u)
    length = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=1)))])  # arc length along the spline
    heading = np.unwrap(np.arctan2(d[1], d[0]))
    n = max(1, int(round(length[-1] / FIT_SPACING)))
    s_nodes = np.linspace(0.0, length[-1], n + 1)
    h_nodes = np.interp(s_nodes, length, heading)
    ds = np.diff(s_nodes)
    k = np.diff(h_nodes) / ds
    if np.max(np.abs(k)) > 1.0:
        raise ValueError(f"the waypoints turn sharper than 1 m radius (|k| up to {np.max(np.abs(k)):.3g} 1/m)")
    start = (float(xy[0, 0]), float(xy[1, 0]), float(h_nodes[0]))
    track = Track.from_segments(list(zip(ds.tolist(), k.tolist())), start=start)
    fit = track.project(p[:, 0], p[:, 1], near=chord * (length[-1] / chord[-1]),
                        reach=max(25.0, 0.05 * track.length))
    error = np.abs(fit.y_e)
    return RoadFile(RoadSpec(path.stem, track, _speed(None, speed)), float(error.max()),
                    float(np.sqrt(np.mean(error ** 2))))
