"""The rollout stage of Algorithm 1: COLLECT one episode with the actor, then its RETURNS.

Randomness (the one place the key tree is defined). An agent's root key
``jax.random.key(seed)`` splits into ``(actor init, critic init, episodes)``; the episodes
key is stored as raw data in ``TrainState.key_data``. Episode ``e`` (0-based) uses
``fold_in(episodes, e)`` split into the five streams of :class:`EpisodeKeys`::

    key(seed) ─┬─ actor init
               ├─ critic init
               └─ episodes ── fold_in(e) ─┬─ reset        env reset
                                          ├─ act          action noise
                                          ├─ actor_pqc    actor PQC shots when acting
                                          ├─ critic_pqc   critic PQC shots
                                          └─ actor_shift  actor parameter-shift shots

Time runs in blocks of ``block`` steps (:class:`~qjax.agents.state.BlockLayout`): block
``b`` folds ``b`` into each stream. The rollout draws a block's action noise (Gumbel, from
``fold_in(act, b)``) and, with finite shots, the PQC sampler's uniforms and per-step keys
(from ``fold_in(actor_pqc, b)``) in one call at the block's start. The update's circuits
use ``fold_in(critic_pqc, b)`` and ``fold_in(actor_shift, b)`` for block ``b``, and the
bootstrap value ``V(s_T)`` uses ``fold_in(critic_pqc, n_blocks)`` (``n_blocks``: the blocks of
a full episode).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from qjax.agents.config import TrainConfig
from qjax.agents.losses import discounted_returns, normalize_over_valid, policy_entropy
from qjax.agents.state import BlockLayout, TrainState
from qjax.env import CartPoleParams, CartPoleState, reset, step
from qjax.models import pqc_output_shape
from qjax.parallel import pad_batch, trim
from qjax.quantum.sampling import binomial_uniforms

__all__ = ["ActorInputs", "CollectStages", "Collected", "CriticInputs", "EpisodeKeys",
           "Rollout", "Transition", "any_agent", "episode_keys", "in_groups",
           "keeps_pqc_estimates", "make_collect", "make_collect_stages", "make_rollout"]


#: Agents per XLA kernel in :func:`in_groups`.
GROUP = 64


def in_groups(fn, *, pad_small: bool = False):
    """``fn`` (a function of arrays, one agent's), the same bit for bit under ``vmap`` in a
    batch of any size: a batch of more than :data:`GROUP` agents runs as a loop over groups
    of :data:`GROUP` (the last padded, :func:`qjax.parallel.pad_batch`), each group vmapped;
    with ``pad_small`` a smaller batch too runs as one padded group (for a value whose
    rounding differs between any two batch sizes, e.g. a norm over parameters).

    XLA's CPU code picks how to compute a reduction from its shape, and so from the batch
    size around it: the critic's value of one observation per agent (its last layer a
    32-long dot product, which XLA turns into a multiply and a reduction) is a sequential
    fused multiply-add for up to 127 agents and a 16-lane sum of products from 128 on
    (measured; a 300-agent learning-rate grid then trained 3 agents differently from the
    same agents in batches of 75, from episode 376 on). Inside the loop every group is a
    batch of :data:`GROUP`, which rounds as every batch of up to 127 does."""
    g = jax.custom_batching.custom_vmap(fn)

    @g.def_vmap
    def rule(axis_size, in_batched, *args):
        batched = jax.vmap(fn, jax.tree.map(lambda b: 0 if b else None, in_batched))
        if axis_size <= GROUP and not pad_small:
            out = batched(*args)
            return out, jax.tree.map(lambda _: True, out)
        leaves, tree = jax.tree.flatten(args)
        flags = jax.tree.leaves(in_batched)
        padded, _ = pad_batch([x for x, b in zip(leaves, flags, strict=True) if b], GROUP)
        groups = [x.reshape((-1, GROUP) + x.shape[1:]) for x in padded]

        def body(xs):
            rows = iter(xs)
            return batched(*jax.tree.unflatten(
                tree, [next(rows) if b else x for x, b in zip(leaves, flags, strict=True)]))

        out = jax.tree.map(lambda o: o.reshape((-1,) + o.shape[2:]), lax.map(body, groups))
        out = trim(out, axis_size)
        return out, jax.tree.map(lambda _: True, out)

    return g



class EpisodeKeys(NamedTuple):
    """The five random streams of one episode (see the module docstring)."""

    reset: jax.Array
    act: jax.Array
    actor_pqc: jax.Array
    critic_pqc: jax.Array
    actor_shift: jax.Array


def episode_keys(key_data: jax.Array, episode: jax.Array) -> EpisodeKeys:
    """The streams of episode ``episode`` of the agent whose episodes key is ``key_data``."""
    ep_key = jax.random.fold_in(jax.random.wrap_key_data(key_data), episode)
    return EpisodeKeys(*jax.random.split(ep_key, 5))


class Transition(NamedTuple):
    """One padded episode, time on axis 0 (length ``t_pad``)."""

    obs: jax.Array         # (T, 4) s_t, the state the action was taken in
    action: jax.Array      # (T,) int32
    reward: jax.Array      # (T,) r_t (0 on padded steps)
    terminated: jax.Array  # (T,) bool d_t
    valid: jax.Array       # (T,) bool
    pqc_out: jax.Array     # (T,) + pqc_output_shape(actor): the actor's measured PQC
    #                        estimate (finite shots; else 0)


class Rollout(NamedTuple):
    """What :func:`make_rollout`'s rollout returns."""

    traj: Transition
    final_obs: jax.Array      # (4,) s_T, the state after the last valid step
    t_end: jax.Array          # int32 steps the batch ran (its longest episode)
    entropy_sum: jax.Array    # Σ over valid steps of H(π(.|s_t)) (nats)
    max_abs_logit: jax.Array  # max over valid steps of max_a |logit_a|


