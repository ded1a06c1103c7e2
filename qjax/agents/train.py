"""Algorithm 1 of the paper (episodic actor-critic), as one pure function per agent.

One training run of one agent is a pure function of its key: ``init_state(key, hparams)``
then ``episode_step`` repeated (a ``lax.scan`` over episodes, each a loop over control
steps, with a ``done`` mask, until every agent of the batch is done). Seeds run as a ``jax.vmap`` of that
function; :func:`train` is the host loop that only runs jitted chunks of episodes, shows
progress, writes checkpoints and stops early once every agent is solved.

Per episode (paper, Algorithm 1):

1. COLLECT: reset, then act with ``a_t ~ softmax(actor(s_t))`` until termination or
   ``max_steps``; store ``(s_t, a_t, r_t, d_t, valid_t)`` and, with finite shots, the
   measured PQC estimate ``z_t`` the action was drawn from. Only the actor runs here.
2. RETURNS: ``R_k = r_k + γ R_{k+1} (1 - d_k)`` backwards from ``R_T = V(s_T)`` (which
   counts on truncation and vanishes on termination); optionally standardised.
3. UPDATE: one batched forward of the critic over the stored states gives ``v_t`` (its
   loss ``L_critic = mean(H_δ(R - v))`` and the baseline); ``A = R - v`` (constant),
   ``L_actor = -mean(A log π)`` over valid steps; one Adam step each, separate optimizers.

Randomness: ``jax.random.key(seed)`` splits into (actor init, critic init, episodes); episode
``e`` uses ``fold_in(episodes_key, e)`` split into (reset, action sampling, actor PQC shots,
critic PQC shots, actor parameter-shift shots). Time runs in blocks of 50 steps: block ``b``
folds ``b`` into each stream, and the rollout draws a block's action noise and PQC-sampler
uniforms in one call at its start. With finite shots the update takes log π from the
rollout's stored estimates ``z_t`` (those of the actions actually taken, bit for bit: the
forward circuit runs once, as on hardware), and the gradient's parameter-shift circuits draw
their own fresh shots (:func:`qjax.quantum.observed_shot_expval`; the critic's through
``shot_expval``).

Update: for the hybrid models (:func:`packs_update`) the batch computes each agent's own
blocks only, none for a solved agent, packed across agents (:func:`packed_block_grads`); the
classical models run every block up to the batch's longest episode per agent. Both give
every agent the same sums (blocks past an agent's end have zero weight).

Solved: at the first episode ``e`` (1-based) whose last ``solve_window`` episodes all reached
the maximum return ``10 f``. From that episode on (its own update included) the agent's
parameters and optimizer state are frozen inside the batch; it keeps acting (sampled
actions, no updates), so its returns stay observable until the batch stops.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax import lax

from qjax import validate
from qjax.agents.config import TrainConfig
from qjax.agents.losses import discounted_returns, huber, normalize_over_valid
from qjax.env import reset, step
from qjax.quantum.sampling import binomial_uniforms

__all__ = [
    "EnsembleResult",
    "EpisodeMetrics",
    "HParams",
    "TrainState",
    "Transition",
    "hparams_of",
    "init_batch",
    "make_agent_fns",
    "packed_block_grads",
    "packs_update",
    "seed_key",
    "train",
    "train_batch",
    "validate_seeds",
]


class HParams(NamedTuple):
    """Per-agent hyperparameters as array leaves (a grid of them trains in one batch)."""

    actor_lr: jax.Array
    critic_lr: jax.Array
    gamma: jax.Array
    huber_delta: jax.Array
    normalize_returns: jax.Array  # float 0/1


def hparams_of(config: TrainConfig) -> HParams:
    """The array-leaf hyperparameters of ``config`` (float32 scalars)."""
    f = functools.partial(jnp.asarray, dtype=jnp.float32)
    return HParams(actor_lr=f(config.actor_lr), critic_lr=f(config.critic_lr),
                   gamma=f(config.gamma), huber_delta=f(config.huber_delta),
                   normalize_returns=f(float(config.normalize_returns)))


@struct.dataclass
class TrainState:
    """State of one agent (unbatched); the batched state has the seed axis leading on every
    leaf.

    Attributes:
        actor_params, critic_params: flax variable dicts.
        actor_opt, critic_opt: ``optax.scale_by_adam`` states.
        key_data: ``(2,)`` uint32, raw data of the agent's episode key (checkpointable).
        episode: int32, episodes played so far.
        streak: int32, consecutive episodes at the maximum return.
        solved_episode: int32, 1-based solve episode, -1 while unsolved.
        hparams: :class:`HParams`.
    """

    actor_params: Any
    critic_params: Any
    actor_opt: Any
    critic_opt: Any
    key_data: jax.Array
    episode: jax.Array
    streak: jax.Array
    solved_episode: jax.Array
    hparams: HParams


class Transition(NamedTuple):
    """One padded episode, time on axis 0 (length ``max_steps``)."""

    obs: jax.Array         # (T, 4) s_t, the state the action was taken in
    action: jax.Array      # (T,) int32
    reward: jax.Array      # (T,) r_t (0 on padded steps)
    terminated: jax.Array  # (T,) bool d_t
    valid: jax.Array       # (T,) bool
    pqc_out: jax.Array     # (T,) the actor's measured PQC estimate (finite shots; else 0)


class EpisodeMetrics(NamedTuple):
    """Per-episode scalars returned by a chunk (one row per episode)."""

    ret: jax.Array          # undiscounted return
    length: jax.Array       # steps survived
    actor_loss: jax.Array   # (the packed update computes none for a solved agent: 0)
    critic_loss: jax.Array
    solved: jax.Array       # bool, solved after this episode


def seed_key(seed: int) -> jax.Array:
    """The root key of one agent: ``jax.random.key(seed)`` (threefry)."""
    return jax.random.key(int(seed))


def validate_seeds(seeds: Sequence[int]) -> list[int]:
    """Refuse empty, non-integer, duplicated seeds and seeds outside ``[0, 2**32 - 1]``
    (the range ``jax.random.key`` maps one-to-one)."""
    return validate.seed_list(seeds)


#: Time-block length of the update: blocks past the batch's longest episode are skipped.
_BLOCK_STEPS = 50


def make_agent_fns(config: TrainConfig):
    """The pure per-agent functions of a config.

    Returns:
        ``(init_state, episode_step)``: ``init_state(key, hparams) -> TrainState`` and
        ``episode_step(state) -> (state, EpisodeMetrics)``, both unbatched (``vmap`` them).
        Only the static fields of ``config`` (model, frequency, episode length, shots,
        noise, Adam betas, solve window) are used; hyperparameters come from ``hparams``.
    """
    fns = _agent_fns(config)
    return fns.init_state, fns.episode_step


class AgentFns(NamedTuple):
    """What :func:`_agent_fns` builds: the per-agent ``init_state``, ``episode_step`` and
    ``collect`` (its rollout and returns, before the update), and
    ``packed_episode_step(states)``, the batched episode whose update is packed."""

    init_state: Any
    episode_step: Any
    collect: Any
    packed_episode_step: Any


class Collected(NamedTuple):
    """One agent's episode before its update (the output of ``collect``)."""

    critic_xs: tuple      # blocked (obs, keys, returns, weights, huber delta)
    actor_xs: tuple       # blocked (obs, keys, actions, advantage (None here), weights, z)
    returns: jax.Array    # (t_pad,)
    active: jax.Array     # (n_blocks,) bool: blocks before the batch's longest episode ends
    own_blocks: jax.Array  # int32: blocks holding this agent's steps (0 once solved)
    ret: jax.Array
    length: jax.Array
    streak: jax.Array
    now_solved: jax.Array


