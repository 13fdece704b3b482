"""Conformance: MAVProxy (an independent ground station, on pymavlink) flies the PX4
emulator as a crew would, over the emulator's ground-station link, driven through its
command line."""

import asyncio
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim.autopilot import Px4Emulator

# autopilot instances 80-119 (MAVLink UDP 14620-14699): one worker runs the tests in this block
# of instances, one at a time (tests/conftest.py); they wait for autopilot timers and rates
pytestmark = [pytest.mark.xdist_group("mavlink-80-119"), pytest.mark.wall_clock(nice=5)]

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


class MavProxy:
    """A MAVProxy process: commands in on stdin, every line it prints kept."""

    def __init__(self, master: str):
        self.proc = subprocess.Popen(
            [sys.executable, str(MAVPROXY), f"--master={master}", "--no-state", "--source-system=255"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.lines: list[tuple[float, str]] = []
        self._reader = asyncio.get_running_loop().run_in_executor(None, self._read)

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append((time.monotonic(), line.rstrip()))

    def send(self, command: str) -> int:
        """Type ``command``; returns the index of the next line it prints."""
        n = len(self.lines)
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return n

    async def expect(self, text: str, timeout_s: float = 10.0, since: int = 0) -> float:
        """When (monotonic) MAVProxy first printed a line containing ``text`` at or after
        line ``since``; fails with what it printed if it does not within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for at, line in self.lines[since:]:
                if text in line:
                    return at
            await asyncio.sleep(0.05)
        raise AssertionError(f"MAVProxy never printed {text!r}; it printed:\n" +
                             "\n".join(line for _, line in self.lines[-40:]))

    async def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.terminate()
        await asyncio.get_running_loop().run_in_executor(None, self.proc.wait, 10)
        await self._reader


async def test_mavproxy_sees_px4_loads_the_parameters_flies_two_sorties_and_lists_no_waypoints():
    i = random.randint(81, 99)
    gcs_port = 26000 + i + 100 * random.randint(0, 9)
    emu = await Px4Emulator(i, gcs_port=gcs_port, speedup=4).start()
    mp = MavProxy(f"udpin:127.0.0.1:{gcs_port}")  # listens where the ground-station link sends
    try:
        detected = await mp.expect(f"Detected vehicle {emu.sysid}:1", 20)
        await mp.expect("LOITER>", 5)  # the prompt names PX4's mode: MAVProxy took it for PX4
        loaded = await mp.expect(f"Received {len(emu.params)} parameters", 10)
        assert loaded - detected < 5.0  # the FTP download was refused at once, the list came whole
        n = mp.send("param show MPC_XY_VEL_MAX")
        await mp.expect("MPC_XY_VEL_MAX   2.0", 5, n)
        n = mp.send(f"param show MAV_SYS_ID")
        await mp.expect(f"MAV_SYS_ID       {emu.sysid}", 5, n)  # an int32, decoded bytewise
        for sortie in range(2):
            n = mp.send("arm throttle")
            await mp.expect("ARMED", 5, n)
            n = mp.send("takeoff 3")  # 3 m AMSL is below ground: PX4 takes off to MIS_TAKEOFF_ALT
            await mp.expect("Using minimum takeoff altitude: 2.50 m", 5, n)
            await mp.expect("Takeoff detected", 5, n)
            await mp.expect("Mode LOITER", 10, n)
            assert abs(emu.pos[2] + 2.5) < 0.15, (sortie, emu.pos)
            n = mp.send("long MAV_CMD_NAV_LAND")  # MAVProxy 1.8's "mode LAND" cannot set a PX4 mode
            await mp.expect("Landing at current position", 5, n)
            await mp.expect("DISARMED", 15, n)
            assert emu.landed and not emu.armed
        n = mp.send("wp list")
        await mp.expect("Requesting 0 waypoints", 5, n)
        n = mp.send("param set COM_OF_LOSS_T 2.5")
        for _ in range(50):
            if emu.params["COM_OF_LOSS_T"] == 2.5:
                break
            await asyncio.sleep(0.05)
        assert emu.params["COM_OF_LOSS_T"] == 2.5
        assert emu.background.crashed is None
    finally:
        await mp.close()
        await emu.stop()
