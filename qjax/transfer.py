"""The training-inference transfer study (the paper's §2.7.2 and Figs. 6-7) as vmapped batches.

Agents trained at control frequencies ``f_train`` are deployed, with no parameter updates,
at every inference frequency ``f_inf`` and shot budget ``N`` on a device-noise model
(IQM fake Adonis by default), ``episodes`` evaluation episodes per (agent, f_inf, N). The
balancing duration of an episode is ``steps survived x tau`` (``tau = 1/f_inf``; at most
the 10 s episode). Each cell of the 5 x 5 duration matrix of one shot count pools the
episodes of all agents trained at that ``f_train``: mean +- std over ``seeds x episodes``.

Batching: the host loops over ``f_inf``, and everything else (agents x
readout-mitigation mode x shot counts x episodes) is one ``jax.jit(jax.vmap(...))`` batch
per frequency; each episode is a ``lax.while_loop`` that stops when it terminates (under
``vmap``, when the batch's last episode ends), so no padding or masks are needed; with
``lanes`` the batch runs that many episodes at a time, a finished episode's lane taking
the next (:func:`make_batch_fn`). The frequencies share one compiled program, their step
``tau``, step limit and key passed in (``horizon``: the longest episode), but for one
whose step XLA rounds differently as an argument (:func:`qjax.env.steps_alike_traced`,
20 Hz), which has its own; training does the same (``train(horizon=)``).

Each episode is :func:`qjax.agents.evaluate` (the one inference rollout). Readout
mitigation is its traced ``mitigate`` argument: the unmitigated and the mitigated policy
run in the same batch with the *same* keys, so both start from the same reset states
and the first steps see the same shot counts (common random numbers; their difference map
is less noisy than two independent runs).

Keys: the episode key of (agent seed s, f_train, f_inf, N, episode e) is
``split(fold_in(fold_in(fold_in(fold_in(key, mHz(f_inf)), mHz(f_train)), s), N), E)[e]``
with ``mHz(f) = round(1000 f)``, so a cell's numbers do not depend on which other
frequencies, seeds or shot counts are in the run.

The library returns data (:class:`AgentBatch`, :class:`TransferResult` with its cell
statistics); ``python -m experiments.transfer_matrix`` prints, plots and writes files.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from qjax import validate
from qjax.agents.evaluate import episode_advance, episode_start, evaluate
from qjax.env import (
    PAPER_FREQUENCIES_HZ,
    CartPoleParams,
    episode_arguments,
    episode_params,
    frequency_label,
    horizon_params,
    paper_frequency,
    steps_alike_traced,
)
from qjax.quantum.noise import NoiseProfile
from qjax.quantum.sampling import MAX_N

__all__ = [
    "FAKE_ADONIS_LAYOUT",
    "MAX_SHOTS",
    "PAPER_SHOTS",
    "RECIPES",
    "TRAIN_BACKENDS",
    "AgentBatch",
    "TransferResult",
    "check_frequencies",
    "check_shot_counts",
    "deployment_noise",
    "full_episode_seconds",
    "load_agents",
    "make_batch_fn",
    "recipe_config",
    "run_transfer",
    "train_or_load",
]

#: Inference shot budgets of the paper's duration matrices.
PAPER_SHOTS = (128, 256, 512, 1024)

#: Training recipes. ``paper``: exactly the paper's §2.7.2 (500 episodes, parameter shift
#: with 4096 noiseless shots, Adam lr 0.05 for actor and critic, betas 0.9/0.999); what the
#: paper leaves open is pinned in :func:`recipe_config`. ``tuned``: lr 0.01, 1000 episodes.
RECIPES = ("paper", "tuned")

#: Training backends of the PQC. ``shots``: the paper's main study, N-shot estimates with
#: parameter-shift gradients (``hybrid_ps``, N = 4096 unless overridden). ``exact``: the
#: exact expectation value with autodiff gradients (``hybrid_exact``), the backend of the
#: paper's discussion of which training frequency transfers best.
TRAIN_BACKENDS = ("shots", "exact")

#: Largest shot count per circuit: the sampler's (:data:`qjax.quantum.sampling.MAX_N`,
#: exact float32 counts; the batch holds shot counts as uint32).
MAX_SHOTS = MAX_N
#: Steps per dispatch of a batch run in lanes (:func:`make_batch_fn`'s ``lanes``): a lane
#: whose episode ends mid-chunk waits for the chunk's end before it takes the next one.
CHUNK_STEPS = 25


def _mhz(f: float) -> int:
    return round(1000.0 * float(f))


# ---------------------------------------------------------------------------- validation

def check_frequencies(values: Sequence[Any], *, episode_seconds: float = 10.0,
                      what: str = "frequency") -> tuple[float, ...]:
    """Parse control frequencies (Hz) as the paper writes them (``33`` -> 100/3 Hz).

    Raises:
        ValueError: empty, duplicated, or a frequency the env refuses (non-positive,
            non-finite, or an episode of zero steps); the message lists the paper's values.
    """
    valid = ", ".join(frequency_label(f) for f in PAPER_FREQUENCIES_HZ)
    values = list(values)
    if not values:
        raise ValueError(f"need at least one {what} (the paper's: {valid} Hz)")
    out = []
    for v in values:
        try:
            f = paper_frequency(v)
            CartPoleParams(frequency_hz=f, episode_seconds=episode_seconds)
        except ValueError as e:
            raise ValueError(f"invalid {what} {v!r} Hz: {e}. A frequency must be finite, > 0 "
                             f"and give at least one step in a {episode_seconds:g} s episode; "
                             f"the paper's are {valid} Hz") from None
        out.append(f)
    if len({_mhz(f) for f in out}) != len(out):
        raise ValueError(f"duplicated {what}: {values}")
    return tuple(out)


def check_shot_counts(values: Sequence[Any]) -> tuple[int, ...]:
    """Positive integer shot budgets up to :data:`MAX_SHOTS` (the paper's: 128 ... 1024)."""
    valid = ", ".join(str(s) for s in PAPER_SHOTS)
    values = list(values)
    if not values:
        raise ValueError(f"need at least one shot count (the paper's: {valid})")
    out = []
    for v in values:
        ok = not isinstance(v, bool)
        try:  # text as the command line gives it: "1024", or "1e3" when integral
            f = float(v)
            n = int(v) if isinstance(v, int | np.integer) else int(f)
            ok = ok and n == f and n >= 1
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            raise ValueError(f"shot counts must be positive integers (e.g. the paper's {valid}),"
                             f" got {v!r}")
        if n > MAX_SHOTS:
            raise ValueError(f"shot count {v!r} is above {MAX_SHOTS} = 2^24, the largest "
                             "count the sampler's float32 arithmetic holds exactly")
        out.append(n)
    if len(set(out)) != len(out):
        raise ValueError(f"duplicated shot counts: {values}")
    return tuple(out)


# ---------------------------------------------------------------------------- training

def recipe_config(recipe: str, frequency_hz: float, *, episodes: int | None = None,
                  train_shots: int | None = None, episode_seconds: float = 10.0,
                  train_backend: str = "shots", ansatz: str = "paper"):
    """The :class:`~qjax.agents.TrainConfig` of a recipe at one training frequency.

    * ``paper``: ``hybrid_ps``, 500 episodes, 4096 shots (noiseless), Adam lr 0.05 for both
      networks (betas 0.9/0.999), 10 s episodes. What the paper leaves open is pinned
      here: gamma 0.99, Huber delta 1, returns standardised over each episode, solved =
      100 consecutive 10 s episodes, after which the trainer freezes the agent.
    * ``tuned``: the same, with Adam lr 0.01 for both networks and 1000 episodes (lr 0.05
      makes a quarter of the paper recipe's agents collapse to a one-sided policy; see
      ``docs/transfer_matrix.md`` for what each recipe's agents reach).

    Args:
        recipe: one of :data:`RECIPES`.
        frequency_hz: training control frequency (Hz).
        episodes, train_shots: override the recipe's episode cap / training shot count.
        episode_seconds: simulated time of a full episode (the paper: 10 s).
        train_backend: one of :data:`TRAIN_BACKENDS`; ``exact`` trains ``hybrid_exact``
            with the same hyperparameters (and takes no ``train_shots``).
        ansatz: the hybrid models' circuit (``"NAME"`` or ``"NAME:N"``,
            :func:`qjax.models.ansatz.parse_spec`); the recipe is the same for every one.
    """
    from qjax.agents import TrainConfig

    if recipe not in RECIPES:
        raise ValueError(f"unknown recipe {recipe!r}; valid recipes: {', '.join(RECIPES)}")
    if train_backend not in TRAIN_BACKENDS:
        raise ValueError(f"unknown training backend {train_backend!r}; valid backends: "
                         f"{', '.join(TRAIN_BACKENDS)}")
    if train_backend == "exact" and train_shots is not None:
        raise ValueError("training shots apply to the shots backend only, not to exact")
    # every hyperparameter pinned here, so a change of the trainer's defaults cannot change
    # a recipe (and its checkpoints stay valid)
    base = {"model": "hybrid_ps", "frequency_hz": float(frequency_hz),
            "episode_seconds": float(episode_seconds), "shots": 4096, "adam_b1": 0.9,
            "adam_b2": 0.999, "gamma": 0.99, "huber_delta": 1.0, "normalize_returns": True}
    if recipe == "paper":
        kw = {**base, "episodes": 500, "actor_lr": 0.05, "critic_lr": 0.05}
    else:
        kw = {**base, "episodes": 1000, "actor_lr": 0.01, "critic_lr": 0.01}
    if episodes is not None:
        kw["episodes"] = episodes
    if train_shots is not None:
        kw["shots"] = train_shots
    if train_backend == "exact":
        kw["model"] = "hybrid_exact"
    kw["ansatz"] = ansatz
    kw["solve_window"] = min(100, kw["episodes"])
    return TrainConfig(**kw)


@dataclasses.dataclass(frozen=True)
class AgentBatch:
    """Trained hybrid actors, stacked for ``vmap``.

    Attributes:
        actor: the actor module (all agents share its architecture; its own PQC config is
            not used at inference: the PQC runs with the study's shots and noise).
        actor_params: flax variables with a leading agent axis ``A``.
        train_frequency_hz: ``(A,)`` training frequency of each agent.
        seeds: ``(A,)`` training seeds.
        solved_episode: ``(A,)`` 1-based solve episode, -1 if unsolved.
    """

    actor: Any
    actor_params: Any
    train_frequency_hz: np.ndarray
    seeds: np.ndarray
    solved_episode: np.ndarray

    def __len__(self) -> int:
        return len(self.seeds)


#: IQMFakeAdonis qubit (index as Qiskit's ``initial_layout``) of each circuit qubit of an
#: ansatz when deployed: circuit qubit 0 on QB3, the hub of the star (coupled to every
#: other qubit), then QB1, QB2, QB4, QB5.
FAKE_ADONIS_LAYOUT = (2, 0, 1, 3, 4)


def deployment_noise(ansatz: str, preset: str = "fake_adonis", qubit: str | None = None):
    """``(noise, info)`` that the actor of ``ansatz`` is deployed on for noise ``preset``.

    The paper's circuit: the single-qubit :class:`~qjax.quantum.noise.NoiseProfile` preset
    on ``qubit`` (default QB3). Any other ansatz: ``fake_adonis`` only (the device noise of
    its qubits on :data:`FAKE_ADONIS_LAYOUT`; ``qubit`` must be None or QB3, the hub), or
    ``noiseless`` (``None``, the ideal circuit; no readout to mitigate).

    Raises:
        ValueError: a preset the ansatz cannot be deployed on, or a qubit for an ansatz.
    """
    from qjax.models import make_ansatz
    from qjax.quantum.device_noise import DeviceNoise

    a = make_ansatz(ansatz)
    if a is None:
        profile = NoiseProfile.from_name(preset, qubit=qubit)
        info = {"preset": preset}
        if preset == "fake_adonis":
            info["qubit"] = qubit or "QB3"
        return profile, info
    if qubit not in (None, "QB3"):
        raise ValueError(f"ansatz {ansatz!r} is deployed with circuit qubit 0 on QB3 (the "
                         f"hub); --qubit {qubit} applies to the paper's circuit only")
    if preset == "noiseless":
        return None, {"preset": "noiseless"}
    if preset != "fake_adonis":
        raise ValueError(f"ansatz {ansatz!r}: device noise is modelled for fake_adonis only "
                         f"(or noiseless), got {preset!r}")
    noise = DeviceNoise.fake_adonis(FAKE_ADONIS_LAYOUT[:a.circuit.n_qubits])
    return noise, {"preset": "fake_adonis", "qubits": list(noise.qubits)}


def full_episode_seconds(frequencies_hz: Sequence[float],
                         episode_seconds: float = 10.0) -> np.ndarray:
    """Duration (s) of an episode that reaches the step cap at each frequency:
    ``max_steps x tau``, e.g. 9.99 s at 100/3 Hz (333 steps of 0.03 s)."""
    out = []
    for f in frequencies_hz:
        env = CartPoleParams(frequency_hz=float(f), episode_seconds=episode_seconds)
        out.append(env.max_steps * float(env.tau))
    return np.asarray(out)


def _run_dir(root, frequency_hz: float) -> Path:
    return Path(root) / f"f{frequency_label(frequency_hz)}Hz"


def _training_summary(returns: np.ndarray, solved: np.ndarray, max_return: float,
                      wall_s: float, trained: bool) -> dict:
    r = np.asarray(returns, float)
    last = r[:, -min(50, r.shape[1]):]
    # episodes never played (batch stopped early, all solved) are NaN: the agents were
    # frozen at 10 s, so count them as perfect in the summary
    last = np.where(np.isnan(last), max_return, last)
    solved = np.asarray(solved)
    return {
        "max_return": float(max_return),
        "mean_return_last50": float(np.mean(last)),
        "per_agent_return_last50": np.mean(last, axis=1).round(2).tolist(),
        "mean_return_first50": float(np.nanmean(r[:, :50])),
        "n_solved": int(np.sum(solved >= 0)),
        "solved_episode": solved.astype(int).tolist(),
        "wall_time_s": float(wall_s),
        "trained_now": bool(trained),
    }


def train_or_load(recipe: str, train_frequencies_hz: Sequence[float], seeds: Sequence[int],
                  root, *, episodes: int | None = None, train_shots: int | None = None,
                  episode_seconds: float = 10.0, train_backend: str = "shots",
                  ansatz: str = "paper", progress: bool = True, log: Callable[[str], None] | None = None,
                  workers: int | None = None,
                  checkpoint_every_s: float = 0.0) -> tuple[AgentBatch, dict, dict]:
    """Train (or, with checkpoints present, load) one ensemble per training frequency.

    Each ``f_train`` has its own trainer run directory ``root/f<label>Hz`` (the trainer's
    layout: ``run.json``, chunk checkpoints, ``agents/seed_<s>/``). A finished run is only
    read back (its chunk checkpoint restores the returns; no episode is played); an
    interrupted one resumes; a directory holding a different run is refused by the trainer.
    The ensembles train at once on ``workers`` threads, the highest ``f_train`` (the
    longest episodes) first (:func:`qjax.parallel.train_concurrently`: each ensemble's
    result is the one it has alone), in one compiled program (``train(horizon=)`` the
    longest episode; the same results as a program per frequency).

    Returns:
        ``(agents, summary, returns)``: the stacked actors; per ``f_train`` label the
        training summary (mean return of the last 50 episodes vs the maximum 10 f, solve
        episodes) and the ``(seeds, episodes)`` training returns (NaN: not played because
        every agent was solved and frozen).

    Args:
        recipe, episodes, train_shots, episode_seconds, train_backend, ansatz: as for
            :func:`recipe_config`.
        progress: the trainer's progress bar while training.
        log: called with a one-line note before each ensemble that trains (e.g. ``print``).
        workers: concurrent ensembles (default :func:`qjax.parallel.default_workers`).
        checkpoint_every_s: seconds between chunk checkpoints
            (:func:`qjax.agents.train`'s; 0: every chunk).
    """
    from qjax.agents import load_agent, validate_seeds
    from qjax.parallel import train_concurrently

    seeds = validate_seeds(seeds)
    cfgs = {f: recipe_config(recipe, f, episodes=episodes, train_shots=train_shots,
                             episode_seconds=episode_seconds, train_backend=train_backend,
                             ansatz=ansatz) for f in train_frequencies_hz}
    complete = {f: _complete_on_disk(_run_dir(root, f), seeds) for f in train_frequencies_hz}
    for f in train_frequencies_hz:
        if log is not None and not complete[f]:
            log(f"training {len(seeds)} agents at f_train = {frequency_label(f)} Hz "
                f"({cfgs[f].episodes} episodes, recipe {recipe!r}, {train_backend} backend) "
                f"-> {_run_dir(root, f)}")
    order = sorted(train_frequencies_hz, key=lambda f: -f)
    # one compiled program for every f_train: episodes in buffers of the longest one's
    horizon = max(c.max_steps for c in cfgs.values())
    # resume only an existing run: the trainer writes run.json only for a fresh start
    jobs = [{"config": cfgs[f], "seeds": seeds, "out_dir": _run_dir(root, f),
             "resume": (_run_dir(root, f) / "run.json").exists(),
             "progress": progress and not complete[f],
             "desc": f"f_train {frequency_label(f)} Hz",
             "checkpoint_every_s": checkpoint_every_s, "horizon": horizon} for f in order]
    results = dict(zip(order, train_concurrently(jobs, workers=workers)))
    params, freqs, seed_col, solved_col = [], [], [], []
    summary, all_returns, actor = {}, {}, None
    for f in train_frequencies_hz:
        result, run_dir = results[f], _run_dir(root, f)
        summary[frequency_label(f)] = _training_summary(
            result.returns, result.solved_episode, cfgs[f].env_params.max_return,
            result.wall_time_s, not complete[f])
        all_returns[frequency_label(f)] = np.asarray(result.returns)
        for s in seeds:
            ck = load_agent(run_dir, s)
            if ck.config.model not in ("hybrid_ps", "hybrid_exact"):
                raise ValueError(f"{run_dir}: seed {s} is a {ck.config.model} agent; the "
                                 "transfer study needs hybrid agents")
            if actor is None:
                actor, _ = ck.config.make_models()
            params.append(ck.actor_params)
            freqs.append(f)
            seed_col.append(s)
            solved_col.append(ck.solved_episode)
    stacked = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *params)
    agents = AgentBatch(actor=actor, actor_params=stacked,
                        train_frequency_hz=np.asarray(freqs, float),
                        seeds=np.asarray(seed_col, int),
                        solved_episode=np.asarray(solved_col, int))
    return agents, summary, all_returns


