"""Roll a joint trajectory forward through the safe range with ``lax.scan``."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxsafe.kinematics import step_compensated
from jaxsafe.limits import JointLimits
from jaxsafe.ranges import (
    _check_inputs,
    action_to_acceleration,
    safe_acceleration_range_with_status,
)

__all__ = ["Trajectory", "rolled_range", "rollout"]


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

# The default range inside the scan: the solver's loop rolled. Unrolled
# (jaxsafe.Solver.unroll), a 60-step rollout of 64 x 7 joints did not
# compile within 5 minutes on the 2-core CPU, against 20 s rolled (session 21).
# The iterations are the same, but not the rounding of XLA's two programs: at
# 2.5 Hz, float64, 10% of the ends of bang-bang states differed, by up to
# 5.5e-4 rad/s^2 (session 22), where that rounding turned an accept into a
# reject on a residual flat near the target. Either end is accepted by the
# search; the safety tests check this rolled program's rollouts.
rolled_range: RangeFn = functools.partial(safe_acceleration_range_with_status, unroll=False)


def rollout(limits: JointLimits, dt, pos, vel, acc, actions=None, *,
            policy: Policy | None = None, num_steps: int | None = None,
            key: jax.Array | None = None,
            safe_range: RangeFn = rolled_range) -> Trajectory:
    """Generate a trajectory whose every setpoint lies in the safe range.

    Give either ``actions`` (``(num_steps, ...)`` in [-1, 1]) or a ``policy``
    ``policy(key, pos, vel, acc) -> action`` with ``num_steps`` and ``key``
    (a fresh subkey is split off per step). Each action is mapped onto the
    safe range with :func:`action_to_acceleration`. ``safe_range`` computes
    that range and its status (same signature as
    :func:`jaxsafe.safe_acceleration_range_with_status`; the default is that
    function with its solver loop rolled, :data:`rolled_range`; e.g.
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
    shape = _check_inputs(limits, dt, pos=pos, vel=vel, acc=acc)
    pos, vel, acc = (jnp.broadcast_to(v, shape) for v in (pos, vel, acc))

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
