"""Flax actor and critic networks of the paper: single-qubit hybrid and classical MLP.

Both families take the full CartPole observation ``(x, x_dot, phi, phi_dot)`` of shape
``(..., 4)`` and drop the cart position themselves (the paper's reduced state, §2.1.1).

Initialisation follows PyTorch's ``nn.Linear`` default (the paper's code is PyTorch):
kernel and bias ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)). The PQC angle ``theta`` of each
hybrid network is drawn U(-pi, pi) from the network's own init key.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from qjax.env import encode_beta, features, reduced_state
from qjax.models.ansatz import Ansatz, make_ansatz
from qjax.models.pqc import PQCConfig
from qjax.quantum import estimate_from_prob_one, observed_shot_expval, pqc_expval, prob_one
from qjax.quantum._stored import kept
from qjax.quantum.noise import NoiseProfile

__all__ = [
    "MODEL_NAMES",
    "CircuitActor",
    "CircuitCritic",
    "ClassicalActor",
    "ClassicalCritic",
    "HybridActor",
    "HybridCritic",
    "ObservableDense",
    "RepeatedDense",
    "TorchDense",
    "make_models",
    "pqc_output_shape",
]

#: The three model names of the ensemble study.
MODEL_NAMES = ("classical", "hybrid_exact", "hybrid_ps")


def _torch_uniform(fan_in: int):
    bound = 1.0 / math.sqrt(fan_in)

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class TorchDense(nn.Module):
    """``nn.Dense`` with PyTorch's default ``nn.Linear`` initialisation."""

    features: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        fan_in = x.shape[-1]
        kernel = self.param("kernel", _torch_uniform(fan_in), (fan_in, self.features))
        bias = self.param("bias", _torch_uniform(fan_in), (self.features,))
        return add_bias(jnp.dot(x, kernel), bias)


@jax.custom_vjp
def add_bias(y: jax.Array, bias: jax.Array) -> jax.Array:
    """``y + bias`` (``bias`` broadcast over ``y``'s leading axes), whose gradient for
    ``bias`` sums the leading axes row by row in order (:func:`ordered_sum`) instead of by
    XLA's reduction, whose rounding depends on the shapes around it (under ``vmap``, the
    batch size): a network's gradients are then the same bit for bit in a batch of any
    size."""
    return y + bias


def _add_bias_fwd(y, bias):
    return y + bias, None


def _add_bias_bwd(_, g):
    return g, ordered_sum(g.reshape((-1,) + g.shape[-1:])) if g.ndim > 1 else g


add_bias.defvjp(_add_bias_fwd, _add_bias_bwd)


class RepeatedDense(nn.Module):
    """``TorchDense(features)`` applied to a scalar repeated ``repeat`` times, computed as
    ``z * kernel.sum(0) + bias`` (the same function, parameters and gradients; ``repeat``
    times fewer multiplies). The paper's hybrid heads repeat the PQC output 32 times into
    a Dense layer; the parameters are those of that layer (kernel ``(repeat, features)``,
    PyTorch init with fan-in ``repeat``)."""

    features: int
    repeat: int

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        kernel = self.param("kernel", _torch_uniform(self.repeat), (self.repeat, self.features))
        bias = self.param("bias", _torch_uniform(self.repeat), (self.features,))
        return add_bias(jnp.asarray(z)[..., None] * ordered_sum(kernel), bias)


#: Rows :func:`ordered_sum` adds unrolled (more: the same order in a ``lax.scan``).
_UNROLLED_ROWS = 64


@jax.custom_vjp
def ordered_sum(x: jax.Array) -> jax.Array:
    """``x.sum(0)`` added row by row in order, ``((x_0 + x_1) + x_2) + ...``: elementwise
    adds, which XLA's CPU code rounds the same in a batch of any size (its reductions do
    not: their loops depend on the shapes around them). Its gradient is the cotangent
    broadcast to every row (autodiff of the chain would pad each row's and add them all,
    rows times the work)."""
    if x.shape[0] > _UNROLLED_ROWS:  # (a long unrolled chain would swell the program)
        return jax.lax.scan(lambda acc, row: (acc + row, None), x[0], x[1:])[0]
    acc = x[0]
    for row in range(1, x.shape[0]):
        acc = acc + x[row]
    return acc


