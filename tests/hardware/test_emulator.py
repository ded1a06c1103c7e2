"""The pulse-level emulator against the analytic noisy simulator (qjax.quantum.prob_one)."""

import dataclasses
import math

import numpy as np
import pytest

from qjax.hardware import Calibration, make_backend
from qjax.hardware.backend import Backend, StepArtifacts
from qjax.hardware.compile import StepCompiler
from qjax.quantum import expval
from qjax.quantum.noise import NoiseProfile, prob_one

PROFILES = {"noiseless": NoiseProfile.noiseless(), "fake_adonis": NoiseProfile.fake_adonis(),
            "vtt_q5": NoiseProfile.vtt_q5()}


def inputs(n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.4, 1.4, (n, 3)), rng.uniform(-8, 8, n)


@pytest.mark.parametrize("mode", ["waveforms", "ct"])
@pytest.mark.parametrize("profile", list(PROFILES))
def test_exact_p_one_matches_analytic(mode, profile):
    noise = PROFILES[profile]
    comp = StepCompiler(Calibration.vtt_q5(), mode=mode)
    be = make_backend("emulator", noise=noise)
    assert isinstance(be, Backend)
    be.setup(comp.program(shots=1))
    beta, theta = inputs(100, 1)
    got = [be.execute(comp.compile(b, t)).info["p_one_read"] for b, t in zip(beta, theta)]
    want = np.asarray(prob_one(beta, theta, noise), float)
    np.testing.assert_allclose(got, want, atol=2e-6)  # float32 analytic model


@pytest.mark.parametrize("profile", ["fake_adonis", "vtt_q5"])
def test_counts_match_analytic_within_5_sigma(profile):
    noise = PROFILES[profile]
    shots = 512
    comp = StepCompiler(Calibration.vtt_q5())
    be = make_backend("emulator", noise=noise, seed=3)
    be.setup(comp.program(shots=shots))
    beta, theta = inputs(300, 2)
    ones = np.array([be.execute(comp.compile(b, t)).ones for b, t in zip(beta, theta)])
    p = np.asarray(prob_one(beta, theta, noise), float)
    sd = np.sqrt(shots * p * (1 - p)) + 1e-12
    z = (ones - shots * p) / sd
    assert np.max(np.abs(z)) < 5.0
    # pooled: the sum of all counts, 5 sigma
    assert abs(ones.sum() - shots * p.sum()) < 5 * math.sqrt(np.sum(sd**2))


def test_emulator_does_not_shortcut_through_the_analytic_model(monkeypatch):
    import qjax.quantum as q
    import qjax.quantum.circuit as qc
    import qjax.quantum.noise as qn

    comp = StepCompiler()
    be = make_backend("emulator", noise="vtt_q5")
    be.setup(comp.program(shots=64))
    step = comp.compile(np.array([0.2, 0.3, -0.4]), 1.1)
    want = float(prob_one(step.beta, step.theta, NoiseProfile.vtt_q5()))

    def boom(*a, **k):
        raise AssertionError("the emulator called the analytic model")

    for mod, name in [(q, "expval"), (qc, "expval"), (qn, "prob_one"), (q, "prob_one"),
                      (qn, "noisy_density_matrix")]:
        monkeypatch.setattr(mod, name, boom)
    r = be.execute(step)
    assert r.info["p_one_read"] == pytest.approx(want, abs=2e-6)


def test_timings_and_bytes():
    cal = Calibration.vtt_q5()
    for mode, wave_bytes in (("waveforms", 3 * 288 * 4), ("ct", 0)):
        comp = StepCompiler(cal, mode=mode)
        prog = comp.program(shots=1024)
        be = make_backend("emulator")
        be.setup(prog)
        step = comp.compile(np.zeros(3), 0.4)
        r = be.execute(step)
        assert r.device_s == pytest.approx(1024 * (3 * 120e-9 + 1e-6 + 220e-6), rel=1e-9)
        assert r.device_s == pytest.approx(prog.device_time_s, rel=1e-9)
        from qjax.hardware.artifacts import serialise_step

        table, waves = serialise_step(step)
        assert r.upload_bytes == len(table) + sum(len(w) for w in waves.values())
        assert sum(len(w) for w in waves.values()) == wave_bytes
        assert r.compile_s > 0 and r.execute_s > 0


