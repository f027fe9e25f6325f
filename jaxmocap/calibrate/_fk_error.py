"""The fk distance's error model, learned on a simulated calibration cohort.

The subject calibration (:func:`jaxmocap.calibrate.fit_subject`) reads thigh and shank
lengths off one number per walk: the chain's forward-kinematics distance against the known
route length. At the *true* lengths that distance is not the route length. On the pipeline's
own orientations of simulated 10 m walks (uncalibrated ``mpu6050`` units,
``benchmarks/results/bench_subject_coverage.md``) it is short by a few per cent, and in a few
walks by a fifth. What can make it short, from the chain itself (``p = anchor − Σ R_k L_k
e_k``, hanging from the support foot's contact point):

- flexion that the alignment reads as partly adduction or rotation (a flexion axis turned
  about the long axis by a mounting error that the standing pose cannot see) shortens each
  step's sagittal reach by about the cosine of that turn, and the knee's "adduction" range
  grows with it;
- the contact point rolls heel → sole → toe with the foot's pitch; the ankle's travel over
  the rolling foot is a share of each step carried by the foot's forward axis and its heel
  and toe lengths, so a foot frame turned or pitched by the alignment changes it;
- the knee is flexed at heel strike and the pelvis rotates about the vertical; neither is a
  bias of the chain by itself (both are in the orientations), but the hand-over between the
  feet happens where the chain's orientations place it, and orientation errors there move
  each step's anchor.

``bench_subject_coverage`` reports, per walk, the pipeline's own indicators beside the error
(its warnings, the knee adduction range): the walks that are a fifth short are walks where
``process`` also warns that a foot's strides head ~170° off the body's heading.

None of these scales with the lengths, and none averages out over a walk: they make the
distance error a *bias* with a subject-to-subject spread and a heavy tail, not the zero-mean
2 % error :class:`SubjectFitConfig` states by default. The model here:

    d_fk(true lengths) = L (1 + β + σ ε),     ε ~ Student-t(ν) (or N(0, 1)),

with ``(β, σ, ν)`` the maximum-likelihood fit to ``d_fk / L − 1`` at the true lengths of a
*disjoint* simulated calibration cohort (never the subjects a coverage is measured on). With
``ν`` finite, a walk whose fk distance is 20 % short costs the fit ``(ν+1)/2 log(1 + z²/ν)``
instead of ``z²/2``: the posterior then widens for that subject towards the prior rather than
making its legs 20 % longer.

Public API: :class:`FkErrorModel`, :func:`fit_fk_error_model`, :func:`fk_error_nll`,
:func:`read_fk_error_model`, :func:`write_fk_error_model`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._custom_types import Array, ArrayLike, Float
from ._toml import read_toml, write_toml

__all__ = [
    "FK_ERROR_FORMAT",
    "FkErrorModel",
    "fit_fk_error_model",
    "fk_error_nll",
    "read_fk_error_model",
    "write_fk_error_model",
]

FK_ERROR_FORMAT = "jaxmocap-fk-distance-error/1"
_DF_BOUNDS = (0.5, 200.0)  # ν outside this: a Cauchy-or-worse tail, or Gaussian in all but name


@dataclasses.dataclass(frozen=True)
class FkErrorModel:
    """The fk distance's relative error ``d_fk / L − 1`` at the true lengths.

    Attributes:
        bias_frac: location ``β`` (fraction of the route length; negative: short).
        sd_frac: scale ``σ`` (for Student-t the scale, not the sd).
        df: degrees of freedom ``ν``; ``None``: Gaussian.
        n: walks it was fitted on.
        provenance: where the errors came from (cohort, seeds, command, code version).
    """

    bias_frac: float
    sd_frac: float
    df: float | None
    n: int
    provenance: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if not (math.isfinite(self.bias_frac) and -1.0 < self.bias_frac < 1.0):
            raise ValueError(f"FkErrorModel.bias_frac: in (-1, 1), got {self.bias_frac!r}")
        if not (math.isfinite(self.sd_frac) and self.sd_frac > 0):
            raise ValueError(f"FkErrorModel.sd_frac: > 0, got {self.sd_frac!r}")
        if self.df is not None and not (math.isfinite(self.df) and self.df > 0):
            raise ValueError(f"FkErrorModel.df: > 0 or None, got {self.df!r}")

    def config(self, config=None):
        """``config`` (a :class:`SubjectFitConfig`, default one) with this fk error model."""
        from ._subject import SubjectFitConfig

        cfg = SubjectFitConfig() if config is None else config
        return dataclasses.replace(
            cfg, fk_bias_frac=self.bias_frac, fk_sd_frac=self.sd_frac, fk_df=self.df
        )


def fk_error_nll(
    params: Float[ArrayLike, "3"], errors_frac: Float[ArrayLike, " n"]
) -> Float[Array, ""]:
    """Negative log likelihood (exact, constants included) of relative fk errors under a
    Student-t of ``params = (β, log σ, log ν)``. Pure: ``jit``, ``vmap``, ``grad``."""
    p = jnp.asarray(params)
    e = jnp.asarray(errors_frac, p.dtype)
    loc, sigma, nu = p[0], jnp.exp(p[1]), jnp.exp(p[2])
    z = (e - loc) / sigma
    logc = (
        jax.scipy.special.gammaln((nu + 1) / 2)
        - jax.scipy.special.gammaln(nu / 2)
        - 0.5 * jnp.log(nu * jnp.pi)
        - jnp.log(sigma)
    )
    return -jnp.sum(logc - 0.5 * (nu + 1) * jnp.log1p(z * z / nu))


@jax.jit
def _fit_t(e):
    med = jnp.median(e)
    mad = 1.4826 * jnp.median(jnp.abs(e - med))
    y0 = jnp.stack([med, jnp.log(jnp.maximum(mad, 1e-6)), jnp.log(5.0)])
    lo = jnp.log(_DF_BOUNDS[0])
    hi = jnp.log(_DF_BOUNDS[1])

    def loss(y, _):
        # ν through a smooth clamp to its bounds: outside them the likelihood is flat in ν
        y = y.at[2].set(lo + (hi - lo) * jax.nn.sigmoid(y[2]))
        return fk_error_nll(y, e) / e.shape[0]

    y0 = y0.at[2].set(jnp.log((y0[2] - lo) / (hi - y0[2])))
    sol = optx.minimise(loss, optx.BFGS(rtol=1e-8, atol=1e-8), y0, max_steps=1000, throw=False)
    y = sol.value
    y = y.at[2].set(lo + (hi - lo) * jax.nn.sigmoid(y[2]))
    return y, sol.result


def fit_fk_error_model(
    errors_frac: ArrayLike,
    *,
    likelihood: str = "student_t",
    provenance: Mapping[str, Any] | None = None,
) -> FkErrorModel:
    """Maximum-likelihood fk error model from relative errors ``d_fk / L − 1`` at the true
    lengths (one per walk of a calibration cohort).

    Args:
        errors_frac: ``(n,)`` relative errors (fractions, not per cent), ``n ≥ 5``.
        likelihood: ``"student_t"`` (location, scale, ν by BFGS on :func:`fk_error_nll`, ν
            kept within 0.5..200) or ``"gaussian"`` (mean and sd, ``ddof=1``).
        provenance: recorded with the model.

    Raises:
        ValueError: fewer than 5 errors, a non-finite one (naming its index), an unknown
            ``likelihood``, or a Student-t fit that did not converge.
    """
    e = np.asarray(errors_frac, float).reshape(-1)
    if e.size < 5:
        raise ValueError(f"fit_fk_error_model: needs at least 5 errors, got {e.size}")
    bad = np.flatnonzero(~np.isfinite(e))
    if bad.size:
        raise ValueError(f"fit_fk_error_model: errors_frac[{bad[0]}] is not finite ({e[bad[0]]})")
    prov = dict(provenance or {})
    if likelihood == "gaussian":
        return FkErrorModel(float(e.mean()), float(e.std(ddof=1)), None, int(e.size), prov)
    if likelihood != "student_t":
        raise ValueError(
            f"fit_fk_error_model: likelihood 'student_t' or 'gaussian', got {likelihood!r}"
        )
    y, result = _fit_t(jnp.asarray(e))
    if not bool(result == optx.RESULTS.successful):
        raise ValueError("fit_fk_error_model: the Student-t fit did not converge")
    y = np.asarray(y, float)
    return FkErrorModel(float(y[0]), float(np.exp(y[1])), float(np.exp(y[2])), int(e.size), prov)


def write_fk_error_model(path, model: FkErrorModel) -> Path:
    """Write ``model`` as TOML (``jaxmocap-fk-distance-error/1``); read back before it
    replaces ``path``."""

    path = Path(path)
    d: dict[str, Any] = {
        "format": FK_ERROR_FORMAT,
        "likelihood": "gaussian" if model.df is None else "student_t",
        "bias_frac": model.bias_frac,
        "sd_frac": model.sd_frac,
        "n": model.n,
        "provenance": dict(model.provenance),
    }
    if model.df is not None:
        d["df"] = model.df
    _parse(d, path)  # never write what could not be read back
    return write_toml(path, d)


def _parse(d: Mapping[str, Any], path) -> FkErrorModel:
    where = f"{path}: " if path else ""
    if d.get("format") != FK_ERROR_FORMAT:
        raise ValueError(f"{where}format {d.get('format')!r}, expected {FK_ERROR_FORMAT!r}")
    lik = d.get("likelihood")
    if lik not in ("gaussian", "student_t"):
        raise ValueError(f"{where}key 'likelihood': 'gaussian' or 'student_t', got {lik!r}")
    for key in ("bias_frac", "sd_frac", "n") + (("df",) if lik == "student_t" else ()):
        if key not in d:
            raise ValueError(f"{where}missing key {key!r}")
        if not isinstance(d[key], int | float) or not math.isfinite(d[key]):
            raise ValueError(f"{where}key {key!r}: a finite number, got {d[key]!r}")
    try:
        return FkErrorModel(
            float(d["bias_frac"]),
            float(d["sd_frac"]),
            float(d["df"]) if lik == "student_t" else None,
            int(d["n"]),
            dict(d.get("provenance", {})),
        )
    except ValueError as err:
        raise ValueError(f"{where}{err}") from err


def read_fk_error_model(path) -> FkErrorModel:
    """Read and validate an fk error model; errors name the file and the key."""
    return _parse(read_toml(path), Path(path))
