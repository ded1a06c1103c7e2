"""A pulse-level emulated QPU that consumes the same artifacts the HDAWG and UHFQA would.

:class:`EmulatorBackend` (``make_backend("emulator")``) reads the HDAWG SeqC program it is
given (shots, the command-table entries each shot executes, waveform slots and lengths,
readout window, reset wait), then per step interprets the command table — which waveform,
which amplitudes, which phase — on the uploaded I/Q samples and integrates the qubit:

- Rotating frame of the drive, piecewise-constant Hamiltonian per 1/2.4 GHz sample,
  ``H_k = (Ω/2)(ε_k a† + ε_k* a) + Δ n + α |2⟩⟨2|`` with the complex envelope
  ``ε_k = (a0 I_k + i a1 Q_k) e^{iφ0}`` (``a0, a1`` the entry's amplitudes, ``φ0`` its phase0
  when digital modulation is modelled; CT mode), ``Ω = 2π·rabi_hz_per_unit_amplitude``
  (the calibration's, times ``rabi_scale`` to emulate a mis-calibrated A_π), ``Δ`` the drive
  detuning, and ``α`` the anharmonicity when ``levels=3``. Two levels (default): the closed
  form of ``exp(−i H_k dt)`` for a Bloch vector; three levels: batched ``eigh``. Per-sample
  propagators multiply by pairwise tree reduction (vectorised numpy).
- After each pulse: the noise profile's channels, as :mod:`qjax.quantum.noise` defines them
  (thermal relaxation for ``noise.gate_ns``, then depolarizing λ), on the density matrix.
  With ``levels=3`` they act on the {0, 1} block; |2⟩ is read as 1.
- Readout: the profile's confusion ``P(1|0)``, ``P(0|1)`` per shot, then ``shots`` draws.

Without ``restless`` every shot starts in |0⟩ (the reset wait is assumed long enough), so one
density-matrix propagation per step gives the exact P(1) and the counts are a binomial draw.
With ``restless=True`` the qubit's state carries from shot to shot, from step to step and from
episode to episode (until the next ``setup``): each shot starts in the previous shot's
projected (true) outcome, an excited qubit relaxing to |0⟩ with probability
``1 − exp(−gap/T1)`` over the gap (readout window + reset wait, the same gap across a step
boundary: the shot stream is modelled as continuous); shots are sampled one after another
from the two precomputed final states (from |0⟩, from |1⟩), and each true outcome is then
recorded through the profile's assignment errors (the measurement projects on the true
state; the recorded bit is the discriminator's). ``ExecResult.info["record"]`` is the
step's recorded outcomes in shot order (``uint8``, as the UHFQA's single-shot result vector)
and ``info["previous"]`` the last recorded outcome before the step (0 after ``setup``), what
:mod:`qjax.hardware.restless` decodes. With a finite reset wait this is also the physics of
the reset-wait sweep (:mod:`qjax.hardware.reset_sweep`).

It never calls ``expval`` or the analytic model: the tests compare it with them.
"""

from __future__ import annotations

import math
import re
import time

import numpy as np

from qjax.hardware import command_table as ct
from qjax.hardware.artifacts import check_program, check_pulse_program, check_step
from qjax.hardware.backend import ExecResult, Program, StepArtifacts

__all__ = [
    "AnalyticBackend",
    "EmulatorBackend",
    "SeqcInfo",
    "apply_noise",
    "parse_hdawg_seqc",
    "pulse_unitaries",
    "restless_chain",
    "tree_product",
]

_TRIGGER_RE = re.compile(r"playZero\((\d+)\);")


class SeqcInfo:
    """What the emulator reads from the HDAWG program text."""

    def __init__(self, *, shots: int, sequence: tuple[int, ...], slots: dict[int, int],
                 samples_per_shot: int, reset_samples: int, readout_samples: int):
        self.shots = shots
        self.sequence = sequence
        self.slots = slots  # wave index -> placeholder length
        self.samples_per_shot = samples_per_shot  # excluding the pulses
        self.reset_samples = reset_samples
        self.readout_samples = readout_samples


