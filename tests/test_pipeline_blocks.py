"""The cohort speed-ups that must not change results: the pointwise stages run in fixed
blocks (pipeline._pointwise), the Kalman update's closed-form solve (displacement._zupt), and
the bucket's shared padding intervals (_bucket._shared_padding_dt)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmocap import pipeline
from jaxmocap._bucket import _shared_padding_dt
from jaxmocap.displacement._zupt import _solve_small


def _quats(rng, shape):
    q = rng.normal(size=(*shape, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


@pytest.mark.parametrize("n", [1, 63, 64, 65, 200])
def test_pointwise_blocks_equal_the_whole_array_call(n, monkeypatch):
    """Blocks of 64 samples (the last one padded and trimmed) give every sample the value of
    the one call over all samples, bit for bit, for one and two time-indexed arguments."""
    monkeypatch.setattr(pipeline, "POINTWISE_BLOCK", 64)
    rng = np.random.default_rng(n)
    q = _quats(rng, (n, 7))
    q_sg = _quats(rng, (7,))
    got = pipeline._pointwise(pipeline._canonical_mul_jit, (q,), q_sg[None])
    want = np.asarray(pipeline._canonical_mul_jit(q, q_sg[None]))
    assert got.shape == want.shape == (n, 7, 4)
    np.testing.assert_array_equal(got, want)
    angles = pipeline._pointwise(pipeline._joint_angles_jit, (q,))
    np.testing.assert_array_equal(angles, np.asarray(pipeline._joint_angles_jit(q)))
    st = rng.random((n, 2)) > 0.5
    phase = pipeline._pointwise(pipeline._phase_jit, (st[:, 0], st[:, 1]))
    np.testing.assert_array_equal(phase, np.asarray(pipeline._phase_jit(st[:, 0], st[:, 1])))


@pytest.mark.parametrize("m", [1, 3, 4])
def test_solve_small_equals_lapack(m):
    """``S⁻¹ B`` in closed form (1×1, 3×3) or by ``solve`` (else) against NumPy's LAPACK solve,
    under jit and vmap, and its gradient against central finite differences."""
    rng = np.random.default_rng(m)
    a = rng.normal(size=(5, m, m))
    S = a @ np.swapaxes(a, -1, -2) + m * np.eye(m)  # symmetric positive definite
    B = rng.normal(size=(5, m, 15))
    want = np.linalg.solve(S, B)
    got = jax.jit(jax.vmap(_solve_small))(S, B)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12, atol=1e-12)

    def f(s):
        return jnp.sum(_solve_small(s, B[0]) ** 2)

    g = np.asarray(jax.grad(f)(jnp.asarray(S[0])))
    eps = 1e-6
    fd = np.zeros_like(S[0])
    for i in range(m):
        for j in range(m):
            d = np.zeros_like(S[0])
            d[i, j] = eps
            fd[i, j] = (float(f(S[0] + d)) - float(f(S[0] - d))) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


def test_shared_padding_dt_keeps_each_trial_and_the_longest():
    """The padding intervals are the longest trial's own, then its last one repeated; a
    shorter trial's samples are never replaced (it is padded after its end only)."""
    long = 0.01 + 1e-4 * np.arange(10.0)
    short = np.full(4, 0.02)
    ref = _shared_padding_dt([short, long], 13)
    assert ref.shape == (13,)
    np.testing.assert_array_equal(ref[:10], long)
    np.testing.assert_array_equal(ref[10:], np.full(3, long[-1]))
