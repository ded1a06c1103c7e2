"""Finite-shot estimator and parameter shift: against Qiskit's BasicSimulator and the
binomial moments, with tolerances of 5 standard errors."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from qiskit import transpile
from qiskit.providers.basic_provider import BasicSimulator
from scipy.stats import binom

from qjax import quantum as q
from qjax.quantum import shots as qs

INPUTS = [((0.3, -0.4, 0.9), 0.7), ((1.2, 0.1, -1.4), -2.5), ((-0.2, 1.3, 0.4), 4.0),
          ((0.0, 0.0, 0.0), 1.5707963)]


def test_estimates_match_basic_simulator_counts():
    """Our Binomial(N, P1) sampler and Qiskit's BasicSimulator estimate the same P(1)."""
    sim = BasicSimulator()
    n_q = 200_000
    circuits = [transpile(q.to_qiskit(b, t), sim) for b, t in INPUTS]
    result = sim.run(circuits, shots=n_q, seed_simulator=123).result()
    n_ours = 200_000
    keys = jax.random.split(jax.random.key(0), len(INPUTS))
    for i, ((b, t), key) in enumerate(zip(INPUTS, keys)):
        p1_qiskit = result.get_counts(i).get("1", 0) / n_q
        est = q.shot_expval(key, jnp.array(b), t, n_ours)
        p1_ours = (1 - float(est)) / 2
        p = float(q.prob_one(jnp.array(b), t))
        sigma = math.sqrt(max(p * (1 - p), 1e-12) * (1 / n_q + 1 / n_ours))
        assert abs(p1_ours - p1_qiskit) < 5 * sigma + 1e-6, (i, p1_ours, p1_qiskit)
        assert abs(p1_qiskit - p) < 5 * math.sqrt(max(p * (1 - p), 1e-12) / n_q) + 1e-6


@pytest.mark.parametrize("shots", [1, 7, 64, 1024])
def test_estimator_mean_and_variance(shots):
    """Mean <Z>, variance (1 - <Z>^2)/N, each within 5 standard errors."""
    beta, theta = jnp.array([0.3, -0.4, 0.9]), 0.7
    z = float(q.expval(beta, theta))
    m = 40_000
    keys = jax.random.split(jax.random.key(shots), m)
    est = np.asarray(jax.vmap(lambda k: q.shot_expval(k, beta, theta, shots))(keys),
                     dtype=np.float64)
    assert set(np.unique(np.round((1 - est) / 2 * shots, 3))) <= set(range(shots + 1))
    var = (1 - z**2) / shots
    assert abs(est.mean() - z) < 5 * math.sqrt(var / m)
    # Var of the sample variance from the exact fourth central moment of 1 - 2k/N.
    k = np.arange(shots + 1)
    pk = binom.pmf(k, shots, (1 - z) / 2)
    mu4 = np.sum(pk * ((1 - 2 * k / shots) - z) ** 4)
    se_var = math.sqrt((mu4 - var**2) / m)
    assert abs(est.var(ddof=1) - var) < 5 * se_var


def test_estimator_jit_vmap_over_keys_and_inputs():
    beta = jax.random.uniform(jax.random.key(0), (16, 3), minval=-1.5, maxval=1.5)
    theta = jnp.linspace(-3, 3, 16)
    keys = jax.random.split(jax.random.key(1), 16)
    f = jax.jit(jax.vmap(lambda k, b, t: q.shot_expval(k, b, t, 256)))
    a = f(keys, beta, theta)
    assert a.shape == (16,)
    np.testing.assert_array_equal(a, f(keys, beta, theta))  # same keys, same draws
    assert not np.array_equal(a, f(jax.random.split(jax.random.key(2), 16), beta, theta))
    # shots can be an array leaf (swept without recompiling)
    g = jax.jit(lambda n: q.shot_expval(keys[0], beta, theta, n))
    assert g(jnp.float32(128)).shape == (16,) and g(jnp.float32(4096)).shape == (16,)


