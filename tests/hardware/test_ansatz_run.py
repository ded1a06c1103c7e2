"""Agents on other ansätze through the hardware loop: the numpy policy against the flax actor,
an episode with the exact readout against the actor's actions, no JAX per step, the IQM path
for circuits on several qubits against the fake backend's noise (DeviceNoise), the CLI's
--ansatz runs, dry run and one-line refusals."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qjax.hardware import make_backend
from qjax.hardware.command_table import validate
from qjax.hardware.compile import GateStepCompiler, StepCompiler
from qjax.hardware.loop import CartPole, circuit_policy, load_policy, run_episode
from qjax.hardware.run import main
from qjax.hardware.seqc import compile_hdawg, compile_uhfqa
from qjax.models import make_models
from qjax.models.ansatz import make_ansatz
from qjax.quantum.circuits import from_qiskit
from qjax.quantum.device_noise import DeviceNoise


def _agent(name, seed=0):
    actor, _ = make_models("hybrid_exact", ansatz=name)
    variables = actor.init(jax.random.key(seed), jnp.zeros((4,)))
    # move the initial scalings/observable weights off 1 so the test sees them
    params = dict(variables["params"])
    k = jax.random.key(seed + 100)
    for field in ("input_scaling", "observable_weights"):
        if field in params:
            k, sub = jax.random.split(k)
            params[field] = jax.random.uniform(sub, params[field].shape, minval=0.5, maxval=2.0)
    variables = {"params": params}
    return actor, jax.tree.map(np.asarray, variables), make_ansatz(name)


@pytest.mark.parametrize("name", ["reupload", "hsiao", "skolik"])
def test_numpy_circuit_policy_is_the_flax_actor(name):
    """Feature map, circuit weights and head in numpy: head(Circuit.expval(inputs(obs), w))
    equals actor.apply(variables, obs) (float32)."""
    actor, variables, ansatz = _agent(name)
    pol = circuit_policy(actor, variables, {})
    rng = np.random.default_rng(0)
    for _ in range(25):
        obs = rng.normal(0, [1.0, 1.5, 0.2, 1.5])
        z = np.asarray(ansatz.circuit.expval(pol.inputs(obs), pol.weights), np.float64)
        ref = np.asarray(actor.apply(variables, jnp.asarray(obs, jnp.float32)))
        np.testing.assert_allclose(pol.head(z[0] if z.shape == (1,) else z), ref, atol=2e-4)
        zs = rng.uniform(-1, 1, ansatz.n_outputs)
        href = np.asarray(actor.apply(variables, jnp.asarray(zs[0] if name == "reupload"
                                                              else zs, jnp.float32),
                                      method="head"))
        np.testing.assert_allclose(pol.head(zs[0] if name == "reupload" else zs), href,
                                   atol=2e-5)


def test_exact_readout_episode_takes_the_flax_actors_actions():
    """reupload, noiseless emulator, the exact P(1) of the played pulse as the readout: every
    action of the hardware loop is the flax actor's greedy action at that state."""
    actor, variables, ansatz = _agent("reupload", seed=2)
    pol = circuit_policy(actor, variables, {})
    comp = StepCompiler(circuit=ansatz.circuit)
    be = make_backend("emulator", noise=None, seed=0)
    be.setup(comp.program(shots=1))
    seen = []

    def head(z):
        seen.append(z)
        return pol.head(z)

    plant = CartPole.at(50.0)
    apply = jax.jit(actor.apply)
    states = []

    @dataclasses.dataclass(frozen=True)
    class Recording(CartPole):
        def reset(self, key):
            s = CartPole.reset(self, key)
            states.append(s)
            return s

    for e in range(3):
        states.clear()
        seen.clear()
        ep = run_episode(policy=dataclasses.replace(pol, head=head), compiler=comp, backend=be,
                         plant=Recording(plant.params), key=jax.random.key(e),
                         readout=lambda res: 1.0 - 2.0 * res.info["p_one_true"])
        # replay: the same states through cartpole_step with the actor's actions
        from qjax.hardware.loop import cartpole_step

        state = states[0]
        for t in range(ep["score"]):
            logits = np.asarray(apply(variables, jnp.asarray(state, jnp.float32)))
            np.testing.assert_allclose(pol.head(seen[t]), logits, atol=2e-4)
            mine = int(np.argmax(pol.head(seen[t])))
            if abs(logits[1] - logits[0]) > 1e-3:
                assert mine == int(np.argmax(logits)), (e, t)
            state, _ = cartpole_step(plant, state, mine)