class _Carry(NamedTuple):
    t: jax.Array    # steps taken: CartPole's step counter while the agent runs
    obs: jax.Array  # (4,) CartPole's state variables, which are its observation
    done: jax.Array
    traj: Transition
    entropy_sum: jax.Array
    max_abs_logit: jax.Array


def any_agent(x: jax.Array, axis_name) -> jax.Array:
    """Unbatched "any agent of the batch": ``psum`` over ``axis_name`` (so a loop or
    ``lax.cond`` on it stays a real one under ``vmap``, not a select); ``jnp.any`` if None."""
    x = jnp.any(x)
    if axis_name is None:
        return x
    return lax.psum(x.astype(jnp.int32), axis_name) > 0


def keeps_pqc_estimates(actor) -> bool:
    """Whether the rollout keeps the actor's measured PQC estimates (finite shots): the
    update then reuses them as the forward value (the paper's stack runs the forward circuit
    once, when acting) and runs only the parameter-shift circuits of the gradient."""
    return getattr(getattr(actor, "pqc", None), "shots", None) is not None


def _block_noise_fn(block: int, keep_pqc: bool):
    """``block_noise(k_act, k_pqc, t0) -> (gumbel (block, 2), extra_keys, uniforms)``: the
    random numbers of the ``block`` steps from ``t0`` (a multiple of ``block``); the PQC
    sampler's (per-step keys for its rare extra rounds, uniforms) only with finite shots."""

    def block_noise(k_act, k_pqc, t0):
        # per step, a loop of small random-bit kernels costs far more than its arithmetic:
        # one vectorised draw per stream and block; argmax(g_t + logits_t) is
        # jax.random.categorical(fold_in(k_act, b), logits) row t
        b = t0 // block
        gumbel = jax.random.gumbel(jax.random.fold_in(k_act, b), (block, 2))
        if not keep_pqc:
            return gumbel, None, None
        k_u, k_extra = jax.random.split(jax.random.fold_in(k_pqc, b))
        extra_keys = jax.vmap(functools.partial(jax.random.fold_in, k_extra))(
            jnp.arange(block))
        return gumbel, extra_keys, binomial_uniforms(k_u, (block,))

    return block_noise


