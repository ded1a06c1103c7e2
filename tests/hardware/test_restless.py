"""Restless decoding and mitigation against brute-force float64 enumeration and the emulator."""

import itertools
import math

import numpy as np
import pytest

from qjax.hardware import Calibration, make_backend
from qjax.hardware import restless as R
from qjax.hardware.compile import StepCompiler
from qjax.quantum.noise import NoiseProfile

VTT = NoiseProfile.vtt_q5()


def vtt_model(reset_wait_us=0.0):
    cal = Calibration.vtt_q5()
    return R.model_from_noise(VTT, (cal.readout_duration_us + reset_wait_us) * 1e-6)


def test_decode_is_xor_with_the_previous_recorded_outcome():
    rng = np.random.default_rng(0)
    r = rng.integers(0, 2, 50)
    for prev in (0, 1):
        want = [int(r[0]) ^ prev] + [int(r[n]) ^ int(r[n - 1]) for n in range(1, 50)]
        assert R.decode(r, prev).tolist() == want
    # a qubit that always starts where the last shot left it and is flipped by a pi pulse
    # reads 1, 0, 1, 0, ...: decoded, every shot is a 1 (the pi pulse's reset statistics)
    assert R.decode([1, 0, 1, 0, 1], 0).tolist() == [1] * 5
    for bad, prev in (([0, 2], 0), ([], 0), ([[0, 1]], 0), ([0, 1], 2)):
        with pytest.raises(ValueError):
            R.decode(bad, prev)


def brute_force_moments(mode, p0, p1, model, shots, start):
    """Mean and variance of the estimate by summing over every (true, recorded) path."""
    s, e0, e1 = model
    read1 = (e0, 1 - e1)
    mean = second = 0.0
    for m0, r0 in itertools.product((0, 1), repeat=2):
        w0 = start[2 * m0 + r0]
        if w0 == 0:
            continue
        for ms in itertools.product((0, 1), repeat=shots):
            pm, prev_m = w0, m0
            for m in ms:
                t = p0 if prev_m == 0 else s * p1 + (1 - s) * p0
                pm *= t if m else 1 - t
                prev_m = m
            for rs in itertools.product((0, 1), repeat=shots):
                pr = pm
                for m, r in zip(ms, rs):
                    pr *= read1[m] if r else 1 - read1[m]
                if mode == "none":
                    z = R.raw_expval(rs)
                elif mode == "xor":
                    z = R.decoded_expval(rs, r0)
                else:
                    z = R.mitigated_expval(rs, model)
                mean += pr * z
                second += pr * z * z
    return mean, second - mean**2


@pytest.mark.parametrize("mode", R.DECODE_MODES)
def test_moments_recursion_equals_brute_force_enumeration(mode):
    model = R.RestlessModel(0.8, 0.07, 0.12)
    start = (0.1, 0.2, 0.3, 0.4)
    for p0, p1 in ((0.3, 0.65), (0.9, 0.1)):
        got = R.moments(mode, p0=p0, p1=p1, model=model, shots=4, start=start)
        want = brute_force_moments(mode, p0, p1, model, 4, start)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-13)


def test_mitigation_is_unbiased_and_the_xor_decoder_is_not():
    # for a unitary (p1 = 1 - p0) the estimator's exact mean is 1 - 2 p0 for every survival
    # above 1/2, readout error, shot count and start state; the XOR decoder's mean is not
    rng = np.random.default_rng(1)
    for _ in range(20):
        p = rng.uniform(0, 1)
        model = R.RestlessModel(rng.uniform(0.55, 1.0), rng.uniform(0, 0.1), rng.uniform(0, 0.1))
        start = rng.dirichlet(np.ones(4))
        shots = int(rng.integers(2, 300))
        mean, var = R.moments("mitigate", p0=p, p1=1 - p, model=model, shots=shots, start=start)
        assert mean == pytest.approx(1 - 2 * p, abs=1e-12)
        assert var > 0
    # VTT Q5 restless: the XOR decoder's stationary bias (closed form) is what the chain gives
    m = vtt_model()
    for p in (0.05, 0.3, 0.7, 0.95):
        mean, _ = R.moments("xor", p0=p, p1=1 - p, model=m, shots=5000)
        assert mean - (1 - 2 * p) == pytest.approx(R.xor_bias(p, m), abs=1e-3)
        assert abs(R.xor_bias(p, m)) > 0.05
    # no decay, no readout error: XOR is exact (the physics fact alone)
    assert R.xor_bias(0.3, R.RestlessModel(1.0)) == pytest.approx(0.0, abs=1e-15)


