"""The processes we start side by side: how many BLAS threads each may use, and that
each ends with the process that started it (a mission's agents, a study's workers).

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
import signal
import sys
import time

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


def end_with_launcher(launcher_pid: int) -> None:
    """Have this process sent SIGTERM when its launcher (process ``launcher_pid``) dies,
    however it dies (SIGKILL, ``kill``, a test's timeout), so that no agent and no study
    worker lives on as an orphan.

    Linux: the kernel sends it (``prctl(PR_SET_PDEATHSIG)``; strictly, when the launcher's
    thread that started this process ends: ``agents.launch.run_processes`` starts the agents
    from the thread it runs in, a ProcessPoolExecutor its workers from the thread that
    submits). Elsewhere a daemon thread polls the parent's pid twice a second. SIGTERM,
    not SIGKILL: an agent stops as on Ctrl-C, its run folder completed."""
    if sys.platform == "linux":
        import ctypes

        PR_SET_PDEATHSIG = 1
        if ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG)")
    else:
        import threading

        def watch():
            while os.getppid() == launcher_pid:
                time.sleep(0.5)
            os.kill(os.getpid(), signal.SIGTERM)

        threading.Thread(target=watch, name="launcher watch", daemon=True).start()
    if os.getppid() != launcher_pid:  # it died before the signal was asked for
        os.kill(os.getpid(), signal.SIGTERM)
