"""Zurich Instruments HDAWG + UHFQA as a backend: the paper's low-latency path on a live lab.

``make_backend("zhinst", host=..., port=..., hdawg="dev8xxx", uhfqa="dev2xxx")`` drives the
instruments through zhinst-toolkit and a LabOne data server, the way the paper's §2.6 does:

Once (:meth:`ZhinstBackend.setup`)
    connect to the data server and find both instruments by serial; read the command-table
    schema the HDAWG reports (``awg.commandtable.load_validation_schema()``) and check the
    program's tables against it; compile both SeqC programs for the connected devices — all
    of that before the first write, so an error leaves nothing half-configured — then write
    the settings of :func:`setup_plan` (clocks, outputs, trigger link, readout weights and
    threshold, result logger, the ELFs, the readout pulse, and in CT mode the fixed unit
    pulse), turning the HDAWG outputs on last.
Per control step (:meth:`ZhinstBackend.execute`)
    the round trips of :func:`step_plan`, in order: write the three waveforms (waveform
    mode), upload the command table, read its status (the device does not raise on a rejected
    table), arm the UHFQA result logger, start the UHFQA and then the HDAWG sequencer, wait
    for the HDAWG to finish, read the thresholded results and count the 1s
    (:func:`decode_results`). Their names are :data:`qjax.hardware.timing.
    WAVEFORM_MODE_TRANSFERS`, the round trips the latency model counts; each one's wall time
    comes back in ``ExecResult.info["transfer_s"]``, which is what a lab puts into the latency
    model's JSON (``transfer_latency_s``).

Everything that needs no device is a pure function of the :class:`~qjax.hardware.backend.
Program`, the :class:`ZhinstConfig` and the step: :func:`setup_plan`, :func:`step_plan`,
:func:`stop_plan` (ordered ``(node path, value)`` writes grouped into round trips),
:func:`waveform_vectors` (the native HDAWG words that ``zhinst.toolkit.Waveforms`` makes), :func:`decode_results` and :func:`device_validator` (the device schema's header
version and a compiled validator). The live methods only execute those plans.

Failure is loud and final: an unreachable server (:class:`ZhinstConnectionError`, naming
host and port, within ``connect_timeout_s``), a wrong serial or device type
(:class:`ZhinstDeviceError`), a schema mismatch (:class:`ZhinstSchemaError`), a rejected
upload (:class:`ZhinstUploadError`), a result vector of the wrong length or with values that
are not 0/1 (:class:`ZhinstResultError`), a sequencer that does not finish
(:class:`ZhinstTimeoutError`). After any error during a step both sequencers are stopped and
the backend refuses further steps until :meth:`~ZhinstBackend.setup` runs again: a step never
runs on the previous step's table. What a lab must set up is in ``docs/backends.md``.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import socket
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from qjax.hardware import command_table as ct
from qjax.hardware.artifacts import check_program, check_step, native_words
from qjax.hardware.backend import ExecResult, Program, StepArtifacts
from qjax.hardware.timing import CT_MODE_TRANSFERS, WAVEFORM_MODE_TRANSFERS

__all__ = [
    "Transfer",
    "ZhinstBackend",
    "ZhinstConfig",
    "ZhinstConnectionError",
    "ZhinstDeviceError",
    "ZhinstError",
    "ZhinstResultError",
    "ZhinstSchemaError",
    "ZhinstTimeoutError",
    "ZhinstUploadError",
    "decode_results",
    "device_validator",
    "probe_table",
    "readout_vectors",
    "schema_header_versions",
    "setup_plan",
    "step_plan",
    "stop_plan",
    "trigger_link",
    "waveform_vectors",
]

_SERIAL_RE = re.compile(r"^dev\d{3,6}$")
_RESULT_SOURCE_THRESHOLD = 1  # qas/0/result/source: 1 = after threshold (0/1 per shot)
_CT_STATUS_VALID = 1  # commandtable/status: bit 0 = a valid table is loaded
_CT_STATUS_ERROR = 0b1000  # bit 3: the uploaded JSON could not be parsed


# ---- errors ---------------------------------------------------------------------------------
class ZhinstError(RuntimeError):
    """The Zurich Instruments backend cannot run (the message says what and where)."""


class ZhinstConnectionError(ZhinstError):
    """No LabOne data server at the given host and port."""


class ZhinstDeviceError(ZhinstError):
    """An instrument is not found, is of the wrong type, or failed during a write."""


class ZhinstSchemaError(ZhinstError):
    """A command table does not match the schema the device reports."""


class ZhinstUploadError(ZhinstError):
    """The device rejected an upload (command-table status not valid)."""


class ZhinstResultError(ZhinstError):
    """The UHFQA result vector does not fit the program (length, values)."""


class ZhinstTimeoutError(ZhinstError):
    """A sequencer or the result logger did not finish in time."""


# ---- configuration --------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class ZhinstConfig:
    """How the lab is wired (what the calibration record does not hold).

    Attributes:
        host, port: the LabOne data server (``localhost:8004``).
        hdawg, uhfqa: device serials, e.g. ``"dev8123"``, ``"dev2456"`` (lower-cased).
        interface: device interface for ``connect_device`` (``"1GbE"``, ``"USB"``; ``None``:
            the one the data server discovered).
        connect_timeout_s: TCP reachability check of the data server before connecting.
        run_timeout_s: limit for one step's sequencer run and result read (``None``:
            ``5 s + 2 ×`` the program's device time).
        reference_clock: ``"external"`` (both locked to the shared 10 MHz; recommended) or
            ``"internal"``.
        hdawg_range_v: HDAWG output range of the drive channel pair (V).
        uhfqa_output_range_v, uhfqa_input_range_v: UHFQA signal output / input ranges (V).
        readout_if_hz: readout intermediate frequency of the UHFQA pulse and weights.
        readout_amplitude: UHFQA readout pulse amplitude in [0, 1].
        readout_weights: optional ``(real, imag)`` integration weights (lab-optimised);
            default: the pulse's own cos/sin at ``readout_if_hz``.
        qa_delay_samples: UHFQA ``qas/0/delay`` (integration start after the trigger).
        result_channel: UHFQA integration/threshold channel that reads the qubit.
        drive_if_hz: CT mode only: the HDAWG oscillator of the digital IQ modulation.
        outputs_on: switch the drive and readout outputs on at setup; ``False`` runs a dry
            step (everything programmed and executed, nothing reaches the fridge).
        validate_every_step: validate each step's table against the device schema (≈ 1 ms).
    """

    host: str = "localhost"
    port: int = 8004
    hdawg: str | None = None
    uhfqa: str | None = None
    interface: str | None = None
    connect_timeout_s: float = 3.0
    run_timeout_s: float | None = None
    reference_clock: str = "external"
    hdawg_range_v: float = 1.0
    uhfqa_output_range_v: float = 1.5
    uhfqa_input_range_v: float = 1.5
    readout_if_hz: float = 50e6
    readout_amplitude: float = 0.5
    readout_weights: tuple[Sequence[float], Sequence[float]] | None = None
    qa_delay_samples: int = 0
    result_channel: int = 0
    drive_if_hz: float = 0.0
    outputs_on: bool = True
    validate_every_step: bool = True

    def __post_init__(self):
        for name in ("hdawg", "uhfqa"):
            serial = getattr(self, name)
            if serial is not None:
                serial = str(serial).strip().lower()
                if not _SERIAL_RE.match(serial):
                    raise ValueError(f"{name} serial must look like 'dev1234', got {serial!r}")
                object.__setattr__(self, name, serial)
        if not isinstance(self.host, str) or not self.host:
            raise ValueError(f"host must be a non-empty string, got {self.host!r}")
        if isinstance(self.port, bool) or not isinstance(self.port, int) \
                or not 0 < self.port < 65536:
            raise ValueError(f"port must be an integer 1..65535, got {self.port!r}")
        if self.reference_clock not in ("external", "internal"):
            raise ValueError(f"reference_clock must be 'external' or 'internal', got "
                             f"{self.reference_clock!r}")
        for name in ("connect_timeout_s", "hdawg_range_v", "uhfqa_output_range_v",
                     "uhfqa_input_range_v"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.run_timeout_s is not None and not float(self.run_timeout_s) > 0:
            raise ValueError(f"run_timeout_s must be > 0, got {self.run_timeout_s}")
        if not 0.0 <= float(self.readout_amplitude) <= 1.0:
            raise ValueError(f"readout_amplitude must be in [0, 1], got {self.readout_amplitude}")
        if not 0 <= int(self.result_channel) < 10:
            raise ValueError(f"result_channel must be a UHFQA channel 0..9, got "
                             f"{self.result_channel}")
        if not 0 <= int(self.qa_delay_samples) <= 1020:
            raise ValueError(f"qa_delay_samples must be 0..1020, got {self.qa_delay_samples}")

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"


# ---- pure: plans ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Transfer:
    """One round trip to the data server.

    Attributes:
        name: what it does (per step: the names of :data:`~qjax.hardware.timing.
            WAVEFORM_MODE_TRANSFERS`).
        writes: ``(node path, value)`` set in one transaction, in this order.
        sync: acknowledged sets (``syncSetInt``, one per write): the next transfer starts
            only after the device applied them (sequencer enables).
        wait: ``(node path, value)``: poll the node until it reads ``value`` (e.g. an AWG's
            ``ready`` after its ELF, its ``enable`` back to 0 when done).
        read: a node read in this round trip (CT status, result wave).
    """

    name: str
    writes: tuple[tuple[str, Any], ...] = ()
    sync: bool = False
    wait: tuple[str, int] | None = None
    read: str | None = None

    @property
    def nbytes(self) -> int:
        """Payload bytes of the writes (vectors and strings; scalars count 8)."""
        return sum(_nbytes(v) for _, v in self.writes)


def _nbytes(value) -> int:
    if isinstance(value, np.ndarray):
        return int(value.nbytes)
    if isinstance(value, (bytes, bytearray)):
        return len(value)
    if isinstance(value, str):
        return len(value.encode())
    return 8


def trigger_link(program: Program) -> str:
    """``"dio"`` if the HDAWG program signals the UHFQA over DIO, else ``"trigger"``."""
    return "dio" if "setDIO(" in program.hdawg_seqc else "trigger"


def _core(program: Program) -> int:
    return int(program.calibration.awg_core)


def _paths(program: Program, config: ZhinstConfig) -> dict[str, str]:
    if config.hdawg is None or config.uhfqa is None:
        raise ValueError("ZhinstConfig needs both serials (hdawg='dev8xxx', uhfqa='dev2xxx')")
    h, q, c = f"/{config.hdawg}", f"/{config.uhfqa}", _core(program)
    ch = int(config.result_channel)
    return {
        "h": h, "q": q, "awg": f"{h}/awgs/{c}", "qawg": f"{q}/awgs/0",
        "ct_data": f"{h}/awgs/{c}/commandtable/data",
        "ct_status": f"{h}/awgs/{c}/commandtable/status",
        "result_wave": f"{q}/qas/0/result/data/{ch}/wave",
    }


def waveform_vectors(waveforms) -> dict[int, np.ndarray]:
    """Native HDAWG/UHFQA words (interleaved uint16 I/Q, no markers) per waveform index.

    The same words ``zhinst.toolkit.Waveforms.get_raw_vector`` makes and
    ``awg.write_to_waveform_memory`` sends (tested equal), via the vectorised
    :func:`qjax.hardware.artifacts.native_words`: 10 µs per step instead of toolkit's 3 ms.
    The samples must already be checked to lie in [−1, 1] (``check_step`` does).
    """
    return {int(k): native_words(np.asarray(waveforms[k][0], dtype=float),
                                 np.asarray(waveforms[k][1], dtype=float))
            for k in sorted(waveforms)}


def readout_vectors(program: Program, config: ZhinstConfig
                    ) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The UHFQA readout pulse ``(i, q)`` and integration weights ``(real, imag)``.

    The pulse is ``A·(cos, sin)(2π f_IF t)`` over the calibration's readout window at the
    UHFQA rate, rounded to its 8-sample grid; the weights default to the same cos/sin.
    """
    cal = program.calibration
    n = round(cal.integration_samples / 8.0) * 8
    t = np.arange(n) / cal.readout_sample_rate_hz
    w = 2 * math.pi * config.readout_if_hz * t
    amp = float(config.readout_amplitude)
    pulse = (amp * np.cos(w), amp * np.sin(w))
    if config.readout_weights is None:
        weights = (np.cos(w), np.sin(w))
    else:
        re_, im_ = (np.asarray(v, dtype=float) for v in config.readout_weights)
        if re_.shape != im_.shape or re_.ndim != 1 or not 0 < len(re_) <= 4096:
            raise ValueError("readout_weights must be two equal 1-D vectors of <= 4096 samples")
        weights = (re_, im_)
    return pulse, weights


