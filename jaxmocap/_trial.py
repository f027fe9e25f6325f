"""The ``Trial`` pytree: one recording of time-stamped inertial data (and optional references).

A trial holds, per sensor placement (``pelvis, thigh_l, shank_l, foot_l, thigh_r, shank_r,
foot_r`` or any other name a dataset uses), accelerometer (m/s², specific force), gyroscope
(rad/s) and optionally magnetometer (µT) samples on one shared time base, a per-placement
validity mask, optional per-sample reference (ground-truth) arrays, and the JSON sidecar
metadata. It is an ``equinox.Module``: arrays are leaves (so a padded cohort of trials can be
stacked and ``vmap``-ed), the metadata is static.

Reference arrays are keyed by the grouping rule of the trial format
(``jaxmocap-trial/1``, see ``jaxmocap/docs/pages/trial-format.md``):

- ``ref_<name>_x_m, ref_<name>_y_m, ref_<name>_z_m`` → ``reference["<name>_m"]`` of shape ``(T, 3)``
  (e.g. ``pelvis_m``, ``foot_r_m``);
- ``ref_<name>_qw .. ref_<name>_qz`` → ``reference["<name>_q"]`` of shape ``(T, 4)``,
  ``(w, x, y, z)`` (e.g. ``foot_l_q`` = ``q_world_segment``);
- any other ``ref_<name>`` → ``reference["<name>"]`` of shape ``(T,)`` (``contact_l``,
  ``hip_l_flexion_deg``, ``zv_shoe`` ...).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Bool, Float

__all__ = ["SensorData", "Trial", "TRIAL_FORMAT"]


def _to_device(x: Any) -> jax.Array:
    # jnp.asarray/jnp.ones compile a small conversion for every new array length (tens of ms
    # each); device_put of a NumPy array does not, which matters when loading a cohort.
    if isinstance(x, jax.Array):
        return x
    return jax.device_put(np.asarray(x))


TRIAL_FORMAT = "jaxmocap-trial/1"


class SensorData(eqx.Module):
    """One inertial unit's samples on the trial's time base.

    Attributes:
        acc: ``(T, 3)`` specific force in m/s², sensor frame.
        gyr: ``(T, 3)`` angular rate in rad/s, sensor frame.
        mag: ``(T, 3)`` magnetic field in µT, sensor frame, or ``None`` (6-axis unit).
    """

    acc: Float[Array, "time 3"]
    gyr: Float[Array, "time 3"]
    mag: Float[Array, "time 3"] | None = None


class Trial(eqx.Module):
    """A recording: time base, per-placement sensor data and masks, references, metadata.

    Attributes:
        time_s: ``(T,)`` seconds, strictly increasing.
        sensors: placement name → :class:`SensorData`.
        mask: placement name → ``(T,)`` bool, ``True`` where that sensor's sample is valid
            (a missing or dropped sample is ``False``; its values are held, never ``nan``).
        reference: reference-array name → array (see the module docstring for the keys).
        sidecar_json: the JSON sidecar as a canonical string (static, hashable); read it as a
            ``dict`` through :attr:`meta`.
    """

    time_s: Float[Array, " time"]
    sensors: dict[str, SensorData]
    mask: dict[str, Bool[Array, " time"]]
    reference: dict[str, Array] = eqx.field(default_factory=dict)
    sidecar_json: str = eqx.field(static=True, default="{}")

    @property
    def meta(self) -> dict[str, Any]:
        """The sidecar metadata as a fresh ``dict`` (``format``, ``sampling_rate_hz``, ...)."""
        return json.loads(self.sidecar_json)

    @property
    def placements(self) -> tuple[str, ...]:
        return tuple(self.sensors)

    @property
    def n_samples(self) -> int:
        return int(self.time_s.shape[-1])

    @property
    def sampling_rate_hz(self) -> float:
        """The sidecar's rate if given, else the median of ``1 / diff(time_s)``."""
        meta = self.meta
        if meta.get("sampling_rate_hz"):
            return float(meta["sampling_rate_hz"])
        dt = np.diff(np.asarray(self.time_s))
        return float(1.0 / np.median(dt)) if dt.size else float("nan")

    @staticmethod
    def from_arrays(
        time_s,
        sensors: Mapping[str, Mapping[str, Any] | SensorData],
        *,
        mask: Mapping[str, Any] | None = None,
        reference: Mapping[str, Any] | None = None,
        meta: Mapping[str, Any] | None = None,
    ) -> Trial:
        """Build a trial from plain arrays, checking shapes (raises ``ValueError`` naming them).

        Args:
            time_s: ``(T,)`` seconds.
            sensors: placement → ``{"acc": (T, 3), "gyr": (T, 3), "mag": (T, 3) | None}`` or a
                :class:`SensorData`.
            mask: placement → ``(T,)`` bool; default all valid.
            reference: name → ``(T,)``, ``(T, 3)`` or ``(T, 4)`` arrays.
            meta: sidecar metadata (JSON-serialisable); ``format`` is filled in.
        """
        t = _to_device(time_s)
        if t.ndim != 1:
            raise ValueError(f"time_s must have shape (T,), got {tuple(t.shape)}")
        n = t.shape[0]
        out: dict[str, SensorData] = {}
        for name, s in sensors.items():
            if isinstance(s, SensorData):
                fields = {"acc": s.acc, "gyr": s.gyr, "mag": s.mag}
            else:
                fields = dict(s)
            arrs = {}
            for key in ("acc", "gyr", "mag"):
                v = fields.get(key)
                if v is None:
                    if key != "mag":
                        raise ValueError(f"sensor {name!r}: missing {key!r}")
                    arrs[key] = None
                    continue
                v = _to_device(v)
                if v.shape != (n, 3):
                    raise ValueError(
                        f"sensor {name!r} {key}: expected shape ({n}, 3), got {tuple(v.shape)}"
                    )
                arrs[key] = v
            out[name] = SensorData(**arrs)
        masks = {}
        for name in out:
            m = None if mask is None else mask.get(name)
            m = np.ones((n,), dtype=bool) if m is None else np.asarray(m, dtype=bool)
            if m.shape != (n,):
                raise ValueError(f"mask {name!r}: expected shape ({n},), got {tuple(m.shape)}")
            masks[name] = _to_device(m)
        refs = {}
        for key, v in (reference or {}).items():
            v = _to_device(v)
            if v.shape[:1] != (n,):
                raise ValueError(f"reference {key!r}: expected {n} samples, got {tuple(v.shape)}")
            refs[key] = v
        md = dict(meta or {})
        md.setdefault("format", TRIAL_FORMAT)
        return Trial(
            time_s=t,
            sensors=out,
            mask=masks,
            reference=refs,
            sidecar_json=json.dumps(md, sort_keys=True, default=_json_default),
        )

    def with_meta(self, **updates: Any) -> Trial:
        """A copy with sidecar keys updated."""
        md = self.meta
        md.update(updates)
        return dataclasses.replace(
            self, sidecar_json=json.dumps(md, sort_keys=True, default=_json_default)
        )


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray | jnp.ndarray):
        return np.asarray(o).tolist()
    raise TypeError(f"not JSON-serialisable in trial metadata: {type(o).__name__}")
