"""``dhpcar warm``: every kernel the pipeline calls is in numba's cache afterwards."""

import subprocess
import sys

import pytest

# A new process that drives what the warm-up drove, counting numba's compiles (a kernel loaded
# from the cache is not one); the suite's session start has warmed this cache (conftest).
COUNT = """
import time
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
