"""brax's own PPO on brax's ``inverted_pendulum`` (MuJoCo physics through MJX): qjax's hybrid
PQC policy and critic (``network_factory=make_hybrid_ppo_networks``) beside brax's default MLP.

    python -m experiments.brax_pendulum --seeds 5 --timesteps 20000 --out runs/brax_pendulum

Writes ``curves.json`` (every finished run's evaluation curve, rewritten after each run, so
an interrupted study resumes where it stopped), ``curves.csv`` and ``returns.png`` (mean and
standard deviation of the evaluation return over seeds). Needs ``pip install 'qjax[brax]'``.
The PPO hyperparameters are brax's published ``inverted_pendulum`` settings scaled down to a
CPU budget (fewer environments and steps); both networks get the same ones.
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import time

from experiments._cli import positive_int, seeds

NETWORKS = ("mlp", "hybrid")


def ppo_kwargs(timesteps: int) -> dict:
    """brax's inverted_pendulum PPO settings (its training colab), at ``num_envs=32``."""
    return {"num_timesteps": timesteps, "num_evals": 5, "reward_scaling": 10,
            "episode_length": 200, "normalize_observations": True, "action_repeat": 1,
            "unroll_length": 5, "num_minibatches": 8, "num_updates_per_batch": 4,
            "discounting": 0.97, "learning_rate": 3e-4, "entropy_cost": 1e-2, "num_envs": 32,
            "batch_size": 32, "num_eval_envs": 16}


def run_one(env, network: str, seed: int, timesteps: int) -> list[tuple[int, float]]:
    """One brax PPO run; its evaluation curve ``[(env steps, mean episode return)]``."""
    from brax.training.agents.ppo import train as ppo

    from qjax.interop.brax_networks import make_hybrid_ppo_networks

    curve: list[tuple[int, float]] = []
    extra = {"network_factory": make_hybrid_ppo_networks} if network == "hybrid" else {}
    ppo.train(env, seed=seed, **ppo_kwargs(timesteps), **extra,
              progress_fn=lambda step, m: curve.append((int(step),
                                                        float(m["eval/episode_reward"]))))
    return curve


def plot(runs: dict, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6, 4))
    for network, label in (("mlp", "brax default MLP"), ("hybrid", "qjax hybrid PQC")):
        curves = [c for key, c in runs.items() if key.startswith(network + "/")]
        if not curves:
            continue
        steps = np.array([s for s, _ in curves[0]])
        r = np.array([[v for _, v in c] for c in curves])
        mean, std = r.mean(0), r.std(0)
        ax.plot(steps, mean, marker="o", label=f"{label} ({len(curves)} seeds)")
        ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (200-step episodes)")
    ax.set_title("brax PPO on inverted_pendulum (MJX)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=seeds, default=list(range(5)))
    parser.add_argument("--timesteps", type=positive_int("--timesteps"), default=20_000)
    parser.add_argument("--networks", default="mlp,hybrid",
                        help="comma list of: " + ", ".join(NETWORKS))
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/brax_pendulum"))
    parser.add_argument("--plot-only", action="store_true", help="redraw from curves.json")
    args = parser.parse_args(argv)
    networks = [n.strip() for n in args.networks.split(",") if n.strip()]
    if not networks or any(n not in NETWORKS for n in networks):
        parser.error(f"--networks takes a comma list of {', '.join(NETWORKS)}, "
                     f"got {args.networks!r}")
    args.out.mkdir(parents=True, exist_ok=True)
    store = args.out / "curves.json"
    runs = json.loads(store.read_text()) if store.exists() else {}
    if not args.plot_only:
        from brax import envs

        env = envs.get_environment("inverted_pendulum", backend="mjx")
        for seed in args.seeds:
            for network in networks:
                key = f"{network}/{seed}"
                if key in runs:
                    continue
                t0 = time.time()
                runs[key] = run_one(env, network, seed, args.timesteps)
                store.write_text(json.dumps(runs, indent=1))
                print(f"[{key}] final return {runs[key][-1][1]:.1f}, {time.time() - t0:.0f} s",
                      flush=True)
    with open(args.out / "curves.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["network", "seed", "env_steps", "eval_return"])
        for key, curve in sorted(runs.items()):
            network, seed = key.split("/")
            w.writerows([network, seed, s, v] for s, v in curve)
    plot(runs, args.out / "returns.png")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
