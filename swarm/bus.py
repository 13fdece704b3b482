"""The thin Zenoh adapter: sessions from flags, and the hand-off into asyncio.

zenoh-python is synchronous and runs callbacks on its own threads. :class:`Inbox` hands
samples to the event loop in batches (one ``call_soon_threadsafe`` per burst) through a
bounded buffer that drops the oldest sample when full. Nothing here calls Zenoh from inside
a Zenoh callback.
"""

from __future__ import annotations

import asyncio
import json
import threading
from collections import deque
from pathlib import Path

import zenoh

from swarm.errors import InputError

CONNECT_TIMEOUT_MS = 3000
RECONNECT = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
"""How a session retries its connect endpoints, also after losing its link (``connect/retry``).
Zenoh's default backs off from 1 s to 4 s: a drone whose radio link came back after 30 s
of silence rejoined 4.0 s later; with at most 1 s between tries, 1.0 s later
(docs/reliability.md, bench/links.py)."""
LEASE_MS = 1500
"""Zenoh link lease of every agent and router session (ms): a frozen or cut-off agent's
liveliness token goes within 2 s (Zenoh's default is 10 s). ``--cfg transport/link/tx/lease:MS``
overrides it, e.g. for a lossy WLAN."""


def zenoh_config(mode: str = "peer", connect=(), listen=(), config_file: str | None = None,
                 cfg: list[str] = (), multicast: bool = False, settings: dict | None = None) -> zenoh.Config:
    """A ``zenoh.Config`` from the usual command-line flags (as zenoh-python's examples).

    Parameters
    ----------
    mode : {"peer", "client", "router"} or None (the config file's)
    connect, listen : endpoints such as ``tcp/127.0.0.1:7447``
    config_file : a Zenoh JSON5 config; the other flags are applied on top of it
    cfg : ``KEY:VALUE`` pairs, VALUE in JSON5 (e.g. ``transport/link/tx/lease:2000``)
    multicast : multicast scouting (off by default: endpoints are explicit)
    settings : ``{config path: value}`` set as JSON (e.g. ``transport/link`` for TLS,
        ``access_control``; see swarm.security)
    """
    try:
        conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    except Exception as exc:
        raise InputError(f"zenoh config {config_file}: {exc}") from None
    if mode is not None:  # None: the config file's mode
        if mode not in ("peer", "client", "router"):
            raise InputError(f"--mode {mode!r}, expected peer, client or router")
        conf.insert_json5("mode", json.dumps(mode))
    if not config_file or multicast:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    conf.insert_json5("scouting/delay", "0")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        conf.insert_json5("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))
        conf.insert_json5("connect/exit_on_failure", "true")
        conf.insert_json5("connect/retry", json.dumps(RECONNECT))
    if listen or (mode == "peer" and not config_file):
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    for key, value in (settings or {}).items():
        conf.insert_json5(key, json.dumps(value))
    for item in cfg:
        key, sep, value = item.partition(":")
        if not sep:
            raise InputError(f"--cfg {item!r}: expected KEY:VALUE, e.g. transport/link/tx/lease:2000")
        try:
            conf.insert_json5(key, value)
        except Exception as exc:
            raise InputError(f"--cfg {item!r}: {exc}") from None
    return conf


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """Open a session; an unreachable endpoint is a clear InputError (within ~3 s)."""
    try:
        return zenoh.open(conf)
    except Exception as exc:
        try:
            endpoints = json.loads(conf.get_json("connect/endpoints"))
        except Exception:
            endpoints = []
        where = f" {', '.join(endpoints)}" if endpoints else ""
        first = str(exc).split(" at /")[0]
        raise InputError(f"zenoh: cannot open a session to{where}: {first}") from None


def add_zenoh_flags(ap, modes: tuple[str, ...] = ("peer", "client", "router")) -> None:
    """Zenoh's usual flags on an argparse parser; ``--mode`` offers ``modes`` (none: no
    ``--mode``, as for the router command, whose mode is fixed)."""
    g = ap.add_argument_group("zenoh")
    if modes:
        g.add_argument("--mode", choices=modes, help="session mode")
    g.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable)")
    g.add_argument("-c", "--config", dest="zenoh_config", metavar="FILE", help="Zenoh JSON5 config file")
    g.add_argument("--cfg", action="append", default=[], metavar="KEY:VALUE",
                   help="set a Zenoh config key (JSON5 value); repeatable")


def config_from_args(args, default_mode: str) -> zenoh.Config:
    """A session config from the flags; with ``-c FILE`` and no ``--mode`` the file's mode."""
    if args.zenoh_config and not Path(args.zenoh_config).exists():
        raise InputError(f"--config {args.zenoh_config}: file not found")
    mode = getattr(args, "mode", None) or (None if args.zenoh_config and not args.connect else default_mode)
    lease = [] if args.zenoh_config else [f"transport/link/tx/lease:{LEASE_MS}"]  # a file keeps its own
    return zenoh_config(mode, args.connect, args.listen, args.zenoh_config, [*lease, *args.cfg])


