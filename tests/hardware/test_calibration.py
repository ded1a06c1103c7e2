"""The calibration record: Table A1 defaults, JSON/YAML round trips, validation."""

import math

import numpy as np
import pytest

from qjax.hardware import Calibration
from qjax.hardware.waveforms import gaussian_envelope


def test_defaults_are_table_a1():
    c = Calibration()
    assert c.drive_frequency_hz == 4.211e9
    assert c.readout_frequency_hz == 6.157e9
    assert c.pulse_duration_ns == 120.0
    assert c.readout_duration_us == 1.0
    assert c.reset_wait_us == 398.0
    assert Calibration.vtt_q5().reset_wait_us == 220.0
    assert c.pulse_samples == 288
    assert c.reset_wait_samples(220.0) == 528000


def test_rabi_constant_is_consistent_with_pi_amplitude():
    for amp in (0.2, 0.5, 1.0):
        c = Calibration(pi_amplitude=amp)
        area = gaussian_envelope(c.pulse_samples).sum() * c.dt_s
        angle = 2 * math.pi * c.rabi_hz_per_unit_amplitude * amp * area
        assert angle == pytest.approx(math.pi, rel=1e-12)


def test_json_and_yaml_round_trip(tmp_path):
    c = Calibration(pi_amplitude=0.42, drag_coefficient_s=1e-9, qubit="QB1")
    assert Calibration.from_json(c.to_json()) == c
    p = tmp_path / "cal.json"
    c.to_json(p)
    assert Calibration.load(p) == c
    import yaml

    y = tmp_path / "cal.yaml"
    y.write_text(yaml.safe_dump(c.to_dict()))
    assert Calibration.load(y) == c
    assert Calibration.from_yaml("pi_amplitude: 0.3\nreset_wait_us: 220\n").pi_amplitude == 0.3


@pytest.mark.parametrize("bad, match", [
    ({"pi_amplitude": 1.2}, "pi_amplitude"),
    ({"pi_amplitude": 0.0}, "pi_amplitude"),
    ({"pi_amplitude": float("nan")}, "finite"),
    ({"reset_wait_us": -1.0}, "reset_wait_us"),
    ({"pulse_duration_ns": 115.0}, "multiple of 16"),
    ({"pulse_duration_ns": 10.0}, "multiple of 16"),
    ({"pulse_duration_ns": 120.1}, "not an integer"),
    ({"readout_duration_us": 5.0}, "at most 4096"),
    ({"drive_frequency_hz": -1.0}, r"drive_frequency_hz must be a finite number in \(0, inf\)"),
    ({"gaussian_g0": 1.5}, "g0"),
    ({"awg_core": 4}, "awg_core"),
])
def test_validation(bad, match):
    with pytest.raises(ValueError, match=match):
        Calibration(**bad)


def test_unknown_field_and_bad_text():
    with pytest.raises(ValueError, match="unknown calibration fields"):
        Calibration.from_json('{"pi_amp": 0.5}')
    with pytest.raises(ValueError, match="not valid JSON"):
        Calibration.from_json("{not json")
    with pytest.raises(ValueError, match="pi_amplitude must be a finite number"):
        Calibration(pi_amplitude="0.5")
    assert np.isfinite(Calibration().rabi_hz_per_unit_amplitude)
