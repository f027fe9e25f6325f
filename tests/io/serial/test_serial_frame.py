"""Binary frame and CSV-line decoders: layout, CRC, resynchronisation, drops, scaling, fuzz."""

from __future__ import annotations

import binascii
import math
import struct

import numpy as np
import pytest

serial_mod = pytest.importorskip("serial")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from jaxmocap.io.serial import (  # noqa: E402
    CsvLineParser,
    CsvUnits,
    FrameParser,
    Ranges,
    crc16_ccitt_false,
    encode_csv_line,
    encode_frame,
    encode_frames,
    parse_ranges,
)
from jaxmocap.io.serial._frame import _crc16_rows  # noqa: E402

G = 9.80665


def _frame(i, sensor=0, t0=0, dt=1000, mag=True, seq0=0):
    """Frame ``i`` of a test stream: raw values encode the index so survivors are identifiable."""
    acc = [i % 1000, -(i % 1000), 2048]
    gyr = [sensor, i % 7, -3]
    return encode_frame(sensor, seq0 + i, t0 + i * dt, acc, gyr, [100, -200, 300] if mag else None)


def _ids(frames):
    """Frame indices recovered from acc x (raw = i at ±16 g)."""
    return [round(f.acc[0] / (G / 2048)) for f in frames]


def _bitwise_crc(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


# --- CRC and layout ---------------------------------------------------------------------------


def test_crc_check_value_and_references():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    rng = np.random.default_rng(0)
    rows = rng.integers(0, 256, (50, 26), dtype=np.uint8)
    vec = _crc16_rows(rows)
    for r, c in zip(rows, vec):
        b = r.tobytes()
        # binascii.crc_hqx is CRC-CCITT with a caller-given init: an independent reference.
        assert int(c) == crc16_ccitt_false(b) == binascii.crc_hqx(b, 0xFFFF) == _bitwise_crc(b)


def test_frame_layout_byte_by_byte():
    f = encode_frame(3, 0x1234, 0x89ABCDEF, [1, -2, 3], [-4, 5, -6], [7, -8, -4096])
    assert len(f) == 30
    assert f[0:2] == b"\xa5\x5a" and f[2] == 25
    assert struct.unpack_from("<H", f, 3)[0] == 0x1234
    assert struct.unpack_from("<I", f, 5)[0] == 0x89ABCDEF
    assert f[9] == 3
    assert struct.unpack_from("<9h", f, 10) == (1, -2, 3, -4, 5, -6, 7, -8, -4096)
    assert struct.unpack_from("<H", f, 28)[0] == binascii.crc_hqx(f[2:28], 0xFFFF)
    f6 = encode_frame(1, 7, 9, [1, 2, 3], [4, 5, 6])
    assert len(f6) == 24 and f6[2] == 19
    assert struct.unpack_from("<H", f6, 22)[0] == binascii.crc_hqx(f6[2:22], 0xFFFF)
    # wrapping inputs are taken modulo their field widths
    w = encode_frame(0, 65536 + 5, (1 << 32) + 9, [0] * 3, [0] * 3, [0] * 3)
    assert struct.unpack_from("<HI", w, 3) == (5, 9)


def test_encode_frames_matches_encode_frame():
    rng = np.random.default_rng(1)
    n = 20
    sid = rng.integers(0, 7, n)
    seq = rng.integers(0, 70000, n)
    t = rng.integers(0, 1 << 33, n)
    raw = rng.integers(-32768, 32768, (n, 9))
    ref = b"".join(
        encode_frame(a, b, c, r[:3], r[3:6], r[6:]) for a, b, c, r in zip(sid, seq, t, raw)
    )
    assert encode_frames(sid, seq, t, raw) == ref


def test_encode_rejects_bad_values():
    with pytest.raises(ValueError, match="int16"):
        encode_frame(0, 0, 0, [40000, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="sensor id"):
        encode_frame(256, 0, 0, [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        encode_frames([0], [0], [0], np.zeros((1, 6), int))


# --- decoding: exactly which samples survive ----------------------------------------------


@pytest.mark.parametrize("chunk", [1, 7, 30, 31, 1000])
def test_roundtrip_any_chunking(chunk):
    data = b"".join(_frame(i) for i in range(40))
    p = FrameParser()
    out = []
    for k in range(0, len(data), chunk):
        out += p.feed(data[k : k + chunk])
    assert _ids(out) == list(range(40))
    assert [f.seq for f in out] == list(range(40))
    np.testing.assert_allclose([f.time_s for f in out], np.arange(40) * 1e-3, atol=1e-12)
    assert p.stats.frames == 40 and p.stats.garbage_bytes == 0 and p.stats.crc_errors == 0


def test_corrupted_bytes_between_frames():
    garbage = b"\x00\xa5\xa5\x5a\x5a\x19\xff" * 3  # includes sync look-alikes
    data = garbage + _frame(0) + garbage + _frame(1) + b"\xa5" + _frame(2)
    p = FrameParser()
    out = p.feed(data)
    assert _ids(out) == [0, 1, 2]
    assert p.stats.garbage_bytes == 2 * len(garbage) + 1


def test_torn_frame_is_dropped_and_next_frame_found():
    frames = [_frame(i) for i in range(6)]
    torn = frames[2][:17]  # the cable glitched: the rest of frame 2 never came
    data = frames[0] + frames[1] + torn + frames[3] + frames[4] + frames[5]
    p = FrameParser()
    out = p.feed(data[:40]) + p.feed(data[40:])
    assert _ids(out) == [0, 1, 3, 4, 5]
    assert p.stats.crc_errors == 1  # the torn header's 30 bytes fail the CRC
    assert p.stats.sensors[0].dropped == 1  # seq 2 missing
    assert p.stats.garbage_bytes == 17


def test_crc_error_rejected_and_counted():
    frames = [bytearray(_frame(i)) for i in range(6)]
    frames[3][12] ^= 0x40  # a flipped bit in acc
    p = FrameParser()
    out = p.feed(b"".join(frames))
    assert _ids(out) == [0, 1, 2, 4, 5]
    assert p.stats.crc_errors == 1
    assert p.stats.dropped == 1


def test_sequence_gap_counts_drops_per_sensor():
    keep = [0, 1, 2, 3, 6, 7, 9]
    data = b"".join(_frame(i, sensor=0) + _frame(i, sensor=1) for i in range(10) if i in keep)
    data += _frame(10, sensor=1)
    p = FrameParser()
    out = p.feed(data)
    assert [(f.sensor, f.seq) for f in out] == [(s, i) for i in keep for s in (0, 1)] + [(1, 10)]
    assert p.stats.sensors[0].dropped == 3 and p.stats.sensors[1].dropped == 3
    assert p.stats.dropped == 6


def test_duplicates_and_stale_frames_discarded():
    f = [_frame(i) for i in range(5)]
    data = f[0] + f[1] + f[1] + f[2] + f[1] + f[3] + f[3] + f[3] + f[4]
    p = FrameParser()
    out = p.feed(data)
    assert _ids(out) == [0, 1, 2, 3, 4]
    h = p.stats.sensors[0]
    assert (h.duplicates, h.stale, h.dropped) == (3, 1, 0)


def test_wraparound_of_sequence_and_timestamp():
    t0 = (1 << 32) - 2500  # timestamps wrap after 3 frames
    data = b"".join(_frame(i, t0=t0, seq0=65533) for i in range(8))
    p = FrameParser()
    out = p.feed(data)
    assert [f.seq for f in out] == [65533, 65534, 65535, 0, 1, 2, 3, 4]
    assert [f.t_us for f in out][:4] == [t0, t0 + 1000, t0 + 2000, 500]
    np.testing.assert_allclose([f.time_s for f in out], np.arange(8) * 1e-3, atol=1e-12)
    assert p.stats.dropped == 0 and p.stats.duplicates == 0


def test_sensors_share_one_clock_across_wrap():
    # sensor 1 starts after the wrap: its first sample is unwrapped against the latest time
    t0 = (1 << 32) - 1500
    data = _frame(0, sensor=0, t0=t0) + _frame(1, sensor=0, t0=t0) + _frame(2, sensor=1, t0=t0)
    out = FrameParser().feed(data)
    np.testing.assert_allclose([f.time_s for f in out], [0.0, 0.001, 0.002], atol=1e-12)


# --- scaling ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "acc_g,raw,expect",
    [(2, 16384, G), (4, 8192, G), (8, -4096, -G), (16, 2048, G), (16, 1024, G / 2)],
)
def test_acc_scaling(acc_g, raw, expect):
    p = FrameParser(Ranges(acc_g=acc_g))
    (f,) = p.feed(encode_frame(0, 0, 0, [raw, 0, 0], [0, 0, 0]))
    assert f.acc[0] == pytest.approx(expect, rel=1e-15)


@pytest.mark.parametrize(
    "dps,raw,expect_dps",
    [(250, 131, 1.0), (500, 655, 10.0), (1000, 328, 10.0), (2000, 164, 10.0), (2000, -1640, -100)],
)
def test_gyr_scaling(dps, raw, expect_dps):
    (f,) = FrameParser(Ranges(gyr_dps=dps)).feed(encode_frame(0, 0, 0, [0] * 3, [0, 0, raw]))
    assert f.gyr[2] == pytest.approx(expect_dps * math.pi / 180, rel=1e-14)


@pytest.mark.parametrize(
    "gauss,raw", [(0.88, 1370), (1.3, 1090), (1.9, 820), (2.5, 660), (4.0, 440), (8.1, 230)]
)
def test_mag_scaling_one_gauss_is_100_ut(gauss, raw):
    (f,) = FrameParser(Ranges(mag_gauss=gauss)).feed(
        encode_frame(0, 0, 0, [0] * 3, [0] * 3, [raw, -raw, 0])
    )
    assert f.mag == pytest.approx((100.0, -100.0, 0.0), rel=1e-14)


def test_per_sensor_ranges_and_overflow_and_six_axis():
    p = FrameParser(Ranges(acc_g=16), {2: Ranges(acc_g=2)})
    data = encode_frame(0, 0, 0, [2048, 0, 0], [0] * 3, [1, 2, -4096])
    data += encode_frame(2, 0, 0, [2048, 0, 0], [0] * 3, [1090, 0, 0])
    data += encode_frame(3, 0, 0, [2048, 0, 0], [0] * 3)
    a, b, c = p.feed(data)
    assert a.acc[0] == pytest.approx(G) and b.acc[0] == pytest.approx(G / 8)
    assert a.mag is None  # HMC5883L overflow marker
    assert b.mag == pytest.approx((100.0, 0.0, 0.0))
    assert c.mag is None  # 6-axis frame
    assert p.stats.sensors[0].mag_invalid == 1 and p.stats.sensors[3].mag_invalid == 1


def test_saturation_counted():
    p = FrameParser()
    p.feed(
        encode_frame(0, 0, 0, [32767, 0, 0], [0, -32768, 0])
        + encode_frame(0, 1, 5, [0] * 3, [0] * 3)
    )
    assert p.stats.sensors[0].saturated == 1


def test_ranges_validation_and_parsing():
    with pytest.raises(ValueError, match="acc_g"):
        Ranges(acc_g=3)
    with pytest.raises(ValueError, match="mag_gauss"):
        Ranges(mag_gauss=1.0)
    base, per = parse_ranges(["acc=8g,gyr=1000dps", "3:mag=8.1Ga", "5:acc=2"])
    assert base == Ranges(acc_g=8, gyr_dps=1000, mag_gauss=1.3)
    assert per[3] == Ranges(acc_g=8, gyr_dps=1000, mag_gauss=8.1)
    assert per[5].acc_g == 2 and per[5].gyr_dps == 1000
    for bad in ["acc8", "foo=1", "x:acc=2", "acc=two"]:
        with pytest.raises(ValueError, match="--ranges"):
            parse_ranges(bad)


# --- fuzz ---------------------------------------------------------------------------------


def _reencode(f, ranges=Ranges()):
    """The wire bytes of a decoded frame (raw counts recovered exactly from the SI values)."""
    sc = ranges.scale()
    raw = [round(v / s) for v, s in zip([*f.acc, *f.gyr, *(f.mag or (0, 0, 0))], sc)]
    return encode_frame(f.sensor, f.seq, f.t_us, raw[:3], raw[3:6], raw[6:] if f.mag else None)


@settings(max_examples=150, deadline=5000, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=3000), st.lists(st.integers(1, 400), min_size=1, max_size=8))
def test_fuzz_random_bytes(data, cuts):
    p = FrameParser()
    out, pos, k = [], 0, 0
    while pos < len(data):
        n = cuts[k % len(cuts)]
        out += p.feed(data[pos : pos + n])
        pos, k = pos + n, k + 1
    for f in out:  # every frame returned is a CRC-valid frame present in the input
        assert _reencode(f) in data
    assert len(p._buf) <= 29  # never holds more than one frame's worth


_ORIGINALS = [
    encode_frame(s, i, 1000 * i + 100 * s, [i, s, 2048], [1, 2, 3], [4, 5, 6] if s % 2 else None)
    for i in range(12)
    for s in range(3)
]
_valid_stream = b"".join(_ORIGINALS)
_ORIGINALS_SET = set(_ORIGINALS)


@settings(max_examples=80, deadline=5000, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["flip", "delete", "insert", "dup"]),
            st.integers(0, len(_valid_stream) - 1),
            st.integers(1, 40),
            st.binary(min_size=1, max_size=40),
        ),
        max_size=10,
    ),
    st.integers(16, 200),
)
def test_fuzz_mutated_valid_stream(mutations, chunk):
    data = bytearray(_valid_stream)
    for kind, pos, n, blob in mutations:
        pos = min(pos, len(data) - 1) if data else 0
        if kind == "flip" and data:
            data[pos] ^= blob[0] or 1
        elif kind == "delete":
            del data[pos : pos + n]
        elif kind == "insert":
            data[pos:pos] = blob
        else:
            data[pos:pos] = data[pos : pos + n]
    data = bytes(data)
    p = FrameParser()
    out = []
    for k in range(0, len(data), chunk):
        out += p.feed(data[k : k + chunk])
    for f in out:
        b = _reencode(f)
        assert b in data
        assert b in _ORIGINALS_SET  # CRC-16 did not let a corrupted frame through
    seen = [(f.sensor, f.seq) for f in out]
    assert len(seen) == len(set(seen))  # duplicates removed
    for s in range(3):  # per-sensor time strictly increasing
        ts = [f.time_s for f in out if f.sensor == s]
        assert all(b > a for a, b in zip(ts, ts[1:]))


