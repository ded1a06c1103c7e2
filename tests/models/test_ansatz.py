"""Ansatz presets and the circuit models: feature maps against Qiskit Statevector, the paper
preset is the paper's model, refusals, config round trip."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from qiskit.quantum_info import SparsePauliOp, Statevector

from qjax.agents import TrainConfig
from qjax.models import CircuitActor, HybridActor, make_ansatz, make_models


def _obs(n=6, seed=0):
    return jax.random.uniform(jax.random.key(seed), (n, 4), minval=-1.5, maxval=1.5)


@pytest.mark.parametrize("name", ["reupload", "hsiao", "skolik", "hsiao:1", "hsiao:2",
                                  "hsiao:4", "skolik:1", "skolik:2", "skolik:4"])
def test_model_reads_the_circuit_on_its_feature_map(name):
    actor, _ = make_models("hybrid_exact", ansatz=name)
    obs = _obs()
    variables = actor.init(jax.random.key(1), obs)
    p = variables["params"]
    z = actor.apply(variables, obs, method="expval")
    a = actor.ansatz
    s = np.asarray(obs)[:, 1:][:, list(a.features)]
    x = np.arctan(s) if a.feature_map == "arctan" else s * np.asarray(p["input_scaling"])
    for b in range(len(obs)):
        qc = a.circuit.to_qiskit(x[b], np.asarray(p["weights"]), measure=False)
        sv = Statevector.from_instruction(qc)
        n = a.circuit.n_qubits
        want = [sv.expectation_value(SparsePauliOp("".join(
            "Z" if n - 1 - k == i else "I" for k in range(n)))).real for i in range(n)]
        np.testing.assert_allclose(np.atleast_1d(z[b]), want, atol=3e-6)
    logits = actor.apply(variables, obs)
    assert logits.shape == (6, 2) and np.all(np.isfinite(logits))
    assert a.n_parameters == (a.circuit.n_weights + (a.circuit.n_inputs
                                                      if a.feature_map == "scaled" else 0)
                              + (a.n_outputs if a.observable_weights else 0))


def test_paper_preset_is_the_paper_model():
    actor, _ = make_models("hybrid_exact", ansatz="paper")
    assert type(actor) is HybridActor and make_ansatz("paper") is None
    assert TrainConfig(model="hybrid_exact").make_models()[0] == actor


@pytest.mark.slow
def test_reupload_shot_gradient_matches_exact_on_average():
    actor, _ = make_models("hybrid_ps", ansatz="reupload")
    exact, _ = make_models("hybrid_exact", ansatz="reupload")
    assert isinstance(actor, CircuitActor)
    obs = _obs(4, 3)
    v = exact.init(jax.random.key(2), obs)
    want = jax.grad(lambda p: exact.apply({"params": p}, obs).sum())(v["params"])["weights"]

    def one(k):
        k1, k2 = jax.random.split(k)
        z = actor.apply(v, obs, k1, method="measure")
        return jax.grad(lambda p: actor.apply({"params": p}, obs, k2, z).sum())(
            v["params"])["weights"]

    g = np.asarray(jax.vmap(one)(jax.random.split(jax.random.key(7), 64)))
    # the head is evaluated at the measured z: same expectation only to first order, so
    # compare with a tolerance of the sampling spread (and check the sign structure)
    se = g.std(0) / np.sqrt(64)
    assert np.all(np.abs(g.mean(0) - np.asarray(want)) < 5 * se + 0.05 * np.abs(want) + 1e-3)


def test_refusals_and_config_round_trip():
    with pytest.raises(ValueError,
                       match="ansatz must be one of paper, reupload, hsiao, skolik, got 'nope'"):
        make_models("hybrid_exact", ansatz="nope")
    with pytest.raises(ValueError, match="valid ansätze for classical are paper"):
        TrainConfig(model="classical", ansatz="skolik")
    cfg = TrainConfig(model="hybrid_exact", ansatz="skolik", episodes=10)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert TrainConfig.from_dict({k: v for k, v in TrainConfig(model="hybrid_exact")
                                  .to_dict().items() if k != "ansatz"}).ansatz == "paper"
    with pytest.raises(ValueError, match=r"layers must be an integer in \[1, inf\)"):
        make_ansatz("reupload", layers=0)


@pytest.mark.parametrize("name", ["hsiao", "skolik"])
def test_n_qubit_presets_read_every_feature_and_three_is_the_published_circuit(name):
    for n in (1, 2, 3, 4, 5):
        a = make_ansatz(f"{name}:{n}")
        assert a.circuit.n_qubits == n and set(a.features) == {0, 1, 2}
    assert make_ansatz(f"{name}:3") == make_ansatz(name)
    gates = [op.gate for op in make_ansatz(name).circuit.ops]
    if name == "hsiao":
        assert gates == ["h", "rz", "ry", "rz", "rx"] * 3
    else:  # L=3 layers of Ry Rz on 3 qubits, a CZ ring, Rx encodings; a final Ry Rz
        layer = ["ry", "rz"] * 3 + ["cz"] * 3 + ["rx"] * 3
        assert gates == layer * 3 + ["ry", "rz"] * 3
    two = [op.qubits for op in make_ansatz("skolik:2").circuit.ops if op.kind == "cz"]
    assert two == [(0, 1)] * 3  # one CZ per layer: a ring of two would cancel


def test_preset_specs_are_refused_with_the_valid_values():
    from qjax.models.ansatz import parse_spec

    assert parse_spec("hsiao:2") == ("hsiao", 2) and parse_spec("skolik") == ("skolik", 3)
    with pytest.raises(ValueError, match=r"ansatz 'reupload': qubits must be one of 1, got '2'"):
        make_ansatz("reupload:2")
    with pytest.raises(ValueError, match="qubits must be one of 1, 2, 3, 4, 5, got '0'"):
        make_ansatz("hsiao:0")
    with pytest.raises(ValueError, match="ansatz must be one of paper, reupload, hsiao, skolik, got 'hsia'"):
        TrainConfig(model="hybrid_exact", ansatz="hsia:2")
    cfg = TrainConfig(model="hybrid_ps", ansatz="skolik:4", episodes=3)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.make_models()[0].ansatz.circuit.n_qubits == 4


def test_multi_output_shots_are_one_multinomial_draw_unbiased_within_5_sigma():
    actor, _ = make_models("hybrid_ps", ansatz="hsiao:2")
    exact, _ = make_models("hybrid_exact", ansatz="hsiao:2")
    obs = _obs(3, 4)
    v = exact.init(jax.random.key(3), obs)
    want = np.asarray(exact.apply(v, obs, method="expval"))
    shots, reps = actor.pqc.shots, 400
    z = np.asarray(jax.vmap(lambda k: actor.apply(v, obs, k, method="measure"))(
        jax.random.split(jax.random.key(8), reps)))
    assert z.shape == (reps, 3, 2)
    # each estimate is a mean of +-1 outcomes of one count vector: on the shot grid
    np.testing.assert_allclose(np.round(z * shots / 2) * 2 / shots, z, atol=1e-6)
    se = np.sqrt((1 - want ** 2) / shots / reps)
    assert np.all(np.abs(z.mean(0) - want) < 5 * se + 1e-6)
    # the observed path returns the measured values and a parameter-shift gradient
    k1, k2 = jax.random.split(jax.random.key(9))
    zm = actor.apply(v, obs, k1, method="measure")
    g = jax.grad(lambda p: actor.apply({"params": p}, obs, k2, zm).sum())(v["params"])
    assert np.all(np.isfinite(np.asarray(g["weights"]))) and np.any(g["weights"] != 0)


def test_readout_mitigation_of_an_ansatz_is_the_circuit_without_readout_error():
    import dataclasses

    from qjax.quantum import DeviceNoise

    a = make_ansatz("skolik:2")
    noise = DeviceNoise.fake_adonis([2, 0])
    c = a.circuit.to_native(noise.coupled_pairs())
    clean = dataclasses.replace(noise, p1_given_0=(0.0, 0.0), p0_given_1=(0.0, 0.0))
    rng = np.random.default_rng(0)
    x, w = rng.uniform(-1, 1, (5, c.n_inputs)), rng.uniform(-2, 2, c.n_weights)
    got = np.asarray(c.readout_estimate(None, x, w, noise=noise, mitigate=True))
    np.testing.assert_allclose(got, np.asarray(c.expval(x, w, noise=clean)), atol=2e-6)
    raw = np.asarray(c.readout_estimate(None, x, w, noise=noise))
    np.testing.assert_allclose(raw, np.asarray(c.expval(x, w, noise=noise)), atol=2e-6)
    assert np.max(np.abs(raw - got)) > 1e-3  # the readout error is visible
    # traced shot counts and a traced mitigation flag: one program for every value
    f = jax.jit(jax.vmap(lambda k, n, m: c.readout_estimate(k, x, w, n, noise=noise,
                                                            mitigate=m)))
    est = np.asarray(f(jax.random.split(jax.random.key(1), 2000),
                       jnp.full(2000, 512, jnp.uint32), jnp.arange(2000) % 2 == 1))
    for m, want in ((0, raw), (1, got)):
        mean = est[m::2].mean(0)
        se = est[m::2].std(0) / np.sqrt(1000)
        assert np.all(np.abs(mean - want) < 5 * se + 1e-6), (m, mean, want)


def test_evaluate_deploys_an_ansatz_on_its_device_noise():
    from qjax.agents.evaluate import actor_logits
    from qjax.transfer import deployment_noise

    actor, _ = make_models("hybrid_exact", ansatz="hsiao:2")
    obs = _obs(4, 5)
    v = actor.init(jax.random.key(4), obs)
    noise, info = deployment_noise("hsiao:2")
    assert info["qubits"] == ["QB3", "QB1"]
    logits = actor_logits(None, actor, v, obs, noise=noise, override_pqc=True)
    c = actor.ansatz.circuit.to_native(noise.coupled_pairs())
    x = np.arctan(np.asarray(obs)[:, 1:][:, list(actor.ansatz.features)])
    z = c.expval(x, v["params"]["weights"], noise=noise)
    np.testing.assert_allclose(logits, actor.apply(v, z, method="head"), atol=1e-5)
    assert set(actor.apply(v, method="pqc_parameters")) == {"weights"}
    with pytest.raises(ValueError, match="fake_adonis only"):
        deployment_noise("hsiao:2", "vtt_q5")
    with pytest.raises(ValueError, match="applies to the paper's circuit only"):
        deployment_noise("skolik", "fake_adonis", "QB1")


@pytest.mark.slow
def test_trainer_runs_parameter_shift_on_a_multi_output_ansatz():
    from qjax.agents import train
    from qjax.agents.acting import episode_keys, make_rollout

    cfg = TrainConfig(model="hybrid_ps", ansatz="hsiao:2", episodes=3, shots=128,
                      episode_seconds=1.0, solve_window=3)
    res = train(cfg, [0, 1], progress=False)
    assert np.all(np.isfinite(res.returns)) and res.returns.shape == (2, 3)
    actor, _ = cfg.make_models()
    v0 = actor.init(jax.random.key(0), jnp.zeros((1, 4)), jax.random.key(1))
    w = np.asarray(res.actor_params["params"]["weights"])
    assert w.shape == (2, 6) and not np.allclose(w[0], w[1])
    # the rollout keeps the measured <Z_0>, <Z_1> of every step, on the 128-shot grid
    ro = make_rollout(cfg, actor)(v0, episode_keys(jax.random.key_data(jax.random.key(5)), 0))
    z = np.asarray(ro.traj.pqc_out)[np.asarray(ro.traj.valid)]
    assert z.shape[1] == 2 and z.shape[0] >= 1
    np.testing.assert_allclose(np.round(z * 64) / 64, z, atol=1e-6)


def test_deep_circuits_store_their_amplitude_list(monkeypatch):
    """Alternating rotations and entanglers grow each amplitude's expression tree
    exponentially; past ``STORE_TREE_SIZE`` the exact path stores the list (a loop XLA
    cannot fuse into its readers, one per store) and its ``<Z_i>`` stay those of the
    per-gate statevector, at the trainer's batch (agents under ``vmap``); circuits
    without entanglers store nothing."""
    from qjax.quantum import _simulate as sim
    from qjax.quantum._circuit_ops import _tensor_outputs

    def loops(f, *args):  # in its jaxpr, nested ones included (traced anew)
        jax.clear_caches()
        return str(jax.make_jaxpr(f)(*args)).count("while[")

    for name, stores in (("skolik:2", True), ("skolik:3", True), ("hsiao:3", False)):
        c = make_ansatz(name).circuit
        x = jax.random.uniform(jax.random.key(0), (50, 1, c.n_inputs), minval=-1, maxval=1)
        w = jax.random.normal(jax.random.key(1), (50, c.n_weights))
        f = jax.vmap(c.expval)
        with monkeypatch.context() as m:
            m.setattr(sim, "STORE_TREE_SIZE", 10 ** 9)
            unstored = loops(f, x, w)
        assert (loops(f, x, w) > unstored) == stores, name
        want = jax.vmap(lambda x, w, c=c: _tensor_outputs(c, (), x, w))(x, w)
        np.testing.assert_allclose(np.asarray(f(x, w)), np.asarray(want), atol=3e-6)
