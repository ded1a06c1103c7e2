"""A crafted agent checkpoint cannot run code: its config is read as data only."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import pytest
from reliability.conftest import run_module

from qjax.agents import CheckpointError, TrainConfig, load_agent, save_checkpoint
from qjax.agents import checkpoint as ckpt


def _crafted_checkpoint(tmp_path, marker):
    """A valid hybrid agent checkpoint whose config.json names ``subprocess:run`` as its
    noise class, with a manifest that matches (the file passes the integrity check, so only
    reading the config as data stops it)."""
    config = TrainConfig(model="hybrid_exact")
    actor, critic = config.make_models()
    a = actor.init(jax.random.key(0), jnp.zeros(4))
    c = critic.init(jax.random.key(1), jnp.zeros(4))
    out = tmp_path / "shared_run"
    d = save_checkpoint(out, seed=7, config=config, actor_params=a, critic_params=c,
                        solved_episode=-1)
    stored = json.loads((d / "config.json").read_text())
    stored["noise"] = {"class": "subprocess:run",
                       "fields": {"args": f"echo owned > {marker}", "shell": True}}
    (d / "config.json").write_text(json.dumps(stored))
    ckpt._write_manifest(d)
    assert ckpt.verify_manifest(d) is None
    return out


def test_load_agent_refuses_the_crafted_noise_class(tmp_path):
    marker = tmp_path / "FILE"
    out = _crafted_checkpoint(tmp_path, marker)
    with pytest.raises(CheckpointError, match=r"'subprocess:run' is not one of qjax's noise "
                                              r"profiles") as e:
        load_agent(out, 7)
    assert "\n" not in str(e.value)
    assert not marker.exists()


def test_hardware_run_refuses_the_crafted_checkpoint_and_runs_nothing(tmp_path):
    marker = tmp_path / "FILE"
    out = _crafted_checkpoint(tmp_path, marker)
    proc = run_module("qjax.hardware.run", "--checkpoint", out, "--seed", "7", "--episodes",
                      "1", "--shots", "16", "--out", tmp_path / "hw", "--quiet", timeout=600)
    assert proc.returncode != 0
    assert "subprocess:run" in proc.stderr and "not one of qjax's noise profiles" in proc.stderr
    assert not marker.exists()


@pytest.mark.parametrize("noise, message", [
    ({"class": "os:system", "fields": {"command": "true"}}, "not one of qjax's"),
    ({"class": "builtins:eval", "fields": {}}, "not one of qjax's"),
    ({"class": ["qjax.quantum.noise:NoiseProfile"], "fields": {}}, "not one of qjax's"),
    ({"class": "qjax.quantum.noise:NoiseProfile", "fields": {"t1_ns": 1.0}}, "exactly"),
    ({"class": "qjax.quantum.noise:NoiseProfile"}, "noise must be null"),
    ("qjax.quantum.noise:NoiseProfile", "noise must be null"),
])
def test_from_dict_reads_noise_as_data_only(noise, message):
    d = {**TrainConfig(model="hybrid_exact").to_dict(), "noise": noise}
    with pytest.raises(ValueError, match=message):
        TrainConfig.from_dict(d)


def test_noise_fields_must_be_numbers():
    from qjax.quantum.noise import NoiseProfile

    good = TrainConfig(model="hybrid_exact", noise=NoiseProfile.vtt_q5()).to_dict()
    assert TrainConfig.from_dict(json.loads(json.dumps(good))).noise == NoiseProfile.vtt_q5()
    for bad in ("__import__('os')", True, None, float("nan"), [1.0]):
        d = json.loads(json.dumps(good))
        d["noise"]["fields"]["t1_ns"] = bad
        with pytest.raises(ValueError, match="t1_ns must be a number"):
            TrainConfig.from_dict(d)
    d = json.loads(json.dumps(good))
    d["noise"]["fields"]["p1_given_0"] = 2.0  # a number, but not a probability
    with pytest.raises(ValueError, match="p1_given_0"):
        TrainConfig.from_dict(d)
