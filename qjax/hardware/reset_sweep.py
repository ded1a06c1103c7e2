"""The reset-wait sweep (the paper's Fig. A1): single-shot readout fidelity against the wait.

``python -m qjax.hardware.reset_sweep`` measures, on the emulated QPU (restless shots, so an
excited qubit carries into the next shot unless it relaxes during the wait), the single-shot
readout fidelity ``F = 1 − (P(1 | prep 0) + P(0 | prep 1)) / 2`` at each reset wait from 0 to
500 µs, 40 000 shots per point (the paper's count): 20 000 shots preparing |1⟩ (the circuit
``b = (0, π/2, 0), θ = 0``: RY(π/2) RY(π/2) = RY(π)), then 20 000 preparing |0⟩ (``b2 = −π/2``:
the identity), one stream, the qubit's state carrying from shot to shot and from the first
block to the second. Noise: the emulator's profile (default Table A1: T1 22.94 µs, readout
errors 2.95 % and 6.15 %); no thermal population is modelled: Table A1's P(1|0) was measured
with the 398 µs default wait, so the qubit's thermal excitation is already part of it, and a
separate one would count it twice.

It writes ``reset_sweep.json``, ``reset_sweep.csv`` and ``reset_sweep.png`` (fidelity against
the wait, the chain model's curve, the paper's 398 µs default and 220 µs choice, and the wait
:func:`choose_reset_wait` picks). ``python -m qjax.hardware.run --reset-wait-us auto`` runs the
same sweep (:func:`auto_reset_wait`) and uses its choice.

Choice rule (:func:`choose_reset_wait`): the saturated fidelity is the mean over the points
at waits of at least half the longest one; the choice is the shortest wait from which on every
point lies within ``tolerance`` of it. The default, 0.005 (0.5 percentage points), is about
4.5 standard errors of one 40 000-shot point at saturation (0.0011), so that the noise of the
~25 plateau points does not decide the choice (at 2 standard errors some plateau point dips
below the line by chance, and the choice jumps to wherever the last such dip is).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = [
    "DEFAULT_TOLERANCE",
    "PAPER_SHOTS_PER_POINT",
    "RESET_WAIT_GRID_US",
    "SweepPoint",
    "auto_reset_wait",
    "choose_reset_wait",
    "main",
    "measure_point",
    "sweep",
]

RESET_WAIT_GRID_US = tuple(float(w) for w in range(0, 501, 10))
PAPER_SHOTS_PER_POINT = 40_000
DEFAULT_TOLERANCE = 0.005
_PREP = {0: (0.0, -math.pi / 2, 0.0), 1: (0.0, math.pi / 2, 0.0)}  # identity, RY(pi)


class SweepPoint(NamedTuple):
    """One reset wait of the sweep.

    Attributes:
        wait_us: the reset wait (µs).
        shots: shots of the point (half per prepared state).
        p1_given_0: measured P(read 1 | prep 0).
        p0_given_1: measured P(read 0 | prep 1).
        fidelity: ``1 − (p1_given_0 + p0_given_1) / 2``.
        fidelity_se: binomial standard error of ``fidelity`` (shots taken as independent).
        model_fidelity: the restless chain's stationary value for this wait (exact final
            states of the two circuits, survival ``exp(−(readout + wait)/T1)``).
    """

    wait_us: float
    shots: int
    p1_given_0: float
    p0_given_1: float
    fidelity: float
    fidelity_se: float
    model_fidelity: float


def _stationary_one(p_from0: float, p_from1: float, s: float) -> float:
    """Stationary P(true 1) of the chain ``P(1|prev 0) = a``, ``P(1|prev 1) = s b + (1−s) a``."""
    return p_from0 / (1.0 - s * (p_from1 - p_from0))


def measure_point(wait_us: float, *, shots: int = PAPER_SHOTS_PER_POINT, noise="vtt_q5",
                  calibration=None, seed: int = 0) -> SweepPoint:
    """Fidelity at one reset wait on the emulator (``shots // 2`` per prepared state).

    Args:
        wait_us: reset wait (µs), ``>= 0``.
        shots: shots of the point, even, ``>= 2``.
        noise: the emulator's noise profile or preset name (``None``: noiseless).
        calibration: the qubit's calibration (default Table A1).
        seed: the emulator's shot seed.
    """
    from qjax.hardware.calibration import Calibration
    from qjax.hardware.compile import StepCompiler
    from qjax.hardware.emulator import EmulatorBackend

    if not (math.isfinite(wait_us) and wait_us >= 0):
        raise ValueError(f"reset wait must be >= 0 µs, got {wait_us}")
    if shots < 2 or shots % 2:
        raise ValueError(f"shots per point must be even and >= 2, got {shots}")
    cal = calibration or Calibration.vtt_q5()
    comp = StepCompiler(cal)
    half = shots // 2
    be = EmulatorBackend(noise=noise, restless=True, seed=seed)
    be.setup(comp.program(shots=half, reset_wait_us=wait_us))
    try:
        r1 = be.execute(comp.compile(np.array(_PREP[1]), 0.0))
        r0 = be.execute(comp.compile(np.array(_PREP[0]), 0.0))
    finally:
        be.close()
    e0, e1 = r0.ones / half, 1.0 - r1.ones / half
    se = 0.5 * math.sqrt((e0 * (1 - e0) + e1 * (1 - e1)) / half)
    s = r1.info["survival"]
    ra0, ra1 = (be.noise.p1_given_0, be.noise.p0_given_1) if be.noise is not None else (0, 0)
    ra0, ra1 = float(np.asarray(ra0)), float(np.asarray(ra1))
    q1 = _stationary_one(r1.info["p_one_true"], r1.info["p_one_from_one"], s)
    q0 = _stationary_one(r0.info["p_one_true"], r0.info["p_one_from_one"], s)
    g = 1.0 - ra0 - ra1
    model = 1.0 - 0.5 * ((ra0 + g * q0) + (1.0 - ra0 - g * q1))
    return SweepPoint(wait_us=float(wait_us), shots=shots, p1_given_0=e0, p0_given_1=e1,
                      fidelity=1.0 - 0.5 * (e0 + e1), fidelity_se=se, model_fidelity=model)


def sweep(waits_us=RESET_WAIT_GRID_US, *, shots: int = PAPER_SHOTS_PER_POINT, noise="vtt_q5",
          calibration=None, seed: int = 0) -> list[SweepPoint]:
    """:func:`measure_point` at each wait (seed ``seed + i`` for the ``i``-th point)."""
    waits = [float(w) for w in waits_us]
    if not waits:
        raise ValueError("the sweep needs at least one reset wait")
    return [measure_point(w, shots=shots, noise=noise, calibration=calibration, seed=seed + i)
            for i, w in enumerate(waits)]


def choose_reset_wait(points: list[SweepPoint], tolerance: float = DEFAULT_TOLERANCE
                      ) -> tuple[float, float]:
    """The shortest wait from which on the fidelity stays within ``tolerance`` of saturation.

    Args:
        points: sweep points (any order).
        tolerance: allowed fidelity deficit (absolute, e.g. 0.005 = 0.5 percentage points).
    Returns:
        ``(wait_us, saturated_fidelity)``; saturation = the mean fidelity of the points at
        waits ``>= max wait / 2``.
    """
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be > 0, got {tolerance}")
    pts = sorted(points, key=lambda p: p.wait_us)
    if len(pts) < 2:
        raise ValueError("choosing a reset wait needs at least two sweep points")
    longest = pts[-1].wait_us
    f_sat = float(np.mean([p.fidelity for p in pts if p.wait_us >= 0.5 * longest]))
    choice = longest
    for p in reversed(pts):
        if p.fidelity < f_sat - tolerance:
            break
        choice = p.wait_us
    return choice, f_sat


def auto_reset_wait(*, noise="vtt_q5", calibration=None, tolerance: float = DEFAULT_TOLERANCE,
                    shots: int = PAPER_SHOTS_PER_POINT, seed: int = 0) -> dict:
    """Sweep the default grid on the emulator and choose (``--reset-wait-us auto``).

    Returns:
        ``{"reset_wait_us", "saturated_fidelity", "tolerance", "shots_per_point",
        "waits_us", "fidelity"}``.
    """
    pts = sweep(RESET_WAIT_GRID_US, shots=shots, noise=noise, calibration=calibration,
                seed=seed)
    wait, f_sat = choose_reset_wait(pts, tolerance)
    return {"reset_wait_us": wait, "saturated_fidelity": f_sat, "tolerance": tolerance,
            "shots_per_point": shots, "waits_us": [p.wait_us for p in pts],
            "fidelity": [p.fidelity for p in pts]}


# ---------------------------------------------------------------------------- the command
def _plot(points, choice, f_sat, tolerance, path, title) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from qjax.hardware.calibration import RESET_WAIT_DEFAULT_US, RESET_WAIT_OPTIMISED_US

    w = np.array([p.wait_us for p in points])
    f = 100 * np.array([p.fidelity for p in points])
    se = 100 * np.array([p.fidelity_se for p in points])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.6))
    near = (100 * (f_sat - 3 * tolerance), 100 * (f_sat + tolerance))
    for a, ylim in ((ax, None), (ax2, near)):
        a.errorbar(w, f, yerr=se, fmt="o", ms=3, capsize=2, label="emulator (40 000 shots/point)"
                   if points[0].shots == PAPER_SHOTS_PER_POINT else "emulator")
        a.plot(w, [100 * p.model_fidelity for p in points], "-", color="tab:gray", lw=1,
               label="restless chain model")
        a.axhline(100 * f_sat, color="k", lw=0.8, ls=":", label=f"saturated {100 * f_sat:.2f} %")
        a.axhline(100 * (f_sat - tolerance), color="tab:green", lw=0.8, ls="--",
                  label=f"saturated − {100 * tolerance:g} pp")
        a.axvline(RESET_WAIT_DEFAULT_US, color="tab:red", lw=1.2,
                  label=f"VTT Q5 default {RESET_WAIT_DEFAULT_US:g} µs")
        a.axvline(RESET_WAIT_OPTIMISED_US, color="tab:orange", lw=1.2,
                  label=f"paper's choice {RESET_WAIT_OPTIMISED_US:g} µs")
        a.axvline(choice, color="tab:green", lw=1.2, label=f"auto choice {choice:g} µs")
        a.set_xlabel("reset wait (µs)")
        a.set_ylabel("single-shot readout fidelity (%)")
        if ylim:
            a.set_ylim(*ylim)
    ax.set_title("(a) full range")
    ax2.set_title("(b) near saturation")
    ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _grid(text: str) -> list[float]:
    """``START:STOP:STEP`` (STOP included) or a comma list, in µs."""
    if ":" in text:
        a, b, c = (float(x) for x in text.split(":"))
        if c <= 0 or b < a:
            raise ValueError(f"bad grid {text!r}: need START <= STOP and STEP > 0")
        return [float(x) for x in np.arange(a, b + 0.5 * c, c)]
    return [float(x) for x in text.split(",")]


def main(argv=None) -> dict:
    """The CLI: sweep, choose, write JSON/CSV/PNG. Bad input exits 2 before any work."""
    import argparse
    import json
    from pathlib import Path

    from qjax.hardware.calibration import RESET_WAIT_DEFAULT_US, RESET_WAIT_OPTIMISED_US
    from qjax.quantum.noise import NoiseProfile

    p = argparse.ArgumentParser(prog="python -m qjax.hardware.reset_sweep",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--waits-us", default="0:500:10", help="START:STOP:STEP or a list (µs)")
    p.add_argument("--shots", type=int, default=PAPER_SHOTS_PER_POINT,
                   help="shots per point, half per prepared state (default 40000, the paper's)")
    p.add_argument("--noise", default="vtt_q5", help="emulator noise preset (default vtt_q5)")
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                   help=f"fidelity deficit allowed for the choice (default {DEFAULT_TOLERANCE:g})")
    p.add_argument("--seed", type=int, default=0, help="shot seed of the first point")
    p.add_argument("--out", type=Path, default=Path("runs/reset_sweep"))
    args = p.parse_args(argv)
    try:
        waits = _grid(args.waits_us)
        noise = NoiseProfile.from_name(args.noise)
    except ValueError as e:
        p.error(str(e))
    if any(not (math.isfinite(w) and w >= 0) for w in waits) or len(waits) < 2:
        p.error(f"--waits-us needs at least two waits >= 0, got {args.waits_us!r}")
    if args.shots < 2 or args.shots % 2:
        p.error(f"--shots must be even and >= 2, got {args.shots}")
    if not (math.isfinite(args.tolerance) and args.tolerance > 0):
        p.error(f"--tolerance must be > 0, got {args.tolerance}")
    pts = sweep(waits, shots=args.shots, noise=noise, seed=args.seed)
    choice, f_sat = choose_reset_wait(pts, args.tolerance)
    args.out.mkdir(parents=True, exist_ok=True)
    report = {"noise": args.noise, "t1_us": float(np.asarray(noise.t1_ns)) * 1e-3,
              "readout_p1_given_0": float(np.asarray(noise.p1_given_0)),
              "readout_p0_given_1": float(np.asarray(noise.p0_given_1)),
              "thermal_population": 0.0, "shots_per_point": args.shots,
              "tolerance": args.tolerance, "saturated_fidelity": f_sat,
              "chosen_reset_wait_us": choice, "paper_default_us": RESET_WAIT_DEFAULT_US,
              "paper_chosen_us": RESET_WAIT_OPTIMISED_US,
              "points": [p._asdict() for p in pts]}
    (args.out / "reset_sweep.json").write_text(json.dumps(report, indent=2))
    cols = SweepPoint._fields
    (args.out / "reset_sweep.csv").write_text(
        ",".join(cols) + "\n" + "".join(",".join(f"{getattr(p, c):.6g}" for c in cols) + "\n"
                                        for p in pts))
    _plot(pts, choice, f_sat, args.tolerance, args.out / "reset_sweep.png",
          f"single-shot readout fidelity vs reset wait (emulator, {args.noise}: T1 "
          f"{report['t1_us']:g} µs, P(1|0) {report['readout_p1_given_0']:g}, P(0|1) "
          f"{report['readout_p0_given_1']:g}; no thermal population)")
    print(f"saturated fidelity {100 * f_sat:.2f} %; shortest wait within {args.tolerance:g}: "
          f"{choice:g} µs (paper: {RESET_WAIT_DEFAULT_US:g} µs default, "
          f"{RESET_WAIT_OPTIMISED_US:g} µs chosen)")
    for f in ("json", "csv", "png"):
        print(args.out / f"reset_sweep.{f}")
    return report


if __name__ == "__main__":
    main()
