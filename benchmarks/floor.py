"""The default ensemble study against its floor: how far training is from this machine's
arithmetic limit.

    python -m benchmarks.floor                    # the full study: 3 models x 50 seeds x 1500
    python -m benchmarks.floor --quick            # smoke test (seconds; figures meaningless)
    python -m benchmarks.floor --table runs/benchmarks/floor.json  # README table of a run
    python -m benchmarks.floor --transfer         # + the transfer study's training, inference

Per model it trains the study's configuration (``experiments.ensemble``'s tuned
hyperparameters) with :func:`qjax.agents.train` and reports:

* useful agent-steps: the sum of every recorded return (episodes an agent trained on);
* useful FLOP, counted from the network shapes: ``2 x (kernel weights)`` per forward pass,
  per agent-step the actor forward when acting, then actor and critic forward and
  backward in the update (backward = 2 x forward);
* wall time split into compilation (JAX's own compile events: tracing, lowering and XLA;
  the batch's init is compiled first and reported apart), rollout and update (the
  jitted chunks' time split by the rollout's share, measured on the final batch by timing
  the trainer's rollout stage alone against its whole episode) and host (the rest);
* achieved useful GFLOP/s, and the ratio of the wall time to the floor: useful FLOP at the
  batched-matmul rate measured in this process, on the update's own shape
  ``(seeds x max_steps x 128) @ (128 x 256)`` in float32.

For the hybrid models the arithmetic is tiny; their floor is their circuit evaluations at
the batched circuit rate measured here, plus the head FLOP at the matmul rate, plus the
sequential control steps (each a loop iteration the batch cannot skip: the longest episode
of each episode's batch) at the measured cost of one ``lax.while_loop`` iteration.

With ``--grid``, a learning-rate grid (:data:`GRID_LR`, ``--grid-model``, default
``hybrid_exact``) times the seeds as one batch against the study's config on the seeds
alone, the grid's points one after another, and the grid's batch size at the study's
config (:func:`grid_study`), with each one-batch run's episode loop from its returns
(:func:`loop_profile`: the loop's length against what a loop that let each agent play on
without waiting for the others would run) and one episode timed at the shares' and
batches' widths (:func:`width_curve`: the rollout per agent per loop step, the update per
(agent, block) pair).

With ``--transfer``, the same rows for the transfer study's training (``python -m
experiments.transfer_matrix``'s paper recipe: ``hybrid_ps`` at 4096 shots, 10 seeds per
f_train, 500 episodes), one f_train after another; then the CLI's way from scratch (the
five ensembles at once, :func:`qjax.transfer.train_or_load`, into a fresh directory, then
:func:`qjax.transfer.run_transfer` on fake-Adonis noise), its training and inference
wall times.

The machine is shared: the wall times swing with the load; the in-process ratios are the
figures to quote. Writes ``runs/benchmarks/floor.json``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks._common import base_parser, time_call, write_json
from qjax.agents import TrainConfig, init_batch, make_train, train
from qjax.agents.train import release_programs, usable_cores
from qjax.models import MODEL_NAMES

#: circuit evaluations per agent-step: acting (actor), the update's forward passes (the
#: exact actor recomputes its value; with shots the rollout's estimate is reused) and the
#: parameter-shift pair of each network's theta gradient (the exact model's autodiff
#: costs the same as a pair)
CIRCUITS_PER_STEP = {"classical": 0, "hybrid_exact": 1 + 1 + 1 + 2 + 2,
                     "hybrid_ps": 1 + 0 + 1 + 2 + 2}


def forward_flop(params) -> int:
    """``2 x`` the kernel weights of a flax variable dict (one forward pass, one input)."""
    leaves = jax.tree_util.tree_leaves_with_path(params)
    return int(sum(2 * x.size for path, x in leaves if "kernel" in jax.tree_util.keystr(path)))


def matmul_rate(seeds: int, steps: int, repeats: int) -> float:
    """GFLOP/s of a batched float32 ``(seeds, steps, 128) @ (seeds, 128, 256)``."""
    a = jnp.ones((seeds, steps, 128), jnp.float32)
    b = jnp.ones((seeds, 128, 256), jnp.float32)
    f = jax.jit(lambda a, b: jnp.einsum("nti,nio->nto", a, b))
    t = time_call(lambda: jax.block_until_ready(f(a, b)), repeats=repeats).median
    return 2 * seeds * steps * 128 * 256 / t / 1e9


def circuit_rate(n: int, repeats: int) -> float:
    """Exact circuits/s of one batched call on ``n`` encodings."""
    from qjax.quantum import expval

    beta = jnp.linspace(-1.0, 1.0, 3 * n, dtype=jnp.float32).reshape(n, 3)
    f = jax.jit(lambda b: expval(b, 0.3))
    t = time_call(lambda: jax.block_until_ready(f(beta)), repeats=repeats).median
    return n / t


def loop_iteration_s(repeats: int, iters: int = 2000) -> float:
    """Seconds per iteration of a ``lax.while_loop`` with a tiny body (the cost of one
    sequential control step that no batching removes)."""
    f = jax.jit(lambda x: jax.lax.while_loop(lambda c: c[0] < iters,
                                             lambda c: (c[0] + 1, c[1] * 1.0001), (0, x)))
    t = time_call(lambda: jax.block_until_ready(f(jnp.ones(4))), repeats=repeats).median
    return t / iters


class _CompileClock:
    """Sums JAX's compile-event durations (tracing, lowering, XLA) while installed."""

    EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
              "/jax/core/compile/jaxpr_to_mlir_module_duration",
              "/jax/core/compile/backend_compile_duration")

    def __init__(self):
        self.total, self.backend = 0.0, 0.0
        jax.monitoring.register_event_duration_secs_listener(self._listen)

    def _listen(self, event, duration, **_):
        if event in self.EVENTS:
            self.total += duration
        if event == self.EVENTS[-1]:  # XLA itself (skipped on a persistent-cache hit)
            self.backend += duration


