"""DRAG pulses in IQM's convention, sampled for the HDAWG (numpy, host side).

Envelope. A truncated Gaussian on the pulse's full width ``w = n·dt``, sampled at the
centres of the ``n`` sample intervals, ``t_k = (k + ½)·dt − w/2``:

    g(t) = (exp(−t²/2σ²) − g0) / (1 − g0),   σ = w / √(8 ln(1/g0)),   g0 = 0.003,

so ``g(±w/2) = 0`` (offset and renormalised: the pulse starts and ends at 0) and
``g(0) = 1``. DRAG (Motzoi et al. 2009) puts the scaled derivative on the quadrature:
``I(t) = A g(t)``, ``Q(t) = A β dg/dt`` with β the calibration's ``drag_coefficient_s``.

Amplitude and phase. A PRX(angle, phase) pulse has ``A = A_π · angle / π`` (negative angles
give negative amplitudes; angles are wrapped to (−π, π] first so |A| ≤ A_π ≤ 1) and the
phase rotates the complex envelope ``I + iQ`` by ``e^{iφ}``:
``I' = I cos φ − Q sin φ``, ``Q' = I sin φ + Q cos φ``. In the rotating frame of the drive,
the envelope drives ``H(t) = (Ω(t)/2)(I'(t) X + Q'(t) Y)`` with
``Ω = 2π · rabi_hz_per_unit_amplitude``, which for β = 0 integrates to exactly
``PRX(angle, phase) = exp(−i (X cos φ + Y sin φ) angle/2)``.
"""

from __future__ import annotations

import math

import numpy as np

from qjax import validate
from qjax.hardware.devices import WAVEFORM_GRANULARITY, WAVEFORM_MIN_LENGTH
from qjax.quantum.prx import wrap_angle  # the one angle wrap (re-exported for the compiler)

__all__ = [
    "check_waveform",
    "check_waveform_length",
    "drag_base",
    "drag_waveform",
    "drag_waveforms",
    "gaussian_derivative",
    "gaussian_envelope",
    "wrap_angle",
]


def check_waveform_length(n) -> int:
    """Refuse a waveform length the HDAWG cannot play (not a multiple of 16 or < 32)."""
    n = validate.integer(n, "waveform length (samples)")
    if n < WAVEFORM_MIN_LENGTH or n % WAVEFORM_GRANULARITY:
        raise ValueError(
            f"waveform length {n} samples: HDAWG waveforms must be a multiple of "
            f"{WAVEFORM_GRANULARITY} samples and at least {WAVEFORM_MIN_LENGTH}")
    return n


def _sigma_over_width(g0: float) -> float:
    return 1.0 / math.sqrt(8.0 * math.log(1.0 / g0))


def gaussian_envelope(n: int, g0: float = 0.003) -> np.ndarray:
    """Unit-peak truncated Gaussian ``g`` on ``n`` samples (float64, ``g(0)=1``, zero at the
    edges of the full width)."""
    n = check_waveform_length(n)
    validate.in_range(g0, "g0", 0.0, 1.0, lo_open=True, hi_open=True)
    s = _sigma_over_width(g0)
    t = (np.arange(n) + 0.5) / n - 0.5
    return (np.exp(-0.5 * (t / s) ** 2) - g0) / (1.0 - g0)


def gaussian_derivative(n: int, dt_s: float, g0: float = 0.003) -> np.ndarray:
    """Analytic time derivative ``dg/dt`` (1/s) of :func:`gaussian_envelope` at the samples."""
    n = check_waveform_length(n)
    width = n * dt_s
    sigma = _sigma_over_width(g0) * width
    t = ((np.arange(n) + 0.5) / n - 0.5) * width
    return -(t / sigma**2) * np.exp(-0.5 * (t / sigma) ** 2) / (1.0 - g0)


def drag_base(n: int, dt_s: float, drag_coefficient_s: float = 0.0,
              g0: float = 0.003) -> tuple[np.ndarray, np.ndarray]:
    """The unit-amplitude DRAG pulse ``(g, β dg/dt)``: CT mode's one fixed waveform."""
    i = gaussian_envelope(n, g0)
    q = drag_coefficient_s * gaussian_derivative(n, dt_s, g0)
    return i, q


def check_waveform(i, q, *, length: int | None = None, name: str = "waveform") -> None:
    """Refuse samples that the HDAWG cannot play: wrong/unequal length, non-finite, |x| > 1."""
    i = np.asarray(i)
    q = np.asarray(q)
    if i.ndim != 1 or q.shape != i.shape:
        raise ValueError(f"{name}: I and Q must be 1-D of equal length, got {i.shape}, {q.shape}")
    check_waveform_length(i.shape[0])
    if length is not None and i.shape[0] != length:
        raise ValueError(
            f"{name}: {i.shape[0]} samples, but the program's waveform slots hold {length}")
    validate.finite_array(i, f"{name}: I samples")
    validate.finite_array(q, f"{name}: Q samples")
    peak = max(float(np.max(np.abs(i))), float(np.max(np.abs(q))))
    if peak > 1.0 + 1e-12:
        raise ValueError(f"{name}: peak |sample| {peak:.4g} exceeds the AWG full scale 1")


def drag_waveforms(amplitudes, phases, base_i: np.ndarray,
                   base_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Waveform-mode samples for several pulses at once, phase baked into I/Q.

    Args:
        amplitudes: ``(p,)`` peak amplitudes ``A_π · angle/π`` (must lie in [−1, 1]).
        phases: ``(p,)`` phases in radians.
        base_i, base_q: ``(n,)`` unit-amplitude pulse from :func:`drag_base`.
    Returns:
        ``(I', Q')`` each of shape ``(p, n)``.
    """
    a = np.asarray(amplitudes, dtype=float)[:, None]
    phi = np.asarray(phases, dtype=float)[:, None]
    c, s = np.cos(phi), np.sin(phi)
    i = a * (base_i * c - base_q * s)
    q = a * (base_i * s + base_q * c)
    return i, q


def drag_waveform(angle: float, phase: float, *, calibration) -> tuple[np.ndarray, np.ndarray]:
    """One PRX(angle, phase) pulse as HDAWG samples ``(I', Q')`` for ``calibration``.

    The angle is wrapped to (−π, π] first; then ``A = A_π·angle/π`` must lie in [−1, 1].
    """
    angle = validate.finite(float(angle), "PRX angle")
    phase = validate.finite(float(phase), "PRX phase")
    cal = calibration
    amp = cal.pi_amplitude * wrap_angle(angle) / math.pi
    if abs(amp) > 1.0:
        raise ValueError(f"amplitude {amp:.4g} outside [-1, 1]")
    bi, bq = drag_base(cal.pulse_samples, cal.dt_s, cal.drag_coefficient_s, cal.gaussian_g0)
    i, q = drag_waveforms([amp], [wrap_angle(phase)], bi, bq)
    check_waveform(i[0], q[0])
    return i[0], q[0]
