"""Closed-loop inference of a trained hybrid agent through the hardware path.

``python -m qjax.hardware.run`` runs offline CartPole episodes in which every control step is
the paper's low-latency loop (§2.6, §3.3):

    obs → β = arctan(ẋ, φ, φ̇) → 3 PRX pulses → waveforms + command table → backend
        → counts → ⟨Z⟩ = 1 − 2·ones/shots → classical head → greedy action → CartPole step

and prints a table like the paper's Table 2 (per shot count: iterations/s of the host path,
the device-time-limited rate, bytes per step, mean ± std score), writes it as JSON and draws
a figure like the paper's Fig. 8 (rate vs shots; score vs shots).

Agent: ``--checkpoint DIR [--seed N]`` loads a run directory of ``qjax.agents`` (an ensemble
or transfer-matrix run); without it a small ``hybrid_exact`` agent is trained once (4 seeds,
the first to solve is kept) and cached under ``$QJAX_CACHE_DIR`` (default
``~/.cache/qjax``)``/hardware_agent``, so the bare command works on a fresh clone.

Actions are greedy (arg-max of the logits): at inference the paper evaluates a fixed
policy, and greedy actions make the score depend only on the circuit's shot noise. The
sampled policy is ``--sample-actions``.

Timing columns. *host it/s*: one over the measured host work of a step — features, PRX
compilation, waveforms, command table, serialisation to upload bytes, ⟨Z⟩ and the head
(the emulator's own simulation and the CartPole step are excluded: on hardware they are the
QPU and the plant). *device it/s*: one over the device time of the step,
``shots × (3 pulses + readout + reset wait)``. *projected it/s*: one over their sum (no
upload latency; ``qjax.hardware.timing`` models that). *loop it/s*: what this run achieved,
wall clock per step with the backend included.

Backends: ``--backend emulator`` (default), ``analytic``, ``zhinst`` (``--host``, ``--port``,
``--hdawg``, ``--uhfqa``, ``--header-version``), ``iqm`` (``--iqm-url``), several at once;
with several, a second table gives each one's iterations/s and their ratio beside the latency
model's and the paper's (Table 2). They are all set up before the default agent is loaded (or
trained) and before the first episode runs, one object per backend serves every shot count, and all are closed at
the end. Bad input and backend failures print ``error: ...`` and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from qjax.hardware import timing
from qjax.hardware.artifacts import serialise_step, write_dry_run
from qjax.hardware.backend import BACKENDS, make_backend
from qjax.hardware.calibration import RESET_WAIT_OPTIMISED_US, Calibration
from qjax.hardware.command_table import DEFAULT_HEADER_VERSION
from qjax.hardware.compile import StepCompiler
from qjax.hardware.iqm_backend import IQMBackendError
from qjax.hardware.timing import program_model
from qjax.hardware.zhinst_backend import ZhinstError

__all__ = ["HybridPolicy", "default_agent_dir", "load_policy", "main", "run_episode",
           "run_sweep"]

PAPER_SHOTS = timing.PAPER_SHOTS
PAPER_LOW_LEVEL_HZ = dict(zip(PAPER_SHOTS, timing.PAPER_LOW_LEVEL_HZ, strict=True))
PAPER_IQM_STACK_HZ = dict(zip(PAPER_SHOTS, timing.PAPER_IQM_STACK_HZ, strict=True))
PAPER_SCORE = {128: 143.0, 256: 166.0, 512: 474.0, 1024: 500.0}  # §3.3, VTT Q5 at 50 Hz
ZHINST_FLAGS = ("host", "port", "hdawg", "uhfqa")  # --host ... --uhfqa: ZhinstConfig fields
# what main() reports as "error: ..." (exit 2) instead of a traceback: refused input
# (ValueError, incl. a bad checkpoint), a missing optional dependency, a missing file, and
# the backends' own errors (unreachable server, wrong serial, rejected upload, ...)
USER_ERRORS = (ValueError, ImportError, OSError, ZhinstError, IQMBackendError)
DEFAULT_AGENT_SEEDS = (0, 1, 2, 3)
DEFAULT_AGENT_EPISODES = 600


# ---------------------------------------------------------------------------- the agent
@dataclass(frozen=True, kw_only=True)
class HybridPolicy:
    """A hybrid actor split at its PQC: ``theta`` for the circuit, ``head`` for the rest.

    Attributes:
        theta: the actor's trained PQC angle (radians, as trained).
        head: ``head(z) -> logits (2,)`` numpy, the actor's classical part (jitted flax).
        source: where the agent came from (for the report).
    """

    theta: float
    head: Any
    source: dict


def _make_head(actor, variables):
    """``z -> logits`` of the actor's classical head, as fast host code.

    The head is ``Dense(2)(ReLU(Dense(32)(repeat(z, 32))))``; evaluated with numpy on the
    checkpoint's own weights it costs a few µs instead of a ~0.1 ms JAX dispatch. The numpy
    version is checked against ``actor.apply(variables, z, method="head")`` on a grid of z at
    load time; if the module's structure is not the expected one, the jitted flax head is
    used instead.
    """
    import jax
    import jax.numpy as jnp

    params = jax.tree.map(jnp.asarray, variables)
    fn = jax.jit(lambda z: actor.apply(params, z, method="head"))
    flax_head = lambda z: np.asarray(fn(np.float32(z)))
    try:
        p = variables["params"]
        w1 = np.asarray(p["hidden_layer"]["kernel"], np.float64)
        b1 = np.asarray(p["hidden_layer"]["bias"], np.float64)
        w2 = np.asarray(p["output_layer"]["kernel"], np.float64)
        b2 = np.asarray(p["output_layer"]["bias"], np.float64)
        w1z = w1.sum(axis=0)  # repeat(z, n) @ W1 == z * W1.sum(0)
        if w1.shape[0] != actor.repeat:
            raise ValueError("unexpected head shape")

        def np_head(z):
            return np.maximum(z * w1z + b1, 0.0) @ w2 + b2

        grid = np.linspace(-1.0, 1.0, 201)
        ref = np.asarray(fn(jnp.asarray(grid, jnp.float32)))
        if np.allclose(np.stack([np_head(z) for z in grid]), ref, atol=1e-4, rtol=1e-4):
            return np_head
    except (KeyError, TypeError, ValueError, AttributeError):
        pass
    flax_head(0.0)  # compile once, off the clock
    return flax_head


def load_policy(checkpoint_dir, seed: int = 0) -> HybridPolicy:
    """The actor of ``seed`` in a ``qjax.agents`` run directory, as a :class:`HybridPolicy`.

    Raises:
        ValueError: the checkpoint is not a hybrid agent (the classical one has no PQC).
    """
    from qjax.agents import load_agent
    from qjax.models import HybridActor

    ck = load_agent(checkpoint_dir, seed)
    actor, _ = ck.config.make_models()
    if not isinstance(actor, HybridActor):
        raise ValueError(  # noqa: TRY004 - a wrong checkpoint is a bad value
            f"checkpoint {checkpoint_dir} seed {seed} is a {ck.config.model} agent; "
                         "the hardware path runs hybrid agents only")
    theta = float(np.asarray(ck.actor_params["params"]["theta"]))
    return HybridPolicy(theta=theta, head=_make_head(actor, ck.actor_params),
                        source={"checkpoint": str(checkpoint_dir), "seed": int(seed),
                                "model": ck.config.model,
                                "train_frequency_hz": ck.config.frequency_hz,
                                "solved_episode": ck.solved_episode})


def default_agent_dir() -> Path:
    root = os.environ.get("QJAX_CACHE_DIR") or Path.home() / ".cache" / "qjax"
    return Path(root) / "hardware_agent"


def default_policy(progress: bool = True) -> HybridPolicy:
    """The cached small agent; trained once (≈ 10–60 s on a CPU) if missing."""
    from qjax.agents import CheckpointError, TrainConfig, train

    out = default_agent_dir()
    meta_path = out / "hardware_agent.json"
    if meta_path.is_file():
        try:
            seed = json.loads(meta_path.read_text())["seed"]
            pol = load_policy(out, seed)
            return HybridPolicy(theta=pol.theta, head=pol.head,
                                source={**pol.source, "cached": True})
        except (CheckpointError, KeyError, ValueError, json.JSONDecodeError) as e:
            print(f"cached agent in {out} unusable ({e}); training a new one", file=sys.stderr)
    config = TrainConfig(model="hybrid_exact", episodes=DEFAULT_AGENT_EPISODES)
    print(f"no --checkpoint: training a small hybrid agent once (seeds "
          f"{list(DEFAULT_AGENT_SEEDS)}, at most {config.episodes} episodes) into {out}",
          file=sys.stderr)
    if out.exists():
        import shutil

        shutil.rmtree(out)
    result = train(config, list(DEFAULT_AGENT_SEEDS), out_dir=out, progress=progress)
    solved = np.asarray(result.solved_episode)
    if np.any(solved > 0):
        best = int(np.asarray(result.seeds)[np.argmin(np.where(solved > 0, solved, 10**9))])
    else:  # none solved: the one with the best last-100 mean return
        tail = np.nanmean(np.asarray(result.returns)[:, -100:], axis=1)
        best = int(np.asarray(result.seeds)[int(np.argmax(tail))])
    meta_path.write_text(json.dumps({"seed": best, "summary": result.summary()}, indent=2))
    return load_policy(out, best)


# ---------------------------------------------------------------------------- the loop
def _env_fns(frequency_hz: float):
    import jax

    from qjax.env import CartPoleParams, reset, step

    params = CartPoleParams(frequency_hz=frequency_hz)
    j_reset = jax.jit(lambda k: reset(k, params))
    j_step = jax.jit(lambda k, s, a: step(k, s, a, params))
    return params, j_reset, j_step


def run_episode(*, policy: HybridPolicy, compiler: StepCompiler, backend, env, key,
                sample_actions: bool = False, rng: np.random.Generator | None = None,
                readout: Callable | None = None) -> dict:
    """One episode; returns its score and per-step timings (seconds) and bytes.

    ``readout(result) -> z`` replaces ``result.expval`` (restless decoding) when given.
    """
    import jax

    params, j_reset, j_step = env
    k_reset, k_run = jax.random.split(key)
    obs, state = j_reset(k_reset)
    obs = np.asarray(obs, dtype=float)
    host, loop, dev, nbytes, stack_model = [], [], [], [], []
    steps = 0
    for t in range(params.max_steps):
        t0 = time.perf_counter()
        beta = np.arctan(obs[1:])  # features: drop x, arctan (qjax.env.encode_beta)
        artifacts = compiler.compile(beta, policy.theta)
        serialise_step(artifacts)  # what a live backend uploads (bytes as the device wants)
        t2 = time.perf_counter()
        result = backend.execute(artifacts)
        t3 = time.perf_counter()
        z = result.expval if readout is None else readout(result)
        logits = policy.head(z)
        if sample_actions:
            p = np.exp(logits - logits.max())
            action = int(rng.random() < p[1] / p.sum())
        else:
            action = int(np.argmax(logits))
        t4 = time.perf_counter()
        obs, state, _, terminated, truncated, _ = j_step(jax.random.fold_in(k_run, t), state,
                                                         action)
        obs = np.asarray(obs, dtype=float)
        steps += 1
        host.append((t2 - t0) + (t4 - t3))
        loop.append(t4 - t0)
        dev.append(result.device_s)
        nbytes.append(result.upload_bytes)
        if "iqm_stack_model_s" in result.info:
            stack_model.append(result.info["iqm_stack_model_s"])
        if bool(terminated) or bool(truncated):
            break
    return {"score": steps, "host_s": host, "loop_s": loop, "device_s": dev, "bytes": nbytes,
            "iqm_stack_model_s": stack_model}


def backend_kwargs(name: str, args) -> dict:
    """Constructor arguments of a backend from the CLI flags (``--backend-opt`` last)."""
    kw: dict = {}
    if name in ("emulator", "analytic"):
        kw["noise"] = args.noise
        kw["seed"] = args.seed_shots
    if name == "emulator":
        kw.update(restless=args.restless, levels=args.levels)
    if name == "iqm":
        kw["seed"] = args.seed_shots
        if args.iqm_url is not None:
            kw["url"] = args.iqm_url
    if name == "zhinst":
        kw.update({k: getattr(args, k) for k in ZHINST_FLAGS if getattr(args, k) is not None})
    for opt in args.backend_opt or []:
        key, _, value = opt.partition("=")
        target, dot, field = key.partition(".")
        if dot and target in BACKENDS:  # NAME.KEY=VALUE: for that backend only
            if target != name:
                continue
            key = field
        try:
            value = json.loads(value)
        except json.JSONDecodeError:
            pass
        kw[key] = value
    return kw


def run_sweep(*, policy: HybridPolicy | Callable[[], HybridPolicy], calibration: Calibration,
              backends: list[str], shots_list: list[int], episodes: int, frequency_hz: float,
              mode: str, reset_wait_us: float, args, env_seed: int = 0, progress: bool = True,
              header_version: str = DEFAULT_HEADER_VERSION) -> dict:
    """Every backend × shot count: ``episodes`` episodes each (same env seeds throughout).

    One backend object per name serves all shot counts (a live backend keeps its connection;
    ``setup`` runs once per shot count). All backends are made and set up for the first shot
    count before any episode runs, so a bad flag or an unreachable instrument fails at the
    start; whatever happens, every backend made is closed. ``policy`` may be a function that
    returns the agent: it is called after that, so a bad backend fails before any training.
    """
    import jax

    env = _env_fns(frequency_hz)
    compiler = StepCompiler(calibration, mode=mode, header_version=header_version)
    programs = {shots: compiler.program(shots=shots, reset_wait_us=reset_wait_us)
                for shots in shots_list}
    made: dict = {}
    rows = []
    try:
        for name in backends:
            made[name] = make_backend(name, **backend_kwargs(name, args))
        for be in made.values():
            be.setup(programs[shots_list[0]])
        if callable(policy):
            policy = policy()
        for name, backend in made.items():
            for i, shots in enumerate(shots_list):
                if i > 0:
                    backend.setup(programs[shots])
                rng = np.random.default_rng(args.seed_shots)
                readout = _restless_readout(args, programs[shots]) if name == "emulator" \
                    else None
                eps = []
                t_start = time.perf_counter()
                for e in range(episodes):
                    key = jax.random.fold_in(jax.random.key(env_seed), e)
                    eps.append(run_episode(policy=policy, compiler=compiler, backend=backend,
                                           env=env, key=key, rng=rng, readout=readout,
                                           sample_actions=args.sample_actions))
                    if progress:
                        print(f"  {name:>9} {shots:>5} shots  episode {e + 1}/{episodes}: "
                              f"score {eps[-1]['score']}", file=sys.stderr)
                rows.append(_row(name, programs[shots], eps, time.perf_counter() - t_start))
    finally:
        for name, be in made.items():
            try:
                be.close()
            except Exception as e:  # noqa: BLE001 - close the others; keep the first error
                print(f"warning: closing backend {name} failed: {e}", file=sys.stderr)
    return {"rows": rows, "policy": policy}


def _restless_model(args, cal: Calibration, reset_wait_us: float):
    """The decoder's model (T1 and readout errors of ``--noise``, gap = readout + wait);
    raises ``ValueError`` where ``--restless-decode mitigate`` cannot apply."""
    from qjax.hardware import restless
    from qjax.quantum.noise import NoiseProfile

    gap_s = (cal.readout_duration_us + reset_wait_us) * 1e-6
    model = restless.model_from_noise(NoiseProfile.from_name(args.noise), gap_s)
    if getattr(args, "restless_decode", None) == "mitigate":
        restless.check_mitigation(model)
    return model


def _restless_readout(args, program) -> Callable | None:
    """``--restless``: ⟨Z⟩ from the emulator's per-shot record, by ``--restless-decode``."""
    if not getattr(args, "restless", False):
        return None
    from qjax.hardware import restless

    model = _restless_model(args, program.calibration, program.reset_wait_us)
    mode = getattr(args, "restless_decode", None) or "xor"
    return lambda res: restless.step_expval(res.info["record"], res.info["previous"], mode,
                                            model)