def fresh_programs() -> None:
    """Drop the compiled programs this process holds (JAX's in-memory caches and every
    trainer's programs, :func:`qjax.agents.train.release_programs`), so that a pass pays
    what a fresh process pays on a warm persistent cache (tracing, lowering, reading the
    cache back), and a long run does not exhaust the process's memory mappings (each
    executable keeps its own)."""
    release_programs()


def rollout_share(config: TrainConfig, state, repeats: int) -> float:
    """The rollout stage's share of one episode, timed on ``state`` (the final batch) with
    every agent playing (its solved flags cleared: a solved agent plays no step)."""
    trainer = make_train(config)
    state = state.replace(solved_episode=jnp.full_like(state.solved_episode, -1),
                          streak=jnp.zeros_like(state.streak))
    jax.block_until_ready((trainer.collect(state), trainer.episode(state)))
    t_col = time_call(lambda: jax.block_until_ready(trainer.collect(state)),
                      repeats=repeats).median
    t_ep = time_call(lambda: jax.block_until_ready(trainer.episode(state)),
                     repeats=repeats).median
    return min(t_col / t_ep, 1.0)


def bench_model(model: str, config: TrainConfig, seeds: list[int], rates: dict,
                clock: _CompileClock, chunk: int, repeats: int) -> dict:
    # the batch's init compiles outside the chunks: done first, counted apart
    c0, b0, t0 = clock.total, clock.backend, time.perf_counter()
    jax.block_until_ready(init_batch([config] * len(seeds), seeds))
    init_s = time.perf_counter() - t0
    c1 = clock.total
    r = train(config, seeds, progress=False, chunk_episodes=chunk)
    compile_s = clock.total - c1  # (inside the chunks: the first call of each shape)
    steps = float(np.nansum(r.returns))
    state0 = init_batch([config], seeds[:1])
    fa = forward_flop(jax.tree.map(lambda x: x[0], state0.actor_params))
    fc = forward_flop(jax.tree.map(lambda x: x[0], state0.critic_params))
    flop = steps * (fa + 3 * fa + 3 * fc)
    share = rollout_share(config, r.state, repeats)
    run_s = max(r.chunk_time_s - compile_s, 0.0)
    # the rollout loop runs to each episode's longest unsolved agent (solved ones play no
    # step; their returns after the solve are NaN)
    played = np.nan_to_num(r.returns[:, :r.episodes_run], nan=0.0)
    sequential = float(played.max(axis=0).sum())
    circuits = steps * CIRCUITS_PER_STEP[model]
    row = {
        "model": model, "seeds": len(seeds), "episodes_run": r.episodes_run,
        "solved": int((r.solved_episode >= 0).sum()),
        "useful_agent_steps": steps, "forward_flop_actor": fa, "forward_flop_critic": fc,
        "useful_flop": flop, "circuit_evaluations": circuits,
        "sequential_steps": sequential,
        "init_s": init_s, "init_compile_s": c1 - c0,
        "xla_compile_s": clock.backend - b0,
        "wall_s": r.wall_time_s, "compile_s": compile_s, "rollout_s": run_s * share,
        "update_s": run_s * (1 - share), "host_s": r.wall_time_s - r.chunk_time_s,
        "achieved_gflops": flop / r.wall_time_s / 1e9,
    }
    return with_floor(row, rates), r


def with_floor(row: dict, rates: dict) -> dict:
    """``row`` (a :func:`bench_model` row) with its floor at ``rates``: ``floor`` (its
    parts), ``floor_s``, ``wall_over_floor``, ``run_over_floor`` (without compilation) and
    ``shape_floor_s``."""
    steps, fa, fc = row["useful_agent_steps"], row["forward_flop_actor"], row["forward_flop_critic"]
    floor = {"matmul_s": row["useful_flop"] / (rates["matmul_gflops"] * 1e9)}
    if row["model"] != "classical":
        floor["circuits_s"] = row["circuit_evaluations"] / rates["circuits_per_s"]
        floor["sequential_steps_s"] = row["sequential_steps"] * rates["loop_iteration_s"]
    floor_s = sum(floor.values())
    # the same FLOP at the rates of the shapes the trainer runs: the update's per-block
    # matmuls (block rows per agent) and the rollout's one-state-per-agent mat-vecs
    shape_floor_s = (steps * 3 * (fa + fc) / (rates["block_matmul_gflops"] * 1e9)
                     + steps * fa / (rates["matvec_gflops"] * 1e9))
    return dict(row, floor=floor, floor_s=floor_s, wall_over_floor=row["wall_s"] / floor_s,
                shape_floor_s=shape_floor_s,
                run_over_floor=(row["wall_s"] - row["compile_s"]) / floor_s)


def measure_rates(seeds: int, repeats: int) -> dict:
    """This machine's rates now: batched matmul of the update's shape, of its 50-row
    blocks, the rollout's mat-vec, exact circuits, one loop iteration."""
    max_steps = TrainConfig(model="classical").max_steps
    block = TrainConfig(model="classical").block_steps
    return {"matmul_gflops": matmul_rate(seeds, max_steps, repeats),
            "block_matmul_gflops": matmul_rate(seeds, block, repeats),
            "matvec_gflops": matmul_rate(seeds, 1, repeats),
            "circuits_per_s": circuit_rate(seeds * max_steps, repeats),
            "loop_iteration_s": loop_iteration_s(repeats)}


