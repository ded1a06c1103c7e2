"""qjax.parallel: padding/trimming, meshes, sharded == unsharded, two-process gather.

Multi-device runs use ``XLA_FLAGS=--xla_force_host_platform_device_count=4`` in a
subprocess (the flag only acts before JAX starts); multi-process runs start two processes
on 127.0.0.1 that join one ``jax.distributed`` job (gloo CPU collectives, JAX 0.10's
default) and compare what they gather with a single-process run.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from qjax import parallel

REPO = Path(__file__).resolve().parents[1]

# A stand-in for any vmapped sweep: a CartPole rollout with random actions per seed.
STAND_IN = textwrap.dedent("""
    import jax, jax.numpy as jnp
    from qjax.env import CartPoleParams, reset, step

    def rollout(key):
        params = CartPoleParams(episode_seconds=1.0)
        k_reset, k_act = jax.random.split(key)
        _, state = reset(k_reset, params)

        def body(carry, t):
            state, total, done = carry
            a = jax.random.bernoulli(jax.random.fold_in(k_act, t)).astype(jnp.int32)
            _, new, r, term, trunc, _ = step(k_act, state, a, params)
            state = jax.tree.map(lambda o, n: jnp.where(done, o, n), state, new)
            total = total + jnp.where(done, 0.0, r)
            return (state, total, done | term | trunc), None

        (state, total, _), _ = jax.lax.scan(
            body, (state, jnp.zeros(()), jnp.zeros((), bool)), jnp.arange(params.max_steps))
        return {"ret": total, "theta": state.theta, "x": state.x}

    def keys(seeds):
        return jnp.stack([jax.random.key(s) for s in seeds])
