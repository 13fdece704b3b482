"""A sensor's durable measurement log: appended and fsynced before each publication.

File format: the line ``plume-swarm measurements 1`` then frames of ``<u32 length><u32
crc32><payload>`` (little-endian), each payload one encoded ``protocol.Measurement``. A
frame cut short or damaged by a crash ends the log: it and anything after it are dropped
(and truncated away) on open, so the file always holds whole, checked records.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

MAGIC = b"plume-swarm measurements 1\n"
_FRAME = struct.Struct("<II")


class Journal:
    """Append-only, fsynced records in ``path`` (created with its folder if missing).

    Attributes
    ----------
    records : list of bytes
        Every intact record, oldest first.
    dropped_bytes : int
        Length of a damaged tail found (and removed) on open.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.records: list[bytes] = []
        self.dropped_bytes = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            self._recover()
        else:
            with open(self.path, "wb") as f:
                f.write(MAGIC)
                f.flush()
                os.fsync(f.fileno())
            _fsync_dir(self.path.parent)
        self._file = open(self.path, "ab")

    def _recover(self) -> None:
        data = self.path.read_bytes()
        if not data.startswith(MAGIC):
            raise ValueError(f"{self.path}: not a plume-swarm measurement log")
        pos = len(MAGIC)
        while pos + _FRAME.size <= len(data):
            length, crc = _FRAME.unpack_from(data, pos)
            body = data[pos + _FRAME.size:pos + _FRAME.size + length]
            if len(body) != length or zlib.crc32(body) != crc:
                break
            self.records.append(body)
            pos += _FRAME.size + length
        if pos < len(data):
            self.dropped_bytes = len(data) - pos
            with open(self.path, "r+b") as f:
                f.truncate(pos)
                os.fsync(f.fileno())

    def append(self, payload: bytes) -> None:
        """Write one record and fsync it: once this returns, it survives a crash."""
        self._file.write(_FRAME.pack(len(payload), zlib.crc32(payload)) + payload)
        self._file.flush()
        os.fsync(self._file.fileno())
        self.records.append(payload)

    def close(self) -> None:
        self._file.close()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def readings_published(run_dir: Path) -> int:
    """Valid readings in every sensor's durable log of a run folder (``measurements/*.mlog``):
    what the sensors published, to hold against the beams in the estimate."""
    from swarm import protocol

    n = 0
    for path in sorted((Path(run_dir) / "measurements").glob("*.mlog")):
        j = Journal(path)
        try:
            n += sum(protocol.decode(protocol.Measurement, r).valid for r in j.records)
        finally:
            j.close()
    return n
