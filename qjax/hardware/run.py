"""Closed-loop inference of a trained hybrid agent through the hardware path.

``python -m qjax.hardware.run`` runs offline CartPole episodes in which every control step is
the paper's low-latency loop (§2.6, §3.3):

    obs → β = arctan(ẋ, φ, φ̇) → 3 PRX pulses → waveforms + command table → backend
        → counts → ⟨Z⟩ = 1 − 2·ones/shots → classical head → greedy action → CartPole step

and prints a table like the paper's Table 2 (per shot count: iterations/s of the host path,
the device-time-limited rate, bytes per step, mean ± std score), writes it as JSON and draws
a figure like the paper's Fig. 8 (rate vs shots; score vs shots).

The loop itself is :mod:`qjax.hardware.loop` (numpy per step); this module parses the flags,
prints the tables and writes the report.

Agent: ``--checkpoint DIR [--seed N]`` loads a run directory of ``qjax.agents`` (an ensemble
or transfer-matrix run); without it a small ``hybrid_exact`` agent is trained once (4 seeds,
the first to solve is kept) and cached under ``$QJAX_CACHE_DIR`` (default
``~/.cache/qjax``)``/hardware_agent``, so the bare command works on a fresh clone.

Ansatz: ``--ansatz NAME`` (:data:`qjax.models.ansatz.ANSATZ_NAMES`; default ``paper``, or
the checkpoint's) runs an agent on that circuit: without ``--checkpoint`` one is trained once
and cached under ``hardware_agent_NAME``. A one-qubit ansatz (``reupload``) compiles per step
to one merged PRX pulse plus a virtual Z, and runs on every backend but ``analytic`` (which
models the paper's PQC); one on several qubits (``hsiao``, ``skolik``) runs only on ``--backend
iqm`` (bound, exported to Qiskit, transpiled to the target's natives): the pulse-level
backends and ``--dry-run`` refuse it in one line before any work.

Actions are greedy (arg-max of the logits): at inference the paper evaluates a fixed
policy, and greedy actions make the score depend only on the circuit's shot noise. The
sampled policy is ``--sample-actions``.

Timing columns. *host it/s*: one over the measured host work of a step — features, PRX
compilation, waveforms, command table, serialisation to upload bytes, ⟨Z⟩ and the head
(the emulator's own simulation and the CartPole step are excluded: on hardware they are the
QPU and the plant). *device it/s*: one over the device time of the step,
``shots × (pulses + readout + reset wait)`` (3 pulses for the paper's PQC, 1 for another
one-qubit circuit, none for a gate-level program). *projected it/s*: one over their sum (no
upload latency; ``qjax.hardware.timing`` models that). *loop it/s*: what this run achieved,
wall clock per step with the backend included.

Backends: ``--backend emulator`` (default), ``analytic``, ``zhinst`` (``--host``, ``--port``,
``--hdawg``, ``--uhfqa``, ``--header-version``), ``iqm`` (``--iqm-url``), several at once;
with several, a second table gives each one's iterations/s and their ratio beside the latency
model's and the paper's (Table 2). They are all set up before the default agent is loaded (or
trained) and before the first episode runs, one object per backend serves every shot count,
and all are closed at the end. ``--out`` is checked to be a writable directory before any of
that, and the report is rewritten after each row, so a late failure keeps what was measured.
Bad input and backend failures print ``error: ...`` and exit with status 2.

Real time: ``--realtime`` paces every step at the control period ``1 / --frequency`` (the
emulator's device time is waited out), counts the deadline misses per episode and, over
several ``--frequency`` values, reports per shot count the highest frequency at which the
agent still balances.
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

from qjax import validate
from qjax.hardware.backend import BACKENDS
from qjax.hardware.calibration import RESET_WAIT_OPTIMISED_US, Calibration
from qjax.hardware.command_table import DEFAULT_HEADER_VERSION, HEADER_VERSION_RE
from qjax.hardware.iqm_backend import IQMBackendError
from qjax.hardware.loop import default_agent_dir, default_policy, load_policy, run_sweep
from qjax.hardware.timing import PAPER_SHOTS
from qjax.hardware.zhinst_backend import ZhinstError
from qjax.models.ansatz import ANSATZ_NAMES

__all__ = ["backend_kwargs", "main", "parse_args"]

ZHINST_FLAGS = ("host", "port", "hdawg", "uhfqa")  # --host ... --uhfqa: ZhinstConfig fields
# constructor arguments that take code (a callable): never from typed text
CODE_ARGUMENTS = ("session_factory",)
# what main() reports as "error: ..." (exit 2) instead of a traceback: refused input
# (ValueError, incl. a bad checkpoint), a missing optional dependency, a missing file, and
# the backends' own errors (unreachable server, wrong serial, rejected upload, ...)
USER_ERRORS = (ValueError, ImportError, OSError, ZhinstError, IQMBackendError)


def _reset_wait_arg(text: str):
    """``--reset-wait-us``: a number of µs, or ``auto``."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected µs or 'auto', got {text!r}") from None