def make_rollout(config: TrainConfig, actor, env_params: CartPoleParams | None = None):
    """The COLLECT stage: ``rollout(actor_params, keys, axis_name) -> Rollout``.

    Resets the environment and acts with ``a_t = argmax(g_t + logits_t)`` (Gumbel noise
    ``g_t``: a sample of ``softmax(logits_t)``) until termination or truncation. Unbatched;
    under ``vmap`` with ``axis_name`` the loop runs until every agent of the batch is done
    (after its end an agent's carry holds ``s_T`` and its steps are invalid). With
    ``finished`` the agent plays no step (its episode is empty, ``s_T`` the reset state).
    ``env_params`` (default ``config.env_params``) may carry a traced ``tau`` and
    ``step_limit`` (:func:`qjax.env.episode_params`); its ``max_steps`` must be
    ``config.max_steps``.
    """
    env_params = config.env_params if env_params is None else env_params
    max_steps = env_params.max_steps
    block, _, t_pad = BlockLayout.of(config)
    keep_pqc = keeps_pqc_estimates(actor)
    z_shape = pqc_output_shape(actor)

    block_noise = _block_noise_fn(block, keep_pqc)

    def policy(actor_params, obs, noise, j):
        _, extra_keys, uniforms = noise
        if keep_pqc:
            z = actor.apply(actor_params, obs, extra_keys[j], uniforms[:, j],
                            method="measure")
            return z, actor.apply(actor_params, z, method="head")
        return jnp.zeros(z_shape, obs.dtype), actor.apply(actor_params, obs, None)

    def env_step(actor_params, k_act, noise, c: _Carry) -> _Carry:
        j = c.t % block
        z, logits = policy(actor_params, c.obs, noise, j)
        action = jnp.argmax(noise[0][j] + logits).astype(jnp.int32)
        # the state rebuilt from the observation (its four variables) and the loop's step
        # count (its counter until the agent is done; after that the step's results are
        # discarded): one carried array, not five beside the observation, each of which
        # would cost a select and a loop copy per step
        env_state = CartPoleState(x=c.obs[0], x_dot=c.obs[1], theta=c.obs[2],
                                  theta_dot=c.obs[3], time=c.t)
        next_obs, _, reward, terminated, truncated, _ = step(
            k_act, env_state, action, env_params)  # (CartPole ignores its key)
        valid = ~c.done
        tr, t = c.traj, c.t
        traj = Transition(
            obs=tr.obs.at[t].set(c.obs), action=tr.action.at[t].set(action),
            reward=tr.reward.at[t].set(jnp.where(valid, reward, 0.0)),
            terminated=tr.terminated.at[t].set(terminated & valid),
            valid=tr.valid.at[t].set(valid), pqc_out=tr.pqc_out.at[t].set(z))
        entropy = jnp.where(valid, policy_entropy(logits), 0.0)
        big = jnp.where(valid, jnp.max(jnp.abs(logits)), 0.0)
        # after the end, the carry holds s_T (the state the bootstrap value is taken in)
        return _Carry(
            t=t + 1, obs=jnp.where(c.done, c.obs, next_obs),
            done=c.done | terminated | truncated, traj=traj,
            entropy_sum=c.entropy_sum + entropy,
            max_abs_logit=jnp.maximum(c.max_abs_logit, big))

    def rollout(actor_params, keys: EpisodeKeys, axis_name=None,
                finished: jax.Array | bool = False) -> Rollout:
        obs0, _ = reset(keys.reset, env_params)  # (the state is obs0 and step 0)
        zeros = functools.partial(jnp.zeros, dtype=obs0.dtype)
        empty = Transition(obs=zeros((t_pad, 4)), action=jnp.zeros((t_pad,), jnp.int32),
                           reward=zeros((t_pad,)), terminated=jnp.zeros((t_pad,), bool),
                           valid=jnp.zeros((t_pad,), bool), pqc_out=zeros((t_pad,) + z_shape))

        def running(c: _Carry):
            return (c.t < max_steps) & any_agent(~c.done, axis_name)

        def env_block(c: _Carry) -> _Carry:  # up to `block` steps, noise drawn at once
            t0 = c.t
            noise = block_noise(keys.act, keys.actor_pqc, t0)
            return lax.while_loop(
                lambda c: running(c) & (c.t < t0 + block),
                functools.partial(env_step, actor_params, keys.act, noise), c)

        # the loop stops once every agent of the batch is done (t_end <= max_steps)
        c = lax.while_loop(running, env_block, _Carry(
            t=jnp.zeros((), jnp.int32), obs=obs0,
            done=jnp.asarray(finished, bool), traj=empty, entropy_sum=zeros(()),
            max_abs_logit=zeros(())))
        return Rollout(traj=c.traj, final_obs=c.obs, t_end=c.t, entropy_sum=c.entropy_sum,
                       max_abs_logit=c.max_abs_logit)

    return rollout