def best_rates(*measured: dict) -> dict:
    """The machine's rates over several measurements: the highest of each rate, the
    shortest loop iteration (a shared machine only ever runs slower than it can)."""
    return {k: (min if k == "loop_iteration_s" else max)(m[k] for m in measured)
            for k in measured[0]}


def permutation_p(a: np.ndarray, b: np.ndarray, *, n: int = 10_000, seed: int = 0) -> float:
    """Two-sided permutation p-value of the difference of the means of ``a`` and ``b``
    (``n`` random relabellings, fixed seed; the observed labelling counted once)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    both, k = np.concatenate([a, b]), a.size
    observed = abs(a.mean() - b.mean())
    rng = np.random.default_rng(seed)
    hits = sum(abs(p[:k].mean() - p[k:].mean()) >= observed - 1e-12
               for p in (rng.permutation(both) for _ in range(n)))
    return (hits + 1) / (n + 1)


def split_study(args, seeds: list[int], one_batch: dict) -> dict:
    """Each model again as ``--split`` batches of consecutive seeds trained at once
    (:func:`qjax.parallel.train_split`), one model after another: its wall time, and its
    episodes-to-solve distribution (unsolved seeds at the cap) against the one-batch run's
    (a permutation test of the means) and how many seeds' returns equal the one batch's bit
    for bit (all of them: an agent's training does not depend on its batch)."""
    fresh_programs()
    from qjax.parallel import train_split

    out, t0 = {}, time.perf_counter()
    for m, ref in one_batch.items():
        r = train_split(study_config(m, args.episodes), seeds, parts=args.split,
                        workers=args.jobs, progress=False, chunk_episodes=args.chunk)
        got, want = r.episodes_to_solve(unsolved_as=args.episodes), \
            ref.episodes_to_solve(unsolved_as=args.episodes)
        out[m] = {"wall_s": r.wall_time_s, "solved": int((r.solved_episode >= 0).sum()),
                  "solved_one_batch": int((ref.solved_episode >= 0).sum()),
                  "mean_capped": float(got.mean()), "mean_capped_one_batch": float(want.mean()),
                  "p_value": permutation_p(got, want),
                  "identical_seeds": int(sum(np.array_equal(x, y, equal_nan=True)
                                             for x, y in zip(r.returns, ref.returns)))}
    return {"parts": args.split, "wall_s": time.perf_counter() - t0, "models": out}


def threaded_peer(args, seeds: list[int], alone: dict, rows: dict,
                  clock: _CompileClock, model: str = "classical") -> dict:
    """``model`` again on :func:`usable_cores` threads (``train(rollout_threads=)``: the
    classical model's episode loop on shares of its agent groups, a hybrid model's chunks
    on shares of its agents) against the first pass's one thread: both walls and compile
    times (each pass compiles its own programs), the one-thread run's time over the
    threaded one's without compilation, and whether the results are equal bit for bit."""
    fresh_programs()
    c0 = clock.total
    r = train(study_config(model, args.episodes), seeds, progress=False,
              chunk_episodes=args.chunk, rollout_threads=usable_cores())
    compile_s, ref, row = clock.total - c0, alone[model], rows[model]
    return {"threads": usable_cores(), "wall_s": r.wall_time_s, "compile_s": compile_s,
            "one_thread_wall_s": ref.wall_time_s, "one_thread_compile_s": row["compile_s"],
            "speedup": (ref.wall_time_s - row["compile_s"]) / (r.wall_time_s - compile_s),
            "identical": _same(r, ref)}


def _same(a, b) -> bool:
    """Two ``EnsembleResult``s equal bit for bit (returns, solve episodes, parameters)."""
    leaves = zip(jax.tree.leaves((a.actor_params, a.critic_params)),
                 jax.tree.leaves((b.actor_params, b.critic_params)))
    return bool(np.array_equal(a.returns, b.returns, equal_nan=True)
                and np.array_equal(a.solved_episode, b.solved_episode)
                and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in leaves))


def concurrent_study(args, seeds: list[int], alone: dict) -> dict:
    """The study again the ensemble CLI's way: every model's batches at once
    (:func:`experiments.ensemble.train_at_once` with the CLI's default batches per model,
    :func:`experiments.ensemble.default_split`; compiled programs come from the persistent
    cache the first pass filled): wall time, each model's own wall, and whether every
    result equals the one-at-a-time run's."""
    fresh_programs()
    from experiments.ensemble import default_split, train_at_once

    split = default_split(alone, len(seeds))
    workers = args.jobs or sum(split[m] for m in alone)  # (the CLI's default: all at once)
    t0 = time.perf_counter()
    got = train_at_once({m: study_config(m, args.episodes) for m in alone}, seeds, split,
                        workers=workers, progress=False, chunk_episodes=args.chunk)
    wall = time.perf_counter() - t0
    return {"workers": workers, "wall_s": wall, "batches": split,
            "per_model_wall_s": {m: round(r.wall_time_s, 1) for m, r in got.items()},
            "identical": all(_same(got[m], alone[m]) for m in alone)}