def packed_block_grads(loss_fn, params, own_blocks, xs, aux_zeros):
    """Per-agent ``sum_b grad loss_fn(params_i, xs_i[b])`` over each agent's first
    ``own_blocks[i]`` blocks only, packed across the batch.

    The batch's ``sum_i own_blocks[i]`` (agent, block) pairs are laid out agent-major and
    computed ``n`` at a time (``n`` = batch size: the same shapes as one block of the whole
    batch), each with its own agent's gathered parameters, so an agent with a short episode
    costs only its own blocks and nobody computes the batch's longest episode. Every pair's
    loss, gradient and auxiliary output lands in its own ``(agent, block)`` slot; the slots
    are then summed over blocks in block order, so an agent's sums do not depend on which
    other agents share the batch. Slots not computed hold zeros (``aux_zeros``).

    Args:
        loss_fn: ``(params, x) -> (loss, aux)`` for one block of one agent.
        params: batched parameters (agent axis leading on every leaf).
        own_blocks: ``(n,)`` int32, blocks to compute per agent (``<=`` the block axis).
        xs: pytree, leaves ``(n, n_blocks, ...)`` (None leaves allowed).
        aux_zeros: the shape of one block's ``aux`` (a pytree of zeros, or None).
    Returns:
        ``(loss (n,), grads (like params), aux (n, n_blocks, ...))``.
    """
    params, xs = jax.tree.map(jnp.asarray, (params, xs))
    own_blocks = jnp.asarray(own_blocks)
    n = own_blocks.shape[0]
    n_blocks = jax.tree.leaves(xs)[0].shape[1]
    ends = jnp.cumsum(own_blocks)
    starts = ends - own_blocks
    total = ends[-1]

    def slots(rows, x):
        return jnp.zeros((n, n_blocks) + x.shape[rows:], x.dtype)

    bufs = (slots(0, jnp.zeros(())), jax.tree.map(functools.partial(slots, 1), params),
            jax.tree.map(functools.partial(slots, 0), aux_zeros))
    value_and_grad = jax.vmap(jax.value_and_grad(loss_fn, has_aux=True))

    def round_(r, bufs):
        pos = r * n + jnp.arange(n)
        agent = jnp.minimum(jnp.searchsorted(ends, pos, side="right"), n - 1)
        blk = jnp.clip(pos - starts[agent], 0, n_blocks - 1)
        (loss, aux), grads = value_and_grad(jax.tree.map(lambda p: p[agent], params),
                                            jax.tree.map(lambda x: x[agent, blk], xs))
        dest = jnp.where(pos < total, agent, n)  # past the last pair: dropped
        return jax.tree.map(lambda b, v: b.at[dest, blk].set(v, mode="drop"), bufs,
                            (loss, grads, aux))

    loss, grads, aux = lax.fori_loop(0, (total + n - 1) // n, round_, bufs)

    def block_sum(x):  # in block order: ((0 + x_0) + x_1) + ...
        acc = jnp.zeros_like(x[:, 0])
        for b in range(n_blocks):
            acc = acc + x[:, b]
        return acc

    return block_sum(loss), jax.tree.map(block_sum, grads), aux


def _agent_fns(config: TrainConfig) -> AgentFns:
    actor, critic = config.make_models()
    env_params = config.env_params
    max_steps = env_params.max_steps
    max_return = env_params.max_return
    window = config.solve_window
    adam = optax.scale_by_adam(b1=config.adam_b1, b2=config.adam_b2)

    def init_state(key: jax.Array, hparams: HParams) -> TrainState:
        k_actor, k_critic, k_episodes = jax.random.split(key, 3)
        dummy_obs = jnp.zeros((4,), jnp.float32)
        dummy_pqc_key = jax.random.key(0)  # init's forward output is discarded
        actor_params = actor.init(k_actor, dummy_obs, dummy_pqc_key)
        critic_params = critic.init(k_critic, dummy_obs, dummy_pqc_key)
        return TrainState(
            actor_params=actor_params, critic_params=critic_params,
            actor_opt=adam.init(actor_params), critic_opt=adam.init(critic_params),
            key_data=jax.random.key_data(k_episodes),
            episode=jnp.zeros((), jnp.int32), streak=jnp.zeros((), jnp.int32),
            solved_episode=jnp.full((), -1, jnp.int32), hparams=hparams)

    # with finite shots the rollout keeps each measured PQC estimate: the update reuses it
    # as the forward value (the paper's stack runs the forward circuit once, when acting)
    # and runs only the parameter-shift circuits of the gradient
    keep_pqc = getattr(getattr(actor, "pqc", None), "shots", None) is not None
    block = min(_BLOCK_STEPS, max_steps)
    n_blocks = -(-max_steps // block)
    t_pad = n_blocks * block

    def any_agent(x: jax.Array, axis_name) -> jax.Array:
        # an unbatched "any agent of the batch" (a real loop/cond under vmap, not a select)
        x = jnp.any(x)
        if axis_name is None:
            return x
        return lax.psum(x.astype(jnp.int32), axis_name) > 0

    def block_keys(key: jax.Array) -> jax.Array:
        return jax.vmap(functools.partial(jax.random.fold_in, key))(jnp.arange(n_blocks))

    def block_noise(k_act, k_pqc, t0):
        """The random numbers of the ``block`` steps from ``t0`` (a multiple of ``block``),
        drawn in one vectorised call per stream from the block's keys (per step, a loop of
        small random-bit kernels costs far more than its arithmetic): Gumbel noise for the
        actions (``argmax(g_t + logits_t)`` is ``jax.random.categorical(fold_in(k_act, b),
        logits)`` row ``t``) and, with finite shots, the PQC sampler's uniforms plus one key
        per step for its rare extra rounds."""
        b = t0 // block
        gumbel = jax.random.gumbel(jax.random.fold_in(k_act, b), (block, 2))
        if not keep_pqc:
            return gumbel, None, None
        k_u, k_extra = jax.random.split(jax.random.fold_in(k_pqc, b))
        extra_keys = jax.vmap(functools.partial(jax.random.fold_in, k_extra))(
            jnp.arange(block))
        return gumbel, extra_keys, binomial_uniforms(k_u, (block,))

    def rollout(actor_params, k_reset, k_act, k_pqc, axis_name):
        obs0, env_state0 = reset(k_reset, env_params)
        empty = Transition(obs=jnp.zeros((t_pad, 4), obs0.dtype),
                           action=jnp.zeros((t_pad,), jnp.int32),
                           reward=jnp.zeros((t_pad,), obs0.dtype),
                           terminated=jnp.zeros((t_pad,), bool),
                           valid=jnp.zeros((t_pad,), bool),
                           pqc_out=jnp.zeros((t_pad,), obs0.dtype))

        def running(carry):
            t, _, _, done, _ = carry
            return (t < max_steps) & any_agent(~done, axis_name)

        def env_step(noise, carry):
            t, obs, env_state, done, traj = carry
            gumbel, extra_keys, uniforms = noise
            j = t % block
            if keep_pqc:
                z = actor.apply(actor_params, obs, extra_keys[j], uniforms[:, j],
                                method="measure")
                logits = actor.apply(actor_params, z, method="head")
            else:
                z = jnp.zeros((), obs.dtype)
                logits = actor.apply(actor_params, obs, None)
            action = jnp.argmax(gumbel[j] + logits).astype(jnp.int32)
            next_obs, next_state, reward, terminated, truncated, _ = step(
                k_act, env_state, action, env_params)  # (CartPole ignores its key)
            valid = ~done
            traj = Transition(
                obs=traj.obs.at[t].set(obs), action=traj.action.at[t].set(action),
                reward=traj.reward.at[t].set(jnp.where(valid, reward, 0.0)),
                terminated=traj.terminated.at[t].set(terminated & valid),
                valid=traj.valid.at[t].set(valid), pqc_out=traj.pqc_out.at[t].set(z))
            # after the end, the carry holds s_T (the state the bootstrap value is taken in)
            obs = jnp.where(done, obs, next_obs)
            env_state = jax.tree.map(lambda o, n: jnp.where(done, o, n), env_state, next_state)
            done = done | terminated | truncated
            return t + 1, obs, env_state, done, traj

        def env_block(carry):  # up to `block` steps, with their noise drawn at once
            t0 = carry[0]
            noise = block_noise(k_act, k_pqc, t0)
            return lax.while_loop(lambda c: running(c) & (c[0] < t0 + block),
                                  functools.partial(env_step, noise), carry)

        # the loop stops once every agent of the batch is done (t_end <= max_steps)
        t_end, final_obs, _, _, traj = lax.while_loop(
            running, env_block, (jnp.zeros((), jnp.int32), obs0, env_state0,
                                 jnp.zeros((), bool), empty))
        return traj, final_obs, t_end

    def blocked(x):
        return x.reshape((n_blocks, block) + x.shape[1:])

    def block_grad_sum(loss_fn, params, active, xs, aux_zeros):
        """``sum_b grad loss_fn(params, xs[b])`` over the active blocks (a real ``lax.cond``:
        skipped blocks cost nothing), the summed loss, and the per-block auxiliary outputs
        stacked (``aux_zeros`` on skipped blocks)."""
        zero = ((jnp.zeros(()), aux_zeros), jax.tree.map(jnp.zeros_like, params))

        def body(acc, inp):
            a, x = inp
            (loss, aux), grads = lax.cond(
                a, lambda x: jax.value_and_grad(loss_fn, has_aux=True)(params, x),
                lambda _: zero, x)
            return jax.tree.map(jnp.add, acc, (loss, grads)), aux

        (loss, grads), aux = lax.scan(body, (jnp.zeros(()), zero[1]), (active, xs))
        return loss, grads, aux

    # UPDATE critic: sum_k w_k H(R_k - v_k) over blocks; the forward pass's v_k are also
    # the baseline of the advantage (one critic evaluation per step, as in the paper)
    def critic_block_loss(critic_params, x):
        obs, key, ret_b, w, delta = x
        v = critic.apply(critic_params, obs, key)
        return jnp.sum(w * huber(lax.stop_gradient(ret_b) - v, delta)), v

    # UPDATE actor: log pi of the actions taken, from the rollout's own PQC estimates
    # (finite shots) or recomputed (exact / classical); the gradient's parameter-shift
    # circuits draw fresh shots from the block keys
    def actor_block_loss(actor_params, x):
        obs, key, actions, adv, w, z = x
        logits = actor.apply(actor_params, obs, key, z if keep_pqc else None)
        log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), actions[:, None],
                                       axis=-1)[:, 0]
        return -jnp.sum(w * lax.stop_gradient(adv) * log_prob), None

    def collect(state: TrainState, axis_name=None):
        """Rollout, returns and the blocked update inputs of one agent (COLLECT, RETURNS)."""
        hp = state.hparams
        ep_key = jax.random.fold_in(jax.random.wrap_key_data(state.key_data), state.episode)
        k_reset, k_act, k_apqc, k_cpqc, k_ashift = jax.random.split(ep_key, 5)

        # COLLECT TRAJECTORY (actor only)
        traj, final_obs, t_end = rollout(state.actor_params, k_reset, k_act, k_apqc,
                                         axis_name)
        length = jnp.sum(traj.valid.astype(jnp.int32))
        ret = jnp.sum(traj.reward)
        n_valid = jnp.maximum(length, 1).astype(traj.reward.dtype)
        weight = traj.valid.astype(traj.reward.dtype) / n_valid

        # RETURNS: R_T = V(s_T), then backwards (they need no other critic value)
        key_final = jax.random.fold_in(k_cpqc, n_blocks)
        v_final = critic.apply(state.critic_params, final_obs, key_final)
        returns = discounted_returns(traj.reward, traj.terminated, traj.valid, v_final,
                                     hp.gamma, length=t_end)
        returns = jnp.where(hp.normalize_returns > 0.5,
                            normalize_over_valid(returns, traj.valid), returns)

        # SOLVED? (this episode's return completes the window): its update is skipped
        perfect = ret >= max_return - 0.5
        streak = jnp.where(perfect, state.streak + 1, 0)
        now_solved = (state.solved_episode >= 0) | (streak >= window)

        critic_xs = (blocked(traj.obs), block_keys(k_cpqc), blocked(returns),
                     blocked(weight), jnp.broadcast_to(hp.huber_delta, (n_blocks,)))
        actor_xs = (blocked(traj.obs), block_keys(k_ashift), blocked(traj.action), None,
                    blocked(weight), blocked(traj.pqc_out))
        # t_end is the same for the whole batch; the agent's own blocks end at its length
        return Collected(critic_xs=critic_xs, actor_xs=actor_xs, returns=returns,
                         active=jnp.arange(n_blocks) * block < t_end,
                         own_blocks=jnp.where(now_solved, 0, -(-length // block)),
                         ret=ret, length=length, streak=streak, now_solved=now_solved)

    def with_advantage(actor_xs, advantage):
        obs, key, actions, _, w, z = actor_xs
        return obs, key, actions, blocked(advantage), w, z

    def finish(state: TrainState, col: Collected, c_loss, c_grads, a_loss, a_grads):
        """Adam steps, then freeze from the solving episode on (masked update)."""
        hp = state.hparams

        def adam_step(params, grads, opt_state, lr):
            updates, opt_state = adam.update(grads, opt_state, params)
            params = jax.tree.map(lambda p, u: p - lr * u, params, updates)
            return params, opt_state

        new_actor, new_actor_opt = adam_step(state.actor_params, a_grads, state.actor_opt,
                                             hp.actor_lr)
        new_critic, new_critic_opt = adam_step(state.critic_params, c_grads,
                                               state.critic_opt, hp.critic_lr)
        episode = state.episode + 1
        solved_episode = jnp.where(state.solved_episode >= 0, state.solved_episode,
                                   jnp.where(col.now_solved, episode, -1))

        def keep(new, old):
            return jax.tree.map(lambda n, o: jnp.where(col.now_solved, o, n), new, old)

        new_state = state.replace(
            actor_params=keep(new_actor, state.actor_params),
            critic_params=keep(new_critic, state.critic_params),
            actor_opt=keep(new_actor_opt, state.actor_opt),
            critic_opt=keep(new_critic_opt, state.critic_opt),
            episode=episode, streak=col.streak, solved_episode=solved_episode)
        metrics = EpisodeMetrics(ret=col.ret, length=col.length, actor_loss=a_loss,
                                 critic_loss=c_loss, solved=col.now_solved)
        return new_state, metrics

    def episode_step(state: TrainState, axis_name=None):
        """One episode of one agent: every block up to the batch's longest episode."""
        col = collect(state, axis_name)
        c_loss, c_grads, values = block_grad_sum(
            critic_block_loss, state.critic_params, col.active, col.critic_xs,
            jnp.zeros((block,), col.returns.dtype))
        actor_xs = with_advantage(col.actor_xs, col.returns - values.reshape(t_pad))
        a_loss, a_grads, _ = block_grad_sum(actor_block_loss, state.actor_params,
                                            col.active, actor_xs, None)
        return finish(state, col, c_loss, c_grads, a_loss, a_grads)

    def packed_episode_step(states: TrainState):
        """One episode of a batch (seed axis leading) whose update computes only each
        agent's own blocks (none for a solved agent), packed across agents
        (:func:`packed_block_grads`). Per agent the same sums as :func:`episode_step`
        (the blocks it skips have all-zero weights), except that a solved agent's discarded
        update is not computed (its losses read 0)."""
        col = jax.vmap(functools.partial(collect, axis_name=_AXIS), axis_name=_AXIS)(states)
        c_loss, c_grads, values = packed_block_grads(
            critic_block_loss, states.critic_params, col.own_blocks, col.critic_xs,
            jnp.zeros((block,), col.returns.dtype))
        actor_xs = jax.vmap(with_advantage)(
            col.actor_xs, col.returns - values.reshape(values.shape[0], t_pad))
        a_loss, a_grads, _ = packed_block_grads(actor_block_loss, states.actor_params,
                                                col.own_blocks, actor_xs, None)
        return jax.vmap(finish)(states, col, c_loss, c_grads, a_loss, a_grads)

    return AgentFns(init_state, episode_step, collect, packed_episode_step)


_AXIS = "agents"


def packs_update(config: TrainConfig) -> bool:
    """Whether :func:`train` runs ``config`` with the packed update
    (:func:`packed_block_grads`): the hybrid models. Its one gradient slot per (agent,
    block) is nothing for their ~1.1k parameters; for the classical MLPs' ~34k per network
    it costs more than the skipped blocks save once episodes are long (measured in
    benchmarks/README.md), so they keep :func:`make_agent_fns`'s per-agent update."""
    return config.model != "classical"


@functools.lru_cache(maxsize=32)
def _compiled_fns(static_config: TrainConfig):
    fns = _agent_fns(static_config)
    batched_init = jax.jit(jax.vmap(fns.init_state))
    packed = packs_update(static_config)

    @functools.lru_cache(maxsize=8)
    def chunk(n_episodes: int):
        if packed:
            def run(state):
                state, metrics = lax.scan(lambda s, _: fns.packed_episode_step(s), state,
                                          None, length=n_episodes)
                return state, jax.tree.map(lambda m: jnp.swapaxes(m, 0, 1), metrics)

            return jax.jit(run)

        def run_one(state):
            return lax.scan(lambda s, _: fns.episode_step(s, axis_name=_AXIS), state, None,
                            length=n_episodes)

        # scan outputs are (episodes, ...) per agent -> (agents, episodes, ...) batched
        return jax.jit(jax.vmap(run_one, axis_name=_AXIS))

    return batched_init, chunk


def _static_part(config: TrainConfig) -> TrainConfig:
    """The config with its array-leaf hyperparameters zeroed to canonical values, so that
    configs differing only in those share one compiled function."""
    return config.replace(actor_lr=1.0, critic_lr=1.0, gamma=1.0, huber_delta=1.0,
                          normalize_returns=False, episodes=config.solve_window)


def init_batch(configs: Sequence[TrainConfig], seeds: Sequence[int]) -> TrainState:
    """The batched initial :class:`TrainState` of agents ``(configs[i], seeds[i])``."""
    batched_init, _ = _compiled_fns(_static_part(configs[0]))
    keys = jnp.stack([seed_key(s) for s in seeds])
    hps = jax.tree.map(lambda *x: jnp.stack(x), *[hparams_of(c) for c in configs])
    return batched_init(keys, hps)


@dataclasses.dataclass(frozen=True)
class EnsembleResult:
    """Outcome of one batched training run.

    Attributes:
        config: the run's config (for :func:`train_batch`, the first agent's).
        seeds: ``(n,)`` int seeds.
        returns: ``(n, episodes)`` float32 undiscounted episode returns, NaN after an
            agent's solve episode (it is no longer trained) and after the batch stopped
            (all solved). :meth:`filled_returns` holds solved agents at the max return.
        solved_episode: ``(n,)`` int, 1-based solve episode, -1 if unsolved at the cap.
        actor_params, critic_params: batched final params (seed axis leading); a solved
            agent's are exactly its parameters at the solve episode.
        episodes_run: episodes the batch played.
        wall_time_s: host wall time of the training loop (compilation included).
        state: the final batched :class:`TrainState`.
    """

    config: TrainConfig
    seeds: np.ndarray
    returns: np.ndarray
    solved_episode: np.ndarray
    actor_params: Any
    critic_params: Any
    episodes_run: int
    wall_time_s: float
    state: Any = None

    def filled_returns(self) -> np.ndarray:
        """``returns`` with every episode after an agent's solve episode set to the maximum
        return (the agent stopped training having passed the success criterion); still NaN
        for unsolved agents after the batch stopped (cannot happen before the cap)."""
        out = self.returns.copy()
        max_return = float(self.config.max_steps)
        for i, se in enumerate(np.asarray(self.solved_episode)):
            if se >= 0:
                out[i, se:] = max_return
        return out

    def episodes_to_solve(self, *, unsolved_as: int | None = None) -> np.ndarray:
        """Solve episodes; unsolved agents as ``unsolved_as`` (default: dropped)."""
        se = np.asarray(self.solved_episode)
        if unsolved_as is None:
            return se[se >= 0]
        return np.where(se >= 0, se, unsolved_as)

    def summary(self) -> dict:
        """Mean ± std (ddof=0) of episodes-to-solve over solved agents, solved fraction, and
        the mean with unsolved agents counted at the cap."""
        solved = self.episodes_to_solve()
        capped = self.episodes_to_solve(unsolved_as=self.config.episodes)
        return {
            "model": self.config.model,
            "n_seeds": len(self.seeds),
            "n_solved": len(solved),
            "solved_fraction": float(len(solved) / len(self.seeds)),
            "mean_episodes_to_solve": float(np.mean(solved)) if len(solved) else float("nan"),
            "std_episodes_to_solve": float(np.std(solved)) if len(solved) else float("nan"),
            "median_episodes_to_solve": float(np.median(solved)) if len(solved)
            else float("nan"),
            "mean_episodes_capped": float(np.mean(capped)),
            "episodes_run": int(self.episodes_run),
            "wall_time_s": float(self.wall_time_s),
        }


def train(config: TrainConfig, seeds: Sequence[int], *, out_dir=None, resume: bool = False,
          progress: bool = True, chunk_episodes: int = 50, sharding=None,
          compact: bool = True, desc: str | None = None) -> EnsembleResult:
    """Train one agent per seed, all seeds in one vmapped, jitted batch.

    Args:
        config: the run's :class:`TrainConfig`.
        seeds: distinct non-negative integer seeds.
        out_dir: if given, a directory for chunk checkpoints (``state/``), the run's config
            (``run.json``) and one checkpoint per agent (``agents/seed_<s>/``, written when
            the agent is solved and, for unsolved agents, at the end). A directory that
            holds a different run is refused before any training.
        resume: continue from the last chunk checkpoint in ``out_dir`` (same result as an
            uninterrupted run, bit for bit).
        progress: show a tqdm bar (episodes done, agents solved, elapsed time).
        chunk_episodes: episodes per jitted chunk (checkpoint and early-exit granularity).
        sharding: optional ``jax.sharding.Sharding`` for the seed axis; the batched state is
            ``jax.device_put`` onto it (every leaf has the seed axis leading). Disables
            ``compact`` (the batch keeps its size).
        compact: once at most half the batch is unsolved, continue on a batch of only the
            unsolved agents (halving; one recompile per halving). Results are unchanged:
            every agent's computation is independent of the others'.
        desc: label of the progress bar (default: the model name).
    Returns:
        :class:`EnsembleResult`.
    """
    seeds = validate_seeds(seeds)
    return train_batch([config] * len(seeds), seeds, out_dir=out_dir, resume=resume,
                       progress=progress, chunk_episodes=chunk_episodes, sharding=sharding,
                       compact=compact, desc=desc)


def train_batch(configs: Sequence[TrainConfig], seeds: Sequence[int], *, out_dir=None,
                resume: bool = False, progress: bool = True, chunk_episodes: int = 50,
                sharding=None, compact: bool = True,
                desc: str | None = None) -> EnsembleResult:
    """Like :func:`train`, but agent ``i`` has its own config ``configs[i]``.

    The configs may differ only in the array-leaf hyperparameters (``actor_lr``,
    ``critic_lr``, ``gamma``, ``huber_delta``, ``normalize_returns``): a hyperparameter grid
    times seeds trains as one batch. Seeds may repeat across configs here.
    """
    from qjax.agents import checkpoint as ckpt

    configs = list(configs)
    if not configs or len(configs) != len(seeds):
        raise ValueError("need one config per seed (and at least one)")
    seeds = validate.seed_list(seeds, distinct=False)
    static = _static_part(configs[0])
    for c in configs[1:]:
        if _static_part(c) != static or c.episodes != configs[0].episodes:
            raise ValueError("train_batch configs may differ only in actor_lr, critic_lr, "
                             "gamma, huber_delta and normalize_returns")
    if isinstance(chunk_episodes, bool) or not isinstance(chunk_episodes, int) \
            or chunk_episodes <= 0:
        raise ValueError(f"chunk_episodes must be a positive integer, got {chunk_episodes!r}")
    config = configs[0]
    n_episodes = config.episodes
    n = len(seeds)

    t0 = time.perf_counter()
    if out_dir is not None:
        ckpt.check_run_dir(out_dir, configs, seeds)
    state = init_batch(configs, seeds)
    returns = np.full((n, n_episodes), np.nan, np.float32)
    saved = np.zeros(n, bool)
    if out_dir is not None:
        restored = ckpt.restore_chunk(out_dir, state) if resume else None
        if restored is not None:
            state, returns, saved = restored
        else:  # a fresh run, or --resume with nothing to resume from yet
            ckpt.start_run_dir(out_dir, configs, seeds)
    if sharding is not None:
        state = jax.device_put(state, sharding)
        compact = False
    _, chunk = _compiled_fns(static)

    done = int(np.max(np.asarray(state.episode)))
    solved = np.asarray(state.solved_episode) >= 0
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_episodes, initial=done, desc=desc or config.model, unit="ep",
                   dynamic_ncols=True)
        bar.set_postfix(solved=f"{int(solved.sum())}/{n}")
    members = np.arange(n)  # the distinct agents the chunk runs on (indices into the batch)
    size = n  # batch size of the chunk: members padded with copies of members[0]
    while done < n_episodes and not solved.all():
        m = min(chunk_episodes, n_episodes - done)
        active = np.flatnonzero(~solved)
        if compact and len(active) <= size // 2:
            # drop solved agents: a smaller batch (recompiles once per halving)
            size = _bucket(len(active), size)
            members = active
        if size == n:
            state, metrics = chunk(m)(state)
            rets = np.asarray(metrics.ret)
            rows = np.arange(n)
        else:
            k = len(members)
            idx = np.concatenate([members, np.repeat(members[:1], size - k)])
            sub = jax.tree.map(lambda x, i=idx: x[i], state)
            sub, metrics = chunk(m)(sub)
            state = jax.tree.map(lambda f, s_, a=members, k=k: f.at[a].set(s_[:k]), state,
                                 sub)
            rets = np.asarray(metrics.ret)[:k]
            rows = members
        returns[rows, done:done + m] = rets
        done += m
        solved_ep = np.asarray(state.solved_episode)
        solved = solved_ep >= 0
        for i in np.flatnonzero(solved):  # after its solve episode an agent is not trained
            returns[i, solved_ep[i]:] = np.nan
        if out_dir is not None:
            final = done >= n_episodes or solved.all()
            to_save = (solved | final) & ~saved
            for i in np.flatnonzero(to_save):
                ckpt.save_checkpoint(out_dir, seed=seeds[i], config=configs[i],
                                     actor_params=_index(state.actor_params, i),
                                     critic_params=_index(state.critic_params, i),
                                     solved_episode=int(solved_ep[i]))
            saved |= to_save
            ckpt.save_chunk(out_dir, state, returns, saved)
        if bar is not None:
            bar.update(m)
            bar.set_postfix(solved=f"{int(solved.sum())}/{n}")
    if bar is not None:
        bar.close()
    jax.block_until_ready(state)
    return EnsembleResult(
        config=config, seeds=np.asarray(seeds), returns=returns,
        solved_episode=np.asarray(state.solved_episode).astype(int),
        actor_params=state.actor_params, critic_params=state.critic_params,
        episodes_run=done, wall_time_s=time.perf_counter() - t0, state=state)


def _bucket(k: int, current: int) -> int:
    """Batch size for ``k`` active agents when shrinking from ``current``: halve until it
    would no longer hold them."""
    size = current
    while size // 2 >= k:
        size //= 2
    return max(size, k)


def _index(tree, i: int):
    return jax.tree.map(lambda x: np.asarray(x[i]), tree)
