"""Render docs/advantage.md ("does the hybrid advantage hold?") from the runs' outputs.

    python -m experiments.advantage --runs RUNS --readme README.md

Inputs (each optional; a missing one is reported as not run), by default in ``--runs``:

* ``ensemble_default/results.json``: the paper-faithful ensemble (``python -m
  experiments.ensemble --seeds 50 --out RUNS/ensemble_default``); ``--default``.
* ``tune_M/sweep.json`` per model M: the fair tuning (``python -m experiments.sweep --model M
  --seeds S --episodes 1500 --grid lr=... --out RUNS/tune_M``); ``--tuning``.
* ``tuned_M/results.json``: the tuned ensembles (``python -m experiments.ensemble --seeds 50
  --models M --actor-lr LR --critic-lr LR --out RUNS/tuned_M``); ``--tuned``.
* ``ppo_tune_*/results.json``: the PPO tuning, one run per learning rate on the tuning seeds
  (``python -m experiments.ppo --seeds S --lr LR --out RUNS/ppo_tune_LR``);
  ``--ppo-tuning``.
* ``ppo_study_*/results.json``: the PPO study runs, each network at its chosen learning
  rate (``python -m experiments.ppo --networks N --lr LR --out RUNS/ppo_study_N``);
  ``--ppo``.
* ``ppo_reference/results.json``: PureJaxRL's own network, the check of the PPO
  implementation (``python -m experiments.ppo --seeds 8 --networks purejaxrl --out
  RUNS/ppo_reference``); ``--ppo-reference``.
* ``faithful_diag_M/diagnostics.npz``: the collapse diagnostics of the paper-faithful
  configuration (``python -m experiments.sweep --model M --seeds 50 --episodes 1500
  --grid lr=LR --out RUNS/faithful_diag_M``, LR the paper-faithful one); ``--diagnostics``.
* ``tune_hybrid_exact/sweep.json``: the sweep shown as the one-batch example; ``--sweep``.

Every number in the page comes from these files. Figures written beside the page:
``advantage_tuning.png`` (episodes-to-solve and solved fraction against the learning rate
for every model's tuning sweep), ``advantage_collapse.png`` (the collapse diagnostics of
collapsed against solved seeds) and ``advantage_sweep.png`` (the example sweep's figure).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import warnings
from pathlib import Path

import numpy as np

from experiments.ensemble import PAPER
from qjax.agents.ppo_stats import bootstrap_ratio_ci, solve_summary
from qjax.env import CartPoleParams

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
    """Per network in a PPO ``results.json``: solve summaries in episodes and env-steps,
    solve episodes and env-steps, lr, the step budget and the mean last-100 return."""
    out = {}
    for n, v in (results or {}).get("networks", {}).items():
        c = v["config"]
        budget = (c["total_timesteps"] // (c["num_envs"] * c["num_steps"])) \
            * c["num_envs"] * c["num_steps"]
        out[n] = {"summary": v["summary"]["episodes"], "steps": v["summary"]["env_steps"],
                  "solved_episode": v["solved_episode"],
                  "solved_env_steps": v["solved_env_steps"], "lr": c["lr"],
                  "timesteps": c["total_timesteps"], "budget": budget,
                  "seeds": list(results["seeds"]),
                  "last100": float(np.mean(v["last100_mean_return"]))}
    return out


def ppo_choice(runs: list[dict]) -> dict:
    """The PPO learning rate per network from tuning runs (``ppo_summaries`` of each):
    the lowest mean env-steps to solve with unsolved agents counted at the step budget
    (ties: higher mean last-100 return). Returns network -> {"lr", "rows", "on_edge"}."""
    by_net: dict = {}
    for run in runs:
        for n, v in run.items():
            by_net.setdefault(n, []).append(v)
    out = {}
    for n, rows in by_net.items():
        rows = sorted(rows, key=lambda v: v["lr"])
        best = min(rows, key=lambda v: (v["steps"]["mean_capped"], -v["last100"]))
        out[n] = {"lr": best["lr"], "rows": rows,
                  "on_edge": len(rows) > 1 and best["lr"] in (rows[0]["lr"], rows[-1]["lr"])}
    return out


def ppo_final(ppo_s: list[dict], choice: dict) -> dict:
    """Per network, its study run: the one at the tuned learning rate if the network was
    tuned, else its only run (a network with several untuned runs is left out)."""
    out = {}
    for n in dict.fromkeys(n for s in ppo_s for n in s):  # first-seen order, deterministic
        runs = [s[n] for s in ppo_s if n in s]
        if n in choice:
            runs = [v for v in runs if v["lr"] == choice[n]["lr"]]
        if len(runs) == 1:
            out[n] = runs[0]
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
        return "not comparable (no solved agents on one side)"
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
           f"{_seeds_flag(sweep['seeds'])} --episodes {sweep['episodes']} {grid}` trained its "
           f"{n} agents as one batch"
           + (" (its record is of a run resumed from its checkpoints, whose wall time "
              f"counts only that last invocation's {sweep['wall_time_s']:.0f} s)"
              if sweep.get("resumed") else
              f" in {sweep['wall_time_s']:.0f} s of wall time (2 shared CPU cores under "
              "other users' load; compilation included)")
           + f", on seeds {min(sweep['seeds'])}–{max(sweep['seeds'])}:"),
           "", "| " + " | ".join(sweep["grid"]) + " | solved: episodes to solve | "
           "mean, unsolved at the cap |", "|" + "---|" * (len(sweep["grid"]) + 2)]
    for pt in sweep["points"]:
        out.append("| " + " | ".join(f"{pt[k]:g}" for k in sweep["grid"]) + f" | {_fmt(pt)} | "
                   f"{pt['mean_capped']:.1f} |")
    return out + ["", "![sweep](advantage_sweep.png)", ""]


def render(default: dict | None, tuning: dict, tuned: dict, ppo: list,
           sweep: dict | None = None, ppo_tuning: list | None = None,
           collapse: list | None = None, ppo_reference: dict | None = None) -> str:
    """The page's markdown. ``default``/``tuned``: ensemble ``results.json`` contents (tuned:
    name -> results); ``tuning``: model -> ``sweep.json``; ``ppo``: the PPO study runs'
    ``results.json`` contents; ``ppo_tuning``: the PPO tuning runs' (one per learning rate);
    ``collapse``: :func:`collapse_groups` of the paper-faithful diagnostics;
    ``ppo_reference``: the PPO run of PureJaxRL's own network (the implementation check)."""
    faithful = ensemble_summaries(default)
    tuned_s, same = tuned_summaries(faithful, tuning, tuned)
    choice = ppo_choice([ppo_summaries(p) for p in ppo_tuning or []])
    final = ppo_final(_group_by_lr([ppo_summaries(p) for p in ppo]), choice)
    lines = ["# Does the hybrid advantage hold?", "",
             ("Generated by `python -m experiments.advantage` from the runs' outputs; "
             "episodes to solve are mean ± std (ddof=0) and median over solved agents."), ""]
    lines += _procedure_section(tuning)
    lines += ["## Episodes to solve, per model", ""]
    lines += model_table(faithful, tuned_s, final)
    lines += ["", ("Paper-faithful: `python -m experiments.ensemble --seeds 50` as it stands "
              "(the paper's Algorithm 1, learning rates as `experiments.ensemble.TUNED`); "
              "fairly tuned: the same command with each model's learning rate from the "
              "procedure above (`--actor-lr LR --critic-lr LR`); PPO: `python -m "
              "experiments.ppo` at each network's learning rate from its PPO tuning (below)."),
              "", ("Solved: the first episode whose last 100 episodes all reached the maximum "
                   "return (500 at 50 Hz). The ensembles cap at 1500 episodes; PPO runs a "
                   "fixed number of env-steps and counts its episodes in the order they "
                   "end."), ""]
    if same:
        lines += ["Tuned column equal to the paper-faithful run (the tuning chose the learning "
                  "rate it already uses; same config and seeds, so the same run): "
                  + ", ".join(same) + ".", ""]
    borrowed = [m for m in tuned_s if m not in tuning]
    if borrowed:
        lines += ["Tuned column without a sweep of its own (learning rate borrowed, not tuned): "
                  + ", ".join(f"{m} (lr {tuned_s[m]['lr']:g})" for m in borrowed) + ".", ""]
    lines += _ratio_section(faithful, tuned_s, final)
    lines += _ppo_section(choice, final, ppo_summaries(ppo_reference).get("purejaxrl"))
    lines += _collapse_section(collapse or [], default)
    lines += _sweep_section(sweep)
    lines += _answer(faithful, tuned_s, final)
    lines += _reproduce_section(default, tuning, tuned, ppo_tuning or [], ppo, collapse or [],
                                ppo_reference)
    return "\n".join(lines) + "\n"


