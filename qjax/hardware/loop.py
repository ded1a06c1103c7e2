"""The closed loop of a trained hybrid agent through the hardware path (host side, numpy).

Every control step is the paper's low-latency loop (§2.6, §3.3):

    obs → β = arctan(ẋ, φ, φ̇) → 3 PRX pulses → waveforms + command table → backend
        → counts → ⟨Z⟩ = 1 − 2·ones/shots → classical head → greedy action → CartPole step

and is numpy only: the actor's head is evaluated from its arrays (:func:`numpy_head`), the
plant is :func:`cartpole_step` (Gymnasium's CartPole step in float64; tested equal). JAX
runs once per episode (the reset's key stream of :func:`qjax.env.reset`).

An agent on another ansatz (:mod:`qjax.models.ansatz`, a ``CircuitActor``) runs the same
loop through :func:`circuit_policy`: its feature map gives the circuit's inputs, a one-qubit
circuit compiles to one merged PRX pulse per step (:mod:`qjax.hardware.compile`), a circuit
on several qubits is bound and run gate by gate (``--backend iqm``), and its ``<Z_i>`` feed
the head (:func:`circuit_head`).

:func:`run_sweep` runs every backend × shot count and returns the rows (data); the command
``python -m qjax.hardware.run`` prints, plots and writes them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from qjax.hardware.backend import make_backend
from qjax.hardware.calibration import Calibration
from qjax.hardware.command_table import DEFAULT_HEADER_VERSION
from qjax.hardware.compile import StepCompiler, make_compiler
from qjax.hardware.timing import PAPER_IQM_STACK_HZ, PAPER_LOW_LEVEL_HZ, PAPER_SHOTS, program_model

__all__ = ["PAPER_SCORE", "CartPole", "HybridPolicy", "cartpole_step", "circuit_head",
           "circuit_policy", "default_agent_dir", "default_policy", "load_policy", "numpy_head",
           "paper_inputs", "run_episode", "run_sweep", "summarise"]

PAPER_LOW_LEVEL = dict(zip(PAPER_SHOTS, PAPER_LOW_LEVEL_HZ, strict=True))
PAPER_IQM_STACK = dict(zip(PAPER_SHOTS, PAPER_IQM_STACK_HZ, strict=True))
PAPER_SCORE = {128: 143.0, 256: 166.0, 512: 474.0, 1024: 500.0}  # §3.3, VTT Q5 at 50 Hz
DEFAULT_AGENT_SEEDS = (0, 1, 2, 3)
DEFAULT_AGENT_EPISODES = 600


# ---------------------------------------------------------------------------- the agent
def paper_inputs(state: np.ndarray) -> np.ndarray:
    """The paper's encoding ``β = arctan(ẋ, φ, φ̇)`` of a state ``(x, ẋ, φ, φ̇)``
    (:func:`qjax.env.encode_beta`), in numpy."""
    return np.arctan(state[1:])


@dataclass(frozen=True, kw_only=True)
class HybridPolicy:
    """A hybrid actor split at its circuit: what the circuit is bound to, and ``head`` for the
    rest.

    Attributes:
        theta: the paper's PQC angle (radians, as trained); NaN for another circuit.
        head: ``head(z) -> logits (2,)``, numpy (:func:`numpy_head`); ``z`` the circuit's
            ``<Z>`` (a float; ``(n_qubits,)`` for a circuit on several qubits).
        source: where the agent came from (for the report).
        circuit: the ansatz's :class:`~qjax.quantum.circuits.Circuit` (``None``: the paper's
            PQC, whose weight is ``theta``).
        weights: the circuit's trained weights ``(n_weights,)`` (``None`` for the paper's).
        inputs: ``inputs(state (4,)) -> (n_inputs,)``: the feature map, numpy.
        ansatz: the ansatz's name (``"paper"``, ...).
    """

    theta: float = math.nan
    head: Callable[[float], np.ndarray]
    source: dict
    circuit: Any = None
    weights: np.ndarray | None = None
    inputs: Callable[[np.ndarray], np.ndarray] = paper_inputs
    ansatz: str = "paper"

    @property
    def circuit_weights(self):
        """What the compiler binds besides the inputs: ``theta`` or ``weights``."""
        return self.theta if self.circuit is None else self.weights

    @property
    def n_outputs(self) -> int:
        """How many ``<Z_i>`` the head reads."""
        return 1 if self.circuit is None else self.circuit.n_qubits


def numpy_head(actor, variables) -> Callable[[float], np.ndarray]:
    """``z -> logits (2,)`` of a hybrid actor's classical head, in float64 numpy.

    Derived from the module itself (``actor.apply(variables, method="head_arrays")``, the
    arrays and the formula the module defines): a few µs per call instead of a ~0.1 ms JAX
    dispatch.
    """
    import jax

    arrays = jax.tree.map(lambda a: np.asarray(a, np.float64),
                          actor.apply(variables, method="head_arrays"))
    w_in = arrays["hidden_kernel"].sum(axis=0)
    b_in, w_out, b_out = arrays["hidden_bias"], arrays["out_kernel"], arrays["out_bias"]

    def head(z: float) -> np.ndarray:
        return np.maximum(z * w_in + b_in, 0.0) @ w_out + b_out

    return head


def circuit_head(actor, variables) -> Callable[[Any], np.ndarray]:
    """``z -> logits (2,)`` of a ``CircuitActor``'s head (observable weights, the repeated
    dense layer, ReLU, the output layer) in float64 numpy, from the arrays the module
    gives (``actor.apply(variables, method="head_arrays")``); ``z`` is a float for one
    qubit, ``(n_qubits,)`` otherwise. Equal to ``actor.apply(variables, z, method="head")``
    (tested)."""
    import jax

    a = jax.tree.map(lambda v: np.asarray(v, np.float64),
                     actor.apply(variables, method="head_arrays"))
    w_in = a["hidden_kernel"].sum(axis=0)  # (repeat, n, hidden) -> (n_qubits, hidden)
    b_in, w_out, b_out, scale = (a["hidden_bias"], a["out_kernel"], a["out_bias"],
                                 a["observable_weights"])

    def head(z) -> np.ndarray:
        return np.maximum((np.atleast_1d(z) * scale) @ w_in + b_in, 0.0) @ w_out + b_out

    return head


def circuit_inputs(ansatz, pqc: dict) -> Callable[[np.ndarray], np.ndarray]:
    """The feature map of a ``CircuitActor`` in numpy: ``state (4,) -> (n_inputs,)`` (the
    reduced state ``(ẋ, φ, φ̇)`` at the ansatz's ``features``, then ``arctan`` or times the
    trained input scaling, ``pqc["input_scaling"]`` of the module's ``pqc_parameters``)."""
    index = np.asarray(ansatz.features, dtype=int) + 1  # the reduced state drops x
    if ansatz.feature_map == "arctan":
        return lambda state: np.arctan(state[index])
    scale = np.asarray(pqc["input_scaling"], np.float64)
    return lambda state: state[index] * scale


def circuit_policy(actor, variables, source: dict) -> HybridPolicy:
    """A ``CircuitActor`` module with ``variables`` as a :class:`HybridPolicy`: its circuit,
    weights and feature map (from ``pqc_parameters``) and head (:func:`circuit_head`)."""
    pqc = actor.apply(variables, method="pqc_parameters")
    return HybridPolicy(head=circuit_head(actor, variables), source=source,
                        circuit=actor.ansatz.circuit, ansatz=actor.ansatz.name,
                        weights=np.asarray(pqc["weights"], np.float64),
                        inputs=circuit_inputs(actor.ansatz, pqc))


def policy_theta(actor, variables) -> float:
    """θ of a hybrid actor (radians), through the module's accessor."""
    return float(np.asarray(actor.apply(variables, method="pqc_theta")))


def load_policy(checkpoint_dir, seed: int = 0) -> HybridPolicy:
    """The actor of ``seed`` in a ``qjax.agents`` run directory, as a :class:`HybridPolicy`.

    An agent on the paper's PQC (``HybridActor``) gives ``theta`` and :func:`numpy_head`; one
    on another ansatz (``CircuitActor``) :func:`circuit_policy`.

    Raises:
        ValueError: the checkpoint is not a hybrid agent (the classical one has no PQC).
    """
    from qjax.agents import load_agent
    from qjax.models import CircuitActor, HybridActor

    ck = load_agent(checkpoint_dir, seed)
    actor, _ = ck.config.make_models()
    source = {"checkpoint": str(checkpoint_dir), "seed": int(seed), "model": ck.config.model,
              "train_frequency_hz": ck.config.frequency_hz,
              "solved_episode": ck.solved_episode}
    if isinstance(actor, CircuitActor):
        return circuit_policy(actor, ck.actor_params,
                              {**source, "ansatz": actor.ansatz.name})
    if not isinstance(actor, HybridActor):
        raise ValueError(  # noqa: TRY004 - a wrong checkpoint is a bad value
            f"checkpoint {checkpoint_dir} seed {seed} is a {ck.config.model} agent; "
            "the hardware path runs hybrid agents only")
    return HybridPolicy(theta=policy_theta(actor, ck.actor_params),
                        head=numpy_head(actor, ck.actor_params), source=source)


def default_agent_dir(ansatz: str = "paper") -> Path:
    """``$QJAX_CACHE_DIR/hardware_agent`` (default ``~/.cache/qjax/hardware_agent``), with
    ``_<ansatz>`` appended for an ansatz other than the paper's."""
    root = os.environ.get("QJAX_CACHE_DIR") or Path.home() / ".cache" / "qjax"
    return Path(root) / ("hardware_agent" if ansatz == "paper" else f"hardware_agent_{ansatz}")


def default_policy(*, progress: bool = True, log: Callable[[str], None] = lambda _: None,
                   ansatz: str = "paper") -> HybridPolicy:
    """The cached small ``hybrid_exact`` agent on ``ansatz``; trained once if missing
    (the paper's: ≈ 10–60 s on a CPU).

    Four seeds train for at most 600 episodes; the first to solve is kept (else the one with
    the best last-100 mean return). ``log`` receives what happens, in one line each.
    """
    from qjax.agents import CheckpointError, TrainConfig, train

    out = default_agent_dir(ansatz)
    meta_path = out / "hardware_agent.json"
    if meta_path.is_file():
        try:
            seed = json.loads(meta_path.read_text())["seed"]
            pol = load_policy(out, seed)
            if pol.ansatz != ansatz:
                raise ValueError(f"it is an agent on ansatz {pol.ansatz!r}")
            return dataclasses.replace(pol, source={**pol.source, "cached": True})
        except (CheckpointError, KeyError, ValueError, json.JSONDecodeError) as e:
            log(f"cached agent in {out} unusable ({e}); training a new one")
    config = TrainConfig(model="hybrid_exact", episodes=DEFAULT_AGENT_EPISODES, ansatz=ansatz)
    log(f"no --checkpoint: training a small hybrid agent on ansatz {ansatz!r} once (seeds "
        f"{list(DEFAULT_AGENT_SEEDS)}, at most {config.episodes} episodes) into {out}")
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


# ---------------------------------------------------------------------------- the plant
@dataclass(frozen=True)
class CartPole:
    """The plant of the loop: the parameters of :class:`qjax.env.CartPoleParams`.

    Attributes:
        params: the environment's parameters (frequency, masses, thresholds, integrator).
    """

    params: Any

    @classmethod
    def at(cls, frequency_hz: float, episode_seconds: float = 10.0) -> CartPole:
        from qjax.env import CartPoleParams

        return cls(CartPoleParams(frequency_hz=frequency_hz, episode_seconds=episode_seconds))

    @property
    def max_steps(self) -> int:
        return self.params.max_steps

    def reset(self, key) -> np.ndarray:
        """The initial state ``(x, ẋ, φ, φ̇)`` of :func:`qjax.env.reset` for ``key``
        (float32 values, held as float64)."""
        from qjax.env import reset

        obs, _ = reset(key, self.params)
        return np.asarray(obs, dtype=np.float64)


def cartpole_step(plant: CartPole, state: np.ndarray, action: int
                  ) -> tuple[np.ndarray, bool]:
    """One control step of CartPole in float64 numpy: Gymnasium's ``CartPoleEnv.step``
    (its equations, evaluation order and precision; tested equal) with the step ``1/f`` of
    ``plant.params``, as :func:`qjax.env.step` computes it in float32.

    Args:
        plant: the parameters.
        state: ``(4,)`` float64 ``(x, ẋ, φ, φ̇)``; the step count is the caller's.
        action: 0 (push left) or 1 (push right).
    Returns:
        ``(next_state, fell)``: the next state and whether the pole fell or the cart left
        the track (truncation at ``max_steps`` is the caller's).
    """
    p = plant.params
    x, x_dot, theta, theta_dot = (np.float64(v) for v in state)
    force = p.force_mag if action == 1 else -p.force_mag
    costheta, sintheta = np.cos(theta), np.sin(theta)
    temp = (force + p.polemass_length * np.square(theta_dot) * sintheta) / p.total_mass
    thetaacc = (p.gravity * sintheta - costheta * temp) / (
        p.length * (4.0 / 3.0 - p.masspole * np.square(costheta) / p.total_mass))
    xacc = temp - p.polemass_length * thetaacc * costheta / p.total_mass
    tau = p.tau
    if p.integrator == "euler":
        x, x_dot, theta, theta_dot = (x + tau * x_dot, x_dot + tau * xacc,
                                      theta + tau * theta_dot, theta_dot + tau * thetaacc)
    else:  # semi-implicit: velocities first
        x_dot = x_dot + tau * xacc
        x = x + tau * x_dot
        theta_dot = theta_dot + tau * thetaacc
        theta = theta + tau * theta_dot
    fell = bool(x < -p.x_threshold or x > p.x_threshold
                or theta < -p.theta_threshold_radians or theta > p.theta_threshold_radians)
    return np.array((x, x_dot, theta, theta_dot), dtype=np.float64), fell


# ---------------------------------------------------------------------------- the loop
def run_episode(*, policy: HybridPolicy, compiler: StepCompiler, backend, plant: CartPole,
                key, sample_actions: bool = False, rng: np.random.Generator | None = None,
                pace_s: float | None = None,
                readout: Callable[[Any], float] | None = None) -> dict:
    """One episode; returns its score and per-step timings (seconds) and bytes.

    Args:
        readout: ``readout(result) -> z`` in place of ``result.expval`` (restless decoding,
            :mod:`qjax.hardware.restless`).
        pace_s: real-time mode: each step starts ``pace_s`` after the previous one (the
            control period); a step whose work (host + backend + the device time the
            backend reports, waited out here) overruns it is a deadline miss.
    Returns:
        ``score``, ``host_s``, ``loop_s``, ``device_s``, ``bytes``, ``iqm_stack_model_s``
        (lists per step), ``deadline_misses`` and ``missed_steps`` (their indices).
    """
    from qjax.hardware.artifacts import serialise_step

    state = plant.reset(key)
    weights, several = policy.circuit_weights, policy.n_outputs > 1
    host, loop, dev, nbytes, stack_model = [], [], [], [], []
    missed_steps: list[int] = []
    steps = 0
    t_next = time.perf_counter()
    for _ in range(plant.max_steps):
        t0 = time.perf_counter()
        x = policy.inputs(state)  # the feature map (the paper's: arctan, x dropped)
        artifacts = compiler.compile(x, weights)
        serialise_step(artifacts)  # what a live backend uploads (bytes as the device wants)
        t2 = time.perf_counter()
        result = backend.execute(artifacts)
        t3 = time.perf_counter()
        z = result.expvals if several else result.expval
        logits = policy.head(z if readout is None else readout(result))
        if sample_actions:
            p = np.exp(logits - logits.max())
            action = int(rng.random() < p[1] / p.sum())
        else:
            action = int(np.argmax(logits))
        t4 = time.perf_counter()
        state, fell = cartpole_step(plant, state, action)
        steps += 1
        host.append((t2 - t0) + (t4 - t3))
        loop.append(t4 - t0)
        dev.append(result.device_s)
        nbytes.append(result.upload_bytes)
        if "iqm_stack_model_s" in result.info:
            stack_model.append(result.info["iqm_stack_model_s"])
        if pace_s is not None:
            missed, t_next = _pace(t4, result.device_s, t3 - t2, t_next, pace_s)
            if missed:
                missed_steps.append(steps - 1)
        if fell:
            break
    return {"score": steps, "host_s": host, "loop_s": loop, "device_s": dev, "bytes": nbytes,
            "iqm_stack_model_s": stack_model, "deadline_misses": len(missed_steps),
            "missed_steps": missed_steps}


def _pace(t_done: float, device_s: float, backend_s: float, t_start: float,
          period_s: float) -> tuple[int, float]:
    """Wait out the device time the backend did not spend in real time (an emulator
    simulates ``device_s`` in far less; a live backend waits for the device itself), then the
    rest of the control period. Returns ``(missed, next step's start)``."""
    t_ready = t_done + max(device_s - backend_s, 0.0)
    deadline = t_start + period_s
    if t_ready > deadline:
        _sleep_until(t_ready)
        return 1, t_ready
    _sleep_until(deadline)
    return 0, deadline


def _sleep_until(t: float) -> None:
    """Sleep to 1 ms before ``t`` (the OS may wake a sleeper late), then yield until ``t``."""
    while True:
        left = t - time.perf_counter()
        if left <= 0:
            return
        time.sleep(left - 1e-3 if left > 2e-3 else 0)


def run_sweep(*, policy: HybridPolicy | Callable[[], HybridPolicy], calibration: Calibration,
              backends: dict[str, dict], shots_list: list[int], episodes: int,
              frequency_hz: float, mode: str, reset_wait_us: float, env_seed: int = 0,
              shot_seed: int = 0, sample_actions: bool = False,
              header_version: str = DEFAULT_HEADER_VERSION, realtime: bool = False,
              readout: Callable[[str, Any], Callable | None] | None = None,
              on_episode: Callable[[str, int, int, dict], None] | None = None,
              on_row: Callable[[dict], None] | None = None, circuit=None,
              episode_seconds: float = 10.0) -> dict:
    """Every backend × shot count: ``episodes`` episodes each (same env seeds throughout).

    One backend object per name serves all shot counts (a live backend keeps its connection;
    ``setup`` runs once per shot count). All backends are made and set up for the first shot
    count before any episode runs, so a bad argument or an unreachable instrument fails at
    the start; whatever happens, every backend made is closed. ``policy`` may be a function
    that returns the agent: it is called after that, so a bad backend fails before any
    training.

    Args:
        backends: ``{name: constructor keyword arguments}``, in run order.
        realtime: pace each step at ``1 / frequency_hz`` (:func:`run_episode`'s ``pace_s``).
        readout: ``readout(backend name, program)`` gives the ``readout`` of
            :func:`run_episode` for that backend and shot count (``None``: ``expval``).
        on_episode: ``(backend, shots, episode, result)`` after each episode.
        on_row: each row as soon as its shot count is done (a caller writes it at once, so a
            later failure keeps what was measured).
        circuit: the agent's :class:`~qjax.quantum.circuits.Circuit` (``None``: the paper's
            PQC): one qubit compiles to PRX pulses (:class:`StepCompiler`), several to a
            gate-level program (:class:`GateStepCompiler`, for ``iqm``; the pulse-level
            backends refuse it at setup, before any training).
        episode_seconds: simulated time of a full episode (``max_steps = round(T f)``).
    Returns:
        ``{"rows": [...], "policy": HybridPolicy}``; a row is :func:`summarise`'s.
    """
    import jax

    plant = CartPole.at(frequency_hz, episode_seconds)
    compiler = make_compiler(calibration, mode=mode, header_version=header_version,
                             circuit=circuit)
    programs = {shots: compiler.program(shots=shots, reset_wait_us=reset_wait_us)
                for shots in shots_list}
    made: dict = {}
    rows = []
    try:
        for name, kwargs in backends.items():
            made[name] = make_backend(name, **kwargs)
        for be in made.values():
            be.setup(programs[shots_list[0]])
        if callable(policy):
            policy = policy()
        if policy.circuit != circuit:
            raise ValueError(f"the agent's circuit ({policy.ansatz}) is not the one the run "
                             f"was compiled for ({'paper' if circuit is None else circuit.name})")
        for name, backend in made.items():
            for i, shots in enumerate(shots_list):
                if i > 0:
                    backend.setup(programs[shots])
                rng = np.random.default_rng(shot_seed)
                decode = readout(name, programs[shots]) if readout is not None else None
                eps = []
                t_start = time.perf_counter()
                for e in range(episodes):
                    key = jax.random.fold_in(jax.random.key(env_seed), e)
                    eps.append(run_episode(policy=policy, compiler=compiler, backend=backend,
                                           plant=plant, key=jax.random.split(key)[0],
                                           rng=rng, sample_actions=sample_actions,
                                           readout=decode,
                                           pace_s=1.0 / frequency_hz if realtime else None))
                    if on_episode is not None:
                        on_episode(name, shots, e, eps[-1])
                rows.append(summarise(name, programs[shots], eps, time.perf_counter() - t_start,
                                      frequency_hz=frequency_hz, max_steps=plant.max_steps))
                if on_row is not None:
                    on_row(rows[-1])
    finally:
        errors = []
        for name, be in made.items():
            try:
                be.close()
            except Exception as e:  # noqa: BLE001 - close the others; keep the first error
                errors.append(f"closing backend {name} failed: {e}")
    return {"rows": rows, "policy": policy, "close_errors": errors}


def summarise(name: str, program, eps: list[dict], wall_s: float, *, frequency_hz: float,
              max_steps: int) -> dict:
    """One table row: the episodes of one backend at one shot count."""
    host, loop, dev, nb, stack = (np.concatenate([x[k] for x in eps]) for k in (
        "host_s", "loop_s", "device_s", "bytes", "iqm_stack_model_s"))
    scores = [x["score"] for x in eps]
    shots = program.shots
    mean_host, mean_dev = float(np.mean(host)), float(np.mean(dev))
    return {
        "backend": name, "shots": shots, "mode": program.mode, "episodes": len(eps),
        "steps": len(host), "frequency_hz": frequency_hz, "max_steps": max_steps,
        "host_ms_mean": 1e3 * mean_host, "host_ms_p99": 1e3 * float(np.percentile(host, 99)),
        "host_it_s": 1.0 / mean_host,
        "device_s": mean_dev, "device_it_s": 1.0 / mean_dev,
        "projected_it_s": 1.0 / (mean_host + mean_dev),
        "loop_it_s": 1.0 / float(np.mean(loop)),
        "bytes_per_step": float(np.mean(nb)),
        "score_mean": float(np.mean(scores)), "score_std": float(np.std(scores)),
        "scores": scores, "wall_s": wall_s, "ct_validated_by": program.ct_validated_by,
        "deadline_misses": [x["deadline_misses"] for x in eps],
        # the latency model (fit to Table 2) for this program: low-level path, IQM stack
        # (None for a gate-level program: it has no low-level pulse path)
        "model_low_level_it_s": float(program_model(program).rate_hz(shots))
        if program.sequence else None,
        "model_iqm_stack_it_s": 1.0 / float(np.mean(stack)) if len(stack) else None,
        "paper_low_level_it_s": PAPER_LOW_LEVEL.get(shots),
        "paper_iqm_stack_it_s": PAPER_IQM_STACK.get(shots),
        "paper_score": PAPER_SCORE.get(shots),
    }
