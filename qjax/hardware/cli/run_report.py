"""The tables and the figure of ``python -m qjax.hardware.run`` (from its rows)."""

from __future__ import annotations

from pathlib import Path

from qjax.hardware.loop import PAPER_IQM_STACK, PAPER_LOW_LEVEL, PAPER_SCORE

__all__ = ["format_ratios", "format_realtime", "format_table", "plot", "plot_realtime"]


def format_ratios(rows: list[dict]) -> str:
    """Table 2 of the paper for several backends: iterations/s of each and their ratio.

    The first backend is the numerator of every ratio. *measured*: this run's loop (wall
    clock per step, the backend's simulator included, no device wait). *model*: the latency
    model fitted to Table 2 (:func:`qjax.hardware.timing.program_model`: this program's
    reset wait and mode) for the low-level path, over the IQM stack's modelled time per step
    (``ExecResult.info["iqm_stack_model_s"]``), where an ``iqm`` backend ran. *paper*:
    Table 2's low-level over IQM-stack rates.
    """
    names = list(dict.fromkeys(r["backend"] for r in rows))
    if len(names) < 2:
        return ""
    first = names[0]
    head = (f"{'shots':>5} | {first + ' it/s':>14} {'other':>9} {'it/s':>8} {'ratio':>8} | "
            f"{'model LL':>8} {'IQM':>6} {'ratio':>6} | {'paper LL':>8} {'IQM':>6} {'ratio':>6}")
    title = f"Table 2 style: iterations/s of each backend, ratio = {first} / "
    lines = [title + " or ".join(names[1:]), head, "-" * len(head)]
    dash = f"{'-':>8} {'-':>6} {'-':>6}"
    for shots in dict.fromkeys(r["shots"] for r in rows):
        by = {r["backend"]: r for r in rows if r["shots"] == shots}
        a = by.get(first)
        for b in names[1:]:
            if a is None or b not in by:
                continue
            r = by[b]
            model = paper = dash
            stack = r.get("model_iqm_stack_it_s")
            if stack:
                low = a["model_low_level_it_s"]
                model = f"{low:>8.2f} {stack:>6.3f} {low / stack:>5.1f}x"
                pl, pi = a["paper_low_level_it_s"], r["paper_iqm_stack_it_s"]
                if pl and pi:
                    paper = f"{pl:>8.2f} {pi:>6.3f} {pl / pi:>5.1f}x"
            lines.append(f"{shots:>5} | {a['loop_it_s']:>14.2f} {b:>9} {r['loop_it_s']:>8.2f} "
                         f"{a['loop_it_s'] / r['loop_it_s']:>7.1f}x | {model} | {paper}")
    lines.append("(it/s: this run's loop, wall clock per step with the backend's simulator and "
                 "no device wait; model LL: qjax.hardware.timing's fit to Table 2 for this "
                 "program; IQM: the IQM stack, modelled / the paper's)")
    return "\n".join(lines)


def format_table(rows: list[dict], max_steps: int) -> str:
    head = (f"{'backend':>9} {'shots':>5} | {'host it/s':>9} {'host ms':>7} | {'device it/s':>11} "
            f"{'projected':>9} {'paper':>6} | {'loop it/s':>9} | {'bytes':>6} | "
            f"{'score':>15} {'paper':>5}")
    lines = [head, "-" * len(head)]
    for r in rows:
        paper = r["paper_iqm_stack_it_s" if r["backend"] == "iqm" else "paper_low_level_it_s"]
        ps = r["paper_score"]
        lines.append(
            f"{r['backend']:>9} {r['shots']:>5} | {r['host_it_s']:>9.0f} {r['host_ms_mean']:>7.3f} | "
            f"{r['device_it_s']:>11.2f} {r['projected_it_s']:>9.2f} "
            f"{(f'{paper:.2f}' if paper else '-'):>6} | {r['loop_it_s']:>9.1f} | "
            f"{r['bytes_per_step']:>6.0f} | "
            f"{r['score_mean']:>7.1f} ± {r['score_std']:>5.1f} "
            f"{(f'{ps:.0f}' if ps else '-'):>5}")
    lines.append(f"(score: steps balanced of {max_steps}; paper = VTT Q5, Table 2 (low-level "
                 "path; IQM stack for iqm) and §3.3; projected = 1/(host + device), no upload "
                 "latency)")
    ratios = format_ratios(rows)
    if ratios:
        lines += ["", ratios]
    return "\n".join(lines)


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 5.2))
    for b in sorted({r["backend"] for r in rows}):
        rs = [r for r in rows if r["backend"] == b]
        s = [r["shots"] for r in rs]
        if b != "iqm":  # the standard stack's step is not host + our program's device time
            ax1.plot(s, [r["device_it_s"] for r in rs], "o-", label=f"{b}: device-limited")
            ax1.plot(s, [r["projected_it_s"] for r in rs], "s--", label=f"{b}: host + device")
        ax1.plot(s, [r["loop_it_s"] for r in rs], "^:", label=f"{b}: this run's loop")
        if b == "iqm" and all(r.get("model_iqm_stack_it_s") for r in rs):
            ax1.plot(s, [r["model_iqm_stack_it_s"] for r in rs], "d-.",
                     label="model: IQM stack (VTT Q5 fit)")
        ax2.errorbar(s, [r["score_mean"] for r in rs], yerr=[r["score_std"] for r in rs],
                     fmt="o-", capsize=4, label=b)
    ps = sorted(PAPER_LOW_LEVEL)
    first = rows[0]["backend"]
    rs = [r for r in rows if r["backend"] == first]
    if all(r["model_low_level_it_s"] is not None for r in rs):  # a pulse program
        ax1.plot([r["shots"] for r in rs], [r["model_low_level_it_s"] for r in rs], "v-",
                 color="tab:gray", label="model: low-level path on the paper's link (timing fit)")
    ax1.plot(ps, [PAPER_LOW_LEVEL[s] for s in ps], "kx-", label="paper: low-level (VTT Q5)")
    ax1.plot(ps, [PAPER_IQM_STACK[s] for s in ps], "k+--", label="paper: IQM stack")
    ax1.set_xscale("log", base=2)
    ax1.set_yscale("log")
    ax1.set_xlabel("shots per step")
    ax1.set_ylabel("iterations / s")
    ax1.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    ax1.set_title("(a) iteration rate")
    ax2.plot(ps, [PAPER_SCORE[s] for s in ps], "kx--", label="paper (VTT Q5, 50 Hz)")
    max_score = max(r["scores"] and max(r["scores"]) for r in rows)
    ax2.axhline(max(max_score, 500), color="r", lw=1)
    ax2.set_xscale("log", base=2)
    ax2.set_xlabel("shots per step")
    ax2.set_ylabel("episode score (steps)")
    ax2.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    ax2.set_title("(b) inference score")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


