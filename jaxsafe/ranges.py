"""Safe ranges for the next acceleration setpoint of each joint.

Given a joint state ``(pos, vel, acc)`` at a decision step and ``dt`` (s)
between steps, :func:`safe_acceleration_range` returns ``(acc_lo, acc_hi)``
such that every next setpoint in the range keeps the joint inside all its
limits *in continuous time* over the coming interval, and leaves it in a state
from which a safe range exists again.

How the upper end is found (the lower end is the same computation on the
mirrored joint, ``-pos, -vel, -acc`` with the limits swapped and negated):
a candidate ``x`` for the next setpoint is accepted when the interval to it
and a certificate continuation after it stay below ``vel_max`` and
``pos_max`` at every instant:

* velocity certificate: the acceleration ramps down at the fastest jerk; in
  the interval where it crosses zero it goes no lower than the *rebound
  floor*, the lowest setpoint from which a careful return (ramp back to exactly
  0 at the fastest jerk) still keeps the velocity above ``vel_min`` and above
  the speed from which the opposite side could still stop before ``pos_min``
  (:func:`_rebound_velocity`); its peak is exact;
* position certificate: the acceleration ramps down at the fastest jerk to the
  *brake floor* ``-b`` and holds it until the velocity crosses zero; ``b`` is
  the largest braking whose worst rebound keeps ``vel >= vel_min``, scaled
  down together with the opposite side's floor where a rebound plus the
  opposite stop would not fit in the position span (:func:`_sides`); the peak
  position is the exact maximum of the cubic pieces;
* return certificate (also for the position, whichever peaks lower): one step
  down to a setpoint chosen for this state (fastest ramp, but not below the
  rebound floor, ``a_min`` or ``-j_up``), one step back to 0, counted where the
  velocity then ends at or below 0. Where the brake floor, sized for the worst
  state, brakes too gently (long steps: ``b`` is 0.2-0.4 of ``-a_min`` at
  2.5 Hz for the iiwa), this one brakes as hard as the rebound allows
  (``benchmarks/tightness.py``).

Why no dead ends: the setpoint accepted now promises its certificate; one
step later the certificate's next setpoint (:func:`_certificate_tail`) is
accepted by this side by construction, and the floors above make the opposite
side accept it too. This is verified, not proven in general: by the rollouts
of ``tests/test_safety.py`` (1 Hz to 1 kHz) and ``benchmarks/safety_campaign.py``,
all from rest. It does not hold from every state with status OK: each side's
certificate keeps only that side's limits, and where the two continue
differently no single continuation may keep both. Found at 1 Hz from a state
the experimental lookahead range led to (joint moving fast toward ``pos_min``:
the lower side's return overshoots ``vel_max`` because its rebound floor is
unattainable, the upper side's ramp-down would cross ``pos_min``); the range's
lower end there is 3.9e-5 rad/s^2 below the exact one and leads to a dead end
(``tests/test_safety.py``, ``xfail``).

The residual rises with ``x`` on almost every state; the largest accepted
``x`` inside the jerk and acceleration bounds is found by a bracketing root
finder (:func:`_illinois_on_parts`) that only ever returns an accepted point,
so the guarantee does not depend on convergence (convergence only affects how
tight the range is). Where the residual is not monotone (a step count of a
certificate changes and its peak drops), the root found can lie above a
rejected sliver: on 1 of 280 000 iiwa ends of random 1 Hz rollouts (none of
280 000 at 2.5, 4, 10 and 20 Hz; a scratch scan of each range on 600
setpoints), a sliver 1e-4 rad/s^2 wide, 1.6e-3 below the exact range's end,
so safe (the exact set of safe setpoints is an interval: every limit at
every instant is a linear constraint on the setpoints), and its setpoints
lead to states with status OK (``tests/test_safety.py`` pins that state).
The search before session 24 returned the lower root there. Gradients use the
implicit function theorem at the root (:func:`jax.custom_jvp`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsafe._generated import kinematics as gen
from jaxsafe.blockwise import blockwise
from jaxsafe.kinematics import interval_extrema, safe_sqrt, step
from jaxsafe.limits import JointLimits, _check_dt, _is_concrete

__all__ = [
    "Solver",
    "Status",
    "safe_acceleration_range",
    "safe_acceleration_range_with_status",
    "safe_velocity_range",
    "safe_position_range",
    "action_to_acceleration",
    "acceleration_to_action",
]


class Status:
    """Bit flags returned per joint by :func:`safe_acceleration_range_with_status`.

    ``OK``: the range is safe. ``UPPER_UNRECOVERABLE`` / ``LOWER_UNRECOVERABLE``:
    no setpoint keeps an upper / lower limit (the state was already outside
    what is recoverable); the range collapses to the strongest correction the
    jerk allows. ``EMPTY``: each side alone is recoverable but not both;
    the range collapses to their midpoint. ``NONFINITE``: an input was NaN or
    infinite; the range collapses to the current acceleration clipped into
    the acceleration limits (0 if that is not finite either).
    """

    OK = 0
    UPPER_UNRECOVERABLE = 1
    LOWER_UNRECOVERABLE = 2
    EMPTY = 4
    NONFINITE = 8


class Solver(NamedTuple):
    """How the range's root finder runs: speed and compile time, never safety.

    Every setting returns only accepted setpoints (the solve keeps an accepted
    end of its bracket); ``iterations`` also sets how close an end comes to
    its root, so how tight the range is and whether the implicit-function
    gradient is the derivative of the returned point. Passed as
    ``solver=`` to :func:`safe_acceleration_range_with_status` and the
    functions built on it. A hashable value, so a static argument of
    ``jax.jit``: another setting is another program, never a stale trace.

    Fields (the measurements behind each default are in the comments below):
      iterations: root-finder iterations (Illinois steps), an int >= 0.
      unroll: the iterations unrolled (``True``), as a loop (``False``) or a
        loop of ``k`` iterations per trip (an int ``k >= 2``); XLA only.
      kernel: where each side's solve runs: ``"xla"`` (XLA's fusion of the
        elementwise program), ``"pallas"`` (one Pallas kernel per block of
        joints, :mod:`jaxsafe.blockwise`), ``"interpret"`` (that kernel in
        Pallas' interpreter, any backend) or ``"auto"`` (``"pallas"`` when
        lowered for a CUDA GPU, ``"xla"`` elsewhere).
      compact: under ``jax.vmap``, the XLA program flattens the batch into one
        solve and runs the root finder only where the closed-form cap or the
        start does not give the end (:func:`_vmappable_solver`).
      chunk: elements per compacted chunk, an int >= 1.
    """

    # Iterations of the root finder (:func:`_illinois_on_parts`: Illinois steps on
    # the residual's part that is largest at the rejected end) inside [start,
    # closed-form cap]. Enough that every end the solve calls a root is one, and
    # the implicit-function gradient of _upper_end_jvp is the derivative of the
    # returned point: benchmarks/solver_convergence.py (53 760 ends per
    # frequency, against 40 iterations of the same search) finds, at 14, no end
    # short of the root by more than 1e-12 of the span at 1, 2.5, 4, 10, 20 and
    # 240 Hz (largest shortfall 2.9e-12 rad/s^2); at 12, 18 ends short by more
    # than 1e-12 and 1 by more than 1e-9. The search before session 24
    # alternated a bisection with an Illinois step on the whole residual: it
    # needed 24 iterations, and still left 3 / 20 ends at 1 / 2.5 Hz more than
    # 1e-12 short (results/solver_convergence_cpu.md at 430b3c4). Throughput
    # (benchmarks/solver_variants.py, 4096 x 7 at 4 Hz, 2-core CPU, session 24,
    # two rounds alternating with the search of then; results/
    # solver_variants_cpu_s24.md and _s24_before.md): 14 of these iterations ran
    # 1.03x to 1.28x (float32) and 1.17x to 1.31x (float64) as fast as its 24,
    # and compiled in 17 to 18 s against 28 to 29 s.
    iterations: int = 14

    # The iterations are unrolled, so that XLA can fuse each side's whole solve
    # (closed-form cap, residuals, bracketing) into one elementwise kernel with no
    # intermediate arrays. As a loop (lax.fori_loop) the 24 iterations ran at
    # 0.18x the unrolled 12's float32 throughput; unrolled, at 0.70x, compiling
    # in 31 s against 17 s (benchmarks/solver_variants.py, session 20, 2-core
    # Intel Xeon, 4096 x 7 at 4 Hz; results/solver_variants_cpu.md). Partly
    # unrolled loops (2, 3 or 6 iteration pairs per trip) are no better than the
    # rolled one: 0.22 to 0.31x in float32, though they compile in 10 to 21 s
    # against 22 s (session 21, results/solver_variants_cpu_partial.md). The
    # price of full unrolling is compile time inside a lax.scan: a process that
    # rolls out the states and compiles the range took 115 s unrolled against
    # 37 s rolled; the test suite compiles the solve inside many such scans.
    # Fusion needs one more thing: the ends and flags of both sides leave as one
    # stacked array behind an optimization barrier (see
    # :func:`safe_acceleration_range_with_status`). With several separate outputs
    # XLA:CPU split the solve into dozens of kernels and recomputed shared parts
    # for each output, 3x the work (benchmarks/throughput.py measures the result).
    # The rolled loop solves both sides in one solve (:func:`_both_ends_in_one_solve`).
    unroll: bool | int = True

    # Where each side's solve runs: "xla" (the elementwise program above, fused by
    # XLA), "pallas" (the same program as one Pallas kernel per block of joints,
    # :mod:`jaxsafe.blockwise`), "interpret" (that kernel in Pallas' interpreter,
    # for tests on any backend), or "auto": "pallas" when lowered for a CUDA GPU,
    # "xla" elsewhere. On an H200 XLA:GPU's fusion of the solve ran 22x slower
    # than the kernel (benchmarks/kernels.py; its program is 5.5x larger, which
    # points at intermediates recomputed across fusions); the kernel keeps them
    # in registers. "auto" in a process without a CUDA backend traces the "xla"
    # program alone (:func:`_has_cuda`): to lower for a CUDA GPU from such a
    # process (ahead of time), set "pallas".
    kernel: str = "auto"

    # Vmapped calls (environments stepped by jax.vmap, 7 joints per copy): the XLA
    # program flattens the batch into the elements of one solve and compacts it
    # (:func:`_vmappable_solver`). A first pass decides every side whose end the
    # closed-form cap or the start gives; only the rest (the start accepted, the
    # cap rejected) run the root finder, gathered into chunks of ``chunk``
    # elements (:func:`_compacted`, a loop over the chunks they fill). On
    # reachable iiwa states (benchmarks/throughput.py's) the search runs on 1.0 /
    # 0.84 / 0.59 / 0.22 / 0.10 / 0.0 of the sides at 1 / 2.5 / 4 / 10 / 20 /
    # 240 Hz. The kinematic velocity task, 2048 environments (2-core Intel
    # Xeon, session 25, benchmarks/env_throughput.py against its --plain peer,
    # results/env_throughput_cpu_vmap_s25*.md): 1.38e5 against 2.17e4 decision
    # steps/s at 20 Hz, compiled in 33 against 62 s; scratch runs on a shared
    # machine: 8.5e4 against 2.8e4 at 4 Hz, 2.2e5 against 2.6e4 at 240 Hz.
    # Unbatched calls keep the plain program: the chunks run on one core, and on
    # 4096 x 7 float32 states the compacted solve took 18.3 against 26.6 ms at
    # 20 Hz but 41.8 against 26.2 ms at 4 Hz, and compiled slower (20 to 26
    # against 13 to 16 s), which a test suite pays in every program.
    compact: bool = True
    chunk: int = 1024  # elements per chunk: each chunk is one fused kernel


KERNELS = ("auto", "xla", "pallas", "interpret")  # the values of Solver.kernel
DEFAULT_SOLVER = Solver()  # immutable: a caller changes settings by passing its own


def _check_solver(solver) -> Solver:
    """``solver`` validated eagerly (``ValueError`` naming the field)."""
    if not isinstance(solver, Solver):
        raise ValueError(f"solver must be a jaxsafe.Solver, got {type(solver).__name__}")

    def is_int(v):
        return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))

    if not (is_int(solver.iterations) and solver.iterations >= 0):
        raise ValueError(f"solver.iterations must be an int >= 0, got {solver.iterations!r}")
    if not (isinstance(solver.unroll, (bool, np.bool_))
            or (is_int(solver.unroll) and solver.unroll >= 1)):
        raise ValueError(f"solver.unroll must be a bool or an int >= 1, got {solver.unroll!r}")
    if solver.kernel not in KERNELS:
        raise ValueError(f"solver.kernel must be one of {KERNELS}, got {solver.kernel!r}")
    if not isinstance(solver.compact, (bool, np.bool_)):
        raise ValueError(f"solver.compact must be a bool, got {solver.compact!r}")
    if not (is_int(solver.chunk) and solver.chunk >= 1):
        raise ValueError(f"solver.chunk must be an int >= 1, got {solver.chunk!r}")
    unroll = solver.unroll
    if is_int(unroll):  # k iterations per trip; 1 per trip is the rolled loop
        unroll = int(unroll) if unroll > 1 else False
    else:
        unroll = bool(unroll)
    return Solver(int(solver.iterations), unroll, solver.kernel, bool(solver.compact),
                  int(solver.chunk))


def _solver_of(solver, unroll) -> Solver:
    """The public functions' ``solver=`` and ``unroll=`` as one validated
    :class:`Solver` (``unroll``, where given, overrides ``solver.unroll``)."""
    solver = DEFAULT_SOLVER if solver is None else solver
    solver = _check_solver(solver)
    return solver if unroll is None else solver._replace(unroll=bool(unroll))

# The root finder accepts a candidate only when its worst residual (a violation
# as a fraction of the limit's span, vel_max - vel_min or pos_max - pos_min) is
# <= tol / 2. A state is flagged unrecoverable only when even the strongest
# correction has a residual above this tolerance: re-evaluating the same
# accepted continuation one step later rounds differently (a few dozen
# operations), and a state exactly on a limit (at rest at pos_max) must not be
# flagged. The tolerance bounds the violation a flagged-free run can reach; it is far below
# the guarantee checked by the tests (1e-9 of the span in float64, 1e-4 in
# float32).
FEASIBILITY_TOL = {np.dtype(np.float32): 64 * float(np.finfo(np.float32).eps),
                   np.dtype(np.float64): 64 * float(np.finfo(np.float64).eps)}


# The float32 policy. In float32 an accepted setpoint may still break a limit
# by up to FEASIBILITY_TOL of its span (the certificate residual is evaluated
# in float32), and the state it starts from is one rounding off the exact
# integration of the setpoints (given :func:`jaxsafe.kinematics.step_compensated`,
# which :func:`jaxsafe.rollout` uses). So in float32 the position and velocity
# limits are tightened by LIMIT_MARGIN of their span before anything else, and
# the jerk bounds by the same fraction (the setpoint ``acc + jerk dt`` rounds up
# by at most an ulp): twice the tolerance covers the tolerance plus 64 ulps of
# state rounding, so what float32 rounding leaves stays inside the true limits.
# Its cost in range width is measured by ``benchmarks/float32_policy.py``. A
# state is flagged unrecoverable only beyond tol past the *untightened* limits,
# so a joint at rest exactly on its limit is not flagged. float64's own
# rounding (1e-14 of the span) needs no margin.
LIMIT_MARGIN = {np.dtype(np.float32): 2 * FEASIBILITY_TOL[np.dtype(np.float32)],
                np.dtype(np.float64): 0.0}

# The search aims below the acceptance level, by this fraction of
# FEASIBILITY_TOL: an end it returns (top, cap or root) has a residual of at
# most level - SEARCH_MARGIN * tol, tol / 4 at the lowest level, not the
# level itself. One step later that end's certificate tail is re-evaluated
# from the rounded state (the residual's own rounding is a few ulps of the
# span, about 1e-15 in float64 against tol / 4 = 3.6e-15), so it stays below
# the lowest level and the level does not creep up. Where the accepted start
# (certificate tail or bottom) is itself above the target, as in the float32
# margin band, the start is the end. Aimed at the level itself, the converged
# search of session 19 (24 iterations) broke two things: constant-action
# rollouts at 1 kHz reached flagged states, and a float32 joint at rest on
# its true limit (2 tol past the tightened one, where the level is the
# bottom's residual) took a sliver of positive setpoints whose residual
# rounds to that level (upper end +2.6e-4 rad/s^2). Cost: tol / 4 of the span
# in residual, far below any width the tests resolve.
SEARCH_MARGIN = 0.25


class _Side(NamedTuple):
    """One side of a joint's limits, seen as an upper side (mirrored for lower)."""

    p_lim: jnp.ndarray  # upper position limit (finite placeholder if continuous)
    p_finite: jnp.ndarray  # bool: the position limit exists
    p_scale: jnp.ndarray  # position span (1 if continuous)
    v_lim: jnp.ndarray  # upper velocity limit
    v_opp: jnp.ndarray  # the opposite (lower) velocity limit, < 0
    v_scale: jnp.ndarray  # velocity span
    a_min: jnp.ndarray  # acceleration floor (< 0)
    a_max: jnp.ndarray  # acceleration ceiling (> 0)
    j_dn: jnp.ndarray  # largest setpoint decrease per step, |jerk_min| dt
    j_up: jnp.ndarray  # largest setpoint increase per step, jerk_max dt
    brake: jnp.ndarray  # brake floor magnitude b (position certificate)
    brake_opp: jnp.ndarray  # the opposite side's brake floor