""")

TINY_TRAIN = ("TrainConfig(model='hybrid_exact', episode_seconds=0.3, episodes=4, "
              "solve_window=2)")


def _run(code: str, *, devices: int = 1, timeout: float = 300, args=()) -> str:
    env = dict(os.environ)
    env["XLA_FLAGS"] = (f"--xla_force_host_platform_device_count={devices} "
                        "--xla_cpu_multi_thread_eigen=false")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-c", code, *args], check=False, capture_output=True,
                          text=True, env=env, timeout=timeout, cwd=REPO)
    assert proc.returncode == 0, f"subprocess failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def _last_json(out: str):
    return json.loads(out.strip().splitlines()[-1])


# ---------------------------------------------------------------- helpers, in process
def test_padded_length():
    assert parallel.padded_length(5, 4) == 8
    assert parallel.padded_length(8, 4) == 8
    assert parallel.padded_length(1, 1) == 1
    with pytest.raises(ValueError):
        parallel.padded_length(0, 4)


def test_pad_seeds_repeats_real_seeds_and_trims_back():
    padded, n = parallel.pad_seeds([10, 11, 12, 13, 14], 4)
    assert n == 5 and padded == [10, 11, 12, 13, 14, 10, 11, 12]
    padded, n = parallel.pad_seeds([3, 4], 4)
    assert padded == [3, 4, 3, 4] and n == 2
    padded, n = parallel.pad_seeds(list(range(8)), 4)
    assert padded == list(range(8)) and n == 8
    assert parallel.trim(np.asarray(padded), n).tolist() == list(range(8))


def test_pad_batch_pytree_with_keys_and_trim():
    keys = jax.random.split(jax.random.key(0), 5)
    tree = {"k": keys, "x": np.arange(10.0).reshape(5, 2)}
    padded, n = parallel.pad_batch(tree, 4)
    assert n == 5 and padded["x"].shape == (8, 2) and padded["k"].shape == (8,)
    np.testing.assert_array_equal(padded["x"][5:], tree["x"][:3])
    np.testing.assert_array_equal(jax.random.key_data(padded["k"][5:]),
                                  jax.random.key_data(keys[:3]))
    back = parallel.trim(padded, n)
    np.testing.assert_array_equal(back["x"], tree["x"])
    with pytest.raises(ValueError, match="leading"):
        parallel.pad_batch({"a": np.zeros(3), "b": np.zeros(4)}, 2)


def test_seed_mesh_refuses_more_devices_than_exist():
    n = jax.device_count()
    mesh = parallel.seed_mesh()
    assert mesh.axis_names == (parallel.SEED_AXIS,) and mesh.devices.size == n
    with pytest.raises(ValueError, match=rf"asked for {n + 3} devices .* JAX sees only {n}"):
        parallel.seed_mesh(n + 3)
    with pytest.raises(ValueError, match=r"n_devices must be an integer in \[1, inf\)"):
        parallel.seed_mesh(0)


def test_process_share_blocks_cover_the_seeds():
    seeds = [5, 6, 7, 8, 9]
    blocks = [parallel.process_share(seeds, multiple=2, process_index=i, process_count=2)
              for i in range(2)]
    assert [len(b) for b, _ in blocks] == [4, 4]
    assert (blocks[0][0] + blocks[1][0])[:5] == seeds
    with pytest.raises(ValueError):
        parallel.process_share(seeds, process_index=2, process_count=2)


# ------------------------------------------------------------- four devices, subprocess
# Both four-device checks run in one subprocess (one JAX start-up, one trainer compile).
FOUR_DEVICES = STAND_IN + textwrap.dedent(f"""
    import json, numpy as np
    from qjax import parallel
    from qjax.agents import TrainConfig, train, train_batch
    assert jax.device_count() == 4, jax.devices()
    mesh = parallel.seed_mesh(4)

    # the stand-in sweep
    plain = jax.jit(jax.vmap(rollout))
    stand_in = {{}}
    for n in (3, 5, 8):
        seeds = list(range(100, 100 + n))
        ref = jax.device_get(plain(keys(seeds)))
        got = parallel.sharded_vmap(rollout, mesh=mesh)(keys(seeds))
        assert got["ret"].shape == (n,)
        got = parallel.gather(got)
        stand_in[n] = all(np.array_equal(ref[k], got[k]) for k in ref)
    padded, n = parallel.pad_batch(keys(range(5)), 4)
    placed = parallel.shard_batch(padded, mesh)
    stand_in["spec"] = list(placed.sharding.spec)
    stand_in["n_shards"] = len(placed.addressable_shards)
    try:
        parallel.shard_batch(keys(range(5)), mesh)
        stand_in["refused"] = False
    except ValueError as e:
        stand_in["refused"] = "pad it first" in str(e)

    # the real trainer: 5 seeds (padded to 8 over 4 devices) vs one device
    cfg = {TINY_TRAIN}
    seeds = [0, 1, 2, 3, 4]
    ref = train(cfg, seeds, progress=False, chunk_episodes=2)
    got = parallel.train_sharded(cfg, seeds, mesh=mesh, progress=False, chunk_episodes=2)
    padded, _ = parallel.pad_seeds(seeds, 4)
    raw = train_batch([cfg] * 8, padded, progress=False, chunk_episodes=2,
                      sharding=parallel.seed_sharding(mesh))
    diffs = jax.tree.leaves(jax.tree.map(
        lambda a, b: float(np.max(np.abs(np.asarray(a) - np.asarray(b)))),
        ref.actor_params, got.actor_params))
    training = {{
        "returns_equal": bool(np.array_equal(ref.returns, got.returns, equal_nan=True)),
        "solved_equal": bool(np.array_equal(ref.solved_episode, got.solved_episode)),
        "seeds": got.seeds.tolist(), "shape": list(got.returns.shape),
        "max_param_diff": max(diffs),
        "state_spec": list(raw.state.episode.sharding.spec),
        "n_shards": len(raw.state.episode.addressable_shards),
        "returns": ref.returns.tolist()}}
    print(json.dumps({{"stand_in": stand_in, "training": training}}))
