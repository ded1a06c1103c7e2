"""The Zurich Instruments backend: its node plans against zhinst-toolkit's own writes, and its
live code path run through zhinst-toolkit against an in-memory LabOne data server.

``FakeDataServer`` implements the part of ``zhinst.core.ziDAQServer`` that
``zhinst.toolkit.Session``/``HDAWG``/``UHFQA`` and the backend call (``listNodesJSON``,
``getString``, ``set``, ``syncSetInt``, ``getInt``, ``get``, ``subscribe``, ``poll``) and
behaves like the instruments where it matters here: an ELF write makes the AWG ready, a
command-table upload is parsed and validated against the schema the device reports (status 1
valid, 8 parse error, 0 rejected), an HDAWG run with an armed UHFQA delivers one thresholded
result per shot. Every call is logged, so the tests see exactly what reached the "device".
"""

import copy
import dataclasses
import json
import time

import jsonschema
import numpy as np
import pytest
from zhinst.toolkit import CommandTable, Session, Waveforms
from zhinst.utils import convert_awg_waveform, parse_awg_waveform

from qjax.hardware import command_table as ct
from qjax.hardware.backend import Backend, make_backend
from qjax.hardware.calibration import Calibration
from qjax.hardware.compile import StepCompiler
from qjax.hardware.seqc import compile_hdawg, compile_uhfqa
from qjax.hardware.timing import CT_MODE_TRANSFERS, WAVEFORM_MODE_TRANSFERS, StepTraffic
from qjax.hardware.zhinst_backend import (
    ZhinstBackend,
    ZhinstConfig,
    ZhinstConnectionError,
    ZhinstDeviceError,
    ZhinstError,
    ZhinstResultError,
    ZhinstSchemaError,
    ZhinstUploadError,
    decode_results,
    device_validator,
    setup_plan,
    step_plan,
    waveform_vectors,
)
from qjax.hardware.zhinst_plan import LEAN_TRANSFERS, step_round_trips

HD, QA = "dev8123", "dev2456"
CAL = Calibration.vtt_q5()


# ---- an in-memory LabOne data server ---------------------------------------------------------
def _leaf(path, typ="Integer (64 bit)", props="Read, Write, Setting"):
    return path, {"Node": path.upper(), "Description": "", "Properties": props, "Type": typ,
                  "Unit": "None"}


def _hdawg_nodes(s):
    nodes = [_leaf(f"/{s}/features/devtype", "String", "Read"),
             _leaf(f"/{s}/features/options", "String", "Read"),
             _leaf(f"/{s}/system/clocks/referenceclock/source"),
             _leaf(f"/{s}/system/clocks/sampleclock/freq", "Double"),
             _leaf(f"/{s}/dios/0/mode"), _leaf(f"/{s}/dios/0/drive")]
    for c in range(4):
        a = f"/{s}/awgs/{c}"
        nodes += [_leaf(f"{a}/enable"), _leaf(f"{a}/single"), _leaf(f"{a}/ready", props="Read"),
                  _leaf(f"{a}/elf/data", "ZIVectorData", "Write"),
                  _leaf(f"{a}/commandtable/data", "ZIVectorData"),
                  _leaf(f"{a}/commandtable/status", props="Read"),
                  _leaf(f"{a}/commandtable/schema", "ZIVectorData", "Read")]
        nodes += [_leaf(f"{a}/waveform/waves/{k}", "ZIVectorData") for k in range(4)]
        nodes += [_leaf(f"{a}/outputs/{k}/{n}", "Double" if n == "amplitude" else
                        "Integer (64 bit)") for k in (0, 1)
                  for n in ("amplitude", "modulation/mode")]
    for k in range(8):
        nodes += [_leaf(f"/{s}/sigouts/{k}/on"), _leaf(f"/{s}/sigouts/{k}/range", "Double"),
                  _leaf(f"/{s}/triggers/out/{k}/source"), _leaf(f"/{s}/sines/{k}/oscselect")]
    nodes += [_leaf(f"/{s}/oscs/{k}/freq", "Double") for k in range(16)]
    return dict(nodes)