def _brake_floor(v_opp, j_up, dt, a_min):
    """Velocity-based brake floor: the worst rebound keeps ``vel >= v_opp``."""
    steps = jnp.maximum(jnp.ceil(gen.brake_floor_steps_real(v_opp, j_up, dt)), 1.0)
    return jnp.minimum(-a_min, gen.brake_floor(v_opp, j_up, dt, steps))


def _rebound_excursion(b, b_other, j_up, dt):
    """Upper bound (rad) on how far below its peak the position certificate
    takes the joint before the opposite side's certificate stops it.

    After the peak: the rest of the crossing interval and a careful return
    from ``-b`` (``n_b`` steps), at speeds up to ``R = dt (b + drop)``; then the
    opposite certificate ramps to its floor ``b_other`` (``n_o`` steps) and
    holds it, ``R^2 / (2 b_other)``.
    """
    n_b = jnp.ceil(b / j_up)
    drop = b * (n_b - 0.5) - j_up * n_b * (n_b - 1.0) / 2.0
    speed = dt * (b + drop)
    n_o = jnp.ceil(b_other / j_up)
    return speed * dt * (1.0 + n_b + n_o) + speed * speed / (2.0 * b_other)


# Bisection steps for the common scale of both brake floors (span-limited);
# 40 halvings leave the scale within 1e-12 of the largest that fits.
BRAKE_SCALE_ITERATIONS = 40


