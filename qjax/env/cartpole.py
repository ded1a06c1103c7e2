"""CartPole-v1 in pure ``jax.numpy``, at any control frequency.

Physics, constants and termination are exactly Gymnasium's
``gymnasium/envs/classic_control/cartpole.py`` (itself Barto, Sutton & Anderson 1983):
Euler integration by default, where positions advance with the *old* velocities.
The paper (Ngo, Mehtola et al.) keeps 10 s of simulated time at every control
frequency ``f``: ``tau = 1/f`` and an episode has ``round(10 f)`` steps.

The environment holds no state (gymnax style): ``reset`` and ``step`` are pure functions
of a key, a :class:`CartPoleState` and a :class:`CartPoleParams`, and ``vmap`` over any of
them: ``jax.vmap(step, in_axes=(0, 0, 0, None))`` for a batch of episodes, or
``in_axes=(0, 0, 0, 0)`` with :func:`stack_params` for a batch of physics.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from qjax import validate

__all__ = [
    "PAPER_FREQUENCIES_HZ",
    "CartPoleParams",
    "CartPoleState",
    "check_action",
    "episode_arguments",
    "episode_params",
    "frequency_label",
    "horizon_params",
    "observation",
    "paper_frequency",
    "reset",
    "stack_params",
    "step",
    "steps_alike_traced",
]

#: The control frequencies of the paper's transfer study (Hz). The paper's "33 Hz" is
#: tau = 0.03 s (its text lists tau in {0.05, 0.04, 0.03, 0.02, 0.01}), i.e. f = 100/3 Hz.
PAPER_FREQUENCIES_HZ = (20.0, 25.0, 100.0 / 3.0, 50.0, 100.0)


def paper_frequency(value: float) -> float:
    """Map a frequency as the paper writes it to the one it simulated: 33 -> 100/3 Hz.

    Any other value is returned unchanged (after validation), so CLIs can accept "33".
    """
    v = _finite_positive("frequency_hz", value)
    return 100.0 / 3.0 if v == 33.0 else v


def frequency_label(frequency_hz: float) -> str:
    """Short label as the paper prints it: 100/3 Hz -> "33"."""
    return f"{frequency_hz:.0f}"

_INTEGRATORS = ("euler", "semi-implicit")


def _finite_positive(name: str, value: Any) -> float:
    """A finite number > 0 (:mod:`qjax.validate`); text (a CLI's ``"33"``) and 0-d arrays
    are read as the number they hold."""
    if isinstance(value, str):
        value = validate.parse_float(value, name)
    elif isinstance(value, (np.ndarray, jax.Array)) and np.ndim(value) == 0:
        value = value.item()
    return validate.positive_float(value, name)


#: Fields that fix the program: the episode length (a scan length) and the integrator
#: (a Python branch). They are the pytree's static metadata.
_STATIC_FIELDS = ("frequency_hz", "episode_seconds", "integrator")
#: Fields that are pytree leaves: ``vmap`` over stacked values of these runs one program.
_LEAF_FIELDS = ("tau", "gravity", "masscart", "masspole", "length", "force_mag", "x_threshold",
                "theta_threshold_radians", "reward_band_radians", "step_limit")


def _check_leaf(name: str, value: Any) -> None:
    """Refuse a non-finite or non-positive leaf (scalar or array); traced values pass."""
    if isinstance(value, jax.core.Tracer):
        return
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not (np.all(np.isfinite(v)) and np.all(v > 0.0)):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")


@dataclasses.dataclass(frozen=True)
class CartPoleParams:
    """Physical and episode parameters, a pytree.

    Defaults are Gymnasium CartPole-v1 at 50 Hz with a 10 s episode (500 steps).

    The physical constants and ``tau`` are pytree *leaves*: stack several parameter sets
    (:func:`stack_params`) and ``jax.vmap`` over them, e.g. domain randomisation of the
    masses, the pole length or the time step, in one compiled program. ``frequency_hz``,
    ``episode_seconds`` and ``integrator`` are static metadata, because they fix the
    program: ``max_steps`` (a scan length) and the integration scheme. Constructed with
    Python floats (the default), the parameters are hashable and a closure over them
    compiles to constants, as a static argument would.

    Attributes:
        frequency_hz: control frequency f (static); sets ``max_steps`` and the default tau.
        episode_seconds: simulated time of a full episode (static); ``max_steps = round(T f)``.
        gravity: m/s^2.
        masscart, masspole: kg.
        length: *half* the pole length, m (Gymnasium's convention).
        force_mag: N, applied as +force_mag (action 1) or -force_mag (action 0).
        x_threshold: |x| > x_threshold terminates (m).
        theta_threshold_radians: |theta| > this terminates (12 degrees in CartPole-v1).
        reward_band_radians: if set, reward is 1 only while |theta| < band (paper-text
            variant); ``None`` (default) gives Gymnasium's reward of 1 on every step,
            the terminating step included.
        integrator: ``"euler"`` (Gymnasium's default) or ``"semi-implicit"`` (static).
        tau: integration step per control step (s); ``None`` (default) derives
            ``1 / frequency_hz``. Set it to vary the step at a fixed episode length.
        step_limit: steps after which an episode is truncated, at most ``max_steps``; a
            leaf (it may be traced), ``None`` (default) = ``max_steps``. With ``tau``, it
            runs another frequency's episode (``1/f``, ``round(T f)`` steps) in a program
            compiled for this one's ``max_steps`` (its buffers' length).
    """

    frequency_hz: float = 50.0
    episode_seconds: float = 10.0
    gravity: Any = 9.8
    masscart: Any = 1.0
    masspole: Any = 0.1
    length: Any = 0.5
    force_mag: Any = 10.0
    x_threshold: Any = 2.4
    theta_threshold_radians: Any = 12 * 2 * math.pi / 360
    reward_band_radians: Any = None
    integrator: str = "euler"
    tau: Any = None
    step_limit: Any = None

    def __post_init__(self):
        for name in ("frequency_hz", "episode_seconds"):
            _finite_positive(name, getattr(self, name))
        if self.integrator not in _INTEGRATORS:
            raise ValueError(f"integrator must be one of {_INTEGRATORS}, got {self.integrator!r}")
        if self.max_steps < 1:
            raise ValueError(
                f"episode_seconds * frequency_hz = {self.episode_seconds * self.frequency_hz} "
                "gives an episode of zero steps"
            )
        if self.tau is None:
            object.__setattr__(self, "tau", 1.0 / self.frequency_hz)
        for name in _LEAF_FIELDS:
            if name == "step_limit" or (name == "reward_band_radians"
                                        and self.reward_band_radians is None):
                continue
            _check_leaf(name, getattr(self, name))
        if self.step_limit is not None and not isinstance(self.step_limit, jax.core.Tracer):
            limit = np.asarray(self.step_limit)
            if not (np.issubdtype(limit.dtype, np.integer) and np.all(limit >= 1)
                    and np.all(limit <= self.max_steps)):
                raise ValueError(f"step_limit must be an integer in [1, max_steps = "
                                 f"{self.max_steps}], got {self.step_limit!r}")

    def replace(self, **updates) -> CartPoleParams:
        """A copy with ``updates``; a new ``frequency_hz`` without a ``tau`` re-derives tau."""
        if "frequency_hz" in updates and "tau" not in updates:
            updates["tau"] = None
        return dataclasses.replace(self, **updates)

    # Derived constants: computed, never literals (Python floats, or arrays for leaves).
    @property
    def max_steps(self) -> int:
        """Steps in a full episode: round(episode_seconds * frequency_hz)."""
        return round(self.episode_seconds * self.frequency_hz)

    @property
    def episode_steps(self):
        """Steps of a full episode: ``step_limit``, else ``max_steps``."""
        return self.max_steps if self.step_limit is None else self.step_limit

    @property
    def max_return(self):
        """The best achievable return (one reward per step): ``episode_steps`` (a float;
        an array for an array ``step_limit``)."""
        if self.step_limit is None:
            return float(self.max_steps)
        return jnp.asarray(self.step_limit) * 1.0

    @property
    def total_mass(self):
        """masspole + masscart (kg)."""
        return self.masspole + self.masscart

    @property
    def polemass_length(self):
        """masspole * length (kg m)."""
        return self.masspole * self.length

    @classmethod
    def paper_text(cls, **kwargs) -> CartPoleParams:
        """The variant the paper's §2.1 *text* describes (not CartPole-v1).

        Termination at |theta| > 0.418 rad and reward only while |theta| < 0.2 rad. The
        paper's experiments used CartPole-v1; this exists only to study the difference.
        """
        kwargs.setdefault("theta_threshold_radians", 0.418)
        kwargs.setdefault("reward_band_radians", 0.2)
        return cls(**kwargs)


def _flatten_with_keys(p: CartPoleParams):
    children = [(jax.tree_util.GetAttrKey(n), getattr(p, n)) for n in _LEAF_FIELDS]
    return children, tuple(getattr(p, n) for n in _STATIC_FIELDS)


def _unflatten(aux: tuple, children) -> CartPoleParams:
    # Bypasses __init__: JAX rebuilds params from tracers, batch axes or None placeholders,
    # which are no physical values to validate.
    p = object.__new__(CartPoleParams)
    for name, value in zip(_STATIC_FIELDS, aux):
        object.__setattr__(p, name, value)
    for name, value in zip(_LEAF_FIELDS, children):
        object.__setattr__(p, name, value)
    return p


jax.tree_util.register_pytree_with_keys(
    CartPoleParams, _flatten_with_keys, _unflatten,
    flatten_func=lambda p: ([getattr(p, n) for n in _LEAF_FIELDS],
                            tuple(getattr(p, n) for n in _STATIC_FIELDS)))


def stack_params(params: Sequence[CartPoleParams]) -> CartPoleParams:
    """Stack parameter sets along a new leading axis, for ``jax.vmap`` over parameters.

    Args:
        params: ``n >= 1`` :class:`CartPoleParams` with the same static fields
            (``frequency_hz``, ``episode_seconds``, ``integrator``: one episode length),
            all or none with a ``reward_band_radians`` and all or none with a
            ``step_limit`` (stacked limits: each member truncated at its own).

    Returns:
        One :class:`CartPoleParams` whose leaves have shape ``(n,)``.
    """
    params = list(params)
    if not params:
        raise ValueError("stack_params needs at least one CartPoleParams")
    treedef = jax.tree.structure(params[0])
    for i, p in enumerate(params):
        if not isinstance(p, CartPoleParams):
            raise TypeError(f"params[{i}] is a {type(p).__name__}, not CartPoleParams")
        if jax.tree.structure(p) != treedef:
            raise ValueError(
                f"params[{i}] differs from params[0] in a static field (frequency_hz, "
                "episode_seconds, integrator) or in having a reward band or a step limit; "
                "vmap runs one episode length: vary tau (and step_limit) instead of "
                "frequency_hz")
    return jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *params)


def horizon_params(params: CartPoleParams, horizon: int) -> CartPoleParams:
    """``params``'s physics in the program of episodes of ``horizon`` steps (its
    ``max_steps``): the one program of every frequency and episode length run with that
    horizon, each passing its :func:`episode_arguments`. Refused where ``horizon`` is
    shorter than ``params``'s episode."""
    horizon = validate.positive_int(horizon, "horizon", hi=validate.INT32_MAX)
    if horizon < params.max_steps:
        raise ValueError(f"horizon {horizon} is shorter than the episode "
                         f"({params.max_steps} steps)")
    return params.replace(frequency_hz=float(horizon), episode_seconds=1.0)


def episode_arguments(params: CartPoleParams) -> tuple[np.float32, np.int32]:
    """``(tau, step_limit)`` of ``params``'s episodes, as arguments of a
    :func:`horizon_params` program (:func:`episode_params` there)."""
    return np.float32(params.tau), np.int32(params.max_steps)


def episode_params(params: CartPoleParams, tau, step_limit) -> CartPoleParams:
    """``params`` (a :func:`horizon_params` program's) running the episodes whose
    :func:`episode_arguments` are ``(tau, step_limit)`` (either may be traced)."""
    return params.replace(tau=tau, step_limit=step_limit)


def steps_alike_traced(params: CartPoleParams) -> bool:
    """Whether ``params``'s episodes step bit for bit the same in a program that takes
    ``tau`` and ``step_limit`` as arguments (another frequency's program, ``step_limit``)
    as in one that compiles them in. False only where ``tau`` equals ``masspole * length``
    in float32 (20 Hz for CartPole-v1): compiled in, XLA merges ``tau * thetaacc`` with the
    dynamics' ``polemass_length * thetaacc`` into one multiply, which it then does not
    fuse into the additions after it (XLA's CPU code fuses a multiply and an add into one
    rounding elsewhere), so the two programs round differently."""
    return bool(np.float32(params.tau) != np.float32(params.polemass_length))


#: CartPole-v1 at 50 Hz, 10 s episodes (immutable; the default of ``reset``/``step``).
DEFAULT_PARAMS = CartPoleParams()


@struct.dataclass
class CartPoleState:
    """Dynamic state. Scalars (unbatched); ``vmap`` adds a leading axis.

    Attributes:
        x: cart position (m).  x_dot: cart velocity (m/s).
        theta: pole angle from upright (rad).  theta_dot: angular velocity (rad/s).
        time: steps taken in this episode (int32).
    """

    x: jax.Array
    x_dot: jax.Array
    theta: jax.Array
    theta_dot: jax.Array
    time: jax.Array


def observation(state: CartPoleState) -> jax.Array:
    """``(x, x_dot, theta, theta_dot)``, shape ``(..., 4)``."""
    return jnp.stack([state.x, state.x_dot, state.theta, state.theta_dot], axis=-1)


def _float_dtype():
    return jnp.zeros(()).dtype  # float32, or float64 under jax_enable_x64


def reset(key: jax.Array, params: CartPoleParams = DEFAULT_PARAMS):
    """Uniform(-0.05, 0.05) on all four state variables, as Gymnasium.

    Returns:
        ``(obs, state)`` with ``obs`` of shape ``(4,)``.
    """
    del params  # same reset at every frequency
    init = jax.random.uniform(key, (4,), dtype=_float_dtype(), minval=-0.05, maxval=0.05)
    state = CartPoleState(
        x=init[0], x_dot=init[1], theta=init[2], theta_dot=init[3],
        time=jnp.zeros((), jnp.int32),
    )
    return observation(state), state


def check_action(action) -> None:
    """Eager validator: raise ``ValueError`` unless every action is 0 or 1 (an integer).

    Inside ``jit`` the action cannot be checked without ``checkify``: there, any
    nonzero value pushes right (force +force_mag) and zero pushes left, exactly as
    ``bool(action)`` would. Use :func:`checked_step` to have the check reported.
    """
    a = jnp.asarray(action)
    if not (jnp.issubdtype(a.dtype, jnp.integer) or a.dtype == jnp.bool_):
        raise ValueError(f"action must be an integer in {{0, 1}}, got dtype {a.dtype}")
    if isinstance(a, jax.core.Tracer):
        return
    if bool(jnp.any((a != 0) & (a != 1))):
        raise ValueError(f"action must be 0 or 1, got {action!r}")


def step(key: jax.Array, state: CartPoleState, action: jax.Array,
         params: CartPoleParams = DEFAULT_PARAMS):
    """One control step of duration ``params.tau``.

    Args:
        key: unused (CartPole is deterministic); kept first for the gymnax signature.
        state: current state (unbatched).
        action: scalar int, 0 = push left, 1 = push right.
        params: parameters (leaves may be traced, e.g. under ``vmap``).

    Returns:
        ``(obs, state, reward, terminated, truncated, info)``, the gymnax >= 1.0 shape.
        ``terminated``: the pole fell or the cart left the track (bootstrap with 0).
        ``truncated``: ``episode_steps`` reached without termination (bootstrap with V).
        The state is *not* auto-reset.
    """
    del key
    action = jnp.asarray(action)
    if action.shape != ():
        raise ValueError(f"step takes one unbatched action (shape ()), got shape {action.shape};"
                         " vmap step over a batch")
    if not (jnp.issubdtype(action.dtype, jnp.integer) or action.dtype == jnp.bool_):
        raise ValueError(f"action must be an integer in {{0, 1}}, got dtype {action.dtype}")
    dtype = state.x.dtype
    p = params
    force = jnp.where(action != 0, p.force_mag, -p.force_mag).astype(dtype)
    costheta = jnp.cos(state.theta)
    sintheta = jnp.sin(state.theta)

    # Gymnasium's equations (Florian 2007, "Correct equations for the dynamics of the
    # cart-pole system"), with the same evaluation order.
    temp = (force + p.polemass_length * state.theta_dot**2 * sintheta) / p.total_mass
    thetaacc = (p.gravity * sintheta - costheta * temp) / (
        p.length * (4.0 / 3.0 - p.masspole * costheta**2 / p.total_mass)
    )
    xacc = temp - p.polemass_length * thetaacc * costheta / p.total_mass

    tau = p.tau
    if p.integrator == "euler":
        x = state.x + tau * state.x_dot
        x_dot = state.x_dot + tau * xacc
        theta = state.theta + tau * state.theta_dot
        theta_dot = state.theta_dot + tau * thetaacc
    else:  # semi-implicit: velocities first
        x_dot = state.x_dot + tau * xacc
        x = state.x + tau * x_dot
        theta_dot = state.theta_dot + tau * thetaacc
        theta = state.theta + tau * theta_dot

    time = state.time + 1
    new_state = CartPoleState(x=x.astype(dtype), x_dot=x_dot.astype(dtype),
                              theta=theta.astype(dtype), theta_dot=theta_dot.astype(dtype),
                              time=time)
    terminated = (
        (x < -p.x_threshold) | (x > p.x_threshold)
        | (theta < -p.theta_threshold_radians) | (theta > p.theta_threshold_radians)
    )
    truncated = (time >= p.episode_steps) & ~terminated
    if p.reward_band_radians is None:
        reward = jnp.ones((), dtype)
    else:
        reward = (jnp.abs(theta) < p.reward_band_radians).astype(dtype)
    info = {"discount": 1.0 - terminated.astype(dtype)}
    return observation(new_state), new_state, reward, terminated, truncated, info


def checked_step(key, state, action, params: CartPoleParams = DEFAULT_PARAMS):
    """``step`` with a traced check that the action is 0 or 1 (``jax.experimental.checkify``).

    Returns ``(err, outputs)``; ``err.throw()`` raises if an action was invalid. Works under
    ``jit`` and ``vmap``: ``checkify.checkify(jax.jit(jax.vmap(...)))`` or call it directly.
    """
    from jax.experimental import checkify

    def _f(key, state, action):
        a = jnp.asarray(action)
        checkify.check(jnp.all((a == 0) | (a == 1)), "CartPole action must be 0 or 1, got {a}",
                       a=a)
        return step(key, state, action, params)

    return checkify.checkify(_f)(key, state, action)
