"""Roads from files (``tasks.road_files``): JSON segments, CSV waypoints fitted, bad files named."""

import json
from pathlib import Path

import numpy as np
import pytest

import tasks
from tasks.road_files import load_road
from tasks.track import Track

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "roads"


def test_a_json_road_is_its_segments_from_its_start_at_its_speed():
    road = load_road(EXAMPLES / "hairpin.json")
    assert road.spec.name == "hairpin" and road.spec.speed == 16.0 and road.fit_max_error is None
    expected = Track.from_segments([(80.0, 0.0), (40.0, 0.01), (94.25, 0.0333), (40.0, 0.01), (80.0, 0.0)],
                                   start=(100.0, -20.0, np.pi / 2))
    assert road.spec.track.segments == expected.segments
    np.testing.assert_allclose(road.spec.track.point_at(road.spec.track.length), expected.point_at(expected.length))
    env = tasks.load("drive", track=road.spec.track, speed=road.spec.speed)
    np.testing.assert_allclose(env.reset().observation["pose"][:2], [100.0, -20.0], atol=1e-6)


def test_waypoints_are_fitted_to_a_curvature_profile_that_passes_them(tmp_path):
    """Waypoints every 4 m on a known road, 2 cm of noise: the fitted road follows them within
    a few centimetres and turns as the original does."""
    truth = Track.from_segments([(100.0, 0.0), (157.08, 1 / 50), (80.0, 0.0)], start=(3.0, 4.0, 0.3))
    s = np.arange(0.0, truth.length, 4.0)
    p = truth.point_at(s) + np.random.default_rng(0).normal(0, 0.02, (len(s), 2))
    path = tmp_path / "survey.csv"
    path.write_text("x,y\n" + "\n".join(f"{x},{y}" for x, y in p))
    road = load_road(path, speed=20.0)
    assert road.fit_rms_error < 0.05 and road.fit_max_error < 0.4  # the curvature steps are smoothed
    fitted = road.spec.track
    assert fitted.length == pytest.approx(truth.length, rel=0.01)
    turned = lambda t: float(t.heading_at(t.length) - t.heading_at(0.0))  # noqa: E731
    assert turned(fitted) == pytest.approx(turned(truth), abs=0.02)
    assert np.max(np.abs(fitted.curvatures)) == pytest.approx(1 / 50, rel=0.15)


def test_the_example_circuit_loads_and_drives():
    road = load_road(EXAMPLES / "circuit.csv", speed=18.0)
    assert len(road.spec.track.lengths) > 500 and road.fit_rms_error < 0.1
    env = tasks.load("drive", track=road.spec.track, speed=road.spec.speed)
    ts = env.reset()
    for _ in range(20):
        ts = env.step([0.0, 0.0])
    assert env.task.status == "running" and ts.observation["progress"][0] > 5.0


@pytest.mark.parametrize("name, text, words", [
    ("a.json", '{"speed": 20}', 'no "segments"'),
    ("a.json", '{"segments": [[10, 0]], "speed": 90}', "speed must be a number in [5.0, 45.0]"),
    ("a.json", '{"segments": [[10, 0]]}', 'no nominal speed: give "speed"'),
    ("a.json", '{"segments": [[10, "x"]], "speed": 20}', "segments must be a 1x2 array of numbers"),
    ("a.json", '{"segments": [[10, 5.0]], "speed": 20}', "curvature must be finite with |k| <= 1.0"),
    ("a.json", '{"segments": [[10, 0]], "speed": 20, "wings": 2}', "unknown keys ['wings']"),
    ("a.csv", "x,y\n1,2\n3,4\n", "at least 4 waypoints"),
    ("a.csv", "x,y\n0,0\n1,0\nabc,2\n3,0\n", "waypoint 3 must be two numbers x,y"),
    ("a.csv", "0,0\n1,0\n1,0\n2,0\n3,0\n", "waypoints 2 and 3 are the same point"),
    ("a.txt", "", "must be .json (segments) or .csv (waypoints)"),
])
def test_a_bad_road_file_is_one_line_naming_it(tmp_path, name, text, words):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ValueError) as e:
        load_road(path, speed=None if name.endswith(".json") else 20.0)
    assert str(e.value).startswith(f"{path}: ") and words in str(e.value) and "\n" not in str(e.value)


def test_a_missing_road_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_road(tmp_path / "none.json")
    (tmp_path / "b.json").write_text(json.dumps({"segments": [[10, 0]], "speed": 20}))
    assert load_road(tmp_path / "b.json").spec.track.length == 10.0


def test_tuning_trains_on_road_files_and_says_how_to_give_a_csv_its_speed(tmp_path):
    import shutil
    import subprocess
    import sys

    cmd = (shutil.which("dhpcar") or f"{sys.executable} -m dhp").split()
    run = lambda *a: subprocess.run([*cmd, "tune", "--quick", *a], capture_output=True, text=True, timeout=600)  # noqa: E731
    bad = run("--road", "examples/roads/circuit.csv", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2
    assert "circuit.csv: the file gives no nominal speed; train on it as examples/roads/circuit.csv@SPEED" in bad.stdout
    assert not (tmp_path / "bad" / "controller.json").exists()
    ok = run("--road", "examples/roads/hairpin.json", "--road", "examples/roads/circuit.csv@20", "--out", str(tmp_path))
    assert ok.returncode == 0, ok.stdout[-2000:] + ok.stderr[-2000:]
    meta = json.loads((tmp_path / "controller.json").read_text())["metadata"]
    assert meta["config"]["roads"] == ["examples/roads/hairpin.json", "examples/roads/circuit.csv@20"]
    # What it was trained on is what it is evaluated on, at the speeds asked.
    assert set(meta["training"]["surrogate_evaluation"]) == {"hairpin", "circuit"}
    assert meta["training"]["sim_seconds_trained"] > 0


def test_training_roads_are_settable_as_data():
    from dhp.app import config as config_lib
    from dhp.learn.tune import TuneConfig, training_roads

    files = "roads=examples/roads/hairpin.json,examples/roads/circuit.csv@25"
    cfg = config_lib.apply(TuneConfig(), ["curriculum=paper", files])
    assert cfg.roads == ("examples/roads/hairpin.json", "examples/roads/circuit.csv@25")
    assert config_lib.from_dict(cfg.to_dict()) == cfg
    specs = training_roads(cfg)
    assert [s.name for s in specs] == ["hairpin", "circuit"] and specs[1].speed == 25.0
    assert len(training_roads(TuneConfig())) == 10  # no files: the paper's curves
    with pytest.raises(ValueError, match="roads must be road files"):
        TuneConfig(roads=("s_curve_01",))
    with pytest.raises(ValueError, match="they go with curriculum='paper' .*, not curriculum='envelope'"):
        TuneConfig(roads=("examples/roads/hairpin.json",), curriculum="envelope")
