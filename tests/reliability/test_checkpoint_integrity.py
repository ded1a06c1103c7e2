"""Corrupt chunk and agent checkpoints: detected before orbax reads them; resume falls back
to the newest intact chunk (bit-identical results) or refuses naming the file; agent
checkpoints are verified and rewritten from the chunk state."""

from __future__ import annotations

import shutil
import warnings

import jax
import numpy as np
import pytest
from reliability.conftest import (
    CFG,
    CHUNK,
    FAULTS,
    SEEDS,
    assert_same_result,
    file_kinds,
    flip_bit,
    train_tiny,
    truncate,
)

from qjax.agents import CheckpointError, init_batch, load_agent, train
from qjax.agents import checkpoint as ckpt


def _steps(run):
    return sorted(int(p.name) for p in (run / "state").iterdir() if p.name.isdigit())


def test_reference_run_has_manifests(reference):
    result, run = reference
    assert _steps(run) == [6, 8]  # max_to_keep=2 of the chunks at 2, 4, 6, 8
    for step in _steps(run):
        assert ckpt.verify_manifest(run / "state" / str(step)) is None
    for s in SEEDS:
        assert ckpt.verify_manifest(ckpt.agent_dir(run, s)) is None
    assert result.solved_episode.tolist() == [3, -1]


def test_every_kind_of_chunk_file_and_every_fault_is_detected(run_copy):
    """Each kind of file of the newest chunk, bit-flipped, truncated or emptied: the
    manifest check names the file, and the resume falls back to the previous chunk with
    a warning; the same fault in both chunks is refused naming the file."""
    step_dir = run_copy / "state" / "8"
    kinds = file_kinds(step_dir)
    # orbax's data and metadata files, the item metadata, commit markers, our manifest
    assert {"arrays/ocdbt.process_0/d/*", "arrays/_METADATA", "arrays/manifest.ocdbt",
            "_CHECKPOINT_METADATA", "meta/metadata", ckpt.MANIFEST} <= set(kinds), kinds
    for kind, path in kinds.items():
        original = path.read_bytes()
        for name, fault in FAULTS.items():
            fault(path)
            problem = ckpt.verify_manifest(step_dir)
            assert problem is not None, (kind, name)
            if kind != ckpt.MANIFEST:
                assert str(path) in problem, (kind, name, problem)
            path.write_bytes(original)
        assert ckpt.verify_manifest(step_dir) is None
    # the newest chunk corrupt: fall back to episode 6 (the step is removed), with a warning
    shutil.copytree(step_dir, run_copy / "keep8")
    flip_bit(kinds["arrays/ocdbt.process_0/d/*"])
    with pytest.warns(ckpt.CheckpointWarning, match="resuming from episode 6"):
        assert ckpt._intact_step(run_copy / "state") == 6
    assert _steps(run_copy) == [6]
    # both chunks corrupt: refused, naming the file, before orbax reads anything
    shutil.copytree(run_copy / "keep8", step_dir)
    for d in (step_dir, run_copy / "state" / "6"):
        truncate(file_kinds(d)["arrays/ocdbt.process_0/d/*"])
    with pytest.raises(CheckpointError, match=r"no intact chunk checkpoint .*ocdbt\.process_0"):
        ckpt.restore_chunk(run_copy, None)


def test_resume_from_corrupt_newest_chunk_is_bit_identical(reference, run_copy):
    """Resume after the newest chunk's data was bit-flipped: the run continues from the
    intact chunk before it and ends exactly where the uninterrupted run did."""
    flip_bit(file_kinds(run_copy / "state" / "8")["arrays/ocdbt.process_0/d/*"])
    with pytest.warns(ckpt.CheckpointWarning, match="unusable"):
        resumed = train_tiny(run_copy, resume=True)
    assert_same_result(resumed, reference[0])


@pytest.mark.parametrize("where", ["chunk boundary", "mid-chunk"])
def test_kill_then_resume_is_bit_identical(reference, tmp_path, monkeypatch, where):
    """A run killed after the orbax save of the chunk at episode 4 committed but before its
    manifest was written (chunk boundary), or after the chunk at episode 4 was computed but
    before any of its checkpoints were written (mid-chunk): ``resume`` gives the
    uninterrupted run's results bit for bit."""
    out = tmp_path / "killed"
    real_manifest, real_chunk = ckpt._write_manifest, ckpt.save_chunk

    def manifest_then_die(d):
        if d.name == "4" and d.parent.name == "state":
            raise KeyboardInterrupt
        real_manifest(d)

    def die_before_chunk_4(out_dir, state, returns, saved):
        if int(np.max(np.asarray(state.episode))) == 4:
            raise KeyboardInterrupt
        real_chunk(out_dir, state, returns, saved)

    if where == "chunk boundary":
        monkeypatch.setattr(ckpt, "_write_manifest", manifest_then_die)
    else:
        monkeypatch.setattr(ckpt, "save_chunk", die_before_chunk_4)
    with pytest.raises(KeyboardInterrupt):
        train_tiny(out)
    monkeypatch.undo()
    assert ckpt.run_status(out).episodes_done == 2
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resumed = train_tiny(out, resume=True)
    if where == "chunk boundary":  # the unfinished step 4 had no manifest: skipped
        assert any("save did not finish" in str(w.message) for w in caught)
    assert_same_result(resumed, reference[0])
    for s in SEEDS:
        ref = load_agent(reference[1], s)
        got = load_agent(out, s)
        for x, y in zip(jax.tree.leaves(ref.actor_params), jax.tree.leaves(got.actor_params)):
            np.testing.assert_array_equal(x, y)


