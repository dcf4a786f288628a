"""The one compatibility shim brax 0.14.2 PPO needs on current jax, and one
that spares it a compilation.

brax 0.14.2 (``brax/training/agents/ppo/train.py``) replicates its training
state onto the local devices with ``jax.device_put_replicated``, which jax
removed (``AttributeError`` on jax 0.10). :func:`install_device_put_replicated`
defines it again from ``jax.device_put`` and a ``NamedSharding``: the result
has a new leading axis of length ``len(devices)``, one slice per device, which
is the layout brax's ``pmap``-ed training epoch and its ``_unpmap`` expect.
Its mesh axis is named like brax's ``pmap`` axis (``"i"``), so that the
sharding equals the one the epoch's own outputs carry: with another name the
first call (on the replicated state) and the second (on the first's outputs)
missed each other's compilation cache, and the epoch compiled twice (23 s and
25 s on the 2-core CPU for the test suite's tiny run).

Nothing happens at import: the training entry point calls
:func:`install_device_put_replicated` explicitly before ``ppo.train``. On a jax
that still has the function it is left untouched. It also calls
:func:`install_committed_evaluator`, which is not needed for correctness: it
keeps brax's evaluation from compiling twice.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["device_put_replicated", "install_device_put_replicated", "install_committed_evaluator",
           "PMAP_AXIS"]

# brax.training.agents.ppo.train._PMAP_AXIS_NAME (brax 0.14.2); a pmap's
# outputs carry a NamedSharding over a mesh axis of its axis name.
PMAP_AXIS = "i"


def device_put_replicated(tree: Any, devices: Sequence[jax.Device]) -> Any:
    """Stack ``len(devices)`` copies of every leaf along a new axis 0, one per device.

    Leaf ``x`` of shape ``s`` becomes a global array of shape ``(n, *s)`` whose
    slice ``i`` lives on ``devices[i]``. Raises ``ValueError`` if ``devices``
    is empty.
    """
    devices = list(devices)
    if not devices:
        raise ValueError("devices must name at least one device")
    sharding = NamedSharding(Mesh(np.array(devices), (PMAP_AXIS,)), PartitionSpec(PMAP_AXIS))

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


def install_committed_evaluator() -> bool:
    """Make brax's evaluation compile once instead of twice; True if installed now.

    ``brax.training.acting.Evaluator`` keeps the state of the previous
    evaluation to donate to the next one. The first such state comes from a
    reset on an uncommitted key, so it is uncommitted; every later one is an
    output computed with the policy parameters, committed to their device.
    ``jax.jit`` compiles separately for the two, so the evaluation unroll (the
    environment's step with its safe ranges, over a whole episode) compiled
    twice: 15 s and 18 s on the 2-core CPU for the test suite's tiny run.
    This wraps ``Evaluator.__init__`` to commit the first state to the first
    local device, where brax's ``_unpmap`` puts the parameters. Nothing else
    changes; installing twice is a no-op.
    """
    from brax.training import acting

    init = acting.Evaluator.__init__
    if getattr(init, "_jaxsafe_committed", False):
        return False

    @functools.wraps(init)
    def committed_init(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self._eval_state_to_donate = jax.device_put(self._eval_state_to_donate,
                                                    jax.local_devices()[0])

    committed_init._jaxsafe_committed = True
    acting.Evaluator.__init__ = committed_init
    return True