def _ordered_sum_fwd(x):
    return ordered_sum(x), x.shape


def _ordered_sum_bwd(shape, g):
    # (+ 0.0: the value autodiff of the chain gives, -0.0 included, which it adds to 0)
    return (jnp.broadcast_to(g, shape) + jnp.zeros((), g.dtype),)


ordered_sum.defvjp(_ordered_sum_fwd, _ordered_sum_bwd)


def pairwise_sum(x: jax.Array) -> jax.Array:
    """``x.sum(-1)`` in a fixed order: the last axis zero-padded to a power of two, then
    its halves added elementwise until one element is left. Elementwise adds round the same
    in a batch of any size; XLA's CPU reductions do not (:func:`ordered_sum`): a ``vmap``
    of ``jnp.sum`` over a 500-step episode rounds differently for batches of up to 8 agents
    than for 10 or more."""
    x = jnp.asarray(x)
    n = x.shape[-1]
    if n == 0:
        return jnp.zeros(x.shape[:-1], x.dtype)
    size = 1 << (n - 1).bit_length()
    if size != n:  # (x + 0 is x, up to the sign of a zero)
        x = jnp.concatenate([x, jnp.zeros(x.shape[:-1] + (size - n,), x.dtype)], axis=-1)
    while x.shape[-1] > 1:
        half = x.shape[-1] // 2
        x = x[..., :half] + x[..., half:]
    return x[..., 0]


def _theta_init(key, shape=(), dtype=jnp.float32):
    return jax.random.uniform(key, shape, dtype, -jnp.pi, jnp.pi)


