"""The reset-wait sweep (Fig. A1) against the restless chain's exact moments."""

import json
import math

import numpy as np
import pytest

from qjax.hardware import Calibration
from qjax.hardware import reset_sweep as S
from qjax.hardware import restless as R
from qjax.hardware.compile import StepCompiler
from qjax.hardware.emulator import EmulatorBackend
from qjax.quantum.noise import NoiseProfile

VTT = NoiseProfile.vtt_q5()


def expected_fidelity(wait_us, half):
    """Mean and variance of the measured fidelity from the chain's exact moments."""
    cal = Calibration.vtt_q5()
    comp = StepCompiler(cal)
    be = EmulatorBackend(noise=VTT, restless=True)
    be.setup(comp.program(shots=half, reset_wait_us=wait_us))
    model = R.model_from_noise(VTT, (cal.readout_duration_us + wait_us) * 1e-6)
    e0, e1 = model.p1_given_0, model.p0_given_1
    out = []
    start = (1.0, 0.0, 0.0, 0.0)  # after setup
    for b2 in (math.pi / 2, -math.pi / 2):  # prep 1 first, then prep 0
        rho0, rho1, _ = be.final_states(comp.compile(np.array([0.0, b2, 0.0]), 0.0))
        a, b = 1 - rho0[0, 0].real, 1 - rho1[0, 0].real
        z, var_z = R.moments("none", p0=a, p1=b, model=model, shots=half, start=start)
        out.append(((1 - z) / 2, var_z / 4))  # P(read 1) and its variance
        q = a / (1 - model.survival * (b - a))  # the block ends stationary
        start = ((1 - q) * (1 - e0), (1 - q) * e0, q * e1, q * (1 - e1))
    (p1_read, v1), (p0_read, v0) = out
    return 1 - 0.5 * (p0_read + 1 - p1_read), 0.25 * (v0 + v1)


@pytest.mark.parametrize("wait_us", [0.0, 10.0, 30.0, 100.0, 300.0])
def test_point_matches_the_chain_model_within_5_sigma(wait_us):
    shots = 20_000
    pt = S.measure_point(wait_us, shots=shots, seed=int(wait_us) + 1)
    mean, var = expected_fidelity(wait_us, shots // 2)
    assert abs(pt.fidelity - mean) < 5 * math.sqrt(var)
    assert pt.model_fidelity == pytest.approx(mean, abs=1e-3)  # stationary vs exact
    assert pt.fidelity == pytest.approx(1 - 0.5 * (pt.p1_given_0 + pt.p0_given_1))


def test_fidelity_saturates_at_table_a1_less_the_pulses_decoherence():
    short, long_ = (S.measure_point(w, shots=2000) for w in (0.0, 500.0))
    # at 0 µs about half the |1> preparations start excited (s / (1 + s)) and flip back
    s = math.exp(-1.0 / 22.94)
    assert long_.model_fidelity - short.model_fidelity == pytest.approx(
        0.5 * (1 - 0.0295 - 0.0615) * s / (1 + s), abs=0.03)
    # saturated: Table A1's 95.45 %, less what the 360 ns of pulses cost (T1/T2 in them)
    assert 0.94 < long_.model_fidelity < 0.9545


def points(waits, fids):
    return [S.SweepPoint(wait_us=w, shots=40_000, p1_given_0=0.0, p0_given_1=0.0, fidelity=f,
                         fidelity_se=0.001, model_fidelity=f) for w, f in zip(waits, fids)]


def test_choose_reset_wait_is_the_shortest_wait_that_stays_within_tolerance():
    waits = [0, 50, 100, 150, 200, 250, 300, 350, 400]
    fids = [0.70, 0.93, 0.946, 0.950, 0.951, 0.950, 0.949, 0.951, 0.950]
    wait, f_sat = S.choose_reset_wait(points(waits, fids), tolerance=0.005)
    assert f_sat == pytest.approx(np.mean(fids[4:]))  # waits >= 200
    assert wait == 100
    # a dip beyond tolerance later on pushes the choice past it
    fids[6] = 0.940
    assert S.choose_reset_wait(points(waits, fids), tolerance=0.005)[0] == 350
    # order of the points does not matter
    assert S.choose_reset_wait(points(waits[::-1], fids[::-1]), tolerance=0.005)[0] == 350
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="tolerance"):
            S.choose_reset_wait(points(waits, fids), tolerance=bad)
    with pytest.raises(ValueError):
        S.choose_reset_wait(points([0], [0.9]))
    with pytest.raises(ValueError):
        S.measure_point(-1.0)
    with pytest.raises(ValueError):
        S.measure_point(10.0, shots=3)


def test_cli_writes_json_csv_png(tmp_path, capsys):
    rep = S.main(["--waits-us", "0:40:20", "--shots", "2000", "--out", str(tmp_path)])
    for f in ("json", "csv", "png"):
        assert (tmp_path / f"reset_sweep.{f}").stat().st_size > 0
    data = json.loads((tmp_path / "reset_sweep.json").read_text())
    assert [p["wait_us"] for p in data["points"]] == [0.0, 20.0, 40.0]
    assert data["thermal_population"] == 0.0 and data["shots_per_point"] == 2000
    assert data["chosen_reset_wait_us"] == rep["chosen_reset_wait_us"]
    csv = (tmp_path / "reset_sweep.csv").read_text().splitlines()
    assert csv[0].split(",") == list(S.SweepPoint._fields) and len(csv) == 4
    assert "saturated fidelity" in capsys.readouterr().out
    for argv in (["--shots", "3"], ["--waits-us", "5"], ["--waits-us", "10:0:5"],
                 ["--tolerance", "0"], ["--noise", "nope"], ["--waits-us", "-5,10"]):
        with pytest.raises(SystemExit) as e:
            S.main(argv + ["--out", str(tmp_path / "bad")])
        assert e.value.code == 2
    assert not (tmp_path / "bad").exists()


def test_run_accepts_auto_and_refuses_other_words(capsys):
    from qjax.hardware import run

    assert run.parse_args(["--reset-wait-us", "auto"]).reset_wait_us == "auto"
    assert run.parse_args(["--reset-wait-us", "12.5"]).reset_wait_us == 12.5
    for bad in ("soon", "-1"):
        with pytest.raises(SystemExit) as e:
            run.parse_args(["--reset-wait-us", bad])
        assert e.value.code == 2
    assert "'auto'" in capsys.readouterr().err


@pytest.mark.slow
def test_run_reset_wait_auto_uses_the_sweep_choice(tmp_path, capsys):
    from qjax.hardware import run

    rep = run.main(["--reset-wait-us", "auto", "--dry-run", str(tmp_path)])
    assert rep["dry_run"]
    err = capsys.readouterr().err
    auto = S.auto_reset_wait()
    assert f"--reset-wait-us auto: {auto['reset_wait_us']:g} µs" in err
    # Table A1's T1: the excited fraction exp(-wait / T1) is below 1 % at the choice
    assert 100 <= auto["reset_wait_us"] <= 150
