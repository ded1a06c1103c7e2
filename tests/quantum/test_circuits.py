"""from_qiskit circuits against Qiskit: Statevector (exact), BasicSimulator counts (5 sigma),
qiskit-aer with IQMFakeAdonis on its natives (5 sigma), the native export as unitaries;
gradients against autodiff. The numbers come from :mod:`experiments.circuit_checks` (whose
``python -m`` command lists every check's worst deviation); ``pytest -s`` prints them."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from qiskit import QuantumCircuit
from qiskit.quantum_info import Statevector

from experiments.circuit_checks import (
    LIMITS,
    _adonis,
    aer_fake_adonis_check,
    basic_simulator_check,
    bind,
    native_export_check,
    random_circuit,
    statevector_check,
    to_native_check,
)
from qjax.quantum import DeviceNoise, from_qiskit

N_SIGMA = 5.0


def _bind(qc, x, w, xv, wv):
    return bind(qc, x, w, xv, wv)


def _report(name, value, limit):
    """Print a check's worst deviation (``pytest -s`` shows it) and return it."""
    print(f"\n[circuit check] {name}: worst {value:.3g} (limit {limit:g})")
    return value


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_expval_and_probs_match_statevector(n):
    worst = _report(f"statevector n={n} |diff|", statevector_check(n), LIMITS["statevector"])
    assert worst < LIMITS["statevector"], worst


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


def _map_lengths(fn, *args):
    """The trip counts of the ``lax.map`` loops (scans) in ``fn``'s jaxpr."""
    found = []

    def walk(jaxpr):
        for eqn in jaxpr.eqns:
            if eqn.primitive.name == "scan":
                found.append(eqn.params["length"])
            for sub in jax.core.jaxprs_in_params(eqn.params):
                walk(sub)

    walk(jax.make_jaxpr(fn)(*args).jaxpr)
    return found


@pytest.mark.parametrize("observed", [False, True])
def test_parameter_shift_skips_input_angles_without_a_derivative(observed):
    """Inputs that carry no derivative (a feature map without trainable parameters): the
    rule shifts only the weights' angles, and the weight gradient is the same bit for bit
    as when the inputs' angles are shifted too (each pair keeps its own shots)."""
    qc, x, w = random_circuit(2, 14, 13)
    c = from_qiskit(qc, x, w)
    from qjax.quantum import _circuit_ops as co

    n_weight_rows = int(co.shifted_rows(c, False).size)
    n_rows = len(co._variable(c))
    assert 0 < n_weight_rows < n_rows  # the circuit has input angles to skip
    xv = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, (6, 2)), jnp.float32)
    wv = jnp.asarray([0.3, -0.7, 1.1], jnp.float32)
    key, shots = jax.random.key(4), 256
    z = c.shot_expval(key, xv, wv, shots)
    mix = jnp.asarray(np.random.default_rng(3).normal(size=(6, 2)), jnp.float32)

    def loss(ww, xx):
        out = (c.observed_shot_expval(z, key, xx, ww, shots) if observed
               else c.shot_expval(key, xx, ww, shots))
        return jnp.sum(mix * out)

    g_w = jax.jit(jax.grad(loss))(wv, xv)
    g_both = jax.jit(jax.grad(loss, argnums=(0, 1)))(wv, xv)
    np.testing.assert_array_equal(g_w, g_both[0])
    assert np.max(np.abs(g_both[1])) > 0  # the inputs' angles are shifted when needed
    assert n_weight_rows in _map_lengths(jax.grad(loss), wv, xv)
    assert n_weight_rows not in _map_lengths(jax.grad(loss, argnums=(0, 1)), wv, xv)
    assert n_rows in _map_lengths(jax.grad(loss, argnums=(0, 1)), wv, xv)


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
    worst = _report(f"BasicSimulator counts n={n} |z|", basic_simulator_check(n),
                    LIMITS["basic_simulator"])
    assert worst < N_SIGMA, worst