def probe_table(program: Program) -> dict:
    """A table of the program's shape (its entries, unit amplitude, zero phase) to check
    the schema at setup, before any step exists."""
    n = len(program.sequence)
    entries = ct.ct_entries(np.zeros(n), np.zeros(n), mode=program.mode)
    return {"header": {"version": program.ct_header_version}, "table": entries}


def setup_plan(program: Program, config: ZhinstConfig, *, hdawg_elf: bytes,
               uhfqa_elf: bytes) -> list[Transfer]:
    """The once-per-run writes, in order (outputs last, so nothing plays half-configured).

    Args:
        program: the run's programs, shots, mode and calibration.
        config: the lab wiring.
        hdawg_elf, uhfqa_elf: the compiled SeqC programs (``compile_sequencer_program``).
    """
    check_program(program)
    p = _paths(program, config)
    h, q, awg, qawg, c = p["h"], p["q"], p["awg"], p["qawg"], _core(program)
    cal = program.calibration
    ext = config.reference_clock == "external"
    ch = int(config.result_channel)
    (ro_i, ro_q), (w_re, w_im) = readout_vectors(program, config)
    link = trigger_link(program)
    plan = [
        Transfer("stop sequencers", ((f"{awg}/enable", 0), (f"{qawg}/enable", 0))),
        Transfer("clocks", ((f"{h}/system/clocks/referenceclock/source", 1 if ext else 0),
                            (f"{h}/system/clocks/sampleclock/freq", float(cal.sample_rate_hz)),
                            (f"{q}/system/extclk", 1 if ext else 0))),
    ]
    drive = [(f"{h}/sigouts/{2 * c + k}/range", float(config.hdawg_range_v)) for k in (0, 1)]
    drive += [(f"{awg}/outputs/{k}/amplitude", 1.0) for k in (0, 1)]
    if program.mode == "ct":
        # digital IQ modulation: the CT phases act on the sine generators of this core
        drive += [(f"{awg}/outputs/0/modulation/mode", 1), (f"{awg}/outputs/1/modulation/mode", 2),
                  (f"{h}/oscs/{4 * c}/freq", float(config.drive_if_hz)),
                  (f"{h}/sines/{2 * c}/oscselect", 4 * c),
                  (f"{h}/sines/{2 * c + 1}/oscselect", 4 * c)]
    else:
        drive += [(f"{awg}/outputs/{k}/modulation/mode", 0) for k in (0, 1)]
    plan.append(Transfer("HDAWG drive outputs", tuple(drive)))
    if link == "trigger":
        wiring = ((f"{h}/triggers/out/{2 * c}/source", 0),  # AWG trigger 1 (setTrigger(1))
                  (f"{qawg}/auxtriggers/0/channel", 0),  # UHFQA trigger input 1
                  (f"{qawg}/auxtriggers/0/slope", 1))  # rising edge
    else:
        wiring = ((f"{h}/dios/0/mode", 1), (f"{h}/dios/0/drive", 0b0001),
                  (f"{q}/dios/0/drive", 0), (f"{qawg}/dio/strobe/slope", 0),
                  (f"{qawg}/dio/valid/index", 0), (f"{qawg}/dio/valid/polarity", 2))
    plan.append(Transfer("trigger link", wiring))
    plan.append(Transfer("UHFQA inputs and outputs", (
        (f"{q}/sigins/0/range", float(config.uhfqa_input_range_v)),
        (f"{q}/sigins/1/range", float(config.uhfqa_input_range_v)),
        (f"{q}/sigouts/0/range", float(config.uhfqa_output_range_v)),
        (f"{q}/sigouts/1/range", float(config.uhfqa_output_range_v)),
        (f"{qawg}/outputs/0/mode", 0), (f"{qawg}/outputs/1/mode", 0))))
    plan.append(Transfer("readout integration and threshold", (
        (f"{q}/qas/0/integration/mode", 0),
        (f"{q}/qas/0/integration/length", len(w_re)),
        (f"{q}/qas/0/integration/weights/{ch}/real", np.asarray(w_re, dtype=float)),
        (f"{q}/qas/0/integration/weights/{ch}/imag", np.asarray(w_im, dtype=float)),
        (f"{q}/qas/0/delay", int(config.qa_delay_samples)),
        (f"{q}/qas/0/thresholds/{ch}/level", float(cal.readout_threshold)))))
    plan.append(Transfer("result logger", (
        (f"{q}/qas/0/result/length", int(program.shots)),
        (f"{q}/qas/0/result/averages", 1),
        (f"{q}/qas/0/result/source", _RESULT_SOURCE_THRESHOLD))))
    plan.append(Transfer("HDAWG program", ((f"{awg}/elf/data", bytes(hdawg_elf)),),
                         wait=(f"{awg}/ready", 1)))
    plan.append(Transfer("UHFQA program", ((f"{qawg}/elf/data", bytes(uhfqa_elf)),),
                         wait=(f"{qawg}/ready", 1)))
    ro = waveform_vectors({0: (ro_i, ro_q)})[0]
    plan.append(Transfer("UHFQA readout pulse", ((f"{qawg}/waveform/waves/0", ro),)))
    if program.waveforms:
        vec = waveform_vectors(program.waveforms)
        plan.append(Transfer("HDAWG setup waveforms",
                             tuple((f"{awg}/waveform/waves/{k}", v) for k, v in vec.items())))
    plan.append(Transfer("single-shot sequencers", ((f"{awg}/single", 1), (f"{qawg}/single", 1))))
    if config.outputs_on:
        plan.append(Transfer("outputs on", (
            (f"{q}/sigouts/0/on", 1), (f"{q}/sigouts/1/on", 1),
            (f"{h}/sigouts/{2 * c}/on", 1), (f"{h}/sigouts/{2 * c + 1}/on", 1))))
    return plan


