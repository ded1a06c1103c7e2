"""Shard the seed axis of ensemble sweeps over devices and hosts (JAX's own runtime only).

Everything in qjax batches agents on a leading *seed axis* (``jax.vmap`` over seeds). This
module spreads that axis over devices with a one-axis :class:`jax.sharding.Mesh` named
``"seeds"`` and a :class:`jax.sharding.NamedSharding` ``P("seeds")``; XLA then runs each
device's slice of agents in parallel. Agents never communicate: within a host the only
collectives during training are the per-step "any agent still running" reduction and the
hybrid models' packed update gathering blocks across devices (inserted by XLA); across
hosts each process trains its own share, and the only traffic is gathering the results.

One host, several devices::

    mesh = seed_mesh()                       # all devices JAX sees (or seed_mesh(4))
    result = train_sharded(config, seeds, mesh=mesh)   # pads, shards, trains, trims

Several hosts (one process per host, or several processes on one host)::

    initialize_distributed("10.0.0.1:1234", num_processes=N, process_id=i)  # before any JAX
    result = train_distributed(config, seeds)  # this process trains its share of the seeds
                                               # on its local devices; results are gathered
                                               # (process_allgather) so every process holds
                                               # the full per-seed arrays

A seed count that does not divide the device count is padded with *twins* (repeats of
real seeds, which train bit-for-bit like their originals, so a batch that stops early
because every agent is solved stops at the same episode) and trimmed afterwards.

On CPU, JAX sees one device unless told otherwise *before it starts*:
``XLA_FLAGS=--xla_force_host_platform_device_count=4`` (or
``jax.config.update("jax_num_cpu_devices", 4)`` before the first JAX call). Multi-process
CPU runs use JAX's gloo TCP collectives (the default ``jax_cpu_collectives_implementation``
in JAX 0.10). See ``docs/distributed.md``.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from qjax import validate

__all__ = [
    "SEED_AXIS",
    "default_workers",
    "gather",
    "initialize_distributed",
    "join_parts",
    "pad_batch",
    "pad_seeds",
    "padded_length",
    "process_share",
    "seed_mesh",
    "seed_sharding",
    "shard_batch",
    "sharded_vmap",
    "split_jobs",
    "train_concurrently",
    "train_distributed",
    "train_sharded",
    "train_split",
    "trim",
]

#: Name of the mesh axis the seeds are sharded over.
SEED_AXIS = "seeds"


# ----------------------------------------------------------------------------- meshes
def _device_hint() -> str:
    if jax.default_backend() == "cpu":
        return ("on CPU, start the process with XLA_FLAGS=--xla_force_host_platform_device_"
                "count=N (or call jax.config.update('jax_num_cpu_devices', N) before any JAX "
                "call)")
    return "use fewer devices, or run on a machine (or several hosts) with more"


def seed_mesh(n_devices: int | None = None, *, local: bool = False,
              devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A one-axis mesh ``("seeds",)`` over the first ``n_devices`` devices.

    Args:
        n_devices: how many devices (default: all of them). Asking for more than exist
            raises a ``ValueError`` saying how many JAX sees and how to get more.
        local: use only this process's devices (``jax.local_devices()``) instead of the
            global list (``jax.devices()``, every process's devices after
            :func:`initialize_distributed`).
        devices: an explicit device list (overrides ``local``).
    """
    pool = list(devices) if devices is not None else (
        jax.local_devices() if local else jax.devices())
    if n_devices is None:
        n_devices = len(pool)
    n_devices = validate.positive_int(n_devices, "n_devices")
    if n_devices > len(pool):
        kind = "local " if local else ""
        raise ValueError(
            f"asked for {n_devices} devices on the '{SEED_AXIS}' axis but JAX sees only "
            f"{len(pool)} {kind}{jax.default_backend()} device(s) "
            f"({jax.process_count()} process(es)); {_device_hint()}")
    return Mesh(np.asarray(pool[:n_devices]), (SEED_AXIS,))


def seed_sharding(mesh: Mesh) -> NamedSharding:
    """``NamedSharding(mesh, P("seeds"))``: the leading axis of every leaf is split."""
    return NamedSharding(mesh, PartitionSpec(SEED_AXIS))


