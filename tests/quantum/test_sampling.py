"""The Binomial(n, p) sampler against the exact pmf (scipy.stats.binom): a chi-square
goodness-of-fit per case, judged at 5 standard deviations of the chi-square statistic."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import binom

from qjax.quantum.sampling import binomial, binomial_uniforms

DRAWS = 200_000


def chi_square_z(samples: np.ndarray, n: int, p: float) -> float:
    """(chi2 - df) / sqrt(2 df) of the samples against Binomial(n, p), bins with an expected
    count below 5 pooled into their tail."""
    samples = np.asarray(samples)
    assert np.all(samples == np.round(samples)) and samples.min() >= 0 and samples.max() <= n
    m = len(samples)
    counts = np.bincount(samples.astype(np.int64), minlength=n + 1).astype(np.float64)
    expected = m * binom.pmf(np.arange(n + 1), n, p)
    keep = expected >= 5
    lo, hi = np.flatnonzero(keep)[[0, -1]]
    obs = np.concatenate([[counts[:lo + 1].sum()], counts[lo + 1:hi], [counts[hi:].sum()]])
    exp = np.concatenate([[expected[:lo + 1].sum()], expected[lo + 1:hi],
                          [expected[hi:].sum()]])
    df = len(obs) - 1
    chi2 = float(np.sum((obs - exp) ** 2 / exp))
    return (chi2 - df) / math.sqrt(2 * df)


# BTRS (n q >= 10), inversion (n q < 10) either side of the switch, both tails, small n
CASES = [(1024, 0.5), (1024, 0.3), (1024, 0.93), (1024, 0.0098), (1024, 0.0097),
         (1024, 0.9991), (1024, 0.0004), (4096, 0.01), (64, 0.2), (7, 0.3), (1, 0.7),
         (20, 0.5)]


@pytest.mark.parametrize("n,p", CASES)
def test_matches_exact_pmf(n, p):
    key = jax.random.key(n * 7919 + int(p * 1e4))
    k = jax.jit(binomial)(key, n, jnp.full((DRAWS,), p, jnp.float32))
    assert abs(chi_square_z(np.asarray(k), n, p)) < 5


def test_vmap_per_lane_keys():
    """How the models call it: vmapped over per-element keys, scalar shape per call."""
    n, p = 1024, 0.37
    keys = jax.random.split(jax.random.key(1), DRAWS)
    k = jax.jit(jax.vmap(lambda kk: binomial(kk, n, jnp.float32(p))))(keys)
    assert abs(chi_square_z(np.asarray(k), n, p)) < 5


def test_fallback_rounds_are_exact():
    """With one proposal round up front, ~20 % of the lanes need the while loop's extra
    rounds: the distribution is still exact."""
    p6 = jnp.full((DRAWS,), 0.5, jnp.float32)
    k6 = np.asarray(binomial(jax.random.key(2), 1024, p6))
    for n, p in [(1024, 0.5), (300, 0.06)]:
        k = binomial(jax.random.key(2), n, jnp.full((DRAWS,), p, jnp.float32), rounds=1)
        assert abs(chi_square_z(np.asarray(k), n, p)) < 5
        if n == 1024:  # the one-round program really ran: other draws for many lanes
            assert 0.05 < np.mean(np.asarray(k) != k6) < 0.99


def test_array_n_and_edges():
    """Per-element n (a shot sweep), p in {0, 1} exact, float n floored; under jit (where
    invalid values cannot be refused) NaN p and negative or infinite n give NaN."""
    n = jnp.asarray([1.0, 7.0, 1024.0, 1024.0, 5.0, 9.9, float("inf"), -3.0])
    p = jnp.asarray([0.0, 1.0, 0.0, 1.0, float("nan"), 1.0, 0.5, 0.5])
    k = np.asarray(jax.jit(binomial)(jax.random.key(3), n, p))
    np.testing.assert_array_equal(k[:4], [0, 7, 0, 1024])
    assert k[5] == 9 and np.all(np.isnan(k[[4, 6, 7]]))
    ns = np.array([1, 7, 64, 1024])
    m = 50_000
    big_n = jnp.asarray(np.repeat(ns, m), jnp.float32)
    k = np.asarray(binomial(jax.random.key(4), big_n, jnp.full(big_n.shape, 0.42)))
    for i, nn in enumerate(ns):
        assert abs(chi_square_z(k[i * m:(i + 1) * m], int(nn), 0.42)) < 5


def test_empty_arrays_give_empty_counts():
    for shape in [(0,), (2, 0, 3)]:
        k = binomial(jax.random.key(5), 10, jnp.zeros(shape))
        assert k.shape == shape


def test_uniforms_drawn_ahead_give_the_same_counts():
    """``binomial_uniforms`` + ``uniforms=`` (how the trainer's rollout draws a block of
    steps at once) is ``binomial(key, ...)`` bit for bit, on both branches and the flip."""
    p = jnp.asarray([0.0, 0.003, 0.2, 0.5, 0.8, 0.9995, 1.0], jnp.float32)
    for i in range(20):
        key = jax.random.key(100 + i)
        u = binomial_uniforms(key, p.shape, p.dtype)
        np.testing.assert_array_equal(np.asarray(binomial(key, 1024, p, uniforms=u)),
                                      np.asarray(binomial(key, 1024, p)))
    # drawn for other rounds: the same as asking for those rounds
    u1 = binomial_uniforms(key, p.shape, p.dtype, rounds=1)
    np.testing.assert_array_equal(np.asarray(binomial(key, 1024, p, uniforms=u1)),
                                  np.asarray(binomial(key, 1024, p, rounds=1)))
    for bad in (u[:, :3], u[:2], u[0]):
        with pytest.raises(ValueError, match="uniforms must have shape"):
            binomial(jax.random.key(0), 1024, p, uniforms=bad)


def test_uniform01_is_uniform_and_its_two_words_independent():
    """``uniform01`` (both words of every threefry hash): chi-square of 64 equal bins at
    5 sigma of the statistic, in [0, 1), float32 on a 2^-23 grid, and the two words of one
    hash (``i`` and ``i + n/2``) uncorrelated within 5 standard errors; other dtypes and
    raw keys fall back to ``jax.random.uniform``."""
    from qjax.quantum.sampling import uniform01

    n, bins = 1 << 18, 64
    u = np.asarray(uniform01(jax.random.key(9), (n,)), np.float64)
    assert u.min() >= 0.0 and u.max() < 1.0
    assert np.all(u * 2**23 == np.round(u * 2**23))
    counts = np.bincount((u * bins).astype(int), minlength=bins)
    chi2 = np.sum((counts - n / bins) ** 2 / (n / bins))
    assert abs(chi2 - (bins - 1)) < 5 * math.sqrt(2 * (bins - 1)), chi2
    a, b = u[: n // 2] - 0.5, u[n // 2:] - 0.5
    corr = np.mean(a * b) / np.sqrt(np.mean(a * a) * np.mean(b * b))
    assert abs(corr) < 5 / math.sqrt(n // 2), corr
    # distinct keys, distinct streams; shapes
    assert not np.array_equal(np.asarray(uniform01(jax.random.key(1), (8,))),
                              np.asarray(uniform01(jax.random.key(2), (8,))))
    assert uniform01(jax.random.key(1), (3, 5)).shape == (3, 5)
    assert uniform01(jax.random.key(1)).shape == ()
    raw = jax.random.PRNGKey(3)
    np.testing.assert_array_equal(np.asarray(uniform01(raw, (4,))),
                                  np.asarray(jax.random.uniform(raw, (4,))))


def test_vmapped_counts_are_each_lanes_own():
    """Under vmap (the rollout's call: one count per agent) the batch runs with the lanes
    as its last axis; every lane's count is the one its own unbatched call gives, bit for
    bit: BTRS, the extra rounds (one round up front sends ~20 % of the lanes there, each
    drawing from its own key), inversion, the flip, an unbatched key, nested vmaps."""
    m = 512
    p = jax.random.uniform(jax.random.key(6), (m,)) ** jnp.linspace(0.2, 6.0, m)
    n = jnp.where(jnp.arange(m) % 3 == 0, 37.0, 4096.0)
    keys = jax.random.split(jax.random.key(7), m)
    for rounds in (1, 6):
        one = jax.jit(lambda k, nn, pp, r=rounds: binomial(k, nn, pp, rounds=r))
        lanes = np.array([one(keys[i], n[i], p[i]) for i in range(m)])
        batched = jax.jit(jax.vmap(lambda k, nn, pp, r=rounds: binomial(k, nn, pp, rounds=r)))
        np.testing.assert_array_equal(np.asarray(batched(keys, n, p)), lanes)
        if rounds == 1:  # the extra rounds ran for many lanes
            k6 = np.asarray(jax.vmap(binomial, (0, 0, 0))(keys, n, p))
            assert 0.05 < np.mean(lanes != k6) < 0.99
        nested = jax.jit(jax.vmap(jax.vmap(
            lambda k, nn, pp, r=rounds: binomial(k, nn, pp, rounds=r))))
        np.testing.assert_array_equal(
            np.asarray(nested(keys.reshape(16, 32), n.reshape(16, 32), p.reshape(16, 32))),
            lanes.reshape(16, 32))
    shared = jax.random.key(8)
    np.testing.assert_array_equal(
        np.asarray(jax.jit(jax.vmap(lambda pp: binomial(shared, 4096.0, pp, rounds=1)))(p)),
        np.array([binomial(shared, 4096.0, p[i], rounds=1) for i in range(m)]))
    # counts are piecewise constant in p: zero derivative, batched or not
    g = jax.grad(lambda pp: jax.vmap(binomial, (0, None, 0))(keys, 4096.0, pp).sum())(p)
    np.testing.assert_array_equal(np.asarray(g), np.zeros(m))
