import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dhp.learn.fuzzy import prestructure  # noqa: E402
from tasks.car import TYRE_MODES, Physics  # noqa: E402
from tasks.driver import SpeedHold  # noqa: E402
from tasks.track import Track  # noqa: E402


def pytest_sessionstart(session):
    """Every numba kernel compiled once, in two processes, before the workers start
    (``dhp.app.warm``): from an empty cache (a fresh clone) each worker, and each process a test
    spawns, would otherwise compile the same kernels at once on the machine's two cores. With a
    full cache this only loads it (2 s)."""
    if hasattr(session.config, "workerinput"):  # an xdist worker: the controller has warmed the cache
        return
    from dhp.app.warm import warm

    warm()


LONG_STRAIGHT = Track.from_segments([(6000.0, 0.0)])
_HOLD = SpeedHold(bias=0.0)


@pytest.fixture(scope="module", params=TYRE_MODES)
def physics(request) -> Physics:
    """A car on a long straight, one per tyre mode (every MuJoCo test runs in both)."""
    return Physics.build(LONG_STRAIGHT, tyres=request.param)


@pytest.fixture(scope="module")
def hand_tuned():
    """Pre-structured biases plus a fixed, sensible PD law in every rule (a controller that
    drives without training)."""
    ctrl = prestructure(0.0139, 0.0074)
    ctrl.gains[:, 1], ctrl.gains[:, 2], ctrl.gains[:, 4] = -0.1, -1.2, -0.01
    return ctrl


def drive_open_loop(physics, seconds, delta=0.0, kappa=None, hold_speed=None, record=None):
    """Step ``physics`` at the 20 ms control period; ``hold_speed`` closes a slip P-loop."""
    out = []
    for _ in range(int(round(seconds / 0.02))):
        k = kappa if hold_speed is None else _HOLD(hold_speed, physics.speed())
        physics.set_command(delta, k if k is not None else 0.0)
        physics.step(10)
        if record is not None:
            out.append(record(physics))
    return np.array(out)


def recorded_series(reader_chunks, entity, timeline="time"):
    """``(time s, values)`` of the scalar series ``entity`` in chunks read back from a
    recording (``rerun.chunk.RrdReader(path).stream().to_chunks()``), sorted by time."""
    t, v = [], []
    for c in reader_chunks:
        if str(c.entity_path) == entity and timeline in c.timeline_names:
            batch = c.to_record_batch()
            t.append(batch.column(timeline).to_numpy().astype("int64"))
            v.append(np.concatenate(batch.column("Scalars:scalars").to_pylist()))
    assert t, f"no chunk for {entity}"
    t, v = np.concatenate(t), np.concatenate(v)
    order = np.argsort(t)
    return t[order] * 1e-9, v[order]


@pytest.fixture
def interrupt_stage(monkeypatch):
    """``interrupt_stage(prefix)``: Ctrl-C (``KeyboardInterrupt`` in the main thread, as SIGINT
    gives) once a CLI stage whose progress bar starts with ``prefix`` is 10 % done, and at every
    update after that: Python drops a KeyboardInterrupt that lands in a finaliser run by the
    garbage collector ("Exception ignored")."""
    import _thread
    import signal
    from contextlib import contextmanager

    import dhp.app.cli as cli

    real_bar = cli.progress_bar
    # interrupt_main does nothing where SIGINT is ignored (a shell's background job, as a CI
    # runner may start us): install Python's own handler for the test, as an interactive run has.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)

    def arm(prefix: str = ""):
        @contextmanager
        def interrupting_bar(description):
            with real_bar(description) as update:
                def hook(fraction):
                    update(fraction)
                    if description.startswith(prefix) and fraction > 0.1:
                        _thread.interrupt_main()

                yield hook

        monkeypatch.setattr(cli, "progress_bar", interrupting_bar)

    yield arm
    monkeypatch.setattr(cli, "progress_bar", real_bar)
    signal.signal(signal.SIGINT, previous)


class Completed:
    """What a ``dhpcar`` command left: its exit status and what it printed (as ``subprocess.run``'s)."""

    def __init__(self, returncode: int, stdout: str):
        self.returncode, self.stdout, self.stderr = returncode, stdout, ""


def dhpcar_in_process(*args: str) -> Completed:
    """``dhpcar ARGS`` run in this process (typer's ``CliRunner``): the same commands as the
    console script, without a new interpreter's start (imports, the MuJoCo callback's compile:
    about 4 s a command). The console script itself is tested as a subprocess in test_cli."""
    from typer.testing import CliRunner

    import dhp.app.cli as cli

    result = CliRunner().invoke(cli.app, [str(a) for a in args])
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return Completed(result.exit_code, result.output)
