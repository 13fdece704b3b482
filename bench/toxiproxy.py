"""Toxiproxy (Shopify's TCP fault-injection proxy) from Python, over its HTTP API on loopback.

The server binary is built by ``make .venv/bin/toxiproxy-server`` (``go install
github.com/Shopify/toxiproxy/v2/cmd/server@v2.11.0``). :class:`Toxiproxy` starts it on
127.0.0.1, makes one proxy per link (each listens on a free loopback port and forwards to
its upstream) and adds and removes toxics on them:

======================  ===============================================================
toxic                   attributes
======================  ===============================================================
``latency``             ``latency`` and ``jitter``, ms (delay = latency +/- jitter)
``bandwidth``           ``rate``, KB/s
``timeout``             ``timeout``, ms (0: data is dropped until the toxic is removed,
                        which then closes the connection)
``reset_peer``          ``timeout``, ms (the connection is reset, TCP RST, on its next data)
``slicer``              ``average_size``, ``size_variation`` (bytes), ``delay`` (us)
======================  ===============================================================

A toxic acts on one direction, ``upstream`` (client to server) or ``downstream``;
:meth:`Toxiproxy.add` with ``stream="both"`` adds one of each.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BINARY = REPO / ".venv" / "bin" / "toxiproxy-server"
HOW_TO_GET = ("toxiproxy-server not found in .venv/bin or on the PATH: install Go (apt-get install golang-go, "
              "or go.dev) and run `make .venv/bin/toxiproxy-server`")


class ToxiproxyMissing(RuntimeError):
    """The server binary is not built."""


def find_binary() -> Path:
    """The toxiproxy-server binary: the venv's, else one on the PATH; one clear error if none."""
    if BINARY.exists():
        return BINARY
    found = shutil.which("toxiproxy-server")
    if found:
        return Path(found)
    raise ToxiproxyMissing(HOW_TO_GET)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Toxiproxy:
    """A toxiproxy server of our own on 127.0.0.1 (ended by :meth:`close` or ``with``)."""

    def __init__(self, binary: Path | None = None, start_timeout_s: float = 10.0):
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self._proc = subprocess.Popen([str(binary or find_binary()), "-host", "127.0.0.1", "-port", str(self.port)],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + start_timeout_s
        while True:
            try:
                self._call("GET", "/version")
                return
            except OSError:
                if self._proc.poll() is not None or time.monotonic() > deadline:
                    self.close()
                    raise RuntimeError(f"toxiproxy-server did not answer on {self.url} within "
                                       f"{start_timeout_s:.0f} s") from None
                time.sleep(0.05)

    def _call(self, method: str, path: str, body: dict | None = None):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=5) as resp:
                text = resp.read()
        except urllib.error.HTTPError as exc:
            raise RuntimeError(f"toxiproxy {method} {path}: {exc.code} {exc.read().decode(errors='replace')}") from None
        return json.loads(text) if text.strip().startswith((b"{", b"[")) else text

    def proxy(self, name: str, upstream: str) -> str:
        """A proxy ``name`` to ``upstream`` (``HOST:PORT``); returns where it listens."""
        made = self._call("POST", "/proxies", {"name": name, "listen": "127.0.0.1:0", "upstream": upstream})
        return made["listen"]

    def add(self, proxy: str, kind: str, stream: str = "both", toxicity: float = 1.0, **attributes) -> list[str]:
        """Add a toxic of type ``kind`` to ``proxy``; returns its name(s) (``<kind>_<stream>``)."""
        streams = ("upstream", "downstream") if stream == "both" else (stream,)
        names = []
        for s in streams:
            name = f"{kind}_{s}"
            self._call("POST", f"/proxies/{proxy}/toxics",
                       {"name": name, "type": kind, "stream": s, "toxicity": toxicity, "attributes": attributes})
            names.append(name)
        return names

    def remove(self, proxy: str, *names: str) -> None:
        for name in names:
            self._call("DELETE", f"/proxies/{proxy}/toxics/{name}")

    def toxics(self, proxy: str) -> list[dict]:
        return self._call("GET", f"/proxies/{proxy}/toxics")

    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
