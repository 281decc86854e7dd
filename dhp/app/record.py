"""One Rerun recording per run: the cars on their roads, the signals of both plants, training.

Layout of entity paths (they group themselves in the viewer):

* ``world/<road>/road/{surface,centre,lane_left,lane_right}``: static road geometry, the
  surface just above the viewer's grid, the centre line dashed as MuJoCo draws it
* ``world/<road>/mujoco/{chassis,wheel_*}``: MuJoCo body poses every ``POSE_EVERY`` steps, drawn with
  the MJCF's own visual geoms (solid; the wheels' rims show them steer and spin)
  (MuJoCo quaternions are w,x,y,z; Rerun's are x,y,z,w: converted here); ``chassis/eye_frame``: two
  transparent points the 3D view's eye tracks (``EYE_FRAME``)
* ``world/<road>/surrogate/car``: the surrogate's car, a wireframe outline
* ``world/<road>/<label>/car`` and ``validation/<road>/<label>/...``: further surrogate
  traces shown beside (``RoadResult.beside``; ``optimal`` in the comparison: J*)
* ``validation/<road>/<plant>/<signal>``: y_e, psi_e, v, lat_acc, delta_f, kappa, each with
  its colour (MuJoCo red, surrogate blue, J* green) and a name with its unit
* ``camera/<road>``: frames of MuJoCo's chase camera, when the trace has them
* ``summary/<road>``: the road's figures as a text document
* ``validation/<road>/mujoco/firing/rule_NN`` and ``.../critic/lambda_<R>``: only with
  ``internals=True`` (no view shows them; they were half of a run's recording)
* ``training/<cost>/y_e/<curve>`` and ``training/<cost>/Kpsi/rule_NN``: on the same ``time``
  timeline (simulated training time per car), so the training tab shows its whole range
  without switching timelines; ``y_e`` every ``TRAINING_EVERY`` steps

Every time series goes in with ``send_columns`` (one call per entity). The file is
written to a temporary name and renamed once complete.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dhp.evaluate.observer import described
from dhp.evaluate.rollout import RECORDED_BODIES
from tasks import vehicles
from tasks.car import CENTRE_DASH, CENTRE_GAP, LANE_HALF_WIDTH, ROAD_HALF_WIDTH
from tasks.interface import STATE_NAMES

APP_ID = "dhpcar"
SIGNALS = {  # name -> (trace field, column or None, unit)
    "y_e": ("state", 3, "m"), "psi_e": ("state", 4, "rad"), "v": ("state", 1, "m/s"),
    "lat_acc": ("lateral_acceleration", None, "m/s²"), "delta_f": ("action", 0, "rad"), "kappa": ("action", 1, "-"),
}
PLOTTED = ("y_e", "lat_acc", "v", "delta_f")
PLANTS = {"mujoco": ("MuJoCo", (220, 50, 47)), "surrogate": ("surrogate", (38, 139, 210)),
          "optimal": ("J*", (40, 170, 80)), "frozen": ("frozen controller, MuJoCo", (230, 140, 20))}
_COLOUR_NAMES = {"mujoco": "red", "surrogate": "blue", "optimal": "green", "frozen": "orange"}
ADAPTING = "adapting, MuJoCo"  # the MuJoCo drive's name where its frozen drive is shown beside it
TRAINING_EVERY = 5  # steps between the training lateral errors recorded (0.1 s)
POSE_EVERY = 2  # steps between the car poses recorded (25 Hz: smooth to the eye, half the bytes)


def _wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def _series(rec, path: str, times: np.ndarray, values: np.ndarray) -> None:
    rec.send_columns(path, indexes=[rr.TimeColumn("time", duration=times)],
                     columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float)))


def _style(rec, path: str, name: str, color) -> None:
    rec.log(path, rr.SeriesLines(colors=[color], names=[name], widths=[1.5]), static=True)


def _road_geometry(rec, base: str, track) -> None:
    z = lambda pts, h: np.column_stack([pts, np.full(len(pts), h)])  # noqa: E731
    left, right = track.sample(2.0, ROAD_HALF_WIDTH), track.sample(2.0, -ROAD_HALF_WIDTH)
    verts = np.concatenate([z(left, 0.01), z(right, 0.01)])
    n = len(left)
    i = np.arange(n - 1)
    tri = np.concatenate([np.stack([i, i + 1, n + i], 1), np.stack([i + 1, n + i + 1, n + i], 1)])
    rec.log(f"{base}/surface", rr.Mesh3D(vertex_positions=verts, triangle_indices=tri,
                                         albedo_factor=[70, 70, 75, 255]), static=True)
    starts = np.arange(0.0, track.length - CENTRE_DASH, CENTRE_DASH + CENTRE_GAP)
    dashes = [z(track.point_at(np.linspace(a, a + CENTRE_DASH, 4)), 0.03) for a in starts]
    rec.log(f"{base}/centre", rr.LineStrips3D(dashes, colors=[240, 200, 30], radii=0.06), static=True)
    for side, sign in (("lane_left", 1.0), ("lane_right", -1.0)):
        rec.log(f"{base}/{side}", rr.LineStrips3D([z(track.sample(2.0, sign * LANE_HALF_WIDTH), 0.03)],
                                                  colors=[245, 245, 245], radii=0.06), static=True)


_KINDS = {int(mujoco.mjtGeom.mjGEOM_BOX): "box", int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder"}  # the car's shapes


@lru_cache(maxsize=8)
def car_geoms(vehicle=None) -> dict:
    """The visual geoms of each recorded body of ``vehicle`` (a ``tasks.vehicles.Vehicle``; default
    the paper's car), from its compiled MJCF:
    ``body -> [(kind, size, centre, quaternion xyzw, rgba 0-255)]`` in the body's frame."""
    from tasks.car import Physics
    from tasks.track import Track

    m = Physics.build(Track.from_segments([(10.0, 0.0)]), vehicle=vehicle or "paper").model.ptr
    out = {}
    for body in RECORDED_BODIES:
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
        shapes = []
        for g in np.flatnonzero(m.geom_bodyid == b):
            if m.geom_group[g] > 2:  # the groups MuJoCo's viewer shows: 0-2 (collision-only geoms sit higher)
                continue
            rgba = m.mat_rgba[m.geom_matid[g]] if m.geom_matid[g] >= 0 else m.geom_rgba[g]
            kind = _KINDS.get(int(m.geom_type[g]))
            if kind is not None:
                shapes.append((kind, m.geom_size[g].copy(), m.geom_pos[g].copy(), _wxyz_to_xyzw(m.geom_quat[g]),
                               (np.clip(rgba, 0, 1) * 255).astype(int).tolist()))
        out[body] = shapes
    return out


# Where the 3D view's eye sits from the car it follows (m: behind, left, above), about 25 m away.
EYE_OFFSET = (-21.0, -11.0, 8.5)
# The eye follows an invisible frame around the chassis. When Rerun starts tracking an entity it moves the
# eye to a distance set by the entity's bounding box (re_view_spatial's eye: "1.5x the bounding-sphere
# radius"; the blueprint's position holds only where the entity is not drawn yet, as on the first tab
# opened), so tracking the chassis itself put the eye inside the 4 m car on every other tab. Measured in the
# viewer (rrd-screenshot, the pinned rerun-sdk): the eye starts EYE_START times the frame's half-diagonal
# away. Two transparent points at EYE_FRAME's half-extents (m, the chassis frame) put it EYE_OFFSET's
# distance away on every tab.
EYE_START = 4.5
_EYE_SHAPE = np.array([16.0, 10.0, 6.5])  # the frame's proportions (m, forward, left, up)
EYE_FRAME = tuple(float(x) for x in _EYE_SHAPE * np.linalg.norm(EYE_OFFSET) / (EYE_START * np.linalg.norm(_EYE_SHAPE)))


def _mujoco_car(rec, base: str, trace) -> None:
    if "chassis" in trace.bodies:
        corner = np.array(EYE_FRAME)
        rec.log(f"{base}/chassis/eye_frame", rr.Points3D([-corner, corner], colors=[[0, 0, 0, 0]], radii=0.01),
                static=True)
    for body, pose in trace.bodies.items():
        for j, (kind, size, centre, quat, rgba) in enumerate(car_geoms(trace.vehicle)[body]):
            rgba = [*rgba[:3], 255]
            if kind == "box":
                shape = rr.Boxes3D(half_sizes=[size], centers=[centre], quaternions=[quat], colors=[rgba],
                                   fill_mode="solid")
            else:  # MuJoCo's cylinder: radius, half length, along its local z (as Rerun's)
                shape = rr.Cylinders3D(radii=[size[0]], lengths=[2 * size[1]], centers=[centre], quaternions=[quat],
                                       colors=[rgba], fill_mode="solid")
            rec.log(f"{base}/{body}/geom_{j}", shape, static=True)
        pose = pose[::POSE_EVERY]
        rec.send_columns(f"{base}/{body}", indexes=[rr.TimeColumn("time", duration=trace.time[::POSE_EVERY])],
                         columns=rr.Transform3D.columns(translation=pose[:, :3],
                                                        quaternion=_wxyz_to_xyzw(pose[:, 3:])))


def _ghost_car(rec, base: str, trace, color, vehicle=None) -> None:
    """A single-track car as the outline of the MuJoCo chassis (``vehicle``'s), at the trace's poses."""
    kind, size, centre, _, _ = car_geoms(vehicle)["chassis"][0]
    pose, times = trace.pose[::POSE_EVERY], trace.time[::POSE_EVERY]
    half = pose[:, 2] / 2
    quat = np.column_stack([np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half)])
    height = (vehicle or vehicles.PAPER).cg_height  # the chassis origin's height at rest
    translation = np.column_stack([pose[:, :2], np.full(len(pose), height)])
    rec.log(base, rr.Boxes3D(half_sizes=[size * 1.02], centers=[centre], colors=[color], radii=0.015,
                             fill_mode="majorwireframe"), static=True)
    rec.send_columns(base, indexes=[rr.TimeColumn("time", duration=times)],
                     columns=rr.Transform3D.columns(translation=translation, quaternion=quat))


