"""Returns, advantages and losses against hand-computed / direct numpy references."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qjax.agents import (
    actor_loss,
    critic_loss,
    discounted_returns,
    huber,
    masked_mean,
    normalize_over_valid,
)


def _np_returns(r, d, valid, v_final, gamma):
    out = np.zeros(len(r))
    nxt = v_final
    for k in range(len(r) - 1, -1, -1):
        if valid[k]:
            nxt = r[k] + gamma * nxt * (1.0 - d[k])
        out[k] = nxt
    return out


def test_returns_terminated_hand_example():
    # 3 valid steps, terminated at step 2, then 2 padded steps; V(s_T) must not count
    r = jnp.array([1.0, 1.0, 1.0, 0.0, 0.0])
    d = jnp.array([False, False, True, False, False])
    valid = jnp.array([True, True, True, False, False])
    got = discounted_returns(r, d, valid, jnp.asarray(100.0), 0.5)
    # R2 = 1; R1 = 1 + 0.5*1 = 1.5; R0 = 1 + 0.5*1.5 = 1.75
    np.testing.assert_allclose(got[:3], [1.75, 1.5, 1.0], rtol=0, atol=1e-6)


def test_returns_truncated_hand_example():
    # truncated after 3 steps (no termination): R_next = V(s_T) = 8
    r = jnp.array([1.0, 1.0, 1.0])
    d = jnp.array([False, False, False])
    valid = jnp.array([True, True, True])
    got = discounted_returns(r, d, valid, jnp.asarray(8.0), 0.5)
    # R2 = 1 + 0.5*8 = 5; R1 = 1 + 2.5 = 3.5; R0 = 1 + 1.75 = 2.75
    np.testing.assert_allclose(got, [2.75, 3.5, 5.0], atol=1e-6)
    # and the padded variant of the same truncated episode gives the same valid returns
    got_pad = discounted_returns(jnp.array([1.0, 1.0, 1.0, 0.0]),
                                 jnp.array([False] * 4),
                                 jnp.array([True, True, True, False]), jnp.asarray(8.0), 0.5)
    np.testing.assert_allclose(got_pad[:3], got, atol=1e-6)


def test_returns_random_against_numpy():
    rng = np.random.default_rng(0)
    for _ in range(5):
        t = 12
        length = rng.integers(1, t + 1)
        valid = np.arange(t) < length
        r = np.where(valid, rng.uniform(0, 1, t), 0.0)
        d = np.zeros(t, bool)
        if rng.uniform() < 0.5:
            d[length - 1] = True
        v_final = rng.normal()
        want = _np_returns(r, d, valid, v_final, 0.9)
        got = discounted_returns(jnp.asarray(r, jnp.float32), jnp.asarray(d),
                                 jnp.asarray(valid), jnp.asarray(v_final, jnp.float32), 0.9)
        np.testing.assert_allclose(np.asarray(got)[valid], want[valid], rtol=1e-5, atol=1e-5)


def test_bootstrap_value_gets_no_gradient():
    def f(v):
        return discounted_returns(jnp.ones(3), jnp.zeros(3, bool), jnp.ones(3, bool), v,
                                  0.9).sum()

    assert float(jax.grad(f)(jnp.asarray(2.0))) == 0.0


def test_losses_against_numpy():
    rng = np.random.default_rng(1)
    t = 10
    valid = np.arange(t) < 7
    logp = np.log(rng.uniform(0.1, 1.0, t))
    adv = rng.normal(size=t)
    values = rng.normal(size=t) * 3
    rets = rng.normal(size=t) * 3
    delta = 1.3
    want_actor = -np.sum(adv[valid] * logp[valid]) / valid.sum()
    e = rets[valid] - values[valid]
    h = np.where(np.abs(e) <= delta, 0.5 * e**2, delta * (np.abs(e) - 0.5 * delta))
    want_critic = h.mean()
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    assert float(actor_loss(f32(logp), f32(adv), jnp.asarray(valid))) == pytest.approx(
        want_actor, rel=1e-5)
    assert float(critic_loss(f32(values), f32(rets), jnp.asarray(valid), delta)) == \
        pytest.approx(want_critic, rel=1e-5)
    np.testing.assert_allclose(huber(f32(e), delta), h, rtol=1e-5, atol=1e-6)


def test_loss_gradients_flow_only_where_they_should():
    valid = jnp.array([True, True, False])
    adv = jnp.array([1.0, -2.0, 5.0])
    # actor: d/dlogp = -A/T_valid on valid steps, 0 on padding; no gradient into A
    g_logp, g_adv = jax.grad(actor_loss, argnums=(0, 1))(jnp.zeros(3), adv, valid)
    np.testing.assert_allclose(g_logp, [-0.5, 1.0, 0.0])
    np.testing.assert_allclose(g_adv, 0.0)
    # critic: the target R is a constant
    g_v, g_r = jax.grad(critic_loss, argnums=(0, 1))(jnp.zeros(3), jnp.array([0.5, 3.0, 9.0]),
                                                     valid, 1.0)
    np.testing.assert_allclose(g_v, [-0.25, -0.5, 0.0])
    np.testing.assert_allclose(g_r, 0.0)


def test_normalize_over_valid():
    x = jnp.array([1.0, 2.0, 3.0, 100.0])
    valid = jnp.array([True, True, True, False])
    got = np.asarray(normalize_over_valid(x, valid))[:3]
    ref = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(got, (ref - ref.mean()) / (ref.std() + 1e-8), rtol=1e-5)


def test_normalize_over_valid_does_not_depend_on_the_batch():
    """Vmapped over agents, the standardised returns of an agent are the same bit for bit
    in a batch of any size (``jnp.sum``'s reduction rounds a 500-step episode differently
    in batches of up to 8 agents than of 50), and the fixed-order mean is the float64 mean
    to float32 rounding."""
    x = jax.random.normal(jax.random.key(1), (50, 500)) * 30.0 + 50.0
    valid = jnp.arange(500)[None] < jax.random.randint(jax.random.key(2), (50, 1), 10, 500)
    f = jax.jit(jax.vmap(normalize_over_valid))
    full = np.asarray(f(x, valid))
    for n in (1, 2, 3, 5, 8, 10, 25):
        np.testing.assert_array_equal(np.asarray(f(x[:n], valid[:n])), full[:n])
    xs, vs = np.asarray(x, np.float64), np.asarray(valid)
    ref = np.array([r[v].mean() for r, v in zip(xs, vs)])
    got = np.asarray(jax.vmap(masked_mean)(x, valid))
    np.testing.assert_allclose(got, ref, rtol=4 * np.finfo(np.float32).eps * np.log2(512))
    assert float(masked_mean(x[0], jnp.zeros(500, bool))) == 0.0


def test_returns_over_a_given_length_are_the_full_recursion():
    """``length`` (the batch's last step, how the trainer calls it) gives the full scan's
    values bit for bit, padded steps included, also vmapped with one shared length."""
    rng = np.random.default_rng(1)
    t, n = 40, 6
    lengths = rng.integers(1, 30, n)
    valid = np.arange(t)[None, :] < lengths[:, None]
    r = jnp.asarray(np.where(valid, rng.uniform(0, 1, (n, t)), 0.0), jnp.float32)
    d = np.zeros((n, t), bool)
    d[np.arange(n), lengths - 1] = rng.uniform(size=n) < 0.5
    v_final = jnp.asarray(rng.normal(size=n), jnp.float32)

    def f(length):
        return jax.vmap(lambda *a: discounted_returns(*a, 0.95, length=length))(
            r, jnp.asarray(d), jnp.asarray(valid), v_final)

    full = jax.vmap(lambda *a: discounted_returns(*a, 0.95))(r, jnp.asarray(d),
                                                             jnp.asarray(valid), v_final)
    for length in (int(lengths.max()), t):
        np.testing.assert_array_equal(np.asarray(jax.jit(f)(length)), np.asarray(full))
    for i in range(n):
        want = _np_returns(np.asarray(r[i]), d[i], valid[i], float(v_final[i]), 0.95)
        np.testing.assert_allclose(np.asarray(full[i])[valid[i]], want[valid[i]], rtol=1e-5)


def test_weighted_block_losses_sum_to_the_episode_means():
    """Summed over an episode's blocks with w_k = valid_k / T_valid, the block-weighted
    losses are the masked means (float64 NumPy reference)."""
    from qjax.agents import weighted_actor_loss, weighted_critic_loss

    rng = np.random.default_rng(3)
    n_blocks, block, length, delta = 4, 5, 13, 0.7
    valid = np.arange(n_blocks * block) < length
    w = valid / length
    logp = np.log(rng.uniform(0.05, 1.0, n_blocks * block))
    adv = rng.normal(size=n_blocks * block)
    v = rng.normal(size=n_blocks * block)
    ret = v + rng.normal(size=n_blocks * block) * 2
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    a = sum(float(weighted_actor_loss(f32(logp[b::n_blocks]), f32(adv[b::n_blocks]),
                                      f32(w[b::n_blocks]))) for b in range(n_blocks))
    c = sum(float(weighted_critic_loss(f32(v[b::n_blocks]), f32(ret[b::n_blocks]),
                                       f32(w[b::n_blocks]), delta)) for b in range(n_blocks))
    err = np.abs(ret - v)
    h = np.where(err <= delta, 0.5 * err**2, delta * (err - 0.5 * delta))
    np.testing.assert_allclose(a, -np.sum(adv * logp * valid) / length, rtol=1e-5)
    np.testing.assert_allclose(c, np.sum(h * valid) / length, rtol=1e-5)
    np.testing.assert_allclose(a, float(actor_loss(f32(logp), f32(adv), f32(valid) > 0)),
                               rtol=1e-5)
    np.testing.assert_allclose(c, float(critic_loss(f32(v), f32(ret), f32(valid) > 0,
                                                    delta)), rtol=1e-5)


def test_policy_entropy_against_analytic():
    """H(softmax(l)) = -Σ π log π: log 2 for equal logits, → 0 as one logit dominates, and
    its gradient dH/dl_i = -π_i (log π_i + H) (float64 NumPy)."""
    from qjax.agents import policy_entropy, weighted_entropy

    np.testing.assert_allclose(float(policy_entropy(jnp.zeros(2))), np.log(2), rtol=1e-6)
    assert float(policy_entropy(jnp.array([30.0, -30.0]))) < 1e-20
    rng = np.random.default_rng(4)
    logits = rng.normal(size=(6, 2)) * 3
    p = np.exp(logits - logits.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    want = -np.sum(p * np.log(p), axis=1)
    np.testing.assert_allclose(policy_entropy(jnp.asarray(logits, jnp.float32)), want,
                               rtol=1e-5)
    w = rng.uniform(size=6)
    np.testing.assert_allclose(float(weighted_entropy(jnp.asarray(logits, jnp.float32),
                                                      jnp.asarray(w, jnp.float32))),
                               np.sum(w * want), rtol=1e-5)
    grad = jax.grad(lambda x: jnp.sum(policy_entropy(x)))(jnp.asarray(logits, jnp.float32))
    np.testing.assert_allclose(grad, -p * (np.log(p) + want[:, None]), rtol=1e-4, atol=1e-6)