def parse_hdawg_seqc(code: str) -> SeqcInfo:
    """Read shots, entry sequence, waveform slots and waits from a qjax HDAWG program.

    Raises:
        ValueError: the program is not of the form :func:`qjax.hardware.seqc.hdawg_program`
            writes.
    """
    consts = {m.group(1): int(m.group(2))
              for m in re.finditer(r"const\s+(\w+)\s*=\s*(\d+)\s*;", code)}
    for name in ("SHOTS", "PULSE_LEN", "READOUT_LEN", "RESET_LEN"):
        if name not in consts:
            raise ValueError(f"HDAWG program lacks 'const {name} = ...;'")
    slots = {}
    for m in re.finditer(r"assignWaveIndex\(1,\s*(\w+),\s*2,\s*(\w+),\s*(\d+)\)", code):
        slots[int(m.group(3))] = consts["PULSE_LEN"]
    body = code.split("repeat (SHOTS) {", 1)
    if len(body) != 2:
        raise ValueError("HDAWG program lacks 'repeat (SHOTS) { ... }'")
    body = body[1].split("}", 1)[0]
    sequence = tuple(int(k) for k in re.findall(r"executeTableEntry\((\d+)\)", body))
    waits = 0
    for m in _TRIGGER_RE.finditer(body):
        waits += int(m.group(1))
    for name in ("READOUT_LEN", "RESET_LEN"):
        if f"playZero({name})" in body:
            waits += consts[name]
    reset = consts["RESET_LEN"] if "playZero(RESET_LEN)" in body else 0
    return SeqcInfo(shots=consts["SHOTS"], sequence=sequence, slots=slots,
                    samples_per_shot=waits, reset_samples=reset,
                    readout_samples=waits - reset)


def tree_product(u: np.ndarray) -> np.ndarray:
    """``u[..., n-1, :, :] @ ... @ u[..., 0, :, :]`` (time order) by pairwise reduction."""
    while u.shape[-3] > 1:
        if u.shape[-3] % 2:
            eye = np.broadcast_to(np.eye(u.shape[-1], dtype=u.dtype),
                                  u.shape[:-3] + (1,) + u.shape[-2:])
            u = np.concatenate([u, eye], axis=-3)
        u = u[..., 1::2, :, :] @ u[..., 0::2, :, :]
    return u[..., 0, :, :]


def pulse_unitaries(eps: np.ndarray, *, dt_s: float, rabi_rad_s: float, detuning_rad_s: float = 0.0,
                    levels: int = 2, anharmonicity_rad_s: float = 0.0) -> np.ndarray:
    """Propagators of pulses sampled as complex envelopes.

    Args:
        eps: ``(p, n)`` complex envelopes ``I + iQ`` (AWG units) of ``p`` pulses.
        dt_s: sample period.
        rabi_rad_s: Rabi angular frequency per unit amplitude.
        detuning_rad_s: qubit − drive frequency (angular), ``Δ n`` in the Hamiltonian.
        levels: 2 or 3.
        anharmonicity_rad_s: α of the |2⟩ level (angular; negative for a transmon).
    Returns:
        ``(p, levels, levels)`` unitaries.
    """
    eps = np.asarray(eps, dtype=complex)
    if levels == 2:
        # H = hx X + hy Y + hz Z with hx + i hy = (Ω/2) ε and hz = −Δ/2 (so Δ n = Δ|1><1|
        # up to identity); exp(−iH dt) = cos(|h|dt) − i sin(|h|dt) ĥ·σ.
        hxy = 0.5 * rabi_rad_s * eps
        hz = -0.5 * detuning_rad_s
        norm = np.sqrt(np.abs(hxy) ** 2 + hz**2)
        c = np.cos(norm * dt_s)
        s = np.where(norm > 0, np.sin(norm * dt_s) / np.where(norm > 0, norm, 1.0), dt_s)
        u = np.empty(eps.shape + (2, 2), dtype=complex)
        u[..., 0, 0] = c - 1j * s * hz
        u[..., 1, 1] = c + 1j * s * hz
        u[..., 0, 1] = -1j * s * np.conj(hxy)  # -i s (hx - i hy)
        u[..., 1, 0] = -1j * s * hxy
        return tree_product(u)
    if levels != 3:
        raise ValueError(f"levels must be 2 or 3, got {levels}")
    h = np.zeros(eps.shape + (3, 3), dtype=complex)
    drive = 0.5 * rabi_rad_s * eps
    h[..., 1, 0] = drive
    h[..., 0, 1] = np.conj(drive)
    h[..., 2, 1] = math.sqrt(2.0) * drive
    h[..., 1, 2] = math.sqrt(2.0) * np.conj(drive)
    h[..., 1, 1] = detuning_rad_s
    h[..., 2, 2] = 2.0 * detuning_rad_s + anharmonicity_rad_s
    w, v = np.linalg.eigh(h)
    u = (v * np.exp(-1j * w * dt_s)[..., None, :]) @ np.conj(np.swapaxes(v, -1, -2))
    return tree_product(u)