# ------------------------------------------------------------------- padding, trimming
def padded_length(n: int, multiple: int) -> int:
    """Smallest multiple of ``multiple`` that is >= ``n`` (``n`` >= 1)."""
    n = validate.positive_int(n, "n")
    multiple = validate.positive_int(multiple, "multiple")
    return -(-n // multiple) * multiple


def pad_seeds(seeds: Sequence[int], multiple: int) -> tuple[list[int], int]:
    """Pad a seed list to a multiple of ``multiple`` with twins of its own seeds.

    The padding repeats the list from its start (``seeds[0], seeds[1], ...``): a twin
    trains exactly like its original, so padding changes neither any real agent's result
    nor the episode at which a batch with early exit stops. Train padded lists with
    ``qjax.agents.train_batch`` (``train`` refuses repeated seeds).

    Returns:
        ``(padded_seeds, n)`` where ``n = len(seeds)``; ``trim(x, n)`` drops the twins.
    """
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    target = padded_length(n, multiple)
    return [seeds[i % n] for i in range(target)], n


def pad_batch(tree: Any, multiple: int) -> tuple[Any, int]:
    """Pad every leaf's leading axis to a multiple of ``multiple`` by repeating rows
    cyclically from row 0 (typed PRNG key arrays included).

    Returns:
        ``(padded_tree, n)`` with ``n`` the original leading size (all leaves must agree).
    """
    leaves = jax.tree.leaves(tree)
    if not leaves:
        raise ValueError("pad_batch needs at least one array leaf")
    sizes = {np.shape(x)[0] if np.ndim(x) else None for x in leaves}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(f"every leaf needs the same leading (seed) axis, got sizes {sizes}")
    (n,) = sizes
    target = padded_length(n, multiple)
    if target == n:
        return tree, n
    idx = np.arange(target) % n
    return jax.tree.map(lambda x: x[idx] if isinstance(x, jax.Array) else np.asarray(x)[idx],
                        tree), n


def trim(tree: Any, n: int) -> Any:
    """Keep the first ``n`` rows of every leaf (undo :func:`pad_batch` / :func:`pad_seeds`)."""
    return jax.tree.map(lambda x: x[:n], tree)


# --------------------------------------------------------------------- sharding, gather
def shard_batch(tree: Any, mesh: Mesh) -> Any:
    """``jax.device_put`` every leaf onto ``seed_sharding(mesh)``.

    The leading size must be a multiple of the mesh size (pad first); anything else is
    refused with the sizes involved. With a mesh spanning several processes every process
    must pass the same values (JAX checks this).
    """
    size = mesh.devices.size
    for x in jax.tree.leaves(tree):
        if np.ndim(x) == 0 or np.shape(x)[0] % size:
            raise ValueError(f"leading (seed) axis of a leaf with shape {np.shape(x)} does not "
                             f"divide the {size} devices of the mesh; pad it first "
                             "(pad_batch / pad_seeds)")
    return jax.device_put(tree, seed_sharding(mesh))


def gather(tree: Any, *, tiled: bool = True) -> Any:
    """Bring a (possibly sharded, possibly multi-process) pytree to host numpy arrays.

    In one process this is ``jax.device_get``. With several processes it is
    ``jax.experimental.multihost_utils.process_allgather``: a global array (sharded over
    every process's devices) comes back whole; a process-local array (each process's own
    share, same shape everywhere) is concatenated over processes in process order along
    axis 0 (``tiled=True``) or stacked on a new axis 0 (``tiled=False``).
    """
    if jax.process_count() == 1:
        return jax.tree.map(np.asarray, jax.device_get(tree))
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(tree, tiled=tiled)


def sharded_vmap(fn: Callable, *, mesh: Mesh | None = None) -> Callable:
    """``jit(vmap(fn))`` over the seed axis, sharded over ``mesh``.

    Every positional argument of the returned function is batched on axis 0 (close over
    unbatched ones with ``functools.partial``). It pads the batch to the mesh size, places
    it with :func:`shard_batch`, runs, and trims the outputs back (still on device; use
    :func:`gather` for numpy). ``mesh=None`` runs unsharded (plain ``jit(vmap(fn))``).
    """
    batched = jax.jit(jax.vmap(fn))

    @functools.wraps(fn)
    def run(*args):
        if mesh is None:
            return batched(*args)
        padded, n = pad_batch(args, mesh.devices.size)
        return trim(batched(*shard_batch(padded, mesh)), n)

    return run


# ------------------------------------------------------------------- ensemble training
def _trim_result(result, n: int, seeds: Sequence[int]):
    return dataclasses.replace(
        result, seeds=np.asarray(seeds[:n]), returns=np.asarray(result.returns)[:n],
        solved_episode=np.asarray(result.solved_episode)[:n],
        actor_params=trim(result.actor_params, n), critic_params=trim(result.critic_params, n),
        state=trim(result.state, n) if result.state is not None else None)


def train_sharded(config, seeds: Sequence[int], *, mesh: Mesh | None = None,
                  n_devices: int | None = None, **train_kwargs):
    """:func:`qjax.agents.train` with the seed axis sharded over the devices of ``mesh``.

    Pads the seeds with twins to a multiple of the device count, trains them as one batch
    (``qjax.agents.train_batch`` with ``sharding=seed_sharding(mesh)``), and trims the
    result back to the requested seeds. Per-seed results equal the unsharded run's.

    Args:
        config: a ``qjax.agents.TrainConfig``.
        seeds: distinct non-negative integer seeds.
        mesh: the seed mesh (default ``seed_mesh(n_devices, local=True)``).
        n_devices: devices to use when ``mesh`` is None (default: all local devices).
        **train_kwargs: passed on (``progress``, ``chunk_episodes``, ``out_dir``, ...).
    Returns:
        ``qjax.agents.EnsembleResult`` for exactly ``seeds``.
    """
    from qjax.agents import train_batch, validate_seeds

    seeds = validate_seeds(seeds)
    mesh = mesh if mesh is not None else seed_mesh(n_devices, local=True)
    padded, n = pad_seeds(seeds, mesh.devices.size)
    result = train_batch([config] * len(padded), padded, sharding=seed_sharding(mesh),
                         **train_kwargs)
    return _trim_result(result, n, seeds)


def process_share(seeds: Sequence[int], *, multiple: int = 1,
                  process_index: int | None = None,
                  process_count: int | None = None) -> tuple[list[int], int]:
    """This process's contiguous block of seeds for a multi-process sweep.

    The list is padded with twins (:func:`pad_seeds`) to a multiple of
    ``process_count * multiple`` so every process gets the same number (which
    ``process_allgather`` needs) and that number divides its local devices (``multiple``).

    Returns:
        ``(local_seeds, n)`` with ``n = len(seeds)``; concatenating every process's block in
        process order and trimming to ``n`` gives back ``seeds``.
    """
    pi = jax.process_index() if process_index is None else process_index
    pc = jax.process_count() if process_count is None else process_count
    if not 0 <= pi < pc:
        raise ValueError(f"process_index {pi} is not in [0, {pc})")
    padded, n = pad_seeds(seeds, pc * multiple)
    per = len(padded) // pc
    return padded[pi * per:(pi + 1) * per], n


def train_distributed(config, seeds: Sequence[int], *, n_local_devices: int | None = None,
                      **train_kwargs):
    """Train ``seeds`` over every process of a ``jax.distributed`` job; gather the results.

    Each process trains its :func:`process_share` of the seeds on its own local devices
    (sharded over them), then the per-seed arrays (``returns``, ``solved_episode``, and the
    final ``actor_params`` / ``critic_params``) are gathered with ``process_allgather`` so
    that every process returns the full result, in seed order. No collective runs during
    training. In a single process this is :func:`train_sharded` over the local devices.

    Each process's batch holds only its share of the seeds; as with :func:`train_split`,
    the per-seed returns and solve episodes are the single-process run's, bit for bit (an
    agent's training does not depend on which agents share its batch;
    ``tests/test_parallel.py``).

    Returns:
        ``qjax.agents.EnsembleResult`` (``state`` is None; ``episodes_run`` is the maximum
        over processes; ``wall_time_s`` this process's).
    """
    from qjax.agents import train_batch, validate_seeds

    seeds = validate_seeds(seeds)
    mesh = seed_mesh(n_local_devices, local=True)
    local_seeds, n = process_share(seeds, multiple=mesh.devices.size)
    local_padded, _ = pad_seeds(local_seeds, mesh.devices.size)
    result = train_batch([config] * len(local_padded), local_padded,
                         sharding=seed_sharding(mesh), **train_kwargs)
    per_seed = {"returns": np.asarray(result.returns),
                "solved_episode": np.asarray(result.solved_episode, np.int32),
                "actor_params": jax.device_get(result.actor_params),
                "critic_params": jax.device_get(result.critic_params),
                "episodes_run": np.asarray([result.episodes_run], np.int32)}
    full = gather(per_seed, tiled=True)
    all_seeds, _ = pad_seeds(seeds, jax.process_count() * mesh.devices.size)
    return dataclasses.replace(
        result, seeds=np.asarray(all_seeds[:n]), returns=np.asarray(full["returns"])[:n],
        solved_episode=np.asarray(full["solved_episode"]).astype(int)[:n],
        actor_params=trim(full["actor_params"], n), critic_params=trim(full["critic_params"], n),
        episodes_run=int(np.max(full["episodes_run"])), state=None)


# ------------------------------------------------------------------ concurrent runs
def default_workers() -> int:
    """Concurrent training runs by default: the CPU cores this process may use (a batch's
    episode loop runs on one core)."""
    from qjax.agents.train import usable_cores

    return usable_cores()


def train_concurrently(jobs: Sequence[dict], *, workers: int | None = None) -> list:
    """Run independent :func:`qjax.agents.train` calls on ``workers`` threads at once.

    Each job is the keyword arguments of one ``train`` call (``config``, ``seeds`` and any
    of ``out_dir``, ``resume``, ``progress``, ``chunk_episodes``, ``desc``, ...). Jobs start
    in list order (put the longest first), each on the next free thread; a compiled JAX
    program releases the GIL while it runs, so separate batches use separate cores. A
    job's result is the result of running it alone, bit for bit: no job shares a batch,
    a program or a random key with another (only the compile cache).

    If a job raises (or the caller is interrupted, ``KeyboardInterrupt``), every other job
    stops after its current chunk and checkpoint (:class:`qjax.agents.train.TrainingStopped`),
    the jobs not started yet never start, and the first error is raised once all threads
    have stopped: nothing runs on after the call returns.

    Args:
        jobs: one dict of ``train`` keyword arguments per run.
        workers: concurrent runs (default :func:`default_workers`).
    Returns:
        The ``EnsembleResult`` of each job, in ``jobs`` order.
    """
    import signal
    import threading
    from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait

    from qjax.agents import train
    from qjax.agents.train import TrainingStopped

    jobs = [dict(j) for j in jobs]
    for i, j in enumerate(jobs):
        missing = {"config", "seeds"} - set(j)
        if missing:
            raise ValueError(f"jobs[{i}] lacks {', '.join(sorted(missing))}")
        if "stop" in j:
            raise ValueError(f"jobs[{i}]: 'stop' is set by train_concurrently")
    workers = default_workers() if workers is None else validate.positive_int(workers,
                                                                               "workers")
    stop = threading.Event()

    def run(j):
        if stop.is_set():
            return None
        return train(**j, stop=stop)

    pool = ThreadPoolExecutor(max_workers=min(workers, len(jobs)) or 1,
                              thread_name_prefix="qjax-train")
    futures = [pool.submit(run, j) for j in jobs]
    # Ctrl-C raises KeyboardInterrupt in the main thread while the jobs run, even where the
    # process started with SIGINT ignored (as a lone run's checkpoint saves take it too);
    # the main thread waits in short slices, so a signal the OS delivered to a worker
    # thread is acted on within one slice
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.default_int_handler) if main else None
    try:
        while True:
            done, pending = wait(futures, timeout=0.1, return_when=FIRST_EXCEPTION)
            if not pending or any(f.exception() is not None for f in done):
                break
    except BaseException:  # the caller was interrupted: stop the jobs, then re-raise
        stop.set()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        if main:  # (None: a handler not set from Python; the default stands in)
            signal.signal(signal.SIGINT, signal.SIG_DFL if previous is None else previous)
    if any(f.done() and f.exception() is not None for f in futures):
        stop.set()
    pool.shutdown(wait=True, cancel_futures=True)
    errors = [f.exception() for f in futures if not f.cancelled() and f.exception()]
    if errors:  # the error that stopped the others, not their TrainingStopped
        raise next((e for e in errors if not isinstance(e, TrainingStopped)), errors[0])
    return [f.result() for f in futures]