def _uhfqa_nodes(s):
    a = f"/{s}/awgs/0"
    nodes = [_leaf(f"/{s}/features/devtype", "String", "Read"),
             _leaf(f"/{s}/features/options", "String", "Read"),
             _leaf(f"/{s}/system/extclk"), _leaf(f"/{s}/dios/0/drive"),
             _leaf(f"{a}/enable"), _leaf(f"{a}/single"), _leaf(f"{a}/ready", props="Read"),
             _leaf(f"{a}/elf/data", "ZIVectorData", "Write"),
             _leaf(f"{a}/waveform/waves/0", "ZIVectorData"),
             _leaf(f"{a}/auxtriggers/0/channel"), _leaf(f"{a}/auxtriggers/0/slope"),
             _leaf(f"{a}/dio/strobe/slope"), _leaf(f"{a}/dio/valid/index"),
             _leaf(f"{a}/dio/valid/polarity"),
             _leaf(f"/{s}/qas/0/integration/mode"), _leaf(f"/{s}/qas/0/integration/length"),
             _leaf(f"/{s}/qas/0/delay"),
             _leaf(f"/{s}/qas/0/result/length"), _leaf(f"/{s}/qas/0/result/averages"),
             _leaf(f"/{s}/qas/0/result/source"), _leaf(f"/{s}/qas/0/result/reset"),
             _leaf(f"/{s}/qas/0/result/enable")]
    for ch in range(10):
        nodes += [_leaf(f"/{s}/qas/0/integration/weights/{ch}/{p}", "ZIVectorData")
                  for p in ("real", "imag")]
        nodes += [_leaf(f"/{s}/qas/0/thresholds/{ch}/level", "Double"),
                  _leaf(f"/{s}/qas/0/result/data/{ch}/wave", "ZIVectorData", "Read")]
    for k in (0, 1):
        nodes += [_leaf(f"/{s}/sigouts/{k}/on"), _leaf(f"/{s}/sigouts/{k}/range", "Double"),
                  _leaf(f"/{s}/sigins/{k}/range", "Double"), _leaf(f"{a}/outputs/{k}/mode")]
    return dict(nodes)


class FakeDataServer:
    """See the module docstring."""

    def __init__(self, devices=None, *, schema=None, reject_uploads=False, result_len=None,
                 results=None, deliver=True):
        self.host, self.port = "127.0.0.1", 8004
        self.devices = {HD: "HDAWG8", QA: "UHFQA"} if devices is None else devices
        self.schema = ct.load_offline_schema() if schema is None else schema
        self._validator = jsonschema.Draft4Validator(self.schema)
        self.reject_uploads = reject_uploads
        self.result_len = result_len
        self.results = results  # callable(server) -> bits, default: seeded coin flips
        self.deliver = deliver
        self.rng = np.random.default_rng(0)
        self.values, self.log, self.connected, self.subscribed = {}, [], set(), set()
        self._pending = {}
        self.nodes = {"/zi/about/dataserver": {}, "/zi/about/version": {},
                      "/zi/devices": {}, "/zi/devices/connected": {},
                      "/zi/devices/visible": {}}
        for serial, kind in self.devices.items():
            self.nodes.update(_hdawg_nodes(serial) if kind.startswith("HDAWG")
                              else _uhfqa_nodes(serial))
            self.values[f"/{serial}/features/devtype"] = kind
            self.values[f"/{serial}/features/options"] = "" if kind.startswith("HDAWG") \
                else "AWG\nDIG\nQA"
            for path in self.nodes:
                if path.startswith(f"/{serial}/") and path.endswith("commandtable/schema"):
                    self.values[path] = json.dumps(self.schema)

    # zhinst.core.ziDAQServer API subset
    def listNodesJSON(self, path, *args, **kwargs):
        prefix = path.rstrip("*").rstrip("/").lower()
        return json.dumps({k: v for k, v in self.nodes.items() if k.startswith(prefix)
                           and not k.startswith("/zi/") or (prefix == "/zi" and
                                                            k.startswith("/zi/"))})

    def getString(self, path):
        path = path.lower()
        if path == "/zi/about/dataserver":
            return "Data Server"
        if path == "/zi/devices":
            return json.dumps({s.upper(): {"INTERFACE": "1GbE", "INTERFACES": "1GbE"}
                               for s in self.devices})
        if path == "/zi/devices/connected":
            return ",".join(sorted(self.connected))
        if path == "/zi/devices/visible":
            return ",".join(sorted(self.devices))
        return str(self.values.get(path, ""))

    def connectDevice(self, serial, interface, *args):
        if serial.lower() not in self.devices:
            raise RuntimeError(f"device {serial} not found")
        self.connected.add(serial.lower())

    def set(self, path, value=None, **kwargs):
        items = path if isinstance(path, list) else [(path, value)]
        self.log.append(("set", [(p.lower(), v) for p, v in items]))
        for p, v in items:
            self._write(p.lower(), v)

    def setVector(self, path, value, **kwargs):
        self.set(path, value)

    def syncSetInt(self, path, value):
        self.log.append(("syncSetInt", path.lower(), int(value)))
        self._write(path.lower(), int(value))
        return int(value)

    def getInt(self, path):
        self.log.append(("getInt", path.lower()))
        return int(self.values.get(path.lower(), 0))

    def getDouble(self, path):
        return float(self.values.get(path.lower(), 0.0))

    def get(self, path, *args, flat=True, **kwargs):
        path = path.lower()
        self.log.append(("get", path))
        v = self.values.get(path, 0)
        if self.nodes.get(path, {}).get("Type") == "ZIVectorData":
            return {path: [{"timestamp": 0, "vector": v}]}
        return {path: {"timestamp": [0], "value": [v]}}

    def subscribe(self, path):
        self.subscribed.add(path.lower())

    def unsubscribe(self, path):
        self.subscribed.discard(path.lower())

    def poll(self, recording_time, timeout_ms, flags=0, flat=True):
        self.log.append(("poll",))
        out = {p: [{"timestamp": 0, "vector": v}] for p, v in self._pending.items()
               if p in self.subscribed}
        self._pending = {}
        return out

    def sync(self):
        pass

    # device behaviour
    def _write(self, path, value):
        self.values[path] = value
        if path.endswith("/elf/data"):
            self.values[path.replace("/elf/data", "/ready")] = 1
        elif path.endswith("/commandtable/data"):
            status = path.replace("/data", "/status")
            try:
                table = json.loads(value)
            except (TypeError, ValueError):
                self.values[status] = 0b1000
                self._pending[status] = np.array([0b1000])
                return
            ok = self._validator.is_valid(table) and not self.reject_uploads
            self.values[status] = 1 if ok else 0
            # the device publishes its status after each upload (to a subscriber's poll)
            self._pending[status] = np.array([self.values[status]])
        elif path.endswith("/enable") and "/awgs/" in path and int(value) == 1 \
                and self.devices.get(path.split("/")[1], "").startswith("HDAWG"):
            self._run(path)

    def _run(self, enable_path):
        qa = next(s for s, k in self.devices.items() if k == "UHFQA")
        armed = int(self.values.get(f"/{qa}/awgs/0/enable", 0)) == 1 and \
            int(self.values.get(f"/{qa}/qas/0/result/enable", 0)) == 1
        n = int(self.values.get(f"/{qa}/qas/0/result/length", 0))
        if self.result_len is not None:
            n = self.result_len
        if armed and self.deliver:
            bits = self.results(self) if self.results else \
                (self.rng.random(n) < 0.3).astype(float)
            self._pending[f"/{qa}/qas/0/result/data/0/wave"] = np.asarray(bits, dtype=float)[:n]
            self.values[f"/{qa}/awgs/0/enable"] = 0
        self.values[enable_path] = 0  # single mode: done

    def sets(self):
        """All (path, value) writes in order (transactions flattened, syncSets included)."""
        out = []
        for entry in self.log:
            if entry[0] == "set":
                out += entry[1]
            elif entry[0] == "syncSetInt":
                out.append((entry[1], entry[2]))
        return out


