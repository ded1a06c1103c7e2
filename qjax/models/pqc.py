"""How a hybrid model evaluates its PQC: exact, N-shot (parameter shift), or N-shot on a
noisy device model."""

from __future__ import annotations

import dataclasses
from typing import Any

from qjax import validate

__all__ = ["PQCConfig"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class PQCConfig:
    """Execution mode of the single-qubit PQC inside :class:`~qjax.models.HybridActor` and
    :class:`~qjax.models.HybridCritic` (static: a different config recompiles).

    Attributes:
        shots: ``None`` for the exact expectation <Z> (autodiff gradients), or a positive
            integer N: each <Z> is an N-shot estimate and ``jax.grad`` gives the N-shot
            parameter-shift gradient (:func:`qjax.quantum.shot_expval`).
        noise: a ``qjax.quantum.noise.NoiseProfile`` (gate noise and readout error), or
            ``None`` for the ideal circuit. Passed through to :func:`qjax.quantum.pqc_expval`.
        mitigate: invert the readout confusion of ``noise`` before forming <Z>.
    """

    shots: int | None = None
    noise: Any = None
    mitigate: bool = False

    def __post_init__(self):
        if self.shots is not None:
            object.__setattr__(self, "shots", validate.positive_int(self.shots, "shots"))
        if self.mitigate and self.noise is None:
            raise ValueError("mitigate=True needs a noise profile")

    @property
    def needs_key(self) -> bool:
        """Whether evaluating the PQC consumes randomness (finite shots)."""
        return self.shots is not None
