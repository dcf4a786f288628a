"""The computed "optimal" velocity-maximization reference of Table II.

Velocity maximization rewards, per decision step, the mean over joints of
``|v| / v_max`` at the end of the interval. The reference policy drives each
joint through the safe ranges as a time-optimal swing between its position
limits, with no learning involved:

* direction: a moving joint keeps its direction (``sign(v)``); a joint at
  rest heads away from the side it sits on (``-sign(p)``, up at ``p = 0``);
* cruise: the next acceleration setpoint heads for the velocity limit
  ``v_lim`` in that direction, the gentler of two targets: reach it at the
  end of this interval (``v + dt (a + a1) / 2 = v_lim``), or after it with the
  setpoint back at zero (``v + dt (a + a1) / 2 + dt a1 / 2 = v_lim``); then it
  is clipped into the safe range ``[lo, hi]``. Far from the position limits
  this accelerates as hard as the range allows and lands on ``v_lim`` with
  zero acceleration; near a position limit the range forces braking as late
  as it is safe.

Pushing the action to +-1 ("bang-bang" on the action) is worse at low
frequencies: its last acceleration step before ``v_lim`` is too large, the
range then forces full braking, and the velocity cycles below ``v_lim``.
Measured here (2-core CPU, float32, iiwa from rest at 0, 5 s): bang-bang
0.860 at 20 Hz and 0.915 at 240 Hz; the cruise rule 0.914 (20 Hz), 0.920
(240 Hz), 0.919 (120 Hz), 0.906 (10 Hz); the paper's optimal column 0.919,
0.921, 0.920, 0.913. Every setpoint of the
reference lies in the safe range, so it is safe by the library's guarantee;
:func:`reference_episode` also re-checks it in continuous time.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

import jaxsafe as js

__all__ = ["ReferenceEpisode", "reference_episode", "REST_TOLERANCE"]

# A joint whose |v| / v_max is at most this is at rest and turns around. Braking
# into a position limit reaches v = 0 only up to rounding; turning 1e-3 v_max
# early costs far less than the 1e-3 to which velocities are reported.
REST_TOLERANCE = 1e-3


class ReferenceEpisode(NamedTuple):
    """One reference episode per initial state (leading batch shape ``B``).

    ``avg_velocity``: ``(B,)`` mean over steps and joints of ``|v1| / v_max``.
    ``worst_violation``: ``(B,)`` the continuous-time violation of any limit,
    as a fraction of its span (:func:`jaxsafe.trajectory_violations`).
    ``vel``: ``(steps, B, n)`` the velocity at the end of every interval.
    """

    avg_velocity: jnp.ndarray
    worst_violation: jnp.ndarray
    vel: jnp.ndarray


def _cruise_acceleration(limits: js.JointLimits, dt, pos, vel, acc, lo, hi):
    """The cruise rule's next setpoint (see the module docstring), inside ``[lo, hi]``."""
    v_scale = limits.vel_max - limits.vel_min
    moving = jnp.abs(vel) > REST_TOLERANCE * 0.5 * v_scale
    up = jnp.where(moving, vel > 0, pos <= 0)
    v_target = jnp.where(up, limits.vel_max, limits.vel_min)
    # One step: v1 = v_target. Two steps: v1 + dt a1 / 2 = v_target, so that the
    # step after can land on v_target with zero acceleration. Take the gentler.
    one = 2.0 * (v_target - vel) / dt - acc
    two = (v_target - vel - 0.5 * dt * acc) / dt
    target = jnp.where(up, jnp.minimum(one, two), jnp.maximum(one, two))
    return jnp.clip(target, lo, hi)


def reference_episode(limits: js.JointLimits, dt, steps: int, pos0) -> ReferenceEpisode:
    """Run the reference policy for ``steps`` decision steps from rest at ``pos0``.

    ``pos0``: ``(B, n)`` initial positions (rad); the dtype of ``pos0`` is the
    arithmetic's. Jit-compatible with ``steps`` static.
    """
    if int(steps) < 1:
        raise ValueError(f"steps must be >= 1, got {steps!r}")
    pos0 = jnp.asarray(pos0)
    dtype = pos0.dtype
    dt = jnp.asarray(dt, dtype)
    zero = jnp.zeros_like(pos0)

    def body(state, _):
        p, v, a, p_err, v_err = state
        lo, hi = js.safe_acceleration_range(limits, dt, p, v, a, unroll=False)  # in a scan
        a1 = _cruise_acceleration(limits, dt, p, v, a, lo, hi)
        p1, v1, p_err, v_err = js.kinematics.step_compensated(p, v, a, a1, dt, p_err, v_err)
        return (p1, v1, a1, p_err, v_err), (a1, v1)

    _, (acc_seq, vel) = jax.lax.scan(body, (pos0, zero, zero, zero, zero), None, length=steps)
    v_norm = jnp.abs(vel) / jnp.where(vel >= 0, limits.vel_max, -limits.vel_min)
    viol = js.trajectory_violations(limits, dt, pos0, zero, zero, acc_seq)
    worst = jnp.max(jnp.maximum(jnp.maximum(viol.pos, viol.vel), jnp.maximum(viol.acc, viol.jerk)),
                    axis=-1)
    return ReferenceEpisode(jnp.mean(v_norm, axis=(0, -1)), worst, vel)