def _complete_on_disk(run_dir: Path, seeds: Sequence[int]) -> bool:
    return (run_dir / "run.json").exists() and all(
        (run_dir / "agents" / f"seed_{s}" / "meta.json").exists() for s in seeds)


def load_agents(run_dirs: dict[float, Any], seeds: Sequence[int]) -> AgentBatch:
    """Stack the actors of trainer run directories ``{f_train: run_dir}`` (no training).

    Raises:
        qjax.agents.CheckpointError: a missing or corrupted agent checkpoint.
    """
    from qjax.agents import load_agent

    params, freqs, seed_col, solved_col, actor = [], [], [], [], None
    for f, d in run_dirs.items():
        for s in seeds:
            ck = load_agent(d, s)
            if actor is None:
                actor, _ = ck.config.make_models()
            params.append(ck.actor_params)
            freqs.append(float(f))
            seed_col.append(int(s))
            solved_col.append(ck.solved_episode)
    stacked = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *params)
    return AgentBatch(actor=actor, actor_params=stacked,
                      train_frequency_hz=np.asarray(freqs, float),
                      seeds=np.asarray(seed_col, int), solved_episode=np.asarray(solved_col))


# ---------------------------------------------------------------------------- inference

def _lane_index(key, f_inf_mhz: int, train_mhz, seeds, modes, shots, episodes: int):
    """The batch's episodes flattened in ``(A, M, S, E)`` order: ``(keys, idx_a, modes,
    shots)`` per episode, keys as in the module docstring."""
    k_f = jax.random.fold_in(key, f_inf_mhz)

    def agent_keys(ft, seed):
        k_a = jax.random.fold_in(jax.random.fold_in(k_f, ft), seed)
        return jax.vmap(lambda n: jax.random.split(jax.random.fold_in(k_a, n),
                                                   episodes))(shots)

    keys = jax.vmap(agent_keys)(train_mhz, seeds)  # (A, S, E)
    n_a, n_s, n_m = keys.shape[0], shots.shape[0], modes.shape[0]
    idx_a, idx_m, idx_s, idx_e = (x.reshape(-1) for x in jnp.meshgrid(
        jnp.arange(n_a), jnp.arange(n_m), jnp.arange(n_s), jnp.arange(episodes),
        indexing="ij"))
    return keys[idx_a, idx_s, idx_e], idx_a, modes[idx_m], shots[idx_s]


