"""Restless measurement: decoding the outcome stream and removing the decoder's bias.

Restless: no reset between shots, so shot ``n`` starts in the state shot ``n − 1`` left. For
any single-qubit unitary ``U``, ``P(1 | start |1⟩) = 1 − P(1 | start |0⟩)``, so XOR-ing each
recorded outcome with the previous recorded one (:func:`decode`) gives bits distributed as
the reset-based outcomes, up to two effects that docs/restless.md derives:

- T1 decay between shots: an excited qubit reaches the next shot in |1⟩ only with the
  survival probability ``s = exp(−gap / T1)`` (:func:`survival`);
- readout assignment errors ``e0 = P(read 1 | 0)``, ``e1 = P(read 0 | 1)``: each one flips two
  decoded bits (its own and the next one's).

Per transition ``n − 1 → n`` of a step (one circuit, ``p = P(1 | start |0⟩)``), with the
recorded bits ``r`` and decoded bits ``d_n = r_n ⊕ r_{n−1}``, the model gives exactly

    E[d_n] = c00 + g² (2 − 1/s) p + (e1 − e0) (E r_{n−1} − e0)
             + ((e1 − e0) + g (1/s − 1)) (E r_n − e0),     g = 1 − e0 − e1, c00 = 2 e0 (1 − e0),

which is linear in ``p`` and in the means of the record: :func:`mitigated_expval` solves it
over the step's ``N − 1`` internal transitions, an estimator of ``⟨Z⟩ = 1 − 2p`` that is
unbiased (exactly, not only for long streams, and whatever state the step started in) under
the model. Its variance diverges as ``s → 1/2`` (``2 − 1/s → 0``); it is refused for
``s <= 1/2``, i.e. reset waits of more than ``T1 ln 2`` minus the readout (≈ 15 µs on VTT Q5),
where the record is close to reset statistics anyway.

:func:`moments` gives the exact mean and variance of each readout's ⟨Z⟩ estimate (raw, XOR,
mitigated) for a step of ``shots`` shots, by forward recursion on the chain of (true,
recorded) outcomes: the ``σ`` the tests compare the emulator with.

Everything here is host numpy: records are ``(shots,)`` arrays of 0/1 in shot order.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = [
    "DECODE_MODES",
    "RestlessModel",
    "check_mitigation",
    "decode",
    "decoded_expval",
    "mitigated_expval",
    "model_from_noise",
    "moments",
    "raw_expval",
    "step_expval",
    "survival",
    "xor_bias",
]

#: ``--restless-decode`` choices: raw outcomes, XOR with the previous recorded outcome, and
#: XOR followed by the unbiased estimator of ⟨Z⟩.
DECODE_MODES = ("none", "xor", "mitigate")


class RestlessModel(NamedTuple):
    """What the restless decoder's bias depends on.

    Attributes:
        survival: ``s``, the probability that a qubit excited at the end of a shot's readout
            is still excited when the next shot starts, ``exp(−gap / T1)``.
        p1_given_0: readout assignment error ``e0 = P(read 1 | true 0)``.
        p0_given_1: readout assignment error ``e1 = P(read 0 | true 1)``.
    """

    survival: float
    p1_given_0: float = 0.0
    p0_given_1: float = 0.0


def survival(gap_s: float, t1_s: float) -> float:
    """``exp(−gap_s / t1_s)``: an excited qubit still excited after ``gap_s`` seconds."""
    if not (gap_s >= 0 and t1_s > 0):
        raise ValueError(f"survival needs gap_s >= 0 and t1_s > 0, got {gap_s}, {t1_s}")
    return math.exp(-gap_s / t1_s) if math.isfinite(t1_s) else 1.0


def model_from_noise(noise, gap_s: float) -> RestlessModel:
    """The model of a :class:`qjax.quantum.noise.NoiseProfile` (or ``None``: noiseless).

    Args:
        noise: the profile whose ``t1_ns``, ``p1_given_0`` and ``p0_given_1`` apply.
        gap_s: time from the end of one shot's pulses to the start of the next shot's
            (readout window + reset wait), seconds.
    """
    if noise is None:
        return RestlessModel(survival=1.0)
    t1_s = float(np.asarray(noise.t1_ns)) * 1e-9
    return RestlessModel(survival=survival(gap_s, t1_s),
                         p1_given_0=float(np.asarray(noise.p1_given_0)),
                         p0_given_1=float(np.asarray(noise.p0_given_1)))


def _bits(record, name: str = "record") -> np.ndarray:
    r = np.asarray(record)
    if r.ndim != 1 or r.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array of 0/1, got shape {r.shape}")
    if not np.all((r == 0) | (r == 1)):
        raise ValueError(f"{name} holds values other than 0 and 1")
    return r.astype(np.int64)


def decode(record, previous: int) -> np.ndarray:
    """``d_n = r_n ⊕ r_{n−1}``, with ``r_0 = previous`` (the last outcome before the step).

    Args:
        record: ``(N,)`` recorded outcomes of one step, shot order.
        previous: the recorded outcome of the shot before the first (0 or 1).
    Returns:
        ``(N,)`` uint8 decoded outcomes.
    """
    r = _bits(record)
    if previous not in (0, 1):
        raise ValueError(f"previous must be 0 or 1, got {previous!r}")
    return (r ^ np.concatenate([[int(previous)], r[:-1]])).astype(np.uint8)


def raw_expval(record) -> float:
    """``1 − 2 · mean(record)``: ⟨Z⟩ read off the raw outcomes."""
    return 1.0 - 2.0 * float(np.mean(_bits(record)))


def decoded_expval(record, previous: int) -> float:
    """``1 − 2 · mean(decode(record, previous))``: the XOR decoder's ⟨Z⟩ (biased)."""
    return 1.0 - 2.0 * float(np.mean(decode(record, previous)))