class Inbox:
    """Samples of one subscription, handed to asyncio in batches; drop-oldest when full.

    Parameters
    ----------
    loop : asyncio event loop the consumer runs on
    maxlen : int
        Buffer bound; ``dropped`` counts samples lost to it.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, maxlen: int = 4096):
        self._loop = loop
        self._buf: deque = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self._scheduled = False
        self._event = asyncio.Event()
        self.dropped = 0
        self.subscriber = None
        self.liveliness = False
        """Samples are liveliness tokens appearing (PUT) and disappearing (DELETE)."""

    def on_sample(self, sample) -> None:
        """Zenoh callback (Zenoh's thread)."""
        item = (str(sample.key_expr), sample.payload.to_bytes(), sample.kind == zenoh.SampleKind.DELETE)
        with self._lock:
            if len(self._buf) == self._buf.maxlen:
                self.dropped += 1
            self._buf.append(item)
            wake, self._scheduled = not self._scheduled, True
        if wake:
            try:
                self._loop.call_soon_threadsafe(self._wake)
            except RuntimeError:  # loop closed during shutdown
                pass

    def _wake(self) -> None:
        with self._lock:
            self._scheduled = False
        self._event.set()

    def take(self) -> list[tuple[str, bytes, bool]]:
        """Return every buffered ``(key, payload, deleted)`` without waiting (maybe none)."""
        with self._lock:
            items = list(self._buf)
            self._buf.clear()
        return items

    async def batch(self) -> list[tuple[str, bytes, bool]]:
        """Wait for and return every buffered ``(key, payload, deleted)``."""
        while True:
            items = self.take()
            if items:
                return items
            self._event.clear()
            await self._event.wait()


class Bus:
    """One Zenoh session shared by the agents of a process.

    Publishers are declared once per key; subscriptions become :class:`Inbox` es.
    """

    def __init__(self, session: zenoh.Session, loop: asyncio.AbstractEventLoop):
        self.session, self.loop = session, loop
        self._publishers: dict[str, object] = {}
        self._lock = threading.Lock()

    def put(self, key: str, payload: bytes) -> None:
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._publishers[key] = self.session.declare_publisher(key)
        pub.put(payload)

    def subscribe(self, keyexpr: str, maxlen: int = 4096) -> Inbox:
        inbox = Inbox(self.loop, maxlen)
        inbox.subscriber = self.session.declare_subscriber(keyexpr, inbox.on_sample)
        return inbox

    def liveliness(self, keyexpr: str, maxlen: int = 1024) -> Inbox:
        """Arrivals (PUT) and departures (DELETE) of liveliness tokens, with history."""
        inbox = Inbox(self.loop, maxlen)
        inbox.liveliness = True
        inbox.subscriber = self.session.liveliness().declare_subscriber(keyexpr, inbox.on_sample,
                                                                        history=True)
        return inbox

    def queryable(self, key: str, answer, many: bool = False):
        """Answer queries on ``key`` with ``answer() -> bytes | None`` (None: no reply), or,
        ``many``, with ``answer(parameters: dict) -> [(key, bytes), ...]`` (one reply each).
        Runs on Zenoh's thread: it must only read local state."""
        def on_query(query):
            try:
                if many:
                    params = dict(iter(query.parameters))
                    for reply_key, payload in answer(params):
                        query.reply(reply_key, payload)
                else:
                    payload = answer()
                    if payload is not None:
                        query.reply(key, payload)
            except Exception:  # a failing answer must not take Zenoh's thread down
                pass
        return self.session.declare_queryable(key, on_query)

    async def get(self, selector: str, timeout_s: float = 1.0) -> list[bytes]:
        """Payloads of every reply to a query (``key`` or ``key?param=value``), unconsolidated."""
        def query():
            return [r.ok.payload.to_bytes() for r in
                    self.session.get(selector, timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE)
                    if r.ok is not None]
        return await asyncio.to_thread(query)

    def token(self, key: str):
        return self.session.liveliness().declare_token(key)

    async def alive(self, keyexpr: str, timeout_s: float = 1.0) -> list[str]:
        """Keys of the liveliness tokens alive now."""
        def query():
            return [str(r.ok.key_expr) for r in self.session.liveliness().get(keyexpr, timeout=timeout_s)
                    if r.ok is not None]
        return await asyncio.to_thread(query)

    def undeclare(self, *entities) -> None:
        for e in entities:
            try:
                e.undeclare()
            except Exception:
                pass

    def close(self) -> None:
        for pub in self._publishers.values():
            self.undeclare(pub)
        self._publishers.clear()
