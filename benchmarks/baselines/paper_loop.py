"""The paper's way of training, re-implemented faithfully and timed on a short slice.

    python -m benchmarks.baselines.paper_loop [--model hybrid_ps] [--episodes 3] [--shots 1024]

One agent, Algorithm 1 of the paper, a Python loop over environment steps: Gymnasium's
``CartPole-v1`` (``gymnasium.make``), and at every step the actor's and the critic's
circuit each executed through Qiskit (``BasicSimulator`` with 1024 shots for
``hybrid_ps``; ``Statevector`` for ``hybrid_exact``; no circuit for ``classical``). The
per-step "tapes" (forward caches) are kept for the end-of-episode update, as PyTorch's
autograd would; the PQC gradient of each stored step is the parameter-shift rule run as
two extra circuit executions (one ``run`` of the ``theta +- pi/2`` pair per network per
step, as a TorchConnector-style backward issues them).

PyTorch is not installed here, so the tiny networks (hybrid head 32-ReLU-out, classical
MLP 128-256) are **numpy** with hand-written backpropagation and Adam; numpy is faster
than PyTorch eager for matrices this small, so the paper-style figures are if anything
optimistic for the paper's stack. Nothing is jitted.

The cost of one agent-episode is ``steps x (per-step cost)``; the JSON reports the
per-step split (environment, forward circuits, backward shifted circuits, numpy) so
that :mod:`benchmarks.ensemble_vs_paper_loop` can extrapolate to any episode length.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from benchmarks._common import base_parser, optional_import, write_json

MODELS = ("classical", "hybrid_exact", "hybrid_ps")


# ------------------------------------------------------------------ numpy networks
class MLP:
    """Dense layers with ReLU between them and PyTorch's default init (numpy)."""

    def __init__(self, rng: np.random.Generator, sizes: list[int]):
        self.params = []
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(fan_in)
            self.params += [rng.uniform(-bound, bound, (fan_in, fan_out)),
                            rng.uniform(-bound, bound, (fan_out,))]

    def forward(self, x: np.ndarray):
        cache = [x]
        n = len(self.params) // 2
        for i in range(n):
            x = x @ self.params[2 * i] + self.params[2 * i + 1]
            if i < n - 1:
                x = np.maximum(x, 0.0)
            cache.append(x)
        return x, cache

    def backward(self, cache, g: np.ndarray):
        """Gradients of every parameter and of the input, for output cotangent ``g``."""
        n = len(self.params) // 2
        grads = [None] * len(self.params)
        for i in reversed(range(n)):
            if i < n - 1:
                g = g * (cache[i + 1] > 0)
            grads[2 * i] = np.outer(cache[i], g)
            grads[2 * i + 1] = g
            g = self.params[2 * i] @ g
        return grads, g


class Adam:
    def __init__(self, params, lr, b1=0.9, b2=0.999, eps=1e-8):
        self.lr, self.b1, self.b2, self.eps, self.t = lr, b1, b2, eps, 0
        self.m = [np.zeros_like(p) for p in params]
        self.v = [np.zeros_like(p) for p in params]

    def step(self, params, grads):
        self.t += 1
        for i, g in enumerate(grads):
            self.m[i] = self.b1 * self.m[i] + (1 - self.b1) * g
            self.v[i] = self.b2 * self.v[i] + (1 - self.b2) * g * g
            mh = self.m[i] / (1 - self.b1 ** self.t)
            vh = self.v[i] / (1 - self.b2 ** self.t)
            params[i] -= self.lr * mh / (np.sqrt(vh) + self.eps)


# ------------------------------------------------------------------ Qiskit circuit
@dataclass
class Timers:
    env: float = 0.0
    circuit_forward: float = 0.0
    circuit_backward: float = 0.0
    circuits_run: int = 0
    steps: int = 0
    episodes: int = 0
    lengths: list = field(default_factory=list)


