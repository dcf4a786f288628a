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
``x = 0`` parks at once) stays parkable and inside the limits under any
policy, without the "reached from rest" proviso of the base range
(:mod:`jaxsafe.certificates`, "Why no dead ends"); in floating point, to
within the levels below: where a rollout keeps taking ends that sit at the
level, the level can rise by :data:`LEVEL_STEP` a step, and after about
1e4 such steps it reaches :data:`LEVEL_CAP`, where the state is flagged
:data:`~jaxsafe.Status.NOT_PARKABLE` (measured: 1.87e-12 of the span after
400-step rollouts, README "Chatter range"). The set of accepted setpoints is
one interval: every constraint is convex in the state and the setpoints
jointly (peaks of piecewise-polynomial motions that are linear in them), so
the parkable states form a convex set, and the accepted setpoints are the
preimage of a convex set under the affine step.

Where the state is not parkable (such as a start moving too fast to park)
or not finite, the base range is returned, with the base status and
``Status.NOT_PARKABLE`` set.

Scope: float64 only (a ``ValueError`` otherwise); the ends are found by
bisection, so the function is not differentiable (differentiating it raises
a ``TypeError`` rather than return a wrong zero); use the base range where
gradients matter. No C path. Tightness: ``benchmarks/tightness.py
--chatter``; cost: ``benchmarks/lookahead_cost.py --ranges chatter``;
README "Chatter range".
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsafe.kinematics import interval_extrema, step
from jaxsafe.limits import JointLimits
from jaxsafe.ranges import Status, _check_inputs, _float_dtype, _range_with_status
from jaxsafe.search import DEFAULT_SOLVER, Solver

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

# A constraint that does not apply (a position limit of a continuous joint)
# counts as this excess: inside its limit, and below any level.
NO_CONSTRAINT = -1.0
# Where one position limit is infinite, the other side's position excess is
# measured in radians (a span of 1 rad) instead of as a fraction of a span.
ONE_SIDED_POS_SPAN = 1.0

# Bisection steps. The best park: over [acc_min, acc_max] 52 halvings reach
# the float64 resolution of the setpoint (2^-52 of the span), so its excess
# is resolved to the rounding of the parts themselves (slopes up to
# acc_span / (dt jerk_span) per rad/s^2, which is O(1) for the iiwa's
# limits), inside LEVEL_STEP, as the invariance needs. The range's ends: 40
# halvings leave them within 2^-40 of the acceleration span of the boundary
# of what the certificate accepts. Regula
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


def _prepared(limits: JointLimits, shape: tuple[int, ...], dtype) -> _Limits:
    """The limits cast to ``dtype`` and broadcast to ``shape``, with spans."""
    f = {k: jnp.broadcast_to(jnp.asarray(v, dtype), shape) for k, v in vars(limits).items()}
    pos_span = jnp.where(jnp.isfinite(f["pos_max"]) & jnp.isfinite(f["pos_min"]),
                         f["pos_max"] - f["pos_min"], ONE_SIDED_POS_SPAN)
    return _Limits(**f, pos_span=pos_span, vel_span=f["vel_max"] - f["vel_min"],
                   acc_span=f["acc_max"] - f["acc_min"],
                   jerk_span=f["jerk_max"] - f["jerk_min"])


def _worst(terms: list, shape: tuple[int, ...]) -> jax.Array:
    """Elementwise maximum of excess terms, each broadcast to ``shape``."""
    return jnp.max(jnp.stack([jnp.broadcast_to(t, shape) for t in terms]), axis=0)


def _position_terms(lim: _Limits, lo: jax.Array, hi: jax.Array):
    """``(above, below)``: the excess of a position range ``[lo, hi]`` (rad)
    over ``pos_max`` and under ``pos_min``, as fractions of the span;
    :data:`NO_CONSTRAINT` on an infinite side."""
    above = jnp.where(jnp.isfinite(lim.pos_max), (hi - lim.pos_max) / lim.pos_span,
                      NO_CONSTRAINT)
    below = jnp.where(jnp.isfinite(lim.pos_min), (lim.pos_min - lo) / lim.pos_span,
                      NO_CONSTRAINT)
    return above, below


def _interval_terms(lim: _Limits, dt, pos, vel, acc, x):
    """``(rising, falling)`` excess terms (lists, fractions of the spans) of
    the interval from ``acc`` to the setpoint ``x`` over every limit, exact
    peaks: those that only grow, and those that only shrink, as ``x`` grows
    (every instant's acceleration, velocity and position rise with ``x``)."""
    ext = interval_extrema(pos, vel, acc, x, dt)
    jerk = (x - acc) / dt
    above, below = _position_terms(lim, ext.pos_min, ext.pos_max)
    rising = [(x - lim.acc_max) / lim.acc_span, (jerk - lim.jerk_max) / lim.jerk_span,
              (ext.vel_max - lim.vel_max) / lim.vel_span, above]
    falling = [(lim.acc_min - x) / lim.acc_span, (lim.jerk_min - jerk) / lim.jerk_span,
               (lim.vel_min - ext.vel_min) / lim.vel_span, below]
    return rising, falling


