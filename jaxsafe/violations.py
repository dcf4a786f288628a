"""Exact continuous-time limit violations of a setpoint trajectory."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxsafe.kinematics import interval_extrema, step
from jaxsafe.limits import JointLimits

__all__ = ["Violations", "trajectory_violations"]


class Violations(NamedTuple):
    """Worst violation of each limit over a trajectory, as a fraction of its span.

    Zero means the limit held at every instant. Each field has the batch shape
    of the trajectory, ``(..., n_joints)``. Continuous joints report 0 for
    position.
    """

    pos: jnp.ndarray
    vel: jnp.ndarray
    acc: jnp.ndarray
    jerk: jnp.ndarray


def _excess(lo, hi, vmin, vmax):
    """Violation of [vmin, vmax] by [lo, hi] as a fraction of the span (0 if infinite)."""
    span = vmax - vmin
    finite = jnp.isfinite(span)
    over = jnp.maximum(jnp.maximum(hi - vmax, vmin - lo), 0.0)
    return jnp.where(finite, over / jnp.where(finite, span, 1.0), 0.0)


def trajectory_violations(limits: JointLimits, dt, pos, vel, acc, acc_next_seq) -> Violations:
    """Integrate setpoints exactly from ``(pos, vel, acc)`` and measure violations.

    ``acc_next_seq`` is ``(num_steps, ..., n_joints)``: the setpoint chosen at
    each decision step. Inside every interval the exact extrema of the cubic
    position and quadratic velocity are taken (no sampling); acceleration is
    piecewise linear, so its setpoints are its extrema; the jerk of an interval
    is ``(acc_next - acc) / dt``. Arithmetic runs in the dtype of the inputs:
    pass float64 arrays to check a float32 rollout at float64 accuracy.
    """
    dtype = jnp.result_type(pos, vel, acc, acc_next_seq, float)
    lim = {k: jnp.asarray(v, dtype) for k, v in vars(limits).items()}
    dt = jnp.asarray(dt, dtype)

    def body(state, a_next):
        p, v, a = state
        ext = interval_extrema(p, v, a, a_next, dt)
        p1, v1 = step(p, v, a, a_next, dt)
        jerk = (a_next - a) / dt
        out = (
            _excess(ext.pos_min, ext.pos_max, lim["pos_min"], lim["pos_max"]),
            _excess(ext.vel_min, ext.vel_max, lim["vel_min"], lim["vel_max"]),
            _excess(a_next, a_next, lim["acc_min"], lim["acc_max"]),
            _excess(jerk, jerk, lim["jerk_min"], lim["jerk_max"]),
        )
        return (p1, v1, a_next), out

    seq = jnp.asarray(acc_next_seq, dtype)
    init = tuple(jnp.broadcast_to(jnp.asarray(x, dtype), seq.shape[1:]) for x in (pos, vel, acc))
    _, per_step = jax.lax.scan(body, init, seq)
    return Violations(*(jnp.max(x, axis=0) for x in per_step))