def test_ct_phases_are_interpreted():
    comp = StepCompiler(mode="ct")
    prog = comp.program(shots=1)
    beta, theta = np.array([0.9, 0.4, -0.6]), 1.3
    step = comp.compile(beta, theta)
    want = 0.5 * (1 - float(expval(beta, theta)))
    on = make_backend("emulator")
    on.setup(prog)
    assert on.execute(step).info["p_one_read"] == pytest.approx(want, abs=2e-6)
    off = make_backend("emulator", model_modulation=False)  # phase fields do nothing
    off.setup(prog)
    assert abs(off.execute(step).info["p_one_read"] - want) > 0.05
    # an IQ-imbalanced table (phase1 not phase0 - 90) is refused
    table = {"header": step.command_table["header"],
             "table": [dict(e) for e in step.command_table["table"]]}
    table["table"][0]["phase1"] = {"value": table["table"][0]["phase0"]["value"]}
    with pytest.raises(ValueError, match="IQ"):
        on.execute(dataclasses.replace(step, command_table=table, command_table_json=""))


def test_miscalibrated_rabi_rate_shows():
    comp = StepCompiler()
    prog = comp.program(shots=1)
    be = make_backend("emulator", rabi_scale=0.9)
    be.setup(prog)
    beta, theta = np.zeros(3), math.pi / 2
    # ideal: H then Rx(pi/2) from |0>: <Z> = 0 -> P(1) = 0.5 exactly; 10% under-rotation moves it
    step = comp.compile(beta, theta)
    assert abs(be.execute(step).info["p_one_read"] - 0.5) > 0.01


def test_three_level_transmon_close_to_ideal_for_120ns_pulses():
    # DRAG at -1/(2 alpha): the phase-error optimum a lab calibrates (Motzoi et al.)
    comp = StepCompiler(Calibration(drag_coefficient_s=1 / (2 * 2 * math.pi * 200e6)))
    be = make_backend("emulator", levels=3, anharmonicity_hz=-200e6)
    be.setup(comp.program(shots=1))
    beta, theta = inputs(20, 5)
    for b, t in zip(beta, theta):
        r = be.execute(comp.compile(b, t))
        assert r.info["leakage"] < 1e-6
        assert r.info["p_one_read"] == pytest.approx(0.5 * (1 - float(expval(b, t))), abs=2e-3)


def test_restless_stationary_distribution():
    # noiseless, no relaxation: the chain flips between |0> and |1> starts; its stationary
    # P(1) is p0 / (1 - p1 + p0) with p0 = P(1 | start 0), p1 = P(1 | start 1).
    comp = StepCompiler(Calibration(reset_wait_us=0.0))
    shots = 4000
    prog = comp.program(shots=shots)
    be = make_backend("emulator", restless=True, seed=11)
    be.setup(prog)
    step = comp.compile(np.array([0.3, 0.7, -0.2]), 0.9)
    r = be.execute(step)
    p0, p1 = r.info["p_one_true"], r.info["p_one_from_one"]
    assert abs(p0 - p1) > 0.05  # this circuit is not initial-state invariant
    stat = p0 / (1 - p1 + p0)
    # Markov-chain variance inflation (1 + l)/(1 - l), l = p1 - p0 the chain's eigenvalue
    lam = p1 - p0
    sd = math.sqrt(shots * stat * (1 - stat) * (1 + lam) / (1 - lam))
    assert abs(r.ones - shots * stat) < 5 * sd
    # the standard emulator gives p0 instead, and they differ
    assert abs(stat - p0) > 5 * sd / shots
    # a long reset wait with T1 relaxation makes restless equal to the standard reset
    comp2 = StepCompiler(Calibration(reset_wait_us=398.0))
    be2 = make_backend("emulator", restless=True, noise="vtt_q5", seed=2)
    be2.setup(comp2.program(shots=shots))
    r2 = be2.execute(comp2.compile(np.array([0.3, 0.7, -0.2]), 0.9))
    p_std = float(prob_one(np.array([0.3, 0.7, -0.2]), 0.9, NoiseProfile.vtt_q5()))
    assert abs(r2.ones - shots * p_std) < 5 * math.sqrt(shots * p_std * (1 - p_std))


def test_restless_with_partial_relaxation_is_the_markov_stationary_value():
    # A 10 µs wait against VTT Q5's T1 = 22.94 µs: a 1 survives to the next shot with
    # s = exp(-(1 µs readout + 10 µs) / T1) ≈ 0.62. The true outcomes are a Markov chain with
    # P(1 | prev 0) = p0, P(1 | prev 1) = s p1 + (1 - s) p0, whose stationary P(1) is
    # p0 / (1 - s p1 - (1 - s) p0 + p0); readout error then acts shot by shot.
    noise = NoiseProfile.vtt_q5()
    comp = StepCompiler(Calibration(reset_wait_us=10.0))
    shots = 20_000
    be = make_backend("emulator", restless=True, noise=noise, seed=5)
    be.setup(comp.program(shots=shots))
    r = be.execute(comp.compile(np.array([0.3, 0.7, -0.2]), 0.9))
    p0, p1 = r.info["p_one_true"], r.info["p_one_from_one"]
    s = math.exp(-(1.0 + 10.0) / float(noise.t1_ns * 1e-3))
    q = p0 / (1 - s * p1 - (1 - s) * p0 + p0)
    e0, e1 = float(noise.p1_given_0), float(noise.p0_given_1)
    read = e0 * (1 - q) + (1 - e1) * q
    lam = s * (p1 - p0)  # the chain's second eigenvalue
    var = ((1 - e0 - e1) ** 2 * shots * q * (1 - q) * (1 + lam) / (1 - lam)
           + shots * (q * e1 * (1 - e1) + (1 - q) * e0 * (1 - e0)))
    assert abs(r.ones - shots * read) < 5 * math.sqrt(var)
    # distinct from both limits: the standard reset (s = 0) and no relaxation (s = 1)
    for limit in (p0, p0 / (1 - p1 + p0)):
        assert abs(read - (e0 * (1 - limit) + (1 - e1) * limit)) > 10 * math.sqrt(var) / shots