def step_plan(program: Program, config: ZhinstConfig, step: StepArtifacts) -> list[Transfer]:
    """The round trips of one control step, in order (names: the latency model's).

    Raises:
        ValueError: the step does not fit the program (before anything is uploaded).
    """
    check_step(program, step)
    p = _paths(program, config)
    plan = []
    if program.mode == "waveforms":
        if not step.waveforms:
            raise ValueError("waveform mode: the step brings no waveforms")
        vec = waveform_vectors(step.waveforms)
        plan.append(Transfer(WAVEFORM_MODE_TRANSFERS[0], tuple(
            (f"{p['awg']}/waveform/waves/{k}", v) for k, v in vec.items())))
    elif step.waveforms:
        raise ValueError("CT mode: a step must not bring waveforms (the unit pulse is set once)")
    # the compiler's JSON text when it made one (check_step proved it equal to the dict)
    text = getattr(step, "command_table_json", "") or ct.to_json(step.command_table)
    names = CT_MODE_TRANSFERS
    plan += [
        Transfer(names[0], ((p["ct_data"], text),)),
        Transfer(names[1], read=p["ct_status"]),
        Transfer(names[2], ((f"{p['q']}/qas/0/result/reset", 1),
                            (f"{p['q']}/qas/0/result/enable", 1))),
        Transfer(names[3], ((f"{p['qawg']}/enable", 1),), sync=True),
        Transfer(names[4], ((f"{p['awg']}/enable", 1),), sync=True),
        Transfer(names[5], wait=(f"{p['awg']}/enable", 0)),
        Transfer(names[6], read=p["result_wave"]),
    ]
    return plan


