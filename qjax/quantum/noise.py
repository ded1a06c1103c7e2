"""Device-noise model of the paper's PQC: the three PRX pulses, each followed by the channels
IQM's fake backends apply, then a readout confusion. Exact, in ``jax.numpy``.

What the fake backend does (``iqm/qiskit_iqm/fake_backends/iqm_fake_backend.py``,
``IQMFakeBackend._create_noise_model``, iqm-client 36.0.0): after every ``r`` (PRX) gate on
qubit q it applies ``thermal_relaxation_error(T1_q, T2_q, t_prx).compose(depolarizing_error(
lambda_q, 1))`` (Qiskit's ``a.compose(b)`` means *a first, then b*), and before every
measurement the readout error ``[[1 - e0, e0], [e1, 1 - e1]]`` (row = prepared state,
column = reported outcome, so ``e0 = P(1|0)`` and ``e1 = P(0|1)``). Readout is classical:
it only mixes the outcome probabilities.

The channels, on a single-qubit density matrix ``rho`` (qiskit-aer's definitions, with zero
excited-state population at equilibrium):

* thermal relaxation for a time t: ``rho11 -> rho11 a``, ``rho00 -> 1 - rho11 a``,
  ``rho01 -> rho01 c`` with ``a = exp(-t/T1)`` and ``c = exp(-t/T2)``. Aer writes it as a
  reset/Z mixture when ``T2 <= T1`` and as a Kraus map when ``T1 < T2 <= 2 T1``; both are
  this map.
* depolarizing with parameter ``lambda`` (aer's ``depolarizing_error(lambda, 1)``):
  ``rho -> (1 - lambda) rho + lambda I/2``. This is *not* the Pauli-error probability
  ``p = 3 lambda / 4``; the fake backend passes its per-gate number as ``lambda``.

Readout error mitigation inverts the confusion matrix on the measured P(1):
``P(1) = (P_hat(1) - e0) / (1 - e0 - e1)``, an unbiased estimate of the pre-readout P(1)
(it is linear in the counts). :func:`qjax.quantum.estimate_from_prob_one` applies it and
clips the resulting <Z> to [-1, 1].

All times are nanoseconds, all angles radians.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from qjax import validate
from qjax.quantum import gates
from qjax.quantum.circuit import check_beta, expval
from qjax.quantum.prx import prx_sequence_jax

__all__ = [
    "FAKE_ADONIS_IQM_CLIENT_VERSION",
    "FAKE_ADONIS_QUBITS",
    "NOISE_PRESETS",
    "NoiseProfile",
    "apply_readout",
    "coherence_limited_fidelity",
    "mitigate_prob_one",
    "noisy_density_matrix",
    "prob_one",
    "prob_one_before_readout",
    "prob_one_readout_only",
    "rb_fidelity_to_depolarizing",
]

#: The numbers of ``IQMFakeAdonis()`` (``iqm/qiskit_iqm/fake_backends/fake_adonis.py``), read
#: from iqm-client 36.0.0. ``tests/quantum/test_noise.py`` reads them from the installed
#: package and compares, so a change in a future iqm-client is noticed.
FAKE_ADONIS_IQM_CLIENT_VERSION = "36.0.0"
FAKE_ADONIS_PRX_NS = 40.0
_FAKE_ADONIS = {
    # qubit: (T1 ns, T2 ns, prx depolarizing lambda, readout P(1|0), readout P(0|1))
    "QB1": (27000.0, 20000.0, 0.0006, 0.021, 0.021),
    "QB2": (33000.0, 26000.0, 0.0054, 0.018, 0.018),
    "QB3": (25000.0, 23000.0, 0.0001, 0.056, 0.056),
    "QB4": (40000.0, 26000.0, 0.0, 0.021, 0.021),
    "QB5": (25000.0, 7000.0, 0.0005, 0.023, 0.023),
}
FAKE_ADONIS_QUBITS = tuple(_FAKE_ADONIS)

#: VTT Q5 qubit 3 as the paper measured it (its Table A1).
VTT_Q5_TABLE_A1 = {
    "t1_us": 22.94,
    "t2_star_us": 15.68,
    "t2_echo_us": 26.19,
    "rb_fidelity": 0.9976,
    "p1_given_0": 0.0295,
    "p0_given_1": 0.0615,
    "pulse_ns": 120.0,
}

#: Preset names accepted by :meth:`NoiseProfile.from_name` (and the CLIs' ``--noise``).
NOISE_PRESETS = ("fake_adonis", "vtt_q5", "noiseless")

_FIELDS = ("t1_ns", "t2_ns", "gate_ns", "depolarizing", "p1_given_0", "p0_given_1")
#: aer's bound on the 1-qubit depolarizing parameter (4^n / (4^n - 1)); lambda = 4/3 is the
#: uniform Pauli channel.
_MAX_DEPOLARIZING = 4.0 / 3.0
#: Each field's interval (:func:`qjax.validate.array_in_range`): T1, T2 in ns with ``inf``
#: for none; the gate time in ns; aer's lambda; the two readout probabilities.
_LIMITS = {"t1_ns": {"lo": 0.0, "lo_open": True, "allow_inf": True},
           "t2_ns": {"lo": 0.0, "lo_open": True, "allow_inf": True},
           "gate_ns": {"lo": 0.0}, "depolarizing": {"lo": 0.0, "hi": _MAX_DEPOLARIZING},
           "p1_given_0": {"lo": 0.0, "hi": 1.0}, "p0_given_1": {"lo": 0.0, "hi": 1.0}}


def _first(mask: np.ndarray) -> tuple[tuple[int, ...], str]:
    """The index of the first true element of ``mask``, and " at index ..." for a message
    (empty for a 0-d mask), so that a batched profile's refusal stays one line."""
    i = tuple(int(k) for k in np.argwhere(mask)[0])
    return i, f" at index {i}" if mask.ndim else ""


