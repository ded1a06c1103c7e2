"""CartPole environment steps/s: qjax vs gymnax CartPole-v1 vs Gymnasium's CartPoleVectorEnv.

    python -m benchmarks.env_speed [--quick] [--out runs/benchmarks/env_speed.json]

For each batch size (1, 50, 1024, 16384) every JAX contestant runs one jitted
``lax.scan`` over many steps of ``vmap``-ed environments with random actions, so the
timing measures steps, not Python dispatch; compile time is measured ahead of time and
reported in its own column. The columns:

* ``qjax``: :func:`qjax.env.step` plus an auto-reset every step, the semantics of gymnax's
  ``step`` (which also draws a fresh reset state every step and selects it on ``done``).
  The fresh states are drawn in one batched ``uniform(-0.05, 0.05)`` call, the
  distribution of :func:`qjax.env.reset`; this is the column the target ratio uses.
* ``qjax_vmap_reset``: the same, but the fresh states come from ``vmap(reset)`` over
  ``split(key, B)``, i.e. the same per-environment key splitting gymnax does. On CPU the
  threefry hashing of those keys, not the physics, is most of the cost of both.
* ``qjax_noreset``: :func:`qjax.env.step` alone (the episodic trainers mask finished
  episodes instead of resetting them), i.e. the pure dynamics cost.
* ``gymnax``: ``gymnax.make("CartPole-v1")``, its 1.0 ``step`` (six return values).
* ``gymnasium_vec``: ``CartPoleVectorEnv(num_envs=B)`` stepped from a Python loop with
  numpy random actions (its own autoreset), capped by a time budget.

Target: qjax >= gymnax at every batch size >= 50.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks._common import (
    base_parser,
    fmt_rate,
    fmt_ratio,
    optional_import,
    skip_line,
    time_call,
    time_compile,
    write_json,
)
from qjax.env import CartPoleParams, CartPoleState, reset, step

BATCH_SIZES = (1, 50, 1024, 16384)


def _scan_length(batch: int, *, quick: bool) -> int:
    """Steps per scan: enough env-steps (~4M) that a call takes tens of milliseconds."""
    total, lo, hi = (2**14, 16, 256) if quick else (2**22, 256, 20_000)
    return int(min(hi, max(lo, total // batch)))


def make_qjax_run(batch: int, n_steps: int, *, auto_reset: str | None):
    """A jittable ``run(key) -> (total_reward, final_state)`` over ``n_steps`` steps.

    Args:
        auto_reset: ``"batched"`` (one uniform draw for all fresh states), ``"vmap"``
            (``vmap(reset)`` over per-environment keys) or ``None`` (no reset).
    """
    if auto_reset not in ("batched", "vmap", None):
        raise ValueError(f"auto_reset must be 'batched', 'vmap' or None, got {auto_reset!r}")
    params = CartPoleParams()
    v_reset = jax.vmap(reset, in_axes=(0, None))
    v_step = jax.vmap(step, in_axes=(None, 0, 0, None))

    def run(key):
        key_init, key_loop = jax.random.split(key)
        _, state = v_reset(jax.random.split(key_init, batch), params)

        def body(carry, _):
            state, key, total = carry
            key, key_act, key_reset = jax.random.split(key, 3)
            action = jax.random.bernoulli(key_act, 0.5, (batch,)).astype(jnp.int32)
            _, new_state, reward, terminated, truncated, _ = v_step(key, state, action, params)
            if auto_reset is not None:
                if auto_reset == "vmap":
                    _, fresh = v_reset(jax.random.split(key_reset, batch), params)
                else:
                    u = jax.random.uniform(key_reset, (4, batch), state.x.dtype,
                                           minval=-0.05, maxval=0.05)
                    fresh = CartPoleState(x=u[0], x_dot=u[1], theta=u[2], theta_dot=u[3],
                                          time=jnp.zeros((batch,), jnp.int32))
                done = terminated | truncated
                new_state = jax.tree.map(
                    lambda f, s: jnp.where(done, f, s), fresh, new_state)
            return (new_state, key, total + reward.sum()), None

        (state, _, total), _ = jax.lax.scan(
            body, (state, key_loop, jnp.zeros((), jnp.float32)), None, length=n_steps)
        return total, state

    return run


def make_gymnax_run(gymnax, batch: int, n_steps: int):
    """The same scan over ``gymnax.make("CartPole-v1")`` (auto-resets inside its ``step``)."""
    env, params = gymnax.make("CartPole-v1")
    v_reset = jax.vmap(env.reset, in_axes=(0, None))
    v_step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def run(key):
        key_init, key_loop = jax.random.split(key)
        _, state = v_reset(jax.random.split(key_init, batch), params)

        def body(carry, _):
            state, key, total = carry
            key, key_act, key_step = jax.random.split(key, 3)
            action = jax.random.bernoulli(key_act, 0.5, (batch,)).astype(jnp.int32)
            out = v_step(jax.random.split(key_step, batch), state, action, params)
            _, new_state, reward = out[0], out[1], out[2]
            return (new_state, key, total + reward.sum()), None

        (state, _, total), _ = jax.lax.scan(
            body, (state, key_loop, jnp.zeros((), jnp.float32)), None, length=n_steps)
        return total, state

    return run


def bench_jax(run, *, batch: int, n_steps: int, repeats: int) -> dict:
    """Compile ahead of time, then time the compiled scan (median of ``repeats``)."""
    key = jax.random.key(0)
    compiled, compile_s = time_compile(jax.jit(run), key)
    timing = time_call(lambda: jax.block_until_ready(compiled(key)), repeats=repeats)
    return {"steps_per_s": batch * n_steps / timing.median, "compile_s": compile_s,
            "scan_steps": n_steps, "timing": timing.as_dict()}


def bench_gymnasium_vec(cls, *, batch: int, repeats: int, budget_s: float) -> dict:
    """Step ``CartPoleVectorEnv`` from Python for about ``budget_s`` per repeat."""
    env = cls(num_envs=batch)
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def steps(n):
        for _ in range(n):
            env.step(rng.integers(0, 2, size=batch))

    t0 = time.perf_counter()
    steps(20)  # warm-up and calibration
    per_step = (time.perf_counter() - t0) / 20
    n = max(10, int(budget_s / max(per_step, 1e-9)))
    timing = time_call(lambda: steps(n), repeats=repeats, warmup=0)
    env.close()
    return {"steps_per_s": batch * n / timing.median, "compile_s": None, "python_steps": n,
            "timing": timing.as_dict()}


def main(argv=None) -> dict:
    p = base_parser("env_speed", __doc__.splitlines()[0])
    p.add_argument("--batch-sizes", type=int, nargs="+", default=None)
    args = p.parse_args(argv)
    repeats = args.repeats or (2 if args.quick else 7)
    batch_sizes = args.batch_sizes or ((1, 50) if args.quick else BATCH_SIZES)
    budget_s = 0.05 if args.quick else 0.5

    gymnax = optional_import("gymnax", hint="install the bench extra: pip install 'qjax[bench]'")
    gym_cartpole = optional_import("gymnasium.envs.classic_control.cartpole",
                                   peer="gymnasium_vec", hint="pip install gymnasium")
    vec_cls = getattr(gym_cartpole, "CartPoleVectorEnv", None) if gym_cartpole else None
    if gym_cartpole is not None and vec_cls is None:
        skip_line("gymnasium_vec", "this Gymnasium has no CartPoleVectorEnv")
    skipped = {}
    if gymnax is None:
        skipped["gymnax"] = "not installed"
    if vec_cls is None:
        skipped["gymnasium_vec"] = "not installed"

    rows = []
    print(f"{'batch':>6} {'qjax':>10} {'vmap_reset':>10} {'noreset':>10} {'gymnax':>10}"
          f" {'gymnasium':>10}"
          f" {'qjax/gymnax':>11} {'qjax/gymnasium':>14} {'compile qjax/gymnax (s)':>24}")
    for batch in batch_sizes:
        n_steps = _scan_length(batch, quick=args.quick)
        row = {"batch": batch}
        for name, mode in (("qjax", "batched"), ("qjax_vmap_reset", "vmap"),
                           ("qjax_noreset", None)):
            row[name] = bench_jax(make_qjax_run(batch, n_steps, auto_reset=mode),
                                  batch=batch, n_steps=n_steps, repeats=repeats)
        row["gymnax"] = (bench_jax(make_gymnax_run(gymnax, batch, n_steps), batch=batch,
                                   n_steps=n_steps, repeats=repeats)
                         if gymnax is not None else None)
        row["gymnasium_vec"] = (bench_gymnasium_vec(vec_cls, batch=batch, repeats=repeats,
                                                    budget_s=budget_s)
                                if vec_cls is not None else None)
        q = row["qjax"]["steps_per_s"]
        row["ratio_vs_gymnax"] = q / row["gymnax"]["steps_per_s"] if row["gymnax"] else None
        row["ratio_vs_gymnasium_vec"] = (q / row["gymnasium_vec"]["steps_per_s"]
                                         if row["gymnasium_vec"] else None)
        for name in ("qjax_vmap_reset", "qjax_noreset"):
            row[f"ratio_{name}_vs_gymnax"] = (row[name]["steps_per_s"]
                                              / row["gymnax"]["steps_per_s"]
                                              if row["gymnax"] else None)
        rows.append(row)
        gx = row["gymnax"]["steps_per_s"] if row["gymnax"] else None
        gv = row["gymnasium_vec"]["steps_per_s"] if row["gymnasium_vec"] else None
        comp = (f"{row['qjax']['compile_s']:.2f}/"
                + (f"{row['gymnax']['compile_s']:.2f}" if row["gymnax"] else "-"))
        print(f"{batch:>6} {fmt_rate(q):>10}"
              f" {fmt_rate(row['qjax_vmap_reset']['steps_per_s']):>10}"
              f" {fmt_rate(row['qjax_noreset']['steps_per_s']):>10}"
              f" {fmt_rate(gx):>10} {fmt_rate(gv):>10} {fmt_ratio(row['ratio_vs_gymnax']):>11}"
              f" {fmt_ratio(row['ratio_vs_gymnasium_vec']):>14} {comp:>24}", flush=True)

    target_rows = [r for r in rows if r["batch"] >= 50 and r["ratio_vs_gymnax"] is not None]
    target = {
        "statement": "qjax steps/s >= gymnax at every batch size >= 50",
        "met": (all(r["ratio_vs_gymnax"] >= 1.0 for r in target_rows)
                if target_rows else None),
        "min_ratio": min((r["ratio_vs_gymnax"] for r in target_rows), default=None),
    }
    print(f"target {target['statement']}: "
          + {True: "MET", False: "MISSED", None: "not measured"}[target["met"]]
          + (f" (min ratio {target['min_ratio']:.2f})" if target["min_ratio"] else ""))
    payload = {"benchmark": "env_speed", "quick": args.quick, "unit": "env-steps/s",
               "repeats": repeats, "rows": rows, "skipped": skipped, "target": target}
    write_json(args.out, payload)
    return payload


if __name__ == "__main__":
    main()
