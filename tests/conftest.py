"""Shared test fixtures. Tests mirror qjax/ (tests/env, tests/quantum, ...)."""

import os

# Tests run on the CPU with the default threefry PRNG; keep XLA from grabbing every core
# when pytest-xdist already runs one worker per core.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

import pytest


@pytest.fixture(autouse=True)
def _release_programs_near_the_map_limit():
    """After each test, the trainer's rule for a long-lived process
    (:func:`qjax.agents.train.release_programs`): a worker that runs hundreds of tests
    compiles thousands of programs, each holding memory maps, and would otherwise reach
    the kernel's limit on them and crash."""
    yield
    from qjax.agents.train import RELEASE_MAPS_FRACTION, release_programs

    release_programs(if_over=RELEASE_MAPS_FRACTION)