def _signals(rec, base: str, trace, plant: str) -> None:
    label, color = PLANTS.get(plant, (plant, (120, 120, 120)))
    for name, (field, col, unit) in SIGNALS.items():
        values = getattr(trace, field)
        _style(rec, f"{base}/{name}", f"{name} {label} ({unit})", color)
        _series(rec, f"{base}/{name}", trace.time, values if col is None else values[:, col])


def _camera(rec, path: str, trace) -> None:
    for t, frame in zip(trace.frame_time, trace.frames):
        rec.set_time("time", duration=float(t))
        rec.log(path, rr.Image(frame).compress(jpeg_quality=75))
    rec.reset_time()


def _controller_internals(rec, base: str, trace, controller, critic) -> None:
    firing = controller.firing(trace.road, trace.state[:, 1])
    for r in range(firing.shape[1]):
        _series(rec, f"{base}/firing/rule_{r:02d}", trace.time, firing[:, r])
    if critic is not None:
        R = trace.state
        servo = controller.surrogate_params().servo
        if servo is not None:  # the critic's R holds the servo's states too: as its model has them along the drive
            R = np.column_stack([R, servo.states(trace.action[:, 0], body=R[:, :3])])
        lam = critic(R, trace.road)
        for j, name in enumerate(STATE_NAMES):
            _series(rec, f"{base}/critic/lambda_{name}", trace.time, lam[:, j])