def _is_concrete_number(x) -> bool:
    if isinstance(x, bool):
        return False
    if isinstance(x, (int, float, np.integer, np.floating)):
        return True
    if isinstance(x, np.ndarray):
        return np.issubdtype(x.dtype, np.number)
    if isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer):
        return jnp.issubdtype(x.dtype, jnp.number)
    return False


def _is_float_leaf(x) -> bool:
    if isinstance(x, (float, np.floating)):
        return True
    dtype = getattr(x, "dtype", None)
    return dtype is not None and np.issubdtype(dtype, np.floating)


@struct.dataclass
class NoiseProfile:
    """Single-qubit device noise: the fake backend's channels, as array leaves.

    Every field is a pytree leaf (a float or an array), so profiles stack into a batch
    (:meth:`stack`) and ``jax.vmap`` over them; a batched profile broadcasts against the
    circuit's leading axes like any other argument.

    Values are validated whenever a profile is built from concrete numbers with at least
    one float among them (``ValueError`` with the offending field). Profiles rebuilt by JAX
    from tracers, and profiles made only of Python ints (``in_axes``-style axis specs such
    as ``jax.tree.map(lambda _: 0, profile)``), are not checked.

    Attributes:
        t1_ns: energy-relaxation time T1 (ns), > 0; ``inf`` for none.
        t2_ns: dephasing time T2 (ns) used by the thermal-relaxation channel,
            0 < T2 <= 2 T1; ``inf`` for none.
        gate_ns: duration of each PRX pulse (ns), >= 0; relaxation acts for this long
            after each of the three pulses.
        depolarizing: per-gate depolarizing parameter ``lambda`` in qiskit-aer's convention
            ``rho -> (1 - lambda) rho + lambda I/2`` (what the fake backend applies), in
            ``[0, 4/3]``.
        p1_given_0: readout error P(read 1 | state 0), in [0, 1].
        p0_given_1: readout error P(read 0 | state 1), in [0, 1];
            ``p1_given_0 + p0_given_1 < 1`` (else the readout carries no information).
    """

    t1_ns: jax.Array
    t2_ns: jax.Array
    gate_ns: jax.Array
    depolarizing: jax.Array
    p1_given_0: jax.Array
    p0_given_1: jax.Array

    def __post_init__(self):
        leaves = [getattr(self, f) for f in _FIELDS]
        if all(_is_concrete_number(v) for v in leaves) and any(_is_float_leaf(v)
                                                               for v in leaves):
            self.validate()

    # ------------------------------------------------------------------ validation
    def validate(self) -> NoiseProfile:
        """Raise ``ValueError`` unless every value is physical; returns ``self``."""
        v = {f: validate.array_in_range(getattr(self, f), f"NoiseProfile.{f}", **_LIMITS[f])
             for f in _FIELDS}
        t1, t2 = np.broadcast_arrays(v["t1_ns"], v["t2_ns"])
        if np.any(t2 > 2.0 * t1):
            i, at = _first(t2 > 2.0 * t1)
            raise ValueError(f"NoiseProfile needs T2 <= 2 T1 (a physical qubit), got "
                             f"t2_ns={t2[i]:g} > 2 * t1_ns={2.0 * t1[i]:g}{at}")
        e0, e1 = np.broadcast_arrays(v["p1_given_0"], v["p0_given_1"])
        if np.any(e0 + e1 >= 1):
            i, at = _first(e0 + e1 >= 1)
            raise ValueError("NoiseProfile readout needs p1_given_0 + p0_given_1 < 1 (the "
                             "confusion matrix must be invertible and not flip outcomes), got "
                             f"{e0[i]:g} + {e1[i]:g}{at}")
        return self

    # ------------------------------------------------------------------ presets
    @classmethod
    def fake_adonis(cls, qubit: str = "QB3") -> NoiseProfile:
        """The noise that ``IQMFakeAdonis()`` applies to one qubit (iqm-client 36.0.0).

        Args:
            qubit: one of ``"QB1"`` .. ``"QB5"`` (QB3 is the qubit the paper's circuits
                use; ``initial_layout=[2]`` in Qiskit).
        Raises:
            ValueError: unknown qubit (the message lists the valid ones).
        """
        validate.choice(qubit, "IQMFakeAdonis qubit", FAKE_ADONIS_QUBITS)
        t1, t2, lam, e0, e1 = _FAKE_ADONIS[qubit]
        return cls(t1_ns=t1, t2_ns=t2, gate_ns=FAKE_ADONIS_PRX_NS, depolarizing=lam,
                   p1_given_0=e0, p0_given_1=e1)

    @classmethod
    def vtt_q5(cls, *, t2: str = "echo") -> NoiseProfile:
        """VTT Q5 qubit 3 from the paper's Table A1, as fake-backend channel parameters.

        Table A1: T1 22.94 us, T2* 15.68 us, T2 (echo) 26.19 us, single-qubit RB 99.76 %,
        readout P(1|0) 2.95 %, P(0|1) 6.15 %, 120 ns DRAG pulses.

        How the table becomes channel parameters:

        * ``gate_ns = 120``: each PRX pulse relaxes for its own duration.
        * T2: the echo value (26.19 us) by default. The RB number decides: the
          coherence-limited average fidelity of one 120 ns pulse,
          ``F_coh = (3 + 2 exp(-t/T2) + exp(-t/T1)) / 6``, is 0.99761 with T2 echo, which is
          the measured 99.76 % to within its 0.01 % error bar; with T2* it would be 0.99659,
          i.e. relaxation alone would already give 1.4x the error RB measured. Ramsey's T2*
          is dominated by quasi-static detuning, which decays as a Gaussian, negligible over
          the 360 ns of this circuit, rather than the exponential the Markovian channel
          would extrapolate. ``t2="star"`` uses T2* anyway (a pessimistic bound).
        * RB: 99.76 % is read as the average fidelity per PRX pulse (IQM reports
          single-qubit RB per native gate; read per Clifford, ~1.875 pulses, it would sit
          below the T1/T2 limit, which is impossible). The per-gate depolarizing parameter
          is what is left after the coherence-limited part: the unital part of
          relaxation-then-depolarizing has Pauli-transfer diagonal
          ``(1 - lambda) (c, c, a)``, so ``F = (3 + (1 - lambda)(2c + a)) / 6`` and
          ``lambda = 1 - (6 F - 3) / (2c + a)``, clamped at 0 when relaxation alone already
          exceeds the RB error (``t2="star"``). With T2 echo this gives lambda = 1.3e-5.
        * Readout: the confusion matrix of the two single-shot errors.

        Args:
            t2: ``"echo"`` (default) or ``"star"``: which measured T2 the channel uses.
        """
        a1 = VTT_Q5_TABLE_A1
        choices = {"echo": a1["t2_echo_us"], "star": a1["t2_star_us"]}
        validate.choice(t2, "t2", choices)
        t1_ns, t2_ns, gate_ns = a1["t1_us"] * 1e3, choices[t2] * 1e3, a1["pulse_ns"]
        lam = rb_fidelity_to_depolarizing(a1["rb_fidelity"], t1_ns=t1_ns, t2_ns=t2_ns,
                                          gate_ns=gate_ns)
        return cls(t1_ns=t1_ns, t2_ns=t2_ns, gate_ns=gate_ns, depolarizing=lam,
                   p1_given_0=a1["p1_given_0"], p0_given_1=a1["p0_given_1"])

    @classmethod
    def noiseless(cls) -> NoiseProfile:
        """No relaxation, no depolarizing, perfect readout: ``prob_one`` equals the ideal."""
        return cls(t1_ns=math.inf, t2_ns=math.inf, gate_ns=0.0, depolarizing=0.0,
                   p1_given_0=0.0, p0_given_1=0.0)

    @classmethod
    def from_name(cls, name: str, qubit: str | None = None) -> NoiseProfile:
        """A preset by name, for CLIs: ``"fake_adonis"`` (``qubit``, default QB3),
        ``"vtt_q5"``, ``"noiseless"``.

        Raises:
            ValueError: unknown name (listing the valid ones), unknown qubit, or a qubit
                given for a preset that has a single qubit.
        """
        validate.choice(name, "noise preset", NOISE_PRESETS)
        if name == "fake_adonis":
            return cls.fake_adonis("QB3" if qubit is None else qubit)
        if qubit is not None:
            raise ValueError(f"noise preset {name!r} has a single qubit; --qubit applies only "
                             f"to fake_adonis (valid qubits: {', '.join(FAKE_ADONIS_QUBITS)})")
        return cls.vtt_q5() if name == "vtt_q5" else cls.noiseless()

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def stack(profiles: Sequence[NoiseProfile]) -> NoiseProfile:
        """Stack profiles along a new leading axis (for ``vmap`` or broadcasting)."""
        if not profiles:
            raise ValueError("stack needs at least one NoiseProfile")
        return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *profiles)

    def confusion_matrix(self) -> jax.Array:
        """``M[..., measured, true]``: ``P_measured = M @ P_true`` (columns sum to 1)."""
        e0, e1 = jnp.asarray(self.p1_given_0), jnp.asarray(self.p0_given_1)
        return jnp.stack([jnp.stack([1 - e0, e1], -1), jnp.stack([e0, 1 - e1], -1)], -2)

    def to_dict(self) -> dict:
        """Plain floats (JSON-able); only for an unbatched profile."""
        return {f: float(np.asarray(getattr(self, f))) for f in _FIELDS}


