"""Bad input, stated clearly (issue 21): files with wrong contents, bad arguments, bad output folders.

Every refusal is one ``ValueError`` (or one CLI line, exit 2) naming the file and the field
with the value and what is allowed, and nothing is written. ``tests/data/controller.json``
is the main job's tuned controller; ``identified_params.json`` its surrogate.
"""

import copy
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import tasks
from dhp.app.stages import load_surrogate
from dhp.learn.fuzzy import TSKController

DATA = Path(__file__).parent / "data"
CONTROLLER = json.loads((DATA / "controller.json").read_text())
SURROGATE = json.loads((DATA / "identified_params.json").read_text())


def dhpcar(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "dhp", *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def one_clear_line(proc) -> str:
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    errors = [line for line in proc.stdout.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stdout
    return errors[0]


def edited(doc: dict, path: tuple, value) -> dict:
    """``doc`` with the entry at ``path`` (keys and indices) replaced, or deleted for ``...``."""
    out = copy.deepcopy(doc)
    *parents, last = path
    node = out
    for key in parents:
        node = node[key]
    if value is ...:
        del node[last]
    else:
        node[last] = value
    return out


# -- controller files (defects 3, 5, 6) ----------------------------------------------------------

BAD_CONTROLLERS = [  # (edit, words the message must hold)
    ((("metadata",), 5), "metadata must be an object"),
    ((("metadata",), [1, 2]), "metadata must be an object"),
    ((("metadata",), "abc"), "metadata must be an object"),
    ((("metadata", "config"), [1]), "metadata.config must be an object"),
    ((("metadata", "config", "preview_time"), None), "metadata.config.preview_time must be a number in [0.0, 3.0]"),
    ((("metadata", "config", "preview_time"), "abc"), "metadata.config.preview_time must be a number"),
    ((("metadata", "critic"), [1]), "metadata.critic must be an object"),
    ((("metadata", "critic", "r_scale"), ...), "metadata.critic has no 'r_scale'"),
    ((("metadata", "critic", "r_scale"), [0.0] * 7), "metadata.critic.r_scale must be > 0"),
    ((("metadata", "critic", "r_scale"), [1.0] * 6), "metadata.critic.r_scale must be a list of 7 to 19 numbers"),
    ((("metadata", "trained_on", "params", "servo"), {"time_constant": 0.02, "dead_time": 0, "slew_rate": 1.0,
                                                      "dt": 0.02}),
     "metadata.critic takes R of 7 components, but the surrogate it was tuned on (metadata.trained_on.params) "
     "has R of 9"),
    ((("metadata", "trained_on", "params", "servo"), {"time_constant": 0.02, "dead_time": 9, "slew_rate": 1.0,
                                                      "dt": 0.02}),
     "servo dead_time must be an integer number of control periods in [0, 5], got 9"),
    ((("metadata", "trained_on", "params"), 5), "metadata.trained_on.params must be an object"),
    ((("metadata", "trained_on", "params", "front"), 5), "metadata.trained_on.params: front must be an object"),
    ((("metadata", "trained_on", "params", "front", "B"), "14"), "front.B must be a number"),
    ((("metadata", "trained_on", "params", "mass"), -5.0), "metadata.trained_on.params: mass must be a number in"),
    ((("sigma_rho",), 1e-300), "sigma_rho must be a number in [0.001, 1.0]"),
    ((("sigma_v",), "2.5"), "sigma_v must be a number"),
    ((("gains", 3, 2), "x"), "gains must be a 25x6 array of numbers"),
    ((("gains", 3), [1.0] * 5), "gains must be a 25x6 array"),
    ((("gains",), ...), "no 'gains'"),
]


@pytest.mark.parametrize("edit, words", BAD_CONTROLLERS, ids=[w for _, w in BAD_CONTROLLERS])
def test_a_controller_file_with_a_bad_field_is_refused_naming_file_and_field(tmp_path, edit, words):
    path = tmp_path / "controller.json"
    path.write_text(json.dumps(edited(CONTROLLER, *edit)))
    with pytest.raises(ValueError) as e:
        TSKController.load(path)
    assert str(e.value).startswith(f"{path}: ") and words in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("text, words", [
    (b"\x89PNG\r\n\x1a\n\x00\x00", "not a JSON text file"),
    (b'{"kind": "TSKController", "sigma_rho": 1' + b"0" * 5000 + b"}", "not valid JSON"),
    (json.dumps(edited(CONTROLLER, ("gains", 0, 0), 1.0)).replace("1.0", "1e400", 1).encode(), "1e400 is too large"),
    (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    (b'{"gains": NaN}', "non-finite number NaN"),
])
def test_a_file_that_is_not_sound_json_is_refused_naming_it(tmp_path, text, words):
    path = tmp_path / "controller.json"
    path.write_bytes(text)
    with pytest.raises(ValueError) as e:
        TSKController.load(path)
    assert str(e.value).startswith(f"{path}: ") and words in str(e.value)


def test_validate_with_a_bad_controller_prints_one_line_and_writes_nothing(tmp_path):
    """It used to print a traceback, or write metrics.json and then fail on the critic."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "controller.json").write_text(json.dumps(edited(CONTROLLER, ("metadata", "critic", "r_scale"), ...)))
    line = one_clear_line(dhpcar("validate", "--controller", str(run / "controller.json"), "--quick"))
    assert "controller.json" in line and "r_scale" in line
    assert sorted(p.name for p in run.iterdir()) == ["controller.json"]


# -- surrogate files (defect 7) ----------------------------------------------------------------


@pytest.mark.parametrize("doc, words", [
    ({"params": {}}, "missing bicycle parameters"),
    ({"params": {"mass": 600.0}}, "missing bicycle parameters ['l_f'"),
    (edited(SURROGATE, ("params", "front"), ...), "missing bicycle parameters ['front']"),
    (edited(SURROGATE, ("params", "drag"), "0.4"), "drag must be a number"),
    (edited(SURROGATE, ("params", "rear"), {"B": 1.0}), "rear must have exactly the keys B, C, D, E"),
])
def test_a_surrogate_file_missing_or_mistyping_a_parameter_is_refused(tmp_path, doc, words):
    """Missing keys used to be filled with nominal values, silently."""
    path = tmp_path / "surrogate.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError) as e:
        load_surrogate(path)
    assert str(e.value).startswith(f"{path}: ") and words in str(e.value)


# -- the Python API (defect 6) ---------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, words", [
    ({"speed": "30"}, "speed must be a number in [5.0, 45.0] m/s, got '30'"),
    ({"speed": None}, "speed must be a number"),
    ({"init_noise": "1"}, "init_noise must be a number"),
    ({"preview_time": "abc"}, "preview_time must be a number in [0, 3.0] s"),
])
def test_task_arguments_of_the_wrong_type_name_the_parameter(kwargs, words):
    with pytest.raises(ValueError) as e:
        tasks.load("drive", track=tasks.Track.from_segments([(100.0, 0.0)]), **{"speed": 20.0, **kwargs})
    assert words in str(e.value)


@pytest.mark.parametrize("action", [{}, "ab", None, object()])
def test_an_action_that_is_not_two_numbers_is_refused_by_name(action):
    env = tasks.load("s_curve_01")
    env.reset()
    with pytest.raises(ValueError, match="action must"):
        env.step(action)


# -- arguments and output folders (defects 8, 10) --------------------------------------------------


@pytest.mark.parametrize("passes", ["-1", "nan", "0", "inf"])
def test_a_bad_number_of_passes_is_refused_before_any_work(tmp_path, passes):
    """``--passes 0`` used to write an untrained controller, exit 0."""
    line = one_clear_line(dhpcar("tune", "--passes", passes, "--out", str(tmp_path / "run")))
    assert "passes must be in (0.0, 1000.0]" in line
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("setting", ["speed_preview_time=4.0", "preview_time=-0.1"])
def test_a_preview_the_task_cannot_drive_is_refused_before_any_training(tmp_path, setting):
    """``--set speed_preview_time=4.0`` used to train and write a controller that validate then refused."""
    name = setting.split("=")[0]
    line = one_clear_line(dhpcar("tune", "--quick", "--set", setting, "--out", str(tmp_path / "run")))
    assert f"{name} must be a number in [0, 3.0] s" in line
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("stage", [["tune", "--quick"], ["identify", "--quick"],
                                   ["validate", "--controller", str(DATA / "controller.json"), "--quick"]])
def test_an_output_path_through_a_file_is_refused_before_any_work(tmp_path, stage):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = dhpcar(*stage, "--out", str(blocker / "run"))
    line = one_clear_line(proc)
    assert "is a file, not a folder" in line
    assert "(MuJoCo" not in proc.stdout and "DHP on the surrogate" not in proc.stdout  # no stage started
    assert blocker.read_text() == "not a folder"


def test_run_refuses_a_non_empty_folder_and_a_bad_tyre_mode_writes_nothing(tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    (old / "metrics.json").write_text("{}")
    line = one_clear_line(dhpcar("run", "--quick", "--out", str(old)))
    assert "not empty" in line and "--overwrite" in line
    assert sorted(p.name for p in old.iterdir()) == ["metrics.json"]
    line = one_clear_line(dhpcar("run", "--tyres", "foo", "--out", str(tmp_path / "new")))
    assert "--tyres must be one of contact, magic_formula, got 'foo'" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old"]


def test_an_interrupted_run_leaves_the_old_run_as_it_was(tmp_path, interrupt_stage):
    """Ctrl-C during tuning, over an old run with --overwrite: the old run stays whole (it used to
    be left mixed with the new run's first files), and no temporary folder is left."""
    from typer.testing import CliRunner

    import dhp.app.cli as cli

    old = tmp_path / "run"
    old.mkdir()
    (old / "controller.json").write_text('{"old": true}')
    interrupt_stage("tune")
    result = CliRunner().invoke(cli.app, ["run", "--quick", "--overwrite", "--out", str(old)])
    assert result.exit_code == 130, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    assert sorted(p.name for p in old.iterdir()) == ["controller.json"]
    assert json.loads((old / "controller.json").read_text()) == {"old": True}


def test_a_finished_episode_resets_on_the_next_step_and_ignores_its_action():
    """Not a defect (dm_env's contract), documented in the README: the step after the last
    one starts a new episode, whatever its action, even NaN."""
    env = tasks.load("drive", track=tasks.Track.from_segments([(20.0, 0.0)]), speed=20.0)
    ts = env.reset()
    while not ts.last():
        ts = env.step([0.0, 0.0])
    ts = env.step([np.nan, np.nan])
    assert ts.first() and env.task.status == "running"


# -- fuzz: structure-aware mutations of real files ---------------------------------------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

REPLACEMENTS = st.one_of(
    st.none(), st.booleans(), st.integers(-10, 10), st.integers(10 ** 20, 10 ** 30), st.just("<huge>"),
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 1e-308, 0.0, -1.0]),
    st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=4), st.just([]), st.just({}),
    st.lists(st.floats(-10, 10), max_size=3),
)


# Written into the text in place of these strings: a value under 20 000 levels of lists (deeper
# than Python's recursion limit) and an integer of 5000 digits (past Python's conversion limit).
BURIED, HUGE = "<buried>", "<huge>"


@st.composite
def mutated(draw, doc: dict):
    """``doc`` with one entry, found by a random walk from the top, deleted, replaced by another
    JSON value of any type, or buried under 20 000 levels of lists."""
    out = copy.deepcopy(doc)
    parent, key = None, None
    node = out
    while isinstance(node, (dict, list)) and len(node) and (parent is None or draw(st.booleans())):
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        parent, key = node, draw(st.sampled_from(keys))
        node = parent[key]
    if parent is None:
        return out
    how = draw(st.sampled_from(["replace", "replace", "delete", "bury"]))
    if how == "delete" and isinstance(parent, dict):
        del parent[key]
    elif how == "bury":
        parent[key] = BURIED
    else:
        parent[key] = draw(REPLACEMENTS)
    return out


def _write(tmp_path: Path, name: str, doc: dict) -> Path:
    for old in tmp_path.iterdir():
        old.unlink()
    path = tmp_path / name
    text = json.dumps(doc, allow_nan=True).replace(json.dumps(BURIED), "[" * 20_000 + "1" + "]" * 20_000)
    text = text.replace(json.dumps(HUGE), "1" + "0" * 5000)
    path.write_text(text)
    return path


def _refused_cleanly(error: Exception, path: Path, tmp_path: Path) -> None:
    message = str(error)
    assert message.startswith(f"{path}: ") and "\n" not in message and len(message) < 400, message
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # nothing written


FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(data=st.data())
def test_fuzzed_controller_files_load_with_finite_outputs_or_stop_with_one_line(tmp_path, data):
    path = _write(tmp_path, "controller.json", data.draw(mutated(CONTROLLER), label="controller"))
    try:
        ctrl = TSKController.load(path)
    except ValueError as e:
        _refused_cleanly(e, path, tmp_path)
        return
    rng = np.random.default_rng(0)
    R = np.column_stack([rng.normal(0, 0.05, 40), rng.uniform(15, 45, 40), rng.normal(0, 0.2, 40),
                         rng.normal(0, 1, 40), rng.normal(0, 0.1, 40), rng.normal(0, 5, 40), rng.normal(0, 2, 40)])
    road = np.column_stack([rng.uniform(-0.3, 0.3, 40), np.zeros(40), np.full(40, 30.0), rng.uniform(-0.01, 0.01, 40),
                            rng.uniform(0, 0.3, 40)])
    u, du_dR, _ = ctrl.forward(R, road)
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(du_dR))
    assert all(np.isfinite(v) for v in ctrl.previews.values())
    critic = ctrl.critic()
    assert critic is None or np.all(np.isfinite(critic(R, road)))


