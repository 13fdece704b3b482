"""One MAVLink link of the emulated PX4, as one PX4 ``mavlink`` instance runs it over UDP.

Decides, for one link: where it sends (a default partner until the first datagram
arrives, then that sender, adopted for good: PX4's ``MavlinkReceiver::run`` does so when
its partner is still the default on localhost); which messages it streams and how often
(PX4's defaults for the link's mode, changed by MAV_CMD_SET_MESSAGE_INTERVAL for this link
only, as PX4 keeps rates per instance); and the answers that are the link's own business,
as PX4's mavlink module gives them, not its commander:

* commands for another system or component: not obeyed; COMMAND_ACK FAILED unless that
  target has been heard (PX4 would then forward the command; the emulator has nothing to
  forward it to and stays silent);
* MAV_CMD_REQUEST_MESSAGE (and the older REQUEST_AUTOPILOT_CAPABILITIES,
  GET_HOME_POSITION): the message, then ACCEPTED; DENIED for a message it cannot send;
* SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL: -1 stops a stream, 0 restores its
  default, else the interval in microseconds; FAILED for a message it does not stream;
* the parameter protocol (sim.px4_params): the list, one by name or index, a set echoed
  with PARAM_VALUE on every link (PX4 tells all its links of a change); PARAM_ERROR for an
  unknown name, silence for a type mismatch (as PX4);
* the mission protocol with no mission: MISSION_COUNT 0, MISSION_ACK for a clear, and an
  upload refused with MISSION_ACK DENIED (the emulator flies no missions);
* MAVLink FTP: a NAK (UnknownCommand) to every request, so a client falls back to the
  parameter protocol at once instead of timing out;
* TIMESYNC and PING requests answered as PX4's ``MavlinkTimesync`` and
  ``handle_message_ping`` answer them.

A message parsed here that concerns the vehicle (commands, setpoints) goes to
``Px4Emulator.handle``.
"""

from __future__ import annotations

import asyncio
import math
import os
import struct
import time

from sim import px4_messages
from sim.px4_params import HASH_CHECK, UINT32

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

M = mavlink
WALL_CAP_HZ = 50.0
"""No stream runs faster than the physics tick: between two ticks nothing has changed."""
FTP_NAK, FTP_ERR_UNKNOWN_COMMAND = 129, 7
LINK_COMMANDS = (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_GET_HOME_POSITION,
                 M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL)
BROADCAST_OK = (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION)
"""Commands PX4 takes with target_system 0 (``MavlinkReceiver::evaluate_target_ok``)."""


def int_param(value: float, lo: int, hi: int) -> int | None:
    """An integer command parameter, or None when it is NaN, infinite or out of [lo, hi]."""
    if not math.isfinite(value):
        return None
    v = round(value)
    return v if lo <= v <= hi else None


