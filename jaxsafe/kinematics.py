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

from jaxsafe import _twofloat as tf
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


def step_compensated(pos, vel, acc, acc_next, dt, pos_lo, vel_lo):
    """:func:`step` on a double-word state ``(pos + pos_lo, vel + vel_lo)``.

    Over many steps the rounding of each step's increments accumulates in
    float32 (velocity errors integrate into position): after 500 steps at
    1 Hz with plain :func:`step` (or with Kahan summation of the state alone)
    the stored state was measured up to 2e-4 of the position span away from
    the exact integration of its own setpoints, so a range safe for the stored
    state was not safe for the commanded motion. Here the increments are
    formed with error-free transformations and carried in ``pos_lo``,
    ``vel_lo`` (start at 0), so ``pos + pos_lo`` stays within a few units in
    the last place of the exact integration of the setpoints ``acc_next``
    (given ``dt`` exactly as stored) and ``pos`` itself within one rounding.
    All arguments share one float dtype. Returns
    ``(pos_next, vel_next, pos_lo_next, vel_lo_next)``.
    """
    dt = jnp.asarray(dt, jnp.result_type(pos))
    half = 0.5 * dt  # exact (a power-of-two scaling)
    # Velocity: vel + vel_lo + (acc + acc_next) dt / 2.
    s, s_err = tf.two_sum(acc, acc_next)
    dv, dv_err = tf.two_prod(s, half)
    v_hi, v_err = tf.two_sum(vel, dv)
    v_hi, v_lo = tf.two_sum(v_hi, v_err + (vel_lo + dv_err + s_err * half))
    # Position: pos + pos_lo + (vel + vel_lo) dt + (2 acc + acc_next) dt^2 / 6.
    vdt, vdt_err = tf.two_prod(vel, dt)
    c, c_err = tf.two_sum(2.0 * acc, acc_next)
    d2, d2_err = tf.two_prod(dt, dt)
    cd2, cd2_err = tf.two_prod(c, d2)
    cd2_err = cd2_err + (c * d2_err + c_err * d2)
    # cd2 / 6 as q + q_err: q keeps half the mantissa, so 6 q is exact and so
    # (Sterbenz) is cd2 - 6 q; q comes from a bit mask, not a product, so no
    # fused multiply-add can change the sums it enters.
    q = tf.high_half(cd2 / 6.0)
    q_err = ((cd2 - 6.0 * q) + cd2_err) / 6.0
    p_hi, p_err = tf.two_sum(pos, vdt)
    p_hi, p_err2 = tf.two_sum(p_hi, q)
    low = (p_err + p_err2) + (pos_lo + vel_lo * dt + vdt_err + q_err)
    p_hi, p_lo = tf.two_sum(p_hi, low)
    return p_hi, v_hi, p_lo, v_lo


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
