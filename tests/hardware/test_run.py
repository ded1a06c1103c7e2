"""The closed loop: emulated QPU vs the analytic noisy simulator, the CLI, the dry run."""

import dataclasses
import json

import jax
import numpy as np
import pytest
from scipy import stats

from qjax.hardware import make_backend
from qjax.hardware.command_table import validate
from qjax.hardware.compile import StepCompiler
from qjax.hardware.loop import CartPole, HybridPolicy, run_episode
from qjax.hardware.run import main
from qjax.hardware.seqc import compile_hdawg, compile_uhfqa


def _scores(backend_name, *, episodes, shots, theta, seed):
    plant = CartPole.at(50.0)
    comp = StepCompiler()
    be = make_backend(backend_name, noise="vtt_q5", seed=seed)
    be.setup(comp.program(shots=shots))
    # a bang-bang policy on <Z> (push right iff <Z> > 0): its score depends on the shots
    pol = HybridPolicy(theta=theta, head=lambda z: np.array([0.0, z]), source={})
    return np.array([run_episode(policy=pol, compiler=comp, backend=be, plant=plant,
                                 key=jax.random.key(e))["score"] for e in range(episodes)])


def test_emulated_loop_and_analytic_simulator_give_the_same_score_distribution():
    # Same 40 initial states, independent shot noise. Tolerance: two-sided Mann-Whitney and
    # Kolmogorov-Smirnov p-values above 1e-3, and means within 5 standard errors.
    emu = _scores("emulator", episodes=40, shots=16, theta=2.5, seed=1)
    ana = _scores("analytic", episodes=40, shots=16, theta=2.5, seed=2)
    assert emu.std() > 5 and ana.std() > 5  # a non-degenerate distribution
    assert stats.mannwhitneyu(emu, ana).pvalue > 1e-3
    assert stats.ks_2samp(emu, ana).pvalue > 1e-3
    se = np.sqrt(emu.var(ddof=1) / len(emu) + ana.var(ddof=1) / len(ana))
    assert abs(emu.mean() - ana.mean()) < 5 * se


