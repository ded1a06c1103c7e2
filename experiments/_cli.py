"""Argument types and flags the experiment CLIs share: bad input refused at parse time.

Every type is a thin wrapper over :mod:`qjax.validate`, so a flag and the library field it
feeds refuse the same values with the same limit::

    p.add_argument("--episodes", type=_cli.positive_int("--episodes", hi=INT32_MAX))
"""

from __future__ import annotations

import argparse

from qjax import validate

__all__ = ["MAX_SEED_COUNT", "add_shard_flags", "arg", "check_memory", "mesh_from_args",
           "number", "physical_memory_bytes", "positive_float", "positive_int", "seeds",
           "training_memory_bytes"]


def arg(check, name: str, **limits):
    """An argparse ``type=`` from a :mod:`qjax.validate` text parser.

    The ``ValueError`` becomes ``argparse.ArgumentTypeError`` (argparse then prints
    ``error: argument NAME: ...`` and exits 2), with the flag name not repeated.
    """
    def parse(text):
        try:
            return check(text, name, **limits)
        except ValueError as e:
            msg = str(e)
            raise argparse.ArgumentTypeError(msg[len(name) + 1:] if msg.startswith(name + " ")
                                             else msg) from None
    parse.__name__ = name.lstrip("-").replace("-", "_")
    return parse


def positive_int(name: str, *, hi: int | None = None):
    """A flag that takes an integer in ``[1, hi]``."""
    return arg(validate.parse_int, name, lo=1, hi=hi)


def positive_float(name: str, *, hi: float | None = None):
    """A flag that takes a finite number in ``(0, hi]``."""
    return arg(validate.parse_float, name, lo=0.0, hi=hi, lo_open=True)


def number(name: str, **limits):
    """A flag that takes a finite number within ``limits`` (:func:`qjax.validate.number`)."""
    return arg(validate.parse_float, name, **limits)


#: Default seconds between chunk checkpoints of the training CLIs (``--checkpoint-every``):
#: a checkpoint after every 25-episode chunk took about a third of the ensemble study's
#: wall time on the 2-core machine (``benchmarks/README.md``); a killed run loses at most
#: this much training.
CHECKPOINT_EVERY_S = 30.0


def add_checkpoint_flag(p: argparse.ArgumentParser) -> None:
    """``--checkpoint-every SECONDS`` (:func:`qjax.agents.train`'s ``checkpoint_every_s``)."""
    p.add_argument("--checkpoint-every", type=number("--checkpoint-every", lo=0.0),
                   default=CHECKPOINT_EVERY_S, metavar="SECONDS",
                   help="checkpoint a chunk once this many seconds have passed since the "
                        "last checkpoint; the last chunk, and the newest one when training "
                        "stops on an error or Ctrl-C, always (default "
                        f"{CHECKPOINT_EVERY_S:g}; 0: every chunk)")