def _seeds_flag(seeds) -> str:
    seeds = [int(x) for x in seeds]
    return str(len(seeds)) if seeds == list(range(len(seeds))) else ",".join(map(str, seeds))


def _reproduce_section(default, tuning, tuned, ppo_tuning, ppo, collapse,
                       reference=None) -> list[str]:
    """The commands that wrote this page's inputs, read back from the inputs themselves,
    into the layout ``experiments.advantage --runs RUNS`` reads."""
    cmds = []
    if default and "seeds" in default:  # every ensemble results.json records its seeds
        cmds.append("python -m experiments.ensemble --seeds "
                    f"{_seeds_flag(default['seeds'])} --out RUNS/ensemble_default")
    for m, sw in tuning.items():
        grid = " ".join(f"--grid {k}={','.join(f'{v:g}' for v in vals)}"
                        for k, vals in sw["grid"].items())
        cmds.append(f"python -m experiments.sweep --model {m} --seeds "
                    f"{_seeds_flag(sw['seeds'])} --episodes {sw['episodes']} {grid} "
                    f"--out RUNS/tune_{m}")
    for res in tuned.values():
        for m, v in res["models"].items():
            c = v["config"]
            cmds.append(f"python -m experiments.ensemble --seeds {_seeds_flag(res['seeds'])} "
                        f"--models {m} --actor-lr {c['actor_lr']:g} --critic-lr "
                        f"{c['critic_lr']:g} --out RUNS/tuned_{m}")
    runs = [(r, "tune") for r in ppo_tuning] + [(r, "study") for r in ppo]
    for res, kind in runs + ([(reference, "reference")] if reference else []):
        for n, v in res["networks"].items():
            lr = v["config"]["lr"]
            name = {"tune": f"ppo_tune_{n}_{lr:g}", "study": f"ppo_study_{n}",
                    "reference": "ppo_reference"}[kind]
            cmds.append(f"python -m experiments.ppo --seeds {_seeds_flag(res['seeds'])} "
                        f"--networks {n} --lr {lr:g} --timesteps "
                        f"{v['config']['total_timesteps']} --out RUNS/{name}")
    for g in collapse:
        cmds.append(f"python -m experiments.sweep --model {g['model']} --seeds "
                    f"{_seeds_flag(g['seed'])} --episodes {g['returns'].shape[1]} --grid lr={g['lr']:g} "
                    f"--out RUNS/faithful_diag_{g['model']}")
    cmds.append("python -m experiments.advantage --runs RUNS --readme README.md")
    return ["", "## Reproducing this page", "",
            ("The commands that wrote its inputs (read back from them), into the layout "
             "`--runs RUNS` reads; each one resumes where it stopped with `--resume` "
             "(the sweeps and ensembles)."), "", "```", *cmds, "```"]


