"""The paper's training-inference transfer study (its Figures 6-7): duration matrices.

    python -m experiments.transfer_matrix                      # the paper's set-up
    python -m experiments.transfer_matrix --mitigate           # + readout mitigation maps
    python -m experiments.transfer_matrix --recipe tuned       # agents that solve more often
    python -m experiments.transfer_matrix --train-backend exact  # trained on exact <Z>
    python -m experiments.transfer_matrix --seeds 2 --episodes 20 --frequencies 50 100 \\
        --shots 128 1024 --eval-episodes 2 --out /tmp/tm      # a tiny run

1. TRAIN (or load): ``--seeds`` hybrid agents per f_train in ``--frequencies``, recipe
   ``--recipe`` (``paper``: 500 episodes, Adam lr 0.05) on ``--train-backend`` (``shots``:
   parameter shift with ``--train-shots`` noiseless shots, default 4096; ``exact``: the
   exact expectation value with autodiff gradients). Checkpoints per agent under
   ``<run>/train/f<f>Hz/`` with ``<run>`` = ``<out>/<recipe>`` (shots) or
   ``<out>/<recipe>_exact``; a rerun with them present does not train again.
2. INFER: every agent at every f_inf and shot count on the ``--noise`` model, no updates,
   ``--eval-episodes`` episodes each, one vmapped batch per f_inf (``qjax.transfer``).
3. WRITE into ``<run>/<noise>/``: ``transfer.json``, ``durations.csv``,
   ``table_<mode>_<N>shots.csv``, ``heatmap_<mode>_<N>shots.png``, ``heatmaps_<mode>.png``
   (mode ``unmitigated``; with ``--mitigate`` also ``mitigated`` and ``difference``),
   ``training.json`` and ``training_curves.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from experiments import _cli
from qjax import validate
from qjax.env import PAPER_FREQUENCIES_HZ, frequency_label, paper_frequency
from qjax.quantum.noise import FAKE_ADONIS_QUBITS, NOISE_PRESETS
from qjax.transfer import (
    MAX_SHOTS,
    PAPER_SHOTS,
    RECIPES,
    TRAIN_BACKENDS,
    TransferResult,
    check_frequencies,
    check_shot_counts,
    deployment_noise,
    full_episode_seconds,
    recipe_config,
    run_transfer,
    train_or_load,
)
from qjax.validate import INT32_MAX, SEED_MAX

DEFAULT_FREQUENCIES = [frequency_label(f) for f in PAPER_FREQUENCIES_HZ]


def _fmt(mean, std) -> str:
    return f"{mean:.2f} ± {std:.2f}"


def plot_matrix(ax, mean: np.ndarray, std: np.ndarray, *, row_labels, col_labels,
                title: str, vmax: float = 10.0, diverging: bool = False):
    """One heatmap in the paper's style: rows f_train, columns f_inf, cells ``mean ± std``.

    Returns the image (for a colorbar).
    """
    if diverging:
        lim = max(float(np.max(np.abs(mean))), 1e-9)
        im = ax.imshow(mean, cmap="RdBu", vmin=-lim, vmax=lim, origin="upper")
    else:
        im = ax.imshow(mean, cmap="viridis", vmin=0.0, vmax=vmax, origin="upper")
    for r in range(mean.shape[0]):
        for c in range(mean.shape[1]):
            v = mean[r, c]
            if diverging:
                color = "white" if abs(v) > 0.6 * lim else "black"
                text = f"{v:+.2f}\n± {std[r, c]:.2f}"
            else:
                color = "black" if v > 0.6 * vmax else "white"
                text = f"{v:.2f}\n± {std[r, c]:.2f}"
            ax.text(c, r, text, ha="center", va="center", color=color, fontsize=8)
    ax.set_xticks(range(len(col_labels)), col_labels)
    ax.set_yticks(range(len(row_labels)), row_labels)
    ax.set_xlabel("inference frequency f_inf (Hz)")
    ax.set_ylabel("training frequency f_train (Hz)")
    ax.set_title(title, fontsize=10)
    return im


def _write_table_csv(path: Path, mean, std, rows, cols):
    lines = ["f_train_hz \\ f_inf_hz," + ",".join(cols)]
    for r, lab in enumerate(rows):
        lines.append(lab + "," + ",".join(_fmt(mean[r, c], std[r, c])
                                          for c in range(len(cols))))
    path.write_text("\n".join(lines) + "\n")


def write_outputs(result: TransferResult, out_dir, *, title: str = "",
                  extra: dict | None = None) -> dict[str, list[Path]]:
    """Write tables (CSV, JSON) and heatmaps (PNG) of ``result`` into ``out_dir``.

    Files: ``transfer.json`` (everything), ``durations.csv`` (long format, one row per
    cell), ``durations.npz`` (every episode's duration with its agent's f_train and seed),
    per shot count and mode ``table_<mode>_<N>shots.csv`` (the 5 x 5 ``mean ± std``)
    and ``heatmap_<mode>_<N>shots.png``, ``heatmaps_<mode>.png`` (all shot counts); with
    mitigation also ``heatmap_difference_<N>shots.png`` / ``heatmaps_difference.png``
    (mitigated - unmitigated; the std shown is that of the paired per-episode difference).

    Returns:
        ``{"csv": [...], "json": [...], "npz": [...], "png": [...]}``.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = [frequency_label(f) for f in result.train_frequencies_hz]
    cols = [frequency_label(f) for f in result.inference_frequencies_hz]
    files = {"csv": [], "json": [], "png": []}
    noise_name = result.noise.get("preset", "noise")
    if result.noise.get("qubit"):
        noise_name += f" {result.noise['qubit']}"

    data = result.to_json()
    if extra:
        data.update(extra)
    p = out / "transfer.json"
    p.write_text(json.dumps(data, indent=2))
    files["json"].append(p)

    p = out / "durations.npz"
    np.savez_compressed(p, durations_s=result.durations_s,
                        train_frequency_hz=result.train_frequency_hz, seeds=result.seeds,
                        inference_frequencies_hz=np.asarray(result.inference_frequencies_hz),
                        shots=np.asarray(result.shots),
                        mitigate_modes=np.asarray(result.mitigate_modes))
    files["npz"] = [p]

    long = [("mode,shots,f_train_hz,f_inf_hz,mean_s,std_s,std_of_agent_means_s,"
            "full_fraction,n")]
    cells = {m: result.cells(m) for m in result.mitigate_modes}
    for m, c in cells.items():
        mode = "mitigated" if m else "unmitigated"
        for s, n in enumerate(result.shots):
            for r, fr in enumerate(rows):
                for k, fc in enumerate(cols):
                    long.append(f"{mode},{n},{fr},{fc},{c['mean'][s, r, k]:.4f},"
                                f"{c['std'][s, r, k]:.4f},"
                                f"{c['std_of_agent_means'][s, r, k]:.4f},"
                                f"{c['full_fraction'][s, r, k]:.3f},{int(c['n'][s, r, k])}")
    p = out / "durations.csv"
    p.write_text("\n".join(long) + "\n")
    files["csv"].append(p)

    def grid(n_panels):
        ncol = min(2, n_panels)
        nrow = math.ceil(n_panels / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(6.4 * ncol, 5.2 * nrow), squeeze=False,
                                 layout="constrained")
        for ax in axes.flat[n_panels:]:
            ax.axis("off")
        return fig, axes.flat

    def panels(mean, std, mode_title, stem, diverging=False):
        for s, n in enumerate(result.shots):
            fig, ax = plt.subplots(figsize=(6.4, 5.2), layout="constrained")
            im = plot_matrix(ax, mean[s], std[s], row_labels=rows, col_labels=cols,
                             title=f"{title}{noise_name}, {n} shots, {mode_title}",
                             vmax=result.episode_seconds, diverging=diverging)
            fig.colorbar(im, ax=ax, label="Δ duration (s)" if diverging else "duration (s)")
            p = out / f"heatmap_{stem}_{n}shots.png"
            fig.savefig(p, dpi=120)
            plt.close(fig)
            files["png"].append(p)
        fig, axes = grid(len(result.shots))
        for s, (n, ax) in enumerate(zip(result.shots, axes)):
            im = plot_matrix(ax, mean[s], std[s], row_labels=rows, col_labels=cols,
                             title=f"{n} shots", vmax=result.episode_seconds,
                             diverging=diverging)
            fig.colorbar(im, ax=ax, label="Δ duration (s)" if diverging else "duration (s)")
        fig.suptitle(f"{title}{noise_name}: mean balancing duration ± std, {mode_title}")
        p = out / f"heatmaps_{stem}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files["png"].append(p)

    for m, c in cells.items():
        mode = "mitigated" if m else "unmitigated"
        for s, n in enumerate(result.shots):
            p = out / f"table_{mode}_{n}shots.csv"
            _write_table_csv(p, c["mean"][s], c["std"][s], rows, cols)
            files["csv"].append(p)
        panels(c["mean"], c["std"], "readout mitigation" if m else "no mitigation", mode)

    if len(result.mitigate_modes) == 2:
        dc = result.difference_cells()
        dm, ds = dc["mean"], dc["std"]
        for s, n in enumerate(result.shots):
            p = out / f"table_difference_{n}shots.csv"
            _write_table_csv(p, dm[s], ds[s], rows, cols)
            files["csv"].append(p)
        panels(dm, ds, "mitigated − unmitigated", "difference", diverging=True)
    return files