def transfer_study(args, rates: dict, clock: _CompileClock, repeats: int) -> dict:
    """The transfer study's training per f_train (:func:`bench_model` rows), then the CLI's
    way from scratch: training at once, then inference (see the module docstring)."""
    fresh_programs()
    import tempfile

    from qjax.parallel import default_workers
    from qjax.transfer import (
        PAPER_FREQUENCIES_HZ,
        PAPER_SHOTS,
        deployment_noise,
        frequency_label,
        recipe_config,
        run_transfer,
        train_or_load,
    )

    freqs = PAPER_FREQUENCIES_HZ[-2:] if args.quick else PAPER_FREQUENCIES_HZ
    seeds = list(range(2 if args.quick else 10))
    episodes = args.episodes if args.quick else None  # None: the recipe's 500
    rows = {}
    for f in freqs:
        cfg = recipe_config("paper", f, episodes=episodes)
        rows[f"{frequency_label(f)} Hz"], _ = bench_model("hybrid_ps", cfg, seeds, rates,
                                                          clock, args.chunk, repeats)
    noise, info = deployment_noise("paper")
    fresh_programs()  # the CLI's way as a fresh process runs it (persistent cache warm)
    with tempfile.TemporaryDirectory() as root:
        t0 = time.perf_counter()
        agents, _, _ = train_or_load("paper", freqs, seeds, Path(root), episodes=episodes,
                                     progress=False, workers=default_workers())
        t1 = time.perf_counter()
        run_transfer(jax.random.key(0), agents, inference_frequencies_hz=freqs,
                     shots=PAPER_SHOTS[:1] if args.quick else PAPER_SHOTS,
                     episodes=1 if args.quick else 10, noise=noise, noise_info=info,
                     progress=False)
        t2 = time.perf_counter()
    return {"seeds": len(seeds), "frequencies_hz": list(freqs), "rows": rows,
            "one_after_another_s": sum(r["wall_s"] for r in rows.values()),
            "train_s": t1 - t0, "inference_s": t2 - t1, "total_s": t2 - t0}


#: The learning rates of ``--grid`` (both networks), the hybrid models' tuned 0.05 among them.
GRID_LR = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2)

#: Episodes the agents of :func:`width_curve` train before its timing (a few steps to the
#: cap, as in the grid's early episodes).
WIDTH_WARM_EPISODES = 60


def loop_profile(returns: np.ndarray, chunk: int, block: int) -> dict:
    """What a one-batch run's episode loop ran, from its ``(agents, episodes)`` returns (a
    CartPole episode's length is its return; NaN: not played): ``loop_steps``, the loop's
    length (each episode's loop runs until the batch's longest unsolved episode ends, a
    solved agent playing nothing); ``chunk_sync_steps``, the least a loop could run in which
    each agent plays its own episodes without waiting for the others but the batch meets at
    every ``chunk`` episodes (the host's chunks: checkpoint, compaction, early exit), the
    sum over chunks of the longest agent's steps in the chunk; ``longest_agent_steps``, the
    least with no meeting at all (the agent that plays the most steps); and ``pairs``, the
    packed update's (agent, block) pairs (each episode's ``ceil(length / block)``)."""
    r = np.nan_to_num(np.asarray(returns, np.float64), nan=0.0)
    chunks = [r[:, c:c + chunk].sum(axis=1).max() for c in range(0, r.shape[1], chunk)]
    return {"loop_steps": float(r.max(axis=0).sum()), "chunk_sync_steps": float(sum(chunks)),
            "longest_agent_steps": float(r.sum(axis=1).max()),
            "pairs": float(np.ceil(r / block).sum())}


def _grid_run(run, clock: _CompileClock, chunk: int | None = None) -> dict:
    """Wall time, compile time, useful agent-steps and episodes of one training call; with
    ``chunk`` (a one-batch run's chunk episodes) its :func:`loop_profile` too."""
    c0 = clock.total
    r = run()
    compile_s = clock.total - c0
    steps = float(np.nansum(r.returns))
    run_s = max(r.wall_time_s - compile_s, 0.0)
    out = {"agents": int(r.seeds.size), "wall_s": r.wall_time_s, "compile_s": compile_s,
           "run_s": run_s, "episodes_run": r.episodes_run, "useful_agent_steps": steps,
           "us_per_agent_step": run_s / steps * 1e6,
           "ms_per_batch_episode": run_s / r.episodes_run * 1e3}
    if chunk is not None:
        out["loop"] = loop_profile(r.returns, chunk, r.config.block_steps)
        out["us_per_loop_step"] = run_s / out["loop"]["loop_steps"] * 1e6
    return out


def width_curve(config: TrainConfig, widths: tuple[int, ...], warm_episodes: int,
                repeats: int) -> list[dict]:
    """One episode's cost per step of its loop at each batch width: ``max(widths)`` agents
    of ``config`` (seeds 0, 1, ...) trained ``warm_episodes`` episodes as one batch (their
    episodes then run from a few steps to the cap), then for the first ``n`` of them the
    rollout stage alone and the whole episode (the rollout and the update) timed, per step
    of the episode's loop (the longest of their episodes), for the rollout per agent-step
    the loop ran (``n`` per loop step), and for the update per (agent, block) pair of the
    packed update (each episode's ``ceil(length / block)``)."""
    trainer = make_train(config)
    state = init_batch([config] * max(widths), list(range(max(widths))))
    for _ in range(warm_episodes):
        state, _ = trainer.episode(state)
    rows = []
    for n in widths:
        sub = jax.tree.map(lambda x, n=n: x[:n], state)
        lengths = np.asarray(trainer.collect(sub).length)
        t_col = time_call(lambda sub=sub: jax.block_until_ready(trainer.collect(sub)),
                          repeats=repeats).median
        t_ep = time_call(lambda sub=sub: jax.block_until_ready(trainer.episode(sub)),
                         repeats=repeats).median
        lp = loop_profile(lengths[:, None], 1, config.block_steps)  # one episode
        loop, pairs, t_up = int(lp["loop_steps"]), int(lp["pairs"]), max(t_ep - t_col, 0.0)
        rows.append({"agents": n, "loop_steps": loop, "useful_agent_steps": int(lengths.sum()),
                     "pairs": pairs, "update_us_per_pair": t_up / pairs * 1e6,
                     "rollout_us_per_loop_step": t_col / loop * 1e6,
                     "update_us_per_loop_step": t_up / loop * 1e6,
                     "episode_us_per_loop_step": t_ep / loop * 1e6,
                     "rollout_ns_per_agent_step": t_col / (loop * n) * 1e9})
    return rows