def test_mitigation_refuses_survival_at_or_below_one_half():
    with pytest.raises(ValueError, match="survival"):
        R.mitigated_expval([0, 1, 1], R.RestlessModel(0.5, 0.03, 0.06))
    with pytest.raises(ValueError, match="survival"):
        R.check_mitigation(vtt_model(reset_wait_us=20.0))  # exp(-21/22.94) = 0.40
    with pytest.raises(ValueError, match="2 shots"):
        R.mitigated_expval([1], vtt_model())
    R.check_mitigation(vtt_model())


def held_out_inputs(n):
    rng = np.random.default_rng(20261216)  # no other test draws from this seed
    return rng.uniform(-1.4, 1.4, (n, 3)), rng.uniform(-8, 8, n)


def test_mitigated_expval_matches_the_emulator_truth_within_5_sigma():
    # one restless stream (reset wait 0) through 16 circuits: the state and the previous
    # record carry from step to step. Truth: the emulator's exact 1 - 2 P(1 | start |0>).
    shots = 2000
    comp = StepCompiler(Calibration.vtt_q5(reset_wait_us=0.0))
    be = make_backend("emulator", noise=VTT, restless=True, seed=7)
    be.setup(comp.program(shots=shots))
    model = vtt_model()
    beta, theta = held_out_inputs(16)
    dev, var, bias_gate, prev = [], [], [], 0
    for b, t in zip(beta, theta):
        r = be.execute(comp.compile(b, t))
        assert r.info["previous"] == prev
        prev = int(r.info["record"][-1])
        assert r.info["survival"] == pytest.approx(model.survival, rel=1e-3)
        p0, p1 = r.info["p_one_true"], r.info["p_one_from_one"]
        z_hat = R.mitigated_expval(r.info["record"], model)
        mean_u, v = R.moments("mitigate", p0=p0, p1=1 - p0, model=model, shots=shots)
        mean_g, _ = R.moments("mitigate", p0=p0, p1=p1, model=model, shots=shots)
        dev.append(z_hat - mean_u)
        var.append(v)
        bias_gate.append(mean_g - mean_u)  # decay during the pulses: p1 < 1 - p0
    dev, sd = np.array(dev), np.sqrt(var)
    assert mean_u == pytest.approx(1 - 2 * p0, abs=1e-12)
    assert np.max(np.abs(dev) / sd) < 5
    pooled_sd = math.sqrt(np.sum(var))
    assert abs(dev.sum()) < 5 * pooled_sd
    # the model's one neglected term is well inside the tolerance
    assert abs(np.sum(bias_gate)) < pooled_sd
    # the raw restless outcomes are far off the truth on the same inputs (VTT Q5, 2000 shots)
    r = be.execute(comp.compile(beta[0], theta[0]))
    z_true = 1 - 2 * r.info["p_one_true"]
    assert abs(R.raw_expval(r.info["record"]) - z_true) > 0.2


@pytest.mark.parametrize("mode", ["none", "xor"])
def test_raw_and_decoded_streams_match_the_chain_model(mode):
    # fresh setup per input (first shot after true 0 recorded 0), own seed per input
    shots = 1500
    comp = StepCompiler(Calibration.vtt_q5(reset_wait_us=0.0))
    model = vtt_model()
    beta, theta = held_out_inputs(8)
    dev, var = [], []
    for i, (b, t) in enumerate(zip(beta, theta)):
        be = make_backend("emulator", noise=VTT, restless=True, seed=100 + i)
        be.setup(comp.program(shots=shots))
        r = be.execute(comp.compile(b, t))
        assert r.info["previous"] == 0
        z = R.step_expval(r.info["record"], r.info["previous"], mode)
        mean, v = R.moments(mode, p0=r.info["p_one_true"], p1=r.info["p_one_from_one"],
                            model=model, shots=shots)
        dev.append(z - mean)
        var.append(v)
    assert np.max(np.abs(dev) / np.sqrt(var)) < 5
    assert abs(np.sum(dev)) < 5 * math.sqrt(np.sum(var))


