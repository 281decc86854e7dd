"""One Rerun recording per run: 3D scene, time series, training curves, blueprint.

Layout of entity paths (they group themselves in the viewer):

* ``world/<road>/road/{surface,centre,lane_left,lane_right}``: static road geometry
* ``world/<road>/mujoco/{chassis,wheel_*}``: MuJoCo body poses per step
  (MuJoCo quaternions are w,x,y,z; Rerun's are x,y,z,w: converted here)
* ``world/<road>/surrogate/car``: the surrogate's car, a translucent ghost
* ``world/<road>/<label>/car`` and ``validation/<road>/<label>/...``: further surrogate
  traces shown beside (``RoadResult.beside``; ``optimal`` in the comparison: J*)
* ``validation/<road>/<plant>/<signal>``: y_e, psi_e, v, lat_acc, delta_f, kappa
* ``validation/<road>/mujoco/firing/rule_NN`` and ``.../critic/lambda_<R>``
* ``training/<cost>/y_e/<curve>`` and ``training/<cost>/Kpsi/rule_NN``

Every time series goes in with ``send_columns`` (one call per entity), so a whole
run's recording is written in seconds. The file is written to a temporary name
and renamed once complete.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from tasks.car import LANE_HALF_WIDTH, ROAD_HALF_WIDTH
from tasks.interface import STATE_NAMES

APP_ID = "dhpcar"
_SIGNALS = {"y_e": ("state", 3), "psi_e": ("state", 4), "v": ("state", 1)}
_BOX = {"chassis": [2.0, 0.85, 0.35], "wheel": [0.3, 0.1, 0.3]}
_BESIDE_COLOR = (40, 200, 90, 90)  # green ghosts: traces shown beside (J*)


def _wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[:, 1:], q[:, :1]], axis=1)


def _series(rec, path: str, times: np.ndarray, values: np.ndarray, timeline: str = "time") -> None:
    rec.send_columns(path, indexes=[rr.TimeColumn(timeline, duration=times)],
                     columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float)))


def _road_geometry(rec, base: str, track) -> None:
    centre = track.sample(spacing=2.0)
    z = lambda pts, h: np.column_stack([pts, np.full(len(pts), h)])  # noqa: E731
    left, right = track.sample(2.0, ROAD_HALF_WIDTH), track.sample(2.0, -ROAD_HALF_WIDTH)
    verts = np.concatenate([z(left, 0.0), z(right, 0.0)])
    n = len(left)
    tri = [[i, i + 1, n + i] for i in range(n - 1)] + [[i + 1, n + i + 1, n + i] for i in range(n - 1)]
    rec.log(f"{base}/surface", rr.Mesh3D(vertex_positions=verts, triangle_indices=tri,
                                         albedo_factor=[70, 70, 75, 255]), static=True)
    rec.log(f"{base}/centre", rr.LineStrips3D([z(centre, 0.02)], colors=[240, 200, 30], radii=0.05), static=True)
    for side, sign in (("lane_left", 1.0), ("lane_right", -1.0)):
        rec.log(f"{base}/{side}", rr.LineStrips3D([z(track.sample(2.0, sign * LANE_HALF_WIDTH), 0.02)],
                                                  colors=[245, 245, 245], radii=0.06), static=True)


def _mujoco_car(rec, base: str, trace) -> None:
    t = trace.time
    for name, pose in trace.bodies.items():
        kind = "chassis" if name == "chassis" else "wheel"
        color = [200, 30, 30] if kind == "chassis" else [25, 25, 25]
        rec.log(f"{base}/{name}", rr.Boxes3D(half_sizes=[_BOX[kind]], colors=[color]), static=True)
        rec.send_columns(f"{base}/{name}", indexes=[rr.TimeColumn("time", duration=t)],
                         columns=rr.Transform3D.columns(translation=pose[:, :3],
                                                        quaternion=_wxyz_to_xyzw(pose[:, 3:])))


def _ghost_car(rec, base: str, trace, color=(60, 140, 255, 90)) -> None:
    pose = trace.pose
    half = pose[:, 2] / 2
    quat = np.column_stack([np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half)])
    translation = np.column_stack([pose[:, :2], np.full(len(pose), 0.5)])
    rec.log(base, rr.Boxes3D(half_sizes=[_BOX["chassis"]], colors=[list(color)]), static=True)
    rec.send_columns(base, indexes=[rr.TimeColumn("time", duration=trace.time)],
                     columns=rr.Transform3D.columns(translation=translation, quaternion=quat))


def _signals(rec, base: str, trace) -> None:
    for name, (field, col) in _SIGNALS.items():
        _series(rec, f"{base}/{name}", trace.time, getattr(trace, field)[:, col])
    _series(rec, f"{base}/lat_acc", trace.time, trace.lateral_acceleration)
    _series(rec, f"{base}/delta_f", trace.time, trace.action[:, 0])
    _series(rec, f"{base}/kappa", trace.time, trace.action[:, 1])


def _controller_internals(rec, base: str, trace, controller, critic) -> None:
    firing = controller.firing(trace.road, trace.state[:, 1])
    for r in range(firing.shape[1]):
        _series(rec, f"{base}/firing/rule_{r:02d}", trace.time, firing[:, r])
    if critic is not None:
        lam = critic(trace.state, trace.road)
        for j, name in enumerate(STATE_NAMES):
            _series(rec, f"{base}/critic/lambda_{name}", trace.time, lam[:, j])


def blueprint(road_names: list[str], training_costs: list[str], beside: bool = False) -> rrb.Blueprint:
    tabs = []
    colours = "red: MuJoCo, blue: surrogate" + (", green: J*" if beside else "")
    for name in road_names:
        plots = [rrb.TimeSeriesView(origin=f"validation/{name}", contents=[f"+ validation/{name}/*/{sig}"],
                                    name=sig) for sig in ("y_e", "lat_acc", "v", "delta_f")]
        tabs.append(rrb.Horizontal(
            rrb.Spatial3DView(origin=f"world/{name}", name=f"{name} ({colours})"),
            rrb.Vertical(*plots), column_shares=[3, 2], name=name))
    if training_costs:
        tabs.append(rrb.Vertical(*[rrb.TimeSeriesView(origin=f"training/{c}/y_e", name=f"training {c}: y_e")
                                   for c in training_costs], name="training"))
    return rrb.Blueprint(rrb.Tabs(*tabs), collapse_panels=True)


def record_run(path: Path, results, controller, critic=None, training: dict | None = None,
               recording_id: str | None = None) -> Path:
    """Write ``path`` (``.rrd``) from validation results (``dhp.evaluate.validate.RoadResult``) and,
    if given, ``training[cost] = (y_e (steps, cars), kpsi (snapshots, 25), curve names)``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id or path.parent.name or "run")
    names = [r.name for r in results]
    rec.save(str(tmp), default_blueprint=blueprint(names, list(training or {}), any(r.beside for r in results)))
    try:
        for r in results:
            _road_geometry(rec, f"world/{r.name}/road", r.track)
            _mujoco_car(rec, f"world/{r.name}/mujoco", r.mujoco)
            if r.surrogate is not None:  # robustness cases have no surrogate run
                _ghost_car(rec, f"world/{r.name}/surrogate/car", r.surrogate)
            for label, trace in r.beside.items():  # e.g. the J* trajectory beside a controller's
                _ghost_car(rec, f"world/{r.name}/{label}/car", trace, color=_BESIDE_COLOR)
            for plant, trace in (("mujoco", r.mujoco), ("surrogate", r.surrogate), *r.beside.items()):
                if trace is not None:
                    _signals(rec, f"validation/{r.name}/{plant}", trace)
            _controller_internals(rec, f"validation/{r.name}/mujoco", r.mujoco, controller, critic)
        for cost, (y_e, kpsi, curves, dt) in (training or {}).items():
            t = np.arange(y_e.shape[0]) * dt
            for i, curve in enumerate(curves):
                _series(rec, f"training/{cost}/y_e/{curve}", t, y_e[:, i], timeline="training_time")
            t_k = np.arange(kpsi.shape[0]) * (y_e.shape[0] * dt / max(kpsi.shape[0], 1))
            for j in range(kpsi.shape[1]):
                _series(rec, f"training/{cost}/Kpsi/rule_{j:02d}", t_k, kpsi[:, j], timeline="training_time")
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
