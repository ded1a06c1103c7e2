"""Any one-qubit circuit through the pulse path: merged PRX pulse + virtual Z against Qiskit's
Operator, the programs and tables that follow the pulse count (zhinst-toolkit's schema,
zhinst.core's SeqC compiler), the emulator against Circuit.probs, and the refusal of circuits
on several qubits."""

import numpy as np
import pytest
from qiskit import QuantumCircuit
from qiskit.circuit import ParameterVector
from qiskit.quantum_info import Operator

from qjax.hardware import make_backend
from qjax.hardware.command_table import validate
from qjax.hardware.compile import GateStepCompiler, StepCompiler, circuit_pulses, pulse_count
from qjax.hardware.seqc import compile_hdawg, compile_uhfqa
from qjax.models.ansatz import make_ansatz
from qjax.quantum.circuits import from_qiskit
from qjax.quantum.prx import prx_sequence, wrap_angle

FIXED = ("h", "x", "y", "z", "s", "sdg", "t", "tdg", "sx", "sxdg")


def random_circuit(seed: int, n_gates: int = 14):
    """A random one-qubit Qiskit circuit on 3 inputs and 4 weights (fixed gates, rotations,
    ``p``, ``r``, ``u``; angles linear in one parameter), and its Circuit."""
    rng = np.random.default_rng(seed)
    x, w = ParameterVector("x", 3), ParameterVector("w", 4)
    qc = QuantumCircuit(1, name=f"random_{seed}")

    def angle():
        kind = rng.integers(3)
        if kind == 0:
            return float(rng.uniform(-4, 4))
        p = (x if kind == 1 else w)[int(rng.integers(3))]
        return float(rng.uniform(-2, 2)) * p + float(rng.uniform(-1, 1))

    for _ in range(n_gates):
        g = rng.integers(6)
        if g == 0:
            getattr(qc, FIXED[int(rng.integers(len(FIXED)))])(0)
        elif g in (1, 2):
            getattr(qc, ("rx", "ry", "rz", "p")[int(rng.integers(4))])(angle(), 0)
        elif g == 3:
            qc.r(angle(), angle(), 0)
        else:
            qc.u(angle(), angle(), angle(), 0)
    qc.ry(w[3], 0)  # every weight appears
    return qc, from_qiskit(qc, x, w), (x, w)


def _bound(qc, params, xv, wv):
    x, w = params
    return qc.assign_parameters({**dict(zip(x, xv, strict=True)),
                                 **dict(zip(w, wv, strict=True))}, strict=False)


def _pulse_operator(pulses, gamma):
    qc = QuantumCircuit(1)
    for angle, phase in pulses:
        qc.r(angle, phase, 0)
    qc.rz(gamma, 0)
    return Operator(qc)


def _equal_up_to_phase(a: Operator, b: Operator):
    # |tr(A^dag B)| = 2 iff A = e^{i phi} B for 2x2 unitaries
    assert abs(abs(np.trace(a.data.conj().T @ b.data)) - 2.0) < 1e-9