def _factory(server):
    return lambda host, port: Session(host, port, connection=server)


def _program(mode="waveforms", shots=64, header="0.2", seqc_trigger="trigger"):
    comp = StepCompiler(CAL, mode=mode, header_version=header, trigger=seqc_trigger)
    return comp, comp.program(shots=shots, validate_schema=False)


def _shot_bits(server, ones: int, shots: int) -> np.ndarray:
    """``shots`` readout bits with ``ones`` of them 1, in the fake server's random order."""
    bits = np.zeros(shots)
    bits[:ones] = 1.0
    return server.rng.permutation(bits)


def _config(**kw):
    return ZhinstConfig(hdawg=HD, uhfqa=QA, **kw)


def _same(a, b):
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    return a == b


def _assert_writes_equal(got, want):
    assert [p for p, _ in got] == [p for p, _ in want]
    for (p, a), (_, b) in zip(got, want, strict=True):
        assert _same(a, b), p


# ---- the plans against zhinst-toolkit's own output ------------------------------------------
def test_step_round_trips_are_the_latency_models():
    for mode, names in (("waveforms", WAVEFORM_MODE_TRANSFERS), ("ct", CT_MODE_TRANSFERS)):
        comp, prog = _program(mode)
        step = comp.compile([0.3, -0.2, 1.0], 0.8)
        plan = step_plan(prog, _config(plan="sequential"), step)
        assert tuple(t.name for t in plan) == names == step_round_trips("sequential", mode)
        plan = step_plan(prog, _config(), step)
        assert tuple(t.name for t in plan) == LEAN_TRANSFERS == step_round_trips("lean", mode)
    # the latency model's per-step bytes are the plan's (waveforms + command-table JSON)
    comp, prog = _program("waveforms")
    plan = step_plan(prog, _config(plan="sequential"), comp.compile([0.3, -0.2, 1.0], 0.8))
    assert plan[0].nbytes == StepTraffic().waveform_bytes
    assert plan[1].nbytes == pytest.approx(StepTraffic().command_table_bytes, rel=0.1)
    lean = step_plan(prog, _config(), comp.compile([0.3, -0.2, 1.0], 0.8))
    assert lean[0].payload_bytes == plan[0].nbytes + plan[1].nbytes


