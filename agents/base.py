"""What every agent shares: the mission clock, message decoding, liveliness, logging."""

from __future__ import annotations

import asyncio
import logging
import time
from pathlib import Path

from swarm import protocol
from swarm.background import Background
from swarm.bus import Bus
from swarm.errors import InputError
from swarm.runlog import EventLog


class MissionClock:
    """Mission time: 0 at wall time ``epoch_s``, running ``speedup`` times real time.

    Before :meth:`start` (the allocator's start message) it reads 0.
    """

    def __init__(self, epoch_s: float = float("inf"), speedup: float = 1.0):
        self.epoch_s, self.speedup = epoch_s, speedup

    def start(self, epoch_s: float, speedup: float) -> None:
        self.epoch_s, self.speedup = epoch_s, speedup

    def now_s(self) -> float:
        return max(0.0, (time.time() - self.epoch_s) * self.speedup)

    def _raw_s(self) -> float:
        return (time.time() - self.epoch_s) * self.speedup

    async def sleep(self, mission_s: float) -> None:
        await self.sleep_until(max(self._raw_s(), 0.0) + max(0.0, mission_s))

    async def sleep_until(self, mission_s: float) -> None:
        """Until the clock reads ``mission_s`` (also waits out the time before the epoch)."""
        while True:
            left = mission_s - self._raw_s()
            if left <= 0:
                return
            await asyncio.sleep(left / self.speedup)


class DuplicateAgent(InputError):
    """Another agent with the same role and id is alive on the bus."""


class Agent:
    """Base of every agent: one role and id on one mission's key space.

    Parameters
    ----------
    role : {"ugv", "uav", "sensor", "allocator"}
    aid : str
        Agent id (unique per role on the bus).
    bus : Bus
    keys : protocol.Keys
    log_dir : Path or None
        Where ``<aid>.log`` goes (the run folder's agents/), and ``<aid>.events.jsonl``
        (:meth:`event`) if the agent has any.
    """

    def __init__(self, role: str, aid: str, bus: Bus, keys: protocol.Keys, log_dir: Path | None = None):
        self.role, self.id, self.bus, self.keys = role, protocol.check_id(aid, f"{role} id"), bus, keys
        self.log = logging.getLogger(f"swarm.agent.{role}.{aid}.{id(self)}")
        self.log.setLevel(logging.INFO)
        self.log.propagate = False
        self.log_dir = log_dir
        self._handler = None
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
            self._handler = logging.FileHandler(log_dir / f"{aid}.log")
            self._handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
            self.log.addHandler(self._handler)
        self.events = EventLog(log_dir / f"{aid}.events.jsonl") if log_dir is not None else None
        """Where :meth:`event` writes (the allocator's: the run folder's events.jsonl)."""
        self.rejected = 0
        self._rejected_from: set[str] = set()
        self._token = None
        self._entities: list = []
        self.started: protocol.Control | None = None
        """The start of the mission this agent is in (what it answers on its clock key)."""
        self.background = Background(self.log)
        """The agent's loops and jobs: a crash is logged here and ends :meth:`run`."""

    async def claim(self) -> None:
        """Declare this agent's liveliness token; refuse if the id is taken."""
        key = self.keys.alive(self.role, self.id)
        if await self.bus.alive(key):
            raise DuplicateAgent(f"{self.role} {self.id}: another agent with this id is alive on "
                                 f"the bus ({key}); refusing to start a second one")
        self._token = self.bus.token(key)
        self.log.info("%s %s alive as %s", self.role, self.id, key)

    def serve_clock(self) -> None:
        """Answer queries on this agent's clock key with the start of its mission."""
        self._entities.append(self.bus.queryable(
            self.keys.clock(self.role, self.id),
            lambda: None if self.started is None else protocol.encode(self.started)))

    async def mission_in_progress(self) -> protocol.Control | None:
        """The start of a mission the other agents are already in, if any: an agent that
        (re)starts mid-mission joins it on the same clock instead of waiting for a start."""
        key = self.keys.clock()
        starts = [m for m in (self.decode(protocol.Control, key, p) for p in await self.bus.get(key))
                  if m is not None and m.command == "start"]
        return max(starts, key=lambda m: m.epoch_s) if starts else None

    def subscribe(self, keyexpr: str, maxlen: int = 4096):
        inbox = self.bus.subscribe(keyexpr, maxlen)
        self._entities.append(inbox.subscriber)
        return inbox

    def decode(self, cls, key: str, payload: bytes):
        """Decode or drop: a bad message is counted and logged once per sender."""
        try:
            return protocol.decode(cls, payload)
        except InputError as exc:
            self.rejected += 1
            sender = "/".join(str(key).split("/")[2:4])
            if sender not in self._rejected_from:
                self._rejected_from.add(sender)
                self.log.warning("dropped a malformed %s on %s: %s (further ones from %s are "
                                 "counted, not logged)", cls.__name__, key, exc, sender)
            return None

    def event(self, event: str, time_s: float, **fields) -> None:
        """Record what happened for the crew and for tests (the log says it in words)."""
        if self.events is not None:
            self.events.write(event, time_s, **fields)

    def publish(self, key: str, msg) -> None:
        self.bus.put(key, protocol.encode(msg))

    def close(self) -> None:
        self.bus.undeclare(*self._entities)
        self._entities.clear()
        if self._token is not None:
            self.bus.undeclare(self._token)
            self._token = None
        if self.events is not None:
            self.events.close()
        if self._handler is not None:
            self.log.removeHandler(self._handler)
            self._handler.close()
            self._handler = None