PAPER_CRITERIA = "the paper's criteria in MuJoCo (no crash, \\|y_e\\| ≤ 1 m, sustained a_y ≤ 4.5 m/s²)"
SWEEP_CRITERION = "the sweep's criterion in MuJoCo (no crash, \\|y_e\\| ≤ 1 m)"


def _mujoco_name(metrics: dict) -> str:
    """The MuJoCo drive's name in a road's tab: with its frozen drive's figures beside it (an adapting
    drive's tab), the adapting one."""
    return ADAPTING if metrics.get("frozen") else PLANTS["mujoco"][0]


def summary_markdown(r) -> str:
    """The road's figures, as the tab's text panel shows them."""
    m = r.metrics
    plants = [(label, m[key]) for key, label in (("mujoco", _mujoco_name(m)), ("surrogate", "surrogate"),
                                                 ("frozen", "frozen controller, MuJoCo")) if m.get(key)]
    rows = [("max \\|y_e\\| (m)", "max_abs_ye", ".2f"), ("sustained a_y (m/s²)", "max_sustained_lat_acc", ".2f"),
            ("U2's steady a_y (m/s²)", "u2_steady_lat_acc", ".2f"), ("J (U2, integrated)", "cost", ".2f"),
            ("mean speed (m/s)", "mean_speed", ".1f")]
    lines = ["| | " + " | ".join(label for label, _ in plants) + " |", "|---|" + "---|" * len(plants)]
    lines += [f"| {title} | " + " | ".join(f"{pm[key]:{fmt}}" for _, pm in plants) + " |" for title, key, fmt in rows]
    lines.append(f"| status | {m['mujoco']['status']} |")
    criteria = m.get("criteria", PAPER_CRITERIA)
    # a sweep's drives through a state observer (dhp.evaluate.observer): said on the verdict's line
    through = "" if m.get("observer") is None else f"; {described(m['observer'])}"
    lines += ["", f"**{'passes' if m['passed'] else 'fails'}** {criteria}{through}"]
    if "learning_from" in m:  # an adapting drive (dhp.evaluate.adapt): first, when learning started and what happened
        start = m["learning_from"]
        lines = ["the surrogate predicts the car within the dead zone: nothing learned" if start is None
                 else f"the dead zone opened at {start:.2f} s (the surrogate misses the car)",
                 *[f"* {e['kind']} at {e['time']:.2f} s: {e['detail']}" for e in m.get("events", ())], "", *lines]
    draws = m.get("over_noise_draws")  # the case again over sensor-noise draws (dhp.evaluate.sweep.judge_over_draws)
    if draws:  # first: the verdict the tab is there for
        frozen, adapting = draws["frozen"], draws["adapting"]
        verdict = "worse" if draws["worse_on_the_mean"] else "not worse"
        lines = [f"**{verdict} on the mean of {len(frozen)} sensor-noise draws** ({draws['mean_change']:+.2f} m): "
                 f"frozen {min(frozen):.2f}-{max(frozen):.2f} m, adapting {min(adapting):.2f}-{max(adapting):.2f} m, "
                 f"more than {draws['worse_by']:g} m worse on {draws['worse_draws']} of them", "", *lines]
    return "\n".join(lines)