def test_parameter_shift_exact_equals_autodiff():
    rng = np.random.default_rng(3)
    beta = jnp.asarray(rng.uniform(-1.5, 1.5, (50, 3)), jnp.float32)
    theta = jnp.float32(0.37)
    g_ps = jax.grad(lambda t, b: qs.parameter_shift_expval(b, t).sum(), argnums=(0, 1))(
        theta, beta)
    g_ad = jax.grad(lambda t, b: q.expval(b, t).sum(), argnums=(0, 1))(theta, beta)
    np.testing.assert_allclose(g_ps[0], g_ad[0], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(g_ps[1], g_ad[1], rtol=1e-5, atol=1e-6)
    # per-element theta too
    th = jnp.asarray(rng.uniform(-3, 3, 50), jnp.float32)
    np.testing.assert_allclose(
        jax.grad(lambda t: qs.parameter_shift_expval(beta, t).sum())(th),
        jax.grad(lambda t: q.expval(beta, t).sum())(th), rtol=1e-5, atol=1e-6)


def assert_parameter_shift_moments(grads, beta, theta, shots):
    """Sample mean = exact d<Z>/dtheta within 5 standard errors; sample variance =
    [(1-f+^2) + (1-f-^2)] / (4N) within 10 % (~5 sigma for 20k samples)."""
    m = len(grads)
    exact = float(jax.grad(lambda t: q.expval(beta, t))(theta))
    fp = float(q.expval(beta, theta + math.pi / 2))
    fm = float(q.expval(beta, theta - math.pi / 2))
    var = ((1 - fp**2) + (1 - fm**2)) / (4 * shots)
    assert abs(grads.mean() - exact) < 5 * math.sqrt(var / m)
    assert abs(grads.var() - var) < 0.1 * var


@pytest.mark.parametrize("shots", [64, 1024])
def test_shot_parameter_shift_unbiased(shots):
    """grad of the N-shot PQC is (f(t+pi/2) - f(t-pi/2))/2 with fresh shots per term:
    mean = exact gradient, variance = [(1-f+^2) + (1-f-^2)] / (4N)."""
    beta = jnp.array([0.3, -0.4, 0.9])
    theta = jnp.float32(0.7)
    m = 20_000
    keys = jax.random.split(jax.random.key(10 + shots), m)
    grads = np.asarray(jax.vmap(jax.grad(lambda t, k: q.shot_expval(k, beta, t, shots)))(
        jnp.broadcast_to(theta, (m,)), keys), dtype=np.float64)
    assert_parameter_shift_moments(grads, beta, theta, shots)
    # the gradient is a difference of two shot estimates: on the grid of 1/N steps
    np.testing.assert_allclose(grads * shots, np.round(grads * shots), atol=1e-3)
    # the beta gradient is parameter shift too (unbiased)
    gb = np.asarray(jax.vmap(jax.grad(lambda b, k: q.shot_expval(k, b, theta, shots)))(
        jnp.broadcast_to(beta, (m, 3)), keys), dtype=np.float64)
    exact_b = np.asarray(jax.grad(lambda b: q.expval(b, theta))(beta))
    assert np.all(np.abs(gb.mean(0) - exact_b) < 5 * np.sqrt(0.5 / shots / m))


def test_shot_gradient_broadcast_theta():
    """A scalar theta shared by a batch gets the summed gradient (as autodiff would)."""
    beta = jax.random.uniform(jax.random.key(0), (32, 3), minval=-1.5, maxval=1.5)
    g = jax.grad(lambda t: q.shot_expval(jax.random.key(1), beta, t, 100_000).sum())(0.4)
    exact = jax.grad(lambda t: q.expval(beta, t).sum())(0.4)
    assert abs(float(g) - float(exact)) < 5 * math.sqrt(32 * 0.5 / 100_000)


def test_pqc_modes():
    beta, theta = jnp.array([0.3, -0.4, 0.9]), 0.7
    assert float(q.pqc_expval(None, beta, theta)) == pytest.approx(float(q.expval(beta, theta)))
    est = q.pqc_expval(jax.random.key(0), beta, theta, shots=128)
    assert float(est) * 128 == pytest.approx(round(float(est) * 128), abs=1e-3)
    with pytest.raises(ValueError, match="key"):
        q.pqc_expval(None, beta, theta, shots=128)


@pytest.mark.parametrize("shots", [0, -3, 1.5, float("nan"), float("inf"), True, "many"])
def test_bad_shots_refused(shots):
    with pytest.raises(ValueError, match="shots"):
        q.shot_expval(jax.random.key(0), jnp.zeros(3), 0.1, shots)


@pytest.mark.parametrize("shots", [64, 1024])
def test_observed_estimate_forward_and_gradient(shots):
    """observed_shot_expval returns the measured z unchanged; its gradient is the N-shot
    parameter shift (mean = exact gradient, variance [(1-f+^2) + (1-f-^2)] / (4N))."""
    beta = jnp.array([0.3, -0.4, 0.9])
    theta = jnp.float32(0.7)
    z = jnp.float32(0.123)
    assert q.observed_shot_expval(z, jax.random.key(0), beta, theta, shots) == z
    m = 20_000
    keys = jax.random.split(jax.random.key(20 + shots), m)
    grads = np.asarray(jax.vmap(jax.grad(
        lambda t, k: q.observed_shot_expval(z, k, beta, t, shots)))(
        jnp.broadcast_to(theta, (m,)), keys), dtype=np.float64)
    assert_parameter_shift_moments(grads, beta, theta, shots)
    with pytest.raises(ValueError, match="shape"):
        q.observed_shot_expval(jnp.zeros(3), jax.random.key(0), beta, theta, shots)
