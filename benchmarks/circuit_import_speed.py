"""Circuits/s of ``qjax.quantum.from_qiskit`` circuits vs PennyLane, and the ``paper`` circuit
imported from Qiskit vs the closed form ``qjax.quantum.expval``, and the parameter-shift
gradient of the ``skolik`` presets vs autodiff of their exact path.

    python -m benchmarks.circuit_import_speed [--quick] [--out runs/benchmarks/circuit_import_speed.json]

Random circuits on 1, 2 and 4 qubits (depth 6 per qubit, over h, sx, s, rx, ry, rz, r, u,
cz, cx, rzz; two inputs and three weights, angles linear in one of them), ``<Z_i>`` of
every qubit for a batch of inputs at one weight vector. Columns: ``qjax``:
``jax.jit(circuit.expval)`` on the batch; ``pennylane``: the same primitive gates in a
``default.qubit`` QNode (interface ``"jax"``) under ``jax.jit(jax.vmap(.))``. ``paper``:
``from_qiskit`` of the paper's Qiskit template (``H Rz Ry Rz Rx``, inputs ``b1 b2 b3``,
weight ``theta``) vs ``jax.jit(qjax.quantum.expval)``. Both peers of a row are timed in
the same process, after compilation, in alternating rounds (a sample of each peer per
round, each of enough blocking calls to last 0.1 s: ``benchmarks._common.time_pair``);
rates are per-call medians, a row's ratio the median of its rounds' ratios (with their
range), so the ratios survive a loaded machine; absolute rates do not. ``gradient``: for
``skolik:2/3/4``, the gradient of a loss of every ``<Z_i>`` in the weights and a scale of
the inputs (the presets' trainable input scaling) at the batch the trainer's update runs
(50 agents x 50 steps) under ``jax.jit``: the 1024-shot parameter-shift rule
(``Circuit.shot_expval``: a pair of circuits on fresh shots per variable angle) vs autodiff
of ``Circuit.expval``; first call (compilation) and median per call of each.
"""

from __future__ import annotations

import math
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks._common import (
    base_parser,
    fmt_rate,
    optional_import,
    time_call,
    time_pair,
    write_json,
)
from qjax.quantum import expval, from_qiskit

SIZES = (1, 2, 4)
GATES_1Q = ("h", "sx", "s", "rx", "ry", "rz", "r", "u")
GATES_2Q = ("cz", "cx", "rzz")


def random_qiskit_circuit(n: int, seed: int, depth_per_qubit: int = 6):
    """``(QuantumCircuit, inputs, weights)``: a random circuit as described above."""
    from qiskit import QuantumCircuit
    from qiskit.circuit import ParameterVector

    rng = np.random.default_rng(seed)
    x, w = ParameterVector("x", 2), ParameterVector("w", 3)

    def angle():
        p = (x if rng.integers(2) else w)
        return float(rng.uniform(0.5, 2)) * p[int(rng.integers(len(p)))] + float(
            rng.uniform(-1, 1))

    qc = QuantumCircuit(n)
    for _ in range(depth_per_qubit * n):
        gates = GATES_1Q + (GATES_2Q if n > 1 else ())
        g = gates[rng.integers(len(gates))]
        if g in GATES_2Q:
            a, b = (int(v) for v in rng.choice(n, 2, replace=False))
            qc.rzz(angle(), a, b) if g == "rzz" else getattr(qc, g)(a, b)
        else:
            k = {"rx": 1, "ry": 1, "rz": 1, "r": 2, "u": 3}.get(g, 0)
            getattr(qc, g)(*[angle() for _ in range(k)], int(rng.integers(n)))
    return qc, x, w


def pennylane_fn(qml, circuit):
    """The circuit's primitive ops as a PennyLane QNode ``f(x (2,), w (3,)) -> <Z_i>``."""
    fixed = {"h": qml.Hadamard, "x": qml.PauliX, "y": qml.PauliY, "z": qml.PauliZ,
             "s": qml.S, "sx": qml.SX, "t": qml.T}
    dev = qml.device("default.qubit", wires=circuit.n_qubits)

    @qml.qnode(dev, interface="jax")
    def f(x, w):
        for op in circuit.ops:
            if op.angle is not None:
                a = op.angle
                v = {"const": 0.0, "input": x, "weight": w}[a.source]
                val = a.offset + a.coeff * (v if a.source == "const" else v[a.index])
            if op.kind == "fixed":
                fixed[op.gate](op.qubits[0])
            elif op.kind == "rot":
                (qml.RX, qml.RY, qml.RZ)[op.axis - 1](val, op.qubits[0])
            elif op.kind == "rzz":
                qml.IsingZZ(val, wires=list(op.qubits))
            else:
                (qml.CZ if op.kind == "cz" else qml.CNOT)(wires=list(op.qubits))
        return [qml.expval(qml.PauliZ(i)) for i in range(circuit.n_qubits)]

    return jax.jit(jax.vmap(lambda x, w: jnp.stack(f(x, w)), in_axes=(0, None)))


