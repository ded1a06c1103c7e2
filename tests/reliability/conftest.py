"""Fault injection: shared tiny runs, file corrupters and a subprocess runner.

Every test here injects one fault (a flipped bit, a cut file, a deleted agent, a crafted
config, a signal, an oversized flag) and asserts one of two outcomes: refused with the
named one-line message, or results bit-identical to an uninterrupted run.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from qjax.agents import TrainConfig, train

ROOT = Path(__file__).resolve().parents[2]

#: A library run where agents solve mid-run (seed 0 at episode 3, seed 2 never: 25-step
#: episodes, a one-episode solve window), so chunk and agent checkpoints both matter.
CFG = TrainConfig(model="hybrid_exact", episode_seconds=0.5, episodes=8, solve_window=1)
SEEDS = [0, 2]
CHUNK = 2

#: The ensemble CLI on the tiny config of tests/experiments/test_ensemble_cli.py (shares
#: its compilation): 5-step episodes, chunks of 2 episodes (checkpoints at 2, 4, 6).
# (a chunk checkpoint after every chunk: these runs' faults hit the checkpoint files)
CLI_TINY = ["--seeds", "2", "--models", "hybrid_exact", "--episodes", "6",
            "--episode-seconds", "0.1", "--chunk", "2", "--no-progress",
            "--checkpoint-every", "0"]


def train_tiny(out_dir=None, *, resume=False):
    return train(CFG, SEEDS, out_dir=out_dir, resume=resume, progress=False,
                 chunk_episodes=CHUNK, compact=False)


@pytest.fixture(scope="session")
def reference(tmp_path_factory):
    """The uninterrupted library run and its directory (never modified: tests copy it)."""
    out = tmp_path_factory.mktemp("reference") / "run"
    return train_tiny(out), out


@pytest.fixture
def run_copy(reference, tmp_path):
    """A fresh copy of the reference run directory to damage."""
    dst = tmp_path / "run"
    shutil.copytree(reference[1], dst)
    return dst


def assert_same_result(a, b):
    """Bit-identical per-seed results: returns, solve episodes and parameters."""
    np.testing.assert_array_equal(a.returns, b.returns)
    np.testing.assert_array_equal(a.solved_episode, b.solved_episode)
    for x, y in zip(jax.tree.leaves((a.actor_params, a.critic_params)),
                    jax.tree.leaves((b.actor_params, b.critic_params))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# ------------------------------------------------------------------------ corrupters

def flip_bit(path: Path) -> None:
    """Flip the lowest bit of the middle byte."""
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


def truncate(path: Path) -> None:
    """Cut the file to half its length."""
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])


def empty(path: Path) -> None:
    """Make the file zero-length."""
    path.write_bytes(b"")


FAULTS = {"bit flip": flip_bit, "truncation": truncate, "zero length": empty}


def file_kinds(d: Path) -> dict[str, Path]:
    """One file of each kind under a checkpoint directory, keyed by its kind (the path with
    orbax's content-hash names replaced by ``*``)."""
    kinds: dict[str, Path] = {}
    for f in sorted(p for p in d.rglob("*") if p.is_file() and p.stat().st_size > 1):
        rel = f.relative_to(d).parts
        kind = "/".join("*" if len(part) == 32 and part.isalnum() else part for part in rel)
        kinds.setdefault(kind, f)
    return kinds


# ------------------------------------------------------------------------ subprocesses

def cli_env(**extra) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), **extra)
    env.pop("XLA_FLAGS", None)
    return env


def run_module(module: str, *args, timeout=300, user: str | None = None, cwd=None,
               **env) -> subprocess.CompletedProcess:
    """``python -m module args`` in a subprocess (optionally as another user, via
    ``setpriv``)."""
    cmd = [sys.executable, "-m", module, *map(str, args)]
    if user is not None:
        cmd = ["setpriv", f"--reuid={user}", f"--regid={user}", "--clear-groups", *cmd]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env=cli_env(**env), cwd=cwd or ROOT, check=False)