class _HybridBase(nn.Module):
    """β = arctan(x_dot, phi, phi_dot) -> PQC <Z> (own ``theta``) -> repeat -> Dense ReLU
    -> Dense(out)."""

    pqc: PQCConfig = PQCConfig()
    hidden: int = 32
    repeat: int = 32
    out: int = 1

    def setup(self):
        self.theta = self.param("theta", _theta_init, ())
        self.hidden_layer = RepeatedDense(self.hidden, self.repeat)
        self.output_layer = TorchDense(self.out)

    def expval(self, obs: jax.Array, key: jax.Array | None = None,
               observed: jax.Array | None = None) -> jax.Array:
        """The PQC output <Z> for observations ``(..., 4)``: shape ``(...)``.

        ``key`` is needed when ``pqc.shots`` is set; one key covers the whole batch
        (independent shots per element). ``observed``: with finite shots, estimates already
        measured for these observations (e.g. while acting); they are returned as they are,
        and ``key`` then only feeds the parameter-shift circuits of the gradient
        (:func:`qjax.quantum.observed_shot_expval`). Ignored without shots (the exact value
        is recomputed).
        """
        beta = encode_beta(obs)
        if observed is not None and self.pqc.shots is not None:
            return observed_shot_expval(observed, key, beta, self.theta, self.pqc.shots,
                                        self.pqc.noise, mitigate=self.pqc.mitigate)
        z = pqc_expval(key, beta, self.theta, shots=self.pqc.shots, noise=self.pqc.noise,
                       mitigate=self.pqc.mitigate)
        # stored: fused into the head's hidden layer, the circuit would run once per unit
        return kept(z) if self.pqc.shots is None else z

    def measure(self, obs: jax.Array, key: jax.Array,
                uniforms: jax.Array | None = None) -> jax.Array:
        """The finite-shot estimate ``expval(obs, key)`` returns, without its gradient rule
        (for acting); ``uniforms``: the sampler's, drawn ahead from ``key``
        (:func:`qjax.quantum.sampling.binomial_uniforms`), which gives the same value."""
        if self.pqc.shots is None:
            raise ValueError("measure needs a finite-shot PQC (pqc.shots)")
        beta = encode_beta(obs)
        return estimate_from_prob_one(key, prob_one(beta, self.theta, self.pqc.noise),
                                      self.pqc.shots, self.pqc.noise,
                                      mitigate=self.pqc.mitigate, uniforms=uniforms)

    def _head(self, z: jax.Array) -> jax.Array:
        h = nn.relu(self.hidden_layer(z))
        return self.output_layer(h)

    def pqc_theta(self) -> jax.Array:
        """θ, the PQC's trainable angle (radians, shape ``()``):
        ``model.apply(variables, method="pqc_theta")``."""
        return self.theta

    def pqc_parameters(self) -> dict[str, jax.Array]:
        """The circuit-side trainable parameters by name, ``{"theta": θ}`` (as every
        hybrid model: :meth:`CircuitActor.pqc_parameters`)."""
        return {"theta": self.theta}

    def inference_expval(self, obs: jax.Array, key: jax.Array | None, shots=None,
                         noise=None, mitigate=False) -> jax.Array:
        """<Z> as a deployed PQC reads it (no gradient rule), shape ``(...)``: exact or
        ``1 - 2 k/N`` of ``k ~ Binomial(N, P(read 1))`` (``shots`` may be a traced integer
        array), under a :class:`~qjax.quantum.NoiseProfile` ``noise``, mitigated where
        ``mitigate`` (a bool or a traced bool; no effect without noise)."""
        if noise is not None and not isinstance(noise, NoiseProfile):
            raise ValueError("the paper's circuit runs under a single-qubit NoiseProfile, got "
                             f"{type(noise).__name__}")
        beta = encode_beta(obs)
        if noise is None and not isinstance(mitigate, bool):
            mitigate = False  # a traced flag over an ideal circuit changes nothing
        if shots is None:
            return pqc_expval(None, beta, self.theta, noise=noise, mitigate=mitigate)
        return estimate_from_prob_one(key, prob_one(beta, self.theta, noise), shots, noise,
                                      mitigate=mitigate)

    def head_arrays(self) -> dict[str, jax.Array]:
        """The classical head as arrays, ``model.apply(variables, method="head_arrays")``:
        ``head(z) = relu(z · hidden_kernel.sum(0) + hidden_bias) @ out_kernel + out_bias``
        (``hidden_kernel (repeat, hidden)``, ``hidden_bias (hidden,)``, ``out_kernel
        (hidden, out)``, ``out_bias (out,)``), for a host-side evaluation of the head."""
        hidden = self.hidden_layer.variables["params"]
        out = self.output_layer.variables["params"]
        return {"hidden_kernel": hidden["kernel"], "hidden_bias": hidden["bias"],
                "out_kernel": out["kernel"], "out_bias": out["bias"]}


class HybridActor(_HybridBase):
    """Hybrid actor: ``__call__(obs (..., 4), key=None) -> logits (..., 2)``.

    ``head(z)`` maps a PQC output ``z`` of shape ``(...)`` to logits ``(..., 2)``, so a PQC run
    elsewhere (hardware, a batched evaluator) can be combined with the classical head:
    ``actor.apply(variables, z, method="head")``. ``variables["params"]["theta"]`` is the
    trainable PQC angle (radians).
    """

    out: int = 2

    def head(self, z: jax.Array) -> jax.Array:
        return self._head(z)

    def __call__(self, obs: jax.Array, key: jax.Array | None = None,
                 observed: jax.Array | None = None) -> jax.Array:
        return self._head(self.expval(obs, key, observed))


class HybridCritic(_HybridBase):
    """Hybrid critic: ``__call__(obs (..., 4), key=None) -> value (...)``; ``head(z)`` as for
    :class:`HybridActor`, returning the value of shape ``(...)``."""

    out: int = 1

    def head(self, z: jax.Array) -> jax.Array:
        return self._head(z)[..., 0]

    def __call__(self, obs: jax.Array, key: jax.Array | None = None,
                 observed: jax.Array | None = None) -> jax.Array:
        return self.head(self.expval(obs, key, observed))