@pytest.mark.slow
def test_fake_adonis_tables_are_the_installed_package():
    prof = _adonis().error_profile
    from qjax.quantum.device_noise import FAKE_ADONIS_COUPLERS, FAKE_ADONIS_CZ_NS

    assert {tuple(k): v for k, v in prof.two_qubit_gate_depolarizing_error_parameters[
        "cz"].items()} == FAKE_ADONIS_COUPLERS
    assert prof.two_qubit_gate_durations["cz"] == FAKE_ADONIS_CZ_NS


@pytest.mark.slow
@pytest.mark.parametrize("layout", [(2, 0), (2, 4, 1)])
def test_noise_matches_aer_fake_adonis_within_5_sigma(layout):
    """Random circuits transpiled to r/cz with virtual rz gates added, against aer."""
    r = aer_fake_adonis_check(layout)
    _report(f"aer IQMFakeAdonis layout={layout} |z|", r["worst_z"], LIMITS["aer_fake_adonis"])
    assert r["worst_z"] < N_SIGMA, r
    # the ideal circuit is farther away than the noise model (noise is visible)
    assert r["noise_visible"]


def test_native_export_is_the_same_unitary_in_r_and_cz():
    r = native_export_check()
    _report("to_qiskit(native=True) vs Operator |diff|", r["worst_abs_diff"],
            LIMITS["native_export"])
    assert r["worst_abs_diff"] < LIMITS["native_export"], r
    assert r["native_gates"] == ["cz", "r"]


def test_to_native_keeps_the_circuit_and_is_accepted_by_device_noise():
    worst = _report("to_native vs circuit <Z> |diff|", to_native_check(),
                    LIMITS["to_native"])
    assert worst < LIMITS["to_native"]
    qc = QuantumCircuit(3)
    qc.cz(1, 2)  # QB1-QB2 on the star: routed through QB3 (circuit qubit 0)
    noise = DeviceNoise.fake_adonis([2, 0, 1])
    nat = from_qiskit(qc).to_native(noise.coupled_pairs())
    assert sum(op.kind == "cz" for op in nat.ops) == 7
    with pytest.raises(ValueError, match="no qubit is coupled to both"):
        from_qiskit(qc).to_native([(0, 1)])
    rzz = QuantumCircuit(2)
    rzz.rzz(0.3, 0, 1)
    with pytest.raises(ValueError, match="rzz has no native form"):
        from_qiskit(rzz).to_native()
    with pytest.raises(ValueError, match="rzz has no native form"):
        from_qiskit(rzz).to_qiskit(np.zeros(0), np.zeros(0), native=True)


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


# ------------------------------------------------------------------------- eager calls
def test_eager_calls_on_new_inputs_compile_nothing_new():
    """A 3-qubit circuit (its sines stored, :func:`qjax.quantum._stored.stored`) and its
    shot sampler called eagerly on new inputs: after the first call of each, no program is
    compiled (a loop bound eagerly would be a new program per call, kept by JAX's caches,
    until the process runs out of memory maps)."""
    import logging

    from qjax.models.ansatz import make_ansatz

    circuit = make_ansatz("skolik").circuit
    rng = np.random.default_rng(0)

    def calls():
        x = rng.normal(size=(circuit.n_inputs,)).astype(np.float32)
        w = rng.normal(size=(circuit.n_weights,)).astype(np.float32)
        z = circuit.expval(x, w)
        s = circuit.shot_expval(jax.random.key(int(rng.integers(1 << 30))), x, w, 64)
        assert np.all(np.abs(np.asarray(z)) <= 1.0) and np.all(np.abs(np.asarray(s)) <= 1.0)

    messages = []

    class Record(logging.Handler):
        def emit(self, record):
            messages.append(record.getMessage())

    calls()
    handler = Record(level=logging.WARNING)
    logging.getLogger("jax").addHandler(handler)
    try:
        with jax.log_compiles():
            for _ in range(3):
                calls()
    finally:
        logging.getLogger("jax").removeHandler(handler)
    assert not [m for m in messages if m.startswith("Compiling")], messages