def _make_side(p_lim, p_opp, v_lim, v_opp, a_min, a_max, j_dn, j_up, brake,
               brake_opp) -> _Side:
    p_finite = jnp.isfinite(p_lim) & jnp.isfinite(p_opp)
    span = p_lim - p_opp
    p_scale = jnp.where(jnp.isfinite(span), span, 1.0)
    return _Side(jnp.where(p_finite, p_lim, 0.0), p_finite, p_scale, v_lim, v_opp,
                 v_lim - v_opp, a_min, a_max, j_dn, j_up, brake, brake_opp)


def _tightened(f: dict, margin: float) -> dict:
    """Limits moved inward by ``margin`` of their span (position and velocity;
    jerk scaled by ``1 - margin``); continuous joints stay continuous."""
    if margin == 0.0:
        return f
    out = dict(f)
    for name in ("pos", "vel"):
        lo, hi = f[f"{name}_min"], f[f"{name}_max"]
        span = hi - lo
        shift = jnp.where(jnp.isfinite(span), margin * span, 0.0)
        out[f"{name}_min"], out[f"{name}_max"] = lo + shift, hi - shift
    out["jerk_min"], out["jerk_max"] = (f["jerk_min"] * (1.0 - margin),
                                        f["jerk_max"] * (1.0 - margin))
    return out


