"""CartPoleParams as a pytree: physical constants and tau are leaves, the episode length is
static, so ``jax.vmap`` over stacked parameters (domain randomisation) runs one program and
each batch member steps exactly as Gymnasium's CartPoleEnv with those constants."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

from qjax import env as qenv


def random_params(rng, n, **static):
    """n parameter sets around CartPole-v1, all at one episode length."""
    return [qenv.CartPoleParams(
        masscart=float(rng.uniform(0.5, 2.0)), masspole=float(rng.uniform(0.05, 0.5)),
        length=float(rng.uniform(0.25, 1.0)), tau=float(rng.uniform(0.01, 0.05)),
        gravity=float(rng.uniform(9.0, 10.5)), force_mag=float(rng.uniform(5.0, 15.0)),
        **static) for _ in range(n)]


def gym_step_with(p, state, action):
    """Gymnasium's CartPoleEnv with p's constants (it stores the derived ones too)."""
    env = CartPoleEnv()
    env.reset(seed=0)
    for name in ("gravity", "masscart", "masspole", "length", "force_mag", "tau",
                 "total_mass", "polemass_length"):
        setattr(env, name, float(getattr(p, name)))
    env.state = np.array(state, dtype=np.float64)
    env.steps_beyond_terminated = None
    _, r, term, _, _ = env.step(int(action))
    return env.state.copy(), r, term


def test_leaves_and_static_fields():
    p = qenv.CartPoleParams(frequency_hz=25.0)
    leaves, treedef = jax.tree.flatten(p)
    # tau, gravity, masscart, masspole, length, force_mag, x_threshold, theta_threshold
    assert len(leaves) == 8 and leaves[0] == pytest.approx(0.04)
    assert jax.tree.unflatten(treedef, leaves) == p
    assert hash(p) == hash(qenv.CartPoleParams(frequency_hz=25.0))  # usable as a static arg
    assert len(jax.tree.leaves(qenv.CartPoleParams.paper_text())) == 9  # + reward band
    keyed = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(p)[0]]
    assert keyed[:3] == [".tau", ".gravity", ".masscart"]


def test_derived_constants_follow_leaves():
    p = qenv.CartPoleParams(frequency_hz=100.0)
    assert p.tau == 0.01 and p.max_steps == 1000
    assert p.replace(frequency_hz=20.0).tau == 0.05  # a new frequency re-derives tau
    assert p.replace(tau=0.02).tau == 0.02 and p.replace(tau=0.02).max_steps == 1000
    s = qenv.stack_params([qenv.CartPoleParams(masspole=0.2, length=0.6),
                           qenv.CartPoleParams(masspole=0.4, length=0.7)])
    np.testing.assert_allclose(s.total_mass, [1.2, 1.4], rtol=1e-6)
    np.testing.assert_allclose(s.polemass_length, [0.12, 0.28], rtol=1e-6)
    assert s.max_steps == 500


@pytest.mark.parametrize("frequency_hz", [50.0, 100.0 / 3])
def test_vmap_over_stacked_params_equals_gymnasium(frequency_hz):
    """One vmapped step over 256 physics (masses, length, gravity, force, tau) equals
    Gymnasium stepping each from the same state, to float64 rounding."""
    rng = np.random.default_rng(int(frequency_hz))
    n = 256
    plist = random_params(rng, n, frequency_hz=frequency_hz)
    states = np.stack([rng.uniform(-2.0, 2.0, n), rng.uniform(-2, 2, n),
                       rng.uniform(-0.2, 0.2, n), rng.uniform(-3, 3, n)], -1)
    actions = rng.integers(0, 2, n)
    with jax.enable_x64(True):
        params = qenv.stack_params(plist)
        assert params.masspole.shape == (n,) and params.masspole.dtype == jnp.float64
        st = qenv.CartPoleState(*(jnp.asarray(states[:, i]) for i in range(4)),
                                time=jnp.zeros(n, jnp.int32))
        keys = jax.random.split(jax.random.key(0), n)
        f = jax.jit(jax.vmap(qenv.step))
        obs, _, rew, term, _, _ = f(keys, st, jnp.asarray(actions, jnp.int32), params)
    ref = [gym_step_with(p, s, a) for p, s, a in zip(plist, states, actions)]
    np.testing.assert_allclose(np.asarray(obs), np.stack([r[0] for r in ref]),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(term), [r[2] for r in ref])
    np.testing.assert_array_equal(np.asarray(rew), [r[1] for r in ref])
    # the physics really differ: the same state and action give different next states
    assert np.std(np.asarray(obs)[:, 3]) > 0.1


def test_domain_randomised_episodes_in_one_program():
    """Whole episodes vmapped over params equal the same episodes run with each parameter
    set closed over as constants (float32, within rounding of a chaotic rollout's start)."""
    rng = np.random.default_rng(3)
    plist = random_params(rng, 8, episode_seconds=0.5)
    params = qenv.stack_params(plist)

    def episode(key, p):
        _, s0 = qenv.reset(key, p)

        def body(s, _):
            obs, s, *_ = qenv.step(key, s, (s.theta > 0).astype(jnp.int32), p)
            return s, obs
        return jax.lax.scan(body, s0, None, length=p.max_steps)[1]

    keys = jax.random.split(jax.random.key(1), 8)
    batched = jax.jit(jax.vmap(episode))(keys, params)
    assert batched.shape == (8, 25, 4)
    for i, p in enumerate(plist):
        one = jax.jit(lambda k, p=p: episode(k, p))(keys[i])
        np.testing.assert_allclose(batched[i], one, rtol=1e-4, atol=1e-5)
    # in_axes given as a tree of the params' own structure works too
    axes = jax.tree.map(lambda _: 0, params)
    again = jax.jit(jax.vmap(episode, in_axes=(0, axes)))(keys, params)
    np.testing.assert_array_equal(again, batched)


def test_bad_params_and_stacks_refused():
    with pytest.raises(ValueError, match="masspole"):
        qenv.CartPoleParams(masspole=np.array([0.1, -0.1]))
    with pytest.raises(ValueError, match="tau"):
        qenv.CartPoleParams(tau=float("nan"))
    with pytest.raises(ValueError, match="length"):
        qenv.CartPoleParams(length="long")
    with pytest.raises(ValueError, match="static field"):
        qenv.stack_params([qenv.CartPoleParams(), qenv.CartPoleParams(frequency_hz=25.0)])
    with pytest.raises(ValueError, match="at least one"):
        qenv.stack_params([])


def _controlled_episode(p, s0, n_steps: int):
    """``n_steps`` steps of a PD controller from ``s0`` (no reset): observations, reward
    and truncation per step, and whether the pole fell."""
    def body(s, _):
        a = (10 * s.theta + 2 * s.theta_dot + 0.1 * s.x + 0.5 * s.x_dot > 0).astype(jnp.int32)
        obs, s, rew, term, trunc, _ = qenv.step(None, s, a, p)
        return s, (obs, rew, term, trunc)
    return jax.lax.scan(body, s0, None, length=n_steps)[1]


def test_step_limit_runs_another_frequencys_episode_in_a_longer_program():
    """A 100 Hz program (buffers of 1000 steps) given tau = 1/25 s and step_limit = 250 as
    arguments steps exactly as the 25 Hz program and as Gymnasium's CartPole-v1 at
    tau = 0.04 s with a 250-step TimeLimit: truncated at step 250, not before or after."""
    import gymnasium as gym

    p25, p100 = qenv.CartPoleParams(frequency_hz=25.0), qenv.CartPoleParams(frequency_hz=100.0)
    _, s0 = qenv.reset(jax.random.key(3), p25)
    one = jax.jit(lambda s: _controlled_episode(p25, s, 300))(s0)
    shared = jax.jit(lambda s, tau, limit: _controlled_episode(
        p100.replace(tau=tau, step_limit=limit), s, 300))(s0, np.float32(0.04), np.int32(250))
    for a, b in zip(one, shared):
        np.testing.assert_array_equal(a, b)
    obs, _, term, trunc = one
    assert not np.asarray(term[:250]).any()  # the controller balances the whole episode
    assert np.flatnonzero(np.asarray(trunc)).tolist()[:1] == [249]
    env = gym.make("CartPole-v1", max_episode_steps=250)
    env.unwrapped.tau = 0.04
    env.reset(seed=0)
    for t in range(250):  # each step from our state (float32 rounding, not chaos, compared)
        o = np.asarray(obs[t - 1] if t else [s0.x, s0.x_dot, s0.theta, s0.theta_dot],
                       np.float64)
        env.unwrapped.state = o
        a = int(10 * o[2] + 2 * o[3] + 0.1 * o[0] + 0.5 * o[1] > 0)
        g_obs, _, g_term, g_trunc, _ = env.step(a)
        np.testing.assert_allclose(np.asarray(obs[t]), g_obs, rtol=1e-5, atol=1e-6)
        assert (g_term, g_trunc) == (False, t == 249)
    assert p100.replace(tau=0.04, step_limit=250).max_return == 250.0
    assert p100.replace(step_limit=250).episode_steps == 250 and p100.episode_steps == 1000


def test_bad_step_limits_refused():
    p = qenv.CartPoleParams(frequency_hz=25.0)
    for bad in (0, 251, 2.5, np.array([10, 300])):
        with pytest.raises(ValueError, match="step_limit"):
            p.replace(step_limit=bad)
    assert len(jax.tree.leaves(p.replace(step_limit=100))) == 9  # a leaf once set
    with pytest.raises(ValueError, match="step limit"):
        qenv.stack_params([p, p.replace(step_limit=100)])
    # stacked limits: each member of one vmapped program truncated at its own
    wide = qenv.CartPoleParams(frequency_hz=100.0, x_threshold=1e9,
                               theta_threshold_radians=1e9)
    both = qenv.stack_params([wide.replace(tau=0.04, step_limit=250),
                              wide.replace(tau=0.01, step_limit=1000)])
    _, s0 = qenv.reset(jax.random.key(0), wide)
    trunc = jax.jit(jax.vmap(lambda p: _controlled_episode(p, s0, 1000)[3]))(both)
    assert [np.flatnonzero(np.asarray(t))[0] for t in trunc] == [249, 999]


def test_steps_alike_traced_says_where_a_passed_in_step_rounds_differently():
    """One step from 20000 random states at each paper frequency, ``tau`` and the step
    limit compiled in against passed in to a 100 Hz program: bit for bit the same exactly
    where :func:`qjax.env.steps_alike_traced` says so (all but 20 Hz, whose step equals
    masspole * length; there the velocities differ in the last bits)."""
    rng = np.random.default_rng(0)
    n = 20000
    s = qenv.CartPoleState(*(jnp.asarray(rng.uniform(-0.2, 0.2, n), jnp.float32)
                             for _ in range(4)), time=jnp.zeros(n, jnp.int32))
    act = jnp.asarray(rng.integers(0, 2, n), jnp.int32)
    wide = qenv.CartPoleParams(frequency_hz=100.0)
    passed = jax.jit(jax.vmap(lambda s, a, tau, limit: qenv.step(
        None, s, a, wide.replace(tau=tau, step_limit=limit))[0], in_axes=(0, 0, None, None)))
    alike = {}
    for f in qenv.PAPER_FREQUENCIES_HZ:
        p = qenv.CartPoleParams(frequency_hz=f)
        own = jax.jit(jax.vmap(lambda s, a, p=p: qenv.step(None, s, a, p)[0]))(s, act)
        got = passed(s, act, np.float32(p.tau), np.int32(p.max_steps))
        np.testing.assert_allclose(got, own, rtol=1e-6, atol=1e-7)
        alike[f] = bool(np.array_equal(got, own))
        assert alike[f] == qenv.steps_alike_traced(p), (f, alike[f])
    assert not alike[20.0] and sum(alike.values()) == 4