def _interval_excess(lim: _Limits, dt, pos, vel, acc, x) -> jax.Array:
    """Worst excess of the interval to ``x`` over every limit (a fraction of
    the span; <= 0 inside them all)."""
    rising, falling = _interval_terms(lim, dt, pos, vel, acc, x)
    return _worst(rising + falling, jnp.shape(x))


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
    rising0, falling0 = _interval_terms(lim, dt, pos, vel, acc, x)
    pos1, vel1 = step(pos, vel, acc, x, dt)
    y = -x - 2.0 * vel1 / dt
    rising1, falling1 = _interval_terms(lim, dt, pos1, vel1, x, y)  # the park
    pos2, _ = step(pos1, vel1, x, y, dt)
    band = pos2 + y * dt * dt / 6.0
    jc = 2.0 * y / dt  # the chatter's jerks are +-jc
    vc = y * dt / 4.0  # its velocity peaks +-vc
    a_s, j_s, v_s = lim.acc_span, lim.jerk_span, lim.vel_span
    up_band, down_band = _position_terms(lim, jnp.minimum(pos2, band), jnp.maximum(pos2, band))
    # In the park (from x to y) y and its jerk fall as x grows, so the park's
    # jerk terms swap lists (y's own bounds are among the chatter's terms
    # below); its velocity and position peaks rise with x, as the interval's.
    park_rising = [rising1[2], rising1[3], falling1[1]]  # peaks above; jerk below jerk_min
    park_falling = [falling1[2], falling1[3], rising1[1]]  # peaks below; jerk above jerk_max
    rising = _worst(rising0 + park_rising + [
        up_band, (lim.acc_min - y) / a_s, (-y - lim.acc_max) / a_s,
        (lim.jerk_min - jc) / j_s, (-jc - lim.jerk_max) / j_s,
        (lim.vel_min - vc) / v_s, (-vc - lim.vel_max) / v_s,
    ], shape)
    falling = _worst(falling0 + park_falling + [
        down_band, (y - lim.acc_max) / a_s, (lim.acc_min + y) / a_s,
        (jc - lim.jerk_max) / j_s, (lim.jerk_min + jc) / j_s,
        (vc - lim.vel_max) / v_s, (lim.vel_min + vc) / v_s,
    ], shape)
    return rising, falling


def _bisect(accept, good: jax.Array, bad: jax.Array, iterations: int):
    """``(good, bad)`` after ``iterations`` halvings of the bracket (either
    order; ``accept(good)`` assumed, ``accept(bad)`` not): ``good`` is
    always an accepted point or the start."""

    def body(_, carry):
        g, b = carry
        m = 0.5 * (g + b)
        ok = accept(m)
        return jnp.where(ok, m, g), jnp.where(ok, b, m)

    return jax.lax.fori_loop(0, iterations, body, (good, bad))


def _best_park(lim: _Limits, dt, pos, vel, acc):
    """``(x0, m0)``: the setpoint whose park-and-chatter continuation has the
    least worst excess ``m0`` (a fraction of the span; <= 0 inside every
    limit), both of the state's shape. The rising part minus the falling
    part rises with ``x``, so the best setpoint is where it changes sign:
    bisected (:data:`BEST_ITERATIONS`), and the better of the final
    bracket's two ends is returned, so ``m0`` is the excess of an actual
    continuation, never below the least."""
    def parts(x):
        return _park_chatter_parts(lim, dt, pos, vel, acc, x)

    def left_of_best(x):
        rising, falling = parts(x)
        return rising < falling

    a, b = _bisect(left_of_best, lim.acc_min, lim.acc_max, BEST_ITERATIONS)
    ma, mb = jnp.maximum(*parts(a)), jnp.maximum(*parts(b))
    return jnp.where(ma <= mb, a, b), jnp.minimum(ma, mb)


def _check_float64(pos, vel, acc, caller: str = "chatter range") -> None:
    """``ValueError`` unless the state computes in float64 (static, so also
    checked under ``jit``); ``caller`` names the function in the message."""
    dtype = np.dtype(_float_dtype(pos, vel, acc))
    if dtype != np.dtype(np.float64):
        raise ValueError(f"{caller}: float64 only (pos, vel, acc compute in {dtype}; "
                         "enable jax_enable_x64 and pass float64): the chatter range's "
                         "levels (CHATTER_LEVEL) are below float32 rounding")