def _sides(limits: JointLimits, dt, dtype) -> tuple[_Side, _Side]:
    """Upper and mirrored-lower views of the limits, with their brake floors.

    Each side's brake floor starts from its velocity-based value; where the
    rebound after braking at a position limit plus the opposite side's stop
    would not fit inside the position span (long steps, short spans), both
    floors are scaled down by a common factor, found by bisection, until it
    does: the opposite certificate then accepts the braking side's tail.
    """
    f = {k: jnp.asarray(v, dtype) for k, v in vars(limits).items()}
    f = _tightened(f, LIMIT_MARGIN[np.dtype(dtype)])
    dt = jnp.asarray(dt, dtype)
    j_dn, j_up = -f["jerk_min"] * dt, f["jerk_max"] * dt
    b_up = _brake_floor(f["vel_min"], j_up, dt, f["acc_min"])
    b_lo = _brake_floor(-f["vel_max"], j_dn, dt, -f["acc_max"])
    span = f["pos_max"] - f["pos_min"]

    def fits(scale):
        e_up = _rebound_excursion(scale * b_up, scale * b_lo, j_up, dt)
        e_lo = _rebound_excursion(scale * b_lo, scale * b_up, j_dn, dt)
        return jnp.maximum(e_up, e_lo) <= span  # always true for continuous joints

    def bisect(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        ok = fits(mid)
        return jnp.where(ok, mid, lo), jnp.where(ok, hi, mid)

    one = jnp.ones_like(b_up * span)
    scale = jnp.where(fits(one), one, jax.lax.fori_loop(
        0, BRAKE_SCALE_ITERATIONS, bisect, (jnp.zeros_like(one), one))[0])
    upper = _make_side(f["pos_max"], f["pos_min"], f["vel_max"], f["vel_min"],
                       f["acc_min"], f["acc_max"], j_dn, j_up, scale * b_up, scale * b_lo)
    lower = _make_side(-f["pos_min"], -f["pos_max"], -f["vel_min"], -f["vel_max"],
                       -f["acc_max"], -f["acc_min"], j_up, j_dn, scale * b_lo, scale * b_up)
    return upper, lower


def _rebound_velocity(side: _Side, dt, pos):
    """Lowest velocity a rebound starting at or above ``pos`` may reach.

    ``v_opp``, or less negative where the opposite side's certificate could not
    stop such a rebound before the opposite position limit: the speed ``v``
    whose travel, at most ``v dt`` per step over the careful return (at most
    ``ceil(-a_min / j_up)`` steps, plus the rest of an interval) and the
    opposite ramp to its floor, plus its hold ``v^2 / (2 b_opp)``, fits in
    the distance left to that limit.
    """
    room = jnp.maximum(pos - (side.p_lim - side.p_scale), 0.0)
    steps = 2.0 + jnp.ceil(side.brake_opp / side.j_up) + jnp.ceil(-side.a_min / side.j_up)
    lin = dt * steps
    speed = 2.0 * room / (lin + jnp.sqrt(lin * lin + 2.0 * room / side.brake_opp))
    return jnp.where(side.p_finite, jnp.maximum(side.v_opp, -speed), side.v_opp)


def _rebound_floor(side: _Side, dt, vel, acc, v_floor):
    """Lowest next setpoint (<= 0) after ``acc`` at velocity ``vel`` whose
    careful return to acceleration 0 keeps ``vel >= v_floor`` (0 if none)."""
    margin = jnp.maximum((vel + dt * acc / 2.0 - v_floor) / dt, 0.0)
    steps = jnp.maximum(jnp.ceil(gen.rebound_floor_steps_real(margin, side.j_up)), 1.0)
    return -gen.rebound_floor(margin, side.j_up, steps)


def _crossing_setpoint(side: _Side, ramp, floor):
    """Setpoint ending the interval where the acceleration crosses zero: the
    fastest ramp ``ramp``, but within ``[a_min, 0]`` and not below ``floor``."""
    return jnp.minimum(jnp.maximum(jnp.maximum(ramp, side.a_min), floor), 0.0)


def _brake_step(side: _Side, acc):
    """The position certificate's next setpoint after ``acc``: toward ``-b``
    at the fastest jerk (down from above, up from below), then hold it."""
    b = side.brake
    return jnp.where(acc >= -b, jnp.maximum(acc - side.j_dn, -b),
                     jnp.minimum(-b, acc + side.j_up))


def _velocity_certificate_peak(side: _Side, dt, pos1, vel1, x):
    """Peak velocity after setpoint ``x`` under the velocity certificate."""
    xp = jnp.where(x > 0, x, side.j_dn)  # positive placeholder where x <= 0
    m = jnp.maximum(jnp.ceil(xp / side.j_dn), 1.0)
    a_m = jnp.maximum(xp - (m - 1.0) * side.j_dn, 0.0)  # last positive setpoint
    v_m = vel1 + dt * (m - 1.0) * (xp + a_m) / 2.0
    floor = _rebound_floor(side, dt, v_m, a_m, _rebound_velocity(side, dt, pos1))
    cross = _crossing_setpoint(side, a_m - side.j_dn, floor)
    cross = jnp.minimum(cross, a_m - jnp.finfo(a_m.dtype).tiny)
    peak = gen.interval_velocity_extremum(v_m, a_m, cross, dt)
    return jnp.where(x > 0, peak, vel1)


def _position_certificate_peak(side: _Side, dt, pos1, vel1, x):
    """Peak position after setpoint ``x`` under the position certificate."""
    b = side.brake
    jerk = side.j_dn / dt
    n_ramp = jnp.maximum(jnp.floor((x + b) / side.j_dn), 0.0)
    t_ramp = n_ramp * dt
    # Stage 1: straight ramp from x at -jerk for n_ramp intervals.
    disc = x * x + 2.0 * jerk * vel1
    sq = safe_sqrt(disc)
    denom = jnp.where(sq - x > 0, sq - x, 1.0)
    t_root = jnp.where(x >= 0, (x + sq) / jerk, 2.0 * vel1 / denom)
    t_root = jnp.clip(jnp.where(disc >= 0, t_root, 0.0), 0.0, t_ramp)
    p_stage1 = gen.ramp_state(pos1, vel1, x, -jerk, t_root)[0]
    p_r, v_r, _ = gen.ramp_state(pos1, vel1, x, -jerk, t_ramp)
    a_r = x - n_ramp * side.j_dn
    # Stage 2: the partial interval onto the floor (or up to it, if x < -b).
    y = _brake_step(side, a_r)  # -b onto the floor (or up toward it, if x < -b)
    p_stage2 = interval_extrema(p_r, v_r, a_r, y, dt).pos_max
    # Stage 3: hold the floor until the velocity crosses zero.
    p_h, v_h = step(p_r, v_r, a_r, y, dt)
    p_stage3 = jnp.where(v_h > 0, gen.hold_peak(p_h, v_h, y), p_h)
    peak = jnp.maximum(jnp.maximum(p_stage1, p_stage2), p_stage3)
    # From below the floor (x < -b) the velocity may cross zero while the
    # acceleration still ramps up to -b; the rebound from there is not the one
    # the floor was sized for: check that its careful return keeps what the
    # floor guarantees, vel >= v_opp (not a certificate otherwise).
    floor = _rebound_floor(side, dt, v_r, a_r, side.v_opp)
    designed = (x >= -b) | (v_h >= 0) | (y >= floor)
    return jnp.where(designed, peak, jnp.inf)


def _return_setpoint(side: _Side, dt, pos, vel, acc):
    """The return certificate's next setpoint after ``acc``: down at the fastest
    jerk, not below the rebound floor nor below ``-j_up`` (so that one step
    returns it to 0), and not above 0."""
    floor = _rebound_floor(side, dt, vel, acc, _rebound_velocity(side, dt, pos))
    c = jnp.maximum(jnp.maximum(acc - side.j_dn, side.a_min), jnp.maximum(floor, -side.j_up))
    return jnp.minimum(c, 0.0)


def _stop_drift(side: _Side, dt, vel):
    """Upper bound (rad) on how far the position certificate, started at
    acceleration 0 with velocity ``vel >= 0`` (rad/s), still travels.

    Its setpoints ramp to ``-b`` at the fastest jerk and hold it; linearly
    interpolated, the acceleration is never above the continuous fastest ramp
    delayed by one step, which takes ``t_r = b dt / j_dn`` to reach ``-b``.
    So the velocity, never above ``vel`` meanwhile, reaches 0 within
    ``dt + t_r + vel / b``: travel at most ``vel (dt + t_r) + vel^2 / b``.
    Loose, but only used where the velocity after the return is barely
    positive; elsewhere the position certificate itself is tighter.
    """
    b = side.brake
    t = dt + b * dt / side.j_dn
    drift = vel * t + vel * vel / jnp.where(b > 0, b, 1.0)
    return jnp.where(vel > 0, jnp.where(b > 0, drift, jnp.inf), 0.0)


def _return_certificate_peak(side: _Side, dt, pos1, vel1, x):
    """Peak position after setpoint ``x`` under the return certificate: one
    step to :func:`_return_setpoint` ``c``, one step back to 0, then, if the
    velocity is still above 0, the position certificate (its travel bounded
    by :func:`_stop_drift`). A certificate where the first move is
    jerk-feasible; elsewhere ``+inf``. Unlike the brake floor ``b``, a bound
    for the worst state, ``c`` is chosen for this state, so it brakes harder
    where the rebound allows.

    The peak is continuous where the velocity after the return crosses 0: an
    accepted setpoint sitting there (the solver finds such edges) stays
    accepted when the next step re-evaluates it from a rounded state. Counted
    only for a velocity ending ``<= 0`` instead, the float32 campaign saw the
    family drop out one step later, the tail fall back to the gentler brake
    floor, and a limit broken by 7.6e-6 of its span.
    """
    c = _return_setpoint(side, dt, pos1, vel1, x)
    p_c, v_c = step(pos1, vel1, x, c, dt)
    zero = jnp.zeros_like(c)
    p_end, v_end = step(p_c, v_c, c, zero, dt)
    peak = jnp.maximum(interval_extrema(pos1, vel1, x, c, dt).pos_max,
                       interval_extrema(p_c, v_c, c, zero, dt).pos_max)
    peak = jnp.maximum(peak, p_end + _stop_drift(side, dt, jnp.maximum(v_end, 0.0)))
    return jnp.where(c >= x - side.j_dn, peak, jnp.inf)


def _certificate_tail(side: _Side, dt, pos, vel, acc):
    """The next setpoint both certificates continue with from state ``(vel, acc)``.

    Position certificate: ramp down to the brake floor and hold it. Velocity
    certificate: ramp down; on crossing zero go no lower than the rebound
    floor; once negative, return carefully to 0. The smaller of the two keeps
    both (each residual grows with the setpoint).
    """
    pos_next = _brake_step(side, acc)
    floor = _rebound_floor(side, dt, vel, acc, _rebound_velocity(side, dt, pos))
    ramp = acc - side.j_dn
    crossing = _crossing_setpoint(side, ramp, floor)
    vel_next = jnp.where(acc > 0, jnp.where(ramp > 0, ramp, crossing),
                         jnp.minimum(acc + side.j_up, 0.0))
    # Where the velocity certificate's continuation also keeps the position
    # (and peaks lower than the brake certificate), it is the position
    # certificate too.
    returns = (_return_certificate_peak(side, dt, pos, vel, acc)
               < _position_certificate_peak(side, dt, pos, vel, acc))
    pos_next = jnp.where(returns, _return_setpoint(side, dt, pos, vel, acc), pos_next)
    return jnp.minimum(pos_next, vel_next)


def _residual_parts(side: _Side, dt, pos, vel, acc, x):
    """The three parts of :func:`_residual` (each a fraction of its span).

    ``(velocity, interval position, certificate position)``: the peak
    velocity over the interval and the velocity certificate, the interval's
    peak position, and the position certificates' (the lower of the two),
    each minus its limit over the span; -1 for the position parts of a
    continuous joint. Each part is smooth where its certificate's step counts
    do not change; their maximum, the residual, has a kink wherever the
    largest part changes (:func:`_illinois_on_parts` says why that matters).
    """
    ext = interval_extrema(pos, vel, acc, x, dt)
    pos1, vel1 = step(pos, vel, acc, x, dt)
    v_peak = jnp.maximum(ext.vel_max, _velocity_certificate_peak(side, dt, pos1, vel1, x))
    p_cert = jnp.minimum(_position_certificate_peak(side, dt, pos1, vel1, x),
                         _return_certificate_peak(side, dt, pos1, vel1, x))

    def of_pos(peak):
        return jnp.where(side.p_finite, (peak - side.p_lim) / side.p_scale, -1.0)

    return (v_peak - side.v_lim) / side.v_scale, of_pos(ext.pos_max), of_pos(p_cert)


def _residual(side: _Side, dt, pos, vel, acc, x):
    """Worst upper-limit violation of candidate ``x``, as a fraction of the span.

    The maximum of :func:`_residual_parts` (subtraction and division by a
    positive span round monotonically, so it is the same number as the
    violation of the larger peak)."""
    return _largest(_residual_parts(side, dt, pos, vel, acc, x))


def _largest(parts):
    """Maximum of the residual's parts."""
    r_vel, p_ext, p_cert = parts
    return jnp.maximum(r_vel, jnp.maximum(p_ext, p_cert))


def _first_largest(parts):
    """Index (int32) of the first largest of the residual's parts."""
    r_vel, p_ext, p_cert = parts
    return jnp.where(p_cert > jnp.maximum(r_vel, p_ext), 2,
                     jnp.where(p_ext > r_vel, 1, 0)).astype(jnp.int32)


def _bounds(side: _Side, acc):
    """Jerk- and acceleration-feasible setpoints ``[bottom, top]``."""
    top = jnp.minimum(acc + side.j_up, side.a_max)
    bottom = jnp.minimum(jnp.maximum(acc - side.j_dn, side.a_min), top)
    return bottom, top


def _accepted_upper_bound(side: _Side, dt, pos, vel, acc, tol):
    """A closed-form upper bound on every accepted setpoint (narrows the bracket).

    Velocity: for ``x > 0`` the certificate's peak is at least the unclamped
    ``vel1 + dt x^2 / (2 j_dn)`` (floors only raise it). Position: for
    ``x >= -b`` every later setpoint is ``>= -b``, so the peak is at least
    ``pos1 + max(vel1, 0)^2 / (2 b)``, increasing in ``x``. Limits are widened
    by ``tol`` of the span, the most an accepted point may use.
    """
    v_max = side.v_lim + tol * side.v_scale
    c = vel + dt * acc / 2.0 - v_max  # vel1 = c + v_max + dt x / 2
    # c + dt x / 2 + dt x^2 / (2 j_dn) <= 0: positive root where c <= 0, else x <= 0.
    arg = jnp.maximum(0.25 - 2.0 * c / (dt * side.j_dn), 0.25)
    x_vel = jnp.where(c <= 0, side.j_dn * (jnp.sqrt(arg) - 0.5), 0.0)
    # Position: p1 = p0_ + k x, v1 = v0_ + h x.
    p_max = side.p_lim + tol * side.p_scale
    b = -side.a_min  # the return certificate may brake down to a_min
    p0_, k = pos + vel * dt + dt * dt * acc / 3.0, dt * dt / 6.0
    v0_, h = vel + dt * acc / 2.0, dt / 2.0
    x_lin = (p_max - p0_) / k
    qa, qb, qc = h * h / (2.0 * b), k + v0_ * h / b, p0_ + v0_ * v0_ / (2.0 * b) - p_max
    disc = qb * qb - 4.0 * qa * qc
    x_quad = (-qb + safe_sqrt(disc)) / (2.0 * qa)
    x_pos = jnp.where(v0_ + h * x_lin <= 0, x_lin, x_quad)
    x_pos = jnp.where(side.p_finite, jnp.maximum(x_pos, -b), jnp.inf)
    return jnp.minimum(x_vel, x_pos)


def _clipped_tail(side: _Side, dt, pos, vel, acc):
    """:func:`_certificate_tail` inside the jerk/acceleration bounds."""
    bottom, top = _bounds(side, acc)
    return jnp.clip(_certificate_tail(side, dt, pos, vel, acc), bottom, top)


def _search_bounds(side: _Side, dt, pos, vel, acc):
    """``(bottom, top, cap)``: the jerk/acceleration bounds and, inside them,
    the closed-form bound above which nothing is accepted (so the search
    stays below it)."""
    flag_tol = FEASIBILITY_TOL[np.dtype(pos.dtype)] + LIMIT_MARGIN[np.dtype(pos.dtype)]
    bottom, top = _bounds(side, acc)
    cap = jnp.clip(_accepted_upper_bound(side, dt, pos, vel, acc, flag_tol), bottom, top)
    return bottom, top, cap


def _solve(side: _Side, dt, pos, vel, acc, solver: Solver):
    """Largest setpoint the search returns: ``(x, infeasible, case)``; case 0 a
    root (or a cap) at the search target, 1 the top, 2 the bottom (flagged),
    3 / 4 the certificate tail / the bottom, accepted but above the target.

    Operands are 1-D arrays of one length (see :func:`_flat_operands`);
    ``solver`` says how and where the solve runs (:class:`Solver`).
    """
    kernel = solver.kernel

    def xla(*operands):
        if solver.compact:
            return _vmappable_solver(solver, False)(*operands)
        return _solve_elementwise(*operands, solver=solver)

    if kernel == "xla":
        return xla(side, dt, pos, vel, acc)
    if kernel in ("pallas", "interpret"):
        return _solve_blockwise(solver, side, dt, pos, vel, acc)
    if not _has_cuda():  # "auto" (validated by _check_solver)
        return xla(side, dt, pos, vel, acc)
    on_gpu = solver._replace(kernel="pallas")
    return jax.lax.platform_dependent(side, dt, pos, vel, acc, default=xla,
                                      cuda=lambda *a: _solve_blockwise(on_gpu, *a))


def _has_cuda() -> bool:
    """Whether this process has a CUDA backend, the only one "auto" runs the
    kernel on. Without one, ``lax.platform_dependent`` would still trace the
    kernel's branch, for a lowering the process never makes: it doubled the
    range's trace time (3.3 s against 1.6 s at 32 x 7 float32, 2-core CPU,
    session 23), paid again by every program that calls the range."""
    for name in ("cuda", "gpu"):  # the backend's name, or its platform's
        try:
            if any(d.platform in ("cuda", "gpu") for d in jax.devices(name)):
                return True
        except RuntimeError:  # "Unknown backend": none installed or none found
            pass
    return False


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _solve_blockwise(solver: Solver, side: _Side, dt, pos, vel, acc):
    """:func:`_solve_elementwise` as one Pallas kernel (bool fields as 0 / 1);
    in Pallas' interpreter where ``solver.kernel == "interpret"``. The loop
    stays rolled in the kernel: Triton keeps a loop and its carry in
    registers anyway."""
    dtype = pos.dtype
    rolled = solver._replace(unroll=False)

    def fn(*ops):
        fields, (dt_, pos_, vel_, acc_) = ops[:len(side)], ops[len(side):]
        s = _Side(*fields)
        s = s._replace(p_finite=s.p_finite > 0.5)
        x, _, case = _solve_elementwise(s, dt_, pos_, vel_, acc_, solver=rolled)
        return x, case

    fields = side._replace(p_finite=side.p_finite.astype(dtype))
    x, case = blockwise(fn, (*fields, dt, pos, vel, acc), (dtype, jnp.int32),
                        interpret=solver.kernel == "interpret")
    return x, case == 2, case


@_solve_blockwise.defjvp
def _solve_blockwise_jvp(solver, primals, tangents):
    # Derivatives of the solve (reached only at second order and beyond: the
    # first-order tangent of an end comes from _upper_end's rule) are those of
    # the same program in XLA, so every Solver.kernel differentiates alike.
    return _plain_jvp(solver, primals, tangents)


def _plain_jvp(solver: Solver, primals, tangents):
    """The derivative of :func:`_solve_elementwise`, the rule of every other
    form of the solve (kernel, vmapped, compacted)."""
    return jax.jvp(lambda *a: _solve_elementwise(*a, solver=solver), primals, tangents)


def _illinois_on_parts(parts, xl, cl, xh, gh, part, iterations: int, unroll: bool):
    """Accepted end of ``[xl, xh]`` after ``iterations`` Illinois steps.

    ``parts(x)`` returns the residual's parts minus the target; their maximum
    ``g(x)`` is accepted where ``<= 0``. ``cl`` holds the parts at ``xl``,
    ``gh = g(xh)``, ``part`` indexes the first largest part at ``xh``; the
    invariant ``max(cl) <= 0 < gh`` is kept, so the returned ``xl`` is always
    an accepted point or the given start. Each step is regula falsi on the
    part that is largest at the rejected end ``xh``: through ``(xh, gh)`` and
    that part's value at ``xl``. Near the root that part is the one crossing
    zero, and it is smooth there, so the steps converge superlinearly even
    where the maximum has a kink between the ends: a flat interval peak
    dominating at ``xl`` and a steep certificate peak at ``xh``, where a
    secant through the maximum itself crawls along the flat part.
    Illinois: an end kept twice in a row has its values halved. A secant that
    is not finite (an infinite certificate peak at ``xh``) falls back to the
    midpoint.
    """

    def body(_, carry):
        xl, cl, xh, gh, part, last = carry  # invariant: max(cl) <= 0 < gh
        low = jnp.where(part == 0, cl[0], jnp.where(part == 1, cl[1], cl[2]))
        secant = xh - gh * (xh - xl) / (gh - low)
        x = jnp.clip(jnp.where(jnp.isfinite(secant), secant, 0.5 * (xl + xh)), xl, xh)
        cx = parts(x)
        gx = _largest(cx)
        ok = gx <= 0
        halve_l = ~ok & (last == -1)  # xl kept twice
        cl = tuple(jnp.where(ok, c, jnp.where(halve_l, v / 2.0, v)) for c, v in zip(cx, cl))
        gh = jnp.where(ok, jnp.where(last == 1, gh / 2.0, gh), gx)
        return (jnp.where(ok, x, xl), cl, jnp.where(ok, xh, x), gh,
                jnp.where(ok, part, _first_largest(cx)), jnp.where(ok, 1, -1).astype(jnp.int32))

    carry = (xl, tuple(cl), xh, gh, part, jnp.zeros(jnp.shape(xl), jnp.int32))
    return jax.lax.fori_loop(0, iterations, body, carry, unroll=unroll)[0]


def _roots(bracket, solver: Solver):
    """The root finder on ``bracket`` (operands of one length, see below)."""
    side, dt, pos, vel, acc, target, xl, cl, xh, gh, part = bracket

    def g_parts(x):  # returned by the search where their maximum is <= 0
        return tuple(p - target for p in _residual_parts(side, dt, pos, vel, acc, x))

    return _illinois_on_parts(g_parts, xl, cl, xh, gh, part, solver.iterations, solver.unroll)


def _one_kernel(x):
    """``x``, computed by XLA:CPU as one loop kernel.

    A concatenation at the root does it: ``x`` stacked twice behind a
    barrier, one row kept (the same kernel either way; a concatenation with
    one padding element did it too). With ``x`` itself at the root, XLA split the
    solve into many kernels that recompute what they share: 9x the time
    (93 against 10.6 ms for 28 672 float32 elements at 20 Hz, 2-core Intel
    Xeon, session 25).
    """
    return jax.lax.optimization_barrier(jnp.stack([x, x]))[0]


def _compacted(mask, operands, fn, default, chunk: int):
    """``fn(*operands)`` where ``mask``, ``default`` elsewhere.

    ``fn`` is elementwise over 1-D operands of one length and returns one
    array. The masked elements are gathered to the front and ``fn`` runs on
    chunks of ``chunk`` of them, in a loop whose trip count is the number of
    chunks they fill; the results are gathered back.
    """
    n = mask.shape[0]
    chunk = min(chunk, n)
    slots = -(-n // chunk) * chunk
    rank = jnp.cumsum(mask.astype(jnp.int32)) - 1  # position among the masked
    count = rank[-1] + 1
    # order[k]: the element of rank k (a search, not a scatter: XLA:CPU runs a
    # scatter as a loop over its elements); slots past the count hold n,
    # clipped to the last element when gathered (computed, not used).
    order = jnp.searchsorted(rank, jnp.arange(slots, dtype=jnp.int32), side="left",
                             method="scan_unrolled").astype(jnp.int32)

    def body(c, out):
        sel = jax.lax.dynamic_slice(order, (c * chunk,), (chunk,))
        sub = jax.tree_util.tree_map(lambda v: jnp.take(v, sel, mode="clip"), operands)
        return jax.lax.dynamic_update_slice(out, fn(*sub), (c * chunk,))

    out = jax.lax.fori_loop(0, (count + chunk - 1) // chunk, body,
                            jnp.zeros(slots, default.dtype))
    return jnp.where(mask, jnp.take(out, jnp.maximum(rank, 0), mode="clip"), default)


@functools.cache  # one per (solver, compact): a custom_vmap made once is traced once
def _vmappable_solver(solver: Solver, compact: bool):
    """:func:`_solve_elementwise` as a function of ``(side, dt, pos, vel, acc)``
    whose vmap flattens the batch into its elements (the solve is
    elementwise) and compacts (:func:`_compacted`): an environment stepped
    by ``jax.vmap`` then computes its 7 joints' ranges in one compacted solve
    over all copies. Unbatched, it is the plain program (``compact=False``)
    or the compacted one (``compact=True``, what the vmap rule calls). Its
    derivative is that of the plain program (reached only at second order:
    the first-order tangent of an end comes from :func:`_upper_end`'s rule).
    """

    @jax.custom_jvp
    @jax.custom_batching.custom_vmap
    def solve(*operands):
        if not compact:
            return _solve_elementwise(*operands, solver=solver)
        x, infeasible, case, searched = _solve_elementwise(*operands, solver=solver,
                                                            iterate=False)
        # One float per element, in one kernel: NaN where the search must run,
        # +inf where the side is flagged (its end is the bottom). As two
        # outputs, XLA:CPU computed the residuals they share once for each;
        # packed as a complex number, it emitted scalar code (27 against
        # 3 ms per side, 28 672 float32 elements).
        m = _one_kernel(jnp.where(searched, jnp.nan, jnp.where(infeasible, jnp.inf, x)))
        run, infeasible = jnp.isnan(m), m == jnp.inf
        side, acc = operands[0], operands[4]
        decided = jnp.where(infeasible, _bounds(side, acc)[0], m)
        x = _compacted(run, operands,
                       lambda *o: _one_kernel(_solve_elementwise(*o, solver=solver)[0]), decided,
                       solver.chunk)
        # case is computed only where it is used (the derivative rule of
        # _upper_end), by the program before the barrier.
        return x, infeasible, jnp.where(run, 0, case)

    @solve.def_vmap
    def _batched(axis_size, in_batched, *args):
        def flat(v, batched):
            return (v if batched else jnp.broadcast_to(v, (axis_size, *v.shape))).reshape(-1)

        outs = _vmappable_solver(solver, True)(*jax.tree_util.tree_map(flat, args,
                                                                        tuple(in_batched)))
        return tuple(o.reshape(axis_size, -1) for o in outs), (True, True, True)

    solve.defjvp(functools.partial(_plain_jvp, solver))
    return solve


def _solve_elementwise(side: _Side, dt, pos, vel, acc, solver: Solver, iterate: bool = True):
    """:func:`_solve` as elementwise JAX: ``solver.iterations`` root-finder
    iterations, ``solver.unroll`` how the loop runs.

    ``iterate=False`` skips the root finder and returns ``(x, infeasible,
    case, searched)``: ``x`` is right wherever ``searched`` is False, and
    only there (:func:`_vmappable_solver`)."""
    tol = FEASIBILITY_TOL[np.dtype(pos.dtype)]
    flag_tol = tol + LIMIT_MARGIN[np.dtype(pos.dtype)]  # the level never exceeds it
    bottom, top, cap = _search_bounds(side, dt, pos, vel, acc)

    def parts(x):
        return _residual_parts(side, dt, pos, vel, acc, x)

    # Accepted: residual <= max(tol / 2, residual of the certificate's own next
    # setpoint); flagged: the bottom's residual > flag_tol. A setpoint accepted at
    # the previous step promised this certificate tail; re-evaluated here from
    # the rounded state it may exceed tol / 2 by rounding, and rejecting it
    # could leave no setpoint that both sides accept. This part of the level
    # never exceeds tol, and grows only by that rounding, never by a choice of
    # setpoint.
    p_bot = parts(bottom)
    r_bot = _largest(p_bot)
    tail = _clipped_tail(side, dt, pos, vel, acc)
    p_tail = parts(tail)
    r_tail = _largest(p_tail)
    # A state already past tol / 2 (inside the float32 margin band, e.g. at
    # rest between the tightened and the true limit, or rounded into it) but
    # not flagged: accept what is no worse than the certificate tail or the
    # strongest correction, whichever is higher; they tie (up to rounding) for
    # a state at rest. Clipped at tol instead, nothing was accepted, the range
    # came out empty and collapsed to a midpoint that could be a hard
    # acceleration (the 1e9-step float32 campaign found it; replays in
    # tests/test_safety.py). The level still grows only by rounding.
    level = jnp.clip(jnp.maximum(r_tail, r_bot), 0.5 * tol, flag_tol)

    # The search aims SEARCH_MARGIN below the level (see there): every end
    # it returns itself (top, cap or root) has a residual <= target.
    target = level - SEARCH_MARGIN * tol

    p_cap = parts(cap)
    r_cap = _largest(p_cap)
    g_cap = r_cap - target

    # The bracket starts at the certificate tail where it is accepted (as it
    # is by construction): the accepted setpoints can be a sliver far from the
    # bottom (float32 campaign: 0.006 wide, 25 from the bottom), which 12
    # iterations from the bottom missed, leaving the range empty.
    from_tail = (r_tail <= level) & (tail > bottom) & (tail < cap)
    x0 = jnp.where(from_tail, tail, bottom)
    g0 = jnp.where(from_tail, r_tail, r_bot) - target
    # Where the ends decide (cap below the target, or the start not), the
    # iterations run on a dummy bracket; they can only move xl to points below it.
    bracketed = (g0 <= 0) & (g_cap > 0)
    cl0 = tuple(jnp.where(bracketed, jnp.where(from_tail, t, b) - target, -1.0)
                for t, b in zip(p_tail, p_bot))
    gh0 = jnp.where(bracketed, g_cap, 1.0)
    part0 = _first_largest(tuple(c - target for c in p_cap))
    # Case 1: the jerk/acceleration top itself is below the target; a cap
    # below the top that is, is a root of the residual (case 0, implicit
    # gradient). Flag only beyond tol past the untightened limits
    # (LIMIT_MARGIN), and only where nothing was accepted: a cap below the
    # lowest target is kept whatever the bottom's residual. (The residual
    # rises with x, so that is the same rule wherever it is monotone; the C
    # path relies on it to return a clearly safe top before evaluating the
    # bottom.) Where the start is accepted (its residual <= level, as the
    # bottom's always is unless flagged) but above the target, the start
    # itself is the end: case 3 (the tail) or 4 (the bottom), which only
    # states inside the float32 margin band reach.
    infeasible = (r_bot > flag_tol) & (r_cap > (0.5 - SEARCH_MARGIN) * tol)
    cap_ok = g_cap <= 0
    case = jnp.where(cap_ok, jnp.where(cap >= top, 1, 0),
                     jnp.where(g0 <= 0, 0, jnp.where(from_tail, 3, 4)))
    case = jnp.where(infeasible, 2, case).astype(jnp.int32)
    decided = jnp.where(case == 1, top, jnp.where(cap_ok, cap, x0))
    decided = jnp.where(case == 2, bottom, decided)
    searched = bracketed & ~infeasible  # the only elements whose end is a root
    if not iterate:
        return decided, infeasible, case, searched
    xl = _roots((side, dt, pos, vel, acc, target, x0, cl0, cap, gh0, part0), solver)
    x = jnp.where(searched, xl, decided)
    return x, infeasible, case


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _upper_end(solver: Solver, side: _Side, dt, pos, vel, acc):
    x, infeasible, _ = _solve(side, dt, pos, vel, acc, solver)
    return x, infeasible.astype(x.dtype)


@_upper_end.defjvp
def _upper_end_jvp(solver, primals, tangents):
    side, dt, pos, vel, acc = primals
    x, infeasible, case = _solve(side, dt, pos, vel, acc, solver)
    _, (t_bot, t_top) = jax.jvp(lambda s, a: _bounds(s, a), (side, acc), (tangents[0], tangents[4]))
    _, t_tail = jax.jvp(_clipped_tail, primals, tangents)
    # Implicit function theorem at the root: dg = g_x dx + g_args d(args) = 0.
    _, g_args = jax.jvp(lambda *args: _residual(*args, x), primals, tangents)
    _, g_x = jax.jvp(lambda y: _residual(side, dt, pos, vel, acc, y), (x,), (jnp.ones_like(x),))
    slope_ok = g_x > 0
    t_root = jnp.where(slope_ok, -g_args / jnp.where(slope_ok, g_x, 1.0), 0.0)
    t_x = jnp.where(case == 1, t_top, jnp.where(case == 3, t_tail, t_root))
    t_x = jnp.where((case == 2) | (case == 4), t_bot, t_x)
    return (x, infeasible.astype(x.dtype)), (t_x, jnp.zeros_like(x))


def _flat_operands(shape, *operands):
    """Every operand broadcast to ``shape``, flattened to 1-D, behind a barrier.

    Both measured on XLA:CPU with per-joint limit arrays (``4096 x 7``,
    ``benchmarks/safety_campaign.py``); nothing changes in the values:

    * flat: with a trailing axis of 7 joints the fused solve is a loop nest
      whose innermost loop runs 7 times, and whether LLVM vectorizes it
      depended on the surrounding program (scalar code there, 8x the time);
      one flat loop is vectorized 8 wide.
    * barrier: inside a ``lax.scan`` (a rollout, a training step), XLA hoists
      every subexpression of the limits alone out of the loop and feeds each
      to the solve as its own array (over 1000 of them, streamed from memory
      every step). Past the barrier everything counts as depending on the
      state, so only the limits' per-side arrays enter the solve.
    """
    flat = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, shape).reshape(-1), operands)
    return jax.lax.optimization_barrier(flat)


