"""The whole-chain loss (jaxmocap.calibrate._chain_loss): gradients, jit/vmap, the fit.

Two simulated 4 m straight walks at 50 Hz (about 9 s each, one length: every jitted function
compiles once for both): ``"ideal"`` sensors for the fit, ``"mpu6050"`` noise for the
gradients (on noise-free data the soft stance is saturated: its gradient with respect to the
threshold is exactly zero, which the fit test checks is reported).

Compilation is most of this module's time with a cold cache, so the derivative and vmap
tests share two compiled functions (forward-mode derivatives with the residuals, vmapped
over two points or subjects; the residuals unbatched), and the fit compiles once for both
of its subjects.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco")

import jaxmocap as jm  # noqa: E402
import jaxmocap.calibrate as calib  # noqa: E402

HEIGHT, LONG, ROUTE_M = 1.75, 1.05, 4.0


def _walk(model):
    from jaxmocap.sim import simulate_walk, straight

    base = jm.default_skeleton(HEIGHT)
    true = dataclasses.replace(base, thigh_m=base.thigh_m * LONG, shank_m=base.shank_m * LONG)
    trial = simulate_walk(true, None, straight(ROUTE_M), model, 50.0, 0)
    trial = trial.with_meta(subject={"id": "c13", "height_m": HEIGHT})
    return calib.prepare_chain_walk(trial, ROUTE_M), true


@pytest.fixture(scope="module")
def ideal():
    return _walk("ideal")


@pytest.fixture(scope="module")
def noisy():
    return _walk("mpu6050")


@pytest.fixture(scope="module")
def prior():
    return calib.chain_prior(height_m=HEIGHT)


GRAD_NAMES = calib.CHAIN_PARAMETERS  # every parameter kind, and any added later


@pytest.fixture(scope="module")
def compiled(prior):
    """The two compiled functions both tests share (compilation is most of this module's
    time), over the flat vector ``y`` of every parameter: ``pairs(Y, V, walks)`` -> the
    residuals ``r(y_k)`` and forward-mode derivatives ``J(y_k) v_k`` at two points at once
    (vmapped over a leading axis of two: two subjects, or two columns, or the two points of
    a central difference), and ``single(y, walk)`` -> ``r(y)`` unbatched."""
    cfg = calib.ChainLossConfig()

    def residuals(y, walk):
        p = calib.unflatten_chain_params(y, prior.mean, GRAD_NAMES)
        return calib.chain_residuals(p, walk, prior, cfg)

    def tangent(y, v, walk):
        return jax.jvp(lambda x: residuals(x, walk), (y,), (v,))

    pairs = jax.jit(jax.vmap(tangent))
    return pairs, jax.jit(residuals)


def _stack(*trees):
    return jax.tree.map(lambda *a: jnp.stack(a), *trees)


def test_derivatives_match_finite_differences(noisy, prior, compiled):
    """d residuals / d parameter through filter, stance, kinematics and displacement, for
    every parameter kind (lengths, hip width, threshold, softness, heading bias, both VQF
    gains, a mounting correction), against central differences: per residual (the Jacobian
    column LM's jacfwd builds), and for the loss' gradient ``Jᵀ r`` (reverse mode is the
    transpose of this forward mode)."""
    walk, _ = noisy
    pairs, _ = compiled
    # the gains off the sample grid: VQF's low-passes start as a running mean over the first
    # tau seconds, so the loss jumps where tau crosses a multiple of dt (at the default
    # tau_acc = 3 s = 150 samples a central difference read 1e5 against a gradient of 69)
    at = dataclasses.replace(
        prior.mean,
        log_tau_acc=jnp.log(jnp.asarray(2.826)),
        log_tau_mag=jnp.log(jnp.asarray(7.906)),
        heading_bias_rad=jnp.asarray(0.05),
        mounting_rotvec=jnp.full((7, 3), 0.01),
    )
    y = np.asarray(calib.flatten_chain_params(at, GRAD_NAMES))
    walks = calib.stack_chain_walks([walk, walk])
    eye = np.eye(y.shape[0])
    # columns: the nine scalars, then mounting_rotvec of the left thigh (x) and right foot (z)
    cols = list(range(9)) + [9 + 1 * 3 + 0, 9 + 6 * 3 + 2]
    jac = {}
    for i, j in zip(cols[0::2], cols[1::2] + [cols[0]]):
        r, t = pairs(jnp.asarray(np.stack([y, y])), jnp.asarray(eye[[i, j]]), walks)
        jac[i], jac[j] = np.asarray(t[0]), np.asarray(t[1])
    r0 = np.asarray(r[0])
    h = 1e-5
    for i in cols:
        pts = jnp.asarray(np.stack([y + h * eye[i], y - h * eye[i]]))
        rr, _ = pairs(pts, jnp.asarray(eye[[i, i]]), walks)
        rr = np.asarray(rr)
        fd = (rr[0] - rr[1]) / (2 * h)
        scale = max(1.0, float(np.abs(fd).max()))
        np.testing.assert_allclose(jac[i], fd, rtol=2e-3, atol=1e-4 * scale, err_msg=str(i))
        g_fd = (0.5 * np.sum(rr[0] ** 2) - 0.5 * np.sum(rr[1] ** 2)) / (2 * h)
        g = float(jac[i] @ r0)  # d (½‖r‖²) / d y_i
        assert g == pytest.approx(g_fd, rel=2e-3, abs=1e-4 * max(1.0, abs(g_fd))), i
    moving = [i for i in cols if i != 4]  # the threshold: see the fit test
    assert all(np.abs(jac[i]).max() > 0 for i in moving)


def test_jit_and_vmap_equal_single_calls(noisy, ideal, prior, compiled):
    """The residuals vmapped over two subjects (the two walks; other lengths and gains for
    the second) equal unbatched jitted calls."""
    pairs, single = compiled
    m = prior.mean
    other = dataclasses.replace(m, thigh_m=m.thigh_m * 1.03, log_tau_acc=m.log_tau_acc + 0.2)
    ys = [calib.flatten_chain_params(p, GRAD_NAMES) for p in (m, other)]
    walks = [noisy[0], ideal[0]]
    one = [np.asarray(single(y, w)) for y, w in zip(ys, walks)]
    assert np.max(np.abs(one[1] - one[0])) > 1e-3  # the two subjects differ
    r, _ = pairs(_stack(*ys), jnp.zeros((2, ys[0].shape[0])), calib.stack_chain_walks(walks))
    np.testing.assert_allclose(np.asarray(r), np.stack(one), rtol=1e-9, atol=1e-9)


def test_fit_recovers_lengths_through_own_orientations(ideal, prior):
    """Noise-free walk, the pipeline's own orientations (nothing from the reference's
    orientations), the fk method's distance and path. (a) Targets the chain itself makes at
    known parameters (route length and reference path at thigh +5 %, shank +4 %): the fit of
    thigh, shank and the threshold recovers both lengths to 1 mm from the prior mean (with
    foot and hip width fitted too they came back 3 and 9 mm off: the fk path hardly sees
    them, and their priors hold them); the threshold is reported as not identified (the fk
    chain's support is held fixed). (b) The simulator's own route and reference path, at
    these weights (1 mm path sd): thigh + shank within 10 % of the truth only; it came out
    7.6 % short, the chain's own path error at the true lengths (its distance there is
    +1.5 % long) put into the legs. Both subjects in one compiled call."""
    walk, true = ideal
    # data far stronger than the priors (4-8 % of each length), so that what the data
    # identify is not pulled back to the prior mean
    cfg = calib.ChainLossConfig(
        reference_sd_m=1e-3, distance_sd_frac=1e-3, use_zupt=False, max_steps=80
    )
    names = ("thigh_m", "shank_m", "stance_threshold")
    m = prior.mean
    known = dataclasses.replace(m, thigh_m=m.thigh_m * 1.05, shank_m=m.shank_m * 1.04)
    made = calib.chain_made_targets(known, walk, cfg)
    walks = calib.stack_chain_walks([made, walk])
    priors = jax.tree.map(lambda *a: jnp.stack(a), prior, prior)
    fits = calib.fit_chains(walks, priors, cfg, fit=names)
    assert np.all(np.asarray(fits.ok)), fits.result
    lengths = ("thigh_m", "shank_m")
    got = {k: float(np.asarray(getattr(fits.params, k))[0]) for k in lengths}
    want = {k: float(getattr(known, k)) for k in lengths}
    for k in lengths:
        assert got[k] == pytest.approx(want[k], abs=1e-3), (got, want, fits.steps)
    one = jax.tree.map(lambda x: x[0], fits)
    cols = list(one.column_names)
    assert not bool(np.asarray(one.identified)[cols.index("stance_threshold")])
    assert "stance_threshold" in one.note()
    # (b) against the simulator's truth
    got_sum = float(np.asarray(fits.params.thigh_m)[1] + np.asarray(fits.params.shank_m)[1])
    true_sum = float(np.mean(np.asarray(true.thigh_m + true.shank_m)))
    assert got_sum == pytest.approx(true_sum, rel=0.10)


def test_fit_names_are_checked(ideal, prior):
    with pytest.raises(ValueError, match="fit"):
        calib.fit_chain(ideal[0], prior, fit=("thigh", "shank_m"))
