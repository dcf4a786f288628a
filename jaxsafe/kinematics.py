"""Motion over linear-acceleration intervals (constant jerk between setpoints).

Between two decision steps the acceleration moves linearly from the setpoint
``acc`` to ``acc_next`` over ``dt`` seconds, so velocity is quadratic and
position cubic in time. All functions are elementwise over broadcastable
arrays and are pure ``jax.numpy`` (jit, vmap and grad safe). Units: rad,
rad/s, rad/s^2, s.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from jaxsafe._generated import kinematics as gen

__all__ = ["step", "step_compensated", "interpolate", "IntervalExtrema", "interval_extrema",
           "safe_sqrt"]


def safe_sqrt(x):
    """``sqrt(max(x, 0))`` whose gradient is finite (0) where ``x <= 0``."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def step(pos, vel, acc, acc_next, dt):
    """State at the next decision step: ``(pos_next, vel_next)``.

    ``vel_next = vel + dt (acc + acc_next) / 2`` and
    ``pos_next = pos + vel dt + dt^2 (2 acc + acc_next) / 6``.
    """
    return gen.interval_end(pos, vel, acc, acc_next, dt)


def step_compensated(pos, vel, acc, acc_next, dt, pos_err, vel_err):
    """:func:`step` with Kahan-compensated accumulation of position and velocity.

    Over many steps in float32 the rounding of ``pos`` and ``vel`` drifts
    (velocity errors integrate into position): after 500 steps at 1 Hz the
    float32 state was measured 2.5e-4 of the span away from the exact
    integration of its own setpoints, so a range that is safe for the stored
    state was not safe for the commanded motion. Carrying the rounding errors
    ``pos_err``, ``vel_err`` (start at 0) keeps the stored state within about
    one rounding of the exact integration. Returns
    ``(pos_next, vel_next, pos_err_next, vel_err_next)``.
    """
    vel_true = vel - vel_err  # Kahan: the exact sum is the stored one minus the error
    dp = vel_true * dt + dt * dt * (2.0 * acc + acc_next) / 6.0 - pos_err
    dv = dt * (acc + acc_next) / 2.0 - vel_err
    pos_next, vel_next = pos + dp, vel + dv
    return pos_next, vel_next, (pos_next - pos) - dp, (vel_next - vel) - dv


def interpolate(pos, vel, acc, acc_next, dt, tau):
    """State ``(pos, vel, acc)`` at time ``tau`` in ``[0, dt]`` inside the interval."""
    return gen.interval_state(pos, vel, acc, acc_next, dt, tau / dt)


class IntervalExtrema(NamedTuple):
    """Exact extrema over one interval, endpoints included (continuous time)."""

    pos_min: jnp.ndarray
    pos_max: jnp.ndarray
    vel_min: jnp.ndarray
    vel_max: jnp.ndarray


def _velocity_roots(vel, acc, acc_next, dt):
    """Both roots in s of the velocity quadratic, clipped into [0, 1].

    Clipped roots are points of the interval, so evaluating the position there
    never overstates the extremum; a root inside (0, 1) is found exactly. The
    numerically stable pair ``q / c2`` and ``c0 / q`` is used; missing roots
    (negative discriminant, degenerate coefficients) fall back to s = 0.
    """
    c2, c1, c0 = gen.interval_velocity_coeffs(vel, acc, acc_next, dt)
    disc = c1 * c1 - 4.0 * c2 * c0
    one = jnp.ones_like(c1)
    sign = jnp.where(c1 >= 0, one, -one)
    q = -0.5 * (c1 + sign * safe_sqrt(disc))
    has_root = disc >= 0
    ok1 = has_root & (c2 != 0)
    ok2 = has_root & (q != 0)
    r1 = jnp.where(ok1, q / jnp.where(ok1, c2, 1.0), 0.0)
    r2 = jnp.where(ok2, c0 / jnp.where(ok2, q, 1.0), 0.0)
    return jnp.clip(r1, 0.0, 1.0), jnp.clip(r2, 0.0, 1.0)


def interval_extrema(pos, vel, acc, acc_next, dt) -> IntervalExtrema:
    """Exact min and max of position and velocity over ``[0, dt]``.

    The velocity extremum sits where the acceleration crosses zero (only if
    the two setpoints have opposite signs); the position extrema sit at the
    velocity roots. Endpoints are always candidates.
    """
    pos1, vel1 = step(pos, vel, acc, acc_next, dt)
    cross_down = (acc > 0) & (acc_next < 0)
    cross_up = (acc < 0) & (acc_next > 0)
    crosses = cross_down | cross_up
    # Replace acc_next where there is no crossing so the division is benign.
    acc_next_safe = jnp.where(crosses, acc_next, acc - 1.0)
    v_star = gen.interval_velocity_extremum(vel, acc, acc_next_safe, dt)
    vel_max = jnp.maximum(jnp.maximum(vel, vel1), jnp.where(cross_down, v_star, vel))
    vel_min = jnp.minimum(jnp.minimum(vel, vel1), jnp.where(cross_up, v_star, vel))
    s1, s2 = _velocity_roots(vel, acc, acc_next, dt)
    p_r1 = gen.interval_state(pos, vel, acc, acc_next, dt, s1)[0]
    p_r2 = gen.interval_state(pos, vel, acc, acc_next, dt, s2)[0]
    pos_max = jnp.maximum(jnp.maximum(pos, pos1), jnp.maximum(p_r1, p_r2))
    pos_min = jnp.minimum(jnp.minimum(pos, pos1), jnp.minimum(p_r1, p_r2))
    return IntervalExtrema(pos_min, pos_max, vel_min, vel_max)