class QiskitPQC:
    """The paper's circuit executed through Qiskit, one circuit per evaluation."""

    def __init__(self, mode: str, shots: int, timers: Timers, seed: int = 0):
        from qjax.quantum.qiskit_export import qiskit_template

        qc, _ = qiskit_template(measure=mode == "shots")
        self.mode, self.shots, self.timers = mode, shots, timers
        self._seed = seed
        if mode == "shots":
            from qiskit.providers.basic_provider import BasicSimulator

            self.backend = BasicSimulator()
        else:
            from qiskit.quantum_info import SparsePauliOp, Statevector

            self._sv, self._z = Statevector, SparsePauliOp("Z")
        self.template = qc

    def _run(self, circuits) -> list[float]:
        self.timers.circuits_run += len(circuits)
        if self.mode == "shots":
            self._seed += 1
            res = self.backend.run(circuits, shots=self.shots, seed_simulator=self._seed).result()
            counts = res.get_counts()
            counts = [counts] if isinstance(counts, dict) else counts
            return [1.0 - 2.0 * c.get("1", 0) / self.shots for c in counts]
        return [float(np.real(self._sv(c).expectation_value(self._z))) for c in circuits]

    def _bind(self, beta, theta):
        return self.template.assign_parameters([float(beta[0]), float(beta[1]),
                                                float(beta[2]), float(theta)])

    def expval(self, beta, theta) -> float:
        t0 = time.perf_counter()
        out = self._run([self._bind(beta, theta)])[0]
        self.timers.circuit_forward += time.perf_counter() - t0
        return out

    def shift_grad(self, beta, theta) -> float:
        """d<Z>/dtheta = [f(theta + pi/2) - f(theta - pi/2)] / 2, two circuit executions."""
        t0 = time.perf_counter()
        plus, minus = self._run([self._bind(beta, theta + math.pi / 2),
                                 self._bind(beta, theta - math.pi / 2)])
        self.timers.circuit_backward += time.perf_counter() - t0
        return 0.5 * (plus - minus)


class Network:
    """Actor (out=2) or critic (out=1): hybrid (PQC + 32-ReLU head) or classical MLP."""

    def __init__(self, rng, model: str, out: int, pqc: QiskitPQC | None, lr: float):
        self.model, self.pqc = model, pqc
        if model == "classical":
            self.mlp = MLP(rng, [3, 128, 256, out])
            self.theta = None
        else:
            self.mlp = MLP(rng, [32, 32, out])
            self.theta = np.array([rng.uniform(-math.pi, math.pi)])
        self.opt = Adam(self.params, lr)

    @property
    def params(self):
        return self.mlp.params + ([self.theta] if self.theta is not None else [])

    def forward(self, obs):
        """Returns ``(output, tape)``; the tape is what backward needs for this step."""
        s = np.asarray(obs[1:], dtype=np.float64)
        if self.model == "classical":
            out, cache = self.mlp.forward(s)
            return out, (cache, None)
        beta = np.arctan(s)
        z = self.pqc.expval(beta, self.theta[0])
        out, cache = self.mlp.forward(np.full(32, z))
        return out, (cache, beta)

    def backward(self, tape, g):
        cache, beta = tape
        grads, g_in = self.mlp.backward(cache, g)
        if self.theta is not None:
            dz = float(np.sum(g_in))  # z was copied to all 32 inputs
            grads.append(np.array([dz * self.pqc.shift_grad(beta, self.theta[0])]))
        return grads


def _huber_grad(e, delta):
    return np.clip(e, -delta, delta)


def train_episode(env, actor: Network, critic: Network, rng, timers: Timers, *,
                  gamma: float = 0.99, delta: float = 1.0, normalize: bool = True,
                  max_steps: int | None = None) -> float:
    """One episode of Algorithm 1: rollout with per-step tapes, returns, one Adam step each."""
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=int(rng.integers(2**31)))
    timers.env += time.perf_counter() - t0
    tapes_a, tapes_c, actions, probs, rewards, dones, values = [], [], [], [], [], [], []
    done = False
    while not done:
        logits, tape_a = actor.forward(obs)
        v, tape_c = critic.forward(obs)
        p = np.exp(logits - logits.max())
        p /= p.sum()
        a = int(rng.random() < p[1])
        t0 = time.perf_counter()
        obs, r, terminated, truncated, _ = env.step(a)
        timers.env += time.perf_counter() - t0
        tapes_a.append(tape_a)
        tapes_c.append(tape_c)
        actions.append(a)
        probs.append(p)
        rewards.append(r)
        dones.append(terminated)
        values.append(float(v[0]))
        timers.steps += 1
        done = terminated or truncated or (max_steps is not None and len(rewards) >= max_steps)

    # RETURNS: R_k = r_k + gamma R_{k+1} (1 - d_k), from R_T = V(s_T)
    r_next = float(critic.forward(obs)[0][0])
    returns = np.empty(len(rewards))
    for k in reversed(range(len(rewards))):
        r_next = rewards[k] + gamma * r_next * (1.0 - dones[k])
        returns[k] = r_next
    if normalize and len(returns) > 1:
        returns = (returns - returns.mean()) / (returns.std() + 1e-8)
    adv = returns - np.asarray(values)
    n = len(rewards)

    # UPDATE: backward through every stored tape (parameter shift for each step's PQC)
    ga = [np.zeros_like(q) for q in actor.params]
    gc = [np.zeros_like(q) for q in critic.params]
    for k in range(n):
        onehot = np.eye(2)[actions[k]]
        g_logits = -(adv[k] / n) * (onehot - probs[k])
        for acc, g in zip(ga, actor.backward(tapes_a[k], g_logits), strict=True):
            acc += g
        g_v = np.array([-_huber_grad(returns[k] - values[k], delta) / n])
        for acc, g in zip(gc, critic.backward(tapes_c[k], g_v), strict=True):
            acc += g
    actor.opt.step(actor.params, ga)
    critic.opt.step(critic.params, gc)
    timers.episodes += 1
    timers.lengths.append(n)
    return float(sum(rewards))


