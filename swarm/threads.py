"""How many BLAS threads the processes we start may use.

OpenBLAS starts one thread per core in every process that imports numpy, and its threads
spin while they wait for work. Several such processes on a small machine (a study's jobs,
a mission's agent processes, the test suite's workers) then fight over the cores: on these
2-core machines a 600 x 600 ``eigh`` took 0.1 s with one thread and 0.9-3.6 s with two
while other processes ran. So the processes the product starts side by side get one
thread each, unless the user has set the variables.
"""

from __future__ import annotations

import contextlib
import os

BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def child_blas_threads(n: int = 1):
    """Processes started inside the block use at most ``n`` BLAS threads each.

    A spawned child inherits the environment and reads these variables when it first
    imports numpy; variables the user set are left as they are, and the parent's own
    environment is restored on exit.
    """
    saved = {k: os.environ.get(k) for k in BLAS_THREAD_VARS}
    for k in BLAS_THREAD_VARS:
        os.environ.setdefault(k, str(n))
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