def _coefficients(model: RestlessModel) -> tuple[float, float, float, float]:
    """``(A, β, γ, k)`` of ``p̂ = k + mean_n [(d_n − β r_{n−1} − γ r_n)] / A``."""
    s, e0, e1 = (float(x) for x in model)
    if not (0.5 < s <= 1.0):
        raise ValueError(f"restless mitigation needs survival in (1/2, 1], got {s:.4g}: the "
                         "estimator's variance diverges at 1/2 (a reset wait this long gives "
                         "nearly reset statistics; use --restless-decode none or xor)")
    if not (0 <= e0 and 0 <= e1 and e0 + e1 < 1):
        raise ValueError(f"readout errors must be >= 0 with e0 + e1 < 1, got {e0}, {e1}")
    g = 1.0 - e0 - e1
    a = g * g * (2.0 - 1.0 / s)
    beta = e1 - e0
    gamma = e1 - e0 + g * (1.0 / s - 1.0)
    k = (-2.0 * e0 * (1.0 - e0) + (beta + gamma) * e0) / a
    return a, beta, gamma, k


def check_mitigation(model: RestlessModel) -> None:
    """Raise ``ValueError`` where :func:`mitigated_expval` cannot apply (``s <= 1/2``, bad
    readout errors), so a run refuses before its first step."""
    _coefficients(model)


def mitigated_expval(record, model: RestlessModel) -> float:
    """The unbiased estimator of ⟨Z⟩ (restless mitigation) from one step's record.

    Uses the step's ``N − 1`` internal transitions (the first shot's start state, left by the
    step before, does not enter: the estimate is unbiased whatever it was). The value is not
    clipped: it may leave [−1, 1] by shot noise.

    Args:
        record: ``(N,)`` recorded outcomes of one step (one circuit), ``N >= 2``.
        model: survival and assignment errors.
    Returns:
        ``1 − 2 p̂``.
    """
    r = _bits(record)
    if r.size < 2:
        raise ValueError("restless mitigation needs at least 2 shots per step")
    a, beta, gamma, k = _coefficients(model)
    prev, cur = r[:-1], r[1:]
    p_hat = k + float(np.mean((prev ^ cur) - beta * prev - gamma * cur)) / a
    return 1.0 - 2.0 * p_hat


