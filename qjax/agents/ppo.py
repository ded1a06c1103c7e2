"""Proximal Policy Optimization (Schulman et al. 2017) on qjax's CartPole, PureJaxRL style.

A whole run is one pure function of a key: ``train = make_train(config)``, then
``train(key)``; seeds run as ``jax.jit(jax.vmap(train))(keys)`` (:func:`train_seeds`).
The algorithm and its defaults are those of PureJaxRL's ``purejaxrl/ppo.py`` (Lu et al.
2022) for CartPole-v1:

1. COLLECT: ``num_envs`` environments step ``num_steps`` times with
   ``a ~ softmax(actor(s))``; a finished environment resets at once (its next observation
   is the reset one). Stored: ``s, a, log π_old(a|s), V_old(s), r, done``.
2. ADVANTAGES (GAE, Schulman et al. 2016): ``δ_t = r_t + γ V(s_{t+1}) (1 - done_t) - V(s_t)``,
   ``A_t = δ_t + γ λ (1 - done_t) A_{t+1}``, bootstrapped from ``V`` of the last observation;
   critic targets ``A + V_old``. A truncated episode (the 10 s cap) bootstraps from the
   value of its final state: its last reward is ``r + γ V(s_final)`` and it counts as done
   (PureJaxRL's gymnax CartPole treats truncation as termination).
3. UPDATE: ``update_epochs`` passes over the ``num_envs · num_steps`` samples in
   ``num_minibatches`` shuffled minibatches; each minibatch minimises
   ``-min(ρ Â, clip(ρ, 1 ± ε) Â) + c_v · ½ max((V - R)², (V_clip - R)²) - c_e · H(π)`` with
   ``ρ = π(a|s) / π_old(a|s)``, ``Â`` standardised over the minibatch and ``V_clip = V_old +
   clip(V - V_old, ±ε)``; one Adam step (``eps = 1e-5``) after global-norm clipping of the
   actor's and critic's gradients together, the learning rate annealed linearly to 0.

Networks: qjax's ``classical``, ``hybrid_exact`` and ``hybrid_ps`` actor and critic
(:func:`qjax.models.make_models`; the hybrid with finite shots draws fresh shots for every
forward pass, and its gradient is the shot-based parameter-shift rule), or ``purejaxrl``:
PureJaxRL's own 64-64 tanh actor and critic with orthogonal initialisation, which checks
this implementation against the published reference.

Randomness: ``train(key)`` splits ``key`` into (actor init, critic init, env reset, loop)
(the init pass's shots, if any, fold 1 into the init keys);
update ``u`` folds ``u`` into the loop key, split into (rollout, update); step ``t`` of the
rollout folds ``t`` and splits into (action, actor shots, critic shots, final-state
critic shots, resets); minibatch ``m`` of epoch ``k`` folds ``k`` then ``m``.

Solved (the paper's criterion, counted in PPO's stream of episodes): the episodes that
end during training, ordered by the step at which they end (environments of one step in
index order), are solved at the first episode whose last ``solve_window`` episodes all
reached the maximum return; :func:`solve_record` counts it in episodes and in env-steps.
Training continues to ``total_timesteps`` (PPO has no per-agent stop).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from qjax import validate
from qjax.agents.ppo_stats import first_solve_index
from qjax.env import CartPoleParams, reset, step
from qjax.models import MODEL_NAMES, PQCConfig, make_models

__all__ = [
    "NETWORKS",
    "PPOConfig",
    "PPOMetrics",
    "PPOState",
    "ReferenceActor",
    "ReferenceCritic",
    "SolveRecord",
    "make_train",
    "solve_record",
    "train_seeds",
]

#: Networks PPO trains: qjax's three models and PureJaxRL's reference MLP.
NETWORKS = (*MODEL_NAMES, "purejaxrl")


@dataclasses.dataclass(frozen=True, kw_only=True)
class PPOConfig:
    """One PPO run; defaults are PureJaxRL's CartPole-v1 configuration.

    Attributes:
        network: one of :data:`NETWORKS`.
        frequency_hz, episode_seconds: CartPole's control frequency (Hz) and episode length
            (s); ``max_steps = round(T f)``.
        shots: shots per circuit for ``hybrid_ps`` (ignored by the other networks).
        num_envs: parallel environments per agent.
        num_steps: rollout length per environment per update.
        total_timesteps: env-steps of the run (all environments together);
            ``num_updates = total_timesteps // (num_steps num_envs)``.
        update_epochs, num_minibatches: passes over a rollout and minibatches per pass.
        lr: Adam learning rate (annealed linearly to 0 over the updates if ``anneal_lr``).
        gamma, gae_lambda: discount and GAE λ, in [0, 1].
        clip_eps: ε of the clipped ratio (and of the value clipping).
        ent_coef, vf_coef: weights of the entropy bonus and of the value loss.
        max_grad_norm: global-norm clipping of the gradient.
        solve_window: consecutive maximum-return episodes that solve (the paper: 100).
    """

    network: str = "classical"
    frequency_hz: float = 50.0
    episode_seconds: float = 10.0
    shots: int = 1024
    num_envs: int = 4
    num_steps: int = 128
    total_timesteps: int = 500_000
    update_epochs: int = 4
    num_minibatches: int = 4
    lr: float = 2.5e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    solve_window: int = 100

    def __post_init__(self):
        validate.choice(self.network, "network", NETWORKS)
        for name in ("shots", "num_envs", "num_steps", "total_timesteps", "update_epochs",
                     "num_minibatches", "solve_window"):
            object.__setattr__(self, name, validate.positive_int(getattr(self, name), name))
        for name in ("frequency_hz", "episode_seconds", "lr", "clip_eps", "max_grad_norm"):
            object.__setattr__(self, name, validate.positive_float(getattr(self, name), name))
        for name in ("gamma", "gae_lambda"):
            object.__setattr__(self, name, validate.in_range(getattr(self, name), name, 0.0, 1.0))
        for name in ("ent_coef", "vf_coef"):
            object.__setattr__(self, name, validate.number(getattr(self, name), name, lo=0.0))
        object.__setattr__(self, "anneal_lr", validate.boolean(self.anneal_lr, "anneal_lr"))
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ValueError(f"num_envs * num_steps = {self.num_envs * self.num_steps} is not "
                             f"divisible by num_minibatches = {self.num_minibatches}")
        if self.num_updates < 1:
            raise ValueError(f"total_timesteps = {self.total_timesteps} is less than one "
                             f"rollout (num_steps * num_envs = {self.batch_size})")
        _ = self.env_params

    @property
    def env_params(self) -> CartPoleParams:
        return CartPoleParams(frequency_hz=float(self.frequency_hz),
                              episode_seconds=float(self.episode_seconds))

    @property
    def max_return(self) -> float:
        return self.env_params.max_return

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.num_minibatches

    @property
    def num_updates(self) -> int:
        return self.total_timesteps // self.batch_size

    @property
    def needs_key(self) -> bool:
        """Whether the networks' forward passes draw shots."""
        return self.network == "hybrid_ps"

    def make_models(self):
        """``(actor, critic)``: ``actor(obs (..., 4), key) -> logits (..., 2)``,
        ``critic(obs, key) -> value (...)``."""
        if self.network == "purejaxrl":
            return ReferenceActor(), ReferenceCritic()
        pqc = None
        if self.network != "classical":
            pqc = PQCConfig(shots=self.shots if self.network == "hybrid_ps" else None)
        return make_models(self.network, pqc=pqc)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **changes) -> PPOConfig:
        return dataclasses.replace(self, **changes)


