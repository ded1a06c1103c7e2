"""The paper's ensemble study (its Figure 5): classical vs hybrid actor-critic on CartPole-v1.

    python -m experiments.ensemble --seeds 50            # the paper's set-up (defaults)
    python -m experiments.ensemble --seeds 5 --models hybrid_exact --episodes 300
    python -m experiments.ensemble --tune                # the hyperparameter procedure

Each model's seeds train as vmapped, jitted batches of consecutive seeds
(:func:`qjax.agents.train`, :func:`qjax.parallel.split_jobs`), all at once, each on its
own thread (``--jobs N``: N at a time; :func:`qjax.parallel.train_concurrently`). By default
the classical model is two batches (its update is compute-bound, so two batches keep two
cores busy) and each hybrid model one, which trains on shares of its agents on the CPU
cores' threads (``train(rollout_threads=)``: its steps are overhead-bound, so a share
costs about what the batch does and a core that would idle once the other models are done
runs a share); ``--split N`` makes every model N batches. The numbers do not depend on
either flag, bit for bit (an agent's training does not depend on the agents that share its
batch); a model trained as several batches keeps its checkpoints in
``<model>/part_<k>/``. Writes
into ``--out`` (default ``runs/ensemble``): ``results.json`` (configs, per-seed returns and
solve episodes, summary, the paper's numbers, the tuning record), ``returns_<model>.csv``,
``solve_episodes.csv``, ``summary.md`` / ``summary.csv`` (mean ± std episodes-to-solve and
solved fraction beside the paper), ``learning_curves.png`` (Fig. 5a) and
``episodes_to_solve.png`` (Fig. 5b); per model a checkpoint directory ``<model>/``
(``--resume`` continues from it).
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
from qjax import parallel, validate
from qjax.agents import CheckpointError, TrainConfig, check_run_dir, train_batch
from qjax.agents.checkpoint import CheckpointWarning, discard_run, run_status
from qjax.agents.train import packs_update, usable_cores
from qjax.env import paper_frequency
from qjax.models import ANSATZ_NAMES, MODEL_NAMES
from qjax.quantum.sampling import MAX_N
from qjax.validate import INT32_MAX

#: The paper's Figure 5b (50 seeds, 50 Hz): mean ± std episodes to solve.
PAPER = {
    "classical": {"mean": 429.4, "std": 117.9, "note": ""},
    "hybrid_exact": {"mean": 161.6, "std": 56.3, "note": ""},
    "hybrid_ps": {"mean": None, "std": None,
                  "note": "slightly slower than hybrid_exact (Fig. 5a, 1024 shots; no number)"},
}

#: The tuning procedure (see docs/ensemble.md): the same grid, tuning seeds, episode budget
#: and selection rule for the classical and the hybrid network; the hybrid is tuned with
#: exact gradients and its choice is used by both hybrid variants.
TUNING_GRID = {"lr": [0.002, 0.01, 0.05], "normalize_returns": [True, False]}
TUNING_FIXED = {"gamma": 0.99, "huber_delta": 1.0}
TUNING_SEEDS = list(range(1000, 1010))
TUNING_EPISODES = 300
TUNED_FOR = {"classical": "classical", "hybrid_exact": "hybrid_exact",
             "hybrid_ps": "hybrid_exact"}

#: Result of ``python -m experiments.ensemble --tune`` (copied here so that the defaults
#: reproduce without re-tuning; the full grid is in docs/ensemble.md and results.json).
TUNED = {'classical': {'actor_lr': 0.002,
                   'critic_lr': 0.002,
                   'gamma': 0.99,
                   'huber_delta': 1.0,
                   'normalize_returns': False},
     'hybrid_exact': {'actor_lr': 0.05,
                      'critic_lr': 0.05,
                      'gamma': 0.99,
                      'huber_delta': 1.0,
                      'normalize_returns': False}}
#: The grid results of that run (also in docs/ensemble.md).
TUNING_RECORD: dict = {'grid': {'lr': [0.002, 0.01, 0.05], 'normalize_returns': [True, False]},
     'fixed': {'gamma': 0.99, 'huber_delta': 1.0},
     'seeds': [1000, 1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009],
     'episodes': 300,
     'frequency_hz': 50.0,
     'rule': 'min mean episodes-to-solve (unsolved = budget); tie: max mean return',
     'models': {'classical': {'rows': [{'actor_lr': 0.002,
                                        'critic_lr': 0.002,
                                        'normalize_returns': True,
                                        'gamma': 0.99,
                                        'huber_delta': 1.0,
                                        'mean_episodes_capped': 300.0,
                                        'n_solved': 0,
                                        'mean_return': 222.7,
                                        'solved_episode': [-1, -1, -1, -1, -1, -1, -1, -1, -1,
                                                           -1]},
                                       {'actor_lr': 0.002,
                                        'critic_lr': 0.002,
                                        'normalize_returns': False,
                                        'gamma': 0.99,
                                        'huber_delta': 1.0,
                                        'mean_episodes_capped': 277.1,
                                        'n_solved': 6,
                                        'mean_return': 318.3,
                                        'solved_episode': [-1, 259, -1, 290, 199, 298, 262, 263,
                                                           -1, -1]},
                                       {'actor_lr': 0.01,
                                        'critic_lr': 0.01,
                                        'normalize_returns': True,
                                        'gamma': 0.99,
                                        'huber_delta': 1.0,
                                        'mean_episodes_capped': 300.0,
                                        'n_solved': 0,
                                        'mean_return': 69.7,
                                        'solved_episode': [-1, -1, -1, -1, -1, -1, -1, -1, -1,
                                                           -1]},
                                       {'actor_lr': 0.01,
                                        'critic_lr': 0.01,
                                        'normalize_returns': False,
                                        'gamma': 0.99,
                                        'huber_delta': 1.0,
                                        'mean_episodes_capped': 297.0,
                                        'n_solved': 1,
                                        'mean_return': 79.1,
                                        'solved_episode': [270, -1, -1, -1, -1, -1, -1, -1, -1,
                                                           -1]},
                                       {'actor_lr': 0.05,
                                        'critic_lr': 0.05,
                                        'normalize_returns': True,
                                        'gamma': 0.99,
                                        'huber_delta': 1.0,
                                        'mean_episodes_capped': 300.0,
                                        'n_solved': 0,
                                        'mean_return': 9.7,
                                        'solved_episode': [-1, -1, -1, -1, -1, -1, -1, -1, -1,
                                                           -1]},
                                       {'actor_lr': 0.05,
                                        'critic_lr': 0.05,
                                        'normalize_returns': False,
                                        'gamma': 0.99,
                                        'huber_delta': 1.0,
                                        'mean_episodes_capped': 300.0,
                                        'n_solved': 0,
                                        'mean_return': 12.8,
                                        'solved_episode': [-1, -1, -1, -1, -1, -1, -1, -1, -1,
                                                           -1]}],
                              'best': {'actor_lr': 0.002,
                                       'critic_lr': 0.002,
                                       'gamma': 0.99,
                                       'huber_delta': 1.0,
                                       'normalize_returns': False},
                              'wall_time_s': 462.2},
                'hybrid_exact': {'rows': [{'actor_lr': 0.002,
                                           'critic_lr': 0.002,
                                           'normalize_returns': True,
                                           'gamma': 0.99,
                                           'huber_delta': 1.0,
                                           'mean_episodes_capped': 300.0,
                                           'n_solved': 0,
                                           'mean_return': 94.2,
                                           'solved_episode': [-1, -1, -1, -1, -1, -1, -1, -1, -1,
                                                              -1]},
                                          {'actor_lr': 0.002,
                                           'critic_lr': 0.002,
                                           'normalize_returns': False,
                                           'gamma': 0.99,
                                           'huber_delta': 1.0,
                                           'mean_episodes_capped': 300.0,
                                           'n_solved': 0,
                                           'mean_return': 95.7,
                                           'solved_episode': [-1, -1, -1, -1, -1, -1, -1, -1, -1,
                                                              -1]},
                                          {'actor_lr': 0.01,
                                           'critic_lr': 0.01,
                                           'normalize_returns': True,
                                           'gamma': 0.99,
                                           'huber_delta': 1.0,
                                           'mean_episodes_capped': 270.4,
                                           'n_solved': 3,
                                           'mean_return': 264.7,
                                           'solved_episode': [-1, -1, 216, -1, 180, -1, -1, -1, -1,
                                                              208]},
                                          {'actor_lr': 0.01,
                                           'critic_lr': 0.01,
                                           'normalize_returns': False,
                                           'gamma': 0.99,
                                           'huber_delta': 1.0,
                                           'mean_episodes_capped': 243.8,
                                           'n_solved': 7,
                                           'mean_return': 278.8,
                                           'solved_episode': [225, 214, 225, -1, 228, 282, -1, -1,
                                                              201, 163]},
                                          {'actor_lr': 0.05,
                                           'critic_lr': 0.05,
                                           'normalize_returns': True,
                                           'gamma': 0.99,
                                           'huber_delta': 1.0,
                                           'mean_episodes_capped': 261.5,
                                           'n_solved': 4,
                                           'mean_return': 233.0,
                                           'solved_episode': [131, 187, -1, 205, -1, -1, 292, -1,
                                                              -1, -1]},
                                          {'actor_lr': 0.05,
                                           'critic_lr': 0.05,
                                           'normalize_returns': False,
                                           'gamma': 0.99,
                                           'huber_delta': 1.0,
                                           'mean_episodes_capped': 213.9,
                                           'n_solved': 7,
                                           'mean_return': 318.0,
                                           'solved_episode': [256, -1, 137, 272, 153, 145, -1, -1,
                                                              145, 131]}],
                                 'best': {'actor_lr': 0.05,
                                          'critic_lr': 0.05,
                                          'gamma': 0.99,
                                          'huber_delta': 1.0,
                                          'normalize_returns': False},
                                 'wall_time_s': 40.7}}}


def _models(text: str) -> list[str]:
    models = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in models if m not in MODEL_NAMES]
    if bad or not models:
        raise argparse.ArgumentTypeError(
            f"unknown model(s) {bad}; valid models: {', '.join(MODEL_NAMES)}")
    return models


#: Flags of a training run and their defaults (parsed as None first, so that ``--tune``,
#: which runs a fixed procedure, can refuse them when given).
RUN_DEFAULTS = {"seeds": list(range(50)), "models": list(MODEL_NAMES), "episodes": 1500,
                "episode_seconds": 10.0, "shots": 1024}
#: What ``--tune`` does not take (it trains its own grid, seeds and episode budget).
TUNE_REFUSES = ("seeds", "models", "episodes", "episode_seconds", "shots", "actor_lr",
                "critic_lr", "resume", "overwrite", "shard", "coordinator")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m experiments.ensemble", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=_cli.seeds, default=None,
                   help="N (seeds 0..N-1) or a comma list (default 50)")
    p.add_argument("--models", type=_models, default=None,
                   help=f"comma list of {', '.join(MODEL_NAMES)} (default all)")
    p.add_argument("--episodes", type=_cli.positive_int("--episodes", hi=INT32_MAX),
                   default=None, help="episode cap (default 1500)")
    p.add_argument("--frequency", type=_cli.positive_float("--frequency"), default=50.0,
                   help="control frequency in Hz (default 50; 33 means 100/3)")
    p.add_argument("--episode-seconds", type=_cli.positive_float("--episode-seconds"),
                   default=None, help="simulated seconds per episode (default 10)")
    p.add_argument("--shots", type=_cli.positive_int("--shots", hi=MAX_N), default=None,
                   help=f"shots per circuit for hybrid_ps (default 1024, at most {MAX_N})")
    p.add_argument("--actor-lr", type=_cli.positive_float("--actor-lr"), default=None,
                   help="override the tuned actor learning rate (all models)")
    p.add_argument("--critic-lr", type=_cli.positive_float("--critic-lr"), default=None,
                   help="override the tuned critic learning rate (all models)")
    p.add_argument("--chunk", type=_cli.positive_int("--chunk", hi=INT32_MAX), default=25,
                   help="episodes per jitted chunk (default 25)")
    _cli.add_checkpoint_flag(p)
    p.add_argument("--out", type=Path, default=Path("runs/ensemble"),
                   help="output directory (default runs/ensemble)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the checkpoints in --out")
    p.add_argument("--overwrite", action="store_true",
                   help="discard the checkpoints of a run already in --out and start over")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--jobs", type=_cli.positive_int("--jobs"), default=None,
                   help="models (with --split: parts) trained at once, each on its own "
                        "thread (default: all of them; results are the same for any "
                        "value)")
    p.add_argument("--split", type=_cli.positive_int("--split"), default=None, metavar="N",
                   help="train each model as N batches of consecutive seeds, all at once on "
                        "--jobs threads (the same numbers for any N; default: classical 2, "
                        "the hybrids 1)")
    p.add_argument("--ansatz", type=_cli.ansatz, default="paper",
                   help="circuit of the hybrid models: paper (default), "
                        f"{', '.join(ANSATZ_NAMES[1:])}, or NAME:N for N qubits "
                        "(qjax.models.ansatz)")
    p.add_argument("--tune", action="store_true",
                   help="run the hyperparameter procedure instead (writes tuning.json; takes "
                        "only --frequency, --chunk, --out, --no-progress)")
    _cli.add_shard_flags(p)
    args = p.parse_args(argv)
    if args.tune:
        given = [f"--{k.replace('_', '-')}" for k in TUNE_REFUSES
                 if getattr(args, k) not in (None, False)]
        if given:
            p.error(f"--tune runs the fixed tuning procedure (seeds {TUNING_SEEDS[0]}-"
                    f"{TUNING_SEEDS[-1]}, {TUNING_EPISODES} episodes, classical and "
                    f"hybrid_exact): it does not take {', '.join(given)}")
    if args.tune and args.split is not None:
        p.error("--tune runs the fixed tuning procedure: it does not take --split")
    if args.split is not None and args.split > 1 and (args.shard is not None
                                                      or args.coordinator):
        p.error("--split trains the parts on threads of one process: it does not combine "
                "with sharding or a multi-process run")
    if args.resume and args.overwrite:
        p.error("--resume continues the run in --out and --overwrite discards it: give one")
    for k, v in RUN_DEFAULTS.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    if args.split is not None and args.split > len(args.seeds):
        p.error(f"--split {args.split}: more batches than seeds ({len(args.seeds)})")
    if not args.tune:  # batches per model
        sharded = args.shard is not None or args.coordinator
        args.split = ({m: 1 for m in args.models} if sharded and args.split is None else
                      {m: args.split for m in args.models} if args.split is not None else
                      default_split(args.models, len(args.seeds)))
    return args


#: Batches per model without ``--split`` (consecutive seeds, trained at once).
DEFAULT_SPLIT = {"classical": 2}


def default_split(models, n_seeds: int) -> dict[str, int]:
    """Batches per model without ``--split``: :data:`DEFAULT_SPLIT`, at most one per seed."""
    return {m: min(DEFAULT_SPLIT.get(m, 1), n_seeds) for m in models}


def make_config(model: str, args: argparse.Namespace, tuned: dict | None = None) -> TrainConfig:
    hp = dict((tuned or TUNED)[TUNED_FOR[model]])
    if args.actor_lr is not None:
        hp["actor_lr"] = args.actor_lr
    if args.critic_lr is not None:
        hp["critic_lr"] = args.critic_lr
    return TrainConfig(model=model, frequency_hz=paper_frequency(args.frequency),
                       episode_seconds=args.episode_seconds, episodes=args.episodes,
                       shots=args.shots,
                       ansatz="paper" if model == "classical" else getattr(args, "ansatz",
                                                                           "paper"), **hp)


# ------------------------------------------------------------------------------ tuning

def tune(args: argparse.Namespace) -> dict:
    """The hyperparameter procedure: for the classical and the hybrid (exact) network,
    train every grid point on the tuning seeds for ``TUNING_EPISODES`` episodes, pick the
    point with the lowest mean episodes-to-solve (unsolved counted as the budget), ties
    broken by the higher mean return over the budget."""
    out = args.out
    record = {"grid": TUNING_GRID, "fixed": TUNING_FIXED, "seeds": TUNING_SEEDS,
              "episodes": TUNING_EPISODES, "frequency_hz": paper_frequency(args.frequency),
              "rule": "min mean episodes-to-solve (unsolved = budget); tie: max mean return",
              "models": {}}
    for model in ("classical", "hybrid_exact"):
        points = [{"actor_lr": lr, "critic_lr": lr, "normalize_returns": nr, **TUNING_FIXED}
                  for lr in TUNING_GRID["lr"] for nr in TUNING_GRID["normalize_returns"]]
        configs, seeds = [], []
        for pt in points:
            for s in TUNING_SEEDS:
                configs.append(TrainConfig(model=model, episodes=TUNING_EPISODES,
                                           frequency_hz=paper_frequency(args.frequency), **pt))
                seeds.append(s)
        t0 = time.perf_counter()
        res = train_batch(configs, seeds, progress=not args.no_progress,
                          chunk_episodes=args.chunk, desc=f"tune {model}")
        wall = time.perf_counter() - t0
        k = len(TUNING_SEEDS)
        rows = []
        for j, pt in enumerate(points):
            se = res.solved_episode[j * k:(j + 1) * k]
            capped = np.where(se >= 0, se, TUNING_EPISODES)
            filled = res.filled_returns()[j * k:(j + 1) * k]
            rows.append({**pt, "mean_episodes_capped": float(capped.mean()),
                         "n_solved": int((se >= 0).sum()),
                         "mean_return": float(np.nanmean(filled)),
                         "solved_episode": se.tolist()})
        best = min(rows, key=lambda r: (r["mean_episodes_capped"], -r["mean_return"]))
        record["models"][model] = {"rows": rows, "best": {
            k_: best[k_] for k_ in ("actor_lr", "critic_lr", "gamma", "huber_delta",
                                    "normalize_returns")}, "wall_time_s": wall}
        print(f"\n[tune] {model}: {wall:.0f} s")
        print(" lr      norm   solved  mean_eps_capped  mean_return")
        for r in rows:
            mark = " <- best" if r is best else ""
            print(f" {r['actor_lr']:<7g} {r['normalize_returns']!s:<6} {r['n_solved']:>3}/{k}"
                  f"   {r['mean_episodes_capped']:>10.1f}   {r['mean_return']:>10.1f}{mark}")
    (out / "tuning.json").write_text(json.dumps(record, indent=2))
    print(f"\nwrote {out / 'tuning.json'}")
    return record


# ------------------------------------------------------------------------------ outputs

def _fmt(mean, std) -> str:
    if mean is None or not np.isfinite(mean):
        return "—"
    return f"{mean:.1f} ± {std:.1f}"


def write_outputs(out: Path, results: dict, configs: dict, wall: dict, seeds,
                  split: dict | None = None) -> str:
    out.mkdir(parents=True, exist_ok=True)
    summary = {m: r.summary() for m, r in results.items()}
    payload = {
        "seeds": list(map(int, seeds)),
        # batches per model (--split; the checkpoints' layout, not the results)
        "split": {m: int((split or {}).get(m, 1)) for m in results},
        "models": {m: {"config": configs[m].to_dict(), "summary": summary[m],
                       "solved_episode": results[m].solved_episode.tolist(),
                       "returns": [[None if np.isnan(x) else float(x) for x in row]
                                   for row in results[m].returns],
                       "wall_time_s": wall[m], "paper": PAPER[m]}
                   for m in results},
        "tuning": {"procedure": {"grid": TUNING_GRID, "fixed": TUNING_FIXED,
                                 "seeds": TUNING_SEEDS, "episodes": TUNING_EPISODES,
                                 "tuned_for": TUNED_FOR},
                   "chosen": TUNED, "record": TUNING_RECORD},
        "notes": {"returns": "NaN/null after an agent's solve episode and after the batch "
                             "stopped (all solved)",
                  "episodes_to_solve": "1-based episode at which the last 100 episodes were "
                                       "first all at the maximum return; -1 = unsolved; "
                                       "mean ± std (ddof=0) over solved seeds"},
    }
    (out / "results.json").write_text(json.dumps(payload))
    for m, r in results.items():
        with open(out / f"returns_{m}.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["seed"] + [f"ep{e + 1}" for e in range(r.returns.shape[1])])
            for s, row in zip(r.seeds, r.returns):
                w.writerow([int(s)] + ["" if np.isnan(x) else int(x) for x in row])
    with open(out / "solve_episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["model", "seed", "solved_episode"])
        for m, r in results.items():
            for s, se in zip(r.seeds, r.solved_episode):
                w.writerow([m, int(s), int(se)])
    header = ("| model | episodes to solve (ours) | solved | paper | wall time |\n"
              "|---|---|---|---|---|\n")
    lines, rows = [], []
    for m, sm in summary.items():
        p = PAPER[m]
        paper = _fmt(p["mean"], p["std"]) if p["mean"] is not None else p["note"]
        ours = _fmt(sm["mean_episodes_to_solve"], sm["std_episodes_to_solve"])
        lines.append(f"| {m} | {ours} | {sm['n_solved']}/{sm['n_seeds']} | {paper} | "
                     f"{wall[m]:.0f} s |")
        rows.append([m, sm["mean_episodes_to_solve"], sm["std_episodes_to_solve"],
                     sm["n_solved"], sm["n_seeds"], sm["solved_fraction"],
                     sm["mean_episodes_capped"], p["mean"], p["std"], wall[m]])
    table = header + "\n".join(lines) + "\n"
    several = [f"{m} as {n}" for m, n in (split or {}).items() if n > 1]
    if several:
        table += (f"\nTrained as batches of consecutive seeds ({', '.join(several)}): the "
                  "same numbers as one batch.\n")
    if len(lines) > 1:
        table += ("\nWall time: each model's own training; the models train at once, "
                  "sharing the cores (unless `--jobs 1`).\n")
    (out / "summary.md").write_text(table)
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["model", "mean_episodes_to_solve", "std_episodes_to_solve", "n_solved",
                    "n_seeds", "solved_fraction", "mean_episodes_capped", "paper_mean",
                    "paper_std", "wall_time_s"])
        w.writerows(rows)
    plot_figures(out, results)
    return table


_COLORS = {"hybrid_exact": "tab:blue", "hybrid_ps": "tab:orange", "classical": "tab:green"}
_LABELS = {"hybrid_exact": "hybrid (exact gradients)",
           "hybrid_ps": "hybrid (parameter shift)", "classical": "classical"}


def plot_figures(out: Path, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for m, r in results.items():
        filled = r.filled_returns()
        last = int(np.max(np.flatnonzero(np.any(~np.isnan(filled), axis=0)), initial=0)) + 1
        filled = filled[:, :last]
        mean, std = np.nanmean(filled, 0), np.nanstd(filled, 0)
        ep = np.arange(1, last + 1)
        ax.plot(ep, mean, color=_COLORS[m], label=_LABELS[m], lw=1.2)
        ax.fill_between(ep, np.maximum(mean - std, 0.0),
                        np.minimum(mean + std, r.config.max_steps),
                        color=_COLORS[m], alpha=0.2, lw=0)
        solved = r.episodes_to_solve()
        if len(solved):
            ax.axvline(solved.mean(), color=_COLORS[m], ls="--", lw=1)
    ax.set_xlabel("episode")
    ax.set_ylabel("return (mean ± std over seeds)")
    ax.set_title("CartPole-v1 training (solved agents held at the max return); "
                 "dashed: mean episodes to solve", fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.5))
    rng = np.random.default_rng(0)
    for i, (m, r) in enumerate(results.items()):
        se = r.solved_episode
        solved = se[se >= 0]
        ax.scatter(i + rng.uniform(-0.15, 0.15, len(solved)), solved, s=12,
                   color=_COLORS[m], alpha=0.7)
        n_un = int((se < 0).sum())
        if n_un:
            ax.scatter(i + rng.uniform(-0.15, 0.15, n_un), np.full(n_un, r.config.episodes),
                       s=14, marker="x", color="k", alpha=0.7)
        if len(solved):
            ax.errorbar(i + 0.3, solved.mean(), yerr=solved.std(), fmt="o", color="k",
                        capsize=4)
        p = PAPER[m]
        if p["mean"] is not None:
            ax.errorbar(i + 0.4, p["mean"], yerr=p["std"], fmt="s", color="gray", capsize=4,
                        mfc="white")
    ax.set_xticks(range(len(results)), [_LABELS[m] for m in results], fontsize=8)
    ax.set_ylabel("episodes to solve")
    ax.set_title("one dot per seed; black: ours mean ± std; gray square: paper; "
                 "x: unsolved (at cap)", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "episodes_to_solve.png", dpi=130)
    plt.close(fig)


def prepare_run_dir(d: Path, config: TrainConfig, seeds, *, resume: bool,
                    overwrite: bool) -> None:
    """Refuse to train into ``d`` what would silently discard or mix runs.

    A run already in ``d`` (complete or interrupted) is continued only with ``resume`` and
    discarded only with ``overwrite``; a different run is refused unless ``overwrite``.
    """
    status = run_status(d)
    if status is None:
        check_run_dir(d, config, seeds)  # also refuses orphaned checkpoints
        return
    if overwrite:
        discard_run(d)
        return
    try:
        check_run_dir(d, config, seeds)
    except CheckpointError as e:
        raise CheckpointError(f"{e}, or add --overwrite to discard it") from None
    if resume:
        return
    if status.complete:
        raise CheckpointError(f"{d} holds a completed run ({status.episodes_done} episodes): "
                              "add --resume to reuse it, or --overwrite to train it again")
    raise CheckpointError(f"{d} holds an interrupted run at episode {status.episodes_done} "
                          f"of {status.episodes_total}: add --resume, or --overwrite to "
                          "discard it")


def run_dirs(d: Path, seeds, split: int, *, overwrite: bool = False
             ) -> list[tuple[Path, list[int]]]:
    """The run directories of one model and their seeds: ``d`` itself, or with ``split``
    parts ``d/part_<k>`` (:func:`qjax.parallel.split_jobs`). A directory holding another
    layout (one batch, or another number of parts) is refused, or with ``overwrite``
    cleared of it."""
    import shutil

    parts = sorted(d.glob("part_*")) if d.is_dir() else []
    want = [d] if split == 1 else [d / f"part_{k}" for k in range(split)]
    stale = [p for p in parts if p not in want or len(parts) != split]
    if split > 1 and run_status(d) is not None:
        stale.append(d)
    if stale and not overwrite:
        trained = (f"{len(parts)} batches (--split {len(parts)})" if parts
                   else "one batch (--split 1)")
        raise CheckpointError(f"{d} holds a run trained as {trained}: rerun with that, or "
                              "add --overwrite to discard it")
    for p in stale:
        if p == d:
            discard_run(d)
        else:
            shutil.rmtree(p)
    if split == 1:
        return [(d, list(seeds))]
    return [(j["out_dir"], j["seeds"])
            for j in parallel.split_jobs(None, seeds, parts=split, out_dir=d)]


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        validate.writable_dir(args.out, "--out")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.tune:
        tune(args)
        return 0
    try:
        mesh = _cli.mesh_from_args(args)  # joins a jax.distributed job first, if asked
        configs = {m: make_config(m, args) for m in args.models}
        # this process's agents (a multi-process run splits them over the processes)
        _cli.check_memory(list(configs.values()), -(-len(args.seeds) // jax.process_count()))
        # refuse a different run before any training (a sharded run records its padded seeds)
        dir_seeds = (parallel.pad_seeds(args.seeds, mesh.devices.size)[0]
                     if mesh is not None else args.seeds)
        for m, c in configs.items():
            if jax.process_count() == 1:
                for d, seeds in run_dirs(args.out / m, dir_seeds, args.split[m],
                                         overwrite=args.overwrite):
                    prepare_run_dir(d, c, seeds, resume=args.resume, overwrite=args.overwrite)
    except (ValueError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", CheckpointWarning)
            warnings.showwarning = _one_line_warning
            t_all = time.perf_counter()
            results, wall = _train_models(configs, args, mesh)
    except KeyboardInterrupt:
        stopped = []
        for m in configs:
            for d, _ in run_dirs(args.out / m, args.seeds, args.split[m]):
                status = run_status(d)
                if status is None or not status.complete:
                    part = f", {d.name}" if d.name.startswith("part_") else ""
                    stopped.append(f"{status.episodes_done if status else 0} ({m}{part})")
        print(f"\ninterrupted at episode {', '.join(stopped)}; rerun with --resume",
              file=sys.stderr, flush=True)
        return 130
    except CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if jax.process_index() != 0:  # every process holds the gathered result; one writes
        return 0
    table = write_outputs(args.out, results, configs, wall, args.seeds, args.split)
    print()
    print(table)
    print(f"total wall time {time.perf_counter() - t_all:.0f} s; wrote {args.out}")
    return 0


#: Run order of concurrent models: the longest first (measured wall of the default study).
LONGEST_FIRST = ("classical", "hybrid_ps", "hybrid_exact")


def train_at_once(configs: dict, seeds, split: dict, *, out: Path | None = None,
                  workers: int | None = None, **train_kwargs) -> dict:
    """Every model's seeds as ``split[model]`` batches of consecutive seeds, all batches at
    once on ``workers`` threads (:func:`qjax.parallel.train_concurrently`, the longest model's
    first; ``workers`` None: every batch at once; a model's checkpoints in ``out/<model>``
    or, several batches, ``out/<model>/part_<k>``; a hybrid model's batch on shares of its
    agents on :func:`qjax.agents.train.usable_cores` threads): each model's
    ``EnsembleResult`` (several batches joined, ``wall_time_s`` the longest batch's)."""
    order = sorted(configs, key=lambda m: LONGEST_FIRST.index(m))
    jobs = {}
    for m in order:
        d = None if out is None else Path(out) / m
        kw = dict(train_kwargs)
        if packs_update(configs[m]):
            kw.setdefault("rollout_threads", usable_cores())
        if split[m] == 1:
            jobs[m] = [dict(kw, config=configs[m], seeds=list(seeds), desc=m,
                            **({} if d is None else {"out_dir": d}))]
        else:
            jobs[m] = parallel.split_jobs(configs[m], seeds, parts=split[m], out_dir=d, **kw)
            for k, j in enumerate(jobs[m]):
                j["desc"] = f"{m} part_{k}"
    every = [j for m in order for j in jobs[m]]
    done = iter(parallel.train_concurrently(every, workers=workers or len(every)))
    results = {}
    for m in order:
        parts = [next(done) for _ in jobs[m]]
        results[m] = parts[0] if len(parts) == 1 else parallel.join_parts(
            parts, wall_time_s=max(r.wall_time_s for r in parts))
    return results


def _train_models(configs: dict, args: argparse.Namespace, mesh) -> tuple[dict, dict]:
    """Train every model's seeds: ``(results, wall seconds)`` per model. One process,
    unsharded: the models run at once on ``--jobs`` threads
    (:func:`qjax.parallel.train_concurrently`); sharded or multi-process: one after another."""
    kw = {"resume": args.resume, "progress": jax.process_index() == 0 and not args.no_progress,
          "chunk_episodes": args.chunk, "checkpoint_every_s": args.checkpoint_every}
    results, wall = {}, {}
    if mesh is None and jax.process_count() == 1:
        results = train_at_once(configs, args.seeds, args.split, out=args.out,
                                workers=args.jobs, **kw)
        wall = {m: r.wall_time_s for m, r in results.items()}
    else:
        for m, c in configs.items():
            t0 = time.perf_counter()
            if jax.process_count() > 1:  # each process trains its share; checkpoints apart
                results[m] = parallel.train_distributed(
                    c, args.seeds, out_dir=args.out / m / f"process_{jax.process_index()}",
                    desc=m, **kw)
            else:
                results[m] = parallel.train_sharded(c, args.seeds, mesh=mesh,
                                                    out_dir=args.out / m, desc=m, **kw)
            wall[m] = time.perf_counter() - t0
    for m in configs:
        sm = results[m].summary()
        print(f"[{m}] solved {sm['n_solved']}/{sm['n_seeds']}, episodes to solve "
              f"{_fmt(sm['mean_episodes_to_solve'], sm['std_episodes_to_solve'])}, "
              f"{wall[m]:.0f} s", flush=True)
    return {m: results[m] for m in configs}, wall


if __name__ == "__main__":
    sys.exit(main())
