"""PureJaxRL's PPO (``purejaxrl/ppo.py``, github.com/luchris429/purejaxrl, Apache-2.0) run
unchanged on qjax's gymnax environment.

PureJaxRL's code is not copied into this repository: set ``PUREJAXRL_DIR`` to a checkout
(the directory holding ``purejaxrl/ppo.py`` and ``purejaxrl/wrappers.py``). The files are
loaded as they are; the only substitution is the environment construction, the
``gymnax.make`` that ``make_train`` calls, which here returns qjax's env (or gymnax's own
CartPole-v1, the reference) behind gymnax's ``LegacyStepAPIWrapper``: ppo.py is written for
gymnax's five-value step, gymnax >= 1.0 returns six. PureJaxRL's wrappers.py imports
navix at the top for an adapter the PPO loop never uses; an empty module stands in for it.
"""

import importlib.util
import os
import pathlib
import sys
import types

import jax
import numpy as np
import pytest

gymnax = pytest.importorskip("gymnax", reason="pip install 'gymnax>=1.0,<2' (qjax's dev extra)")
pytest.importorskip("distrax", reason="PureJaxRL's ppo.py needs distrax: pip install distrax")
from gymnax.wrappers import LegacyStepAPIWrapper

from qjax.env.gymnax import CartPoleEnv

_DIR = pathlib.Path(os.environ.get("PUREJAXRL_DIR", "/nonexistent")) / "purejaxrl"
pytestmark = pytest.mark.skipif(
    not (_DIR / "ppo.py").is_file(),
    reason="set PUREJAXRL_DIR to a checkout of github.com/luchris429/purejaxrl")

CONFIG = {  # ppo.py's own __main__ config, but DEBUG off and TOTAL_TIMESTEPS set per test
    "LR": 2.5e-4, "NUM_ENVS": 4, "NUM_STEPS": 128, "UPDATE_EPOCHS": 4, "NUM_MINIBATCHES": 4,
    "GAMMA": 0.99, "GAE_LAMBDA": 0.95, "CLIP_EPS": 0.2, "ENT_COEF": 0.01, "VF_COEF": 0.5,
    "MAX_GRAD_NORM": 0.5, "ACTIVATION": "tanh", "ENV_NAME": "CartPole-v1", "ANNEAL_LR": True,
    "DEBUG": False,
}


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def ppo():
    saved = {k: sys.modules.get(k) for k in ("navix", "wrappers")}
    sys.modules.setdefault("navix", types.ModuleType("navix"))
    _load("wrappers", _DIR / "wrappers.py")  # ppo.py: `from wrappers import LogWrapper, ...`
    module = _load("purejaxrl_ppo", _DIR / "ppo.py")
    yield module
    for k, v in saved.items():
        if v is None:
            sys.modules.pop(k, None)
        else:
            sys.modules[k] = v


def _train(ppo, env, total_timesteps, seed=30):
    """ppo.make_train with ``gymnax.make`` answering ``env``; the episode returns
    (updates, steps, envs) and the done mask."""
    ppo.gymnax = types.SimpleNamespace(
        make=lambda name: (LegacyStepAPIWrapper(env), env.default_params))
    config = dict(CONFIG, TOTAL_TIMESTEPS=total_timesteps)
    out = jax.jit(ppo.make_train(config))(jax.random.PRNGKey(seed))
    m = out["metrics"]
    return np.asarray(m["returned_episode_returns"]), np.asarray(m["returned_episode"])


def test_purejaxrl_ppo_on_qjax_equals_gymnax_cartpole(ppo):
    """Ten PPO updates (5120 steps, ~100 auto-resets) on qjax's env give exactly the
    episode returns of the same run on gymnax's CartPole-v1."""
    ours, done = _train(ppo, CartPoleEnv(), 10 * 512)
    ref, ref_done = _train(ppo, gymnax.make("CartPole-v1")[0], 10 * 512)
    assert ours.shape == (10, 128, 4) and done.sum() > 50
    np.testing.assert_array_equal(done, ref_done)
    np.testing.assert_array_equal(ours, ref)


@pytest.mark.slow
def test_purejaxrl_ppo_learns_qjax_cartpole_at_33hz(ppo):
    """At 100/3 Hz (333-step episodes) 50k steps of PureJaxRL's PPO lift the episode
    return from ~20 (random pushes) to over 100 in the last ten updates."""
    returns, done = _train(ppo, CartPoleEnv(frequency_hz=100.0 / 3), 50_000)
    first = returns[:5][done[:5]].mean()
    last = returns[-10:][done[-10:]].mean()
    assert first < 40 and last > 100, (first, last)
