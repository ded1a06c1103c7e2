"""The transfer-matrix command refuses every out-of-range flag and an unusable ``--out`` in
one line (exit 2) before any training: nothing is trained, nothing is written."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from experiments import transfer_matrix

TINY = ["--seeds", "2", "--episodes", "2", "--episode-seconds", "1", "--frequencies", "50",
        "--shots", "128", "--eval-episodes", "2", "--no-progress"]


def _refused(argv, capsys, out: Path) -> str:
    """Run the command in-process; it must exit 2 with one error line (after argparse's
    usage, for a flag refused at parse time) and train nothing."""
    try:
        rc = transfer_matrix.main(argv + ["--out", str(out)])
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err.strip()
    assert rc == 2
    last = err.splitlines()[-1]
    assert "error: " in last and "Traceback" not in err
    if not err.startswith("usage:"):
        assert "\n" not in err
    assert not (out / "paper" / "train").exists()
    return err


@pytest.mark.parametrize("argv, limit", [
    (["--shots", "1e12"], "2^24"),
    (["--shots", "16777217"], "2^24"),
    (["--shots", "128", "3000000000"], "2^24"),
    (["--seed", "4294967296"], "4294967295"),
    (["--seeds", "4294967297,1"], "4294967295"),
    (["--episodes", "1e12"], "2147483647"),
    (["--train-shots", "1e12"], "16777216"),
    (["--eval-episodes", "1e12"], "2147483647"),
    (["--episode-seconds", "1e9"], "int32"),
    (["--seeds", "100000", "--eval-episodes", "100000000"], "GiB"),
])
def test_limits_refused_before_training(argv, limit, tmp_path, capsys):
    err = _refused(TINY + argv, capsys, tmp_path / "x")
    assert limit in err


@pytest.mark.parametrize("argv, word", [
    (["--seed", "-1"], "4294967295"),
    (["--episode-seconds", "nan"], "finite"),
    (["--episode-seconds", "inf"], "finite"),
])
def test_nonsense_refused_before_training(argv, word, tmp_path, capsys):
    assert word in _refused(TINY + argv, capsys, tmp_path / "x")


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("keep")
    assert "is a file" in _refused(TINY, capsys, f)
    assert f.read_text() == "keep"
    err = _refused(TINY, capsys, f / "sub")
    assert "a part of the path is a file" in err or "(Not a directory)" in err


def test_unwritable_out_is_refused(tmp_path, capsys):
    if os.geteuid() != 0:
        d = tmp_path / "ro"
        d.mkdir()
        d.chmod(0o555)
        try:
            assert "not a writable directory" in _refused(TINY, capsys, d / "out")
        finally:
            d.chmod(0o755)
        return
    # root writes through permission bits; a read-only file system refuses root too
    if not Path("/sys").is_dir():
        pytest.skip("running as root without /sys: no location root cannot write")
    assert "not a writable directory" in _refused(TINY, capsys, Path("/sys/qjax_out"))
