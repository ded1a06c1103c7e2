"""The IQM standard-stack backend on IQMFakeAdonis (qiskit-aer) against the noise model."""

import time

import numpy as np
import pytest

from qjax.hardware.backend import Backend, Program, StepArtifacts, make_backend
from qjax.hardware.calibration import Calibration
from qjax.hardware.iqm_backend import IQMBackend, IQMBackendError, ones_from_counts
from qjax.quantum.noise import NoiseProfile, prob_one
from qjax.quantum.prx import prx_sequence

SHOTS = 8192


def _program(shots=SHOTS, qubit="QB3"):
    return Program(shots=shots, reset_wait_us=220.0, mode="waveforms", hdawg_seqc="",
                   uhfqa_seqc="", calibration=Calibration(qubit=qubit))


def _step(beta, theta):
    return StepArtifacts(command_table={}, waveforms={}, beta=np.asarray(beta, float),
                         theta=float(theta), pulses=tuple(prx_sequence(beta, theta)))


@pytest.fixture(scope="module")
def seeded_backend():
    be = make_backend("iqm", seed=1234)
    assert isinstance(be, IQMBackend) and isinstance(be, Backend)
    be.setup(_program())
    yield be
    be.close()


def test_p_one_equals_prob_one_fake_adonis_within_5_sigma(seeded_backend):
    rng = np.random.default_rng(7)
    noise = NoiseProfile.fake_adonis("QB3")
    for _ in range(6):
        beta, theta = rng.uniform(-np.pi, np.pi, 3), rng.uniform(-4, 4)
        res = seeded_backend.execute(_step(beta, theta))
        assert res.shots == SHOTS
        p = float(prob_one(beta, theta, noise))
        sigma = np.sqrt(p * (1 - p) / SHOTS)
        assert abs(res.p_one - p) < 5 * sigma + 1e-12, (beta, theta, res.p_one, p)
        # the transpiled circuit is the paper's three PRX pulses on QB3 (index 2)
        assert res.info["ops"] == {"r": 3, "measure": 1}
        assert res.info["qubit"] == 2
        # the latency model's VTT Q5 IQM-stack time: Table 2's ≈ 1 / 0.143 s at 512 shots,
        # plus the fitted 237.5 µs for each further shot
        assert res.info["iqm_stack_model_s"] == pytest.approx(
            1 / 0.143 + (SHOTS - 512) * 237.5e-6, rel=0.03)


def test_transpiled_circuit_is_on_qb3_with_the_pulses(seeded_backend):
    beta, theta = np.array([0.3, -0.5, 1.1]), 0.7
    tq = seeded_backend.transpile(beta, theta)
    rs = [inst for inst in tq.data if inst.operation.name == "r"]
    assert [tq.find_bit(q).index for inst in rs for q in inst.qubits] == [2, 2, 2]
    got = [tuple(float(p) for p in inst.operation.params) for inst in rs]
    np.testing.assert_allclose(got, prx_sequence(beta, theta), atol=1e-12)


def test_seed_reproduces_and_unseeded_user_path_agrees():
    beta, theta = np.array([0.2, 1.0, -0.4]), 2.0
    runs = []
    for _ in range(2):
        be = IQMBackend(seed=99)
        be.setup(_program(shots=2000))
        runs.append(be.execute(_step(beta, theta)).ones)
    assert runs[0] == runs[1]
    be = IQMBackend()  # IQMFakeAdonis().run, as a user calls it
    be.setup(_program(shots=4000))
    res = be.execute(_step(beta, theta))
    assert not res.info["seeded"]
    p = float(prob_one(beta, theta, NoiseProfile.fake_adonis("QB3")))
    assert abs(res.p_one - p) < 5 * np.sqrt(p * (1 - p) / 4000)


def test_gate_level_circuit_decomposes_into_more_r_gates():
    be = IQMBackend(circuit="gates", seed=3)
    be.setup(_program(shots=16))
    tq = be.transpile([0.3, -0.5, 1.1], 0.7)
    assert tq.count_ops()["r"] > 3  # level 0 decomposes H, Rz, Ry, Rz, Rx one by one


def test_other_qubit_and_bad_qubit():
    be = IQMBackend(qubit="QB5", seed=5)
    be.setup(_program(shots=64))
    assert be.execute(_step([0.1, 0.2, 0.3], 0.4)).info["qubit"] == 4
    with pytest.raises(IQMBackendError, match="QB9.*QB1"):
        IQMBackend(qubit="QB9").setup(_program(shots=8))


def test_unreachable_server_is_a_clear_error_quickly(closed_port):
    url = f"http://127.0.0.1:{closed_port}"
    be = IQMBackend(url=url)
    t0 = time.perf_counter()
    with pytest.raises(IQMBackendError, match=f"cannot reach the IQM server at {url}"):
        be.setup(_program(shots=8))
    assert time.perf_counter() - t0 < 10
    with pytest.raises(IQMBackendError, match="setup"):
        be.execute(_step([0.0, 0.0, 0.0], 0.0))


def test_bad_input():
    with pytest.raises(ValueError, match="circuit"):
        IQMBackend(circuit="pulses")
    with pytest.raises(ValueError, match="unknown fake backend"):
        IQMBackend(fake="IQMFakeNothing")  # refused at construction: an explicit table
    assert ones_from_counts({"0": 3, "1": 5}, 8) == 5
    assert ones_from_counts({"0x1": 2, "0x0": 6}, 8) == 2
    with pytest.raises(IQMBackendError, match="add up to 7"):
        ones_from_counts({"0": 2, "1": 5}, 8)
    with pytest.raises(IQMBackendError, match="unexpected measurement outcome"):
        ones_from_counts({"10": 8}, 8)


def test_setup_again_keeps_the_connection(seeded_backend):
    """run_sweep sets one backend up per shot count: the backend object is not rebuilt."""
    target = seeded_backend._backend
    seeded_backend.setup(_program(shots=64))
    try:
        assert seeded_backend._backend is target
        assert seeded_backend.execute(_step([0.1, 0.2, 0.3], 0.4)).shots == 64
    finally:
        seeded_backend.setup(_program())
