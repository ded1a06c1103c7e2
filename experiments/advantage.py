"""Render docs/advantage.md ("does the hybrid advantage hold?") from the runs' outputs.

    python -m experiments.advantage            # reads runs/, writes docs/advantage.md

Inputs (each optional; a missing one is reported as not run):
``--default``: the paper-faithful ensemble's ``results.json`` (``python -m
experiments.ensemble --seeds 50``); ``--tuning DIR/sweep.json`` per model (the fair tuning,
``python -m experiments.sweep``); ``--tuned``: the tuned ensembles' ``results.json`` (one
model each); ``--ppo``: ``python -m experiments.ppo``'s ``results.json`` (repeatable, one per
learning rate). Every number in the page comes from these files; the figure
``advantage_tuning.png`` (episodes-to-solve and solved fraction against the learning rate
for every model's tuning sweep) is written beside the page.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

from experiments.ensemble import PAPER
from qjax.agents.ppo_stats import bootstrap_ratio_ci, solve_summary

MODELS = ("classical", "hybrid_exact", "hybrid_ps")
HYBRIDS = ("hybrid_exact", "hybrid_ps")


def _load(path: Path | None):
    if path is None or not Path(path).is_file():
        return None
    return json.loads(Path(path).read_text())


def _fmt(s: dict, key_n: str = "n") -> str:
    if not s or not s["n_solved"]:
        return f"0/{s[key_n]} solved" if s else "not run"
    return (f"{s['n_solved']}/{s[key_n]}: {s['mean']:.1f} ± {s['std']:.1f}, "
            f"median {s['median']:g}")


def ensemble_summaries(results: dict | None) -> dict:
    """Per model in an ensemble ``results.json``: solve summary, solve episodes, lr."""
    out = {}
    for m, v in (results or {}).get("models", {}).items():
        cap = v["config"]["episodes"]
        out[m] = {"summary": solve_summary(v["solved_episode"], cap),
                  "solved_episode": v["solved_episode"], "lr": v["config"]["actor_lr"],
                  "critic_lr": v["config"]["critic_lr"], "cap": cap}
    return out


def ppo_summaries(results: dict | None) -> dict:
    out = {}
    for n, v in (results or {}).get("networks", {}).items():
        out[n] = {"summary": v["summary"]["episodes"], "steps": v["summary"]["env_steps"],
                  "solved_episode": v["solved_episode"], "lr": v["config"]["lr"],
                  "timesteps": v["config"]["total_timesteps"],
                  "last100": float(np.mean(v["last100_mean_return"]))}
    return out


def chosen_lr(sw: dict):
    """The learning rate a finished sweep chose, or an unfinished one's leader once its
    choice is decided (``experiments.sweep --status``); else None."""
    if "best" in sw:
        return sw["best"].get("lr")
    return sw["leader"].get("lr") if sw.get("decided") else None


def tuned_summaries(faithful: dict, tuning: dict, tuned: dict) -> tuple[dict, list]:
    """The tuned column: each tuned ensemble's models, and for a model whose tuning chose
    the paper-faithful run's own learning rate (actor = critic) and that has no tuned run,
    the paper-faithful run itself. Returns ``(summaries, models taken from faithful)``."""
    out = {}
    for res in tuned.values():
        out.update(ensemble_summaries(res))
    same = []
    for m, sw in tuning.items():
        f = faithful.get(m)
        if m not in out and f is not None and f["lr"] == f["critic_lr"] == chosen_lr(sw):
            out[m] = f
            same.append(m)
    return out, same


def _group_by_lr(runs: list[dict]) -> list[dict]:
    """PPO summaries of several result files, one dict per learning rate (network ->
    summary), ordered by learning rate."""
    by_lr: dict = {}
    for run in runs:
        for n, v in run.items():
            by_lr.setdefault(v["lr"], {})[n] = v
    return [by_lr[lr] for lr in sorted(by_lr)]


def ratio_cis(runs: dict, *, seed: int = 0) -> dict:
    """Bootstrap 95 % CI of mean episodes-to-solve hybrid / classical, over solved agents
    and with unsolved agents at the cap (``runs``: model -> {"solved_episode", "cap"})."""
    out = {}
    if "classical" not in runs:
        return out
    for h in HYBRIDS:
        if h not in runs:
            continue
        row = {}
        se_h = np.asarray(runs[h]["solved_episode"])
        se_c = np.asarray(runs["classical"]["solved_episode"])
        if (se_h >= 0).any() and (se_c >= 0).any():
            row["solved"] = bootstrap_ratio_ci(se_h[se_h >= 0], se_c[se_c >= 0], seed=seed)
        cap_h, cap_c = runs[h].get("cap"), runs["classical"].get("cap")
        if cap_h is not None and cap_c is not None:
            row["capped"] = bootstrap_ratio_ci(np.where(se_h >= 0, se_h, cap_h),
                                               np.where(se_c >= 0, se_c, cap_c), seed=seed)
        out[h] = row
    return out


def _ci(r: dict | None) -> str:
    if not r:
        return "—"
    return f"{r['ratio']:.2f} [{r['lo']:.2f}, {r['hi']:.2f}]"


def _verdict(r: dict | None) -> str:
    if not r:
        return "cannot be compared"
    if r["hi"] < 1:
        return "faster (the 95 % CI lies below 1)"
    if r["lo"] > 1:
        return "slower (the 95 % CI lies above 1)"
    return "not distinguishable (the 95 % CI contains 1)"


def _sweep_section(sweep: dict | None) -> list[str]:
    if sweep is None:
        return []
    n = len(sweep["points"]) * len(sweep["seeds"])
    grid = " ".join(f"--grid {k}={','.join(f'{v:g}' for v in vals)}"
                    for k, vals in sweep["grid"].items())
    out = ["## One sweep, one batch", "",
           (f"`python -m experiments.sweep --model {sweep['model']} --seeds "
           f"{len(sweep['seeds'])} --episodes {sweep['episodes']} {grid}` trained its "
           f"{n} agents as one batch in {sweep['wall_time_s']:.0f} s of wall time (2 shared "
           "CPU cores under other users' load; compilation included), on seeds "
           f"{min(sweep['seeds'])}–{max(sweep['seeds'])}:"),
           "", "| " + " | ".join(sweep["grid"]) + " | solved: episodes to solve | "
           "mean, unsolved at the cap |", "|" + "---|" * (len(sweep["grid"]) + 2)]
    for pt in sweep["points"]:
        out.append("| " + " | ".join(f"{pt[k]:g}" for k in sweep["grid"]) + f" | {_fmt(pt)} | "
                   f"{pt['mean_capped']:.1f} |")
    return out + ["", "![sweep](advantage_sweep.png)", ""]


def render(default: dict | None, tuning: dict, tuned: dict, ppo: list,
           sweep: dict | None = None) -> str:
    """The page's markdown. ``default``/``tuned``: ensemble ``results.json`` contents (tuned:
    model -> results); ``tuning``: model -> ``sweep.json``; ``ppo``: list of PPO
    ``results.json`` contents."""
    faithful = ensemble_summaries(default)
    tuned_s, same = tuned_summaries(faithful, tuning, tuned)
    ppo_s = _group_by_lr([ppo_summaries(p) for p in ppo])
    lines = ["# Does the hybrid advantage hold?", "",
             ("Generated by `python -m experiments.advantage` from the runs' outputs; "
             "episodes to solve are mean ± std (ddof=0) and median over solved agents."), ""]
    lines += _procedure_section(tuning)
    lines += ["## Episodes to solve, per model", ""]
    lines += model_table(faithful, tuned_s, ppo_s)
    lines += ["", ("Paper-faithful: `python -m experiments.ensemble --seeds 50` as it stands "
              "(the paper's Algorithm 1, learning rates as `experiments.ensemble.TUNED`); "
              "fairly tuned: the same command with each model's learning rate from the "
              "procedure above (`--actor-lr LR --critic-lr LR`); PPO: `python -m "
              "experiments.ppo` (the seeds it ran are in the column)."), "",
              ("Solved: the first episode whose last 100 episodes all reached the maximum "
              "return (500 at 50 Hz). The ensembles cap at 1500 episodes; PPO runs a fixed "
              "number of env-steps and counts its episodes in the order they end."), ""]
    if same:
        lines += ["Tuned column equal to the paper-faithful run (the tuning chose the learning "
                  "rate it already uses; same config and seeds, so the same run): "
                  + ", ".join(same) + ".", ""]
    borrowed = [m for m in tuned_s if m not in tuning]
    if borrowed:
        lines += ["Tuned column without a sweep of its own (learning rate borrowed, not tuned): "
                  + ", ".join(f"{m} (lr {tuned_s[m]['lr']:g})" for m in borrowed) + ".", ""]
    lines += _ratio_section(faithful, tuned_s, ppo_s)
    lines += _ppo_section(ppo_s)
    lines += _sweep_section(sweep)
    lines += _answer(faithful, tuned_s, ppo_s)
    return "\n".join(lines) + "\n"


def model_table(faithful: dict, tuned_s: dict, ppo_s: list) -> list[str]:
    """The per-model table: paper / paper-faithful / fairly tuned / PPO (markdown lines)."""
    lines = ["| model | paper | ours, paper-faithful | ours, fairly tuned | PPO |",
             "|---|---|---|---|---|"]
    for m in MODELS:
        p = PAPER[m]
        paper = f"{p['mean']} ± {p['std']}" if p["mean"] is not None else p["note"]
        f = _fmt(faithful[m]["summary"]) + f" (lr {faithful[m]['lr']:g})" if m in faithful \
            else "not run"
        t = _fmt(tuned_s[m]["summary"]) + f" (lr {tuned_s[m]['lr']:g})" if m in tuned_s \
            else "not run"
        pp = "; ".join(f"{_fmt(s[m]['summary'])} (lr {s[m]['lr']:g}, "
                       f"{s[m]['summary']['n']} seeds)" for s in ppo_s if m in s) or "not run"
        lines.append(f"| {m} | {paper} | {f} | {t} | {pp} |")
    return lines


def _procedure_section(tuning: dict) -> list[str]:
    out = ["## The fair tuning", "",
           ("One procedure for every model: the paper's actor-critic at the study's own budget "
           "(1500 episodes), one `python -m experiments.sweep` call per model over the same "
           "learning-rate grid (actor and critic tied, `--grid lr=...`), on tuning seeds "
           "disjoint from the study's 0–49; the choice is the grid point with the lowest mean "
           "episodes-to-solve with unsolved agents counted at 1500 (ties: higher mean return "
           "of the last 100 episodes); a choice on an edge of the grid means the grid must be "
           "extended."), ""]
    if not tuning:
        return out + ["No tuning sweep was run.", ""]
    out += ["| model | seeds | lr | solved | mean episodes (unsolved at cap) | chosen |",
            "|---|---|---|---|---|---|"]
    notes = []
    for m, sw in tuning.items():
        lr = chosen_lr(sw)
        for pt in sw["points"]:
            mean = (f"{pt['mean_capped']:.1f}" if "mean_capped" in pt
                    else f"in [{pt['lo']:.1f}, {pt['hi']:.1f}]")
            chosen = "**chosen**" if pt["lr"] == lr else ""
            out.append(f"| {m} | {len(sw['seeds'])} ({min(sw['seeds'])}–{max(sw['seeds'])}) "
                       f"| {pt['lr']:g} | {pt['n_solved']}/{pt['n']} | {mean} | {chosen} |")
        if "best" not in sw:
            notes.append(f"{m}'s sweep had run {sw['episodes_done']} of "
                         f"{sw['episodes']} episodes when read (`--status`): each mean lies in the "
                         "interval shown (unsolved agents counted at the next episode and at "
                         "the cap); the choice is " + ("decided: its upper bound is below "
                                                       "every other lower bound."
                                                       if sw["decided"] else "not decided."))
    vals = {m: sorted(p["lr"] for p in sw["points"]) for m, sw in tuning.items()}
    edges = [m for m, sw in tuning.items() if chosen_lr(sw) in (vals[m][0], vals[m][-1])]
    out += [""] + [n + "\n" for n in notes]
    out += ["Choices on an edge of the grid: " + (", ".join(edges) if edges else "none")
            + ". Models without a sweep here were not tuned in this run.", "",
            "![tuning sweeps](advantage_tuning.png)", ""]
    return out


def _ratio_section(faithful, tuned_s, ppo_s) -> list[str]:
    out = ["## Hybrid / classical ratio of mean episodes to solve", "",
           ("Percentile bootstrap, 10 000 resamples of each model's agents "
           "(`qjax.agents.ppo_stats.bootstrap_ratio_ci`); below 1 = the hybrid solves in "
           "fewer episodes."), "",
           ("| configuration | hybrid | ratio over solved agents [95 % CI] | "
           "ratio with unsolved at the cap [95 % CI] |"), "|---|---|---|---|"]
    configs = [("paper-faithful", faithful), ("fairly tuned", tuned_s)]
    configs += [(f"PPO lr {next(iter(s.values()))['lr']:g}", s) for s in ppo_s if s]
    for name, runs in configs:
        cis = ratio_cis({m: {"solved_episode": v["solved_episode"], "cap": v.get("cap")}
                         for m, v in runs.items()})
        for h, r in cis.items():
            out.append(f"| {name} | {h} | {_ci(r.get('solved'))} | {_ci(r.get('capped'))} |")
    return out + [""]


def _ppo_section(ppo_s) -> list[str]:
    if not ppo_s:
        return []
    out = ["## PPO in env-steps", "",
           ("PureJaxRL's CartPole-v1 PPO settings (4 environments × 128 steps per update, "
           "4 epochs × 4 minibatches, GAE λ 0.95, clip 0.2, entropy 0.01, grad-norm 0.5, "
           "annealed Adam); `purejaxrl` is PureJaxRL's own 64-64 tanh network, the check of "
           "the implementation against the published result (return 500 within 5·10^5 "
           "steps)."), "",
           ("| network | lr | env-steps | seeds | solved | env-steps to solve | "
           "mean return, last 100 episodes |"), "|---|---|---|---|---|---|---|"]
    for s in ppo_s:
        for n, v in s.items():
            st = v["steps"]
            steps = (f"{st['mean']:.0f} ± {st['std']:.0f} (median {st['median']:g})"
                     if st["n_solved"] else "—")
            out.append(f"| {n} | {v['lr']:g} | {v['timesteps']} | {st['n']} | "
                       f"{st['n_solved']}/{st['n']} | {steps} | {v['last100']:.1f} |")
    return out + [""]


def _answer(faithful, tuned_s, ppo_s) -> list[str]:
    out = ["## Answer", ""]
    for name, runs in (("Paper-faithful", faithful), ("Fairly tuned", tuned_s)):
        cis = ratio_cis({m: {"solved_episode": v["solved_episode"], "cap": v.get("cap")}
                         for m, v in runs.items()})
        for h, r in cis.items():
            s_h, s_c = runs[h]["summary"], runs["classical"]["summary"]
            out.append(f"* {name}, {h} vs classical: solved {s_h['n_solved']}/{s_h['n']} vs "
                       f"{s_c['n_solved']}/{s_c['n']}; over solved agents the hybrid is "
                       f"{_verdict(r.get('solved'))}, ratio {_ci(r.get('solved'))}; counting "
                       f"unsolved agents at the cap it is {_verdict(r.get('capped'))}, ratio "
                       f"{_ci(r.get('capped'))}.")
        if not cis:
            out.append(f"* {name}: not run for both a hybrid and the classical model.")
    for s in ppo_s:
        if not s:
            continue
        lr = next(iter(s.values()))["lr"]
        parts = [f"{n} {v['summary']['n_solved']}/{v['summary']['n']} solved"
                 + (f" (median {v['summary']['median']:g} episodes)"
                    if v["summary"]["n_solved"] else "") for n, v in s.items()]
        out.append(f"* PPO at lr {lr:g}: " + ", ".join(parts) + ".")
    return out


README_BEGIN = "<!-- advantage table: generated by python -m experiments.advantage -->"
README_END = "<!-- end of the advantage table -->"


def readme_section(default: dict | None, tuning: dict, tuned: dict, ppo: list) -> str:
    """The README's "does the advantage hold?" block (between its two markers)."""
    tuned_s, _ = tuned_summaries(ensemble_summaries(default), tuning, tuned)
    lines = [README_BEGIN, ""]
    lines += model_table(ensemble_summaries(default), tuned_s,
                         _group_by_lr([ppo_summaries(p) for p in ppo]))
    lines += ["", ("Episodes to solve over solved agents (solved/seeds: mean ± std, median). "
              "Procedure, bootstrap ratios and the answer: [docs/advantage.md]"
              "(docs/advantage.md)."), "", "![learning-rate sweep](docs/advantage_tuning.png)",
              "", README_END]
    return "\n".join(lines)