def test_waveform_words_equal_toolkit_and_zhinst_utils():
    comp, _prog = _program("waveforms")
    rng = np.random.default_rng(1)
    for _ in range(5):
        step = comp.compile(rng.uniform(-3, 3, 3), rng.uniform(-7, 7))
        words = waveform_vectors(step.waveforms)
        wf = Waveforms()
        for k, (i, q) in step.waveforms.items():
            wf.assign_waveform(k, i, q)
            assert np.array_equal(words[k], wf.get_raw_vector(k))
            assert np.array_equal(words[k], convert_awg_waveform(i, q))
            back_i, back_q, _ = parse_awg_waveform(words[k], channels=2)
            np.testing.assert_allclose(back_i, i, atol=1 / 32767)
            np.testing.assert_allclose(back_q, q, atol=1 / 32767)


def test_step_writes_equal_toolkits_write_to_waveform_memory_and_upload_to_device():
    """zhinst-toolkit's own AWG methods, run on the fake server, write what our plan writes."""
    server = FakeDataServer()
    session = Session("127.0.0.1", 8004, connection=server)
    hd = session.connect_device(HD)
    comp, prog = _program("waveforms")
    step = comp.compile([0.4, 1.1, -0.6], 2.5)
    plan = step_plan(prog, _config(plan="sequential"), step)

    wf = Waveforms()
    for k, (i, q) in step.waveforms.items():
        wf.assign_waveform(k, i, q)
    hd.awgs[0].write_to_waveform_memory(wf)
    table = CommandTable(ct.load_offline_schema())
    table.update(step.command_table)
    hd.awgs[0].commandtable.upload_to_device(table, check_upload=False)
    tk_writes = server.sets()
    assert len(tk_writes) == 4
    _assert_writes_equal(tk_writes[:3], list(plan[0].writes))
    (tk_path, tk_json), = tk_writes[3:]
    (our_path, our_json), = plan[1].writes
    assert tk_path == our_path
    assert json.loads(tk_json) == json.loads(our_json) == table.as_dict()
    assert server.values[f"/{HD}/awgs/0/commandtable/status"] == 1
    assert hd.awgs[0].commandtable.check_status()


def test_setup_elfs_are_what_toolkit_compiles():
    server = FakeDataServer()
    _comp, prog = _program("waveforms")
    be = ZhinstBackend(config=_config(), session_factory=_factory(server))
    be.setup(prog)
    writes = dict(server.sets())
    elf_h, _ = compile_hdawg(prog.hdawg_seqc, sample_rate_hz=CAL.sample_rate_hz)
    elf_q, _ = compile_uhfqa(prog.uhfqa_seqc)
    assert writes[f"/{HD}/awgs/0/elf/data"] == elf_h
    assert writes[f"/{QA}/awgs/0/elf/data"] == elf_q


@pytest.mark.parametrize("mode", ["waveforms", "ct"])
def test_live_path_writes_exactly_the_plans_in_order(mode):
    server = FakeDataServer()
    comp, prog = _program(mode, shots=96)
    be = make_backend("zhinst", config=_config(), session_factory=_factory(server))
    assert isinstance(be, ZhinstBackend) and isinstance(be, Backend)
    be.setup(prog)
    elf_h, _ = compile_hdawg(prog.hdawg_seqc, sample_rate_hz=CAL.sample_rate_hz)
    elf_q, _ = compile_uhfqa(prog.uhfqa_seqc)
    want = [w for t in setup_plan(prog, _config(), hdawg_elf=elf_h, uhfqa_elf=elf_q)
            for w in t.writes]
    _assert_writes_equal(server.sets(), want)
    assert f"/{QA}/qas/0/result/data/0/wave" in server.subscribed
    # outputs go on last, after both programs are loaded
    paths = [p for p, _ in server.sets()]
    assert paths.index(f"/{HD}/sigouts/0/on") > paths.index(f"/{HD}/awgs/0/elf/data")
    for k in range(3):
        step = comp.compile(np.array([0.2, -0.7, 0.5]) * (k + 1), 0.3 - k)
        n0 = len(server.sets())
        res = be.execute(step)
        _assert_writes_equal(server.sets()[n0:],
                             [w for t in step_plan(prog, _config(), step) for w in t.writes])
        assert res.shots == 96 and 0 <= res.ones <= 96
        assert tuple(res.info["transfer_s"]) == step_round_trips("lean", mode)
    # the table on the device is this step's: parse it back
    assert json.loads(server.values[f"/{HD}/awgs/0/commandtable/data"]) == step.command_table
    be.close()
    assert server.values[f"/{HD}/sigouts/0/on"] == 0 and server.values[f"/{HD}/awgs/0/enable"] == 0


def test_counts_are_the_devices_bits():
    bits_seen = []

    def results(server):
        n = int(server.values[f"/{QA}/qas/0/result/length"])
        b = (server.rng.random(n) < 0.42).astype(float)
        bits_seen.append(int(b.sum()))
        return b

    server = FakeDataServer(results=results)
    comp, prog = _program("waveforms", shots=200)
    be = ZhinstBackend(config=_config(), session_factory=_factory(server))
    be.setup(prog)
    got = [be.execute(comp.compile([0.1, 0.2, 0.3], t)).ones for t in (0.1, 0.9, 2.0)]
    assert got == bits_seen


