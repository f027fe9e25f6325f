"""Crash-safe recording: serial port → journal → ``jaxmocap-trial/1`` file; live streaming.

Durability guarantee (tested): every byte that a ``read`` of the port returned is written to
the journal and ``fsync``-ed

- as soon as ``flush_every_frames`` decoded frames are pending, and
- at the first check after ``flush_interval_s`` has passed since the last flush (checked after
  every read, and a read waits at most ``read_timeout_s``)

(defaults: 1000 frames, 0.2 s, 0.05 s). So a ``kill -9`` (or a crash, or power loss) loses
at most the pending block: fewer than ``flush_every_frames`` frames plus those of the last
read, about ``flush_interval_s + read_timeout_s`` of data. On Ctrl-C
(``KeyboardInterrupt``), ``SIGTERM`` (inside :func:`record`), a pulled cable (pyserial's
``SerialException`` or ``OSError``), or the end of ``duration_s`` / ``max_frames``, the
pending block is flushed and the journal is converted into the trial file: nothing received
is lost. Bytes still in the operating system's buffer when the cable is pulled never reach
the program (Linux discards a hung-up tty's input), as with any recorder. Reads take what is
waiting (``read(1)`` then ``read(in_waiting)``) so a disconnect never throws away bytes
already read into pyserial's own buffer, and :func:`record` holds SIGINT/SIGTERM back during
each read (at most ``read_timeout_s``) so an interrupt cannot land inside one.

The journal is ``<out>.journal`` next to the output; it is removed after conversion unless
the trial could not hold every accepted sample (grid collisions, see :mod:`._align`) or it is
to be kept: then it becomes ``<out>.journal.done``. If a
journal is found when recording starts, the previous session ended without conversion: it
is recovered (:func:`recover`) into ``<stem>.recovered-<n><suffix>`` before the new
recording begins.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..._conventions import PLACEMENTS
from ..._version import __version__
from ._align import align_batch, placement_name
from ._csvline import CsvLineParser, CsvUnits
from ._frame import FrameParser
from ._journal import Journal, read_journal
from ._scaling import Ranges
from ._types import Frame, FrameBatch, StreamStats

__all__ = [
    "Recorder",
    "RecordResult",
    "find_ports",
    "format_status",
    "journal_path_for",
    "make_parser",
    "open_port",
    "record",
    "recover",
    "stream",
]


def make_parser(
    mode: str = "binary",
    *,
    ranges: Ranges | Mapping[str, Any] | None = None,
    sensor_ranges: Mapping[Any, Any] | None = None,
    units: CsvUnits | Mapping[str, Any] | None = None,
    placements: Sequence[str] = PLACEMENTS,
    max_line_bytes: int = 256,
) -> FrameParser | CsvLineParser:
    """A decoder for ``mode`` ``"binary"`` (:class:`FrameParser`) or ``"csv"``
    (:class:`CsvLineParser`); dict arguments are accepted (as stored in a journal header)."""
    if mode == "binary":
        r = ranges if isinstance(ranges, Ranges) or ranges is None else Ranges(**ranges)
        per = {
            int(k): v if isinstance(v, Ranges) else Ranges(**v)
            for k, v in (sensor_ranges or {}).items()
        }
        return FrameParser(r, per)
    if mode == "csv":
        u = units if isinstance(units, CsvUnits) or units is None else CsvUnits(**units)
        return CsvLineParser(u, placements, max_line_bytes)
    raise ValueError(f"mode must be 'binary' or 'csv', got {mode!r}")


def journal_path_for(out_path: str | Path) -> Path:
    """The journal path used while recording into ``out_path``: ``<out_path>.journal``."""
    out_path = Path(out_path)
    return out_path.with_name(out_path.name + ".journal")


def _recovered_path(out_path: Path) -> Path:
    name = out_path.name
    suffix = ".csv.gz" if name.endswith(".csv.gz") else out_path.suffix
    stem = name[: len(name) - len(suffix)] if suffix else name
    n = 1
    while True:
        p = out_path.with_name(f"{stem}.recovered-{n}{suffix}")
        if not p.exists():
            return p
        n += 1


def recover(journal_path: str | Path, *, sampling_rate_hz: float | None = None):
    """Rebuild the :class:`~jaxmocap.Trial` of a journal (complete, partial or orphaned).

    The journal's intact blocks are decoded again with the decoder configuration stored in its
    header and aligned as in :func:`~._align.align_batch`. The sidecar's ``serial`` entry holds
    the stream counters and ``journal`` (blocks, bytes, ``bytes_discarded``).

    Args:
        journal_path: the ``.journal`` file.
        sampling_rate_hz: override the grid rate (default: the header's, else estimated).

    Raises:
        ValueError: not a journal, a damaged header, or no samples in it.
    """
    header, data, info = read_journal(journal_path)
    cfg = dict(header["parser"])
    mode = cfg.pop("mode")
    placements = tuple(header.get("placements") or PLACEMENTS)
    if mode == "csv":
        cfg["placements"] = placements
    parser = make_parser(mode, **cfg)
    batch = parser.feed_batch(data)
    if sampling_rate_hz is not None:
        rate = sampling_rate_hz
    else:  # journals written before the rename carry the key "rate_hz"
        rate = header.get("sampling_rate_hz", header.get("rate_hz"))
    meta = dict(header.get("meta") or {})
    meta["serial"] = {
        "mode": mode,
        "decoder": parser.config(),
        "stats": parser.stats.to_dict(),
        "journal": {"path": str(journal_path), **info},
        "started_unix_s": header.get("started_unix_s"),
        "jaxmocap_version": header.get("jaxmocap_version"),
    }
    try:
        return align_batch(batch, placements=placements, sampling_rate_hz=rate, meta=meta)
    except ValueError as err:
        raise ValueError(f"{journal_path}: {err}") from None


class Recorder:
    """Journal incoming bytes durably while decoding them (the core of :func:`record`).

    Use ``open()``, then ``ingest(chunk)`` for every chunk read from the port (returns the
    decoded :class:`FrameBatch`), ``poll()`` when a read returned nothing, and finally
    ``close()``; ``finish(out_path)`` flushes, closes and converts to a trial file.

    Args:
        journal_path: where the journal goes (must not exist).
        parser: a :class:`FrameParser` or :class:`CsvLineParser` (fresh).
        placements: sensor id → placement name (stored in the journal).
        sampling_rate_hz: nominal rate for the grid, or ``None`` to estimate.
        flush_every_frames, flush_interval_s: the flush policy (see the module docstring).
        meta: extra sidecar metadata for the trial.
        clock: monotonic clock (injectable for tests).
    """

    def __init__(
        self,
        journal_path: str | Path,
        parser: FrameParser | CsvLineParser,
        *,
        placements: Sequence[str] = PLACEMENTS,
        sampling_rate_hz: float | None = None,
        flush_every_frames: int = 1000,
        flush_interval_s: float = 0.2,
        meta: Mapping[str, Any] | None = None,
        out_path: str | Path | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        if flush_every_frames < 1:
            raise ValueError(f"flush_every_frames must be >= 1, got {flush_every_frames}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        self.journal_path = Path(journal_path)
        self.parser = parser
        self.placements = tuple(placements)
        self.sampling_rate_hz = sampling_rate_hz
        self.flush_every_frames = int(flush_every_frames)
        self.flush_interval_s = float(flush_interval_s)
        self.meta = dict(meta or {})
        self.out_path = None if out_path is None else str(out_path)
        self.clock = clock
        self._journal: Journal | None = None
        self._pending: list[bytes] = []
        self._pending_frames = 0
        self._last_flush = clock()
        self.started = clock()

    @property
    def stats(self) -> StreamStats:
        return self.parser.stats

    def open(self) -> Recorder:
        self._journal = Journal.create(
            self.journal_path,
            {
                "parser": self.parser.config(),
                "placements": list(self.placements),
                "sampling_rate_hz": self.sampling_rate_hz,
                "out_path": self.out_path,
                "meta": self.meta,
                "started_unix_s": time.time(),
                "jaxmocap_version": __version__,
            },
        )
        self._last_flush = self.started = self.clock()
        return self

    def ingest(self, data: bytes) -> FrameBatch:
        """Journal ``data`` (pending until the next flush) and decode it."""
        if not data:
            self.poll()
            return FrameBatch.empty()
        self._pending.append(bytes(data))
        batch = self.parser.feed_batch(data)
        self._pending_frames += len(batch)
        if self._pending_frames >= self.flush_every_frames:
            self.flush()
        else:
            self.poll()
        return batch

    def poll(self) -> None:
        """Flush if the pending block is older than ``flush_interval_s``."""
        if self._pending and self.clock() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Write the pending bytes as one block and fsync it."""
        if self._journal is None:
            raise ValueError("Recorder.flush: the journal is not open (call open())")
        if self._pending:
            self._journal.append(b"".join(self._pending))
            self._pending.clear()
            self._pending_frames = 0
        self._last_flush = self.clock()

    def close(self) -> None:
        if self._journal is not None:
            self.flush()
            self._journal.close()
            self._journal = None

    def finish(self, out_path: str | Path, *, keep_journal: bool = False):
        """Flush, close, convert the journal into ``out_path``; returns the trial.

        The journal is deleted only after the trial file is written, and only when the trial
        holds every accepted sample (no grid collisions); otherwise, or with ``keep_journal``,
        it is renamed ``<journal>.done`` (``.done-2`` ...: :attr:`journal_path` follows) so
        that it is not taken for an orphan. If conversion fails the journal stays, and the
        error propagates.
        """
        from .. import write_trial

        self.close()
        trial = recover(self.journal_path, sampling_rate_hz=self.sampling_rate_hz)
        write_trial(trial, out_path)
        left_out = sum(trial.meta["serial"].get("collisions", {}).values())
        if not keep_journal and not left_out:
            self.journal_path.unlink()
        else:  # converted: move it out of the way of orphan detection
            done = self.journal_path.with_name(self.journal_path.name + ".done")
            n = 1
            while done.exists():
                n += 1
                done = self.journal_path.with_name(f"{self.journal_path.name}.done-{n}")
            os.replace(self.journal_path, done)
            self.journal_path = done
        return trial


class _Disconnected(Exception):
    pass


class _HoldSignals:
    """Block SIGINT and SIGTERM inside the block; they are delivered when it ends (POSIX)."""

    _SIGNALS = {signal.SIGINT, signal.SIGTERM}

    def __enter__(self):
        if hasattr(signal, "pthread_sigmask"):
            self._old = signal.pthread_sigmask(signal.SIG_BLOCK, self._SIGNALS)
        return self

    def __exit__(self, *exc):
        if hasattr(signal, "pthread_sigmask"):
            signal.pthread_sigmask(signal.SIG_SETMASK, self._old)
        return False


def _read_chunk(port) -> bytes:
    """Whatever the port has: waits up to its timeout for one byte, then takes the rest."""
    try:
        data = port.read(1)
        if data:
            n = port.in_waiting
            if n:
                data += port.read(n)
        return data
    except (OSError, _serial_exception()) as err:
        raise _Disconnected(str(err)) from err


def _serial_exception():
    import serial

    return serial.SerialException


def find_ports(lister: Callable[[], Sequence[Any]] | None = None) -> list[str]:
    """Candidate device names, USB-serial adapters first.

    Args:
        lister: returns port-info objects with a ``device`` attribute (or plain names);
            default ``serial.tools.list_ports.comports`` (which does not list ptys, hence
            injectable for tests and emulators).
    """
    if lister is None:
        from serial.tools import list_ports

        lister = list_ports.comports
    infos = list(lister())
    names = [getattr(i, "device", i) for i in infos]
    usb = [getattr(i, "vid", None) is not None for i in infos]
    return [n for _, n in sorted(zip([not u for u in usb], names), key=lambda x: x[0])]


def open_port(
    port: str | Any,
    *,
    baud: int = 921600,
    read_timeout_s: float = 0.05,
    lister: Callable[[], Sequence[Any]] | None = None,
):
    """Open ``port`` (a device path, a pyserial URL such as ``loop://``, ``"auto"``, or an
    already open serial-like object, returned as is).

    Raises:
        ValueError: ``"auto"`` found no port, or more than one (naming them), or the port
            cannot be opened (naming it and the reason).
    """
    if not isinstance(port, str):
        return port
    import serial

    if port == "auto":
        names = find_ports(lister)
        if len(names) != 1:
            raise ValueError(
                f"--port auto: found {len(names)} serial ports {names}; name one with --port"
            )
        port = names[0]
    try:
        return serial.serial_for_url(port, baudrate=baud, timeout=read_timeout_s)
    except (serial.SerialException, OSError) as err:
        raise ValueError(f"cannot open serial port {port!r}: {err}") from err


def format_status(stats: StreamStats, elapsed_s: float, placements=PLACEMENTS, now=None) -> str:
    """One status line: elapsed, frame rate, drops, CRC errors, per-sensor age and rate."""
    now = time.monotonic() if now is None else now
    rate = stats.frames / elapsed_s if elapsed_s > 0 else 0.0
    parts = [
        f"{elapsed_s:7.1f} s",
        f"{stats.frames} fr",
        f"{rate:7.0f} fr/s",
        f"drop {stats.dropped}",
        f"dup {stats.duplicates}",
        f"crc {stats.crc_errors}",
    ]
    if stats.bad_lines:
        parts.append(f"bad {stats.bad_lines}")
    for s in sorted(stats.sensors):
        h = stats.sensors[s]
        age = now - h.last_host_s
        flag = "" if age < 0.5 else " STALE"
        r = h.frames / elapsed_s if elapsed_s > 0 else 0.0
        parts.append(f"{placement_name(s, placements)} {r:.0f}Hz {age:.1f}s{flag}")
    return " | ".join(parts)


@dataclasses.dataclass
class RecordResult:
    """What :func:`record` did.

    Attributes:
        path: the trial file written (``None`` if nothing was received).
        trial: the trial (``None`` if nothing was received).
        stats: the stream counters.
        reason: why it stopped: ``"duration"``, ``"max_frames"``, ``"interrupted"``,
            ``"disconnected"``, ``"stopped"``.
        recovered: trial files written from an orphaned journal found at start.
        journal_path: the journal (deleted after conversion, or renamed ``.done`` if kept).
    """

    path: Path | None
    trial: Any
    stats: StreamStats
    reason: str
    recovered: list[Path]
    journal_path: Path


def _recover_orphan(journal: Path, out_path: Path, log) -> list[Path]:
    if not journal.exists():
        return []
    from .. import write_trial

    target = _recovered_path(out_path)
    try:
        trial = recover(journal)
    except ValueError as err:
        aside = journal.with_name(journal.name + f".unreadable-{int(time.time())}")
        os.replace(journal, aside)
        log(f"found an orphaned journal that holds no trial ({err}); kept it as {aside}")
        return []
    write_trial(trial, target)
    journal.unlink()
    log(f"recovered an orphaned journal {journal} into {target} ({trial.n_samples} samples)")
    return [target]


def record(
    port: str | Any,
    out_path: str | Path,
    *,
    mode: str = "binary",
    baud: int = 921600,
    sampling_rate_hz: float | None = None,
    ranges: Ranges | None = None,
    sensor_ranges: Mapping[int, Ranges] | None = None,
    units: CsvUnits | None = None,
    placements: Sequence[str] = PLACEMENTS,
    duration_s: float | None = None,
    max_frames: int | None = None,
    flush_every_frames: int = 1000,
    flush_interval_s: float = 0.2,
    read_timeout_s: float = 0.05,
    status: Callable[[str], None] | None = None,
    status_interval_s: float = 0.5,
    keep_journal: bool = False,
    overwrite: bool = False,
    stop: threading.Event | None = None,
    meta: Mapping[str, Any] | None = None,
    lister: Callable[[], Sequence[Any]] | None = None,
    log: Callable[[str], None] | None = None,
) -> RecordResult:
    """Record from a serial port into a ``jaxmocap-trial/1`` file, crash-safely.

    Stops at ``duration_s``, ``max_frames``, Ctrl-C / SIGTERM, a disconnect, or when ``stop``
    is set; then converts the journal (see the module docstring for the guarantee).

    Args:
        port: device path, pyserial URL, ``"auto"``, or an open serial-like object.
        out_path: ``.parquet`` / ``.csv`` trial file to write (its journal is
            ``<out_path>.journal``).
        mode: ``"binary"`` (jaxmocap frames) or ``"csv"`` (text lines).
        sampling_rate_hz: nominal per-sensor rate for the trial grid (estimated when ``None``).
        ranges, sensor_ranges: binary-mode full-scale ranges (default and per sensor id).
        units: CSV-mode column units.
        placements: sensor id → placement name.
        status: called with a status line every ``status_interval_s``.
        keep_journal: keep the journal after conversion.
        overwrite: replace an existing ``out_path`` (default: refuse).
        log: called with messages about recovered journals (default: stderr).

    Raises:
        ValueError: ``out_path`` exists (without ``overwrite``), or bad arguments.
    """
    out_path = Path(out_path)
    log = log or (lambda m: print(f"jaxmocap record: {m}", file=sys.stderr))
    journal = journal_path_for(out_path)
    recovered = _recover_orphan(journal, out_path, log)
    if out_path.exists() and not overwrite:
        raise ValueError(f"{out_path} exists; choose another --out or pass overwrite")
    parser = make_parser(
        mode, ranges=ranges, sensor_ranges=sensor_ranges, units=units, placements=placements
    )
    ser = open_port(port, baud=baud, read_timeout_s=read_timeout_s, lister=lister)
    rec = Recorder(
        journal,
        parser,
        placements=placements,
        sampling_rate_hz=sampling_rate_hz,
        flush_every_frames=flush_every_frames,
        flush_interval_s=flush_interval_s,
        meta=meta,
        out_path=out_path,
    )
    rec.open()
    old_term = None
    hold = contextlib.nullcontext()
    if threading.current_thread() is threading.main_thread():

        def _term(signum, frame):
            raise KeyboardInterrupt

        old_term = signal.signal(signal.SIGTERM, _term)
        hold = _HoldSignals()
    reason = "stopped"
    last_status = time.monotonic()
    try:
        while True:
            if stop is not None and stop.is_set():
                reason = "stopped"
                break
            # Ctrl-C / SIGTERM wait (at most one read timeout) until the bytes of this read
            # are pending in the recorder: an interrupt inside pyserial's read would lose them.
            with hold:
                try:
                    data = _read_chunk(ser)
                except _Disconnected:
                    reason = "disconnected"
                    break
                rec.ingest(data)
            now = time.monotonic()
            if status is not None and now - last_status >= status_interval_s:
                status(format_status(rec.stats, now - rec.started, placements, now))
                last_status = now
            if max_frames is not None and rec.stats.frames >= max_frames:
                reason = "max_frames"
                break
            if duration_s is not None and now - rec.started >= duration_s:
                reason = "duration"
                break
    except KeyboardInterrupt:
        reason = "interrupted"
    finally:
        rec.close()
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        if ser is not port:
            try:
                ser.close()
            except Exception:  # a vanished device may fail to close; the data is safe
                pass
    if status is not None:
        status(format_status(rec.stats, time.monotonic() - rec.started, placements))
    if rec.stats.frames == 0:
        if rec.stats.bytes_in == 0:
            journal.unlink()  # header only: nothing to keep
            log(f"nothing received ({reason})")
        else:  # bytes but no sample (wrong --mode or --baud?): keep them to look at
            log(f"{rec.stats.bytes_in} bytes but no samples ({reason}); journal kept: {journal}")
        return RecordResult(None, None, rec.stats, reason, recovered, journal)
    trial = rec.finish(out_path, keep_journal=keep_journal)
    return RecordResult(out_path, trial, rec.stats, reason, recovered, rec.journal_path)


def stream(
    port: str | Any,
    *,
    mode: str = "binary",
    baud: int = 921600,
    ranges: Ranges | None = None,
    sensor_ranges: Mapping[int, Ranges] | None = None,
    units: CsvUnits | None = None,
    placements: Sequence[str] = PLACEMENTS,
    journal: str | Path | None = None,
    read_timeout_s: float = 0.05,
    on_disconnect: str = "raise",
    parser: FrameParser | CsvLineParser | None = None,
) -> Iterator[Frame]:
    """Yield decoded samples (:class:`Frame`) as they arrive, in arrival order.

    Each frame is one sensor's sample in SI units with its reconstructed device time
    ``time_s``; a live filter groups them per sensor and calls its ``step``. The iterator
    never ends by itself except on a disconnect. With ``journal`` the bytes are also journaled
    (same guarantee as :func:`record`; convert later with :func:`recover`).

    Args:
        on_disconnect: ``"raise"`` (re-raise pyserial's ``SerialException``) or ``"stop"``
            (end the iteration).
        parser: use this decoder (its ``stats`` stay readable by the caller) instead of
            building one from ``mode``/``ranges``/``units``.
    """
    if on_disconnect not in ("raise", "stop"):
        raise ValueError(f"on_disconnect must be 'raise' or 'stop', got {on_disconnect!r}")
    if parser is None:
        parser = make_parser(
            mode, ranges=ranges, sensor_ranges=sensor_ranges, units=units, placements=placements
        )
    ser = open_port(port, baud=baud, read_timeout_s=read_timeout_s)
    rec = None
    if journal is not None:
        rec = Recorder(journal, parser, placements=placements).open()
    try:
        while True:
            try:
                data = _read_chunk(ser)
            except _Disconnected as err:
                if on_disconnect == "raise":
                    raise _serial_exception()(f"serial stream ended: {err}") from err
                return
            batch = rec.ingest(data) if rec is not None else parser.feed_batch(data)
            if len(batch):
                yield from batch.frames()
    finally:
        if rec is not None:
            rec.close()
        if ser is not port:
            try:
                ser.close()
            except Exception:
                pass