class ObservableDense(nn.Module):
    """``TorchDense(features)`` on each of ``n`` circuit outputs repeated ``repeat`` times
    (fan-in ``n * repeat``), computed as ``z @ kernel.sum(0) + bias`` with kernel
    ``(repeat, n, features)``: the paper's repeat-into-Dense head for several outputs."""

    features: int
    repeat: int

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        n = z.shape[-1]
        fan_in = n * self.repeat
        kernel = self.param("kernel", _torch_uniform(fan_in), (self.repeat, n, self.features))
        bias = self.param("bias", _torch_uniform(fan_in), (self.features,))
        return add_bias(jnp.dot(z, ordered_sum(kernel)), bias)


class _CircuitBase(nn.Module):
    """Feature map -> an :class:`~qjax.models.ansatz.Ansatz`'s circuit (own ``weights``,
    U(-pi, pi)) -> ``<Z_i>`` (times trainable observable weights if asked) -> repeat ->
    Dense ReLU -> Dense(out). ``pqc`` as for the paper's models (no device noise)."""

    ansatz: Ansatz = None
    pqc: PQCConfig = PQCConfig()
    hidden: int = 32
    repeat: int = 32
    out: int = 1

    def setup(self):
        c = self.ansatz.circuit
        self.weights = self.param("weights", _theta_init, (c.n_weights,))
        if self.ansatz.feature_map == "scaled":
            self.input_scaling = self.param("input_scaling", nn.initializers.ones,
                                            (c.n_inputs,))
        if self.ansatz.observable_weights:
            self.observable_weights = self.param("observable_weights", nn.initializers.ones,
                                                 (c.n_qubits,))
        self.hidden_layer = ObservableDense(self.hidden, self.repeat)
        self.output_layer = TorchDense(self.out)

    def _inputs(self, obs):
        s = reduced_state(obs)[..., list(self.ansatz.features)]
        if self.ansatz.feature_map == "arctan":
            return features.arctan(s)
        return s * self.input_scaling

    def _read(self, z):
        return z * self.observable_weights if self.ansatz.observable_weights else z

    def expval(self, obs: jax.Array, key: jax.Array | None = None,
               observed: jax.Array | None = None) -> jax.Array:
        """``<Z_i>`` (exact, or an N-shot estimate with parameter-shift gradients),
        shape ``(..., n_qubits)``, or ``(...)`` for one qubit (as the paper's models);
        ``observed`` as for the paper's models."""
        c, x = self.ansatz.circuit, self._inputs(obs)
        if self.pqc.shots is None:
            return self._squeeze(c.expval(x, self.weights))
        if key is None:
            raise ValueError("a shot-based circuit needs a PRNG key")
        if observed is not None:
            z = observed[..., None] if c.n_qubits == 1 else observed
            return self._squeeze(c.observed_shot_expval(z, key, x, self.weights,
                                                        self.pqc.shots))
        return self._squeeze(c.shot_expval(key, x, self.weights, self.pqc.shots))

    def _squeeze(self, z):
        return z[..., 0] if self.ansatz.circuit.n_qubits == 1 else z

    def measure(self, obs: jax.Array, key: jax.Array,
                uniforms: jax.Array | None = None) -> jax.Array:
        """The finite-shot estimate ``expval(obs, key)`` returns (``uniforms`` unused)."""
        del uniforms
        if self.pqc.shots is None:
            raise ValueError("measure needs a finite-shot PQC (pqc.shots)")
        x = jax.lax.stop_gradient(self._inputs(obs))
        return self._squeeze(self.ansatz.circuit.shot_expval(key, x, self.weights,
                                                             self.pqc.shots))

    def inference_expval(self, obs: jax.Array, key: jax.Array | None, shots=None,
                         noise=None, mitigate=False) -> jax.Array:
        """``<Z_i>`` as a deployed circuit reads it (no gradient rule), shape as
        :meth:`expval`: exact or ``shots`` measurements (a traced integer array allowed),
        under ``noise``, a :class:`~qjax.quantum.DeviceNoise` for the circuit's qubits (the
        circuit then runs as :meth:`~qjax.quantum.Circuit.to_native` lowers it for the
        device's couplers), with readout mitigation where ``mitigate``."""
        from qjax.quantum.device_noise import DeviceNoise

        c = self.ansatz.circuit
        if noise is not None:
            if not isinstance(noise, DeviceNoise):
                raise ValueError(f"ansatz {self.ansatz.name!r} runs under a DeviceNoise for its "
                                 f"{c.n_qubits} qubits, got {type(noise).__name__}")
            c = c.to_native(noise.coupled_pairs())
        x = jax.lax.stop_gradient(self._inputs(obs))
        return self._squeeze(c.readout_estimate(key, x, self.weights, shots, noise=noise,
                                                mitigate=mitigate))

    def pqc_parameters(self) -> dict[str, jax.Array]:
        """The circuit-side trainable parameters by name (``weights``, and
        ``input_scaling`` / ``observable_weights`` where the ansatz has them):
        ``model.apply(variables, method="pqc_parameters")``."""
        out = {"weights": self.weights}
        if self.ansatz.feature_map == "scaled":
            out["input_scaling"] = self.input_scaling
        if self.ansatz.observable_weights:
            out["observable_weights"] = self.observable_weights
        return out

    def _head(self, z: jax.Array) -> jax.Array:
        z = z[..., None] if self.ansatz.circuit.n_qubits == 1 else z
        h = nn.relu(self.hidden_layer(self._read(z)))
        return self.output_layer(h)

    def head_arrays(self) -> dict[str, jax.Array]:
        """The classical head as arrays, ``model.apply(variables, method="head_arrays")``:
        ``head(z) = relu((z * observable_weights) @ hidden_kernel.sum(0) + hidden_bias)
        @ out_kernel + out_bias`` for ``z (n_qubits,)`` (``hidden_kernel (repeat, n_qubits,
        hidden)``; ``observable_weights`` is ones where the ansatz has none), for a
        host-side evaluation of the head."""
        hidden = self.hidden_layer.variables["params"]
        out = self.output_layer.variables["params"]
        n = self.ansatz.circuit.n_qubits
        obs_w = self.observable_weights if self.ansatz.observable_weights else jnp.ones(n)
        return {"hidden_kernel": hidden["kernel"], "hidden_bias": hidden["bias"],
                "out_kernel": out["kernel"], "out_bias": out["bias"],
                "observable_weights": obs_w}


