"""The update stage of Algorithm 1: block sums of the losses' gradients, then one Adam step
per network.

Per episode, with ``w_k = valid_k / T_valid``:

* critic: ``L_critic = Σ_k w_k H_δ(R_k - v_k)``; its forward values ``v_k`` are also the
  baseline of the advantage ``A_k = R_k - v_k`` (one critic evaluation per step);
* actor: ``L_actor = -Σ_k w_k A_k log π(a_k|s_k) - β Σ_k w_k H(π(.|s_k))`` (``β`` = the
  entropy bonus, off by default), log π from the rollout's own PQC estimates with finite
  shots (the gradient's parameter-shift circuits draw fresh shots), else recomputed;
* optionally each gradient clipped to a global L2 norm; then Adam, separate optimizers.

The sums run over time blocks (``BlockLayout``): per agent over every block up to the
batch's longest episode (:func:`block_grad_sum`, blocks past the agent's end weigh 0), or
packed across the batch over each agent's own blocks only (:func:`packed_block_grads`).
Both give every agent the same sums.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import lax

from qjax.agents.acting import (
    ActorInputs,
    Collected,
    CriticInputs,
    in_groups,
    keeps_pqc_estimates,
)
from qjax.agents.config import TrainConfig
from qjax.agents.losses import weighted_actor_loss, weighted_critic_loss, weighted_entropy
from qjax.agents.state import BlockLayout, EpisodeMetrics, TrainState
from qjax.quantum.prx import wrap_angle

__all__ = ["PAIRS_PER_ROUND", "ActorBatch", "Grads", "UpdateOptions", "block_grad_sum",
           "make_update", "packed_block_grads", "update_options"]


class ActorBatch(NamedTuple):
    """The actor's blocked update inputs with the advantage ``A_k = R_k - v_k``."""

    inputs: ActorInputs
    advantage: jax.Array


class Grads(NamedTuple):
    """The summed losses and gradients of one episode (per agent)."""

    critic_loss: jax.Array
    critic: object
    actor_loss: jax.Array
    actor: object


class UpdateOptions(NamedTuple):
    """Static switches of the update (which optional terms are compiled in).

    Off, a term is not computed at all, so the default update is the paper's algorithm
    exactly; on, each agent's own ``HParams`` leaf sets it (``inf`` / 0 = no effect).
    """

    clip_grads: bool = False
    entropy_bonus: bool = False


def update_options(configs) -> UpdateOptions:
    """The options a batch of configs needs: each on if any config uses it."""
    return UpdateOptions(clip_grads=any(c.max_grad_norm is not None for c in configs),
                         entropy_bonus=any(c.entropy_coef > 0 for c in configs))


def block_grad_sum(loss_fn, params, active, xs, aux_zeros):
    """``Σ_b ∇ loss_fn(params, xs[b])`` over the active blocks (a real ``lax.cond``:
    skipped blocks cost nothing), the summed loss, and the per-block auxiliary outputs
    stacked (``aux_zeros`` on skipped blocks). Unbatched (one agent)."""
    zero = ((jnp.zeros(()), aux_zeros), jax.tree.map(jnp.zeros_like, params))

    def body(acc, inp):
        a, x = inp
        (loss, aux), grads = lax.cond(
            a, lambda x: jax.value_and_grad(loss_fn, has_aux=True)(params, x),
            lambda _: zero, x)
        return jax.tree.map(jnp.add, acc, (loss, grads)), aux

    (loss, grads), aux = lax.scan(body, (jnp.zeros(()), zero[1]), (active, xs))
    return loss, grads, aux


#: (agent, block) pairs per round of :func:`packed_block_grads`, whatever the batch size:
#: the study's hybrid_ps training took 26.6 s with 16, 28.7 s with 8 and 33.8 s with 50
#: (a round's unused pairs cost as much as used ones, and the last agents' episodes are
#: short).
PAIRS_PER_ROUND = 16


