"""PRX pulses: the one decomposition of the paper's PQC into IQM's native gate, and the one
angle wrap.

``PRX(angle, phase) = exp(-i (X cos phase + Y sin phase) angle / 2)`` (Qiskit's
``RGate(angle, phase)``, :func:`qjax.quantum.gates.prx`). The paper's circuit
``Rx(theta) Rz(b3) Ry(b2) Rz(b1) H`` equals, in time order (its Eq. in §2.6),

    PRX(pi/2, pi/2), PRX(b2, pi/2 - b1), PRX(theta, -b1 - b3)

followed by ``Rz(b1 + b3)`` and a global phase, which a Z measurement cannot see (a virtual Z).
:func:`pqc_prx_pulses` is that formula, written once for Python floats, NumPy and JAX
arrays; :func:`prx_sequence` (validated floats) and :func:`prx_sequence_jax` (stacked
arrays) are its two packagings. :func:`wrap_angle` maps angles to ``(-pi, pi]`` (or degrees
to ``(-180, 180]``): a rotation by ``x`` and by ``wrap_angle(x)`` differ by a multiple of
``2 pi``, i.e. at most a global phase of -1.
"""

from __future__ import annotations

import math

import numpy as np

from qjax import validate

__all__ = ["pqc_prx_pulses", "prx_sequence", "prx_sequence_jax", "single_qubit_prx", "su2_to_prx",
           "wrap_angle"]

HALF_PI = math.pi / 2


def pqc_prx_pulses(b1, b2, b3, theta):
    """The paper's PQC as three PRX pulses ``((angle, phase), ...)``, time order, radians.

    The one place the decomposition is written. Elementwise: the arguments may be Python
    floats, NumPy arrays or JAX arrays (traceable) that broadcast together; the constant
    entries are the Python float ``pi/2``.

    Args:
        b1, b2, b3: the encoding angles (radians).
        theta: the trainable Rx angle (radians).
    Returns:
        ``((pi/2, pi/2), (b2, pi/2 - b1), (theta, -b1 - b3))``.
    """
    return ((HALF_PI, HALF_PI), (b2, HALF_PI - b1), (theta, -b1 - b3))


def wrap_angle(x, half: float = math.pi):
    """Wrap to ``(-half, half]``: radians by default, degrees with ``half=180``.

    Computed as ``half - fmod(half - x, 2 half)`` (``fmod`` is exact) with one correction
    of ``2 half`` when that lands outside the interval. A Python float (or int) gives a
    Python float by ``math.fmod`` (fast enough for a per-step loop); a JAX array a JAX
    array (traceable); anything else a NumPy array (float for 0-d input).

    Args:
        x: angle(s), any real values; non-finite values give NaN.
        half: half the period (``pi`` for radians, ``180`` for degrees).
    """
    period = 2.0 * half
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        if not math.isfinite(x):
            return math.nan
        y = half - math.fmod(half - x, period)
        if y <= -half:
            y += period
        elif y > half:
            y -= period
        return y
    xp = _namespace(x)
    x = xp.asarray(x, dtype=float) if xp is np else xp.asarray(x)
    y = half - xp.fmod(half - x, period)
    y = xp.where(y > half, y - period, y)
    y = xp.where(y <= -half, y + period, y)
    return float(y) if xp is np and y.ndim == 0 else y


def _namespace(x):
    try:
        import jax

        if isinstance(x, jax.Array):
            import jax.numpy as jnp

            return jnp
    except ImportError:  # pragma: no cover - jax is a core dependency
        pass
    return np


def prx_sequence_jax(beta, theta):
    """:func:`pqc_prx_pulses` stacked: ``(angles (..., 3), phases (..., 3))`` (traceable).

    Args:
        beta: ``(..., 3)`` encoding angles (radians); theta: broadcastable against
            ``beta[..., 0]`` (radians).
    """
    import jax.numpy as jnp

    beta = jnp.asarray(beta)
    theta = jnp.broadcast_to(jnp.asarray(theta, beta.dtype), beta.shape[:-1])
    pulses = pqc_prx_pulses(beta[..., 0], beta[..., 1], beta[..., 2], theta)
    full = [[jnp.broadcast_to(jnp.asarray(v, beta.dtype), theta.shape) for v in p]
            for p in pulses]
    return (jnp.stack([p[0] for p in full], -1), jnp.stack([p[1] for p in full], -1))


