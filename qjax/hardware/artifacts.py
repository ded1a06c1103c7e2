"""Checking, serialising and writing the artifacts of a program and a step.

:func:`check_step` is what every backend runs on a :class:`StepArtifacts` before it touches a
device: waveform lengths equal to the program's slots, indices that exist, amplitudes in
[−1, 1], a table that plays only declared waveforms. :func:`native_words` converts float
samples into the HDAWG's native interleaved 16-bit format (what ``zhinst.utils.
convert_awg_waveform`` / ``zhinst.toolkit.Waveforms.get_raw_vector`` give, without markers),
:func:`serialise_step` produces the exact bytes a step uploads, and :func:`write_dry_run`
writes a program and one step to a folder for inspection.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from qjax import validate
from qjax.hardware import command_table as ct
from qjax.hardware.backend import Program, StepArtifacts
from qjax.hardware.waveforms import check_waveform

__all__ = ["check_program", "check_pulse_program", "check_step", "native_words",
           "serialise_step", "write_dry_run"]


def check_program(program: Program) -> None:
    """Refuse an inconsistent :class:`Program` (shots, wait, slots, setup waveforms)."""
    validate.positive_int(program.shots, "shots")
    validate.number(program.reset_wait_us, "reset_wait_us", lo=0.0)
    validate.choice(program.mode, "mode", ("waveforms", "ct"))
    if len(program.sequence) > ct.MAX_ENTRIES:
        raise ValueError(f"a shot may play at most {ct.MAX_ENTRIES} entries")
    for k, (i, q) in program.waveforms.items():
        _slot(program, k)
        check_waveform(i, q, length=program.waveform_length, name=f"setup waveform {k}")


def check_pulse_program(program: Program, who: str) -> None:
    """:func:`check_program`, and refuse a program of a circuit on several qubits, which a
    pulse-level backend (``who``, e.g. ``"the emulator backend"``) cannot play."""
    from qjax.hardware.compile import pulse_refusal

    check_program(program)
    why = pulse_refusal(program.circuit, who=who)
    if why is not None:
        raise ValueError(why)


def _slot(program: Program, k) -> None:
    validate.integer(k, "waveform slot", lo=0, hi=program.n_waveform_slots - 1)


def check_step(program: Program, step: StepArtifacts) -> None:
    """Refuse a step that the program cannot play, before anything is uploaded."""
    for k, (i, q) in step.waveforms.items():
        _slot(program, k)
        check_waveform(i, q, length=program.waveform_length, name=f"waveform {k}")
    table = step.command_table
    ct.check_command_table(table)
    if step.command_table_json and json.loads(step.command_table_json) != table:
        raise ValueError("the step's command-table JSON text differs from its command_table")
    if table["header"].get("version") != program.ct_header_version:
        raise ValueError(f"command-table header version {table['header'].get('version')!r} "
                         f"differs from the program's {program.ct_header_version!r}")
    entries = {e["index"]: e for e in table.get("table", [])}
    available = set(program.waveforms) | set(step.waveforms)
    for k in program.sequence:
        if k not in entries:
            raise ValueError(f"the program plays command-table entry {k}, which the table lacks")
        wf = entries[k].get("waveform", {})
        if "index" in wf:
            if wf["index"] not in available:
                raise ValueError(f"entry {k} plays waveform {wf['index']}, which was never "
                                 f"uploaded (have {sorted(available)})")
        elif not wf.get("playZero"):
            raise ValueError(f"entry {k} plays no waveform")


def native_words(i: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Interleaved 16-bit HDAWG samples ``[I0, Q0, I1, Q1, ...]`` (uint16 view), no markers."""
    out = np.empty(2 * len(i), dtype=np.int16)
    # Truncation toward zero, as zhinst.utils.convert_awg_waveform does (tested equal).
    out[0::2] = (np.asarray(i) * 32767.0).astype(np.int16)
    out[1::2] = (np.asarray(q) * 32767.0).astype(np.int16)
    return out.view(np.uint16)


def serialise_step(step: StepArtifacts) -> tuple[bytes, dict[int, bytes]]:
    """The bytes a device upload of ``step`` carries: command-table JSON and waveforms."""
    table = (step.command_table_json or ct.to_json(step.command_table)).encode()
    waves = {k: native_words(i, q).tobytes() for k, (i, q) in step.waveforms.items()}
    return table, waves


def write_dry_run(out_dir: str | Path, program: Program, step: StepArtifacts) -> list[Path]:
    """Write the programs, one step's table and waveforms (``.npy`` and CSV) to ``out_dir``.

    Returns:
        the files written.
    """
    check_program(program)
    check_step(program, step)  # NaN/inf samples, amplitudes and phases: refused, nothing written
    table_text = json.dumps(step.command_table, indent=2, allow_nan=False) + "\n"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []

    def put(name: str, text: str) -> None:
        p = out / name
        p.write_text(text)
        files.append(p)

    put("hdawg.seqc", program.hdawg_seqc)
    put("uhfqa.seqc", program.uhfqa_seqc)
    put("command_table.json", table_text)
    put("calibration.json", program.calibration.to_json() + "\n")
    meta = {"mode": program.mode, "shots": program.shots, "reset_wait_us": program.reset_wait_us,
            "sequence": list(program.sequence), "waveform_length": program.waveform_length,
            "ct_header_version": program.ct_header_version}
    if program.circuit is None:  # the paper's PQC
        meta.update(beta=np.asarray(step.beta).tolist(), theta=step.theta)
    else:
        meta.update(circuit=program.circuit.name, inputs=np.asarray(step.beta).tolist(),
                    weights=np.asarray(step.weights).tolist(), virtual_z_rad=step.virtual_z)
    meta.update({"pulses_angle_phase_rad": [list(p) for p in step.pulses],
                 "upload_bytes": step.upload_bytes, "device_time_s": program.device_time_s})
    put("step.json", json.dumps(meta, indent=2) + "\n")
    waves = {**program.waveforms, **step.waveforms}
    for k, (i, q) in sorted(waves.items()):
        arr = np.stack([i, q], axis=1)
        p = out / f"waveform_{k}.npy"
        np.save(p, arr)
        files.append(p)
        p = out / f"waveform_{k}.csv"
        np.savetxt(p, arr, delimiter=",", header="i,q", comments="", fmt="%.9f")
        files.append(p)
    return files