class _ReferenceMLP(nn.Module):
    """PureJaxRL's 64-64 tanh MLP on the full observation, orthogonal init (gain √2 for the
    hidden layers, ``out_gain`` for the output), zero biases."""

    out: int
    out_gain: float

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        h = obs
        for _ in range(2):
            h = nn.tanh(nn.Dense(64, kernel_init=nn.initializers.orthogonal(math.sqrt(2.0)),
                                 bias_init=nn.initializers.zeros)(h))
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.out_gain),
                        bias_init=nn.initializers.zeros)(h)


class ReferenceActor(nn.Module):
    """PureJaxRL's CartPole actor: ``(obs (..., 4), key=None) -> logits (..., 2)``."""

    @nn.compact
    def __call__(self, obs: jax.Array, key: jax.Array | None = None) -> jax.Array:
        del key
        return _ReferenceMLP(out=2, out_gain=0.01)(obs)


class ReferenceCritic(nn.Module):
    """PureJaxRL's CartPole critic: ``(obs (..., 4), key=None) -> value (...)``."""

    @nn.compact
    def __call__(self, obs: jax.Array, key: jax.Array | None = None) -> jax.Array:
        del key
        return _ReferenceMLP(out=1, out_gain=1.0)(obs)[..., 0]


class PPOState(NamedTuple):
    """The loop carry of one agent (unbatched; ``vmap`` adds the seed axis)."""

    params: Any            # {"actor": variables, "critic": variables}
    opt_state: Any
    env_state: Any         # CartPoleState with a leading (num_envs,) axis
    obs: jax.Array         # (num_envs, 4)
    running_return: jax.Array  # (num_envs,) return of each environment's current episode
    key: jax.Array