def _check_inputs(limits: JointLimits, dt, **state) -> tuple[int, ...]:
    """Eager validation (outside jit): types, dt, and broadcastable shapes.

    Returns the shape that state, dt and limits broadcast to."""
    if not isinstance(limits, JointLimits):
        raise ValueError(f"limits must be a JointLimits, got {type(limits).__name__}")
    _check_dt(dt)
    shapes = {name: np.shape(value) for name, value in state.items()}
    shapes["dt"] = np.shape(dt)
    shapes["limits"] = np.broadcast_shapes(*(np.shape(v) for v in vars(limits).values()))
    try:
        shape = np.broadcast_shapes(*shapes.values())
    except ValueError:
        desc = ", ".join(f"{k}{v}" for k, v in shapes.items())
        raise ValueError(f"shapes do not broadcast: {desc}") from None
    for name, value in state.items():
        if _is_concrete(value) and not np.issubdtype(np.asarray(value).dtype, np.number):
            raise ValueError(f"{name} must be numeric, got dtype {np.asarray(value).dtype}")
    return shape


def _float_dtype(*xs):
    dtype = jnp.result_type(*xs)
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


def safe_acceleration_range_with_status(limits: JointLimits, dt, pos, vel, acc, *,
                                        unroll: bool | None = None,
                                        solver: Solver | None = None):
    """Safe range of the next acceleration setpoint, and a status per joint.

    Args:
      limits: :class:`JointLimits`, fields broadcastable to ``(..., n_joints)``.
      dt: time between decision steps (s), scalar or broadcastable array, > 0.
      pos, vel, acc: the joint state at the current decision step (rad, rad/s,
        rad/s^2), broadcastable to ``(..., n_joints)``.
      unroll: how XLA runs the root finder's iterations (not where
        ``solver.kernel`` picks the Pallas kernel): ``True``, unrolled,
        the fastest call (one fused kernel) but a long compile, much longer
        inside a ``lax.scan``; ``False``, as a loop, for ranges computed inside
        scans (rollouts, environment steps), where it compiles many times
        faster; ``None``, ``solver.unroll``. The same iterations, but
        rounding can differ between the two programs and steer the search
        to another accepted end (:data:`jaxsafe.rollout.rolled_range`).
      solver: how the root finder runs (:class:`Solver`; ``None``, its
        defaults); ``unroll``, where given, overrides its field.

    Returns:
      ``(acc_lo, acc_hi, status)``: any setpoint in ``[acc_lo, acc_hi]``
      reached linearly over ``dt`` keeps every limit at every instant of the
      interval and leaves a state whose range is again non-empty, as long as
      ``status == Status.OK``; otherwise see :class:`Status`. The dtype
      follows the state (float32 or float64); ``status`` is int32.

    Scope of the guarantee: verified (not proven) for states reached from
    rest inside the limits by setpoints inside the range (the module
    docstring says how). Status OK alone does not imply it: at 1 Hz some
    states that such rollouts do not reach have a range wider than exact,
    whose end leads to a state with no safe setpoint
    (``tests/test_safety.py``, an ``xfail`` test).
    """
    _check_inputs(limits, dt, pos=pos, vel=vel, acc=acc)
    return _range_with_status(limits, dt, pos, vel, acc, solver=_solver_of(solver, unroll))