def model_table(faithful: dict, tuned_s: dict, final: dict) -> list[str]:
    """The per-model table: paper / paper-faithful / fairly tuned / PPO (markdown lines;
    ``final``: network -> its PPO study run, :func:`ppo_final`)."""
    lines = ["| model | paper | ours, paper-faithful | ours, fairly tuned | PPO |",
             "|---|---|---|---|---|"]
    for m in MODELS:
        p = PAPER[m]
        paper = f"{p['mean']} ± {p['std']}" if p["mean"] is not None else p["note"]
        f = _fmt(faithful[m]["summary"]) + f" (lr {faithful[m]['lr']:g})" if m in faithful \
            else "not run"
        t = _fmt(tuned_s[m]["summary"]) + f" (lr {tuned_s[m]['lr']:g})" if m in tuned_s \
            else "not run"
        pp = "not run"
        if m in final:
            v = final[m]
            pp = f"{_fmt(v['summary'])} (lr {v['lr']:g})"
            if v["steps"]["n_solved"]:
                pp += f"; env-steps {_steps(v['steps'])}"
        lines.append(f"| {m} | {paper} | {f} | {t} | {pp} |")
    return lines


def _procedure_section(tuning: dict) -> list[str]:
    out = ["## The fair tuning", "",
           ("One procedure for every model: the paper's actor-critic at the study's own budget "
           "(1500 episodes), one `python -m experiments.sweep` call per model over the same "
           "learning-rate grid (actor and critic tied, `--grid lr=...`), on the same tuning "
           "seeds, disjoint from the study's 0–49; the choice is the grid point with the "
           "lowest mean episodes-to-solve with unsolved agents counted at 1500 (ties: higher "
           "mean return of the last 100 episodes); a choice on an edge of the grid means the "
           "grid must be extended."), ""]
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
                         f"{sw['episodes']} episodes when read (`--status`; `--resume` continues it): "
                         "each mean lies in the "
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


def _ppo_ratios(final: dict) -> dict:
    """PPO hybrid / classical bootstrap ratios: in episodes and env-steps over solved agents,
    and in env-steps with unsolved agents at the step budget."""
    out = {}
    if "classical" not in final:
        return out
    c = final["classical"]
    for h in HYBRIDS:
        if h not in final:
            continue
        v, row = final[h], {}
        for key, name in (("solved_episode", "episodes"), ("solved_env_steps", "steps")):
            a, b = np.asarray(v[key]), np.asarray(c[key])
            if (a >= 0).any() and (b >= 0).any():
                row[name] = bootstrap_ratio_ci(a[a >= 0], b[b >= 0], seed=0)
        a, b = np.asarray(v["solved_env_steps"]), np.asarray(c["solved_env_steps"])
        row["steps_capped"] = bootstrap_ratio_ci(np.where(a >= 0, a, v["budget"]),
                                                 np.where(b >= 0, b, c["budget"]), seed=0)
        out[h] = row
    return out


