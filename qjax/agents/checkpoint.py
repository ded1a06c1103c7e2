"""Orbax checkpoints: chunk checkpoints for ``--resume`` and one checkpoint per agent.

Layout of a run directory (brax style: the config is stored beside the parameters, so an
agent can be rebuilt from disk alone, without the training code)::

    out_dir/
      run.json                 configs + seeds of the run (a different run is refused)
      state/<episodes>/        orbax CheckpointManager: batched TrainState + returns so far
        qjax_manifest.json     size and SHA-256 of every file above, written after the save
      agents/seed_<s>/
        params/                orbax StandardCheckpointer: {"actor": ..., "critic": ...}
        config.json            TrainConfig.to_dict()
        meta.json              {"seed", "solved_episode", "format"}
        qjax_manifest.json     size and SHA-256 of every file above

Integrity: a checkpoint counts only once its manifest is written, after orbax has committed
the save; anything it lists that is missing, resized or changed (a bit flip, a truncation)
makes the checkpoint corrupt. :func:`restore_chunk` verifies before restoring: it falls back
to the newest intact chunk (with a :class:`CheckpointWarning`) and refuses
(:class:`CheckpointError`, naming the file) when none is intact; it rewrites missing or
corrupt agent checkpoints from the chunk state. Orbax's partial ``*.orbax-checkpoint-tmp*``
directories (a save cut short) are removed before a resume.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
import signal
import threading
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from qjax.agents.config import TrainConfig

__all__ = [
    "AgentCheckpoint",
    "CheckpointError",
    "CheckpointWarning",
    "RunStatus",
    "agent_dir",
    "check_run_dir",
    "discard_run",
    "load_agent",
    "restore_chunk",
    "run_status",
    "save_checkpoint",
    "save_chunk",
    "start_run_dir",
    "verify_manifest",
]

FORMAT = 1


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupted, or belongs to a different run."""


class CheckpointWarning(UserWarning):
    """A resume that skipped a corrupt chunk or rewrote an agent checkpoint."""


MANIFEST = "qjax_manifest.json"
_TMP_MARK = ".orbax-checkpoint-tmp"
_HASH_BLOCK = 1 << 20


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_HASH_BLOCK):
            h.update(block)
    return h.hexdigest()


def _write_manifest(d: Path) -> None:
    """List every file under ``d`` with its size and SHA-256; written last, atomically."""
    files = {}
    for f in sorted(p for p in d.rglob("*") if p.is_file() and p.name != MANIFEST):
        files[f.relative_to(d).as_posix()] = {"size": f.stat().st_size, "sha256": _sha256(f)}
    tmp = d / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps({"format": FORMAT, "files": files}, indent=1))
    os.replace(tmp, d / MANIFEST)


def verify_manifest(d) -> str | None:
    """``None`` if the checkpoint directory ``d`` matches its manifest, else what is wrong
    (one line naming the file)."""
    d = Path(d)
    path = d / MANIFEST
    if not path.is_file():
        return f"{path} is missing (the save did not finish)"
    try:
        files = json.loads(path.read_text())["files"]
        items = [(str(k), int(v["size"]), str(v["sha256"])) for k, v in files.items()]
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        return f"{path} is unreadable ({type(e).__name__})"
    if not items:
        return f"{path} lists no files"
    for rel, size, digest in items:
        f = d / rel
        if not f.is_file():
            return f"{f} is missing"
        if f.stat().st_size != size:
            return f"{f} has {f.stat().st_size} bytes, expected {size} (truncated or altered)"
        if _sha256(f) != digest:
            return f"{f} does not match its checksum (altered or corrupted)"
    return None


#: Orbax's checkpointers are not safe to run from two threads at once (concurrent saves of
#: different run directories lose each other's temporary files): every orbax call of this
#: module holds this lock (runs on other threads: :func:`qjax.parallel.train_concurrently`).
_ORBAX = threading.RLock()