def grid_study(args, seeds: list[int], clock: _CompileClock, repeats: int) -> dict:
    """``--grid``: a hyperparameter grid as one batch. :data:`GRID_LR` x the seeds in one
    :func:`qjax.agents.train_batch` call, against the study's config on the seeds alone
    (the 50-agent run), against the grid's points trained one after another (what the one
    batch replaces), and the grid's batch size at the study's config alone (its seeds
    ``0 .. len(GRID_LR) x seeds - 1``: the batch's own cost with the workload of the
    50-agent run per agent). Walls, compile times, useful agent-steps, episodes and the
    time per agent-step and per batch episode without compilation."""
    fresh_programs()
    from qjax.agents import train_batch

    base = study_config(args.grid_model, args.episodes)
    kw = {"progress": False, "chunk_episodes": args.chunk}
    points = [base.replace(actor_lr=lr, critic_lr=lr) for lr in GRID_LR]
    alone = _grid_run(lambda: train(base, seeds, **kw), clock, args.chunk)
    grid = _grid_run(lambda: train_batch([c for c in points for _ in seeds],
                                         seeds * len(points), **kw), clock, args.chunk)
    wide = _grid_run(lambda: train(base, list(range(len(points) * len(seeds))), **kw), clock)
    separate = [_grid_run(lambda c=c: train(c, seeds, **kw), clock, args.chunk)
                for c in points]
    threaded = {}
    if usable_cores() > 1:  # both again on the cores' threads (each its own programs)
        kw_t = dict(kw, rollout_threads=usable_cores())
        fresh_programs()
        threaded["alone"] = _grid_run(lambda: train(base, seeds, **kw_t), clock)
        threaded["grid"] = _grid_run(lambda: train_batch([c for c in points for _ in seeds],
                                                         seeds * len(points), **kw_t), clock)
        threaded["threads"] = usable_cores()
        threaded["grid_over_alone"] = threaded["grid"]["wall_s"] / threaded["alone"]["wall_s"]
        threaded["grid_over_alone_run"] = (threaded["grid"]["run_s"]
                                           / threaded["alone"]["run_s"])
    n, wide_n = len(seeds), len(points) * len(seeds)  # the shares and batches above
    widths = tuple(sorted({max(n // 2, 1), n, max(wide_n // 2, 1), wide_n}))
    curve = width_curve(base, widths, min(WIDTH_WARM_EPISODES, args.episodes), repeats)
    return {"model": args.grid_model, "lr": list(GRID_LR), "seeds": len(seeds),
            "chunk": args.chunk, "width_curve": curve,
            "width_warm_episodes": min(WIDTH_WARM_EPISODES, args.episodes),
            "alone": alone, "grid": grid, "same_config": wide, "separate": separate,
            "separate_wall_s": sum(r["wall_s"] for r in separate),
            "threaded": threaded,
            "grid_over_alone": grid["wall_s"] / alone["wall_s"],
            "grid_over_alone_run": grid["run_s"] / alone["run_s"],
            "steps_ratio": grid["useful_agent_steps"] / alone["useful_agent_steps"],
            "same_config_over_alone": wide["wall_s"] / alone["wall_s"]}


def study_config(model: str, episodes: int) -> TrainConfig:
    from experiments.ensemble import TUNED, TUNED_FOR

    return TrainConfig(model=model, episodes=episodes, **TUNED[TUNED_FOR[model]])


def main(argv=None) -> dict:
    p = base_parser("floor", __doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=50)
    p.add_argument("--episodes", type=int, default=1500)
    p.add_argument("--models", nargs="+", default=list(MODEL_NAMES), choices=MODEL_NAMES)
    p.add_argument("--chunk", type=int, default=25)
    p.add_argument("--jobs", type=int, default=None,
                   help="threads of the concurrent study pass (default: every batch at "
                        "once, as the ensemble CLI; 1: skip that pass)")
    p.add_argument("--split", type=int, default=0, metavar="N",
                   help="also train each model as N concurrent batches of its seeds and "
                        "compare its results' distribution with the one-batch run's")
    p.add_argument("--transfer", action="store_true",
                   help="also time the transfer study (python -m experiments.transfer_matrix)")
    p.add_argument("--grid", action="store_true",
                   help="also time a learning-rate grid x the seeds as one batch")
    p.add_argument("--grid-model", default="hybrid_exact", choices=MODEL_NAMES)
    p.add_argument("--table", type=Path, default=None,
                   help="print the README table of a floor.json written earlier, and stop")
    args = p.parse_args(argv)
    if args.table is not None:
        payload = json.loads(args.table.read_text())
        print(markdown_table(payload))
        return payload
    if args.quick:
        args.seeds, args.episodes, args.chunk = 2, 4, 2
    repeats = args.repeats or (2 if args.quick else 5)
    seeds = list(range(args.seeds))
    clock = _CompileClock()
    t0 = time.perf_counter()
    rates = rates_start = measure_rates(args.seeds, repeats)
    block = TrainConfig(model="classical").block_steps
    print(f"[floor] batched matmul {rates['matmul_gflops']:.1f} GFLOP/s ({block}-row blocks "
          f"{rates['block_matmul_gflops']:.1f}, mat-vec {rates['matvec_gflops']:.1f}), exact circuits "
          f"{rates['circuits_per_s']:.3g}/s, loop iteration "
          f"{rates['loop_iteration_s'] * 1e6:.2f} us")
    rows, results = {}, {}
    for model in args.models:
        row, results[model] = bench_model(model, study_config(model, args.episodes), seeds,
                                          rates, clock, args.chunk, repeats)
        rows[model] = row
        print(f"[floor] {model}: {row['useful_agent_steps']:.3g} agent-steps, "
              f"{row['useful_flop']:.3g} FLOP; wall {row['wall_s']:.1f} s = compile "
              f"{row['compile_s']:.1f} + rollout {row['rollout_s']:.1f} + update "
              f"{row['update_s']:.1f} + host {row['host_s']:.1f} (init {row['init_s']:.1f} "
              f"before; XLA compile {row['xla_compile_s']:.1f}); "
              f"{row['achieved_gflops']:.2f} GFLOP/s; floor {row['floor_s']:.2f} s, "
              f"wall/floor {row['wall_over_floor']:.1f}x (without compile "
              f"{row['run_over_floor']:.1f}x)", file=sys.stdout, flush=True)
    total = time.perf_counter() - t0
    print(f"[floor] study total {total:.1f} s, one model after another (under the machine's "
          "current load)")
    payload = {"benchmark": "floor", "quick": args.quick, "seeds": args.seeds,
               "episodes": args.episodes, "rates": rates, "models": rows,
               "study_wall_s": total}
    if "classical" in results and usable_cores() > 1:
        payload["threads"] = t = threaded_peer(args, seeds, results, rows, clock)
        print(f"[floor] classical with its episode loop on {t['threads']} threads: wall "
              f"{t['wall_s']:.1f} s (compile {t['compile_s']:.1f}), on one thread "
              f"{t['one_thread_wall_s']:.1f} s (compile {t['one_thread_compile_s']:.1f}): "
              f"{t['speedup']:.2f}x without compilation; results equal bit for bit: "
              f"{t['identical']}", flush=True)
    hybrids = [m for m in results if m != "classical"]
    if hybrids and usable_cores() > 1:
        payload["hybrid_threads"] = ht = {m: threaded_peer(args, seeds, results, rows, clock, m)
                                          for m in hybrids}
        for m, t in ht.items():
            print(f"[floor] {m} on shares of its agents on {t['threads']} threads: wall "
                  f"{t['wall_s']:.1f} s (compile {t['compile_s']:.1f}), on one thread "
                  f"{t['one_thread_wall_s']:.1f} s (compile {t['one_thread_compile_s']:.1f}): "
                  f"{t['speedup']:.2f}x without compilation; results equal bit for bit: "
                  f"{t['identical']}", flush=True)
    if args.split:
        payload["split"] = split_study(args, seeds, results)
        for m, r in payload["split"]["models"].items():
            print(f"[floor] {m} as {args.split} concurrent batches: wall {r['wall_s']:.1f} s; "
                  f"solved {r['solved']}/{len(seeds)} (one batch {r['solved_one_batch']}); "
                  f"mean episodes-to-solve, unsolved at the cap, {r['mean_capped']:.1f} vs "
                  f"{r['mean_capped_one_batch']:.1f}: permutation p = {r['p_value']:.2f}; "
                  f"seeds bit-identical to one batch: {r['identical_seeds']}", flush=True)
        print(f"[floor] study as {args.split} concurrent batches per model: "
              f"{payload['split']['wall_s']:.1f} s", flush=True)
    if args.jobs != 1:
        payload["concurrent"] = concurrent_study(args, seeds, results)
        c = payload["concurrent"]
        print(f"[floor] study on {c['workers']} threads (the ensemble CLI's way): wall "
              f"{c['wall_s']:.1f} s (per model {c['per_model_wall_s']}); results equal the "
              f"one-at-a-time runs bit for bit: {c['identical']}", flush=True)
    if args.transfer:
        payload["transfer"] = t = transfer_study(args, rates, clock, repeats)
        for name, r in t["rows"].items():
            print(f"[floor] transfer f_train {name}: {r['useful_agent_steps']:.3g} agent-steps; "
                  f"wall {r['wall_s']:.1f} s = compile {r['compile_s']:.1f} + rollout "
                  f"{r['rollout_s']:.1f} + update {r['update_s']:.1f} + host "
                  f"{r['host_s']:.1f}; floor {r['floor_s']:.2f} s", flush=True)
        print(f"[floor] transfer study the CLI's way: training {t['train_s']:.1f} s, "
              f"inference {t['inference_s']:.1f} s, total {t['total_s']:.1f} s", flush=True)
    if args.grid:
        payload["grid"] = g = grid_study(args, seeds, clock, repeats)
        for name in ("alone", "grid", "same_config"):
            r = g[name]
            print(f"[floor] grid pass, {name}: {r['agents']} agents, wall {r['wall_s']:.1f} s "
                  f"(compile {r['compile_s']:.1f}), {r['useful_agent_steps']:.3g} agent-steps "
                  f"in {r['episodes_run']} episodes: {r['us_per_agent_step']:.2f} us per "
                  f"agent-step, {r['ms_per_batch_episode']:.1f} ms per batch episode",
                  flush=True)
        if g["threaded"]:
            t = g["threaded"]
            print(f"[floor] grid on {t['threads']} threads: {t['grid']['wall_s']:.1f} s "
                  f"(compile {t['grid']['compile_s']:.1f}), alone {t['alone']['wall_s']:.1f} s "
                  f"(compile {t['alone']['compile_s']:.1f}): {t['grid_over_alone']:.2f}x "
                  f"({t['grid_over_alone_run']:.2f}x without compilation); the grid on "
                  f"threads over the 50-agent run on one: "
                  f"{t['grid']['wall_s'] / g['alone']['wall_s']:.2f}x", flush=True)
        print(f"[floor] grid / alone {g['grid_over_alone']:.2f}x wall "
              f"({g['grid_over_alone_run']:.2f}x without compilation) for "
              f"{g['steps_ratio']:.2f}x the agent-steps; the grid's points one after another "
              f"{g['separate_wall_s']:.1f} s", flush=True)
    # the floors at the machine's best rates, measured at the start and again now
    payload["rates_start"], payload["rates_end"] = rates_start, measure_rates(args.seeds,
                                                                              repeats)
    payload["rates"] = rates = best_rates(rates_start, payload["rates_end"])
    payload["models"] = {m: with_floor(r, rates) for m, r in rows.items()}
    if "transfer" in payload:
        payload["transfer"]["rows"] = {f: with_floor(r, rates)
                                       for f, r in payload["transfer"]["rows"].items()}
    write_json(args.out, payload)
    print(markdown_table(payload))
    return payload


def _model_rows(first: str, models: dict) -> list[str]:
    rows = [(f"| {first} | agent-steps | wall s | compile s | rollout s | update s | host s "
             "| GFLOP/s | floor s | wall / floor | shape floor s |"),
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for model, r in models.items():
        rows.append(f"| {model} | {r['useful_agent_steps']:.3g} | {r['wall_s']:.1f} "
                    f"| {r['compile_s']:.1f} | {r['rollout_s']:.1f} | {r['update_s']:.1f} "
                    f"| {r['host_s']:.1f} | {r['achieved_gflops']:.1f} | {r['floor_s']:.1f} "
                    f"| {r['wall_over_floor']:.1f} | {r.get('shape_floor_s', float('nan')):.1f} |")
    return rows


def markdown_table(payload: dict) -> str:
    """The README's floor table from a ``floor.json`` payload (seconds, one row per model,
    then the study's total)."""
    rows = _model_rows("model", payload["models"])
    rates = payload["rates"]
    if "threads" in payload:
        t = payload["threads"]
        rows.append(f"\nThe classical run again with its episode loop on {t['threads']} threads "
                    f"(its agent groups shared out, `train(rollout_threads={t['threads']})`): "
                    f"{t['wall_s']:.1f} s, {t['compile_s']:.1f} s of it compiling (one "
                    f"thread: {t['one_thread_compile_s']:.1f} s); without compilation the "
                    f"one-thread run takes **{t['speedup']:.2f}x** its time; every result "
                    f"equal bit for bit: {'yes' if t['identical'] else 'NO'}.")
    for m, t in payload.get("hybrid_threads", {}).items():
        rows.append(f"\n{m} again on shares of its agents on {t['threads']} threads at once "
                    f"(`train(rollout_threads={t['threads']})`): **{t['wall_s']:.1f} s**, "
                    f"{t['compile_s']:.1f} s of it compiling (one thread: "
                    f"{t['one_thread_wall_s']:.1f} s, {t['one_thread_compile_s']:.1f} s "
                    f"compiling); without compilation the one-thread run takes "
                    f"**{t['speedup']:.2f}x** its time; every result equal bit for bit: "
                    f"{'yes' if t['identical'] else 'NO'}.")
    if "concurrent" in payload:
        c = payload["concurrent"]
        several = ", ".join(f"{m} as {n}" for m, n in c.get("batches", {}).items() if n > 1)
        rows.append(f"\nStudy with the models trained at once on {c['workers']} threads (the "
                    "ensemble CLI's way" + (f", {several} batches" if several else "")
                    + f"): **{c['wall_s']:.0f} s** (per model "
                    + ", ".join(f"{m} {w:.0f} s" for m, w in c["per_model_wall_s"].items())
                    + "); every result equal to the one-at-a-time runs bit for bit: "
                    f"{'yes' if c['identical'] else 'NO'}.")
    if "split" in payload:
        sp = payload["split"]
        rows.append(f"\nEach model as {sp['parts']} concurrent batches of its seeds "
                    "(`--split`), "
                    f"one model after another: study **{sp['wall_s']:.0f} s**.\n\n"
                    "| model | wall s | solved | mean episodes-to-solve (unsolved at the cap) "
                    "| one batch | permutation p | seeds bit-identical |\n"
                    "| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
        for m, r in sp["models"].items():
            rows.append(f"| {m} | {r['wall_s']:.1f} | {r['solved']} ({r['solved_one_batch']}) "
                        f"| {r['mean_capped']:.1f} | {r['mean_capped_one_batch']:.1f} "
                        f"| {r['p_value']:.2f} | {r['identical_seeds']} |")
    rows.append(f"\nStudy total {payload['study_wall_s']:.0f} s one model after another; "
                "rates" + (" (the best of the measurements at the start and the end of the "
                           "run)" if "rates_end" in payload else "") + ": batched matmul "
                f"{rates['matmul_gflops']:.0f} GFLOP/s, "
                f"{rates.get('block_matmul_gflops', float('nan')):.0f} GFLOP/s on 50-row blocks, "
                f"mat-vec {rates.get('matvec_gflops', float('nan')):.1f} GFLOP/s, exact circuits "
                f"{rates['circuits_per_s']:.3g}/s, loop iteration "
                f"{rates['loop_iteration_s'] * 1e6:.2f} us.")
    if "grid" in payload:
        g = payload["grid"]
        rows.append(f"\nA learning-rate grid as one batch (`--grid`; {g['model']}, lr "
                    f"{', '.join(f'{x:g}' for x in g['lr'])} x {g['seeds']} seeds): "
                    f"**{g['grid_over_alone']:.2f}x** the wall time of the {g['seeds']}-agent "
                    f"run ({g['grid_over_alone_run']:.2f}x without compilation) for "
                    f"{g['steps_ratio']:.2f}x its agent-steps; the grid's points one "
                    f"after another: {g['separate_wall_s']:.0f} s.\n\n"
                    "| run | agents | wall s | compile s | agent-steps | episodes | us per "
                    "agent-step | ms per batch episode |\n"
                    "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        names = {"alone": "the study's config", "grid": "the grid, one batch",
                 "same_config": "the study's config, the grid's batch size"}
        for key, label in names.items():
            r = g[key]
            rows.append(f"| {label} | {r['agents']} | {r['wall_s']:.1f} | {r['compile_s']:.1f} "
                        f"| {r['useful_agent_steps']:.3g} | {r['episodes_run']} "
                        f"| {r['us_per_agent_step']:.2f} | {r['ms_per_batch_episode']:.1f} |")
        t = g.get("threaded")
        for key, label in (("alone", "the study's config"), ("grid", "the grid, one batch")):
            if t:
                r = t[key]
                rows.append(f"| {label}, on {t['threads']} threads | {r['agents']} "
                            f"| {r['wall_s']:.1f} | {r['compile_s']:.1f} "
                            f"| {r['useful_agent_steps']:.3g} | {r['episodes_run']} "
                            f"| {r['us_per_agent_step']:.2f} | {r['ms_per_batch_episode']:.1f} |")
        if "loop" in g["grid"]:
            rows.append("\nThe episode loops of the one-thread runs (from their returns, "
                        "`benchmarks.floor.loop_profile`): the loop's length in steps, the "
                        "least a loop could run if each agent played on without waiting "
                        "for the others but the batch met at every chunk of "
                        f"{g['chunk']} episodes, the least with no meeting at all "
                        "(the agent that plays the most steps), and the run time per loop "
                        "step, the update included.\n\n"
                        "| run | agents | loop steps | meeting every chunk | longest agent "
                        "| useful agent-steps | (agent, block) pairs | us per loop step |\n"
                        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
            loops = [("the study's config", g["alone"]), ("the grid, one batch", g["grid"])]
            loops += [(f"the grid's lr {lr:g} alone", r)
                      for lr, r in zip(g["lr"], g["separate"], strict=True)]
            for label, r in loops:
                lp = r["loop"]
                rows.append(f"| {label} | {r['agents']} | {lp['loop_steps']:.3g} "
                            f"| {lp['chunk_sync_steps']:.3g} | {lp['longest_agent_steps']:.3g} "
                            f"| {r['useful_agent_steps']:.3g} | {lp['pairs']:.3g} "
                            f"| {r['us_per_loop_step']:.1f} |")
        if "width_curve" in g:
            curve = g["width_curve"]
            rows.append(f"\nOne episode at each batch width (`benchmarks.floor.width_curve`: "
                        f"{curve[-1]['agents']} agents of the study's config trained "
                        f"{g['width_warm_episodes']} episodes as one batch, then the first n of "
                        "them, one thread), per step of the episode's loop:\n\n"
                        "| agents | loop steps | useful agent-steps | rollout us per loop step "
                        "| rollout ns per agent per loop step | (agent, block) pairs "
                        "| update us per pair | update us per loop step "
                        "| episode us per loop step |\n"
                        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
            for c in curve:
                rows.append(f"| {c['agents']} | {c['loop_steps']} | {c['useful_agent_steps']} "
                            f"| {c['rollout_us_per_loop_step']:.1f} "
                            f"| {c['rollout_ns_per_agent_step']:.0f} "
                            f"| {c['pairs']} | {c['update_us_per_pair']:.1f} "
                            f"| {c['update_us_per_loop_step']:.1f} "
                            f"| {c['episode_us_per_loop_step']:.1f} |")
        if t:
            rows.append(f"\nOn {t['threads']} threads (`train_batch(rollout_threads="
                        f"{t['threads']})`, the batch's chunks on shares of its agents) the "
                        f"grid takes **{t['grid']['wall_s'] / g['alone']['wall_s']:.2f}x** the "
                        f"one-thread {g['seeds']}-agent run's wall time and "
                        f"{t['grid_over_alone']:.2f}x the threaded one's "
                        f"({t['grid_over_alone_run']:.2f}x without compilation).")
    if "transfer" in payload:
        t = payload["transfer"]
        rows.append(f"\nThe transfer study's training (`--transfer`; paper recipe, hybrid_ps, "
                    f"4096 shots, {t['seeds']} seeds per f_train), one f_train after another "
                    f"({t['one_after_another_s']:.0f} s in all):\n")
        rows += _model_rows("f_train", t["rows"])
        rows.append(f"\nThe transfer study the CLI's way, into a fresh directory (the compiled "
                    f"programs from the persistent cache where it holds them): training "
                    f"{t['train_s']:.0f} s (the ensembles at once), inference "
                    f"{t['inference_s']:.0f} s, **{t['total_s']:.0f} s** in all.")
    return "\n".join(rows)


if __name__ == "__main__":
    main()