def _ratio_section(faithful, tuned_s, final) -> list[str]:
    out = ["## Hybrid / classical ratio of mean episodes to solve", "",
           ("Percentile bootstrap, 10 000 resamples of each model's agents "
           "(`qjax.agents.ppo_stats.bootstrap_ratio_ci`); below 1 = the hybrid solves in "
           "fewer episodes."), "",
           ("| configuration | hybrid | ratio over solved agents [95 % CI] | "
           "ratio with unsolved at the cap [95 % CI] |"), "|---|---|---|---|"]
    for name, runs in (("paper-faithful", faithful), ("fairly tuned", tuned_s)):
        cis = ratio_cis({m: {"solved_episode": v["solved_episode"], "cap": v.get("cap")}
                         for m, v in runs.items()})
        for h, r in cis.items():
            out.append(f"| {name} | {h} | {_ci(r.get('solved'))} | {_ci(r.get('capped'))} |")
    ppo_r = _ppo_ratios(final)
    if ppo_r:
        out += ["", ("PPO (each network at its tuned learning rate; PPO has no episode cap, so "
                "the capped ratio is in env-steps with unsolved agents at the step budget):"),
                "", ("| hybrid | episodes, solved agents [95 % CI] | env-steps, solved agents "
                     "[95 % CI] | env-steps, unsolved at the budget [95 % CI] |"),
                "|---|---|---|---|"]
        for h, r in ppo_r.items():
            out.append(f"| {h} | {_ci(r.get('episodes'))} | {_ci(r.get('steps'))} | "
                       f"{_ci(r.get('steps_capped'))} |")
    return out + [""]


def _steps(st: dict) -> str:
    return (f"{st['mean']:.0f} ± {st['std']:.0f} (median {st['median']:g})"
            if st["n_solved"] else "—")


def _seed_range(seeds) -> str:
    return f"{len(seeds)} ({min(seeds)}–{max(seeds)})"


def _ppo_section(choice: dict, final: dict, reference: dict | None = None) -> list[str]:
    if not choice and not final and reference is None:
        return []
    out = ["## PPO", "",
           ("PureJaxRL's CartPole-v1 PPO settings (4 environments × 128 steps per update, "
           "4 epochs × 4 minibatches, GAE λ 0.95, clip 0.2, entropy 0.01, grad-norm 0.5, "
           "annealed Adam); `purejaxrl` is PureJaxRL's own 64-64 tanh network, the check of "
           "the implementation against the published result (return 500 within 5·10^5 "
           "steps). Where qjax differs from PureJaxRL: separate actor and critic networks "
           "(the paper's) under one optimizer; a truncated episode (the 10 s cap) bootstraps "
           "from the value of its final state instead of counting as a termination; "
           "`hybrid_ps` draws fresh shots for every forward pass, so the old and new "
           "policy probabilities of the ratio are independent estimates."), ""]
    if reference is not None:
        st = reference["steps"]
        out += [(f"The check: `purejaxrl` at PureJaxRL's lr {reference['lr']:g}, "
                 f"{reference['timesteps']} env-steps, seeds "
                 f"{_seed_range(reference['seeds'])}: solved {st['n_solved']}/{st['n']} in "
                 f"{_steps(st)} env-steps, mean return of the last 100 episodes "
                 f"{reference['last100']:.1f}."), ""]
    if choice:
        out += [("The learning rate of each network by the tuning procedure above, on the "
                 "tuning seeds, with PPO's own budget (its env-steps; unsolved agents counted "
                 "at the budget): the lowest mean env-steps to solve (ties: higher mean "
                 "last-100 return)."), "",
                ("| network | seeds | lr | solved | env-steps to solve | mean env-steps "
                 "(unsolved at budget) | chosen |"), "|---|---|---|---|---|---|---|"]
        for n, ch in choice.items():
            for v in ch["rows"]:
                st = v["steps"]
                out.append(f"| {n} | {_seed_range(v['seeds'])} | {v['lr']:g} | "
                           f"{st['n_solved']}/{st['n']} | {_steps(st)} | "
                           f"{st['mean_capped']:.0f} | "
                           f"{'**chosen**' if v['lr'] == ch['lr'] else ''} |")
        edges = [n for n, ch in choice.items() if ch["on_edge"]]
        out += ["", "PPO choices on an edge of their grid: "
                + (", ".join(edges) if edges else "none") + ".", ""]
    if final:
        out += ["The study runs:", "",
                ("| network | lr | env-steps | seeds | solved | episodes to solve | "
                 "env-steps to solve | mean return, last 100 episodes |"),
                "|---|---|---|---|---|---|---|---|"]
        for n, v in final.items():
            out.append(f"| {n} | {v['lr']:g} | {v['timesteps']} | "
                       f"{_seed_range(v['seeds'])} | {v['steps']['n_solved']}/"
                       f"{v['steps']['n']} | {_fmt(v['summary'])} | {_steps(v['steps'])} | "
                       f"{v['last100']:.1f} |")
        untuned = [n for n in final if n not in choice]
        if untuned:
            out += ["", "Study runs without a PPO tuning of their own: "
                    + ", ".join(f"{n} (lr {final[n]['lr']:g})" for n in untuned) + "."]
    return out + [""]


