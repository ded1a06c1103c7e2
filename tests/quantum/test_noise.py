"""The device-noise model against qiskit-aer running iqm-client's IQMFakeAdonis.

References: the installed iqm-client fake backend (its numbers and its noise model) and
qiskit-aer (shot sampling and its exact density-matrix simulator). Shot comparisons use
5 sigma of the binomial standard deviation, with fixed seeds.
"""

from __future__ import annotations

import math
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qjax.quantum import estimate_from_prob_one, expval, shot_expval, to_qiskit_prx
from qjax.quantum import noise as qn
from qjax.quantum.noise import NoiseProfile
from qjax.quantum.prx import prx_sequence

AER_SHOTS = 100_000
N_SIGMA = 5.0


@lru_cache(maxsize=1)
def _adonis():
    from iqm.qiskit_iqm import IQMFakeAdonis

    return IQMFakeAdonis()


def _random_inputs(seed: int, n: int):
    rng = np.random.default_rng(seed)
    # beta = arctan(features) lies in (-pi/2, pi/2); theta is unconstrained.
    beta = rng.uniform(-math.pi / 2, math.pi / 2, size=(n, 3))
    theta = rng.uniform(-math.pi, math.pi, size=n)
    return beta, theta


def _transpiled(backend, beta, theta, layout_index: int, *, measure: bool = True):
    from qiskit import transpile

    circuits = [to_qiskit_prx(b, t, measure=measure) for b, t in zip(beta, theta)]
    out = transpile(circuits, backend, optimization_level=0, initial_layout=[layout_index])
    for qc, b, t in zip(out, beta, theta):
        rs = [ins for ins in qc.data if ins.operation.name == "r"]
        assert len(rs) == 3, f"expected three r gates, got {qc.count_ops()}"
        assert {qc.find_bit(q).index for ins in rs for q in ins.qubits} == {layout_index}
        assert set(qc.count_ops()) <= {"r", "measure"}
        for ins, (angle, phase) in zip(rs, prx_sequence(b, t)):
            np.testing.assert_allclose([float(p) for p in ins.operation.params],
                                       [angle, phase], atol=1e-12)
    return out


def _aer_p_one(backend, beta, theta, layout_index: int, seed: int):
    """Fraction of 1s over AER_SHOTS, simulated exactly as ``IQMFakeBackend.run`` does
    (``AerSimulator(noise_model=backend.noise_model)``), but seeded."""
    from iqm.qiskit_iqm.iqm_circuit_validation import validate_circuit
    from qiskit_aer import AerSimulator

    circuits = _transpiled(backend, beta, theta, layout_index)
    for qc in circuits:
        validate_circuit(qc, backend)
    sim = AerSimulator(noise_model=backend.noise_model, seed_simulator=seed)
    result = sim.run(circuits, shots=AER_SHOTS).result()
    return np.array([result.get_counts(i).get("1", 0) / AER_SHOTS
                     for i in range(len(circuits))])


def _aer_density_p_one(backend, beta, theta, layout_index: int):
    """Exact P(|1>) before readout from aer's density-matrix simulator with the same
    noise model (readout errors act only on sampled outcomes, not on the saved state)."""
    from qiskit_aer import AerSimulator

    circuits = _transpiled(backend, beta, theta, layout_index, measure=False)
    for qc in circuits:
        qc.save_density_matrix(qubits=[layout_index])
    sim = AerSimulator(method="density_matrix", noise_model=backend.noise_model)
    result = sim.run(circuits).result()
    return np.array([np.real(np.asarray(result.data(i)["density_matrix"])[1, 1])
                     for i in range(len(circuits))])


def _assert_within_sigma(p_hat, p_model, shots):
    sigma = np.sqrt(np.clip(p_model * (1 - p_model), 1e-12, None) / shots)
    z = (p_hat - p_model) / sigma
    assert np.all(np.abs(z) < N_SIGMA), f"z-scores {np.round(z, 2)}"


def _error_profile(profile: NoiseProfile, qubit: str = "QB3"):
    """The fake Adonis error profile with ``qubit``'s single-qubit numbers replaced."""
    ep = _adonis().error_profile
    d = profile.to_dict()
    ep.t1s[qubit] = d["t1_ns"]
    ep.t2s[qubit] = d["t2_ns"]
    ep.single_qubit_gate_depolarizing_error_parameters["prx"][qubit] = d["depolarizing"]
    ep.single_qubit_gate_durations["prx"] = d["gate_ns"]
    ep.readout_errors[qubit] = {"0": d["p1_given_0"], "1": d["p0_given_1"]}
    return ep