def parse_args(argv=None) -> argparse.Namespace:
    # a flat list of flags and their one-line checks (longer than a screen on purpose)
    p = argparse.ArgumentParser(prog="python -m qjax.hardware.run", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, help="qjax.agents run directory (default: the "
                   "cached small agent, trained once if missing)")
    p.add_argument("--seed", type=int, default=0, help="agent seed in --checkpoint")
    p.add_argument("--shots", type=int, nargs="+", default=list(PAPER_SHOTS),
                   help="shots per control step, one row each (default: 128 256 512 1024)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per shot count")
    p.add_argument("--ansatz", choices=ANSATZ_NAMES, help="the agent's circuit "
                   "(qjax.models.ansatz; default: the checkpoint's, else paper)")
    p.add_argument("--episode-seconds", type=float, default=10.0,
                   help="simulated time of a full episode (default 10: 500 steps at 50 Hz)")
    p.add_argument("--frequency", type=float, nargs="+", default=[50.0],
                   help="control frequency (Hz); several: one sweep each (with --realtime, "
                   "the highest that still balances is reported)")
    p.add_argument("--realtime", action="store_true",
                   help="pace the loop at the control frequency (the emulator waits out each "
                   "step's device time) and count deadline misses per episode")
    p.add_argument("--mode", choices=("waveforms", "ct"), default="waveforms",
                   help="waveforms: 3 new I/Q waveforms + table per step (the paper's); ct: "
                   "one fixed pulse, amplitude/phase in the command table")
    p.add_argument("--reset-wait-us", type=_reset_wait_arg,
                   help="passive reset wait per shot (µs; default: the calibration's, "
                   f"{RESET_WAIT_OPTIMISED_US:g} without --calibration), or 'auto': the "
                   "shortest wait within 0.5 pp of the saturated readout fidelity in a "
                   "reset-wait sweep on the emulator with --noise (qjax.hardware.reset_sweep)")
    p.add_argument("--noise", default="vtt_q5", help="noise preset of the emulator "
                   "(vtt_q5, fake_adonis, noiseless)")
    p.add_argument("--backend", nargs="+", default=["emulator"],
                   help=f"one or more of {', '.join(BACKENDS)}")
    p.add_argument("--backend-opt", action="append", metavar="KEY=VALUE",
                   help="extra constructor argument (JSON value) of every backend of the run, "
                   "or of one with NAME.KEY=VALUE, e.g. zhinst.interface=1GbE, "
                   "zhinst.outputs_on=false, iqm.quantum_computer=...")
    z = p.add_argument_group("zhinst backend (HDAWG + UHFQA through a LabOne data server)")
    z.add_argument("--host", help="LabOne data server host (default localhost)")
    z.add_argument("--port", type=int, help="LabOne data server port (default 8004)")
    z.add_argument("--hdawg", metavar="SERIAL", help="HDAWG serial, e.g. dev8123")
    z.add_argument("--uhfqa", metavar="SERIAL", help="UHFQA serial, e.g. dev2456")
    p.add_argument("--header-version", default=DEFAULT_HEADER_VERSION,
                   help="command-table header version the tables carry (default "
                   f"{DEFAULT_HEADER_VERSION!r}, zhinst-toolkit's offline schema; a live HDAWG "
                   "wants its own, e.g. 1.2.0)")
    p.add_argument_group("iqm backend (Qiskit + IQM's standard stack)").add_argument(
        "--iqm-url", metavar="URL", help="IQM server URL (default: offline IQMFakeAdonis)")
    p.add_argument("--calibration", type=Path, help="calibration JSON/YAML (default Table A1)")
    p.add_argument("--restless", action="store_true", help="emulator: restless shots (no "
                   "reset; the qubit's state carries from shot to shot)")
    p.add_argument("--restless-decode", choices=("xor", "none", "mitigate"),
                   help="with --restless: xor = each outcome XOR the previous recorded one "
                   "(default), none = raw outcomes, mitigate = xor + the unbiased ⟨Z⟩ "
                   "estimator (docs/restless.md)")
    p.add_argument("--levels", type=int, choices=(2, 3), default=2, help="emulator levels")
    p.add_argument("--sample-actions", action="store_true", help="sample instead of greedy")
    p.add_argument("--seed-env", type=int, default=0, help="seed of the episodes' resets")
    p.add_argument("--seed-shots", type=int, default=0, help="seed of the shot sampling")
    p.add_argument("--out", type=Path, default=Path("runs/hardware"),
                   help="directory of the JSON report and figure (default runs/hardware)")
    p.add_argument("--dry-run", type=Path, metavar="DIR",
                   help="write the SeqC programs, one step's CT and waveforms to DIR and exit")
    p.add_argument("--quiet", action="store_true", help="no per-episode progress")
    args = p.parse_args(argv)
    if any(s < 1 for s in args.shots):
        p.error(f"--shots must be >= 1, got {args.shots}")
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    if args.reset_wait_us not in (None, "auto") and not (math.isfinite(args.reset_wait_us)
                                                         and args.reset_wait_us >= 0):
        p.error("--reset-wait-us must be >= 0 or 'auto'")
    for b in args.backend:
        if b not in BACKENDS:
            p.error(f"unknown backend {b!r}; known: {', '.join(BACKENDS)}")
    if len(set(args.backend)) != len(args.backend):
        p.error(f"--backend lists a backend twice: {args.backend}")
    given = [f"--{k}" for k in ZHINST_FLAGS if getattr(args, k) is not None]
    if given and "zhinst" not in args.backend:
        p.error(f"{'/'.join(given)} configure --backend zhinst, which is not selected")
    if (args.restless or args.levels != 2) and "emulator" not in args.backend:
        p.error("--restless and --levels configure --backend emulator, which is not selected")
    if args.restless_decode is not None and not args.restless:
        p.error("--restless-decode decodes --restless shots; add --restless")
    if args.iqm_url is not None and "iqm" not in args.backend:
        p.error("--iqm-url configures --backend iqm, which is not selected")
    for opt in args.backend_opt or []:
        key = opt.partition("=")[0].rpartition(".")[2]
        if "=" not in opt or not key.isidentifier():
            p.error(f"--backend-opt takes KEY=VALUE, got {opt!r}")
        if key in CODE_ARGUMENTS:
            p.error(f"--backend-opt {key} takes code, not text: pass it from Python")
    if not (math.isfinite(args.episode_seconds) and args.episode_seconds > 0):
        p.error(f"--episode-seconds must be > 0 and finite, got {args.episode_seconds}")
    if any(not (math.isfinite(f) and f > 0) for f in args.frequency):
        p.error(f"--frequency must be > 0 and finite, got {args.frequency}")
    if not HEADER_VERSION_RE.match(args.header_version):
        p.error(f"--header-version must look like 0.2 or 1.2.0, got {args.header_version!r}")
    return args


