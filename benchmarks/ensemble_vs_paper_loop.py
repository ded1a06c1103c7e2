"""Ensemble training speed: qjax (all seeds in one jitted vmap) vs the paper's training loop.

    python -m benchmarks.ensemble_vs_paper_loop [--quick] [--seeds 50] [--episodes 100]

For each model (``classical``, ``hybrid_exact``, ``hybrid_ps`` at 1024 shots) qjax trains a
block of ``--seeds`` agents x ``--episodes`` episodes with :func:`qjax.agents.train`, twice:
the first call includes tracing and XLA compilation, the second hits the compile cache, so
``compile_s = first - second`` and the run time is the second. The paper-style loop
(:mod:`benchmarks.baselines.paper_loop`: one agent, Python loop over steps, Qiskit circuits,
parameter shift by extra circuit runs) is timed on a short slice of the same model.

Per agent-episode, the paper-style cost is ``(its seconds per env step) x (episode
length)``. qjax's rollout loop runs until the *longest* episode of the batch ends, so a
batch pays for ``seeds x batch-max-length`` steps. The ratio is quoted twice: at the
episodes qjax actually played in the block (early training: short, uneven episodes, the
least favourable case for qjax, since most of the batch idles behind its longest
episode) and for full-length episodes (late training and every one of the 100 episodes
of the solve window: all agents run 500 steps, nothing idles), estimated as paper-style
s/step over qjax's s per *computed* agent-step in the block.

The extrapolation to the paper's full study uses the paper's mean episodes-to-solve
(classical 429.4, hybrid exact 161.6; hybrid parameter shift is "slightly slower", taken as
161.6, a lower bound) with 50 seeds each, counting the last 100 episodes at 500 steps and
the earlier ones at the block's mean length (a lower bound on the paper's time), against
qjax with every episode computed at 500 steps (an upper bound on qjax's time), plus the
transfer study (5 frequencies x 10 agents x 500 episodes, 4096 shots; paper-style with
episodes at the block's mean length, lower bound, and at full length, upper bound).

:mod:`benchmarks.ensemble_vs_python_loop` compares qjax's ensemble with a one-seed Python
loop of qjax itself; this file is the comparison with the paper's own stack.
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks._common import base_parser, fmt_ratio, time_train, write_json
from benchmarks.baselines import paper_loop

MODELS = ("classical", "hybrid_exact", "hybrid_ps")
#: Paper's mean episodes-to-solve (Fig. 5 / text); hybrid_ps: "slightly slower" than exact.
PAPER_EPISODES_TO_SOLVE = {"classical": 429.4, "hybrid_exact": 161.6, "hybrid_ps": 161.6}
TRANSFER_FREQUENCIES_HZ = (20.0, 25.0, 100.0 / 3.0, 50.0, 100.0)


def time_qjax_block(model: str, *, seeds: int, episodes: int, episode_seconds: float,
                    shots: int = 1024, frequency_hz: float = 50.0) -> dict:
    """Train the block twice (compile, then cached); return run time, compile time, steps."""
    from qjax.agents import TrainConfig

    window = min(100, episodes)
    config = TrainConfig(model=model, episodes=episodes, episode_seconds=episode_seconds,
                         shots=shots, frequency_hz=frequency_hz, solve_window=window)
    result, run_s, first = time_train(config, list(range(seeds)), chunk_episodes=episodes)
    returns = np.asarray(result.returns)
    played = returns[np.isfinite(returns)]
    env_steps = float(played.sum())  # reward 1 per step: return = steps survived
    max_steps = config.max_steps
    agent_episodes = seeds * result.episodes_run
    # the rollout loop runs until the batch's longest episode ends: steps actually computed
    batch_max = np.nanmax(returns[:, :result.episodes_run], axis=0)
    computed_steps = float(seeds * batch_max.sum())
    return {
        "model": model, "seeds": seeds, "episodes": result.episodes_run,
        "max_steps": max_steps, "shots": shots if model == "hybrid_ps" else None,
        "run_s": run_s, "first_call_s": first, "compile_s": max(first - run_s, 0.0),
        "s_per_agent_episode": run_s / agent_episodes,
        "s_per_50x100_block": run_s / agent_episodes * 50 * 100,
        "env_steps_per_s": env_steps / run_s,
        "computed_steps_per_s": computed_steps / run_s,
        "s_per_computed_agent_step": run_s / computed_steps,
        "mean_episode_length": float(played.mean()),
        "mean_batch_max_length": float(batch_max.mean()),
    }


def profile_split(model: str, *, seeds: int = 50, episodes: int = 20,
                  repeats: int = 3) -> dict:
    """Where one chunk of ensemble training spends its time (split timing, CPU).

    * compile vs run: ahead-of-time ``lower().compile()`` of the trainer's chunk function
      vs one call of the compiled chunk;
    * host loop: ``train()`` wall time minus the device time of the same chunk;
    * rollout vs update: episode by episode, the trainer's own rollout and returns
      (``collect``) alone against its whole episode step, on the same state.
    """
    import jax

    from benchmarks._common import time_compile
    from qjax.agents import TrainConfig, init_batch, make_train, train

    config = TrainConfig(model=model, episodes=episodes, solve_window=episodes)
    seed_list = list(range(seeds))
    trainer = make_train(config)  # the trainer's own jitted core
    state = init_batch([config] * seeds, seed_list)
    compiled, compile_s = time_compile(trainer.chunk(episodes), state)
    _, metrics = compiled(state)
    lengths = np.asarray(metrics.length)  # (seeds, episodes)
    train(config, seed_list, progress=False, chunk_episodes=episodes)  # warm the jit cache
    # the chunk's episodes one at a time: the trainer's own COLLECT (rollout, bootstrap
    # value, returns) alone, and its whole episode step, on the same state
    collect, episode = trainer.collect, trainer.episode
    jax.block_until_ready((collect(state), episode(state)))

    def split_once():
        st, t_col, t_ep = state, 0.0, 0.0
        for _ in range(episodes):
            t0 = time.perf_counter()
            jax.block_until_ready(collect(st))
            t_col += time.perf_counter() - t0
            t0 = time.perf_counter()
            st = jax.block_until_ready(episode(st))[0]
            t_ep += time.perf_counter() - t0
        return t_col, t_ep

    # interleaved repeats: on a shared machine the load drifts between calls, so each
    # repeat times chunk, the episode split, train() back to back; medians count
    t_c, t_r, t_e, t_t, t_i = [], [], [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(state))
        t_c.append(time.perf_counter() - t0)
        t_col, t_ep = split_once()
        t_r.append(t_col)
        t_e.append(t_ep)
        t0 = time.perf_counter()
        jax.block_until_ready(init_batch([config] * seeds, seed_list))
        t_i.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        train(config, seed_list, progress=False, chunk_episodes=episodes)
        t_t.append(time.perf_counter() - t0)
    t_e = np.asarray(t_e)
    t_c, t_r, t_t, t_i = map(np.asarray, (t_c, t_r, t_t, t_i))
    batch_max = lengths.max(axis=0)
    out = {
        "model": model, "seeds": seeds, "episodes": episodes, "repeats": repeats,
        "compile_s": compile_s, "chunk_run_s": float(np.median(t_c)),
        "train_wall_s": float(np.median(t_t)), "init_batch_s": float(np.median(t_i)),
        "host_loop_s": float(np.median(t_t - t_c)),
        "rollout_s": float(np.median(t_r)), "episode_by_episode_s": float(np.median(t_e)),
        "update_and_rest_s": float(np.median(t_e - t_r)),
        "mean_length": float(lengths.mean()), "mean_batch_max_length": float(batch_max.mean()),
        "loop_steps_per_episode_vs_mean_length": float(batch_max.mean() / lengths.mean()),
        "rollout_fraction": float(np.median(t_r / t_e)),
        "host_fraction": float(np.median((t_t - t_c) / t_t)),
    }
    return out


def extrapolate(rows: dict, paper: dict, transfer: dict | None) -> dict:
    """Hours for the paper's full study, paper-style vs qjax (see module docstring)."""
    out = {"ensemble": {}, "assumptions": {
        "episodes_to_solve": PAPER_EPISODES_TO_SOLVE, "seeds": 50,
        "paper_steps_per_agent": "100 x 500 (solve window) + (E - 100) x block mean length "
                                 "(lower bound)",
        "qjax": "one 50-seed batch per model, every one of its E episodes computed at 500 "
                "steps at the block's cost per computed agent-step (upper bound); and the "
                "same if every batch ran to the 1500-episode cap"}}
    paper_total = qjax_total = qjax_cap = 0.0
    for model, q in rows.items():
        p = paper.get(model)
        if p is None or "skipped" in p:
            continue
        e = PAPER_EPISODES_TO_SOLVE[model]
        steps = 100 * 500 + max(e - 100, 0) * q["mean_episode_length"]
        paper_h = 50 * steps * p["s_per_step"] / 3600
        per_episode_batch = 50 * 500 * q["s_per_computed_agent_step"]
        qjax_h = per_episode_batch * e / 3600
        qjax_cap_h = per_episode_batch * 1500 / 3600
        out["ensemble"][model] = {"paper_style_hours": paper_h, "qjax_hours": qjax_h,
                                  "qjax_hours_at_1500_cap": qjax_cap_h}
        paper_total += paper_h
        qjax_total += qjax_h
        qjax_cap += qjax_cap_h
    out["ensemble_total"] = {"paper_style_hours": paper_total, "qjax_hours": qjax_total,
                             "qjax_hours_at_1500_cap": qjax_cap}
    if transfer is not None:
        p4096, q = transfer["paper"], transfer["qjax"]
        if "skipped" not in p4096:
            steps_full = sum(10 * f for f in TRANSFER_FREQUENCIES_HZ)  # 10 s episodes
            mean_frac = q["mean_episode_length"] / q["max_steps"]
            agent_eps = 10 * 500  # per frequency
            out["transfer"] = {
                "paper_style_hours_lower": agent_eps * steps_full * mean_frac
                * p4096["s_per_step"] / 3600,
                "paper_style_hours_upper": agent_eps * steps_full * p4096["s_per_step"] / 3600,
                # qjax: one 10-seed batch per frequency, every episode at full length
                "qjax_hours_upper": agent_eps * steps_full * q["s_per_computed_agent_step"]
                / 3600,
            }
    return out


