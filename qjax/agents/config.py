"""The frozen, JSON-serialisable configuration of one ensemble training run."""

from __future__ import annotations

import dataclasses
from typing import Any

from qjax import validate
from qjax.env import CartPoleParams
from qjax.models import MODEL_NAMES, PQCConfig, make_models
from qjax.models.ansatz import parse_spec
from qjax.quantum.sampling import MAX_N

__all__ = ["TrainConfig"]


def _noise_classes() -> dict[str, type]:
    """The noise profiles a stored config may name: qjax's own, by their stored names.

    A config is data a colleague shares; its ``"class"`` string is looked up here and never
    imported, so a crafted file cannot make loading it run code.
    """
    from qjax.quantum.noise import NoiseProfile

    return {"qjax.quantum.noise:NoiseProfile": NoiseProfile}


def _noise_to_json(noise: Any) -> Any:
    if noise is None:
        return None
    cls = type(noise)
    name = f"{cls.__module__}:{cls.__qualname__}"
    if _noise_classes().get(name) is not cls:
        raise ValueError(f"cannot serialise noise profile of type {cls.__name__}; "
                         f"known: {', '.join(_noise_classes())}")
    return {"class": name, "fields": _jsonable(noise.to_dict())}


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "tolist"):
        return x.tolist()
    return x


