"""from_qiskit circuits against Qiskit: Statevector (exact), BasicSimulator counts (5 sigma),
qiskit-aer with IQMFakeAdonis on its natives (5 sigma); gradients against autodiff."""

from __future__ import annotations

import math
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from qiskit import QuantumCircuit, transpile
from qiskit.circuit import ParameterVector
from qiskit.quantum_info import SparsePauliOp, Statevector

from qjax.quantum import DeviceNoise, from_qiskit

ONE_Q = ("h", "x", "y", "z", "s", "sdg", "sx", "rx", "ry", "rz", "r", "u")
TWO_Q = ("cz", "cx", "rzz")
N_SIGMA = 5.0


def random_circuit(n, depth, seed, n_in=2, n_w=3):
    """Random circuit over every supported gate; angles are constants or linear in one
    input or weight (coefficient and offset random)."""
    rng = np.random.default_rng(seed)
    x, w = ParameterVector("x", n_in), ParameterVector("w", n_w)

    def angle():
        kind = rng.integers(3)
        if kind == 0:
            return float(rng.uniform(-3, 3))
        p = (x if kind == 1 else w)[int(rng.integers(n_in if kind == 1 else n_w))]
        return float(rng.uniform(-2, 2)) * p + float(rng.uniform(-1, 1))

    qc = QuantumCircuit(n)
    for _ in range(depth):
        gates = ONE_Q + (TWO_Q if n > 1 else ())
        g = gates[rng.integers(len(gates))]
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


def _bind(qc, x, w, xv, wv):
    return qc.assign_parameters({**dict(zip(x, xv)), **dict(zip(w, wv))})


def _pauli_z(n, qubits):
    return SparsePauliOp("".join("Z" if n - 1 - k in qubits else "I" for k in range(n)))


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_expval_and_probs_match_statevector(n):
    worst = 0.0
    for seed in range(3):
        qc, x, w = random_circuit(n, 12, seed)
        c = from_qiskit(qc, x, w)
        rng = np.random.default_rng(100 + seed)
        xv, wv = rng.uniform(-2, 2, (4, 2)), rng.uniform(-2, 2, 3)
        pairs = [(0, n - 1)] if n > 1 else []
        got = np.asarray(c.expval(xv, wv, pairs=pairs))
        probs = np.asarray(c.probs(xv, wv))
        assert got.shape == (4, n + len(pairs)) and probs.shape == (4, 2 ** n)
        for b in range(4):
            sv = Statevector.from_instruction(_bind(qc, x, w, xv[b], wv))
            want = [sv.expectation_value(_pauli_z(n, [i])).real for i in range(n)]
            want += [sv.expectation_value(_pauli_z(n, list(p))).real for p in pairs]
            worst = max(worst, np.max(np.abs(got[b] - want)),
                        np.max(np.abs(probs[b] - sv.probabilities())))
    assert worst < 2e-6, worst


def test_batch_jit_and_vmap_over_weights():
    qc, x, w = random_circuit(2, 10, 7)
    c = from_qiskit(qc, x, w)
    xv = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (3, 5, 2)), jnp.float32)
    ws = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (4, 3)), jnp.float32)
    out = jax.jit(jax.vmap(c.expval, in_axes=(None, 0)))(xv, ws)
    assert out.shape == (4, 3, 5, 2)
    np.testing.assert_allclose(out[2, 1, 3], c.expval(xv[1, 3], ws[2]), atol=1e-6)


@pytest.mark.parametrize("n", [1, pytest.param(3, marks=pytest.mark.slow)])
def test_parameter_shift_gradient_equals_autodiff(n):
    qc, x, w = random_circuit(n, 14, 11 + n)
    c = from_qiskit(qc, x, w)
    xv = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, (6, 2)), jnp.float32)
    wv = jnp.asarray([0.3, -0.7, 1.1], jnp.float32)
    pairs = [(0, 2)] if n > 1 else []
    mix = jnp.asarray(np.random.default_rng(3).normal(size=(6, n + len(pairs))), jnp.float32)

    def loss(f):
        return lambda xx, ww: jnp.sum(mix * f(xx, ww))

    exact = jax.grad(loss(lambda a, b: c.expval(a, b, pairs=pairs)), argnums=(0, 1))(xv, wv)
    ps = jax.grad(loss(lambda a, b: c.shot_expval(None, a, b, None, pairs=pairs)),
                  argnums=(0, 1))(xv, wv)
    for e, p in zip(exact, ps):
        np.testing.assert_allclose(p, e, atol=2e-5)
    assert np.max(np.abs(exact[1])) > 1e-2  # the weights do matter


