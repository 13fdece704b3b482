"""The rerun viewer is an observer: losing it never fails a mission, and `swarm view` without
a display says so in one line. Real viewers (the `rerun` binary the SDK installs), real
sockets, real run folders."""

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
RERUN = Path(sys.executable).parent / "rerun"
BEAMS = 60  # past one estimate update (every 50 beams): data goes to the lost viewer after it died

pytestmark = pytest.mark.skipif(not RERUN.exists(), reason="rerun-sdk (the planner extra) not installed")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.3)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _mission(out: Path, url: str) -> subprocess.Popen:
    """`swarm run` of one pair streaming live to ``url``."""
    return subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", "configs/missions/pair.yaml",
                             "--view-url", url, "--set", f"beams={BEAMS}", "--out", str(out), "-q"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _assert_complete(out: Path, proc: subprocess.Popen, stderr: str) -> None:
    assert proc.returncode == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["interrupted"]
    assert summary["beams"] == BEAMS
    for name in ("estimate.npy", "truth.npy", "recording.rrd"):
        assert (out / name).exists(), name
    assert "Traceback" not in stderr


def test_killing_the_viewer_mid_mission_loses_nothing(tmp_path):
    port, web_port = _free_port(), _free_port()
    viewer = subprocess.Popen([str(RERUN), "--serve-web", "--port", str(port), "--web-viewer-port", str(web_port),
                               "--bind", "127.0.0.1"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)

    def kill_viewer():  # the whole group: the `rerun` on PATH is a Python launcher of the binary
        with contextlib.suppress(ProcessLookupError):
            os.killpg(viewer.pid, signal.SIGKILL)
        viewer.wait()

    try:
        deadline = time.time() + 20
        while not _listening(port) and time.time() < deadline:
            time.sleep(0.1)
        out = tmp_path / "run"
        proc = _mission(out, f"rerun+http://127.0.0.1:{port}/proxy")
        beams = out / "beams.csv"
        deadline = time.time() + 60
        while time.time() < deadline and (not beams.exists() or len(beams.read_text().splitlines()) < 5):
            time.sleep(0.1)
        assert _listening(port)
        kill_viewer()  # mid-mission: some beams measured, most to come
        deadline = time.time() + 10
        while _listening(port) and time.time() < deadline:
            time.sleep(0.1)
        assert not _listening(port)
        _, stderr = proc.communicate(timeout=120)
    finally:
        kill_viewer()
    _assert_complete(out, proc, stderr)
    assert len([line for line in stderr.splitlines() if "warning" in line]) <= 1


def test_a_viewer_that_accepts_and_dies_costs_one_warning_line(tmp_path):
    """A server that takes the connection, closes it and stops listening: the live sink
    cannot deliver, and the mission ends as if no viewer had been asked for."""
    srv = socket.create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]

    def accept_then_die():
        conn, _ = srv.accept()
        conn.close()
        srv.close()

    threading.Thread(target=accept_then_die, daemon=True).start()
    out = tmp_path / "run"
    proc = _mission(out, f"rerun+http://127.0.0.1:{port}/proxy")
    _, stderr = proc.communicate(timeout=120)
    _assert_complete(out, proc, stderr)
    warnings = [line for line in stderr.splitlines() if "warning" in line]
    assert len(warnings) == 1, stderr
    assert "viewer" in warnings[0] and str(port) in warnings[0]
    assert "WARN" not in stderr and "ERROR" not in stderr  # rerun's own log lines are kept out


def test_view_without_a_display_says_so_and_suggests_web(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "recording.rrd").write_bytes(b"")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.run([sys.executable, "-m", "swarm.cli", "view", str(run)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "display" in lines[0] and "--web" in lines[0]


def test_the_servers_the_product_starts_listen_on_loopback():
    """Every `rerun` command line the product builds binds 127.0.0.1 (rerun's default is
    0.0.0.0)."""
    from swarm.recording import viewer_command

    for web in (False, True):
        cmd = viewer_command(Path("x.rrd"), web=web)
        assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    cmd = viewer_command(None, port=9877)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and "9877" in cmd


def test_run_view_without_a_display_stops_before_the_run(tmp_path):
    """--view would start a native viewer that dies for want of a window: refuse first."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "swarm.cli", "run", "configs/missions/pair.yaml", "--out", str(out),
                           "--view-url", f"rerun+http://127.0.0.1:{_free_port()}/proxy"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "display" in lines[0] and "--serve-web" in lines[0], proc.stderr
    assert not out.exists()