# Jitted once per input signature, so that a call outside jit (eager, or under
# a bare vmap) is one cached program instead of thousands of ops dispatched one
# by one: eager calls took 6-10 s each, and a bare vmap 230-270 s (a compile
# for each batched jnp helper) on the 2-core CPU. Inside a caller's jit it is
# inlined, so the program is the same.
@functools.partial(jax.jit, static_argnames="solver")
def _range_with_status(limits: JointLimits, dt, pos, vel, acc, solver: Solver = DEFAULT_SOLVER):
    dtype = _float_dtype(pos, vel, acc)
    pos, vel, acc = (jnp.asarray(v, dtype) for v in (pos, vel, acc))
    dt = jnp.asarray(dt, dtype)
    upper, lower = _sides(limits, dt, dtype)
    return _range_from_sides(upper, lower, dt, pos, vel, acc, solver)


def _ends_per_side(upper: _Side, lower: _Side, dt, state, mirrored, solver: Solver):
    """``(hi, -lo, hi flagged, lo flagged)`` from an unrolled solve per side
    (``state``: ``(pos, vel, acc)``; ``mirrored``: its negation, for the lower side)."""
    hi, bad_hi = _upper_end(solver, upper, dt, *state)
    neg_lo, bad_lo = _upper_end(solver, lower, dt, *mirrored)
    # One array for both ends and both flags, behind a barrier: see Solver.unroll.
    # In this order: stacked as (hi, -lo, flags) the solve ran 1.8x slower
    # (scratch timing, 100 to 113 against 56 ms, 4096 x 7 float64, session 23).
    hi, bad_hi, neg_lo, bad_lo = jax.lax.optimization_barrier(
        jnp.stack([hi, bad_hi, neg_lo, bad_lo]))
    return hi, neg_lo, bad_hi, bad_lo