def test_single_flips_lose_only_the_hit_frame():
    rng = np.random.default_rng(3)
    frames = [_frame(i) for i in range(30)]
    for _ in range(20):
        hit = int(rng.integers(30))
        b = bytearray(frames[hit])
        b[int(rng.integers(30))] ^= int(rng.integers(1, 256))
        data = b"".join(frames[:hit]) + bytes(b) + b"".join(frames[hit + 1 :])
        out = FrameParser().feed(data)
        assert _ids(out) == [i for i in range(30) if i != hit]


# --- CSV-line mode ------------------------------------------------------------------------


def test_csv_lines_units_header_and_bad_lines():
    p = CsvLineParser(CsvUnits(acc="g", gyr="dps", mag="gauss"))
    text = (
        b"t_ms,sensor,ax,ay,az,gx,gy,gz,mx,my,mz\r\n"
        b"10,0,0,0,1,90,0,0,0.5,0,0\r\n"
        b"11,foot_r,0,0,-1,0,0,180\n"  # 6-axis line, sensor by name
        b"12,0,1,2,3\n"  # wrong field count
        b"13,0,a,0,0,0,0,0,0,0,0\n"  # not a number
        b"14,0,nan,0,0,0,0,0,0,0,0\n"  # not finite
        b"15,9,0,0,0,0,0,0,0,0,0\n"  # sensor 9: accepted (ids are not limited to 7)
        b"15,knee,0,0,0,0,0,0,0,0,0\n" + b"x" * 300 + b"\n"  # unknown name  # too long
        b"16,0,0,0,2,0,0,0,0,0,0"  # torn: no newline yet
    )
    out = p.feed(text)
    assert [(f.sensor, f.t_us) for f in out] == [(0, 10000), (6, 11000), (9, 15000)]
    assert out[0].acc == pytest.approx((0, 0, G))
    assert out[0].gyr == pytest.approx((math.pi / 2, 0, 0))
    assert out[0].mag == pytest.approx((50.0, 0, 0))
    assert out[1].mag is None and out[1].gyr[2] == pytest.approx(math.pi)
    assert p.stats.bad_lines == 5 and p.stats.header_lines == 1
    (f,) = p.feed(b"\n")
    assert f.t_us == 16000 and f.acc[2] == pytest.approx(2 * G)
    np.testing.assert_allclose(f.time_s, 0.006)