def packed_block_grads(loss_fn, params, own_blocks, xs, aux_zeros):
    """Per-agent ``Σ_b ∇ loss_fn(params_i, xs_i[b])`` over each agent's first
    ``own_blocks[i]`` blocks only, packed across the batch.

    The batch's ``Σ_i own_blocks[i]`` (agent, block) pairs are laid out agent-major and
    computed :data:`PAIRS_PER_ROUND` at a time, each with its own agent's gathered
    parameters, so an agent with a short episode costs only its own blocks and nobody
    computes the batch's longest episode. Every pair's loss, gradient and auxiliary output
    lands in its own ``(agent, block)`` slot; the slots are then summed over blocks in block
    order, so an agent's sums do not depend on which other agents share the batch. The
    round's width is fixed, not the batch size, because XLA's CPU code rounds a pair's
    reductions differently at different widths: a fixed width keeps an agent's update the
    same bit for bit in a batch of any size (a compacted batch, a split run, a grid). Slots
    not computed hold zeros (``aux_zeros``).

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

    width = PAIRS_PER_ROUND

    def round_(r, bufs):
        pos = r * width + jnp.arange(width)
        # (one fused comparison, not a binary search's loop of small kernels)
        agent = jnp.minimum(jnp.searchsorted(ends, pos, side="right", method="compare_all"),
                            n - 1)
        blk = jnp.clip(pos - starts[agent], 0, n_blocks - 1)
        (loss, aux), grads = value_and_grad(jax.tree.map(lambda p: p[agent], params),
                                            jax.tree.map(lambda x: x[agent, blk], xs))
        dest = jnp.where(pos < total, agent, n)  # past the last pair: dropped
        return jax.tree.map(lambda b, v: b.at[dest, blk].set(v, mode="drop"), bufs,
                            (loss, grads, aux))

    loss, grads, aux = lax.fori_loop(0, (total + width - 1) // width, round_, bufs)

    def block_sum(x):  # in block order: ((0 + x_0) + x_1) + ...
        acc = jnp.zeros_like(x[:, 0])
        for b in range(n_blocks):
            acc = acc + x[:, b]
        return acc

    return block_sum(loss), jax.tree.map(block_sum, grads), aux


def _block_losses(actor, critic, keep_pqc: bool, options: UpdateOptions):
    """``(critic_block_loss, actor_block_loss)``, each ``(params, x) -> (loss, aux)`` for
    one block of one agent."""

    def critic_block_loss(critic_params, x: CriticInputs):
        v = critic.apply(critic_params, x.obs, x.keys)
        return weighted_critic_loss(v, x.returns, x.weight, x.huber_delta), v

    def actor_block_loss(actor_params, x: ActorBatch):
        inp = x.inputs
        logits = actor.apply(actor_params, inp.obs, inp.keys,
                             inp.pqc_out if keep_pqc else None)
        log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), inp.action[:, None],
                                       axis=-1)[:, 0]
        loss = weighted_actor_loss(log_prob, x.advantage, inp.weight)
        if options.entropy_bonus:
            loss = loss - inp.entropy_coef * weighted_entropy(logits, inp.weight)
        return loss, None

    return critic_block_loss, actor_block_loss


def make_update(config: TrainConfig, actor, critic, options: UpdateOptions | None = None):
    """The update stage of one static config.

    Returns:
        ``(per_agent, packed, apply)``:

        * ``per_agent(state, col) -> Grads``: one agent, every block up to the batch's
          longest episode (unbatched; ``vmap`` it);
        * ``packed(states, cols) -> Grads``: the batch (agent axis leading), each agent's
          own blocks only (none for a solved agent: its losses read 0);
        * ``apply(state, col, grads) -> (state, EpisodeMetrics)``: Adam steps, then freeze
          from the solving episode on (unbatched).
    """
    options = UpdateOptions() if options is None else options
    block, _, t_pad = BlockLayout.of(config)
    adam = optax.scale_by_adam(b1=config.adam_b1, b2=config.adam_b2)
    critic_block_loss, actor_block_loss = _block_losses(
        actor, critic, keeps_pqc_estimates(actor), options)

    def per_agent(state: TrainState, col: Collected) -> Grads:
        c_loss, c_grads, values = block_grad_sum(
            critic_block_loss, state.critic_params, col.active, col.critic,
            jnp.zeros((block,), col.returns.dtype))
        batch = ActorBatch(col.actor, (col.returns - values.reshape(t_pad)).reshape(
            values.shape))
        a_loss, a_grads, _ = block_grad_sum(actor_block_loss, state.actor_params,
                                            col.active, batch, None)
        return Grads(c_loss, c_grads, a_loss, a_grads)

    def packed(states: TrainState, cols: Collected) -> Grads:
        c_loss, c_grads, values = packed_block_grads(
            critic_block_loss, states.critic_params, cols.own_blocks, cols.critic,
            jnp.zeros((block,), cols.returns.dtype))
        n = values.shape[0]
        batch = ActorBatch(cols.actor, (cols.returns - values.reshape(n, t_pad)).reshape(
            values.shape))
        a_loss, a_grads, _ = packed_block_grads(actor_block_loss, states.actor_params,
                                                cols.own_blocks, batch, None)
        return Grads(c_loss, c_grads, a_loss, a_grads)

    def adam_step(params, grads, opt_state, lr, max_norm):
        if options.clip_grads:
            grads, _ = optax.clip_by_global_norm(max_norm).update(grads, optax.EmptyState())
        updates, opt_state = adam.update(grads, opt_state, params)
        params = jax.tree.map(lambda p, u: p - lr * u, params, updates)
        return params, opt_state

    def apply(state: TrainState, col: Collected, g: Grads):
        hp = state.hparams
        new_actor, new_actor_opt = adam_step(state.actor_params, g.actor, state.actor_opt,
                                             hp.actor_lr, hp.max_grad_norm)
        new_critic, new_critic_opt = adam_step(state.critic_params, g.critic,
                                               state.critic_opt, hp.critic_lr,
                                               hp.max_grad_norm)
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
        theta, head_norm = in_groups(actor_diagnostics, pad_small=True)(state.actor_params)
        metrics = EpisodeMetrics(ret=col.ret, length=col.length, actor_loss=g.actor_loss,
                                 critic_loss=g.critic_loss, solved=col.now_solved,
                                 entropy=col.entropy, max_abs_logit=col.max_abs_logit,
                                 theta=theta, head_norm=head_norm)
        return new_state, metrics

    return per_agent, packed, apply


def actor_diagnostics(actor_params) -> tuple[jax.Array, jax.Array]:
    """``(θ wrapped to (-π, π], global L2 norm of the other parameters)`` of one actor
    (θ NaN without a PQC). The trainer computes it :func:`~qjax.agents.acting.in_groups`
    with ``pad_small`` (XLA rounds the norm's sum differently at every batch size: 2-9 of
    300 agents' norms moved in batches of 25, 50 or 64), so it is the same in any batch."""
    params = dict(actor_params["params"])
    theta = params.pop("theta", None)
    if theta is None:
        theta = jnp.full((), jnp.nan, jnp.float32)
    else:
        theta = wrap_angle(theta)
    return theta, optax.global_norm(params)
