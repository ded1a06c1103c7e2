"""Where one training episode's time goes, kernel by kernel, at several batch widths.

    python -m benchmarks.kernels [--quick] [--model hybrid_exact] [--widths 50 150 300]
                                 [--warm 60] [--top 15] [--table JSON]

``max(widths)`` agents of the study's config (seeds 0, 1, ...) are trained ``--warm``
episodes as one batch (their episodes then run from a few steps to the cap). For the
first ``n`` of them, at each width, one episode (``Trainer.episode``, every output of it
returned) is compiled ahead of time; the widths' episodes are timed in ``--repeats``
interleaved rounds (the best of each), then each is run ``--repeats`` times under JAX's
profiler. Each XLA kernel's self time (its thunk's time less that of the kernels it
runs, e.g. a loop's body) is summed per episode and labelled from the compiled program's
HLO (its ``op_name`` metadata, else its opcode and shape); the thunk executor's own time
is a row of its own.

The peer is the narrowest width, in the same process: each width's episode time per step
of its loop against the narrowest's, and the straight line ``a + b * width`` through the
narrowest and the widest width's time per loop step: ``a`` the part that does not grow
with the batch (fixed cost per kernel and loop step), ``b`` the cost per agent; each
kernel's slope ``b`` too (under the profiler, which adds a cost to every kernel it
records). A batch of ``k`` times the agents costs little more than one only as far as
``a`` dominates.
"""

from __future__ import annotations

import collections
import glob
import json
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from benchmarks._common import base_parser, write_json
from qjax.models import MODEL_NAMES

DEFAULT_WIDTHS = (50, 150, 300)
WARM_EPISODES = 60
STUDY_EPISODES = 1500  # (the study's; an episode's program does not depend on it)

#: The profiler's event of a program's thunk executor: its self time is the executor's own
#: work between kernels and its waits for kernels it runs on other threads.
EXECUTOR = "ThunkExecutor::Execute"
EXECUTOR_LABEL = "thunk executor (its own time and waits)"

_INSTRUCTION = re.compile(r"^\s*(?:ROOT )?%([\w.\-]+) = (\(.*?\)|\S+?) ([\w\-]+)\(")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_LAYOUT = re.compile(r"\{[^}]*\}")


def kernel_labels(hlo_text: str, width: int) -> dict[str, str]:
    """``{instruction name: label}`` for every instruction of a compiled program's HLO text
    (``compiled.as_text()``) of a batch of ``width`` agents: its ``op_name`` metadata
    without the ``jit(...)`` and ``vmap(...)`` wrappers, else its opcode and result shape
    with a leading ``width`` written ``n`` (so that the labels of two widths match)."""
    labels = {}
    for line in hlo_text.splitlines():
        m = _INSTRUCTION.match(line)
        if m is None:
            continue
        name, shape, opcode = m.groups()
        op = _OP_NAME.search(line)
        if op is None:
            shape = _LAYOUT.sub("", re.sub(rf"\[{width}([,\]])", r"[n\1", shape))
            labels[name] = f"{opcode} {shape}"
            continue
        parts = [p for p in op.group(1).split("/")
                 if p and not re.fullmatch(r"(jit|vmap)\(.*\)", p)]
        labels[name] = f"{'/'.join(parts[-4:]) or op.group(1)} ({opcode})"
    return labels


def self_times(profile, names) -> tuple[dict[str, int], dict[str, int]]:
    """Self time (ns) and executions of each event named in ``names`` (and of
    :data:`EXECUTOR`) in a :class:`jax.profiler.ProfileData`: on each thread, an event's
    duration less that of the events that start and end inside it."""
    keep = set(names) | {EXECUTOR}
    ns, count = collections.Counter(), collections.Counter()
    for plane in profile.planes:
        for line in plane.lines:
            events = sorted(((e.start_ns, e.duration_ns, e.name) for e in line.events
                             if e.name in keep), key=lambda e: (e[0], -e[1]))
            stack: list[tuple[float, float, str]] = []
            for start, dur, name in events:
                while stack and stack[-1][0] + stack[-1][1] <= start:
                    stack.pop()
                if stack:
                    ns[stack[-1][2]] -= dur
                ns[name] += dur
                count[name] += 1
                stack.append((start, dur, name))
    return dict(ns), dict(count)


