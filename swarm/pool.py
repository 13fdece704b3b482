"""Where the runs of a study or of ``swarm scale`` execute: spawned processes or a Dask cluster.

Both are a :class:`concurrent.futures.Executor`, so the job runner (``swarm.study``) is one
loop whichever is chosen:

- ``--jobs N``: a :class:`~concurrent.futures.ProcessPoolExecutor` of N spawned processes
  on this machine (spawned, not forked: a forked child would inherit Zenoh's and OpenBLAS'
  threads), one BLAS thread each, each ending when the study's process ends, however it
  ends (``swarm.threads``: a ``kill`` of the study left its workers computing their runs);
- ``--cluster local:N``: a ``dask.distributed.LocalCluster`` of N worker processes with one
  thread and one BLAS thread each;
- ``--cluster tcp://HOST:8786``: the workers of a running Dask scheduler (a SLURM job
  array through ``dask-jobqueue``, ``dask worker`` on a few hosts; docs/deploy.md).

On a Dask cluster a run whose worker dies (killed, out of memory, its node gone) is run
again on another worker by the scheduler, up to ``distributed.scheduler.allowed-failures``
times (3 by default); the other runs are not touched. A run that raises is not retried:
the simulator is deterministic, so it would raise again.
"""

from __future__ import annotations

import contextlib
import os
import re
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context

from swarm.errors import InputError, require
from swarm.threads import BLAS_THREAD_VARS, child_blas_threads, end_with_launcher

CLUSTER_EXPECTED = "local:N (N worker processes here) or a Dask scheduler's address, e.g. tcp://HOST:8786"
CONNECT_TIMEOUT_S = 20


@dataclass(frozen=True)
class Cluster:
    """A parsed ``--cluster``: a local cluster of ``workers`` processes, or a scheduler's ``address``."""

    workers: int | None = None
    address: str | None = None


def parse_cluster(text: str) -> Cluster:
    """``local:N`` or ``SCHEME://HOST:PORT`` (tcp, tls, ws, wss), checked; else an InputError."""
    m = re.fullmatch(r"local:(\d+)", text.strip())
    if m:
        n = int(m.group(1))
        if n < 1:
            raise InputError(f"--cluster {text}: expected at least one worker, e.g. local:2")
        return Cluster(workers=n)
    if re.fullmatch(r"(tcp|tls|ws|wss)://[^\s/:]+(:\d+)?", text.strip()):
        return Cluster(address=text.strip())
    raise InputError(f"--cluster {text!r}: expected {CLUSTER_EXPECTED}")


def check_parallel(jobs: int | None, cluster: str | None) -> None:
    """Before anything is written: ``--jobs`` and ``--cluster`` together, a count < 1, a
    malformed ``--cluster`` or a missing Dask give one line saying what to give or install."""
    if jobs is not None and jobs < 1:
        raise InputError(f"--jobs {jobs}: expected a count >= 1")
    if jobs is not None and cluster is not None:
        raise InputError("--jobs with --cluster: give one (a cluster's size is its workers, e.g. --cluster local:2)")
    if cluster is not None:
        parse_cluster(cluster)
        _distributed()


def _distributed():
    return require("distributed", "cluster", why="--cluster runs on dask.distributed")


@contextlib.contextmanager
def executor(jobs: int = 1, cluster: str | None = None):
    """An Executor for the runs: ``jobs`` spawned processes, or the Dask ``cluster`` named.

    Submitted functions and their arguments must pickle (module-level functions, partials
    of them, built configs). Dask is imported only here, and only for ``cluster``."""
    if cluster is None:
        with child_blas_threads(1) if jobs > 1 else contextlib.nullcontext(), \
                ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=get_context("spawn"),
                                    initializer=end_with_launcher, initargs=(os.getpid(),)) as pool:
            yield pool
        return
    spec = parse_cluster(cluster)
    distributed = _distributed()
    if spec.workers is not None:
        # one thread per worker: a run is single-threaded Python; dashboard off: a study
        # needs no web server, and its port (8787) may be another user's
        blas = {k: os.environ.get(k, "1") for k in BLAS_THREAD_VARS}
        with distributed.LocalCluster(n_workers=spec.workers, threads_per_worker=1, processes=True,
                                      dashboard_address=None, host="127.0.0.1", env=blas) as lc, \
                distributed.Client(lc) as client:
            yield _dask_executor(client)
        return
    try:
        client = distributed.Client(spec.address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as exc:
        raise InputError(f"--cluster {spec.address}: no Dask scheduler answered within "
                         f"{CONNECT_TIMEOUT_S} s ({type(exc).__name__}); start one with `dask scheduler`") from None
    with client:
        yield _dask_executor(client)


def _dask_executor(client) -> Executor:
    # pure=False: two runs with the same arguments are still two runs (no result sharing)
    return client.get_executor(pure=False)
