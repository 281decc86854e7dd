"""Every view of a recording's default blueprint shows something, by Rerun's own query semantics.

The blueprint's views are read from the object the recording was saved with; each view's
contents (``$origin`` substituted) are resolved against the recording by a local Rerun
server's ``filter_contents``, the same entity-path filter the viewer applies. A view whose
query selects no logged component would open empty, without a warning (as a ``*`` in the
middle of a path did in 0.41).
"""

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb

import tasks
from dhp.app.record import EYE_START, blueprint, record_run
from dhp.evaluate.rollout import Camera
from dhp.evaluate.validate import validate


def views(container):
    """Every view under a blueprint container, depth first."""
    for item in container.contents:
        if isinstance(item, rrb.Container):
            yield from views(item)
        else:
            yield item


def expressions(view) -> list[str]:
    contents = view.contents if isinstance(view.contents, list) else [view.contents]
    return [str(c).replace("$origin", str(view.origin)) for c in contents]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, hand_tuned):
    results = validate(hand_tuned, [tasks.road("s_curve_03"), tasks.road("held_right_r120_v22")],
                       camera=Camera(width=64, height=48, fps=2.0))
    curves = {"U2": (np.random.default_rng(1).normal(size=(100, 3)), np.zeros((4, 25)), ["a", "b", "c"], 0.02)}
    path = record_run(tmp_path_factory.mktemp("rec") / "run.rrd", results, hand_tuned, None, curves)
    return path, blueprint(results, list(curves))


@pytest.fixture(scope="module")
def dataset(recorded):
    pytest.importorskip("datafusion", reason="rerun-sdk[catalog] resolves the queries")
    with rr.server.Server(host="127.0.0.1", port=0, datasets={"run": [str(recorded[0])]}) as server:
        yield server.client().get_dataset("run")


def shown(dataset, exprs: list[str]) -> set[str]:
    return {c.entity_path for c in dataset.filter_contents(exprs).schema().component_columns()}


def test_every_view_of_the_default_blueprint_shows_something(recorded, dataset):
    _, bp = recorded
    all_views = list(views(bp.root_container))
    assert len(all_views) >= 2 * 7 + 2  # per road: scene, camera, summary, four plots; training: y_e, Kpsi
    empty = [(v.name, expressions(v)) for v in all_views if not shown(dataset, expressions(v))]
    assert empty == []


def test_each_plot_shows_both_plants(recorded, dataset):
    _, bp = recorded
    plots = [v for v in views(bp.root_container)
             if isinstance(v, rrb.TimeSeriesView) and str(v.origin).startswith("validation/")]
    assert len(plots) == 8
    for v in plots:
        plants = {path.split("/")[3] for path in shown(dataset, expressions(v))}
        assert plants == {"mujoco", "surrogate"}, v.name


def test_the_check_sees_an_empty_view(dataset):
    """The query of the old blueprint (a ``*`` mid-path) selects nothing; its fixed form does."""
    assert shown(dataset, ["+ validation/s_curve_03/*/y_e"]) == set()
    assert shown(dataset, ["+ validation/s_curve_03/mujoco/y_e"]) == {"/validation/s_curve_03/mujoco/y_e"}


def test_each_3d_view_tracks_a_frame_that_puts_the_eye_tens_of_metres_from_the_car(recorded, dataset):
    """Rerun starts tracking an entity with the eye at a distance set by its bounding box
    (``record.EYE_START`` times its half-diagonal, measured in the viewer): each road's 3D view tracks
    its chassis' eye frame, which the recording holds, centred on the car, and whose points put the eye
    20-40 m away, as far as the blueprint's own eye position (the chassis geom, tracked before, put it
    inside the car on every tab but the first)."""
    import rerun.chunk as rc

    scenes = [v for v in views(recorded[1].root_container) if isinstance(v, rrb.Spatial3DView)]
    assert len(scenes) == 2
    chunks = rc.RrdReader(str(recorded[0])).stream().to_chunks()
    for v in scenes:
        (tracked,) = v.properties["EyeControls3D"].tracking_entity.as_arrow_array().to_pylist()
        assert tracked == f"{v.origin}/mujoco/chassis/eye_frame" and shown(dataset, [f"+ {tracked}"])
        (points,) = [c.to_record_batch().column("Points3D:positions").to_pylist()[0] for c in chunks
                     if str(c.entity_path) == f"/{tracked}"]
        points = np.array(points)
        np.testing.assert_allclose(points.mean(axis=0), 0.0, atol=1e-9)  # centred on the chassis' origin
        radius = np.linalg.norm(points.max(axis=0) - points.min(axis=0)) / 2
        eye = v.properties["EyeControls3D"]
        (position,), (target,) = eye.position.as_arrow_array().to_pylist(), eye.look_target.as_arrow_array().to_pylist()
        first_tab = np.linalg.norm(np.subtract(position, target))  # where the car is not yet drawn
        assert 20.0 <= EYE_START * radius <= 40.0 and EYE_START * radius == pytest.approx(first_tab, rel=1e-6)
