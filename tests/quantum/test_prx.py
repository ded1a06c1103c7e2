"""The PRX decomposition and the angle wrap, against Qiskit's Statevector and float64 NumPy."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from qjax.quantum import expval, pqc_prx_pulses, wrap_angle
from qjax.quantum.prx import prx_sequence, prx_sequence_jax


def _edge_angles():
    k = np.arange(-40, 41)
    base = np.concatenate([k * math.pi, k * math.pi / 2, k * 180.0])
    return np.concatenate([base, np.nextafter(base, np.inf), np.nextafter(base, -np.inf),
                           np.random.default_rng(0).uniform(-1e4, 1e4, 5000), [0.0, -0.0]])


@pytest.mark.parametrize("half", [math.pi, 180.0])
def test_wrap_angle_range_period_and_namespaces(half):
    x = _edge_angles()
    floats = np.array([wrap_angle(float(v), half) for v in x])
    assert np.all(floats > -half) and np.all(floats <= half)
    # the same angle modulo the period (float64 reference)
    turns = (x - floats) / (2 * half)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    # NumPy arrays give the float path bit for bit
    np.testing.assert_array_equal(wrap_angle(x, half), floats)
    assert isinstance(wrap_angle(np.float64(1.0), half), float)
    # JAX (float32): in range, and the same angle up to float32 rounding
    xj = jnp.asarray(x[np.abs(x) < 1e3], jnp.float32)
    yj = np.asarray(wrap_angle(xj, half), np.float64)
    assert np.all(yj > -half - 1e-4) and np.all(yj <= half + 1e-4)  # float32 pi > pi
    turns = (np.asarray(xj, np.float64) - yj) / (2 * half)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-5)
    assert math.isnan(wrap_angle(math.inf, half))


def test_wrap_angle_keeps_in_range_values_near_identity():
    x = np.random.default_rng(1).uniform(-math.pi, math.pi, 1000)
    np.testing.assert_allclose(wrap_angle(x), x, atol=1e-15)
    assert wrap_angle(math.pi) == math.pi and wrap_angle(-math.pi) == math.pi


def test_pqc_prx_pulses_is_the_circuit_in_every_namespace():
    from qiskit import QuantumCircuit
    from qiskit.quantum_info import Statevector

    rng = np.random.default_rng(2)
    beta, theta = rng.uniform(-4, 4, (50, 3)), rng.uniform(-7, 7, 50)
    for b, t in zip(beta, theta):
        qc = QuantumCircuit(1)
        for angle, phase in pqc_prx_pulses(*b, t):
            qc.r(angle, phase, 0)
        p = Statevector.from_instruction(qc).probabilities()
        assert p[0] - p[1] == pytest.approx(float(expval(jnp.asarray(b), t)), abs=2e-6)
        assert prx_sequence(b, t) == [tuple(map(float, x)) for x in pqc_prx_pulses(*b, t)]
    angles, phases = prx_sequence_jax(jnp.asarray(beta), jnp.asarray(theta))
    want = np.array([pqc_prx_pulses(*b, t) for b, t in zip(beta, theta)])  # (n, 3, 2)
    np.testing.assert_allclose(angles, want[..., 0], atol=1e-6)
    np.testing.assert_allclose(phases, want[..., 1], atol=1e-6)
    vec = np.array(pqc_prx_pulses(beta[:, 0], beta[:, 1], beta[:, 2], theta), dtype=object)
    np.testing.assert_array_equal(np.asarray(vec[2, 1], float), -beta[:, 0] - beta[:, 2])


def test_prx_sequence_refuses_bad_input():
    with pytest.raises(ValueError, match="shape"):
        prx_sequence(np.zeros(2), 0.1)
    with pytest.raises(ValueError, match="finite"):
        prx_sequence(np.array([0.0, np.nan, 0.0]), 0.1)


def test_single_qubit_circuits_merge_into_one_prx_and_a_virtual_z():
    from qiskit import QuantumCircuit
    from qiskit.circuit import ParameterVector
    from qiskit.quantum_info import Operator

    from qjax.quantum import from_qiskit
    from qjax.quantum.prx import single_qubit_prx

    rng = np.random.default_rng(5)
    x, w = ParameterVector("x", 2), ParameterVector("w", 2)
    for seed in range(8):
        qc = QuantumCircuit(1)
        for g in rng.choice(["h", "sx", "s", "sdg", "x", "y", "z", "rx", "ry", "rz", "r", "u"],
                            10):
            k = {"rx": 1, "ry": 1, "rz": 1, "r": 2, "u": 3}.get(str(g), 0)
            args = [float(rng.uniform(1, 2)) * (x if rng.integers(2) else w)[int(
                rng.integers(2))] + float(rng.uniform(-1, 1)) for _ in range(k)]
            getattr(qc, str(g))(*args, 0)
        for p in [*x, *w]:  # every parameter used
            qc.ry(0.7 * p, 0)
        c = from_qiskit(qc, x, w)
        xv, wv = rng.uniform(-3, 3, (4, 2)), rng.uniform(-3, 3, 2)
        angle, phase, gamma = single_qubit_prx(c, xv, wv)
        assert angle.shape == (4,) and np.all((angle >= 0) & (angle <= math.pi + 1e-12))
        for b in range(4):
            bound = qc.assign_parameters({**dict(zip(x, xv[b])), **dict(zip(w, wv))})
            merged = QuantumCircuit(1)
            merged.r(angle[b], phase[b], 0)
            merged.rz(gamma[b], 0)
            # equal as unitaries up to a global phase
            assert Operator(merged).equiv(Operator(bound), atol=1e-9)
