"""The simulator for every finite input: sincos/expval in [-1, 1] and within float32
accuracy of float64 NumPy up to |x| = 3e38 (both exact reductions of large |x|), unchanged
bit for bit in the normal range;
the binomial sampler refuses invalid n and p in eager calls."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qjax.quantum import circuit, expval
from qjax.quantum.circuit import sincos
from qjax.quantum.sampling import MAX_N, binomial


def _huge(n=4000, seed=0):
    """float32 values spread over every decade from 1 to 1e30, both signs, and 3e38."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(1, 10, n) * 10.0 ** rng.integers(0, 31, n) * rng.choice([-1, 1], n)
    return np.concatenate([x, [1e10, -1e10, 1e30, -1e30, 3e38, 1e5, 1.00001e5]]).astype(
        np.float32)


@pytest.mark.parametrize("how", ["eager", "jit", "vmap"])
def test_sincos_matches_float64_numpy_for_every_magnitude(how):
    x = _huge()
    f = {"eager": sincos, "jit": jax.jit(sincos),
         "vmap": jax.vmap(jax.vmap(sincos))}[how]
    arg = jnp.asarray(x if how != "vmap" else x[: len(x) // 7 * 7].reshape(7, -1))
    s, c = (np.asarray(v, np.float64).ravel() for v in f(arg))
    ref = x[: s.size].astype(np.float64)
    # float32 rounding of the result (the argument itself is exact: a float32)
    assert np.max(np.abs(s - np.sin(ref))) < 2e-7
    assert np.max(np.abs(c - np.cos(ref))) < 2e-7


def _near_multiples_of_pi(n=60_000, seed=5):
    """float32 values just off k pi 2**j (the hardest cases of the reduction: r is tiny)
    and spread over every exponent of float32 above 1e5."""
    rng = np.random.default_rng(seed)
    k = rng.integers(1, 2**24, n).astype(np.float64)
    x = (k * np.pi * 2.0 ** rng.integers(0, 103, n) * rng.choice([-1, 1], n)).astype(
        np.float32)
    return x[np.abs(x) > 1e5]


@pytest.mark.parametrize("huge", ["xla", "integers"])
@pytest.mark.parametrize("how", ["jit", "vmap"])
def test_huge_reductions_match_float64_near_multiples_of_pi(huge, how):
    """Both exact reductions of |x| > 1e5 (XLA's sin/cos; integer Payne-Hanek) within
    float32 rounding of float64 NumPy, near multiples of pi too, batched and under vmap;
    inf and NaN give NaN."""
    x = np.concatenate([_huge(20_000, seed=6), _near_multiples_of_pi()])
    x = x[: x.size // 8 * 8]
    f = jax.jit(lambda t: sincos(t, huge=huge))
    if how == "vmap":
        f = jax.vmap(f)
    got = [np.asarray(v, np.float64).ravel()
           for v in f(jnp.asarray(x if how == "jit" else x.reshape(-1, 8)))]
    ref = x.astype(np.float64)
    assert np.max(np.abs(got[0] - np.sin(ref))) < 2e-7
    assert np.max(np.abs(got[1] - np.cos(ref))) < 2e-7
    for v in sincos(jnp.asarray([np.inf, -np.inf, np.nan, 1e30], jnp.float32), huge=huge):
        assert np.all(np.isnan(np.asarray(v)[:3]))


def test_huge_reduction_by_integers_has_the_cosine_as_gradient():
    x = np.concatenate([_huge(2000, seed=7), _near_multiples_of_pi(4000, seed=8)])
    g = np.asarray(jax.grad(lambda t: jnp.sum(sincos(t, huge="integers")[0]))(
        jnp.asarray(x)), np.float64)
    # the polynomial's derivative at the exactly reduced angle: a few float32 roundings
    # (in the Cody-Waite range the same derivative reaches 2.5e-7)
    assert np.max(np.abs(g - np.cos(x.astype(np.float64)))) < 3e-7


def test_sincos_refuses_an_unknown_reduction():
    with pytest.raises(ValueError, match="huge must be"):
        sincos(jnp.zeros(3), huge="fast")


def test_expval_stays_in_range_and_matches_float64_for_huge_angles():
    x = _huge(1200, seed=1)
    rng = np.random.default_rng(2)
    beta = rng.uniform(-1.5, 1.5, (x.size, 3)).astype(np.float32)
    beta[::3, 0] = x[::3]  # huge encoding angles too
    z = np.asarray(expval(jnp.asarray(beta), jnp.asarray(x)), np.float64)
    b, t = beta.astype(np.float64), x.astype(np.float64)
    want = (np.sin(t) * (np.cos(b[:, 0]) * np.cos(b[:, 1]) * np.sin(b[:, 2])
                         + np.sin(b[:, 0]) * np.cos(b[:, 2]))
            - np.cos(t) * np.cos(b[:, 0]) * np.sin(b[:, 1]))
    assert np.all(np.abs(z) <= 1.0)
    assert np.max(np.abs(z - want)) < 1e-6
    # the case: theta = 1e10 gave 3.8e28
    assert abs(float(expval(jnp.zeros(3), 1e10))) <= 1.0


def test_gradient_for_huge_angles_is_the_cosine():
    x = _huge(500, seed=3)
    g = np.asarray(jax.vmap(jax.grad(lambda t: sincos(t)[0]))(jnp.asarray(x)), np.float64)
    assert np.all(np.isfinite(g))
    assert np.max(np.abs(g - np.cos(x.astype(np.float64)))) < 2e-7


@pytest.mark.parametrize("huge", ["xla", "integers"])
def test_normal_range_is_bit_identical_to_the_polynomial(huge):
    """Values for |x| <= 1e5 are the polynomial path's, bit for bit (training unchanged)."""
    rng = np.random.default_rng(4)
    x = jnp.asarray(np.concatenate([rng.uniform(-3.5, 3.5, 50_000),
                                    rng.uniform(-1e5, 1e5, 50_000)]).astype(np.float32))
    poly = jax.jit(circuit._sincos_poly)(x)
    for got, want in zip(sincos(x, huge=huge), poly):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    for got, want in zip(jax.vmap(lambda t: sincos(t, huge=huge))(x.reshape(100, -1)), poly):
        np.testing.assert_array_equal(np.asarray(got).ravel(), np.asarray(want))


@pytest.mark.parametrize("n, p, message", [
    (-1, 0.5, "n must be finite and >= 0"), (float("inf"), 0.5, "n must be finite"),
    (10, 1.5, r"p must lie in \[0, 1\]"), (10, -0.1, r"p must lie in \[0, 1\]"),
    (10, float("nan"), r"p must lie in \[0, 1\]"), (MAX_N + 1, 0.5, f"<= {MAX_N}"),
    (jnp.asarray([4.0, -2.0]), jnp.asarray([0.5, 0.5]), "n must be"),
])
def test_binomial_refuses_bad_n_and_p_in_eager_calls(n, p, message):
    with pytest.raises(ValueError, match=message):
        binomial(jax.random.key(0), n, jnp.asarray(p, jnp.float32))


def test_binomial_under_jit_marks_invalid_lanes_nan():
    n = jnp.asarray([10.0, -1.0, 10.0, 10.0, 10.0])
    p = jnp.asarray([0.5, 0.5, 1.5, -0.1, float("nan")])
    k = np.asarray(jax.jit(binomial)(jax.random.key(0), n, p))
    assert 0 <= k[0] <= 10 and np.all(np.isnan(k[1:]))
