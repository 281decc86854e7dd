"""The method: surrogate, identification, costs, TSK controller and critic, DHP, validation, CLI.

Importing it pins BLAS to one thread (``OPENBLAS_NUM_THREADS=1``, unless the user set it): with
more threads, LAPACK splits the identification fit's SVDs by the machine's core count and rounds
them differently, and DHP's tuning follows such a 1e-8 change of the identified parameters to a
different controller (measured: the same command, one BLAS thread against two, gave the main
job's U2 gains up to 35 % apart), so one command gave different controllers on machines with
different core counts. One thread also stops idle BLAS threads spinning against the tuning and
the fit's own threads (``dhp.surrogate.kernels.simulate_windows``).
"""

import os
import sys

BLAS_THREADS_FROM_USER = "OPENBLAS_NUM_THREADS" in os.environ  # then the user's count is kept
if not BLAS_THREADS_FROM_USER:
    os.environ["OPENBLAS_NUM_THREADS"] = "1"  # this process, if numpy is not loaded yet, and every one it starts
    if "numpy" in sys.modules:  # loaded before dhp: its BLAS is set at run time
        from threadpoolctl import threadpool_limits

        threadpool_limits(1, user_api="blas")
