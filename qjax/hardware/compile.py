"""Per-step compilation: a circuit bound at the step's inputs → PRX pulses → waveforms +
command table.

:class:`StepCompiler` holds what is fixed for a run (calibration, mode, the circuit, the unit
DRAG pulse, the programs) and turns each control step's inputs and weights into
:class:`StepArtifacts`:

1. PRX pulses and a virtual Z (:func:`circuit_pulses`). The paper's PQC (``circuit=None``;
   inputs ``beta``, weight ``theta``) keeps its three-pulse decomposition
   (:func:`qjax.quantum.prx.prx_sequence`, the paper's §2.6). Any other one-qubit
   :class:`~qjax.quantum.circuits.Circuit` is merged by
   :func:`qjax.quantum.prx.single_qubit_prx`: all its gates (measured only at the end) are
   one SU(2) element, so one ``PRX(angle, phase)`` then ``Rz(gamma)``. The pulse count per
   step is the circuit's (:func:`pulse_count`), and the SeqC program, the command table and
   the waveform slots follow it.
2. Wrap angles and phases to (−π, π] (:func:`qjax.quantum.prx.wrap_angle`). A rotation by
   ``x + 2πk`` equals the rotation by ``x`` times ``(−1)^k`` (a global phase), so wrapping
   changes no measurement; it keeps ``|A_π · angle/π| ≤ A_π ≤ 1`` for any angle.
3. Amplitudes ``A_π · angle/π``; waveform mode bakes amplitude and phase into one I/Q sample
   array per pulse, CT mode writes them into the table's amplitude/phase fields.
4. The command table, checked (amplitudes in [−1, 1], ≤ 1024 entries, waveform lengths).

The virtual Z is not played: a Z measurement cannot see it (``StepArtifacts.virtual_z``).
A circuit on several qubits needs two-qubit (CZ: flux) pulses this path does not emit:
:class:`StepCompiler` refuses it (:func:`pulse_refusal`), and :class:`GateStepCompiler`
makes the gate-level program a circuit backend (``iqm``) runs instead.

Everything is refused with a clear ``ValueError`` before any artifact exists (NaN angles,
an amplitude beyond full scale, ...). Steps are cheap numpy (no zhinst calls, no JAX): the
schema validation with zhinst-toolkit runs once per program in :meth:`StepCompiler.program`
and in the tests.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np

from qjax import validate
from qjax.hardware import command_table as ct
from qjax.hardware import seqc
from qjax.hardware.backend import Mode, Program, StepArtifacts
from qjax.hardware.calibration import Calibration
from qjax.hardware.waveforms import check_waveform, drag_base, drag_waveforms, wrap_angle
from qjax.quantum.prx import prx_sequence, single_qubit_prx, su2_to_prx

__all__ = ["BYTES_PER_SAMPLE_PAIR", "GateStepCompiler", "StepCompiler", "circuit_pulses",
           "make_compiler", "pulse_count", "pulse_refusal", "wrapped_pulses"]

PAPER_PULSES = 3  # the paper's PQC: PRX(pi/2, pi/2), PRX(b2, .), PRX(theta, .)

BYTES_PER_SAMPLE_PAIR = 4  # HDAWG native format: interleaved 16-bit I and Q words
_PI = math.pi
_DEG = 180.0 / math.pi


def wrapped_pulses(beta, theta) -> tuple[np.ndarray, np.ndarray]:
    """The PRX ``(angles, phases)`` of the circuit, each ``(3,)``, wrapped to (−π, π].

    Args:
        beta: ``(3,)`` encoding angles (radians).
        theta: trainable angle (radians, any real number).
    Raises:
        ValueError: non-finite input or wrong shape.
    """
    angles, phases = _pulses(beta, theta)
    return np.array(angles), np.array(phases)


def _pulses(beta, theta) -> tuple[list[float], list[float]]:
    pulses = prx_sequence(beta, theta)  # refuses a wrong shape and non-finite angles
    return [wrap_angle(a) for a, _ in pulses], [wrap_angle(p) for _, p in pulses]


def pulse_refusal(circuit, *, who: str = "the PRX pulse compiler",
                  name: str | None = None) -> str | None:
    """Why a pulse-level path cannot play ``circuit``, in one line (``None``: it can).

    Args:
        circuit: a :class:`~qjax.quantum.circuits.Circuit`, or ``None`` (the paper's PQC).
        who: the path, as the message names it (e.g. ``"the zhinst backend"``).
        name: the circuit's label in the message (default: its name).
    """
    if circuit is None or circuit.n_qubits == 1:
        return None
    kinds = sorted({op.kind.upper() for op in circuit.ops if len(op.qubits) > 1})
    gates = f" and {'/'.join(kinds)} gates (flux pulses are not emitted)" if kinds else ""
    return (f"{who} drives one qubit with PRX pulses; {name or repr(circuit.name)} has "
            f"{circuit.n_qubits} qubits{gates}; use --backend iqm")


def pulse_count(circuit) -> int:
    """PRX pulses per step: 3 for the paper's PQC (``None``), 1 for a one-qubit circuit
    (merged into one SU(2)).

    Raises:
        ValueError: a circuit on several qubits (:func:`pulse_refusal`'s message).
    """
    why = pulse_refusal(circuit)
    if why is not None:
        raise ValueError(why)
    return PAPER_PULSES if circuit is None else 1


def circuit_pulses(circuit, inputs, weights) -> tuple[list[float], list[float], float]:
    """The wrapped PRX pulses and the virtual Z of ``circuit`` bound at one step.

    Args:
        circuit: ``None`` (the paper's PQC: ``inputs`` = ``beta (3,)``, ``weights`` =
            ``theta``) or a one-qubit :class:`~qjax.quantum.circuits.Circuit`
            (``inputs (n_inputs,)``, ``weights (n_weights,)``).
    Returns:
        ``(angles, phases, gamma)``: the pulses in time order (radians, wrapped to
        (−π, π]) and the ``Rz(gamma)`` that follows them.
    Raises:
        ValueError: wrong shapes, non-finite angles, or a circuit on several qubits.
    """
    if circuit is None:
        angles, phases = _pulses(inputs, weights)
        beta = np.asarray(inputs, dtype=float)
        return angles, phases, wrap_angle(float(beta[0] + beta[2]))
    x = np.asarray(inputs, dtype=float)
    w = np.asarray(weights, dtype=float)
    if x.shape != (circuit.n_inputs,) or not (np.all(np.isfinite(x))
                                              and np.all(np.isfinite(w))):
        raise ValueError(f"circuit {circuit.name!r}: one step takes finite inputs of shape "
                         f"({circuit.n_inputs},), got {x.tolist()}")
    angle, phase, gamma = single_qubit_prx(circuit, x, w)  # refuses several qubits
    return [wrap_angle(float(angle))], [wrap_angle(float(phase))], float(gamma)


class _Merge:
    """The per-step merge of a one-qubit circuit in Python floats: the product of its gates
    as unit quaternions (``U = w I - i (x X + y Y + z Z)``, the convention of
    :func:`qjax.quantum.prx.single_qubit_prx`, which it equals; tested), then
    :func:`qjax.quantum.prx.su2_to_prx`. The gate list is read once; a step costs a few µs
    per gate instead of NumPy's per-scalar dispatch."""

    def __init__(self, circuit):
        from qjax.quantum._simulate import FIXED_Q

        self.n_inputs, self.n_weights, self.name = (circuit.n_inputs, circuit.n_weights,
                                                    circuit.name)
        self.plan = []
        for op in circuit.ops:
            if op.kind == "fixed":
                self.plan.append((0, tuple(float(v) for v in FIXED_Q[op.gate])))
            else:
                a = op.angle
                self.plan.append((op.axis, ({"input": 0, "weight": 1}.get(a.source, 2),
                                            a.index, float(a.coeff), float(a.offset))))

    def __call__(self, inputs, weights) -> tuple[list[float], list[float], float]:
        x = [float(v) for v in np.asarray(inputs, dtype=float).reshape(-1)]
        w = [float(v) for v in np.asarray(weights, dtype=float).reshape(-1)]
        if len(x) != self.n_inputs or len(w) != self.n_weights or not all(
                math.isfinite(v) for v in x + w):
            raise ValueError(f"circuit {self.name!r}: one step takes finite inputs "
                             f"({self.n_inputs},) and weights ({self.n_weights},), got "
                             f"{np.shape(inputs)} and {np.shape(weights)}")
        values = (x, w, [0.0])
        qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
        for axis, data in self.plan:
            if axis == 0:
                gw, gx, gy, gz = data
            else:
                src, i, coeff, offset = data
                half = 0.5 * (offset + coeff * values[src][i if src < 2 else 0])
                gw, s = math.cos(half), math.sin(half)
                gx, gy, gz = (s if axis == 1 else 0.0, s if axis == 2 else 0.0,
                              s if axis == 3 else 0.0)
            qw, qx, qy, qz = (gw * qw - gx * qx - gy * qy - gz * qz,
                              gw * qx + gx * qw + gy * qz - gz * qy,
                              gw * qy + gy * qw + gz * qx - gx * qz,
                              gw * qz + gz * qw + gx * qy - gy * qx)
        angle, phase, gamma = su2_to_prx(qw, qx, qy, qz)
        return [wrap_angle(float(angle))], [wrap_angle(float(phase))], float(gamma)


class StepCompiler:
    """Compiles control steps for one calibration and mode.

    Args:
        calibration: the qubit's calibration.
        mode: ``"waveforms"`` (phase baked into samples, three waveforms per step; the
            paper's path) or ``"ct"`` (one fixed waveform, amplitude/phase from the table).
        header_version: command-table header version (``"0.2"`` offline; a device's own).
        phase1_offset_deg: CT mode: phase of sine generator 1 relative to 0 (degrees).
        trigger: HDAWG → UHFQA link, ``"trigger"`` or ``"dio"``.
        circuit: the one-qubit :class:`~qjax.quantum.circuits.Circuit` each step binds
            (``None``: the paper's PQC). Its pulse count (:func:`pulse_count`) fixes the
            programs: one command-table entry (and, in waveform mode, one waveform slot) per
            pulse.
    Raises:
        ValueError: a bad mode, or a circuit on several qubits.
    """

    def __init__(self, calibration: Calibration | None = None, *, mode: Mode = "waveforms",
                 header_version: str = ct.DEFAULT_HEADER_VERSION,
                 phase1_offset_deg: float = ct.PHASE1_OFFSET_DEG, trigger: str = "trigger",
                 circuit=None):
        if mode not in ("waveforms", "ct"):
            raise ValueError(f"mode must be 'waveforms' or 'ct', got {mode!r}")
        self.circuit = circuit
        self.n_pulses = pulse_count(circuit)
        self._merge = None if circuit is None else _Merge(circuit)
        self.calibration = cal = calibration if calibration is not None else Calibration()
        self.mode: Mode = mode
        self.header_version = header_version
        self.phase1_offset_deg = float(phase1_offset_deg)
        self.trigger = trigger
        self.base_i, self.base_q = drag_base(cal.pulse_samples, cal.dt_s,
                                             cal.drag_coefficient_s, cal.gaussian_g0)
        # The unit pulse times A_π must fit full scale (DRAG adds a Q lobe).
        check_waveform(cal.pi_amplitude * self.base_i, cal.pi_amplitude * self.base_q,
                       name="pi pulse")
        self.waveform_length = cal.pulse_samples
        self._header_json = json.dumps({"version": header_version}, separators=(",", ":"))
        n = self.n_pulses
        self._wave_table_json = ct.to_json(ct.command_table(
            ct.ct_entries([1.0] * n, [0.0] * n, mode="waveforms"), header_version=header_version))

    # ---- once per run ------------------------------------------------------------------------
    def program(self, *, shots: int, reset_wait_us: float | None = None,
                validate_schema: dict | None | bool = None) -> Program:
        """The :class:`Program` for ``shots`` and a reset wait (µs; default: calibration's).

        Args:
            validate_schema: a device schema to validate tables against, ``None`` for the
                offline schema (only when the header version is the offline "0.2"), ``False``
                to skip.
        """
        cal = self.calibration
        wait = cal.reset_wait_us if reset_wait_us is None else float(reset_wait_us)
        validate.number(wait, "reset_wait_us", lo=0.0)
        p = seqc.seqc_params(cal, shots=shots, reset_wait_us=wait, mode=self.mode,
                             n_pulses=self.n_pulses, trigger=self.trigger)
        waveforms = {}
        if self.mode == "ct":
            waveforms = {0: (self.base_i.copy(), self.base_q.copy())}
        program = Program(shots=p.shots, reset_wait_us=p.reset_samples / cal.sample_rate_hz * 1e6,
                          mode=self.mode, hdawg_seqc=seqc.hdawg_program(p),
                          uhfqa_seqc=seqc.uhfqa_program(p), calibration=cal,
                          sequence=tuple(range(p.n_pulses)), waveforms=waveforms,
                          waveform_length=p.waveform_length, n_waveform_slots=p.n_waveforms,
                          ct_header_version=self.header_version, circuit=self.circuit)
        by = "nothing (validate_schema=False)"
        if validate_schema is not False:
            schema = validate_schema if isinstance(validate_schema, dict) else None
            probe = self.compile(*self.zero_step())
            if schema is not None or self.header_version == ct.DEFAULT_HEADER_VERSION:
                by = ct.validate(probe.command_table, schema)
            else:
                ct.check_command_table(probe.command_table)
                by = (f"{ct.OFFLINE_CHECK}; header version {self.header_version} is a "
                      "device's, whose schema the zhinst backend checks at setup")
        return dataclasses.replace(program, ct_validated_by=by)

    def zero_step(self) -> tuple[np.ndarray, np.ndarray | float]:
        """All-zero ``(inputs, weights)`` of one step (a probe for the tables)."""
        c = self.circuit
        if c is None:
            return np.zeros(3), 0.0
        return np.zeros(c.n_inputs), np.zeros(c.n_weights)

    # ---- per control step --------------------------------------------------------------------
    def compile(self, beta, theta) -> StepArtifacts:
        """One step → :class:`StepArtifacts` (timed: ``compile_s``).

        Args:
            beta: the circuit's inputs (the paper's PQC: ``(3,)`` encoding angles).
            theta: its weights (the paper's PQC: the angle θ; a circuit: ``(n_weights,)``).
        """
        t0 = time.perf_counter()
        if self._merge is None:
            angles, phases, gamma = circuit_pulses(None, beta, theta)
        else:
            angles, phases, gamma = self._merge(beta, theta)
        n = self.n_pulses
        a_pi = self.calibration.pi_amplitude
        amps = [a_pi * a / _PI for a in angles]
        if max(abs(a) for a in amps) > 1.0:
            raise ValueError(f"pulse amplitudes {amps} outside [-1, 1]")
        header = self._header_json
        if self.mode == "waveforms":
            wi, wq = drag_waveforms(amps, phases, self.base_i, self.base_q)
            peak = max(float(np.abs(wi).max()), float(np.abs(wq).max()))
            if peak > 1.0:
                raise ValueError(f"waveform peak {peak:.4g} exceeds the AWG full scale 1")
            waveforms = {k: (wi[k], wq[k]) for k in range(n)}
            entries = [{"index": k, "waveform": {"index": k}, "amplitude0": {"value": 1.0},
                        "amplitude1": {"value": 1.0}} for k in range(n)]
            text = self._wave_table_json
            wave_bytes = n * self.waveform_length * BYTES_PER_SAMPLE_PAIR
        else:
            waveforms = {}
            entries, parts = [], []
            off = self.phase1_offset_deg
            for k in range(n):
                a = amps[k]
                p0 = wrap_angle(phases[k] * _DEG, 180.0)
                p1 = wrap_angle(p0 + off, 180.0)
                entries.append({"index": k, "waveform": {"index": 0},
                                "amplitude0": {"value": a}, "amplitude1": {"value": a},
                                "phase0": {"value": p0}, "phase1": {"value": p1}})
                parts.append(f'{{"index":{k},"waveform":{{"index":0}},'
                             f'"amplitude0":{{"value":{a!r}}},"amplitude1":{{"value":{a!r}}},'
                             f'"phase0":{{"value":{p0!r}}},"phase1":{{"value":{p1!r}}}}}')
            text = f'{{"header":{header},"table":[{",".join(parts)}]}}'
            wave_bytes = 0
        table = {"header": {"version": self.header_version}, "table": entries}
        compile_s = time.perf_counter() - t0
        paper = self.circuit is None
        return StepArtifacts(command_table=table, waveforms=waveforms,
                             beta=np.array(beta, dtype=float),
                             theta=float(theta) if paper else math.nan,
                             weights=None if paper else np.array(theta, dtype=float),
                             pulses=tuple(zip(angles, phases, strict=True)),
                             compile_s=compile_s, upload_bytes=wave_bytes + len(text),
                             command_table_json=text, virtual_z=gamma)


class GateStepCompiler:
    """The gate-level "compiler" of a circuit on several qubits, for a circuit backend
    (``iqm``): the program has no pulses (empty sequence, empty SeqC), each step only binds
    ``(inputs, weights)``, which the backend exports (``Circuit.to_qiskit``) and transpiles.

    Args:
        circuit: the :class:`~qjax.quantum.circuits.Circuit`.
        calibration: the qubit calibration whose readout and reset wait time each shot.
        header_version: the (empty) command tables' header version.
    """

    def __init__(self, circuit, calibration: Calibration | None = None, *,
                 header_version: str = ct.DEFAULT_HEADER_VERSION, mode: Mode = "waveforms"):
        self.circuit = circuit
        self.calibration = calibration if calibration is not None else Calibration()
        self.header_version = header_version
        self.mode: Mode = mode
        self.n_pulses = 0
        self._table = {"header": {"version": header_version}, "table": []}
        self._text = ct.to_json(self._table)

    def program(self, *, shots: int, reset_wait_us: float | None = None,
                validate_schema=None) -> Program:
        """The pulse-free :class:`Program` (``validate_schema`` is accepted and unused: there
        is no table to check)."""
        del validate_schema
        cal = self.calibration
        wait = cal.reset_wait_us if reset_wait_us is None else float(reset_wait_us)
        p = seqc.seqc_params(cal, shots=shots, reset_wait_us=wait)  # validates shots, wait
        return Program(shots=p.shots, reset_wait_us=p.reset_samples / cal.sample_rate_hz * 1e6,
                       mode=self.mode, hdawg_seqc="", uhfqa_seqc="", calibration=cal,
                       sequence=(), waveform_length=p.waveform_length, n_waveform_slots=0,
                       ct_header_version=self.header_version, circuit=self.circuit,
                       ct_validated_by="nothing (a gate-level program has no command table)")

    def compile(self, inputs, weights) -> StepArtifacts:
        """The step's bound inputs and weights (no pulses, an empty table)."""
        t0 = time.perf_counter()
        x = np.array(inputs, dtype=float)
        w = np.array(weights, dtype=float)
        c = self.circuit
        if x.shape != (c.n_inputs,) or w.shape != (c.n_weights,) or not (
                np.all(np.isfinite(x)) and np.all(np.isfinite(w))):
            raise ValueError(f"circuit {c.name!r}: one step takes finite inputs "
                             f"({c.n_inputs},) and weights ({c.n_weights},), got {x.shape} "
                             f"and {w.shape}")
        return StepArtifacts(command_table=self._table, waveforms={}, beta=x, theta=math.nan,
                             weights=w, pulses=(), compile_s=time.perf_counter() - t0,
                             upload_bytes=0, command_table_json=self._text)


def make_compiler(calibration: Calibration | None = None, *, mode: Mode = "waveforms",
                  header_version: str = ct.DEFAULT_HEADER_VERSION, circuit=None):
    """The compiler of a run's circuit: :class:`StepCompiler` for the paper's PQC (``None``)
    and one-qubit circuits, :class:`GateStepCompiler` for circuits on several qubits."""
    if pulse_refusal(circuit) is None:
        return StepCompiler(calibration, mode=mode, header_version=header_version,
                            circuit=circuit)
    return GateStepCompiler(circuit, calibration, header_version=header_version, mode=mode)