class CircuitActor(_CircuitBase):
    """Actor on any :class:`~qjax.models.ansatz.Ansatz`: ``__call__(obs (..., 4), key=None)
    -> logits (..., 2)``; ``head(z (..., n_qubits))`` as for :class:`HybridActor`."""

    out: int = 2

    def head(self, z: jax.Array) -> jax.Array:
        return self._head(z)

    def __call__(self, obs, key=None, observed=None):
        return self._head(self.expval(obs, key, observed))


class CircuitCritic(_CircuitBase):
    """Critic on any :class:`~qjax.models.ansatz.Ansatz`: ``__call__(obs, key=None) ->
    value (...)``."""

    out: int = 1

    def head(self, z: jax.Array) -> jax.Array:
        return self._head(z)[..., 0]

    def __call__(self, obs, key=None, observed=None):
        return self.head(self.expval(obs, key, observed))


class _ClassicalBase(nn.Module):
    """MLP on the *raw* reduced state (x_dot, phi, phi_dot): Dense(128) ReLU Dense(256) ReLU
    Dense(out). (The paper's Fig. 4 caption: "the input layer received the raw
    observations"; β = arctan is the hybrid's encoding only.)"""

    hidden: tuple[int, ...] = (128, 256)
    out: int = 1

    @nn.compact
    def _mlp(self, obs: jax.Array) -> jax.Array:
        h = reduced_state(obs)
        for width in self.hidden:
            h = nn.relu(TorchDense(width)(h))
        return TorchDense(self.out)(h)