class CriticInputs(NamedTuple):
    """The critic update's inputs, blocked: leaves ``(n_blocks, block, ...)`` except
    ``keys`` and ``huber_delta`` (``(n_blocks,)``)."""

    obs: jax.Array
    keys: jax.Array        # fold_in(critic_pqc, b)
    returns: jax.Array     # R_k (constant targets)
    weight: jax.Array      # valid_k / T_valid
    huber_delta: jax.Array


class ActorInputs(NamedTuple):
    """The actor update's inputs, blocked as :class:`CriticInputs` (the advantage joins
    them once the critic has run)."""

    obs: jax.Array
    keys: jax.Array        # fold_in(actor_shift, b)
    action: jax.Array
    weight: jax.Array
    pqc_out: jax.Array     # the rollout's PQC estimates z_t (finite shots; else 0)
    entropy_coef: jax.Array  # (n_blocks,) β


class Collected(NamedTuple):
    """One agent's episode before its update (what :func:`make_collect`'s collect returns).

    Attributes:
        critic, actor: the blocked update inputs.
        returns: ``(t_pad,)`` R_k.
        active: ``(n_blocks,)`` bool, blocks before the batch's longest episode ends.
        own_blocks: int32, blocks holding this agent's steps (0 once solved).
        ret, length: the episode's return and steps.
        streak: consecutive perfect episodes including this one (kept once solved).
        now_solved: bool, solved at or before this episode (its update is skipped).
        entropy, max_abs_logit: the acting policy's mean entropy and largest ``|logit|``.
    """

    critic: CriticInputs
    actor: ActorInputs
    returns: jax.Array
    active: jax.Array
    own_blocks: jax.Array
    ret: jax.Array
    length: jax.Array
    streak: jax.Array
    now_solved: jax.Array
    entropy: jax.Array
    max_abs_logit: jax.Array


class CollectStages(NamedTuple):
    """The rollout stage in two halves (:func:`make_collect_stages`).

    Attributes:
        rollout: ``(state, axis_name=None) -> Rollout``, COLLECT (the episode's loop).
        finish: ``(state, ro, t_end) -> Collected``, RETURNS and the blocked update inputs;
            ``t_end`` (unbatched) is the batch's longest episode, ``max`` of the agents'
            lengths (the update's active blocks end there).
    """

    rollout: Any
    finish: Any


