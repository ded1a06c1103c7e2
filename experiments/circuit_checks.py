"""The circuit simulator against Qiskit, each check with its worst deviation.

    python -m experiments.circuit_checks [--out runs/circuit_checks.json] [--quick]

Checks (``tests/quantum/test_circuits.py`` asserts each one's limit on the same numbers):

* ``statevector_n{1..4}``: exact ``<Z_i>``, ``<Z_0 Z_{n-1}>`` and probabilities of random
  circuits over every supported gate against ``qiskit.quantum_info.Statevector``: the
  largest absolute difference.
* ``basic_simulator_n{1,3}``: ``Circuit.counts`` (20 000 shots) against
  ``BasicSimulator`` counts of the same bound circuit: the worst ``z`` over bitstrings,
  ``z = (|ours - theirs| - 1) / sqrt(2 N p (1 - p))`` (two independent samples; one count
  of discreteness forgiven).
* ``aer_fake_adonis_{layout}``: probabilities under :class:`~qjax.quantum.DeviceNoise`
  against ``qiskit-aer`` with ``IQMFakeAdonis().noise_model`` (40 000 shots) of random
  circuits transpiled to the device (``r``, ``cz``) with virtual ``rz`` gates added (aer
  puts no error on ``rz``): the worst ``z = (|counts - N p| - 1) / sqrt(N p (1 - p))``.
* ``native_export``: ``Circuit.to_qiskit(native=True)`` (only ``r`` and ``cz``) against the
  plain export, as unitaries (``qiskit.quantum_info.Operator``, global phase removed), for
  random circuits and the presets: the largest absolute matrix-entry difference.
* ``to_native``: ``Circuit.to_native`` (with the star's SWAP routing) against the circuit,
  exact ``<Z_i>``: the largest absolute difference.

Random circuits, inputs and weights come from fixed seeds, so each number is reproducible.
"""

from __future__ import annotations

import argparse
import json
from functools import lru_cache
from pathlib import Path

import numpy as np

ONE_Q = ("h", "x", "y", "z", "s", "sdg", "sx", "rx", "ry", "rz", "r", "u")
TWO_Q = ("cz", "cx", "rzz")


def random_circuit(n, depth, seed, n_in=2, n_w=3, gates=None):
    """Random Qiskit circuit over ``gates`` (default: every supported gate); angles are
    constants or linear in one input or weight. Returns ``(qc, inputs, weights)``."""
    from qiskit import QuantumCircuit
    from qiskit.circuit import ParameterVector

    rng = np.random.default_rng(seed)
    x, w = ParameterVector("x", n_in), ParameterVector("w", n_w)

    def angle():
        kind = rng.integers(3)
        if kind == 0:
            return float(rng.uniform(-3, 3))
        p = (x if kind == 1 else w)[int(rng.integers(n_in if kind == 1 else n_w))]
        return float(rng.uniform(-2, 2)) * p + float(rng.uniform(-1, 1))

    qc = QuantumCircuit(n)
    pool = tuple(g for g in (gates or ONE_Q + TWO_Q) if n > 1 or g not in TWO_Q)
    for _ in range(depth):
        g = pool[rng.integers(len(pool))]
        if g in TWO_Q:
            a, b = (int(v) for v in rng.choice(n, 2, replace=False))
            qc.rzz(angle(), a, b) if g == "rzz" else getattr(qc, g)(a, b)
        else:
            q = int(rng.integers(n))
            n_angles = {"rx": 1, "ry": 1, "rz": 1, "r": 2, "u": 3}.get(g, 0)
            getattr(qc, g)(*[angle() for _ in range(n_angles)], q)
    for p in list(x) + list(w):  # every parameter used at least once
        qc.rx(0.5 * p, int(rng.integers(n)))
    return qc, x, w


def bind(qc, x, w, xv, wv):
    return qc.assign_parameters({**dict(zip(x, xv)), **dict(zip(w, wv))})


def _pauli_z(n, qubits):
    from qiskit.quantum_info import SparsePauliOp

    return SparsePauliOp("".join("Z" if n - 1 - k in qubits else "I" for k in range(n)))


