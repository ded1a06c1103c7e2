"""Circuits/s of the paper's PQC: qjax vs PennyLane, Qiskit Statevector, BasicSimulator, Aer.

    python -m benchmarks.circuit_speed [--quick] [--out runs/benchmarks/circuit_speed.json]

The circuit is the paper's ``H, RZ(b1), RY(b2), RZ(b3), RX(theta), <Z>`` on one qubit, with
a batch of encoding angles ``beta`` drawn in (-pi/2, pi/2) (the arctan range) and one
trainable ``theta`` (as in one agent's forward pass over a batch of states). Columns:

* ``qjax_exact``: ``jax.jit(qjax.quantum.expval)`` (closed form) on the whole batch.
* ``qjax_shots``: ``jax.jit(qjax.quantum.shot_expval)`` with 1024 shots (one binomial draw
  per circuit, the exact sampling distribution of 1024 measurements).
* ``qjax_exact_xla_trig`` (reference, not library code): the same closed form with XLA's
  ``jnp.sin``/``jnp.cos``, as ``expval`` was before it used ``qjax.quantum.sincos`` (on
  CPU XLA does not vectorise them: six of them were ~95 % of its time).
* ``pennylane``: ``default.qubit`` QNode (interface ``"jax"``) under ``jax.jit(jax.vmap(.))``,
  the fastest way PennyLane runs a batch of this circuit on CPU.
* ``qiskit_statevector``: ``Statevector(qc).expectation_value(Z)`` per circuit, the circuit
  bound from a parameterised template (``assign_parameters``) in a Python loop.
* ``qiskit_basic``: ``BasicSimulator().run([bound circuits], shots=1024)``, the backend the
  paper trained on; binding the circuits is included (a user has to do it).
* ``qiskit_aer``: ``AerSimulator(max_parallel_threads=1).run([bound circuits], shots=1024)``,
  one job for the whole batch. (On this shared 2-core machine Aer's default OpenMP threads
  made it 10x slower and erratic, and its ``parameter_binds`` path cost ~17 ms per bind,
  so the column uses the fastest setting measured.)

Slow peers are capped by a time budget: once a peer's measured rate says a batch would
take longer than the budget, it is timed on a sub-batch that fits the budget and its
circuits/s at the full batch is the sub-batch rate (they run circuits one after another,
so the rate is flat in batch size); such entries carry ``"extrapolated_from": n`` in the
JSON and a ``*`` in the table. JAX columns are always measured at the full batch.

JAX columns are measured two ways. ``circuits_per_s``: one call at a time, each waited
for (``block_until_ready`` per call: the latency of one batch, including dispatch and, where
XLA splits a kernel over the CPU threads, the wake-up of the second thread, ~100 us here).
``stream_circuits_per_s``: calls issued back to back for about ``STREAM_S`` seconds and
waited for once at the end (JAX's asynchronous dispatch overlaps each call's overheads with
the previous one's work): the throughput of a sweep that runs many batches.

Target: qjax exact >= 10x PennyLane at batch >= 1000 (both measures reported).
"""

from __future__ import annotations

import math
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks._common import (
    base_parser,
    fmt_rate,
    fmt_ratio,
    optional_import,
    time_call,
    time_compile,
    write_json,
)
from qjax.quantum import expval, shot_expval

BATCH_SIZES = (1, 10, 100, 1000, 10_000, 100_000)
SHOTS = 1024
THETA = 0.3