def make_batch_fn(actor, env_params: CartPoleParams, noise: NoiseProfile | None, *,
                  episodes: int, greedy: bool = False, lanes: int | None = None,
                  chunk_steps: int = CHUNK_STEPS, horizon: int | None = None):
    """The batch of one inference frequency: :func:`qjax.agents.evaluate` per episode.

    Returns:
        ``fn(key, params (A, ...), train_mhz (A,), seeds (A,), modes (M,), shots (S,))
        -> steps (A, M, S, E)`` with ``E = episodes``; episode keys as in the module
        docstring (``train_mhz`` = round(1000 f_train)), shared by every mitigation mode.

    With ``lanes=None`` the batch is one jitted ``vmap`` over all ``A * M * S * E``
    episodes (each with its agent's parameters gathered; nested ``vmap``s of the binomial
    sampler's loops inside the episode loop compile several times slower): every episode
    costs a step until the batch's longest one ends. With ``lanes=W`` the episodes run
    ``W`` at a time, ``chunk_steps`` steps per dispatch, and a lane whose episode has ended
    takes the next one (one program of ``W`` lanes;
    :func:`qjax.agents.evaluate.episode_advance`):
    the batch costs about the sum of the episodes' lengths over ``W`` steps plus the
    longest one, for circuits whose per-episode step dominates (a density matrix of
    several qubits). Both give the same steps per episode.

    ``horizon`` (at least ``env_params.max_steps``): the frequency's episodes run in the
    program of episodes of ``horizon`` steps, its step, step limit and key as arguments,
    one program for every frequency with the same horizon (and the other arguments); the
    same steps per episode. A frequency whose step XLA rounds differently when it is an
    argument (:func:`qjax.env.steps_alike_traced`) keeps its own program.
    """
    episodes = validate.positive_int(episodes, "episodes", hi=validate.INT32_MAX)
    chunk_steps = validate.positive_int(chunk_steps, "chunk_steps")
    if lanes is not None:
        lanes = validate.positive_int(lanes, "lanes")
    f_inf_mhz = _mhz(env_params.frequency_hz)
    args = (actor, env_params, noise, episodes, bool(greedy), chunk_steps)
    extra: tuple = ()
    if horizon is not None:
        wide = horizon_params(env_params, horizon)
        if steps_alike_traced(env_params):
            args = (actor, wide, noise, episodes, bool(greedy), chunk_steps)
            extra = (*episode_arguments(env_params), np.uint32(f_inf_mhz))
    whole, setup, advance = _batch_programs(*args, shared=bool(extra))

    if lanes is None:
        return lambda *a: whole(*a, *extra)

    def fn(key, params, train_mhz, seeds, modes, shots):
        k_run, start, idx_a, mode_e, shots_e = setup(key, train_mhz, seeds, modes, shots,
                                                     *extra)
        n = int(idx_a.shape[0])
        w = min(lanes, n)
        out = np.zeros(n, np.int32)
        lane = np.arange(w, dtype=np.int32)
        fresh = np.ones(w, bool)
        idle = np.zeros(w, bool)
        carry = jax.tree.map(lambda s: s[:w], start)
        queued = w  # episodes [queued, n) wait for a lane
        while not idle.all():
            carry = advance(params, lane, fresh, idle, carry, k_run, start, idx_a, mode_e,
                            shots_e, *extra)
            t, done = np.asarray(carry[0]), np.asarray(carry[3])
            ended = ~idle & (done | (t >= env_params.max_steps))
            out[lane[ended]] = t[ended]
            slots = np.flatnonzero(ended)
            take = slots[:max(0, n - queued)]
            lane[take] = np.arange(queued, queued + take.size, dtype=np.int32)
            queued += take.size
            fresh = np.zeros(w, bool)
            fresh[take] = True
            idle = idle | ended
            idle[take] = False
        return out.reshape(len(train_mhz), len(modes), len(shots), episodes)

    return fn


