"""``benchmarks.kernels``: self times from nested profiler events, labels from a compiled
program's HLO, and a profiled episode whose loop kernels run once per step of its loop."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import pytest

from benchmarks import kernels


def _profile(*lines):
    """A stand-in for ``jax.profiler.ProfileData``: one plane of threads of
    ``(name, start_ns, duration_ns)`` events."""
    return SimpleNamespace(planes=[SimpleNamespace(name="/host:CPU", lines=[
        SimpleNamespace(name=f"thread {i}", events=[
            SimpleNamespace(name=n, start_ns=s, duration_ns=d) for n, s, d in events])
        for i, events in enumerate(lines)])])


def test_self_time_is_an_event_less_the_events_inside_it():
    # a loop (0-100 ns) running its body kernel twice (10-30, 40-70), then a kernel after it
    # on the same thread; on another thread the executor runs one kernel; an event of
    # another name is neither counted nor subtracted
    profile = _profile(
        [("while.1", 0, 100), ("fusion.2", 10, 20), ("fusion.2", 40, 30),
         ("fusion.3", 100, 5), ("python", 0, 1000)],
        [(kernels.EXECUTOR, 0, 50), ("fusion.3", 5, 40)])
    ns, count = kernels.self_times(profile, ["while.1", "fusion.2", "fusion.3"])
    assert ns == {"while.1": 50, "fusion.2": 50, "fusion.3": 45, kernels.EXECUTOR: 10}
    assert count == {"while.1": 1, "fusion.2": 2, "fusion.3": 2, kernels.EXECUTOR: 1}


def test_labels_name_each_instruction_by_its_source_or_its_shape():
    def f(x, w):
        return jnp.tanh(x @ w).sum(-1)

    x, w = jnp.ones((7, 3)), jnp.ones((7, 3, 5))
    text = jax.jit(jax.vmap(f)).lower(x, w).compile().as_text()
    labels = kernels.kernel_labels(text, 7)
    names = [line.split("=")[0].strip().removeprefix("ROOT ").lstrip("%")
             for line in text.splitlines() if " = " in line and "%" in line.split("=")[0]]
    assert set(names) <= set(labels)  # every instruction of the program has a label
    assert any("tanh" in v for v in labels.values())  # (from its op_name)
    # a label without source metadata writes the batch width as n, so widths match
    assert not any("[7" in v for v in labels.values() if "(" not in v)


def test_line_fit_recovers_the_fixed_part_and_the_cost_per_agent():
    a, b = kernels.line_fit(50, 2.0 + 0.3 * 50, 300, 2.0 + 0.3 * 300)
    assert a == pytest.approx(2.0) and b == pytest.approx(0.3)


def test_kernels_quick_counts_the_loop_kernels_once_per_loop_step(tmp_path):
    out = tmp_path / "kernels.json"
    doc = kernels.main(["--quick", "--widths", "2", "3", "--repeats", "2", "--out", str(out)])
    assert out.is_file() and [r["agents"] for r in doc["rows"]] == [2, 3]
    for row in doc["rows"]:
        assert 0 < row["loop_steps"] <= 25 and row["wall_s"] > 0
        # the body of the episode's loop runs once per step of the loop: its kernels'
        # executions per episode (2 profiled episodes, counted per episode) are the loop's
        # length
        per_step = [k for k in row["kernels"].values()
                    if k["executions"] == row["loop_steps"]]
        assert len(per_step) >= 5
    assert doc["over_narrowest"][0] == 1.0
    text = kernels.markdown_table(doc)
    assert text.count("\n| ") == len(doc["top"]) + 2  # (header, rule, a row per kernel)