def random_betas(batch: int, seed: int = 0) -> np.ndarray:
    """``(batch, 3)`` encoding angles in (-pi/2, pi/2), float32."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-math.pi / 2, math.pi / 2, size=(batch, 3)).astype(np.float32)


# ----------------------------------------------------------------------------- JAX columns
#: seconds of back-to-back calls per stream measurement (after one warm-up call)
STREAM_S = 0.3


def time_stream(fn, *, budget_s: float = STREAM_S, repeats: int = 3) -> float:
    """Seconds per call of ``fn`` issued back to back without waiting, blocking only on
    the last result; the median over ``repeats`` streams of ~``budget_s`` seconds."""
    jax.block_until_ready(fn())
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    calls = max(10, int(budget_s / max(time.perf_counter() - t0, 1e-7)))
    per_call = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            out = fn()
        jax.block_until_ready(out)
        per_call.append((time.perf_counter() - t0) / calls)
    return float(np.median(per_call))


def bench_jax_fn(fn, args, *, batch: int, repeats: int, stream_s: float = STREAM_S) -> dict:
    compiled, compile_s = time_compile(jax.jit(fn), *args)
    timing = time_call(lambda: jax.block_until_ready(compiled(*args)), repeats=repeats)
    stream = time_stream(lambda: compiled(*args), budget_s=stream_s)
    return {"circuits_per_s": batch / timing.median, "stream_circuits_per_s": batch / stream,
            "compile_s": compile_s, "timing": timing.as_dict(), "stream_s_per_call": stream}


def qjax_exact(betas: np.ndarray, repeats: int, stream_s: float = STREAM_S) -> dict:
    b = jnp.asarray(betas)
    return bench_jax_fn(lambda b, t: expval(b, t), (b, jnp.float32(THETA)),
                        batch=len(betas), repeats=repeats, stream_s=stream_s)


def qjax_shots(betas: np.ndarray, repeats: int, stream_s: float = STREAM_S) -> dict:
    b = jnp.asarray(betas)
    return bench_jax_fn(lambda k, b, t: shot_expval(k, b, t, SHOTS),
                        (jax.random.key(0), b, jnp.float32(THETA)), batch=len(betas),
                        repeats=repeats, stream_s=stream_s)


def expval_xla_trig(beta, theta):
    """:func:`qjax.quantum.expval`'s closed form with XLA's ``sin``/``cos``."""
    theta = jnp.asarray(theta, beta.dtype)
    c1, s1 = jnp.cos(beta[..., 0]), jnp.sin(beta[..., 0])
    return (jnp.sin(theta) * (c1 * jnp.cos(beta[..., 1]) * jnp.sin(beta[..., 2])
                              + s1 * jnp.cos(beta[..., 2]))
            - jnp.cos(theta) * c1 * jnp.sin(beta[..., 1]))


def qjax_exact_xla_trig(betas: np.ndarray, repeats: int, stream_s: float = STREAM_S) -> dict:
    b = jnp.asarray(betas)
    return bench_jax_fn(expval_xla_trig, (b, jnp.float32(THETA)), batch=len(betas),
                        repeats=repeats, stream_s=stream_s)


def make_pennylane(qml):
    dev = qml.device("default.qubit", wires=1)

    @qml.qnode(dev, interface="jax")
    def circuit(beta, theta):
        qml.Hadamard(0)
        qml.RZ(beta[0], 0)
        qml.RY(beta[1], 0)
        qml.RZ(beta[2], 0)
        qml.RX(theta, 0)
        return qml.expval(qml.PauliZ(0))

    return jax.vmap(circuit, in_axes=(0, None))


def pennylane(fn, betas: np.ndarray, repeats: int, stream_s: float = STREAM_S) -> dict:
    b = jnp.asarray(betas)
    return bench_jax_fn(fn, (b, jnp.float32(THETA)), batch=len(betas), repeats=repeats,
                        stream_s=stream_s)


# -------------------------------------------------------------------------- Qiskit columns
def qiskit_template():
    from qjax.quantum.qiskit_export import qiskit_template as template

    return template(measure=True)


class QiskitPeers:
    """Callables ``run(betas) -> outputs`` for the three Qiskit columns."""

    def __init__(self, aer_module):
        from qiskit.providers.basic_provider import BasicSimulator
        from qiskit.quantum_info import SparsePauliOp, Statevector

        self._sv_cls, self._z = Statevector, SparsePauliOp("Z")
        self.template, self.params = qiskit_template()
        self.template_nomeas = self.template.remove_final_measurements(inplace=False)
        self.basic = BasicSimulator()
        self.aer = (aer_module.AerSimulator(max_parallel_threads=1)
                    if aer_module is not None else None)

    def _bind(self, qc, beta):
        return qc.assign_parameters([float(beta[0]), float(beta[1]), float(beta[2]), THETA])

    def statevector(self, betas):
        return [self._sv_cls(self._bind(self.template_nomeas, b)).expectation_value(self._z)
                for b in betas]

    def basic_sim(self, betas):
        circuits = [self._bind(self.template, b) for b in betas]
        return self.basic.run(circuits, shots=SHOTS, seed_simulator=1).result().get_counts()

    def aer_sim(self, betas):
        circuits = [self._bind(self.template, b) for b in betas]
        return self.aer.run(circuits, shots=SHOTS, seed_simulator=1).result().get_counts()


def bench_capped(fn, betas: np.ndarray, *, repeats: int, budget_s: float,
                 prev_rate: float | None) -> dict:
    """Time ``fn(betas)``, or ``fn`` on a sub-batch if the full batch would bust the budget.

    The sub-batch size comes from the last measured rate; a batched peer (Aer) whose rate
    still grows with the batch gets its sub-batch enlarged until the rate settles.
    """
    batch = len(betas)
    rate = prev_rate
    n = batch
    for _ in range(4):
        if rate is not None and n / rate > budget_s:
            n = max(1, min(batch, int(budget_s * rate)))
        timing = time_call(lambda n=n: fn(betas[:n]), repeats=repeats, warmup=1)
        new_rate = n / timing.median
        if n == batch or new_rate < 1.5 * (rate or new_rate):
            break
        rate, n = new_rate, batch  # rate still rising: retry with a larger sub-batch
    out = {"circuits_per_s": new_rate, "compile_s": None, "timing": timing.as_dict()}
    if n < batch:
        out["extrapolated_from"] = n
    return out


def main(argv=None) -> dict:
    p = base_parser("circuit_speed", __doc__.splitlines()[0])
    p.add_argument("--batch-sizes", type=int, nargs="+", default=None)
    p.add_argument("--budget", type=float, default=None,
                   help="seconds per timed call of a slow peer before it is capped")
    args = p.parse_args(argv)
    repeats = args.repeats or (2 if args.quick else 5)
    batch_sizes = args.batch_sizes or ((1, 100) if args.quick else BATCH_SIZES)
    budget_s = args.budget or (0.05 if args.quick else 1.0)
    stream_s = 0.02 if args.quick else STREAM_S

    qml = optional_import("pennylane", peer="pennylane", hint="pip install 'qjax[bench]'")
    qiskit = optional_import("qiskit", peer="qiskit_statevector/qiskit_basic",
                             hint="pip install qiskit")
    aer = optional_import("qiskit_aer", peer="qiskit_aer", hint="pip install qiskit-aer")
    skipped = {name: "not installed" for name, mod in
               (("pennylane", qml), ("qiskit", qiskit), ("qiskit_aer", aer)) if mod is None}
    pl_fn = make_pennylane(qml) if qml is not None else None
    qk = QiskitPeers(aer) if qiskit is not None else None
    peers = []
    if qk is not None:
        peers += [("qiskit_statevector", qk.statevector), ("qiskit_basic", qk.basic_sim)]
        if qk.aer is not None:
            peers.append(("qiskit_aer", qk.aer_sim))

    cols = ["qjax_exact", "qjax_shots", "qjax_exact_xla_trig", "pennylane"] + [n for n, _ in peers]
    print("circuits/s (* = capped by the time budget, rate measured on a sub-batch)")
    print(f"{'batch':>7} " + " ".join(f"{c:>18}" for c in cols)
          + f" {'exact/pennylane':>15} {'exact/xla_trig':>14} {'shots/qiskit_basic':>18}"
          f" {'shots/aer':>10}")
    rows, prev = [], {}
    for batch in batch_sizes:
        betas = random_betas(batch)
        row = {"batch": batch, "qjax_exact": qjax_exact(betas, repeats, stream_s),
               "qjax_shots": qjax_shots(betas, repeats, stream_s),
               "qjax_exact_xla_trig": qjax_exact_xla_trig(betas, repeats, stream_s)}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # PennyLane asks for complex128 under x32
            row["pennylane"] = (pennylane(pl_fn, betas, repeats, stream_s) if pl_fn
                                else None)
        for name, fn in peers:
            row[name] = bench_capped(fn, betas, repeats=min(repeats, 3), budget_s=budget_s,
                                     prev_rate=prev.get(name))
            prev[name] = row[name]["circuits_per_s"]

        def ratio(a, b, row=row):
            return (row[a]["circuits_per_s"] / row[b]["circuits_per_s"]
                    if row.get(a) and row.get(b) else None)

        row["ratio_exact_vs_pennylane"] = ratio("qjax_exact", "pennylane")
        row["stream_ratio_exact_vs_pennylane"] = (
            row["qjax_exact"]["stream_circuits_per_s"] / row["pennylane"]["stream_circuits_per_s"]
            if row.get("pennylane") else None)
        row["ratio_exact_vs_xla_trig"] = ratio("qjax_exact", "qjax_exact_xla_trig")
        row["ratio_exact_vs_statevector"] = ratio("qjax_exact", "qiskit_statevector")
        row["ratio_shots_vs_qiskit_basic"] = ratio("qjax_shots", "qiskit_basic")
        row["ratio_shots_vs_qiskit_aer"] = ratio("qjax_shots", "qiskit_aer")
        rows.append(row)
        cells = []
        for c in cols:
            r = row.get(c)
            star = "*" if r and "extrapolated_from" in r else ""
            cells.append(f"{fmt_rate(r['circuits_per_s'] if r else None) + star:>18}")
        print(f"{batch:>7} " + " ".join(cells)
              + f" {fmt_ratio(row['ratio_exact_vs_pennylane']):>15}"
              f" {fmt_ratio(row['ratio_exact_vs_xla_trig']):>14}"
              f" {fmt_ratio(row['ratio_shots_vs_qiskit_basic']):>18}"
              f" {fmt_ratio(row['ratio_shots_vs_qiskit_aer']):>10}", flush=True)

    jax_cols = ["qjax_exact", "qjax_shots", "qjax_exact_xla_trig", "pennylane"]
    print("\nJAX columns as a stream of back-to-back calls (asynchronous dispatch), circuits/s")
    print(f"{'batch':>7} " + " ".join(f"{c:>18}" for c in jax_cols) + f" {'exact/pennylane':>15}")
    for row in rows:
        print(f"{row['batch']:>7} " + " ".join(
            f"{fmt_rate(row[c]['stream_circuits_per_s'] if row.get(c) else None):>18}"
            for c in jax_cols) + f" {fmt_ratio(row['stream_ratio_exact_vs_pennylane']):>15}")

    def target_of(key):
        ratios = [r[key] for r in rows if r["batch"] >= 1000 and r[key] is not None]
        return {"met": all(x >= 10 for x in ratios) if ratios else None,
                "min_ratio": min(ratios, default=None)}

    target = {"statement": "qjax exact circuits/s >= 10x PennyLane (jit+vmap) at batch >= 1000",
              "one_call_at_a_time": target_of("ratio_exact_vs_pennylane"),
              "stream": target_of("stream_ratio_exact_vs_pennylane")}
    for name in ("one_call_at_a_time", "stream"):
        t = target[name]
        print(f"target {target['statement']}, {name.replace('_', ' ')}: "
              + {True: "MET", False: "MISSED", None: "not measured"}[t["met"]]
              + (f" (min ratio {t['min_ratio']:.1f})" if t["min_ratio"] else ""))
    print("compile s (qjax exact / shots / pennylane) at the largest batch: "
          + " / ".join(f"{rows[-1][c]['compile_s']:.2f}" if rows[-1].get(c) else "-"
                       for c in ("qjax_exact", "qjax_shots", "pennylane")))
    payload = {"benchmark": "circuit_speed", "quick": args.quick, "unit": "circuits/s",
               "shots": SHOTS, "repeats": repeats, "budget_s": budget_s, "rows": rows,
               "skipped": skipped, "target": target, "time": time.time()}
    write_json(args.out, payload)
    return payload


if __name__ == "__main__":
    main()
