"""PPO on CartPole for the classical and both hybrid networks: does the hybrid learn faster?

    python -m experiments.ppo                                   # 50 seeds, 5e5 steps each
    python -m experiments.ppo --seeds 4 --networks purejaxrl    # the reference check
    python -m experiments.ppo --seeds 8 --timesteps 200000 --networks hybrid_exact,classical

Each network's seeds train as one vmapped, jitted batch (:func:`qjax.agents.ppo.train_seeds`)
with PureJaxRL's CartPole-v1 hyperparameters (:class:`qjax.agents.ppo.PPOConfig`). The
paper's criterion (the first episode whose last 100 episodes all reached the maximum
return) is counted over each agent's stream of finished episodes, in episodes and in
env-steps. Writes into ``--out`` (default ``runs/ppo``): ``results.json`` (configs, per-seed
solve episodes and env-steps, summaries, per-update losses and entropy), ``solve.csv``,
``summary.md`` / ``summary.csv`` (solved fraction, mean ± std and median over solved agents,
in episodes and in env-steps), ``learning_curves.png`` (return against env-steps) and
``episodes_to_solve.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
import warnings
from pathlib import Path

import jax
import numpy as np

from experiments import _cli
from qjax import validate
from qjax.agents.ppo import NETWORKS, PPOConfig, solve_record, train_seeds
from qjax.agents.ppo_stats import solve_summary
from qjax.env import paper_frequency

_COLORS = {"hybrid_exact": "tab:blue", "hybrid_ps": "tab:orange", "classical": "tab:green",
           "purejaxrl": "tab:gray"}
_LABELS = {"hybrid_exact": "hybrid (exact gradients)", "hybrid_ps": "hybrid (parameter shift)",
           "classical": "classical", "purejaxrl": "PureJaxRL reference MLP"}


def _networks(text: str) -> list[str]:
    nets = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in nets if m not in NETWORKS]
    if bad or not nets:
        raise argparse.ArgumentTypeError(f"unknown network(s) {bad}; valid: {', '.join(NETWORKS)}")
    return nets


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m experiments.ppo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=_cli.seeds, default=list(range(50)),
                   help="N (seeds 0..N-1) or a comma list (default 50)")
    p.add_argument("--networks", type=_networks,
                   default=["classical", "hybrid_exact", "hybrid_ps"],
                   help=f"comma list of {', '.join(NETWORKS)} (default the three models)")
    p.add_argument("--timesteps", type=_cli.positive_int("--timesteps"), default=500_000,
                   help="env-steps per agent (default 5e5, PureJaxRL's)")
    p.add_argument("--lr", type=_cli.positive_float("--lr"), default=2.5e-4,
                   help="Adam learning rate (default 2.5e-4, PureJaxRL's)")
    _cli.add_env_flags(p)
    p.add_argument("--shots", type=_cli.positive_int("--shots"), default=1024,
                   help="shots per circuit for hybrid_ps (default 1024)")
    p.add_argument("--num-steps", type=_cli.positive_int("--num-steps"), default=128,
                   help="rollout length per environment (default 128)")
    p.add_argument("--out", type=Path, default=Path("runs/ppo"),
                   help="output directory (default runs/ppo)")
    return p.parse_args(argv)


def make_config(network: str, args: argparse.Namespace) -> PPOConfig:
    return PPOConfig(network=network, total_timesteps=args.timesteps, lr=args.lr,
                     frequency_hz=paper_frequency(args.frequency),
                     episode_seconds=args.episode_seconds, shots=args.shots,
                     num_steps=args.num_steps)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        configs = {n: make_config(n, args) for n in args.networks}
        validate.writable_dir(args.out, "--out")  # last: a refused flag creates nothing
    except (ValueError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    results = {}
    for n, c in configs.items():
        t0 = time.perf_counter()
        _, metrics = train_seeds(c, args.seeds)
        jax.block_until_ready(metrics)
        wall = time.perf_counter() - t0
        rec = solve_record(metrics, c)
        results[n] = {"config": c, "record": rec, "metrics": metrics, "wall_time_s": wall}
        s = solve_summary(rec.solved_episode, int(rec.episodes.max()))
        print(f"[{n}] solved {s['n_solved']}/{s['n']}, episodes to solve "
              f"{_fmt(s['mean'], s['std'])} (median {s['median']:g}), {wall:.0f} s",
              flush=True)
        table = write_outputs(args.out, results, args.seeds)  # after each network
    print()
    print(table)
    print(f"wrote {args.out}")
    return 0


def _fmt(mean, std, digits: int = 1) -> str:
    if mean is None or not np.isfinite(mean):
        return "—"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def summaries(rec, config: PPOConfig) -> dict:
    """Solve summaries in episodes (unsolved counted at the agent's episode count) and in
    env-steps (unsolved at the step budget)."""
    steps_cap = config.num_updates * config.batch_size
    return {"episodes": solve_summary(rec.solved_episode, int(rec.episodes.max())),
            "env_steps": solve_summary(rec.solved_env_steps, steps_cap),
            "episodes_played_mean": float(rec.episodes.mean())}


def write_outputs(out: Path, results: dict, seeds) -> str:
    out.mkdir(parents=True, exist_ok=True)
    payload = {"seeds": list(map(int, seeds)), "networks": {}, "notes": {
        "solved_episode": "1-based index, in the order episodes ended, of the first episode "
                          "whose last 100 episodes all reached the maximum return; -1 unsolved",
        "solved_env_steps": "env-steps (all environments of the agent together) when that "
                            "episode ended; -1 unsolved",
        "summaries": "mean ± std (ddof=0) and median over solved agents"}}
    for n, r in results.items():
        rec, m = r["record"], r["metrics"]
        payload["networks"][n] = {
            "config": r["config"].to_dict(), "summary": summaries(rec, r["config"]),
            "solved_episode": rec.solved_episode.tolist(),
            "solved_env_steps": rec.solved_env_steps.tolist(),
            "episodes": rec.episodes.tolist(), "wall_time_s": r["wall_time_s"],
            "entropy": np.asarray(m.entropy).round(4).tolist(),
            "max_return": [float(x.max()) if x.size else 0.0 for x in rec.returns],
            "last100_mean_return": [float(x[-100:].mean()) if x.size else 0.0
                                    for x in rec.returns]}
    (out / "results.json").write_text(json.dumps(payload))
    with open(out / "solve.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["network", "seed", "solved_episode", "solved_env_steps", "episodes"])
        for n, r in results.items():
            rec = r["record"]
            for s, se, ss, ne in zip(seeds, rec.solved_episode, rec.solved_env_steps,
                                     rec.episodes):
                w.writerow([n, int(s), int(se), int(ss), int(ne)])
    header = ("| network | solved | episodes to solve | median | env-steps to solve | median "
              "| wall time |\n|---|---|---|---|---|---|---|\n")
    lines, rows = [], []
    for n, net in payload["networks"].items():
        e, s = net["summary"]["episodes"], net["summary"]["env_steps"]
        lines.append(f"| {n} | {e['n_solved']}/{e['n']} | {_fmt(e['mean'], e['std'])} | "
                     f"{e['median']:g} | {_fmt(s['mean'], s['std'], 0)} | {s['median']:g} | "
                     f"{net['wall_time_s']:.0f} s |")
        rows.append([n, e["n_solved"], e["n"], e["solved_fraction"], e["mean"], e["std"],
                     e["median"], s["mean"], s["std"], s["median"], net["wall_time_s"]])
    table = header + "\n".join(lines) + "\n"
    (out / "summary.md").write_text(table)
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["network", "n_solved", "n_seeds", "solved_fraction", "mean_episodes",
                    "std_episodes", "median_episodes", "mean_env_steps", "std_env_steps",
                    "median_env_steps", "wall_time_s"])
        w.writerows(rows)
    plot_figures(out, results)
    return table


def plot_figures(out: Path, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for n, r in results.items():
        rec, c = r["record"], r["config"]
        grid = np.linspace(0, c.num_updates * c.batch_size, 101)[1:]
        # per agent: mean return of the episodes that ended in each 1 % of the budget
        curves = []
        for ret, st in zip(rec.returns, rec.env_steps):
            idx = np.searchsorted(grid, st)
            sums = np.bincount(idx, ret, minlength=len(grid))[:len(grid)]
            cnt = np.bincount(idx, minlength=len(grid))[:len(grid)]
            curves.append(np.where(cnt > 0, sums / np.maximum(cnt, 1), np.nan))
        curves = np.asarray(curves)
        with warnings.catch_warnings():  # a 1 % bin in which no agent ended an episode: NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, std = np.nanmean(curves, 0), np.nanstd(curves, 0)
        ax.plot(grid, mean, color=_COLORS[n], label=_LABELS[n], lw=1.2)
        ax.fill_between(grid, np.maximum(mean - std, 0), np.minimum(mean + std, c.max_return),
                        color=_COLORS[n], alpha=0.2, lw=0)
    ax.set_xlabel("env-steps (all 4 environments of an agent)")
    ax.set_ylabel("episode return (mean ± std over seeds)")
    ax.set_title("PPO (PureJaxRL CartPole-v1 settings) on qjax CartPole", fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=130)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    rng = np.random.default_rng(0)
    for ax, field, label in ((axes[0], "solved_episode", "episodes to solve"),
                             (axes[1], "solved_env_steps", "env-steps to solve")):
        for i, (n, r) in enumerate(results.items()):
            v = np.asarray(getattr(r["record"], field))
            solved = v[v >= 0]
            ax.scatter(i + rng.uniform(-0.15, 0.15, len(solved)), solved, s=12,
                       color=_COLORS[n], alpha=0.7)
            if len(solved):
                ax.errorbar(i + 0.3, solved.mean(), yerr=solved.std(), fmt="o", color="k",
                            capsize=4)
            ax.text(i, 0.01, f"{len(solved)}/{len(v)} solved", ha="center", va="bottom",
                    fontsize=7, transform=ax.get_xaxis_transform())
        ax.set_xticks(range(len(results)), [_LABELS[n] for n in results], fontsize=7)
        ax.set_ylabel(label)
    fig.suptitle("PPO: one dot per solved seed; black: mean ± std over solved", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "episodes_to_solve.png", dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