def _row(name: str, program, eps: list[dict], wall_s: float) -> dict:
    """One table row: the episodes of one backend at one shot count."""
    host, loop, dev, nb, stack = (np.concatenate([x[k] for x in eps]) for k in (
        "host_s", "loop_s", "device_s", "bytes", "iqm_stack_model_s"))
    scores = [x["score"] for x in eps]
    shots = program.shots
    mean_host, mean_dev = float(np.mean(host)), float(np.mean(dev))
    return {
        "backend": name, "shots": shots, "mode": program.mode, "episodes": len(eps),
        "steps": len(host),
        "host_ms_mean": 1e3 * mean_host, "host_ms_p99": 1e3 * float(np.percentile(host, 99)),
        "host_it_s": 1.0 / mean_host,
        "device_s": mean_dev, "device_it_s": 1.0 / mean_dev,
        "projected_it_s": 1.0 / (mean_host + mean_dev),
        "loop_it_s": 1.0 / float(np.mean(loop)),
        "bytes_per_step": float(np.mean(nb)),
        "score_mean": float(np.mean(scores)), "score_std": float(np.std(scores)),
        "scores": scores, "wall_s": wall_s,
        # the latency model (fit to Table 2) for this program: low-level path, IQM stack
        "model_low_level_it_s": float(program_model(program).rate_hz(shots)),
        "model_iqm_stack_it_s": 1.0 / float(np.mean(stack)) if len(stack) else None,
        "paper_low_level_it_s": PAPER_LOW_LEVEL_HZ.get(shots),
        "paper_iqm_stack_it_s": PAPER_IQM_STACK_HZ.get(shots),
        "paper_score": PAPER_SCORE.get(shots),
    }


