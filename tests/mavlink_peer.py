"""A MAVLink peer on UDP for the emulator's tests (companion or ground station), and the
poll they wait with."""

import asyncio
import os
import time
from collections import defaultdict

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from swarm.autopilot_modes import px4_mode_of  # noqa: E402


class Client(asyncio.DatagramProtocol):
    """A MAVLink peer on UDP: keeps every message it hears, by type."""

    def __init__(self, remote, sysid=255, compid=190):
        self.remote = remote
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.got = defaultdict(list)
        self.transport = None

    def write(self, buf):
        self.transport.sendto(buf, self.remote)

    def connection_made(self, transport):
        self.transport = transport

    def datagram_received(self, data, addr):
        for m in self.mav.parse_buffer(data) or []:
            m.at = time.monotonic()
            self.got[m.get_type()].append(m)

    async def next(self, kind, pred=lambda m: True, timeout_s=5.0, since=None):
        """The first ``kind`` message from index ``since`` on (default: from now) that
        satisfies ``pred``; None if none comes within ``timeout_s``."""
        i = len(self.got[kind]) if since is None else since
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self.got[kind][i:]:
                if pred(m):
                    return m
            i = len(self.got[kind])
            await asyncio.sleep(0.02)
        return None

    async def command(self, sysid, cmd, *params, target_system=None):
        p = list(params) + [0.0] * (7 - len(params))
        n = len(self.got["COMMAND_ACK"])
        self.mav.send(self.mav.command_long_encode(sysid if target_system is None else target_system, 1, cmd, 0, *p))
        ack = await self.next("COMMAND_ACK", lambda a: a.command == cmd, 3.0, since=n)
        return None if ack is None else ack.result

    async def command_int(self, sysid, cmd, frame, p1, p2, p3, p4, x, y, z):
        n = len(self.got["COMMAND_ACK"])
        self.mav.send(self.mav.command_int_encode(sysid, 1, frame, cmd, 0, 0, p1, p2, p3, p4, x, y, z))
        ack = await self.next("COMMAND_ACK", lambda a: a.command == cmd, 3.0, since=n)
        return None if ack is None else ack.result

    def setpoint(self, sysid, x, y, z):
        self.mav.send(self.mav.set_position_target_local_ned_encode(0, sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, 3576,
                                                                    x, y, z, 0, 0, 0, 0, 0, 0, 0, 0))

    def mode(self):
        return px4_mode_of(self.got["HEARTBEAT"][-1].custom_mode)

    def armed(self):
        return bool(self.got["HEARTBEAT"][-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def ned(self):
        p = self.got["LOCAL_POSITION_NED"][-1]
        return p.x, p.y, p.z


async def wait_for(pred, timeout_s=10.0):
    """Poll ``pred()`` every 50 ms until it holds (True) or ``timeout_s`` passes (False)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        await asyncio.sleep(0.05)
    return False
