"""A range for long decision steps whose certificate is forward invariant.

At 1 to 4 Hz the exact range's ends need continuations that *chatter*: the
setpoints alternate in sign, so that the velocity returns to 0 at every
decision step while its peaks inside the intervals sit at the velocity
limits (``benchmarks/tightness.py``; the README, "Session 44"). The
certificates of :func:`jaxsafe.safe_acceleration_range` never chatter. This
module's certificate does:

* **park-and-chatter continuation** after a setpoint ``x``: one *park* step to
  ``y = -x - 2 vel1 / dt``, which ends at velocity 0, then ``-y, y, -y, ...``
  forever. An interval from ``y`` to ``-y`` starting at velocity 0 ends at
  velocity 0; its velocity peaks at ``y dt / 4`` and its position moves by
  ``y dt^2 / 6``, so the chatter keeps the position in the band from the
  park's end ``pos2`` to ``pos2 + y dt^2 / 6``. Every limit of the interval
  to ``x``, of the park and of the chatter is checked (exact peaks), for both
  sides at once;
* **one step of lookahead**: ``x`` is accepted when the interval to it keeps
  every limit and the state after it, ``(pos1, vel1, x)``, has some setpoint
  whose park-and-chatter continuation keeps every limit.

Guarantee (by construction, not by sampling): call a state *parkable* when
some setpoint's park-and-chatter continuation keeps every limit. From a
parkable state, the continuation's own first setpoint is accepted (its next
state is parkable: the same continuation, one step on), so the range is
non-empty; and every accepted setpoint leads to a parkable state. So a
rollout that starts parkable (every state at rest inside the limits is:
``x = 0`` parks at once) stays safe forever, for any policy and from any
state it reaches, without the "reached from rest" proviso of the base range
(:mod:`jaxsafe.certificates`, "Why no dead ends"). The set of accepted
setpoints is one interval: every constraint is convex in the state and the
setpoints jointly (peaks of piecewise-polynomial motions that are linear in
them), so the parkable states form a convex set, and the accepted setpoints
are the preimage of a convex set under the affine step.

Where the state is not parkable (a state this range does not reach from
rest) the base range and its status are returned.

Scope: float64 only (a ``ValueError`` otherwise); the ends are found by
bisection, so the function is not differentiable (differentiating it raises
a ``TypeError`` rather than return a wrong zero); use the base range where
gradients matter. No C path. Tightness and cost: ``benchmarks/tightness.py
--chatter``, README "Chatter range".
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsafe.kinematics import interval_extrema, step
from jaxsafe.limits import JointLimits
from jaxsafe.ranges import Status, _check_inputs, _float_dtype, _range_with_status

__all__ = ["chatter_acceleration_range", "chatter_acceleration_range_with_status",
           "parking_excess", "CHATTER_LEVEL", "LEVEL_STEP", "LEVEL_CAP"]

# Acceptance levels, as fractions of each limit's span. A setpoint is
# accepted from a state with no excess of its own when every constraint of
# the interval, the park and the chatter is at most CHATTER_LEVEL over its
# limit: far below the float64 guarantee (1e-9 of the span), far above the
# rounding of the constraints (a few dozen operations on values up to a few
# spans: ~1e-15).
CHATTER_LEVEL = 1e-12
# A state's own best continuation is re-evaluated one step later from the
# rounded next state, so it can come out a little worse than where it was
# accepted. The level for the next state is therefore the state's own best
# excess plus LEVEL_STEP (10x that rounding), never below CHATTER_LEVEL.
LEVEL_STEP = 1e-14
# Beyond LEVEL_CAP the state counts as not parkable (the base range is
# returned). A rollout that always takes an end bound by this level can raise
# the level by LEVEL_STEP a step: 1e4 such steps before the cap, at most
# 1e-10 of the span, 10x inside the guarantee.
LEVEL_CAP = 1e-10

# Bisection steps. The best park: over [acc_min, acc_max] 52 halvings reach
# the float64 resolution of the setpoint (2^-52 of the span), so its excess
# is exact to ~1e-16 of the span, well inside LEVEL_STEP, as the invariance
# needs. The range's ends: 40 halvings leave them within 2^-40 of the
# acceleration span of the boundary of what the certificate accepts. Regula
# falsi was tried for both (session 45, 24 and 16 steps): at the ends it
# stalls where the starting point sits at the level (an excess of -1e-14
# against O(1) at the bound, so every chord lands next to the start), and
# 1 Hz ranges closed to a point there.
BEST_ITERATIONS = 52
END_ITERATIONS = 40


class _Limits(NamedTuple):
    """Limits broadcast to the state's shape, with their spans."""

    pos_min: jax.Array
    pos_max: jax.Array
    vel_min: jax.Array
    vel_max: jax.Array
    acc_min: jax.Array
    acc_max: jax.Array
    jerk_min: jax.Array
    jerk_max: jax.Array
    pos_span: jax.Array
    vel_span: jax.Array
    acc_span: jax.Array
    jerk_span: jax.Array