def replace_block(text: str, block: str) -> str:
    """``text`` with the part from :data:`README_BEGIN` to :data:`README_END` replaced by
    ``block``; refuses a text without both markers."""
    i, j = text.find(README_BEGIN), text.find(README_END)
    if i < 0 or j < i:
        raise ValueError("the README has no advantage-table markers")
    return text[:i] + block + text[j + len(README_END):]


def plot_tuning(path: Path, tuning: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"hybrid_exact": "tab:blue", "hybrid_ps": "tab:orange", "classical": "tab:green"}
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for m, sw in tuning.items():
        pts = sorted(sw["points"], key=lambda p: p["lr"])
        lr = [p["lr"] for p in pts]
        if "best" in sw:
            mean = [p["mean_capped"] for p in pts]
            a0.plot(lr, mean, "o-", color=colors.get(m), label=m)
            a1.plot(lr, [p["solved_fraction"] for p in pts], "o-", color=colors.get(m))
        else:  # an unfinished sweep: the interval of each mean, solved so far
            mean = [p["hi"] for p in pts]
            a0.errorbar(lr, mean, yerr=[[p["hi"] - p["lo"] for p in pts], [0] * len(pts)],
                        fmt="o--", color=colors.get(m), capsize=3,
                        label=f"{m} (after {sw['episodes_done']} episodes: bounds)")
            a1.plot(lr, [p["n_solved"] / p["n"] for p in pts], "o--", color=colors.get(m))
        if chosen_lr(sw) is not None:
            a0.plot([chosen_lr(sw)], [mean[lr.index(chosen_lr(sw))]], "*", ms=14,
                    color=colors.get(m))
    a0.set_ylabel(f"mean episodes to solve\n(unsolved at {1500})")
    a0.set_title("fair tuning: one lr grid per model at the 1500-episode budget "
                 "(star: chosen)", fontsize=9)
    a0.legend(fontsize=8)
    a1.set_ylabel("solved fraction")
    a1.set_ylim(-0.05, 1.05)
    a1.set_xlabel("learning rate (actor = critic)")
    a1.set_xscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m experiments.advantage", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--default", type=Path, default=Path("runs/ensemble_default/results.json"))
    p.add_argument("--tuning", type=Path, nargs="*",
                   default=[Path(f"runs/tune_{m}/sweep.json") for m in MODELS])
    p.add_argument("--tuned", type=Path, nargs="*",
                   default=[Path(f"runs/tuned_{m}/results.json") for m in MODELS])
    p.add_argument("--ppo", type=Path, nargs="*",
                   default=sorted(Path("runs").glob("ppo*/results.json")))
    p.add_argument("--sweep", type=Path,
                   default=Path("runs/sweep_lr_hybrid_exact/sweep.json"),
                   help="a sweep.json to show as the one-batch sweep (its sweep.png is copied)")
    p.add_argument("--out", type=Path, default=Path("docs/advantage.md"))
    p.add_argument("--readme", type=Path, default=None,
                   help="also regenerate the advantage table of this README (its markers)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    tuning = {}
    for path in args.tuning:
        sw = _load(path)
        if sw is None:  # an unfinished sweep: its --status record, if any
            sw = _load(path.parent / "sweep_status.json")
        if sw is not None:
            tuning[sw["model"]] = sw
    tuned = {str(p): r for p in args.tuned if (r := _load(p)) is not None}
    ppo = [r for p in args.ppo if (r := _load(p)) is not None]
    sweep = _load(args.sweep)
    text = render(_load(args.default), tuning, tuned, ppo, sweep)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    if sweep is not None:
        shutil.copyfile(args.sweep.parent / "sweep.png", args.out.parent / "advantage_sweep.png")
    if tuning:
        plot_tuning(args.out.parent / "advantage_tuning.png", tuning)
    print(f"wrote {args.out}")
    if args.readme is not None:
        try:
            text = replace_block(args.readme.read_text(), readme_section(
                _load(args.default), tuning, tuned, ppo))
        except (OSError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        args.readme.write_text(text)
        print(f"updated {args.readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
