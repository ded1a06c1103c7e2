"""Fault injection on the hardware path: tables that carry NaN, outputs that cannot be
written, calibrations beyond the instruments, garbage versions and goals, and typed or stored
text that must stay data."""

import dataclasses
import json
import math
import os
import time

import numpy as np
import pytest

from qjax.hardware import command_table as ct
from qjax.hardware import make_backend, register_backend
from qjax.hardware.artifacts import check_step, write_dry_run
from qjax.hardware.calibration import Calibration
from qjax.hardware.cli import timing as timing_cli
from qjax.hardware.cli import zhinst as zhinst_cli
from qjax.hardware.compile import StepCompiler
from qjax.hardware.run import main as run_main
from qjax.hardware.zhinst_plan import ZhinstConfig, step_plan


def _ct_step(bad: float, where: str):
    comp = StepCompiler(mode="ct")
    prog = comp.program(shots=16)
    step = comp.compile(np.array([0.1, 0.2, 0.3]), 0.4)
    table = json.loads(json.dumps(step.command_table))
    table["table"][1][where] = {"value": bad}
    return prog, dataclasses.replace(step, command_table=table, command_table_json="")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("where", ["phase0", "phase1", "amplitude0"])
def test_non_finite_table_values_are_refused_everywhere(bad, where, tmp_path):
    prog, step = _ct_step(bad, where)
    with pytest.raises(ValueError, match=f"entry 1 {where}"):
        ct.validate(step.command_table)
    with pytest.raises(ValueError, match=f"entry 1 {where}"):
        check_step(prog, step)
    with pytest.raises(ValueError):
        ct.to_json(step.command_table)  # never "NaN" in the uploaded text
    out = tmp_path / "dry"
    with pytest.raises(ValueError, match=f"entry 1 {where}"):
        write_dry_run(out, prog, step)
    assert not out.exists()  # refused before anything was written
    be = make_backend("emulator", noise="noiseless", seed=0)
    be.setup(prog)
    with pytest.raises(ValueError, match=f"entry 1 {where}"):
        be.execute(step)
    cfg = ZhinstConfig(hdawg="dev8123", uhfqa="dev2456")
    with pytest.raises(ValueError, match=f"entry 1 {where}"):
        step_plan(prog, cfg, step)  # the zhinst plan is never built, nothing uploaded


def test_non_finite_waveform_samples_are_refused_before_writing(tmp_path):
    comp = StepCompiler()
    prog = comp.program(shots=16)
    step = comp.compile(np.array([0.1, 0.2, 0.3]), 0.4)
    i, q = step.waveforms[1]
    bad = dataclasses.replace(step, waveforms={**step.waveforms, 1: (i, np.where(
        np.arange(len(q)) == 7, np.nan, q))})
    out = tmp_path / "dry"
    with pytest.raises(ValueError,
                       match=r"waveform 1: Q samples must be finite, got nan at index \(7,\)"):
        write_dry_run(out, prog, bad)
    assert not out.exists()
    with pytest.raises(ValueError, match="finite"):
        step_plan(prog, ZhinstConfig(hdawg="dev8123", uhfqa="dev2456"), bad)


def test_nan_angles_never_reach_a_table():
    comp = StepCompiler(mode="ct")
    for beta, theta in (([np.nan, 0, 0], 0.1), ([0, 0, 0], np.inf)):
        with pytest.raises(ValueError, match="finite"):
            comp.compile(np.array(beta, float), theta)
    with pytest.raises(ValueError, match="finite"):
        ct.ct_entries([0.5], [np.nan], mode="ct")


# ---- --out --------------------------------------------------------------------------------
def _one_line_exit_2(capsys, argv, *, flag_error: bool = False):
    """Exit 2 with one ``error: ...`` line (a flag refused by argparse: its usage, then the
    one error line), never a traceback."""
    with pytest.raises(SystemExit) as e:
        run_main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and "Traceback" not in "\n".join(err), err
    if flag_error:
        assert err[0].startswith("usage:") and "error: " in err[-1], err
    else:
        assert len(err) == 1 and err[0].startswith("error: "), err
    return err[-1]


