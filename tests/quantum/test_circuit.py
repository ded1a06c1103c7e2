"""The PQC against Qiskit's Statevector, and the gates against their definitions."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from qiskit.circuit.library import HGate, RGate, RXGate, RYGate, RZGate
from qiskit.quantum_info import Operator, Statevector

from qjax import quantum as q
from qjax.quantum import circuit as qc
from qjax.quantum import gates


def random_inputs(seed, n):
    rng = np.random.default_rng(seed)
    beta = rng.uniform(-math.pi / 2, math.pi / 2, (n, 3))  # arctan range
    theta = rng.uniform(-3 * math.pi, 3 * math.pi, n)  # a trained theta can be anything
    return beta, theta


def test_gates_match_qiskit_matrices():
    rng = np.random.default_rng(0)
    for t, phi in rng.uniform(-4, 4, (20, 2)):
        for ours, ref in ((gates.rx(t), RXGate(t)), (gates.ry(t), RYGate(t)),
                          (gates.rz(t), RZGate(t)), (gates.prx(t, phi), RGate(t, phi))):
            np.testing.assert_allclose(np.asarray(ours), Operator(ref).data, atol=2e-6)
    np.testing.assert_allclose(np.asarray(gates.H), Operator(HGate()).data, atol=1e-7)


def test_gates_are_unitary_and_broadcast():
    t = jnp.linspace(-5, 5, 12).reshape(3, 4)
    for u in (gates.rx(t), gates.ry(t), gates.rz(t), gates.prx(t, 0.3 * t)):
        assert u.shape == (3, 4, 2, 2)
        eye = jnp.einsum("...ji,...jk->...ik", jnp.conj(u), u)
        np.testing.assert_allclose(np.asarray(eye), np.broadcast_to(np.eye(2), eye.shape),
                                   atol=1e-6)


def test_prx_definition():
    """PRX(a, p) = exp(-i (X cos p + Y sin p) a / 2)."""
    from scipy.linalg import expm

    X, Y = np.array(gates.X), np.array(gates.Y)
    for a, p in np.random.default_rng(1).uniform(-4, 4, (10, 2)):
        ref = expm(-1j * (X * math.cos(p) + Y * math.sin(p)) * a / 2)
        np.testing.assert_allclose(np.asarray(gates.prx(a, p)), ref, atol=2e-6)


def qiskit_expval(beta, theta):
    sv = Statevector.from_instruction(q.to_qiskit(beta, theta, measure=False))
    p = sv.probabilities()
    return p[0] - p[1]


def test_expval_matches_qiskit_statevector():
    beta, theta = random_inputs(2, 1000)
    ref = np.array([qiskit_expval(b, t) for b, t in zip(beta, theta)])
    with jax.enable_x64(True):
        ours = np.asarray(q.expval(beta, theta))
        sv = np.asarray(qc.expval_statevector(beta, theta))
        dm = np.asarray(qc.expval_density(qc.density_matrix(beta, theta)))
    np.testing.assert_allclose(ours, ref, atol=1e-12)
    np.testing.assert_allclose(sv, ref, atol=1e-12)
    np.testing.assert_allclose(dm, ref, atol=1e-12)
    ours32 = np.asarray(q.expval(beta.astype(np.float32), theta.astype(np.float32)))
    np.testing.assert_allclose(ours32, ref, atol=2e-6)


def test_statevector_matches_qiskit_up_to_global_phase():
    beta, theta = random_inputs(3, 50)
    with jax.enable_x64(True):
        ours = np.asarray(qc.statevector(beta, theta))
    for psi, b, t in zip(ours, beta, theta):
        ref = Statevector.from_instruction(q.to_qiskit(b, t, measure=False)).data
        assert abs(abs(np.vdot(ref, psi)) - 1) < 1e-12


def test_prx_export_equals_circuit():
    beta, theta = random_inputs(4, 200)
    for b, t in zip(beta, theta):
        sv = Statevector.from_instruction(q.to_qiskit_prx(b, t, measure=False)).probabilities()
        assert sv[0] - sv[1] == pytest.approx(qiskit_expval(b, t), abs=1e-12)
    circ = q.to_qiskit(beta[0], theta[0])
    assert circ.num_qubits == 1 and circ.count_ops()["measure"] == 1


def test_expval_broadcasts():
    beta, _ = random_inputs(5, 24)
    beta = jnp.asarray(beta, jnp.float32).reshape(2, 12, 3)
    theta = jnp.linspace(-1, 1, 12)
    out = q.expval(beta, theta)
    assert out.shape == (2, 12)
    np.testing.assert_allclose(out[1, 3], q.expval(beta[1, 3], theta[3]), rtol=1e-6)
    assert q.expval(beta, 0.5).shape == (2, 12)
    vm = jax.vmap(jax.vmap(q.expval))(beta, jnp.broadcast_to(theta, (2, 12)))
    np.testing.assert_allclose(vm, out, rtol=1e-6, atol=1e-7)


def test_check_grads_exact_path():
    beta, theta = random_inputs(6, 8)
    with jax.enable_x64(True):
        check_grads(q.expval, (jnp.asarray(beta), jnp.asarray(theta)), order=2,
                    modes=["fwd", "rev"])


@pytest.mark.parametrize("bad", [np.zeros(2), np.zeros((5, 4)), np.zeros(())])
def test_bad_beta_shape_refused(bad):
    with pytest.raises(ValueError, match="size 3"):
        q.expval(bad, 0.1)
    with pytest.raises(ValueError):
        q.to_qiskit(bad, 0.1)


def test_sincos_accuracy_against_float64_numpy():
    """float32 sincos (range reduction + polynomials) within 2e-7 of float64 NumPy for
    |x| <= 1e5, including the multiples of pi/2 where the reduction switches."""
    rng = np.random.default_rng(0)
    grid = np.arange(-4000, 4001) * (np.pi / 2)
    x = np.concatenate([rng.uniform(-np.pi, np.pi, 200_000), rng.uniform(-1e5, 1e5, 200_000),
                        grid, np.nextafter(grid.astype(np.float32), np.float32(np.inf)),
                        [0.0, -0.0]]).astype(np.float32)
    s, c = jax.jit(qc.sincos)(jnp.asarray(x))
    xd = x.astype(np.float64)
    assert np.max(np.abs(np.asarray(s, np.float64) - np.sin(xd))) < 2e-7
    assert np.max(np.abs(np.asarray(c, np.float64) - np.cos(xd))) < 2e-7
    # the derivative (autodiff through the polynomial) is cos to the same accuracy
    ds = jax.vmap(jax.grad(lambda t: qc.sincos(t)[0]))(jnp.asarray(x[:10_000]))
    assert np.max(np.abs(np.asarray(ds, np.float64) - np.cos(xd[:10_000]))) < 3e-7
