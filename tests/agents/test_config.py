"""TrainConfig: field validation (through qjax.validate), derived values and the JSON
round trip."""

import json

import pytest

from qjax import validate
from qjax.agents import TrainConfig
from qjax.quantum.noise import NoiseProfile
from qjax.quantum.sampling import MAX_N


@pytest.mark.parametrize("kw, message", [
    ({"episodes": 0}, "episodes"), ({"episodes": -5}, "episodes"),
    ({"episodes": True}, "episodes"), ({"episodes": 2.0}, "episodes"),
    ({"episodes": validate.INT32_MAX + 1}, "2147483647"),
    ({"shots": 0}, "shots"), ({"shots": -1}, "shots"),
    ({"shots": MAX_N + 1}, str(MAX_N)),
    ({"actor_lr": 0.0}, "actor_lr"), ({"critic_lr": float("inf")}, "critic_lr"),
    ({"gamma": 1.5}, "gamma"), ({"gamma": float("nan")}, "gamma"),
    ({"huber_delta": -1.0}, "huber_delta"), ({"frequency_hz": 0.0}, "frequency_hz"),
    ({"solve_window": 0}, "solve_window"), ({"adam_b1": 1.0}, "adam_b1"),
    ({"frequency_hz": 1e9}, "steps per episode"),
    ({"mitigate": 1}, "mitigate"), ({"normalize_returns": 1}, "normalize_returns"),
])
def test_bad_fields_are_refused_naming_the_field_and_limit(kw, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(model="hybrid_ps", **kw)


def test_unknown_model_lists_the_valid_ones():
    with pytest.raises(ValueError, match="valid models"):
        TrainConfig(model="dqn")


def test_derived_values():
    c = TrainConfig(model="hybrid_ps", frequency_hz=100, episode_seconds=2, shots=64)
    assert c.frequency_hz == 100.0 and isinstance(c.frequency_hz, float)
    assert c.max_steps == 200 and c.pqc.shots == 64
    assert TrainConfig(model="hybrid_exact").pqc.shots is None
    assert TrainConfig(model="classical").pqc is None


def test_config_json_round_trip():
    for c in (TrainConfig(model="hybrid_exact", episode_seconds=0.6, episodes=32,
                          solve_window=3),
              TrainConfig(model="hybrid_ps", shots=256, noise=NoiseProfile.vtt_q5(),
                          mitigate=True)):
        d = json.loads(json.dumps(c.to_dict()))
        assert TrainConfig.from_dict(d) == c
    with pytest.raises(ValueError, match="unknown"):
        TrainConfig.from_dict({**TrainConfig(model="classical").to_dict(), "lr": 1.0})