def train_split(config, seeds: Sequence[int], *, parts: int, workers: int | None = None,
                out_dir=None, **train_kwargs):
    """Train ``seeds`` as ``parts`` separate batches of consecutive seeds, at once
    (:func:`train_concurrently`), and join the results in seed order.

    Faster than one batch where one batch's episode loop keeps a single core busy, and
    the one-batch run's returns and solve episodes bit for bit: an agent's training does
    not depend on which agents share its batch (``tests/agents/test_train.py``; ``python
    -m benchmarks.floor --split`` compares the full study); the split is part of the run:
    with ``out_dir`` each part has its own run directory ``out_dir/part_<k>`` recording
    its seeds, and a resumed run must use the same ``parts``.

    Returns:
        ``qjax.agents.EnsembleResult`` for exactly ``seeds`` (``state`` None,
        ``episodes_run`` the longest part's, ``wall_time_s`` the whole call's).
    """
    t0 = time.perf_counter()
    results = train_concurrently(split_jobs(config, seeds, parts=parts, out_dir=out_dir,
                                            **train_kwargs), workers=workers)
    return join_parts(results, wall_time_s=time.perf_counter() - t0)


def split_jobs(config, seeds: Sequence[int], *, parts: int, out_dir=None,
               **train_kwargs) -> list[dict]:
    """The :func:`train_concurrently` jobs of :func:`train_split`: ``parts`` batches of
    consecutive seeds (``np.array_split``), part ``k`` in ``out_dir/part_<k>``."""
    from pathlib import Path

    from qjax.agents import validate_seeds

    seeds = validate_seeds(seeds)
    parts = validate.integer(parts, "parts", lo=1, hi=len(seeds))
    blocks = [list(b) for b in np.array_split(np.asarray(seeds), parts)]
    return [dict(train_kwargs, config=config, seeds=[int(s) for s in b],
                 **({"out_dir": Path(out_dir) / f"part_{k}"} if out_dir is not None else {}))
            for k, b in enumerate(blocks)]


