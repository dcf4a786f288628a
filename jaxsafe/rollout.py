"""Roll a joint trajectory forward through the safe range with ``lax.scan``."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxsafe.kinematics import step_compensated
from jaxsafe.limits import JointLimits
from jaxsafe.ranges import action_to_acceleration, safe_acceleration_range_with_status

__all__ = ["Trajectory", "rollout"]


class Trajectory(NamedTuple):
    """A rollout of ``num_steps`` decision steps.

    ``pos``, ``vel``, ``acc``: ``(num_steps + 1, ...)``, the state at every
    decision step, the initial one first. ``acc_lo``, ``acc_hi``, ``action``,
    ``status``: ``(num_steps, ...)``, the safe range computed at each step, the
    action taken and the range's status.
    """

    pos: jnp.ndarray
    vel: jnp.ndarray
    acc: jnp.ndarray
    acc_lo: jnp.ndarray
    acc_hi: jnp.ndarray
    action: jnp.ndarray
    status: jnp.ndarray


Policy = Callable[[jax.Array, jnp.ndarray, jnp.ndarray, jnp.ndarray], jnp.ndarray]
RangeFn = Callable[..., tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]]


def rollout(limits: JointLimits, dt, pos, vel, acc, actions=None, *,
            policy: Policy | None = None, num_steps: int | None = None,
            key: jax.Array | None = None,
            safe_range: RangeFn = safe_acceleration_range_with_status) -> Trajectory:
    """Generate a trajectory whose every setpoint lies in the safe range.

    Give either ``actions`` (``(num_steps, ...)`` in [-1, 1]) or a ``policy``
    ``policy(key, pos, vel, acc) -> action`` with ``num_steps`` and ``key``
    (a fresh subkey is split off per step). Each action is mapped onto the
    safe range with :func:`action_to_acceleration`. ``safe_range`` computes
    that range and its status (same signature as
    :func:`jaxsafe.safe_acceleration_range_with_status`, the default; e.g.
    :func:`jaxsafe.lookahead_acceleration_range_with_status`).
    """
    if (actions is None) == (policy is None):
        raise ValueError("give exactly one of actions or policy")
    if policy is not None and (num_steps is None or key is None):
        raise ValueError("a policy needs num_steps and key")
    dtype = jnp.result_type(pos, vel, acc, float)
    pos, vel, acc = (jnp.asarray(v, dtype) for v in (pos, vel, acc))
    # Validate eagerly once (inside the scan everything is traced), and carry
    # the state at the full broadcast shape of state, limits and dt.
    lo0, _, _ = safe_acceleration_range_with_status(limits, dt, pos, vel, acc)  # validates
    pos, vel, acc = (jnp.broadcast_to(v, lo0.shape) for v in (pos, vel, acc))

    def one_step(state, inputs):
        p, v, a, p_err, v_err = state
        lo, hi, status = safe_range(limits, dt, p, v, a)
        action = inputs if policy is None else policy(inputs, p, v, a)
        a_next = action_to_acceleration(jnp.asarray(action, dtype), lo, hi)
        # Compensated accumulation: the stored state stays within a rounding
        # of the exact integration of the setpoints (float32 would drift).
        p_next, v_next, p_err, v_err = step_compensated(p, v, a, a_next, dt, p_err, v_err)
        return ((p_next, v_next, a_next, p_err, v_err),
                (p_next, v_next, a_next, lo, hi, action, status))

    xs = jnp.asarray(actions, dtype) if policy is None else jax.random.split(key, num_steps)
    zero = jnp.zeros_like(pos)
    init = (pos, vel, acc, zero, zero)
    _, (p, v, a, lo, hi, action, status) = jax.lax.scan(one_step, init, xs)
    cat = lambda x0, xs: jnp.concatenate([x0[None], xs])
    return Trajectory(cat(pos, p), cat(vel, v), cat(acc, a), lo, hi, action, status)