def ansatz(text: str) -> str:
    """An ``--ansatz`` value: a preset name or ``NAME:N`` for N qubits
    (:func:`qjax.models.ansatz.parse_spec` checks it)."""
    from qjax.models.ansatz import parse_spec

    try:
        parse_spec(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def _parse_seeds(text: str, name: str) -> list[int]:
    text = str(text).strip()
    if "," in text:
        parts = [s for s in text.split(",") if s.strip()]
        values = [validate.parse_int(s, f"{name} entry", lo=0, hi=validate.SEED_MAX)
                  for s in parts]
        return validate.seed_list(values, name=name)
    n = validate.parse_int(text, f"{name} count", lo=1, hi=MAX_SEED_COUNT)
    return list(range(n))


#: Largest ``--seeds N``: every agent holds at least its parameters, optimizer state and
#: returns row (kilobytes), so 2**24 agents already exceed any single host's memory; the
#: commands estimate the memory of smaller counts and refuse what does not fit.
MAX_SEED_COUNT = 2**24

#: ``--seeds``: ``N`` (seeds 0..N-1) or a comma list of distinct seeds in [0, 2**32 - 1].
seeds = arg(_parse_seeds, "--seeds")


# ------------------------------------------------------------------------- sharding flags

def add_shard_flags(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--shard [N]`` (and the multi-process flags) to an experiment CLI.

    ``--shard`` alone shards the seed axis over all local devices, ``--shard N`` over N;
    without it nothing changes (one device, the default). ``--coordinator HOST:PORT
    --num-processes P --process-id I`` join a ``jax.distributed`` job first
    (``docs/distributed.md``).
    """
    g = parser.add_argument_group("sharding (docs/distributed.md)")
    g.add_argument("--shard", nargs="?", type=arg(validate.parse_int, "--shard", lo=0),
                   const=0, default=None, metavar="N",
                   help="shard the seed axis over N devices (no N: all local devices)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="jax.distributed coordinator (process 0's address); enables "
                        "multi-process runs")
    g.add_argument("--num-processes", type=positive_int("--num-processes"), default=None)
    g.add_argument("--process-id", type=arg(validate.parse_int, "--process-id", lo=0),
                   default=None)
    return parser


def mesh_from_args(args: argparse.Namespace):
    """The seed mesh ``--shard`` asked for, or ``None`` (unsharded default).

    Joins the ``jax.distributed`` job first if ``--coordinator`` was given (so call this
    before any other JAX work), and refuses ``--shard N`` beyond the devices JAX sees
    (``ValueError``).
    """
    from qjax import parallel

    if getattr(args, "coordinator", None):
        if args.process_id is not None and args.num_processes is not None \
                and args.process_id >= args.num_processes:
            raise ValueError(f"--process-id must be < --num-processes ({args.num_processes}), "
                             f"got {args.process_id}")
        parallel.initialize_distributed(args.coordinator, args.num_processes, args.process_id)
    shard = getattr(args, "shard", None)
    if shard is None:
        return None
    return parallel.seed_mesh(None if shard == 0 else shard, local=True)



# ------------------------------------------------------------------------- memory

#: Bytes per agent of a training batch: ~40 per parameter (parameters, both Adam moments
#: and the update's copies), ~512 per step of an episode (the trajectory and its block
#: sums) and 12 per episode (the returns, on the host and filled); measured peak RSS of
#: 8 vs 1024 agents on CPU: classical 2.4 MB, hybrid_ps 0.28 MB per agent at 500 steps.
_BYTES_PER_PARAM, _BYTES_PER_STEP, _BYTES_PER_EPISODE = 40, 512, 12
_BASE_BYTES = 1 << 30  # the process with JAX, XLA and the compiled programs


def training_memory_bytes(configs, n_agents: int) -> int:
    """Estimated peak memory (bytes) of training ``n_agents`` agents of each config in
    ``configs`` one config after another (the largest batch counts)."""
    import jax
    import jax.numpy as jnp

    worst = 0
    for c in configs:
        actor, critic = c.make_models()
        n_params = 0
        for module in (actor, critic):
            shapes = jax.eval_shape(module.init, jax.random.key(0), jnp.zeros((4,)),
                                    jax.random.key(0))
            n_params += sum(int(x.size) for x in jax.tree.leaves(shapes))
        per_agent = (_BYTES_PER_PARAM * n_params + _BYTES_PER_STEP * c.max_steps
                     + _BYTES_PER_EPISODE * c.episodes)
        worst = max(worst, per_agent * n_agents)
    return _BASE_BYTES + worst


def physical_memory_bytes() -> int:
    """This machine's RAM in bytes."""
    import os

    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(configs, n_agents: int) -> None:
    """Refuse (``ValueError``, saying the estimate) a run that cannot fit in this machine's
    memory."""
    need, have = training_memory_bytes(configs, n_agents), physical_memory_bytes()
    if need > have:
        raise ValueError(f"training {n_agents} agents needs an estimated {need / 2**30:.1f} GiB "
                         f"of memory, this machine has {have / 2**30:.1f} GiB: use fewer "
                         "--seeds (or fewer --episodes / steps per episode), or shard the "
                         "seeds over hosts")


def add_env_flags(p: argparse.ArgumentParser) -> None:
    """``--frequency`` and ``--episode-seconds``, the CartPole flags every study shares."""
    p.add_argument("--frequency", type=positive_float("--frequency"), default=50.0,
                   help="control frequency in Hz (default 50; 33 means 100/3)")
    p.add_argument("--episode-seconds", type=positive_float("--episode-seconds"),
                   default=10.0, help="simulated seconds per episode (default 10)")