def profile_calls(fn, repeats: int):
    """Run ``fn()`` (which blocks until its result is ready) ``repeats`` times under JAX's
    profiler; the trace as :class:`jax.profiler.ProfileData`."""
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            for _ in range(repeats):
                fn()
        (path,) = glob.glob(os.path.join(d, "**", "*.xplane.pb"), recursive=True)
        return jax.profiler.ProfileData.from_file(path)


class Episode:
    """One episode of a batch, compiled ahead of time (``Trainer.episode``), with its HLO
    labels (:func:`kernel_labels`) and its loop's length (the batch's longest episode)."""

    def __init__(self, trainer, states):
        self.agents = jax.tree.leaves(states)[0].shape[0]
        self.compiled = trainer.episode.lower(states).compile()
        self.labels = kernel_labels(self.compiled.as_text(), self.agents)
        self.states = states
        _, metrics = self()  # (warm-up)
        self.loop_steps = int(np.max(np.asarray(metrics.length)))

    def __call__(self):
        return jax.block_until_ready(self.compiled(self.states))


def interleaved_best(calls, repeats: int) -> list[dict]:
    """Seconds per call of each of ``calls`` timed one call at a time in ``repeats`` rounds
    (every call once a round, so a swing of the machine's speed hits them all): the best
    and the median of each one's rounds."""
    samples = [[] for _ in calls]
    for _ in range(repeats):
        for fn, out in zip(calls, samples):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    return [{"best_s": min(x), "median_s": statistics.median(x)} for x in samples]


def kernel_times(episode: Episode, repeats: int) -> dict:
    """Every kernel's self time (us) and executions per episode of ``episode`` under the
    profiler, by label, and the profiled episode's total."""
    ns, count = self_times(profile_calls(episode, repeats), episode.labels)
    kernels: dict[str, dict] = {}
    for name, t in ns.items():
        label = EXECUTOR_LABEL if name == EXECUTOR else episode.labels[name]
        k = kernels.setdefault(label, {"us": 0.0, "executions": 0.0})
        k["us"] += t / repeats / 1e3
        k["executions"] += count[name] / repeats
    return {"profiled_s": sum(ns.values()) / repeats / 1e9, "kernels": kernels}


def line_fit(w0: int, t0: float, w1: int, t1: float) -> tuple[float, float]:
    """``(a, b)`` of the line ``a + b * w`` through ``(w0, t0)`` and ``(w1, t1)``."""
    b = (t1 - t0) / (w1 - w0)
    return t0 - b * w0, b


def main(argv=None) -> dict:
    p = base_parser("kernels", __doc__.splitlines()[0])
    p.add_argument("--model", default="hybrid_exact", choices=MODEL_NAMES)
    p.add_argument("--widths", type=int, nargs="+", default=list(DEFAULT_WIDTHS))
    p.add_argument("--warm", type=int, default=WARM_EPISODES,
                   help="episodes trained before the profiled one (default %(default)s)")
    p.add_argument("--top", type=int, default=15, help="kernels listed (default %(default)s)")
    p.add_argument("--table", type=Path, default=None,
                   help="print the README table of a kernels.json written earlier, and stop")
    args = p.parse_args(argv)
    if args.table is not None:
        payload = json.loads(args.table.read_text())
        if payload.get("benchmark") != "kernels":
            p.error(f"{args.table} is not the JSON of python -m benchmarks.kernels")
        print(markdown_table(payload))
        return payload
    widths = sorted(set(args.widths))
    if len(widths) < 2 or widths[0] < 2:
        p.error(f"--widths needs two or more widths of at least 2 agents, got {args.widths}")
    if args.warm < 0:
        p.error(f"--warm must be >= 0, got {args.warm}")
    from benchmarks.floor import study_config
    from qjax.agents import init_batch, make_train

    config = study_config(args.model, STUDY_EPISODES)
    if args.quick:
        config = config.replace(episode_seconds=0.5)
        args.warm = min(args.warm, 2)
    repeats = args.repeats or (1 if args.quick else 5)
    trainer = make_train(config)
    states = init_batch([config] * widths[-1], list(range(widths[-1])))
    for _ in range(args.warm):
        states, _ = trainer.episode(states)
    episodes = [Episode(trainer, jax.tree.map(lambda x, n=n: x[:n], states))
                for n in widths]
    times = interleaved_best(episodes, repeats)
    profile_calls(episodes[0], 1)  # (the profiler's first session in a process costs more)
    rows = []
    for ep, t in zip(episodes, times):
        row = {"agents": ep.agents, "loop_steps": ep.loop_steps, "wall_s": t["best_s"],
               "wall_median_s": t["median_s"], **kernel_times(ep, repeats)}
        rows.append(row)
        print(f"[kernels] {ep.agents} agents: episode {row['wall_s'] * 1e3:.2f} ms (best of "
              f"{repeats}; {row['wall_s'] / row['loop_steps'] * 1e6:.1f} us per loop step, "
              f"{row['loop_steps']} steps), under the profiler "
              f"{row['profiled_s'] * 1e3:.2f} ms", flush=True)
    payload = {"benchmark": "kernels", "quick": args.quick, "model": args.model,
               "warm_episodes": args.warm, "repeats": repeats, "rows": rows,
               **summary(rows, args.top)}
    print("\n" + markdown_table(payload), flush=True)
    write_json(args.out, payload)
    return payload


