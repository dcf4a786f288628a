"""A wider safe range: certify the next state with the safe range itself.

:func:`jaxsafe.safe_acceleration_range` accepts a next setpoint ``x`` when a
*certificate continuation* after it (a fixed braking profile, crossing zero at
most once) keeps every limit. At long steps (1 to 2.5 Hz) the exact range also
holds setpoints whose only safe continuations overshoot or chatter, which no
such certificate follows (``benchmarks/tightness.py``). One step of lookahead
covers one more change of direction: ``x`` is accepted when

* the interval to ``x`` keeps the position and velocity limits at every
  instant (exact peaks), and
* the state one step later, ``(pos1, vel1, x)``, has a non-empty safe range
  with status OK, at least ``WIDTH_MARGIN`` of the acceleration span wide,
  and so do the states that either end of that range leads to.

Every setpoint the base range accepts passes both (its certificate's next
setpoint lies in the next range), so the lookahead range contains the base
range; the base range stays the starting point of each end's bracket, so the
result is never narrower.

Guarantee: each accepted end leaves a state whose own safe range is non-empty
with status OK, and so do that range's ends. Experimental, with two known
defects (``xfail`` tests in ``tests/test_lookahead.py``, measured at 1 Hz on
616 joint states of a random iiwa rollout):

* the accepted setpoints are not always one interval: on 44 of those states,
  setpoints strictly inside the range lead to a next range one of whose
  ends leads to a flagged or empty state; the continuous-time rollouts of
  the tests did not meet one. All such setpoints lie outside the base
  range; the states they lead to are base-OK states from which the base
  range itself is not safe (its end leads to an EMPTY state, a true dead
  end at 33 of 223; ``jaxsafe.certificates``, "Why no dead ends"), so checking
  more setpoints would not make the extension sound;
* the implicit gradients at the roots do not match central differences
  (530 of 616 ends); they are finite. Not the bracket's convergence alone
  (session 28, same 616 states): at 12 iterations the returned ends stop
  short of the boundary (residual there -2e-3 at the median, as a fraction
  of the span); at 40 they reach it, and 1152 of 1232 ends then sit on a
  jump of the residual (a next state's status flips to flagged), where the
  implicit function theorem does not apply. A residual made continuous
  there (each next state's excess over the flag level added) removed the
  jumps, yet with 40 iterations 379 of 471 smooth ends (derivative in
  ``pos``) still differed: the cause is elsewhere and not found.

``benchmarks/tightness.py`` checks the range against the exact one.

Cost: each bracketing iteration evaluates the base range at the candidates'
next states and at the states after that range's ends (both ends at once):
85x the base range's time per call (``benchmarks/lookahead_cost.py``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsafe.certificates import sides
from jaxsafe.kinematics import interval_extrema, step
from jaxsafe.limits import JointLimits
from jaxsafe.ranges import (
    Status,
    _check_inputs,
    _float_dtype,
    _range_from_sides,
    _range_with_status,
)
from jaxsafe.search import search_bounds
from jaxsafe.tolerances import FEASIBILITY_TOL

__all__ = ["lookahead_acceleration_range", "lookahead_acceleration_range_with_status",
           "LOOKAHEAD_ITERATIONS", "WIDTH_MARGIN"]

def _bracket(g, xl, gl, xh, gh, iterations: int, unroll: bool):
    """Accepted end of ``[xl, xh]`` after ``iterations`` bracketing steps.

    (The base range's search until session 24; its residual has one part,
    so the base range's :func:`jaxsafe.search._regula_falsi_on_parts` would not
    help it.)

    ``g`` is accepted where ``<= 0``; the invariant ``gl <= 0 < gh`` (values of
    ``g`` at the ends, or any such pair for a dummy bracket) is kept, so the
    returned ``xl`` is always an accepted point or the given start. A
    bisection and an Illinois step (regula falsi) alternate: the bracket at
    least halves every two iterations even where ``g`` is flat or kinked, and
    shrinks superlinearly where it is smooth. ``iterations`` is even.
    """

    def iterate(carry, secant_step: bool):
        xl, gl, xh, gh, last = carry  # invariant: gl <= 0 < gh
        if secant_step:  # Illinois (regula falsi)
            x = jnp.clip(xh - gh * (xh - xl) / (gh - gl), xl, xh)
        else:
            x = 0.5 * (xl + xh)
        gx = g(x)
        ok = gx <= 0
        # Illinois: halve the weight of an end that was kept twice in a row.
        gh_new = jnp.where(ok & (last == 1), gh / 2.0, gh)
        gl_new = jnp.where(~ok & (last == -1), gl / 2.0, gl)
        return (jnp.where(ok, x, xl), jnp.where(ok, gx, gl_new),
                jnp.where(ok, xh, x), jnp.where(ok, gh_new, gx),
                jnp.where(ok, 1, -1).astype(jnp.int32))

    def body(_, carry):
        return iterate(iterate(carry, secant_step=False), secant_step=True)

    carry = (xl, gl, xh, gh, jnp.zeros(jnp.shape(xl), jnp.int32))
    return jax.lax.fori_loop(0, iterations // 2, body, carry, unroll=unroll)[0]


# Bracketing iterations per end (:func:`_bracket`: bisection and Illinois steps
# alternate). The residual is smooth where the next range's width closes,
# so 12 leave each end well inside the base solver's own convergence
# (benchmarks/tightness.py measures the result).
LOOKAHEAD_ITERATIONS = 12

# The next state's range must keep at least this fraction of the acceleration
# span (acc_max - acc_min): an end chosen where it closes exactly would leave
# a range of width 0, which the rounding of the next state (a few ulps of the
# state, times the range's slope) could turn empty. 1e-9 is 1e7 ulps of
# float64 (the only dtype supported, see below) and costs 1e-9 of the width.
WIDTH_MARGIN = {np.dtype(np.float64): 1e-9}


def lookahead_acceleration_range_with_status(limits: JointLimits, dt, pos, vel, acc):
    """Safe range of the next acceleration setpoint with one step of lookahead.

    Same arguments, shapes, dtypes and status as
    :func:`jaxsafe.safe_acceleration_range_with_status`, whose range this one
    contains; see the module docstring for what is accepted and the guarantee.
    Where the base status is not OK the base result is returned unchanged.
    float64 only (a ``ValueError`` otherwise): in float32, 1 Hz bang-bang
    rollouts reached flagged states, not yet understood.
    Works under ``jit`` and ``vmap``; validated eagerly like the base
    function. Differentiable, but its gradients are known to be wrong (see
    the module docstring): use the base range to differentiate.
    """
    _check_inputs(limits, dt, pos=pos, vel=vel, acc=acc)
    dtype = _float_dtype(pos, vel, acc)
    if np.dtype(dtype) != np.dtype(np.float64):  # static, so also checked under jit
        raise ValueError(f"lookahead range: float64 only (pos, vel, acc are {np.dtype(dtype)}); "
                         "float32 bang-bang rollouts at 1 Hz reached flagged states")
    return _lookahead_with_status(limits, dt, pos, vel, acc)


def lookahead_acceleration_range(limits: JointLimits, dt, pos, vel, acc):
    """:func:`lookahead_acceleration_range_with_status` without the status."""
    lo, hi, _ = lookahead_acceleration_range_with_status(limits, dt, pos, vel, acc)
    return lo, hi


def _setup(limits, dt, pos, vel, acc):
    """Dtype-cast state, both sides' views broadcast to the state's shape.

    Returns ``(dtype, upper, lower, dt, pos, vel, acc)``, the ``prepared``
    argument of the functions below: computed once per call, so that the
    sides (with their brake-scale bisection) are not recomputed at every
    evaluation of the residual.
    """
    dtype = _float_dtype(pos, vel, acc)
    pos, vel, acc = (jnp.asarray(v, dtype) for v in (pos, vel, acc))
    dt = jnp.asarray(dt, dtype)
    upper, lower = sides(limits, dt, dtype)
    shape = jnp.broadcast_shapes(pos.shape, vel.shape, acc.shape, dt.shape, upper.a_max.shape)
    cast = lambda t: jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, shape), t)  # noqa: E731
    return dtype, cast(upper), cast(lower), *cast((dt, pos, vel, acc))


def _residual(limits, dt, pos, vel, acc, x):
    """:func:`_residual_at` from the raw arguments (differentiable in all)."""
    return _residual_at(_setup(limits, dt, pos, vel, acc), x)


def _residual_at(prepared, x):
    """Acceptance residual of candidate ``x`` (accepted where ``<= 0``).

    The largest of: the interval's worst excess over the (dtype-tightened)
    position and velocity limits, as a fraction of their span, less half the
    acceptance tolerance; ``WIDTH_MARGIN`` less the next range's width, as a
    fraction of the acceleration span, and the same for the ranges after the
    next range's two ends; 1 where any of those statuses is not OK.
    ``x`` may carry extra leading axes over the state; ``prepared`` is
    :func:`_setup`'s result.
    """
    dtype, upper, lower, dt, pos, vel, acc = prepared
    ext = interval_extrema(pos, vel, acc, x, dt)
    r_int = jnp.maximum((ext.vel_max - upper.v_lim) / upper.v_scale,
                        (-ext.vel_min - lower.v_lim) / lower.v_scale)
    r_int = jnp.maximum(r_int, jnp.where(upper.p_finite,
                                         (ext.pos_max - upper.p_lim) / upper.p_scale, -1.0))
    r_int = jnp.maximum(r_int, jnp.where(lower.p_finite,
                                         (-ext.pos_min - lower.p_lim) / lower.p_scale, -1.0))
    pos1, vel1 = step(pos, vel, acc, x, dt)
    lo1, hi1, status1 = _range_from_sides(upper, lower, dt, pos1, vel1, x)
    # The next range's own ends must leave non-empty ranges too: the base
    # range is checked for dead ends only on the states it reaches itself, and
    # a state reached through a widened end can sit where each side accepts a
    # setpoint that the two sides' continuations cannot share (at 1 Hz,
    # bang-bang rollouts went EMPTY one step after such a state).
    ends1 = jnp.stack([lo1, hi1])
    pos2, vel2 = step(pos1, vel1, x, ends1, dt)
    lo2, hi2, status2 = _range_from_sides(upper, lower, dt, pos2, vel2, ends1)
    span = upper.a_max + lower.a_max
    margin = WIDTH_MARGIN[np.dtype(dtype)]
    r_width = jnp.maximum((lo1 - hi1) / span, ((lo2 - hi2) / span).max(axis=0)) + margin
    r = jnp.maximum(r_int - 0.5 * FEASIBILITY_TOL[np.dtype(dtype)], r_width)
    ok = (status1 == Status.OK) & (status2 == Status.OK).all(axis=0)
    return jnp.where(ok, r, jnp.maximum(r, 1.0))


def _brackets(prepared, lo, hi):
    """Each end's bracket in its side's (mirrored for the lower end) coordinate.

    Returns ``(sign, start, cap)``, stacked ``(2, ...)`` (upper end first):
    the base end and the closed-form bound on any safe setpoint (valid for
    every continuation, not only the certificates), inside the jerk and
    acceleration bounds. Candidates are ``sign * y`` for ``y`` in
    ``[start, cap]``.
    """
    dtype, upper, lower, dt, pos, vel, acc = prepared
    start = jnp.stack([hi, -lo])
    caps = jnp.stack([search_bounds(upper, dt, pos, vel, acc)[2],
                      search_bounds(lower, dt, -pos, -vel, -acc)[2]])
    sign = jnp.array([1.0, -1.0], dtype).reshape((2,) + (1,) * pos.ndim)
    return sign, start, jnp.maximum(caps, start)


def _extended(prepared, lo, hi, status):
    """``(y, case)`` per end, stacked ``(2, ...)``: the end in side coordinates;
    case 0 a root of the residual, 1 the cap, 2 the base end kept."""
    sign, start, cap = _brackets(prepared, lo, hi)

    def g(y):
        return _residual_at(prepared, sign * y)

    both = g(jnp.stack([start, cap]))  # one base evaluation for both ends' ends
    g_start, g_cap = both[0], both[1]
    usable = (status == Status.OK) & (cap > start)
    cap_ok = usable & (g_cap <= 0)
    bracketed = usable & (g_start <= 0) & (g_cap > 0)
    gl = jnp.where(bracketed, g_start, -1.0)
    gh = jnp.where(bracketed, g_cap, 1.0)
    y = _bracket(g, start, gl, jnp.where(bracketed, cap, start), gh, LOOKAHEAD_ITERATIONS,
                 unroll=False)
    case = jnp.where(cap_ok, 1, jnp.where(bracketed, 0, 2)).astype(jnp.int32)
    y = jnp.where(case == 1, cap, jnp.where(case == 0, y, start))
    return y, case


@jax.custom_jvp
def _ends(limits, dt, pos, vel, acc):
    """``(lo, hi, status)`` with lookahead; status as a float (custom_jvp)."""
    prepared = _setup(limits, dt, pos, vel, acc)
    lo, hi, status = _range_from_sides(*prepared[1:])
    y, _ = _extended(prepared, lo, hi, status)
    return -y[1], y[0], status.astype(lo.dtype)


@_ends.defjvp
def _ends_jvp(primals, tangents):
    limits, dt, pos, vel, acc = primals
    (lo, hi, status), (t_lo, t_hi, _) = jax.jvp(_range_with_status, primals, tangents)
    prepared = _setup(limits, dt, pos, vel, acc)
    y, case = _extended(prepared, lo, hi, status)
    y = jax.lax.stop_gradient(y)
    # Cap: its own derivative. Root: implicit function theorem on the residual,
    # dg = g_y dy + g_args d(args) = 0.
    t_base = jnp.stack([t_hi, -t_lo])
    _, (_, _, t_cap) = jax.jvp(lambda *a: _brackets(_setup(*a), lo, hi), primals, tangents)
    sign = jnp.array([1.0, -1.0], y.dtype).reshape((2,) + (1,) * (y.ndim - 1))
    _, g_args = jax.jvp(lambda *a: _residual(*a, sign * y), primals, tangents)
    _, g_y = jax.jvp(lambda v: _residual_at(prepared, sign * v), (y,),
                     (jnp.ones_like(y),))
    slope_ok = g_y > 0
    t_root = jnp.where(slope_ok, -g_args / jnp.where(slope_ok, g_y, 1.0), 0.0)
    t_y = jnp.where(case == 1, t_cap, jnp.where(case == 0, t_root, t_base))
    out = (-y[1], y[0], status.astype(lo.dtype))
    return out, (-t_y[1], t_y[0], jnp.zeros_like(lo))


@jax.jit
def _lookahead_with_status(limits, dt, pos, vel, acc):
    dtype = _float_dtype(pos, vel, acc)
    pos, vel, acc = (jnp.asarray(v, dtype) for v in (pos, vel, acc))
    lo, hi, status = _ends(limits, jnp.asarray(dt, dtype), pos, vel, acc)
    return lo, hi, status.astype(jnp.int32)