def test_a_reupload_step_dispatches_no_jax(episode_without_jax):
    actor, variables, ansatz = _agent("reupload")
    ep = episode_without_jax(circuit_policy(actor, variables, {}),
                             StepCompiler(circuit=ansatz.circuit))
    assert ep["score"] >= 1 and len(ep["host_s"]) == ep["score"]


def _reference_expvals(tq):
    """<Z> per clbit of a transpiled, measured circuit under IQMFakeAdonis's noise
    (DeviceNoise on all five physical qubits, the readout confusion included)."""
    circ = from_qiskit(tq)
    z = np.asarray(circ.expval(np.zeros(0), np.zeros(0),
                               noise=DeviceNoise.fake_adonis(range(tq.num_qubits))))
    where = {tq.find_bit(i.clbits[0]).index: tq.find_bit(i.qubits[0]).index
             for i in tq.data if i.operation.name == "measure"}
    return np.array([z[where[c]] for c in range(len(where))])


@pytest.mark.parametrize("name, circuit", [("skolik", "prx"), ("hsiao", "prx"),
                                           ("reupload", "prx"), ("reupload", "gates")])
def test_iqm_runs_the_bound_circuit_within_5_sigma_of_device_noise(name, circuit):
    """The step's circuit (several qubits: bound gates; one qubit: the merged pulse as one r
    gate, or the bound gates) transpiled to IQMFakeAdonis's natives and run there: the <Z_i>
    of the counts (Qiskit's bit order) are within 5σ of DeviceNoise on the transpiled
    circuit."""
    ansatz = make_ansatz(name)
    c = ansatz.circuit
    comp = StepCompiler(circuit=c) if c.n_qubits == 1 else GateStepCompiler(c)
    shots = 4000
    be = make_backend("iqm", seed=3, circuit=circuit)
    be.setup(comp.program(shots=shots))
    rng = np.random.default_rng(1)
    for _ in range(2):
        x = rng.uniform(-1.2, 1.2, c.n_inputs)
        w = rng.uniform(-np.pi, np.pi, c.n_weights)
        step = comp.compile(x, w)
        res = be.execute(step)
        from qjax.hardware.iqm_backend import step_circuit

        tq = be._transpile(step_circuit(be._program, step, circuit=circuit))
        assert set(tq.count_ops()) <= {"r", "cz", "measure", "barrier"}
        if c.n_qubits == 1 and circuit == "prx":
            assert tq.count_ops()["r"] == 1
        ref = _reference_expvals(tq)
        got = res.expvals
        assert got.shape == (c.n_qubits,) and len(res.qubit_ones) == (
            0 if c.n_qubits == 1 else c.n_qubits)
        sigma = np.sqrt(np.maximum(1 - ref**2, 1e-4) / shots)
        assert np.all(np.abs(got - ref) < 5 * sigma), (got, ref)


def test_qubit_ones_from_counts_follow_qiskits_bit_order():
    from qjax.hardware.iqm_backend import IQMBackendError, qubit_ones_from_counts

    # "011": qubit 0 and qubit 1 read 1, qubit 2 reads 0
    assert qubit_ones_from_counts({"011": 3, "100": 2, "0x1": 1}, 3, 6) == (4, 3, 2)
    assert qubit_ones_from_counts({"0 1 1": 5}, 3, 5) == (5, 5, 0)
    with pytest.raises(IQMBackendError, match="add up to 4"):
        qubit_ones_from_counts({"011": 4}, 3, 5)
    with pytest.raises(IQMBackendError, match="measures 3 qubits"):
        qubit_ones_from_counts({"01": 5}, 3, 5)


# ------------------------------------------------------------------------------ the CLI
def test_cli_reupload_runs_on_emulator_and_writes_its_report(ansatz_checkpoint, tmp_path,
                                                             capsys):
    out = tmp_path / "run"
    report = main(["--checkpoint", str(ansatz_checkpoint("reupload")), "--seed", "3",
                   "--shots", "32", "--episodes", "2", "--episode-seconds", "1",
                   "--out", str(out), "--quiet"])
    assert "device it/s" in capsys.readouterr().out
    data = json.loads((out / "hardware_waveforms_reupload.json").read_text())
    assert data["ansatz"] == "reupload" and data["theta"] is None and len(data["weights"]) == 6
    (row,) = data["rows"]
    cal = report["calibration"]
    # one merged pulse per shot
    assert row["device_s"] == pytest.approx(32 * (cal["pulse_duration_ns"] * 1e-9 + 1e-6
                                                  + 220e-6))
    assert row["max_steps"] == 50 and all(1 <= s <= 50 for s in row["scores"])
    assert (out / "hardware_waveforms_reupload.png").stat().st_size > 10_000


