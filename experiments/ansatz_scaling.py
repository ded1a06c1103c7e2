"""How learning speed and noisy deployment scale with the circuit: the ansatz presets at 1-4
qubits trained side by side, then run on fake-Adonis noise.

    python -m experiments.ansatz_scaling [--seeds 50] [--episodes 1500]
        [--ansatze paper,reupload,hsiao:2,hsiao:3,hsiao:4,skolik:2,skolik:3,skolik:4]
        [--models hybrid_exact,hybrid_ps] [--shots 1024] [--ps-episodes N] [--ps-max-qubits 4]
        [--transfer-frequencies 50,100] [--transfer-shots 128,256,512,1024]
        [--transfer-episodes 10] [--out runs/ansatz_scaling]
    python -m experiments.ansatz_scaling --merge RUN_DIR [RUN_DIR ...] --out DIR

For each preset (``NAME:N``: the preset on N qubits, :func:`qjax.models.ansatz.parse_spec`)
and model (``hybrid_exact``: exact expectation, autodiff; ``hybrid_ps``: ``--shots``
measurements per circuit with parameter-shift gradients) it trains the ensemble at 50 Hz
with the preset's own learning rate (:data:`TUNED_LR`, both networks; the other
hyperparameters those of ``experiments.ensemble``'s hybrid model; one trainer run
directory per ensemble under ``<out>/runs``: an interrupted run resumes, a finished one is
read back; a batch trains in shares of its agents on the cores' threads, bit for bit one
thread's training, ``qjax.agents.train(rollout_threads=)``), then deploys every trained
actor, with no parameter updates, at each
``--transfer-frequencies`` x ``--transfer-shots`` on ``IQMFakeAdonis`` noise: the paper's
circuit on QB3 (:meth:`qjax.quantum.NoiseProfile.fake_adonis`), an ansatz's circuit lowered
to ``r``/``cz`` with circuit qubit 0 on QB3 (the hub of the star) and qubits 1, 2, 3, 4 on
QB1, QB2, QB4, QB5 (:meth:`qjax.quantum.DeviceNoise.fake_adonis`; a ``cz`` between two leaves
is routed through QB3 by SWAPs, :meth:`qjax.quantum.Circuit.to_native`),
``--transfer-episodes`` sampled-policy episodes per agent and cell, unmitigated readout.

Writes ``summary.json`` (every number, the tuning rows included), ``summary.md`` (the
training table and the deployment table) and ``ansatz_scaling.png``; ``python -m
experiments.docs --ansatz-scaling <out>`` copies them into the docs and the README, the
``summary.json`` to ``docs/figures/ansatz_scaling/`` (from the first such refresh on), so
that ``--merge docs/figures/ansatz_scaling NEW_RUN`` adds a later run's rows to the
committed ones.

    python -m experiments.ansatz_scaling --tune [--ansatze ...] [--out runs/ansatz_scaling]

runs the tuning procedure of ``docs/advantage.md`` for every preset (``hybrid_exact``,
:data:`TUNING_SEEDS`, :data:`TUNING_EPISODES` episodes, tied learning rates
:data:`TUNING_LR`, lowest mean episodes-to-solve with unsolved seeds counted at the cap):
one ``experiments.sweep`` run per preset in ``<out>/tune/<preset>``, then prints the
choices that :data:`TUNED_LR` holds. ``hybrid_ps`` uses the exact model's choice (as
``experiments.ensemble`` does).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from experiments import _cli
from experiments.ensemble import TUNED, TUNED_FOR

MODELS = ("hybrid_exact", "hybrid_ps")
#: The default presets: 1 to 4 qubits.
DEFAULT_ANSATZE = ("paper", "reupload", "hsiao:2", "hsiao:3", "hsiao:4", "skolik:2",
                   "skolik:3", "skolik:4")
#: The tuning procedure (that of ``docs/advantage.md``): seeds disjoint from 0-49.
TUNING_SEEDS = tuple(range(1000, 1016))
TUNING_EPISODES = 1500
TUNING_LR = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
#: Result of ``python -m experiments.ansatz_scaling --tune``: the choice per preset, or the
#: leader of a sweep not run to its end (the tuning table of ``summary.md`` says which; the
#: grid results are in each preset's ``tune/<preset>/``).
TUNED_LR = {"paper": 0.01, "reupload": 0.01, "hsiao:2": 0.01, "hsiao:3": 0.005, "hsiao:4": 0.005,
            "skolik:2": 0.01, "skolik:3": 0.005, "skolik:4": 0.01}
#: Episodes of a deployment batch run at a time (``run_transfer``'s ``lanes``: a lane whose
#: episode ends takes the next; the same durations as one batch): the multi-qubit density
#: matrix costs each episode a step until the batch's longest ends otherwise.
DEPLOY_LANES = 128


def _names(kind, check):
    def parse(text):
        names = [n for n in text.split(",") if n]
        if not names:
            raise argparse.ArgumentTypeError(f"no {kind} given")
        for n in names:
            try:
                check(n)
            except ValueError as e:
                raise argparse.ArgumentTypeError(str(e)) from None
        if len(set(names)) != len(names):
            raise argparse.ArgumentTypeError(f"duplicated {kind}: {text}")
        return names
    return parse


def _model(name):
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; valid: {', '.join(MODELS)}")


def _number_list(kind, parse_one):
    def parse(text):
        return [parse_one(t) for t in text.split(",") if t]
    parse.__name__ = kind
    return parse


def parse_args(argv=None):
    from qjax.models.ansatz import parse_spec
    from qjax.transfer import PAPER_SHOTS

    p = argparse.ArgumentParser(prog="python -m experiments.ansatz_scaling",
                                description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=_cli.seeds, default=list(range(50)))
    p.add_argument("--episodes", type=_cli.positive_int("--episodes"), default=1500)
    p.add_argument("--ansatze", type=_names("ansatz", parse_spec),
                   default=list(DEFAULT_ANSATZE))
    p.add_argument("--models", type=_names("model", _model), default=list(MODELS))
    p.add_argument("--shots", type=_cli.positive_int("--shots"), default=1024)
    p.add_argument("--ps-episodes", type=_cli.positive_int("--ps-episodes"), default=None,
                   help="episode cap of hybrid_ps (default: --episodes)")
    p.add_argument("--ps-max-qubits", type=_cli.positive_int("--ps-max-qubits"), default=4,
                   help="train hybrid_ps only for presets of at most this many qubits")
    p.add_argument("--transfer-frequencies", type=_number_list(
        "frequencies", _cli.positive_float("--transfer-frequencies")), default=[50.0, 100.0])
    p.add_argument("--transfer-shots", type=_number_list(
        "shots", _cli.positive_int("--transfer-shots")), default=list(PAPER_SHOTS))
    p.add_argument("--transfer-episodes", type=_cli.positive_int("--transfer-episodes"),
                   default=10)
    p.add_argument("--out", type=Path, default=Path("runs/ansatz_scaling"))
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--tune", action="store_true",
                   help="run the learning-rate tuning of each --ansatze preset instead")
    p.add_argument("--merge", type=Path, nargs="+", default=None, metavar="RUN_DIR",
                   help="train nothing: write the rows of these runs' summary.json together "
                        "into --out (runs split over several processes)")
    return p.parse_args(argv)


def info(spec: str) -> dict:
    """Qubits, circuit outputs and trainable circuit-side parameters of a preset."""
    from qjax.models import make_ansatz

    a = make_ansatz(spec)
    if a is None:  # the paper's circuit: 3 encodings, one trainable angle
        return {"qubits": 1, "outputs": 1, "circuit_parameters": 1}
    return {"qubits": a.circuit.n_qubits, "outputs": a.n_outputs,
            "circuit_parameters": a.n_parameters}


def device_noise(spec: str):
    """``(noise, noise_info)`` of the deployment (:func:`qjax.transfer.deployment_noise`):
    the paper's single-qubit profile on QB3, or the device noise of the ansatz's qubits on
    :data:`qjax.transfer.FAKE_ADONIS_LAYOUT`."""
    from qjax.transfer import deployment_noise

    return deployment_noise(spec, "fake_adonis")


def train_config(spec: str, model: str, args):
    from qjax.agents import TrainConfig
    from qjax.env import paper_frequency

    episodes = args.ps_episodes if model == "hybrid_ps" and args.ps_episodes else args.episodes
    if spec not in TUNED_LR:
        raise ValueError(f"no tuned learning rate for {spec!r} (tuned: {', '.join(TUNED_LR)});"
                         f" run --tune --ansatze {spec} and add it to TUNED_LR")
    hp = dict(TUNED[TUNED_FOR[model]], actor_lr=TUNED_LR[spec], critic_lr=TUNED_LR[spec])
    return TrainConfig(model=model, ansatz=spec, episodes=episodes, shots=args.shots,
                       frequency_hz=paper_frequency(50.0), **hp)


def tune_dir(out: Path, spec: str) -> Path:
    return out / "tune" / spec.replace(":", "_q")


def tune(args) -> dict:
    """Run the tuning sweep of every ``--ansatze`` preset (a finished one is read back, an
    interrupted one resumes); ``{preset: chosen lr}``."""
    from experiments import sweep

    chosen = {}
    for spec in args.ansatze:
        d = tune_dir(args.out, spec)
        if not (d / "sweep.json").exists():
            argv = ["--model", "hybrid_exact", "--ansatz", spec,
                    "--seeds", ",".join(map(str, TUNING_SEEDS)),
                    "--episodes", str(TUNING_EPISODES),
                    "--grid", "lr=" + ",".join(map(str, TUNING_LR)), "--out", str(d)]
            argv += ["--resume"] if (d / "checkpoints" / "run.json").exists() else []
            argv += ["--no-progress"] if args.no_progress else []
            if sweep.main(argv) != 0:
                raise SystemExit(2)
        rec = json.loads((d / "sweep.json").read_text())
        chosen[spec] = rec["best"]["lr"]
        print(f"[tune {spec}] lr {chosen[spec]} (mean episodes-to-solve capped "
              f"{rec['best_summary']['mean_capped']:.1f}, solved "
              f"{rec['best_summary']['n_solved']}/{rec['best_summary']['n']}); on edge: "
              f"{rec['best_on_edge']['lr']}", flush=True)
    return chosen


def _solve_stats(se: np.ndarray) -> dict:
    solved = se[se > 0]
    return {"seeds": int(se.size), "solved": int(solved.size),
            "episodes_to_solve_mean": float(solved.mean()) if solved.size else None,
            "episodes_to_solve_sem": (float(solved.std(ddof=1) / math.sqrt(solved.size))
                                      if solved.size > 1 else None)}


def _transfer_settings(args, noise, noise_info) -> dict:
    """What a row's deployment depends on besides the trained agents, as ``summary.json``
    records it."""
    from qjax.transfer import noise_record

    return json.loads(json.dumps({
        "frequencies_hz": list(args.transfer_frequencies), "shots": list(args.transfer_shots),
        "episodes_per_agent": int(args.transfer_episodes),
        "noise": noise_record(noise, noise_info)}))


def _same_run(prev: dict, row: dict, settings: dict) -> bool:
    """Whether ``prev`` (a row of an earlier call) deployed the ensemble of ``row`` (this
    call's read-back of a finished training: the same per-seed solve episodes) with the same
    settings."""
    keys = ("ansatz", "model", "episodes", "lr", "seeds", "solved_episode")
    t = prev.get("transfer", {})
    return (all(prev.get(k) == row[k] for k in keys)
            and all(t.get(k) == v for k, v in settings.items()))


def run_one(spec: str, model: str, args, previous: list[dict] = ()) -> dict:
    """Train (or read back) one ensemble and deploy it on fake-Adonis noise; a finished
    ensemble whose deployment ``previous`` (the rows of an earlier call's ``summary.json``)
    holds with the same settings is not deployed again."""
    import jax

    from qjax.agents import train
    from qjax.agents.checkpoint import run_status
    from qjax.agents.train import usable_cores
    from qjax.transfer import AgentBatch, run_transfer

    cfg = train_config(spec, model, args)
    run_dir = args.out / "runs" / f"{spec.replace(':', '_q')}_{model}"
    st = run_status(run_dir)
    finished = st is not None and st.complete
    res = train(cfg, args.seeds, out_dir=run_dir, resume=(run_dir / "run.json").exists(),
                progress=not args.no_progress, desc=f"{spec} {model}",
                rollout_threads=usable_cores())
    se = np.asarray(res.solved_episode)
    row = {"ansatz": spec, "model": model, **info(spec), "episodes": cfg.episodes,
           "lr": cfg.actor_lr,
           **_solve_stats(se),
           "solved_episode": se.tolist(),
           # this call's wall time: the training's, or only the read-back of a finished run
           "train_wall_s": round(res.wall_time_s, 1), "trained_now": not finished}
    noise, noise_info = device_noise(spec)
    settings = _transfer_settings(args, noise, noise_info)
    done = next((p["transfer"] for p in previous if finished and _same_run(p, row, settings)),
                None)
    if done is not None:  # this finished ensemble's deployment, recorded by an earlier call
        row["transfer"] = done
        return row
    actor, _ = cfg.make_models()
    agents = AgentBatch(actor=actor, actor_params=res.actor_params,
                        train_frequency_hz=np.full(se.size, cfg.frequency_hz),
                        seeds=np.asarray(res.seeds), solved_episode=se)
    t0 = time.perf_counter()
    tr = run_transfer(jax.random.key(0), agents,
                      inference_frequencies_hz=args.transfer_frequencies,
                      shots=args.transfer_shots, episodes=args.transfer_episodes,
                      noise=noise, noise_info=noise_info, progress=not args.no_progress,
                      lanes=DEPLOY_LANES)
    d = tr.durations_s[:, :, 0]  # (agents, f_inf, shots, episodes), unmitigated
    row["transfer"] = {
        "frequencies_hz": list(tr.inference_frequencies_hz), "shots": list(tr.shots),
        "episodes_per_agent": int(args.transfer_episodes), "noise": tr.noise,
        "mean_s": d.mean(axis=(0, 3)).round(3).tolist(),
        "sem_s": (d.mean(axis=3).std(axis=0, ddof=1) / math.sqrt(d.shape[0])).round(3).tolist()
        if d.shape[0] > 1 else None,
        "full_seconds": tr.full_seconds.round(3).tolist(),
        "wall_s": round(time.perf_counter() - t0, 1)}
    return row


def plan(args) -> list[tuple[str, str]]:
    """The ``(ansatz, model)`` ensembles in run order: by qubit count, each preset's exact
    ensemble before its parameter-shift one (``hybrid_ps`` only for presets of at most
    ``--ps-max-qubits`` qubits)."""
    out = []
    for spec in sorted(args.ansatze, key=lambda a: info(a)["qubits"]):
        for model in args.models:
            if model == "hybrid_ps" and info(spec)["qubits"] > args.ps_max_qubits:
                continue
            out.append((spec, model))
    return out


def run(args) -> list[dict]:
    f = args.out / "summary.json"
    previous = json.loads(f.read_text())["rows"] if f.is_file() else []
    rows = []
    for spec, model in plan(args):
        rows.append(run_one(spec, model, args, previous))
        r = rows[-1]
        print(f"[{spec} {model}] solved {r['solved']}/{r['seeds']}, episodes to solve "
              f"{r['episodes_to_solve_mean']}, deployed mean (s) {r['transfer']['mean_s']}"
              f" (train {r['train_wall_s']} s, deploy {r['transfer']['wall_s']} s)",
              flush=True)
        write(rows, args.out, args.episodes)  # partial results survive a stop
    return rows


def _fmt(m, s, digits=0):
    if m is None:
        return "-"
    return f"{m:.{digits}f}" + ("" if s is None else f" ± {s:.{digits}f}")


def tables(rows: list[dict], episodes: int) -> str:
    """The two markdown tables of ``summary.md`` (training, deployment)."""
    intro = ("Training at 50 Hz with each preset's tuned learning rate (lr, both networks); "
             "episodes to solve: mean ± standard error over the solved seeds (cap: the "
             "episode cap of the ensemble).")
    head_row = ("| ansatz | qubits | circuit params | model | lr | cap | solved | episodes to "
                "solve |")
    lines = [intro, "", head_row, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['ansatz']} | {r['qubits']} | {r['circuit_parameters']} | "
                     f"{r['model']} | {r['lr']:g} | {r['episodes']} | {r['solved']}/{r['seeds']} | "
                     f"{_fmt(r['episodes_to_solve_mean'], r['episodes_to_solve_sem'])} |")
    if rows and "transfer" in rows[0]:
        t0 = rows[0]["transfer"]
        cols = [(i, j) for i in range(len(t0["frequencies_hz"]))
                for j in range(len(t0["shots"]))]
        head = " | ".join(f"{t0['frequencies_hz'][i]:g} Hz, {t0['shots'][j]}" for i, j in cols)
        full = ", ".join(f"{s:g} s at {f:g} Hz"
                         for s, f in zip(t0["full_seconds"], t0["frequencies_hz"]))
        note = ("Deployed on IQMFakeAdonis noise (unmitigated): balancing duration (s), mean "
                f"± standard error over agents of {t0['episodes_per_agent']} episodes each; a "
                f"full episode is {full}. Columns: inference frequency, shots per circuit.")
        lines += ["", note, "", f"| ansatz | model | {head} |", "|---|---|" + "---|" * len(cols)]
        for r in rows:
            t = r["transfer"]
            cells = [_fmt(t["mean_s"][i][j], None if t["sem_s"] is None else t["sem_s"][i][j],
                          2) for i, j in cols]
            lines.append(f"| {r['ansatz']} | {r['model']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def tuning_rows(out: Path, specs: list[str]) -> list[dict]:
    """The learning-rate tuning of each preset from ``<out>/tune/<preset>``: the finished
    sweep's choice (``sweep.json``) or, for a sweep stopped early, its leader when last
    read (``sweep_status.json`` of ``experiments.sweep --status``); presets without a sweep
    on disk have no row."""
    rows = []
    for spec in specs:
        d = tune_dir(out, spec)
        row = {"ansatz": spec, "lr_used": TUNED_LR.get(spec)}
        if (d / "sweep.json").exists():
            rec = json.loads((d / "sweep.json").read_text())
            b = rec["best_summary"]
            rows.append(dict(row, choice=b["lr"], solved=b["n_solved"], n=b["n"],
                             mean_capped=b["mean_capped"],
                             on_edge=bool(rec["best_on_edge"]["lr"]), complete=True))
        elif (d / "sweep_status.json").exists():
            st = json.loads((d / "sweep_status.json").read_text())
            lead = next(p for p in st["points"] if p["lr"] == st["leader"]["lr"])
            rows.append(dict(row, choice=st["leader"]["lr"], solved=lead["n_solved"],
                             n=lead["n"], lo=lead["lo"], hi=lead["hi"], complete=False,
                             episodes_done=st["episodes_done"], episodes=st["episodes"],
                             decided=bool(st["decided"])))
    return rows


def tuning_markdown(rows: list[dict]) -> str:
    """The tuning table of :func:`tuning_rows` rows; ``""`` if none."""
    lines = []
    for r in rows:
        used = "-" if r["lr_used"] is None else r["lr_used"]
        if r["complete"]:
            lines.append(f"| {r['ansatz']} | {used} | {r['choice']:g} | {r['solved']}/{r['n']} "
                         f"| {r['mean_capped']:.0f} | {'yes' if r['on_edge'] else 'no'} "
                         "| complete |")
        else:
            lines.append(f"| {r['ansatz']} | {used} | {r['choice']:g} | {r['solved']}/{r['n']} "
                         f"| {r['lo']:.0f}-{r['hi']:.0f} | - | stopped at episode "
                         f"{r['episodes_done']} of {r['episodes']} (leader, "
                         f"{'decided' if r['decided'] else 'undecided'}) |")
    if not lines:
        return ""
    return ("Learning-rate tuning (the procedure of docs/advantage.md: hybrid_exact, seeds "
            f"{TUNING_SEEDS[0]}-{TUNING_SEEDS[-1]}, {TUNING_EPISODES} episodes, lr in "
            f"{{{', '.join(f'{x:g}' for x in TUNING_LR)}}}; mean episodes-to-solve with "
            "unsolved seeds at the cap, a range while the sweep is unfinished):\n\n"
            "| ansatz | lr used | sweep's choice | solved | mean episodes (capped) | on edge "
            "| sweep |\n|---|---|---|---|---|---|---|\n" + "\n".join(lines) + "\n")


def write(rows, out: Path, episodes: int, tuning: list[dict] | None = None) -> None:
    """``summary.json`` (the rows and the tuning rows), ``summary.md`` and the figure;
    ``tuning`` default: the sweeps under ``out`` (:func:`tuning_rows`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    if tuning is None:
        tuning = tuning_rows(out, list(dict.fromkeys(r["ansatz"] for r in rows)))
    (out / "summary.json").write_text(json.dumps({"rows": rows, "tuning": tuning}, indent=1))
    md = tuning_markdown(tuning)
    (out / "summary.md").write_text(tables(rows, episodes) + ("\n" + md if md else ""))
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 4.5))
    for i, r in enumerate(rows):
        se = np.asarray(r["solved_episode"], float)
        y = np.where(se > 0, se, r["episodes"])
        jitter = np.linspace(-0.2, 0.2, y.size) if y.size > 1 else 0.0
        ax.scatter(np.full(y.shape, i) + jitter, y, s=6, c=np.where(se > 0, "C0", "C3"))
    ax.set_xticks(range(len(rows)), [f"{r['ansatz']} {r['model'].split('_')[1]}\n"
                                     f"{r['circuit_parameters']} params"
                                     for r in rows], fontsize=7, rotation=90)
    ax.set_xlim(-0.5, len(rows) - 0.5)
    ax.set_ylabel("episodes to solve (red: unsolved at cap)")
    ax.set_title("training at 50 Hz", fontsize=9)
    for k, r in enumerate(rows):
        t = r["transfer"]
        for i, f in enumerate(t["frequencies_hz"]):
            bx.plot(t["shots"], t["mean_s"][i], marker="o" if i == 0 else "s",
                    ls="-" if i == 0 else "--", color=plt.cm.tab20(k % 20), ms=3,
                    label=f"{r['ansatz']} {r['model'].split('_')[1]}" if i == 0 else None)
    bx.set_xscale("log", base=2)
    bx.set_xlabel("shots per circuit (solid: 50 Hz, dashed: 100 Hz)")
    bx.set_ylabel("mean balancing duration (s)")
    bx.set_title("deployed on IQMFakeAdonis noise", fontsize=9)
    bx.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(out / "ansatz_scaling.png", dpi=120)
    plt.close(fig)


def merge(run_dirs: list[Path], out: Path | None = None) -> tuple[list[dict], list[dict]]:
    """The rows of several runs' ``summary.json`` (a run's own, or the copy
    ``python -m experiments.docs`` keeps in ``docs/figures/ansatz_scaling``), ordered by
    qubits, ansatz, then model (exact first), an (ansatz, model) present twice refused;
    and the tuning rows, per preset the sweeps on disk under ``out`` first, then a
    complete sweep of the merged runs before a stopped one."""
    rows, seen, tuning = [], set(), {}
    for d in run_dirs:
        if not (d / "summary.json").is_file():
            raise ValueError(f"{d} holds no summary.json (not an ansatz_scaling run)")
        data = json.loads((d / "summary.json").read_text())
        for r in data["rows"]:
            key = (r["ansatz"], r["model"])
            if key in seen:
                raise ValueError(f"{key} is in two of the merged runs")
            seen.add(key)
            rows.append(r)
        for t in data.get("tuning", []):
            if t["ansatz"] not in tuning or (t["complete"] and
                                             not tuning[t["ansatz"]]["complete"]):
                tuning[t["ansatz"]] = t
    rows.sort(key=lambda r: (r["qubits"], r["ansatz"], MODELS.index(r["model"])))
    specs = list(dict.fromkeys(r["ansatz"] for r in rows))
    if out is not None:
        tuning.update({t["ansatz"]: t for t in tuning_rows(out, specs)})
    return rows, [tuning[s] for s in specs if s in tuning]


def main(argv=None):
    args = parse_args(argv)
    if args.tune:
        print("TUNED_LR =", tune(args))
        return
    if args.merge:
        try:
            rows, tuning = merge(args.merge, args.out)
        except ValueError as e:
            raise SystemExit(f"error: {e}") from None
        write(rows, args.out, args.episodes, tuning)
    else:
        rows = run(args)
    print(f"wrote {args.out / 'summary.md'} and {args.out / 'ansatz_scaling.png'}")
    print(tables(rows, args.episodes))


if __name__ == "__main__":
    main()