def join_parts(results: Sequence, *, wall_time_s: float):
    """One ``EnsembleResult`` of the parts of a split run, in part order (``state`` None,
    ``episodes_run`` the longest part's)."""
    from qjax.agents.train import CollapseDiagnostics

    def cat(*xs):
        return np.concatenate([np.asarray(x) for x in xs])

    diags = [r.diagnostics for r in results]
    return dataclasses.replace(
        results[0], seeds=cat(*(r.seeds for r in results)),
        returns=cat(*(r.returns for r in results)),
        solved_episode=cat(*(r.solved_episode for r in results)),
        actor_params=jax.tree.map(cat, *(r.actor_params for r in results)),
        critic_params=jax.tree.map(cat, *(r.critic_params for r in results)),
        episodes_run=max(r.episodes_run for r in results),
        wall_time_s=wall_time_s, state=None,
        diagnostics=(CollapseDiagnostics(*(cat(*f) for f in zip(*diags)))
                     if all(d is not None for d in diags) else None),
        chunk_time_s=max(r.chunk_time_s for r in results))


# ------------------------------------------------------------------ multi-process setup
def initialize_distributed(coordinator_address: str | None = None,
                           num_processes: int | None = None, process_id: int | None = None,
                           *, local_device_count: int | None = None,
                           initialization_timeout: int = 300) -> None:
    """``jax.distributed.initialize`` with qjax's defaults; call it before any JAX work.

    Args:
        coordinator_address: ``"host:port"`` of process 0 (or ``JAX_COORDINATOR_ADDRESS``).
        num_processes, process_id: this job's size and this process's rank (``None``:
            auto-detected on SLURM / Open MPI / TPU pods, as JAX does).
        local_device_count: on CPU, how many devices this process exposes
            (``jax_num_cpu_devices``); ignored on accelerators.
        initialization_timeout: seconds to wait for every process to connect.
    """
    if local_device_count is not None:
        jax.config.update("jax_num_cpu_devices", int(local_device_count))
    jax.distributed.initialize(coordinator_address=coordinator_address,
                               num_processes=num_processes, process_id=process_id,
                               initialization_timeout=initialization_timeout)
