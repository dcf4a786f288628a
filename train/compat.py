"""The one compatibility shim brax 0.14.2 PPO needs on current jax.

brax 0.14.2 (``brax/training/agents/ppo/train.py``) replicates its training
state onto the local devices with ``jax.device_put_replicated``, which jax
removed (``AttributeError`` on jax 0.10). :func:`install_device_put_replicated`
defines it again from ``jax.device_put`` and a ``NamedSharding``: the result
has a new leading axis of length ``len(devices)``, one slice per device, which
is the layout brax's ``pmap``-ed training epoch and its ``_unpmap`` expect.

Nothing happens at import: the training entry point calls
:func:`install_device_put_replicated` explicitly before ``ppo.train``. On a jax
that still has the function it is left untouched.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["device_put_replicated", "install_device_put_replicated"]

_AXIS = "replica"


def device_put_replicated(tree: Any, devices: Sequence[jax.Device]) -> Any:
    """Stack ``len(devices)`` copies of every leaf along a new axis 0, one per device.

    Leaf ``x`` of shape ``s`` becomes a global array of shape ``(n, *s)`` whose
    slice ``i`` lives on ``devices[i]``. Raises ``ValueError`` if ``devices``
    is empty.
    """
    devices = list(devices)
    if not devices:
        raise ValueError("devices must name at least one device")
    sharding = NamedSharding(Mesh(np.array(devices), (_AXIS,)), PartitionSpec(_AXIS))

    def put(leaf):
        leaf = np.asarray(leaf) if not isinstance(leaf, jax.Array) else leaf
        stacked = jax.numpy.broadcast_to(leaf[None], (len(devices), *leaf.shape))
        return jax.device_put(stacked, sharding)

    return jax.tree_util.tree_map(put, tree)


def install_device_put_replicated() -> bool:
    """Define ``jax.device_put_replicated`` if this jax lacks it; True if installed now."""
    if hasattr(jax, "device_put_replicated"):
        return False
    jax.device_put_replicated = device_put_replicated
    return True