@pytest.mark.slow
def test_shot_gradient_is_unbiased_within_5_sigma():
    qc, x, w = random_circuit(2, 10, 21)
    c = from_qiskit(qc, x, w)
    xv, wv, shots = jnp.asarray([[0.2, -0.4]]), jnp.asarray([0.5, -0.2, 0.9]), 256
    want = jax.grad(lambda ww: c.expval(xv, ww).sum())(wv)
    g = jax.vmap(lambda k: jax.grad(lambda ww: c.shot_expval(k, xv, ww, shots).sum())(wv))(
        jax.random.split(jax.random.key(5), 400))
    se = np.std(np.asarray(g), axis=0) / math.sqrt(400)
    assert np.all(np.abs(np.mean(np.asarray(g), 0) - want) < N_SIGMA * se + 1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("n", [1, 3])
def test_counts_match_basic_simulator_within_5_sigma(n):
    from qiskit.providers.basic_provider import BasicSimulator

    shots = 20_000
    for seed in range(3):
        qc, x, w = random_circuit(n, 12, 40 + seed)
        c = from_qiskit(qc, x, w)
        xv, wv = np.array([0.3, -1.1]), np.array([0.7, 0.1, -0.5])
        ours = np.asarray(c.counts(jax.random.key(seed), xv[None], wv, shots))[0]
        assert ours.sum() == shots
        bound = _bind(qc, x, w, xv, wv)
        bound.measure_all()
        res = BasicSimulator().run(bound, shots=shots, seed_simulator=seed).result()
        theirs = np.zeros(2 ** n)
        for key, v in res.get_counts().items():
            theirs[int(key.replace(" ", ""), 2)] = v
        p = np.asarray(c.probs(xv[None], wv))[0]
        sd = np.sqrt(2 * shots * p * (1 - p)) + 1e-9  # difference of two samples
        assert np.all(np.abs(ours - theirs) < N_SIGMA * sd + 1), (ours, theirs)


@lru_cache(maxsize=1)
def _adonis():
    from iqm.qiskit_iqm import IQMFakeAdonis

    return IQMFakeAdonis()


@pytest.mark.slow
def test_fake_adonis_tables_are_the_installed_package():
    prof = _adonis().error_profile
    from qjax.quantum.device_noise import FAKE_ADONIS_COUPLERS, FAKE_ADONIS_CZ_NS

    assert {tuple(k): v for k, v in prof.two_qubit_gate_depolarizing_error_parameters[
        "cz"].items()} == FAKE_ADONIS_COUPLERS
    assert prof.two_qubit_gate_durations["cz"] == FAKE_ADONIS_CZ_NS


@pytest.mark.slow
@pytest.mark.parametrize("layout", [[2, 0], [2, 4, 1]])
def test_noise_matches_aer_fake_adonis_within_5_sigma(layout):
    from qiskit_aer import AerSimulator

    backend, shots = _adonis(), 40_000
    n = len(layout)
    for seed in range(2):
        qc, x, w = random_circuit(n, 8, 60 + seed)
        bound = _bind(qc, x, w, [0.4, -0.8], [1.0, -0.3, 0.6])
        native = transpile(bound, backend, initial_layout=layout, optimization_level=0,
                           seed_transpiler=seed)
        c = from_qiskit(native)  # all 5 physical qubits
        noise = DeviceNoise.fake_adonis(range(5))
        p = np.asarray(c.probs(np.zeros((1, 0)), np.zeros(0), noise=noise))[0]
        measured = native.copy()
        measured.measure_all()
        sim = AerSimulator(noise_model=backend.noise_model, seed_simulator=seed)
        counts = sim.run(measured, shots=shots).result().get_counts()
        theirs = np.zeros(32)
        for key, v in counts.items():
            theirs[int(key.split(" ")[0], 2)] += v
        sd = np.sqrt(shots * p * (1 - p)) + 1e-9
        assert np.all(np.abs(theirs - shots * p) < N_SIGMA * sd + 1)
        # the ideal circuit is farther away than the noise model (noise is visible)
        ideal = np.asarray(c.probs(np.zeros((1, 0)), np.zeros(0)))[0]
        assert np.sum((theirs / shots - p) ** 2) < np.sum((theirs / shots - ideal) ** 2)


def test_refusals():
    qc, x, w = random_circuit(2, 6, 1)
    with pytest.raises(ValueError, match="neither inputs nor weights"):
        from_qiskit(qc, x, [])
    bad = QuantumCircuit(1)
    bad.rx(x[0] * x[0], 0)
    with pytest.raises(ValueError, match="not linear"):
        from_qiskit(bad, x)
    two = QuantumCircuit(1)
    two.rx(x[0] + w[0], 0)
    with pytest.raises(ValueError, match="2 parameters"):
        from_qiskit(two, x, w)
    native = QuantumCircuit(2)
    native.r(0.3, 0.1, 0)
    native.cz(0, 1)
    with pytest.raises(ValueError, match=r"\(QB1-QB2\): not a coupler; IQMFakeAdonis couples"):
        from_qiskit(native).expval(np.zeros(0), np.zeros(0),
                                   noise=DeviceNoise.fake_adonis([0, 1]))
    with pytest.raises(ValueError, match="natives r and cz"):
        from_qiskit(qc, x, w).expval(np.zeros(2), np.zeros(3),
                                     noise=DeviceNoise.fake_adonis([2, 0]))
    with pytest.raises(ValueError, match="weights must have shape"):
        from_qiskit(qc, x, w).expval(np.zeros(2), np.zeros(2))


def test_export_round_trip():
    qc, x, w = random_circuit(3, 12, 3)
    c = from_qiskit(qc, x, w)
    xv, wv = np.array([0.1, 0.9]), np.array([-0.4, 0.2, 1.3])
    out = c.to_qiskit(xv, wv, measure=False)
    assert not out.parameters
    want = Statevector.from_instruction(_bind(qc, x, w, xv, wv)).probabilities()
    np.testing.assert_allclose(Statevector.from_instruction(out).probabilities(), want,
                               atol=1e-9)