def _both_ends_in_one_solve(upper: _Side, lower: _Side, dt, state, mirrored, solver: Solver):
    """``(hi, -lo, hi flagged, lo flagged)`` from one rolled solve over both sides.

    The lower side's (mirrored) elements follow the upper side's, so the
    program holds the solve once instead of twice: half its size, with the
    same values bit for bit (``tests/test_api.py``). Compiles measured on the
    2-core Intel Xeon, session 23: a tiny 2-device training (the settings of
    ``tests/test_train.py``) 114 s against 204 s; the range alone on 4096 x 7
    reachable 4 Hz states 4.0 / 4.2 s against 6.2 / 5.6 s (float32 / float64,
    ``benchmarks/solver_variants.py``, results ``solver_variants_cpu_s23*``),
    running at 0.34 / 0.21x the unrolled range against 0.20 / 0.23x before
    (noise of this size between runs). On random states in float64 it ran
    1.25x slower (260 against 209 ms). The unrolled program keeps a solve
    per side: there one solve over both ran 1.7x slower (128 against 75 ms,
    4096 x 7 random float64 states), since XLA:CPU runs the two sides'
    kernels on two cores at once."""
    cat = lambda up, low: jnp.concatenate([up, low])  # noqa: E731
    n = state[0].shape[0]
    # Materialized first: a concatenation fused into the solve is re-selected
    # at every use of its operand.
    operands = jax.lax.optimization_barrier(
        (jax.tree_util.tree_map(cat, upper, lower), cat(dt, dt),
         *(cat(s, m) for s, m in zip(state, mirrored))))
    ends, bad = _upper_end(solver._replace(unroll=False), *operands)
    ends, bad = jax.lax.optimization_barrier(jnp.stack([ends, bad]))
    return ends[:n], ends[n:], bad[:n], bad[n:]