""")


@pytest.fixture(scope="module")
def four_devices():
    return _last_json(_run(FOUR_DEVICES, devices=4, timeout=600))


def test_sharded_stand_in_equals_unsharded_on_four_devices(four_devices):
    res = four_devices["stand_in"]
    assert all(res[str(n)] for n in (3, 5, 8)), res
    assert res["spec"] == ["seeds"] and res["n_shards"] == 4
    assert res["refused"]


def test_sharded_training_equals_unsharded_on_four_devices(four_devices):
    """The real trainer: 5 seeds (padded to 8 over 4 devices) vs one device, same results."""
    res = four_devices["training"]
    assert res["seeds"] == [0, 1, 2, 3, 4] and res["shape"] == [5, 4]
    assert res["returns_equal"] and res["solved_equal"], res
    # The trainer keeps its state sharded over the seed axis (it device_puts onto it).
    assert res["state_spec"] == ["seeds"] and res["n_shards"] == 4
    # Parameters agree to float32 rounding: XLA's CPU reductions depend on the per-device
    # batch shape (5 vs 2 agents), which already happens unsharded (5 vs 8 seeds).
    assert res["max_param_diff"] < 1e-5


# ---------------------------------------------------------------- two processes
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _two_processes(body: str, tmp_path: Path, *, timeout: float = 300) -> list:
    """Run ``body`` in processes 0 and 1 of one jax.distributed job; return their JSON."""
    port = _free_port()
    code = textwrap.dedent("""
        import json, sys
        pid, port, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
        from qjax import parallel
        parallel.initialize_distributed(f"127.0.0.1:{port}", num_processes=2,
                                        process_id=pid, local_device_count=1,
                                        initialization_timeout=120)
        import jax
        assert jax.process_count() == 2 and jax.device_count() == 2
    """) + body + "\njson.dump(result, open(out, 'w'))\n"
    env = dict(os.environ)
    env["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false"
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(i), str(port),
                               str(tmp_path / f"out{i}.json")],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env=env, cwd=REPO) for i in range(2)]
    logs = []
    try:
        for p in procs:
            logs.append(p.communicate(timeout=timeout)[0])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, log in zip(procs, logs, strict=True):
        assert p.returncode == 0, f"process failed:\n{log}"
    return [json.loads((tmp_path / f"out{i}.json").read_text()) for i in range(2)]


def test_two_processes_gather_stand_in_equals_single_process(tmp_path):
    body = STAND_IN + textwrap.dedent("""
        import numpy as np
        seeds = list(range(100, 107))
        local, n = parallel.process_share(seeds)
        mine = jax.device_get(jax.jit(jax.vmap(rollout))(keys(local)))
        full = parallel.trim(parallel.gather(mine), n)
        result = {k: np.asarray(v).tolist() for k, v in full.items()}
        result["local"] = local
    """)
    outs = _two_processes(body, tmp_path)
    ref = _last_json(_run(STAND_IN + textwrap.dedent("""
        import json, numpy as np
        out = jax.device_get(jax.jit(jax.vmap(rollout))(keys(range(100, 107))))
        print(json.dumps({k: np.asarray(v).tolist() for k, v in out.items()}))
    """)))
    assert outs[0]["local"] == [100, 101, 102, 103] and outs[1]["local"] == [104, 105, 106, 100]
    for out in outs:
        for k in ("ret", "theta", "x"):
            assert out[k] == ref[k], k


@pytest.mark.slow  # two trainer compilations in parallel plus the reference: minutes on 2 cores
def test_two_processes_train_distributed_equals_single_process(tmp_path):
    body = textwrap.dedent(f"""
        from qjax.agents import TrainConfig
        cfg = {TINY_TRAIN}
        r = parallel.train_distributed(cfg, [0, 1, 2, 3, 4], progress=False,
                                       chunk_episodes=2)
        result = {{"returns": r.returns.tolist(), "solved": r.solved_episode.tolist(),
                  "seeds": r.seeds.tolist()}}
    """)
    outs = _two_processes(body, tmp_path)
    ref = _last_json(_run(textwrap.dedent(f"""
        import json
        from qjax.agents import TrainConfig, train
        cfg = {TINY_TRAIN}
        r = train(cfg, [0, 1, 2, 3, 4], progress=False, chunk_episodes=2)
        print(json.dumps({{"returns": r.returns.tolist(), "solved": r.solved_episode.tolist()}}))
    """)))
    for out in outs:
        assert out["seeds"] == [0, 1, 2, 3, 4]
        assert out["returns"] == ref["returns"]
        assert out["solved"] == ref["solved"]