def noise_from_cli(name: str, qubit: str | None, ansatz: str = "paper") -> tuple:
    """``(noise, info)`` for ``--noise``/``--qubit`` and the ``--ansatz`` deployed on it
    (:func:`qjax.transfer.deployment_noise`; errors list the valid values)."""
    if name not in NOISE_PRESETS:
        raise ValueError(f"unknown noise preset {name!r}; valid presets: "
                         f"{', '.join(NOISE_PRESETS)}")
    return deployment_noise(ansatz, name, qubit)


# ------------------------------------------------------------------ markdown summaries

def train_backend_of(data: dict) -> str:
    """The training backend a ``transfer.json`` records (``exact`` for ``hybrid_exact``)."""
    model = data.get("train_config", {}).get("model", "hybrid_ps")
    return "exact" if model == "hybrid_exact" else "shots"


def _md_matrix(cell: dict, rows, cols) -> str:
    lines = ["| f_train \\ f_inf | " + " | ".join(cols) + " |",
             "|---|" + "---|" * len(cols)]
    for r, lab in enumerate(rows):
        lines.append(f"| **{lab}** | " + " | ".join(
            _fmt(cell["mean"][r][c], cell["std"][r][c]) for c in range(len(cols))) + " |")
    return "\n".join(lines)


def _md_training(training: dict) -> str:
    lines = [("| f_train (Hz) | mean return, last 50 episodes | max (10 f) | solved | "
             "per agent |"), "|---|---|---|---|---|"]
    for lab, sm in training["summary"].items():
        per = ", ".join(f"{v:.0f}" for v in sm["per_agent_return_last50"])
        lines.append(f"| {lab} | {sm['mean_return_last50']:.1f} | {sm['max_return']:.0f} | "
                     f"{sm['n_solved']}/{len(sm['solved_episode'])} | {per} |")
    return "\n".join(lines)