def run(model: str, *, episodes: int, shots: int, seed: int = 0,
        max_steps: int | None = None, lr: float = 0.01) -> dict:
    """Train one agent for ``episodes`` episodes the paper's way; return the timing split."""
    gym = optional_import("gymnasium", hint="pip install gymnasium")
    if gym is None:
        return {"model": model, "skipped": "gymnasium not installed"}
    if model != "classical" and optional_import("qiskit", hint="pip install qiskit") is None:
        return {"model": model, "skipped": "qiskit not installed"}
    timers = Timers()
    rng = np.random.default_rng(seed)
    mode = {"hybrid_ps": "shots", "hybrid_exact": "statevector"}.get(model)
    pqc_a = QiskitPQC(mode, shots, timers, seed=1) if mode else None
    pqc_c = QiskitPQC(mode, shots, timers, seed=2) if mode else None
    actor = Network(rng, model, 2, pqc_a, lr)
    critic = Network(rng, model, 1, pqc_c, lr)
    env = gym.make("CartPole-v1")
    env.reset(seed=seed)  # warm-up: first reset/step pay one-off import and check costs
    env.step(0)
    rets = []
    t0 = time.perf_counter()
    for _ in range(episodes):
        rets.append(train_episode(env, actor, critic, rng, timers, max_steps=max_steps))
    wall = time.perf_counter() - t0
    env.close()
    steps = max(timers.steps, 1)
    other = wall - timers.env - timers.circuit_forward - timers.circuit_backward
    return {
        "model": model, "backend": {"hybrid_ps": f"qiskit BasicSimulator, {shots} shots",
                                    "hybrid_exact": "qiskit Statevector",
                                    "classical": "none (numpy MLP)"}[model],
        "networks": "numpy (hand-written backprop + Adam), no jit", "episodes": episodes,
        "steps": timers.steps, "episode_lengths": timers.lengths, "returns": rets,
        "wall_s": wall, "s_per_step": wall / steps,
        "s_per_step_split": {"env": timers.env / steps,
                             "circuits_forward": timers.circuit_forward / steps,
                             "circuits_backward": timers.circuit_backward / steps,
                             "numpy_and_python": other / steps},
        "circuits_per_step": timers.circuits_run / steps,
        "s_per_full_episode_500": 500 * wall / steps,
    }


def main(argv=None) -> dict:
    p = base_parser("paper_loop", __doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", choices=MODELS, default=list(MODELS))
    p.add_argument("--episodes", type=int, default=None, help="episodes timed per model")
    p.add_argument("--shots", type=int, default=1024)
    args = p.parse_args(argv)
    episodes = args.episodes or (1 if args.quick else 3)
    max_steps = 5 if args.quick else None
    rows = []
    print(f"{'model':>13} {'steps':>6} {'s/step':>9} {'s/500-step ep':>14} "
          f"{'circuits/step':>13}  split (env / fwd circuits / bwd circuits / numpy)")
    for model in args.models:
        r = run(model, episodes=episodes, shots=args.shots, max_steps=max_steps)
        rows.append(r)
        if "skipped" in r:
            print(f"[skip] {model}: {r['skipped']}")
            continue
        sp = r["s_per_step_split"]
        print(f"{model:>13} {r['steps']:>6} {r['s_per_step']:>9.2e} "
              f"{r['s_per_full_episode_500']:>14.2f} {r['circuits_per_step']:>13.1f}  "
              f"{sp['env']:.1e} / {sp['circuits_forward']:.1e} / "
              f"{sp['circuits_backward']:.1e} / {sp['numpy_and_python']:.1e}", flush=True)
    payload = {"benchmark": "paper_loop", "quick": args.quick, "shots": args.shots,
               "rows": rows}
    write_json(args.out, payload)
    return payload


if __name__ == "__main__":
    main()