@contextlib.contextmanager
def _finish_before_interrupt():
    """Hold a SIGINT (Ctrl-C) that arrives during a save until the save is complete, then
    raise ``KeyboardInterrupt``: a save is never cut short by Ctrl-C, and orbax's
    background threads are not left writing while the interpreter shuts down."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if pending:
        raise KeyboardInterrupt


def _remove_partial_saves(d: Path) -> None:
    """Delete orbax's ``*.orbax-checkpoint-tmp*`` directories (saves cut short) under ``d``."""
    if not d.is_dir():
        return
    for p in sorted(d.rglob(f"*{_TMP_MARK}*"), key=lambda p: -len(p.parts)):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        elif p.exists():
            p.unlink()


@dataclasses.dataclass(frozen=True)
class AgentCheckpoint:
    """One trained agent, restorable for inference without the training code.

    Attributes:
        config: the run's :class:`TrainConfig` (rebuilds the modules:
            ``config.make_models()``).
        actor_params, critic_params: flax variable dicts (numpy leaves).
        solved_episode: 1-based solve episode, -1 if unsolved at the cap.
        seed: the agent's seed.
    """

    config: TrainConfig
    actor_params: Any
    critic_params: Any
    solved_episode: int
    seed: int


def _abs(path) -> Path:
    return Path(path).expanduser().resolve()


def agent_dir(out_dir, seed: int) -> Path:
    return _abs(out_dir) / "agents" / f"seed_{int(seed)}"