def coherence_limited_fidelity(*, t1_ns, t2_ns, gate_ns):
    """Average gate fidelity of thermal relaxation alone for one pulse:
    ``(3 + 2 exp(-t/T2) + exp(-t/T1)) / 6``."""
    a = np.exp(-np.asarray(gate_ns, float) / np.asarray(t1_ns, float))
    c = np.exp(-np.asarray(gate_ns, float) / np.asarray(t2_ns, float))
    return (3.0 + 2.0 * c + a) / 6.0


def rb_fidelity_to_depolarizing(fidelity, *, t1_ns, t2_ns, gate_ns) -> float:
    """Per-gate depolarizing ``lambda`` (aer's convention) that, after thermal relaxation
    for ``gate_ns``, gives the average gate fidelity ``fidelity``; 0 if relaxation alone
    already does worse (see :meth:`NoiseProfile.vtt_q5`)."""
    f = validate.in_range(float(fidelity), "fidelity", 0.5, 1.0)
    a = math.exp(-gate_ns / t1_ns)
    c = math.exp(-gate_ns / t2_ns)
    lam = 1.0 - (6.0 * f - 3.0) / (2.0 * c + a)
    return float(min(max(lam, 0.0), _MAX_DEPOLARIZING))


def _leaf(x, dtype):
    return jnp.asarray(x, dtype)


