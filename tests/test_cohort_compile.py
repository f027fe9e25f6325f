"""A cohort-shaped call (64 trials × 6000 samples) compiles once and equals a loop over trials."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxmocap import default_skeleton, forward_kinematics, joint_angles

N_TRIALS, N_SAMPLES = 64, 6000
TRACES = {"cohort": 0}


def _rotvec_to_quat(rv: np.ndarray) -> np.ndarray:
    a = np.linalg.norm(rv, axis=-1, keepdims=True)
    return np.concatenate([np.cos(a / 2), np.sin(a / 2) * rv / np.maximum(a, 1e-300)], axis=-1)


def _cohort(seed: int):
    rng = np.random.default_rng(seed)
    q = _rotvec_to_quat(rng.normal(scale=0.4, size=(N_TRIALS, N_SAMPLES, 7, 3)))
    pelvis = rng.normal(size=(N_TRIALS, N_SAMPLES, 3))
    heights = rng.uniform(1.5, 1.95, size=N_TRIALS)
    # one skeleton per trial: traced leaves with a leading trial axis
    sks = [default_skeleton(float(h)) for h in heights]
    sk = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *sks)
    return sk, jnp.asarray(q), jnp.asarray(pelvis), sks


def _one_trial(sk, q, pelvis):
    """Joint angles and forward kinematics of one trial: ``(T, 7, 4)`` → ``(T, 6, 3)``, FK."""
    return joint_angles(q), forward_kinematics(sk, q, pelvis)


def _cohort_fn(sk, q, pelvis):
    TRACES["cohort"] += 1  # Python side effect: runs once per trace, not per call
    return jax.vmap(_one_trial)(sk, q, pelvis)


def test_cohort_call_compiles_once_and_matches_loop():
    f = jax.jit(_cohort_fn)
    sk, q, pelvis, sks = _cohort(0)
    ang, fk = f(sk, q, pelvis)
    jax.block_until_ready((ang, fk))
    assert ang.shape == (N_TRIALS, N_SAMPLES, 6, 3)
    assert fk.toe.shape == (N_TRIALS, N_SAMPLES, 2, 3)
    # new data of the same shapes, other skeleton values: no retrace, no recompile
    sk2, q2, pelvis2, _ = _cohort(1)
    ang2, fk2 = f(sk2, q2, pelvis2)
    jax.block_until_ready((ang2, fk2))
    assert TRACES["cohort"] == 1
    assert f._cache_size() == 1
    assert not np.allclose(ang2[0], ang[0])
    # a Python loop over a subset of trials gives the same numbers
    one = jax.jit(_one_trial)
    for i in (0, 17, 63):
        a_i, fk_i = one(sks[i], q[i], pelvis[i])
        np.testing.assert_allclose(ang[i], a_i, rtol=0, atol=1e-12)
        for u, v in zip(fk, fk_i):
            np.testing.assert_allclose(u[i], v, rtol=0, atol=1e-12)
    assert np.isfinite(ang).all() and all(np.isfinite(x).all() for x in fk)