def _road_tab(r) -> rrb.Container:
    name = r.name
    plants = [p for p, trace in (("mujoco", r.mujoco), ("surrogate", r.surrogate), *r.beside.items())
              if trace is not None]
    def label(plant: str) -> str:
        return _mujoco_name(r.metrics) if plant == "mujoco" else PLANTS[plant][0]

    key = ", ".join(f"{label(p)} {_COLOUR_NAMES[p]}" for p in plants)
    plots = [rrb.TimeSeriesView(origin=f"validation/{name}", name=f"{sig} ({SIGNALS[sig][2]}): {key}",
                                contents=[f"+ validation/{name}/{p}/{sig}" for p in plants],
                                plot_legend=rrb.PlotLegend(visible=False))
             for sig in PLOTTED]
    views: dict = {}  # a series' view: its third entry names one of its own, else the rest share one
    for key, value in r.series.items():
        views.setdefault(value[2] if len(value) > 2 else None, []).append(key)
    for view, keys in views.items():
        plots.append(rrb.TimeSeriesView(origin=f"validation/{name}/series", name=view or ", ".join(keys) + " over time",
                                        contents=[f"+ validation/{name}/series/{key}" for key in keys],
                                        plot_legend=rrb.PlotLegend(visible=True)))
    # The eye follows the chassis' eye frame (EYE_FRAME): tracking needs an entity that draws something.
    scene = rrb.Spatial3DView(
        origin=f"world/{name}", name=f"{name}: " + ", ".join(
            [f"{label('mujoco')} car (solid)"] + [f"{label(p)} (outline)" for p in plants if p != "mujoco"]),
        eye_controls=rrb.EyeControls3D(tracking_entity=f"world/{name}/mujoco/chassis/eye_frame",
                                       position=list(EYE_OFFSET), look_target=[0.0, 0.0, 0.0],
                                       eye_up=[0.0, 0.0, 1.0]))
    left = [scene]
    if r.mujoco.frames is not None and len(r.mujoco.frames):
        left.append(rrb.Spatial2DView(origin=f"camera/{name}", name="MuJoCo chase camera"))
    side = rrb.Vertical(rrb.TextDocumentView(origin=f"summary/{name}", name="summary"), *plots,
                        row_shares=[1.6] + [1] * len(plots))
    return rrb.Horizontal(rrb.Vertical(*left, row_shares=[3, 2][:len(left)]), side, column_shares=[3, 2], name=name)