def backend_kwargs(name: str, args) -> dict:
    """Constructor arguments of a backend from the CLI flags (``--backend-opt`` last)."""
    kw: dict = {}
    if name in ("emulator", "analytic"):
        kw["noise"] = args.noise
        kw["seed"] = args.seed_shots
    if name == "emulator":
        kw.update(restless=args.restless, levels=args.levels)
    if name == "iqm":
        kw["seed"] = args.seed_shots
        if args.iqm_url is not None:
            kw["url"] = args.iqm_url
    if name == "zhinst":
        kw.update({k: getattr(args, k) for k in ZHINST_FLAGS if getattr(args, k) is not None})
    for opt in args.backend_opt or []:
        key, _, value = opt.partition("=")
        target, dot, field = key.partition(".")
        if dot and target in BACKENDS:  # NAME.KEY=VALUE: for that backend only
            if target != name:
                continue
            key = field
        try:
            value = json.loads(value)
        except json.JSONDecodeError:
            pass
        kw[key] = value
    return kw


def main(argv=None) -> dict:
    """The CLI. Bad flags exit 2 (argparse); so does any :data:`USER_ERRORS` raised later,
    printed as ``error: ...`` on stderr with no traceback (the sweep has closed its backends
    by then)."""
    args = parse_args(argv)
    try:
        return _main(args)
    except USER_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