# Exaggerated noise: makes every channel (and their order) visible at 1e5 shots.
# T1 < T2 <= 2 T1 exercises aer's Kraus branch, and asymmetric readout the P(1|0) vs P(0|1)
# orientation.
HEAVY = NoiseProfile(t1_ns=400.0, t2_ns=700.0, gate_ns=90.0, depolarizing=0.06,
                     p1_given_0=0.04, p0_given_1=0.13)
HEAVY_DEPHASING = NoiseProfile(t1_ns=2000.0, t2_ns=150.0, gate_ns=60.0, depolarizing=0.02,
                               p1_given_0=0.1, p0_given_1=0.02)


# ---------------------------------------------------------------- presets vs iqm-client

def test_fake_adonis_preset_equals_installed_iqm_client():
    ep = _adonis().error_profile
    assert set(ep.t1s) == set(qn.FAKE_ADONIS_QUBITS)
    for q in qn.FAKE_ADONIS_QUBITS:
        got = NoiseProfile.fake_adonis(q).to_dict()
        want = {
            "t1_ns": ep.t1s[q],
            "t2_ns": ep.t2s[q],
            "gate_ns": ep.single_qubit_gate_durations["prx"],
            "depolarizing": ep.single_qubit_gate_depolarizing_error_parameters["prx"][q],
            "p1_given_0": ep.readout_errors[q]["0"],
            "p0_given_1": ep.readout_errors[q]["1"],
        }
        assert got == pytest.approx(want, rel=1e-12, abs=0), q


def test_fake_backend_noise_acts_only_on_gates_and_readout():
    """The model has no idle or measurement-relaxation noise to copy: the fake backend's
    noise model acts on ``r`` (and ``cz``) gates and on ``measure`` only."""
    nm = _adonis().noise_model
    assert set(nm.noise_instructions) == {"r", "cz", "measure"}
    assert set(nm.basis_gates) == {"r", "cz"}


def test_prob_one_matches_aer_fake_adonis_qb3_shots():
    beta, theta = _random_inputs(seed=3, n=16)
    p_aer = _aer_p_one(_adonis(), beta, theta, layout_index=2, seed=11)
    p_model = np.asarray(qn.prob_one(jnp.asarray(beta), jnp.asarray(theta),
                                     NoiseProfile.fake_adonis("QB3")))
    _assert_within_sigma(p_aer, p_model, AER_SHOTS)


def test_prob_one_matches_aer_fake_adonis_qb5_shots():
    beta, theta = _random_inputs(seed=5, n=8)
    p_aer = _aer_p_one(_adonis(), beta, theta, layout_index=4, seed=12)
    p_model = np.asarray(qn.prob_one(jnp.asarray(beta), jnp.asarray(theta),
                                     NoiseProfile.fake_adonis("QB5")))
    _assert_within_sigma(p_aer, p_model, AER_SHOTS)


@pytest.mark.parametrize("profile", [HEAVY, HEAVY_DEPHASING], ids=["kraus", "dephasing"])
def test_prob_one_matches_aer_heavy_noise(profile):
    backend = _adonis().copy_with_error_profile(_error_profile(profile))
    beta, theta = _random_inputs(seed=7, n=12)
    p_aer = _aer_p_one(backend, beta, theta, layout_index=2, seed=13)
    p_model = np.asarray(qn.prob_one(jnp.asarray(beta), jnp.asarray(theta), profile))
    _assert_within_sigma(p_aer, p_model, AER_SHOTS)
    # The test has power: the ideal circuit with only readout error is far off.
    p_readout_only = np.asarray(qn.prob_one_readout_only(beta, theta, profile))
    sigma = np.sqrt(p_model * (1 - p_model) / AER_SHOTS)
    assert np.max(np.abs(p_aer - p_readout_only) / sigma) > 20


