"""``python -m qjax.hardware.zhinst_backend``: the node plan offline, or one dry step.

``--plan`` prints the setup and step writes with no device (a core install needs
``pip install 'qjax[zhinst]'`` only for the SeqC compiler that makes the ELFs); without it one
dry step (outputs off unless ``--outputs-on``) runs on a live HDAWG + UHFQA.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import numpy as np

from qjax.hardware import command_table as ct
from qjax.hardware.zhinst_backend import (
    ZhinstBackend,
    ZhinstConfig,
    ZhinstError,
    ZhinstSchemaError,
    schema_header_versions,
    setup_plan,
    step_plan,
)

__all__ = ["main"]

def main(argv: Sequence[str] | None = None) -> int:
    """``python -m qjax.hardware.zhinst_backend``: print the node plan offline, or run one dry
    step (outputs off) on a live HDAWG + UHFQA."""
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

        try:
            elf_h, _ = compile_hdawg(program.hdawg_seqc, sample_rate_hz=cal.sample_rate_hz,
                                     index=cal.awg_core)
            elf_q, _ = compile_uhfqa(program.uhfqa_seqc)
        except ImportError:
            elf_h = elf_q = b""
            print("# the ELFs are empty here: compiling SeqC needs zhinst-core "
                  "(pip install 'qjax[zhinst]')")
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