def apply_noise(rho: np.ndarray, *, decay1: float, decay2: float, lam: float) -> np.ndarray:
    """Thermal relaxation (``ρ11·a``, ``ρ01·c``) then depolarizing λ on the {0,1} block.

    ``rho`` is ``(..., d, d)``; for ``d = 3`` the |2⟩ row/column is left as is (a documented
    approximation: leakage is rare and short-lived against T1 for these pulses).
    """
    rho = rho.copy()
    r11 = rho[..., 1, 1].real * decay1
    r00 = rho[..., 0, 0].real + rho[..., 1, 1].real - r11
    r01 = rho[..., 0, 1] * decay2
    keep = 1.0 - lam
    tr = r00 + r11
    r00, r11 = keep * r00 + 0.5 * lam * tr, keep * r11 + 0.5 * lam * tr
    r01 = keep * r01
    rho[..., 0, 0], rho[..., 1, 1] = r00, r11
    rho[..., 0, 1], rho[..., 1, 0] = r01, np.conj(r01)
    return rho


def restless_chain(u_outcome: np.ndarray, u_survive: np.ndarray, *, p0: float, p1: float,
                   survive: float, start_one: bool) -> tuple[np.ndarray, bool]:
    """True outcomes of consecutive restless shots from their uniforms.

    Shot ``n`` starts in |1⟩ iff shot ``n − 1``'s outcome was 1 and ``u_survive[n−1] <
    survive``; its outcome is ``u_outcome[n] < (p1 if it started in |1⟩ else p0)``. Each shot
    maps the start state to the next one (``f_n(0) = o0_n ∧ sv_n``, ``f_n(1) = o1_n ∧ sv_n``);
    the prefix compositions of these maps take ``log2(shots)`` vectorised doubling steps,
    the same result as the shot-by-shot loop.

    Args:
        u_outcome, u_survive: ``(shots,)`` uniforms in [0, 1).
        p0, p1: ``P(1 | start |0⟩)``, ``P(1 | start |1⟩)``.
        survive: probability that an excited qubit is still excited at the next shot.
        start_one: the first shot starts in |1⟩.
    Returns:
        ``(outcomes (shots,) bool, the state the next shot starts in)``.
    """
    o0, o1 = u_outcome < p0, u_outcome < p1
    sv = u_survive < survive
    g0, g1 = o0 & sv, o1 & sv  # state after shot n, from start state 0 / 1 of shot n ...
    k = 1
    while k < len(g0):  # ... then from the start state of shot 0 (prefix composition)
        g0[k:], g1[k:] = (np.where(g0[:-k], g1[k:], g0[k:]),
                          np.where(g1[:-k], g1[k:], g0[k:]))
        k *= 2
    after = g1 if start_one else g0
    start = np.concatenate([[bool(start_one)], after[:-1]])
    return np.where(start, o1, o0), bool(after[-1])