def stop_plan(program: Program, config: ZhinstConfig) -> list[Transfer]:
    """Stop both sequencers and the result logger; switch the outputs off."""
    p = _paths(program, config)
    c = _core(program)
    return [
        Transfer("stop sequencers", ((f"{p['awg']}/enable", 0), (f"{p['qawg']}/enable", 0),
                                     (f"{p['q']}/qas/0/result/enable", 0))),
        Transfer("outputs off", ((f"{p['h']}/sigouts/{2 * c}/on", 0),
                                 (f"{p['h']}/sigouts/{2 * c + 1}/on", 0),
                                 (f"{p['q']}/sigouts/0/on", 0), (f"{p['q']}/sigouts/1/on", 0))),
    ]


def decode_results(vector, shots: int) -> int:
    """Shots read as 1 from the UHFQA's thresholded result vector (one 0/1 per shot).

    Raises:
        ZhinstResultError: not a 1-D vector of ``shots`` finite values, each 0 or 1.
    """
    v = np.asarray(vector, dtype=float)
    if v.ndim != 1 or len(v) != shots:
        raise ZhinstResultError(f"UHFQA result vector has shape {v.shape}, expected ({shots},): "
                                "result/length or the UHFQA program's shot count is wrong")
    if not np.all(np.isfinite(v)):
        raise ZhinstResultError("UHFQA result vector holds non-finite values")
    bits = np.rint(v)
    if np.any(np.abs(v - bits) > 1e-6) or np.any((bits != 0) & (bits != 1)):
        bad = sorted(set(np.unique(v[(bits != 0) & (bits != 1)]).tolist()) |
                     set(np.unique(v[np.abs(v - bits) > 1e-6]).tolist()))[:5]
        raise ZhinstResultError(f"UHFQA result vector holds values other than 0/1 ({bad}...): "
                                "is qas/0/result/source set to the threshold output?")
    return int(bits.sum())