def test_dry_step_keeps_outputs_off():
    server = FakeDataServer()
    comp, prog = _program("waveforms")
    be = ZhinstBackend(config=_config(outputs_on=False), session_factory=_factory(server))
    be.setup(prog)
    be.execute(comp.compile([0.1, 0.2, 0.3], 0.4))
    assert not any(p.endswith("/on") and v == 1 for p, v in server.sets())


def test_dio_link_plan():
    _comp, prog = _program("waveforms", seqc_trigger="dio")
    elf_h, _ = compile_hdawg(prog.hdawg_seqc, sample_rate_hz=CAL.sample_rate_hz)
    elf_q, _ = compile_uhfqa(prog.uhfqa_seqc)
    plan = {t.name: dict(t.writes) for t in setup_plan(prog, _config(), hdawg_elf=elf_h,
                                                          uhfqa_elf=elf_q)}
    assert plan["trigger link"][f"/{HD}/dios/0/drive"] == 1
    assert plan["trigger link"][f"/{QA}/awgs/0/dio/valid/polarity"] == 2


# ---- schema -----------------------------------------------------------------------------------
def _bad_tables(good):
    out = []
    t = copy.deepcopy(good)
    t["table"][0]["amplitude0"] = {"value": 1.5}
    out.append(t)
    t = copy.deepcopy(good)
    t["table"][0]["amplitude00"] = {"value": 0.5}
    out.append(t)
    t = copy.deepcopy(good)
    t["header"]["version"] = "9.9"
    out.append(t)
    t = copy.deepcopy(good)
    t["table"][1]["waveform"] = {"index": "zero"}
    out.append(t)
    t = copy.deepcopy(good)
    del t["header"]
    out.append(t)
    return out


def test_device_validator_agrees_with_toolkit_command_table():
    schema = ct.load_offline_schema()
    validator = device_validator(schema, "0.2")
    for mode in ("waveforms", "ct"):
        comp, _ = _program(mode)
        good = comp.compile([0.5, -1.0, 2.0], -2.2).command_table
        for table, want_ok in [(good, True)] + [(b, False) for b in _bad_tables(good)]:
            try:
                tk = CommandTable(schema)
                tk.update(table)
                tk_ok = tk.is_valid(raise_for_invalid=False)
            except Exception:  # noqa: BLE001 - toolkit raises on some malformed tables
                tk_ok = False
            assert validator.is_valid(table) == tk_ok == want_ok, table


def test_newer_device_schema_with_other_header_version_fails_before_any_write():
    schema = copy.deepcopy(ct.load_offline_schema())
    schema["definitions"]["header"]["properties"]["version"]["enum"] = ["1.2.0"]
    server = FakeDataServer(schema=schema)
    comp, prog = _program("waveforms", header="0.2")
    be = ZhinstBackend(config=_config(), session_factory=_factory(server))
    with pytest.raises(ZhinstSchemaError, match=r"1\.2\.0.*'0\.2'"):
        be.setup(prog)
    assert server.sets() == []  # nothing half-configured
    with pytest.raises(ZhinstError, match="stopped"):
        be.execute(comp.compile([0.0, 0.0, 0.0], 0.0))
    # with the device's version the same device accepts the program
    comp2, prog2 = _program("waveforms", header="1.2.0")
    be.setup(prog2)
    be.execute(comp2.compile([0.1, 0.2, 0.3], 0.4))


# ---- bad input: a clear error and a stopped loop ----------------------------------------------
def test_unreachable_data_server_fails_fast_naming_host_and_port(closed_port):
    port = closed_port
    comp, prog = _program("waveforms")
    be = make_backend("zhinst", host="127.0.0.1", port=port, hdawg=HD, uhfqa=QA,
                      connect_timeout_s=0.5)
    t0 = time.perf_counter()
    with pytest.raises(ZhinstConnectionError, match=f"127.0.0.1:{port}"):
        be.setup(prog)
    assert time.perf_counter() - t0 < 2.0
    with pytest.raises(ZhinstError, match="stopped"):
        be.execute(comp.compile([0.0, 0.0, 0.0], 0.0))


def test_unreachable_data_server_through_zhinst_core_itself(closed_port):
    """Past our TCP probe, zhinst-toolkit's own Session failure is wrapped the same way."""
    port = closed_port
    be = ZhinstBackend(config=ZhinstConfig(host="127.0.0.1", port=port, hdawg=HD, uhfqa=QA),
                       session_factory=Session)
    with pytest.raises(ZhinstConnectionError, match=f"127.0.0.1:{port}"):
        be.setup(_program("waveforms")[1])


