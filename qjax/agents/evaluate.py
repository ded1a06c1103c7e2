"""Inference rollouts of a trained actor (no parameter updates) and a standalone policy.

:func:`evaluate` is a pure, jittable function of ``(key, actor_params)`` for a given actor
module and environment: ``jax.vmap`` it over agents (stacked params), episodes (keys) and
shot counts (``shots`` is an array leaf, so sweeping it does not recompile). The noise
profile is an ordinary argument too (a pytree with array leaves sweeps without
recompiling), and so is readout mitigation: ``mitigate`` may be a traced boolean, so the
mitigated and the unmitigated policy run in one batch (the transfer study does).

Actions are *sampled* from the softmax policy by default: that is the policy the paper's
Algorithm 1 trains and the one the success criterion ("100 consecutive perfect
episodes") judged; ``greedy=True`` takes the arg-max action instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from qjax.env import CartPoleParams, reset, step

__all__ = ["actor_logits", "episode_advance", "episode_start", "evaluate", "make_policy"]


def actor_logits(key: jax.Array, actor, actor_params, obs: jax.Array, *, shots=None,
                 noise=None, mitigate=False, override_pqc: bool = False):
    """Logits ``(..., 2)`` of ``actor`` at ``obs (..., 4)``.

    For a hybrid actor (the paper's or any ansatz's) with ``override_pqc=True`` the circuit
    runs with the given ``shots`` (None = exact; an int or a traced array) and ``noise``
    instead of the module's own :class:`~qjax.models.PQCConfig`
    (``method="inference_expval"`` of the actor: for the paper's circuit ``1 - 2 k/N`` of
    ``k ~ Binomial(N, P(read 1))`` under a :class:`~qjax.quantum.NoiseProfile`; for an
    ansatz ``<Z_i>`` from the counts of one multinomial draw under a
    :class:`~qjax.quantum.DeviceNoise`), then the classical head is applied; no gradient
    path (this is inference); mitigated where ``mitigate`` (a bool or a traced bool).

    Args:
        key: PRNG key of the PQC's shots (and of the actor's own sampling).
        actor: the actor module.
        actor_params: flax variables of ``actor``.
        obs: ``(..., 4)`` CartPole observations.
        shots, noise, mitigate: the PQC mode with ``override_pqc``; ``noise`` a
            ``NoiseProfile`` (the paper's circuit) or a ``DeviceNoise`` for the ansatz's
            qubits; without ``noise`` there is no readout confusion to invert and
            ``mitigate`` must be False or traced.
        override_pqc: use ``shots``/``noise``/``mitigate`` rather than the module's config.
    """
    if override_pqc and hasattr(actor, "inference_expval"):
        z = actor.apply(actor_params, obs, key, shots, noise, mitigate,
                        method="inference_expval")
        return actor.apply(actor_params, z, method="head")
    return actor.apply(actor_params, obs, key)


def evaluate(key: jax.Array, actor_params, env_params: CartPoleParams | None = None, *,
             actor, shots=None, noise=None, mitigate=False, greedy: bool = False,
             override_pqc: bool = True) -> jax.Array:
    """Steps survived in one inference episode (no parameter updates).

    Args:
        key: PRNG key of the episode (reset, shots and action sampling are split from it).
        actor_params: flax variables of ``actor`` (unbatched).
        env_params: CartPole parameters (static; default CartPole-v1 at 50 Hz).
        actor: the actor module (static; close over it or pass via ``functools.partial``).
        shots: for a hybrid actor, shots per PQC evaluation: None = exact <Z>, else a
            positive integer or an integer-valued array (traced: no recompile per value).
        noise: device-noise profile of the PQC (or None).
        mitigate: readout mitigation with ``noise``: a bool, or a traced bool scalar so that
            mitigated and unmitigated episodes share one batch (and, with the same key, the
            same reset states and shot draws up to the first decision they disagree on).
        greedy: arg-max actions instead of sampling.
        override_pqc: use ``shots``/``noise`` above (default) rather than the PQC config
            the actor module was built with.
    Returns:
        int32 scalar in ``[1, env_params.max_steps]``: steps until termination or the cap.
    """
    env_params = CartPoleParams() if env_params is None else env_params
    k_run, carry = episode_start(key, env_params)
    t, _, _, _ = episode_advance(k_run, carry, actor_params, env_params, actor=actor,
                                 shots=shots, noise=noise, mitigate=mitigate, greedy=greedy,
                                 override_pqc=override_pqc)
    return t


def episode_start(key: jax.Array, env_params: CartPoleParams):
    """``(k_run, carry)`` of the inference episode of ``key``: the reset state and the key
    of its steps, ``carry = (t, obs, env_state, done)`` at ``t = 0``."""
    k_reset, k_run = jax.random.split(key)
    obs, env_state = reset(k_reset, env_params)
    return k_run, (jnp.zeros((), jnp.int32), obs, env_state, jnp.zeros((), bool))


def episode_advance(k_run: jax.Array, carry, actor_params, env_params: CartPoleParams, *,
                    actor, shots=None, noise=None, mitigate=False, greedy: bool = False,
                    override_pqc: bool = True, max_advance=None):
    """The episode of :func:`episode_start` carried on until it terminates, reaches the
    cap, or (with ``max_advance``, an int or a traced one) has taken ``max_advance`` more
    steps; returns the new ``carry``. Step ``t`` draws from ``fold_in(k_run, t)``, so an
    episode advanced in pieces takes the same steps as one run to its end
    (:func:`evaluate`); the arguments are :func:`evaluate`'s."""
    max_steps = env_params.max_steps
    stop = max_steps if max_advance is None else jnp.minimum(carry[0] + max_advance,
                                                             max_steps)

    def cond(carry):
        t, _, _, done = carry
        return (t < stop) & ~done

    def body(carry):
        t, obs, env_state, _ = carry
        k_t = jax.random.fold_in(k_run, t)
        k_pqc, k_act = jax.random.split(k_t)
        logits = actor_logits(k_pqc, actor, actor_params, obs, shots=shots, noise=noise,
                              mitigate=mitigate, override_pqc=override_pqc)
        if greedy:
            action = jnp.argmax(logits, axis=-1).astype(jnp.int32)
        else:
            action = jax.random.categorical(k_act, logits).astype(jnp.int32)
        obs, env_state, _, terminated, truncated, _ = step(k_act, env_state, action,
                                                           env_params)
        return t + 1, obs, env_state, terminated | truncated

    return lax.while_loop(cond, body, carry)


def make_policy(checkpoint, *, shots=None, noise=None, mitigate: bool = False,
                greedy: bool = False, use_training_pqc: bool = False):
    """A jitted ``policy(key, obs (..., 4)) -> (action (...), logits (..., 2))`` from an
    :class:`~qjax.agents.AgentCheckpoint` (needs no training code).

    By default a hybrid policy evaluates its PQC with ``shots``/``noise`` given here (None =
    exact); ``use_training_pqc=True`` uses the PQC mode of the training config instead.
    """
    actor, _ = checkpoint.config.make_models()
    params = jax.tree.map(jnp.asarray, checkpoint.actor_params)

    # params are an argument, not a closed-over constant: XLA would constant-fold
    # expressions of them (ulp-different from the training program's run-time values)
    @jax.jit
    def _policy(params, key, obs):
        k_pqc, k_act = jax.random.split(key)
        logits = actor_logits(k_pqc, actor, params, jnp.asarray(obs), shots=shots,
                              noise=noise, mitigate=mitigate,
                              override_pqc=not use_training_pqc)
        if greedy:
            action = jnp.argmax(logits, axis=-1)
        else:
            action = jax.random.categorical(k_act, logits)
        return action.astype(jnp.int32), logits

    def policy(key, obs):
        return _policy(params, key, obs)

    return policy


