"""CartPole-v1 dynamics (pure, jittable, vmappable) and the paper's features."""

from qjax.env.cartpole import (
    PAPER_FREQUENCIES_HZ,
    CartPoleParams,
    CartPoleState,
    check_action,
    checked_step,
    episode_arguments,
    episode_params,
    frequency_label,
    horizon_params,
    observation,
    paper_frequency,
    reset,
    stack_params,
    step,
    steps_alike_traced,
)
from qjax.env.features import encode_beta, reduced_state

__all__ = [
    "PAPER_FREQUENCIES_HZ",
    "CartPoleParams",
    "CartPoleState",
    "check_action",
    "checked_step",
    "encode_beta",
    "episode_arguments",
    "episode_params",
    "frequency_label",
    "horizon_params",
    "observation",
    "paper_frequency",
    "reduced_state",
    "reset",
    "stack_params",
    "step",
    "steps_alike_traced",
]