def _learned_rank(training: dict, durations) -> str:
    """f_train ranked by the mean duration of the agents that learned (last-50 training
    return >= half the maximum), unmitigated, over every cell; with their count."""
    d, ft = np.asarray(durations["durations_s"]), np.asarray(durations["train_frequency_hz"])
    mode = list(np.asarray(durations["mitigate_modes"])).index(False)
    found = []
    for lab, sm in training["summary"].items():
        f = paper_frequency(lab)
        rows = d[np.isclose(ft, f), :, mode]  # (agents of this f_train, F, S, E)
        ok = np.asarray(sm["per_agent_return_last50"]) >= 0.5 * sm["max_return"]
        if ok.any():
            found.append((float(rows[ok].mean()), lab, int(ok.sum()), len(ok)))
    found.sort(key=lambda x: -x[0])
    return ", ".join(f"{lab} ({m:.2f} s, {k}/{n} agents)" for m, lab, k, n in found) or "none"


def _claims(data: dict, training: dict | None = None, durations=None) -> dict[str, str]:
    """This run's numbers for the paper's two claims about f_train (unmitigated cells).

    With ``durations`` (``durations.npz``) a full episode is one that reached the step cap
    (:func:`qjax.transfer.full_episode_seconds`); without, the stored ``full_fraction``.
    """
    rows = data["labels"]["f_train"]
    mats = data["matrices"]["unmitigated"]
    mean = np.mean([np.asarray(m["mean"]) for m in mats.values()], axis=0)  # (F_train, F_inf)
    n_full, n_all = np.zeros(len(rows)), np.zeros(len(rows))
    if durations is not None:
        d, ft = np.asarray(durations["durations_s"]), np.asarray(durations["train_frequency_hz"])
        mode = list(np.asarray(durations["mitigate_modes"])).index(False)
        cap = full_episode_seconds(np.asarray(durations["inference_frequencies_hz"]),
                                   data["episode_seconds"])
        for j, lab in enumerate(rows):
            x = d[np.isclose(ft, paper_frequency(lab)), :, mode]  # (a, F_inf, S, E)
            n_full[j] = np.sum(x >= cap[None, :, None, None] - 1e-6)
            n_all[j] = x.size
    else:
        for j in range(len(rows)):
            n_full[j] = sum(float(np.sum(np.asarray(m["full_fraction"][j]) * np.asarray(m["n"][j])))
                            for m in mats.values())
            n_all[j] = sum(float(np.sum(m["n"][j])) for m in mats.values())
    frac = n_full / n_all
    by_mean = np.argsort(-mean.mean(1), kind="stable")
    by_full = np.argsort(-frac, kind="stable")
    out = {
        "rank_learned": (_learned_rank(training, durations) if durations is not None
                         else "(durations.npz not given)"),
        "rank_mean": ", ".join(f"{rows[j]} ({mean[j].mean():.2f} s)" for j in by_mean),
        "rank_full": ", ".join(f"{rows[j]} ({100 * frac[j]:.0f} %)" for j in by_full),
    }
    if "20" in rows:
        j = rows.index("20")
        out["full_20"] = f"{round(n_full[j])} of {round(n_all[j])} ({100 * frac[j]:.0f} %)"
    else:
        out["full_20"] = "not trained at 20 Hz"
    return out


