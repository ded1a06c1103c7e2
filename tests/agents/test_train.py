"""Vmapped training: freezing, reproducibility, batch independence, resume, learning,
parameter-shift gradients of the actor loss, and bad input."""

import functools
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qjax.agents import (
    CheckpointError,
    TrainConfig,
    actor_loss,
    hparams_of,
    load_agent,
    make_agent_fns,
    seed_key,
    train,
)
from qjax.agents import checkpoint as ckpt_mod
from qjax.models import HybridActor, PQCConfig

# 0.6 s episodes at 50 Hz: 30 steps, so solving (3 perfect episodes in a row) happens fast
TINY = TrainConfig(model="hybrid_exact", episode_seconds=0.6, episodes=32, solve_window=3,
                   actor_lr=0.05, critic_lr=0.05)
SEEDS = [0, 1, 5, 6, 7]


def _trees_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(x, y, equal_nan=np.issubdtype(x.dtype, np.inexact))
        for x, y in ((np.asarray(x), np.asarray(y)) for x, y in zip(la, lb)))


@pytest.fixture(scope="module")
def tiny_run():
    return train(TINY, SEEDS, progress=False, chunk_episodes=4)


def test_solved_agent_is_frozen():
    init_state, episode_step = make_agent_fns(TINY)
    state = init_state(seed_key(0), hparams_of(TINY))
    step = jax.jit(episode_step)
    moved, _ = step(state)
    assert not _trees_equal(moved.actor_params, state.actor_params)
    assert not _trees_equal(moved.critic_params, state.critic_params)
    frozen = state.replace(solved_episode=jnp.asarray(7, jnp.int32))
    after, metrics = step(frozen)
    for _ in range(3):
        after, metrics = step(after)
    assert _trees_equal(after.actor_params, frozen.actor_params)
    assert _trees_equal(after.critic_params, frozen.critic_params)
    assert _trees_equal(after.actor_opt, frozen.actor_opt)
    assert int(after.solved_episode) == 7 and bool(metrics.solved)
    assert int(after.episode) == 4  # it still plays


def test_solve_criterion_and_saved_params(tiny_run, tmp_path):
    r = tiny_run
    assert r.returns.shape == (len(SEEDS), TINY.episodes)
    for i, se in enumerate(r.solved_episode):
        row = r.returns[i]
        if se >= 0:
            # the window ending at the solve episode is all perfect, earlier windows not
            assert np.all(row[se - 3:se] == TINY.max_steps)
            for e in range(3, se):
                assert not np.all(row[e - 3:e] == TINY.max_steps)
            assert np.all(np.isnan(row[se:]))
        else:
            assert not np.isnan(row[r.episodes_run - 1])
    assert (r.solved_episode >= 0).sum() >= 2  # several tiny agents solve, at different times
    assert len(set(r.solved_episode.tolist())) >= 3


def test_reproducible_and_batch_independent(tiny_run):
    again = train(TINY, SEEDS, progress=False, chunk_episodes=4)
    np.testing.assert_array_equal(again.returns, tiny_run.returns)
    assert _trees_equal(again.actor_params, tiny_run.actor_params)
    # a seed trained alone (other chunking, no compaction) gives the same curve
    alone = train(TINY, [SEEDS[2]], progress=False, chunk_episodes=4, compact=False)
    n = alone.episodes_run
    np.testing.assert_array_equal(alone.returns[0, :n], tiny_run.returns[2, :n])
    assert alone.solved_episode[0] == tiny_run.solved_episode[2]
    # seeds differ
    assert not np.array_equal(tiny_run.returns[0, :5], tiny_run.returns[1, :5])


@pytest.mark.parametrize("model,ansatz", [("hybrid_exact", "paper"), ("hybrid_ps", "paper"),
                                          ("hybrid_exact", "skolik:2")])
def test_compaction_does_not_change_results(model, ansatz, monkeypatch):
    """Continuing on a shrinking batch of only the unsolved agents (several halvings,
    agents solving between them) gives every agent its own uncompacted result, bit for
    bit: episodes, solve episodes and parameters; also with a spare thread, on which each
    next halving's program compiles ahead (compaction then runs those programs)."""
    seeds = list(range(32, 48))  # (a set where solve episodes are varied: a precondition)
    cfg = TINY.replace(episode_seconds=0.3, model=model, ansatz=ansatz)  # 15 steps
    full = train(cfg, seeds, progress=False, chunk_episodes=2, compact=False)
    small = train(cfg, seeds, progress=False, chunk_episodes=2, compact=2)  # to 2 agents
    se = full.solved_episode
    assert (se >= 0).sum() >= 8 and len(set(se[se >= 0].tolist())) >= 4, se  # compacts
    train_mod = sys.modules["qjax.agents.train"]
    pool, ran, ahead = train_mod._compile_pool(), [], []
    run_chunk = train_mod._run_chunk

    class Recording:
        def submit(self, fn, m, like):
            ahead.append(jax.tree.leaves(like)[0].shape[0])
            return pool.submit(fn, m, like)

    def recorded(chunk, state, members, size, n):
        ran.append(size)
        return run_chunk(chunk, state, members, size, n)

    monkeypatch.setattr(train_mod, "_compile_pool", Recording)
    monkeypatch.setattr(train_mod, "_run_chunk", recorded)
    spare = train(cfg, seeds, progress=False, chunk_episodes=2, compact=2,
                  rollout_threads=2)
    assert len(set(ran)) >= 2 and set(ran) - {ran[0]} <= set(ahead), (ran, ahead)
    for run in (small, spare):
        np.testing.assert_array_equal(run.returns, full.returns)
        np.testing.assert_array_equal(run.solved_episode, full.solved_episode)
        assert _trees_equal((run.actor_params, run.critic_params),
                            (full.actor_params, full.critic_params))
    # distinct seeds end with distinct parameters
    rows = np.concatenate([np.asarray(x).reshape(len(seeds), -1)
                           for x in jax.tree.leaves(small.actor_params)], axis=1)
    assert len({r.tobytes() for r in rows}) == len(seeds)


