"""Ensemble training speed: every seed in one vmapped, jitted batch vs one agent in a Python
loop over control steps (the way the paper's PyTorch/Qiskit code ran).

    python -m benchmarks.ensemble_vs_python_loop            # 50 seeds per model, all three models
    python -m benchmarks.ensemble_vs_python_loop --quick    # smoke test (seconds; figures meaningless)

For each model it times ``--episodes`` training episodes of a fresh ``--seeds``-agent
batch (compilation excluded and reported apart) and prints agent env-steps per second,
seconds per 100 episodes of the whole batch, and the same training (Algorithm 1, one Adam
step per episode) for one seed in a Python loop: jitted actor forward + env step per
control step, one jitted update per episode. The ratio compares seconds per agent-episode.
Fresh agents balance ~10-50 steps, so per-episode figures are for early training; steps/s
is the steadier comparison. Writes ``runs/benchmarks/ensemble_vs_python_loop.json``.
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from benchmarks._common import base_parser, fmt_rate, fmt_ratio, time_compile, write_json
from qjax.agents import (
    TrainConfig,
    actor_loss,
    critic_loss,
    discounted_returns,
    init_batch,
    make_train,
    seed_key,
)
from qjax.env import reset, step
from qjax.models import MODEL_NAMES


def bench_batched(config: TrainConfig, seeds: list[int], episodes: int, repeats: int):
    state0 = init_batch([config] * len(seeds), seeds)
    chunk = make_train(config).chunk
    compiled, compile_s = time_compile(chunk(episodes), state0)
    samples, steps = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, metrics = compiled(state0)
        jax.block_until_ready(metrics)
        samples.append(time.perf_counter() - t0)
        steps = int(np.asarray(metrics.length).sum())
    t = float(np.median(samples))
    n_agent_episodes = len(seeds) * episodes
    return {"compile_s": compile_s, "seconds": t, "samples_s": samples, "agent_steps": steps,
            "agent_steps_per_s": steps / t, "s_per_agent_episode": t / n_agent_episodes,
            "s_per_100_episodes_batch": t / episodes * 100}


def bench_python_loop(config: TrainConfig, seed: int, episodes: int):
    """One agent, Algorithm 1 with a host loop over control steps."""
    actor, critic = config.make_models()
    env = config.env_params
    k_a, k_c, k_ep = jax.random.split(seed_key(seed), 3)
    dummy = jnp.zeros(4)
    ap = actor.init(k_a, dummy, jax.random.key(0))
    cp = critic.init(k_c, dummy, jax.random.key(0))
    adam = optax.adam(config.actor_lr, b1=config.adam_b1, b2=config.adam_b2)
    adam_c = optax.adam(config.critic_lr, b1=config.adam_b1, b2=config.adam_b2)
    ao, co = adam.init(ap), adam_c.init(cp)

    @jax.jit
    def act(params, obs, key):
        k_pqc, k_act = jax.random.split(key)
        logits = actor.apply(params, obs, k_pqc)
        return jax.random.categorical(k_act, logits).astype(jnp.int32), k_pqc

    step_j = jax.jit(lambda s, a: step(jax.random.key(0), s, a, env))
    reset_j = jax.jit(lambda k: reset(k, env))

    @jax.jit
    def update(ap, cp, ao, co, obs, actions, rewards, term, valid, final_obs, pqc_keys, key):
        keys_c = jax.random.split(key, obs.shape[0] + 1)

        def c_loss(cp):
            v = jax.vmap(lambda o, k: critic.apply(cp, o, k))(obs, keys_c[:-1])
            vf = critic.apply(cp, final_obs, keys_c[-1])
            ret = discounted_returns(rewards, term, valid, vf, config.gamma)
            return critic_loss(v, ret, valid, config.huber_delta), ret - v

        (_, adv), gc = jax.value_and_grad(c_loss, has_aux=True)(cp)

        def a_loss(ap):
            logits = jax.vmap(lambda o, k: actor.apply(ap, o, k))(obs, pqc_keys)
            lp = jnp.take_along_axis(jax.nn.log_softmax(logits), actions[:, None], -1)[:, 0]
            return actor_loss(lp, jax.lax.stop_gradient(adv), valid)

        ga = jax.grad(a_loss)(ap)
        ua, ao = adam.update(ga, ao, ap)
        uc, co = adam_c.update(gc, co, cp)
        return optax.apply_updates(ap, ua), optax.apply_updates(cp, uc), ao, co

    def run_episode(ap, cp, ao, co, e):
        key = jax.random.fold_in(k_ep, e)
        k_reset, k_run, k_upd = jax.random.split(key, 3)
        obs, s = reset_j(k_reset)
        T = env.max_steps
        buf_obs = np.zeros((T, 4), np.float32)
        acts = np.zeros(T, np.int32)
        rew = np.zeros(T, np.float32)
        term = np.zeros(T, bool)
        valid = np.zeros(T, bool)
        pkeys = []
        n = 0
        for t in range(T):
            a, k_pqc = act(ap, obs, jax.random.fold_in(k_run, t))
            pkeys.append(k_pqc)
            buf_obs[t] = np.asarray(obs)
            obs, s, r, te, tr, _ = step_j(s, a)
            acts[t], rew[t], term[t], valid[t] = int(a), float(r), bool(te), True
            n += 1
            if bool(te) or bool(tr):
                break
        pkeys += [pkeys[-1]] * (T - len(pkeys))
        ap, cp, ao, co = update(ap, cp, ao, co, buf_obs, acts, rew, term, valid, obs,
                                jnp.stack(pkeys), k_upd)
        return ap, cp, ao, co, n

    run_episode(ap, cp, ao, co, 10**6)  # compile
    t0 = time.perf_counter()
    steps = 0
    for e in range(episodes):
        ap, cp, ao, co, n = run_episode(ap, cp, ao, co, e)
        steps += n
    jax.block_until_ready(ap)
    t = time.perf_counter() - t0
    return {"seconds": t, "agent_steps": steps, "agent_steps_per_s": steps / t,
            "s_per_agent_episode": t / episodes}


def main(argv=None) -> int:
    p = base_parser("ensemble_vs_python_loop", __doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=50, help="agents per batch (default 50)")
    p.add_argument("--episodes", type=int, default=20,
                   help="episodes timed per model (default 20)")
    p.add_argument("--loop-episodes", type=int, default=5,
                   help="episodes of the one-seed Python loop (default 5)")
    p.add_argument("--models", default=",".join(MODEL_NAMES))
    args = p.parse_args(argv)
    if args.quick:
        args.seeds, args.episodes, args.loop_episodes = 4, 2, 1
    repeats = args.repeats or (1 if args.quick else 3)
    for name in ("seeds", "episodes", "loop_episodes"):
        if getattr(args, name) <= 0:
            p.error(f"--{name.replace('_', '-')} must be > 0")
    models = [m.strip() for m in args.models.split(",")]
    bad = [m for m in models if m not in MODEL_NAMES]
    if bad:
        p.error(f"unknown model(s) {bad}; valid: {', '.join(MODEL_NAMES)}")

    from experiments.ensemble import TUNED, TUNED_FOR

    results = {}
    print(f"{'model':13s} {'batch steps/s':>14s} {'s/100 ep (batch)':>17s} "
          f"{'loop steps/s':>13s} {'speed-up/agent-episode':>23s} {'compile':>8s}")
    for m in models:
        cfg = TrainConfig(model=m, episodes=max(args.episodes, 100), **TUNED[TUNED_FOR[m]])
        b = bench_batched(cfg, list(range(args.seeds)), args.episodes, repeats)
        loop = bench_python_loop(cfg, 0, args.loop_episodes)
        ratio = loop["s_per_agent_episode"] / b["s_per_agent_episode"]
        ratio_steps = b["agent_steps_per_s"] / loop["agent_steps_per_s"]
        results[m] = {"batched": b, "python_loop_one_seed": loop,
                      "speedup_per_agent_episode": ratio, "speedup_steps_per_s": ratio_steps}
        print(f"{m:13s} {fmt_rate(b['agent_steps_per_s']):>14s} "
              f"{b['s_per_100_episodes_batch']:>15.1f} s {fmt_rate(loop['agent_steps_per_s']):>13s}"
              f" {fmt_ratio(ratio):>23s} {b['compile_s']:>6.1f} s", flush=True)
    write_json(args.out, {"seeds": args.seeds, "episodes": args.episodes,
                          "loop_episodes": args.loop_episodes, "models": results,
                          "notes": "fresh agents (early training); steps = valid agent "
                                   "env-steps; compile time excluded from throughput"})
    return 0


if __name__ == "__main__":
    sys.exit(main())