def format_ratios(rows: list[dict]) -> str:
    """Table 2 of the paper for several backends: iterations/s of each and their ratio.

    The first backend is the numerator of every ratio. *measured*: this run's loop (wall
    clock per step, the backend's simulator included, no device wait). *model*: the latency
    model fitted to Table 2 (:func:`qjax.hardware.timing.program_model`: this program's
    reset wait and mode) for the low-level path, over the IQM stack's modelled time per step
    (``ExecResult.info["iqm_stack_model_s"]``), where an ``iqm`` backend ran. *paper*:
    Table 2's low-level over IQM-stack rates.
    """
    names = list(dict.fromkeys(r["backend"] for r in rows))
    if len(names) < 2:
        return ""
    first = names[0]
    head = (f"{'shots':>5} | {first + ' it/s':>14} {'other':>9} {'it/s':>8} {'ratio':>8} | "
            f"{'model LL':>8} {'IQM':>6} {'ratio':>6} | {'paper LL':>8} {'IQM':>6} {'ratio':>6}")
    title = f"Table 2 style: iterations/s of each backend, ratio = {first} / "
    lines = [title + " or ".join(names[1:]), head, "-" * len(head)]
    dash = f"{'-':>8} {'-':>6} {'-':>6}"
    for shots in dict.fromkeys(r["shots"] for r in rows):
        by = {r["backend"]: r for r in rows if r["shots"] == shots}
        a = by.get(first)
        for b in names[1:]:
            if a is None or b not in by:
                continue
            r = by[b]
            model = paper = dash
            stack = r.get("model_iqm_stack_it_s")
            if stack:
                low = a["model_low_level_it_s"]
                model = f"{low:>8.2f} {stack:>6.3f} {low / stack:>5.1f}x"
                pl, pi = a["paper_low_level_it_s"], r["paper_iqm_stack_it_s"]
                if pl and pi:
                    paper = f"{pl:>8.2f} {pi:>6.3f} {pl / pi:>5.1f}x"
            lines.append(f"{shots:>5} | {a['loop_it_s']:>14.2f} {b:>9} {r['loop_it_s']:>8.2f} "
                         f"{a['loop_it_s'] / r['loop_it_s']:>7.1f}x | {model} | {paper}")
    lines.append("(it/s: this run's loop, wall clock per step with the backend's simulator and "
                 "no device wait; model LL: qjax.hardware.timing's fit to Table 2 for this "
                 "program; IQM: the IQM stack, modelled / the paper's)")
    return "\n".join(lines)


