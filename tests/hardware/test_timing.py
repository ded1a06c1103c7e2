"""The latency model against the paper's Table 2, scipy's regression and zhinst's formats."""

import json

import numpy as np
import pytest
from scipy import stats

from qjax.hardware import timing
from qjax.hardware.cli import timing as timing_cli
from qjax.hardware.timing import (
    PAPER_IQM_STACK_HZ,
    PAPER_LOW_LEVEL_HZ,
    PAPER_SHOTS,
    LatencyModel,
    ShotPhysics,
    StepTraffic,
    fit_fixed_cost,
    fit_low_level,
    max_fixed_overhead_s,
    max_shots,
    scenarios,
)


def test_fit_matches_scipy_linregress():
    fit = fit_low_level()
    ref = stats.linregress(np.asarray(PAPER_SHOTS, float), 1.0 / np.asarray(PAPER_LOW_LEVEL_HZ))
    assert fit.intercept_s == pytest.approx(ref.intercept, rel=1e-10)
    assert fit.slope_s == pytest.approx(ref.slope, rel=1e-10)
    assert fit.slope_std_s == pytest.approx(ref.stderr, rel=1e-8)
    assert fit.intercept_std_s == pytest.approx(ref.intercept_stderr, rel=1e-8)
    # the least-squares line through the paper's Table 2: ≈ 121 ms fixed + ≈ 237 µs per shot
    assert fit.intercept_s == pytest.approx(0.121, abs=1e-3)
    assert fit.slope_s == pytest.approx(237e-6, abs=1e-6)


def test_fit_reproduces_table2_and_residuals_are_the_stated_ones():
    fit = fit_low_level()
    model = fit.model
    np.testing.assert_allclose(model.rate_hz(PAPER_SHOTS), fit.model_hz, rtol=1e-12)
    # each rate within 6 % of the paper's, rms time residual under 10 ms
    np.testing.assert_allclose(fit.model_hz, PAPER_LOW_LEVEL_HZ, rtol=0.06)
    assert fit.rms_residual_s < 0.010
    # least-squares residuals are orthogonal to the design (1, N)
    res = np.asarray(fit.residual_s)
    assert abs(res.sum()) < 1e-12
    assert abs(res @ np.asarray(PAPER_SHOTS, float)) < 1e-9


def test_default_parameters_are_the_fit():
    fitted = fit_low_level().model
    default = LatencyModel()
    assert default.transfer_latency_s == pytest.approx(fitted.transfer_latency_s, rel=2e-3)
    assert default.shot_overhead_s == pytest.approx(fitted.shot_overhead_s, rel=5e-3)


def test_table2_ran_at_the_220us_reset_not_398():
    fit = fit_low_level()
    phys398 = ShotPhysics(reset_wait_s=398e-6)
    phys220 = ShotPhysics(reset_wait_s=220e-6)
    assert phys398.shot_s == pytest.approx(399.36e-6)
    assert phys220.shot_s == pytest.approx(221.36e-6)
    # the measured marginal cost per shot is below the 398 µs physics: impossible
    assert fit.slope_s < phys398.shot_s - 100e-6
    over = fit_low_level(base=LatencyModel(physics=phys220)).model.shot_overhead_s
    assert 0 < over < 25e-6


def test_ceilings_are_designs_numbers():
    sc = scenarios(LatencyModel(), active_reset_s=5e-6)
    assert float(sc["reset 220 us"].ceiling_hz(1024)) == pytest.approx(4.4, abs=0.05)
    assert float(sc["active reset"].ceiling_hz(1024)) == pytest.approx(150, rel=0.05)
    assert float(sc["restless"].ceiling_hz(1024)) == pytest.approx(1 / (1024 * 1.36e-6))
    # the ceiling bounds every model rate from above
    for m in sc.values():
        assert np.all(m.rate_hz(PAPER_SHOTS) < m.ceiling_hz(PAPER_SHOTS))


def test_scenarios_order_and_breakdown_sums():
    m = fit_low_level().model
    sc = scenarios(m)
    r = {k: float(v.rate_hz(1024)) for k, v in sc.items()}
    assert r["reset 398 us"] < r["fitted (paper)"] < r["CT-only upload"]
    assert r["fitted (paper)"] < r["active reset"] < r["restless"] < r["restless + CT-only"]
    assert r["reset 220 us"] == pytest.approx(r["fitted (paper)"])
    for v in sc.values():
        for n in (1, 128, 1024):
            assert sum(v.breakdown(n).values()) == pytest.approx(float(v.iteration_s(n)))
    assert sc["CT-only upload"].traffic.waveform_bytes == 0
    assert sc["CT-only upload"].traffic.n_transfers == m.traffic.n_transfers - 1


def test_goal_budget_and_max_shots_are_consistent():
    m = scenarios(LatencyModel())["active reset"]
    for hz in (20.0, 50.0):
        lean = m.replace(transfer_latency_s=0.0, host_compile_s=0.0,
                         link_rate_bytes_per_s=1e30)
        budget = max_fixed_overhead_s(lean, shots=1024, target_hz=hz)
        # a fixed cost equal to the budget reaches exactly the target
        if budget > 0:
            at_budget = lean.replace(host_compile_s=budget)
            assert float(at_budget.rate_hz(1024)) == pytest.approx(hz, rel=1e-9)
        n = max_shots(lean.replace(host_compile_s=0.005), target_hz=hz)
        assert float(lean.replace(host_compile_s=0.005).rate_hz(n)) >= hz
        assert float(lean.replace(host_compile_s=0.005).rate_hz(n + 1)) < hz
    # with the paper's 121 ms fixed cost no scheme reaches 20 Hz
    assert max_shots(scenarios(LatencyModel())["restless + CT-only"], target_hz=20.0) == 0