class ClassicalActor(_ClassicalBase):
    """Classical actor: ``__call__(obs (..., 4), key=None) -> logits (..., 2)``; ``key`` is
    ignored (accepted so hybrid and classical share one calling convention)."""

    out: int = 2

    def __call__(self, obs: jax.Array, key: jax.Array | None = None,
                 observed: jax.Array | None = None) -> jax.Array:
        del key, observed
        return self._mlp(obs)


class ClassicalCritic(_ClassicalBase):
    """Classical critic: ``__call__(obs (..., 4), key=None) -> value (...)``."""

    out: int = 1

    def __call__(self, obs: jax.Array, key: jax.Array | None = None,
                 observed: jax.Array | None = None) -> jax.Array:
        del key, observed
        if jnp.ndim(obs) == 1:
            # one observation (the bootstrap value V(s_T)) runs as two equal rows: XLA
            # makes the last layer's 256-long dot product a reduction, whose rounding under
            # vmap depends on the batch size (batches of up to 12 agents round V(s_T)
            # differently than 25 do); a matrix product's does not
            return self._mlp(jnp.stack([obs, obs]))[0, 0]
        return self._mlp(obs)[..., 0]


def pqc_output_shape(module) -> tuple[int, ...]:
    """The shape of one observation's PQC output ``z`` (what ``measure`` returns and
    ``head`` takes): ``()`` for one-qubit circuits, ``(n_qubits,)`` else; ``()`` for the
    classical models (which have none)."""
    ansatz = getattr(module, "ansatz", None)
    n = 1 if ansatz is None else ansatz.circuit.n_qubits
    return () if n == 1 else (n,)


def make_models(model_name: str, pqc: PQCConfig | None = None,
                ansatz: str | Ansatz | None = "paper"):
    """The ``(actor, critic)`` pair of one of :data:`MODEL_NAMES`.

    Args:
        model_name: ``"classical"``, ``"hybrid_exact"`` (exact <Z>, autodiff) or
            ``"hybrid_ps"`` (finite shots, parameter-shift gradients).
        pqc: PQC execution mode of the hybrid models. ``hybrid_exact`` requires
            ``pqc.shots is None`` (default ``PQCConfig()``); ``hybrid_ps`` requires
            ``pqc.shots`` (default ``PQCConfig(shots=1024)``). Ignored-is-refused for
            ``classical``: passing a PQC config with shots or noise raises.
        ansatz: the hybrid models' circuit: ``"paper"`` (or None; the paper's models), a
            preset name of :data:`qjax.models.ansatz.ANSATZ_NAMES`, or an
            :class:`~qjax.models.ansatz.Ansatz`.
    Raises:
        ValueError: unknown model or ansatz name, or a PQC config that contradicts them.
    """
    if model_name not in MODEL_NAMES:
        raise ValueError(f"unknown model {model_name!r}; valid models: {', '.join(MODEL_NAMES)}")
    if isinstance(ansatz, str):
        ansatz = make_ansatz(ansatz)
    if model_name == "classical":
        if pqc is not None and (pqc.shots is not None or pqc.noise is not None):
            raise ValueError("the classical model has no PQC: do not pass shots or noise")
        if ansatz is not None:
            raise ValueError("the classical model has no circuit: ansatz must be 'paper'")
        return ClassicalActor(), ClassicalCritic()
    if model_name == "hybrid_exact":
        pqc = PQCConfig() if pqc is None else pqc
        if pqc.shots is not None:
            raise ValueError("hybrid_exact uses the exact expectation: pqc.shots must be None "
                             "(use hybrid_ps for finite shots)")
    else:
        pqc = PQCConfig(shots=1024) if pqc is None else pqc
        if pqc.shots is None:
            raise ValueError("hybrid_ps needs a finite shot count (pqc.shots)")
    if ansatz is None:
        return HybridActor(pqc=pqc), HybridCritic(pqc=pqc)
    if pqc.noise is not None:
        raise ValueError(f"ansatz {ansatz.name!r}: the single-qubit noise profile models the "
                         "paper's circuit only; use DeviceNoise with a Circuit directly")
    return CircuitActor(ansatz=ansatz, pqc=pqc), CircuitCritic(ansatz=ansatz, pqc=pqc)