def main(argv=None) -> dict:
    p = base_parser("ensemble_vs_paper_loop", __doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", choices=MODELS, default=None)
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--episodes", type=int, default=None)
    p.add_argument("--paper-episodes", type=int, default=None,
                   help="episodes of the paper-style slice per model")
    p.add_argument("--no-transfer", action="store_true",
                   help="skip the 4096-shot transfer-study measurement")
    p.add_argument("--profile", action="store_true",
                   help="only the split timing (compile / host loop / rollout / update)")
    args = p.parse_args(argv)
    if args.profile:
        prof = []
        for model in args.models or (["hybrid_exact"] if args.quick else list(MODELS)):
            r = profile_split(model, seeds=args.seeds or (2 if args.quick else 50),
                              episodes=args.episodes or (2 if args.quick else 20),
                              repeats=1 if args.quick else 5)
            prof.append(r)
            print(f"{model}: compile {r['compile_s']:.1f} s | chunk of {r['episodes']} episodes "
                  f"x {r['seeds']} seeds {r['chunk_run_s']:.3f} s: rollout "
                  f"{100 * r['rollout_fraction']:.0f} %, update+rest "
                  f"{100 * (1 - r['rollout_fraction']):.0f} % | host loop "
                  f"{100 * r['host_fraction']:.1f} % of train() | mean length "
                  f"{r['mean_length']:.1f}, loop runs to the batch max "
                  f"{r['mean_batch_max_length']:.1f}", flush=True)
        payload = {"benchmark": "ensemble_vs_paper_loop.profile", "quick": args.quick, "rows": prof}
        write_json(args.out.with_name(args.out.stem + "_profile.json"), payload)
        return payload
    quick = args.quick
    models = args.models or (["hybrid_exact"] if quick else list(MODELS))
    seeds = args.seeds or (2 if quick else 50)
    episodes = args.episodes or (2 if quick else 100)
    episode_seconds = 0.1 if quick else 10.0
    paper_eps = args.paper_episodes or (1 if quick else 5)
    paper_max_steps = 5 if quick else None

    rows, paper = {}, {}
    print(f"{'model':>13} {'qjax s/agent-ep':>15} {'s/50x100':>9} {'env-steps/s':>12} "
          f"{'compile s':>9} {'mean len':>8} {'paper s/step':>12} {'ratio@len':>10} "
          f"{'ratio@full':>10}")
    for model in models:
        q = time_qjax_block(model, seeds=seeds, episodes=episodes,
                            episode_seconds=episode_seconds)
        ps = paper_loop.run(model, episodes=paper_eps, shots=1024, max_steps=paper_max_steps)
        rows[model], paper[model] = q, ps
        if "skipped" in ps:
            print(f"[skip] paper-style {model}: {ps['skipped']}")
            q["ratio_at_mean_length"] = q["ratio_at_full_length"] = None
        else:
            q["ratio_at_mean_length"] = (ps["s_per_step"] * q["mean_episode_length"]
                                         / q["s_per_agent_episode"])
            # full-length episodes: every agent runs max_steps, nothing is wasted on the
            # batch's longest episode; qjax's per-computed-step cost is assumed unchanged
            q["ratio_at_full_length"] = ps["s_per_step"] / q["s_per_computed_agent_step"]
        print(f"{model:>13} {q['s_per_agent_episode']:>15.2e} {q['s_per_50x100_block']:>9.2f} "
              f"{q['env_steps_per_s']:>12.3g} {q['compile_s']:>9.1f} "
              f"{q['mean_episode_length']:>8.1f} "
              f"{ps.get('s_per_step', float('nan')):>12.2e} "
              f"{fmt_ratio(q['ratio_at_mean_length']):>10} {fmt_ratio(q['ratio_at_full_length']):>10}",
              flush=True)

    transfer = None
    if not quick and not args.no_transfer:
        q = time_qjax_block("hybrid_ps", seeds=10, episodes=10, episode_seconds=10.0,
                            shots=4096)
        ps = paper_loop.run("hybrid_ps", episodes=paper_eps, shots=4096)
        transfer = {"qjax": q, "paper": ps}
        print(f"transfer (hybrid_ps, 4096 shots, 10 seeds): qjax {q['s_per_agent_episode']:.2e}"
              f" s/agent-episode, paper-style {ps.get('s_per_step', float('nan')):.2e} s/step")
    extra = extrapolate(rows, paper, transfer)
    tot = extra["ensemble_total"]
    print(f"paper's ensemble study (3 models x 50 seeds): paper-style >= "
          f"{tot['paper_style_hours']:.1f} h; qjax <= {tot['qjax_hours']:.2f} h at the "
          f"paper's mean episodes, <= {tot['qjax_hours_at_1500_cap']:.2f} h if every batch "
          "ran to the 1500-episode cap (this machine, compile excluded)")
    if "transfer" in extra:
        t = extra["transfer"]
        print(f"transfer study (5 x 10 agents x 500 episodes, 4096 shots): paper-style "
              f"{t['paper_style_hours_lower']:.1f}-{t['paper_style_hours_upper']:.1f} h; "
              f"qjax <= {t['qjax_hours_upper']:.2f} h")
    ratios = [r["ratio_at_mean_length"] for r in rows.values()
              if r.get("ratio_at_mean_length") is not None]
    target = {"statement": "50-seed ensemble >= 1000x faster per agent-episode than the "
                           "paper-style loop",
              "met_at_mean_length": (all(x >= 1000 for x in ratios) if ratios and not quick
                                     else None),
              "met_at_full_length": (all(r["ratio_at_full_length"] >= 1000
                                         for r in rows.values()
                                         if r.get("ratio_at_full_length") is not None)
                                     if not quick else None)}
    print(f"target {target['statement']}: at the block's mean length "
          f"{target['met_at_mean_length']}, at full-length episodes "
          f"{target['met_at_full_length']}")
    payload = {"benchmark": "ensemble_vs_paper_loop", "quick": quick, "qjax": rows,
               "paper_style": paper, "transfer": transfer, "extrapolation": extra,
               "target": target}
    write_json(args.out, payload)
    return payload


if __name__ == "__main__":
    main()
