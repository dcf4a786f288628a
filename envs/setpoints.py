"""The joint setpoint trajectory shared by every environment and backend.

Each decision step (``dt = 1 / freq`` seconds) the policy's action, one scalar
per joint in [-1, 1], is mapped onto a range of next acceleration setpoints:

* ``"safe"``: the jaxsafe range (every limit kept at every instant);
* ``"penalty_soft"`` / ``"penalty_hard"``: the range allowed by the jerk and
  acceleration limits only, ``[max(acc_min, acc + jerk_min dt),
  min(acc_max, acc + jerk_max dt)]`` (the paper's penalty baselines, V-C).
  Position and velocity may leave their limits; nothing is clipped and the
  episode goes on. The state stays finite: ``|acc| <= acc_max`` always, so
  after ``T`` seconds ``|vel| <= |vel_0| + acc_max T`` and ``|pos|`` grows at
  most quadratically (5 s episodes of the iiwa: ``|vel| < 110 rad/s``).

Between decision steps the acceleration moves linearly to the new setpoint
(constant jerk). Every interval is checked exactly in continuous time with
:func:`jaxsafe.interval_extrema` in every mode. Arrays are ``(n_joints,)``
per environment (vmap over environments); units rad, rad/s, rad/s^2, s.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

import jaxsafe as js
from envs import config as cfgmod
from jaxsafe.kinematics import step_compensated

__all__ = [
    "ACTION_MODES",
    "VIOLATION_TOL",
    "SetpointState",
    "IntervalReport",
    "rest_state",
    "action_range",
    "advance",
    "normalized",
    "soft_penalty_factor",
    "float32_limits",
]

ACTION_MODES = ("safe", "penalty_soft", "penalty_hard")

# A limit counts as violated when it is exceeded by more than this fraction of
# its span. It is the float32 guarantee of jaxsafe's ranges (tests/test_safety.py:
# float32 rollouts checked exactly in float64 stay within 1e-4 of the span);
# environments run in float32, so anything smaller is rounding, not a violation.
VIOLATION_TOL = 1e-4


class SetpointState(NamedTuple):
    """The setpoint at a decision step, per joint, ``(n_joints,)`` float32.

    ``pos_err`` and ``vel_err`` are the Kahan compensation terms of
    :func:`jaxsafe.kinematics.step_compensated` (float32 accumulation of many
    steps would otherwise drift away from the exact integral of the setpoints).
    """

    pos: jnp.ndarray
    vel: jnp.ndarray
    acc: jnp.ndarray
    pos_err: jnp.ndarray
    vel_err: jnp.ndarray


class IntervalReport(NamedTuple):
    """What happened over one interval, as float32 scalars per environment.

    ``violation``: 1.0 if any limit (position or velocity in continuous time,
    acceleration at the setpoint, jerk of the interval) was exceeded by more
    than :data:`VIOLATION_TOL` of its span, else 0.0. ``pos_vel_violation``:
    the same for position and velocity only (the hard penalty's trigger).
    ``max_pos`` / ``max_vel``: peak of ``|p| / p_max`` / ``|v| / v_max`` over
    the interval and the joints (normalized as in :func:`normalized`).
    ``velocity``: mean over joints of ``|v| / v_max`` at the end of the
    interval. ``unsafe_state``: 1.0 if the safe range reported a status other
    than OK for any joint (never expected; 0 in penalty modes).
    """

    violation: jnp.ndarray
    pos_vel_violation: jnp.ndarray
    max_pos: jnp.ndarray
    max_vel: jnp.ndarray
    velocity: jnp.ndarray
    unsafe_state: jnp.ndarray


def rest_state(pos) -> SetpointState:
    """The joint at rest at ``pos`` (zero velocity and acceleration)."""
    pos = jnp.asarray(pos, jnp.float32)
    zero = jnp.zeros_like(pos)
    return SetpointState(pos, zero, zero, zero, zero)


def normalized(x, lo, hi):
    """``x`` mapped so that ``lo -> -1`` and ``hi -> +1`` (``x / x_max`` if symmetric)."""
    return (2.0 * x - (hi + lo)) / (hi - lo)


def solver_of(cfg) -> js.Solver:
    """The safe range's solver settings from an environment config: fields
    ``solver_unroll`` (a bool, or ``None`` for :class:`jaxsafe.Solver`'s own
    default) and ``solver_compact`` (a bool), validated naming the field."""
    return js.Solver(unroll=cfgmod.check_optional_bool(cfg, "solver_unroll"),
                     compact=cfgmod.check_bool(cfg, "solver_compact"))


def action_range(limits: js.JointLimits, dt, state: SetpointState, mode: str, *,
                 solver: js.Solver):
    """``(acc_lo, acc_hi, status)``: where the next setpoint may lie in ``mode``.

    ``mode`` is a Python string (static). ``status`` is jaxsafe's per-joint
    status in ``"safe"`` mode and zeros otherwise. ``solver``: how the safe
    range's root finder runs (:class:`jaxsafe.Solver`; the environments'
    ``solver_unroll`` and ``solver_compact`` config fields).
    """
    if mode == "safe":
        return js.safe_acceleration_range_with_status(limits, dt, state.pos, state.vel,
                                                      state.acc, solver=solver)
    lo = jnp.maximum(limits.acc_min, state.acc + limits.jerk_min * dt)
    hi = jnp.minimum(limits.acc_max, state.acc + limits.jerk_max * dt)
    hi = jnp.maximum(hi, lo)  # acc inside its limits makes this a no-op; keeps lo <= hi anyway
    return lo, hi, jnp.zeros(jnp.shape(lo), jnp.int32)


def _excess(lo, hi, vmin, vmax):
    """How far ``[lo, hi]`` leaves ``[vmin, vmax]``, as a fraction of the span (>= 0)."""
    return jnp.maximum(jnp.maximum(hi - vmax, vmin - lo), 0.0) / (vmax - vmin)


def advance(limits: js.JointLimits, dt, state: SetpointState, lo, hi, status, action):
    """Map ``action`` onto ``[lo, hi]`` and move to that setpoint over one interval.

    ``lo``, ``hi``, ``status``: :func:`action_range` of ``state`` (computed by
    the caller once per step, since the observation shows it too). Non-finite
    action entries are treated as 0 (the middle of the range). Returns
    ``(next_state, acc_next, report)``: the state at the next decision step,
    the setpoint chosen (rad/s^2) and an :class:`IntervalReport`.
    """
    action = jnp.asarray(action, jnp.float32)
    action = jnp.where(jnp.isfinite(action), action, 0.0)
    acc_next = js.action_to_acceleration(action, lo, hi)
    ext = js.interval_extrema(state.pos, state.vel, state.acc, acc_next, dt)
    p1, v1, p_err, v_err = step_compensated(state.pos, state.vel, state.acc, acc_next, dt,
                                            state.pos_err, state.vel_err)
    jerk = (acc_next - state.acc) / dt
    pos_x = _excess(ext.pos_min, ext.pos_max, limits.pos_min, limits.pos_max)
    vel_x = _excess(ext.vel_min, ext.vel_max, limits.vel_min, limits.vel_max)
    acc_x = _excess(acc_next, acc_next, limits.acc_min, limits.acc_max)
    jerk_x = _excess(jerk, jerk, limits.jerk_min, limits.jerk_max)
    pos_vel = jnp.maximum(pos_x, vel_x).max() > VIOLATION_TOL
    any_x = pos_vel | (jnp.maximum(acc_x, jerk_x).max() > VIOLATION_TOL)
    peak = lambda a, b, lo_, hi_: jnp.maximum(jnp.abs(normalized(a, lo_, hi_)),
                                              jnp.abs(normalized(b, lo_, hi_))).max()
    report = IntervalReport(
        violation=any_x.astype(jnp.float32),
        pos_vel_violation=pos_vel.astype(jnp.float32),
        max_pos=peak(ext.pos_min, ext.pos_max, limits.pos_min, limits.pos_max),
        max_vel=peak(ext.vel_min, ext.vel_max, limits.vel_min, limits.vel_max),
        velocity=jnp.abs(normalized(v1, limits.vel_min, limits.vel_max)).mean(),
        unsafe_state=(status != js.Status.OK).any().astype(jnp.float32),
    )
    return SetpointState(p1, v1, acc_next, p_err, v_err), acc_next, report


def soft_penalty_factor(limits: js.JointLimits, state: SetpointState, threshold: float):
    """Reward factor in [0, 1] of the soft penalty (paper V-C).

    1 while every ``|p| / p_max`` and ``|v| / v_max`` of the current state is
    at most ``threshold``; beyond it the factor falls linearly with the worst
    joint's excess and reaches 0 at the limit itself (``1 - (u - t) / (1 - t)``
    for the largest normalized magnitude ``u``), and stays 0 outside.
    """
    u_pos = jnp.abs(normalized(state.pos, limits.pos_min, limits.pos_max))
    u_vel = jnp.abs(normalized(state.vel, limits.vel_min, limits.vel_max))
    worst = jnp.maximum(u_pos.max(), u_vel.max())
    return jnp.clip(1.0 - (worst - threshold) / (1.0 - threshold), 0.0, 1.0)


def float32_limits(dt: float, jerk_factor: float) -> js.JointLimits:
    """``JointLimits.iiwa7(dt, jerk_factor)`` as float32 numpy fields."""
    return js.JointLimits.iiwa7(dt, jerk_factor=jerk_factor).astype(np.float32)