def _rates(fa, fb, batch, repeats):
    """Circuits/s of ``fa`` and ``fb`` (``None``: ``fa`` alone) at ``batch`` per call, and
    ``fa``'s speed-up over ``fb`` (the median of the rounds' ratios, with its range), from
    :func:`benchmarks._common.time_pair`."""
    t = time_pair(lambda: jax.block_until_ready(fa()),
                  None if fb is None else (lambda: jax.block_until_ready(fb())),
                  repeats=repeats)
    out = {"a": batch / t.a.median}
    if t.b is not None:
        out.update(b=batch / t.b.median, ratio=t.ratio, ratio_range=[t.ratio_min, t.ratio_max])
    return out


def main(argv=None) -> dict:
    p = base_parser("circuit_import_speed", __doc__.splitlines()[0])
    args = p.parse_args(argv)
    batch = 100 if args.quick else 10_000
    repeats = 2 if args.quick else (args.repeats or 5)
    qml = optional_import("pennylane", hint="pip install 'qjax[bench]'")
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.uniform(-1, 1, (batch, 2)), jnp.float32)
    w = jnp.asarray(rng.uniform(-1, 1, 3), jnp.float32)
    rows = []
    print(f"batch {batch}: circuits/s (per-call medians; ratios: medians over alternating "
          "rounds of the two peers, this process)")
    for n in SIZES:
        qc, xp, wp = random_qiskit_circuit(n, seed=n)
        c = from_qiskit(qc, xp, wp)
        ours = jax.jit(c.expval)
        pl = None
        if qml is not None:
            pl = pennylane_fn(qml, c)
            np.testing.assert_allclose(pl(x[:8], w), ours(x[:8], w), atol=1e-5)
            pl = partial(pl, x, w)
        r = _rates(partial(ours, x, w), pl, batch, repeats)
        row = {"qubits": n, "ops": len(c.ops), "qjax": r["a"]}
        if pl is not None:
            row.update(pennylane=r["b"], ratio=r["ratio"], ratio_range=r["ratio_range"])
        rows.append(row)
        print(f"  {n} qubit(s), {len(c.ops):3d} ops: qjax {fmt_rate(row['qjax'])}, pennylane "
              f"{fmt_rate(row.get('pennylane', math.nan))}, ratio {row.get('ratio', math.nan):.1f}x")
    paper = _paper_row(batch, repeats)
    print(f"  paper preset: from_qiskit {fmt_rate(paper['from_qiskit'])}, closed form "
          f"{fmt_rate(paper['closed_form'])}, ratio {paper['ratio']:.2f}x")
    grad_batch = 100 if args.quick else 2500
    grads = gradient_rows(grad_batch, repeats, PS_PRESETS[:1] if args.quick else PS_PRESETS)
    print(f"gradient (weights, input scale) at batch {grad_batch}: 1024-shot parameter shift "
          "vs exact autodiff")
    for g in grads:
        print(f"  {g['ansatz']} ({g['shift_pairs']} shift pairs): parameter shift "
              f"{g['ps_ms']:.1f} ms (first call {g['ps_first_call_s']:.1f} s), exact "
              f"{g['exact_ms']:.2f} ms (first call {g['exact_first_call_s']:.1f} s): "
              f"{g['ratio']:.0f}x")
    result = {"benchmark": "circuit_import_speed", "quick": args.quick, "batch": batch,
              "random_circuits": rows, "paper": paper,
              "gradient": {"batch": grad_batch, "shots": PS_SHOTS, "rows": grads}}
    write_json(args.out, result)
    return result


def _paper_row(batch, repeats):
    from qjax.quantum.qiskit_export import qiskit_template

    qc, p = qiskit_template(measure=False)
    c = from_qiskit(qc, inputs=p[:3], weights=p[3:])
    beta = jnp.asarray(np.random.default_rng(1).uniform(-1.5, 1.5, (batch, 3)), jnp.float32)
    theta = jnp.float32(0.3)
    imported = jax.jit(lambda b, t: c.expval(b, t[None])[..., 0])
    closed = jax.jit(expval)
    np.testing.assert_allclose(imported(beta, theta), closed(beta, theta), atol=2e-6)
    r = _rates(lambda: imported(beta, theta), lambda: closed(beta, theta), batch, repeats)
    return {"from_qiskit": r["a"], "closed_form": r["b"], "ratio": r["ratio"],
            "ratio_range": r["ratio_range"]}