def format_table(rows: list[dict], max_steps: int) -> str:
    head = (f"{'backend':>9} {'shots':>5} | {'host it/s':>9} {'host ms':>7} | {'device it/s':>11} "
            f"{'projected':>9} {'paper':>6} | {'loop it/s':>9} | {'bytes':>6} | "
            f"{'score':>15} {'paper':>5}")
    lines = [head, "-" * len(head)]
    for r in rows:
        paper = r["paper_iqm_stack_it_s" if r["backend"] == "iqm" else "paper_low_level_it_s"]
        ps = r["paper_score"]
        lines.append(
            f"{r['backend']:>9} {r['shots']:>5} | {r['host_it_s']:>9.0f} {r['host_ms_mean']:>7.3f} | "
            f"{r['device_it_s']:>11.2f} {r['projected_it_s']:>9.2f} "
            f"{(f'{paper:.2f}' if paper else '-'):>6} | {r['loop_it_s']:>9.1f} | "
            f"{r['bytes_per_step']:>6.0f} | "
            f"{r['score_mean']:>7.1f} ± {r['score_std']:>5.1f} "
            f"{(f'{ps:.0f}' if ps else '-'):>5}")
    lines.append(f"(score: steps balanced of {max_steps}; paper = VTT Q5, Table 2 (low-level "
                 "path; IQM stack for iqm) and §3.3; projected = 1/(host + device), no upload "
                 "latency)")
    ratios = format_ratios(rows)
    if ratios:
        lines += ["", ratios]
    return "\n".join(lines)


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 5.2))
    for b in sorted({r["backend"] for r in rows}):
        rs = [r for r in rows if r["backend"] == b]
        s = [r["shots"] for r in rs]
        if b != "iqm":  # the standard stack's step is not host + our program's device time
            ax1.plot(s, [r["device_it_s"] for r in rs], "o-", label=f"{b}: device-limited")
            ax1.plot(s, [r["projected_it_s"] for r in rs], "s--", label=f"{b}: host + device")
        ax1.plot(s, [r["loop_it_s"] for r in rs], "^:", label=f"{b}: this run's loop")
        if b == "iqm" and all(r.get("model_iqm_stack_it_s") for r in rs):
            ax1.plot(s, [r["model_iqm_stack_it_s"] for r in rs], "d-.",
                     label="model: IQM stack (VTT Q5 fit)")
        ax2.errorbar(s, [r["score_mean"] for r in rs], yerr=[r["score_std"] for r in rs],
                     fmt="o-", capsize=4, label=b)
    ps = sorted(PAPER_LOW_LEVEL_HZ)
    first = rows[0]["backend"]
    rs = [r for r in rows if r["backend"] == first]
    ax1.plot([r["shots"] for r in rs], [r["model_low_level_it_s"] for r in rs], "v-",
             color="tab:gray", label="model: low-level path on the paper's link (timing fit)")
    ax1.plot(ps, [PAPER_LOW_LEVEL_HZ[s] for s in ps], "kx-", label="paper: low-level (VTT Q5)")
    ax1.plot(ps, [PAPER_IQM_STACK_HZ[s] for s in ps], "k+--", label="paper: IQM stack")
    ax1.set_xscale("log", base=2)
    ax1.set_yscale("log")
    ax1.set_xlabel("shots per step")
    ax1.set_ylabel("iterations / s")
    ax1.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    ax1.set_title("(a) iteration rate")
    ax2.plot(ps, [PAPER_SCORE[s] for s in ps], "kx--", label="paper (VTT Q5, 50 Hz)")
    max_score = max(r["scores"] and max(r["scores"]) for r in rows)
    ax2.axhline(max(max_score, 500), color="r", lw=1)
    ax2.set_xscale("log", base=2)
    ax2.set_xlabel("shots per step")
    ax2.set_ylabel("episode score (steps)")
    ax2.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    ax2.set_title("(b) inference score")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _reset_wait_arg(text: str):
    """``--reset-wait-us``: a number of µs, or ``auto``."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected µs or 'auto', got {text!r}") from None


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m qjax.hardware.run", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, help="qjax.agents run directory (default: the "
                   "cached small agent, trained once if missing)")
    p.add_argument("--seed", type=int, default=0, help="agent seed in --checkpoint")
    p.add_argument("--shots", type=int, nargs="+", default=list(PAPER_SHOTS),
                   help="shots per control step, one row each (default: 128 256 512 1024)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per shot count")
    p.add_argument("--frequency", type=float, default=50.0, help="control frequency (Hz)")
    p.add_argument("--mode", choices=("waveforms", "ct"), default="waveforms",
                   help="waveforms: 3 new I/Q waveforms + table per step (the paper's); ct: "
                   "one fixed pulse, amplitude/phase in the command table")
    p.add_argument("--reset-wait-us", type=_reset_wait_arg,
                   help="passive reset wait per shot (µs; default: the calibration's, "
                   f"{RESET_WAIT_OPTIMISED_US:g} without --calibration), or 'auto': the "
                   "shortest wait within 0.5 pp of the saturated readout fidelity in a "
                   "reset-wait sweep on the emulator with --noise (qjax.hardware.reset_sweep)")
    p.add_argument("--noise", default="vtt_q5", help="noise preset of the emulator "
                   "(vtt_q5, fake_adonis, noiseless)")
    p.add_argument("--backend", nargs="+", default=["emulator"],
                   help=f"one or more of {', '.join(BACKENDS)}")
    p.add_argument("--backend-opt", action="append", metavar="KEY=VALUE",
                   help="extra constructor argument (JSON value) of every backend of the run, "
                   "or of one with NAME.KEY=VALUE, e.g. zhinst.interface=1GbE, "
                   "zhinst.outputs_on=false, iqm.quantum_computer=...")
    z = p.add_argument_group("zhinst backend (HDAWG + UHFQA through a LabOne data server)")
    z.add_argument("--host", help="LabOne data server host (default localhost)")
    z.add_argument("--port", type=int, help="LabOne data server port (default 8004)")
    z.add_argument("--hdawg", metavar="SERIAL", help="HDAWG serial, e.g. dev8123")
    z.add_argument("--uhfqa", metavar="SERIAL", help="UHFQA serial, e.g. dev2456")
    p.add_argument("--header-version", default=DEFAULT_HEADER_VERSION,
                   help="command-table header version the tables carry (default "
                   f"{DEFAULT_HEADER_VERSION!r}, zhinst-toolkit's offline schema; a live HDAWG "
                   "wants its own, e.g. 1.2.0)")
    p.add_argument_group("iqm backend (Qiskit + IQM's standard stack)").add_argument(
        "--iqm-url", metavar="URL", help="IQM server URL (default: offline IQMFakeAdonis)")
    p.add_argument("--calibration", type=Path, help="calibration JSON/YAML (default Table A1)")
    p.add_argument("--restless", action="store_true", help="emulator: restless shots (no "
                   "reset; the qubit's state carries from shot to shot)")
    p.add_argument("--restless-decode", choices=("xor", "none", "mitigate"),
                   help="with --restless: xor = each outcome XOR the previous recorded one "
                   "(default), none = raw outcomes, mitigate = xor + the unbiased ⟨Z⟩ "
                   "estimator (docs/restless.md)")
    p.add_argument("--levels", type=int, choices=(2, 3), default=2, help="emulator levels")
    p.add_argument("--sample-actions", action="store_true", help="sample instead of greedy")
    p.add_argument("--seed-env", type=int, default=0, help="seed of the episodes' resets")
    p.add_argument("--seed-shots", type=int, default=0, help="seed of the shot sampling")
    p.add_argument("--out", type=Path, default=Path("runs/hardware"),
                   help="directory of the JSON report and figure (default runs/hardware)")
    p.add_argument("--dry-run", type=Path, metavar="DIR",
                   help="write the SeqC programs, one step's CT and waveforms to DIR and exit")
    p.add_argument("--quiet", action="store_true", help="no per-episode progress")
    args = p.parse_args(argv)
    if any(s < 1 for s in args.shots):
        p.error(f"--shots must be >= 1, got {args.shots}")
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    if args.reset_wait_us not in (None, "auto") and not (math.isfinite(args.reset_wait_us)
                                                         and args.reset_wait_us >= 0):
        p.error("--reset-wait-us must be >= 0 or 'auto'")
    for b in args.backend:
        if b not in BACKENDS:
            p.error(f"unknown backend {b!r}; known: {', '.join(BACKENDS)}")
    if len(set(args.backend)) != len(args.backend):
        p.error(f"--backend lists a backend twice: {args.backend}")
    given = [f"--{k}" for k in ZHINST_FLAGS if getattr(args, k) is not None]
    if given and "zhinst" not in args.backend:
        p.error(f"{'/'.join(given)} configure --backend zhinst, which is not selected")
    if (args.restless or args.levels != 2) and "emulator" not in args.backend:
        p.error("--restless and --levels configure --backend emulator, which is not selected")
    if args.restless_decode is not None and not args.restless:
        p.error("--restless-decode decodes --restless shots; add --restless")
    if args.iqm_url is not None and "iqm" not in args.backend:
        p.error("--iqm-url configures --backend iqm, which is not selected")
    for opt in args.backend_opt or []:
        if "=" not in opt or not opt.partition("=")[0]:
            p.error(f"--backend-opt takes KEY=VALUE, got {opt!r}")
    return args


def main(argv=None) -> dict:
    """The CLI. Bad flags exit 2 (argparse); so does any :data:`USER_ERRORS` raised later,
    printed as ``error: ...`` on stderr with no traceback (the sweep has closed its backends
    by then)."""
    args = parse_args(argv)
    try:
        return _main(args)
    except USER_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


def _dry_run_theta(args) -> float:
    """θ of ``--checkpoint``, else of the cached agent if there is one, else 0 (said so)."""
    if args.checkpoint:
        return load_policy(args.checkpoint, args.seed).theta
    meta = default_agent_dir() / "hardware_agent.json"
    try:
        return load_policy(meta.parent, json.loads(meta.read_text())["seed"]).theta
    except (OSError, KeyError, ValueError):
        print("dry run: no --checkpoint and no cached agent; the step uses theta = 0",
              file=sys.stderr)
        return 0.0


def _main(args) -> dict:
    try:
        cal = Calibration.load(args.calibration) if args.calibration else Calibration.vtt_q5()
    except TypeError as e:  # a field of the wrong type: the file's fault, not a bug
        raise ValueError(f"calibration {args.calibration}: {e}") from None
    if args.reset_wait_us is None:
        args.reset_wait_us = cal.reset_wait_us
    auto = None
    if args.reset_wait_us == "auto":
        from qjax.hardware.reset_sweep import auto_reset_wait

        auto = auto_reset_wait(noise=args.noise, calibration=cal, seed=args.seed_shots)
        args.reset_wait_us = auto["reset_wait_us"]
        print(f"--reset-wait-us auto: {args.reset_wait_us:g} µs (readout fidelity within "
              f"{auto['tolerance']:g} of the saturated {auto['saturated_fidelity']:.4f}, "
              f"{auto['shots_per_point']} shots per wait, emulator, noise {args.noise})",
              file=sys.stderr)
    if args.restless:
        _restless_model(args, cal, args.reset_wait_us)  # refuse before any work
    if args.dry_run:
        comp = StepCompiler(cal, mode=args.mode, header_version=args.header_version)
        program = comp.program(shots=args.shots[0], reset_wait_us=args.reset_wait_us)
        # one representative step: the run's agent (no training for a dry run) at the
        # initial CartPole state of the first episode
        policy_theta = _dry_run_theta(args)
        import jax

        env = _env_fns(args.frequency)
        obs, _ = env[1](jax.random.split(jax.random.fold_in(jax.random.key(args.seed_env),
                                                            0))[0])
        step = comp.compile(np.arctan(np.asarray(obs, float)[1:]), policy_theta)
        files = write_dry_run(args.dry_run, program, step)
        for f in files:
            print(f)
        return {"dry_run": [str(f) for f in files]}

    # a checkpoint is read first (a bad one fails before any instrument is touched); the
    # default agent is trained, if it must be, only once the backends are up
    policy = load_policy(args.checkpoint, args.seed) if args.checkpoint \
        else (lambda: default_policy(progress=not args.quiet))

    from qjax.env import CartPoleParams

    max_steps = CartPoleParams(frequency_hz=args.frequency).max_steps
    t0 = time.perf_counter()
    res = run_sweep(policy=policy, calibration=cal, backends=args.backend,
                    shots_list=args.shots, episodes=args.episodes,
                    frequency_hz=args.frequency, mode=args.mode,
                    reset_wait_us=args.reset_wait_us, args=args, env_seed=args.seed_env,
                    progress=not args.quiet, header_version=args.header_version)
    policy = res["policy"]
    table = format_table(res["rows"], max_steps)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    report = {
        "agent": policy.source, "theta": policy.theta, "calibration": cal.to_dict(),
        "mode": args.mode, "noise": args.noise, "frequency_hz": args.frequency,
        "reset_wait_us": args.reset_wait_us, "reset_wait_auto": auto, "restless": args.restless,
        "restless_decode": (args.restless_decode or "xor") if args.restless else None,
        "levels": args.levels,
        "greedy": not args.sample_actions, "max_steps": max_steps,
        "header_version": args.header_version,
        "wall_s": time.perf_counter() - t0, "rows": res["rows"], "table": table,
    }
    stem = f"hardware_{args.mode}"
    (args.out / f"{stem}.json").write_text(json.dumps(report, indent=2))
    plot(res["rows"], args.out / f"{stem}.png",
         f"qjax hardware path ({args.mode} mode, {'+'.join(args.backend)}, noise {args.noise}, "
         f"{args.frequency:g} Hz, reset {args.reset_wait_us:g} µs)")
    print(f"wrote {args.out / (stem + '.json')} and {args.out / (stem + '.png')}")
    return report


if __name__ == "__main__":
    main()