def test_program_mismatch_and_lifecycle():
    comp = StepCompiler()
    prog = comp.program(shots=100)
    be = make_backend("emulator")
    with pytest.raises(RuntimeError):
        be.execute(comp.compile(np.zeros(3), 0.0))
    with pytest.raises(ValueError, match="repeats"):
        be.setup(dataclasses.replace(prog, shots=200))
    be.setup(prog)
    other = StepCompiler(header_version="1.0").compile(np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="header version"):
        be.execute(other)
    step = comp.compile(np.zeros(3), 0.0)
    assert isinstance(step, StepArtifacts)
    be.close()
    be.close()
    with pytest.raises(RuntimeError):
        be.execute(step)
    be.setup(prog)  # a closed backend can be set up again
    assert be.execute(step).shots == 100
    # each setup restarts the shot sampler: a sweep's rows do not depend on the rows before
    noisy = make_backend("emulator", noise="vtt_q5", seed=3)
    step = comp.compile(np.array([0.4, 0.1, -0.3]), 1.0)
    counts = []
    for _ in range(2):
        noisy.setup(prog)
        counts.append([noisy.execute(step).ones for _ in range(5)])
    assert counts[0] == counts[1] and len(set(counts[0])) > 1


def test_restless_record_carries_across_steps_with_table_a1_assignment_errors():
    # identity circuit (b1 = 0, b2 = -pi/2, theta = 0: RY(pi/2) RY(-pi/2)) after a long
    # wait: every shot is a true 0, read as 1 with Table A1's P(1|0); then the pi circuit
    # (b2 = +pi/2) with the same wait: true 1 (less the decay in the pulses), read as 0 with
    # P(0|1). The record is the shot-by-shot vector; the previous outcome carries over.
    noise = NoiseProfile.vtt_q5()
    shots = 20_000
    comp = StepCompiler(Calibration(reset_wait_us=398.0))
    be = make_backend("emulator", restless=True, noise=noise, seed=9)
    be.setup(comp.program(shots=shots))
    e0, e1 = float(noise.p1_given_0), float(noise.p0_given_1)
    assert (e0, e1) == (0.0295, 0.0615)
    prev = 0
    for b2 in (-math.pi / 2, math.pi / 2, -math.pi / 2):
        r = be.execute(comp.compile(np.array([0.0, b2, 0.0]), 0.0))
        rec = r.info["record"]
        assert rec.dtype == np.uint8 and rec.shape == (shots,) and int(rec.sum()) == r.ones
        assert r.info["previous"] == prev
        prev = int(rec[-1])
        p = r.info["p_one_true"]
        p_read = e0 * (1 - p) + (1 - e1) * p
        assert abs(r.ones - shots * p_read) < 5 * math.sqrt(shots * p_read * (1 - p_read))
        assert p < 0.01 or 0.98 < p < 1.0  # identity or pi, less decoherence in the pulses
    be.setup(comp.program(shots=shots))  # a new program starts from |0>, previous 0
    assert be.execute(comp.compile(np.zeros(3), 0.0)).info["previous"] == 0


def test_restless_chain_equals_the_shot_by_shot_loop():
    from qjax.hardware.emulator import restless_chain

    rng = np.random.default_rng(4)
    for shots in (1, 2, 3, 7, 64, 1000):
        for p0, p1, surv in ((0.2, 0.75, 0.95), (0.9, 0.1, 0.5), (0.5, 0.5, 1.0)):
            for start in (False, True):
                u = rng.random((shots, 2))
                want, state = np.empty(shots, bool), start
                for s in range(shots):
                    want[s] = u[s, 0] < (p1 if state else p0)
                    state = bool(want[s]) and u[s, 1] < surv
                got, end = restless_chain(u[:, 0], u[:, 1], p0=p0, p1=p1, survive=surv,
                                          start_one=start)
                assert np.array_equal(got, want) and end == state