def schema_header_versions(schema: dict) -> tuple[list[str], str | None]:
    """The header versions a command-table schema accepts: ``(enum, pattern)``."""
    try:
        spec = schema["definitions"]["header"]["properties"]["version"]
    except (KeyError, TypeError):
        return [], None
    return [str(v) for v in spec.get("enum", [])], spec.get("pattern")


def device_validator(schema: dict, header_version: str):
    """A compiled validator for the device's schema, after checking the header version.

    zhinst-toolkit validates with ``jsonschema.Draft4Validator``; building it once and
    reusing it costs ≈ 1 ms per table instead of ≈ 30 ms for ``CommandTable`` per step.

    Raises:
        ZhinstSchemaError: the schema does not accept ``header_version``, or is not a schema.
    """
    import jsonschema

    enum, pattern = schema_header_versions(schema)
    ok = (header_version in enum) if enum else \
        (bool(re.match(pattern, header_version)) if pattern else True)
    if not ok:
        want = ", ".join(enum) if enum else f"pattern {pattern}"
        raise ZhinstSchemaError(
            f"the device's command-table schema accepts header version {want}; the program's "
            f"tables carry {header_version!r}: build them with the device's version "
            f"(python -m qjax.hardware.run --header-version ..., or "
            f"StepCompiler(header_version=...))")
    try:
        cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft4Validator)
        cls.check_schema(schema)
        return cls(schema)
    except jsonschema.SchemaError as e:
        raise ZhinstSchemaError(f"the device reported an invalid command-table schema: "
                                f"{e.message}") from e


def _validate(validator, table: dict) -> None:
    errors = sorted(validator.iter_errors(table), key=lambda e: list(e.path))
    if errors:
        e = errors[0]
        where = "/".join(str(x) for x in e.path) or "<root>"
        raise ZhinstSchemaError(f"command table does not validate against the device schema at "
                                f"{where}: {e.message}")


# ---- live backend ---------------------------------------------------------------------------
def _probe_tcp(host: str, port: int, timeout_s: float) -> None:
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as e:
        raise ZhinstConnectionError(
            f"no LabOne data server reachable at {host}:{port} ({e.strerror or e}): start "
            "LabOne (ziDataServer) on that machine or pass --host/--port") from None