def test_iqm_stack_fixed_cost():
    per = fit_low_level().model.per_shot_s()
    a, _sa, res = fit_fixed_cost(per_shot_s=per)
    assert 6.8 < a < 7.0
    pred = 1.0 / (a + np.asarray(PAPER_SHOTS) * per)
    np.testing.assert_allclose(pred, PAPER_IQM_STACK_HZ, rtol=0.03)
    assert abs(sum(res)) < 1e-9
    # speedups like Table 2's (43.3x at 128, 18.8x at 1024) within 10 %
    ll = fit_low_level().model.rate_hz(PAPER_SHOTS)
    np.testing.assert_allclose(ll / pred, [43.3, 39.3, 30.1, 18.8], rtol=0.1)


def test_waveform_bytes_match_zhinst_raw_vectors():
    from zhinst.toolkit import Waveforms

    rng = np.random.default_rng(0)
    wf = Waveforms()
    for i in range(3):
        wf.assign_waveform(i, rng.uniform(-1, 1, 288), rng.uniform(-1, 1, 288))
    raw = sum(wf.get_raw_vector(i).nbytes for i in range(3))
    assert StepTraffic.waveform_mode(pulse_samples=288).waveform_bytes == raw


def test_overrides_from_json(tmp_path):
    path = tmp_path / "lab.json"
    path.write_text(json.dumps({"transfer_latency_s": 0.002,
                                "physics": {"reset_wait_s": 5e-6}}))
    m = LatencyModel.from_json(path)
    assert m.transfer_latency_s == 0.002
    assert m.physics.reset_wait_s == 5e-6
    assert m.physics.pulse_duration_s == 120e-9  # untouched fields keep their defaults
    assert LatencyModel.from_dict(m.to_dict()) == m
    with pytest.raises(ValueError, match="unknown latency-model fields"):
        LatencyModel.from_dict({"latency": 1})
    with pytest.raises(ValueError, match="unknown physics fields"):
        LatencyModel.from_dict({"physics": {"reset": 1}})
    with pytest.raises(ValueError, match="transfer_latency_s"):
        LatencyModel(transfer_latency_s=-1.0)
    with pytest.raises(ValueError, match="not valid JSON"):
        LatencyModel.from_json("{nope")
    with pytest.raises(ValueError, match="shots"):
        LatencyModel().breakdown(0)


def test_fit_refuses_inconsistent_given_parameters():
    with pytest.raises(ValueError, match="below the given host compile"):
        fit_low_level(base=LatencyModel(host_compile_s=0.5))
    with pytest.raises(ValueError, match="rates must be finite"):
        fit_low_level(PAPER_SHOTS, (1.0, 0.0, 1.0, 1.0))


def test_cli_prints_table_and_writes_figure(tmp_path, capsys):
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"host_compile_s": 0.002}))
    assert timing_cli.main(["--out", str(tmp_path), "--params", str(params)]) == 0
    out = capsys.readouterr().out
    assert "220 µs" in out and "restless" in out and "20 Hz" in out
    for n in PAPER_SHOTS:
        assert f"\n  {n:>6} " in out
    png = (tmp_path / "latency_model.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    data = json.loads((tmp_path / "latency_model.json").read_text())
    assert data["model"]["host_compile_s"] == 0.002
    assert data["fit"]["intercept_s"] == pytest.approx(fit_low_level().intercept_s)
    assert timing_cli.main(["--params", str(tmp_path / "missing.json")]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text('{"transfer_latency_s": "fast"}')
    assert timing_cli.main(["--params", str(bad)]) == 2
    assert "transfer_latency_s must be a finite number" in capsys.readouterr().err


def test_cli_measures_the_host_compile(capsys):
    assert timing_cli.main(["--measure-host", "--shots", "1024"]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.strip().startswith("fixed"))
    host_ms = float(line.split("host")[1].split("ms")[0])
    assert 0 < host_ms < 5.0 and "measured here" in line


def test_lean_loop_rates_count_the_zhinst_plans_round_trips():
    from qjax.hardware.zhinst_plan import step_round_trips

    m = LatencyModel()
    rates = timing.lean_loop_rates(m, shots=[128, 1024], round_trips_s=(15e-3, 1e-3))
    n_tr = len(step_round_trips("lean", "waveforms"))
    assert n_tr == 2
    for scheme, reset in timing.RESET_SCHEMES_S.items():
        for rt in (15e-3, 1e-3):
            for n in (128, 1024):
                t = (m.host_compile_s + m.traffic.bytes / m.link_rate_bytes_per_s
                     + n_tr * rt + n * (3 * 120e-9 + 1e-6 + reset + m.shot_overhead_s
                                        + m.result_bytes_per_shot / m.link_rate_bytes_per_s))
                assert rates[scheme][rt][n] == pytest.approx(1.0 / t, rel=1e-12)
    # fewer round trips, faster: the lean plan beats the fitted 8-trip loop at every point
    assert rates["reset 220 us"][15e-3][128] > float(m.rate_hz(128))