def _mat(a, b, c, d):
    return jnp.stack([jnp.stack([a, b], -1), jnp.stack([c, d], -1)], -2)


def noisy_density_matrix(beta: jax.Array, theta: jax.Array, noise: NoiseProfile) -> jax.Array:
    """Density matrix before readout: each PRX pulse, then relaxation, then depolarizing.

    Args:
        beta: ``(..., 3)`` encoding angles (radians).
        theta: Rx angle (radians), broadcastable against ``beta[..., 0]``.
        noise: a :class:`NoiseProfile`; its leaves broadcast against the leading axes.
    Returns:
        ``(..., 2, 2)`` complex density matrix (the final virtual Z is omitted: it cannot
        change a Z measurement and the channels commute with it).
    """
    if not isinstance(noise, NoiseProfile):
        raise TypeError(f"noise must be a NoiseProfile, got {type(noise).__name__}")
    beta = check_beta(beta)
    return _noisy_density_matrix(beta, jnp.asarray(theta, beta.dtype), noise)


@jax.jit
def _noisy_density_matrix(beta, theta, noise):
    # jitted once per shape: eager op-by-op dispatch of the 3-pulse loop is ~50x slower.
    dtype = beta.dtype
    t1, t2, t_gate, lam = (_leaf(getattr(noise, f), dtype)
                           for f in ("t1_ns", "t2_ns", "gate_ns", "depolarizing"))
    decay1 = jnp.exp(-t_gate / t1)  # population of |1> kept
    decay2 = jnp.exp(-t_gate / t2)  # coherence kept
    shape = jnp.broadcast_shapes(beta.shape[:-1], theta.shape, decay1.shape, decay2.shape,
                                 lam.shape)
    beta = jnp.broadcast_to(beta, shape + (3,))
    theta = jnp.broadcast_to(theta, shape)
    decay1, decay2, lam = (jnp.broadcast_to(v, shape) for v in (decay1, decay2, lam))
    angles, phases = prx_sequence_jax(beta, theta)

    cdt = gates.complex_dtype()
    rho = jnp.zeros(shape + (2, 2), cdt).at[..., 0, 0].set(1.0)
    for k in range(3):
        u = gates.prx(angles[..., k], phases[..., k])
        rho = u @ rho @ jnp.conj(jnp.swapaxes(u, -1, -2))
        # THERMAL RELAXATION for the pulse's duration (aer's thermal_relaxation_error)
        r11 = jnp.real(rho[..., 1, 1]) * decay1
        r01 = rho[..., 0, 1] * decay2
        # DEPOLARIZING (aer's depolarizing_error(lambda, 1))
        keep = 1.0 - lam
        r11 = keep * r11 + 0.5 * lam
        r01 = keep * r01
        r11 = r11.astype(cdt)
        rho = _mat(1.0 - r11, r01, jnp.conj(r01), r11)
    return rho


