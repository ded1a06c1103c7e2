"""``python -m qjax.hardware.timing``: the latency model's report, figure and JSON.

The model and its fit are :mod:`qjax.hardware.timing`; this module formats its numbers,
draws the figure and writes the files.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from qjax.hardware.timing import (
    _PULSES,
    PAPER_IQM_STACK_HZ,
    PAPER_IQM_STACK_STD_HZ,
    PAPER_LOW_LEVEL_HZ,
    PAPER_LOW_LEVEL_STD_HZ,
    PAPER_SHOTS,
    Fit,
    LatencyModel,
    ShotPhysics,
    _pos,
    _shots,
    fit_fixed_cost,
    fit_low_level,
    lean_loop_rates,
    max_fixed_overhead_s,
    max_shots,
    measure_default_step_s,
    scenarios,
)
from qjax.hardware.zhinst_plan import step_round_trips

__all__ = ["main", "plot", "report"]


def _fmt_hz(v: float) -> str:
    return f"{v:8.3f}" if v < 100 else f"{v:8.1f}"


def report(fit: Fit, *, iqm_fixed: tuple[float, float, tuple[float, ...]] | None = None,
           shots: Sequence[int] = PAPER_SHOTS, active_reset_s: float = 5e-6,
           goals_hz: Sequence[float] = (20.0, 50.0), lean_transfer_s: float = 1e-3,
           host_note: str = "given") -> str:
    """The text that ``python -m qjax.hardware.timing`` prints (a flat sequence of report
    lines, longer than a screen on purpose)."""
    m = fit.model
    sc = scenarios(m, active_reset_s=active_reset_s)
    lines = []
    w = lines.append
    w("Latency model of one iteration (low-level path), fitted to the paper's Table 2")
    w(f"  t(N) = {fit.intercept_s * 1e3:.1f} ms (± {fit.intercept_std_s * 1e3:.1f}) "
      f"+ N × {fit.slope_s * 1e6:.1f} µs (± {fit.slope_std_s * 1e6:.1f})   [least squares in time]")
    w(f"  fixed  = host {m.host_compile_s * 1e3:.3f} ms ({host_note}) + upload "
      f"{m.traffic.bytes} B / {m.link_rate_bytes_per_s / 1e6:g} MB/s (given) + "
      f"{m.traffic.n_transfers} round trips × {m.transfer_latency_s * 1e3:.2f} ms (fitted)")
    w(f"  per shot = {m.physics.n_pulses} × {m.physics.pulse_duration_s * 1e9:g} ns + "
      f"{m.physics.readout_duration_s * 1e6:g} µs readout + "
      f"{m.physics.reset_wait_s * 1e6:g} µs reset = {m.physics.shot_s * 1e6:.2f} µs physics "
      f"+ {m.shot_overhead_s * 1e6:.1f} µs overhead (fitted)")
    p398 = _PULSES * m.physics.pulse_duration_s + m.physics.readout_duration_s + 398e-6
    w(f"  which reset did Table 2 use? slope {fit.slope_s * 1e6:.1f} µs/shot vs physics "
      f"{p398 * 1e6:.2f} µs at 398 µs (overhead {(fit.slope_s - p398) * 1e6:+.1f} µs: "
      f"impossible) and {m.physics.shot_s * 1e6:.2f} µs at "
      f"{m.physics.reset_wait_s * 1e6:g} µs (overhead {m.shot_overhead_s * 1e6:+.1f} µs): "
      f"{m.physics.reset_wait_s * 1e6:g} µs")
    w("  residuals (measured − model): " + ", ".join(
        f"{n}: {rs * 1e3:+.1f} ms / {rh:+.3f} Hz"
        for n, rs, rh in zip(fit.shots, fit.residual_s, fit.residual_hz, strict=True))
      + f"   (rms {fit.rms_residual_s * 1e3:.1f} ms)")
    if iqm_fixed is not None:
        a, sa, res = iqm_fixed
        w(f"  IQM stack: t(N) = {a:.3f} s (± {sa:.3f}, fitted) + N × {m.per_shot_s() * 1e6:.1f} µs"
          " (shared); residuals " + ", ".join(f"{r * 1e3:+.0f} ms" for r in res))
    w("")
    cols = ["paper LL", "model", "ceiling", "IQM pap", "IQM mod", "CT-only", "rst 398",
            "rst 220", "active", "restless", "rl+CT"]
    w(f"  {'shots':>6} " + " ".join(f"{c:>8}" for c in cols) + "   [iterations / s]")
    paper = dict(zip(PAPER_SHOTS, PAPER_LOW_LEVEL_HZ, strict=True))
    paper_iqm = dict(zip(PAPER_SHOTS, PAPER_IQM_STACK_HZ, strict=True))
    for n in shots:
        vals = [paper.get(n, float("nan")), float(m.rate_hz(n)), float(m.ceiling_hz(n)),
                paper_iqm.get(n, float("nan")),
                (1.0 / (iqm_fixed[0] + n * m.per_shot_s())) if iqm_fixed else float("nan")]
        vals += [float(sc[k].rate_hz(n)) for k in ("CT-only upload", "reset 398 us",
                                                   "reset 220 us", "active reset", "restless",
                                                   "restless + CT-only")]
        w(f"  {n:>6} " + " ".join("     n/a" if math.isnan(v) else _fmt_hz(v) for v in vals))
    w("  ceilings (shots only, no overhead): " + ", ".join(
        f"{k} {float(sc[k].ceiling_hz(max(shots))):.1f} Hz"
        for k in ("reset 398 us", "reset 220 us", "active reset", "restless"))
      + f" at {max(shots)} shots (active reset = {active_reset_s * 1e6:g} µs)")
    w("")
    n_goal = max(shots)
    w(f"  Tens-of-Hz goal at {n_goal} shots: largest fixed cost per iteration (host + upload + "
      "round trips) that still reaches the rate; fitted fixed cost is "
      f"{m.fixed_s() * 1e3:.1f} ms ({m.replace(traffic=sc['CT-only upload'].traffic).fixed_s() * 1e3:.1f}"
      " ms CT-only)")
    w("  (each cell: with the fitted per-shot overhead / with the shot physics alone; "
      "'none': the shots alone are too slow)")
    w(f"  {'reset':>14} {'per shot':>10} " + " ".join(f"{f'{g:g} Hz':>17}" for g in goals_hz))
    for k in ("reset 398 us", "reset 220 us", "active reset", "restless"):
        s = sc[k]
        cells = []
        for g in goals_hz:
            a1 = max_fixed_overhead_s(s, shots=n_goal, target_hz=g) * 1e3
            a2 = max_fixed_overhead_s(s, shots=n_goal, target_hz=g, with_shot_overhead=False) * 1e3
            cells.append(f"{_budget(a1):>8}/{_budget(a2):<8}")
        w(f"  {k:>14} {s.per_shot_s() * 1e6:8.1f}µs " + " ".join(f"{c:>17}" for c in cells))
    lean = m.replace(transfer_latency_s=lean_transfer_s)
    lsc = scenarios(lean, active_reset_s=active_reset_s)
    w(f"  with the fitted {m.fixed_s() * 1e3:.0f} ms fixed cost no reset scheme reaches "
      f"{min(goals_hz):g} Hz at any shot count (max shots: " + ", ".join(
          f"{g:g} Hz → {max_shots(sc['restless + CT-only'], target_hz=g)}" for g in goals_hz)
      + " even restless + CT-only)")
    w(f"  a lean loop (round trips of {lean_transfer_s * 1e3:g} ms, host "
      f"{lean.host_compile_s * 1e3:g} ms) gives max shots: " + "; ".join(
          f"{k}: " + ", ".join(f"{g:g} Hz → {max_shots(lsc[k], target_hz=g)}" for g in goals_hz)
          for k in ("reset 220 us", "active reset", "restless + CT-only")))
    w("")
    lean_rt = step_round_trips("lean", "waveforms")
    w(f"  The zhinst backend's lean plan: {len(lean_rt)} round trips per step "
      f"({'; '.join(lean_rt)}) against {m.traffic.n_transfers} in the fitted loop; "
      "iterations / s (waveform mode, fitted host, bytes and per-shot overhead)")
    rates = lean_loop_rates(m, shots=shots, round_trips_s=(m.transfer_latency_s, 1e-3))
    w(f"  {'reset':>14} {'round trip':>10} " + " ".join(f"{n:>8}" for n in shots))
    for scheme, by_rt in rates.items():
        for rt, by_n in by_rt.items():
            w(f"  {scheme:>14} {rt * 1e3:>8.2f}ms " + " ".join(_fmt_hz(by_n[n]) for n in shots))
    return "\n".join(lines)


def _budget(ms: float) -> str:
    return "none" if ms <= 0 else f"{ms:.1f}ms"


def plot(fit: Fit, path: str | Path, *, iqm_fixed=None, active_reset_s: float = 5e-6,
         goals_hz: Sequence[float] = (20.0, 50.0), lean_transfer_s: float = 1e-3) -> Path:
    """Two panels: (a) iterations/s vs shots (paper, model, ceilings, what-ifs, goal band);
    (b) the time budget of one 1024-shot iteration per scenario against the goal rates
    (a flat sequence of drawing calls, longer than a screen on purpose)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = fit.model
    sc = scenarios(m, active_reset_s=active_reset_s)
    n = np.geomspace(64, 4096, 200)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(14, 6.4), gridspec_kw={"width_ratios": [1.1, 1]})
    ax.axhspan(min(goals_hz), max(goals_hz), color="tab:green", alpha=0.12,
               label=f"goal: {min(goals_hz):g}–{max(goals_hz):g} Hz")
    styles = {"fitted (paper)": ("k", "-"), "CT-only upload": ("tab:blue", "--"),
              "reset 398 us": ("tab:red", "--"), "active reset": ("tab:purple", "-"),
              "restless + CT-only": ("tab:orange", "-")}
    for k, (c, ls) in styles.items():
        label = {"fitted (paper)": "model (fit, 220 µs reset)",
                 "active reset": f"active reset ({active_reset_s * 1e6:g} µs)"}.get(
                     k, k.replace("us", "µs"))
        ax.plot(n, sc[k].rate_hz(n), color=c, ls=ls, lw=1.6, label=label)
    for k, c in (("reset 220 us", "k"), ("active reset", "tab:purple"),
                 ("restless", "tab:orange")):
        ax.plot(n, sc[k].ceiling_hz(n), color=c, ls=":", lw=1.2,
                label=f"ceiling, {k.replace('us', 'µs')} (shots only)")
    ax.errorbar(PAPER_SHOTS, PAPER_LOW_LEVEL_HZ, yerr=PAPER_LOW_LEVEL_STD_HZ, fmt="o",
                color="k", ms=6, capsize=3, label="paper Table 2, low-level")
    ax.errorbar(PAPER_SHOTS, PAPER_IQM_STACK_HZ, yerr=PAPER_IQM_STACK_STD_HZ, fmt="s",
                color="tab:gray", ms=5, capsize=3, label="paper Table 2, IQM stack")
    if iqm_fixed is not None:
        ax.plot(n, 1.0 / (iqm_fixed[0] + n * m.per_shot_s()), color="tab:gray", lw=1.2,
                label="model, IQM stack")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlim(64, 4096)
    ax.set_ylim(0.08, 3000)
    ax.set_xlabel("shots per iteration")
    ax.set_ylabel("iterations / s")
    ax.set_title("(a) iteration rate: paper, model, what-ifs")
    ax.grid(True, which="both", alpha=0.25)
    lean = sc["active reset"].replace(transfer_latency_s=lean_transfer_s,
                                      traffic=sc["CT-only upload"].traffic)
    ax.plot(n, lean.rate_hz(n), color="tab:green", lw=1.8,
            label=f"active reset + CT-only, {lean_transfer_s * 1e3:g} ms round trips")
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3)

    shots = max(PAPER_SHOTS)
    sc = {**sc, "lean loop + active reset": sc["active reset"].replace(
        transfer_latency_s=lean_transfer_s, traffic=sc["CT-only upload"].traffic)}
    names = ["reset 398 us", "fitted (paper)", "CT-only upload", "active reset", "restless",
             "restless + CT-only", "lean loop + active reset"]
    keys = list(m.breakdown(shots))
    colors = dict(zip(keys, ["tab:cyan", "tab:blue", "tab:gray", "tab:red", "tab:pink",
                             "tab:olive"], strict=True))
    y = np.arange(len(names))
    for i, name in enumerate(names):
        left = 0.0
        for key, val in sc[name].breakdown(shots).items():
            bx.barh(i, val * 1e3, left=left, color=colors[key],
                    label=key if i == 0 else None)
            left += val * 1e3
        bx.text(left + 5, i, f"{left:.0f} ms = {1e3 / left:.1f} Hz", va="center", fontsize=8)
    for j, g in enumerate(sorted(goals_hz, reverse=True)):
        bx.axvline(1e3 / g, color="tab:green", ls="--", lw=1.2)
        bx.text(1e3 / g + (-3 if j == 0 else 3), -0.6, f"{g:g} Hz", color="tab:green",
                ha="right" if j == 0 else "left", va="bottom", fontsize=8)
    bx.set_yticks(y, [k.replace("us", "µs").replace("fitted (paper)", "paper (220 µs)")
                      .replace("lean loop", f"{lean_transfer_s * 1e3:g} ms trips, CT")
                      for k in names])
    bx.invert_yaxis()
    bx.set_xlabel(f"time per iteration at {shots} shots (ms)")
    bx.set_xlim(0, max(sc["reset 398 us"].iteration_s(shots) * 1e3 * 1.35, 120))
    bx.set_title(f"(b) where one {shots}-shot iteration goes", pad=16)
    bx.legend(fontsize=7.5, loc="lower right")
    bx.grid(True, axis="x", alpha=0.25)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m qjax.hardware.timing",
        description="Latency model of the low-level path fitted to the paper's Table 2, "
                    "with what-ifs (CT-only, reset waits, active reset, restless).")
    ap.add_argument("--params", help="JSON file of latency-model overrides (applied before "
                                     "the fit; see LatencyModel.from_json)")
    ap.add_argument("--no-fit", action="store_true",
                    help="use the parameters as given (defaults or --params), do not refit")
    ap.add_argument("--calibration", help="calibration JSON/YAML (qjax.hardware.calibration): "
                                          "pulse, readout and reset wait from the lab")
    ap.add_argument("--host-compile-ms", type=float, help="host compile per step (ms)")
    ap.add_argument("--measure-host", action="store_true",
                    help="measure the host compile of one waveform-mode step here")
    ap.add_argument("--active-reset-us", type=float, default=5.0)
    ap.add_argument("--shots", type=int, nargs="+", default=list(PAPER_SHOTS))
    ap.add_argument("--goals-hz", type=float, nargs="+", default=[20.0, 50.0])
    ap.add_argument("--out", help="directory for latency_model.png and latency_model.json")
    args = ap.parse_args(argv)

    try:
        base = LatencyModel()
        if args.params:
            base = LatencyModel.from_json(args.params, base=base)
        cal = None
        if args.calibration:
            from qjax.hardware.calibration import Calibration

            cal = Calibration.load(args.calibration)
            base = base.replace(physics=ShotPhysics.from_calibration(cal))
        if args.host_compile_ms is not None:
            base = base.replace(host_compile_s=args.host_compile_ms * 1e-3)
        host_note = "given" if args.host_compile_ms is not None or args.params else "default"
        if args.measure_host:
            base = base.replace(host_compile_s=measure_default_step_s(cal))
            host_note = "measured here, StepCompiler waveform mode"
        _pos("active_reset_us", args.active_reset_us)
        for s in args.shots:
            _shots(s)
        for g in args.goals_hz:
            _pos("--goals-hz", g, strict=True)
        fit = fit_low_level(base=base)
        if args.no_fit:
            fit = dataclasses.replace(fit, model=base)
        iqm = fit_fixed_cost(per_shot_s=fit.model.per_shot_s())
    except (ValueError, TypeError, OSError, ImportError) as e:  # bad files and values
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(report(fit, iqm_fixed=iqm, shots=args.shots, active_reset_s=args.active_reset_us * 1e-6,
                 goals_hz=args.goals_hz, host_note=host_note))
    if args.out:
        out = Path(args.out)
        png = plot(fit, out / "latency_model.png", iqm_fixed=iqm,
                   active_reset_s=args.active_reset_us * 1e-6, goals_hz=args.goals_hz)
        sc = scenarios(fit.model, active_reset_s=args.active_reset_us * 1e-6)
        data = {
            "fit": {"intercept_s": fit.intercept_s, "slope_s_per_shot": fit.slope_s,
                    "intercept_std_s": fit.intercept_std_s, "slope_std_s": fit.slope_std_s,
                    "residual_s": fit.residual_s, "residual_hz": fit.residual_hz},
            "model": fit.model.to_dict(),
            "iqm_stack": {"fixed_s": iqm[0], "fixed_std_s": iqm[1], "residual_s": iqm[2]},
            "paper": {"shots": PAPER_SHOTS, "low_level_hz": PAPER_LOW_LEVEL_HZ,
                      "iqm_stack_hz": PAPER_IQM_STACK_HZ},
            "rates_hz": {k: {str(n): float(v.rate_hz(n)) for n in args.shots}
                         for k, v in sc.items()},
            "ceilings_hz": {k: {str(n): float(v.ceiling_hz(n)) for n in args.shots}
                            for k, v in sc.items()},
            "lean_loop_hz": {k: {f"{rt:g}": {str(n): r for n, r in by_n.items()}
                                 for rt, by_n in by_rt.items()}
                             for k, by_rt in lean_loop_rates(
                                 fit.model, shots=args.shots,
                                 round_trips_s=(fit.model.transfer_latency_s, 1e-3)).items()},
        }
        (out / "latency_model.json").write_text(json.dumps(data, indent=2) + "\n")
        print(f"\nwrote {png} and {out / 'latency_model.json'}")
    return 0
