"""Importing dhp pins BLAS to one thread (``dhp/__init__.py``), whether numpy came first or not,
and keeps a count the user set: the fit's SVDs then round alike on every core count."""

import json
import os
import subprocess
import sys

import pytest

PROBE = ("import json, threadpoolctl; {first}; import dhp; import numpy; "
         "print(json.dumps([i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas']))")


def _blas_threads(first: str, **env) -> list[int]:
    environ = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", PROBE.format(first=first)], env={**environ, **env},
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out)


@pytest.mark.parametrize("first", ["import numpy", "pass"])
def test_importing_dhp_leaves_one_blas_thread(first):
    threads = _blas_threads(first)
    assert threads and set(threads) == {1}


def test_a_blas_thread_count_the_user_set_is_kept():
    assert set(_blas_threads("import numpy", OPENBLAS_NUM_THREADS="2")) == {2}