@functools.lru_cache(maxsize=16)
def _batch_programs(actor, env_params: CartPoleParams, noise, episodes: int, greedy: bool,
                    chunk_steps: int, *, shared: bool):
    """The jitted ``(whole, setup, advance)`` of :func:`make_batch_fn` for ``env_params``;
    with ``shared``, each takes the frequency's ``(tau, step_limit, mHz)`` as its last
    three arguments (one program for every frequency run in ``env_params``'s episodes)."""

    def env_of(*episode):
        if not shared:
            return env_params, _mhz(env_params.frequency_hz)
        tau, step_limit, f_mhz = episode
        return episode_params(env_params, tau, step_limit), f_mhz

    @jax.jit
    def whole(key, params, train_mhz, seeds, modes, shots, *episode):
        env, f_mhz = env_of(*episode)
        one = functools.partial(evaluate, env_params=env, actor=actor, noise=noise,
                                greedy=greedy)
        keys, idx_a, mode_e, shots_e = _lane_index(key, f_mhz, train_mhz, seeds, modes,
                                                   shots, episodes)
        flat_params = jax.tree.map(lambda x: x[idx_a], params)
        steps = jax.vmap(lambda k, p, m, n: one(k, p, mitigate=m, shots=n))(
            keys, flat_params, mode_e, shots_e)
        return steps.reshape(train_mhz.shape[0], modes.shape[0], shots.shape[0], episodes)

    @jax.jit
    def setup(key, train_mhz, seeds, modes, shots, *episode):
        env, f_mhz = env_of(*episode)
        keys, idx_a, mode_e, shots_e = _lane_index(key, f_mhz, train_mhz, seeds, modes,
                                                   shots, episodes)
        k_run, start = jax.vmap(lambda k: episode_start(k, env))(keys)
        return k_run, start, idx_a, mode_e, shots_e

    @jax.jit
    def advance(params, lane, fresh, idle, carry, k_run, start, idx_a, mode_e, shots_e,
                *episode):
        env, _ = env_of(*episode)
        advance_one = functools.partial(episode_advance, env_params=env, actor=actor,
                                        noise=noise, greedy=greedy, max_advance=chunk_steps)

        def refill(c, s):
            f = fresh.reshape(fresh.shape + (1,) * (c.ndim - 1))
            return jnp.where(f, s[lane], c)

        carry = jax.tree.map(refill, carry, start)
        carry = carry[:3] + (carry[3] | idle,)
        p = jax.tree.map(lambda x: x[idx_a[lane]], params)
        return jax.vmap(lambda k, c, p, m, n: advance_one(k, c, p, mitigate=m, shots=n))(
            k_run[lane], carry, p, mode_e[lane], shots_e[lane])

    return whole, setup, advance