def test_cli_writes_table_json_and_figure(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "run"
    report = main(["--checkpoint", str(tiny_checkpoint), "--seed", "7", "--shots", "8", "32",
                   "--episodes", "2", "--backend", "emulator", "analytic", "--out", str(out),
                   "--quiet", "--mode", "ct"])
    text = capsys.readouterr().out
    assert "device it/s" in text and "emulator / analytic" in text
    data = json.loads((out / "hardware_ct.json").read_text())
    assert (out / "hardware_ct.png").stat().st_size > 10_000
    rows = data["rows"]
    assert [(r["backend"], r["shots"]) for r in rows] == [
        ("emulator", 8), ("emulator", 32), ("analytic", 8), ("analytic", 32)]
    for r in rows:
        # device time: shots x (3 x 120 ns + 1 us + 220 us)
        assert r["device_s"] == pytest.approx(r["shots"] * (3 * 120e-9 + 1e-6 + 220e-6))
        assert r["host_it_s"] > r["device_it_s"] and len(r["scores"]) == 2
    assert report["agent"]["seed"] == 7 and report["greedy"]


def test_dry_run_artifacts_are_valid(tiny_checkpoint, tmp_path):
    d = tmp_path / "dry"
    main(["--dry-run", str(d), "--shots", "256", "--checkpoint", str(tiny_checkpoint),
          "--seed", "7"])
    compile_hdawg((d / "hdawg.seqc").read_text())
    compile_uhfqa((d / "uhfqa.seqc").read_text())
    validate(json.loads((d / "command_table.json").read_text()))
    for k in range(3):
        w = np.load(d / f"waveform_{k}.npy")
        assert w.shape == (288, 2) and np.max(np.abs(w)) <= 1
        np.testing.assert_allclose(np.loadtxt(d / f"waveform_{k}.csv", delimiter=",",
                                              skiprows=1), w, atol=1e-8)
    meta = json.loads((d / "step.json").read_text())
    assert meta["shots"] == 256 and len(meta["pulses_angle_phase_rad"]) == 3


def test_cli_rejects_bad_flags(capsys):
    for argv in (["--shots", "0"], ["--episodes", "0"], ["--reset-wait-us", "-1"],
                 ["--backend", "nope"], ["--host", "lab"], ["--hdawg", "dev8123"],
                 ["--iqm-url", "https://x"], ["--backend", "emulator", "emulator"],
                 ["--backend-opt", "novalue"], ["--backend", "analytic", "--restless"],
                 ["--backend", "iqm", "--levels", "3"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2, argv
        assert "error:" in capsys.readouterr().err


_MADE: list = []  # the _Recorder backends of the current test


def test_bad_checkpoint_exits_2_before_any_backend_is_made(tmp_path, capsys, recorder):
    with pytest.raises(SystemExit) as e:
        main(["--checkpoint", str(tmp_path / "nothing"), "--backend", "zhinst", "--hdawg",
              "dev8123", "--uhfqa", "dev2456", "--quiet"])
    assert e.value.code == 2 and "error: " in capsys.readouterr().err
    assert recorder == []  # no instrument was touched


def test_bad_calibration_files_exit_2(tmp_path, capsys):
    for i, text in enumerate(['{"pi_amplitude": "half"}', '{"pi_amplitude": 1.5}', "{nope",
                              '{"t1": 3}']):
        path = tmp_path / f"cal{i}.json"
        path.write_text(text)
        with pytest.raises(SystemExit) as e:
            main(["--calibration", str(path), "--dry-run", str(tmp_path / "dry")])
        assert e.value.code == 2
        assert "error: " in capsys.readouterr().err
    assert not (tmp_path / "dry").exists()


def test_reset_wait_comes_from_the_calibration_unless_given(tmp_path):
    cal = tmp_path / "cal.yaml"
    cal.write_text("reset_wait_us: 398.0\n")
    main(["--calibration", str(cal), "--dry-run", str(tmp_path / "a"), "--shots", "4"])
    assert json.loads((tmp_path / "a" / "step.json").read_text())["reset_wait_us"] == 398.0
    main(["--calibration", str(cal), "--dry-run", str(tmp_path / "b"), "--shots", "4",
          "--reset-wait-us", "5"])
    assert json.loads((tmp_path / "b" / "step.json").read_text())["reset_wait_us"] == 5.0
    assert "playZero(RESET_LEN)" in (tmp_path / "b" / "hdawg.seqc").read_text()


class _Recorder:
    """A stand-in backend that records what the CLI hands it (AnalyticBackend's counts)."""

    def __init__(self, name, fail_at=None, **kwargs):
        self.name, self.kwargs, self.fail_at = name, kwargs, fail_at
        self.inner = make_backend("analytic", noise="vtt_q5", seed=0)
        self.programs, self.steps, self.closed = [], 0, 0
        _MADE.append(self)

    def setup(self, program):
        self.programs.append(program)
        self.inner.setup(program)

    def execute(self, step):
        from qjax.hardware.zhinst_backend import ZhinstUploadError

        assert step.command_table["header"]["version"] == self.programs[-1].ct_header_version
        self.steps += 1
        if self.steps == self.fail_at:
            raise ZhinstUploadError("dev8123 rejected the command table (status 0)")
        res = self.inner.execute(step)
        if self.name == "iqm":  # what IQMBackend reports: the modelled VTT Q5 stack time
            from qjax.hardware.timing import iqm_stack_s, program_model

            stack = float(iqm_stack_s(res.shots, program_model(self.programs[-1])))
            res = dataclasses.replace(res, info={**res.info, "iqm_stack_model_s": stack})
        return res

    def close(self):
        self.closed += 1


@pytest.fixture
def recorder(monkeypatch):
    import qjax.hardware.loop as run_mod

    _MADE.clear()
    real = run_mod.make_backend

    def fake(name, **kwargs):
        return _Recorder(name, **kwargs) if name in ("zhinst", "iqm") else real(name, **kwargs)

    monkeypatch.setattr(run_mod, "make_backend", fake)
    return _MADE


def test_an_argument_a_backend_does_not_take_exits_2_before_any_training(capsys, tmp_path,
                                                                           monkeypatch):
    monkeypatch.setenv("QJAX_CACHE_DIR", str(tmp_path / "cache"))  # no cached agent
    with pytest.raises(SystemExit) as e:
        main(["--backend-opt", "bogus=1", "--episodes", "1", "--shots", "8", "--quiet"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "error: backend 'emulator' does not take" in err and "bogus" in err
    assert not (tmp_path / "cache").exists()  # the backends fail before an agent is trained


def test_zhinst_and_iqm_flags_reach_the_backends(tiny_checkpoint, tmp_path, recorder):
    main(["--checkpoint", str(tiny_checkpoint), "--seed", "7", "--shots", "8", "16",
          "--episodes", "1", "--backend", "zhinst", "iqm", "--host", "10.0.0.5", "--port",
          "8005", "--hdawg", "DEV8123", "--uhfqa", "dev2456", "--iqm-url", "https://iqm.example",
          "--header-version", "1.2.0", "--backend-opt", "zhinst.interface=1GbE",
          "--backend-opt", "zhinst.outputs_on=false", "--backend-opt", "iqm.circuit=gates",
          "--out", str(tmp_path), "--quiet"])
    zh, iqm = recorder
    assert zh.name == "zhinst" and zh.kwargs == {
        "host": "10.0.0.5", "port": 8005, "hdawg": "DEV8123", "uhfqa": "dev2456",
        "interface": "1GbE", "outputs_on": False}
    assert iqm.name == "iqm" and iqm.kwargs == {"seed": 0, "url": "https://iqm.example",
                                                "circuit": "gates"}
    for be in (zh, iqm):
        # one backend object for the sweep: set up per shot count, closed once, at the end
        assert [p.shots for p in be.programs] == [8, 16] and be.closed == 1
        assert {p.ct_header_version for p in be.programs} == {"1.2.0"}
    # the flags build a valid ZhinstConfig (serials lower-cased)
    from qjax.hardware.zhinst_backend import ZhinstConfig

    kw = {k: v for k, v in zh.kwargs.items() if k != "interface"}
    assert ZhinstConfig(**kw, interface="1GbE").hdawg == "dev8123"


def test_multi_backend_run_prints_rates_and_the_table2_ratio(tiny_checkpoint, tmp_path,
                                                             recorder, capsys):
    from qjax.hardware.timing import LatencyModel

    report = main(["--checkpoint", str(tiny_checkpoint), "--seed", "7", "--shots", "128",
                   "--episodes", "1", "--backend", "emulator", "iqm", "--out", str(tmp_path),
                   "--quiet"])
    text = capsys.readouterr().out
    assert "ratio = emulator / iqm" in text
    emu, iqm = report["rows"]
    # the default program is Table 2's (waveform mode, 220 µs reset): the model is the fit
    assert emu["model_low_level_it_s"] == pytest.approx(float(LatencyModel().rate_hz(128)))
    model_ratio = emu["model_low_level_it_s"] / iqm["model_iqm_stack_it_s"]
    assert 40 < model_ratio < 50  # Table 2: 6.23 / 0.144 = 43.3
    line = next(ln for ln in text.splitlines() if ln.lstrip().startswith("128 |"))
    assert f"{emu['loop_it_s'] / iqm['loop_it_s']:.1f}x" in line
    assert f"{model_ratio:.1f}x" in line and "43.3x" in line


def test_unreachable_zhinst_exits_2_naming_host_and_port(tiny_checkpoint, tmp_path, capsys,
                                                         monkeypatch, closed_port):
    import qjax.hardware.loop as run_mod

    closed = []
    real = run_mod.make_backend

    def tracking(name, **kwargs):
        be = real(name, **kwargs)
        close = be.close
        be.close = lambda: (closed.append(name), close())[1]
        return be

    monkeypatch.setattr(run_mod, "make_backend", tracking)
    port = closed_port
    with pytest.raises(SystemExit) as e:
        main(["--checkpoint", str(tiny_checkpoint), "--seed", "7", "--shots", "8",
              "--episodes", "1", "--backend", "emulator", "zhinst", "--host", "127.0.0.1",
              "--port", str(port), "--hdawg", "dev8123", "--uhfqa", "dev2456",
              "--out", str(tmp_path / "out")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1].startswith("error: ")
    assert f"127.0.0.1:{port}" in err and "Traceback" not in err
    assert "episode" not in err  # it fails at the start: no episode ran on the emulator first
    assert sorted(closed) == ["emulator", "zhinst"]
    assert not list((tmp_path / "out").iterdir())  # checked writable, nothing written


def test_backend_error_mid_run_stops_the_loop_and_exits_2(tiny_checkpoint, tmp_path, capsys,
                                                          monkeypatch):
    import qjax.hardware.loop as run_mod

    _MADE.clear()
    made = _MADE

    def failing(name, **kwargs):
        return _Recorder(name, fail_at=3, **kwargs)

    monkeypatch.setattr(run_mod, "make_backend", failing)
    with pytest.raises(SystemExit) as e:
        main(["--checkpoint", str(tiny_checkpoint), "--seed", "7", "--shots", "8", "16",
              "--episodes", "2", "--backend", "zhinst", "--hdawg", "dev8123", "--uhfqa",
              "dev2456", "--out", str(tmp_path / "out"), "--quiet"])
    assert e.value.code == 2
    assert "error: dev8123 rejected the command table" in capsys.readouterr().err
    (be,) = made
    assert be.steps == 3 and be.closed == 1 and len(be.programs) == 1  # no later shot count
    assert not list((tmp_path / "out").iterdir())  # checked writable, nothing written


@pytest.mark.slow
def test_bare_command_trains_caches_and_balances_at_1024_shots(tmp_path, monkeypatch):
    """The bare command on a fresh machine: trains the small agent once, caches it, and the
    trained agent balances the full 500 steps at 1024 shots on the emulated VTT Q5."""
    monkeypatch.setenv("QJAX_CACHE_DIR", str(tmp_path / "cache"))
    report = main(["--shots", "1024", "--episodes", "3", "--out", str(tmp_path / "out"),
                   "--quiet"])
    assert (tmp_path / "cache" / "hardware_agent" / "hardware_agent.json").is_file()
    assert report["rows"][0]["score_mean"] >= 450
    again = main(["--shots", "1024", "--episodes", "1", "--out", str(tmp_path / "out2"),
                  "--quiet"])
    assert again["agent"].get("cached") is True


def test_realtime_table_reports_the_highest_frequency_that_balances_in_time():
    from qjax.hardware.cli.run_report import format_realtime

    def row(shots, f, scores, misses):
        steps = round(10 * f)
        return {"backend": "emulator", "shots": shots, "frequency_hz": f, "max_steps": steps,
                "score_mean": float(np.mean(scores)), "score_std": float(np.std(scores)),
                "deadline_misses": misses, "steps": sum(scores)}

    rows = [row(128, 20.0, [200, 200], [0, 0]), row(128, 50.0, [500, 480], [0, 4]),
            row(128, 100.0, [1000, 1000], [0, 300]),  # balances, but late: not in time
            row(1024, 50.0, [100, 80], [0, 0])]  # in time, but falls
    text = format_realtime(rows)
    assert text.splitlines()[-1].endswith("emulator 128 shots: 50 Hz; emulator 1024 shots: none")


def test_cli_realtime_sweeps_frequencies_and_draws_score_against_f(tiny_checkpoint, tmp_path,
                                                                    capsys):
    out = tmp_path / "rt"
    report = main(["--checkpoint", str(tiny_checkpoint), "--seed", "7", "--realtime",
                   "--shots", "8", "--frequency", "50", "100", "--episodes", "1",
                   "--out", str(out), "--quiet"])
    text = capsys.readouterr().out
    assert "highest control frequency at which the agent balances in time" in text
    rows = report["rows"]
    assert [(r["shots"], r["frequency_hz"], r["max_steps"]) for r in rows] == [
        (8, 50.0, 500), (8, 100.0, 1000)]
    for r in rows:  # paced: no step faster than the period
        assert r["loop_it_s"] > 0 and len(r["deadline_misses"]) == 1
        assert r["wall_s"] >= r["steps"] / r["frequency_hz"] * 0.99
    assert (out / "hardware_waveforms_realtime_frequency.png").stat().st_size > 10_000
    assert json.loads((out / "hardware_waveforms_realtime.json").read_text())["complete"]