def test_cli_dry_run_of_reupload_writes_valid_one_pulse_artifacts(ansatz_checkpoint, tmp_path):
    d = tmp_path / "dry"
    main(["--dry-run", str(d), "--shots", "256", "--ansatz", "reupload",
          "--checkpoint", str(ansatz_checkpoint("reupload")), "--seed", "3"])
    seqc = (d / "hdawg.seqc").read_text()
    assert seqc.count("executeTableEntry(") == 1 and seqc.count("assignWaveIndex(") == 1
    compile_hdawg(seqc)
    compile_uhfqa((d / "uhfqa.seqc").read_text())
    table = json.loads((d / "command_table.json").read_text())
    validate(table)
    assert len(table["table"]) == 1
    w = np.load(d / "waveform_0.npy")
    assert w.shape == (288, 2) and np.max(np.abs(w)) <= 1 and not (d / "waveform_1.npy").exists()
    meta = json.loads((d / "step.json").read_text())
    pol = load_policy(ansatz_checkpoint("reupload"), 3)
    assert meta["circuit"] == "reupload_L3" and len(meta["pulses_angle_phase_rad"]) == 1
    np.testing.assert_allclose(meta["weights"], pol.weights)
    key = jax.random.split(jax.random.fold_in(jax.random.key(0), 0))[0]
    np.testing.assert_allclose(meta["inputs"], pol.inputs(CartPole.at(50.0).reset(key)))


@pytest.mark.parametrize("argv, who", [
    (["--backend", "zhinst"], "the zhinst backend"),
    (["--backend", "iqm", "emulator"], "the emulator backend"),
    (["--dry-run", "DIR"], "--dry-run writes a pulse program that"),
])
def test_cli_refuses_several_qubits_on_pulse_paths_in_one_line(argv, who, tmp_path, capsys,
                                                               monkeypatch):
    monkeypatch.setenv("QJAX_CACHE_DIR", str(tmp_path / "cache"))
    argv = [str(tmp_path / "dry") if a == "DIR" else a for a in argv]
    with pytest.raises(SystemExit) as e:
        main(["--ansatz", "skolik", *argv, "--out", str(tmp_path / "out")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err == (f"error: {who} drives one qubit with PRX pulses; ansatz 'skolik' has 3 "
                   "qubits and CZ gates (flux pulses are not emitted); use --backend iqm\n")
    # refused before any training or output
    assert not (tmp_path / "cache").exists() and not (tmp_path / "out").exists()
    assert not (tmp_path / "dry").exists()


def test_cli_refuses_analytic_for_an_ansatz_and_a_contradicting_ansatz(ansatz_checkpoint,
                                                                      tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--ansatz", "reupload", "--backend", "analytic", "--out", str(tmp_path)])
    assert "analytic backend models the paper's PQC" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--ansatz", "paper", "--checkpoint", str(ansatz_checkpoint("reupload")),
              "--seed", "3", "--out", str(tmp_path)])
    assert "the checkpoint's agent is on ansatz 'reupload'" in capsys.readouterr().err
    # a checkpoint on several qubits is refused on a pulse path once read
    with pytest.raises(SystemExit):
        main(["--checkpoint", str(ansatz_checkpoint("hsiao")), "--seed", "3",
              "--backend", "zhinst", "--out", str(tmp_path)])
    assert capsys.readouterr().err == (
        "error: the zhinst backend drives one qubit with PRX pulses; ansatz 'hsiao' has 3 "
        "qubits; use --backend iqm\n")


def test_cli_skolik_runs_on_the_iqm_fake_backend(ansatz_checkpoint, tmp_path):
    out = tmp_path / "iqm"
    main(["--checkpoint", str(ansatz_checkpoint("skolik")), "--seed", "3",
          "--backend", "iqm", "--shots", "16", "--episodes", "1", "--episode-seconds", "0.1",
          "--out", str(out), "--quiet"])
    data = json.loads((out / "hardware_waveforms_skolik.json").read_text())
    (row,) = data["rows"]
    assert data["ansatz"] == "skolik" and row["backend"] == "iqm"
    assert 1 <= row["scores"][0] <= 5 and row["max_steps"] == 5 and row["bytes_per_step"] == 0
    # no pulse program: device time is readout + reset only, no low-level model
    assert row["device_s"] == pytest.approx(16 * (1e-6 + 220e-6))
    assert row["model_low_level_it_s"] is None
    assert (out / "hardware_waveforms_skolik.png").stat().st_size > 10_000
