"""Bad input is refused with a clear error before anything is emitted or uploaded."""

import math

import numpy as np
import pytest

from qjax.hardware import Calibration, make_backend
from qjax.hardware.artifacts import check_step
from qjax.hardware.backend import StepArtifacts
from qjax.hardware.compile import StepCompiler


def test_large_theta_is_wrapped_not_refused():
    comp = StepCompiler(Calibration(pi_amplitude=1.0))
    step = comp.compile(np.zeros(3), 1000.0)  # 1000 rad: |A| would be 318 unwrapped
    assert all(-math.pi < a <= math.pi for a, _ in step.pulses)
    for i, q in step.waveforms.values():
        assert np.max(np.abs(i)) <= 1.0


def test_amplitude_beyond_full_scale():
    with pytest.raises(ValueError, match="pi_amplitude"):
        StepCompiler(Calibration(pi_amplitude=1.5))
    # DRAG pushes the pi pulse's Q lobe over full scale: refused at construction
    with pytest.raises(ValueError, match="full scale"):
        StepCompiler(Calibration(pi_amplitude=1.0, drag_coefficient_s=-5e-8))


@pytest.mark.parametrize("beta, theta", [([np.nan, 0, 0], 0.1), ([0, 0, 0], np.inf),
                                         ([0, 0, 0], np.nan)])
def test_nan_angles(beta, theta):
    with pytest.raises(ValueError, match="finite"):
        StepCompiler().compile(np.array(beta, float), theta)


def test_bad_waveforms_rejected_before_upload():
    comp = StepCompiler()
    prog = comp.program(shots=8)
    good = comp.compile(np.zeros(3), 0.3)
    be = make_backend("emulator")
    be.setup(prog)

    def with_waves(waves):
        return StepArtifacts(command_table=good.command_table, waveforms=waves,
                             beta=good.beta, theta=good.theta, pulses=good.pulses)

    z = np.zeros
    for waves, match in [({0: (z(280), z(280)), 1: good.waveforms[1], 2: good.waveforms[2]},
                          "multiple of 16"),
                         ({0: (z(16), z(16)), 1: good.waveforms[1], 2: good.waveforms[2]},
                          "multiple of 16"),
                         ({0: (z(304), z(304)), 1: good.waveforms[1], 2: good.waveforms[2]},
                          "slots hold 288"),
                         ({0: (np.full(288, 1.2), z(288)), 1: good.waveforms[1],
                           2: good.waveforms[2]}, "full scale"),
                         ({7: good.waveforms[0]},
                          r"waveform slot must be an integer in \[0, \d+\], got 7"),
                         ({}, "never uploaded")]:
        with pytest.raises(ValueError, match=match):
            check_step(prog, with_waves(waves))
        with pytest.raises(ValueError, match=match):
            be.execute(with_waves(waves))
    assert be.execute(good).shots == 8


def test_shots_and_waits():
    comp = StepCompiler()
    for shots in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="shots"):
            comp.program(shots=shots)
    with pytest.raises(ValueError, match="reset_wait_us"):
        comp.program(shots=8, reset_wait_us=-1.0)
    with pytest.raises(ValueError, match="reset_wait_us"):
        Calibration(reset_wait_us=-5.0)
    with pytest.raises(ValueError, match="mode"):
        StepCompiler(mode="fast")


def test_unknown_backend_and_missing_modules():
    with pytest.raises(ValueError, match="unknown backend"):
        make_backend("ibm")
    from qjax.hardware import backend as B

    B.register_backend("_missing_test", "qjax.hardware._no_such_module", "X", "zhinst")
    try:
        with pytest.raises(ImportError, match="does not exist"):
            make_backend("_missing_test")
    finally:
        del B.BACKENDS["_missing_test"]