def test_out_that_is_a_file_is_refused_before_any_work(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    # the checkpoint does not exist: had anything but the --out check run first, the message
    # would be about the checkpoint
    missing = str(tmp_path / "no_checkpoint")
    line = _one_line_exit_2(capsys, ["--out", str(f), "--checkpoint", missing, "--quiet"])
    assert "is a file, not a directory" in line
    line = _one_line_exit_2(capsys, ["--out", str(f / "sub"), "--checkpoint", missing])
    assert "not a writable directory" in line
    line = _one_line_exit_2(capsys, ["--dry-run", str(f), "--checkpoint", missing])
    assert "is a file" in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only directory")
def test_unwritable_out_is_refused(tmp_path, capsys):
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    try:
        line = _one_line_exit_2(capsys, ["--out", str(d), "--checkpoint", str(tmp_path / "x")])
        assert "not a writable directory" in line
    finally:
        d.chmod(0o700)


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    import jax
    import jax.numpy as jnp

    from qjax.agents import TrainConfig, save_checkpoint
    from qjax.models import make_models

    out = tmp_path_factory.mktemp("ckpt")
    actor, critic = make_models("hybrid_exact")
    save_checkpoint(out, seed=7, config=TrainConfig(model="hybrid_exact", episodes=100),
                    actor_params=actor.init(jax.random.key(0), jnp.zeros((4,))),
                    critic_params=critic.init(jax.random.key(1), jnp.zeros((4,))),
                    solved_episode=-1)
    return out


def test_a_late_failure_keeps_the_rows_already_measured(tiny_checkpoint, tmp_path, capsys,
                                                        monkeypatch):
    from qjax.hardware import loop

    real = loop.make_backend
    setups = []

    def failing(name, **kwargs):
        be = real(name, **kwargs)
        setup = be.setup

        def second_setup_fails(program):
            setups.append(program.shots)
            if len(setups) == 2:
                raise OSError("instrument lost at the second shot count")
            setup(program)

        be.setup = second_setup_fails
        return be

    monkeypatch.setattr(loop, "make_backend", failing)
    out = tmp_path / "out"
    line = _one_line_exit_2(capsys, ["--checkpoint", str(tiny_checkpoint), "--seed", "7",
                                     "--shots", "8", "16", "--episodes", "1", "--out", str(out),
                                     "--quiet"])
    assert "instrument lost" in line
    report = json.loads((out / "hardware_waveforms.json").read_text())
    assert report["complete"] is False
    assert [(r["backend"], r["shots"]) for r in report["rows"]] == [("emulator", 8)]


# ---- limits --------------------------------------------------------------------------------
@pytest.mark.parametrize(("field", "value", "says"), [
    ("pulse_duration_ns", 1e9, "waveform memory"),
    ("sample_rate_hz", 1e30, "2.4e+09"),
    ("readout_sample_rate_hz", 1e12, "UHFQA"),
    ("readout_duration_us", 1e6, "4096"),
    ("reset_wait_us", 1e12, "playZero"),
    ("pulse_duration_ns", math.nan, "finite"),
])
def test_calibration_beyond_the_instruments_names_the_field(field, value, says, tmp_path,
                                                            capsys):
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=field) as e:
        Calibration.vtt_q5(**{field: value})
    assert says in str(e.value)
    assert time.perf_counter() - t0 < 1.0  # refused from the numbers, nothing allocated
    path = tmp_path / "cal.json"
    path.write_text(json.dumps({field: value}))
    line = _one_line_exit_2(capsys, ["--calibration", str(path), "--dry-run",
                                     str(tmp_path / "dry")])
    assert field in line


def test_calibration_at_the_limits_is_accepted():
    cal = Calibration.vtt_q5(sample_rate_hz=2.4e9, readout_duration_us=2.0)
    assert cal.pulse_samples == 288 and cal.integration_samples == 3600


def test_garbage_header_version_is_refused(capsys):
    line = _one_line_exit_2(capsys, ["--header-version", "garbage"], flag_error=True)
    assert "--header-version" in line
    with pytest.raises(ValueError, match="header version"):
        StepCompiler(header_version="garbage")
    assert zhinst_cli.main(["--plan", "--header-version", "x; rm -rf /"]) == 2
    assert "header version" in capsys.readouterr().err


@pytest.mark.parametrize("goals", [["0"], ["-5"], ["nan"], ["20", "inf"]])
def test_timing_goals_must_be_positive(goals, capsys):
    assert timing_cli.main(["--goals-hz", *goals]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "goals" in err[0]


# ---- text stays data ------------------------------------------------------------------------
def test_yaml_calibration_cannot_run_code(tmp_path, capsys):
    marker = tmp_path / "owned"
    path = tmp_path / "cal.yaml"
    path.write_text(f'!!python/object/apply:os.system ["echo owned > {marker}"]\n')
    line = _one_line_exit_2(capsys, ["--calibration", str(path), "--dry-run",
                                     str(tmp_path / "dry")])
    assert "YAML" in line and not marker.exists()
    path.write_text(f'pulse_duration_ns: !!python/object/apply:os.system ["echo x > {marker}"]\n')
    with pytest.raises(ValueError, match="YAML"):
        Calibration.load(path)
    assert not marker.exists()


def test_backend_opt_text_never_becomes_code(tmp_path, capsys):
    marker = tmp_path / "owned"
    line = _one_line_exit_2(capsys, ["--backend", "zhinst", "--backend-opt",
                                     'zhinst.session_factory="subprocess:run"'],
                            flag_error=True)
    assert "takes code" in line
    # values are JSON data: a string that looks like code reaches the backend as a string
    # and is refused by its explicit table of noise presets
    payload = f"__import__('os').system('echo owned > {marker}')"
    line = _one_line_exit_2(capsys, ["--backend-opt", f"noise={json.dumps(payload)}",
                                     "--out", str(tmp_path / "o"), "--episodes", "1",
                                     "--checkpoint", str(tmp_path / "none")])
    assert not marker.exists()
    with pytest.raises(ValueError, match="fake backend"):
        make_backend("iqm", fake="IQMProvider")  # only the explicit table of fakes


def test_register_backend_takes_names_not_code():
    for module, cls in (("os; import subprocess", "X"), ("qjax.hardware.emulator", "a.b"),
                        ("__import__('os')", "X")):
        with pytest.raises(ValueError, match="backend"):
            register_backend("bad", module, cls)
