"""Quantum circuits in JAX: the paper's single-qubit PQC in closed form, shots with
parameter-shift gradients, the IQM device-noise model, PRX pulses and Qiskit export.

All angles are radians. The paper's circuit is ``|0> - H - Rz(b1) - Ry(b2) - Rz(b3) -
Rx(theta) - measure Z`` with encoding angles ``beta = (b1, b2, b3)``:

* :func:`expval` is its exact <Z>; :func:`prob_one` the probability of reading 1, ideal
  (``noise=None``) or under a :class:`NoiseProfile`;
* :func:`shot_expval` an N-shot estimate whose gradient is the N-shot parameter-shift rule,
  :func:`observed_shot_expval` the same rule for an estimate already measured, and
  :func:`pqc_expval` the three modes (exact, shots, noisy) the models choose between;
  :func:`sample_counts` and :func:`estimate_from_prob_one` the sampling step itself;
* :func:`pqc_prx_pulses` its three native PRX pulses, :func:`wrap_angle` the angle wrap, and
  :func:`to_qiskit` / :func:`to_qiskit_prx` the Qiskit circuits.

Any few-qubit circuit: :func:`from_qiskit` turns a parametrised Qiskit circuit into a
:class:`Circuit` (``<Z_i>``, ``<Z_i Z_j>``, counts, parameter-shift gradients, export back),
with IQM fake-backend noise from :class:`DeviceNoise`.

The submodules hold the rest: :mod:`~qjax.quantum.gates` (gate matrices),
:mod:`~qjax.quantum.circuit` (statevector and density paths, ``sincos``),
:mod:`~qjax.quantum.noise` (channels, presets, readout), :mod:`~qjax.quantum.shots`,
:mod:`~qjax.quantum.sampling` (the exact binomial sampler), :mod:`~qjax.quantum.prx`.
"""

from qjax.quantum import gates
from qjax.quantum.circuit import expval
from qjax.quantum.circuits import Circuit, from_qiskit
from qjax.quantum.device_noise import DeviceNoise
from qjax.quantum.noise import NoiseProfile, mitigate_prob_one, prob_one
from qjax.quantum.prx import pqc_prx_pulses, wrap_angle
from qjax.quantum.qiskit_export import to_qiskit, to_qiskit_prx
from qjax.quantum.shots import (
    estimate_from_prob_one,
    observed_shot_expval,
    pqc_expval,
    sample_counts,
    shot_expval,
)

__all__ = [
    "Circuit",
    "DeviceNoise",
    "NoiseProfile",
    "estimate_from_prob_one",
    "expval",
    "from_qiskit",
    "gates",
    "mitigate_prob_one",
    "observed_shot_expval",
    "pqc_expval",
    "pqc_prx_pulses",
    "prob_one",
    "sample_counts",
    "shot_expval",
    "to_qiskit",
    "to_qiskit_prx",
    "wrap_angle",
]