def claims_table(runs: dict[str, tuple]) -> str:
    """The paper's claims about the training frequency beside each run's numbers.

    Args:
        runs: ``{column title: (transfer.json, training.json contents, durations.npz or
            None)}``.
    """
    claims = {name: _claims(*r) for name, r in runs.items()}
    names = list(runs)
    lines = ["| the paper (§4, exact-backend training) | " + " | ".join(names) + " |",
             "|---|" + "---|" * len(names)]
    rows = [(("33 Hz-trained agents transfer most reliably: f_train ranked by mean duration "
             "over every f_inf × shots cell"), "rank_mean"),
            (("the same, ranked by the fraction of episodes that reach the step cap (10 s; "
              "9.99 s at 33 Hz)"), "rank_full"),
            (("the same, agents that learned only (last-50 training return at least half "
              "the maximum): mean duration"), "rank_learned"),
            (("agents trained at 20 Hz give no 10 s episode: episodes of 20 Hz agents that "
              "reach the cap, all cells"), "full_20")]
    for title, key in rows:
        lines.append(f"| {title} | " + " | ".join(claims[n][key] for n in names) + " |")
    return "\n".join(lines)


def markdown_blocks(data: dict, training: dict, durations=None) -> dict[str, str]:
    """The result tables of one run as named markdown blocks.

    Args:
        data: ``transfer.json`` contents; training: ``training.json`` contents;
        durations: ``durations.npz`` (``np.load``), for the claims of agents that learned.
    Returns:
        ``{"training": ..., "<mode>-<N>": ... per mode and shot count, "claims": ...}``.
    """
    rows, cols = data["labels"]["f_train"], data["labels"]["f_inf"]
    blocks = {"training": _md_training(training)}
    for mode, per_shots in data["matrices"].items():
        for n, cell in per_shots.items():
            blocks[f"{mode}-{n}"] = _md_matrix(cell, rows, cols)
    blocks["claims"] = claims_table({f"this run ({train_backend_of(data)} training)":
                                     (data, training, durations)})
    return blocks


