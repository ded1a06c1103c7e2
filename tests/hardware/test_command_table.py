"""Command tables validate against zhinst-toolkit's own schema (and refuse what it refuses)."""

import json
from importlib import resources

import numpy as np
import pytest
from zhinst.toolkit import CommandTable

from qjax.hardware import command_table as ct
from qjax.hardware.compile import StepCompiler


def zhinst_schema():
    path = resources.files("zhinst.toolkit") / "resources" / "ct_schema_hdawg.json"
    return json.loads(path.read_text())


def zhinst_accepts(table) -> bool:
    c = CommandTable(zhinst_schema(), active_validation=False)
    c.update(table)
    return c.is_valid()


@pytest.mark.parametrize("mode", ["waveforms", "ct"])
def test_step_tables_validate_against_zhinst_schema(mode):
    comp = StepCompiler(mode=mode)
    rng = np.random.default_rng(0)
    for _ in range(20):
        step = comp.compile(rng.uniform(-1.5, 1.5, 3), rng.uniform(-30, 30))
        assert zhinst_accepts(step.command_table)
        ct.validate(step.command_table)  # our wrapper around the same validator
        # round trip through zhinst-toolkit gives the same dict back
        c = CommandTable(zhinst_schema())
        c.update(step.command_table)
        assert c.as_dict()["table"] == step.command_table["table"]
        assert json.loads(ct.to_json(step.command_table)) == step.command_table
        assert json.loads(step.command_table_json) == step.command_table  # the uploaded text


def test_no_shfsg_fields_and_phase_in_degrees():
    step = StepCompiler(mode="ct").compile(np.array([0.3, -0.2, 0.1]), 1.0)
    for e in step.command_table["table"]:
        assert not {"amplitude00", "amplitude01", "amplitude10", "amplitude11"} & set(e)
        assert -180 < e["phase0"]["value"] <= 180
        assert ct.wrap_degrees(e["phase1"]["value"] - e["phase0"]["value"]) == pytest.approx(-90)
    # entry 1 is PRX(b2, pi/2 - b1): phase 90 - 0.3 rad in degrees
    assert step.command_table["table"][1]["phase0"]["value"] == pytest.approx(
        90 - np.degrees(0.3))


def test_header_version_configurable_and_checked_by_schema():
    comp = StepCompiler(mode="ct", header_version="1.2.0")
    step = comp.compile(np.zeros(3), 0.5)
    assert step.command_table["header"]["version"] == "1.2.0"
    with pytest.raises(ValueError, match="does not validate"):
        ct.validate(step.command_table)  # the offline schema is 0.2
    schema = zhinst_schema()
    schema["definitions"]["header"]["properties"]["version"]["enum"] = ["1.2.0"]
    ct.validate(step.command_table, schema)  # a device reporting 1.2.0 accepts it
    comp.program(shots=16, validate_schema=schema)


def test_playzero_entry_and_limits():
    t = ct.command_table([ct.playzero_entry(0, 528000), ct.make_entry(1, waveform=0,
                                                                      amplitude=-0.5,
                                                                      phase_deg=370.0)])
    assert zhinst_accepts(t)
    assert t["table"][1]["phase0"]["value"] == pytest.approx(10.0)
    ok = ct.command_table([ct.make_entry(k, waveform=0) for k in range(1024)])
    assert zhinst_accepts(ok)
    with pytest.raises(ValueError, match="at most 1024"):
        ct.command_table([ct.make_entry(k % 1024, waveform=0) for k in range(1025)])
    with pytest.raises(ValueError,
                       match=r"entry index must be an integer in \[0, 1023\], got 1024"):
        ct.make_entry(1024, waveform=0)
    with pytest.raises(ValueError,
                       match=r"amplitude \(AWG full scale\) must be a finite number in \[-1, 1\]"):
        ct.make_entry(0, waveform=0, amplitude=1.01)
    with pytest.raises(ValueError, match="multiple of 16"):
        ct.playzero_entry(0, 100)
    with pytest.raises(ValueError, match="SHFSG"):
        ct.check_command_table({"header": {"version": "0.2"},
                                "table": [{"index": 0, "amplitude00": {"value": 0.1}}]})
    # what we refuse, zhinst refuses too
    bad = {"header": {"version": "0.2"},
           "table": [{"index": 0, "waveform": {"index": 0}, "amplitude0": {"value": 1.5}}]}
    assert not zhinst_accepts(bad)
    with pytest.raises(ValueError):
        ct.validate(bad)