def _prepared(limits: JointLimits, shape, dtype) -> _Limits:
    f = {k: jnp.broadcast_to(jnp.asarray(v, dtype), shape) for k, v in vars(limits).items()}
    # A continuous joint (an infinite position limit) has no position
    # constraint on that side; its span only scales the other side's.
    finite_span = jnp.where(jnp.isfinite(f["pos_max"]) & jnp.isfinite(f["pos_min"]),
                            f["pos_max"] - f["pos_min"], 1.0)
    return _Limits(**f, pos_span=finite_span, vel_span=f["vel_max"] - f["vel_min"],
                   acc_span=f["acc_max"] - f["acc_min"],
                   jerk_span=f["jerk_max"] - f["jerk_min"])


def _worst(terms, shape):
    return jnp.max(jnp.stack([jnp.broadcast_to(t, shape) for t in terms]), axis=0)


def _position_terms(lim: _Limits, lo, hi):
    """Excess of a position range [lo, hi] over the position limits, as a
    fraction of the span; none on an infinite side."""
    above = jnp.where(jnp.isfinite(lim.pos_max), (hi - lim.pos_max) / lim.pos_span, -1.0)
    below = jnp.where(jnp.isfinite(lim.pos_min), (lim.pos_min - lo) / lim.pos_span, -1.0)
    return above, below


def _interval_excess(lim: _Limits, dt, pos, vel, acc, x):
    """Worst excess of the interval from ``acc`` to ``x`` over every limit
    (exact peaks), as a fraction of the limit's span."""
    ext = interval_extrema(pos, vel, acc, x, dt)
    jerk = (x - acc) / dt
    above, below = _position_terms(lim, ext.pos_min, ext.pos_max)
    return _worst([(x - lim.acc_max) / lim.acc_span, (lim.acc_min - x) / lim.acc_span,
                   (jerk - lim.jerk_max) / lim.jerk_span, (lim.jerk_min - jerk) / lim.jerk_span,
                   (ext.vel_max - lim.vel_max) / lim.vel_span,
                   (lim.vel_min - ext.vel_min) / lim.vel_span, above, below], jnp.shape(x))


