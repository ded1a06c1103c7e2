"""Returns, advantages and the two losses of Algorithm 1 (episodic actor-critic).

All functions act on one padded episode of length ``T = max_steps`` (time on axis 0);
callers ``vmap`` over agents. Step ``k`` is *valid* if the episode was still running when
action ``a_k`` was taken; padded steps after the end carry ``valid = False`` and are
ignored by every sum.

The trainer sums each loss over fixed-length time blocks of an episode, so it uses the
*weighted* forms (:func:`weighted_actor_loss`, :func:`weighted_critic_loss`,
:func:`weighted_entropy`): with weights ``w_k = valid_k / T_valid`` their sums over an
episode's blocks are :func:`actor_loss`, :func:`critic_loss` and the mean entropy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from qjax.models.networks import pairwise_sum

__all__ = [
    "actor_loss",
    "critic_loss",
    "discounted_returns",
    "huber",
    "masked_mean",
    "normalize_over_valid",
    "policy_entropy",
    "weighted_actor_loss",
    "weighted_critic_loss",
    "weighted_entropy",
]


def discounted_returns(rewards: jax.Array, terminated: jax.Array, valid: jax.Array,
                       bootstrap_value: jax.Array, gamma: jax.Array | float,
                       length: jax.Array | int | None = None) -> jax.Array:
    """Bootstrapped returns ``R_k = r_k + γ R_{k+1} (1 - d_k)``, computed backwards.

    ``R_{T}`` (the value after the last valid step) is ``bootstrap_value`` = V(s_T): it
    counts when the episode was truncated (d = 0 at its last step) and is multiplied away
    when it terminated (d = 1). Padded steps pass ``R_next`` through unchanged, so the
    recursion starts at the last valid step wherever the episode ended.

    Args:
        rewards: ``(T,)`` r_k.
        terminated: ``(T,)`` bool d_k (1 only at a terminating step).
        valid: ``(T,)`` bool.
        bootstrap_value: scalar V(s_T) (treated as a constant: no gradient flows).
        gamma: discount, scalar.
        length: optional (may be traced, but not batched under ``vmap``): no valid step at
            or after it; the recursion then runs over the first ``length`` steps only (the
            same values, fewer iterations).
    Returns:
        ``(T,)`` R_k; padded steps hold the bootstrap value (ignore them).
    """
    gamma = jnp.asarray(gamma, rewards.dtype)
    not_done = 1.0 - terminated.astype(rewards.dtype)
    init = lax.stop_gradient(jnp.asarray(bootstrap_value, rewards.dtype))

    def back(r_next, xs):
        r, nd, v = xs
        r_k = jnp.where(v, r + gamma * r_next * nd, r_next)
        return r_k, r_k

    if length is None:
        _, returns = lax.scan(back, init, (rewards, not_done, valid), reverse=True)
        return returns
    n = rewards.shape[0]

    def body(i, carry):
        r_next, out = carry
        k = length - 1 - i
        r_k, _ = back(r_next, (rewards[k], not_done[k], valid[k]))
        return r_k, out.at[k].set(r_k)

    _, returns = lax.fori_loop(0, jnp.minimum(length, n), body,
                               (init, jnp.broadcast_to(init, rewards.shape)))
    return returns


def masked_mean(x: jax.Array, valid: jax.Array) -> jax.Array:
    """Mean of ``x`` (``(T,)``) over the valid steps (0 if none), summed in a fixed order
    (:func:`qjax.models.networks.pairwise_sum`): an agent's value, and the returns
    :func:`normalize_over_valid` standardises with it, do not depend on its batch."""
    w = valid.astype(x.dtype)
    return pairwise_sum(x * w) / jnp.maximum(jnp.sum(w), 1.0)


def normalize_over_valid(x: jax.Array, valid: jax.Array, eps: float = 1e-8) -> jax.Array:
    """``(x - mean) / (std + eps)`` with mean and (population) std over the valid steps."""
    mean = masked_mean(x, valid)
    std = jnp.sqrt(masked_mean((x - mean) ** 2, valid))
    return (x - mean) / (std + eps)


def actor_loss(log_prob: jax.Array, advantage: jax.Array, valid: jax.Array) -> jax.Array:
    """``L_actor = -(1/T_valid) Σ_k A_k log π(a_k|s_k)``; A is a constant (stop_gradient).

    Args:
        log_prob: ``(T,)`` log π(a_k|s_k).
        advantage: ``(T,)`` A_k = R_k - v_k.
        valid: ``(T,)`` bool.
    """
    return -masked_mean(lax.stop_gradient(advantage) * log_prob, valid)


def critic_loss(values: jax.Array, returns: jax.Array, valid: jax.Array,
                delta: jax.Array | float) -> jax.Array:
    """``L_critic = (1/T_valid) Σ_k H_δ(R_k - v_k)``; the target R is a constant.

    ``H_δ(e) = e²/2`` for ``|e| ≤ δ`` else ``δ (|e| - δ/2)`` (optax.huber_loss).
    """
    err = lax.stop_gradient(returns) - values
    return masked_mean(huber(err, jnp.asarray(delta, values.dtype)), valid)


def huber(err: jax.Array, delta: jax.Array | float) -> jax.Array:
    """``H_δ(e)``: ``e²/2`` for ``|e| ≤ δ``, else ``δ (|e| - δ/2)`` (elementwise)."""
    abs_err = jnp.abs(err)
    quad = jnp.minimum(abs_err, delta)
    return 0.5 * quad**2 + delta * (abs_err - quad)



def weighted_actor_loss(log_prob: jax.Array, advantage: jax.Array,
                        weight: jax.Array) -> jax.Array:
    """``-Σ_k w_k A_k log π(a_k|s_k)`` over one block; A is a constant (stop_gradient).

    With ``w_k = valid_k / T_valid`` the sum over an episode's blocks is :func:`actor_loss`.

    Args:
        log_prob: ``(B,)`` log π(a_k|s_k).
        advantage: ``(B,)`` A_k = R_k - v_k.
        weight: ``(B,)`` w_k (0 on padded steps).
    """
    return -jnp.sum(weight * lax.stop_gradient(advantage) * log_prob)


def weighted_critic_loss(values: jax.Array, returns: jax.Array, weight: jax.Array,
                         delta: jax.Array | float) -> jax.Array:
    """``Σ_k w_k H_δ(R_k - v_k)`` over one block; the target R is a constant.

    With ``w_k = valid_k / T_valid`` the sum over an episode's blocks is :func:`critic_loss`.

    Args:
        values: ``(B,)`` v_k.
        returns: ``(B,)`` R_k.
        weight: ``(B,)`` w_k.
        delta: Huber δ, scalar.
    """
    return jnp.sum(weight * huber(lax.stop_gradient(returns) - values, delta))


def policy_entropy(logits: jax.Array) -> jax.Array:
    """``H(π) = -Σ_a π_a log π_a`` (nats) of ``π = softmax(logits)`` over the last axis.

    Args:
        logits: ``(..., A)``.
    Returns:
        ``(...)`` entropies in ``[0, log A]``.
    """
    log_p = jax.nn.log_softmax(logits)
    return -jnp.sum(jnp.exp(log_p) * log_p, axis=-1)


def weighted_entropy(logits: jax.Array, weight: jax.Array) -> jax.Array:
    """``Σ_k w_k H(π(.|s_k))`` over one block (with ``w_k = valid_k / T_valid``: the
    episode's mean policy entropy once summed over its blocks).

    The entropy bonus of an actor-critic (Williams & Peng 1991; Mnih et al. 2016, A3C)
    subtracts ``β`` times this from the actor loss, which pushes against a collapse to a
    deterministic policy.

    Args:
        logits: ``(B, A)``.
        weight: ``(B,)`` w_k.
    """
    return jnp.sum(weight * policy_entropy(logits))