def step_expval(record, previous: int, mode: str, model: RestlessModel | None = None) -> float:
    """⟨Z⟩ of one restless step for ``mode`` in :data:`DECODE_MODES`, clipped to [−1, 1].

    The policy's input is ⟨Z⟩, whose range is [−1, 1]; the mitigated estimate is clipped
    there (the only mode that can leave it).
    """
    if mode == "none":
        return raw_expval(record)
    if mode == "xor":
        return decoded_expval(record, previous)
    if mode == "mitigate":
        if model is None:
            raise ValueError("--restless-decode mitigate needs the restless model")
        return float(np.clip(mitigated_expval(record, model), -1.0, 1.0))
    raise ValueError(f"unknown restless decode mode {mode!r}; valid: {', '.join(DECODE_MODES)}")


def xor_bias(p: float, model: RestlessModel) -> float:
    """Stationary bias of the XOR decoder's ⟨Z⟩, ``(1 − 2 E[d]) − (1 − 2p)``.

    Stationary: the step is long enough that ``P(true outcome 1)`` has settled at
    ``q = p / (1 − s (1 − 2p))``.
    """
    s, e0, e1 = (float(x) for x in model)
    g = 1.0 - e0 - e1
    q = p / (1.0 - s * (1.0 - 2.0 * p))
    r_mean = e0 + g * q
    ed = (2 * e0 * (1 - e0) + g * g * (2 - 1 / s) * p + (e1 - e0) * (r_mean - e0)
          + ((e1 - e0) + g * (1 / s - 1)) * (r_mean - e0))
    return -2.0 * (ed - p)


def moments(mode: str, *, p0: float, p1: float, model: RestlessModel, shots: int,
            start=(1.0, 0.0, 0.0, 0.0)) -> tuple[float, float]:
    """Exact mean and variance of one step's ⟨Z⟩ estimate under the restless chain.

    The true outcomes ``m`` form a Markov chain, ``P(m_n = 1 | m_{n−1} = 0) = p0`` and
    ``P(m_n = 1 | m_{n−1} = 1) = s p1 + (1 − s) p0``; each is recorded through the assignment
    errors. The estimate is a sum of functions of consecutive (true, recorded) pairs, whose
    first two moments follow by forward recursion on that 4-state chain (``O(shots)``).

    Args:
        mode: ``"none"``, ``"xor"`` or ``"mitigate"`` (unclipped).
        p0: ``P(1 | start |0⟩)`` of the step's circuit (true outcome, before readout).
        p1: ``P(1 | start |1⟩)`` (``1 − p0`` for a unitary; less with decay in the pulses).
        model: survival and assignment errors.
        shots: shots of the step.
        start: ``(4,)`` distribution of the shot before the step, ``P(m_0, r_0)`` at index
            ``2 m_0 + r_0`` (default: true 0 recorded 0, as after ``setup``).
    Returns:
        ``(mean, variance)`` of the estimate of ⟨Z⟩.
    """
    if mode not in DECODE_MODES:
        raise ValueError(f"unknown mode {mode!r}; valid: {', '.join(DECODE_MODES)}")
    s, e0, e1 = (float(x) for x in model)
    read1 = np.array([e0, 1.0 - e1])  # P(r = 1 | m)
    t1 = np.array([p0, s * p1 + (1 - s) * p0])  # P(m' = 1 | m)
    # K[y, y'] over y = 2m + r
    pm = np.stack([1 - t1, t1], axis=1)  # (m, m')
    pr = np.stack([1 - read1, read1], axis=1)  # (m', r')
    k = np.repeat(pm, 2, axis=0)[:, :, None] * pr[None, :, :]  # (y, m', r')
    k = k.reshape(4, 4)
    r_of = np.array([0, 1, 0, 1])
    prev, cur = np.meshgrid(r_of, r_of, indexing="ij")
    if mode == "none":
        h_first = h_rest = cur / shots
        scale, offset = -2.0, 1.0
    elif mode == "xor":
        h_first = h_rest = (prev ^ cur) / shots
        scale, offset = -2.0, 1.0
    else:
        a, beta, gamma, kk = _coefficients(model)
        if shots < 2:
            raise ValueError("restless mitigation needs at least 2 shots per step")
        h_rest = ((prev ^ cur) - beta * prev - gamma * cur) / (a * (shots - 1))
        h_first = np.zeros((4, 4))
        scale, offset = -2.0, 1.0 - 2.0 * kk
    alpha = np.asarray(start, float)
    m1 = np.zeros(4)
    m2 = np.zeros(4)
    for n in range(1, shots + 1):
        h = h_first if n == 1 else h_rest
        m2 = (m2 @ k) + 2 * ((m1[:, None] * h) * k).sum(0) + ((alpha[:, None] * h * h) * k).sum(0)
        m1 = (m1 @ k) + ((alpha[:, None] * h) * k).sum(0)
        alpha = alpha @ k
    mean_s, var_s = m1.sum(), m2.sum() - m1.sum() ** 2
    return offset + scale * mean_s, scale * scale * var_s


