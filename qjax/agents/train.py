"""Algorithm 1 of the paper (episodic actor-critic): the training loop.

One training run of one agent is a pure function of its key: ``init_state(key, hparams)``
then ``episode_step`` repeated, a ``lax.scan`` over episodes (:func:`make_agent_fns`).
Seeds run as a ``jax.vmap`` of it; :func:`make_train` builds the jitted batched core, and
:func:`train` / :func:`train_batch` are the thin host loop around it that runs jitted
chunks of episodes, shows progress, writes checkpoints, compacts the batch and stops early
once every agent is solved.

Per episode (paper, Algorithm 1), one stage per module:

1. COLLECT and RETURNS (:mod:`qjax.agents.acting`, which also defines the key tree): act
   with ``a_t ~ softmax(actor(s_t))`` until termination or ``max_steps``, then the
   bootstrapped returns from ``R_T = V(s_T)``.
2. UPDATE (:mod:`qjax.agents.update`, losses in :mod:`qjax.agents.losses`): the critic's
   Huber loss (its values are the advantage's baseline), the actor's policy-gradient loss,
   one Adam step each, separate optimizers. The hybrid models (:func:`packs_update`) pack
   each agent's own blocks across the batch; the classical models run every block up to the
   longest unsolved episode per agent, on the whole batch, after an episode loop that runs
   on small groups of agents in turn (:func:`grouped_rollout`; optionally shared out over
   threads, ``Trainer.threaded_chunk``, bit for bit the one-thread loop). Both give every
   agent the same sums.

Solved: at the first episode ``e`` (1-based) whose last ``solve_window`` episodes all reached
the maximum return ``10 f``. From that episode on (its own update included) the agent's
parameters and optimizer state are frozen inside the batch, and from the next episode on
it plays no step while it waits there to be compacted out (its returns after the solve are
not recorded).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import functools
import gc
import math
import os
import sys
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import lax

from qjax import validate
from qjax.agents.acting import CollectStages, Transition, make_collect_stages
from qjax.agents.config import TrainConfig
from qjax.agents.state import (
    BlockLayout,
    EpisodeMetrics,
    HParams,
    TrainState,
    hparams_of,
    seed_key,
)
from qjax.agents.update import (
    UpdateOptions,
    make_update,
    packed_block_grads,
    update_options,
)
from qjax.env import episode_arguments, episode_params, horizon_params, steps_alike_traced

__all__ = [
    "AgentFns",
    "CollapseDiagnostics",
    "EnsembleResult",
    "EpisodeMetrics",
    "HParams",
    "TrainState",
    "Trainer",
    "Transition",
    "agent_fns",
    "compaction_floor",
    "default_cache_dir",
    "enable_compilation_cache",
    "grouped_rollout",
    "horizon_config",
    "hparams_of",
    "init_batch",
    "make_agent_fns",
    "make_train",
    "memory_maps",
    "packed_block_grads",
    "packs_update",
    "release_programs",
    "rollout_group",
    "rollout_shares",
    "seed_key",
    "shares_programs",
    "static_config",
    "train",
    "train_batch",
    "usable_cores",
    "validate_seeds",
]

_AXIS = "agents"


def validate_seeds(seeds: Sequence[int]) -> list[int]:
    """Refuse empty, non-integer, duplicated seeds and seeds outside ``[0, 2**32 - 1]``
    (the range ``jax.random.key`` maps one-to-one)."""
    return validate.seed_list(seeds)


def packs_update(config: TrainConfig) -> bool:
    """Whether :func:`train` runs ``config`` with the packed update
    (:func:`packed_block_grads`): the hybrid models. Its one gradient slot per (agent,
    block) is nothing for their ~1.1k parameters; for the classical MLPs' ~34k per network
    it costs more than the skipped blocks save once episodes are long (measured in
    benchmarks/README.md), so they keep the per-agent update."""
    return config.model != "classical"


class AgentFns(NamedTuple):
    """The pure per-agent functions of one config (:func:`agent_fns`).

    Attributes:
        init_state: ``(key, hparams) -> TrainState``.
        collect: ``(state, axis_name=None) -> Collected`` (rollout and returns).
        episode_step: ``(state, axis_name=None) -> (state, EpisodeMetrics)``, every block
            up to the batch's longest episode.
        packed_episode_step: ``(states) -> (states, EpisodeMetrics)`` on the batch (agent
            axis leading), the update packed over each agent's own blocks.
        grouped_episode_step: ``(states) -> (states, EpisodeMetrics)`` on the batch: the
            episode's loop on groups of agents in turn (:func:`grouped_rollout`), then
            ``episode_step``'s returns and update on the whole batch (the same results).
        finish_update: ``(states, rollouts) -> (states, EpisodeMetrics)``: the second half
            of ``grouped_episode_step``, given the batch's rollouts.
        stages: ``collect``'s halves (:class:`~qjax.agents.acting.CollectStages`).
    """

    init_state: Callable
    collect: Callable
    episode_step: Callable
    packed_episode_step: Callable
    grouped_episode_step: Callable
    finish_update: Callable
    stages: CollectStages


def agent_fns(config: TrainConfig, options: UpdateOptions | None = None,
              env_params=None) -> AgentFns:
    """The per-agent stages of ``config`` wired into episodes. Only the static fields of
    ``config`` are used (model, frequency, episode length, shots, noise, Adam betas, solve
    window, block length); hyperparameters come from each state's ``hparams``; ``options``
    (default: those ``config`` needs) says which optional update terms are compiled in;
    ``env_params`` (default ``config.env_params``) may run another frequency's episodes
    (:func:`qjax.env.episode_params`)."""
    actor, critic = config.make_models()
    adam = optax.scale_by_adam(b1=config.adam_b1, b2=config.adam_b2)
    stages = make_collect_stages(config, actor, critic, env_params)

    def collect(state: TrainState, axis_name=None):
        ro = stages.rollout(state, axis_name)  # (t_end unbatched under vmap: the batch's)
        return stages.finish(state, ro, ro.t_end)

    per_agent, packed, apply = make_update(
        config, actor, critic, update_options([config]) if options is None else options)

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

    def finish_step(state: TrainState, ro, t_end):
        col = stages.finish(state, ro, t_end)
        return apply(state, col, per_agent(state, col))

    def episode_step(state: TrainState, axis_name=None):
        ro = stages.rollout(state, axis_name)
        return finish_step(state, ro, ro.t_end)

    def packed_episode_step(states: TrainState):
        cols = jax.vmap(functools.partial(collect, axis_name=_AXIS), axis_name=_AXIS)(states)
        return jax.vmap(apply)(states, cols, packed(states, cols))

    def grouped_episode_step(states: TrainState):
        return finish_update(states, grouped_rollout(stages.rollout, states))

    def finish_update(states: TrainState, ro):
        cols = jax.vmap(stages.finish, in_axes=(0, 0, None))(states, ro, jnp.max(ro.t_end))
        # the update's blocks end with the longest unsolved episode's (past an agent's own
        # blocks its steps weigh 0; a solved agent's update is discarded)
        active = jnp.arange(cols.active.shape[1]) < jnp.max(cols.own_blocks)

        def update(state, col):
            return apply(state, col, per_agent(state, col._replace(active=active)))

        return jax.vmap(update)(states, cols)

    return AgentFns(init_state, collect, episode_step, packed_episode_step,
                    grouped_episode_step, finish_update, stages)


#: Agents per group of :func:`grouped_rollout` (at most): the classical actors' weights of
#: a group (136 kB per agent) stay in a core's L2 cache across the episode's steps.
ROLLOUT_GROUP = 5


def rollout_group(n: int) -> int:
    """The group size :func:`grouped_rollout` uses for a batch of ``n``: the largest
    divisor of ``n`` not above :data:`ROLLOUT_GROUP`."""
    return max(g for g in range(1, min(n, ROLLOUT_GROUP) + 1) if n % g == 0)


def grouped_rollout(rollout, states: TrainState, group: int | None = None):
    """``vmap(rollout)`` of the batch (agent axis leading), run as a loop over groups of
    ``group`` agents (default :func:`rollout_group`; it must divide the batch), each group's
    episode loop to its own longest episode.

    One step of a batched rollout reads every agent's actor weights; the classical MLPs'
    (6.8 MB for 50 agents) then stream from memory at every step, while a small group's
    stay in cache for the whole episode. Each agent's valid steps are those of the batched
    loop (its computations do not depend on the others'); its ``t_end`` is its group's.
    """
    n = jax.tree.leaves(states)[0].shape[0]
    g = rollout_group(n) if group is None else group
    groups = jax.tree.map(lambda x: x.reshape((n // g, g) + x.shape[1:]), states)
    out = lax.map(jax.vmap(functools.partial(rollout, axis_name=_AXIS), axis_name=_AXIS),
                  groups)
    return jax.tree.map(lambda x: x.reshape((n,) + x.shape[2:]), out)


def make_agent_fns(config: TrainConfig):
    """The pure per-agent functions of a config.

    Returns:
        ``(init_state, episode_step)``: ``init_state(key, hparams) -> TrainState`` and
        ``episode_step(state) -> (state, EpisodeMetrics)``, both unbatched (``vmap`` them).
        Only the static fields of ``config`` are used; hyperparameters come from
        ``hparams``.
    """
    fns = agent_fns(config)
    return fns.init_state, fns.episode_step


def static_config(configs: Sequence[TrainConfig]) -> tuple[TrainConfig, UpdateOptions]:
    """The compile key of a batch: its first config with the array-leaf hyperparameters set
    to canonical values (so that configs differing only in those share one compiled
    function), and the optional update terms any of them needs."""
    c = configs[0].replace(actor_lr=1.0, critic_lr=1.0, gamma=1.0, huber_delta=1.0,
                           normalize_returns=False, max_grad_norm=None, entropy_coef=0.0,
                           episodes=configs[0].solve_window)
    return c, update_options(configs)


class Trainer(NamedTuple):
    """The jitted, batched core of one static config (:func:`make_train`); every function
    takes and returns the batched state (agent axis leading).

    Attributes:
        init: ``(keys (n,), hparams (n,)) -> TrainState``.
        collect: ``states -> Collected`` (the rollout stage alone; for profiling).
        episode: ``states -> (states, EpisodeMetrics (n,))``, one episode.
        chunk: ``n_episodes -> (states -> (states, EpisodeMetrics (n, n_episodes)))``.
        layout: the update's :class:`~qjax.agents.state.BlockLayout`.
        packed: whether the update is packed (:func:`packs_update`).
        threaded_chunk: ``(n_episodes, threads) -> (states -> (states, metrics))``, the
            same as ``chunk(n_episodes)`` bit for bit. For the per-agent (classical)
            update, each episode's loop runs on ``threads`` shares of the batch's agent
            groups at once, one thread each (:func:`rollout_shares`), then the update on
            the whole batch, one program per stage and episode; for the packed (hybrid)
            update, the whole chunk runs on each of :func:`packed_shares` at once, one
            thread each. With one share (``threads`` 1), the :attr:`compiled_chunk` of
            the batch.
        compiled_chunk: ``(n_episodes, states) -> compiled chunk``: ``chunk(n_episodes)``
            compiled ahead of time for the shapes of ``states`` (a batch of that size),
            once per size; thread-safe (a second caller waits for the first's compile),
            so a size can be compiled on another thread before it is needed.
        shares: ``(n, threads) -> [(start, stop), ...]``, the agent ranges
            ``threaded_chunk`` runs a batch of ``n`` on (one range: one program).
    """

    init: Callable
    collect: Callable
    episode: Callable
    chunk: Callable
    layout: BlockLayout
    packed: bool
    threaded_chunk: Callable
    compiled_chunk: Callable
    shares: Callable


def make_train(config: TrainConfig, options: UpdateOptions | None = None, *,
               horizon: int | None = None) -> Trainer:
    """The jitted batched training core of ``config``'s static part (cached: configs that
    differ only in array-leaf hyperparameters share it). ``Trainer.chunk(n)`` is a pure
    function ``states -> (states, metrics)`` of ``n`` episodes, a ``lax.scan`` of episodes
    under ``vmap`` over agents. ``horizon``: as for :func:`train`."""
    static, needed = static_config([config])
    return _trainer(static, needed if options is None else options, horizon)


def horizon_config(config: TrainConfig, horizon: int) -> TrainConfig:
    """The static config whose program runs ``config``'s episodes in buffers of ``horizon``
    steps (its ``max_steps``), the same for every frequency and episode length; ``tau`` and
    the step limit then come in as arguments. Refused where ``horizon`` is shorter than
    ``config``'s episode."""
    wide = horizon_params(config.env_params, horizon)
    return config.replace(frequency_hz=wide.frequency_hz,
                          episode_seconds=wide.episode_seconds)


def shares_programs(config: TrainConfig) -> bool:
    """Whether ``train(horizon=)`` runs ``config`` in the horizon's shared program (else in
    its own, with the same results): not where XLA rounds its step differently as an
    argument (:func:`qjax.env.steps_alike_traced`, 20 Hz) or where its episode is shorter
    than ``block_steps`` (its update's block, ``min(block_steps, max_steps)``, would
    differ from the horizon's)."""
    return steps_alike_traced(config.env_params) and config.max_steps >= config.block_steps


@functools.lru_cache(maxsize=32)
def _trainer(static: TrainConfig, options: UpdateOptions,
             horizon: int | None = None) -> Trainer:
    if horizon is None or not shares_programs(static):
        return _bind(_core(static, options, False), ())
    episode = episode_arguments(static.env_params)
    return _bind(_core(horizon_config(static, horizon), options, True), (episode,))


def _bind(core: Trainer, episode: tuple) -> Trainer:
    """``core``'s functions with the episode's ``(tau, step_limit)`` (``episode``, empty for
    a core of one frequency) as their last argument."""
    if not episode:
        return core

    def bind(f):
        return lambda *a: f(*a, *episode)

    return core._replace(
        collect=bind(core.collect), episode=bind(core.episode),
        chunk=lambda n: bind(core.chunk(n)),
        threaded_chunk=lambda n, threads: bind(core.threaded_chunk(n, threads)),
        compiled_chunk=lambda n, states: bind(core.compiled_chunk(n, states, *episode)))


@functools.lru_cache(maxsize=32)
def _core(static: TrainConfig, options: UpdateOptions, shared: bool) -> Trainer:
    """The trainer of ``static``. With ``shared``, every function but ``init`` is called
    with the episode's ``(tau, step_limit)`` as a last, traced argument (one program for
    every frequency run in ``static``'s buffers); without, with none (``static``'s own
    constants). ``shared`` is part of the cache key: the two kinds' programs differ."""
    fns0 = agent_fns(static, options)
    packed = packs_update(static)
    vmapped = functools.partial(jax.vmap, axis_name=_AXIS)

    def fns(*episode):  # (inside a trace: the episode's values may be traced)
        if not episode:
            return fns0
        (tau, step_limit), = episode
        return agent_fns(static, options, episode_params(static.env_params, tau, step_limit))

    def episode_fn(*episode):
        f = fns(*episode)
        return f.packed_episode_step if packed else f.grouped_episode_step

    @functools.lru_cache(maxsize=8)
    def chunk(n_episodes: int):
        def run(states, *episode):
            step = episode_fn(*episode)
            states, metrics = lax.scan(lambda s, _: step(s), states, None,
                                       length=n_episodes)
            # scan outputs are (episodes, agents, ...) -> (agents, episodes, ...)
            return states, jax.tree.map(lambda m: jnp.swapaxes(m, 0, 1), metrics)

        return jax.jit(run)

    def collect(states, *episode):
        f = fns(*episode)
        if packed:
            return vmapped(functools.partial(f.collect, axis_name=_AXIS))(states)
        ro = grouped_rollout(f.stages.rollout, states)
        return jax.vmap(f.stages.finish, in_axes=(0, 0, None))(states, ro,
                                                                jnp.max(ro.t_end))

    @functools.partial(jax.jit, static_argnums=1)
    def split(states, bounds: tuple[tuple[int, int], ...]):
        return tuple(jax.tree.map(lambda x, a=a, b=b: x[a:b], states) for a, b in bounds)

    @functools.partial(jax.jit, static_argnums=1)
    def rollout_share(share, group: int, *episode):  # (one program per share size)
        return grouped_rollout(fns(*episode).stages.rollout, share, group)

    @jax.jit
    def finish_update(states, shares, *episode):
        return fns(*episode).finish_update(states, _joined(shares))

    joined = jax.jit(_joined)
    programs: dict[tuple[int, int], Any] = {}  # (episodes, batch size) -> Future
    programs_lock = threading.Lock()

    def compiled_chunk(n_episodes: int, states, *episode):
        key = (n_episodes, jax.tree.leaves(states)[0].shape[0])
        with programs_lock:
            program = programs.get(key)
            owner = program is None
            if owner:
                program = programs[key] = concurrent.futures.Future()
        if owner:
            try:
                program.set_result(chunk(n_episodes).lower(states, *episode).compile())
            except BaseException as e:  # (the next caller compiles again)
                with programs_lock:
                    del programs[key]
                program.set_exception(e)
                raise
        return program.result()

    def shares(n: int, threads: int) -> list[tuple[int, int]]:
        if threads <= 1:
            return [(0, n)]
        return packed_shares(n, threads) if packed else rollout_shares(n, threads)

    def threaded_chunk(n_episodes: int, threads: int):
        def one(states, *episode):
            return compiled_chunk(n_episodes, states, *episode)(states, *episode)

        if threads <= 1:
            return one
        if packed:
            return lambda states, *episode: _packed_shares(
                lambda s: one(s, *episode), threads, split, joined, states)

        def run(states, *episode):
            n = jax.tree.leaves(states)[0].shape[0]
            g, bounds = rollout_group(n), tuple(rollout_shares(n, threads))
            if len(bounds) == 1:
                return one(states, *episode)
            pool, metrics = _rollout_pool(), []
            for _ in range(n_episodes):
                shares = list(pool.map(
                    lambda p: jax.block_until_ready(rollout_share(p, g, *episode)),
                    split(states, bounds)))
                states, m = finish_update(states, shares, *episode)
                metrics.append(m)
            return states, jax.tree.map(lambda *x: jnp.stack(x, axis=1), *metrics)

        return run

    def episode_step(states, *episode):
        return episode_fn(*episode)(states)

    return Trainer(init=jax.jit(jax.vmap(fns0.init_state)), collect=jax.jit(collect),
                   episode=jax.jit(episode_step), chunk=chunk,
                   layout=BlockLayout.of(static), packed=packed,
                   threaded_chunk=threaded_chunk, compiled_chunk=compiled_chunk,
                   shares=shares)


def rollout_shares(n: int, threads: int) -> list[tuple[int, int]]:
    """The ``(start, stop)`` agent ranges of a batch of ``n`` whose episode loops
    ``Trainer.threaded_chunk`` runs at once: its :func:`rollout_group` groups split into at
    most ``threads`` contiguous shares of near-equal size (whole groups each)."""
    g = rollout_group(n)
    groups = np.array_split(np.arange(n // g), min(threads, n // g))
    return [(int(c[0]) * g, (int(c[-1]) + 1) * g) for c in groups]


def _joined(parts):
    """The batches ``parts`` (pytrees, agent axis leading) concatenated in order."""
    return jax.tree.map(lambda *x: jnp.concatenate(x), *parts)


def packed_shares(n: int, threads: int) -> list[tuple[int, int]]:
    """The ``(start, stop)`` agent ranges a packed (hybrid) batch of ``n`` trains on at once
    in ``Trainer.threaded_chunk``: at most ``threads`` contiguous shares of near-equal
    size, none below :data:`PACKED_SHARE_MIN` agents (so one share, the whole batch, for
    ``n < 2 * PACKED_SHARE_MIN``)."""
    k = max(1, min(threads, n // PACKED_SHARE_MIN))
    parts = np.array_split(np.arange(n), k)
    return [(int(c[0]), int(c[-1]) + 1) for c in parts]


def _packed_shares(run, threads: int, split, joined, states):
    """``run`` (a packed chunk) on the :func:`packed_shares` of ``states``, one thread each,
    joined back in order: each agent's result is its own (it does not depend on its batch)."""
    n = jax.tree.leaves(states)[0].shape[0]
    bounds = tuple(packed_shares(n, threads))
    if len(bounds) == 1:
        return run(states)
    parts = list(_rollout_pool().map(lambda s: jax.block_until_ready(run(s)),
                                     split(states, bounds)))
    return joined(parts)


def usable_cores() -> int:
    """The CPU cores this process may use."""
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, n or 1)


@functools.lru_cache(maxsize=1)
def _rollout_pool():
    return concurrent.futures.ThreadPoolExecutor(max_workers=usable_cores(),
                                                 thread_name_prefix="qjax-rollout")


def init_batch(configs: Sequence[TrainConfig], seeds: Sequence[int], *,
               horizon: int | None = None) -> TrainState:
    """The batched initial :class:`TrainState` of agents ``(configs[i], seeds[i])``
    (``horizon``: as for :func:`train`; the state does not depend on it)."""
    trainer = _trainer(*static_config(configs), horizon)
    keys = jnp.stack([seed_key(s) for s in seeds])
    hps = jax.tree.map(lambda *x: jnp.stack(x), *[hparams_of(c) for c in configs])
    return trainer.init(keys, hps)


class CollapseDiagnostics(NamedTuple):
    """Per agent and episode (``(n, episodes)`` float32, NaN where ``returns`` is NaN):
    the fields of the same name in :class:`~qjax.agents.state.EpisodeMetrics`."""

    entropy: np.ndarray
    max_abs_logit: np.ndarray
    theta: np.ndarray
    head_norm: np.ndarray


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
        chunk_time_s: the part of it spent in the jitted chunks, waiting for their results
            included (their compilation too); the rest is host work.
        state: the final batched :class:`TrainState`.
        diagnostics: :class:`CollapseDiagnostics` per agent and episode (NaN for episodes
            played before a resume: chunk checkpoints hold the returns only).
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
    diagnostics: CollapseDiagnostics | None = None
    chunk_time_s: float = math.nan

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
          compact: bool | int = True, desc: str | None = None, stop=None,
          rollout_threads: int = 1, checkpoint_every_s: float = 0.0,
          horizon: int | None = None) -> EnsembleResult:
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
        progress: show progress (episodes done, agents solved, elapsed time): a tqdm bar on
            a terminal, else one line per chunk on stderr.
        chunk_episodes: episodes per jitted chunk (checkpoint and early-exit granularity).
        checkpoint_every_s: with ``out_dir``, checkpoint a chunk only once this many
            seconds have passed since the last chunk checkpoint (0, the default: every
            chunk); the last chunk, a chunk after which the run stops, and, when training
            ends on an error or an interrupt, the newest chunk not yet written are always
            checkpointed, so only a killed process (no Python left to write) loses more
            than its current chunk: at most this many seconds. The results do not depend
            on it.
        sharding: optional ``jax.sharding.Sharding`` for the seed axis; the batched state is
            ``jax.device_put`` onto it (every leaf has the seed axis leading). Disables
            ``compact`` (the batch keeps its size).
        compact: once at most half the batch is unsolved, continue on a batch of only the
            unsolved agents (halving; one recompile per halving), down to
            :func:`compaction_floor` (True: 24 agents for the hybrids, 2 for the classical
            model; an integer: that many; False: never). An agent's training does
            not depend on its batch or the batch's size: the same episodes, solve
            episodes and parameters bit for bit.
        desc: label of the progress bar (default: the model name).
        stop: optional ``threading.Event``; once it is set, training raises
            :class:`TrainingStopped` after the current chunk (and its checkpoint): how a
            run on another thread is interrupted (:func:`qjax.parallel.train_concurrently`).
        rollout_threads: threads the batch trains on at once (``Trainer.threaded_chunk``:
            the classical models' episode loops on shares of the batch, the hybrid models'
            whole chunks on shares of at least :data:`PACKED_SHARE_MIN` agents; the same
            results for any number; e.g. :func:`usable_cores`). Off by default: runs side
            by side (:func:`qjax.parallel.train_concurrently`) already fill the cores, and
            threads on top of them oversubscribe the cores; each share size and compacted
            batch size is also its own program to compile (``python -m benchmarks.floor``
            times it against one thread). While a chunk runs as one program on fewer
            threads than this, compaction's next batch size compiles ahead on a background
            thread (:func:`_next_size`). ``experiments.ensemble`` uses it for its hybrid
            models. Unused with ``sharding``.
        horizon: run the episodes in a program compiled for episodes of ``horizon`` steps
            (at least the config's ``max_steps``), whose step ``1/f`` and step limit
            ``round(T f)`` are arguments: runs of configs that differ only in
            ``frequency_hz`` or ``episode_seconds`` (e.g. a training frequency each) share
            its compiled programs when they pass the same ``horizon``. None (default):
            the config's own program, its frequency compiled in. The results do not
            depend on it (the padded steps hold zeros; the same episodes, returns and
            parameters bit for bit). A config whose ``1/f`` equals ``masspole *
            length`` (20 Hz for CartPole-v1: XLA rounds its compiled-in step
            differently) or whose episode is shorter than ``block_steps`` keeps its own
            program (:func:`shares_programs`).
    Returns:
        :class:`EnsembleResult`.
    """
    seeds = validate_seeds(seeds)
    return train_batch([config] * len(seeds), seeds, out_dir=out_dir, resume=resume,
                       progress=progress, chunk_episodes=chunk_episodes, sharding=sharding,
                       compact=compact, desc=desc, stop=stop,
                       rollout_threads=rollout_threads,
                       checkpoint_every_s=checkpoint_every_s, horizon=horizon)


class TrainingStopped(KeyboardInterrupt):
    """Raised by :func:`train_batch` when its ``stop`` event is set: the run stopped after a
    chunk checkpoint, like an interrupted one (``resume=True`` continues it)."""


_ARRAY_LEAVES = ("actor_lr", "critic_lr", "gamma", "huber_delta", "normalize_returns",
                 "max_grad_norm", "entropy_coef")


def _check_batch(configs: list, seeds: Sequence[int], chunk_episodes) -> list[int]:
    if not configs or len(configs) != len(seeds):
        raise ValueError("need one config per seed (and at least one)")
    seeds = validate.seed_list(seeds, distinct=False)
    static = static_config(configs[:1])[0]
    for c in configs[1:]:
        if static_config([c])[0] != static or c.episodes != configs[0].episodes:
            raise ValueError("train_batch configs may differ only in "
                             + ", ".join(_ARRAY_LEAVES))
    validate.positive_int(chunk_episodes, "chunk_episodes")
    return seeds


class _Progress:
    """Episodes done and agents solved: a tqdm bar on a terminal, else one line per chunk
    on stderr (a log gets no ``\\r`` frames)."""

    def __init__(self, enabled: bool, total: int, done: int, n: int, desc: str):
        self.total, self.n, self.desc, self.t0 = total, n, desc, time.perf_counter()
        self.bar = None
        self.enabled = enabled
        if enabled and sys.stderr.isatty():
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, initial=done, desc=desc, unit="ep",
                            dynamic_ncols=True)

    def update(self, done: int, m: int, n_solved: int) -> None:
        if self.bar is not None:
            self.bar.update(m)
            self.bar.set_postfix(solved=f"{n_solved}/{self.n}")
        elif self.enabled:
            print(f"{self.desc}: {done}/{self.total} ep, solved {n_solved}/{self.n}, "
                  f"{time.perf_counter() - self.t0:.0f} s", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class _Record:
    """Host-side per-agent, per-episode arrays filled chunk by chunk."""

    def __init__(self, n: int, n_episodes: int, returns: np.ndarray | None = None):
        def empty():
            return np.full((n, n_episodes), np.nan, np.float32)

        self.returns = empty() if returns is None else returns
        self.diag = CollapseDiagnostics(*(empty() for _ in CollapseDiagnostics._fields))

    def add(self, rows, done: int, m: int, metrics: EpisodeMetrics, k: int) -> None:
        self.returns[rows, done:done + m] = np.asarray(metrics.ret)[:k]
        for name in CollapseDiagnostics._fields:
            getattr(self.diag, name)[rows, done:done + m] = np.asarray(
                getattr(metrics, name))[:k]

    def drop_after_solve(self, solved_ep: np.ndarray) -> None:
        for i in np.flatnonzero(solved_ep >= 0):  # after its solve episode: not trained
            for a in (self.returns, *self.diag):
                a[i, solved_ep[i]:] = np.nan


def _run_chunk(chunk, state, members: np.ndarray, size: int, n: int):
    """One jitted chunk on ``members`` (padded to ``size`` with copies of the first):
    ``(state, metrics, rows)``."""
    if size == n:
        state, metrics = chunk(state)
        return state, metrics, np.arange(n)
    idx = np.concatenate([members, np.repeat(members[:1], size - len(members))])
    sub, metrics = chunk(_take(state, idx))
    pos = np.zeros(n, np.int32)
    pos[members] = np.arange(len(members))
    mask = np.zeros(n, bool)
    mask[members] = True
    return _put(state, sub, pos, mask), metrics, members


@jax.jit
def _take(state, idx):
    """The rows ``idx`` of every leaf: one program per batch size (applied leaf by leaf,
    each leaf shape would compile its own)."""
    return jax.tree.map(lambda x: x[idx], state)


@jax.jit
def _put(state, sub, pos, mask):
    """``state`` with each row ``r`` where ``mask[r]`` replaced by row ``pos[r]`` of ``sub``
    (a gather and a select: compiles faster than a scatter)."""
    def put(f, s):
        m = mask.reshape(mask.shape + (1,) * (f.ndim - 1))
        return jnp.where(m, s[pos], f)
    return jax.tree.map(put, state, sub)


class _Saver:
    """A run's checkpoints, written on one background thread while the next chunk runs.

    :meth:`save` queues the agent checkpoints of the newly solved (all unsaved ones at the
    end) and then the chunk checkpoint, and returns the updated ``saved`` mask at once; a
    queued save first waits for the one before it (so they land in order, each chunk's
    agents before the chunk that marks them saved) and an error of one is raised by the
    next :meth:`save` or by :meth:`wait`. A run interrupted or crashed while a save is in
    flight resumes from the chunk before it.

    With ``every_s`` > 0 a chunk is checkpointed only once ``every_s`` seconds have passed
    since the last checkpoint (and always the last chunk, and a chunk after which the run
    stops); :meth:`save_skipped` writes the newest chunk that was not, for a run that ends
    on an error or an interrupt.
    """

    def __init__(self, out_dir, configs, seeds, every_s: float = 0.0):
        self.out_dir, self.configs, self.seeds = out_dir, configs, seeds
        self.every_s = every_s
        self._pending = None
        self._pool = None
        self._last = time.perf_counter()
        self._skipped = None  # (state, returns, saved) of the newest chunk not written

    def save(self, state, record: _Record, saved, final: bool, force: bool = False
             ) -> np.ndarray:
        if not (final or force or time.perf_counter() - self._last >= self.every_s):
            self._skipped = (state, np.array(record.returns), saved)
            return saved
        return self._queue(state, np.array(record.returns), saved, final)

    def save_skipped(self) -> None:
        """Write the newest chunk :meth:`save` skipped, if any (then wait for it)."""
        if self._skipped is not None:
            skipped, self._skipped = self._skipped, None
            self._queue(*skipped, final=False)
            self.wait()

    def _queue(self, state, returns, saved, final: bool) -> np.ndarray:
        self._skipped = None
        solved_ep = np.asarray(state.solved_episode)
        to_save = ((solved_ep >= 0) | final) & ~saved
        saved = saved | to_save
        self.wait()
        if self._pool is None:
            self._pool = concurrent.futures.ThreadPoolExecutor(1, "qjax-checkpoint")
        # the state's arrays are immutable; the returns are the caller's copy
        self._pending = self._pool.submit(self._write, state, returns, solved_ep,
                                          np.flatnonzero(to_save), saved)
        self._last = time.perf_counter()
        return saved

    def _write(self, state, returns, solved_ep, new, saved):
        from qjax.agents import checkpoint as ckpt

        for i in new:
            ckpt.save_checkpoint(self.out_dir, seed=self.seeds[i], config=self.configs[i],
                                 actor_params=_index(state.actor_params, i),
                                 critic_params=_index(state.critic_params, i),
                                 solved_episode=int(solved_ep[i]))
        ckpt.save_chunk(self.out_dir, state, returns, saved)

    def wait(self) -> None:
        """Block until the queued save (if any) is on disk; raise its error."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def close(self) -> None:
        try:
            self.wait()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
                self._pool = None


def _start(configs, seeds, out_dir, resume: bool, horizon):
    """The initial (or restored) batched state, the record and the saved-agents mask."""
    from qjax.agents import checkpoint as ckpt

    n = len(seeds)
    if out_dir is not None:
        ckpt.check_run_dir(out_dir, configs, seeds)
    state = init_batch(configs, seeds, horizon=horizon)
    record, saved = _Record(n, configs[0].episodes), np.zeros(n, bool)
    if out_dir is not None:
        restored = ckpt.restore_chunk(out_dir, state) if resume else None
        if restored is not None:
            state, returns, saved = restored
            record = _Record(n, configs[0].episodes, returns)
        else:  # a fresh run, or --resume with nothing to resume from yet
            ckpt.start_run_dir(out_dir, configs, seeds)
    return state, record, saved


def train_batch(configs: Sequence[TrainConfig], seeds: Sequence[int], *, out_dir=None,
                resume: bool = False, progress: bool = True, chunk_episodes: int = 50,
                sharding=None, compact: bool | int = True,
                desc: str | None = None, stop=None,
                rollout_threads: int = 1, checkpoint_every_s: float = 0.0,
                horizon: int | None = None) -> EnsembleResult:
    """Like :func:`train`, but agent ``i`` has its own config ``configs[i]``.

    The configs may differ only in the array-leaf hyperparameters (``actor_lr``,
    ``critic_lr``, ``gamma``, ``huber_delta``, ``normalize_returns``, ``max_grad_norm``,
    ``entropy_coef``): a hyperparameter grid times seeds trains as one batch. Seeds may
    repeat across configs here. Gradient clipping and the entropy bonus are compiled in
    when any config uses them (the others then get ``inf`` / 0, no effect).

    A run that starts while no other runs and the process holds over half its memory maps
    first drops the compiled programs (:func:`release_programs`).
    """
    with _running():
        return _train_batch(configs, seeds, out_dir=out_dir, resume=resume,
                            progress=progress, chunk_episodes=chunk_episodes,
                            sharding=sharding, compact=compact, desc=desc, stop=stop,
                            rollout_threads=rollout_threads,
                            checkpoint_every_s=checkpoint_every_s, horizon=horizon)


def _train_batch(configs, seeds, *, out_dir, resume, progress, chunk_episodes, sharding,
                 compact, desc, stop, rollout_threads, checkpoint_every_s,
                 horizon) -> EnsembleResult:
    configs = list(configs)
    seeds = _check_batch(configs, seeds, chunk_episodes)
    if horizon is not None:
        horizon_config(configs[0], horizon)  # (refuses a bad horizon before any work)
    checkpoint_every_s = validate.number(checkpoint_every_s, "checkpoint_every_s", lo=0.0)
    enable_compilation_cache()
    n, n_episodes = len(seeds), configs[0].episodes
    t0 = time.perf_counter()
    state, record, saved = _start(configs, seeds, out_dir, resume, horizon)
    floor = compaction_floor(configs[0], compact)
    if sharding is not None:
        state = jax.device_put(state, sharding)
        floor = None
    trainer = _trainer(*static_config(configs), horizon)
    threads = 1 if sharding is not None else validate.positive_int(rollout_threads,
                                                                   "rollout_threads")
    done = int(np.max(np.asarray(state.episode)))
    solved = np.asarray(state.solved_episode) >= 0
    bar = _Progress(progress, n_episodes, done, n, desc or configs[0].model)
    # the chunk's distinct agents; its padded batch size (never 1: see MIN_BATCH)
    members, size = np.arange(n), max(n, MIN_BATCH)
    chunk_s = 0.0
    saver = (_Saver(out_dir, configs, seeds, checkpoint_every_s) if out_dir is not None
             else None)
    ahead: dict[int, Any] = {}  # batch size -> its program compiling on a spare core
    try:
        while done < n_episodes and not solved.all():
            m = min(chunk_episodes, n_episodes - done)
            active = np.flatnonzero(~solved)
            smaller = size if floor is None else _bucket(len(active), size, floor)
            if smaller < size:
                # drop solved agents: a smaller batch (recompiles once per halving)
                size, members = smaller, active
            nxt = _next_size(trainer, size, floor, threads)
            if nxt is not None and nxt not in ahead and done + m < n_episodes:
                ahead[nxt] = _compile_pool().submit(
                    trainer.compiled_chunk, min(chunk_episodes, n_episodes - done - m),
                    _take(state, np.arange(nxt)))  # (only its shapes matter)
            t_chunk = time.perf_counter()
            state, metrics, rows = _run_chunk(trainer.threaded_chunk(m, threads), state,
                                              members, size, n)
            record.add(rows, done, m, metrics, len(rows))  # (waits for the chunk)
            chunk_s += time.perf_counter() - t_chunk
            done += m
            solved_ep = np.asarray(state.solved_episode)
            solved = solved_ep >= 0
            record.drop_after_solve(solved_ep)
            stopping = stop is not None and stop.is_set()
            if saver is not None:
                saved = saver.save(state, record, saved,
                                   final=done >= n_episodes or solved.all(), force=stopping)
            bar.update(done, m, int(solved.sum()))
            if stopping and done < n_episodes and not solved.all():
                bar.close()
                raise TrainingStopped(f"stopped at episode {done}")
    except BaseException:
        if saver is not None:  # the newest chunk not yet checkpointed, then the error
            try:
                saver.save_skipped()
            except Exception as e:  # noqa: BLE001 (the error that stopped the run wins)
                warnings.warn(f"could not checkpoint the last chunk: {e}", RuntimeWarning,
                              stacklevel=2)
        raise
    finally:
        if saver is not None:  # (on an error too: the queued save lands first)
            saver.close()
    # a compile left running would take a core from the caller (its error, if any, is
    # raised where its program is needed)
    concurrent.futures.wait(list(ahead.values()))
    bar.close()
    jax.block_until_ready(state)
    return EnsembleResult(
        config=configs[0], seeds=np.asarray(seeds), returns=record.returns,
        solved_episode=np.asarray(state.solved_episode).astype(int),
        actor_params=state.actor_params, critic_params=state.critic_params,
        episodes_run=done, wall_time_s=time.perf_counter() - t0, state=state,
        diagnostics=record.diag, chunk_time_s=chunk_s)


def _next_size(trainer: Trainer, size: int, floor, threads: int) -> int | None:
    """The batch size whose chunk :func:`train_batch` compiles ahead, on a background
    thread, while it trains on ``size`` agents: compaction's next halving, when a chunk on
    ``size`` agents leaves cores idle (one program on fewer than ``threads`` threads) and
    the next size would run as one program too; else None. Compaction then finds its
    program ready (the same program it would compile itself)."""
    nxt = size // 2
    if (threads <= 1 or floor is None or nxt < max(floor, MIN_BATCH)
            or len(trainer.shares(size, threads)) > 1
            or len(trainer.shares(nxt, threads)) > 1):
        return None
    return nxt


@functools.lru_cache(maxsize=1)
def _compile_pool():
    return concurrent.futures.ThreadPoolExecutor(max_workers=1,
                                                 thread_name_prefix="qjax-compile")


#: Share of the process's memory-map limit past which a training run that starts alone
#: first drops the compiled programs (:func:`release_programs`).
RELEASE_MAPS_FRACTION = 0.5

_RUNS = {"active": 0}
_RUNS_LOCK = threading.Lock()


@contextlib.contextmanager
def _running():
    """One training run: on entry with no other run active, :func:`release_programs` when
    the process holds more than :data:`RELEASE_MAPS_FRACTION` of its memory maps (a run on
    another thread keeps its own programs alive while it trains, so none is dropped under
    it)."""
    with _RUNS_LOCK:
        if _RUNS["active"] == 0:
            release_programs(if_over=RELEASE_MAPS_FRACTION)
        _RUNS["active"] += 1
    try:
        yield
    finally:
        with _RUNS_LOCK:
            _RUNS["active"] -= 1


def memory_maps() -> tuple[int, int] | None:
    """``(maps, limit)``: the memory maps this process holds (``/proc/self/maps``) and the
    kernel's per-process limit (``vm.max_map_count``), or None where ``/proc`` does not say
    (not Linux)."""
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            limit = int(f.read())
        with open("/proc/self/maps", "rb") as f:
            maps = sum(1 for _ in f)
    except (OSError, ValueError):
        return None
    return maps, limit


def release_programs(*, if_over: float | None = None) -> bool:
    """Drop the compiled programs this process holds: the trainer's (one per configuration,
    chunk length and batch size) and JAX's caches (``jax.clear_caches``).

    XLA's CPU backend loads every kernel of a compiled program as its own object, about
    three memory maps each: a trainer's programs for one tiny run hold 1000-3500 maps
    (``hybrid_exact``, ``hybrid_ps``, classical), and Linux refuses a process more than
    ``vm.max_map_count`` maps (65530 by default), after which XLA crashes in its next
    compile. A process that trains many configurations (a sweep, a notebook, a test run)
    drops them now and then; a program needed again is traced again and read back from the
    persistent compilation cache (:func:`enable_compilation_cache`) or compiled. Results do
    not change.

    Args:
        if_over: drop only when the process holds more than this share of its limit
            (:func:`memory_maps`; never where it is unknown); None: always.
    Returns:
        Whether the programs were dropped.
    """
    if if_over is not None:
        usage = memory_maps()
        if usage is None or usage[0] <= if_over * usage[1]:
            return False
    _trainer.cache_clear()
    _core.cache_clear()
    jax.clear_caches()
    gc.collect()
    return True


def default_cache_dir() -> str:
    """``$QJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/qjax/jax``, else ``~/.cache/qjax/jax``."""
    if os.environ.get("QJAX_CACHE_DIR"):
        return os.environ["QJAX_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "qjax", "jax")


def enable_compilation_cache(path: str | None = None) -> str | None:
    """Turn on JAX's persistent compilation cache (so a second run of the same programs
    compiles nothing), unless one is configured already or ``QJAX_CACHE_DIR`` is ``off``.
    :func:`train_batch` calls it. Compiled programs are the same either way: results do not
    change.

    Args:
        path: cache directory (default :func:`default_cache_dir`).
    Returns:
        The cache directory in use, or None when off.
    """
    current = jax.config.jax_compilation_cache_dir
    if current:
        return current
    if os.environ.get("QJAX_CACHE_DIR", "").lower() == "off":
        return None
    from jax.experimental.compilation_cache import compilation_cache

    path = path or default_cache_dir()
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    compilation_cache.reset_cache()  # JAX decides on first compile whether a cache is used
    # the trainer's chunks take seconds to compile; skip caching the many tiny programs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path


#: Smallest batch the trainer gives a program of its own for the models with the packed
#: update (the hybrids): compaction halves a hybrid batch down to this many agents and no
#: further (:func:`compaction_floor`), and a hybrid batch on threads is split into shares of
#: at least this many (:func:`packed_shares`). A hybrid loop step costs little less on
#: fewer agents (``hybrid_ps``: 22, 16, 18, 21, 27, 50 us per step at 2, 3, 6, 12, 25, 50),
#: while every batch size is one more program to trace, lower and read back from the cache
#: (1-2 s) or, from an empty cache, to compile (about 5 s for ``hybrid_exact``, 13 s for
#: ``hybrid_ps``): the study's 50-agent hybrids train faster with a floor of 24 than of 12,
#: warm cache included (``benchmarks/README.md``).
PACKED_COMPACT_MIN = 24

#: Fewest agents in each share of a packed batch split over threads
#: (:func:`packed_shares`): :data:`PACKED_COMPACT_MIN`, for the same reason (a share of
#: fewer would cost about what a share of that many does).
PACKED_SHARE_MIN = PACKED_COMPACT_MIN


def compaction_floor(config: TrainConfig, compact: bool | int = True) -> int | None:
    """The smallest batch :func:`train_batch` compacts to, for its ``compact`` argument:
    None for False (no compaction); for True :data:`PACKED_COMPACT_MIN` with the packed
    update, else :data:`MIN_BATCH` (the classical update's cost is per agent); an integer
    ``n >= MIN_BATCH`` as given."""
    if isinstance(compact, bool | np.bool_):
        if not compact:
            return None
        return PACKED_COMPACT_MIN if packs_update(config) else MIN_BATCH
    return validate.integer(compact, "compact", lo=MIN_BATCH)


#: Smallest batch a chunk runs (fewer agents are padded with copies): XLA compiles a batch
#: of one agent without its batch axis, and some of its kernels then round differently
#: (the critic's output bias drifted by 1e-9 in 4 episodes), so an agent trained alone
#: would not be the same agent in a batch.
MIN_BATCH = 2


def _bucket(k: int, current: int, floor: int) -> int:
    """Batch size for ``k`` active agents when shrinking from ``current``: halve until it
    would no longer hold them or would fall below ``floor`` (and :data:`MIN_BATCH`)."""
    size = current
    while size // 2 >= max(k, floor, MIN_BATCH):
        size //= 2
    return max(size, k, MIN_BATCH)


def _index(tree, i: int):
    return jax.tree.map(lambda x: np.asarray(x[i]), tree)