def prob_one_before_readout(beta: jax.Array, theta: jax.Array,
                            noise: NoiseProfile) -> jax.Array:
    """P(qubit in |1>) after the noisy gates, before the readout confusion.

    Shapes as :func:`prob_one`. ``1 - 2 x`` is the readout-free <Z> that readout
    mitigation estimates without bias.
    """
    rho = noisy_density_matrix(beta, theta, noise)
    return jnp.clip(jnp.real(rho[..., 1, 1]), 0.0, 1.0)


def apply_readout(p_one: jax.Array, noise: NoiseProfile) -> jax.Array:
    """The readout confusion on a true P(1): ``P(1|0) (1 - p) + (1 - P(0|1)) p``."""
    p = jnp.asarray(p_one)
    e0 = jnp.asarray(noise.p1_given_0, p.dtype)
    e1 = jnp.asarray(noise.p0_given_1, p.dtype)
    return e0 * (1.0 - p) + (1.0 - e1) * p


def mitigate_prob_one(p_hat: jax.Array, noise: NoiseProfile) -> jax.Array:
    """Invert the readout confusion on a measured P(1): ``(p_hat - e0) / (1 - e0 - e1)``.

    Not clipped (so its mean is exactly the pre-readout P(1)); the result can leave [0, 1]
    for a finite-shot ``p_hat``. :func:`qjax.quantum.estimate_from_prob_one` clips <Z>.

    Args:
        p_hat: measured fraction of 1-outcomes, any shape.
        noise: profile whose ``p1_given_0`` (e0) and ``p0_given_1`` (e1) are inverted;
            leaves broadcast against ``p_hat``.
    """
    p = jnp.asarray(p_hat)
    if not jnp.issubdtype(p.dtype, jnp.floating):
        p = p.astype(jnp.zeros(()).dtype)
    e0 = jnp.asarray(noise.p1_given_0, p.dtype)
    e1 = jnp.asarray(noise.p0_given_1, p.dtype)
    return (p - e0) / (1.0 - e0 - e1)


def prob_one(beta: jax.Array, theta: jax.Array, noise: NoiseProfile | None = None) -> jax.Array:
    """Exact probability of *reading* 1 from the paper's PQC.

    ``noise=None``: the ideal circuit, ``(1 - <Z>) / 2`` with :func:`expval`. Else the
    device model: the noisy PRX pulses (:func:`noisy_density_matrix`), then the readout
    confusion (:func:`apply_readout`). Jittable and vmappable (over the angles and over a
    batched :class:`NoiseProfile`).

    Args:
        beta: ``(..., 3)`` encoding angles b1, b2, b3 (radians).
        theta: trainable Rx angle (radians), broadcastable against ``beta[..., 0]``.
        noise: the device profile (its leaves broadcast against the leading axes) or None.
    Returns:
        P(read 1), shape ``broadcast(beta.shape[:-1], theta.shape, noise leaf shapes)``.
    """
    if noise is None:
        return 0.5 * (1.0 - expval(beta, theta))
    return apply_readout(prob_one_before_readout(beta, theta, noise), noise)


def prob_one_readout_only(beta: jax.Array, theta: jax.Array,
                          noise: NoiseProfile) -> jax.Array:
    """The ideal circuit followed only by ``noise``'s readout confusion (no gate noise)."""
    return apply_readout(prob_one(beta, theta), noise)