@pytest.mark.parametrize("name", ["fake_adonis", "vtt_q5", "heavy", "dephasing"])
def test_density_matrix_equals_aer_density_matrix(name):
    profile = {"fake_adonis": NoiseProfile.fake_adonis("QB3"), "vtt_q5": NoiseProfile.vtt_q5(),
               "heavy": HEAVY, "dephasing": HEAVY_DEPHASING}[name]
    backend = _adonis().copy_with_error_profile(_error_profile(profile))
    beta, theta = _random_inputs(seed=17, n=10)
    p_aer = _aer_density_p_one(backend, beta, theta, layout_index=2)
    p_model = np.asarray(qn.prob_one_before_readout(beta, theta, profile))
    np.testing.assert_allclose(p_model, p_aer, atol=2e-6)


# ---------------------------------------------------------------- algebra / JAX behaviour

def test_noiseless_profile_equals_expval():
    beta, theta = _random_inputs(seed=0, n=500)
    p = qn.prob_one(beta, theta, NoiseProfile.noiseless())
    np.testing.assert_allclose(1 - 2 * np.asarray(p), np.asarray(expval(beta, theta)),
                               atol=2e-6)


def test_without_noise_channels_only_readout_remains():
    profile = NoiseProfile.vtt_q5().replace(t1_ns=math.inf, t2_ns=math.inf, depolarizing=0.0)
    beta, theta = _random_inputs(seed=1, n=50)
    np.testing.assert_allclose(qn.prob_one(beta, theta, profile),
                               qn.prob_one_readout_only(beta, theta, profile), atol=2e-6)


def test_full_depolarizing_gives_half_before_readout():
    profile = NoiseProfile.noiseless().replace(depolarizing=1.0, p1_given_0=0.1,
                                               p0_given_1=0.2)
    beta, theta = _random_inputs(seed=2, n=5)
    np.testing.assert_allclose(qn.prob_one_before_readout(beta, theta, profile), 0.5,
                               atol=1e-6)
    np.testing.assert_allclose(qn.prob_one(beta, theta, profile), 0.1 * 0.5 + 0.8 * 0.5,
                               atol=1e-6)