def prx_sequence(beta, theta) -> list[tuple[float, float]]:
    """The three ``(angle, phase)`` PRX pulses, in time order, radians, for one circuit.

    Args:
        beta: ``(3,)`` encoding angles b1, b2, b3; theta: the trainable angle.
    Returns:
        ``[(pi/2, pi/2), (b2, pi/2 - b1), (theta, -b1 - b3)]`` as Python floats.
    Raises:
        ValueError: ``beta`` not of shape ``(3,)``, or a non-finite angle.
    """
    beta = np.asarray(beta, dtype=float)
    if beta.shape != (3,):
        raise ValueError(f"prx_sequence takes beta of shape (3,), got {beta.shape}")
    validate.finite_array(beta, "beta")
    theta = validate.finite(float(np.asarray(theta, dtype=float)), "theta")
    b1, b2, b3 = (float(v) for v in beta)
    return [(float(a), float(p)) for a, p in pqc_prx_pulses(b1, b2, b3, theta)]


def su2_to_prx(w, x, y, z):
    """A single-qubit rotation as one PRX pulse followed by a virtual Z.

    The unit quaternion ``(w, x, y, z)`` of ``U = w I - i (x X + y Y + z Z)`` (any
    single-qubit gate, up to a global phase) equals ``Rz(gamma) PRX(angle, phase)`` with

        angle = 2 atan2(hypot(x, y), hypot(w, z)),  gamma = 2 atan2(z, w),
        phase = atan2(y, x) - gamma / 2,

    since ``Rz(2g) PRX(2a, p) = (cos g cos a, sin a cos(p + g), sin a sin(p + g),
    sin g cos a)``. ``Rz(gamma)`` comes last in time: a Z measurement cannot see it (on
    hardware it is a frame change of the next pulse, free). Elementwise on NumPy arrays.

    Returns:
        ``(angle in [0, pi], phase in (-pi, pi], gamma in (-pi, pi])``, radians.
    """
    w, x, y, z = (np.asarray(v, dtype=float) for v in (w, x, y, z))
    angle = 2.0 * np.arctan2(np.hypot(x, y), np.hypot(w, z))
    half_gamma = np.arctan2(z, w)
    phase = wrap_angle(np.arctan2(y, x) - half_gamma)
    return angle, phase, wrap_angle(2.0 * half_gamma)


def single_qubit_prx(circuit, x, w):
    """Any one-qubit :class:`~qjax.quantum.circuits.Circuit`, bound to inputs ``x``
    ``(..., n_inputs)`` and weights ``w`` ``(n_weights,)``, merged into one PRX pulse and a
    virtual Z (float64 NumPy; every consecutive rotation merges because a product of
    SU(2) elements is one SU(2) element).

    Returns:
        ``(angle, phase, gamma)``, each of shape ``x.shape[:-1]`` (radians): play
        ``PRX(angle, phase)``, then ``Rz(gamma)`` (virtual; invisible to a Z measurement).
    Raises:
        ValueError: a circuit on more than one qubit, or inputs/weights of the wrong shape.
    """
    if circuit.n_qubits != 1:
        raise ValueError(f"single_qubit_prx takes a one-qubit circuit, got "
                         f"{circuit.n_qubits} qubits (multi-qubit circuits need CZ pulses)")
    from qjax.quantum._simulate import FIXED_Q, _qmul

    x = np.asarray(x, dtype=float)
    w = np.asarray(w, dtype=float).reshape(-1)
    if x.ndim < 1 or x.shape[-1] != circuit.n_inputs or w.shape != (circuit.n_weights,):
        raise ValueError(f"inputs (..., {circuit.n_inputs}) and weights "
                         f"({circuit.n_weights},) expected, got {x.shape} and {w.shape}")
    q = (np.ones(x.shape[:-1]), 0.0, 0.0, 0.0)
    for op in circuit.ops:
        if op.kind == "fixed":
            g = FIXED_Q[op.gate]
        else:
            a = op.angle
            v = {"const": 0.0, "input": x[..., a.index] if a.source == "input" else 0.0,
                 "weight": w[a.index] if a.source == "weight" else 0.0}[a.source]
            half = 0.5 * (a.offset + a.coeff * v)
            g = [np.cos(half), 0.0, 0.0, 0.0]
            g[op.axis] = np.sin(half)
        q = _qmul(tuple(g), q)
    return su2_to_prx(*(np.broadcast_to(c, x.shape[:-1]) for c in q))
