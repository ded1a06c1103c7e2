"""A hyperparameter sweep of the paper's actor-critic: the full grid times seeds as ONE batch.

    python -m experiments.sweep --model hybrid_exact --seeds 50 --episodes 300 \\
        --grid lr=0.005,0.01,0.02,0.05,0.1,0.2 --out runs/sweep_lr
    python -m experiments.sweep --model classical --seeds 1000,1001 --episodes 1500 \\
        --grid actor_lr=1e-3,3e-3 --grid gamma=0.95,0.99 --out runs/sweep_cl --resume

Every grid point (the cartesian product of the ``--grid`` flags) is trained on every seed,
one agent per (point, seed), all in one vmapped batch (:func:`qjax.agents.train_batch`).
A grid key is any array-leaf hyperparameter of :class:`qjax.agents.HParams` that is a
:class:`qjax.agents.TrainConfig` field, or ``lr`` (sets ``actor_lr`` and ``critic_lr`` to the
same value). Writes into ``--out``: ``sweep.csv`` (one row per agent: one column per grid
key, ``seed``, ``solved_episode`` (-1 unsolved), ``last100_mean_return``, the mean return of
the last 100 episodes the agent played), ``sweep.json`` (the run's config, the per-point
summary and the selection: lowest mean episodes-to-solve with unsolved agents counted at
the episode cap, ties broken by the higher ``last100_mean_return``, and whether the chosen
value sits on an edge of its grid axis), ``sweep.png`` (episodes-to-solve and solved
fraction against each key), ``diagnostics.npz`` (per agent and episode: returns and the
trainer's collapse diagnostics, see :func:`write_diagnostics`) and the checkpoint directory ``checkpoints/`` (``--resume``
continues from it; ``--status`` reports, read-only, where a running or stopped sweep
stands, with bounds on every point's mean episodes-to-solve, in ``sweep_status.json``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from experiments import _cli
from qjax import validate
from qjax.agents import CheckpointError, HParams, TrainConfig, check_run_dir, train_batch
from qjax.agents.ppo_stats import solve_summary
from qjax.agents.train import usable_cores
from qjax.env import paper_frequency
from qjax.models import MODEL_NAMES

#: ``lr`` ties the two learning rates (one axis instead of a 2-d grid).
TIED = {"lr": ("actor_lr", "critic_lr")}


def sweep_keys() -> list[str]:
    """Keys ``--grid`` accepts: ``lr`` and the array-leaf hyperparameters of ``HParams`` that
    are ``TrainConfig`` fields."""
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    return list(TIED) + [k for k in HParams._fields if k in fields]


def _bool_field(key: str) -> bool:
    return {f.name: f for f in dataclasses.fields(TrainConfig)}[key].type in (bool, "bool")


def parse_grid(text: str) -> tuple[str, list]:
    """``KEY=V1,V2,...`` -> ``(key, values)``; refuses unknown keys, empty or repeated values."""
    key, sep, vals = text.partition("=")
    key = key.strip()
    valid = sweep_keys()
    if key not in valid:
        raise argparse.ArgumentTypeError(
            f"unknown or non-array grid key {key!r}; valid keys: {', '.join(valid)}")
    items = [v.strip() for v in vals.split(",") if v.strip()] if sep else []
    if not items:
        raise argparse.ArgumentTypeError(f"--grid {key}= needs at least one value")
    out: list = []
    for v in items:
        if key in TIED or not _bool_field(key):
            try:
                x = float(v)
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"--grid {key}: {v!r} is not a number") from None
            if not math.isfinite(x):
                raise argparse.ArgumentTypeError(f"--grid {key}: {v!r} is not finite")
            out.append(x)
        else:
            low = v.lower()
            if low not in ("true", "false", "1", "0"):
                raise argparse.ArgumentTypeError(f"--grid {key}: {v!r} is not true/false")
            out.append(low in ("true", "1"))
    if len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"--grid {key}: repeated values {items}")
    return key, out


def grid_points(grid: dict[str, list]) -> list[dict]:
    """The cartesian product of ``grid`` (insertion order, last key fastest)."""
    keys = list(grid)
    return [dict(zip(keys, vals)) for vals in itertools.product(*(grid[k] for k in keys))]


def point_overrides(point: dict) -> dict:
    """A grid point's ``TrainConfig`` field values (``lr`` expanded)."""
    out = {}
    for k, v in point.items():
        for field in TIED.get(k, (k,)):
            out[field] = v
    return out


