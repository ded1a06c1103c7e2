"""The Zurich Instruments node plans: what the zhinst backend writes, as data.

Pure functions of the :class:`~qjax.hardware.backend.Program`, the :class:`ZhinstConfig` and
the step, no device and no zhinst import: :func:`setup_plan`, :func:`step_plan` and
:func:`stop_plan` return ordered :class:`Transfer` lists (``(node path, value)`` writes
grouped into round trips to the LabOne data server), :func:`waveform_vectors` the native
HDAWG words. The names of a step's round trips are :data:`STEP_TRANSFERS`; the latency model
(:mod:`qjax.hardware.timing`) counts them from here.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from qjax import validate
from qjax.hardware import command_table as ct
from qjax.hardware.artifacts import check_program, check_step, native_words
from qjax.hardware.backend import Program, StepArtifacts

__all__ = [
    "CT_MODE_TRANSFERS",
    "LEAN_TRANSFERS",
    "PLANS",
    "STEP_TRANSFERS",
    "WAVEFORM_MODE_TRANSFERS",
    "Transfer",
    "ZhinstConfig",
    "probe_table",
    "readout_vectors",
    "setup_plan",
    "step_plan",
    "step_round_trips",
    "stop_plan",
    "trigger_link",
    "waveform_vectors",
]

_SERIAL_RE = re.compile(r"^dev\d{3,6}$")
_RESULT_SOURCE_THRESHOLD = 1  # qas/0/result/source: 1 = after threshold (0/1 per shot)

# Round trips to the LabOne data server per control step, in the order step_plan makes them.
# "sequential": one call per action, each waited for (what the paper's loop does, and what the
# latency model is fitted to); "lean": one set transaction of every write, then the results
# (and the command-table status) from the subscription.
WAVEFORM_MODE_TRANSFERS = (
    "write waveforms",
    "upload command table",
    "read command-table status",
    "arm result logger",
    "enable UHFQA sequencer",
    "enable HDAWG sequencer",
    "wait for HDAWG done",
    "read results",
)
CT_MODE_TRANSFERS = WAVEFORM_MODE_TRANSFERS[1:]
LEAN_TRANSFERS = ("upload, arm and start", "read results and status")
PLANS = ("lean", "sequential")
STEP_TRANSFERS = {("sequential", "waveforms"): WAVEFORM_MODE_TRANSFERS,
                  ("sequential", "ct"): CT_MODE_TRANSFERS,
                  ("lean", "waveforms"): LEAN_TRANSFERS, ("lean", "ct"): LEAN_TRANSFERS}


def step_round_trips(plan: str = "lean", mode: str = "waveforms") -> tuple[str, ...]:
    """The names of one step's round trips under ``plan`` in ``mode`` (what
    :func:`step_plan` makes, and what the latency model counts)."""
    validate.choice(plan, "plan", PLANS)
    validate.choice(mode, "mode", ("waveforms", "ct"))
    return STEP_TRANSFERS[(plan, mode)]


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
        plan: ``"lean"`` (two round trips per step, see :func:`step_plan`) or
            ``"sequential"`` (seven or eight, each action waited for).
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
    plan: str = "lean"

    def __post_init__(self):
        for name in ("hdawg", "uhfqa"):
            serial = getattr(self, name)
            if serial is not None:
                serial = str(serial).strip().lower()
                if not _SERIAL_RE.match(serial):
                    raise ValueError(f"{name} serial must look like 'dev1234', got {serial!r}")
                object.__setattr__(self, name, serial)
        validate.text(self.host, "host")
        validate.integer(self.port, "port", lo=1, hi=65535)
        validate.choice(self.reference_clock, "reference_clock", ("external", "internal"))
        for name in ("connect_timeout_s", "hdawg_range_v", "uhfqa_output_range_v",
                     "uhfqa_input_range_v"):
            validate.positive_float(getattr(self, name), name)
        if self.run_timeout_s is not None and self.run_timeout_s != math.inf:  # inf: no limit
            validate.positive_float(self.run_timeout_s, "run_timeout_s")
        validate.in_range(self.readout_amplitude, "readout_amplitude", 0.0, 1.0)
        validate.integer(self.result_channel, "result_channel (UHFQA channel)", lo=0, hi=9)
        validate.integer(self.qa_delay_samples, "qa_delay_samples", lo=0, hi=1020)
        validate.choice(self.plan, "plan", PLANS)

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

    @property
    def payload_bytes(self) -> int:
        """Bytes of the vector and string writes alone (waveforms, tables, ELFs)."""
        return sum(_nbytes(v) for _, v in self.writes if not isinstance(v, (int, float)))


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
    """The round trips of one control step, in order (names: :func:`step_round_trips`).

    ``config.plan == "lean"`` (two round trips): (1) one ``set`` of many nodes, a single
    transaction that returns once the devices received it (LabOne ≥ 25.04 blocking sets):
    the waveforms (waveform mode), the command table, the result-logger arm, the UHFQA and
    then the HDAWG sequencer enable; (2) a ``poll`` of the subscribed result wave and
    command-table status, for at least the step's device time (the results cannot come
    sooner, and they come only once every shot ran, so no wait for the HDAWG's end). The
    table was validated against the device's own schema before the set; a table the device
    rejects anyway shows in the status read with the results, and the step fails with its
    results discarded.

    ``"sequential"``: each action its own call, the command-table status read before any
    sequencer starts, the enables acknowledged (``syncSetInt``), the HDAWG's end waited for.

    Raises:
        ValueError: the step does not fit the program (before anything is uploaded).
    """
    check_step(program, step)
    p = _paths(program, config)
    waves: tuple = ()
    if program.mode == "waveforms":
        if not step.waveforms:
            raise ValueError("waveform mode: the step brings no waveforms")
        waves = tuple((f"{p['awg']}/waveform/waves/{k}", v)
                      for k, v in waveform_vectors(step.waveforms).items())
    elif step.waveforms:
        raise ValueError("CT mode: a step must not bring waveforms (the unit pulse is set once)")
    # the compiler's JSON text when it made one (check_step proved it equal to the dict)
    text = getattr(step, "command_table_json", "") or ct.to_json(step.command_table)
    arm = ((f"{p['q']}/qas/0/result/reset", 1), (f"{p['q']}/qas/0/result/enable", 1))
    if config.plan == "lean":
        return [Transfer(LEAN_TRANSFERS[0], (*waves, (p["ct_data"], text), *arm,
                                             (f"{p['qawg']}/enable", 1),
                                             (f"{p['awg']}/enable", 1))),
                Transfer(LEAN_TRANSFERS[1], read=p["result_wave"])]
    names = CT_MODE_TRANSFERS
    plan = [Transfer(WAVEFORM_MODE_TRANSFERS[0], waves)] if waves else []
    return plan + [
        Transfer(names[0], ((p["ct_data"], text),)),
        Transfer(names[1], read=p["ct_status"]),
        Transfer(names[2], arm),
        Transfer(names[3], ((f"{p['qawg']}/enable", 1),), sync=True),
        Transfer(names[4], ((f"{p['awg']}/enable", 1),), sync=True),
        Transfer(names[5], wait=(f"{p['awg']}/enable", 0)),
        Transfer(names[6], read=p["result_wave"]),
    ]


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
