"""The records the training stages pass to each other: hyperparameters, agent state, the
episode's metrics and the static block layout of the update."""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from qjax.agents.config import TrainConfig

__all__ = ["BlockLayout", "EpisodeMetrics", "HParams", "TrainState", "hparams_of", "seed_key"]


class HParams(NamedTuple):
    """Per-agent hyperparameters as array leaves (a grid of them trains in one batch).

    ``max_grad_norm`` is ``inf`` when gradient clipping is off; ``entropy_coef`` 0 when the
    entropy bonus is off.
    """

    actor_lr: jax.Array
    critic_lr: jax.Array
    gamma: jax.Array
    huber_delta: jax.Array
    normalize_returns: jax.Array  # float 0/1
    max_grad_norm: jax.Array
    entropy_coef: jax.Array


def hparams_of(config: TrainConfig) -> HParams:
    """The array-leaf hyperparameters of ``config`` (float32 scalars)."""
    f = functools.partial(jnp.asarray, dtype=jnp.float32)
    clip = math.inf if config.max_grad_norm is None else config.max_grad_norm
    return HParams(actor_lr=f(config.actor_lr), critic_lr=f(config.critic_lr),
                   gamma=f(config.gamma), huber_delta=f(config.huber_delta),
                   normalize_returns=f(float(config.normalize_returns)),
                   max_grad_norm=f(clip), entropy_coef=f(config.entropy_coef))


def seed_key(seed: int) -> jax.Array:
    """The root key of one agent: ``jax.random.key(seed)`` (threefry)."""
    return jax.random.key(int(seed))


@struct.dataclass
class TrainState:
    """State of one agent (unbatched); the batched state has the seed axis leading on every
    leaf.

    Attributes:
        actor_params, critic_params: flax variable dicts.
        actor_opt, critic_opt: ``optax.scale_by_adam`` states.
        key_data: ``(2,)`` uint32, raw data of the agent's episode key (checkpointable).
        episode: int32, episodes played so far.
        streak: int32, consecutive episodes at the maximum return (kept once solved).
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


class EpisodeMetrics(NamedTuple):
    """Per-episode scalars of one agent (a chunk returns them with shape
    ``(agents, episodes)``).

    The collapse diagnostics describe the policy that acted in the episode and the actor's
    parameters it was drawn from (before the episode's update): ``entropy`` is the mean
    policy entropy ``H(π(.|s_t)) = -Σ_a π log π`` (nats) over the valid steps,
    ``max_abs_logit`` the largest ``|logit|`` of those steps (a softmax saturates as it
    grows: ``π`` of the other action is at most ``1/(1 + e^{|l_0 - l_1|})``), ``theta``
    the actor's PQC angle θ wrapped to ``(-π, π]`` (radians; NaN for the classical model)
    and ``head_norm`` the global L2 norm of the actor's other parameters (its dense
    layers; all of them for the classical model).
    """

    ret: jax.Array          # undiscounted return
    length: jax.Array       # steps survived
    actor_loss: jax.Array   # (the packed update computes none for a solved agent: 0)
    critic_loss: jax.Array
    solved: jax.Array       # bool, solved after this episode
    entropy: jax.Array
    max_abs_logit: jax.Array
    theta: jax.Array
    head_norm: jax.Array


class BlockLayout(NamedTuple):
    """How an episode's ``max_steps`` time steps split into update blocks (static ints).

    Attributes:
        block: steps per block (``min(config.block_steps, max_steps)``).
        n_blocks: blocks per padded episode.
        t_pad: ``n_blocks * block`` (>= ``max_steps``).
    """

    block: int
    n_blocks: int
    t_pad: int

    @classmethod
    def of(cls, config: TrainConfig) -> BlockLayout:
        block = min(config.block_steps, config.max_steps)
        n_blocks = -(-config.max_steps // block)
        return cls(block=block, n_blocks=n_blocks, t_pad=n_blocks * block)
