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
import re
import socket
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from qjax.hardware.artifacts import check_pulse_program
from qjax.hardware.backend import ExecResult, Program, StepArtifacts
from qjax.hardware.zhinst_plan import (  # noqa: F401 - the plans are part of this API
    CT_MODE_TRANSFERS,
    STEP_TRANSFERS,
    WAVEFORM_MODE_TRANSFERS,
    Transfer,
    ZhinstConfig,
    _core,
    _paths,
    probe_table,
    readout_vectors,
    setup_plan,
    step_plan,
    stop_plan,
    trigger_link,
    waveform_vectors,
)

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


def _last_value(items) -> int:
    """The last value of a polled scalar node (``{"value": [...]}`` or ``{"vector": v}``)."""
    last = items[-1]
    if isinstance(last, dict):
        v = last.get("value", last.get("vector"))
        return int(np.asarray(v).ravel()[-1])
    return int(np.asarray(last).ravel()[-1])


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
        if session_factory is None:
            try:
                import zhinst.toolkit  # noqa: F401 - the live session needs it
            except ImportError:
                raise ImportError("the zhinst backend needs zhinst-toolkit and zhinst-core: "
                                  "pip install 'qjax[zhinst]'") from None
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
        check_pulse_program(program, "the zhinst backend")
        cfg = self.config
        if cfg.hdawg is None or cfg.uhfqa is None:
            raise ZhinstDeviceError("the zhinst backend needs both serials: --hdawg dev8xxx "
                                    "--uhfqa dev2xxx")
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
            for path in self._subscriptions(program):
                self._connection().subscribe(path)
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
        self._round_trips = 0
        ones = record = None
        try:
            for tr in plan:
                t0 = time.perf_counter()
                value = self._apply(tr, timeout_s=timeout)
                if tr.read is not None and tr.read.endswith("/commandtable/status"):
                    self._check_ct_status(value)
                elif tr.read is not None:
                    bits, status = value
                    if cfg.plan == "lean":  # the status came with the results (or is read)
                        self._check_ct_status(status if status is not None else
                                              self._call("getInt", _paths(program, cfg)[
                                                  "ct_status"]))
                    ones = decode_results(bits, program.shots)
                    record = np.rint(np.asarray(bits, float)).astype(np.uint8)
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
            upload_bytes=sum(tr.payload_bytes for tr in plan),
            device_s=program.device_time_s, execute_s=time.perf_counter() - t_start,
            info={"transfer_s": transfer_s, "n_transfers": len(plan),
                  "round_trips": self._round_trips, "hdawg": cfg.hdawg, "uhfqa": cfg.uhfqa,
                  # the single-shot record (averages 1, thresholded) for restless decoding
                  "record": record, "previous": self._previous(record)})

    def _previous(self, record) -> int:
        """The last recorded outcome before this step's record (0 after setup)."""
        prev, self._last_read = self._last_read, int(record[-1])
        return prev

    def _subscriptions(self, program: Program) -> list[str]:
        """The result wave; in the lean plan also the command-table status."""
        p = _paths(program, self.config)
        return [p["result_wave"]] + ([p["ct_status"]] if self.config.plan == "lean" else [])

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

    def _call(self, method: str, *args):
        """One call to the data server, waited for: one round trip (counted)."""
        self._round_trips = getattr(self, "_round_trips", 0) + 1
        return getattr(self._connection(), method)(*args)

    def _apply(self, tr: Transfer, *, timeout_s: float):
        """Execute one :class:`Transfer` on the data server; returns the value read (for the
        result wave: ``(bits, command-table status or None)``)."""
        if tr.writes:
            if tr.sync:
                for path, value in tr.writes:
                    self._call("syncSetInt", path, int(value))
            else:
                self._call("set", [(path, value) for path, value in tr.writes])
        if tr.wait is not None:
            path, want = tr.wait
            t_end = time.perf_counter() + timeout_s
            while int(self._call("getInt", path)) != want:
                if time.perf_counter() > t_end:
                    raise TimeoutError(f"{path} did not become {want}")
                time.sleep(0.001)
        if tr.read is None:
            return None
        if tr.read.endswith("/wave"):
            return self._read_results(tr.read, timeout_s)
        return self._call("getInt", tr.read)

    def _read_results(self, path: str, timeout_s: float) -> tuple[np.ndarray, int | None]:
        """Poll the subscriptions until one vector of ``shots`` values arrives; the first
        poll records for the program's device time (nothing can arrive sooner), so a step
        takes one poll when the link keeps up. Returns the bits and the last command-table
        status update seen (``None`` if none came)."""
        shots = self._program.shots
        status_path = _paths(self._program, self.config)["ct_status"]
        chunks: list[np.ndarray] = []
        status = None
        t_end = time.perf_counter() + timeout_s
        record_s = max(self._program.device_time_s, 0.001)
        while sum(len(c) for c in chunks) < shots:
            data = self._call("poll", record_s, 50, 0, True)
            record_s = 0.005
            for key, val in (data or {}).items():
                key = str(key).lower()
                items = val if isinstance(val, list) else [val]
                if key == status_path:
                    status = _last_value(items)
                    continue
                if key != path:
                    continue
                for item in items:
                    vec = item.get("vector") if isinstance(item, dict) else item
                    chunks.append(np.asarray(vec, dtype=float).ravel())
            if time.perf_counter() > t_end:
                got = sum(len(c) for c in chunks)
                raise ZhinstResultError(f"UHFQA delivered {got} of {shots} results within "
                                        f"{timeout_s:.1f} s: is the trigger link wired and "
                                        "result/length equal to the shots?")
        return np.concatenate(chunks), status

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
                for path in self._subscriptions(self._program):
                    self._connection().unsubscribe(path)
        self._session = self._hd = self._qa = None
        self._program = None
        self._failed = "closed"


if __name__ == "__main__":
    from qjax.hardware.cli.zhinst import main

    raise SystemExit(main())