def _reupload_bound(xv, wv):
    """The reupload preset as Qiskit gates, bound (its documented layer structure)."""
    qc = QuantumCircuit(1)
    for layer in range(len(xv) // 3):
        qc.rx(xv[3 * layer], 0)
        qc.ry(xv[3 * layer + 1], 0)
        qc.rz(xv[3 * layer + 2], 0)
        qc.ry(wv[2 * layer], 0)
        qc.rz(wv[2 * layer + 1], 0)
    return qc


@pytest.mark.parametrize("mode", ["waveforms", "ct"])
def test_compiled_pulse_and_virtual_z_are_the_circuits_unitary(mode):
    rng = np.random.default_rng(1)
    for seed in range(8):
        qc, circ, params = random_circuit(seed)
        comp = StepCompiler(circuit=circ, mode=mode)
        for _ in range(5):
            xv, wv = rng.uniform(-3, 3, 3), rng.uniform(-4, 4, 4)
            step = comp.compile(xv, wv)
            assert len(step.pulses) == 1 and -np.pi < step.pulses[0][0] <= np.pi
            _equal_up_to_phase(_pulse_operator(step.pulses, step.virtual_z),
                               Operator(_bound(qc, params, xv, wv)))
            # the compiler's float merge is qjax.quantum.prx.single_qubit_prx's
            (a,), (p,), g = circuit_pulses(circ, xv, wv)
            got = np.array([step.pulses[0][0] - a, step.pulses[0][1] - p, step.virtual_z - g])
            assert np.all(np.abs(wrap_angle(got)) < 1e-12)
    reup = make_ansatz("reupload").circuit
    comp = StepCompiler(circuit=reup, mode=mode)
    for _ in range(20):
        xv, wv = rng.uniform(-3, 3, reup.n_inputs), rng.uniform(-4, 4, reup.n_weights)
        step = comp.compile(xv, wv)
        _equal_up_to_phase(_pulse_operator(step.pulses, step.virtual_z),
                           Operator(_reupload_bound(xv, wv)))


def test_paper_pqc_keeps_its_three_pulses_and_virtual_z():
    """The paper's decomposition holds on the initial |0> (its H is PRX(pi/2, pi/2) after a
    Z, which |0> cannot see): the states agree up to a global phase."""
    from qiskit.quantum_info import Statevector

    from qjax.quantum.qiskit_export import to_qiskit

    rng = np.random.default_rng(2)
    comp = StepCompiler()
    assert comp.n_pulses == pulse_count(None) == 3
    for _ in range(20):
        beta, theta = rng.uniform(-1.5, 1.5, 3), rng.uniform(-7, 7)
        step = comp.compile(beta, theta)
        want = [(wrap_angle(a), wrap_angle(p)) for a, p in prx_sequence(beta, theta)]
        assert step.pulses == tuple(want) and step.weights is None
        got = Statevector.from_label("0").evolve(_pulse_operator(step.pulses, step.virtual_z))
        ref = Statevector(to_qiskit(beta, theta, measure=False))
        assert abs(abs(np.vdot(got.data, ref.data)) - 1.0) < 1e-9


@pytest.mark.parametrize("mode", ["waveforms", "ct"])
def test_programs_tables_and_waveforms_follow_the_pulse_count(mode):
    """reupload (one merged pulse): one executeTableEntry per shot, one waveform slot per
    pulse in waveform mode, tables valid against zhinst-toolkit's schema, SeqC compiled by
    zhinst.core; the paper's PQC: three."""
    rng = np.random.default_rng(3)
    for circ, n in ((make_ansatz("reupload").circuit, 1), (None, 3)):
        comp = StepCompiler(circuit=circ, mode=mode)
        prog = comp.program(shots=512)
        assert "zhinst-toolkit's CommandTable" in prog.ct_validated_by
        assert prog.sequence == tuple(range(n)) and prog.circuit == circ
        assert prog.hdawg_seqc.count("executeTableEntry(") == n
        slots = n if mode == "waveforms" else 1
        assert prog.hdawg_seqc.count("assignWaveIndex(") == slots == prog.n_waveform_slots
        compile_hdawg(prog.hdawg_seqc)
        compile_uhfqa(prog.uhfqa_seqc)
        x = rng.uniform(-2, 2, 3 if circ is None else circ.n_inputs)
        w = rng.uniform(-3, 3) if circ is None else rng.uniform(-3, 3, circ.n_weights)
        step = comp.compile(x, w)
        validate(step.command_table)
        assert len(step.command_table["table"]) == n
        assert len(step.waveforms) == (n if mode == "waveforms" else 0)
    # device time counts the compiled pulses
    p1 = StepCompiler(circuit=make_ansatz("reupload").circuit).program(shots=100)
    p3 = StepCompiler().program(shots=100)
    cal = p1.calibration
    assert p3.device_time_s - p1.device_time_s == pytest.approx(
        100 * 2 * cal.pulse_duration_ns * 1e-9)


@pytest.mark.parametrize("mode", ["waveforms", "ct"])
def test_emulator_p_one_is_circuit_probs_within_5_sigma(mode):
    """Noiseless emulator, random inputs and weights: the exact P(1) of the played pulse is
    Circuit.probs (float32) and the counts are within 5σ of it, for reupload and random
    circuits."""
    shots = 4000
    rng = np.random.default_rng(4)
    circuits = [make_ansatz("reupload").circuit] + [random_circuit(s)[1] for s in (10, 11)]
    for circ in circuits:
        comp = StepCompiler(circuit=circ, mode=mode)
        be = make_backend("emulator", noise=None, seed=7)
        be.setup(comp.program(shots=shots))
        for _ in range(6):
            xv = rng.uniform(-3, 3, circ.n_inputs)
            wv = rng.uniform(-np.pi, np.pi, circ.n_weights)
            res = be.execute(comp.compile(xv, wv))
            p = float(np.asarray(circ.probs(xv, wv))[1])
            assert abs(res.info["p_one_true"] - p) < 2e-5
            assert abs(res.p_one - p) < 5 * np.sqrt(max(p * (1 - p), 1e-4) / shots) + 0.5 / shots


def test_emulator_with_device_noise_on_a_merged_pulse_is_the_one_pulse_channel():
    """VTT Q5 noise on one merged pulse: the emulator's P(1) is one thermal relaxation +
    depolarizing after the ideal pulse, then the readout confusion (qjax.quantum.noise's
    channel), computed here from the Bloch vector."""
    from qjax.quantum.noise import NoiseProfile

    n = NoiseProfile.vtt_q5()
    t1, tg, lam, e0, e1 = (float(np.asarray(getattr(n, f))) for f in (
        "t1_ns", "gate_ns", "depolarizing", "p1_given_0", "p0_given_1"))
    circ = make_ansatz("reupload").circuit
    comp = StepCompiler(circuit=circ)
    be = make_backend("emulator", noise=n, seed=0)
    be.setup(comp.program(shots=16))
    rng = np.random.default_rng(5)
    for _ in range(5):
        xv, wv = rng.uniform(-3, 3, circ.n_inputs), rng.uniform(-3, 3, circ.n_weights)
        p_ideal = float(np.asarray(circ.probs(xv, wv), np.float64)[1])
        p_relaxed = p_ideal * np.exp(-tg / t1)
        p_true = (1 - lam) * p_relaxed + lam / 2
        p_read = e0 * (1 - p_true) + (1 - e1) * p_true
        res = be.execute(comp.compile(xv, wv))
        assert res.info["p_one_true"] == pytest.approx(p_true, abs=3e-5)
        assert res.info["p_one_read"] == pytest.approx(p_read, abs=3e-5)


def test_circuits_on_several_qubits_are_refused_by_every_pulse_path():
    skolik = make_ansatz("skolik").circuit
    hsiao = make_ansatz("hsiao").circuit
    with pytest.raises(ValueError, match=r"3 qubits and CZ gates \(flux pulses are not "
                                         r"emitted\); use --backend iqm"):
        StepCompiler(circuit=skolik)
    with pytest.raises(ValueError, match=r"'hsiao' has 3 qubits; use --backend iqm"):
        StepCompiler(circuit=hsiao)
    prog = GateStepCompiler(skolik).program(shots=16)
    assert prog.sequence == () and prog.hdawg_seqc == ""
    for name in ("emulator", "zhinst"):
        with pytest.raises(ValueError, match=f"the {name} backend drives one qubit with PRX "
                                             "pulses; 'skolik_L3' has 3 qubits and CZ"):
            make_backend(name).setup(prog)
    with pytest.raises(ValueError, match="analytic backend models the paper's PQC"):
        make_backend("analytic").setup(StepCompiler(
            circuit=make_ansatz("reupload").circuit).program(shots=16))


def test_gate_level_steps_bind_inputs_and_weights_and_refuse_bad_ones():
    skolik = make_ansatz("skolik").circuit
    comp = GateStepCompiler(skolik)
    x, w = np.linspace(-1, 1, skolik.n_inputs), np.linspace(-2, 2, skolik.n_weights)
    step = comp.compile(x, w)
    np.testing.assert_array_equal(step.beta, x)
    np.testing.assert_array_equal(step.weights, w)
    assert step.pulses == () and step.command_table["table"] == []
    with pytest.raises(ValueError, match="finite inputs"):
        comp.compile(x[:-1], w)
    with pytest.raises(ValueError, match="finite inputs"):
        comp.compile(np.full_like(x, np.nan), w)
    reup = StepCompiler(circuit=make_ansatz("reupload").circuit)
    with pytest.raises(ValueError, match="finite inputs"):
        reup.compile(np.full(9, np.inf), np.zeros(6))
    with pytest.raises(ValueError):
        reup.compile(np.zeros(9), np.zeros(5))
