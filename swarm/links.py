"""Link strings (``KIND:HOST:PORT``, ``serial:DEVICE[:BAUD]``): the one parser of them, for
the MAVLink and TDLAS drivers (agents/drivers) and the TDLAS emulator (sim/tdlas_device) alike.
A leaf: it imports nothing of the project."""

from __future__ import annotations


def split_link(link: str, kinds: tuple[str, ...], default_baud: int,
               default_host: str | None = None) -> tuple[str, str, int] | None:
    """``(kind, host, port)`` from ``KIND:HOST:PORT`` (``kind`` a network one of ``kinds``),
    or ``("serial", device, baud)`` from ``serial:DEVICE[:BAUD]``; None if ``link`` is not
    one of these. An empty host is ``default_host`` (None: not allowed)."""
    kind, _, rest = link.partition(":")
    try:
        if kind in kinds and kind != "serial":
            host, _, port = rest.rpartition(":")
            host = host or default_host
            if host and 0 < int(port) < 65536:
                return kind, host, int(port)
        elif kind == "serial" and kind in kinds and rest:
            device, _, baud = rest.partition(":")
            return "serial", device, int(baud) if baud else default_baud
    except ValueError:
        pass
    return None