def build_batch(base: TrainConfig, grid: dict[str, list], seeds: list[int]):
    """``(points, configs, agent_seeds)``: agent ``j * len(seeds) + i`` is point ``j`` with
    ``seeds[i]``. Raises ``ValueError`` if a point makes an invalid config."""
    if len({k2 for k in grid for k2 in TIED.get(k, (k,))}) != \
            sum(len(TIED.get(k, (k,))) for k in grid):
        raise ValueError(f"grid keys overlap: {list(grid)} (lr sets actor_lr and critic_lr)")
    points = grid_points(grid)
    configs = [base.replace(**point_overrides(p)) for p in points for _ in seeds]
    return points, configs, [s for _ in points for s in seeds]


def last_mean_return(returns: np.ndarray, n: int = 100) -> np.ndarray:
    """Per agent, the mean of the last ``n`` episodes it played (NaN entries, episodes it
    did not play, skipped). ``returns``: ``(agents, episodes)``."""
    out = np.full(returns.shape[0], np.nan)
    for i, row in enumerate(returns):
        played = row[~np.isnan(row)]
        if played.size:
            out[i] = played[-n:].mean()
    return out


def summarize(points, seeds, solved_episode, last100, cap: int, grid: dict) -> dict:
    """Per-point summaries, the chosen point (lowest mean episodes-to-solve, unsolved at
    ``cap``; ties: higher mean last-100 return) and, per key, whether it is on an edge."""
    k = len(seeds)
    rows = []
    for j, p in enumerate(points):
        se = solved_episode[j * k:(j + 1) * k]
        s = solve_summary(se, cap)
        rows.append({**p, **s, "last100_mean_return": float(np.nanmean(last100[j * k:(j + 1) * k])),
                     "solved_episode": [int(x) for x in se]})
    best = min(rows, key=lambda r: (r["mean_capped"], -r["last100_mean_return"]))
    on_edge = {key: len(vals) > 1 and best[key] in (min(vals), max(vals))
               for key, vals in grid.items()}
    return {"points": rows, "best": {key: best[key] for key in grid}, "best_summary": best,
            "best_on_edge": on_edge,
            "rule": "min mean episodes-to-solve (unsolved counted at the episode cap); "
                    "tie: max mean return of the last 100 episodes"}


def bounds_so_far(points, seeds, solved_episode, episodes_done: int, cap: int) -> dict:
    """Where an unfinished sweep stands: per point, the final mean episodes-to-solve
    (unsolved at ``cap``) lies between counting its still-unsolved agents at
    ``episodes_done + 1`` and at ``cap``. The selection is decided once one point's upper
    bound is below every other point's lower bound (then it is the chosen point)."""
    k = len(seeds)
    rows = []
    for j, p in enumerate(points):
        se = np.asarray(solved_episode[j * k:(j + 1) * k])
        rows.append({**p, "n_solved": int((se >= 0).sum()), "n": k,
                     "lo": float(np.where(se >= 0, se, min(episodes_done + 1, cap)).mean()),
                     "hi": float(np.where(se >= 0, se, cap).mean()),
                     "solved_episode": [int(x) for x in se]})
    best = min(range(len(rows)), key=lambda j: rows[j]["hi"])
    decided = all(rows[best]["hi"] < r["lo"] for j, r in enumerate(rows) if j != best)
    return {"episodes_done": episodes_done, "points": rows,
            "leader": {key: rows[best][key] for key in points[0]}, "decided": decided}


