"""What a calibration walk identifies (jaxmocap.calibrate.leg_identifiability), on a linear
model whose answer is known in closed form: no walk is simulated, so this runs in a second.

The case is the one ``bench_subject_fit`` met on simulated walks: the fk distance moves more
with the shank scale than with the thigh scale (data direction 0.40 thigh + 0.92 shank in
scale units), and the walk carries 1.3 times the prior's information about that direction.
Asking only about the thigh + shank sum then reports nothing identified; the combination
the walk does fix is identified.
"""

from __future__ import annotations

import numpy as np
import pytest

import jaxmocap.calibrate as calib

HALF_VAR = 0.5  # identified: the posterior variance is below half the prior's


def _case(ratio=1.3, sd=0.04, direction=(0.40, 0.92)):
    u = np.asarray(direction) / np.linalg.norm(direction)
    g = u * np.sqrt(ratio) / sd  # one whitened residual: |g|² sd² = ratio
    jac = g[None, :]
    prior = np.eye(2) * sd**2
    base = np.array([[0.430, 0.440], [0.430, 0.440]])  # thigh, shank per side (m)
    post = np.linalg.inv(np.linalg.inv(prior) + jac.T @ jac)
    return jac, prior, base, post, u


def test_the_combination_a_walk_fixes_is_identified_where_the_sum_is_not():
    jac, prior, base, post, u = _case()
    # the sum of the two lengths: posterior variance above half the prior's (not identified)
    s = base[0]
    sum_ratio = (s @ post @ s) / (s @ prior @ s)
    assert sum_ratio > HALF_VAR
    out = calib.leg_identifiability(jac, prior, base)
    ratio = np.asarray(out["ratio"])
    assert ratio[0] == pytest.approx(1.3, rel=1e-9)
    assert ratio[1] == pytest.approx(0.0, abs=1e-9)  # one residual: one direction seen
    w = np.asarray(out["weights"])
    # on the lengths: the scale direction divided by the base lengths, weights summing to 2
    want = (u / base[0]) * 2.0 / np.sum(u / base[0])
    np.testing.assert_allclose(w, np.stack([want, want]), rtol=1e-9)
    # its posterior variance is the prior's / (1 + ratio): identified (below half)
    post_sd = np.asarray(out["sd"](post))
    prior_sd = np.asarray(out["sd"](prior))
    np.testing.assert_allclose(post_sd / prior_sd, 1.0 / np.sqrt(2.3), rtol=1e-9)
    assert np.all(post_sd**2 < HALF_VAR * prior_sd**2)


def test_a_weak_walk_leaves_every_combination_to_the_prior():
    jac, prior, base, post, _ = _case(ratio=0.8)
    out = calib.leg_identifiability(jac, prior, base)
    assert float(np.asarray(out["ratio"])[0]) == pytest.approx(0.8, rel=1e-9)
    ratio_var = (np.asarray(out["sd"](post)) / np.asarray(out["sd"](prior))) ** 2
    assert np.all(ratio_var > HALF_VAR)


def test_correlated_prior_and_two_walks():
    """No height given: the prior couples the scales (a shared stature factor); two walks at
    different knee excursions see two directions. The generalised eigenvalues are the
    ratios of data to prior information, checked against the posterior directly."""
    sd_c, sd_l = 0.053, 0.04
    prior = np.full((2, 2), sd_c**2) + np.eye(2) * sd_l**2
    jac = np.array([[10.0, 23.0], [14.0, 19.0]])
    base = np.array([[0.41, 0.43], [0.42, 0.43]])
    out = calib.leg_identifiability(jac, prior, base)
    post = np.linalg.inv(np.linalg.inv(prior) + jac.T @ jac)
    w = np.asarray(out["weights"])
    np.testing.assert_allclose(w.sum(-1), 2.0, rtol=1e-12)
    for side in range(2):
        b = w[side] * base[side]  # the combination's coefficients on the scales
        r = (b @ post @ b) / (b @ prior @ b)
        assert r == pytest.approx(1.0 / (1.0 + float(np.asarray(out["ratio"])[0])), rel=1e-9)
    # the top combination is the best any functional of the scales does: its variance ratio
    # is the smallest over a grid of directions
    angles = np.linspace(0, np.pi, 721)
    cand = np.stack([np.cos(angles), np.sin(angles)], -1)
    ratios = np.einsum("ki,ij,kj->k", cand, post, cand) / np.einsum(
        "ki,ij,kj->k", cand, prior, cand
    )
    assert 1.0 / (1.0 + float(np.asarray(out["ratio"])[0])) <= ratios.min() + 1e-12


def test_jit_vmap_grad_against_scipy():
    """Under jit and vmap the ratios are SciPy's generalised eigenvalues of (JᵀJ, P⁻¹) and the
    weights the eager ones; the top ratio's gradient in the Jacobian matches central
    differences (distinct eigenvalues)."""
    import jax
    import jax.numpy as jnp
    from scipy.linalg import eigh

    prior = np.full((2, 2), 0.053**2) + np.eye(2) * 0.04**2
    base = np.array([[0.41, 0.43], [0.42, 0.43]])
    jacs = np.stack([np.array([[10.0, 23.0], [14.0, 19.0]]) * s for s in (0.6, 1.0, 1.7)])

    def top(jac):
        out = calib.leg_identifiability(jac, prior, base)
        return out["ratio"], out["weights"]

    ratio_b, weights_b = jax.vmap(jax.jit(top))(jnp.asarray(jacs))
    for k, jac in enumerate(jacs):
        want = eigh(jac.T @ jac, np.linalg.inv(prior), eigvals_only=True)[::-1]
        np.testing.assert_allclose(np.asarray(ratio_b[k]), want, rtol=1e-9)
        np.testing.assert_allclose(np.asarray(weights_b[k]), np.asarray(top(jac)[1]), rtol=1e-12)

    def f(jac):
        return top(jac)[0][0]

    g = np.asarray(jax.grad(f)(jnp.asarray(jacs[1])))
    eps = 1e-6
    fd = np.zeros_like(jacs[1])
    for idx in np.ndindex(*jacs[1].shape):
        d = np.zeros_like(jacs[1])
        d[idx] = eps
        fd[idx] = (float(f(jacs[1] + d)) - float(f(jacs[1] - d))) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
