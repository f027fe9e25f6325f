"""From a motion (or a gait-generator walk) to a :class:`jaxmocap.Trial` of simulated IMU data.

``simulate_motion`` is the core: mounting error → MuJoCo model → wobble → ``qpos, qvel, qacc``
at the motion's (internal) rate → ``mj_inverse`` / ``mjx.inverse`` → decimation to the output
rate → sensor errors → ``Trial`` with reference columns and sidecar. ``simulate_walk`` wraps the
gait generator; ``simulate_cohort`` samples anthropometrics and runs the playback of all
subjects in one ``vmap``-ed MJX call (on whatever JAX device is default: CPU or GPU).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._conventions import PLACEMENTS
from .._kinematics import joint_angle_columns, joint_angles
from .._trial import Trial
from ._model import (
    DEFAULT_MAGNETIC_FIELD_UT,
    Mounts,
    build_model,
    default_mounts,
    model_layout,
    skeleton_dims,
)
from ._playback import (
    differentiate_qpos,
    differentiate_qpos_mujoco,
    motion_qpos,
    playback_mjx,
    playback_mujoco,
    put_model,
)
from ._sensors import (
    SensorModel,
    apply_sensor_errors,
    perturb_mounts,
    sample_dipoles,
    sensor_model,
    wobble_rotations,
)

__all__ = [
    "KinematicMotion",
    "simulate_motion",
    "simulate_walk",
    "simulate_cohort",
    "sample_skeletons",
]


class KinematicMotion(NamedTuple):
    """A prescribed motion of the 7 segments, uniformly sampled.

    Any object with these attributes works (the gait generator's ``Motion`` does).

    Attributes:
        time_s: ``(T,)`` seconds, uniform.
        pelvis_pos_m: ``(T, 3)`` pelvis origin (hip-centre midpoint), ENU world, m.
        q_world_segment: ``(T, 7, 4)`` segment orientations (wxyz), ``PLACEMENTS`` order.
        contact: ``(T, 2)`` left/right stance (1 = on the ground), or ``None``.
    """

    time_s: Any
    pelvis_pos_m: Any
    q_world_segment: Any
    contact: Any = None


def _rate_of(time_s: np.ndarray) -> float:
    dt = np.diff(time_s)
    if dt.size < 2 or not np.all(np.isfinite(dt)) or np.any(dt <= 0):
        raise ValueError("motion.time_s must be finite, strictly increasing, >= 3 samples")
    h = float(np.median(dt))
    if np.max(np.abs(dt - h)) > 1e-6 * h + 1e-12:
        raise ValueError("motion.time_s must be uniformly sampled (playback differentiates it)")
    return 1.0 / h


def _decimation(internal_hz: float, sampling_rate_hz: float) -> int:
    k = internal_hz / sampling_rate_hz
    if sampling_rate_hz <= 0 or abs(k - round(k)) > 1e-6 or round(k) < 1:
        raise ValueError(
            f"sampling_rate_hz={sampling_rate_hz} must divide the motion's rate "
            f"{internal_hz:.6g} Hz by an integer"
        )
    return int(round(k))


def _subject_meta(skeleton, subject: dict | None) -> dict:
    d = skeleton_dims(skeleton)
    per_side = {
        "thigh": list(d.thigh_m),
        "shank": list(d.shank_m),
        "foot": list(d.foot_m),
        "heel": list(d.heel_m),
        "ankle_height": list(d.ankle_height_m),
    }
    # The trial format's ``segment_lengths_m`` holds one number per segment: the mean of the
    # sides; the exact per-side values go in ``segment_lengths_lr_m`` ([left, right]).
    lengths = {k: float(np.mean(v)) for k, v in per_side.items()}
    lengths["pelvis_width"] = d.hip_width_m
    out = {"id": "sim-0", "segment_lengths_m": lengths, "segment_lengths_lr_m": per_side}
    out.update(subject or {})
    return out


@eqx.filter_jit
def _errors_jit(model, acc, gyr, mag, sampling_rate_hz, key, q, pos, dipoles):
    return apply_sensor_errors(
        model,
        acc,
        gyr,
        mag,
        sampling_rate_hz,
        key,
        q_world_sensor=q,
        imu_pos_m=pos,
        dipoles=dipoles,
    )


def _dipoles_for(model: SensorModel, pelvis_xy: np.ndarray, key):
    lo = pelvis_xy.min(axis=0) - 1.0
    hi = pelvis_xy.max(axis=0) + 1.0
    return sample_dipoles(model, lo, hi, key)


def _assemble(
    *,
    time_s,
    ideal,
    errors,
    sampling_rate_hz,
    q_world_segment,
    pelvis_pos,
    contact,
    foot_pos,
    meta,
) -> Trial:
    acc, gyr, mag, truth = errors
    sensors = {
        p: {"acc": acc[:, i], "gyr": gyr[:, i], "mag": mag[:, i]} for i, p in enumerate(PLACEMENTS)
    }
    ref: dict[str, Any] = {"pelvis_m": pelvis_pos}
    for i, p in enumerate(PLACEMENTS):
        ref[f"{p}_q"] = q_world_segment[:, i]
    ref["foot_l_m"] = foot_pos[:, 0]
    ref["foot_r_m"] = foot_pos[:, 1]
    if contact is not None:
        ref["contact_l"] = contact[:, 0]
        ref["contact_r"] = contact[:, 1]
    ang = np.asarray(joint_angles(jnp.asarray(q_world_segment), degrees=True)).reshape(-1, 18)
    for j, name in enumerate(joint_angle_columns()):
        ref[name] = ang[:, j]
    sim = dict(meta.pop("simulator"))
    sim["sensor_errors"] = {
        k: {p: np.asarray(v)[i].tolist() for i, p in enumerate(PLACEMENTS)}
        for k, v in truth.items()
    }
    meta["simulator"] = sim
    meta["sampling_rate_hz"] = float(sampling_rate_hz)
    meta["reference_points"] = {
        "pelvis_m": "pelvis origin, midpoint of the hip joint centres (world ENU, m)",
        "foot_l_m": "left ankle joint centre (foot segment origin)",
        "foot_r_m": "right ankle joint centre (foot segment origin)",
    }
    return Trial.from_arrays(time_s, sensors, reference=ref, meta=meta)


def simulate_motion(
    skeleton,
    motion,
    sensor_model_: SensorModel | str = "ideal",
    sampling_rate_hz: float = 100.0,
    seed: int = 0,
    *,
    mounts: Mounts | None = None,
    magnetic_field_uT: Sequence[float] = DEFAULT_MAGNETIC_FIELD_UT,
    backend: str = "mujoco",
    subject: dict | None = None,
    route: dict | None = None,
    dtype=np.float64,
) -> Trial:
    """Simulate the 7 IMUs of ``skeleton`` moving as ``motion``; return a :class:`Trial`.

    Args:
        skeleton: a ``jaxmocap.Skeleton`` (segment lengths, m).
        motion: a :class:`KinematicMotion`-like object sampled at an integer multiple of
            ``sampling_rate_hz`` (the internal rate; 4× or more is advisable: velocities and
            accelerations are second-order finite differences at that rate).
        sensor_model_: a :class:`SensorModel` or a preset name (``"ideal"``, ``"mpu6050"``,
            ``"noisy"``).
        sampling_rate_hz: output sampling rate (Hz).
        seed: seeds every random effect (the same seed gives the same trial).
        mounts: nominal sensor placements (default :func:`jaxmocap.sim.default_mounts`); with
            ``mount_misalignment`` on, the true ones differ and are what the sidecar records.
        magnetic_field_uT: local geomagnetic field, ENU, µT.
        backend: ``"mujoco"`` (C, float64) or ``"mjx"`` (JAX, in ``dtype``).
        subject, route: extra sidecar entries (``subject.id``, ``height_m`` ...; route meta).
        dtype: float dtype of the MJX playback and of the outputs.

    Returns:
        A trial at ``sampling_rate_hz`` with ``acc, gyr, mag`` per placement and the references
        ``pelvis_m``, ``<P>_q`` (``q_world_segment``), ``foot_l_m``/``foot_r_m`` (ankle centres),
        ``contact_l``/``contact_r`` (when the motion has contact), and the 18 joint angles
        ``<joint>_<l|r>_<flexion|adduction|rotation>_deg``; sidecar with ``subject``,
        ``sensor_to_segment`` (true), ``sensor_to_segment_nominal``, ``route`` and
        ``simulator`` (sensor model, seed, realised biases/scales/iron).
    """
    model = sensor_model(sensor_model_) if isinstance(sensor_model_, str) else sensor_model_
    if backend not in ("mujoco", "mjx"):
        raise ValueError(f"backend must be 'mujoco' or 'mjx', got {backend!r}")
    time_s = np.asarray(motion.time_s, dtype=np.float64)
    internal_hz = _rate_of(time_s)
    k = _decimation(internal_hz, sampling_rate_hz)
    pelvis_pos = np.asarray(motion.pelvis_pos_m, dtype=np.float64)
    q_seg = np.asarray(motion.q_world_segment, dtype=np.float64)
    contact = getattr(motion, "contact", None)
    contact = None if contact is None else np.asarray(contact, dtype=np.float64)
    for name, arr, shape in (
        ("pelvis_pos_m", pelvis_pos, (time_s.size, 3)),
        ("q_world_segment", q_seg, (time_s.size, len(PLACEMENTS), 4)),
    ):
        if arr.shape != shape:
            raise ValueError(f"motion.{name}: expected shape {shape}, got {arr.shape}")
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"motion.{name}: non-finite value at sample {int(bad[0][0])}")
    key = jax.random.key(int(seed))
    nominal = default_mounts(skeleton) if mounts is None else mounts
    true_q = np.asarray(perturb_mounts(model, nominal.sensor_to_segment, key), dtype=np.float64)
    true_mounts = nominal.replace(
        sensor_to_segment=true_q / np.linalg.norm(true_q, axis=-1)[:, None]
    )
    m = build_model(
        skeleton,
        true_mounts,
        magnetic_field_uT,
        wobble_pivot_depth_m=float(model.wobble_pivot_depth_m),
    )
    layout = model_layout(m)
    wob = None
    if contact is not None and model.wobble:
        wob = wobble_rotations(model, contact, internal_hz, key)
    qpos = motion_qpos(layout, jnp.asarray(pelvis_pos), jnp.asarray(q_seg), wob)
    if backend == "mujoco":
        qpos_np = np.asarray(qpos, dtype=np.float64)
        qvel, qacc = differentiate_qpos_mujoco(m, qpos_np, 1.0 / internal_hz)
        sel = slice(0, None, k)
        ideal = playback_mujoco(m, qpos_np[sel], qvel[sel], qacc[sel])
    else:
        mx = put_model(m, dtype=dtype)
        ideal = _mjx_playback_one(mx, layout, qpos.astype(dtype), 1.0 / internal_hz, k)
        ideal = {kk: np.asarray(v) for kk, v in ideal.items()}
    sel = slice(0, None, k)
    dipoles = _dipoles_for(model, pelvis_pos[:, :2], key) if model.mag_disturbance else None
    errors = _errors_jit(
        model,
        jnp.asarray(ideal["acc"], dtype),
        jnp.asarray(ideal["gyr"], dtype),
        jnp.asarray(ideal["mag"], dtype),
        float(sampling_rate_hz),
        key,
        jnp.asarray(ideal["quat"], dtype),
        jnp.asarray(ideal["imu_pos_m"], dtype),
        dipoles,
    )
    meta = {
        "subject": _subject_meta(skeleton, subject),
        "sensor_to_segment": true_mounts.as_dict(),
        "sensor_to_segment_nominal": nominal.as_dict(),
        "sensor_offset_m": {p: nominal.offset_m[i].tolist() for i, p in enumerate(PLACEMENTS)},
        "simulator": {
            "engine": backend,
            "seed": int(seed),
            "internal_rate_hz": internal_hz,
            "magnetic_field_uT": list(map(float, magnetic_field_uT)),
            "sensor_model": model.describe(),
        },
    }
    if route is not None:
        meta["route"] = route
    events = getattr(motion, "events", None)
    if isinstance(events, dict):
        meta["events_s"] = {k: np.asarray(v, dtype=float).tolist() for k, v in events.items()}
    foot = np.asarray(ideal["ankle_pos_m"])
    return _assemble(
        time_s=time_s[sel],
        ideal=ideal,
        errors=errors,
        sampling_rate_hz=sampling_rate_hz,
        q_world_segment=q_seg[sel].astype(dtype),
        pelvis_pos=pelvis_pos[sel].astype(dtype),
        contact=None if contact is None else contact[sel],
        foot_pos=foot.astype(dtype),
        meta=meta,
    )


def _mjx_playback_one(mx, layout, qpos, dt_s, k):
    return _mjx_playback_jit(mx, layout, qpos, dt_s, k)


@eqx.filter_jit
def _mjx_playback_jit(mx, layout, qpos, dt_s, k):
    qvel, qacc = differentiate_qpos(layout, qpos, dt_s)
    return playback_mjx(mx, layout, qpos[::k], qvel[::k], qacc[::k])


def _route_meta(motion, route):
    meta = getattr(motion, "meta", None)
    if isinstance(meta, dict) and "route" in meta:
        return meta["route"]
    return route.to_meta() if hasattr(route, "to_meta") else None


def simulate_walk(
    skeleton,
    params,
    route,
    sensor_model_: SensorModel | str = "mpu6050",
    sampling_rate_hz: float = 100.0,
    seed: int = 0,
    *,
    oversample: int = 4,
    backend: str = "mujoco",
    mounts: Mounts | None = None,
    magnetic_field_uT: Sequence[float] = DEFAULT_MAGNETIC_FIELD_UT,
    subject: dict | None = None,
    dtype=np.float64,
) -> Trial:
    """A generated walk of ``skeleton`` along ``route``, as simulated IMU data.

    The gait generator (:func:`jaxmocap.sim.generate_walk`) runs at
    ``oversample × sampling_rate_hz``; :func:`simulate_motion` plays it back and decimates to
    ``sampling_rate_hz``. ``params`` are the gait
    generator's parameters (``None`` for its defaults); ``route`` a
    :class:`jaxmocap.sim.Route` (``straight(length_m)``, ``circle(radius_m)`` ...).
    """
    from ._gait import generate_walk

    if int(oversample) < 1:
        raise ValueError(f"oversample must be a positive integer, got {oversample}")
    motion = generate_walk(skeleton, params, route, float(sampling_rate_hz) * int(oversample))
    route_meta = _route_meta(motion, route)
    return simulate_motion(
        skeleton,
        motion,
        sensor_model_,
        sampling_rate_hz,
        seed,
        mounts=mounts,
        magnetic_field_uT=magnetic_field_uT,
        backend=backend,
        subject=subject,
        route=route_meta,
        dtype=dtype,
    )


def sample_skeletons(
    n_subjects: int,
    seed: int = 0,
    *,
    height_mean_m: float = 1.70,
    height_sd_m: float = 0.09,
    ratio_sd: float = 0.03,
    asymmetry_sd: float = 0.005,
) -> tuple[list, np.ndarray]:
    """Random anthropometrics: heights and per-segment ratio variation around the defaults.

    Height ~ N(``height_mean_m``, ``height_sd_m``²) clipped to 1.45–2.05 m (adult stature
    spread, e.g. NCD-RisC 2016, doi:10.7554/eLife.13410); each segment length of
    :func:`jaxmocap.default_skeleton` is scaled by ``1 + ratio_sd·N(0, 1)`` per subject and by
    a further ``1 + asymmetry_sd·N(0, 1)`` per side.

    Returns:
        ``(skeletons, heights_m)``: a list of ``Skeleton`` and the ``(n,)`` heights.
    """
    from .._skeleton import SKELETON_FIELDS, Skeleton, default_skeleton

    rng = np.random.default_rng(seed)
    heights = np.clip(rng.normal(height_mean_m, height_sd_m, n_subjects), 1.45, 2.05)
    out = []
    for h in heights:
        base = default_skeleton(float(h))
        leaves = {}
        for f in SKELETON_FIELDS:
            v = np.asarray(getattr(base, f), dtype=np.float64)
            v = v * (1.0 + ratio_sd * rng.normal())
            if v.shape == (2,):
                v = v * (1.0 + asymmetry_sd * rng.normal(size=2))
            leaves[f] = jnp.asarray(v)
        out.append(Skeleton(**leaves))
    return out, heights


# Model fields that differ between subjects and are batched in the cohort's MJX call; the
# others (masses, inertias, geom sizes) are the first subject's: they enter inverse-dynamics
# forces but none of the sensors (accelerometer, gyro, magnetometer, framequat are kinematic).
_BATCHED_FIELDS = ("body_pos", "body_quat", "jnt_pos", "site_pos", "site_quat")


@eqx.filter_jit
def _cohort_playback(mx, fields, layout, qpos, dt_s, k):
    def one(f, qp):
        m_i = mx.replace(**f)
        qvel, qacc = differentiate_qpos(layout, qp, dt_s)
        return playback_mjx(m_i, layout, qp[::k], qvel[::k], qacc[::k])

    return jax.vmap(one)(fields, qpos)


@eqx.filter_jit
def _cohort_errors(model, acc, gyr, mag, sampling_rate_hz, keys, q, pos, dipoles):
    def one(a, g, m, key, qq, pp, dp):
        return apply_sensor_errors(
            model, a, g, m, sampling_rate_hz, key, q_world_sensor=qq, imu_pos_m=pp, dipoles=dp
        )

    return jax.vmap(one)(acc, gyr, mag, keys, q, pos, dipoles)


def simulate_cohort(
    n_subjects: int,
    *,
    params=None,
    route=None,
    sensor_model_: SensorModel | str = "mpu6050",
    sampling_rate_hz: float = 100.0,
    oversample: int = 4,
    seed: int = 0,
    motion_fn=None,
    skeletons: Sequence | None = None,
    magnetic_field_uT: Sequence[float] = DEFAULT_MAGNETIC_FIELD_UT,
    batch_size: int = 16,
    workers: int = 1,
    dtype=None,
    height_mean_m: float = 1.70,
    height_sd_m: float = 0.09,
    ratio_sd: float = 0.03,
) -> list[Trial]:
    """Simulate a cohort: sampled anthropometrics, one walk each, playback batched through MJX.

    Subjects are processed ``batch_size`` at a time; within a batch, the playback of all
    subjects (their differing segment lengths, mounts and wobble pivots are batched model
    fields) and the sensor errors are each one ``vmap``-ed, jit-compiled call on JAX's default
    device (so on a GPU when one is present). Walks of unequal length are padded by holding the
    last pose and trimmed afterwards. The result equals, subject by subject, what
    :func:`simulate_motion` gives with ``backend="mjx"`` and seed ``seed * 1_000_003 + i``.

    Args:
        n_subjects: cohort size.
        params, route: passed to :func:`jaxmocap.sim.generate_walk` (the gait generator) for
            every subject, unless ``motion_fn`` is given.
        sensor_model_: :class:`SensorModel` or preset name.
        sampling_rate_hz: output rate; the motion is generated at ``oversample × sampling_rate_hz``.
        seed: seeds anthropometrics, walks and sensor errors.
        motion_fn: ``motion_fn(skeleton, subject_index, internal_rate_hz) -> motion``,
            replacing the gait generator.
        skeletons: use these instead of sampling (``n_subjects`` of them).
        batch_size: subjects per vmapped MJX call.
        workers: processes that run the (NumPy) gait generator in parallel, one subject each,
            a batch at a time; the workers use JAX on the CPU only, so a GPU stays with the
            playback. ``1`` generates in this process. Ignored with ``motion_fn``.
        dtype: float dtype of playback and outputs (default JAX's default float).

    Returns:
        One :class:`Trial` per subject (sidecar ``subject.id = "sim-<i>"``, ``height_m``).
    """
    model = sensor_model(sensor_model_) if isinstance(sensor_model_, str) else sensor_model_
    dtype = jnp.result_type(float) if dtype is None else np.dtype(dtype)
    internal_hz = float(sampling_rate_hz) * int(oversample)
    if skeletons is None:
        skeletons, heights = sample_skeletons(
            n_subjects,
            seed,
            height_mean_m=height_mean_m,
            height_sd_m=height_sd_m,
            ratio_sd=ratio_sd,
        )
    else:
        skeletons = list(skeletons)
        if len(skeletons) != n_subjects:
            raise ValueError(f"got {len(skeletons)} skeletons for n_subjects={n_subjects}")
        heights = np.full(n_subjects, np.nan)
    if motion_fn is None:
        from ._gait import generate_walk

        if route is None:
            raise ValueError("simulate_cohort: give a route (e.g. straight(30.0)) or a motion_fn")
        walk_route = route

        def _walk(sk, i, sampling_rate_hz):
            return generate_walk(sk, params, walk_route, sampling_rate_hz)

        motion_fn = _walk
    elif workers != 1:
        workers = 1  # a user's motion_fn may not be picklable: call it here
    if int(workers) < 1:
        raise ValueError(f"simulate_cohort: workers must be >= 1, got {workers}")

    route_meta = route.to_meta() if route is not None and hasattr(route, "to_meta") else None
    trials: list[Trial] = []
    pool = generator_pool(int(workers)) if int(workers) > 1 else None
    try:
        for start in range(0, n_subjects, batch_size):
            idx = list(range(start, min(start + batch_size, n_subjects)))
            batch_fn: Any = motion_fn
            if pool is not None:
                internal = float(sampling_rate_hz) * int(oversample)
                futures = {
                    i: pool.submit(_generate_worker, skeletons[i], params, route, internal)
                    for i in idx
                }
                ready = {i: f.result() for i, f in futures.items()}

                def _ready_walk(sk, i, sampling_rate_hz, _ready=ready):
                    return _ready[i]

                batch_fn = _ready_walk

            trials.extend(
                _cohort_batch(
                    idx,
                    skeletons,
                    heights,
                    batch_fn,
                    model,
                    sampling_rate_hz,
                    internal_hz,
                    seed,
                    magnetic_field_uT,
                    dtype,
                    route_meta,
                )
            )
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return trials


def generator_pool(workers: int):
    """A process pool for the gait generator whose workers run JAX on the CPU only.

    Spawned (forking a process that has started JAX's runtime can deadlock). A spawned child
    re-imports the parent's main module before any initialiser runs, and that import may touch
    JAX, so the CPU-only setting has to travel in the environment: ``JAX_PLATFORMS=cpu`` is set
    while the workers start (all of them, at once) and restored afterwards; otherwise each
    worker would claim the GPU's memory (observed: CUDA out of memory with 8 workers).
    """
    import concurrent.futures
    import multiprocessing
    import os

    jax.devices()  # the parent's backend is chosen before the environment changes
    saved = {k: os.environ.get(k) for k in ("JAX_PLATFORMS", "XLA_PYTHON_CLIENT_PREALLOCATE")}
    os.environ["JAX_PLATFORMS"] = "cpu"
    os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
    try:
        pool = concurrent.futures.ProcessPoolExecutor(
            workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_cpu_only_worker,
            initargs=(bool(jax.config.jax_enable_x64),),
        )
        # start every worker now, while the environment says CPU
        platforms = set(pool.map(_worker_platform, range(workers)))
        if platforms != {"cpu"}:
            pool.shutdown(cancel_futures=True)
            raise RuntimeError(f"gait-generator workers started on {platforms}, expected cpu")
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return pool


def _worker_platform(_):
    return jax.devices()[0].platform


def _cpu_only_worker(x64: bool) -> None:
    """Initialiser of the generator processes: JAX on the CPU (its joint-angle helper), so
    that the workers never claim the accelerator the parent's playback uses, and the parent's
    precision, so that a worker's walk equals the one generated in the parent."""
    jax.config.update("jax_platforms", "cpu")
    jax.config.update("jax_enable_x64", x64)


def _generate_worker(skeleton, params, route, internal_hz):
    from ._gait import generate_walk

    return generate_walk(skeleton, params, route, internal_hz)


def _cohort_batch(
    idx,
    skeletons,
    heights,
    motion_fn,
    model,
    sampling_rate_hz,
    internal_hz,
    seed,
    field,
    dtype,
    route_meta,
):
    k = _decimation(internal_hz, sampling_rate_hz)
    per = []
    for i in idx:
        sk = skeletons[i]
        mo = motion_fn(sk, i, internal_hz)
        t = np.asarray(mo.time_s, dtype=np.float64)
        got = _rate_of(t)
        if abs(got - internal_hz) > 1e-6 * internal_hz:
            raise ValueError(f"subject {i}: motion rate {got:.6g} Hz, expected {internal_hz:.6g}")
        sub_seed = int(seed) * 1_000_003 + i
        key = jax.random.key(sub_seed)
        nominal = default_mounts(sk)
        tq = np.asarray(perturb_mounts(model, nominal.sensor_to_segment, key), np.float64)
        mounts = nominal.replace(sensor_to_segment=tq / np.linalg.norm(tq, axis=-1)[:, None])
        m = build_model(sk, mounts, field, wobble_pivot_depth_m=float(model.wobble_pivot_depth_m))
        layout = model_layout(m)
        contact = getattr(mo, "contact", None)
        contact = None if contact is None else np.asarray(contact, np.float64)
        wob = None
        if contact is not None and model.wobble:
            wob = wobble_rotations(model, contact, internal_hz, key)
        pelvis = np.asarray(mo.pelvis_pos_m, np.float64)
        q_seg = np.asarray(mo.q_world_segment, np.float64)
        qpos = np.asarray(motion_qpos(layout, jnp.asarray(pelvis), jnp.asarray(q_seg), wob))
        per.append(
            dict(
                i=i,
                sk=sk,
                t=t,
                m=m,
                layout=layout,
                mounts=mounts,
                nominal=nominal,
                contact=contact,
                pelvis=pelvis,
                q_seg=q_seg,
                qpos=qpos,
                key=key,
                seed=sub_seed,
                events=getattr(mo, "events", None),
            )
        )
    layout = per[0]["layout"]
    if any(p["layout"] != layout for p in per):
        raise ValueError("cohort models differ in layout (internal error)")
    t_max = max(p["t"].size for p in per)
    qpos = np.stack(
        [
            np.concatenate([p["qpos"], np.repeat(p["qpos"][-1:], t_max - p["t"].size, 0)])
            for p in per
        ]
    )
    mx = put_model(per[0]["m"], dtype=dtype)
    fields = {
        f: jnp.asarray(np.stack([getattr(p["m"], f) for p in per]), dtype) for f in _BATCHED_FIELDS
    }
    ideal = _cohort_playback(mx, fields, layout, jnp.asarray(qpos, dtype), 1.0 / internal_hz, k)
    keys = jnp.stack([p["key"] for p in per])
    dip = []
    for p in per:
        if model.mag_disturbance:
            dip.append(_dipoles_for(model, p["pelvis"][:, :2], p["key"]))
        else:
            z = jnp.zeros((model.mag_dipoles, 3), dtype)
            dip.append((z, z))
    dipoles = (
        jnp.stack([d[0] for d in dip]).astype(dtype),
        jnp.stack([d[1] for d in dip]).astype(dtype),
    )
    errs = _cohort_errors(
        model,
        ideal["acc"],
        ideal["gyr"],
        ideal["mag"],
        float(sampling_rate_hz),
        keys,
        ideal["quat"],
        ideal["imu_pos_m"],
        dipoles if model.mag_disturbance else None,
    )
    errs = jax.tree.map(np.asarray, errs)
    ideal = {kk: np.asarray(v) for kk, v in ideal.items()}
    out = []
    for b, p in enumerate(per):
        n_out = len(range(0, p["t"].size, k))
        sel = slice(0, None, k)
        e = tuple(x[b, :n_out] for x in errs[:3]) + ({kk: v[b] for kk, v in errs[3].items()},)
        subject: dict[str, Any] = {"id": f"sim-{p['i']}"}
        if np.isfinite(heights[p["i"]]):
            subject["height_m"] = float(heights[p["i"]])
        meta = {
            "subject": _subject_meta(p["sk"], subject),
            "sensor_to_segment": p["mounts"].as_dict(),
            "sensor_to_segment_nominal": p["nominal"].as_dict(),
            "sensor_offset_m": {
                q: p["nominal"].offset_m[j].tolist() for j, q in enumerate(PLACEMENTS)
            },
            "simulator": {
                "engine": "mjx-cohort",
                "seed": p["seed"],
                "internal_rate_hz": internal_hz,
                "magnetic_field_uT": list(map(float, field)),
                "sensor_model": model.describe(),
            },
        }
        if route_meta is not None:
            meta["route"] = route_meta
        if isinstance(p["events"], dict):
            meta["events_s"] = {
                kk: np.asarray(v, dtype=float).tolist() for kk, v in p["events"].items()
            }
        out.append(
            _assemble(
                time_s=p["t"][sel],
                ideal=None,
                errors=e,
                sampling_rate_hz=sampling_rate_hz,
                q_world_segment=p["q_seg"][sel].astype(dtype),
                pelvis_pos=p["pelvis"][sel].astype(dtype),
                contact=None if p["contact"] is None else p["contact"][sel],
                foot_pos=ideal["ankle_pos_m"][b, :n_out].astype(dtype),
                meta=meta,
            )
        )
    return out