def check_out_dir(path: Path) -> None:
    """Refuse an output location that is not a writable directory (created if missing)."""
    validate.writable_dir(path, "--out")


def _dry_run(args, cal: Calibration, ansatz: str, circuit, policy) -> dict:
    """The programs and one representative step (the run's agent at the first episode's
    initial state; θ = 0 (or zero weights and unit input scalings), said so, without a
    checkpoint or a cached agent)."""
    import jax

    from qjax.hardware.artifacts import write_dry_run
    from qjax.hardware.compile import StepCompiler
    from qjax.hardware.loop import CartPole

    comp = StepCompiler(cal, mode=args.mode, header_version=args.header_version,
                        circuit=circuit)
    program = comp.program(shots=args.shots[0], reset_wait_us=args.reset_wait_us)
    print(f"command table checked by {program.ct_validated_by}", file=sys.stderr)
    if policy is None:
        meta = default_agent_dir(ansatz) / "hardware_agent.json"
        try:
            policy = load_policy(meta.parent, json.loads(meta.read_text())["seed"])
        except (OSError, KeyError, ValueError):
            print("dry run: no --checkpoint and no cached agent; the step uses "
                  + ("theta = 0" if circuit is None else "zero weights (and unit input "
                     "scalings)"), file=sys.stderr)
    key = jax.random.split(jax.random.fold_in(jax.random.key(args.seed_env), 0))[0]
    obs = CartPole.at(args.frequency[0]).reset(key)
    if policy is not None and policy.circuit == circuit:
        step = comp.compile(policy.inputs(obs), policy.circuit_weights)
    elif circuit is None:
        step = comp.compile(np.arctan(obs[1:]), 0.0)
    else:
        from qjax.models.ansatz import make_ansatz

        a = make_ansatz(ansatz)
        s = obs[1:][np.asarray(a.features)]
        step = comp.compile(np.arctan(s) if a.feature_map == "arctan" else s,
                            np.zeros(circuit.n_weights))
    files = write_dry_run(args.dry_run, program, step)
    for f in files:
        print(f)
    return {"dry_run": [str(f) for f in files]}


def _reset_wait(args, cal: Calibration) -> dict | None:
    """Set ``args.reset_wait_us`` (the calibration's, a number, or ``auto``'s choice) and
    refuse a restless mitigation it cannot support, before any work; returns ``auto``'s
    record (``None`` without ``auto``)."""
    if args.reset_wait_us is None:
        args.reset_wait_us = cal.reset_wait_us
    auto = None
    if args.reset_wait_us == "auto":
        from qjax.hardware.reset_sweep import auto_reset_wait

        auto = auto_reset_wait(noise=args.noise, calibration=cal, seed=args.seed_shots)
        args.reset_wait_us = auto["reset_wait_us"]
        print(f"--reset-wait-us auto: {args.reset_wait_us:g} µs (readout fidelity within "
              f"{auto['tolerance']:g} of the saturated {auto['saturated_fidelity']:.4f}, "
              f"{auto['shots_per_point']} shots per wait, emulator, noise {args.noise})",
              file=sys.stderr)
    if args.restless and args.restless_decode == "mitigate":  # refused before any work
        from qjax.hardware import restless
        from qjax.quantum.noise import NoiseProfile

        restless.check_mitigation(restless.model_from_noise(
            NoiseProfile.from_name(args.noise),
            (cal.readout_duration_us + args.reset_wait_us) * 1e-6))
    return auto


