"""Ansatz presets and the circuit models: feature maps against Qiskit Statevector, the paper
preset is the paper's model, refusals, config round trip."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from qiskit.quantum_info import SparsePauliOp, Statevector

from qjax.agents import TrainConfig
from qjax.models import CircuitActor, HybridActor, make_ansatz, make_models


def _obs(n=6, seed=0):
    return jax.random.uniform(jax.random.key(seed), (n, 4), minval=-1.5, maxval=1.5)


@pytest.mark.parametrize("name", ["reupload", "hsiao", "skolik"])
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
    with pytest.raises(ValueError, match="keeps one PQC output per step"):
        make_models("hybrid_ps", ansatz="hsiao")
    with pytest.raises(ValueError, match="valid ansätze for classical are paper"):
        TrainConfig(model="classical", ansatz="skolik")
    cfg = TrainConfig(model="hybrid_exact", ansatz="skolik", episodes=10)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert TrainConfig.from_dict({k: v for k, v in TrainConfig(model="hybrid_exact")
                                  .to_dict().items() if k != "ansatz"}).ansatz == "paper"
    with pytest.raises(ValueError, match=r"layers must be an integer in \[1, inf\)"):
        make_ansatz("reupload", layers=0)
