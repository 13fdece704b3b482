import os
import sys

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

    import subprocess

    deadline = time.time() + timeout_s
    while time.time() < deadline and not ready():
        time.sleep(0.1)
    was_ready = ready()
    proc.send_signal(signal.SIGINT)
    try:
        _, stderr = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        # what the process said is what tells a slow start from a hang: keep it in the failure
        proc.kill()
        _, stderr = proc.communicate()
        raise AssertionError(f"still running 60 s after Ctrl-C (ready before it: {was_ready}); "
                             f"its stderr:\n{stderr}") from None
    return proc.returncode, stderr



# MAVLink: PX4 instance i binds UDP 14580+i and sends to 14540+i, where its companion binds.
# Instances i and i+40 share a port, so the tests that start autopilots draw their instances
# from blocks whose ports do not meet: 0-39 (ports 14540-14619: test_mavlink_mission, whose
# missions use instances 0-3), 80-119 (14620-14699) and 160-199 (14700-14779); each block is
# one xdist group, so its tests run one at a time and the three blocks side by side.

# Under pytest-xdist (make test), work is handed out in collection order. Two kinds of module
# take most of the time: those whose tests wait on the wall clock (missions at a fixed
# speedup, MAVLink autopilots, timers) and those that compute (fast-simulator missions with
# the default planner, studies, fuzzers). They are handed out alternately, each kind in the
# order below (the longest first), so that the two cores compute while other workers wait:
# with every waiting module first, the first 80 s of a 270-s run kept the cores 20-35 % busy
# and waits that started last (the device missions, the viewer) made a 30-s tail. The rest
# keep pytest's order and fill the gaps at the end.
_WAITS = ("test_runtime.py", "test_faults.py", "test_tdlas_runtime.py", "test_mavlink_mission.py",
          "test_viewer.py", "test_impaired_links.py", "test_autopilot.py", "test_autopilot_gcs.py",
          "test_autopilot_mavsdk.py", "test_mavlink_driver.py", "test_mavproxy.py", "test_netns.py",
          "test_security.py", "test_deploy.py", "test_tdlas_device.py")
_COMPUTES = ("test_info.py", "test_report_study.py", "test_cli.py", "test_mission.py", "test_sensors.py",
             "test_sweeps.py", "test_checksums.py", "test_fuzz.py", "test_leaks.py")


class StubInstrument:
    """A healthy simulated TDLAS for sensor-agent tests (agents.sensor.Instrument): every
    reading is 1 ppm·m at the poses it is given; tests override what they probe."""

    name = "stub"

    async def start(self):
        return self

    def health(self):
        return None

    def describe(self, why):
        return why

    def read(self, ugv_id, uav_id, ugv_m, uav_m, time_s, wall_window=None):
        return 1.0, None, tuple(ugv_m), tuple(uav_m)

    def read_window(self, ugv_id, uav_id, ugv_m, uav_samples_m, uav_mid_m, time_s, wall_window=None):
        return 1.0, None, tuple(ugv_m), tuple(uav_mid_m)

    async def close(self):
        pass


def pytest_collection_modifyitems(items):
    def kind(names):
        rank = {name: i for i, name in enumerate(names)}
        return sorted((item for item in items if item.path.name in rank), key=lambda item: rank[item.path.name])

    waits, computes = kind(_WAITS), kind(_COMPUTES)
    rest = [item for item in items if item.path.name not in _WAITS + _COMPUTES]
    mixed = [item for pair in zip(waits, computes) for item in pair]
    longer = waits if len(waits) > len(computes) else computes
    items[:] = mixed + longer[len(mixed) // 2:] + rest


# Tests marked wall_clock assert on durations: a mission's time against the fast simulator's
# (the runtime's wall milliseconds per beam count times the speedup), a detection within 2 s,
# a rate. On 2 cores, parallel workers busy with CPU-bound tests would stretch them. So, where
# the niceness can be lowered back (root, as in CI), every xdist worker runs 10 nicer than it
# started, and a wall_clock test at the niceness it started with plus the marker's ``nice``
# (0 for a mission time against the fast simulator, 5 for timers and rates with seconds to
# spare): the kernel gives it the CPU when it wants it, and the CPU-bound tests take the rest.
# Niceness is per thread on Linux: every thread of the worker is set (Zenoh's runtime threads
# live across tests); processes a test starts inherit it.
_BASE_NICE = os.getpriority(os.PRIO_PROCESS, 0)
_BACKGROUND_NICE = min(_BASE_NICE + 10, 19)


def _can_lower_niceness() -> bool:
    import resource

    return os.geteuid() == 0 or resource.getrlimit(resource.RLIMIT_NICE)[0] >= 20 - _BASE_NICE


def _set_niceness(value: int) -> None:
    for tid in os.listdir("/proc/self/task"):
        try:
            os.setpriority(os.PRIO_PROCESS, int(tid), value)
        except ProcessLookupError:  # a thread that just ended
            pass


_RENICED = bool(os.environ.get("PYTEST_XDIST_WORKER")) and sys.platform == "linux" and _can_lower_niceness()


def pytest_configure(config):
    if _RENICED:
        _set_niceness(_BACKGROUND_NICE)


@pytest.fixture(autouse=True)
def _wall_clock_priority(request):
    mark = request.node.get_closest_marker("wall_clock")
    if not _RENICED or mark is None:
        yield
        return
    _set_niceness(min(_BASE_NICE + mark.kwargs.get("nice", 0), _BACKGROUND_NICE))
    try:
        yield
    finally:
        _set_niceness(_BACKGROUND_NICE)


# A test that ends its worker (pytest-timeout's thread method does, at a hang) is run again by
# xdist's group scheduling on another worker, up to its restart limit: each time a full
# timeout. Workers mark the test they run in a folder the controller gives them; a test still
# marked was running when a worker died, and fails at once instead of running again.
@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node):
    import tempfile

    config = node.config
    if not hasattr(config, "_running_dir"):
        config._running_dir = tempfile.mkdtemp(prefix="pytest-running-")
    node.workerinput["running_dir"] = config._running_dir


def pytest_unconfigure(config):
    import shutil

    if hasattr(config, "_running_dir"):
        shutil.rmtree(config._running_dir, ignore_errors=True)


def _running_mark(config, nodeid: str):
    import hashlib
    from pathlib import Path

    folder = getattr(config, "workerinput", {}).get("running_dir")
    return Path(folder) / hashlib.sha1(nodeid.encode()).hexdigest() if folder else None


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    mark = _running_mark(item.config, item.nodeid)
    if mark is None:
        return
    if mark.exists():
        pytest.fail("this test ended its worker earlier in this run (a timeout or a crash: see its first report); "
                    "not run again", pytrace=False)
    mark.touch()


@pytest.hookimpl(wrapper=True, trylast=True)
def pytest_runtest_teardown(item, nextitem):
    try:
        return (yield)
    finally:
        mark = _running_mark(item.config, item.nodeid)
        if mark is not None:
            mark.unlink(missing_ok=True)


THESIS = ["strategy.kind=pattern", "strategy.patterns=[hourglass_9_4_4]", "reconstruction.method=tikhonov",
          "reconstruction.traversal=bresenham", "strategy.sweep=false", "max_mission_time_s=null"]
"""Overrides that give the thesis' method (static Bresenham beams; the defaults before smooth + info and sweeps), for tests of
the mission core's bookkeeping that were written against it and pin its behaviour."""