class Link(asyncio.DatagramProtocol):
    """One UDP MAVLink link of emulator ``emu``.

    Parameters
    ----------
    emu : Px4Emulator
    name : str
        For logs ("offboard", "gcs").
    mode : {"onboard", "normal"}
        PX4's link mode: it selects the default stream rates (sim.px4_messages.RATES_HZ).
    local, remote : (host, port)
        Bound address, and the partner it sends to until it hears one.
    """

    def __init__(self, emu, name: str, mode: str, local, remote):
        self.emu, self.name, self.mode = emu, name, mode
        self.local, self.remote = local, remote
        self.adopted = False
        self.transport = None
        self.mav = mavlink.MAVLink(self, srcSystem=emu.sysid, srcComponent=1)
        column = 0 if mode == "onboard" else 1
        self.defaults = {mid: 1.0 / hz[column] for mid, hz in px4_messages.RATES_HZ.items()}
        self.intervals: dict[int, float | None] = dict(self.defaults)
        """Vehicle seconds between two messages of each stream; None: stopped."""
        self._due = {mid: 0.0 for mid in self.defaults}

    # -- transport ---------------------------------------------------------------------
    async def open(self) -> "Link":
        loop = asyncio.get_running_loop()
        try:
            await loop.create_datagram_endpoint(lambda: self, local_addr=self.local)
        except OSError as exc:
            raise OSError(exc.errno, f"{self.name} link: cannot bind UDP {self.local[0]}:{self.local[1]} "
                                     f"({exc.strerror})") from None
        return self

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def error_received(self, exc) -> None:
        pass  # ICMP port unreachable: nobody listens at the partner yet (PX4 sends regardless)

    def write(self, buf: bytes) -> None:
        """File-like sink for pymavlink's ``mav.send`` (which advances the sequence number)."""
        if self.transport is not None:
            self.transport.sendto(buf, self.remote)

    def send(self, msg) -> None:
        self.mav.send(msg)

    def datagram_received(self, data: bytes, addr) -> None:
        if not self.adopted:
            self.remote, self.adopted = addr[:2], True
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            return
        for msg in msgs:
            try:
                self.handle(msg)
            except Exception as exc:  # a bug: go down loudly, not on as a vehicle that ignores a command
                self.emu.background.fail(f"PX4 emulator {self.emu.instance} handling {msg.get_type()}", exc)
            self.emu.seen.add((msg.get_srcSystem(), msg.get_srcComponent()))

    # -- streams -----------------------------------------------------------------------
    def stream(self, now_s: float) -> None:
        """Send every stream that is due at wall time ``now_s``."""
        for mid, interval in self.intervals.items():
            if interval is None or now_s < self._due[mid]:
                continue
            self.send(px4_messages.ENCODERS[mid](self.emu, self.mav))
            wall = 1.0 / min(WALL_CAP_HZ, self.emu.speedup / interval)
            self._due[mid] = max(self._due[mid] + wall, now_s)

    def set_interval(self, message_id: int, interval_us: float) -> int:
        if message_id not in self.intervals:
            return M.MAV_RESULT_FAILED
        if interval_us == -1:
            self.intervals[message_id] = None
        elif interval_us == 0:
            self.intervals[message_id] = self.defaults[message_id]
        elif interval_us > 0:
            self.intervals[message_id] = interval_us / 1e6
            self._due[message_id] = time.monotonic()
        else:
            return M.MAV_RESULT_DENIED
        return M.MAV_RESULT_ACCEPTED

    # -- messages ----------------------------------------------------------------------
    def for_us(self, target_system: int, target_component: int) -> bool:
        return target_system == self.emu.sysid and target_component in (1, 0)

    def handle(self, msg) -> None:
        kind = msg.get_type()
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None:
            handler(msg)
        else:
            self.emu.handle(msg)

    def _ack(self, msg, command: int, result: int) -> None:
        self.send(self.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_command_long(self, c) -> None:
        self._command(c, False)

    def _on_command_int(self, c) -> None:
        self._command(c, True)

    def _command(self, c, is_int: bool) -> None:
        emu = self.emu
        ok = (c.target_system in (0, emu.sysid) and c.command in BROADCAST_OK) or self.for_us(c.target_system,
                                                                                           c.target_component)
        if not ok:
            seen = bool(emu.seen) if c.target_system == 0 else \
                any(s == c.target_system and c.target_component in (0, k) for s, k in emu.seen)
            if not seen:
                self._ack(c, c.command, M.MAV_RESULT_FAILED)
            return
        if is_int and c.x == c.y == 0x7FF80000:  # a NaN sent as an integer (PX4 answers DENIED)
            result = M.MAV_RESULT_DENIED
        elif not is_int and all(abs(p - 2147483647.0) < 256 for p in (c.param5, c.param6)):
            result = M.MAV_RESULT_DENIED  # INT32_MAX in a COMMAND_LONG: meant for a COMMAND_INT
        elif c.command in LINK_COMMANDS and not is_int:
            result = self._link_command(c)
        else:
            result = emu.command(c, is_int)
        emu.commands.append((c.command, result))
        self._ack(c, c.command, result)

    def _link_command(self, c) -> int:
        m = M
        if c.command == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int_param(c.param1, 0, 0xFFFFFF)
            if mid is None or not math.isfinite(c.param2):
                return m.MAV_RESULT_DENIED
            return self.set_interval(mid, c.param2)
        if c.command == m.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int_param(c.param1, 0, 0xFFFFFF)
            if mid is None:
                return m.MAV_RESULT_DENIED
            interval = self.intervals.get(mid, None)
            us = 0 if mid not in self.intervals else -1 if interval is None else int(interval * 1e6)
            self.send(self.mav.message_interval_encode(mid, us))
            return m.MAV_RESULT_ACCEPTED
        mid = {m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: m.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
               m.MAV_CMD_GET_HOME_POSITION: m.MAVLINK_MSG_ID_HOME_POSITION}.get(c.command)
        if mid is None:
            mid = int_param(c.param1, 0, 0xFFFFFF)
        encoder = px4_messages.REQUESTABLE.get(mid)
        if encoder is None:
            return m.MAV_RESULT_DENIED
        self.send(encoder(self.emu, self.mav))
        return m.MAV_RESULT_ACCEPTED

    # parameters
    def param_value(self, name: str) -> None:
        params = self.emu.params
        value, kind = params.wire(name)
        self.send(self.mav.param_value_encode(name.encode(), value, kind, len(params), params.index(name)))

    def _param_error(self, msg, name: str, index: int) -> None:
        self.send(self.mav.param_error_encode(msg.get_srcSystem(), msg.get_srcComponent(), name.encode(), index,
                                              M.MAV_PARAM_ERROR_DOES_NOT_EXIST))

    def _on_param_request_list(self, msg) -> None:
        if not self.for_us(msg.target_system, msg.target_component):
            return
        params = self.emu.params
        self.send(self.mav.param_value_encode(HASH_CHECK.encode(), params.hash_wire(), UINT32, len(params), 0xFFFF))
        for p in params.params:
            self.param_value(p.name)

    def _on_param_request_read(self, msg) -> None:
        if not self.for_us(msg.target_system, msg.target_component):
            return
        params = self.emu.params
        if msg.param_index >= 0:
            if msg.param_index < len(params):
                self.param_value(params.params[msg.param_index].name)
            else:
                self._param_error(msg, "", msg.param_index)
        elif msg.param_id == HASH_CHECK:
            self.send(self.mav.param_value_encode(HASH_CHECK.encode(), params.hash_wire(), UINT32, len(params), 0xFFFF))
        elif msg.param_id in params:
            self.param_value(msg.param_id)
        else:
            self._param_error(msg, msg.param_id, -1)

    def _on_param_set(self, msg) -> None:
        if not self.for_us(msg.target_system, msg.target_component) or msg.param_id == HASH_CHECK:
            return  # PX4: _HASH_CHECK set = "stop sending", the list here is sent at once anyway
        if msg.param_id not in self.emu.params:
            self._param_error(msg, msg.param_id, -1)
            return
        if self.emu.params.set(msg.param_id, msg.param_value, msg.param_type) is None:
            return  # type mismatch: PX4 logs it and answers nothing
        self.emu.param_changed(msg.param_id)
        for link in self.emu.links:
            link.param_value(msg.param_id)

    # the mission protocol, with no mission
    def _on_mission_request_list(self, msg) -> None:
        if self.for_us(msg.target_system, msg.target_component):
            self.send(self.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type))

    def _on_mission_clear_all(self, msg) -> None:
        if self.for_us(msg.target_system, msg.target_component):
            self.send(self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                  M.MAV_MISSION_ACCEPTED, msg.mission_type))

    def _on_mission_count(self, msg) -> None:
        if not self.for_us(msg.target_system, msg.target_component):
            return
        result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_DENIED
        if msg.count:
            self.emu.statustext(M.MAV_SEVERITY_WARNING, "Mission upload refused: this vehicle flies no missions")
        self.send(self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type))

    def _on_mission_request_int(self, msg) -> None:
        if self.for_us(msg.target_system, msg.target_component):  # no item to send
            self.send(self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                  M.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type))

    _on_mission_request = _on_mission_request_int

    # MAVLink FTP: none here
    def _on_file_transfer_protocol(self, msg) -> None:
        if msg.target_system not in (0, self.emu.sysid):
            return
        seq, session, opcode = struct.unpack_from("<HBB", bytes(msg.payload[:4]))
        header = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_NAK, 1, opcode, 0, 0, 0)
        payload = list(header + bytes([FTP_ERR_UNKNOWN_COMMAND]))
        self.send(self.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                         payload + [0] * (251 - len(payload))))

    # time
    def _on_timesync(self, msg) -> None:
        if msg.tc1 == 0:  # a request: PX4 answers with its time in ns and the request's ts1
            self.send(self.mav.timesync_encode(time.monotonic_ns() - self.emu.t0_ns, msg.ts1))

    def _on_ping(self, msg) -> None:
        if msg.target_system == 0 and msg.target_component == 0:  # a request, not an answer to ours
            self.send(self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))