def statevector_check(n: int, seeds=range(3)) -> float:
    """Largest ``|ours - Statevector|`` over ``<Z_i>``, ``<Z_0 Z_{n-1}>`` and P(bitstring)."""
    from qiskit.quantum_info import Statevector

    from qjax.quantum import from_qiskit

    worst = 0.0
    for seed in seeds:
        qc, x, w = random_circuit(n, 12, seed)
        c = from_qiskit(qc, x, w)
        rng = np.random.default_rng(100 + seed)
        xv, wv = rng.uniform(-2, 2, (4, 2)), rng.uniform(-2, 2, 3)
        pairs = [(0, n - 1)] if n > 1 else []
        got = np.asarray(c.expval(xv, wv, pairs=pairs))
        probs = np.asarray(c.probs(xv, wv))
        for b in range(4):
            sv = Statevector.from_instruction(bind(qc, x, w, xv[b], wv))
            want = [sv.expectation_value(_pauli_z(n, [i])).real for i in range(n)]
            want += [sv.expectation_value(_pauli_z(n, list(p))).real for p in pairs]
            worst = max(worst, float(np.max(np.abs(got[b] - want))),
                        float(np.max(np.abs(probs[b] - sv.probabilities()))))
    return worst


def basic_simulator_check(n: int, shots: int = 20_000, seeds=range(3)) -> float:
    """Worst ``|z|`` of our counts against BasicSimulator's (difference of two samples)."""
    import jax
    from qiskit.providers.basic_provider import BasicSimulator

    from qjax.quantum import from_qiskit

    worst = 0.0
    for seed in seeds:
        qc, x, w = random_circuit(n, 12, 40 + seed)
        c = from_qiskit(qc, x, w)
        xv, wv = np.array([0.3, -1.1]), np.array([0.7, 0.1, -0.5])
        ours = np.asarray(c.counts(jax.random.key(seed), xv[None], wv, shots))[0]
        if ours.sum() != shots:
            raise AssertionError(f"counts sum to {ours.sum()}, not {shots}")
        bound = bind(qc, x, w, xv, wv)
        bound.measure_all()
        res = BasicSimulator().run(bound, shots=shots, seed_simulator=seed).result()
        theirs = np.zeros(2 ** n)
        for key, v in res.get_counts().items():
            theirs[int(key.replace(" ", ""), 2)] = v
        p = np.asarray(c.probs(xv[None], wv), np.float64)[0]
        worst = max(worst, _worst_z(ours - theirs, np.sqrt(2 * shots * p * (1 - p))))
    return worst


def _worst_z(diff, sd) -> float:
    """Largest ``(|diff| - 1) / sd`` (at least 0): the deviation in standard deviations, one
    count of discreteness forgiven (an outcome of probability 1e-6 seen once in 40 000
    shots is no evidence against the model; its plain z would be ~5)."""
    excess = np.maximum(np.abs(diff) - 1.0, 0.0)
    z = np.where(sd > 0, excess / np.maximum(sd, 1e-300), np.where(excess > 0, np.inf, 0.0))
    return float(np.max(z))


@lru_cache(maxsize=1)
def _adonis():
    from iqm.qiskit_iqm import IQMFakeAdonis

    return IQMFakeAdonis()


def _with_virtual_rz(native, seed):
    """``native`` with a random ``rz`` after every ``r`` (aer: no error on ``rz``)."""
    from qiskit import QuantumCircuit

    rng = np.random.default_rng(seed)
    out = QuantumCircuit(*native.qregs, *native.cregs)
    for inst in native.data:
        out.append(inst.operation, inst.qubits, inst.clbits)
        if inst.operation.name == "r":
            out.rz(float(rng.uniform(-3, 3)), inst.qubits[0])
    return out


def aer_fake_adonis_check(layout, shots: int = 40_000, seeds=range(2)) -> dict:
    """Worst ``|z|`` of aer's counts under IQMFakeAdonis noise against our probabilities,
    and whether the ideal circuit is farther from aer than the noise model (always)."""
    from qiskit import transpile
    from qiskit_aer import AerSimulator

    from qjax.quantum import DeviceNoise, from_qiskit

    backend, worst, noise_visible = _adonis(), 0.0, True
    for seed in seeds:
        qc, x, w = random_circuit(len(layout), 8, 60 + seed)
        bound = bind(qc, x, w, [0.4, -0.8], [1.0, -0.3, 0.6])
        native = _with_virtual_rz(transpile(bound, backend, initial_layout=list(layout),
                                            optimization_level=0, seed_transpiler=seed),
                                  seed)
        c = from_qiskit(native)  # all 5 physical qubits
        noise = DeviceNoise.fake_adonis(range(5))
        p = np.asarray(c.probs(np.zeros((1, 0)), np.zeros(0), noise=noise), np.float64)[0]
        measured = native.copy()
        measured.measure_all()
        sim = AerSimulator(noise_model=backend.noise_model, seed_simulator=seed)
        counts = sim.run(measured, shots=shots).result().get_counts()
        theirs = np.zeros(32)
        for key, v in counts.items():
            theirs[int(key.split(" ")[0], 2)] += v
        worst = max(worst, _worst_z(theirs - shots * p, np.sqrt(shots * p * (1 - p))))
        ideal = np.asarray(c.probs(np.zeros((1, 0)), np.zeros(0)))[0]
        noise_visible &= bool(np.sum((theirs / shots - p) ** 2)
                              < np.sum((theirs / shots - ideal) ** 2))
    return {"worst_z": worst, "noise_visible": noise_visible}