BALANCE_FRACTION = 0.95  # "balances": mean score >= 95 % of the episode's steps
MAX_MISS_FRACTION = 0.01  # "in time": at most 1 % of the steps missed their deadline


def format_realtime(rows: list[dict]) -> str:
    """Real-time mode: score and deadline misses per backend, shot count and control
    frequency, and the highest frequency at which the agent still balances in time."""
    head = (f"{'backend':>9} {'shots':>5} {'f Hz':>6} | {'score':>15} {'of':>5} | "
            f"{'misses/episode':>14} {'miss %':>6} | {'balances':>8} {'in time':>7}")
    lines = [(f"Real time: each step paced at 1/f, the emulator's device time waited out; "
              f"balances = mean score >= {BALANCE_FRACTION:.0%} of the episode's steps; in "
              f"time = at most {MAX_MISS_FRACTION:.0%} of the steps missed their deadline"),
             head, "-" * len(head)]
    best: dict = {}
    for r in sorted(rows, key=lambda r: (r["backend"], r["shots"], r["frequency_hz"])):
        ok = r["score_mean"] >= BALANCE_FRACTION * r["max_steps"]
        misses = sum(r["deadline_misses"]) / max(len(r["deadline_misses"]), 1)
        frac = sum(r["deadline_misses"]) / max(r["steps"], 1)
        in_time = frac <= MAX_MISS_FRACTION
        lines.append(f"{r['backend']:>9} {r['shots']:>5} {r['frequency_hz']:>6g} | "
                     f"{r['score_mean']:>7.1f} ± {r['score_std']:>5.1f} {r['max_steps']:>5} | "
                     f"{misses:>14.1f} {100 * frac:>6.1f} | {'yes' if ok else 'no':>8} "
                     f"{'yes' if in_time else 'no':>7}")
        key = (r["backend"], r["shots"])
        best.setdefault(key, None)
        if ok and in_time and (best[key] is None or r["frequency_hz"] > best[key]):
            best[key] = r["frequency_hz"]
    lines.append("highest control frequency at which the agent balances in time: " + "; ".join(
        f"{b} {s} shots: {'none' if f is None else f'{f:g} Hz'}" for (b, s), f in best.items()))
    return "\n".join(lines)


def plot_realtime(rows: list[dict], path: Path, title: str) -> None:
    """Real-time mode: score (fraction of the episode balanced) and missed deadlines against
    the control frequency, one line per backend and shot count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.8))
    for key in dict.fromkeys((r["backend"], r["shots"]) for r in rows):
        rs = sorted((r for r in rows if (r["backend"], r["shots"]) == key),
                    key=lambda r: r["frequency_hz"])
        f = [r["frequency_hz"] for r in rs]
        ax1.errorbar(f, [r["score_mean"] / r["max_steps"] for r in rs],
                     yerr=[r["score_std"] / r["max_steps"] for r in rs], fmt="o-", capsize=3,
                     label=f"{key[0]}, {key[1]} shots")
        ax2.plot(f, [100 * sum(r["deadline_misses"]) / max(r["steps"], 1) for r in rs], "s--",
                 label=f"{key[0]}, {key[1]} shots")
    ax1.axhline(BALANCE_FRACTION, color="r", lw=1, label=f"balances ({BALANCE_FRACTION:.0%})")
    ax2.axhline(100 * MAX_MISS_FRACTION, color="r", lw=1,
                label=f"in time (≤ {MAX_MISS_FRACTION:.0%})")
    for ax, ylabel in ((ax1, "score / steps of the 10 s episode"),
                       (ax2, "missed deadlines (% of steps)")):
        ax.set_xscale("log")
        ax.set_xlabel("control frequency (Hz)")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.25)
    ax1.set_title("(a) score against the control frequency")
    ax2.set_title("(b) deadline misses")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