def test_orbax_partial_directories_are_removed_on_resume(reference, run_copy):
    partial = run_copy / "state" / "10.orbax-checkpoint-tmp-1234"
    (partial / "arrays").mkdir(parents=True)
    (partial / "arrays" / "junk").write_bytes(b"\x00" * 10)
    resumed = train_tiny(run_copy, resume=True)
    assert not partial.exists()
    assert_same_result(resumed, reference[0])


def test_deleted_and_corrupt_agents_are_rewritten_from_the_chunk_state(reference, run_copy):
    """``resume`` of a finished run whose agent of seed 0 was deleted and whose agent of
    seed 2 had a bit flipped: both are rewritten, with a warning each, and load with the
    reference parameters bit for bit."""
    shutil.rmtree(ckpt.agent_dir(run_copy, 0))
    flip_bit(file_kinds(ckpt.agent_dir(run_copy, 2) / "params")["ocdbt.process_0/d/*"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resumed = train_tiny(run_copy, resume=True)
    msgs = [str(w.message) for w in caught if issubclass(w.category, ckpt.CheckpointWarning)]
    assert any("seed 0" in m and "missing" in m for m in msgs), msgs
    assert any("seed 2" in m and "checksum" in m for m in msgs), msgs
    assert_same_result(resumed, reference[0])
    for s in SEEDS:
        ref, got = load_agent(reference[1], s), load_agent(run_copy, s)
        assert got.solved_episode == ref.solved_episode and got.config == CFG
        for x, y in zip(jax.tree.leaves((ref.actor_params, ref.critic_params)),
                        jax.tree.leaves((got.actor_params, got.critic_params))):
            np.testing.assert_array_equal(x, y)


def test_every_kind_of_agent_file_and_every_fault_is_refused_by_load_agent(run_copy):
    d = ckpt.agent_dir(run_copy, 0)
    kinds = file_kinds(d)
    assert {"config.json", "meta.json", "params/_METADATA", "params/ocdbt.process_0/d/*",
            ckpt.MANIFEST} <= set(kinds), kinds
    for kind, path in kinds.items():
        original = path.read_bytes()
        for name, fault in FAULTS.items():
            fault(path)
            with pytest.raises(CheckpointError, match="corrupted") as e:
                load_agent(run_copy, 0)
            assert "\n" not in str(e.value), (kind, name)
            if kind != ckpt.MANIFEST:
                assert str(path) in str(e.value), (kind, name)
            path.write_bytes(original)
    assert load_agent(run_copy, 0).seed == 0


def test_a_chunk_that_does_not_fit_the_run_is_refused(run_copy):
    template = init_batch([CFG] * 3, [0, 2, 5])  # three agents, the run has two
    state, _, _ = ckpt.restore_chunk(run_copy, init_batch([CFG] * 2, SEEDS))
    assert int(np.max(np.asarray(state.episode))) == 8
    with pytest.raises(CheckpointError, match="wrong shape"):
        ckpt.restore_chunk(run_copy, template)


@pytest.mark.parametrize("fault", [OSError("host lost (injected)"), KeyboardInterrupt()],
                         ids=["error", "ctrl-c"])
def test_an_error_between_interval_checkpoints_saves_the_newest_chunk(reference, tmp_path,
                                                                     monkeypatch, fault):
    """With chunk checkpoints an hour apart (``checkpoint_every_s``), a run that an error
    or Ctrl-C ends after the chunk at episode 4 has only that chunk on disk (the one
    before was skipped by the interval), and ``resume`` gives the uninterrupted run's
    results bit for bit."""
    import importlib

    train_mod = importlib.import_module("qjax.agents.train")  # (the module, not train)
    real = train_mod._Progress.update

    def fail_at_4(self, done, m, n_solved):
        real(self, done, m, n_solved)
        if done == 4:
            raise fault

    out = tmp_path / "run"
    monkeypatch.setattr(train_mod._Progress, "update", fail_at_4)
    with pytest.raises(type(fault)):
        train(CFG, SEEDS, out_dir=out, progress=False, chunk_episodes=CHUNK, compact=False,
              checkpoint_every_s=3600.0)
    monkeypatch.undo()
    assert _steps(out) == [4]
    assert ckpt.run_status(out).episodes_done == 4
    assert_same_result(train_tiny(out, resume=True), reference[0])