def test_density_matrix_is_a_state():
    beta, theta = _random_inputs(seed=4, n=30)
    rho = np.asarray(qn.noisy_density_matrix(beta, theta, HEAVY))
    np.testing.assert_allclose(np.trace(rho, axis1=-2, axis2=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(rho, np.conj(np.swapaxes(rho, -1, -2)), atol=1e-7)
    assert np.all(np.linalg.eigvalsh(rho) > -1e-6)


def test_broadcasting_jit_and_vmap_over_batched_profiles():
    profiles = [NoiseProfile.fake_adonis(q) for q in qn.FAKE_ADONIS_QUBITS]
    profiles += [NoiseProfile.vtt_q5(), HEAVY]
    batch = NoiseProfile.stack(profiles)
    beta, theta = _random_inputs(seed=6, n=9)
    loop = np.stack([np.asarray(qn.prob_one(beta, theta, p)) for p in profiles])
    vm = jax.jit(jax.vmap(qn.prob_one, in_axes=(None, None, 0)))(beta, theta, batch)
    np.testing.assert_allclose(vm, loop, atol=1e-6)
    # broadcasting: (P, 1) profile leaves against (9,) circuits -> (P, 9)
    batch_col = jax.tree.map(lambda x: x[:, None], batch)
    np.testing.assert_allclose(qn.prob_one(beta, theta, batch_col), loop, atol=1e-6)
    # leading axes like expval: beta (2, 9, 3), theta scalar
    b2 = np.stack([beta, beta[::-1]])
    out = qn.prob_one(b2, 0.3, profiles[2])
    assert out.shape == (2, 9)
    np.testing.assert_allclose(out[1], qn.prob_one(beta[::-1], 0.3, profiles[2]), atol=1e-7)
    # jax.tree.map to an int axis spec is not validated (it is not a profile of values)
    spec = jax.tree.map(lambda _: 0, profiles[0])
    assert spec.t1_ns == 0


def test_prob_one_is_differentiable_and_matches_parameter_shift():
    beta, theta = _random_inputs(seed=8, n=4)
    profile = NoiseProfile.fake_adonis("QB3")

    def f(t):
        return qn.prob_one(beta, t, profile)

    g = jax.jit(jax.vmap(jax.grad(lambda t, b: qn.prob_one(b, t, profile))))(
        jnp.asarray(theta), beta)
    shift = 0.5 * (f(jnp.asarray(theta) + math.pi / 2) - f(jnp.asarray(theta) - math.pi / 2))
    np.testing.assert_allclose(g, shift, atol=2e-5)


def test_readout_confusion_and_mitigation_are_inverse():
    profile = NoiseProfile.vtt_q5()
    p = jnp.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(qn.mitigate_prob_one(qn.apply_readout(p, profile), profile), p,
                               atol=1e-6)
    m = np.asarray(profile.confusion_matrix())
    np.testing.assert_allclose(m.sum(0), 1.0)
    np.testing.assert_allclose(m @ np.stack([1 - p, p]), np.stack([1 - qn.apply_readout(
        p, profile), qn.apply_readout(p, profile)]), atol=1e-6)
    # not clipped: a measured 0 maps below 0
    assert float(qn.mitigate_prob_one(0.0, profile)) < 0


def test_vtt_q5_channel_parameters_follow_table_a1():
    p = NoiseProfile.vtt_q5().to_dict()
    assert p["t1_ns"] == pytest.approx(22940.0)
    assert p["t2_ns"] == pytest.approx(26190.0)
    assert p["gate_ns"] == 120.0
    assert (p["p1_given_0"], p["p0_given_1"]) == (0.0295, 0.0615)
    # relaxation-then-depolarizing reproduces the RB fidelity exactly
    a = math.exp(-120.0 / 22940.0)
    c = math.exp(-120.0 / 26190.0)
    f = (3 + (1 - p["depolarizing"]) * (2 * c + a)) / 6
    assert f == pytest.approx(0.9976, abs=1e-12)
    # T2 echo alone already sits within RB's error bar (99.76 +- 0.01 %)
    f_coh = qn.coherence_limited_fidelity(t1_ns=22940.0, t2_ns=26190.0, gate_ns=120.0)
    assert abs(f_coh - 0.9976) < 1e-4
    # with T2* relaxation alone is worse than RB -> no extra depolarizing
    assert NoiseProfile.vtt_q5(t2="star").to_dict()["depolarizing"] == 0.0


# ---------------------------------------------------------------- shot estimates

def _mean_over_keys(fn, n_keys, seed):
    keys = jax.random.split(jax.random.key(seed), n_keys)
    samples = jax.jit(jax.vmap(fn))(keys)
    return np.asarray(samples.mean(0)), np.asarray(samples.std(0))


@pytest.mark.parametrize("name", ["fake_adonis", "vtt_q5"])
def test_mitigated_shot_estimate_is_unbiased(name):
    """Mean over many keys of the mitigated N-shot <Z> equals the readout-free <Z>."""
    profile = NoiseProfile.from_name(name)
    shots, n_keys = 256, 2000
    beta, theta = _random_inputs(seed=9, n=40)
    z_free = 1 - 2 * np.asarray(qn.prob_one_before_readout(beta, theta, profile))
    keep = np.abs(z_free) < 0.7  # far from +-1: the final clip to [-1, 1] never binds
    beta, theta, z_free = beta[keep], theta[keep], z_free[keep]
    assert len(z_free) >= 15

    p_read = qn.prob_one(beta, theta, profile)

    def est(key, mitigate):
        if name == "fake_adonis":  # through the differentiable estimator the models use
            return shot_expval(key, beta, theta, shots, profile, mitigate=mitigate)
        # its forward pass, with P(read 1) computed once (compiles faster)
        return estimate_from_prob_one(key, p_read, shots, profile, mitigate=mitigate)

    mean_m, std_m = _mean_over_keys(lambda k: est(k, True), n_keys, seed=21)
    assert np.all(np.abs(mean_m - z_free) < N_SIGMA * std_m / math.sqrt(n_keys))
    # without mitigation the estimate is biased towards 0 by the readout error
    mean_u, std_u = _mean_over_keys(lambda k: est(k, False), n_keys, seed=22)
    z_meas = 1 - 2 * np.asarray(qn.prob_one(beta, theta, profile))
    assert np.all(np.abs(mean_u - z_meas) < N_SIGMA * std_u / math.sqrt(n_keys))
    assert np.max(np.abs(mean_u - z_free) / (std_u / math.sqrt(n_keys))) > 20


def test_mitigate_prob_one_is_unbiased_on_readout_channel():
    """Binomial counts of the readout-distorted P(1), mitigated, average to the true P(1)."""
    profile = NoiseProfile.fake_adonis("QB3")
    p_true = jnp.linspace(0.0, 1.0, 21)
    p_meas = qn.apply_readout(p_true, profile)
    shots, n_keys = 128, 20000

    def draw(key):
        k = jax.random.binomial(key, shots, p_meas)
        return qn.mitigate_prob_one(k / shots, profile)

    mean, std = _mean_over_keys(draw, n_keys, seed=23)
    assert np.all(np.abs(mean - p_true) < N_SIGMA * std / math.sqrt(n_keys))


def test_estimate_from_prob_one_clips_mitigated_expval():
    profile = NoiseProfile.fake_adonis("QB3")
    z = estimate_from_prob_one(jax.random.key(0), jnp.zeros(64), 16, profile, mitigate=True)
    assert float(z.max()) <= 1.0 and float(z.min()) >= -1.0
    assert np.allclose(z, 1.0)  # all zeros read -> mitigated P(1) < 0 -> <Z> clipped to 1


# ---------------------------------------------------------------- bad input

def test_unknown_qubit_lists_valid_qubits():
    with pytest.raises(ValueError, match="QB1, QB2, QB3, QB4, QB5"):
        NoiseProfile.fake_adonis("QB6")
    with pytest.raises(ValueError, match="QB1"):
        NoiseProfile.from_name("fake_adonis", qubit="qb3")
    with pytest.raises(ValueError, match="fake_adonis"):
        NoiseProfile.from_name("vtt_q5", qubit="QB1")


def test_unknown_preset_lists_valid_names():
    with pytest.raises(ValueError, match="fake_adonis, vtt_q5, noiseless"):
        NoiseProfile.from_name("ibm_brisbane")
    assert NoiseProfile.from_name("noiseless") == NoiseProfile.noiseless()
    assert NoiseProfile.from_name("fake_adonis") == NoiseProfile.fake_adonis("QB3")
    with pytest.raises(ValueError, match="echo, star"):
        NoiseProfile.vtt_q5(t2="hahn")


@pytest.mark.parametrize("overrides, match", [
    ({"t1_ns": -1.0}, r"t1_ns must be a number in \(0, inf\], got -1$"),
    ({"t2_ns": 0.0}, r"t2_ns must be a number in \(0, inf\], got 0$"),
    ({"t2_ns": 60000.0}, "T2 <= 2 T1"),
    ({"gate_ns": -40.0}, "gate_ns"),
    ({"gate_ns": math.inf}, "gate_ns"),
    ({"depolarizing": 1.5}, r"depolarizing must be a finite number in \[0, 1\.33333\]"),
    ({"depolarizing": -0.1}, r"depolarizing .*got -0\.1$"),
    ({"p1_given_0": 1.2}, r"p1_given_0 must be a finite number in \[0, 1\]"),
    ({"p0_given_1": -0.01}, r"p0_given_1 must be a finite number in \[0, 1\]"),
    ({"p1_given_0": 0.6, "p0_given_1": 0.5}, "invertible"),
    ({"t1_ns": math.nan}, r"t1_ns must be a number in \(0, inf\], got nan"),
])
def test_invalid_profiles_are_refused(overrides, match):
    with pytest.raises(ValueError, match=match):
        NoiseProfile.fake_adonis("QB3").replace(**overrides)


def test_a_batched_profile_is_refused_in_one_line_naming_the_element():
    p = NoiseProfile.fake_adonis("QB3")
    for field, value, says in (("t2_ns", 1e9, "T2 <= 2 T1"), ("p1_given_0", 0.96, "invertible"),
                               ("depolarizing", 2.0, "depolarizing")):
        batch = np.full(50, float(getattr(p, field)))
        batch[37] = value
        with pytest.raises(ValueError, match=rf"{says}.* at index \(37,\)$") as e:
            p.replace(**{field: batch})
        assert "\n" not in str(e.value)


def test_prob_one_refuses_non_profile():
    with pytest.raises(TypeError, match="NoiseProfile"):
        qn.prob_one(np.zeros(3), 0.0, {"t1_ns": 1.0})
    with pytest.raises(ValueError, match="last axis of size 3"):
        qn.prob_one(np.zeros(2), 0.0, NoiseProfile.noiseless())
    with pytest.raises(ValueError, match="fidelity"):
        qn.rb_fidelity_to_depolarizing(1.2, t1_ns=1e4, t2_ns=1e4, gate_ns=10.0)