def parking_excess(limits: JointLimits, dt, pos, vel, acc):
    """Least worst excess, over all next setpoints, of a park-and-chatter
    continuation from the state, as a fraction of the limits' spans (<= 0:
    parkable inside every limit). Shapes and dtypes as
    :func:`chatter_acceleration_range_with_status`; a diagnostic."""
    _check_inputs(limits, dt, pos=pos, vel=vel, acc=acc)
    _check_float64(pos, vel, acc)
    return _parking_excess(limits, dt, pos, vel, acc)


@jax.jit
def _parking_excess(limits, dt, pos, vel, acc):
    """:func:`parking_excess` after validation (jitted once per signature)."""
    lim, dt, pos, vel, acc = _setup(limits, dt, pos, vel, acc)
    return _best_park(lim, dt, pos, vel, acc)[1]


def _setup(limits, dt, pos, vel, acc):
    """``(limits, dt, pos, vel, acc)``: all cast to the state's float dtype
    and broadcast to the common shape of state, dt and limits."""
    dtype = _float_dtype(pos, vel, acc)
    pos, vel, acc = (jnp.asarray(v, dtype) for v in (pos, vel, acc))
    dt = jnp.asarray(dt, dtype)
    shape = jnp.broadcast_shapes(pos.shape, vel.shape, acc.shape, dt.shape,
                                 *(jnp.shape(v) for v in vars(limits).values()))
    b = lambda v: jnp.broadcast_to(v, shape)  # noqa: E731
    return _prepared(limits, shape, dtype), b(dt), b(pos), b(vel), b(acc)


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

    Same arguments, shapes (``(..., n_joints)``, rad, rad/s, rad/s^2, dt in
    s) and statuses as :func:`jaxsafe.safe_acceleration_range_with_status`.
    Where the state is finite and parkable (its best park's excess at most
    :data:`LEVEL_CAP`, and that park's first setpoint accepted at the
    state's level), every setpoint in ``[acc_lo, acc_hi]`` keeps every limit
    over the interval to within that level (at most ``LEVEL_CAP`` of the
    span) and leads to a parkable state, and the status is OK. Elsewhere the
    base range is returned, with its status and ``Status.NOT_PARKABLE``.
    float64 only (``ValueError`` otherwise); works under ``jit`` and
    ``vmap``; not differentiable (differentiating it raises ``TypeError``).
    """
    _check_inputs(limits, dt, pos=pos, vel=vel, acc=acc)
    _check_float64(pos, vel, acc)
    return _chatter_with_status(limits, dt, pos, vel, acc)


def chatter_acceleration_range(limits: JointLimits, dt, pos, vel, acc):
    """:func:`chatter_acceleration_range_with_status` without the status."""
    lo, hi, _ = chatter_acceleration_range_with_status(limits, dt, pos, vel, acc)
    return lo, hi


@functools.partial(jax.jit, static_argnames="solver")
def _chatter_with_status(limits, dt, pos, vel, acc, solver: Solver = DEFAULT_SOLVER):
    """:func:`chatter_acceleration_range_with_status` after validation
    (``solver``: the base range's, where it falls back)."""
    return _chatter_and_base(limits, dt, pos, vel, acc, solver)[0]


def _chatter_and_base(limits, dt, pos, vel, acc, solver: Solver):
    """``(chatter, base)``: the chatter range's ``(lo, hi, status)`` and the
    base range's, which it falls back to, both broadcast to the full shape
    (:mod:`jaxsafe.tight` takes either without solving the base twice)."""
    lim, dt, pos, vel, acc = _setup(limits, dt, pos, vel, acc)
    x0, m0 = _best_park(lim, dt, pos, vel, acc)
    level = jnp.clip(m0 + LEVEL_STEP, CHATTER_LEVEL, LEVEL_CAP)

    def accept(x):
        pos1, vel1 = step(pos, vel, acc, x, dt)
        m1 = _best_park(lim, dt, pos1, vel1, x)[1]
        return jnp.maximum(_interval_excess(lim, dt, pos, vel, acc, x), m1) <= level

    # A non-finite state (on a continuous joint an infinite position has no
    # position term to turn NaN) is never parkable.
    finite = jnp.isfinite(pos) & jnp.isfinite(vel) & jnp.isfinite(acc)
    parkable = finite & (m0 <= LEVEL_CAP) & accept(x0)

    def end(bound):
        return jnp.where(accept(bound), bound, _bisect(accept, x0, bound, END_ITERATIONS)[0])

    hi, lo = end(lim.acc_max), end(lim.acc_min)
    base = base_lo, base_hi, base_status = _range_with_status(limits, dt, pos, vel, acc,
                                                              solver=solver)
    lo = _not_differentiable(jnp.where(parkable, lo, base_lo))
    hi = _not_differentiable(jnp.where(parkable, hi, base_hi))
    status = jnp.where(parkable, jnp.int32(Status.OK), base_status | Status.NOT_PARKABLE)
    return (lo, hi, status), base