@dataclasses.dataclass(frozen=True)
class TransferResult:
    """Durations of every inference episode, and the matrices built from them.

    Attributes:
        durations_s: ``(A, F_inf, M, S, E)`` balancing durations (s) of agent a at
            inference frequency i, mitigation mode m, shot count s, episode e.
        train_frequency_hz: ``(A,)``; train_frequencies_hz: the sorted unique values.
        inference_frequencies_hz: ``(F_inf,)``; shots: ``(S,)``; mitigate_modes: ``(M,)``.
        seeds: ``(A,)``; episode_seconds: the episode cap (s).
        noise: dict of the profile's fields (and its preset name, qubit, if known).
        wall_time_s: inference wall time per f_inf (compilation included).
    """

    durations_s: np.ndarray
    train_frequency_hz: np.ndarray
    inference_frequencies_hz: tuple[float, ...]
    shots: tuple[int, ...]
    mitigate_modes: tuple[bool, ...]
    seeds: np.ndarray
    episode_seconds: float
    noise: dict
    wall_time_s: dict

    @property
    def train_frequencies_hz(self) -> tuple[float, ...]:
        return tuple(sorted({float(f) for f in self.train_frequency_hz}))

    @property
    def full_seconds(self) -> np.ndarray:
        """``(F_inf,)`` duration of an episode that reached the cap: ``max_steps x tau``
        (9.99 s at 33 Hz, where 333 steps of 0.03 s fit in 10 s)."""
        return full_episode_seconds(self.inference_frequencies_hz, self.episode_seconds)

    def cells(self, mitigate: bool = False) -> dict[str, np.ndarray]:
        """Per (shots, f_train, f_inf): ``mean``, ``std`` (ddof 0, over seeds x episodes),
        ``std_of_agent_means``, ``full_fraction`` (episodes that reached the cap,
        :attr:`full_seconds`) and
        ``n``; each of shape ``(S, F_train, F_inf)``."""
        m = self.mitigate_modes.index(bool(mitigate))
        d = self.durations_s[:, :, m]  # (A, F, S, E)
        ft = self.train_frequencies_hz
        shape = (len(self.shots), len(ft), len(self.inference_frequencies_hz))
        out = {k: np.zeros(shape) for k in ("mean", "std", "std_of_agent_means",
                                            "full_fraction", "n")}
        full = self.full_seconds
        for j, f in enumerate(ft):
            sel = d[self.train_frequency_hz == f]  # (a, F, S, E)
            x = np.transpose(sel, (2, 1, 0, 3))  # (S, F, a, E)
            flat = x.reshape(x.shape[0], x.shape[1], -1)
            out["mean"][:, j] = flat.mean(-1)
            out["std"][:, j] = flat.std(-1)
            out["std_of_agent_means"][:, j] = x.mean(-1).std(-1)
            out["full_fraction"][:, j] = (flat >= full[None, :, None] - 1e-6).mean(-1)
            out["n"][:, j] = flat.shape[-1]
        return out

    def difference_cells(self) -> dict[str, np.ndarray]:
        """Mitigated minus unmitigated, paired per episode (same keys): ``mean`` and ``std``
        (ddof 0) of the per-episode difference per (shots, f_train, f_inf), each
        ``(S, F_train, F_inf)``.

        Raises:
            ValueError: the result holds only one mitigation mode.
        """
        if self.mitigate_modes != (False, True):
            raise ValueError("the difference needs both mitigation modes (mitigate=True)")
        diff = self.durations_s[:, :, 1] - self.durations_s[:, :, 0]  # (A, F, S, E)
        ft = self.train_frequencies_hz
        shape = (len(self.shots), len(ft), len(self.inference_frequencies_hz))
        out = {"mean": np.zeros(shape), "std": np.zeros(shape)}
        for j, f in enumerate(ft):
            x = np.transpose(diff[self.train_frequency_hz == f], (2, 1, 0, 3))
            flat = x.reshape(x.shape[0], x.shape[1], -1)
            out["mean"][:, j], out["std"][:, j] = flat.mean(-1), flat.std(-1)
        return out

    def to_json(self) -> dict:
        modes = {}
        for m in self.mitigate_modes:
            c = self.cells(m)
            modes["mitigated" if m else "unmitigated"] = {
                str(n): {k: np.round(v[s], 4).tolist() for k, v in c.items()}
                for s, n in enumerate(self.shots)}
        return {
            "rows_f_train_hz": list(self.train_frequencies_hz),
            "columns_f_inf_hz": list(self.inference_frequencies_hz),
            "labels": {"f_train": [frequency_label(f) for f in self.train_frequencies_hz],
                       "f_inf": [frequency_label(f) for f in self.inference_frequencies_hz]},
            "shots": list(self.shots),
            "episode_seconds": self.episode_seconds,
            "evaluation_episodes_per_agent": int(self.durations_s.shape[-1]),
            "agents_per_f_train": {frequency_label(f): int(np.sum(self.train_frequency_hz == f))
                                   for f in self.train_frequencies_hz},
            "noise": self.noise,
            "stat": "mean and std (ddof 0) of the balancing duration (s) over all "
                    "seeds x episodes of a cell",
            "matrices": modes,
            "wall_time_s": self.wall_time_s,
        }