class Rollout(NamedTuple):
    """One rollout, time on axis 0: ``(num_steps, num_envs, ...)``."""

    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array      # r (+ γ V(s_final) on a truncated step)
    done: jax.Array        # terminated or truncated
    episode_return: jax.Array  # the finished episode's return where done, else 0


class PPOMetrics(NamedTuple):
    """Per update ``(num_updates, ...)``: the finished episodes and the update's means."""

    done: jax.Array            # (U, num_steps, num_envs) bool: an episode ended here
    episode_return: jax.Array  # (U, num_steps, num_envs) its return (0 elsewhere)
    actor_loss: jax.Array      # (U,) clipped surrogate (mean over epochs and minibatches)
    value_loss: jax.Array      # (U,)
    entropy: jax.Array         # (U,) policy entropy (nats)


def _keyed(module, needs_key: bool):
    """``f(variables, obs, key)`` that passes the key only to a network that draws shots."""
    if needs_key:
        return lambda v, obs, key: module.apply(v, obs, key)
    return lambda v, obs, key: module.apply(v, obs)


def _make_rollout(config: PPOConfig, actor_fn, critic_fn):
    env_params = config.env_params
    gamma = config.gamma
    v_step = jax.vmap(step, in_axes=(None, 0, 0, None))
    v_reset = jax.vmap(reset, in_axes=(0, None))

    def env_step(carry: PPOState, t):
        key_act, key_a, key_c, key_f, key_reset = jax.random.split(
            jax.random.fold_in(carry.key, t), 5)
        logits = actor_fn(carry.params["actor"], carry.obs, key_a)
        value = critic_fn(carry.params["critic"], carry.obs, key_c)
        action = jax.random.categorical(key_act, logits).astype(jnp.int32)
        log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], 1)[:, 0]
        obs, env_state, reward, term, trunc, _ = v_step(key_act, carry.env_state, action,
                                                        env_params)
        final_value = critic_fn(carry.params["critic"], obs, key_f)
        done = term | trunc
        ep_ret = carry.running_return + reward
        reset_obs, reset_state = v_reset(jax.random.split(key_reset, config.num_envs),
                                         env_params)
        env_state = jax.tree.map(lambda r, s: jnp.where(_bcast(done, s), r, s), reset_state,
                                 env_state)
        new = carry._replace(env_state=env_state,
                             obs=jnp.where(done[:, None], reset_obs, obs),
                             running_return=jnp.where(done, 0.0, ep_ret))
        boot_reward = reward + gamma * trunc * jax.lax.stop_gradient(final_value)
        return new, Rollout(carry.obs, action, log_prob, value, boot_reward, done,
                            jnp.where(done, ep_ret, 0.0))

    def rollout(state: PPOState, key: jax.Array):
        carry, traj = jax.lax.scan(env_step, state._replace(key=key),
                                   jnp.arange(config.num_steps))
        return carry._replace(key=state.key), traj

    return rollout


def _bcast(mask: jax.Array, x: jax.Array) -> jax.Array:
    return mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))