def _park_chatter_parts(lim: _Limits, dt, pos, vel, acc, x):
    """Worst excess of the park-and-chatter continuation after ``x``, split by
    monotonicity: ``(rising, falling)``, the constraints that only grow /
    only shrink as ``x`` grows (each a fraction of its limit's span).

    Every peak of the interval to ``x`` and of the park rises with ``x`` at
    every instant (the park's velocity derivative in ``x`` is
    ``dt/2 + t - 1.5 t^2 / dt >= 0``), and ``y`` falls (slope -2); the
    chatter's band end ``pos2 + y dt^2 / 6`` rises (slope ``dt^2 / 3``). So
    the accepted ``x`` are where both parts are <= the level: an interval.
    """
    shape = jnp.shape(x)
    ext0 = interval_extrema(pos, vel, acc, x, dt)
    pos1, vel1 = step(pos, vel, acc, x, dt)
    y = -x - 2.0 * vel1 / dt
    ext1 = interval_extrema(pos1, vel1, x, y, dt)
    pos2, _ = step(pos1, vel1, x, y, dt)
    band = pos2 + y * dt * dt / 6.0
    j0, j1, jc = (x - acc) / dt, (y - x) / dt, 2.0 * y / dt  # chatter jerks are +-jc
    vc = y * dt / 4.0  # chatter velocity peaks are +-vc
    a_s, j_s, v_s = lim.acc_span, lim.jerk_span, lim.vel_span
    up0, dn0 = _position_terms(lim, ext0.pos_min, ext0.pos_max)
    up1, dn1 = _position_terms(lim, ext1.pos_min, ext1.pos_max)
    upb, dnb = _position_terms(lim, jnp.minimum(pos2, band), jnp.maximum(pos2, band))
    rising = _worst([
        (x - lim.acc_max) / a_s, (j0 - lim.jerk_max) / j_s, (lim.jerk_min - j1) / j_s,
        (ext0.vel_max - lim.vel_max) / v_s, (ext1.vel_max - lim.vel_max) / v_s,
        up0, up1, upb,
        (lim.acc_min - y) / a_s, (-y - lim.acc_max) / a_s,
        (lim.jerk_min - jc) / j_s, (-jc - lim.jerk_max) / j_s,
        (lim.vel_min - vc) / v_s, (-vc - lim.vel_max) / v_s,
    ], shape)
    falling = _worst([
        (lim.acc_min - x) / a_s, (lim.jerk_min - j0) / j_s, (j1 - lim.jerk_max) / j_s,
        (lim.vel_min - ext0.vel_min) / v_s, (lim.vel_min - ext1.vel_min) / v_s,
        dn0, dn1, dnb,
        (y - lim.acc_max) / a_s, (lim.acc_min + y) / a_s,
        (jc - lim.jerk_max) / j_s, (lim.jerk_min + jc) / j_s,
        (vc - lim.vel_max) / v_s, (lim.vel_min + vc) / v_s,
    ], shape)
    return rising, falling


def _bisect(accept, good, bad, iterations: int):
    """The accepted end of ``[good, bad]`` (``accept(good)`` assumed; either
    order) after ``iterations`` halvings: the returned point was accepted or
    is ``good``."""

    def body(_, carry):
        g, b = carry
        m = 0.5 * (g + b)
        ok = accept(m)
        return jnp.where(ok, m, g), jnp.where(ok, b, m)

    return jax.lax.fori_loop(0, iterations, body, (good, bad))[0]


def _best_park(lim: _Limits, dt, pos, vel, acc):
    """``(x0, m0)``: the setpoint whose park-and-chatter continuation has the
    least worst excess ``m0`` (a fraction of the span; <= 0 inside every
    limit). The rising part minus the falling part rises with ``x``; its sign
    change is bisected (:data:`BEST_ITERATIONS` halvings), and the better of
    the final bracket's two ends is returned, so ``m0`` is the excess of an
    actual continuation, never below the least."""
    def parts(x):
        return _park_chatter_parts(lim, dt, pos, vel, acc, x)

    def body(_, carry):
        a, b = carry
        m = 0.5 * (a + b)
        rising, falling = parts(m)
        right = rising >= falling  # the best setpoint is at m or left of it
        return jnp.where(right, a, m), jnp.where(right, m, b)

    a, b = jax.lax.fori_loop(0, BEST_ITERATIONS, body, (lim.acc_min, lim.acc_max))
    ma, mb = jnp.maximum(*parts(a)), jnp.maximum(*parts(b))
    return jnp.where(ma <= mb, a, b), jnp.minimum(ma, mb)


def parking_excess(limits: JointLimits, dt, pos, vel, acc):
    """Least worst excess, over all next setpoints, of a park-and-chatter
    continuation from the state, as a fraction of the limits' spans (<= 0:
    parkable inside every limit). Shapes and dtypes as
    :func:`chatter_acceleration_range_with_status`; a diagnostic."""
    _check_inputs(limits, dt, pos=pos, vel=vel, acc=acc)
    return _parking_excess(limits, dt, pos, vel, acc)