def test_run_refuses_bad_restless_flags(capsys, tiny_checkpoint):
    from qjax.hardware import run

    with pytest.raises(SystemExit) as e:
        run.parse_args(["--restless-decode", "xor"])
    assert e.value.code == 2
    assert "add --restless" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run.parse_args(["--restless", "--restless-decode", "majority"])
    capsys.readouterr()
    # a reset wait that leaves s <= 1/2: refused before any episode
    with pytest.raises(SystemExit) as e:
        run.main(["--restless", "--restless-decode", "mitigate", "--reset-wait-us", "30",
                  "--checkpoint", str(tiny_checkpoint), "--seed", "7", "--episodes", "1",
                  "--shots", "8", "--quiet", "--out", str(tiny_checkpoint / "out")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "error: restless mitigation needs survival" in err and "episode" not in err


def fake_report(restless, decode, wait, scores):
    rows = [{"backend": "emulator", "shots": n, "score_mean": float(np.mean(sc)),
             "score_std": float(np.std(sc)), "episodes": len(sc), "device_it_s": 1.0 / n,
             "paper_score": {128: 143.0, 1024: 500.0}.get(n)} for n, sc in scores.items()]
    return {"restless": restless, "restless_decode": decode, "reset_wait_us": wait,
            "noise": "vtt_q5", "frequency_hz": 50.0, "rows": rows}


def test_score_table_and_doc_block_come_from_the_reports(tmp_path):
    import json

    reps = [fake_report(False, None, 220.0, {128: [100, 200], 1024: [500, 500]}),
            fake_report(True, "mitigate", 0.0, {128: [20, 30], 1024: [480, 500]})]
    res = R.results(reps)
    assert [(r["config"], r["shots"]) for r in res["rows"]] == [
        ("reset 220 µs", 128), ("reset 220 µs", 1024), ("restless XOR + mitigation", 128),
        ("restless XOR + mitigation", 1024)]
    table = R.score_table(res)
    assert "| 128 | 150.0 ± 50.0 | 25.0 ± 5.0 | 143 |" in table
    assert "| 1024 | 500.0 ± 0.0 | 490.0 ± 10.0 | 500 |" in table
    files = []
    for i, rep in enumerate(reps):
        files.append(tmp_path / f"r{i}.json")
        files[-1].write_text(json.dumps(rep))
    doc = tmp_path / "doc.md"
    doc.write_text(f"head\n{R.DOC_BEGIN}\nold numbers\n{R.DOC_END}\ntail\n")
    R.main([*map(str, files), "--doc", str(doc), "--json", str(tmp_path / "res.json")])
    text = doc.read_text()
    assert text.startswith("head\n") and text.endswith("tail\n") and "old numbers" not in text
    assert table in text and json.loads((tmp_path / "res.json").read_text()) == res
    assert R.results([res]) == res  # a stored results JSON renders the same table
    with pytest.raises(SystemExit):
        R.main([str(tmp_path / "missing.json")])


def test_zhinst_backend_returns_the_uhfqa_single_shot_record():
    # the recording fake data server of the zhinst tests: its UHFQA result vector is the
    # record, in shot order, and "previous" is the last bit of the step before
    from hardware.test_zhinst_backend import FakeDataServer, _config, _factory, _program

    from qjax.hardware.zhinst_backend import ZhinstBackend

    vectors = []

    def results(server):
        n = int(server.values[f"/{_config().uhfqa}/qas/0/result/length"])
        vectors.append((server.rng.random(n) < 0.4).astype(float))
        return vectors[-1]

    comp, prog = _program("waveforms", shots=100)
    be = ZhinstBackend(config=_config(), session_factory=_factory(FakeDataServer(
        results=results)))
    be.setup(prog)
    prev = 0
    for t in (0.1, 0.9, 2.0):
        r = be.execute(comp.compile([0.1, 0.2, 0.3], t))
        rec = r.info["record"]
        assert rec.dtype == np.uint8 and np.array_equal(rec, vectors[-1])
        assert r.info["previous"] == prev and r.ones == int(rec.sum())
        assert R.decode(rec, prev).tolist() == [int(a) ^ int(b) for a, b in
                                                zip(rec, [prev, *rec[:-1]])]
        prev = int(rec[-1])
    be.close()