class ZhinstBackend:
    """The HDAWG + UHFQA low-latency backend (``name = "zhinst"``).

    Args:
        host, port, hdawg, uhfqa, interface, ...: the fields of :class:`ZhinstConfig`
            (keyword arguments), or ``config=ZhinstConfig(...)``.
        session_factory: ``(host, port) -> zhinst.toolkit.Session``; default
            ``zhinst.toolkit.Session`` (tests pass one bound to an in-memory data server).
    """

    name = "zhinst"

    def __init__(self, *, config: ZhinstConfig | None = None,
                 session_factory: Callable[[str, int], Any] | None = None, **fields):
        if config is not None and fields:
            raise ValueError("pass either config=ZhinstConfig(...) or its fields, not both")
        self.config = config if config is not None else ZhinstConfig(**fields)
        self._session_factory = session_factory
        self._session = self._hd = self._qa = None
        self._program: Program | None = None
        self._validator = None
        self._failed: str | None = None
        self._steps = 0
        self.schema: dict | None = None
        self.setup_s: dict[str, float] = {}

    # ---- setup ----------------------------------------------------------------------------
    def setup(self, program: Program) -> None:
        """Connect, check, compile, then write :func:`setup_plan` (see the module docstring).

        May run again on the same backend (another shot count): the data-server session is
        reused, the previous program stopped (outputs off) before anything is re-checked.

        Raises:
            ZhinstConnectionError, ZhinstDeviceError, ZhinstSchemaError, ZhinstError.
        """
        cfg = self.config
        if cfg.hdawg is None or cfg.uhfqa is None:
            raise ZhinstDeviceError("the zhinst backend needs both serials: --hdawg dev8xxx "
                                    "--uhfqa dev2xxx")
        check_program(program)
        previous, self._program = self._program, None
        self._failed = "setup did not complete"
        if self._session is not None and previous is not None:
            # setup again (the next shot count of a sweep): keep the connection, but first stop
            # the sequencers and outputs that the last setup left on
            self._safe_stop(previous)
        session = self._session if self._session is not None else self._connect()
        hd = self._device(session, cfg.hdawg, "HDAWG")
        qa = self._device(session, cfg.uhfqa, "UHFQA")
        c = _core(program)
        if c >= len(hd.awgs):
            raise ZhinstDeviceError(f"{cfg.hdawg} has {len(hd.awgs)} AWG cores; the calibration "
                                    f"asks for core {c}")
        # -- checks that write nothing --
        try:
            schema = hd.awgs[c].commandtable.load_validation_schema()
        except Exception as e:
            raise ZhinstSchemaError(f"cannot read the command-table schema of {cfg.hdawg}: "
                                    f"{e}") from e
        self.schema = schema  # kept on a mismatch too: the caller may pick its version
        validator = device_validator(schema, program.ct_header_version)
        probe = probe_table(program)
        _validate(validator, probe)
        self._toolkit_validate(schema, probe)
        try:
            hd_elf, _ = hd.awgs[c].compile_sequencer_program(
                program.hdawg_seqc, samplerate=program.calibration.sample_rate_hz)
        except Exception as e:
            raise ZhinstError(f"the HDAWG program does not compile for {cfg.hdawg}: {e}") from e
        try:
            qa_elf, _ = qa.awgs[0].compile_sequencer_program(program.uhfqa_seqc)
        except Exception as e:
            raise ZhinstError(f"the UHFQA program does not compile for {cfg.uhfqa}: {e}") from e
        plan = setup_plan(program, cfg, hdawg_elf=hd_elf, uhfqa_elf=qa_elf)
        # -- writes --
        self._session, self._hd, self._qa = session, hd, qa
        self._validator = validator
        self.setup_s = {}
        tr = Transfer("subscribe results")
        try:
            for tr in plan:
                t0 = time.perf_counter()
                self._apply(tr, timeout_s=10.0)
                self.setup_s[tr.name] = time.perf_counter() - t0
            tr = Transfer("subscribe results")
            self._connection().subscribe(_paths(program, cfg)["result_wave"])
        except Exception as e:
            self._safe_stop(program)
            raise ZhinstDeviceError(f"setup failed at '{tr.name}' ({type(e).__name__}: {e}); "
                                    "sequencers stopped and outputs off") from e
        self._program = program
        self._failed = None
        self._steps = 0
        self._last_read = 0  # restless decoding: the last recorded outcome

    def _connect(self):
        cfg = self.config
        factory = self._session_factory
        if factory is None:
            _probe_tcp(cfg.host, cfg.port, cfg.connect_timeout_s)
            from zhinst.toolkit import Session

            factory = Session
        try:
            return factory(cfg.host, cfg.port)
        except Exception as e:
            raise ZhinstConnectionError(f"cannot open a LabOne session at {cfg.address}: "
                                        f"{type(e).__name__}: {e}") from e

    def _device(self, session, serial: str, kind: str):
        try:
            dev = session.connect_device(serial, interface=self.config.interface) \
                if self.config.interface else session.connect_device(serial)
        except Exception as e:
            try:
                visible = session.devices.visible()
            except (RuntimeError, KeyError, AttributeError, TypeError):
                visible = "?"
            raise ZhinstDeviceError(
                f"{kind} {serial} not found on the data server {self.config.address} "
                f"(visible: {visible}): {type(e).__name__}: {e}") from e
        dtype = str(getattr(dev, "device_type", ""))
        if not dtype.upper().startswith(kind):
            raise ZhinstDeviceError(f"{serial} is a {dtype or 'unknown device'}, not a {kind}: "
                                    "check --hdawg/--uhfqa")
        return dev

    @staticmethod
    def _toolkit_validate(schema: dict, table: dict) -> None:
        from zhinst.toolkit import CommandTable

        try:
            t = CommandTable(schema)
            t.update(table)
            t.is_valid(raise_for_invalid=True)
        except Exception as e:
            raise ZhinstSchemaError(f"zhinst-toolkit rejects the program's command table against "
                                    f"the device schema: {e}") from e

    # ---- one step -------------------------------------------------------------------------
    def execute(self, step: StepArtifacts) -> ExecResult:
        """Run one step's round trips; raise (and stop the loop) on any error."""
        if self._program is None or self._failed:
            raise ZhinstError(f"the zhinst backend is stopped ({self._failed or 'no setup'}); "
                              "call setup(program) again")
        program, cfg = self._program, self.config
        t_start = time.perf_counter()
        try:
            plan = step_plan(program, cfg, step)
            if cfg.validate_every_step:
                _validate(self._validator, step.command_table)
        except ZhinstSchemaError as e:
            self._fail(f"step {self._steps} refused before upload: {e}")
            raise
        except ValueError as e:
            self._fail(f"step {self._steps} refused before upload: {e}")
            raise ZhinstError(f"step {self._steps} refused before upload: {e}") from e
        timeout = cfg.run_timeout_s or (5.0 + 2.0 * program.device_time_s)
        transfer_s: dict[str, float] = {}
        ones = record = None
        try:
            for tr in plan:
                t0 = time.perf_counter()
                value = self._apply(tr, timeout_s=timeout)
                if tr.read is not None and tr.read.endswith("/commandtable/status"):
                    self._check_ct_status(value)
                elif tr.read is not None:
                    ones = decode_results(value, program.shots)
                    record = np.rint(np.asarray(value, float)).astype(np.uint8)
                transfer_s[tr.name] = time.perf_counter() - t0
        except ZhinstError as e:
            self._fail(f"step {self._steps} at '{tr.name}': {e}")
            raise
        except TimeoutError as e:
            self._fail(f"step {self._steps} at '{tr.name}': timeout")
            raise ZhinstTimeoutError(f"step {self._steps}: '{tr.name}' did not finish within "
                                     f"{timeout:.1f} s: {e}") from e
        except Exception as e:
            self._fail(f"step {self._steps} at '{tr.name}': {e}")
            raise ZhinstDeviceError(f"step {self._steps} failed at '{tr.name}': "
                                    f"{type(e).__name__}: {e}") from e
        self._steps += 1
        return ExecResult(
            ones=int(ones), shots=program.shots, compile_s=step.compile_s,
            upload_bytes=sum(tr.nbytes for tr in plan[:2 if program.mode == "waveforms" else 1]),
            device_s=program.device_time_s, execute_s=time.perf_counter() - t_start,
            info={"transfer_s": transfer_s, "n_transfers": len(plan),
                  "hdawg": cfg.hdawg, "uhfqa": cfg.uhfqa,
                  # the single-shot record (averages 1, thresholded) for restless decoding
                  "record": record, "previous": self._previous(record)})

    def _previous(self, record) -> int:
        """The last recorded outcome before this step's record (0 after setup)."""
        prev, self._last_read = self._last_read, int(record[-1])
        return prev

    def _check_ct_status(self, status) -> None:
        status = int(status)
        if status & _CT_STATUS_ERROR:
            raise ZhinstUploadError(f"{self.config.hdawg} rejected the command table: JSON "
                                    f"parsing error (commandtable/status = {status})")
        if status != _CT_STATUS_VALID:
            raise ZhinstUploadError(f"{self.config.hdawg} reports no valid command table after "
                                    f"the upload (commandtable/status = {status})")

    # ---- plumbing -------------------------------------------------------------------------
    def _connection(self):
        return self._session.daq_server

    def _apply(self, tr: Transfer, *, timeout_s: float):
        """Execute one :class:`Transfer` on the data server; returns the value read."""
        daq = self._connection()
        if tr.writes:
            if tr.sync:
                for path, value in tr.writes:
                    daq.syncSetInt(path, int(value))
            else:
                daq.set([(path, value) for path, value in tr.writes])
        if tr.wait is not None:
            path, want = tr.wait
            t_end = time.perf_counter() + timeout_s
            while int(daq.getInt(path)) != want:
                if time.perf_counter() > t_end:
                    raise TimeoutError(f"{path} did not become {want}")
                time.sleep(0.001)
        if tr.read is None:
            return None
        if tr.read.endswith("/wave"):
            return self._read_results(tr.read, timeout_s)
        return daq.getInt(tr.read)

    def _read_results(self, path: str, timeout_s: float) -> np.ndarray:
        """Poll the subscribed result wave until one vector of ``shots`` values arrives."""
        daq = self._connection()
        shots = self._program.shots
        chunks: list[np.ndarray] = []
        t_end = time.perf_counter() + timeout_s
        while sum(len(c) for c in chunks) < shots:
            data = daq.poll(0.005, 50, flat=True)
            for key, val in (data or {}).items():
                if str(key).lower() != path:
                    continue
                for item in (val if isinstance(val, list) else [val]):
                    vec = item.get("vector") if isinstance(item, dict) else item
                    chunks.append(np.asarray(vec, dtype=float).ravel())
            if time.perf_counter() > t_end:
                got = sum(len(c) for c in chunks)
                raise ZhinstResultError(f"UHFQA delivered {got} of {shots} results within "
                                        f"{timeout_s:.1f} s: is the trigger link wired and "
                                        "result/length equal to the shots?")
        return np.concatenate(chunks)

    def _fail(self, reason: str) -> None:
        self._failed = reason
        if self._program is not None:
            self._safe_stop(self._program, outputs_off=False)

    def _safe_stop(self, program: Program, *, outputs_off: bool = True) -> None:
        if self._session is None:
            return
        plan = stop_plan(program, self.config)
        for tr in plan if outputs_off else plan[:1]:
            # best effort: the original error is what the user needs to see
            with contextlib.suppress(Exception):
                self._apply(tr, timeout_s=2.0)

    def close(self) -> None:
        """Stop both sequencers, switch the outputs off, drop the session; idempotent."""
        if self._session is not None and self._program is not None:
            self._safe_stop(self._program)
            with contextlib.suppress(Exception):
                self._connection().unsubscribe(_paths(self._program, self.config)["result_wave"])
        self._session = self._hd = self._qa = None
        self._program = None
        self._failed = "closed"