@jax.jit
def _parking_excess(limits, dt, pos, vel, acc):
    dtype, lim, dt, pos, vel, acc = _setup(limits, dt, pos, vel, acc)
    return _best_park(lim, dt, pos, vel, acc)[1]


def _setup(limits, dt, pos, vel, acc):
    dtype = _float_dtype(pos, vel, acc)
    pos, vel, acc = (jnp.asarray(v, dtype) for v in (pos, vel, acc))
    dt = jnp.asarray(dt, dtype)
    shape = jnp.broadcast_shapes(pos.shape, vel.shape, acc.shape, dt.shape,
                                 *(jnp.shape(v) for v in vars(limits).values()))
    b = lambda v: jnp.broadcast_to(v, shape)  # noqa: E731
    return dtype, _prepared(limits, shape, dtype), b(dt), b(pos), b(vel), b(acc)


@jax.custom_jvp
def _not_differentiable(x):
    """The identity, whose derivative raises: the bisected ends carry no
    gradient, and a silent zero would be wrong."""
    return x


@_not_differentiable.defjvp
def _not_differentiable_jvp(primals, tangents):
    raise TypeError("jaxsafe.chatter_acceleration_range is not differentiable (its ends are "
                    "bisected); differentiate through jaxsafe.safe_acceleration_range instead")


def chatter_acceleration_range_with_status(limits: JointLimits, dt, pos, vel, acc):
    """Safe range of the next acceleration setpoint by the park-and-chatter
    certificate with one step of lookahead (module docstring), and a status.

    Same arguments, shapes and status as
    :func:`jaxsafe.safe_acceleration_range_with_status`. Where the state is
    parkable (within :data:`LEVEL_CAP`), every setpoint in ``[acc_lo,
    acc_hi]`` keeps every limit over the interval (to within the level,
    at most ``LEVEL_CAP`` of the span) and leads to a parkable state, and the
    status is OK; elsewhere the base range and status are returned.
    float64 only (``ValueError`` otherwise); works under ``jit`` and
    ``vmap``; not differentiable (differentiating it raises ``TypeError``).
    """
    _check_inputs(limits, dt, pos=pos, vel=vel, acc=acc)
    dtype = _float_dtype(pos, vel, acc)
    if np.dtype(dtype) != np.dtype(np.float64):  # static, so also checked under jit
        raise ValueError(f"chatter range: float64 only (pos, vel, acc are {np.dtype(dtype)}); "
                         "its levels (CHATTER_LEVEL) are below float32 rounding")
    return _chatter_with_status(limits, dt, pos, vel, acc)


def chatter_acceleration_range(limits: JointLimits, dt, pos, vel, acc):
    """:func:`chatter_acceleration_range_with_status` without the status."""
    lo, hi, _ = chatter_acceleration_range_with_status(limits, dt, pos, vel, acc)
    return lo, hi


@jax.jit
def _chatter_with_status(limits, dt, pos, vel, acc):
    dtype, lim, dt, pos, vel, acc = _setup(limits, dt, pos, vel, acc)
    x0, m0 = _best_park(lim, dt, pos, vel, acc)
    level = jnp.clip(m0 + LEVEL_STEP, CHATTER_LEVEL, LEVEL_CAP)

    def accept(x):
        pos1, vel1 = step(pos, vel, acc, x, dt)
        m1 = _best_park(lim, dt, pos1, vel1, x)[1]
        return jnp.maximum(_interval_excess(lim, dt, pos, vel, acc, x), m1) <= level

    parkable = (m0 <= LEVEL_CAP) & accept(x0)

    def end(bound):
        return jnp.where(accept(bound), bound, _bisect(accept, x0, bound, END_ITERATIONS))

    hi, lo = end(lim.acc_max), end(lim.acc_min)
    base_lo, base_hi, base_status = _range_with_status(limits, dt, pos, vel, acc)
    lo = _not_differentiable(jnp.where(parkable, lo, base_lo))
    hi = _not_differentiable(jnp.where(parkable, hi, base_hi))
    status = jnp.where(parkable, jnp.int32(Status.OK), base_status)
    return lo, hi, status