def test_wrong_serial_and_wrong_device_type_write_nothing():
    server = FakeDataServer()
    _, prog = _program("waveforms")
    be = ZhinstBackend(config=ZhinstConfig(hdawg=HD, uhfqa="dev2999"),
                       session_factory=_factory(server))
    with pytest.raises(ZhinstDeviceError, match=r"UHFQA dev2999 not found.*dev2456"):
        be.setup(prog)
    be = ZhinstBackend(config=ZhinstConfig(hdawg=QA, uhfqa=HD), session_factory=_factory(server))
    with pytest.raises(ZhinstDeviceError, match=f"{QA} is a UHFQA, not a HDAWG"):
        be.setup(prog)
    assert server.sets() == []
    with pytest.raises(ValueError, match="serial"):
        ZhinstConfig(hdawg="8123")


def _running_backend(*, plan="lean", mode="waveforms", **server_kw):
    server = FakeDataServer(**server_kw)
    comp, prog = _program(mode, shots=64)
    be = ZhinstBackend(config=_config(run_timeout_s=0.5, plan=plan),
                       session_factory=_factory(server))
    be.setup(prog)
    return server, comp, be


def test_rejected_upload_stops_the_loop_and_never_runs_the_old_table():
    """Sequential plan: the status is read before any sequencer starts."""
    server, comp, be = _running_backend(plan="sequential")
    be.execute(comp.compile([0.1, 0.2, 0.3], 0.4))
    server.reject_uploads = True
    n0 = len(server.sets())
    with pytest.raises(ZhinstUploadError, match="no valid command table"):
        be.execute(comp.compile([0.5, 0.6, 0.7], 0.8))
    new = server.sets()[n0:]
    assert (f"/{HD}/awgs/0/enable", 1) not in new  # the sequencer never ran on the old table
    assert (f"/{HD}/awgs/0/enable", 0) in new  # ... and was stopped
    server.reject_uploads = False
    with pytest.raises(ZhinstError, match="stopped.*rejected|stopped.*no valid"):
        be.execute(comp.compile([0.5, 0.6, 0.7], 0.8))


def test_lean_plan_discards_the_results_of_a_rejected_upload():
    """Lean plan: the status comes with the results; a rejected table fails the step, its
    results are never returned, the sequencers are stopped and the loop refuses to go on."""
    server, comp, be = _running_backend()
    be.execute(comp.compile([0.1, 0.2, 0.3], 0.4))
    server.reject_uploads = True
    n0 = len(server.sets())
    with pytest.raises(ZhinstUploadError, match="no valid command table"):
        be.execute(comp.compile([0.5, 0.6, 0.7], 0.8))
    assert (f"/{HD}/awgs/0/enable", 0) in server.sets()[n0:]
    server.reject_uploads = False
    with pytest.raises(ZhinstError, match="stopped"):
        be.execute(comp.compile([0.5, 0.6, 0.7], 0.8))


@pytest.mark.parametrize("mode", ["waveforms", "ct"])
@pytest.mark.parametrize(("plan", "want"), [("lean", 2), ("sequential", None)])
def test_round_trips_per_step_on_a_recording_session(mode, plan, want):
    """Every call the backend makes to the data server during a step, recorded: the lean
    plan is one set transaction and one poll; the sequential one a call per action."""
    server, comp, be = _running_backend(plan=plan, mode=mode)
    want = want or len(step_round_trips(plan, mode))
    for k in range(3):
        n0 = len(server.log)
        res = be.execute(comp.compile([0.1 * k, 0.2, 0.3], 0.4 + k))
        calls = [e[0] for e in server.log[n0:]]
        assert len(calls) == want == res.info["round_trips"], calls
        assert len(step_round_trips(plan, mode)) == want
    if plan == "lean":
        assert calls == ["set", "poll"]


def test_json_parse_error_status_is_reported():
    _server, _comp, be = _running_backend()
    be._check_ct_status(1)
    with pytest.raises(ZhinstUploadError, match="JSON parsing error"):
        be._check_ct_status(0b1000)


def test_result_vector_of_wrong_length_is_an_error():
    _server, comp, be = _running_backend(result_len=63)
    with pytest.raises(ZhinstResultError, match=r"63 of 64 results|shape \(63,\)"):
        be.execute(comp.compile([0.1, 0.2, 0.3], 0.4))
    with pytest.raises(ZhinstError, match="stopped"):
        be.execute(comp.compile([0.1, 0.2, 0.3], 0.4))


def test_no_results_is_a_timeout_error_not_a_stale_count():
    _server, comp, be = _running_backend(deliver=False)
    with pytest.raises(ZhinstResultError, match="delivered 0 of 64"):
        be.execute(comp.compile([0.1, 0.2, 0.3], 0.4))


def test_bad_step_is_refused_before_upload():
    server, comp, be = _running_backend()
    step = comp.compile([0.1, 0.2, 0.3], 0.4)
    table = {"header": {"version": "0.2"},
             "table": [{**e, "amplitude0": {"value": 0.5}, "phase9": 1}
                       for e in step.command_table["table"]]}
    extra = {"command_table_json": ""} if hasattr(step, "command_table_json") else {}
    bad = dataclasses.replace(step, command_table=table, **extra)
    n0 = len(server.sets())
    with pytest.raises(ZhinstSchemaError, match="does not validate"):
        be.execute(bad)
    assert all(not p.endswith("commandtable/data") for p, _ in server.sets()[n0:])