def gae(traj: Rollout, last_value: jax.Array, gamma: float, lam: float):
    """Generalised advantage estimates and critic targets of one rollout.

    Args:
        traj: :class:`Rollout` with ``(T, E)`` ``reward``, ``value``, ``done``.
        last_value: ``(E,)`` value of the observation after the rollout.
        gamma, lam: discount γ and GAE λ.
    Returns:
        ``(advantages, targets)``, both ``(T, E)``; ``targets = advantages + value``.
    """
    def backward(carry, x):
        next_adv, next_value = carry
        reward, value, done = x
        not_done = 1.0 - done.astype(value.dtype)
        delta = reward + gamma * next_value * not_done - value
        adv = delta + gamma * lam * not_done * next_adv
        return (adv, value), adv

    _, adv = jax.lax.scan(backward, (jnp.zeros_like(last_value), last_value),
                          (traj.reward, traj.value, traj.done), reverse=True)
    return adv, adv + traj.value


def _make_loss(config: PPOConfig, actor_fn, critic_fn):
    eps = config.clip_eps

    def loss(params, batch, key):
        traj, adv, targets = batch
        key_a, key_c = jax.random.split(key)
        logits = actor_fn(params["actor"], traj.obs, key_a)
        value = critic_fn(params["critic"], traj.obs, key_c)
        logp_all = jax.nn.log_softmax(logits)
        log_prob = jnp.take_along_axis(logp_all, traj.action[:, None], 1)[:, 0]
        v_clipped = traj.value + jnp.clip(value - traj.value, -eps, eps)
        value_loss = 0.5 * jnp.maximum((value - targets) ** 2,
                                       (v_clipped - targets) ** 2).mean()
        ratio = jnp.exp(log_prob - traj.log_prob)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        actor_loss = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - eps, 1 + eps) * adv).mean()
        entropy = -(jnp.exp(logp_all) * logp_all).sum(-1).mean()
        total = actor_loss + config.vf_coef * value_loss - config.ent_coef * entropy
        return total, (actor_loss, value_loss, entropy)

    return loss


def _make_update(config: PPOConfig, tx, loss):
    grad_fn = jax.value_and_grad(loss, has_aux=True)
    n_mb = config.num_minibatches

    def minibatch(carry, x):
        params, opt_state = carry
        batch, key = x
        (_, aux), grads = grad_fn(params, batch, key)
        updates, opt_state = tx.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), aux

    def epoch(carry, k):
        params, opt_state, batch, key = carry
        key_perm, key_mb = jax.random.split(jax.random.fold_in(key, k))
        perm = jax.random.permutation(key_perm, config.batch_size)
        mbs = jax.tree.map(
            lambda x: x.reshape((config.batch_size,) + x.shape[2:])[perm]
            .reshape((n_mb, config.minibatch_size) + x.shape[2:]), batch)
        (params, opt_state), aux = jax.lax.scan(
            minibatch, (params, opt_state), (mbs, jax.random.split(key_mb, n_mb)))
        return (params, opt_state, batch, key), aux

    def update(params, opt_state, batch, key):
        (params, opt_state, _, _), aux = jax.lax.scan(
            epoch, (params, opt_state, batch, key), jnp.arange(config.update_epochs))
        return params, opt_state, jax.tree.map(jnp.mean, aux)

    return update


def _optimizer(config: PPOConfig):
    per_update = config.num_minibatches * config.update_epochs

    def schedule(count):
        return config.lr * (1.0 - (count // per_update) / config.num_updates)

    lr = schedule if config.anneal_lr else config.lr
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm),
                       optax.adam(lr, eps=1e-5))


