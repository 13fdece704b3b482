import numpy as np
import pytest

from sim.scenarios import map_heights
from swarm.world import build_world


@pytest.fixture(scope="session")
def open_world():
    """M0-0: the thesis area with only its border."""
    return build_world(map_heights("M0-0"), (20.0, 20.0, 10.0), 1.0)


@pytest.fixture(scope="session")
def busy_world():
    """M2-2: two small and two tall obstacles."""
    return build_world(map_heights("M2-2"), (20.0, 20.0, 10.0), 1.0)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def interrupt_when(proc, ready, timeout_s: float = 60.0):
    """Send Ctrl-C (SIGINT) to ``proc`` once ``ready()`` holds; returns (returncode, stderr)."""
    import signal
    import time

    deadline = time.time() + timeout_s
    while time.time() < deadline and not ready():
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    return proc.returncode, stderr


THESIS = ["strategy.kind=pattern", "strategy.patterns=[hourglass_9_4_4]", "reconstruction.method=tikhonov"]
"""Overrides that give the thesis' method (the defaults before smooth + info), for tests of
the mission core's bookkeeping that were written against it and pin its behaviour."""