def make_collect_stages(config: TrainConfig, actor, critic,
                        env_params: CartPoleParams | None = None) -> CollectStages:
    """The rollout stage's two halves (:class:`CollectStages`): ``finish(state,
    rollout(state, axis_name), t_end)`` is :func:`make_collect`'s ``collect``. Split, the
    loop can run on groups of agents (each group's loop ends at its own longest episode,
    its padded steps past that hold zeros) while ``finish`` sees the whole batch.
    ``env_params``: as for :func:`make_rollout`."""
    env_params = config.env_params if env_params is None else env_params
    block, n_blocks, _ = BlockLayout.of(config)
    max_return = env_params.max_return
    # the bootstrap key's block index: the blocks of a full episode
    end_block = -(-env_params.episode_steps // block)
    run = make_rollout(config, actor, env_params)

    def blocked(x):
        return x.reshape((n_blocks, block) + x.shape[1:])

    def block_keys(key: jax.Array) -> jax.Array:
        return jax.vmap(functools.partial(jax.random.fold_in, key))(jnp.arange(n_blocks))

    def rollout(state: TrainState, axis_name=None) -> Rollout:
        # COLLECT TRAJECTORY (actor only). A solved agent waiting in the batch to be
        # compacted out plays nothing: its episodes are neither trained on nor recorded,
        # and its frozen policy's long episodes would keep the batch's loop running.
        return run(state.actor_params, episode_keys(state.key_data, state.episode),
                   axis_name, finished=state.solved_episode >= 0)

    def finish(state: TrainState, ro: Rollout, t_end: jax.Array) -> Collected:
        hp = state.hparams
        keys = episode_keys(state.key_data, state.episode)
        traj = ro.traj
        length = jnp.sum(traj.valid.astype(jnp.int32))
        ret = jnp.sum(traj.reward)
        n_valid = jnp.maximum(length, 1).astype(traj.reward.dtype)
        weight = traj.valid.astype(traj.reward.dtype) / n_valid

        # RETURNS: R_T = V(s_T), then backwards (they need no other critic value)
        v_final = in_groups(critic.apply)(state.critic_params, ro.final_obs,
                                          jax.random.fold_in(keys.critic_pqc, end_block))
        returns = discounted_returns(traj.reward, traj.terminated, traj.valid, v_final,
                                     hp.gamma, length=t_end)
        returns = jnp.where(hp.normalize_returns > 0.5,
                            normalize_over_valid(returns, traj.valid), returns)

        # SOLVED? (this episode's return completes the window): its update is skipped
        perfect = ret >= max_return - 0.5
        solved_before = state.solved_episode >= 0  # (it played nothing: streak kept)
        streak = jnp.where(solved_before, state.streak, jnp.where(perfect, state.streak + 1, 0))
        now_solved = solved_before | (streak >= config.solve_window)

        per_block = functools.partial(jnp.broadcast_to, shape=(n_blocks,))
        critic_in = CriticInputs(obs=blocked(traj.obs), keys=block_keys(keys.critic_pqc),
                                 returns=blocked(returns), weight=blocked(weight),
                                 huber_delta=per_block(hp.huber_delta))
        actor_in = ActorInputs(obs=blocked(traj.obs), keys=block_keys(keys.actor_shift),
                               action=blocked(traj.action), weight=blocked(weight),
                               pqc_out=blocked(traj.pqc_out),
                               entropy_coef=per_block(hp.entropy_coef))
        # the agent's own blocks end at its length
        return Collected(critic=critic_in, actor=actor_in, returns=returns,
                         active=jnp.arange(n_blocks) * block < t_end,
                         own_blocks=jnp.where(now_solved, 0, -(-length // block)),
                         ret=ret, length=length, streak=streak, now_solved=now_solved,
                         entropy=ro.entropy_sum / n_valid,
                         max_abs_logit=ro.max_abs_logit)

    return CollectStages(rollout, finish)


def make_collect(config: TrainConfig, actor, critic):
    """The rollout stage: ``collect(state, axis_name=None) -> Collected`` (COLLECT, RETURNS).

    RETURNS: ``R_k = r_k + γ R_{k+1} (1 - d_k)`` backwards from ``R_T = V(s_T)`` (counts on
    truncation, vanishes on termination), standardised over the valid steps when
    ``normalize_returns``. SOLVED: this episode's return completes the window of
    ``solve_window`` perfect episodes (the agent's update is then skipped).
    """
    stages = make_collect_stages(config, actor, critic)

    def collect(state: TrainState, axis_name=None) -> Collected:
        # under vmap with axis_name the loop's t_end is the batch's (unbatched)
        ro = stages.rollout(state, axis_name)
        return stages.finish(state, ro, ro.t_end)

    return collect
