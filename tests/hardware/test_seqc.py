"""The fixed SeqC programs compile with zhinst.core's offline compiler; our builder refuses
bad programs first."""

import numpy as np
import pytest
import zhinst.core

from qjax.hardware import Calibration
from qjax.hardware import seqc as S
from qjax.hardware.compile import StepCompiler


@pytest.mark.parametrize("mode", ["waveforms", "ct"])
@pytest.mark.parametrize("trigger", ["trigger", "dio"])
def test_programs_compile_for_hdawg8_and_uhfqa(mode, trigger):
    comp = StepCompiler(Calibration.vtt_q5(), mode=mode, trigger=trigger)
    for shots in (1, 128, 1024):
        prog = comp.program(shots=shots)
        elf, extra = zhinst.core.compile_seqc(prog.hdawg_seqc, "HDAWG8", "", 0,
                                              samplerate=2.4e9)
        assert len(elf) > 0 and "rror" not in extra["messages"], extra
        assert not extra["wavemem"]["exceedsFpgaMemory"]
        for opts in ("", "QA"):
            elf, extra = zhinst.core.compile_seqc(prog.uhfqa_seqc, "UHFQA", opts, 0)
            assert len(elf) > 0 and "rror" not in extra["messages"], extra


def test_program_contents():
    prog = StepCompiler(Calibration.vtt_q5()).program(shots=512)
    code = prog.hdawg_seqc
    assert "const SHOTS = 512;" in code and "repeat (SHOTS)" in code
    assert "const RESET_LEN = 528000;" in code and "playZero(RESET_LEN)" in code  # 220 us
    assert code.count("assignWaveIndex") == 3 and code.count("placeholder(PULSE_LEN)") == 6
    assert [f"executeTableEntry({k});" in code for k in range(3)] == [True] * 3
    assert "setTrigger(1);" in code
    assert "waitDigTrigger(1, 1);" in prog.uhfqa_seqc and "startQA(" in prog.uhfqa_seqc
    ct_prog = StepCompiler(Calibration.vtt_q5(), mode="ct").program(shots=512)
    assert ct_prog.hdawg_seqc.count("assignWaveIndex") == 1
    # default reset 398 us
    assert "playZero(RESET_LEN)" in StepCompiler().program(shots=1).hdawg_seqc
    assert "const RESET_LEN = 955200;" in StepCompiler().program(shots=1).hdawg_seqc


def test_program_is_fixed_across_steps():
    comp = StepCompiler()
    prog = comp.program(shots=256)
    rng = np.random.default_rng(0)
    for _ in range(5):
        comp.compile(rng.normal(size=3), rng.normal())
    again = comp.program(shots=256)
    assert (again.hdawg_seqc, again.uhfqa_seqc) == (prog.hdawg_seqc, prog.uhfqa_seqc)


def test_builder_rejects_what_the_compiler_would_silently_pad():
    # zhinst's compiler accepts (pads) a 100-sample or a 20-sample placeholder ...
    code = "wave w = placeholder(100);\nassignWaveIndex(1, w, 2, w, 0);\nplayWave(1, w, 2, w);"
    zhinst.core.compile_seqc(code, "HDAWG8", "", 0, samplerate=2.4e9)
    # ... our builder refuses such waveform slots before any SeqC is written
    for n in (100, 20, 0, 290):
        with pytest.raises(ValueError, match="multiple of 16"):
            S.SeqcParams(shots=10, waveform_length=n)
    with pytest.raises(ValueError, match="shots"):
        S.SeqcParams(shots=0)
    with pytest.raises(ValueError, match=r"shots \(UHFQA result logger\) .*1048576\]"):
        S.SeqcParams(shots=2**21)
    with pytest.raises(ValueError, match="reset wait"):
        S.SeqcParams(shots=10, reset_samples=20)
    with pytest.raises(ValueError, match=r"wait \(µs\) must be a finite number in \[0, inf\)"):
        S.playzero_samples(-1.0, 2.4e9)
    with pytest.raises(ValueError, match="does not compile"):
        S.compile_hdawg("this is not seqc")


def test_playzero_grid():
    assert S.playzero_samples(220.0, 2.4e9) == 528000
    assert S.playzero_samples(0.0, 2.4e9) == 0
    assert S.playzero_samples(0.001, 2.4e9) == 0
    assert S.playzero_samples(0.01, 2.4e9) == 32
    assert S.playzero_samples(5.0, 2.4e9) % 16 == 0
