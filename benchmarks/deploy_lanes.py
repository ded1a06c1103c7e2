"""Deployment batch in refilled lanes against one whole batch: ``qjax.transfer.make_batch_fn``.

    python -m benchmarks.deploy_lanes [--quick] [--ansatz skolik:3] [--run RUN_DIR]
        [--agents 50] [--episodes 10] [--shots 128,256,512,1024] [--frequency 50]
        [--lanes 128,512] [--out runs/benchmarks/deploy_lanes.json]

One inference frequency of the deployment ``experiments.ansatz_scaling`` runs: ``--agents``
actors (the first seeds of a trainer run directory ``--run``, or freshly initialised ones)
x ``--shots`` x ``--episodes`` sampled-policy episodes on ``IQMFakeAdonis`` noise
(``qjax.transfer.deployment_noise``). The peer is the whole batch (``lanes=None``): one
``vmap`` in which every episode costs a step until the batch's longest ends; each
``--lanes`` W runs W episodes at a time, a finished episode's lane taking the next. Each
contestant is timed after a warm-up call (compilation excluded); every contestant's steps
must equal the whole batch's (else the benchmark fails), and their sum is reported.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks._common import base_parser, fmt_ratio, time_call, write_json


def _agents(ansatz: str, run, n: int):
    from qjax.agents import TrainConfig
    from qjax.transfer import load_agents

    if run is not None:
        import json
        from pathlib import Path

        seeds = json.loads((Path(run) / "run.json").read_text())["seeds"][:n]
        batch = load_agents({0.0: run}, seeds)  # the key (f_train) is not used here
        return batch.actor, batch.actor_params, np.asarray(seeds)
    cfg = TrainConfig(model="hybrid_ps", ansatz=ansatz, shots=1024)
    actor, _ = cfg.make_models()
    params = jax.vmap(lambda k: actor.init(k, jnp.zeros(4), jax.random.key(0)))(
        jax.random.split(jax.random.key(0), n))
    return actor, params, np.arange(n)


def main(argv=None) -> int:
    from qjax.env import CartPoleParams
    from qjax.transfer import deployment_noise, make_batch_fn

    p = base_parser("deploy_lanes", __doc__.splitlines()[0])
    p.add_argument("--ansatz", default="skolik:3")
    p.add_argument("--run", default=None, help="trainer run directory of trained agents")
    p.add_argument("--agents", type=int, default=50)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--shots", default="128,256,512,1024")
    p.add_argument("--frequency", type=float, default=50.0)
    p.add_argument("--lanes", default="128,512")
    args = p.parse_args(argv)
    if args.quick:
        args.agents, args.episodes, args.shots, args.lanes = 2, 2, "128", "3"
    shots = [int(s) for s in args.shots.split(",")]
    lanes = [int(w) for w in args.lanes.split(",")]
    actor, params, seeds = _agents(args.ansatz, args.run, args.agents)
    n = len(seeds)
    noise, _ = deployment_noise(args.ansatz, "fake_adonis")
    env = CartPoleParams(frequency_hz=args.frequency)
    call = (jax.random.key(0), params, jnp.full(n, round(1000 * args.frequency), jnp.uint32),
            jnp.asarray(seeds, jnp.uint32), jnp.asarray([False]),
            jnp.asarray(shots, jnp.uint32))
    repeats = args.repeats or (1 if args.quick else 2)
    rows, whole = [], None
    for w in [None, *lanes]:
        fn = make_batch_fn(actor, env, noise, episodes=args.episodes, lanes=w)
        out = {}

        def run(fn=fn, out=out):
            out["steps"] = np.asarray(fn(*call))  # the host copy blocks until ready

        t = time_call(run, repeats=repeats)
        steps = out["steps"]
        if whole is None:
            whole = steps
        elif not np.array_equal(steps, whole):
            raise SystemExit(f"lanes={w}: steps differ from the whole batch's")
        rows.append({"lanes": w, "episodes": int(steps.size), "steps_sum": int(steps.sum()),
                     "steps_max": int(steps.max()), **t.as_dict()})
    base = rows[0]["median_s"]
    print(f"{args.ansatz} deployment at {args.frequency:g} Hz: {rows[0]['episodes']} episodes"
          f" ({n} agents x {len(shots)} shot counts x {args.episodes}), mean "
          f"{rows[0]['steps_sum'] / rows[0]['episodes']:.1f} steps, longest "
          f"{rows[0]['steps_max']}; agents {'from ' + args.run if args.run else 'untrained'}")
    print("| lanes | s (median) | whole batch / this |")
    print("|---|---:|---:|")
    for r in rows:
        r["ratio_vs_whole"] = base / r["median_s"]
        print(f"| {r['lanes'] or 'whole batch'} | {r['median_s']:.2f} | "
              f"{fmt_ratio(r['ratio_vs_whole'])} |")
    write_json(args.out, {"ansatz": args.ansatz, "run": args.run, "frequency_hz": args.frequency,
                          "shots": shots, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