def summary_markdown(data: dict, training: dict, figures: list[str], durations=None) -> str:
    """``summary.md`` of a run: its configuration, every table, the figures."""
    blocks = markdown_blocks(data, training, durations)
    tc = data["train_config"]
    backend = train_backend_of(data)
    pqc = f"{tc['shots']} noiseless shots, parameter shift" if backend == "shots" \
        else "exact <Z>, autodiff"
    noise = data["noise"].get("preset", "ideal") + (f" {data['noise']['qubit']}"
                                                    if data["noise"].get("qubit") else "")
    n_agents = ", ".join(f"{k} Hz: {v}" for k, v in data["agents_per_f_train"].items())
    out = [f"# Transfer matrix: recipe {data['recipe']}, {backend} training, {noise}", "",
           (f"Training: {tc['episodes']} episodes, {pqc}, Adam lr {tc['actor_lr']:g}. Agents "
           f"per f_train: {n_agents}. Inference: {data['evaluation_episodes_per_agent']} "
           "episodes per (agent, f_inf, shots), actions "
           f"{'arg-max' if data.get('greedy') else 'sampled'}. Cells: {data['stat']}."), "",
           "## Training", "", blocks.pop("training"), "",
           "## Against the paper", "", blocks.pop("claims"), ""]
    for key, table in blocks.items():
        mode, n = key.rsplit("-", 1)
        out += [f"## {mode}, {n} shots (rows f_train, columns f_inf, Hz)", "", table, ""]
    out += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    return "\n".join(out)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m experiments.transfer_matrix",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ansatz", type=_cli.ansatz, default="paper",
                   help="the hybrid models' circuit: paper (default), reupload, hsiao, skolik, "
                        "or NAME:N for N qubits (qjax.models.ansatz)")
    p.add_argument("--recipe", choices=RECIPES, default="paper",
                   help="training recipe (default paper; see docs/transfer_matrix.md)")
    p.add_argument("--seeds", type=_cli.seeds, default=list(range(10)),
                   help="agents per f_train: N (seeds 0..N-1) or a comma list (default 10)")
    p.add_argument("--episodes", type=_cli.positive_int("--episodes", hi=INT32_MAX), default=None,
                   help="training episodes per agent (default: the recipe's, paper 500)")
    p.add_argument("--train-shots", type=_cli.positive_int("--train-shots", hi=MAX_SHOTS),
                   default=None,
                   help=f"shots per circuit in training (default 4096, at most {MAX_SHOTS})")
    p.add_argument("--train-backend", choices=TRAIN_BACKENDS, default="shots",
                   help="PQC backend in training: shots (parameter shift with --train-shots, "
                        "the default) or exact (exact <Z>, autodiff)")
    p.add_argument("--frequencies", nargs="+", default=DEFAULT_FREQUENCIES,
                   help="f_train and f_inf in Hz (default 20 25 33 50 100; 33 = 100/3)")
    p.add_argument("--train-frequencies", nargs="+", default=None,
                   help="f_train only (default: --frequencies)")
    p.add_argument("--inference-frequencies", nargs="+", default=None,
                   help="f_inf only (default: --frequencies)")
    p.add_argument("--shots", nargs="+", default=[str(s) for s in PAPER_SHOTS],
                   help="inference shots per circuit (default 128 256 512 1024)")
    p.add_argument("--eval-episodes", type=_cli.positive_int("--eval-episodes", hi=INT32_MAX),
                   default=10,
                   help="evaluation episodes per (agent, f_inf, shots) (default 10)")
    p.add_argument("--episode-seconds", type=_cli.positive_float("--episode-seconds"), default=10.0,
                   help="simulated seconds of a full episode, training and inference "
                        "(default 10, the paper's)")
    p.add_argument("--noise", default="fake_adonis",
                   help=f"inference noise preset: {', '.join(NOISE_PRESETS)} "
                        "(default fake_adonis)")
    p.add_argument("--qubit", default=None,
                   help=f"fake_adonis qubit: {', '.join(FAKE_ADONIS_QUBITS)} (default QB3)")
    p.add_argument("--mitigate", action="store_true",
                   help="also run every episode with readout-error mitigation (same keys) "
                        "and write mitigated and difference maps")
    p.add_argument("--greedy", action="store_true",
                   help="arg-max actions at inference (default: sample from the policy)")
    p.add_argument("--seed", type=_cli.arg(validate.parse_int, "--seed", lo=0, hi=SEED_MAX), default=0,
                   help=f"root seed of the inference keys (0 to {SEED_MAX})")
    _cli.add_checkpoint_flag(p)
    p.add_argument("--out", type=Path, default=Path("runs/transfer_matrix"),
                   help="output root (default runs/transfer_matrix)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--jobs", type=_cli.positive_int("--jobs"), default=None,
                   help="f_train ensembles trained at once, each on its own thread (default: "
                        "the CPU cores; results are the same for any value)")
    return p.parse_args(argv)


# ------------------------------------------------------------------ checks of the flags
# Every limit checked before any training (qjax.validate's helpers; each refusal is one
# ValueError naming the flag and the limit).