def run_circuit(args, checkpoint_policy):
    """``(ansatz name, circuit)`` of the run (``circuit`` ``None`` for the paper's PQC), after
    refusing what cannot run it: an ``--ansatz`` that contradicts the checkpoint's, and a
    circuit on several qubits on a pulse-level backend or in a dry run (one line each)."""
    given = checkpoint_policy.ansatz if checkpoint_policy is not None else None
    if given is not None and args.ansatz not in (None, given):
        raise ValueError(f"--ansatz {args.ansatz}: the checkpoint's agent is on ansatz "
                         f"{given!r}")
    name = given or args.ansatz or "paper"
    if name == "paper":
        return name, None
    from qjax.hardware.compile import pulse_refusal
    from qjax.models.ansatz import make_ansatz

    circuit = (checkpoint_policy.circuit if checkpoint_policy is not None
               else make_ansatz(name).circuit)
    for who in ["dry-run"] if args.dry_run else args.backend:
        if who == "iqm":
            continue
        why = pulse_refusal(circuit, name=f"ansatz {name!r}", who=(
            "--dry-run writes a pulse program that" if who == "dry-run"
            else f"the {who} backend"))
        if why is not None:
            raise ValueError(why)
        if who == "analytic":
            raise ValueError(f"the analytic backend models the paper's PQC "
                             f"(qjax.quantum.prob_one); ansatz {name!r} runs on --backend "
                             "emulator, zhinst or iqm")
    return name, circuit


def _main(args) -> dict:
    try:
        cal = Calibration.load(args.calibration) if args.calibration else Calibration.vtt_q5()
    except TypeError as e:  # a field of the wrong type: the file's fault, not a bug
        raise ValueError(f"calibration {args.calibration}: {e}") from None
    if args.checkpoint is None or args.ansatz is not None:  # refused flags create nothing
        run_circuit(args, None)
    auto = _reset_wait(args, cal)
    check_out_dir(args.dry_run or args.out)
    # a checkpoint is read next (a bad one fails before any instrument is touched); the
    # default agent is trained, if it must be, only once the backends are up
    checkpoint = load_policy(args.checkpoint, args.seed) if args.checkpoint else None
    ansatz, circuit = run_circuit(args, checkpoint)
    if args.dry_run:
        return _dry_run(args, cal, ansatz, circuit, checkpoint)
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    policy = checkpoint if checkpoint is not None \
        else (lambda: default_policy(progress=not args.quiet, ansatz=ansatz,
                                     log=lambda m: print(m, file=sys.stderr)))
    stem = (f"hardware_{args.mode}" + ("" if ansatz == "paper" else f"_{ansatz}")
            + ("_realtime" if args.realtime else ""))
    report = {
        "ansatz": ansatz, "episode_seconds": args.episode_seconds,
        "calibration": cal.to_dict(), "mode": args.mode, "noise": args.noise,
        "frequencies_hz": args.frequency, "reset_wait_us": args.reset_wait_us,
        "reset_wait_auto": auto, "restless": args.restless,
        "restless_decode": (args.restless_decode or "xor") if args.restless else None,
        "levels": args.levels, "greedy": not args.sample_actions,
        "realtime": args.realtime, "header_version": args.header_version,
        "complete": False, "rows": [],
    }
    json_path = args.out / f"{stem}.json"

    def on_row(row: dict) -> None:  # each row reaches the disk as soon as it is measured
        report["rows"].append(row)
        _write_json(json_path, report)

    def on_episode(name, shots, e, ep) -> None:
        log(f"  {name:>9} {shots:>5} shots  episode {e + 1}/{args.episodes}: score "
            f"{ep['score']}" + (f", {ep['deadline_misses']} deadline misses"
                                if args.realtime else ""))

    t0 = time.perf_counter()
    for f in args.frequency:
        res = run_sweep(policy=policy, calibration=cal,
                        backends={b: backend_kwargs(b, args) for b in args.backend},
                        shots_list=args.shots, episodes=args.episodes, frequency_hz=f,
                        mode=args.mode, reset_wait_us=args.reset_wait_us,
                        env_seed=args.seed_env, shot_seed=args.seed_shots,
                        sample_actions=args.sample_actions, header_version=args.header_version,
                        realtime=args.realtime, readout=_restless_readout(args),
                        on_episode=on_episode, on_row=on_row, circuit=circuit,
                        episode_seconds=args.episode_seconds)
        policy = res["policy"]
        for msg in res["close_errors"]:
            print(f"warning: {msg}", file=sys.stderr)
    _finish(args, report, json_path, policy, time.perf_counter() - t0)
    return report