# ---- a first dry step from the command line ---------------------------------------------------
def main(argv: Sequence[str] | None = None) -> int:
    """``python -m qjax.hardware.zhinst_backend``: print the node plan offline, or run one dry
    step (outputs off) on a live HDAWG + UHFQA."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m qjax.hardware.zhinst_backend",
                                 description=main.__doc__)
    ap.add_argument("--host", default="localhost")
    ap.add_argument("--port", type=int, default=8004)
    ap.add_argument("--hdawg", default="dev8000")
    ap.add_argument("--uhfqa", default="dev2000")
    ap.add_argument("--calibration", help="calibration JSON/YAML (default: Table A1, 220 µs)")
    ap.add_argument("--shots", type=int, default=128)
    ap.add_argument("--mode", choices=("waveforms", "ct"), default="waveforms")
    ap.add_argument("--header-version", default=None,
                    help="command-table header version (default: 0.2 offline; when connected, "
                    "the device's if its schema accepts exactly one)")
    ap.add_argument("--plan", action="store_true",
                    help="print the setup and step writes offline (no device) and exit")
    ap.add_argument("--outputs-on", action="store_true",
                    help="switch the outputs on (default: a dry step with outputs off)")
    args = ap.parse_args(argv)
    try:
        return _cli(args)
    except (ZhinstError, ValueError, OSError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def _cli(args) -> int:
    from qjax.hardware.calibration import Calibration
    from qjax.hardware.compile import StepCompiler

    cal = Calibration.load(args.calibration) if args.calibration else Calibration.vtt_q5()
    cfg = ZhinstConfig(host=args.host, port=args.port, hdawg=args.hdawg, uhfqa=args.uhfqa,
                       outputs_on=args.outputs_on)

    def build(version: str):
        comp = StepCompiler(cal, mode=args.mode, header_version=version)
        return (comp.program(shots=args.shots, validate_schema=False),
                comp.compile(np.array([0.1, -0.2, 0.3]), 0.4))

    program, step = build(args.header_version or ct.DEFAULT_HEADER_VERSION)
    if args.plan:
        from qjax.hardware.seqc import compile_hdawg, compile_uhfqa

        elf_h, _ = compile_hdawg(program.hdawg_seqc, sample_rate_hz=cal.sample_rate_hz,
                                 index=cal.awg_core)
        elf_q, _ = compile_uhfqa(program.uhfqa_seqc)
        for title, plan in (("setup", setup_plan(program, cfg, hdawg_elf=elf_h, uhfqa_elf=elf_q)),
                            ("step", step_plan(program, cfg, step))):
            print(f"# {title}")
            for tr in plan:
                extra = ("  sync" if tr.sync else "") + (f"  wait {tr.wait}" if tr.wait else "") \
                    + (f"  read {tr.read}" if tr.read else "")
                print(f"[{tr.name}] {tr.nbytes} B{extra}")
                for path, value in tr.writes:
                    print(f"    {path} = {_short(value)}")
        return 0
    backend = ZhinstBackend(config=cfg)
    try:
        try:
            backend.setup(program)
        except ZhinstSchemaError:
            enum, _ = schema_header_versions(backend.schema or {})
            if args.header_version is not None or len(enum) != 1:
                raise
            # no --header-version: take the one version the device's schema accepts
            print(f"using the device's command-table header version {enum[0]}",
                  file=sys.stderr)
            program, step = build(enum[0])
            backend.setup(program)
        res = backend.execute(step)
        print(json.dumps({"ones": res.ones, "shots": res.shots, "p_one": res.p_one,
                          "header_version": program.ct_header_version,
                          "execute_s": res.execute_s, "transfer_s": res.info["transfer_s"],
                          "setup_s": backend.setup_s}, indent=2))
    finally:
        backend.close()
    return 0


def _short(value) -> str:
    if isinstance(value, np.ndarray):
        return f"<{value.dtype} vector, {value.size} values>"
    if isinstance(value, (bytes, bytearray)):
        return f"<ELF, {len(value)} bytes>"
    if isinstance(value, str) and len(value) > 80:
        return value[:77] + "..."
    return repr(value)


if __name__ == "__main__":
    raise SystemExit(main())