#: Rough device memory of one training step of one agent and of one inference episode lane
#: (bytes), for the refusal of runs that cannot fit: the estimate errs high.
_TRAIN_STEP_BYTES = 1024
_INFER_LANE_BYTES = 4096


def _available_memory_bytes() -> int:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _memory_estimate_bytes(n_seeds: int, episodes: int, f_train, f_inf, n_shots: int,
                           n_modes: int, eval_episodes: int, episode_seconds: float) -> int:
    """Rough peak memory of the study: the largest training batch (each agent's returns
    and its longest episode's steps) or the largest inference batch (its episode lanes)
    plus the durations of every episode (float64)."""
    max_steps = max(round(episode_seconds * f) for f in (*f_train, *f_inf))
    train = n_seeds * (8 * episodes + _TRAIN_STEP_BYTES * max_steps)
    agents = n_seeds * len(f_train)
    lanes = agents * n_modes * n_shots * eval_episodes
    infer = lanes * _INFER_LANE_BYTES + 8 * lanes * len(f_inf)
    return max(train, infer)


def _validate(args):
    """Every bad input refused before any work (errors list the valid values or the limit).

    Returns:
        ``(f_train, f_inf, shots, noise, info, out)``; ``out`` is the checked output root.
    """
    t_ep = args.episode_seconds
    f_all = check_frequencies(args.frequencies, episode_seconds=t_ep)
    f_train = check_frequencies(args.train_frequencies, what="training frequency",
                                episode_seconds=t_ep) if args.train_frequencies else f_all
    f_inf = check_frequencies(args.inference_frequencies, what="inference frequency",
                              episode_seconds=t_ep) if args.inference_frequencies else f_all
    for f in (*f_train, *f_inf):
        if round(t_ep * f) > INT32_MAX:
            raise ValueError(f"--episode-seconds {t_ep:g} at {frequency_label(f)} Hz gives "
                             f"{round(t_ep * f)} steps, above the int32 step counter's "
                             f"{INT32_MAX}")
    validate.seed_list(args.seeds, name="--seeds")
    shots = check_shot_counts(args.shots)
    noise, info = noise_from_cli(args.noise, args.qubit, args.ansatz)
    cfg = None
    for f in f_train:  # the recipe's TrainConfig validates episodes / shots too
        cfg = recipe_config(args.recipe, f, episodes=args.episodes,
                            train_shots=args.train_shots, episode_seconds=t_ep,
                            train_backend=args.train_backend, ansatz=args.ansatz)
    need = _memory_estimate_bytes(len(args.seeds), cfg.episodes, f_train, f_inf, len(shots),
                                  2 if args.mitigate else 1, args.eval_episodes, t_ep)
    have = _available_memory_bytes()
    if need > have:
        raise ValueError(f"this run needs about {need / 2**30:.1f} GiB of memory, more than "
                         f"the {have / 2**30:.1f} GiB available: fewer --seeds, "
                         "--eval-episodes or shot counts")
    out = validate.writable_dir(args.out, "--out")
    return f_train, f_inf, shots, noise, info, out


def _noise_dirname(info: dict) -> str:
    name = info["preset"]
    if "qubit" in info:
        name += f"_{info['qubit']}"
    if "qubits" in info:
        name += "_" + "-".join(info["qubits"])
    return name


def _print_tables(result, mode_names):
    rows = [frequency_label(f) for f in result.train_frequencies_hz]
    cols = [frequency_label(f) for f in result.inference_frequencies_hz]
    for m in result.mitigate_modes:
        c = result.cells(m)
        for s, n in enumerate(result.shots):
            print(f"\n{mode_names[m]}, {n} shots: mean ± std balancing duration (s); "
                  "rows f_train, columns f_inf (Hz)")
            print("f_train\\f_inf " + "".join(f"{x:>14}" for x in cols))
            for r, lab in enumerate(rows):
                cells = "".join(f"{c['mean'][s, r, k]:>7.2f} ± {c['std'][s, r, k]:<4.2f}"
                                for k in range(len(cols)))
                print(f"{lab:>13} {cells}")


