"""IQM fake-backend noise on a few-qubit :class:`~qjax.quantum.circuits.Circuit`, exactly, on
a density matrix.

As ``IQMFakeBackend._create_noise_model`` builds it (iqm-client 36.0.0): after every ``r``
(PRX) gate on qubit q, ``thermal_relaxation_error(T1_q, T2_q, t_prx)`` then
``depolarizing_error(lambda_q, 1)``; after every ``cz`` on a coupler (a, b), thermal
relaxation of a and of b for ``t_cz`` then ``depolarizing_error(lambda_ab, 2)``
(``rho -> (1 - lambda) rho + lambda I/4 (x) Tr_ab rho``); before measurement the per-qubit
readout confusion ``[[1 - e0, e0], [e1, 1 - e1]]``. Idle qubits get no noise. ``rz`` is a
virtual Z (IQM applies it as a phase of the following PRX pulses: no error; every channel
here commutes with Z rotations, so this equals absorbing it into the next ``r``). The
single-qubit channels are those of :mod:`qjax.quantum.noise`. Times in ns.

Noise is defined on the natives only: a circuit with other gates is refused (transpile it
to ``r`` and ``cz`` first, e.g. ``qiskit.transpile(qc, IQMFakeAdonis(), initial_layout=...,
optimization_level=0)``, which keeps angles linear), and so is a ``cz`` on a pair the
device does not couple, with the coupling map named.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from qjax.quantum.noise import _FAKE_ADONIS, FAKE_ADONIS_PRX_NS

__all__ = ["FAKE_ADONIS_COUPLERS", "FAKE_ADONIS_CZ_NS", "MAX_NOISY_QUBITS", "DeviceNoise"]

#: CZ depolarizing parameter per coupler of ``IQMFakeAdonis()`` (iqm-client 36.0.0; tested
#: against the installed package) and the CZ duration (ns).
FAKE_ADONIS_COUPLERS = {("QB1", "QB3"): 0.0335, ("QB2", "QB3"): 0.0344,
                        ("QB3", "QB4"): 0.0192, ("QB3", "QB5"): 0.0373}
FAKE_ADONIS_CZ_NS = 80.0
#: The density matrix is ``4^n`` entries per circuit: at most this many qubits.
MAX_NOISY_QUBITS = 5


@dataclasses.dataclass(frozen=True)
class DeviceNoise:
    """Device noise for the qubits of one circuit (index i = circuit qubit i). Static
    (hashable): a different profile recompiles.

    Attributes:
        qubits: physical qubit names, one per circuit qubit.
        t1_ns, t2_ns: relaxation and dephasing times (ns) per qubit.
        prx_depolarizing: aer's ``lambda`` after each PRX, per qubit.
        p1_given_0, p0_given_1: readout errors per qubit.
        prx_ns, cz_ns: gate durations (ns).
        cz_depolarizing: ``((i, j), lambda)`` for each coupled pair of circuit qubits.
        coupling_map: the device's couplers, for error messages.
    """

    qubits: tuple[str, ...]
    t1_ns: tuple[float, ...]
    t2_ns: tuple[float, ...]
    prx_depolarizing: tuple[float, ...]
    p1_given_0: tuple[float, ...]
    p0_given_1: tuple[float, ...]
    prx_ns: float
    cz_ns: float
    cz_depolarizing: tuple[tuple[tuple[int, int], float], ...]
    coupling_map: str

    @classmethod
    def fake_adonis(cls, layout: Sequence) -> DeviceNoise:
        """``IQMFakeAdonis()``'s noise with circuit qubit i on physical qubit ``layout[i]``
        (an index 0..4 as in Qiskit's ``initial_layout``, or a name ``"QB1"``..``"QB5"``)."""
        names = list(_FAKE_ADONIS)
        phys = []
        for q in layout:
            name = names[q] if isinstance(q, (int, np.integer)) and 0 <= q < 5 else q
            if name not in _FAKE_ADONIS:
                raise ValueError(f"unknown IQMFakeAdonis qubit {q!r}; valid: 0..4 or "
                                 f"{', '.join(names)}")
            phys.append(name)
        if len(set(phys)) != len(phys):
            raise ValueError(f"layout {list(layout)} uses a physical qubit twice")
        cols = list(zip(*(_FAKE_ADONIS[p] for p in phys))) or [()] * 5
        cz = tuple(((i, j), lam) for (a, b), lam in FAKE_ADONIS_COUPLERS.items()
                   for i, pa in enumerate(phys) for j, pb in enumerate(phys)
                   if {pa, pb} == {a, b} and i < j)
        cmap = ", ".join(f"{a}-{b}" for a, b in FAKE_ADONIS_COUPLERS)
        return cls(qubits=tuple(phys), t1_ns=cols[0], t2_ns=cols[1], prx_depolarizing=cols[2],
                   p1_given_0=cols[3], p0_given_1=cols[4], prx_ns=FAKE_ADONIS_PRX_NS,
                   cz_ns=FAKE_ADONIS_CZ_NS, cz_depolarizing=cz,
                   coupling_map=f"IQMFakeAdonis couples {cmap}")

    def to_dict(self) -> dict:
        """The fields as plain JSON-able values."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def coupled_pairs(self) -> tuple[tuple[int, int], ...]:
        """The pairs of circuit qubits whose physical qubits the device couples."""
        return tuple(pair for pair, _ in self.cz_depolarizing)

    def check(self, circuit) -> None:
        """Refuse a circuit this noise cannot model: size, non-native gates, uncoupled CZ."""
        n = circuit.n_qubits
        if n != len(self.qubits):
            raise ValueError(f"the noise covers {len(self.qubits)} qubits, the circuit has {n}")
        if n > MAX_NOISY_QUBITS:
            raise ValueError(f"noisy simulation is a density matrix: at most "
                             f"{MAX_NOISY_QUBITS} qubits, got {n}")
        coupled = {pair for pair, _ in self.cz_depolarizing}
        for op in circuit.ops:
            if op.gate not in ("r", "cz", "rz"):
                raise ValueError(
                    f"device noise is defined on IQM's natives r and cz (and virtual rz); "
                    f"the circuit has {op.gate!r}: lower it with Circuit.to_native, or "
                    "transpile it (qiskit.transpile(qc, IQMFakeAdonis(), "
                    "initial_layout=..., optimization_level=0))")
            if op.kind == "cz" and tuple(sorted(op.qubits)) not in coupled:
                a, b = (self.qubits[q] for q in op.qubits)
                raise ValueError(f"cz on circuit qubits {op.qubits} ({a}-{b}): not a coupler; "
                                 f"{self.coupling_map}")


def _sl(ndim, pairs):
    idx = [slice(None)] * ndim
    for axis, i in pairs:
        idx[axis] = i
    return tuple(idx)


def _relax_depolarize(rho, q, n, t_ns, t1, t2, lam):
    """Thermal relaxation of qubit q for ``t_ns``, then 1-qubit depolarizing ``lam``."""
    a, c = np.exp(-t_ns / t1), np.exp(-t_ns / t2)
    r = {(i, j): rho[_sl(rho.ndim, [(q, i), (q + n, j)])] for i in (0, 1) for j in (0, 1)}
    r00, r11 = r[0, 0] + (1.0 - a) * r[1, 1], a * r[1, 1]
    r01, r10 = c * r[0, 1], c * r[1, 0]
    if lam:
        tr = r00 + r11
        r00, r11 = (1 - lam) * r00 + 0.5 * lam * tr, (1 - lam) * r11 + 0.5 * lam * tr
        r01, r10 = (1 - lam) * r01, (1 - lam) * r10
    row0 = jnp.stack([r00, r01], axis=q + n - 1)
    row1 = jnp.stack([r10, r11], axis=q + n - 1)
    return jnp.stack([row0, row1], axis=q)


def _depolarize2(rho, a, b, n, lam):
    """``(1 - lam) rho + lam I/4 (x) Tr_ab rho`` on circuit qubits a, b."""
    axes = [a, a + n, b, b + n]
    moved = jnp.moveaxis(rho, axes, [0, 1, 2, 3])
    tr = jnp.einsum("iijj...->...", moved)
    eye = np.einsum("ij,kl->ijkl", np.eye(2), np.eye(2)).reshape((2, 2, 2, 2) + (1,) *
                                                                   tr.ndim)
    moved = (1.0 - lam) * moved + 0.25 * lam * eye * tr
    return jnp.moveaxis(moved, [0, 1, 2, 3], axes)


def noisy_probs(circuit, A, noise: DeviceNoise):
    """P(read outcome) ``(2,) * n + (B,)`` of ``circuit`` under ``noise`` (checked by the
    caller with :meth:`DeviceNoise.check`)."""
    from qjax.quantum._simulate import _half_sincos, density_step

    n, batch = circuit.n_qubits, A.shape[1:]
    cz_lam = dict(noise.cz_depolarizing)
    cdt = jnp.result_type(A.dtype, jnp.complex64)
    rho = jnp.zeros((2,) * (2 * n) + batch, cdt).at[(0,) * (2 * n)].set(1.0)
    for op, sc in zip(circuit.ops, _half_sincos(circuit, A)):
        rho = jax.lax.optimization_barrier(density_step(rho, op, sc, n))  # see _statevector
        if op.native_end == "prx":
            (q,) = op.qubits
            rho = _relax_depolarize(rho, q, n, noise.prx_ns, noise.t1_ns[q], noise.t2_ns[q],
                                    noise.prx_depolarizing[q])
        elif op.native_end == "cz":
            for q in op.qubits:
                rho = _relax_depolarize(rho, q, n, noise.cz_ns, noise.t1_ns[q],
                                        noise.t2_ns[q], 0.0)
            rho = _depolarize2(rho, *op.qubits, n, cz_lam[tuple(sorted(op.qubits))])
    p = jnp.real(jnp.einsum(_diag_spec(n), rho))
    for q in range(n):  # readout confusion per qubit
        e0, e1 = noise.p1_given_0[q], noise.p0_given_1[q]
        p0, p1 = p[_sl(p.ndim, [(q, 0)])], p[_sl(p.ndim, [(q, 1)])]
        p = jnp.stack([(1 - e0) * p0 + e1 * p1, e0 * p0 + (1 - e1) * p1], axis=q)
    return jnp.clip(p, 0.0, 1.0)


def _diag_spec(n):
    letters = "abcdefghij"[:n]
    return f"{letters}{letters}...->{letters}..."