@FUZZ
@given(data=st.data())
def test_fuzzed_surrogate_files_load_with_finite_outputs_or_stop_with_one_line(tmp_path, data):
    from dhp.surrogate.bicycle import Roads, Surrogate

    path = _write(tmp_path, "surrogate.json", data.draw(mutated(SURROGATE), label="surrogate"))
    try:
        params, _ = load_surrogate(path)
    except ValueError as e:
        _refused_cleanly(e, path, tmp_path)
        return
    sur = Surrogate(params, Roads([tasks.s_curve(150.0)]), v_hat=30.0)
    tr = sur.step(sur.start(), np.array([[0.01, 0.02]]), jac=True)
    assert np.all(np.isfinite(tr.R)) and np.all(np.isfinite(tr.dR_dR)) and np.all(np.isfinite(tr.dR_du))


@pytest.mark.parametrize("args, message", [
    (["--transition-time", "9"], r"transition_time must be in \[0.0, 5.0\], got 9.0"),
    (["--transition-time", "-1"], r"transition_time must be in \[0.0, 5.0\], got -1.0"),
])
def test_the_ramped_evaluation_refuses_a_ramp_outside_the_generators_range(args, message, capsys):
    """examples.ramped_evaluation: a ramp the generator refuses stops it before any driving, in one
    usage line naming the value and the range (argparse's exit 2, no traceback)."""
    from examples import ramped_evaluation

    with pytest.raises(SystemExit) as stop:
        ramped_evaluation.main(["--run", str(DATA), *args])
    assert stop.value.code == 2
    assert re.search(message, capsys.readouterr().err)


def test_the_ramped_evaluation_refuses_a_folder_without_a_controller(tmp_path, capsys):
    from examples import ramped_evaluation

    with pytest.raises(SystemExit) as stop:
        ramped_evaluation.main(["--run", str(tmp_path)])
    assert stop.value.code == 2 and f"{tmp_path / 'controller.json'}: no such file" in capsys.readouterr().err


@pytest.mark.parametrize("config, setting, message", [
    ("tune", "seed=abc", "seed must be an integer, got 'abc'"),
    ("tune", "dhp.gamma=fast", "dhp.gamma must be a number, got 'fast'"),
    ("adapt", "bank_choice=0,1,2,3,x,5", "bank_choice must be an integer, got 'x'"),
])
def test_a_setting_of_the_wrong_kind_is_refused_naming_the_kind(config, setting, message):
    """--set KEY=VALUE: a value that is not of the field's kind is one error naming the key, the kind
    in words and the value."""
    from dhp.app.config import apply
    from dhp.evaluate.adapt import AdaptConfig
    from dhp.learn.tune import TuneConfig

    with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
        apply({"tune": TuneConfig, "adapt": AdaptConfig}[config](), [setting])