def summary(rows: list[dict], top: int) -> dict:
    """The line fit of the episode's time per loop step (unprofiled) through the narrowest
    and the widest width, each row's time against the narrowest's, and the ``top`` kernels
    at the widest width with their time per loop step at every width and their slope."""
    first, last = rows[0], rows[-1]

    def per_step_us(row, label=None):
        if label is None:
            return row["wall_s"] / row["loop_steps"] * 1e6
        k = row["kernels"].get(label)
        return None if k is None else k["us"] / row["loop_steps"]

    a, b = line_fit(first["agents"], per_step_us(first), last["agents"], per_step_us(last))
    slopes = {k: line_fit(first["agents"], per_step_us(first, k), last["agents"],
                          per_step_us(last, k))[1]
              for k in last["kernels"] if k in first["kernels"]}
    labels = sorted(last["kernels"], key=lambda k: -last["kernels"][k]["us"])
    return {
        "over_narrowest": [per_step_us(r) / per_step_us(first) for r in rows],
        "fit": {"fixed_us_per_loop_step": a, "us_per_agent_per_loop_step": b,
                "fixed_share_at_narrowest": a / per_step_us(first),
                "profiled_us_per_agent_per_loop_step": sum(slopes.values())},
        "top": [{"label": k, "us_per_loop_step": [per_step_us(r, k) for r in rows],
                 "executions_per_episode": last["kernels"][k]["executions"],
                 "us_per_agent": slopes.get(k)} for k in labels[:top]]}


def markdown_table(payload: dict) -> str:
    """The run's summary line and its kernel table (README markdown)."""
    rows, fit = payload["rows"], payload["fit"]
    first, last = rows[0], rows[-1]
    per_step = ", ".join(
        f"{r['agents']} agents {r['wall_s'] / r['loop_steps'] * 1e6:.1f} us"
        + ("" if r is first else f" ({x:.2f}x)")
        for r, x in zip(rows, payload["over_narrowest"]))
    lines = [
        (f"`{payload['model']}`, one episode after {payload['warm_episodes']} (the best of "
        f"{payload['repeats']} interleaved timings) per step of its loop: {per_step}. The "
        f"line through {first['agents']} and {last['agents']} agents: "
        f"**{fit['fixed_us_per_loop_step']:.2f} us + "
        f"{fit['us_per_agent_per_loop_step'] * 1e3:.0f} ns per agent**, so the part that "
        f"does not grow with the batch is {fit['fixed_share_at_narrowest']:.0%} of the "
        f"{first['agents']}-agent episode (the profiled kernels' slopes add up to "
        f"{fit['profiled_us_per_agent_per_loop_step'] * 1e3:.0f} ns per agent)."), "",
        (f"The {len(payload['top'])} kernels that take the most at {last['agents']} agents, "
        "us per loop step under the profiler (which adds a cost to every kernel it "
        "records; the episode took "
        + ", ".join(f"{r['profiled_s'] * 1e3:.1f} ms at {r['agents']}" for r in rows)
        + " under it), and each one's slope:"), "",
        "| kernel | executions per episode | "
        + " | ".join(f"{r['agents']} agents" for r in rows) + " | ns per agent |",
        "| --- | ---: |" + " ---: |" * (len(rows) + 1)]
    for t in payload["top"]:
        cells = " | ".join("-" if v is None else f"{v:.2f}" for v in t["us_per_loop_step"])
        slope = "-" if t["us_per_agent"] is None else f"{t['us_per_agent'] * 1e3:.1f}"
        lines.append(f"| {t['label']} | {t['executions_per_episode']:.0f} | {cells} | "
                     f"{slope} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main(sys.argv[1:])
