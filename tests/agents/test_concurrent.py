"""Concurrent training runs (:func:`qjax.parallel.train_concurrently`): each run's result is
the one it has alone, bit for bit; a failing or interrupted run stops the others after a
checkpoint, and they resume to the uninterrupted result. The checkpoint interval
(``checkpoint_every_s``): the chunks it skips cost nothing but time on a resume."""

import jax
import numpy as np
import pytest
from reliability.conftest import assert_same_result

from qjax import parallel
from qjax.agents import TrainConfig, train
from qjax.agents import checkpoint as ckpt_mod
from qjax.agents.train import TrainingStopped

# 0.6 s episodes: short runs of two different models (two different compiled programs)
EXACT = TrainConfig(model="hybrid_exact", episode_seconds=0.6, episodes=24, solve_window=3,
                    actor_lr=0.05, critic_lr=0.05)
CLASSICAL = TrainConfig(model="classical", episode_seconds=0.6, episodes=24, solve_window=3)
SEEDS = [0, 1, 2, 3]


@pytest.fixture(scope="module")
def alone():
    return [train(c, SEEDS, progress=False, chunk_episodes=4) for c in (CLASSICAL, EXACT)]


def test_concurrent_runs_equal_each_run_alone(alone):
    jobs = [{"config": c, "seeds": SEEDS, "progress": False, "chunk_episodes": 4}
            for c in (CLASSICAL, EXACT, EXACT)]
    got = parallel.train_concurrently(jobs, workers=2)
    assert_same_result(got[0], alone[0])
    assert_same_result(got[1], alone[1])
    assert_same_result(got[2], alone[1])


def test_one_failing_run_stops_the_others_and_they_resume(tmp_path, monkeypatch, alone):
    real = ckpt_mod.save_chunk
    out_cl, out_ex = tmp_path / "classical", tmp_path / "exact"

    def fail_exact_at_8(out_dir, state, returns, saved):
        real(out_dir, state, returns, saved)
        if str(out_dir).endswith("exact") and int(np.max(state.episode)) == 8:
            raise OSError("disk full (injected)")

    monkeypatch.setattr(ckpt_mod, "save_chunk", fail_exact_at_8)
    jobs = [{"config": CLASSICAL, "seeds": SEEDS, "out_dir": out_cl, "progress": False,
                 "chunk_episodes": 4},
            {"config": EXACT, "seeds": SEEDS, "out_dir": out_ex, "progress": False,
                 "chunk_episodes": 4}]
    with pytest.raises(OSError, match="injected"):  # the cause, not the others' stop
        parallel.train_concurrently(jobs, workers=2)
    monkeypatch.undo()
    status = ckpt_mod.run_status(out_cl)
    assert status is not None and status.episodes_done >= 4
    assert ckpt_mod.run_status(out_ex).episodes_done == 8
    resumed = parallel.train_concurrently([dict(j, resume=True) for j in jobs], workers=2)
    assert_same_result(resumed[0], alone[0])
    assert_same_result(resumed[1], alone[1])


def test_a_set_stop_event_stops_a_run_after_its_checkpoint(tmp_path):
    import threading

    stop = threading.Event()
    stop.set()
    with pytest.raises(TrainingStopped):
        train(EXACT, SEEDS, out_dir=tmp_path / "r", progress=False, chunk_episodes=4,
              stop=stop)
    assert ckpt_mod.run_status(tmp_path / "r").episodes_done == 4
    assert issubclass(TrainingStopped, KeyboardInterrupt)  # CLIs report it as an interrupt


@pytest.mark.parametrize("job, message", [
    ({"seeds": SEEDS}, "lacks config"),
    ({"config": EXACT, "seeds": SEEDS, "stop": None}, "'stop' is set by train_concurrently"),
])
def test_bad_jobs_are_refused(job, message):
    with pytest.raises(ValueError, match=message):
        parallel.train_concurrently([job])


def test_split_run_joins_its_parts_in_seed_order(tmp_path):
    seeds = [3, 1, 4, 0, 2]
    got = parallel.train_split(EXACT, seeds, parts=2, workers=2, progress=False,
                               chunk_episodes=4, out_dir=tmp_path / "split")
    first, second = (train(EXACT, b, progress=False, chunk_episodes=4)
                     for b in ([3, 1, 4], [0, 2]))
    np.testing.assert_array_equal(got.seeds, seeds)
    np.testing.assert_array_equal(got.returns, np.concatenate([first.returns, second.returns]))
    np.testing.assert_array_equal(got.solved_episode,
                                  np.concatenate([first.solved_episode, second.solved_episode]))
    for x, a, b in zip(jax.tree.leaves(got.actor_params), jax.tree.leaves(first.actor_params),
                       jax.tree.leaves(second.actor_params)):
        np.testing.assert_array_equal(x, np.concatenate([a, b]))
    np.testing.assert_array_equal(got.diagnostics.theta, np.concatenate(
        [first.diagnostics.theta, second.diagnostics.theta]))
    assert [ckpt_mod.run_status(tmp_path / "split" / f"part_{k}").complete
            for k in (0, 1)] == [True, True]
    with pytest.raises(ValueError, match=r"parts must be an integer in \[1, 5\], got 6"):
        parallel.train_split(EXACT, seeds, parts=6)


# --------------------------------------------------------- checkpoint interval
def _chunk_steps(out_dir) -> list[int]:
    return sorted(int(p.name) for p in (out_dir / "state").iterdir() if p.name.isdigit())


def test_a_checkpoint_interval_writes_the_last_chunk_and_resumes_to_the_same_result(
        tmp_path, alone):
    # every chunk takes well under an hour: only the last is checkpointed
    got = train(EXACT, SEEDS, out_dir=tmp_path / "r", progress=False, chunk_episodes=4,
                checkpoint_every_s=3600.0)
    assert_same_result(got, alone[1])
    assert _chunk_steps(tmp_path / "r") == [got.episodes_run]
    assert ckpt_mod.run_status(tmp_path / "r").complete
    again = train(EXACT, SEEDS, out_dir=tmp_path / "r", progress=False, chunk_episodes=4,
                  checkpoint_every_s=3600.0, resume=True)
    assert_same_result(again, alone[1])


def test_a_stopped_run_checkpoints_its_chunk_despite_the_interval(tmp_path):
    import threading

    stop = threading.Event()
    stop.set()
    with pytest.raises(TrainingStopped):
        train(EXACT, SEEDS, out_dir=tmp_path / "r", progress=False, chunk_episodes=4,
              stop=stop, checkpoint_every_s=3600.0)
    assert ckpt_mod.run_status(tmp_path / "r").episodes_done == 4


@pytest.mark.parametrize("bad", [-1.0, float("nan"), "30"])
def test_a_bad_checkpoint_interval_is_refused(bad):
    with pytest.raises(ValueError, match="checkpoint_every_s must be"):
        train(EXACT, SEEDS, progress=False, checkpoint_every_s=bad)