def noise_record(noise: NoiseProfile | None, noise_info: dict | None = None) -> dict:
    """The deployment noise as :class:`TransferResult` records it: the profile's fields
    (``{"ideal": True}`` without one) and ``noise_info`` (its preset name, qubits)."""
    info = dict(noise.to_dict()) if noise is not None else {"ideal": True}
    info.update(noise_info or {})
    return info


def run_transfer(key: jax.Array, agents: AgentBatch, *,
                 inference_frequencies_hz: Sequence[float] = PAPER_FREQUENCIES_HZ,
                 shots: Sequence[int] = PAPER_SHOTS, episodes: int = 10,
                 noise: NoiseProfile | None = None, mitigate: bool = False,
                 greedy: bool = False, episode_seconds: float = 10.0,
                 noise_info: dict | None = None, progress: bool = True,
                 lanes: int | None = None) -> TransferResult:
    """Every agent at every ``f_inf`` and shot count, ``episodes`` episodes each.

    Args:
        key: root PRNG key of the inference study.
        agents: the stacked trained actors.
        inference_frequencies_hz: ``f_inf`` values (Hz; ``33`` means 100/3).
        shots: shot budgets per circuit execution.
        episodes: evaluation episodes per (agent, f_inf, shots).
        noise: device profile (:func:`deployment_noise`: a ``NoiseProfile`` for the paper's
            circuit, a ``DeviceNoise`` for an ansatz's); ``None`` only for the ideal circuit
            without mitigation.
        mitigate: also run every episode with readout-error mitigation (same keys).
        greedy: arg-max actions (default: sample from the policy, as in training).
        episode_seconds: simulated time of a full episode.
        noise_info: extra fields recorded with the noise profile (preset name, qubit).
        progress: tqdm bar over f_inf.
        lanes: run each frequency's episodes this many at a time, a finished episode's
            lane taking the next (:func:`make_batch_fn`; the same durations); None: all at
            once.
    Returns:
        :class:`TransferResult`.
    """
    f_inf = check_frequencies(inference_frequencies_hz, episode_seconds=episode_seconds,
                              what="inference frequency")
    shots = check_shot_counts(shots)
    episodes = validate.positive_int(episodes, "episodes", hi=validate.INT32_MAX)
    if mitigate and noise is None:
        raise ValueError("readout mitigation needs a noise profile")
    if lanes is not None:
        lanes = validate.positive_int(lanes, "lanes")
    modes = (False, True) if mitigate else (False,)
    modes_arr = jnp.asarray(modes)
    shots_arr = jnp.asarray(shots, jnp.uint32)
    train_mhz = jnp.asarray([_mhz(f) for f in agents.train_frequency_hz], jnp.uint32)
    seeds_arr = jnp.asarray(agents.seeds, jnp.uint32)
    out = np.zeros((len(agents), len(f_inf), len(modes), len(shots), int(episodes)))
    walls = {}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(f_inf), desc="inference", unit="f_inf", dynamic_ncols=True)
    # one program for every f_inf: episodes of the longest one's steps
    horizon = max(CartPoleParams(frequency_hz=f, episode_seconds=episode_seconds).max_steps
                  for f in f_inf)
    for i, f in enumerate(f_inf):
        t0 = time.perf_counter()
        env = CartPoleParams(frequency_hz=f, episode_seconds=episode_seconds)
        fn = make_batch_fn(agents.actor, env, noise, episodes=int(episodes), greedy=greedy,
                           lanes=lanes, horizon=horizon)
        steps = np.asarray(fn(key, agents.actor_params, train_mhz, seeds_arr, modes_arr,
                              shots_arr))
        out[:, i] = steps * env.tau
        walls[frequency_label(f)] = round(time.perf_counter() - t0, 2)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(f_inf=frequency_label(f), mean_s=f"{out[:, i].mean():.2f}",
                            wall_s=walls[frequency_label(f)])
    if bar is not None:
        bar.close()
    return TransferResult(durations_s=out, train_frequency_hz=agents.train_frequency_hz,
                          inference_frequencies_hz=f_inf, shots=shots, mitigate_modes=modes,
                          seeds=agents.seeds, episode_seconds=float(episode_seconds),
                          noise=noise_record(noise, noise_info), wall_time_s=walls)
