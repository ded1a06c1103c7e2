"""The standard IQM stack as a backend: build the Qiskit circuit, transpile it, run it.

This is the path the paper measured at ≈ 0.14 iterations/s on VTT Q5 (Table 2, "IQM
stack"): every control step binds the circuit's parameters, transpiles it for the target and
submits it; on a real system the server then recompiles SeqC and re-uploads everything. It is
what a user of IQM's Qiskit adapter (``iqm-client[qiskit]``) writes:

- offline (the default): ``IQMFakeAdonis()``, whose ``run`` simulates with qiskit-aer under
  the fake backend's noise model (thermal relaxation + depolarizing after every ``r`` gate,
  a symmetric readout confusion);
- against a server: ``IQMProvider(url, quantum_computer=...).get_backend()`` (credentials as
  ``iqm-client`` takes them: ``token=...`` or the ``IQM_TOKEN`` environment variable).

Per step the circuit is built from ``step.beta`` and ``step.theta`` (the standard stack never
sees our pulses), transpiled with ``optimization_level=0`` (level 1 merges the three ``r``
gates into one) and ``initial_layout=[index of the qubit]`` (QB3 → 2), and run with
``program.shots`` shots. ``circuit="prx"`` (default) submits the paper's three native
``r(angle, phase)`` gates (§2.6), which is what :func:`qjax.quantum.noise.prob_one` models;
``circuit="gates"`` submits ``H, Rz, Ry, Rz, Rx`` and lets the transpiler decompose them
(10 ``r`` gates on IQMFakeAdonis at level 0, so more relaxation).

Offline, a step costs what Qiskit's transpiler and qiskit-aer cost here (≈ 0.3 s on a loaded
CPU: ≈ 3 iterations/s), not what a server adds; ``ExecResult.info["iqm_stack_model_s"]`` is the
latency model's prediction for the paper's VTT Q5 stack at this shot count (≈ 6.9 s,
:mod:`qjax.hardware.timing`).

Any other circuit (``program.circuit``, :class:`~qjax.quantum.circuits.Circuit`) is bound at
the step's ``beta`` (its inputs) and ``weights``: on one qubit ``circuit="prx"`` submits the
step's merged pulse (one ``r`` gate, the compiled ``PRX``) and ``circuit="gates"`` the bound
gates (``Circuit.to_qiskit``); on several qubits the bound gates always (the gate-level path:
CZ stays a native CZ), transpiled onto the target's connectivity (the transpiler picks the
layout; ``qubit`` is for one-qubit circuits). Its counts give the shots read as 1 per qubit
(``ExecResult.qubit_ones``).

Seeding: ``IQMFakeBackend.run`` forwards only ``shots`` to its ``AerSimulator``, so a seed
cannot reach it. With ``seed`` given, the backend validates the circuit with the same
``validate_circuit`` and runs the same ``AerSimulator(noise_model=backend.noise_model)``,
seeded; with ``seed=None`` it calls ``backend.run`` exactly as a user would.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from qjax import validate
from qjax.hardware.artifacts import check_program
from qjax.hardware.backend import ExecResult, Program, StepArtifacts

if TYPE_CHECKING:
    from qiskit import QuantumCircuit

__all__ = ["CIRCUITS", "IQMBackend", "IQMBackendError", "build_circuit", "ones_from_counts",
           "qubit_ones_from_counts", "step_circuit"]

CIRCUITS = ("prx", "gates")
# the offline fake backends of iqm.qiskit_iqm that ``fake=`` may name (an explicit table: a
# typed name never selects any other attribute of that module)
FAKE_BACKENDS = ("IQMFakeAdonis", "IQMFakeAphrodite", "IQMFakeApollo", "IQMFakeDeneb")


class IQMBackendError(RuntimeError):
    """The IQM backend cannot connect, run, or make sense of a result."""


def build_circuit(beta, theta, *, circuit: str = "prx") -> QuantumCircuit:
    """The paper's PQC with its measurement, as the standard stack receives it.

    Args:
        beta: ``(3,)`` encoding angles (radians); theta: the trained angle (radians).
        circuit: ``"prx"`` (three native ``r`` gates) or ``"gates"`` (``H Rz Ry Rz Rx``).
    """
    from qjax.quantum.qiskit_export import to_qiskit, to_qiskit_prx

    if circuit not in CIRCUITS:
        raise ValueError(f"unknown circuit {circuit!r}; valid: {', '.join(CIRCUITS)}")
    return (to_qiskit_prx if circuit == "prx" else to_qiskit)(beta, theta)


def step_circuit(program: Program, step: StepArtifacts, *, circuit: str = "prx"
                 ) -> QuantumCircuit:
    """The measured Qiskit circuit of one step of ``program``.

    The paper's PQC (``program.circuit is None``): :func:`build_circuit`. A one-qubit
    circuit: its compiled pulses as ``r`` gates (``circuit="prx"``) or its bound gates
    (``"gates"``); a circuit on several qubits: its bound gates.
    """
    from qiskit import QuantumCircuit

    c = program.circuit
    if c is None:
        return build_circuit(step.beta, step.theta, circuit=circuit)
    if circuit not in CIRCUITS:
        raise ValueError(f"unknown circuit {circuit!r}; valid: {', '.join(CIRCUITS)}")
    if c.n_qubits == 1 and circuit == "prx":
        qc = QuantumCircuit(1, 1, name=f"{c.name}_prx")
        for angle, phase in step.pulses:
            qc.r(float(angle), float(phase), 0)
        qc.measure(0, 0)
        return qc
    return c.to_qiskit(step.beta, step.weights)


def qubit_ones_from_counts(counts: dict, n_qubits: int, shots: int) -> tuple[int, ...]:
    """Shots read as 1 on each qubit (Qiskit's order: qubit ``i`` is the bit of weight
    ``2^i``) from a counts dict over ``n_qubits``-bit strings (binary, spaces allowed, or
    hex ``0x..``).

    Raises:
        IQMBackendError: a key that is not such a bitstring, or counts that do not add up
            to ``shots``.
    """
    ones = np.zeros(n_qubits, dtype=np.int64)
    total = 0
    for key, n in counts.items():
        k = str(key).strip().replace(" ", "")
        try:
            value = int(k, 16) if k.startswith("0x") else int(k, 2)
        except ValueError:
            value = -1
        if not 0 <= value < 2**n_qubits or (not k.startswith("0x") and len(k) != n_qubits):
            raise IQMBackendError(f"unexpected measurement outcome {key!r} in counts: the "
                                  f"circuit measures {n_qubits} qubits")
        ones += int(n) * ((value >> np.arange(n_qubits)) & 1)
        total += int(n)
    if total != shots:
        raise IQMBackendError(f"counts add up to {total} shots, not {shots}")
    return tuple(int(v) for v in ones)


def ones_from_counts(counts: dict, shots: int) -> int:
    """Shots read as 1 from a one-clbit Qiskit counts dict; checks the total is ``shots``.

    Raises:
        IQMBackendError: keys other than ``"0"``/``"1"`` (or their hex ``0x0``/``0x1``), or
            counts that do not add up to ``shots``.
    """
    ones = zeros = 0
    for key, n in counts.items():
        k = str(key).strip()
        if k in ("1", "0x1"):
            ones += int(n)
        elif k in ("0", "0x0"):
            zeros += int(n)
        else:
            raise IQMBackendError(f"unexpected measurement outcome {key!r} in counts {counts}: "
                                  "the circuit measures one qubit into one clbit")
    if ones + zeros != shots:
        raise IQMBackendError(f"counts {counts} add up to {ones + zeros} shots, not {shots}")
    return ones


class IQMBackend:
    """Runs each step through Qiskit transpile + an IQM backend (fake Adonis or a server).

    Args:
        url: IQM server URL; ``None`` (default) runs offline on ``fake`` instead.
        quantum_computer: which quantum computer of the server (``None``: its default).
        token: an IQM API token (else ``iqm-client`` reads ``IQM_TOKEN``).
        fake: the offline backend's class name in ``iqm.qiskit_iqm`` (``"IQMFakeAdonis"``).
        qubit: the physical qubit name; ``None`` takes ``program.calibration.qubit`` (QB3).
        circuit: ``"prx"`` (default) or ``"gates"``, see the module docstring.
        seed: seeds the offline simulator (``None``: unseeded ``backend.run``).
        optimization_level: Qiskit transpiler level (0; level 1 merges the ``r`` gates).
    """

    name = "iqm"

    def __init__(self, *, url: str | None = None, quantum_computer: str | None = None,
                 token: str | None = None, fake: str = "IQMFakeAdonis",
                 qubit: str | None = None, circuit: str = "prx", seed: int | None = None,
                 optimization_level: int = 0):
        if circuit not in CIRCUITS:
            raise ValueError(f"unknown circuit {circuit!r}; valid: {', '.join(CIRCUITS)}")
        if fake not in FAKE_BACKENDS:
            raise ValueError(f"unknown fake backend {fake!r}; valid: {', '.join(FAKE_BACKENDS)}")
        validate.integer(optimization_level, "optimization_level", lo=0, hi=3)
        self.url, self.quantum_computer, self._token = url, quantum_computer, token
        self.fake, self.qubit, self.circuit = fake, qubit, circuit
        self.optimization_level = optimization_level
        self.seed = seed
        self._rng = None
        self._backend = None
        self._program: Program | None = None
        self._qubit_index: int | None = None
        self._sim = None
        self._steps = 0

    # ---- lifecycle ---------------------------------------------------------------------
    def setup(self, program: Program) -> None:
        """Connect (or build the fake backend) and resolve the qubit; nothing else is set.

        Called again (e.g. for the next shot count), it keeps the connection of the first call.

        Raises:
            IQMBackendError: the server is unreachable, the fake backend does not exist, or
                the qubit is not on the target.
        """
        if not isinstance(program, Program):
            raise TypeError(f"setup takes a Program, got {type(program).__name__}")
        check_program(program)
        # a second setup (another shot count) keeps the connection
        backend = self._backend if self._backend is not None else self._connect()
        qubit = self.qubit or program.calibration.qubit
        try:
            index = int(backend.qubit_name_to_index(qubit))
        except Exception as e:  # iqm raises ValueError/KeyError depending on version
            raise IQMBackendError(
                f"qubit {qubit!r} is not on {backend.name} (qubits: "
                f"{[backend.index_to_qubit_name(i) for i in range(backend.num_qubits)]})"
            ) from e
        self._backend, self._program, self._qubit_index = backend, program, index
        self._sim = None
        # what the paper's VTT Q5 IQM stack would take for this step (the latency model's
        # fit to Table 2: SeqC recompile + re-upload per step, then this program's shots)
        from qjax.hardware.timing import iqm_stack_s, program_model

        self._stack_model_s = float(iqm_stack_s(program.shots, program_model(program)))
        # seeded: each program's draws are those of a fresh backend, whatever ran before
        self._rng = None if self.seed is None else np.random.default_rng(self.seed)
        if self._rng is not None and self.url is None:
            from qiskit_aer import AerSimulator

            self._sim = AerSimulator(noise_model=backend.noise_model)

    def _connect(self):
        if self.url is None:
            from iqm import qiskit_iqm

            make = getattr(qiskit_iqm, self.fake, None)  # self.fake is in FAKE_BACKENDS
            if make is None:
                raise IQMBackendError(f"this iqm-client has no fake backend {self.fake!r}")
            return make()
        from iqm.qiskit_iqm import IQMProvider

        auth = {} if self._token is None else {"token": self._token}
        try:
            return IQMProvider(self.url, quantum_computer=self.quantum_computer,
                               **auth).get_backend()
        except Exception as e:
            raise IQMBackendError(
                f"cannot reach the IQM server at {self.url}"
                + (f" (quantum computer {self.quantum_computer})" if self.quantum_computer
                   else "")
                + f": {type(e).__name__}: {e}") from e

    def close(self) -> None:
        """Forget the backend (a server connection has no session to end); idempotent."""
        self._backend = self._program = self._sim = None

    # ---- one step ----------------------------------------------------------------------
    def transpile(self, beta, theta) -> QuantumCircuit:
        """Build and transpile one circuit of the paper's PQC for the target, on the chosen
        qubit."""
        self._require_setup()
        return self._transpile(build_circuit(beta, theta, circuit=self.circuit))

    def _transpile(self, qc) -> QuantumCircuit:
        from qiskit import transpile

        if qc.num_qubits == 1:
            where = {"initial_layout": [self._qubit_index]}
        else:  # the transpiler's layout and routing, reproducibly
            where = {"seed_transpiler": 0}
        return transpile(qc, self._backend, optimization_level=self.optimization_level,
                         **where)

    def execute(self, step: StepArtifacts) -> ExecResult:
        """Transpile ``(step.beta, step.theta)``, run ``program.shots`` shots, count the 1s.

        Raises:
            IQMBackendError: the run failed or returned counts that do not fit the circuit.
        """
        t0 = time.perf_counter()
        self._require_setup()
        program = self._program
        tq = self._transpile(step_circuit(program, step, circuit=self.circuit))
        t1 = time.perf_counter()
        try:
            if self._sim is not None:
                from iqm.qiskit_iqm.iqm_circuit_validation import validate_circuit

                validate_circuit(tq, self._backend)
                seed = int(self._rng.integers(0, 2**31 - 1))
                result = self._sim.run(tq, shots=program.shots, seed_simulator=seed).result()
            else:
                result = self._backend.run(tq, shots=program.shots).result()
            counts = result.get_counts()
        except IQMBackendError:
            raise
        except Exception as e:
            raise IQMBackendError(f"running step {self._steps} on {self._backend.name} failed: "
                                  f"{type(e).__name__}: {e}") from e
        if isinstance(counts, list):  # one circuit submitted, one counts dict expected
            if len(counts) != 1:
                raise IQMBackendError(f"expected counts of one circuit, got {len(counts)}")
            counts = counts[0]
        n = 1 if program.circuit is None else program.circuit.n_qubits
        if n == 1:
            per_qubit: tuple[int, ...] = ()
            ones = ones_from_counts(dict(counts), program.shots)
        else:
            per_qubit = qubit_ones_from_counts(dict(counts), n, program.shots)
            ones = per_qubit[0]
        self._steps += 1
        t2 = time.perf_counter()
        ops = {k: int(v) for k, v in tq.count_ops().items()}
        return ExecResult(
            ones=ones, shots=program.shots, compile_s=step.compile_s + (t1 - t0),
            upload_bytes=0, device_s=program.device_time_s, execute_s=t2 - t0,
            info={"backend": self._backend.name, "qubit": self._qubit_index,
                  "transpile_s": t1 - t0, "run_s": t2 - t1, "ops": ops,
                  "seeded": self._sim is not None,
                  "iqm_stack_model_s": self._stack_model_s},
            qubit_ones=per_qubit)

    def _require_setup(self):
        if self._backend is None or self._program is None:
            raise IQMBackendError("IQMBackend.setup(program) must be called before execute")
