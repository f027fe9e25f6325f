"""The live path feeds the very same orientation ``step`` as the offline run: same result."""

from __future__ import annotations

import numpy as np
import pytest

serial = pytest.importorskip("serial")

import equinox as eqx  # noqa: E402

from jaxmocap import orientation  # noqa: E402
from jaxmocap.io.serial import (  # noqa: E402
    Emulator,
    FrameParser,
    align_batch,
    live_samples,
    stream,
    synthetic_source,
)


def test_live_stream_step_equals_offline_run():
    rate = 20.0
    src = synthetic_source(rate, 3.0, 2)  # still 2 s, then turning
    data = Emulator(src, rate).ticks(0, src.n_samples)
    assert len(data) < 4096  # loop:// holds 4096 bytes without a reader
    port = serial.serial_for_url("loop://", timeout=0.05)
    port.write(data)
    cfg = orientation.MadgwickConfig(beta=0.1)
    step = eqx.filter_jit(orientation.step)
    states, q_live = {}, {"pelvis": [], "thigh_l": []}
    frames = stream(port)
    n = 0
    for name, sample in live_samples(frames, sampling_rate_hz=rate):
        if name not in states:
            states[name] = orientation.init(cfg, sample)
        states[name], out = step(cfg, states[name], sample)
        q_live[name].append(np.asarray(out.q_world_sensor))
        n += 1
        if n == 2 * src.n_samples:
            break
    frames.close()
    trial = align_batch(FrameParser().feed_batch(data), sampling_rate_hz=rate)
    for name in q_live:
        s = trial.sensors[name]
        q_off = orientation.run(cfg, s.acc, s.gyr, s.mag, dt=1.0 / rate)
        np.testing.assert_allclose(np.stack(q_live[name]), np.asarray(q_off), atol=1e-9)
    # the turn is visible: yaw changed after 2 s
    assert abs(q_live["thigh_l"][-1][3]) > 0.1


def test_live_samples_dt_from_device_time_across_a_drop():
    from jaxmocap.io.serial import encode_frame

    data = b"".join(
        encode_frame(0, i, i * 10_000, [0, 0, 2048], [0, 0, 0]) for i in range(5) if i != 2
    )
    out = list(live_samples(FrameParser().feed(data), sampling_rate_hz=100.0))
    np.testing.assert_allclose([float(s.dt) for _, s in out], [0.01, 0.01, 0.02, 0.01])
    assert all(name == "pelvis" and s.mag is None for name, s in out)