def _range_from_sides(upper: _Side, lower: _Side, dt, pos, vel, acc,
                      solver: Solver = DEFAULT_SOLVER):
    """:func:`_range_with_status` on sides prepared by :func:`_sides`.

    For callers that evaluate many states under the same limits and dt (the
    lookahead range's root finding): the sides, with their brake-scale
    bisection, are then computed once. ``pos, vel, acc`` are in the sides'
    dtype; every operand broadcasts to one shape; ``solver`` a validated
    :class:`Solver`.
    """
    shape = jnp.broadcast_shapes(pos.shape, vel.shape, acc.shape, dt.shape, upper.a_max.shape)
    upper, lower, pos, vel, acc, dt = _flat_operands(shape, upper, lower, pos, vel, acc, dt)

    finite = jnp.isfinite(pos) & jnp.isfinite(vel) & jnp.isfinite(acc) & jnp.isfinite(dt)
    pos_s, vel_s, acc_s = (jnp.where(finite, v, 0.0) for v in (pos, vel, acc))
    solve = _ends_per_side if solver.unroll else _both_ends_in_one_solve
    hi, neg_lo, bad_hi, bad_lo = solve(upper, lower, dt, (pos_s, vel_s, acc_s),
                                       (-pos_s, -vel_s, -acc_s), solver)
    lo = -neg_lo
    bad_hi, bad_lo = bad_hi > 0, bad_lo > 0
    empty = (lo > hi) & ~bad_hi & ~bad_lo

    # Recovery: where a side is unrecoverable its solver already returned the
    # strongest correction (the jerk-limited bottom for the upper side).
    both = bad_hi & bad_lo
    recovery = jnp.where(bad_hi, hi, lo)
    recovery = jnp.where(both, jnp.where(vel_s > 0, hi, lo), recovery)
    recovery = jnp.where(empty, 0.5 * (lo + hi), recovery)
    collapse = bad_hi | bad_lo | empty
    lo = jnp.where(collapse, recovery, lo)
    hi = jnp.where(collapse, recovery, hi)

    fallback = jnp.clip(jnp.where(jnp.isfinite(acc), acc, 0.0), -lower.a_max, upper.a_max)
    lo = jnp.where(finite, lo, fallback)
    hi = jnp.where(finite, hi, fallback)
    status = (bad_hi.astype(jnp.int32) * Status.UPPER_UNRECOVERABLE
              + bad_lo.astype(jnp.int32) * Status.LOWER_UNRECOVERABLE
              + empty.astype(jnp.int32) * Status.EMPTY)
    status = jnp.where(finite, status, Status.NONFINITE)
    return lo.reshape(shape), hi.reshape(shape), status.reshape(shape)


def safe_acceleration_range(limits: JointLimits, dt, pos, vel, acc, *,
                            unroll: bool | None = None, solver: Solver | None = None):
    """Safe range ``(acc_lo, acc_hi)`` of the next acceleration setpoint (rad/s^2).

    See :func:`safe_acceleration_range_with_status` for arguments and the
    guarantee; this variant drops the status.
    """
    lo, hi, _ = safe_acceleration_range_with_status(limits, dt, pos, vel, acc, unroll=unroll,
                                                    solver=solver)
    return lo, hi


def safe_velocity_range(limits: JointLimits, dt, pos, vel, acc):
    """Safe range of the velocity at the next decision step (rad/s).

    The next velocity ``vel + dt (acc + acc_next) / 2`` is increasing and affine
    in the setpoint, so mapping an action linearly over this range is the same
    as mapping it over the acceleration range (paper, section IV-C).
    """
    lo, hi = safe_acceleration_range(limits, dt, pos, vel, acc)
    return step(pos, vel, acc, lo, dt)[1], step(pos, vel, acc, hi, dt)[1]


def safe_position_range(limits: JointLimits, dt, pos, vel, acc):
    """Safe range of the position at the next decision step (rad); see above."""
    lo, hi = safe_acceleration_range(limits, dt, pos, vel, acc)
    return step(pos, vel, acc, lo, dt)[0], step(pos, vel, acc, hi, dt)[0]


def action_to_acceleration(action, acc_lo, acc_hi):
    """Paper eq. (5): ``acc_lo + (1 + action) / 2 (acc_hi - acc_lo)``.

    ``action`` is clipped into [-1, 1] first, so any policy output is safe, and
    the result into ``[acc_lo, acc_hi]``.
    """
    action = jnp.clip(action, -1.0, 1.0)
    # The clip keeps rounding from stepping outside the range at its ends.
    return jnp.clip(acc_lo + 0.5 * (1.0 + action) * (acc_hi - acc_lo), acc_lo, acc_hi)


def acceleration_to_action(acc_next, acc_lo, acc_hi):
    """Inverse of :func:`action_to_acceleration`; 0 where the range is a point."""
    width = acc_hi - acc_lo
    ok = width > 0
    return jnp.where(ok, 2.0 * (acc_next - acc_lo) / jnp.where(ok, width, 1.0) - 1.0, 0.0)