def test_sharded_state_trains_the_same(tiny_run):
    """The batched state placed on a sharding of the seed axis (leading on every leaf)."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(jax.devices()[:1]), ("agents",))
    sharding = NamedSharding(mesh, PartitionSpec("agents"))
    r = train(TINY, SEEDS, progress=False, chunk_episodes=4, sharding=sharding)
    np.testing.assert_array_equal(r.solved_episode, tiny_run.solved_episode)
    np.testing.assert_array_equal(r.returns, tiny_run.returns)


def test_resume_equals_uninterrupted(tmp_path, monkeypatch, tiny_run):
    out = tmp_path / "run"
    real_save = ckpt_mod.save_chunk
    calls = {"n": 0}

    def interrupting_save(*a, **k):
        real_save(*a, **k)
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # "killed" right after the 2nd chunk checkpoint

    monkeypatch.setattr(ckpt_mod, "save_chunk", interrupting_save)
    with pytest.raises(KeyboardInterrupt):
        train(TINY, SEEDS, out_dir=out, progress=False, chunk_episodes=4)
    monkeypatch.setattr(ckpt_mod, "save_chunk", real_save)
    resumed = train(TINY, SEEDS, out_dir=out, resume=True, progress=False,
                    chunk_episodes=4)
    np.testing.assert_array_equal(resumed.returns, tiny_run.returns)
    np.testing.assert_array_equal(resumed.solved_episode, tiny_run.solved_episode)
    assert _trees_equal(resumed.actor_params, tiny_run.actor_params)
    assert _trees_equal(resumed.critic_params, tiny_run.critic_params)
    # every agent has a checkpoint with its solve episode and (frozen) parameters
    for i, s in enumerate(SEEDS):
        ck = load_agent(out, s)
        assert ck.solved_episode == tiny_run.solved_episode[i] and ck.config == TINY
        assert _trees_equal(ck.actor_params,
                            jax.tree.map(lambda x, i=i: x[i], tiny_run.actor_params))


def test_resume_on_a_fresh_dir_starts_the_run(tmp_path, tiny_run):
    """--resume with nothing to resume from trains from scratch and records the run, so a
    later --resume of the same run is accepted (and reproduces it)."""
    out = tmp_path / "fresh"
    first = train(TINY, SEEDS, out_dir=out, resume=True, progress=False, chunk_episodes=4)
    assert (out / "run.json").exists()
    np.testing.assert_array_equal(first.returns, tiny_run.returns)
    again = train(TINY, SEEDS, out_dir=out, resume=True, progress=False, chunk_episodes=4)
    np.testing.assert_array_equal(again.solved_episode, tiny_run.solved_episode)


def test_different_run_in_out_dir_is_refused(tmp_path):
    out = tmp_path / "run"
    short = TINY.replace(episodes=4)
    train(short, [0, 1], out_dir=out, progress=False, chunk_episodes=4)
    with pytest.raises(CheckpointError, match="different run"):
        train(short.replace(actor_lr=0.01), [0, 1], out_dir=out, progress=False)
    with pytest.raises(CheckpointError, match="seeds"):
        train(short, [0, 1, 2], out_dir=out, progress=False)
    # a corrupted chunk checkpoint is refused on resume, with a clear message
    state_dir = out / "state"
    for f in state_dir.rglob("*"):
        if f.is_file() and "arrays" in str(f):
            f.write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="no intact chunk checkpoint"):
        train(short, [0, 1], out_dir=out, resume=True, progress=False)
    (out / "run.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="corrupted"):
        train(short, [0, 1], out_dir=out, progress=False)


def test_bad_input():  # (config fields: tests/agents/test_config.py)
    for seeds in ([], [-1], [0, 0], [1.5], [2**32], [2**64]):
        with pytest.raises(ValueError):
            train(TINY, seeds, progress=False)
    with pytest.raises(ValueError, match="chunk_episodes"):
        train(TINY, [0], progress=False, chunk_episodes=0)
    for threads in (0, -1, 1.5, "2", True):
        with pytest.raises(ValueError, match="rollout_threads"):
            train(TINY, [0], progress=False, rollout_threads=threads)


def test_it_learns():
    """A small hybrid batch goes from random balancing (~20 steps) to long episodes
    (the first 3 episodes: some agents learn within 5)."""
    cfg = TrainConfig(model="hybrid_exact", episodes=60, actor_lr=0.05, critic_lr=0.05,
                      normalize_returns=True)
    r = train(cfg, list(range(8)), progress=False, chunk_episodes=30)
    first = np.nanmean(r.filled_returns()[:, :3])
    last = np.nanmean(r.filled_returns()[:, -10:])
    assert first < 40
    assert last > 150, (first, last)


def test_parameter_shift_gradient_of_actor_loss_matches_exact():
    """jax.grad of the whole hybrid actor loss with N-shot PQCs (parameter-shift backward)
    against the exact gradient, within 5 standard errors estimated from repeated keys.

    Paired comparison: for each key the reference uses the *same* N-shot forward values
    but the exact derivative d<Z>/dθ (straight-through), so the only difference is the
    parameter-shift estimator, which must be unbiased. (Against a fully exact forward pass
    the loss's nonlinearity -- ReLU gating, log-softmax -- makes any finite-shot gradient
    biased, whatever the estimator.) With exact shifted values the rule equals autodiff.
    """
    from qjax.env import encode_beta
    from qjax.quantum import expval, shot_expval
    from qjax.quantum.shots import parameter_shift_expval

    actor = HybridActor()
    shots, steps, reps = 1024, 16, 200
    obs = jax.random.uniform(jax.random.key(1), (steps, 4), minval=-0.5, maxval=0.5)
    beta = encode_beta(obs)
    actions = jax.random.bernoulli(jax.random.key(2), 0.5, (steps,)).astype(jnp.int32)
    adv = jax.random.normal(jax.random.key(3), (steps,))
    valid = jnp.arange(steps) < 13
    params = actor.init(jax.random.key(11), obs)

    def loss_from(p, z_fn):
        z = z_fn(p["params"]["theta"])
        logits = actor.apply(p, z, method="head")
        logp = jnp.take_along_axis(jax.nn.log_softmax(logits), actions[:, None], -1)[:, 0]
        return actor_loss(logp, adv, valid)

    def shot_z(k):
        keys = jax.random.split(k, steps)
        return lambda th: jax.vmap(lambda kk, b: shot_expval(kk, b, th, shots))(keys, beta)

    def ps_grad(k):
        return jax.grad(loss_from)(params, shot_z(k))

    def straight_through_grad(k):
        def z_fn(th):
            exact = expval(beta, th)
            return lax_sg(shot_z(k)(th)) + exact - lax_sg(exact)
        return jax.grad(loss_from)(params, z_fn)

    lax_sg = jax.lax.stop_gradient
    keys = jax.random.split(jax.random.key(5), reps)
    g_ps = jax.jit(jax.vmap(ps_grad))(keys)
    g_ref = jax.jit(jax.vmap(straight_through_grad))(keys)
    # the classical head's gradients are those of the same forward values
    for name in ("hidden_layer", "output_layer"):
        for a, b in zip(jax.tree.leaves(g_ps["params"][name]),
                        jax.tree.leaves(g_ref["params"][name])):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    d = np.asarray(g_ps["params"]["theta"], np.float64) - np.asarray(
        g_ref["params"]["theta"], np.float64)
    se = d.std(ddof=1) / np.sqrt(reps)
    assert se > 0  # the shifted circuits are genuinely sampled
    assert abs(d.mean()) <= 5 * se, (d.mean(), se)
    # the estimate is informative: its noise is small against the gradient itself
    g_theta = float(np.mean(np.asarray(g_ref["params"]["theta"])))
    assert abs(g_theta) > 5 * se
    # exact shifted values: the parameter-shift rule is autodiff to float precision
    g_exact = jax.grad(loss_from)(params, lambda th: expval(beta, th))
    g_rule = jax.grad(loss_from)(params, lambda th: parameter_shift_expval(beta, th))
    for a, b in zip(jax.tree.leaves(g_exact), jax.tree.leaves(g_rule)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-7)


def test_shot_forward_recomputed_in_the_update_is_the_rollouts():
    """The update's batched forward pass with the rollout's per-step PQC keys reproduces the
    per-step (rollout) shot estimates exactly, so log pi is that of the actions taken (the
    head's matmul vs mat-vec may differ by an ulp)."""
    actor = HybridActor(pqc=PQCConfig(shots=1024))
    obs = jax.random.uniform(jax.random.key(0), (50, 4), minval=-0.3, maxval=0.3)
    params = actor.init(jax.random.key(1), obs[0], jax.random.key(2))
    k_pqc = jax.random.key(3)
    keys = jax.vmap(lambda t: jax.random.fold_in(k_pqc, t))(jnp.arange(50))

    def per_step(carry, t):  # as in the rollout: one unbatched call per step in a loop
        k = jax.random.fold_in(k_pqc, t)
        return carry, (actor.apply(params, obs[t], k, method="expval"),
                       actor.apply(params, obs[t], k))

    _, (rollout_z, rollout_logits) = jax.jit(
        lambda: jax.lax.scan(per_step, 0, jnp.arange(50)))()
    batched_z = jax.jit(jax.vmap(lambda o, k: actor.apply(params, o, k, method="expval")))(
        obs, keys)
    batched = jax.jit(jax.vmap(lambda o, k: actor.apply(params, o, k)))(obs, keys)
    np.testing.assert_array_equal(np.asarray(rollout_z), np.asarray(batched_z))
    assert len(np.unique(np.asarray(batched_z))) > 10  # genuinely sampled values
    np.testing.assert_allclose(rollout_logits, batched, rtol=1e-6, atol=1e-7)


def test_packed_block_grads_against_numpy():
    """Each agent's loss, gradient and per-block outputs over only its own first blocks
    (0 to all of them), against float64 NumPy: loss = sum_rows w (x.W + b)^2 per block."""
    from qjax.agents import packed_block_grads

    rng = np.random.default_rng(0)
    n, n_blocks, rows, dim = 7, 5, 4, 3
    own = np.array([0, 1, 5, 2, 3, 1, 4], np.int32)
    x = rng.normal(size=(n, n_blocks, rows, dim)).astype(np.float32)
    w = rng.uniform(size=(n, n_blocks, rows)).astype(np.float32)
    params = {"W": rng.normal(size=(n, dim)).astype(np.float32),
              "b": rng.normal(size=(n,)).astype(np.float32)}

    def loss_fn(p, xb):
        xx, ww = xb
        y = xx @ p["W"] + p["b"]
        return jnp.sum(ww * y * y), y

    loss, grads, aux = jax.jit(lambda p, o, xs: packed_block_grads(
        loss_fn, p, o, xs, jnp.zeros((rows,))))(params, jnp.asarray(own), (x, w))
    for i in range(n):
        xi, wi = x[i, :own[i]].astype(np.float64), w[i, :own[i]].astype(np.float64)
        y = xi @ params["W"][i].astype(np.float64) + float(params["b"][i])
        np.testing.assert_allclose(loss[i], np.sum(wi * y * y), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(grads["W"][i], np.einsum("brd,br->d", xi, 2 * wi * y),
                                   rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(grads["b"][i], np.sum(2 * wi * y), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(aux[i, :own[i]], y, rtol=1e-5, atol=1e-5)
        assert np.all(np.asarray(aux[i, own[i]:]) == 0)  # blocks not computed
    # an agent's sums do not depend on the others' blocks (the packing around it)
    other = own.copy()
    other[[0, 2, 5]] = [5, 0, 3]
    loss2, grads2, _ = packed_block_grads(loss_fn, params, jnp.asarray(other), (x, w),
                                          jnp.zeros((rows,)))
    keep = np.flatnonzero(own == other)
    np.testing.assert_array_equal(np.asarray(loss2)[keep], np.asarray(loss)[keep])
    np.testing.assert_array_equal(np.asarray(grads2["W"])[keep], np.asarray(grads["W"])[keep])


@pytest.mark.parametrize("model", ["hybrid_exact", "hybrid_ps"])
def test_packed_episode_equals_per_agent_episode(model):
    """The trainer's batched, packed episode (own blocks only) against ``vmap`` of the
    per-agent ``episode_step`` (every block up to the batch's longest episode) from the same
    states, several episodes into training (uneven lengths): the same episodes, and the
    updates equal to float rounding; a solved agent's update is skipped, its state kept."""
    from qjax.agents.train import agent_fns

    # 8-step blocks: several blocks per short episode
    cfg = TINY.replace(model=model, shots=64, episode_seconds=2.0, block_steps=8)
    fns = agent_fns(cfg)
    state = init_batch_for(cfg, list(range(8)))
    packed = jax.jit(fns.packed_episode_step)
    per_agent = jax.jit(jax.vmap(lambda s: fns.episode_step(s, axis_name="a"),
                                 axis_name="a"))
    for _ in range(3):
        state, _ = packed(state)
    state = state.replace(solved_episode=state.solved_episode.at[3].set(2))
    a, ma = packed(state)
    b, mb = per_agent(state)
    lengths = np.asarray(ma.length)
    assert len(set(lengths.tolist())) >= 3 and lengths.max() > 2 * 8, lengths  # > 2 blocks
    np.testing.assert_array_equal(ma.ret, mb.ret)
    np.testing.assert_array_equal(ma.solved, mb.solved)
    for x, y in zip(jax.tree.leaves((a.actor_params, a.critic_params, a.actor_opt)),
                    jax.tree.leaves((b.actor_params, b.critic_params, b.actor_opt))):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ma.critic_loss[np.arange(8) != 3],
                               mb.critic_loss[np.arange(8) != 3], rtol=1e-5, atol=1e-7)
    assert float(ma.critic_loss[3]) == 0.0  # nothing computed for the solved agent
    assert _trees_equal(_row(a.actor_params, 3), _row(state.actor_params, 3))
    moved = [not _trees_equal(_row(a.actor_params, i), _row(state.actor_params, i))
             for i in range(8) if i != 3]
    assert all(moved)


@pytest.mark.parametrize("model, seeds", [("classical", [0, 1, 5, 6, 7, 9]),
                                         ("hybrid_exact", list(range(8)))])
def test_a_solved_agent_plays_nothing_and_changes_nobody(model, seeds):
    """A solved agent waiting in its batch (for compaction) plays no step: its episode is
    empty, the batch's loop ends with the longest unsolved episode (the solved agent's
    would have been longer), its state is kept (streak included), and every other agent's
    episode and update are bit for bit those of the batch without it."""
    from qjax.agents import make_train
    from qjax.agents.train import _AXIS, agent_fns

    cfg = TINY.replace(model=model, episode_seconds=2.0, block_steps=8)
    trainer, fns = make_train(cfg), agent_fns(cfg)
    state = init_batch_for(cfg, seeds)
    for _ in range(2):
        state, _ = trainer.episode(state)
    rollout = jax.jit(jax.vmap(functools.partial(fns.stages.rollout, axis_name=_AXIS),
                               axis_name=_AXIS))
    played = np.asarray(rollout(state).traj.valid.sum(axis=1))
    longest = int(np.argmax(played))
    others = np.array([i for i in range(len(seeds)) if i != longest])
    assert played[longest] > played[others].max(), played  # its episode ran the loop
    state = state.replace(solved_episode=state.solved_episode.at[longest].set(2),
                          streak=state.streak.at[longest].set(3))

    ro = rollout(state)
    assert np.all(np.asarray(ro.t_end) == played[others].max())  # (the batch's loop)
    assert not np.asarray(ro.traj.valid[longest]).any()
    after, m = trainer.episode(state)
    assert int(m.length[longest]) == 0 and float(m.ret[longest]) == 0.0
    assert bool(m.solved[longest])
    assert _trees_equal(
        _row((after.actor_params, after.critic_params, after.actor_opt, after.streak),
             longest),
        _row((state.actor_params, state.critic_params, state.actor_opt, state.streak),
             longest))
    alone, m_alone = trainer.episode(jax.tree.map(lambda x: x[others], state))
    assert _trees_equal(jax.tree.map(lambda x: x[others], (after, m)), (alone, m_alone))


def test_grouped_episode_equals_batched_episode():
    """The classical trainer's episode (the loop on groups of agents in turn, each to its
    own longest episode; returns and update on the whole batch, blocks up to the longest
    unsolved episode) against ``vmap`` of the per-agent ``episode_step`` from the same
    states, several episodes into training: bit for bit, states and returns."""
    from qjax.agents.train import agent_fns, rollout_group

    cfg = TINY.replace(model="classical", episode_seconds=2.0, block_steps=8,
                       actor_lr=0.01, critic_lr=0.01)
    fns = agent_fns(cfg)
    seeds = list(range(10))
    assert rollout_group(len(seeds)) == 5  # two groups
    state = init_batch_for(cfg, seeds)
    grouped = jax.jit(fns.grouped_episode_step)
    batched = jax.jit(jax.vmap(lambda s: fns.episode_step(s, axis_name="a"), axis_name="a"))
    for _ in range(4):
        state, _ = grouped(state)
    state = state.replace(solved_episode=state.solved_episode.at[2].set(2))
    a, ma = grouped(state)
    b, mb = batched(state)
    lengths = np.asarray(mb.length)
    assert len(set(lengths.tolist())) >= 3 and lengths.max() > 2 * 8, lengths
    np.testing.assert_array_equal(ma.ret, mb.ret)
    np.testing.assert_array_equal(ma.length, mb.length)
    assert _trees_equal((a.actor_params, a.critic_params, a.actor_opt, a.critic_opt),
                        (b.actor_params, b.critic_params, b.actor_opt, b.critic_opt))
    assert not _trees_equal(a.actor_params, state.actor_params)


def test_actor_diagnostics_are_the_same_in_any_batch():
    """The trainer's per-episode ``theta`` / ``head_norm`` (``in_groups`` with
    ``pad_small``): 300 actors' diagnostics in one batch equal, bit for bit, the same actors'
    in batches of 1, 25, 64 and 150 (plain ``vmap`` moves some norms' last bits here)."""
    from qjax.agents.acting import in_groups
    from qjax.agents.update import actor_diagnostics

    for model in ("hybrid_exact", "classical"):
        cfg = TINY.replace(model=model)
        params = init_batch_for(cfg, list(range(300))).actor_params
        scale = 1 + 0.37 * jax.random.normal(jax.random.key(1), (300,))
        params = jax.tree.map(  # spread the norms: every agent's own scale
            lambda x, s=scale: x * s.reshape((-1,) + (1,) * (x.ndim - 1)), params)
        f = jax.jit(jax.vmap(in_groups(actor_diagnostics, pad_small=True)))
        whole = f(params)
        for n in (1, 25, 64, 150):
            parts = [f(jax.tree.map(lambda x, a=a, n=n: x[a:a + n], params))
                     for a in range(0, 300, n)]
            joined = jax.tree.map(lambda *x: jnp.concatenate(x), *parts)
            assert _trees_equal(joined, whole), (model, n)


def test_compaction_floor():
    """``compact``: False never compacts; True compacts the hybrids to 24 agents (a
    smaller batch saves less than its program costs) and the classical model to 2; an
    integer is the floor itself, refused below the 2-agent minimum or when not an
    integer."""
    from qjax.agents.train import MIN_BATCH, PACKED_COMPACT_MIN, _bucket, compaction_floor

    hybrid, classical = TINY.replace(model="hybrid_ps"), TINY.replace(model="classical")
    assert compaction_floor(hybrid, False) is None
    assert compaction_floor(hybrid, True) == PACKED_COMPACT_MIN == 24
    assert compaction_floor(classical, True) == MIN_BATCH == 2
    assert compaction_floor(hybrid, 3) == 3
    for bad in (1, 0, 2.5, "4"):
        with pytest.raises((ValueError, TypeError), match="compact"):
            compaction_floor(hybrid, bad)
    assert _bucket(3, 50, 12) == 12 and _bucket(3, 50, 2) == 3 and _bucket(20, 50, 12) == 25
    assert _bucket(1, 4, 2) == 2


def test_threaded_chunk_equals_chunk():
    """The classical trainer's episodes with the loop's agent groups run on several threads
    at once (shares of whole groups, uneven ones included; one program per stage and
    episode) against the one-program chunk: bit for bit, states and metrics; and through
    ``train``, compaction included, for any number of threads."""
    from qjax.agents import init_batch, make_train
    from qjax.agents.train import rollout_shares

    cfg = TINY.replace(model="classical", episode_seconds=2.0, block_steps=8,
                       actor_lr=0.01, critic_lr=0.01, episodes=12)
    assert rollout_shares(20, 3) == [(0, 10), (10, 15), (15, 20)]
    assert rollout_shares(20, 8) == [(0, 5), (5, 10), (10, 15), (15, 20)]
    assert rollout_shares(5, 2) == [(0, 5)]  # one group: nothing to share
    trainer = make_train(cfg)
    state = init_batch([cfg] * 20, list(range(20)))
    a, ma = trainer.chunk(3)(state)
    b, mb = trainer.threaded_chunk(3, 3)(state)
    assert _trees_equal((a, ma), (b, mb))
    lengths = np.asarray(mb.length)
    assert len(set(lengths.ravel().tolist())) >= 5, lengths  # groups end at different steps
    one = train(cfg, list(range(20)), progress=False, chunk_episodes=3, rollout_threads=1)
    two = train(cfg, list(range(20)), progress=False, chunk_episodes=3, rollout_threads=2)
    np.testing.assert_array_equal(one.returns, two.returns)
    assert _trees_equal((one.actor_params, one.critic_params),
                        (two.actor_params, two.critic_params))


def test_packed_threaded_chunk_equals_chunk():
    """A hybrid (packed-update) batch split into shares trained on threads at once: the same
    states, metrics, returns and parameters bit for bit as the one-program chunk, through
    ``train`` with compaction too; a batch too small to split runs as one."""
    from qjax.agents import init_batch, make_train
    from qjax.agents.train import PACKED_SHARE_MIN, packed_shares

    assert packed_shares(50, 2) == [(0, 25), (25, 50)]
    assert packed_shares(2 * PACKED_SHARE_MIN - 1, 2) == [(0, 2 * PACKED_SHARE_MIN - 1)]
    assert packed_shares(100, 3) == [(0, 34), (34, 67), (67, 100)]
    cfg = TINY.replace(episode_seconds=2.0, episodes=6)
    trainer = make_train(cfg)
    state = init_batch([cfg] * 50, list(range(50)))
    a, ma = trainer.chunk(2)(state)
    b, mb = trainer.threaded_chunk(2, 2)(state)
    assert _trees_equal((a, ma), (b, mb))
    one = train(cfg, list(range(50)), progress=False, chunk_episodes=2, rollout_threads=1)
    two = train(cfg, list(range(50)), progress=False, chunk_episodes=2, rollout_threads=2)
    np.testing.assert_array_equal(one.returns, two.returns)
    assert _trees_equal((one.actor_params, one.critic_params),
                        (two.actor_params, two.critic_params))


def test_gumbel_argmax_is_categorical():
    """The rollout acts by ``argmax(g_t + logits_t)`` with the Gumbel noise of a 50-step
    block drawn at once, ``g = gumbel(fold_in(k_act, b), (50, 2))``: exactly
    ``jax.random.categorical`` of that key on the block's logits, row by row."""
    key = jax.random.fold_in(jax.random.key(4), 3)
    logits = jax.random.normal(jax.random.key(5), (50, 2)) * 3
    want = jax.random.categorical(key, logits)
    g = jax.random.gumbel(key, (50, 2))
    got = [int(jnp.argmax(g[t] + logits[t])) for t in range(50)]
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert 5 < int(want.sum()) < 45  # both actions occur


def init_batch_for(cfg, seeds):
    from qjax.agents import init_batch

    return init_batch([cfg] * len(seeds), seeds)


def _row(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def _collected(cfg, seeds, episodes=2):
    """A batch a few episodes into training, its next episode collected."""
    from qjax.agents import init_batch, make_train

    trainer = make_train(cfg)
    state = init_batch([cfg] * len(seeds), seeds)
    state, _ = trainer.chunk(episodes)(state)
    return trainer, state, trainer.collect(state)


def test_collapse_diagnostics_against_numpy():
    """Each episode's recorded policy entropy and largest |logit| are those of the actor
    that acted, on the episode's valid states (float64 NumPy from the logits), θ is the
    actor's wrapped angle and head_norm the L2 norm of its dense layers."""
    cfg = TINY.replace(episode_seconds=1.0)
    actor, _ = cfg.make_models()
    trainer, state, col = _collected(cfg, [0, 1, 2])
    _, m = trainer.episode(state)
    for i in range(3):
        params = _row(state.actor_params, i)
        w = np.asarray(col.actor.weight[i]).reshape(-1)
        obs = np.asarray(col.actor.obs[i]).reshape(-1, 4)[w > 0]
        logits = np.asarray(jax.vmap(lambda o, p=params: actor.apply(p, o))(obs), np.float64)
        p = np.exp(logits - logits.max(1, keepdims=True))
        p /= p.sum(1, keepdims=True)
        np.testing.assert_allclose(m.entropy[i], np.mean(-np.sum(p * np.log(p), 1)),
                                   rtol=1e-5)
        np.testing.assert_allclose(m.max_abs_logit[i], np.abs(logits).max(), rtol=1e-5)
        theta = float(params["params"]["theta"])
        np.testing.assert_allclose(m.theta[i], (theta + np.pi) % (2 * np.pi) - np.pi,
                                   atol=1e-6)
        head = [np.asarray(x, np.float64) for k, v in params["params"].items()
                if k != "theta" for x in jax.tree.leaves(v)]
        np.testing.assert_allclose(m.head_norm[i], np.sqrt(sum((x**2).sum() for x in head)),
                                   rtol=1e-5)
    assert 0 < float(m.entropy.min()) and float(m.entropy.max()) <= np.log(2) + 1e-6


def test_diagnostics_in_ensemble_result(tiny_run):
    d = tiny_run.diagnostics
    for a in d:
        assert a.shape == tiny_run.returns.shape
        np.testing.assert_array_equal(np.isnan(a), np.isnan(tiny_run.returns))
    played = ~np.isnan(tiny_run.returns)
    assert np.all(d.entropy[played] <= np.log(2) + 1e-6)


def test_gradient_clipping_scales_to_the_global_norm():
    """With ``max_grad_norm`` c, Adam's first moment after one step from zero is
    ``(1 - b1) g min(1, c / ||g||)`` (optax.clip_by_global_norm; float64 NumPy)."""
    from qjax.agents.update import UpdateOptions, make_update

    cfg = TINY.replace(model="classical", max_grad_norm=0.05)
    actor, critic = cfg.make_models()
    _, state, col = _collected(cfg, [0, 1], episodes=0)
    per_agent, _, apply = make_update(cfg, actor, critic, UpdateOptions(clip_grads=True))
    s0, c0 = _row(state, 0), _row(col, 0)
    g = per_agent(s0, c0)
    new, _ = apply(s0, c0, g)
    leaves = [np.asarray(x, np.float64) for x in jax.tree.leaves(g.actor)]
    norm = np.sqrt(sum((x**2).sum() for x in leaves))
    assert norm > 0.05  # the clip is active
    for mu, x in zip(jax.tree.leaves(new.actor_opt.mu), leaves):
        np.testing.assert_allclose(mu, 0.1 * x * 0.05 / norm, rtol=1e-4, atol=1e-9)


def test_inactive_options_leave_an_agent_unchanged(tiny_run):
    """In a batch that compiles clipping and the entropy bonus in (one agent uses each),
    an agent with neither (``inf`` norm, β = 0) trains exactly as in the default run; the
    option's agents end with other parameters. (Parameters compare to float rounding: a
    batch of 3 vectorises differently from one of 5, a few ulp.)"""
    from qjax.agents import train_batch

    cfgs = [TINY, TINY.replace(max_grad_norm=1e-3), TINY.replace(entropy_coef=0.5)]
    r = train_batch(cfgs, [SEEDS[0]] * 3, progress=False, chunk_episodes=4)
    np.testing.assert_array_equal(r.returns[0], tiny_run.returns[0])
    assert r.solved_episode[0] == tiny_run.solved_episode[0]
    for a, b in zip(jax.tree.leaves(_row(r.actor_params, 0)),
                    jax.tree.leaves(_row(tiny_run.actor_params, 0))):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    for i in (1, 2):
        diff = max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in zip(
            jax.tree.leaves(_row(r.actor_params, i)), jax.tree.leaves(_row(r.actor_params, 0))))
        assert diff > 1e-3, (i, diff)


def test_entropy_bonus_in_the_actor_loss():
    """The actor loss with β is the loss without it minus β times the episode's mean policy
    entropy (float64 NumPy from the logits); its gradient is linear in β."""
    from qjax.agents.update import UpdateOptions, make_update

    cfg = TINY.replace(episode_seconds=1.0)
    actor, critic = cfg.make_models()
    _, state, col = _collected(cfg, [3])
    per_agent, _, _ = make_update(cfg, actor, critic, UpdateOptions(entropy_bonus=True))
    s, c = _row(state, 0), _row(col, 0)

    def grads(beta):
        c_ = c._replace(actor=c.actor._replace(
            entropy_coef=jnp.full_like(c.actor.entropy_coef, beta)))
        return per_agent(s, c_)

    g0, g1, g2 = grads(0.0), grads(0.3), grads(0.6)
    w = np.asarray(c.actor.weight).reshape(-1)
    obs = np.asarray(c.actor.obs).reshape(-1, 4)[w > 0]
    logits = np.asarray(jax.vmap(lambda o: actor.apply(s.actor_params, o))(obs), np.float64)
    p = np.exp(logits - logits.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    mean_h = np.mean(-np.sum(p * np.log(p), 1))
    np.testing.assert_allclose(float(g1.actor_loss), float(g0.actor_loss) - 0.3 * mean_h,
                               rtol=1e-4, atol=1e-6)
    for a, b, z in zip(*(jax.tree.leaves(g.actor) for g in (g1, g2, g0))):
        np.testing.assert_allclose(np.asarray(b) - z, 2 * (np.asarray(a) - z),
                                   rtol=1e-3, atol=1e-6)
    assert any(np.abs(np.asarray(a) - z).max() > 1e-6
               for a, z in zip(jax.tree.leaves(g1.actor), jax.tree.leaves(g0.actor)))


def test_progress_off_a_terminal_is_one_line_per_chunk(capsys, tiny_run):
    """With stderr not a terminal, progress prints one plain line per chunk (no ``\\r``
    frames in a log)."""
    train(TINY, SEEDS, progress=True, chunk_episodes=4, desc="tiny")
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("tiny:")]
    assert "\r" not in err
    n_chunks = -(-tiny_run.episodes_run // 4)
    assert len(lines) == n_chunks, err
    assert lines[-1].startswith(f"tiny: {tiny_run.episodes_run}/{TINY.episodes} ep, solved ")


def test_compilation_cache_dir(monkeypatch, tmp_path):
    """The persistent compilation cache lives in ``$QJAX_CACHE_DIR``, else under
    ``$XDG_CACHE_HOME/qjax/jax``; training turns it on (or keeps the one JAX has)."""
    from qjax.agents.train import default_cache_dir, enable_compilation_cache

    monkeypatch.delenv("QJAX_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == str(tmp_path / "qjax" / "jax")
    monkeypatch.setenv("QJAX_CACHE_DIR", str(tmp_path / "c"))
    assert default_cache_dir() == str(tmp_path / "c")
    train(TINY.replace(episodes=1), [0], progress=False)
    assert enable_compilation_cache() == jax.config.jax_compilation_cache_dir
    assert jax.config.jax_compilation_cache_dir


@pytest.mark.parametrize("model", ["classical", "hybrid_exact"])
def test_an_agents_training_does_not_depend_on_its_batch(model):
    """The same seeds in batches of different sizes (the first of a 50-agent batch, the
    same seeds as a 25-agent batch: a split run, a compacted batch, a grid) train to the
    same parameters bit for bit."""
    cfg = TrainConfig(model=model, episode_seconds=1.0, episodes=2)
    big = train(cfg, list(range(50)), progress=False, chunk_episodes=2)
    small = train(cfg, list(range(25)), progress=False, chunk_episodes=2)
    np.testing.assert_array_equal(small.returns, big.returns[:25])
    assert _trees_equal((small.actor_params, small.critic_params),
                        jax.tree.map(lambda x: np.asarray(x)[:25],
                                     (big.actor_params, big.critic_params)))
    # standardised returns (the transfer recipe's) in small batches (a compacted 10-agent
    # run): XLA's reductions round their per-episode mean and std differently below 10
    # agents, so the trainer sums them in a fixed order
    norm = cfg.replace(normalize_returns=True, episode_seconds=10.0, episodes=1)
    ten = train(norm, list(range(10)), progress=False, chunk_episodes=1)
    three = train(norm, [0, 4, 5], progress=False, chunk_episodes=1)
    assert _trees_equal((three.actor_params, three.critic_params),
                        jax.tree.map(lambda x: np.asarray(x)[[0, 4, 5]],
                                     (ten.actor_params, ten.critic_params)))
    # a seed alone (XLA drops a batch axis of size 1: the trainer pads it to MIN_BATCH;
    # unpadded, seed 0's classical critic output bias differs in 4 episodes)
    cfg4 = TrainConfig(model=model, episodes=4, actor_lr=0.002, critic_lr=0.002)
    pair = train(cfg4, [0, 1], progress=False, chunk_episodes=2)
    alone = train(cfg4, [0], progress=False, chunk_episodes=2)
    np.testing.assert_array_equal(alone.returns, pair.returns[:1])
    assert _trees_equal((alone.actor_params, alone.critic_params),
                        jax.tree.map(lambda x: np.asarray(x)[:1],
                                     (pair.actor_params, pair.critic_params)))


def test_released_programs_free_their_memory_maps_and_train_the_same():
    """:func:`release_programs` drops the trainer's and JAX's compiled programs: the memory
    maps XLA's CPU code holds for them come back (``/proc/self/maps``), and training again
    gives the same result bit for bit."""
    from qjax.agents.train import _trainer, memory_maps, release_programs

    if memory_maps() is None:
        pytest.skip("no /proc memory-map counts on this system")
    with open("/proc/sys/vm/max_map_count") as f:
        assert memory_maps()[1] == int(f.read())
    again = train(TINY, SEEDS, progress=False, chunk_episodes=4)
    held = memory_maps()[0]
    assert _trainer.cache_info().currsize > 0
    assert release_programs(if_over=1.0) is False  # (under its limit: nothing dropped)
    assert _trainer.cache_info().currsize > 0
    assert release_programs() is True
    assert _trainer.cache_info().currsize == 0
    # a tiny run's programs hold at least a few hundred maps (three per kernel)
    assert memory_maps()[0] < held - 300, (held, memory_maps())
    after = train(TINY, SEEDS, progress=False, chunk_episodes=4)
    np.testing.assert_array_equal(after.returns, again.returns)
    assert _trees_equal((after.actor_params, after.critic_params),
                        (again.actor_params, again.critic_params))


def test_a_run_starting_alone_over_the_map_share_drops_the_programs(monkeypatch):
    """A training run that starts with no other active and the process over
    RELEASE_MAPS_FRACTION of its maps drops the programs first; under it, it keeps them."""
    import importlib

    train_mod = importlib.import_module("qjax.agents.train")
    if train_mod.memory_maps() is None:
        pytest.skip("no /proc memory-map counts on this system")
    cfg = TINY.replace(episodes=1)
    train(cfg, [0], progress=False)
    other = train_mod.make_train(cfg.replace(model="hybrid_ps"))
    assert other is train_mod.make_train(cfg.replace(model="hybrid_ps"))  # (cached)
    monkeypatch.setattr(train_mod, "RELEASE_MAPS_FRACTION", 1.0)
    train(cfg, [0], progress=False)
    assert other is train_mod.make_train(cfg.replace(model="hybrid_ps"))
    monkeypatch.setattr(train_mod, "RELEASE_MAPS_FRACTION", 0.0)
    train(cfg, [0], progress=False)
    assert other is not train_mod.make_train(cfg.replace(model="hybrid_ps"))


@pytest.mark.parametrize("model, frequency_hz", [("hybrid_ps", 25.0), ("classical", 100.0 / 3)])
def test_a_horizon_trains_the_same_bit_for_bit(model, frequency_hz):
    """A frequency's episodes in a program compiled for episodes of ``horizon`` steps (its
    step and step limit as arguments, the buffers padded): the same returns, parameters,
    optimizer states and metrics bit for bit as its own program, with the transfer
    recipe's standardised returns and truncated (bootstrapped) episodes among them; a
    frequency whose step equals masspole * length keeps its own program."""
    from qjax.agents import make_train

    cfg = TrainConfig(model=model, frequency_hz=frequency_hz, episode_seconds=0.6,
                      episodes=8, shots=256, block_steps=5, normalize_returns=True,
                      solve_window=3)
    seeds = [0, 1, 2, 3]
    own = train(cfg, seeds, progress=False, chunk_episodes=4)
    padded = train(cfg, seeds, progress=False, chunk_episodes=4, horizon=4 * cfg.max_steps)
    np.testing.assert_array_equal(own.returns, padded.returns)
    assert _trees_equal(own.state, padded.state)
    assert _trees_equal(own.diagnostics, padded.diagnostics)
    assert np.nanmax(own.returns) == cfg.max_steps  # truncated episodes among them
    c20 = cfg.replace(frequency_hz=20.0)
    assert make_train(c20, horizon=100) is make_train(c20)
    assert make_train(cfg, horizon=100) is not make_train(cfg)


def test_a_horizon_shares_one_program_across_frequencies(caplog):
    """Runs at 25 and 50 Hz with the same horizon compile one chunk program: the second
    run compiles none (JAX's compile log), where without a horizon it compiles its own."""
    import logging

    cfg = TrainConfig(model="hybrid_exact", frequency_hz=25.0, episode_seconds=0.6,
                      episodes=2, block_steps=5)

    def compiles(c, **kw):
        caplog.clear()
        with jax.log_compiles(True), caplog.at_level(logging.WARNING):
            train(c, [0, 1], progress=False, chunk_episodes=2, **kw)
        return sum("Compiling jit(run)" in r.getMessage() for r in caplog.records)

    assert compiles(cfg, horizon=30) == 1
    assert compiles(cfg.replace(frequency_hz=50.0), horizon=30) == 0
    assert compiles(cfg.replace(frequency_hz=50.0)) == 1


def test_bad_horizons_refused():
    cfg = TrainConfig(model="hybrid_exact", frequency_hz=25.0, episode_seconds=0.6,
                      episodes=2, block_steps=5)
    for bad, match in ((14, "shorter than the episode"), (0, "horizon"), (2.5, "horizon")):
        with pytest.raises(ValueError, match=match):
            train(cfg, [0], progress=False, horizon=bad)
    # an episode shorter than a block keeps its own program (its block would differ)
    from qjax.agents import make_train

    short = cfg.replace(block_steps=50)
    assert make_train(short, horizon=30) is make_train(short)