def _answer(faithful, tuned_s, final) -> list[str]:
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
    for h, r in _ppo_ratios(final).items():
        v, c = final[h]["steps"], final["classical"]["steps"]
        out.append(f"* PPO, {h} (lr {final[h]['lr']:g}) vs classical (lr "
                   f"{final['classical']['lr']:g}): solved {v['n_solved']}/{v['n']} vs "
                   f"{c['n_solved']}/{c['n']}; in env-steps over solved agents the hybrid is "
                   f"{_verdict(r.get('steps'))}, ratio {_ci(r.get('steps'))}; in episodes "
                   f"{_verdict(r.get('episodes'))}, ratio {_ci(r.get('episodes'))}; in "
                   f"env-steps with unsolved agents at the budget "
                   f"{_verdict(r.get('steps_capped'))}, ratio {_ci(r.get('steps_capped'))}.")
    return out


README_BEGIN = "<!-- advantage table: generated by python -m experiments.advantage -->"
README_END = "<!-- end of the advantage table -->"


def readme_section(default: dict | None, tuning: dict, tuned: dict, ppo: list,
                   ppo_tuning: list | None = None) -> str:
    """The README's "does the advantage hold?" block (between its two markers)."""
    faithful = ensemble_summaries(default)
    tuned_s, _ = tuned_summaries(faithful, tuning, tuned)
    choice = ppo_choice([ppo_summaries(p) for p in ppo_tuning or []])
    final = ppo_final(_group_by_lr([ppo_summaries(p) for p in ppo]), choice)
    lines = [README_BEGIN, ""]
    lines += model_table(faithful, tuned_s, final)
    lines += ["", ("Episodes to solve over solved agents (solved/seeds: mean ± std, median). "
              "Procedure, bootstrap ratios, PPO in env-steps, why seeds collapse and the "
              "answer: [docs/advantage.md](docs/advantage.md)."), "",
              "![learning-rate sweep](docs/advantage_tuning.png)", "", README_END]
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


# ------------------------------------------------------------------ collapse diagnostics

#: Episodes of the collapse statistics: before the earliest possible solve (the 100-episode
#: window), so every agent of both groups is still training in all of them.
COLLAPSE_WINDOW = (51, 100)
_DIAG = ("entropy", "max_abs_logit", "theta_step", "head_step")


def parameter_steps(theta: np.ndarray, head_norm: np.ndarray) -> dict:
    """Per agent and episode, how far the episode's update moved the actor: ``theta_step``
    ``|θ_{e+1} - θ_e|`` (the difference wrapped to ``(-π, π]``) and ``head_step``
    ``|‖head‖_{e+1} - ‖head‖_e|`` (``(agents, episodes - 1)``; NaN where either is)."""
    d = np.diff(np.asarray(theta, np.float64), axis=1)
    return {"theta_step": np.abs(np.angle(np.exp(1j * d))),
            "head_step": np.abs(np.diff(np.asarray(head_norm, np.float64), axis=1))}


def collapse_groups(diag: dict, model: str, max_return: float | None = None) -> list[dict]:
    """Per learning rate of a sweep's ``diagnostics.npz`` (as a dict of arrays) that has
    solved and unsolved agents: the per-agent series of the collapse diagnostics
    (:data:`_DIAG`) and the returns, with the agents' solve episodes, and the final head
    (``final_logit_gap``, ``final_live_units``, ``head_z``) where the file has it. With
    ``max_return``, a solved agent's returns after its solve episode are held at it (it
    passed the criterion and stopped training)."""
    steps = parameter_steps(diag["theta"], diag["head_norm"])
    returns = np.asarray(diag["returns"], np.float64).copy()
    if max_return is not None:  # a solved agent stopped training: held at the maximum
        for i in np.flatnonzero(diag["solved_episode"] >= 0):
            returns[i, diag["solved_episode"][i]:] = max_return
    series = {"returns": returns, "entropy": diag["entropy"],
              "max_abs_logit": diag["max_abs_logit"], **steps}
    out = []
    for lr in np.unique(diag["grid_lr"]):
        m = diag["grid_lr"] == lr
        se = diag["solved_episode"][m]
        if (se >= 0).any() and (se < 0).any():
            head = {k: diag[k][m] for k in ("final_logit_gap", "final_live_units")
                    if k in diag}
            if "head_z" in diag:
                head["head_z"] = diag["head_z"]
            out.append({"model": model, "lr": float(lr), "solved_episode": se,
                        "seed": diag["seed"][m], **head,
                        "returns_played": np.asarray(diag["returns"], np.float64)[m],
                        **{k: np.asarray(v, np.float64)[m] for k, v in series.items()}})
    return out