def _unitary_difference(a, b) -> float:
    """Largest ``|A - e^{i phi} B|`` entry, the global phase ``phi`` fitted."""
    overlap = np.vdot(b.reshape(-1), a.reshape(-1))
    phase = overlap / abs(overlap) if abs(overlap) > 0 else 1.0
    return float(np.max(np.abs(a - phase * b)))


def _preset_circuits():
    from qjax.models import make_ansatz

    return [make_ansatz(s).circuit for s in ("reupload", "hsiao:2", "hsiao:3", "hsiao:4",
                                             "skolik:2", "skolik:3", "skolik:4")]


def native_export_check(seeds=range(6)) -> dict:
    """``to_qiskit(native=True)`` against ``to_qiskit()`` as unitaries; gate names used."""
    from qiskit.quantum_info import Operator

    from qjax.quantum import from_qiskit

    gates = tuple(g for g in ONE_Q + TWO_Q if g != "rzz")
    circuits = [from_qiskit(*random_circuit(n, 14, 80 + s, gates=gates))
                for s in seeds for n in (1, 2, 3)] + _preset_circuits()
    worst, names = 0.0, set()
    for i, c in enumerate(circuits):
        rng = np.random.default_rng(200 + i)
        xv, wv = rng.uniform(-2, 2, c.n_inputs), rng.uniform(-2, 2, c.n_weights)
        plain = c.to_qiskit(xv, wv, measure=False)
        native = c.to_qiskit(xv, wv, measure=False, native=True)
        names.update(inst.operation.name for inst in native.data)
        worst = max(worst, _unitary_difference(Operator(native).data, Operator(plain).data))
    return {"worst_abs_diff": worst, "native_gates": sorted(names)}


def to_native_check() -> float:
    """Largest ``|<Z_i>|`` difference of :meth:`Circuit.to_native` (star routing of
    IQMFakeAdonis, circuit qubit 0 on QB3) against the circuit, for the presets."""
    from qjax.quantum import DeviceNoise

    worst = 0.0
    for i, c in enumerate(_preset_circuits()):
        noise = DeviceNoise.fake_adonis((2, 0, 1, 3, 4)[:c.n_qubits])
        nat = c.to_native(noise.coupled_pairs())
        noise.check(nat)
        rng = np.random.default_rng(300 + i)
        xv, wv = rng.uniform(-2, 2, (5, c.n_inputs)), rng.uniform(-2, 2, c.n_weights)
        worst = max(worst, float(np.max(np.abs(np.asarray(nat.expval(xv, wv))
                                                - np.asarray(c.expval(xv, wv))))))
    return worst


#: Limits the tests assert: float32 round-off for exact values, 5 sigma for counts.
LIMITS = {"statevector": 2e-6, "basic_simulator": 5.0, "aer_fake_adonis": 5.0,
          "native_export": 1e-9, "to_native": 2e-6}


def run_all(quick: bool = False) -> dict:
    out = {}
    for n in (1, 2, 3, 4):
        out[f"statevector_n{n}"] = {"worst_abs_diff": statevector_check(n),
                                    "limit": LIMITS["statevector"]}
    for n in ((1,) if quick else (1, 3)):
        out[f"basic_simulator_n{n}"] = {"worst_z": basic_simulator_check(n),
                                        "limit": LIMITS["basic_simulator"]}
    for layout in (((2, 0),) if quick else ((2, 0), (2, 4, 1))):
        out["aer_fake_adonis_" + "-".join(map(str, layout))] = {
            **aer_fake_adonis_check(layout), "limit": LIMITS["aer_fake_adonis"]}
    out["native_export"] = {**native_export_check(), "limit": LIMITS["native_export"]}
    out["to_native"] = {"worst_abs_diff": to_native_check(), "limit": LIMITS["to_native"]}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.circuit_checks",
                                description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("runs/circuit_checks.json"))
    p.add_argument("--quick", action="store_true", help="one case per sampled check")
    args = p.parse_args(argv)
    res = run_all(args.quick)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))
    print("| check | worst | limit |\n|---|---|---|")
    for name, r in res.items():
        key = "worst_z" if "worst_z" in r else "worst_abs_diff"
        print(f"| {name} | {key.replace('_', ' ')} {r[key]:.3g} | {r['limit']:g} |")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