# ---------------------------------------------------------------------------- tables
_DECODE_LABELS = {"none": "restless raw", "xor": "restless XOR",
                  "mitigate": "restless XOR + mitigation"}
DOC_BEGIN = "<!-- restless-table:begin (generated: python -m qjax.hardware.restless) -->"
DOC_END = "<!-- restless-table:end -->"


def config_label(report: dict) -> str:
    """The column name of one ``python -m qjax.hardware.run`` report."""
    if report.get("restless"):
        return _DECODE_LABELS[report.get("restless_decode") or "xor"]
    return f"reset {report['reset_wait_us']:g} µs"


def results(reports: list[dict], backend: str = "emulator") -> dict:
    """One row per (configuration, shot count) from several run reports (their ``rows``).

    A report that is itself such a result (its rows carry ``config``) passes through.
    """
    rows = []
    for rep in reports:
        if rep["rows"] and "config" in rep["rows"][0]:
            rows += [r for r in rep["rows"] if r["backend"] == backend]
            continue
        label = config_label(rep)
        for r in rep["rows"]:
            if r["backend"] != backend:
                continue
            rows.append({"config": label, "backend": backend, "shots": r["shots"],
                         "score_mean": r["score_mean"], "score_std": r["score_std"],
                         "episodes": r["episodes"], "device_it_s": r["device_it_s"],
                         "reset_wait_us": rep["reset_wait_us"], "noise": rep["noise"],
                         "frequency_hz": rep["frequency_hz"],
                         "paper_score": r.get("paper_score")})
    return {"rows": rows}


def score_table(res: dict) -> str:
    """Markdown: score mean ± std per shot count (rows) and configuration (columns)."""
    configs = list(dict.fromkeys(r["config"] for r in res["rows"]))
    shots = sorted({r["shots"] for r in res["rows"]})
    by = {(r["config"], r["shots"]): r for r in res["rows"]}
    lines = ["| shots | " + " | ".join(configs) + " | paper (VTT Q5) |",
             "|---:|" + "---:|" * (len(configs) + 1)]
    for n in shots:
        cells = []
        for c in configs:
            r = by.get((c, n))
            cells.append(f"{r['score_mean']:.1f} ± {r['score_std']:.1f}" if r else "–")
        paper = next((by[(c, n)]["paper_score"] for c in configs if (c, n) in by), None)
        lines.append(f"| {n} | " + " | ".join(cells) + " | "
                     + (f"{paper:.0f}" if paper is not None else "–") + " |")
    eps = sorted({r["episodes"] for r in res["rows"]})
    dev = {c: by[(c, shots[-1])]["device_it_s"] for c in configs if (c, shots[-1]) in by}
    lines.append("")
    lines.append(f"(episodes per cell: {', '.join(map(str, eps))}; device-limited it/s at "
                 f"{shots[-1]} shots: "
                 + ", ".join(f"{c} {v:.1f}" for c, v in dev.items()) + ")")
    return "\n".join(lines)


