"""The append-only recording journal: raw received bytes in checksummed, fsync'ed blocks.

The journal keeps the bytes exactly as the port delivered them (garbage included), so decoding
it again with the recorded decoder configuration gives exactly the samples the live decoder
accepted (decoding is a function of the byte stream only).

File layout (little-endian)::

    b"JMXJRNL1"                      8-byte magic
    u32 L, L bytes of UTF-8 JSON     header: format "jaxmocap-journal/1", decoder config,
                                     placements, rate, intended output path, start time
    u32 CRC-32 of the JSON bytes
    then blocks, each:
    b"JB"  u32 n  f64 host_unix_s  u32 CRC-32(data)  n bytes of data

Each block is written with one ``os.write`` (looped on short writes) followed by
``os.fsync``; the header is fsync'ed with its directory when the journal is created. On
reading, a block that is incomplete or fails its CRC is skipped up to the next block tag and
its bytes are reported as ``bytes_discarded`` (only a crash during a write, or damage to the
file, can leave any).
"""

from __future__ import annotations

import json
import os
import struct
import time
import zlib
from pathlib import Path
from typing import Any

__all__ = ["JOURNAL_FORMAT", "Journal", "read_journal"]

JOURNAL_FORMAT = "jaxmocap-journal/1"
_MAGIC = b"JMXJRNL1"
_BLOCK = struct.Struct("<2sIdI")


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


class Journal:
    """An open journal for appending; create with :meth:`create`."""

    def __init__(self, path: Path, fd: int):
        self.path = path
        self._fd: int | None = fd
        self.blocks = 0
        self.bytes = 0

    @staticmethod
    def create(path: str | Path, header: dict[str, Any]) -> Journal:
        """Create a new journal (refusing to overwrite one) and make its header durable.

        Raises:
            FileExistsError: a journal exists at ``path`` (recover it first).
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():
            raise FileExistsError(f"{path}: a journal exists (recover it first)")
        text = json.dumps({"format": JOURNAL_FORMAT, **header}, sort_keys=True).encode()
        # The header goes to a private file first, which is then linked into place: a reader
        # (or a recovery after a kill) never sees a journal without its whole header.
        tmp = path.with_name(f".{path.name}.{os.getpid()}.new")
        tfd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            _write_all(
                tfd,
                _MAGIC + struct.pack("<I", len(text)) + text + struct.pack("<I", zlib.crc32(text)),
            )
            os.fsync(tfd)
        finally:
            os.close(tfd)
        try:
            os.link(tmp, path)  # atomic, and refuses an existing journal
        except FileExistsError:
            raise FileExistsError(f"{path}: a journal exists (recover it first)") from None
        except OSError:  # a file system without hard links: exclusive create, then the header
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
            try:
                _write_all(fd, tmp.read_bytes())
                os.fsync(fd)
            finally:
                os.close(fd)
        finally:
            tmp.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_APPEND)
        try:  # make the new directory entry durable too
            dfd = os.open(path.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass
        return Journal(path, fd)

    def append(self, data: bytes) -> None:
        """Write one block and fsync it; returns when the bytes are on stable storage."""
        if self._fd is None:
            raise ValueError(f"journal {self.path} is closed")
        if not data:
            return
        head = _BLOCK.pack(b"JB", len(data), time.time(), zlib.crc32(data))
        _write_all(self._fd, head + data)
        os.fsync(self._fd)
        self.blocks += 1
        self.bytes += len(data)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def read_journal(path: str | Path) -> tuple[dict[str, Any], bytes, dict[str, Any]]:
    """Read a journal: ``(header, data, info)``.

    ``data`` is the concatenation of every intact block; ``info`` has ``blocks``, ``bytes``,
    ``bytes_discarded``, ``first_host_unix_s`` and ``last_host_unix_s``.

    Raises:
        ValueError: not a journal, or its header is damaged (naming the file).
    """
    path = Path(path)
    raw = path.read_bytes()
    if not raw:
        raise ValueError(
            f"{path}: empty journal (its recorder stopped before the header was written; "
            "it holds no sensor data)"
        )
    if raw[:8] != _MAGIC:
        raise ValueError(f"{path}: not a jaxmocap journal (bad magic {raw[:8]!r})")
    if len(raw) < 12:
        raise ValueError(f"{path}: journal header truncated")
    (hlen,) = struct.unpack_from("<I", raw, 8)
    text = raw[12 : 12 + hlen]
    if len(raw) < 16 + hlen or struct.unpack_from("<I", raw, 12 + hlen)[0] != zlib.crc32(text):
        raise ValueError(f"{path}: journal header damaged (length {hlen}, CRC mismatch)")
    header = json.loads(text)
    pos = 16 + hlen
    chunks: list[bytes] = []
    hosts: list[float] = []
    discarded = 0
    while pos + _BLOCK.size <= len(raw):
        tag, n, host, crc = _BLOCK.unpack_from(raw, pos)
        data = raw[pos + _BLOCK.size : pos + _BLOCK.size + n]
        if tag != b"JB" or len(data) != n or zlib.crc32(data) != crc:
            # Damaged block: skip to the next block tag (a torn tail has none).
            nxt = raw.find(b"JB", pos + 1)
            nxt = len(raw) if nxt < 0 else nxt
            discarded += nxt - pos
            pos = nxt
            continue
        chunks.append(data)
        hosts.append(host)
        pos += _BLOCK.size + n
    discarded += len(raw) - pos
    info = {
        "blocks": len(chunks),
        "bytes": sum(map(len, chunks)),
        "bytes_discarded": discarded,
        "first_host_unix_s": hosts[0] if hosts else None,
        "last_host_unix_s": hosts[-1] if hosts else None,
    }
    return header, b"".join(chunks), info