def _noise_from_json(d: Any) -> Any:
    """Rebuild a stored noise profile as data: a known class, exactly its fields, numbers."""
    if d is None:
        return None
    if not isinstance(d, dict) or set(d) != {"class", "fields"}:
        raise ValueError("noise must be null or {\"class\": ..., \"fields\": {...}}, got "
                         f"{str(d)[:80]}")
    classes = _noise_classes()
    cls = classes.get(d["class"]) if isinstance(d["class"], str) else None
    if cls is None:
        raise ValueError(f"noise class {str(d['class'])[:80]!r} is not one of qjax's noise "
                         f"profiles ({', '.join(classes)}); refusing to load it")
    fields = d["fields"]
    want = {f.name for f in dataclasses.fields(cls)}
    if not isinstance(fields, dict) or set(fields) != want:
        got = sorted(fields) if isinstance(fields, dict) else type(fields).__name__
        raise ValueError(f"noise fields must be exactly {sorted(want)}, got {got}")
    values = {}
    for k, v in fields.items():
        # T1 and T2 may be infinite (no relaxation); the profile checks the physics
        values[k] = validate.number(v, f"noise field {k}", allow_inf=True)
    return cls(**values)


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Everything that defines a training run except the seeds.

    Attributes:
        model: one of ``qjax.models.MODEL_NAMES``.
        frequency_hz: control frequency f (Hz); the integration step is 1/f s.
        episode_seconds: simulated time of a full episode; ``max_steps = round(T f)``.
        episodes: episode cap E (the paper: 1500).
        shots: shots per circuit execution of ``hybrid_ps`` (ignored by the other models).
        actor_lr, critic_lr: Adam learning rates of the two separate optimizers (default
            0.05, the paper's transfer study and our tuned hybrid value).
        gamma: discount in [0, 1].
        huber_delta: δ of the critic's Huber loss (> 0).
        normalize_returns: standardise the returns R over each episode's valid steps before
            forming advantages and critic targets (the PyTorch/Keras actor-critic examples).
        adam_b1, adam_b2: Adam moment decays (the paper: 0.9, 0.999).
        solve_window: solved at the first episode whose last ``solve_window`` episodes all
            reached the maximum return 10 f.
        noise: optional device-noise profile (``qjax.quantum.noise.NoiseProfile``) for the
            hybrid PQC during training; ``None`` = ideal circuit.
        mitigate: invert the readout confusion of ``noise`` (needs ``noise``).
        block_steps: time steps per update block (the rollout draws a block's random
            numbers in one call; the update sums its losses block by block). A static
            field: it changes the random streams, so results depend on it.
        max_grad_norm: clip each network's gradient to this global L2 norm before Adam
            (``optax.clip_by_global_norm``); ``None`` (default) = no clipping.
        entropy_coef: weight β of the entropy bonus, ``L_actor - β mean_k H(π(.|s_k))``;
            0 (default) = none.
        ansatz: the hybrid models' circuit, a name of ``qjax.models.ANSATZ_NAMES``, or
            ``"NAME:N"`` for N qubits (:func:`qjax.models.ansatz.parse_spec`)
            (``"paper"``: the paper's circuit; ``"paper"`` only for the classical model).
    """

    model: str
    frequency_hz: float = 50.0
    episode_seconds: float = 10.0
    episodes: int = 1500
    shots: int = 1024
    actor_lr: float = 0.05
    critic_lr: float = 0.05
    gamma: float = 0.99
    huber_delta: float = 1.0
    normalize_returns: bool = False
    adam_b1: float = 0.9
    adam_b2: float = 0.999
    solve_window: int = 100
    noise: Any = None
    mitigate: bool = False
    block_steps: int = 50
    max_grad_norm: float | None = None
    entropy_coef: float = 0.0
    ansatz: str = "paper"

    def __post_init__(self):
        if self.model not in MODEL_NAMES:
            raise ValueError(f"unknown model {self.model!r}; valid models: "
                             f"{', '.join(MODEL_NAMES)}")
        for name in ("episodes", "solve_window", "block_steps"):
            object.__setattr__(self, name, validate.positive_int(getattr(self, name), name,
                                                                 hi=validate.INT32_MAX))
        object.__setattr__(self, "shots", validate.positive_int(self.shots, "shots",
                                                                hi=MAX_N))
        for name in ("frequency_hz", "episode_seconds", "actor_lr", "critic_lr", "huber_delta"):
            object.__setattr__(self, name, validate.positive_float(getattr(self, name), name))
        object.__setattr__(self, "gamma", validate.in_range(self.gamma, "gamma", 0.0, 1.0))
        for name in ("adam_b1", "adam_b2"):
            object.__setattr__(self, name, validate.in_range(getattr(self, name), name, 0.0,
                                                             1.0, hi_open=True))
        if self.max_grad_norm is not None:
            object.__setattr__(self, "max_grad_norm",
                               validate.positive_float(self.max_grad_norm, "max_grad_norm"))
        object.__setattr__(self, "entropy_coef",
                           validate.number(self.entropy_coef, "entropy_coef", lo=0.0))
        validate.boolean(self.normalize_returns, "normalize_returns")
        validate.boolean(self.mitigate, "mitigate")
        if self.mitigate and self.noise is None:
            raise ValueError("mitigate=True needs a noise profile")
        if self.model == "classical" and self.noise is not None:
            raise ValueError("the classical model has no PQC: noise must be None")
        if self.model == "classical" and self.ansatz != "paper":
            raise ValueError(f"ansatz {self.ansatz!r}: valid ansätze for classical are paper")
        parse_spec(self.ansatz)  # a preset name, optionally NAME:N qubits
        # validates frequency and episode length; the step counter is int32
        validate.integer(self.env_params.max_steps,
                         "steps per episode (round(episode_seconds * frequency_hz))", lo=1,
                         hi=validate.INT32_MAX)

    # ------------------------------------------------------------------ derived
    @property
    def env_params(self) -> CartPoleParams:
        """CartPole-v1 at this config's frequency and episode length."""
        return CartPoleParams(frequency_hz=self.frequency_hz,
                              episode_seconds=self.episode_seconds)

    @property
    def max_steps(self) -> int:
        return self.env_params.max_steps

    @property
    def pqc(self) -> PQCConfig | None:
        """The PQC mode of this config's model (``None`` for the classical model)."""
        if self.model == "classical":
            return None
        shots = self.shots if self.model == "hybrid_ps" else None
        return PQCConfig(shots=shots, noise=self.noise, mitigate=self.mitigate)

    def make_models(self):
        """``(actor, critic)`` flax modules of this config."""
        return make_models(self.model, pqc=self.pqc, ansatz=self.ansatz)

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        """A JSON-able dict; :meth:`from_dict` inverts it."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["noise"] = _noise_to_json(self.noise)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown TrainConfig fields: {sorted(unknown)}")
        d["noise"] = _noise_from_json(d.get("noise"))
        return cls(**d)

    def replace(self, **changes) -> TrainConfig:
        return dataclasses.replace(self, **changes)