def _finish(args, report: dict, json_path: Path, policy, wall_s: float) -> None:
    """Print the tables, complete the report on disk, draw the figures."""
    from qjax.hardware.cli.run_report import format_realtime, format_table, plot, plot_realtime

    stem = json_path.stem
    rows = report["rows"]
    table = "\n\n".join(
        format_table(rs, rs[0]["max_steps"]) for rs in (
            [r for r in rows if r["frequency_hz"] == f]
            for f in dict.fromkeys(r["frequency_hz"] for r in rows)))
    if args.realtime:
        table += "\n\n" + format_realtime(rows)
    print(table)
    print(f"command tables checked by {rows[0]['ct_validated_by']}")
    weights = None if policy.weights is None else np.asarray(policy.weights).tolist()
    report.update({"agent": policy.source, "table": table, "weights": weights,
                   "theta": policy.theta if policy.circuit is None else None,
                   "wall_s": wall_s, "complete": True,
                   "max_steps": rows[0]["max_steps"], "frequency_hz": args.frequency[0]})
    _write_json(json_path, report)
    png = args.out / f"{stem}.png"
    plot([r for r in rows if r["frequency_hz"] == args.frequency[0]], png,
         "qjax hardware path (" + ("" if report["ansatz"] == "paper" else
                                   f"ansatz {report['ansatz']}, ")
         + f"{args.mode} mode, {'+'.join(args.backend)}, noise {args.noise}, "
         f"{args.frequency[0]:g} Hz, reset {args.reset_wait_us:g} µs)")
    written = [json_path, png]
    if args.realtime:
        written.append(args.out / f"{stem}_frequency.png")
        plot_realtime(rows, written[-1], f"qjax hardware path in real time ({args.mode} mode, "
                      f"noise {args.noise}, reset {args.reset_wait_us:g} µs"
                      + (", restless" if args.restless else "") + ")")
    print("wrote " + ", ".join(map(str, written)))


def _restless_readout(args):
    """``--restless``: ⟨Z⟩ from the emulator's per-shot record, by ``--restless-decode``
    (a ``run_sweep`` readout: per backend and program)."""
    if not args.restless:
        return None

    def for_program(name: str, program):
        if name != "emulator":
            return None
        from qjax.hardware import restless
        from qjax.quantum.noise import NoiseProfile

        cal = program.calibration
        gap_s = (cal.readout_duration_us + program.reset_wait_us) * 1e-6
        model = restless.model_from_noise(NoiseProfile.from_name(args.noise), gap_s)
        mode = args.restless_decode or "xor"
        if mode == "mitigate":
            restless.check_mitigation(model)
        return lambda res: restless.step_expval(res.info["record"], res.info["previous"],
                                                mode, model)

    return for_program


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


if __name__ == "__main__":
    main()