class EmulatorBackend:
    """The emulated QPU backend (``name = "emulator"``).

    Args:
        noise: a :class:`qjax.quantum.noise.NoiseProfile`, a preset name, or ``None``
            (noiseless).
        seed: seed of the shot sampler (numpy ``default_rng``).
        levels: 2 (qubit) or 3 (transmon with the |2⟩ level).
        anharmonicity_hz: α/2π of the transmon (``levels=3``), default −200 MHz.
        detuning_hz: qubit − drive frequency, default 0 (resonant drive).
        rabi_scale: true Rabi rate / calibrated one (1: A_π is right).
        restless: each shot starts from the previous shot's true outcome (relaxed by T1 over
            the gap) instead of |0⟩; ``execute`` then returns the per-shot record
            (``info["record"]``, ``info["previous"]``, ``info["survival"]``).
        model_modulation: CT phases act (the HDAWG's digital modulation on); ``False``
            ignores phase fields, as the instrument would without modulation.
        phase1_offset_deg: sine-generator 1 phase relative to 0 that the IQ mixer expects.
    """

    name = "emulator"

    def __init__(self, *, noise=None, seed: int = 0, levels: int = 2,
                 anharmonicity_hz: float = -200e6, detuning_hz: float = 0.0,
                 rabi_scale: float = 1.0, restless: bool = False,
                 model_modulation: bool = True,
                 phase1_offset_deg: float = ct.PHASE1_OFFSET_DEG):
        if levels not in (2, 3):
            raise ValueError(f"levels must be 2 or 3, got {levels}")
        if isinstance(noise, str):
            from qjax.quantum.noise import NoiseProfile

            noise = NoiseProfile.from_name(noise)
        self.noise = noise
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.levels = levels
        self.anharmonicity_hz = float(anharmonicity_hz)
        self.detuning_hz = float(detuning_hz)
        self.rabi_scale = float(rabi_scale)
        self.restless = bool(restless)
        self.model_modulation = bool(model_modulation)
        self.phase1_offset_deg = float(phase1_offset_deg)
        self.program: Program | None = None
        self._state_one = False  # restless: the qubit's state after the last shot
        self._last_read = 0  # restless: the last recorded outcome

    # ------------------------------------------------------------------------------------------
    def setup(self, program: Program) -> None:
        """Read the program; restart the shot sampler at ``seed`` (each program's counts are
        those of a fresh backend, whatever ran before)."""
        check_pulse_program(program, "the emulator backend")
        info = parse_hdawg_seqc(program.hdawg_seqc)
        if info.shots != program.shots:
            raise ValueError(f"HDAWG program repeats {info.shots} shots, Program says "
                             f"{program.shots}")
        if info.sequence != tuple(program.sequence):
            raise ValueError(f"HDAWG program executes entries {info.sequence}, Program says "
                             f"{tuple(program.sequence)}")
        if set(info.slots) != set(range(program.n_waveform_slots)) or any(
                n != program.waveform_length for n in info.slots.values()):
            raise ValueError(f"HDAWG program declares slots {info.slots}, Program says "
                             f"{program.n_waveform_slots} of {program.waveform_length}")
        cal = program.calibration
        self.info = info
        self.program = program
        self.dt_s = cal.dt_s
        self.rabi_rad_s = 2 * math.pi * cal.rabi_hz_per_unit_amplitude * self.rabi_scale
        self._waveforms = {k: (np.asarray(i, float), np.asarray(q, float))
                           for k, (i, q) in program.waveforms.items()}
        n = self.noise
        if n is None:
            self._channel = None
            self._t1_ns = math.inf
        else:
            t1, t2, tg, lam = (float(np.asarray(getattr(n, f)))
                               for f in ("t1_ns", "t2_ns", "gate_ns", "depolarizing"))
            self._channel = (math.exp(-tg / t1), math.exp(-tg / t2), lam)
            self._t1_ns = t1
            self._e0 = float(np.asarray(n.p1_given_0))
            self._e1 = float(np.asarray(n.p0_given_1))
        self._state_one = False
        self._last_read = 0
        self.rng = np.random.default_rng(self.seed)

    def _envelopes(self, step: StepArtifacts) -> np.ndarray:
        """Interpret the table: ``(p, n)`` complex envelopes of the entries in play order."""
        waves = {**self._waveforms, **step.waveforms}
        entries = {e["index"]: e for e in step.command_table["table"]}
        out = []
        for k in self.program.sequence:
            e = entries[k]
            i, q = waves[e["waveform"]["index"]]
            a0 = e.get("amplitude0", {}).get("value", 1.0)
            a1 = e.get("amplitude1", {}).get("value", 1.0)
            env = a0 * np.asarray(i) + 1j * a1 * np.asarray(q)
            if self.model_modulation and "phase0" in e:
                p0 = e["phase0"]["value"]
                p1 = e.get("phase1", {}).get("value", p0 + self.phase1_offset_deg)
                if abs(ct.wrap_degrees(p1 - p0 - self.phase1_offset_deg)) > 1e-6:
                    raise ValueError(
                        f"entry {k}: phase1 − phase0 = {p1 - p0:.6g}°, the IQ mixer expects "
                        f"{self.phase1_offset_deg:g}° (an IQ-imbalanced table)")
                env = env * np.exp(1j * math.radians(p0))
            out.append(env)
        return np.stack(out)

    def final_states(self, step: StepArtifacts) -> tuple[np.ndarray, np.ndarray, dict]:
        """Density matrices after the pulses (and their noise) from |0⟩ and from |1⟩."""
        u = pulse_unitaries(self._envelopes(step), dt_s=self.dt_s, rabi_rad_s=self.rabi_rad_s,
                            detuning_rad_s=2 * math.pi * self.detuning_hz, levels=self.levels,
                            anharmonicity_rad_s=2 * math.pi * self.anharmonicity_hz)
        d = self.levels
        rho = np.zeros((2, d, d), dtype=complex)
        rho[0, 0, 0] = 1.0
        rho[1, 1, 1] = 1.0
        for k in range(u.shape[0]):
            rho = u[k] @ rho @ np.conj(u[k]).T
            if self._channel is not None:
                a, c, lam = self._channel
                rho = apply_noise(rho, decay1=a, decay2=c, lam=lam)
        leak = float(rho[0, 2, 2].real) if d == 3 else 0.0
        return rho[0], rho[1], {"leakage": leak}

    def _read_one(self, p_true_one):
        if self._channel is None:
            return p_true_one
        return self._e0 * (1.0 - p_true_one) + (1.0 - self._e1) * p_true_one

    def execute(self, step: StepArtifacts) -> ExecResult:
        if self.program is None:
            raise RuntimeError("EmulatorBackend.execute before setup (or after close)")
        t0 = time.perf_counter()
        program = self.program
        check_step(program, step)
        rho0, rho1, info = self.final_states(step)
        p0 = float(np.clip(1.0 - rho0[0, 0].real, 0.0, 1.0))  # |1> or |2>: read as 1
        shots = program.shots
        if not self.restless:
            p_read = self._read_one(p0)
            ones = int(self.rng.binomial(shots, p_read))
        else:
            p1 = float(np.clip(1.0 - rho1[0, 0].real, 0.0, 1.0))
            gap_ns = (self.info.samples_per_shot * self.dt_s) * 1e9
            survive = math.exp(-gap_ns / self._t1_ns) if math.isfinite(self._t1_ns) else 1.0
            u = self.rng.random((shots, 3))
            outcomes, state = restless_chain(u[:, 0], u[:, 1], p0=p0, p1=p1,
                                             survive=survive, start_one=self._state_one)
            self._state_one = state
            if self._channel is None:
                read = outcomes
            else:
                read = np.where(outcomes, u[:, 2] >= self._e1, u[:, 2] < self._e0)
            ones = int(read.sum())
            p_read = float("nan")
            info.update(p_one_from_one=p1, survival=survive, previous=self._last_read,
                        record=read.astype(np.uint8))
            self._last_read = int(read[-1])
        info.update(p_one_true=p0, p_one_read=p_read)
        samples = shots * (sum(program.waveform_length for _ in program.sequence)
                           + self.info.samples_per_shot)
        return ExecResult(ones=ones, shots=shots, compile_s=step.compile_s,
                          upload_bytes=step.upload_bytes, device_s=samples * self.dt_s,
                          execute_s=time.perf_counter() - t0, info=info)

    def close(self) -> None:
        """Forget the program (``setup`` may run again); idempotent."""
        self.program = None


