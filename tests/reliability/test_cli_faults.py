"""The ensemble CLI under faults: work never discarded silently, --out checked first,
limits refused up front in one line, Ctrl-C in one line with exit 130, corrupt
checkpoints refused in one line; resumed runs bit-identical to uninterrupted ones."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from reliability.conftest import CLI_TINY, ROOT, cli_env, file_kinds, run_module, truncate

from experiments import ensemble
from qjax.agents import checkpoint as ckpt


def _returns(out: Path) -> dict:
    res = json.loads((out / "results.json").read_text())
    return {m: (v["returns"], v["solved_episode"]) for m, v in res["models"].items()}


def _error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if "error" in line.lower()]


@pytest.fixture(scope="module")
def cli_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli_ref") / "ens"
    assert ensemble.main(CLI_TINY + ["--out", str(out)]) == 0
    return out


def test_interrupted_run_is_never_discarded_silently(cli_reference, tmp_path, monkeypatch,
                                                     capsys):
    out = tmp_path / "ens"
    args = CLI_TINY + ["--out", str(out)]
    real = ckpt.save_chunk

    def save_then_interrupt(out_dir, state, returns, saved):
        real(out_dir, state, returns, saved)
        if int(state.episode.max()) == 4:
            raise KeyboardInterrupt

    monkeypatch.setattr(ckpt, "save_chunk", save_then_interrupt)
    assert ensemble.main(args) == 130
    monkeypatch.undo()
    assert capsys.readouterr().err.strip().splitlines()[-1] == \
        "interrupted at episode 4 (hybrid_exact); rerun with --resume"
    # the same command again: refused, nothing touched
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    assert ensemble.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"error: {(out / 'hybrid_exact').resolve()} holds an interrupted run at "
                   "episode 4 of 6: add --resume, or --overwrite to discard it")
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before
    # --resume finishes it exactly as the uninterrupted run
    assert ensemble.main(args + ["--resume"]) == 0
    assert _returns(out) == _returns(cli_reference)
    # a finished run is not retrained over silently either; --overwrite does it
    assert ensemble.main(args) == 2
    assert "holds a completed run (6 episodes)" in capsys.readouterr().err
    assert ensemble.main(args + ["--overwrite"]) == 0
    assert _returns(out) == _returns(cli_reference)
    # a different run is refused, with the way out named
    assert ensemble.main([a if a != "6" else "8" for a in args]) == 2
    assert "different run" in capsys.readouterr().err


def test_corrupt_checkpoints_are_refused_in_one_line(cli_reference, tmp_path, capsys):
    out = tmp_path / "ens"
    shutil.copytree(cli_reference, out)
    state = out / "hybrid_exact" / "state"
    for step in state.iterdir():  # both kept chunks: no intact one to fall back to
        truncate(file_kinds(step)["arrays/ocdbt.process_0/d/*"])
    assert ensemble.main(CLI_TINY + ["--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: no intact chunk checkpoint"), err
    assert "ocdbt.process_0" in err[0]


@pytest.mark.parametrize("flags, message", [
    (["--shots", "3000000000"], "--shots: must be an integer in [1, 16777216]"),
    (["--episodes", "1e12"], "--episodes: must be an integer in [1, 2147483647]"),
    (["--seeds", "4294967297,1"], "must be an integer in [0, 4294967295]"),
    (["--seeds", "18446744073709551616"], "count must be an integer in [1, 16777216]"),
    (["--seeds", "3,3"], "must be distinct"),
    (["--chunk", "0"], "--chunk: must be an integer in [1, 2147483647]"),
    (["--shard", "-2"], "--shard: must be an integer in [0, inf)"),
    (["--tune", "--seeds", "3", "--models", "classical", "--episodes", "10", "--resume"],
     "it does not take --seeds, --models, --episodes, --resume"),
    (["--resume", "--overwrite"], "give one"),
])
def test_flag_limits_are_refused_at_parse_time(flags, message, capsys):
    with pytest.raises(SystemExit) as e:
        ensemble.parse_args(flags)
    assert e.value.code == 2
    err = _error_lines(capsys.readouterr().err)
    assert len(err) == 1 and message in err[0], err


@pytest.mark.parametrize("flags, message", [
    (["--seeds", "10000000"],
     (r"training 10000000 agents needs an estimated [\d.]+ GiB of memory, this machine has "
     r"[\d.]+ GiB")),
    (["--frequency", "1e9"],
     r"steps per episode .* must be an integer in \[1, 2147483647\], got 10000000000"),
])
def test_run_limits_are_refused_before_any_work(flags, message, tmp_path, capsys):
    out = tmp_path / "ens"
    t0 = time.perf_counter()
    assert ensemble.main(flags + ["--models", "hybrid_exact", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(message, err[0]), err
    assert not any(out.rglob("run.json"))  # nothing trained, nothing written
    assert time.perf_counter() - t0 < 60


def test_file_valued_out_is_refused_before_any_work(tmp_path, capsys):
    target = tmp_path / "a_file"
    target.write_text("keep me")
    for out in (target, target / "sub"):
        assert ensemble.main(CLI_TINY + ["--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: --out {out}"), err
    assert target.read_text() == "keep me"


def test_unwritable_out_is_refused_in_one_line():
    """As an unprivileged user (root writes anywhere), in a directory it cannot write."""
    if os.geteuid() == 0 and shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: cannot drop privileges to test an "
                    "unwritable directory")
    base = Path(tempfile.mkdtemp(dir="/tmp", prefix="qjax_ro_"))
    try:
        base.chmod(0o755)  # readable by everyone, writable by its owner only
        out = base / "ens"
        user = "65534" if os.geteuid() == 0 else None
        if user is None:
            base.chmod(0o555)
        proc = run_module("experiments.ensemble", *CLI_TINY, "--out", out, user=user,
                          HOME=str(base), timeout=300)
        assert proc.returncode == 2, proc.stderr
        err = proc.stderr.strip().splitlines()
        assert err == [f"error: --out {out} is not a writable directory (Permission denied)"]
        assert not out.exists()
    finally:
        base.chmod(0o755)
        shutil.rmtree(base)


def test_sigint_prints_one_line_exits_130_and_resume_is_bit_identical(tmp_path, capsys):
    """Ctrl-C (SIGINT) during training: one line, exit 130; ``--resume`` then gives the
    uninterrupted run's results."""
    args = [a if a != "6" else "30" for a in CLI_TINY]
    out = tmp_path / "ens"
    proc = subprocess.Popen([sys.executable, "-m", "experiments.ensemble", *args, "--out",
                             str(out)], cwd=ROOT, env=cli_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    first = out / "hybrid_exact" / "state" / "2" / ckpt.MANIFEST
    deadline = time.monotonic() + 400
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.exists(), "training did not start"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    m = re.fullmatch(r"interrupted at episode (\d+) \(hybrid_exact\); rerun with --resume",
                     lines[0])
    assert m and 2 <= int(m.group(1)) < 30, lines
    status = ckpt.run_status(out / "hybrid_exact")
    assert status.episodes_done == int(m.group(1)) and not status.complete
    assert ensemble.main(args + ["--out", str(out), "--resume"]) == 0
    ref = tmp_path / "ref"
    assert ensemble.main(args + ["--out", str(ref)]) == 0
    assert _returns(out) == _returns(ref)
    assert not list(out.rglob("*.orbax-checkpoint-tmp*"))


@pytest.mark.slow  # a cold subprocess plus two in-process runs: minutes on a loaded machine
def test_sigkill_mid_run_then_resume_is_bit_identical(tmp_path):
    """``kill -9`` at whatever point training has reached (mid-chunk or mid-save): the
    next ``--resume`` finishes with the uninterrupted run's results."""
    args = [a if a != "6" else "30" for a in CLI_TINY]
    out = tmp_path / "ens"
    proc = subprocess.Popen([sys.executable, "-m", "experiments.ensemble", *args, "--out",
                             str(out)], cwd=ROOT, env=cli_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    first = out / "hybrid_exact" / "state" / "4" / ckpt.MANIFEST
    deadline = time.monotonic() + 400
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.kill()
    proc.wait(timeout=60)
    status = ckpt.run_status(out / "hybrid_exact")
    assert status is not None and not status.complete
    assert ensemble.main(args + ["--out", str(out)]) == 2  # not discarded silently
    assert ensemble.main(args + ["--out", str(out), "--resume"]) == 0
    ref = tmp_path / "ref"
    assert ensemble.main(args + ["--out", str(ref)]) == 0
    assert _returns(out) == _returns(ref)


@pytest.mark.parametrize("module, args", [
    ("experiments.sweep", ["--model", "classical", "--seeds", "2", "--episodes", "2",
                           "--grid", "lr=0.1"]),
    ("experiments.ppo", ["--seeds", "1"]),
])
def test_new_study_clis_refuse_a_file_valued_out_before_any_work(tmp_path, capsys, module,
                                                                  args):
    import importlib

    main = importlib.import_module(module).main
    target = tmp_path / "a_file"
    target.write_text("keep me")
    assert main([*args, "--out", str(target)]) == 2
    assert main([*args, "--out", str(target / "below")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: --out {target} is a file, not a directory",
                   (f"error: --out {target / 'below'} is not a writable directory "
                    "(Not a directory)")]
    assert target.read_text() == "keep me"
