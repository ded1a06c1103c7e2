"""How learning speed scales with the circuit: the ansatz presets trained side by side.

    python -m experiments.ansatz_scaling [--seeds 50] [--episodes 1500] [--ansatze paper,reupload,hsiao,skolik]
                                         [--models hybrid_exact,hybrid_ps] [--out runs/ansatz_scaling]

For each preset of ``qjax.models.ANSATZ_NAMES`` and model (exact expectation, and finite
shots with parameter-shift gradients where the preset reads one output), trains the
ensemble with the hybrid model's tuned hyperparameters of ``experiments.ensemble`` and
writes ``summary.json``, ``summary.md`` (qubits, trainable circuit parameters, solved
fraction, episodes-to-solve mean and standard error) and ``episodes_to_solve.png``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from experiments import _cli
from experiments.ensemble import TUNED, TUNED_FOR
from qjax.agents import TrainConfig, train
from qjax.env import paper_frequency
from qjax.models import ANSATZ_NAMES, make_ansatz


def _names(kind, valid):
    def parse(text):
        names = [n for n in text.split(",") if n]
        bad = [n for n in names if n not in valid]
        if bad or not names:
            raise argparse.ArgumentTypeError(f"unknown {kind} {bad}; valid: {', '.join(valid)}")
        return names
    return parse


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m experiments.ansatz_scaling",
                                description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=_cli.seeds, default=list(range(50)))
    p.add_argument("--episodes", type=_cli.positive_int("--episodes"), default=1500)
    p.add_argument("--ansatze", type=_names("ansatz", ANSATZ_NAMES), default=list(ANSATZ_NAMES))
    p.add_argument("--models", type=_names("model", ("hybrid_exact", "hybrid_ps")),
                   default=["hybrid_exact", "hybrid_ps"])
    p.add_argument("--shots", type=_cli.positive_int("--shots"), default=1024)
    p.add_argument("--out", type=Path, default=Path("runs/ansatz_scaling"))
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def _info(name):
    a = make_ansatz(name)
    if a is None:  # the paper's circuit: 3 encodings, one trainable angle
        return {"qubits": 1, "outputs": 1, "circuit_parameters": 1}
    return {"qubits": a.circuit.n_qubits, "outputs": a.n_outputs,
            "circuit_parameters": a.n_parameters}


def run(args) -> list[dict]:
    rows = []
    for name in args.ansatze:
        info = _info(name)
        for model in args.models:
            if model == "hybrid_ps" and info["outputs"] != 1:
                continue  # the trainer's shot path keeps one output per step
            cfg = TrainConfig(model=model, ansatz=name, episodes=args.episodes,
                              shots=args.shots, frequency_hz=paper_frequency(50.0),
                              **TUNED[TUNED_FOR[model]])
            res = train(cfg, args.seeds,
                              progress=not args.no_progress, desc=f"{name} {model}")
            se = np.asarray(res.solved_episode)
            solved = se[se > 0]
            rows.append({"ansatz": name, "model": model, **info, "seeds": len(se),
                         "solved": int(solved.size),
                         "episodes_to_solve_mean": float(solved.mean()) if solved.size else None,
                         "episodes_to_solve_sem": (float(solved.std(ddof=1) / math.sqrt(
                             solved.size)) if solved.size > 1 else None),
                         "solved_episode": se.tolist(), "wall_s": res.wall_time_s})
            print(f"[{name} {model}] solved {solved.size}/{len(se)}, "
                  f"mean {rows[-1]['episodes_to_solve_mean']}", flush=True)
    return rows


def write(rows, out: Path, episodes: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps({"episodes": episodes, "rows": rows},
                                                 indent=1))
    lines = ["| ansatz | model | qubits | circuit params | solved | episodes to solve |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        m, s = r["episodes_to_solve_mean"], r["episodes_to_solve_sem"]
        ets = "-" if m is None else (f"{m:.0f}" + ("" if s is None else f" ± {s:.0f}"))
        lines.append(f"| {r['ansatz']} | {r['model']} | {r['qubits']} | "
                     f"{r['circuit_parameters']} | {r['solved']}/{r['seeds']} | {ets} |")
    (out / "summary.md").write_text(f"Episode cap {episodes}; mean ± standard error over "
                                    "the solved seeds.\n\n" + "\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i, r in enumerate(rows):
        se = np.asarray(r["solved_episode"], float)
        y = np.where(se > 0, se, episodes)
        ax.scatter(np.full(y.shape, i) + (np.linspace(-0.15, 0.15, y.size) if y.size > 1 else 0.0), y, s=8,
                   c=np.where(se > 0, "C0", "C3"))
    ax.set_xticks(range(len(rows)), [f"{r['ansatz']}\n{r['model'].split('_')[1]}"
                                     for r in rows], fontsize=8)
    ax.set_xlim(-0.5, len(rows) - 0.5)
    ax.set_ylabel("episodes to solve (red: unsolved at cap)")
    fig.tight_layout()
    fig.savefig(out / "episodes_to_solve.png", dpi=120)
    print(f"wrote {out / 'summary.md'} and {out / 'episodes_to_solve.png'}")


def main(argv=None):
    args = parse_args(argv)
    rows = run(args)
    write(rows, args.out, args.episodes)
    print((args.out / "summary.md").read_text())


if __name__ == "__main__":
    main()