def markdown_table(doc: dict) -> str:
    """The run's tables in Markdown (``python -m experiments.docs --circuit-import-speed``)."""
    lines = [(f"Batch {doc['batch']}, circuits/s (per-call medians after compilation, the two "
              "peers of a row timed in alternating rounds; ratio: the median of the rounds' "
              "ratios, their range in brackets):"),
             "", "| circuit | ops | from_qiskit | PennyLane `default.qubit` (jit + vmap) | ratio |",
             "|---|---:|---:|---:|---:|"]
    for r in doc["random_circuits"]:
        pl = r.get("pennylane")
        rng = f" ({_range(r)})" if r.get("ratio_range") else ""
        peer, ratio = (fmt_rate(pl), f"{r['ratio']:.1f}x{rng}") if pl else ("not installed", "-")
        name = f"{r['qubits']} qubit{'s' if r['qubits'] > 1 else ''}"
        lines.append(f"| {name} | {r['ops']} | {fmt_rate(r['qjax'])} | {peer} | {ratio} |")
    p = doc["paper"]
    lines += ["", (f"The paper's circuit imported from its Qiskit template: "
              f"{fmt_rate(p['from_qiskit'])} against the closed form `expval`'s "
              f"{fmt_rate(p['closed_form'])} (**{p['ratio']:.2f}x**"
              + (f"; rounds {_range(p)}" if p.get("ratio_range") else "") + ")."), ""]
    g = doc["gradient"]
    lines += [(f"Gradient in the weights and the input scale at batch {g['batch']} (50 agents "
              f"x 50 steps, the update's), {g['shots']}-shot parameter shift against autodiff "
              "of the exact path:"), "",
              ("| ansatz | shift pairs | parameter shift ms | first call s | exact ms | "
              "first call s | ratio |"), "|---|---:|---:|---:|---:|---:|---:|"]
    for r in g["rows"]:
        lines.append(f"| {r['ansatz']} | {r['shift_pairs']} | {r['ps_ms']:.1f} | "
                     f"{r['ps_first_call_s']:.1f} | {r['exact_ms']:.2f} | "
                     f"{r['exact_first_call_s']:.1f} | {r['ratio']:.0f}x |")
    return "\n".join(lines)


def _range(row: dict) -> str:
    lo, hi = row["ratio_range"]
    return f"{lo:.1f}-{hi:.1f}"


PS_PRESETS = ("skolik:2", "skolik:3", "skolik:4")
PS_SHOTS = 1024


def gradient_rows(batch, repeats, presets):
    """Per preset: the parameter-shift and the exact gradient of the weights and an input
    scale, first call and median per call (ms), and their ratio."""
    return [_gradient_row(spec, batch, repeats) for spec in presets]


def _gradient_row(spec, batch, repeats):
    from qjax.models import make_ansatz

    c = make_ansatz(spec).circuit
    rng = np.random.default_rng(2)
    x = jnp.asarray(rng.uniform(-1, 1, (batch, c.n_inputs)), jnp.float32)
    w = jnp.asarray(rng.uniform(-1, 1, c.n_weights), jnp.float32)
    scale = jnp.arange(1, c.n_qubits + 1, dtype=jnp.float32)
    key = jax.random.key(0)
    lam = jnp.ones((c.n_inputs,), jnp.float32)
    # the inputs through a trainable scale, as the presets' "scaled" feature map feeds them
    # in training: their angles carry a derivative, so parameter shift shifts every angle
    fns = {"ps": jax.jit(jax.grad(
               lambda w, lam: jnp.sum(c.shot_expval(key, lam * x, w, PS_SHOTS) * scale),
               argnums=(0, 1))),
           "exact": jax.jit(jax.grad(lambda w, lam: jnp.sum(c.expval(lam * x, w) * scale),
                                     argnums=(0, 1)))}
    row = {"ansatz": spec, "qubits": c.n_qubits, "shift_pairs": c.n_variable_angles}
    for name, f in fns.items():
        t0 = time.perf_counter()
        jax.block_until_ready(f(w, lam))
        row[f"{name}_first_call_s"] = time.perf_counter() - t0
        row[f"{name}_ms"] = 1e3 * time_call(lambda f=f: jax.block_until_ready(f(w, lam)),
                                            repeats=repeats, warmup=0).median
    row["ratio"] = row["ps_ms"] / row["exact_ms"]
    return row


if __name__ == "__main__":
    main()
