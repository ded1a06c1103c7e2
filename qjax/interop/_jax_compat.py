"""brax 0.14.2's training agents call ``jax.device_put_replicated``, which jax 0.10 removed
from its namespace (the implementation is still ``jax._src.api.device_put_replicated``).
:func:`ensure_device_put_replicated` puts the name back when it is missing, so brax's PPO
runs unchanged on jax 0.10."""

from __future__ import annotations

import jax


def ensure_device_put_replicated() -> None:
    """Give ``jax`` its ``device_put_replicated`` again if this jax lacks it (idempotent)."""
    try:
        jax.device_put_replicated  # noqa: B018
    except AttributeError:
        from jax._src import api

        jax.device_put_replicated = api.device_put_replicated
