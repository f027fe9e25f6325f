"""Crash-safe recording over real pseudo-terminals and ``loop://``: exactly which samples survive
garbage, torn frames, CRC errors, gaps, duplicates, an unplug, Ctrl-C and ``kill -9``."""

from __future__ import annotations

import itertools
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

serial = pytest.importorskip("serial")

from jaxmocap import cli  # noqa: E402
from jaxmocap.io import read_trial  # noqa: E402
from jaxmocap.io.serial import (  # noqa: E402
    Emulator,
    FrameParser,
    PtyPort,
    Ranges,
    Recorder,
    align_batch,
    encode_frame,
    encode_frames,
    find_ports,
    journal_path_for,
    open_port,
    read_journal,
    record,
    recover,
    stream,
    synthetic_source,
)
from jaxmocap.io.serial._journal import Journal  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
G = 9.80665
LSB = G / 2048  # m/s² per count at ±16 g


def _frame(i, sensor=0, dt_us=10_000, offset_us=0, mag=True):
    """Sample ``i`` of ``sensor`` at 100 Hz; acc x carries ``i`` so survivors are identifiable."""
    return encode_frame(
        sensor,
        i,
        i * dt_us + offset_us,
        [i, sensor, 2048],
        [0, 0, 0],
        [10, 20, 30] if mag else None,
    )


def _ids(values):
    return [int(round(v / LSB)) for v in np.asarray(list(values))]


def _wait(cond, timeout=30.0, what="condition"):
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def _journal_frames(path):
    _, data, _ = read_journal(path)
    return FrameParser().feed(data)


# SIGINT is restored first: a child inherits an ignored SIGINT (a shell without job control
# starts background commands so) and a blocked one (the signal mask of the thread that spawned
# it); in a full cold suite run the Ctrl-C test hung on one of these for 180 s, alone it passes
_RECORDER = (
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT}); "
    "from jaxmocap.io.serial import record; "
    "show = (lambda line: print(line, file=sys.stderr, flush=True)) if sys.argv[3:] else None; "
    "r = record(sys.argv[1], sys.argv[2], sampling_rate_hz=100.0, flush_every_frames=10, "
    "flush_interval_s=1000.0, status=show, status_interval_s=0.0); "
    "print(r.reason, r.stats.frames)"
)