def test_csv_duplicates_and_roundtrip_chunking():
    lines = b"".join(
        encode_csv_line(i * 10.0, s, [i, 0, 9.8], [0, 0, 0.1 * s], [20, 0, -40])
        for i in range(20)
        for s in range(2)
    )
    lines += encode_csv_line(190.0, 1, [0, 0, 0], [0, 0, 0])  # duplicate time of sensor 1
    p = CsvLineParser()
    out = []
    for k in range(0, len(lines), 13):
        out += p.feed(lines[k : k + 13])
    assert len(out) == 40 and p.stats.sensors[1].duplicates == 1
    assert [f.acc[0] for f in out if f.sensor == 0] == list(range(20))


@settings(max_examples=100, deadline=5000)
@given(st.binary(max_size=2000))
def test_csv_fuzz_never_crashes(data):
    p = CsvLineParser()
    for f in p.feed(data) + p.feed(b"\n"):
        assert all(math.isfinite(v) for v in f.acc + f.gyr)
    assert len(p._buf) <= 256


def test_csv_units_validation():
    with pytest.raises(ValueError, match="acc"):
        CsvUnits(acc="ft/s2")
    assert CsvUnits.parse("acc=g,gyr=dps") == CsvUnits("g", "dps", "uT")
    with pytest.raises(ValueError, match="--units"):
        CsvUnits.parse("speed=1")