def bias_table(model: RestlessModel, shots: int, ps=(0.05, 0.2, 0.35, 0.5, 0.65, 0.8, 0.95)
               ) -> str:
    """Markdown: the XOR decoder's bias and each estimate's standard deviation, per ⟨Z⟩."""
    g = 1.0 - model.p1_given_0 - model.p0_given_1
    lines = [(f"| ⟨Z⟩ | reset mean ({shots}, readout errors) | σ reset | raw restless mean | "
              "XOR bias | σ XOR | σ mitigated |"), "|---:|---:|---:|---:|---:|---:|---:|"]
    for p in ps:
        raw, _ = moments("none", p0=p, p1=1 - p, model=model, shots=shots)
        _, v_x = moments("xor", p0=p, p1=1 - p, model=model, shots=shots)
        _, v_m = moments("mitigate", p0=p, p1=1 - p, model=model, shots=shots)
        pr = model.p1_given_0 + g * p
        sd_reset = 2 * math.sqrt(pr * (1 - pr) / shots)
        lines.append(f"| {1 - 2 * p:+.2f} | {1 - 2 * pr:+.3f} | {sd_reset:.3f} | {raw:+.3f} | "
                     f"{xor_bias(p, model):+.3f} | {math.sqrt(v_x):.3f} | "
                     f"{math.sqrt(v_m):.3f} |")
    return "\n".join(lines)


def main(argv=None) -> dict:
    """``python -m qjax.hardware.restless RUN_JSON ... [--json OUT] [--doc FILE]``.

    Gathers the run reports of ``python -m qjax.hardware.run`` (one per configuration) into
    one ``results`` JSON, prints the score table, and with ``--doc`` rewrites the block
    between :data:`DOC_BEGIN` and :data:`DOC_END` of that markdown file.
    """
    import argparse
    import json
    from pathlib import Path

    from qjax.hardware.calibration import Calibration
    from qjax.quantum.noise import NoiseProfile

    p = argparse.ArgumentParser(prog="python -m qjax.hardware.restless",
                                description=main.__doc__.split("\n\n")[0])
    p.add_argument("reports", type=Path, nargs="+",
                   help="hardware_*.json reports of run (or a results JSON this wrote)")
    p.add_argument("--json", type=Path, help="write the gathered results JSON here")
    p.add_argument("--doc", type=Path, help="markdown file whose generated block to rewrite")
    args = p.parse_args(argv)
    try:
        reports = [json.loads(f.read_text()) for f in args.reports]
        res = results(reports)
    except (OSError, ValueError, KeyError, TypeError) as e:
        p.exit(2, f"error: {e}\n")
    if not res["rows"]:
        p.exit(2, "error: the reports hold no emulator rows\n")
    noise = res["rows"][0]["noise"]
    cal = Calibration.vtt_q5()
    model = model_from_noise(NoiseProfile.from_name(noise), cal.readout_duration_us * 1e-6)
    table = score_table(res)
    block = "\n".join([DOC_BEGIN, "", table, "", (f"XOR decoder and estimator spread, noise "
                       f"{noise}, reset wait 0 (s = {model.survival:.4f}), 1024 shots (exact, "
                       "`restless.moments`):"), "", bias_table(model, 1024), "", DOC_END])
    print(block)
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))
    if args.doc:
        text = args.doc.read_text()
        if DOC_BEGIN not in text or DOC_END not in text:
            p.exit(2, f"error: {args.doc} has no generated block ({DOC_BEGIN} ... {DOC_END})\n")
        head, rest = text.split(DOC_BEGIN, 1)
        args.doc.write_text(head + block + rest.split(DOC_END, 1)[1])
    return res


if __name__ == "__main__":
    main()