def test_decode_results():
    rng = np.random.default_rng(3)
    bits = (rng.random(512) < 0.25).astype(float)
    assert decode_results(bits, 512) == int(bits.sum())
    assert decode_results(bits.astype(np.uint32), 512) == int(bits.sum())
    with pytest.raises(ZhinstResultError, match=r"shape \(512,\), expected \(511,\)"):
        decode_results(bits, 511)
    with pytest.raises(ZhinstResultError, match="other than 0/1"):
        decode_results(np.where(bits > 0, 0.37, 0.0), 512)
    with pytest.raises(ZhinstResultError, match="other than 0/1"):
        decode_results(bits * 2, 512)
    with pytest.raises(ZhinstResultError, match="non-finite"):
        decode_results(np.full(4, np.nan), 4)
    with pytest.raises(ZhinstResultError, match="shape"):
        decode_results(np.zeros((2, 2)), 4)


def test_what_reaches_the_device_reproduces_the_physics():
    """The fake HDAWG plays what was uploaded: its waveform memory and command table, decoded
    from the native words and JSON, run through the pulse-level emulator; the counts the
    backend reads back give P(1) = prob_one(VTT Q5 noise) within 5σ."""
    from qjax.hardware.backend import StepArtifacts
    from qjax.hardware.emulator import EmulatorBackend
    from qjax.quantum.noise import NoiseProfile, prob_one

    shots = 4000
    comp, prog = _program("waveforms", shots=shots)
    emulator = EmulatorBackend(noise="vtt_q5", seed=11)
    emulator.setup(prog)

    def play(server):
        waves = {}
        for k in range(3):
            i, q, _ = parse_awg_waveform(server.values[f"/{HD}/awgs/0/waveform/waves/{k}"],
                                         channels=2)
            waves[k] = (i, q)
        table = json.loads(server.values[f"/{HD}/awgs/0/commandtable/data"])
        played = StepArtifacts(command_table=table, waveforms=waves, beta=np.zeros(3),
                               theta=0.0, pulses=())
        return _shot_bits(server, emulator.execute(played).ones, shots)

    server = FakeDataServer(results=play)
    be = ZhinstBackend(config=_config(), session_factory=_factory(server))
    be.setup(prog)
    rng = np.random.default_rng(5)
    noise = NoiseProfile.vtt_q5()
    for _ in range(3):
        beta, theta = rng.uniform(-1.3, 1.3, 3), rng.uniform(-4, 4)
        res = be.execute(comp.compile(beta, theta))
        p = float(prob_one(beta, theta, noise))
        assert abs(res.p_one - p) < 5 * np.sqrt(p * (1 - p) / shots), (beta, theta, res.p_one, p)


@pytest.mark.parametrize("mode", ["waveforms", "ct"])
def test_a_one_pulse_circuit_program_reaches_the_device_and_reproduces_its_probs(mode):
    """reupload merged into one PRX pulse: the fake HDAWG gets a one-entry program (one
    waveform slot in waveform mode), plays what was uploaded through the noiseless emulator,
    and the counts read back give Circuit.probs within 5σ."""
    from qjax.hardware.backend import StepArtifacts
    from qjax.hardware.emulator import EmulatorBackend
    from qjax.models.ansatz import make_ansatz

    circ = make_ansatz("reupload").circuit
    shots = 4000
    comp = StepCompiler(CAL, mode=mode, circuit=circ)
    prog = comp.program(shots=shots, validate_schema=False)
    emulator = EmulatorBackend(noise=None, seed=12)
    emulator.setup(prog)

    def play(server):
        waves = dict(prog.waveforms)
        if mode == "waveforms":
            i, q, _ = parse_awg_waveform(server.values[f"/{HD}/awgs/0/waveform/waves/0"],
                                         channels=2)
            waves = {0: (i, q)}
        assert f"/{HD}/awgs/0/waveform/waves/1" not in server.values
        table = json.loads(server.values[f"/{HD}/awgs/0/commandtable/data"])
        assert len(table["table"]) == 1
        played = StepArtifacts(command_table=table, waveforms=waves, beta=np.zeros(9),
                               theta=0.0, pulses=())
        return _shot_bits(server, emulator.execute(played).ones, shots)

    server = FakeDataServer(results=play)
    be = ZhinstBackend(config=_config(), session_factory=_factory(server))
    be.setup(prog)
    rng = np.random.default_rng(6)
    for _ in range(3):
        x, w = rng.uniform(-2, 2, circ.n_inputs), rng.uniform(-3, 3, circ.n_weights)
        res = be.execute(comp.compile(x, w))
        p = float(np.asarray(circ.probs(x, w))[1])
        assert abs(res.p_one - p) < 5 * np.sqrt(max(p * (1 - p), 1e-4) / shots), (res.p_one, p)


