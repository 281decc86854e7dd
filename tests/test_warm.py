"""``dhpcar warm``: every kernel the pipeline calls is in numba's cache afterwards."""

import subprocess
import sys

import pytest

# A new process that drives what the warm-up drove, counting numba's compiles (a kernel loaded
# from the cache is not one); the suite's session start has warmed this cache (conftest).
COUNT = """
from numba.core import event
compiled = []
class Count(event.Listener):
    def on_start(self, e): compiled.append(e.data["dispatcher"].py_func.__qualname__)
    def on_end(self, e): pass
event.register("numba:compile", Count())
from dhp.app import warm
warm._warm_{side}()
print(sorted(set(compiled)))
"""


@pytest.mark.parametrize("side", ["model", "plant"])
def test_after_the_warm_up_a_new_process_compiles_nothing(side):
    run = subprocess.run([sys.executable, "-c", COUNT.format(side=side)], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip() == "[]"


def test_warm_takes_one_or_two_processes():
    from dhp.app.warm import SIDES, warm

    assert SIDES == ("model", "plant")
    with pytest.raises(ValueError, match="workers must be 1 or 2 \\(one process per side\\), got 3"):
        warm(workers=3)


def test_ctrl_c_during_warm_ends_its_workers_and_says_so(tmp_path):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) while the kernels compile
    from an empty cache: one line, exit 130, no worker left behind, no half-written cache entry."""
    import os
    import signal
    import time

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "CI": "true"}
    proc = subprocess.Popen([sys.executable, "-m", "dhp", "warm"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, text=True, env=env, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    cache = tmp_path / "cache"
    for _ in range(600):  # until the workers have written their first kernels: past their start, compiling
        if cache.exists() and any(cache.rglob("*.nbi")):
            break
        time.sleep(0.1)
    assert proc.poll() is None, proc.stdout.read()
    os.killpg(proc.pid, signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out[-2000:]
    assert "interrupted" in out and "Traceback" not in out
    for _ in range(300):  # the group is gone: the workers (and multiprocessing's tracker) ended with their parent
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        raise AssertionError("a process of dhpcar warm outlived it by 30 s")
    assert not list(cache.rglob("*.tmp.*"))
