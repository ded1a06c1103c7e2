"""Host-side cost of one control step of the hardware path, in both modes.

``python -m benchmarks.hardware_step`` times, per control step: the policy (features
β = arctan(·) and the classical head on ⟨Z⟩), the PRX compilation (three wrapped pulses),
waveforms + command table (:meth:`qjax.hardware.compile.StepCompiler.compile`), and the
serialisation to the bytes a device upload carries. Targets: < 1 ms per step in waveform
mode and < 0.2 ms in CT mode, against the ≈ 121 ms fixed cost per iteration the paper
measured on VTT Q5 (fit of its Table 2: 121 ms + 237 µs/shot).

Peer, in the same process: building the same step with zhinst-toolkit's own objects
(``CommandTable`` with its JSON-schema validation, ``Waveforms.get_raw_vector``), which is
what a straightforward zhinst-toolkit script does per step. Also reported, for context: the
pulse-level emulator's time per step (the emulated QPU, not host overhead).
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from benchmarks._common import base_parser, fmt_ratio, write_json
from qjax.hardware.timing import fit_low_level

PAPER_FIXED_S = fit_low_level().intercept_s  # the paper's per-iteration overhead (≈ 121 ms)
TARGET_S = {"waveforms": 1e-3, "ct": 0.2e-3}


def _random_obs(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(0.0, [0.5, 0.5, 0.05, 0.5], size=(n, 4))


def _head():
    """The classical head of a hybrid actor (fresh weights: its cost does not depend on them)."""
    import jax
    import jax.numpy as jnp

    from qjax.hardware.loop import numpy_head, policy_theta
    from qjax.models import make_models

    actor, _ = make_models("hybrid_exact")
    variables = actor.init(jax.random.key(0), jnp.zeros((4,)))
    variables = jax.tree.map(np.asarray, variables)
    return numpy_head(actor, variables), policy_theta(actor, variables)


def _per_step(fn, items, repeats: int) -> float:
    """Median over repeats of (time of ``fn`` over all items) / len(items)."""
    fn(items[0])
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for x in items:
            fn(x)
        out.append((time.perf_counter() - t0) / len(items))
    return statistics.median(out)


def bench_mode(mode: str, *, steps: int, repeats: int, head, theta: float) -> dict:
    from qjax.hardware import make_backend
    from qjax.hardware.artifacts import serialise_step
    from qjax.hardware.calibration import Calibration
    from qjax.hardware.compile import StepCompiler, wrapped_pulses

    cal = Calibration.vtt_q5()
    comp = StepCompiler(cal, mode=mode)
    obs = list(_random_obs(steps))
    betas = [np.arctan(o[1:]) for o in obs]
    arts = [comp.compile(b, theta) for b in betas]
    zs = list(np.random.default_rng(1).uniform(-1, 1, steps))

    def policy(i):
        np.arctan(obs[i][1:])
        return int(np.argmax(head(zs[i])))

    idx = list(range(steps))
    t_policy = _per_step(policy, idx, repeats)
    t_prx = _per_step(lambda b: wrapped_pulses(b, theta), betas, repeats)
    t_compile = _per_step(lambda b: comp.compile(b, theta), betas, repeats)
    t_serial = _per_step(serialise_step, arts, repeats)

    def whole(i):
        beta = np.arctan(obs[i][1:])
        serialise_step(comp.compile(beta, theta))
        return int(np.argmax(head(zs[i])))

    t_total = _per_step(whole, idx, repeats)

    # peer: the same step with zhinst-toolkit's objects
    from zhinst.toolkit import CommandTable, Waveforms

    from qjax.hardware.command_table import load_offline_schema

    schema = load_offline_schema()

    def toolkit_step(a):
        ct = CommandTable(schema)  # validates every assignment against the schema
        for e in a.command_table["table"]:
            entry = ct.table[e["index"]]
            entry.waveform.index = e["waveform"]["index"]
            entry.amplitude0.value = e["amplitude0"]["value"]
            entry.amplitude1.value = e["amplitude1"]["value"]
            if "phase0" in e:
                entry.phase0.value = e["phase0"]["value"]
                entry.phase1.value = e["phase1"]["value"]
        ct.as_dict()
        w = Waveforms()
        for k, (i, q) in a.waveforms.items():
            w[k] = (i, q)
            w.get_raw_vector(k)

    peer_items = arts[: max(20, steps // 20)]
    t_peer = _per_step(toolkit_step, peer_items, max(1, repeats // 2))

    be = make_backend("emulator", noise="vtt_q5")
    be.setup(comp.program(shots=1024))
    t_emulator = _per_step(be.execute, arts[: max(50, steps // 10)], max(1, repeats // 2))

    return {
        "mode": mode, "steps": steps, "repeats": repeats,
        "policy_s": t_policy, "prx_s": t_prx, "compile_s": t_compile,
        "waveforms_ct_s": max(t_compile - t_prx, 0.0), "serialise_s": t_serial,
        "host_step_s": t_total, "target_s": TARGET_S[mode],
        "meets_target": bool(t_total < TARGET_S[mode]),
        "paper_fixed_s": PAPER_FIXED_S, "speedup_vs_paper_overhead": PAPER_FIXED_S / t_total,
        "zhinst_toolkit_step_s": t_peer, "ratio_toolkit_over_qjax": t_peer / t_total,
        "emulator_execute_s_1024_shots": t_emulator,
        "upload_bytes": arts[0].upload_bytes,
    }


def main(argv=None):
    p = base_parser("hardware_step", __doc__.split("\n\n")[0])
    args = p.parse_args(argv)
    steps = 200 if args.quick else 2000
    repeats = args.repeats or (3 if args.quick else 7)
    head, theta = _head()
    rows = [bench_mode(m, steps=steps, repeats=repeats, head=head, theta=theta)
            for m in ("waveforms", "ct")]
    us = lambda s: f"{1e6 * s:8.1f} µs"
    print(f"host cost per control step (median of {repeats} × {steps} steps)")
    print(f"{'mode':>9} | {'policy':>11} {'PRX':>11} {'wave+CT':>11} {'serialise':>11} | "
          f"{'total':>11} {'target':>9} | {'vs paper 121 ms':>15} | {'zhinst-toolkit':>14} "
          f"{'ratio':>6} | {'emulator':>9} | bytes")
    for r in rows:
        print(f"{r['mode']:>9} | {us(r['policy_s'])} {us(r['prx_s'])} {us(r['waveforms_ct_s'])} "
              f"{us(r['serialise_s'])} | {us(r['host_step_s'])} "
              f"{('< ' + str(int(r['target_s'] * 1e6)) + ' µs'):>8} "
              f"{'✓' if r['meets_target'] else '✗'} | "
              f"{fmt_ratio(r['speedup_vs_paper_overhead']):>15} | "
              f"{1e3 * r['zhinst_toolkit_step_s']:11.2f} ms {fmt_ratio(r['ratio_toolkit_over_qjax']):>6}"
              f" | {1e3 * r['emulator_execute_s_1024_shots']:6.2f} ms | {r['upload_bytes']}")
    print("(policy = features + head + argmax; wave+CT = compile − PRX; total = the whole "
          "host step; zhinst-toolkit = the same step with CommandTable + Waveforms objects; "
          "emulator = pulse-level QPU per step, not host overhead)")
    write_json(args.out, {"rows": rows, "paper_fixed_s": PAPER_FIXED_S,
                          "targets_s": TARGET_S, "quick": bool(args.quick)})
    if not math.isfinite(rows[0]["host_step_s"]):
        raise SystemExit(1)
    return rows


if __name__ == "__main__":
    main()