class AnalyticBackend:
    """Reference backend: counts drawn from the analytic model, ``qjax.quantum.prob_one``.

    Not an emulator of the artifacts (it reads only ``step.beta`` and ``step.theta``): it is
    the analytic noisy simulator the tests and ``run --backend analytic`` compare the
    emulated QPU with. Same timings as the emulator (the program's device time). It models
    the paper's PQC only: a program of another circuit is refused at ``setup``.

    Args:
        noise: a :class:`~qjax.quantum.noise.NoiseProfile`, preset name, or ``None``.
        seed: seed of the binomial draws.
    """

    name = "analytic"

    def __init__(self, *, noise=None, seed: int = 0):
        if isinstance(noise, str):
            from qjax.quantum.noise import NoiseProfile

            noise = NoiseProfile.from_name(noise)
        self.noise = noise
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.program: Program | None = None

    def setup(self, program: Program) -> None:
        """Take the program; restart the draws at ``seed`` (as the emulator does)."""
        check_program(program)
        if program.circuit is not None:
            raise ValueError(f"the analytic backend models the paper's PQC "
                             f"(qjax.quantum.prob_one); circuit {program.circuit.name!r} runs "
                             "on --backend emulator (one qubit) or iqm")
        self.program = program
        self.rng = np.random.default_rng(self.seed)

    def execute(self, step: StepArtifacts) -> ExecResult:
        if self.program is None:
            raise RuntimeError("AnalyticBackend.execute before setup")
        from qjax.quantum import prob_one

        t0 = time.perf_counter()
        p = float(np.clip(np.asarray(prob_one(step.beta, step.theta, self.noise)), 0.0, 1.0))
        ones = int(self.rng.binomial(self.program.shots, p))
        return ExecResult(ones=ones, shots=self.program.shots, compile_s=step.compile_s,
                          upload_bytes=step.upload_bytes, device_s=self.program.device_time_s,
                          execute_s=time.perf_counter() - t0, info={"p_one_read": p})

    def close(self) -> None:
        self.program = None