def make_train(config: PPOConfig):
    """``train(key) -> (PPOState, PPOMetrics)``: one pure, jittable PPO run of ``config``
    (unbatched; ``jax.vmap`` it over keys)."""
    actor, critic = config.make_models()
    actor_fn = _keyed(actor, config.needs_key)
    critic_fn = _keyed(critic, config.needs_key)
    tx = _optimizer(config)
    rollout = _make_rollout(config, actor_fn, critic_fn)
    update = _make_update(config, tx, _make_loss(config, actor_fn, critic_fn))
    env_params = config.env_params

    def update_step(state: PPOState, u):
        # COLLECT TRAJECTORIES
        key_roll, key_last, key_upd = jax.random.split(jax.random.fold_in(state.key, u), 3)
        state, traj = rollout(state, key_roll)
        # ADVANTAGES
        last_value = critic_fn(state.params["critic"], state.obs, key_last)
        adv, targets = gae(traj, last_value, config.gamma, config.gae_lambda)
        # UPDATE
        params, opt_state, (a_loss, v_loss, ent) = update(
            state.params, state.opt_state, (traj, adv, targets), key_upd)
        state = state._replace(params=params, opt_state=opt_state)
        return state, PPOMetrics(traj.done, traj.episode_return, a_loss, v_loss, ent)

    def train(key: jax.Array):
        key_actor, key_critic, key_env, key_loop = jax.random.split(key, 4)
        obs0 = jnp.zeros((4,))
        # shots of the init pass (hybrid_ps; its outputs are discarded) from folded keys
        params = {"actor": actor.init(key_actor, obs0, jax.random.fold_in(key_actor, 1)),
                  "critic": critic.init(key_critic, obs0, jax.random.fold_in(key_critic, 1))}
        obs, env_state = jax.vmap(reset, in_axes=(0, None))(
            jax.random.split(key_env, config.num_envs), env_params)
        state = PPOState(params, tx.init(params), env_state, obs,
                         jnp.zeros((config.num_envs,)), key_loop)
        return jax.lax.scan(update_step, state, jnp.arange(config.num_updates))

    return train


def train_seeds(config: PPOConfig, seeds: Sequence[int]):
    """``jax.jit(jax.vmap(make_train(config)))`` on ``jax.random.key(seed)`` per seed.

    Returns:
        ``(PPOState, PPOMetrics)`` with the seed axis leading on every leaf.
    """
    from qjax.agents.train import seed_key, validate_seeds

    seeds = validate_seeds(seeds)
    keys = jnp.stack([seed_key(s) for s in seeds])
    return _jitted_train(config)(keys)


@functools.lru_cache(maxsize=8)
def _jitted_train(config: PPOConfig):
    return jax.jit(jax.vmap(make_train(config)))


class SolveRecord(NamedTuple):
    """Per agent (seed axis leading): the solve point and the episode stream.

    Attributes:
        solved_episode: ``(n,)`` 1-based episode of the solve, -1 if unsolved.
        solved_env_steps: ``(n,)`` env-steps (all environments together) when that
            episode ended, -1 if unsolved.
        episodes: ``(n,)`` episodes that ended during training.
        returns: list of ``n`` arrays, each agent's finished-episode returns in order.
        env_steps: list of ``n`` arrays, env-steps at which each of them ended.
    """

    solved_episode: np.ndarray
    solved_env_steps: np.ndarray
    episodes: np.ndarray
    returns: list
    env_steps: list


def solve_record(metrics: PPOMetrics, config: PPOConfig) -> SolveRecord:
    """The paper's solve criterion on each agent's stream of finished episodes (host side).

    Args:
        metrics: batched :class:`PPOMetrics` (seed axis leading).
        config: the run's config.
    """
    done = np.asarray(metrics.done)
    rets = np.asarray(metrics.episode_return)
    n, u, t, e = done.shape
    # env-steps when step t of update u has been taken by all environments
    steps = np.broadcast_to(((np.arange(u)[:, None] * t + np.arange(t)[None] + 1) * e)
                            [:, :, None], (u, t, e))
    se, ss, count, all_r, all_s = [], [], [], [], []
    for i in range(n):
        mask = done[i].reshape(-1)
        r = rets[i].reshape(-1)[mask]
        s = steps.reshape(-1)[mask]
        k = first_solve_index(r, config.max_return, config.solve_window)
        se.append(k)
        ss.append(int(s[k - 1]) if k > 0 else -1)
        count.append(int(mask.sum()))
        all_r.append(r)
        all_s.append(s)
    return SolveRecord(np.asarray(se), np.asarray(ss), np.asarray(count), all_r, all_s)