def collapse_stats(group: dict, window=COLLAPSE_WINDOW) -> dict:
    """Solved against unsolved agents of one group: per quantity, the median over agents of
    each agent's median over the episodes ``window`` (1-based, inclusive), and the fraction
    of unsolved agents whose policy is deterministic at the end (mean entropy of their last
    100 episodes below 0.01 nats) and whose parameters stopped (median θ and head step of
    their last 100 episodes below 1e-4); with the final head, per group the fraction whose
    final actor picks one action for every PQC output ``z`` in [-1, 1] (the logit gap has
    one sign), the median number of live hidden units and the median of the largest
    ``|logit gap|`` over ``z``."""
    with warnings.catch_warnings():  # a run shorter than the window: NaN, not a warning
        warnings.simplefilter("ignore", RuntimeWarning)
        return _collapse_stats(group, window)


def _collapse_stats(group: dict, window) -> dict:
    a, b = window
    solved = group["solved_episode"] >= 0
    out = {"n_solved": int(solved.sum()), "n_unsolved": int((~solved).sum())}
    for k in ("returns", *_DIAG):
        per_agent = np.nanmedian(group[k][:, a - 1:b], axis=1)
        out[k] = {"solved": float(np.nanmedian(per_agent[solved])),
                  "unsolved": float(np.nanmedian(per_agent[~solved]))}
    last = {k: group[k][~solved, -100:] for k in ("entropy", "theta_step", "head_step")}
    out["unsolved_deterministic"] = float((np.nanmean(last["entropy"], 1) < 0.01).mean())
    stopped = np.nanmedian(last["head_step"], 1) < 1e-4
    if np.isfinite(last["theta_step"]).any():
        stopped &= np.nanmedian(last["theta_step"], 1) < 1e-4
    out["unsolved_stopped"] = float(stopped.mean())
    if "final_logit_gap" in group:
        gap = group["final_logit_gap"]
        one_action = (gap > 0).all(1) | (gap < 0).all(1)
        live = group["final_live_units"]
        out["one_action"] = {"solved": float(one_action[solved].mean()),
                             "unsolved": float(one_action[~solved].mean())}
        out["live_units"] = {"solved": float(np.median(live[solved])),
                             "unsolved": float(np.median(live[~solved]))}
        big = np.abs(gap).max(1)
        out["max_gap"] = {"solved": float(np.median(big[solved])),
                          "unsolved": float(np.median(big[~solved]))}
    return out


def same_run(group: dict, default: dict | None) -> str:
    """How far a diagnostics group reproduces the paper-faithful ensemble (same model, lr
    and seeds): the seeds whose solve episodes agree, or why they are not comparable."""
    v = (default or {}).get("models", {}).get(group["model"])
    if v is None or v["config"]["actor_lr"] != group["lr"] \
            or list(map(int, default.get("seeds", []))) != group["seed"].tolist():
        return "not the paper-faithful ensemble's run"
    se = np.asarray(v["solved_episode"])
    same = int((se == group["solved_episode"]).sum())
    out = (f"solve episodes equal to the paper-faithful ensemble's for {same} of {se.size} "
           f"seeds (the ensemble: {int((se >= 0).sum())} solved)")
    ens = np.array([[np.nan if x is None else x for x in row] for row in v["returns"]])
    ours = group["returns_played"][:, :ens.shape[1]]
    diff = [(int(s), int(np.flatnonzero(row)[0]) + 1) for s, row in
            zip(group["seed"], ~((ens == ours) | (np.isnan(ens) & np.isnan(ours))))
            if row.any()]
    if diff:
        out += "; returns differ for seeds " + ", ".join(
            f"{s} (from episode {e})" for s, e in diff) + ", identical before"
    return out