def _wait_status(proc, n_frames, timeout=60.0):
    """Read the recorder's status lines until one reports ``n_frames`` decoded frames."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stderr.readline()
        if not line:
            raise AssertionError(f"recorder exited early (rc={proc.poll()})")
        if f" {n_frames} fr |" in line:
            return
    raise AssertionError(f"recorder never reported {n_frames} frames")


@pytest.fixture(scope="module", autouse=True)
def procs(tmp_path_factory):
    """Two recorder processes and an import probe, started together when the module starts
    (autouse): their imports (seconds each on a loaded machine) overlap with each other and
    with the in-process tests instead of adding up."""
    d = tmp_path_factory.mktemp("procs")
    ptys = {k: PtyPort() for k in ("kill", "int")}
    out = {"kill": d / "k.parquet", "int": d / "c.parquet"}
    pipes = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    started = {
        k: subprocess.Popen(
            [sys.executable, "-c", _RECORDER, ptys[k].name, str(out[k])]
            + (["status"] if k == "int" else []),
            **pipes,
        )
        for k in ptys
    }
    probe = "import sys, jaxmocap, jaxmocap.io; print('serial' in sys.modules)"
    started["probe"] = subprocess.Popen([sys.executable, "-c", probe], **pipes)
    yield {"ptys": ptys, "out": out, "proc": started, "dir": d}
    for pr in started.values():
        if pr.poll() is None:
            pr.kill()
            pr.wait(30)
    for pty in ptys.values():
        pty.close()


# --- journal ------------------------------------------------------------------------------


def test_journal_blocks_survive_torn_tail_and_damage(tmp_path):
    j = Journal.create(tmp_path / "a.journal", {"parser": {"mode": "binary"}})
    for k in range(4):
        j.append(bytes([k]) * (10 + k))
    j.close()
    header, data, info = read_journal(tmp_path / "a.journal")
    assert header["format"] == "jaxmocap-journal/1"
    assert data == b"".join(bytes([k]) * (10 + k) for k in range(4)) and info["blocks"] == 4
    raw = (tmp_path / "a.journal").read_bytes()
    (tmp_path / "torn.journal").write_bytes(raw[:-5])  # crash in the middle of the last write
    _, data, info = read_journal(tmp_path / "torn.journal")
    assert data == b"".join(bytes([k]) * (10 + k) for k in range(3))
    assert info["bytes_discarded"] == 18 + 13 - 5
    bad = bytearray(raw)
    bad[-13 - 18 - 12] ^= 0xFF  # a byte of block 2's data
    (tmp_path / "bad.journal").write_bytes(bytes(bad))
    _, data, info = read_journal(tmp_path / "bad.journal")
    assert data == bytes([0]) * 10 + bytes([1]) * 11 + bytes([3]) * 13
    with pytest.raises(FileExistsError):
        Journal.create(tmp_path / "a.journal", {})
    (tmp_path / "x.journal").write_bytes(b"hello")
    with pytest.raises(ValueError, match="not a jaxmocap journal"):
        read_journal(tmp_path / "x.journal")
    (tmp_path / "empty.journal").write_bytes(b"")
    with pytest.raises(ValueError, match="empty journal.*no sensor data"):
        read_journal(tmp_path / "empty.journal")


def test_journal_appears_with_its_whole_header(tmp_path, monkeypatch):
    """A reader polling for the journal never finds it without its header (the race CI met)."""
    import os

    seen = []
    real_link = os.link

    def spy_link(src, dst, *a, **k):
        seen.append(Path(dst).exists())  # the journal must not exist before the link
        real_link(src, dst, *a, **k)
        seen.append(read_journal(dst)[0]["rate"])

    monkeypatch.setattr(os, "link", spy_link)
    j = Journal.create(tmp_path / "b.journal", {"rate": 100})
    j.append(b"abc")
    j.close()
    assert seen == [False, 100]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.journal"]  # no temporary left
    assert read_journal(tmp_path / "b.journal")[1] == b"abc"


def test_flush_policy_exactly(tmp_path):
    now = [0.0]
    rec = Recorder(
        tmp_path / "r.journal",
        FrameParser(),
        flush_every_frames=5,
        flush_interval_s=1.0,
        clock=lambda: now[0],
    ).open()
    rec.ingest(b"".join(_frame(i) for i in range(3)))
    assert _journal_frames(rec.journal_path) == []  # pending, below both thresholds
    rec.ingest(b"".join(_frame(i) for i in range(3, 5)))
    assert len(_journal_frames(rec.journal_path)) == 5  # 5 frames -> flushed
    rec.ingest(_frame(5))
    now[0] = 0.99
    rec.poll()
    assert len(_journal_frames(rec.journal_path)) == 5
    now[0] = 1.0
    rec.ingest(b"")  # a read that timed out: the interval check still runs
    assert _ids(f.acc[0] for f in _journal_frames(rec.journal_path)) == list(range(6))
    rec.close()


# --- alignment ----------------------------------------------------------------------------


def test_align_gap_stagger_and_held_values(tmp_path):
    p = FrameParser()
    data = b"".join(
        (_frame(i, 0) if i not in (4, 5) else b"") + _frame(i, 1, offset_us=3000) for i in range(10)
    )
    trial = align_batch(p.feed_batch(data), meta={"serial": {"x": 1}})
    assert trial.n_samples == 10
    np.testing.assert_allclose(np.asarray(trial.time_s), np.arange(10) * 0.01, atol=1e-12)
    m = np.asarray(trial.mask["pelvis"])
    assert m.tolist() == [i not in (4, 5) for i in range(10)]
    assert np.asarray(trial.mask["thigh_l"]).all()
    assert _ids(np.asarray(trial.sensors["pelvis"].acc)[:, 0]) == [0, 1, 2, 3, 3, 3, 6, 7, 8, 9]
    assert _ids(np.asarray(trial.sensors["thigh_l"].acc)[:, 0]) == list(range(10))
    meta = trial.meta
    assert meta["sampling_rate_hz"] == pytest.approx(100.0)
    assert meta["serial"]["missing"] == {"pelvis": 2, "thigh_l": 0}
    assert meta["serial"]["sensor_offset_s"]["thigh_l"] == pytest.approx(0.003, abs=1e-9)
    assert meta["serial"]["x"] == 1


def test_align_collisions_mag_held_and_bad_time():
    p = FrameParser()
    data = b""
    for i in range(10):
        t = 56_000 if i == 5 else i * 10_000  # sample 5 is 6 ms late: jitter > half a period
        mag = [1, 1, -4096] if i == 2 else [10, 20, 30]  # HMC5883L overflow at sample 2
        data += encode_frame(0, i, t, [i, 0, 0], [0] * 3, mag)
    trial = align_batch(p.feed_batch(data), sampling_rate_hz=100.0)
    # sample 5 lands in slot 6, before sample 6: the first is kept, the second counted
    assert trial.meta["serial"]["collisions"] == {"pelvis": 1}
    assert trial.meta["serial"]["missing"] == {"pelvis": 1}
    assert np.asarray(trial.mask["pelvis"]).tolist() == [i != 5 for i in range(10)]
    assert _ids(np.asarray(trial.sensors["pelvis"].acc)[:, 0]) == [0, 1, 2, 3, 4, 4, 5, 7, 8, 9]
    assert trial.meta["serial"]["mag_held"] == {"pelvis": [[2, 3]]}
    mag = np.asarray(trial.sensors["pelvis"].mag)
    np.testing.assert_array_equal(mag[2], mag[1])
    p = FrameParser()
    bad = _frame(0) + _frame(1) + encode_frame(0, 2, 10**9, [0] * 3, [0] * 3)
    with pytest.raises(ValueError, match="jumps by"):
        align_batch(p.feed_batch(bad), sampling_rate_hz=100.0)
    with pytest.raises(ValueError, match="no samples"):
        align_batch(FrameParser().feed_batch(b""))


def test_every_kind_of_trouble_survivors_in_written_trial(tmp_path):
    """Garbage, a torn frame, a CRC error, a gap and duplicates, through journal and file."""
    f = [_frame(i) for i in range(12)]
    crc_bad = bytearray(f[5])
    crc_bad[11] ^= 1
    stream_bytes = (
        b"\x00\xffnoise"
        + f[0]
        + f[1]
        + f[2][:9]  # torn: frame 2 lost
        + f[3]
        + f[4]
        + bytes(crc_bad)  # CRC error: frame 5 lost
        + f[6]
        + f[6]  # duplicate
        + f[9]  # gap: 7 and 8 never sent
        + f[9]
        + f[10]
        + b"\xa5\x5a"
        + f[11]
    )
    out = tmp_path / "t.parquet"
    rec = Recorder(
        journal_path_for(out), FrameParser(), sampling_rate_hz=100.0, flush_every_frames=3
    )
    rec.open()
    for k in range(0, len(stream_bytes), 23):
        rec.ingest(stream_bytes[k : k + 23])
    rec.finish(out)
    assert not journal_path_for(out).exists()
    trial = read_trial(out)
    alive = [0, 1, 3, 4, 6, 9, 10, 11]
    assert np.asarray(trial.mask["pelvis"]).tolist() == [i in alive for i in range(12)]
    acc = np.asarray(trial.sensors["pelvis"].acc)
    assert _ids(acc[np.asarray(trial.mask["pelvis"]), 0]) == alive
    st = trial.meta["serial"]["stats"]
    assert (st["crc_errors"], st["dropped"], st["duplicates"]) == (2, 4, 2)
    # torn frame 2 also fails its CRC (its 30 bytes run into frame 3): 2 CRC errors


# --- real pseudo-terminals ----------------------------------------------------------------


def _record_in_thread(port, out, **kw):
    box = {}

    def run():
        box["res"] = record(port, out, **kw)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th, box


def test_unplug_mid_stream_keeps_everything_read(tmp_path):
    out = tmp_path / "u.parquet"
    with PtyPort() as pty:
        lines = []
        th, box = _record_in_thread(
            pty.name,
            out,
            sampling_rate_hz=100.0,
            flush_interval_s=10.0,
            status=lines.append,
            status_interval_s=0.0,
        )
        _wait(journal_path_for(out).exists, what="recorder start")
        for i in range(50):
            pty.write(_frame(i, 0) + _frame(i, 3))
        pty.write(_frame(50, 0)[:12])  # torn by the unplug
        _wait(lambda: any(" 100 fr |" in x for x in lines[-3:]), what="100 frames decoded")
        assert pty.drain(10.0)
        pty.unplug()  # the cable is pulled: pyserial raises SerialException
        th.join(30)
    res = box["res"]
    assert res.reason == "disconnected"
    assert list(res.trial.placements) == ["pelvis", "foot_l"]
    for p in ("pelvis", "foot_l"):
        assert np.asarray(res.trial.mask[p]).all()
        assert _ids(np.asarray(res.trial.sensors[p].acc)[:, 0]) == list(range(50))
    back = read_trial(out)
    np.testing.assert_array_equal(
        np.asarray(back.sensors["foot_l"].acc), np.asarray(res.trial.sensors["foot_l"].acc)
    )


def test_kill9_loses_only_the_unflushed_block_and_next_start_recovers(procs):
    pty, out, proc = procs["ptys"]["kill"], procs["out"]["kill"], procs["proc"]["kill"]
    journal = journal_path_for(out)
    try:
        _wait(journal.exists, 90, "recorder subprocess start")
        for k in (10, 20):  # exactly flush_every_frames each time, however the reads split
            pty.write(b"".join(_frame(i) for i in range(k - 10, k)))
            _wait(lambda k=k: len(_journal_frames(journal)) == k, 30, f"{k} frames on disk")
        pty.write(b"".join(_frame(i) for i in range(20, 25)))  # < flush_every_frames
        assert pty.drain(10.0)  # the recorder has (very likely) read them: they are pending
        time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists() and journal.exists()
    trial = recover(journal)
    assert np.asarray(trial.mask["pelvis"]).all()
    # exactly the flushed block survives; the 5 pending frames were the at-most-one-block loss
    assert _ids(np.asarray(trial.sensors["pelvis"].acc)[:, 0]) == list(range(20))
    assert trial.meta["serial"]["journal"]["bytes_discarded"] == 0
    # the next `record` into the same path recovers the orphan first
    logs = []
    res = record("loop://", out, stop=_set_event(), log=logs.append)
    assert res.recovered == [out.with_name("k.recovered-1.parquet")]
    assert "orphaned journal" in logs[0]
    back = read_trial(res.recovered[0])
    assert _ids(np.asarray(back.sensors["pelvis"].acc)[:, 0]) == list(range(20))
    assert res.trial is None and res.reason == "stopped"
    assert not journal.exists()


def _set_event():
    e = threading.Event()
    e.set()
    return e


def test_ctrl_c_flushes_and_converts(procs):
    pty, out, proc = procs["ptys"]["int"], procs["out"]["int"], procs["proc"]["int"]
    try:
        _wait(journal_path_for(out).exists, 90, "recorder subprocess start")
        pty.write(b"".join(_frame(i) + _frame(i, 6) for i in range(25)))
        _wait_status(proc, 50)  # all 50 decoded (flush_every_frames=10: up to 9 pending)
    finally:
        proc.send_signal(signal.SIGINT)
        # the flush and conversion after SIGINT: generous, the CI host may be loaded
        stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 0, stderr
    assert stdout.split() == ["interrupted", "50"]  # none of the 50 pending frames lost
    assert not journal_path_for(out).exists()
    trial = read_trial(out)
    for p in ("pelvis", "foot_r"):
        assert _ids(np.asarray(trial.sensors[p].acc)[:, 0]) == list(range(25))


def test_cli_emulate_synthetic_then_record(tmp_path, capsys):
    """``jaxmocap emulate --synthetic`` (in a thread) → ``jaxmocap record`` from its pty."""
    out, port_file = tmp_path / "e.parquet", tmp_path / "port.txt"
    emu_argv = ["emulate", "--synthetic", "--sensors", "3", "--sampling-rate-hz", "50"]
    emu_argv += ["--duration-s", "1", "--stagger", "0.3", "--wait-s", "0.5"]
    emu_argv += ["--port-file", str(port_file), "--max-lag-s", "60"]  # never skip, loaded CI
    box = {}
    th = threading.Thread(target=lambda: box.update(rc=cli.main(emu_argv)), daemon=True)
    th.start()
    _wait(port_file.exists, what="emulator port")
    port = port_file.read_text().strip()
    assert port.startswith("/dev/")
    argv = [
        "record",
        "--port",
        port,
        "--out",
        str(out),
        "--sampling-rate-hz",
        "50",
        "--keep-journal",
    ]
    rc = cli.main(argv)  # ends when the emulator is done and closes its pty (an unplug)
    th.join(30)
    assert rc == 0 and box["rc"] == 0
    captured = capsys.readouterr()
    assert port in captured.out and '"reason": "disconnected"' in captured.out
    assert "fr/s" in captured.err and "jaxmocap emulate: sent 150 frames" in captured.err
    trial = read_trial(out)
    assert list(trial.placements) == ["pelvis", "thigh_l", "shank_l"] and trial.n_samples == 50
    for p in trial.placements:
        assert np.asarray(trial.mask[p]).all()
    offs = trial.meta["serial"]["sensor_offset_s"]
    assert offs["shank_l"] - offs["pelvis"] == pytest.approx(0.3 * 2 / 3 / 50, abs=2e-6)
    # every decoded sample equals the synthetic source at its sequence number, to quantisation
    src = synthetic_source(50.0, 1.0, 3)
    r = Ranges()
    assert not journal_path_for(out).exists()  # kept, but not as an orphan
    frames = _journal_frames(out.with_name("e.parquet.journal.done"))
    assert sorted((f.sensor, f.seq) for f in frames) == [
        (s, i) for s in range(3) for i in range(50)
    ]
    for f in frames:
        np.testing.assert_allclose(f.gyr, src.gyr[f.sensor, f.seq], atol=r.gyr_rad_s_per_lsb / 2)
        np.testing.assert_allclose(f.mag, src.mag[f.sensor, f.seq], atol=r.mag_ut_per_lsb / 2)
        np.testing.assert_allclose(f.acc, src.acc[f.sensor, f.seq], atol=r.acc_m_s2_per_lsb / 2)


# --- loop:// ------------------------------------------------------------------------------


def test_stream_over_loop_url_with_journal(tmp_path):
    port = serial.serial_for_url("loop://", timeout=0.05)
    data = b"".join(_frame(i, s, mag=False) for i in range(30) for s in range(2))
    port.write(data[:4000])  # loop:// holds 4096 bytes without a reader
    frames = []
    it = stream(port, journal=tmp_path / "s.journal")
    for f in it:
        frames.append(f)
        if len(frames) == 10:
            port.write(data[4000:])
        if len(frames) == 60:
            break
    it.close()  # closes and flushes the journal
    assert [(f.sensor, f.seq) for f in frames] == [(s, i) for i in range(30) for s in range(2)]
    assert all(f.mag is None for f in frames)
    np.testing.assert_allclose([f.time_s for f in frames[::2]], np.arange(30) * 0.01, atol=1e-12)
    trial = recover(tmp_path / "s.journal")
    assert trial.sensors["pelvis"].mag is None and trial.n_samples == 30


def test_record_over_loop_max_frames_and_refuses_existing_out(tmp_path):
    port = serial.serial_for_url("loop://", timeout=0.05)
    port.write(b"".join(_frame(i) for i in range(40)))
    out = tmp_path / "l.csv"
    res = record(port, out, max_frames=40, sampling_rate_hz=100.0)
    assert res.reason == "max_frames" and res.trial.n_samples == 40
    assert read_trial(out).n_samples == 40
    with pytest.raises(ValueError, match="exists"):
        record(port, out, max_frames=1)


def test_port_discovery_is_injectable():
    class Info:
        def __init__(self, device, vid=None):
            self.device, self.vid = device, vid

    assert find_ports(lambda: [Info("/dev/ttyS0"), Info("/dev/ttyUSB0", 0x10C4)]) == [
        "/dev/ttyUSB0",
        "/dev/ttyS0",
    ]
    with PtyPort() as pty:
        ser = open_port("auto", lister=lambda: [pty.name])
        assert ser.port == pty.name
        ser.close()
    with pytest.raises(ValueError, match="found 0 serial ports"):
        open_port("auto", lister=lambda: [])
    with pytest.raises(ValueError, match="found 2"):
        open_port("auto", lister=lambda: ["/dev/a", "/dev/b"])
    with pytest.raises(ValueError, match="cannot open serial port '/dev/nonexistent-tty'"):
        open_port("/dev/nonexistent-tty")


# --- emulator and CLI ---------------------------------------------------------------------


def test_csv_mode_through_pty_with_emulator_and_wrap(tmp_path):
    out = tmp_path / "c.parquet"
    src = synthetic_source(100.0, 0.5, 2)
    emu = Emulator(src, 100.0, mode="csv", t0_us=(1 << 32) * 1000 - 200_000)  # millis() wraps
    with PtyPort() as pty:
        lines = []
        th, box = _record_in_thread(
            pty.name,
            out,
            mode="csv",
            sampling_rate_hz=100.0,
            status=lines.append,
            status_interval_s=0.0,
        )
        _wait(journal_path_for(out).exists, what="recorder start")
        emu.run(pty.write, realtime=False)
        _wait(lambda: any(" 100 fr |" in x for x in lines[-3:]), what="100 lines decoded")
        assert pty.drain(10.0)
        pty.unplug()
        th.join(30)
    trial = box["res"].trial
    assert trial.n_samples == 50
    np.testing.assert_allclose(np.asarray(trial.time_s), np.arange(50) * 0.01, atol=1e-9)
    np.testing.assert_allclose(np.asarray(trial.sensors["thigh_l"].gyr), src.gyr[1], rtol=1e-5)


def test_emulator_corruption_counts_match_decoder():
    src = synthetic_source(100.0, 1.0, 7)
    emu = Emulator(src, 100.0, corrupt_prob=0.05, seed=4)
    data = emu.ticks(0, 100)
    p = FrameParser()
    frames = p.feed(data)
    assert emu.frames_sent == 700 and emu.frames_corrupted > 10
    assert len(frames) == 700 - emu.frames_corrupted
    assert p.stats.dropped == emu.frames_corrupted - sum(
        1 for s in range(7) if (s, 99) not in {(f.sensor, f.seq) for f in frames}
    )
    # a hit in the sync or length bytes leaves no candidate header; all 30 bytes are garbage
    assert 0 < p.stats.crc_errors <= emu.frames_corrupted
    assert p.stats.garbage_bytes == 30 * emu.frames_corrupted


def test_stream_raises_on_unplug():
    with PtyPort() as pty:
        ser = serial.Serial(pty.name, timeout=0.05)
        pty.write(_frame(0))
        it = stream(ser)
        assert next(it).seq == 0
        pty.unplug()
        with pytest.raises(serial.SerialException):
            list(itertools.islice(it, 5))
    with PtyPort() as pty:
        ser = serial.Serial(pty.name, timeout=0.05)
        pty.unplug()
        assert list(stream(ser, on_disconnect="stop")) == []


def test_recorder_rejects_bad_policy(tmp_path):
    with pytest.raises(ValueError, match="flush_every_frames"):
        Recorder(tmp_path / "x", FrameParser(), flush_every_frames=0)
    with pytest.raises(ValueError, match="mode"):
        record("loop://", tmp_path / "y.parquet", mode="morse", stop=_set_event())


def test_no_pyserial_import_from_top_level(procs):
    out, err = procs["proc"]["probe"].communicate(timeout=90)
    assert out.strip() == "False", err  # jaxmocap.io.serial is an optional extra


def test_trial_source_roundtrip_mixed_sensors_and_mask():
    from jaxmocap import Trial
    from jaxmocap.io.serial import trial_source

    rng = np.random.default_rng(5)
    n = 40
    sensors = {
        "pelvis": {"acc": rng.normal(0, 5, (n, 3)), "gyr": rng.normal(0, 2, (n, 3))},
        "foot_r": {"acc": rng.normal(0, 5, (n, 3)), "gyr": rng.normal(0, 2, (n, 3))},
    }
    sensors["pelvis"]["mag"] = rng.normal(0, 30, (n, 3))
    mask = {"foot_r": np.arange(n) != 7}
    trial = Trial.from_arrays(np.arange(n) / 100.0, sensors, mask=mask)
    emu = Emulator(trial_source(trial), 100.0)
    back = align_batch(FrameParser().feed_batch(emu.ticks(0, n)), sampling_rate_hz=100.0)
    r = Ranges()
    assert back.sensors["foot_r"].mag is None
    assert np.asarray(back.mask["foot_r"]).tolist() == mask["foot_r"].tolist()
    for p, tol in (("acc", r.acc_m_s2_per_lsb), ("gyr", r.gyr_rad_s_per_lsb)):
        for name in ("pelvis", "foot_r"):
            got = np.asarray(getattr(back.sensors[name], p))
            want = sensors[name][p]
            keep = np.asarray(back.mask[name])
            np.testing.assert_allclose(got[keep], want[keep], atol=tol / 2 + 1e-12)
    np.testing.assert_allclose(
        np.asarray(back.sensors["pelvis"].mag), sensors["pelvis"]["mag"], atol=r.mag_ut_per_lsb / 2
    )


def test_cli_argument_errors_are_loud(tmp_path, capsys):
    out = str(tmp_path / "x.parquet")
    assert (
        cli.main(
            ["record", "--port", "loop://", "--out", out, "--mode", "csv", "--ranges", "acc=8"]
        )
        == 2
    )
    assert cli.main(["record", "--port", "loop://", "--out", out, "--ranges", "acc=3"]) == 2
    assert cli.main(["record", "--out", out]) == 2
    assert cli.main(["emulate"]) == 2
    err = capsys.readouterr().err
    assert "--ranges applies to --mode binary" in err and "acc_g=3.0" in err
    assert "--port and --out are required" in err and "TRIAL file or --synthetic" in err


def test_unreadable_orphan_is_set_aside_not_deleted(tmp_path):
    out = tmp_path / "o.parquet"
    journal_path_for(out).write_bytes(b"JMXJRNL1\xff\xff")  # a header torn by a crash
    logs = []
    res = record("loop://", out, stop=_set_event(), log=logs.append)
    aside = list(tmp_path.glob("o.parquet.journal.unreadable-*"))
    assert len(aside) == 1 and aside[0].read_bytes() == b"JMXJRNL1\xff\xff"
    assert res.recovered == [] and "holds no trial" in logs[0]
    assert not journal_path_for(out).exists()


def test_rate_mismatch_warns_and_device_rate_is_used_by_default():
    data = b"".join(encode_frame(0, i, i * 9950, [i, 0, 0], [0] * 3) for i in range(400))
    forced = align_batch(
        FrameParser().feed_batch(data), sampling_rate_hz=100.0
    )  # device runs 0.5 % fast
    meta = forced.meta["serial"]
    assert meta["collisions"]["pelvis"] == 2 and len(meta["warnings"]) == 2
    assert "device timestamps say 100.503 Hz" in meta["warnings"][0]
    auto = align_batch(FrameParser().feed_batch(data))
    assert auto.meta["sampling_rate_hz"] == pytest.approx(1e6 / 9950, rel=1e-9)
    assert auto.meta["serial"]["warnings"] == [] and auto.n_samples == 400
    assert np.asarray(auto.mask["pelvis"]).all()
    assert _ids(np.asarray(auto.sensors["pelvis"].acc)[:, 0]) == list(range(400))


def test_journal_kept_when_trial_leaves_samples_out(tmp_path):
    out = tmp_path / "j.parquet"
    rec = Recorder(journal_path_for(out), FrameParser(), sampling_rate_hz=100.0).open()
    rec.ingest(b"".join(encode_frame(0, i, i * 9950, [i, 0, 0], [0] * 3) for i in range(400)))
    trial = rec.finish(out)
    assert trial.meta["serial"]["collisions"]["pelvis"] == 2
    assert not journal_path_for(out).exists()  # not an orphan: it was converted
    assert rec.journal_path == out.with_name("j.parquet.journal.done")
    assert len(_journal_frames(rec.journal_path)) == 400  # the 2 left out are still on disk


def test_emulator_skips_ticks_when_the_link_stalls_like_a_device():
    emu = Emulator(synthetic_source(200.0, 1.0, 1), 200.0)
    chunks = []

    def write(data):
        if not chunks:
            time.sleep(0.4)  # nobody reads: the first write blocks past max_lag_s
        chunks.append(data)

    ticks = emu.run(write, duration_s=0.6, max_lag_s=0.25)
    assert ticks == 120 and emu.ticks_skipped >= 40
    p = FrameParser()
    frames = p.feed(b"".join(chunks))
    assert len(frames) == emu.frames_sent == 120 - emu.ticks_skipped
    trailing = 119 - frames[-1].seq  # ticks skipped at the very end leave no gap behind them
    assert p.stats.dropped + trailing == emu.ticks_skipped  # the reader sees stalls as drops


def test_pty_drops_instead_of_blocking_when_nobody_reads():
    with PtyPort(drop_when_full=True) as pty:
        t = time.monotonic()
        pty.write(b"\x00" * 1_000_000)  # far more than the pty buffer holds
        assert time.monotonic() - t < 5.0
        assert 0 < pty.bytes_dropped < 1_000_000
        # (how much the reader side reports pending via TIOCINQ depends on the kernel's line
        # discipline and on timing under load, so it is not asserted)


def test_rate_estimate_follows_a_fractional_microsecond_period_without_drift():
    # a unit sampling every 1000.4 µs on average: intervals 1000, 1001, 1000, 1000, 1001 µs,
    # with samples dropped; the median interval (1000 µs) as the period would leave 8 empty
    # slots (phantom drops) in 20 s
    steps = np.tile([1000, 1001, 1000, 1000, 1001], 4000)
    t = np.concatenate([[0], np.cumsum(steps)])
    keep = np.ones(t.size, bool)
    keep[[100, 5000, 5001, 15000]] = False
    idx = np.flatnonzero(keep)
    raw = np.zeros((idx.size, 9), np.int64)
    raw[:, 0] = idx % 1000
    data = encode_frames(np.zeros(idx.size, int), idx, t[idx], raw)
    trial = align_batch(FrameParser().feed_batch(data))
    assert trial.meta["sampling_rate_hz"] == pytest.approx(1e6 / 1000.4, rel=1e-6)
    assert trial.meta["serial"]["collisions"] == {"pelvis": 0}
    assert np.asarray(trial.mask["pelvis"]).tolist() == keep.tolist()
    median_grid = align_batch(FrameParser().feed_batch(data), sampling_rate_hz=1000.0)
    assert median_grid.meta["serial"]["missing"]["pelvis"] == 4 + 8
    assert "8.0 periods over the recording" in median_grid.meta["serial"]["warnings"][0]


@pytest.mark.parametrize("key", ["sampling_rate_hz", "rate_hz"])
def test_recover_reads_the_header_rate_under_its_name_and_the_pre_rename_key(tmp_path, key):
    """Journals written before the rename to ``sampling_rate_hz`` keep their grid rate."""
    data = b"".join(encode_frame(0, i, i * 9950, [i, 0, 0], [0] * 3) for i in range(50))
    j = Journal.create(tmp_path / "old.journal", {"parser": FrameParser().config(), key: 100.0})
    j.append(data)
    j.close()
    trial = recover(tmp_path / "old.journal")
    assert trial.meta["sampling_rate_hz"] == 100.0  # the header's, not the device's 100.5 Hz
    assert recover(tmp_path / "old.journal").n_samples == trial.n_samples


def test_cli_rate_option_keeps_its_old_spelling():
    """``--rate-hz`` (before the rename) parses to the same option as ``--sampling-rate-hz``."""
    parser = cli.build_parser()
    for cmd in (["simulate"], ["emulate", "--synthetic"], ["demo"]):
        new = parser.parse_args([*cmd, "--sampling-rate-hz", "40"])
        old = parser.parse_args([*cmd, "--rate-hz", "40"])
        assert new.sampling_rate_hz == old.sampling_rate_hz == 40.0