def test_setup_again_reuses_the_session_and_stops_the_previous_program_first():
    """A sweep sets the backend up once per shot count: one connection, and the outputs of
    the previous program are off before the next program is checked and written."""
    server = FakeDataServer()
    sessions = []

    def factory(host, port):
        sessions.append((host, port))
        return Session(host, port, connection=server)

    be = ZhinstBackend(config=_config(), session_factory=factory)
    comp, prog = _program("waveforms", shots=32)
    be.setup(prog)
    be.execute(comp.compile([0.1, 0.2, 0.3], 0.4))
    n0 = len(server.sets())
    prog2 = comp.program(shots=64, validate_schema=False)
    be.setup(prog2)
    assert len(sessions) == 1
    again = server.sets()[n0:]
    paths = [p for p, _ in again]
    off = paths.index(f"/{HD}/sigouts/0/on")
    assert again[off][1] == 0 and off < paths.index(f"/{HD}/awgs/0/elf/data")
    assert server.values[f"/{QA}/qas/0/result/length"] == 64
    assert be.execute(comp.compile([0.1, 0.2, 0.3], 0.4)).shots == 64
    be.close()
    assert server.values[f"/{HD}/sigouts/0/on"] == 0


def test_cli_plan_and_a_dry_step_on_a_device_with_a_newer_schema(monkeypatch, capsys):
    from qjax.hardware import zhinst_backend as zb
    from qjax.hardware.cli import zhinst as zhinst_cli

    assert zhinst_cli.main(["--plan", "--hdawg", HD, "--uhfqa", QA]) == 0
    out = capsys.readouterr().out
    for name in LEAN_TRANSFERS:
        assert f"[{name}]" in out
    assert f"/{HD}/sigouts/0/on" not in out  # the CLI's dry step keeps the outputs off
    # live: without --header-version the CLI takes the device's one accepted version
    schema = copy.deepcopy(ct.load_offline_schema())
    schema["definitions"]["header"]["properties"]["version"]["enum"] = ["1.2.0"]
    server = FakeDataServer(schema=schema)
    monkeypatch.setattr(zb, "_probe_tcp", lambda *a: None)
    monkeypatch.setattr("zhinst.toolkit.Session", _factory(server))
    assert zhinst_cli.main(["--hdawg", HD, "--uhfqa", QA, "--shots", "16"]) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert res["header_version"] == "1.2.0" and res["shots"] == 16 and "1.2.0" in cap.err
    assert json.loads(server.values[f"/{HD}/awgs/0/commandtable/data"])["header"] == {
        "version": "1.2.0"}
    # an explicit version the device refuses is an error, exit 2, nothing left on
    assert zhinst_cli.main(["--hdawg", HD, "--uhfqa", QA, "--header-version", "0.2"]) == 2
    assert "error: " in capsys.readouterr().err
    assert server.values[f"/{HD}/sigouts/0/on"] == 0


def test_closed_loop_cli_through_the_zhinst_backend(monkeypatch, tmp_path, tiny_checkpoint,
                                                    capsys):
    """``python -m qjax.hardware.run --backend zhinst ...`` end to end on the in-memory data
    server: the flags reach ZhinstBackend, every step uploads its own table with the given
    header version, two shot counts share one session, and the outputs end off."""
    from qjax.hardware import run
    from qjax.hardware import zhinst_backend as zb

    schema = copy.deepcopy(ct.load_offline_schema())
    schema["definitions"]["header"]["properties"]["version"]["enum"] = ["1.2.0"]
    server = FakeDataServer(schema=schema)
    opened = []

    def session(host, port):
        opened.append((host, port))
        return Session(host, port, connection=server)

    monkeypatch.setattr(zb, "_probe_tcp", lambda *a: None)
    monkeypatch.setattr("zhinst.toolkit.Session", session)
    report = run.main(["--checkpoint", str(tiny_checkpoint), "--seed", "7", "--backend",
                       "zhinst", "--host", "lab-pc", "--port", "8123", "--hdawg", HD, "--uhfqa",
                       QA, "--header-version", "1.2.0", "--shots", "8", "16", "--episodes", "1",
                       "--out", str(tmp_path), "--quiet"])
    assert opened == [("lab-pc", 8123)]
    rows = report["rows"]
    assert [(r["backend"], r["shots"]) for r in rows] == [("zhinst", 8), ("zhinst", 16)]
    uploads = [v for p, v in server.sets() if p == f"/{HD}/awgs/0/commandtable/data"]
    assert len(uploads) == sum(r["steps"] for r in rows)
    assert {json.loads(u)["header"]["version"] for u in uploads} == {"1.2.0"}
    assert server.values[f"/{HD}/sigouts/0/on"] == 0 and server.values[f"/{QA}/sigouts/0/on"] == 0
    assert "zhinst" in capsys.readouterr().out