def _plot_training(out: Path, returns: dict, summary: dict, recipe: str,
                   episode_seconds: float, backend: str = "shots"):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for lab, r in returns.items():
        mr = summary[lab]["max_return"]
        frac = np.where(np.isnan(r), 1.0, r / mr)  # frozen (solved) agents stay at 10 s
        ax.plot(np.arange(1, r.shape[1] + 1), episode_seconds * frac.mean(0), label=f"{lab} Hz "
                f"({summary[lab]['n_solved']}/{r.shape[0]} solved)")
    ax.set_xlabel("training episode")
    ax.set_ylabel("mean episode duration (s) over seeds")
    ax.set_ylim(0, 1.05 * episode_seconds)
    pqc = "noiseless shots" if backend == "shots" else "exact <Z>"
    ax.set_title(f"training (recipe {recipe!r}, {pqc}): duration = return / f")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "training_curves.png", dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        f_train, f_inf, shots, noise, info, _ = _validate(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import jax

    from qjax.agents import CheckpointError

    t_all = time.perf_counter()
    root = args.out / ((args.recipe if args.train_backend == "shots"
                        else f"{args.recipe}_{args.train_backend}")
                       + ("" if args.ansatz == "paper" else "_" + args.ansatz.replace(":", "_q")))
    progress = not args.no_progress
    try:
        agents, summary, returns = train_or_load(
            args.recipe, f_train, args.seeds, root / "train", episodes=args.episodes,
            train_shots=args.train_shots, episode_seconds=args.episode_seconds,
            train_backend=args.train_backend, ansatz=args.ansatz, progress=progress,
            log=(lambda m: print(m, flush=True)) if progress else None, workers=args.jobs,
            checkpoint_every_s=args.checkpoint_every)
    except (ValueError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t_train = time.perf_counter() - t_all
    print(f"\ntraining (recipe {args.recipe!r}): mean return of the last 50 episodes vs the "
          "maximum 10 f; agents solved (100 consecutive 10 s episodes)")
    for lab, sm in summary.items():
        print(f"  f_train {lab:>3} Hz: {sm['mean_return_last50']:8.1f} / "
              f"{sm['max_return']:.0f}  solved {sm['n_solved']}/{len(args.seeds)}  "
              f"per agent {sm['per_agent_return_last50']}"
              + ("" if sm["trained_now"] else "  (loaded from checkpoints)"))
    print(f"training / loading wall time {t_train:.0f} s", flush=True)

    t0 = time.perf_counter()
    result = run_transfer(jax.random.key(args.seed), agents, inference_frequencies_hz=f_inf,
                          shots=shots, episodes=args.eval_episodes, noise=noise,
                          mitigate=args.mitigate, greedy=args.greedy, noise_info=info,
                          episode_seconds=args.episode_seconds, progress=progress)
    t_inf = time.perf_counter() - t0
    out = root / (_noise_dirname(info) + ("_greedy" if args.greedy else ""))
    cfg = recipe_config(args.recipe, f_train[0], episodes=args.episodes,
                        train_shots=args.train_shots, episode_seconds=args.episode_seconds,
                        train_backend=args.train_backend, ansatz=args.ansatz).to_dict()
    cfg.pop("frequency_hz")
    extra = {"recipe": args.recipe, "train_backend": args.train_backend, "ansatz": args.ansatz,
             "train_config": cfg, "seeds": args.seeds,
             "greedy": args.greedy, "inference_seed": args.seed,
             "wall_time_s": {"train_or_load": round(t_train, 1), "inference": round(t_inf, 1),
                             "per_f_inf": result.wall_time_s}}
    title = f"recipe {args.recipe}" + (", exact training" if args.train_backend == "exact"
                                       else "")
    files = write_outputs(result, out, title=f"{title}: ", extra=extra)
    (out / "training.json").write_text(json.dumps(
        {"recipe": args.recipe, "summary": summary,
         "returns": {k: np.round(v, 2).tolist() for k, v in returns.items()}}))
    _plot_training(out, returns, summary, args.recipe, args.episode_seconds,
                   args.train_backend)
    training = json.loads((out / "training.json").read_text())
    figures = [p.name for p in files["png"] if p.name.startswith("heatmaps_")]
    (out / "summary.md").write_text(summary_markdown(
        json.loads((out / "transfer.json").read_text()), training,
        figures + ["training_curves.png"], np.load(out / "durations.npz")))
    _print_tables(result, {False: "no mitigation", True: "readout mitigation"})
    n_files = sum(len(v) for v in files.values()) + 3
    print(f"\ninference wall time {t_inf:.0f} s; total {time.perf_counter() - t_all:.0f} s; "
          f"wrote {n_files} files to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