def _collapse_section(groups: list[dict], default: dict | None = None) -> list[str]:
    if not groups:
        return []
    a, b = COLLAPSE_WINDOW
    out = ["## Why seeds collapse", "",
           ("The trainer's per-episode diagnostics (`qjax.agents.state.EpisodeMetrics`) of "
           "the paper-faithful configuration, seeds 0–49 (`python -m experiments.sweep "
           "--model M --seeds 50 --episodes 1500 --grid lr=LR`, which writes them to "
           "`diagnostics.npz`); collapsed = unsolved at the cap. θ step and head step: how "
           "far one episode's update moved the actor's PQC angle and the norm of its dense "
           f"head. Medians over agents of each agent's median over episodes {a}–{b} (no "
           "agent can solve before episode 100, so both groups are complete):"), "",
           ("| model | lr | agents (solved / collapsed) | return | entropy (nats) | "
            "max \\|logit\\| | θ step | head step | final actor: one action for every z | "
            "final: max \\|logit gap\\| over z | final live hidden units | "
            "collapsed: deterministic / stopped at the end |"),
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def pair(s, k, fmt="{:.3g}"):
        if k not in s:
            return "—"
        return f"{fmt.format(s[k]['solved'])} / {fmt.format(s[k]['unsolved'])}"

    for g in groups:
        s = collapse_stats(g)
        out.append(f"| {g['model']} | {g['lr']:g} | {s['n_solved']} / {s['n_unsolved']} | "
                   f"{pair(s, 'returns', '{:.0f}')} | {pair(s, 'entropy')} | "
                   f"{pair(s, 'max_abs_logit')} | {pair(s, 'theta_step')} | "
                   f"{pair(s, 'head_step')} | {pair(s, 'one_action', '{:.0%}')} | "
                   f"{pair(s, 'max_gap', '{:.0f}')} | "
                   f"{pair(s, 'live_units', '{:g}')} | "
                   f"{s['unsolved_deterministic']:.0%} / {s['unsolved_stopped']:.0%} |")
    return out + ["", ("Each cell: solved / collapsed. Final actor: the parameters at the solve "
                  "episode or at the cap; one action for every z: its logit gap "
                  "(action 1 minus action 0) has one sign over the PQC's whole output range "
                  "z ∈ [-1, 1], so no state can change its choice (greedy); live hidden "
                  "units: of the head's 32 ReLU units, those active for some z ∈ [-1, 1]. "
                  "Deterministic: mean entropy of the last 100 episodes below 0.01 nats; "
                  "stopped: median θ step and head step of the last 100 episodes below "
                  "1e-4."), "",
                  *[f"{g['model']}: {same_run(g, default)}." for g in groups],
                  ("(The sweep and the ensemble train the same configuration and seeds "
                   "through differently composed batches.)"), "",
                  "![collapse diagnostics](advantage_collapse.png)", ""]


def plot_collapse(path: Path, groups: list[dict], episodes: int = 300) -> None:
    """One row per group, one column per diagnostic: the solved agents' median and 10–90 %
    band against the episode (an agent leaves them at its solve episode; its return is held
    at the maximum), every collapsed
    agent as a thin line; log axes floored at 1e-6."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    titles = {"entropy": "policy entropy (nats)", "max_abs_logit": "max |logit| in episode",
              "theta_step": "|Δθ| per update (rad)", "head_step": "|Δ‖head‖| per update",
              "returns": "return"}
    cols = ("returns", *_DIAG)
    gap = any("final_logit_gap" in g for g in groups)
    fig, axes = plt.subplots(len(groups), len(cols) + gap,
                             figsize=(3.2 * (len(cols) + gap), 2.6 * len(groups)),
                             squeeze=False)
    for r, g in enumerate(groups):
        solved = g["solved_episode"] >= 0
        for c, k in enumerate(cols):
            ax = axes[r, c]
            y = g[k][:, :episodes]
            x = np.arange(1, y.shape[1] + 1)
            with warnings.catch_warnings():  # episodes after every solved agent stopped
                warnings.simplefilter("ignore", RuntimeWarning)
                lo, med, hi = np.nanpercentile(y[solved], [10, 50, 90], axis=0)
            ax.fill_between(x, lo, hi, color="tab:blue", alpha=0.25, lw=0)
            ax.plot(x, med, color="tab:blue", lw=1.5,
                    label=f"solved ({solved.sum()}): median, 10–90 %")
            for i, row in enumerate(y[~solved]):
                ax.plot(x, row, color="tab:red", lw=0.6, alpha=0.7,
                        label=f"collapsed ({(~solved).sum()})" if i == 0 else None)
            if k in ("entropy", "theta_step", "head_step"):  # underflows: floor shown
                ax.set_yscale("log")
                ax.set_ylim(bottom=1e-6)
            if r == 0:
                ax.set_title(titles[k], fontsize=9)
            if c == 0:
                ax.set_ylabel(f"{g['model']}, lr {g['lr']:g}", fontsize=9)
                ax.legend(fontsize=6, loc="center right")
            if r == len(groups) - 1:
                ax.set_xlabel("episode")
        if gap and "final_logit_gap" in g:
            ax = axes[r, len(cols)]
            z, y = g["head_z"], g["final_logit_gap"]
            y = y * np.where(y[:, :1] < 0, -1.0, 1.0)  # oriented: every agent's > 0 at z = -1
            lo, med, hi = np.percentile(y[solved], [10, 50, 90], axis=0)
            ax.fill_between(z, lo, hi, color="tab:blue", alpha=0.25, lw=0)
            ax.plot(z, med, color="tab:blue", lw=1.5)
            for row in y[~solved]:
                ax.plot(z, row, color="tab:red", lw=0.6, alpha=0.7)
            ax.axhline(0, color="k", lw=0.5)
            ax.set_yscale("symlog", linthresh=1.0)
            if r == 0:
                ax.set_title("final actor: ±(logit 1 − logit 0), + at z = −1", fontsize=9)
            if r == len(groups) - 1:
                ax.set_xlabel("PQC output z")
    seeds = np.concatenate([g["seed"] for g in groups])
    fig.suptitle(f"collapsed (unsolved at the cap) against solved agents, seeds "
                 f"{seeds.min()}–{seeds.max()}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def load_diagnostics(path: Path) -> list[dict]:
    """The collapse groups of one sweep directory's ``diagnostics.npz`` (model from its
    ``sweep.json``); [] if either file is missing."""
    sw = _load(Path(path).parent / "sweep.json")
    if sw is None or not Path(path).is_file():
        return []
    with np.load(path, allow_pickle=False) as f:
        diag = {k: f[k] for k in f.files}
    c = sw["base_config"]
    env = CartPoleParams(frequency_hz=c["frequency_hz"], episode_seconds=c["episode_seconds"])
    return collapse_groups(diag, sw["model"], float(env.max_return))


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m experiments.advantage", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=Path, default=Path("runs"),
                   help="the runs' directory, laid out as the module docstring says "
                        "(default runs); the other inputs default to paths in it")
    p.add_argument("--default", type=Path, default=None)
    p.add_argument("--tuning", type=Path, nargs="*", default=None)
    p.add_argument("--tuned", type=Path, nargs="*", default=None)
    p.add_argument("--ppo", type=Path, nargs="*", default=None)
    p.add_argument("--ppo-tuning", type=Path, nargs="*", default=None)
    p.add_argument("--diagnostics", type=Path, nargs="*", default=None)
    p.add_argument("--ppo-reference", type=Path, default=None)
    p.add_argument("--sweep", type=Path, default=None,
                   help="a sweep.json to show as the one-batch sweep (its sweep.png is copied)")
    p.add_argument("--out", type=Path, default=Path("docs/advantage.md"))
    p.add_argument("--readme", type=Path, default=None,
                   help="also regenerate the advantage table of this README (its markers)")
    args = p.parse_args(argv)
    r = args.runs
    defaults = {
        "default": r / "ensemble_default" / "results.json",
        "tuning": [r / f"tune_{m}" / "sweep.json" for m in MODELS],
        "tuned": [r / f"tuned_{m}" / "results.json" for m in MODELS],
        "ppo": sorted(r.glob("ppo_study_*/results.json")),
        "ppo_tuning": sorted(r.glob("ppo_tune_*/results.json")),
        "diagnostics": [r / f"faithful_diag_{m}" / "diagnostics.npz" for m in MODELS],
        "ppo_reference": r / "ppo_reference" / "results.json",
        "sweep": r / "tune_hybrid_exact" / "sweep.json"}
    for k, v in defaults.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    return args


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
    ppo_tuning = [r for p in args.ppo_tuning if (r := _load(p)) is not None]
    collapse = [g for p in args.diagnostics for g in load_diagnostics(p)]
    sweep = _load(args.sweep)
    text = render(_load(args.default), tuning, tuned, ppo, sweep, ppo_tuning, collapse,
                  _load(args.ppo_reference))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    if sweep is not None:
        shutil.copyfile(args.sweep.parent / "sweep.png", args.out.parent / "advantage_sweep.png")
    if tuning:
        plot_tuning(args.out.parent / "advantage_tuning.png", tuning)
    if collapse:
        plot_collapse(args.out.parent / "advantage_collapse.png", collapse)
    print(f"wrote {args.out}")
    if args.readme is not None:
        try:
            text = replace_block(args.readme.read_text(), readme_section(
                _load(args.default), tuning, tuned, ppo, ppo_tuning))
        except (OSError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        args.readme.write_text(text)
        print(f"updated {args.readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