def save_checkpoint(out_dir, *, seed: int, config: TrainConfig, actor_params, critic_params,
                    solved_episode: int) -> Path:
    """Write ``agents/seed_<seed>/`` under ``out_dir`` (overwriting it); returns its path."""
    with _ORBAX, _finish_before_interrupt():
        d = agent_dir(out_dir, seed)
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        params = jax.tree.map(np.asarray, {"actor": actor_params, "critic": critic_params})
        ckptr = ocp.StandardCheckpointer()
        ckptr.save(d / "params", params)
        ckptr.wait_until_finished()
        (d / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
        (d / "meta.json").write_text(json.dumps(
            {"seed": int(seed), "solved_episode": int(solved_episode), "format": FORMAT}))
        _write_manifest(d)
    return d


def load_agent(out_dir, seed: int) -> AgentCheckpoint:
    """Restore the agent of ``seed`` from a run directory (or from ``agents/seed_<s>``'s
    parent run directory).

    The directory is checked against its manifest first, and its ``config.json`` is read
    as data (a noise profile it names must be one of qjax's; nothing it says is imported).

    Raises:
        CheckpointError: missing, altered or unreadable files, or a config that is not
            qjax's.
    """
    d = agent_dir(out_dir, seed)
    if not d.is_dir():
        raise CheckpointError(f"no checkpoint for seed {seed} under {_abs(out_dir)} "
                              f"(expected {d})")
    problem = verify_manifest(d)
    if problem is not None:
        raise CheckpointError(f"checkpoint {d} is corrupted: {problem}")
    try:
        stored = json.loads((d / "config.json").read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"checkpoint {d} is corrupted: config.json: {e}") from e
    try:
        config = TrainConfig.from_dict(stored)
    except (ValueError, TypeError) as e:
        raise CheckpointError(f"checkpoint {d}: config.json is not a qjax TrainConfig: "
                              f"{e}") from e
    try:
        meta = json.loads((d / "meta.json").read_text())
        with _ORBAX:
            params = ocp.StandardCheckpointer().restore(d / "params")
    except Exception as e:
        raise CheckpointError(f"checkpoint {d} is corrupted or unreadable: "
                              f"{type(e).__name__}: {e}") from e
    if int(meta.get("seed", -1)) != int(seed) or "actor" not in params or "critic" not in params:
        raise CheckpointError(f"checkpoint {d} is inconsistent (meta {meta})")
    # rebuild the exact pytree structure of freshly initialised modules
    actor_params = _match_structure(params["actor"], config, "actor", d)
    critic_params = _match_structure(params["critic"], config, "critic", d)
    return AgentCheckpoint(config=config, actor_params=actor_params,
                           critic_params=critic_params,
                           solved_episode=int(meta["solved_episode"]), seed=int(seed))


def _match_structure(restored, config: TrainConfig, which: str, where: Path):
    import jax.numpy as jnp

    actor, critic = config.make_models()
    module = actor if which == "actor" else critic
    template = jax.eval_shape(module.init, jax.random.key(0), jnp.zeros((4,)),
                              jax.random.key(0))
    flat_t = jax.tree_util.tree_flatten_with_path(template)[0]
    try:
        out = jax.tree.map(lambda t, r: np.asarray(r), template, restored)
    except Exception as e:
        raise CheckpointError(f"checkpoint {where}: {which} parameters do not match the "
                              f"{config.model} model ({e})") from e
    for (path, t), r in zip(flat_t, jax.tree.leaves(out)):
        if t.shape != r.shape:
            raise CheckpointError(f"checkpoint {where}: {which} parameter "
                                  f"{jax.tree_util.keystr(path)} has shape {r.shape}, "
                                  f"expected {t.shape}")
    return out


# ---------------------------------------------------------------------------- run dirs

def _run_record(configs: Sequence[TrainConfig], seeds: Sequence[int]) -> dict:
    cfgs = [c.to_dict() for c in configs]
    if all(c == cfgs[0] for c in cfgs):
        cfgs = cfgs[:1]
    return {"format": FORMAT, "configs": cfgs, "seeds": [int(s) for s in seeds]}


def _with_defaults(stored: dict) -> dict:
    """``stored`` with each config read back through :class:`TrainConfig` (data only), so
    fields added to the config since the run was written take their defaults (every new
    field's default reproduces the earlier behaviour). Unreadable configs stay as stored."""
    cfgs = stored.get("configs")
    if not (isinstance(cfgs, list) and all(isinstance(c, dict) for c in cfgs)):
        return stored
    try:
        cfgs = [TrainConfig.from_dict(c).to_dict() for c in cfgs]
    except (TypeError, ValueError):
        return stored
    return {**stored, "configs": cfgs}


def check_run_dir(out_dir, configs: Sequence[TrainConfig] | TrainConfig,
                  seeds: Sequence[int]) -> None:
    """Refuse ``out_dir`` if it holds a different run (config or seeds) or an unreadable
    ``run.json``. An empty or absent directory passes."""
    if isinstance(configs, TrainConfig):
        configs = [configs] * len(seeds)
    path = _abs(out_dir) / "run.json"
    if not path.exists():
        state_dir = _abs(out_dir) / "state"
        if state_dir.exists() and any(state_dir.iterdir()):
            raise CheckpointError(f"{_abs(out_dir)} holds checkpoints but no run.json: "
                                  "refusing to mix runs; use another --out")
        return
    try:
        stored = json.loads(path.read_text())
    except Exception as e:
        raise CheckpointError(f"{path} is corrupted: {e}") from e
    want = _run_record(configs, seeds)
    stored = _with_defaults(stored)
    if stored != want:
        diffs = []
        if stored.get("seeds") != want["seeds"]:
            diffs.append(f"seeds {stored.get('seeds')} != {want['seeds']}")
        sc, wc = stored.get("configs"), want["configs"]
        if sc != wc:
            if isinstance(sc, list) and sc and isinstance(sc[0], dict):
                diffs += [f"{k}: stored {sc[0].get(k)!r} != {v!r}" for k, v in wc[0].items()
                          if sc[0].get(k) != v]
            else:
                diffs.append("configs differ")
        raise CheckpointError(
            f"{_abs(out_dir)} holds a different run's checkpoint ({'; '.join(diffs)}); "
            "use another output directory")


def start_run_dir(out_dir, configs: Sequence[TrainConfig], seeds: Sequence[int]) -> None:
    """Start a fresh run in ``out_dir``: write ``run.json`` and drop stale checkpoints of the
    same run (a run that is not resumed starts over)."""
    d = _abs(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    for sub in ("state", "agents"):
        if (d / sub).exists():
            shutil.rmtree(d / sub)
    (d / "run.json").write_text(json.dumps(_run_record(configs, seeds), indent=2))


def discard_run(out_dir) -> None:
    """Delete the run in ``out_dir`` (``run.json``, ``state/``, ``agents/``); other files
    stay."""
    d = _abs(out_dir)
    for sub in ("state", "agents"):
        if (d / sub).exists():
            shutil.rmtree(d / sub)
    if (d / "run.json").exists():
        (d / "run.json").unlink()


@dataclasses.dataclass(frozen=True)
class RunStatus:
    """How far the run stored in a directory got.

    Attributes:
        episodes_done: episodes of the newest intact chunk checkpoint (0: none yet).
        episodes_total: the run's episode cap.
        complete: the run finished (the cap, or every agent solved).
    """

    episodes_done: int
    episodes_total: int
    complete: bool


def run_status(out_dir) -> RunStatus | None:
    """The :class:`RunStatus` of the run in ``out_dir``, or ``None`` if it holds none."""
    d = _abs(out_dir)
    if not (d / "run.json").is_file() and not _steps(d / "state"):
        return None
    try:
        total = int(json.loads((d / "run.json").read_text())["configs"][0]["episodes"])
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        total = 0
    for step in _steps(d / "state"):
        if verify_manifest(d / "state" / str(step)) is None:
            try:
                meta = json.loads((d / "state" / str(step) / "meta" / "metadata").read_text())
            except (OSError, ValueError):
                meta = {}
            return RunStatus(episodes_done=step, episodes_total=total,
                             complete=bool(meta.get("complete", step >= total)))
    return RunStatus(episodes_done=0, episodes_total=total, complete=False)


def _steps(state_dir: Path) -> list[int]:
    """Committed step directories under ``state/``, newest first."""
    if not state_dir.is_dir():
        return []
    return sorted((int(p.name) for p in state_dir.iterdir() if p.is_dir() and p.name.isdigit()),
                  reverse=True)


def _manager(out_dir) -> ocp.CheckpointManager:
    return ocp.CheckpointManager(
        _abs(out_dir) / "state",
        options=ocp.CheckpointManagerOptions(max_to_keep=2, create=True),
        item_names=("arrays", "meta"))


def save_chunk(out_dir, state, returns: np.ndarray, saved: np.ndarray) -> None:
    """Checkpoint the batched train state after a chunk (step = episodes played), then
    write its manifest (the checkpoint counts from then on)."""
    leaves = jax.tree.leaves(state)
    episodes = int(np.max(np.asarray(state.episode)))
    complete = episodes >= np.shape(returns)[1] or bool(
        np.all(np.asarray(state.solved_episode) >= 0))
    arrays = {f"leaf_{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays["returns"] = np.asarray(returns)
    arrays["saved"] = np.asarray(saved)
    with _ORBAX, _finish_before_interrupt():
        mngr = _manager(out_dir)
        mngr.save(episodes, args=ocp.args.Composite(
            arrays=ocp.args.StandardSave(arrays),
            meta=ocp.args.JsonSave({"episodes": episodes, "n_leaves": len(leaves),
                                    "complete": complete, "format": FORMAT})), force=True)
        mngr.wait_until_finished()
        mngr.close()
        _write_manifest(_abs(out_dir) / "state" / str(episodes))


def _intact_step(state_dir: Path) -> int | None:
    """The newest step that matches its manifest; newer corrupt ones are deleted with a
    warning. Raises ``CheckpointError`` when steps exist but none is intact."""
    steps = _steps(state_dir)
    bad = []
    for step in steps:
        problem = verify_manifest(state_dir / str(step))
        if problem is None:
            for b, why in bad:
                warnings.warn(f"chunk checkpoint {state_dir / str(b)} is unusable ({why}); "
                              f"resuming from episode {step} instead", CheckpointWarning,
                              stacklevel=3)
                shutil.rmtree(state_dir / str(b))
            return step
        bad.append((step, problem))
    if bad:
        raise CheckpointError(f"no intact chunk checkpoint to resume from: {bad[0][1]}; "
                              "rerun with --overwrite to start over")
    return None


def restore_chunk(out_dir, template_state):
    """The newest intact chunk checkpoint as ``(state, returns, saved)``, or None if there
    is none.

    ``template_state`` is a freshly initialised batched state of the same run (gives the
    tree structure, shapes and dtypes). Every chunk is verified against its manifest
    before orbax reads it; a newer corrupt chunk is skipped (deleted, with a
    :class:`CheckpointWarning`). The agent checkpoints the restored state records as
    written are verified too and rewritten from the state where missing or corrupt.

    Raises:
        CheckpointError: no chunk is intact (the message names the file), or the
            checkpoint does not fit the run.
    """
    d = _abs(out_dir)
    state_dir = d / "state"
    _remove_partial_saves(state_dir)
    _remove_partial_saves(d / "agents")
    if not state_dir.exists():
        return None
    step = _intact_step(state_dir)
    if step is None:
        return None
    leaves, treedef = jax.tree.flatten(template_state)
    where = state_dir / str(step)
    with _ORBAX:
        return _restore_step(out_dir, step, where, leaves, treedef, template_state, d)


def _restore_step(out_dir, step, where, leaves, treedef, template_state, d):
    n = len(leaves)
    mngr = _manager(out_dir)
    try:
        meta = mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        if meta.get("n_leaves") != n:
            raise CheckpointError(f"chunk checkpoint {where} does not fit this run "
                                  f"({meta.get('n_leaves')} leaves, expected {n})")
        restored = mngr.restore(step, args=ocp.args.Composite(
            arrays=ocp.args.StandardRestore()))["arrays"]
    except CheckpointError:
        raise
    except Exception as e:
        raise CheckpointError(f"chunk checkpoint {where} is unreadable: "
                              f"{type(e).__name__}: {str(e).splitlines()[0][:200]}") from e
    finally:
        mngr.close()
    for i, x in enumerate(leaves):
        k = f"leaf_{i:04d}"
        if k not in restored or tuple(np.shape(restored[k])) != tuple(np.shape(x)):
            raise CheckpointError(f"chunk checkpoint {where}: {k} missing or of the wrong "
                                  "shape")
    new_leaves = [np.asarray(restored[f"leaf_{i:04d}"]).astype(np.asarray(x).dtype)
                  for i, x in enumerate(leaves)]
    state = jax.tree.unflatten(treedef, [jax.numpy.asarray(x) for x in new_leaves])
    saved = np.asarray(restored["saved"]).astype(bool)
    _repair_agents(d, state, saved)
    return state, np.asarray(restored["returns"]), saved


def _repair_agents(d: Path, state, saved: np.ndarray) -> None:
    """Rewrite, from the chunk state, every agent checkpoint the state records as written
    that is missing or fails its manifest (a solved agent's parameters no longer change,
    so the state holds exactly what was saved)."""
    try:
        record = json.loads((d / "run.json").read_text())
        seeds = [int(s) for s in record["seeds"]]
        configs = [TrainConfig.from_dict(c) for c in record["configs"]]
    except Exception as e:
        raise CheckpointError(f"{d / 'run.json'} is corrupted: {type(e).__name__}") from e
    if len(configs) == 1:
        configs = configs * len(seeds)
    solved_ep = np.asarray(state.solved_episode)
    for i in np.flatnonzero(saved):
        adir = agent_dir(d, seeds[i])
        problem = verify_manifest(adir) if adir.is_dir() else f"{adir} is missing"
        if problem is None:
            continue
        warnings.warn(f"agent checkpoint of seed {seeds[i]} unusable ({problem}); rewritten "
                      "from the chunk state", CheckpointWarning, stacklevel=4)
        save_checkpoint(d, seed=seeds[i], config=configs[i],
                        actor_params=jax.tree.map(lambda x, i=i: np.asarray(x[i]),
                                                  state.actor_params),
                        critic_params=jax.tree.map(lambda x, i=i: np.asarray(x[i]),
                                                   state.critic_params),
                        solved_episode=int(solved_ep[i]))