def blueprint(results, training_costs: list[str], training_seconds: float = 0.0) -> rrb.Blueprint:
    """Road tabs grouped by ``RoadResult.group`` (in order of appearance), then the training tab,
    its plots showing the whole ``training_seconds``."""
    groups: dict[str, list] = {}
    for r in results:
        groups.setdefault(r.group, []).append(_road_tab(r))
    tabs = [rrb.Tabs(*tabs, name=group) for group, tabs in groups.items()] if len(groups) > 1 else \
        [t for ts in groups.values() for t in ts]
    if training_costs:
        whole = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
                                                      end=rrb.TimeRangeBoundary.absolute(seconds=training_seconds)))
        views = []
        for c in training_costs:
            for what, title in (("y_e", "y_e (m) per curve"), ("Kpsi", "Kpsi (rad/rad) per rule")):
                views.append(rrb.TimeSeriesView(origin=f"training/{c}/{what}", axis_x=whole,
                                                name=f"training {c}: {title} over simulated time per car (s)",
                                                plot_legend=rrb.PlotLegend(visible=False)))
        tabs.append(rrb.Grid(*views, grid_columns=2, name="training"))
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(timeline="time", state="collapsed"), collapse_panels=True)


def record_run(path: Path, results, controller, critic=None, training: dict | None = None,
               recording_id: str | None = None, internals: bool = False) -> Path:
    """Write ``path`` (``.rrd``) from validation results (``dhp.evaluate.validate.RoadResult``) and,
    if given, ``training[cost] = (y_e (steps, cars), kpsi (snapshots, 25), curve names, dt)``.
    ``internals``: also the rules' firing strengths and the critic's outputs along each road."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id or path.parent.name or "run")
    seconds = max((y.shape[0] * dt for y, _, _, dt in (training or {}).values()), default=0.0)
    rec.save(str(tmp), default_blueprint=blueprint(results, list(training or {}), seconds))
    try:
        for r in results:
            _road_geometry(rec, f"world/{r.name}/road", r.track)
            _mujoco_car(rec, f"world/{r.name}/mujoco", r.mujoco)
            if r.surrogate is not None:  # robustness cases have no surrogate run
                _ghost_car(rec, f"world/{r.name}/surrogate/car", r.surrogate, [*PLANTS["surrogate"][1], 255],
                           r.mujoco.vehicle)
            for label, trace in r.beside.items():  # e.g. the J* trajectory beside a controller's
                _ghost_car(rec, f"world/{r.name}/{label}/car", trace, [*PLANTS.get(label, PLANTS["optimal"])[1], 255],
                           r.mujoco.vehicle)
            for plant, trace in (("mujoco", r.mujoco), ("surrogate", r.surrogate), *r.beside.items()):
                if trace is not None:
                    _signals(rec, f"validation/{r.name}/{plant}", trace, plant)
            for key, (t, values, *_) in r.series.items():
                _series(rec, f"validation/{r.name}/series/{key}", t, values)
            if r.mujoco.frames is not None:
                _camera(rec, f"camera/{r.name}", r.mujoco)
            rec.log(f"summary/{r.name}", rr.TextDocument(summary_markdown(r), media_type=rr.MediaType.MARKDOWN),
                    static=True)
            if internals:
                _controller_internals(rec, f"validation/{r.name}/mujoco", r.mujoco, controller, critic)
        for cost, (y_e, kpsi, curves, dt) in (training or {}).items():
            t = np.arange(y_e.shape[0]) * dt
            for i, curve in enumerate(curves):
                _series(rec, f"training/{cost}/y_e/{curve}", t[::TRAINING_EVERY], y_e[::TRAINING_EVERY, i])
            t_k = np.arange(kpsi.shape[0]) * (y_e.shape[0] * dt / max(kpsi.shape[0], 1))
            for j in range(kpsi.shape[1]):
                _series(rec, f"training/{cost}/Kpsi/rule_{j:02d}", t_k, kpsi[:, j])
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