def status(args, points, configs, seeds) -> int:
    """``--status``: a read-only look at the newest chunk checkpoint of a sweep that is
    still running or was stopped (the batched ``TrainState`` leaves as
    ``qjax.agents.checkpoint.save_chunk`` stores them); writes ``sweep_status.json``."""
    import jax
    import orbax.checkpoint as ocp

    from qjax.agents import init_batch

    state_dir = (args.out / "checkpoints" / "state").resolve()
    if not state_dir.is_dir():
        print(f"error: no chunk checkpoints in {state_dir}", file=sys.stderr)
        return 2
    mngr = ocp.CheckpointManager(state_dir,
                                 options=ocp.CheckpointManagerOptions(read_only=True))
    step = max(mngr.all_steps())
    arrays = mngr.restore(step, args=ocp.args.Composite(
        arrays=ocp.args.StandardRestore()))["arrays"]
    leaves, treedef = jax.tree.flatten(init_batch(configs, seeds))
    state = jax.tree.unflatten(treedef, [np.asarray(arrays[f"leaf_{i:04d}"])
                                         for i in range(len(leaves))])
    rec = bounds_so_far(points, args.seeds, np.asarray(state.solved_episode),
                        int(np.max(np.asarray(state.episode))), args.episodes)
    rec = {"model": args.model, "grid": args.grid, "seeds": args.seeds,
           "episodes": args.episodes, **rec}
    (args.out / "sweep_status.json").write_text(json.dumps(rec, indent=1))
    for r in rec["points"]:
        print({k: r[k] for k in args.grid}, f"solved {r['n_solved']}/{r['n']}, mean "
              f"episodes (unsolved at cap) in [{r['lo']:.1f}, {r['hi']:.1f}]")
    print(f"after {rec['episodes_done']} episodes: leader {rec['leader']}, decided: "
          f"{rec['decided']}; wrote {args.out / 'sweep_status.json'}")
    return 0


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m experiments.sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True, choices=MODEL_NAMES)
    p.add_argument("--seeds", type=_cli.seeds, required=True,
                   help="N (seeds 0..N-1) or a comma list")
    p.add_argument("--episodes", type=_cli.positive_int("--episodes"), default=1500,
                   help="episode cap (default 1500)")
    p.add_argument("--grid", type=parse_grid, action="append", required=True,
                   metavar="KEY=V1,V2,...", help="one grid axis; repeat for more axes")
    _cli.add_env_flags(p)
    p.add_argument("--shots", type=_cli.positive_int("--shots"), default=1024,
                   help="shots per circuit for hybrid_ps (default 1024)")
    p.add_argument("--ansatz", type=_cli.ansatz, default="paper",
                   help="the hybrid models' circuit: a preset or NAME:N for N qubits "
                        "(qjax.models.ansatz; default paper)")
    p.add_argument("--chunk", type=_cli.positive_int("--chunk"), default=25,
                   help="episodes per jitted chunk / checkpoint (default 25)")
    p.add_argument("--threads", type=_cli.positive_int("--threads"), default=None,
                   help="threads the batch trains on, in shares of its agents (bit for bit "
                        "one thread's training; default: every usable core)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--resume", action="store_true", help="continue from --out/checkpoints")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--status", action="store_true",
                   help="only report where the sweep in --out stands (sweep_status.json)")
    args = p.parse_args(argv)
    keys = [k for k, _ in args.grid]
    if len(set(keys)) != len(keys):
        p.error(f"--grid keys repeated: {keys}")
    args.grid = dict(args.grid)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        base = TrainConfig(model=args.model, episodes=args.episodes, shots=args.shots,
                           ansatz=args.ansatz,
                           frequency_hz=paper_frequency(args.frequency),
                           episode_seconds=args.episode_seconds)
        points, configs, seeds = build_batch(base, args.grid, args.seeds)
        check_run_dir(args.out / "checkpoints", configs, seeds)
        validate.writable_dir(args.out, "--out")  # last: a refused flag creates nothing
    except (ValueError, TypeError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.status:
        return status(args, points, configs, seeds)
    t0 = time.perf_counter()
    res = train_batch(configs, seeds, out_dir=args.out / "checkpoints", resume=args.resume,
                      progress=not args.no_progress, chunk_episodes=args.chunk,
                      desc=f"sweep {args.model} ({len(configs)} agents)",
                      rollout_threads=args.threads or usable_cores())
    wall = time.perf_counter() - t0
    last100 = last_mean_return(res.returns)
    record = summarize(points, args.seeds, res.solved_episode, last100, args.episodes,
                       args.grid)
    write_outputs(args.out, args, points, res.solved_episode, last100, record, base, wall)
    write_diagnostics(args.out / "diagnostics.npz", args.grid, points, args.seeds, res,
                      base)
    best = record["best_summary"]
    print(f"[sweep {args.model}] {len(configs)} agents, {res.episodes_run} episodes, "
          f"{wall:.0f} s; best {record['best']} (mean episodes capped "
          f"{best['mean_capped']:.1f}, solved {best['n_solved']}/{best['n']}); on edge: "
          f"{record['best_on_edge']}; wrote {args.out}")
    return 0


def write_outputs(out: Path, args, points, solved_episode, last100, record, base, wall):
    out.mkdir(parents=True, exist_ok=True)
    keys = list(args.grid)
    k = len(args.seeds)
    with open(out / "sweep.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys + ["seed", "solved_episode", "last100_mean_return"])
        for j, p in enumerate(points):
            for i, s in enumerate(args.seeds):
                a = j * k + i
                w.writerow([p[key] for key in keys]
                           + [s, int(solved_episode[a]), f"{last100[a]:.2f}"])
    payload = {"model": args.model, "grid": args.grid, "seeds": args.seeds,
               "episodes": args.episodes, "base_config": base.to_dict(),
               # this invocation's; a resumed run's earlier invocations are not included
               "wall_time_s": wall, "resumed": bool(args.resume), **record}
    (out / "sweep.json").write_text(json.dumps(payload, indent=1))
    plot_sweep(out / "sweep.png", args.model, args.grid, record["points"], args.episodes)


#: PQC outputs ``z`` at which a hybrid actor's final head is evaluated (its whole range).
HEAD_Z = np.linspace(-1.0, 1.0, 41)


def final_head(config: TrainConfig, actor_params) -> dict:
    """A paper-ansatz hybrid actor's final head over the PQC's whole output range, per agent
    (``actor_params`` batched, agent axis leading): ``final_logit_gap`` ``(agents, z)``, the
    logit of action 1 minus that of action 0 at each :data:`HEAD_Z`, and
    ``final_live_units`` ``(agents,)``, the hidden ReLU units active for some ``z`` in
    [-1, 1]. ``{}`` for the classical model and other circuits (no scalar head)."""
    if config.model == "classical" or config.ansatz != "paper":
        return {}
    import jax

    actor, _ = config.make_models()
    z = np.asarray(HEAD_Z, np.float32)

    def one(p):
        logits = actor.apply(p, z, method="head")
        h = actor.apply(p, method="head_arrays")
        slope = h["hidden_kernel"].sum(0)  # a unit is live iff max(±slope + bias) > 0
        live = (abs(slope) + h["hidden_bias"] > 0).sum()
        return logits[:, 1] - logits[:, 0], live

    gap, live = jax.vmap(one)(actor_params)
    return {"final_logit_gap": np.asarray(gap, np.float32),
            "final_live_units": np.asarray(live, np.int64), "head_z": z}


def write_diagnostics(path: Path, grid: dict, points, seeds, res, config: TrainConfig) -> None:
    """The per-agent, per-episode returns and collapse diagnostics
    (:class:`qjax.agents.train.CollapseDiagnostics`; NaN after an agent's solve episode and
    for episodes played before a resume) as one ``.npz`` of plain arrays: ``returns``,
    ``entropy``, ``max_abs_logit``, ``theta``, ``head_norm`` ``(agents, episodes)``,
    ``solved_episode`` and ``seed`` ``(agents,)``, one ``(agents,)`` column per grid key
    (``grid_KEY``; agent order as ``sweep.csv``) and, for a hybrid, the final actor's head
    (:func:`final_head`; a solved agent's final parameters are those of its solve episode).
    """
    k = len(seeds)
    cols = {key: np.asarray([p[key] for p in points for _ in range(k)], dtype=float)
            for key in grid}
    diag = res.diagnostics._asdict() if res.diagnostics is not None else {}
    np.savez_compressed(path, returns=np.asarray(res.returns, np.float32),
                        solved_episode=np.asarray(res.solved_episode, np.int64),
                        seed=np.asarray([s for _ in points for s in seeds], np.int64),
                        **{name: np.asarray(a, np.float32) for name, a in diag.items()},
                        **{f"grid_{key}": v for key, v in cols.items()},
                        **final_head(config, res.actor_params))


def plot_sweep(path: Path, model: str, grid: dict, rows: list[dict], cap: int) -> None:
    """Per key (marginal over the other keys): episodes-to-solve (mean ± std over solved
    agents, and the mean with unsolved at the cap) and the solved fraction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(grid)
    fig, axes = plt.subplots(2, len(keys), figsize=(4.5 * len(keys), 6), squeeze=False,
                             sharex="col")
    for c, key in enumerate(keys):
        vals = sorted(grid[key])
        solved, capped, frac = [], [], []
        for v in vals:
            se = np.concatenate([r["solved_episode"] for r in rows if r[key] == v])
            s = solve_summary(se, cap)
            solved.append((s["mean"], s["std"]))
            capped.append(s["mean_capped"])
            frac.append(s["solved_fraction"])
        x = np.asarray(vals, dtype=float)
        ax = axes[0, c]
        ax.errorbar(x, [m for m, _ in solved], yerr=[sd for _, sd in solved], fmt="o-",
                    capsize=3, label="mean ± std over solved")
        ax.plot(x, capped, "s--", color="k", label=f"mean, unsolved at {cap}")
        ax.set_ylabel("episodes to solve")
        ax.set_title(f"{model}: {key}", fontsize=9)
        ax.legend(fontsize=7)
        axes[1, c].plot(x, frac, "o-", color="tab:green")
        axes[1, c].set_ylim(-0.05, 1.05)
        axes[1, c].set_ylabel("solved fraction")
        axes[1, c].set_xlabel(key)
        if x.min() > 0 and x.max() / x.min() >= 10:
            ax.set_xscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
