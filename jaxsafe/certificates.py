"""One side of a joint's limits and the certificates that accept a setpoint.

How the upper end is found (the lower end is the same computation on the
mirrored joint, ``-pos, -vel, -acc`` with the limits swapped and negated):
a candidate ``x`` for the next setpoint is accepted when the interval to it
and a certificate continuation after it stay below ``vel_max`` and
``pos_max`` at every instant:

* velocity certificate: the acceleration ramps down at the fastest jerk; in
  the interval where it crosses zero it goes no lower than the *rebound
  floor*, the lowest setpoint from which a return still keeps the velocity
  above ``vel_min`` and above the speed from which the opposite side could
  still stop before ``pos_min`` (:func:`_rebound_velocity`): the careful
  return (ramp back to exactly 0 at the fastest jerk) or, where one step
  brings it back, the overshooting one (one step up past 0 to a setpoint
  ``c >= 0``, then back to 0; :func:`_overshoot_floor`), whichever allows
  the lower setpoint; its peak is exact;
* position certificate: the acceleration ramps down at the fastest jerk to the
  *brake floor* ``-b`` and holds it until the velocity crosses zero; ``b`` is
  the largest braking whose worst rebound keeps ``vel >= vel_min``, scaled
  down together with the opposite side's floor where a rebound plus the
  opposite stop would not fit in the position span (:func:`sides`); the peak
  position is the exact maximum of the cubic pieces;
* return certificate (also for the position, whichever peaks lower): one step
  down to a setpoint chosen for this state (fastest ramp, but not below the
  rebound floor, ``a_min`` or ``-j_up``), one step back to 0, counted where the
  velocity then ends at or below 0. Where the brake floor, sized for the worst
  state, brakes too gently (long steps: ``b`` is 0.2-0.4 of ``-a_min`` at
  2.5 Hz for the iiwa), this one brakes as hard as the rebound allows
  (``benchmarks/tightness.py``).

Why no dead ends: the setpoint accepted now promises its certificate; one
step later the certificate's next setpoint (:func:`certificate_tail`) is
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

The residual of a candidate (:func:`residual`, the worst violation as a
fraction of the span) is what :mod:`jaxsafe.search` finds the root of.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsafe._generated import kinematics as gen
from jaxsafe.kinematics import interval_extrema, safe_sqrt, step
from jaxsafe.limits import JointLimits
from jaxsafe.tolerances import CLOSED_FORM_ULPS, LIMIT_MARGIN

__all__ = ["Side", "sides", "residual_parts", "residual", "largest", "first_largest",
           "bounds", "accepted_upper_bound", "certificate_tail", "clipped_tail",
           "velocity_tail", "velocity_root"]


class Side(NamedTuple):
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
               brake_opp) -> Side:
    p_finite = jnp.isfinite(p_lim) & jnp.isfinite(p_opp)
    span = p_lim - p_opp
    p_scale = jnp.where(jnp.isfinite(span), span, 1.0)
    return Side(jnp.where(p_finite, p_lim, 0.0), p_finite, p_scale, v_lim, v_opp,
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


def sides(limits: JointLimits, dt, dtype) -> tuple[Side, Side]:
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


# The opposite stop's ramp counts half its steps at full speed in the rebound
# velocity's travel (the straight ramp's bound, :func:`_rebound_velocity`).
REBOUND_RAMP_WEIGHT = 0.5
# The crossing interval's travel is at most half the interval at full speed,
# less half of v_c dt, v_c = vel + dt min(acc, 0) / 2 from the state it
# starts at (its chord, or the mean of two bounds: :func:`_rebound_velocity`).
CROSSING_CHORD_WEIGHT = 0.5


def _rebound_velocity(side: Side, dt, pos, vel, acc):
    """Lowest velocity a rebound may reach that starts from state ``(pos,
    vel)`` with setpoint ``acc``: the setpoints after ``acc`` fall at the
    fastest jerk while positive (``m - 1`` steps, ``m = ceil(acc / j_dn)``),
    one interval reaches the crossing setpoint (or, from ``acc <= 0``, the
    next setpoint ``<= 0``), and the careful return follows.

    ``v_opp``, or less negative where the opposite side's certificate could
    not stop such a rebound before the opposite position limit: the largest
    speed ``v`` whose travel toward that limit fits in the distance left to
    it. The travel is bounded in four parts:

    * the ``m - 1 < acc / j_dn`` falling positive setpoints, the velocity
      rising from ``vel``: at most ``(acc / j_dn) dt max(-vel, 0)``;
    * the crossing interval, where the velocity stays at or above ``-v``
      (the floor keeps it there) and starts at ``v_0 >= vel``. Where the
      setpoint falls the velocity is concave, so above its chord: at most
      ``dt (v - v_0) / 2 <= dt (v - vel) / 2``. Where it
      rises from ``acc <= 0`` the acceleration is at least ``acc``, so the
      velocity is above the line ``vel + acc t``: at most
      ``dt (-vel - acc dt / 2)``, and at most ``v dt``; the smaller of the
      two is at most their mean, ``dt (v - vel - acc dt / 2) / 2``. So at
      most ``dt (v - v_c) / 2``, ``v_c = vel + dt min(acc, 0) / 2`` (until
      session 44 ``vel + dt min(acc, 0)``, lower: also valid, but after a
      strong brake it could drive the room negative, into the fallback
      below);
    * the careful return (at most ``n_r = ceil(-a_min / j_up)`` steps) at
      speeds up to ``v``: at most ``v dt n_r``;
    * the opposite side's stop from the return's end, at velocity ``>= -v``
      and acceleration 0: its position certificate ramps the acceleration to
      its brake floor ``b_opp`` at the fastest jerk in ``n_o = ceil(b_opp /
      j_up)`` steps and holds it. That braking is at every instant at least
      the straight ramp to ``b_opp`` over ``T = n_o dt`` (the setpoints rise
      by ``j_up`` per step until they reach the floor), whose travel is
      ``v T / 2 + v^2 / (2 b_opp) - b_opp T^2 / 24`` where the stop ends after
      the ramp, and ``(2/3) v t`` for a stop at ``t <= T`` inside it; both are
      at most ``v T / 2 + v^2 / (2 b_opp)``.

    So ``v lin + v^2 / (2 b_opp) <= room``, ``lin = dt (1/2 + n_r + n_o / 2)``
    and ``room`` the distance from ``pos + max(acc, 0) min(vel, 0) dt / j_dn``
    to the limit plus ``dt v_c / 2``. (Until session 43: ``2 + n_o + n_r`` steps at
    full speed from ``pos``, one of them spare; ``benchmarks/tightness.py``
    found it the bound that cost most width at 1 and 2.5 Hz.) Every caller
    passes the state its own next interval starts from, the velocity
    certificate ``(pos1, vel1, x)`` as the return certificate does, so that
    XLA computes one speed for both (with two, the range took 0.93x the
    time, float32, 4 Hz, session 43; ``m - 1`` itself, a second use of the
    certificate's division by ``j_dn``, split the program into 18 more
    kernels and cost as much).

    Where the floor cannot keep the velocity there (the state is already
    below it), or the room comes out negative (moving fast toward the limit,
    close to it; the floor then keeps the velocity at or above 0), this is a
    fallback, not a bound: the opposite side's own certificates keep such
    states. That is verified only on the states the range reaches from rest;
    session 44's chattering continuation (README) reached states where it
    fails.

    The overshooting return (:func:`_overshoot_floor`, one step where it
    applies) fits the same count: its trough lies inside that step (so the
    crossing interval also ends at or above ``-v``); after it the velocity
    is at least the floor and the setpoint ``c >= 0`` already brakes the
    rebound, at least as hard as the stop above from 0. The crossing
    interval and that step are counted as above with ``n_r = 1``, at most
    the count here.
    """
    p_c = pos + jnp.maximum(acc, 0.0) * jnp.minimum(vel, 0.0) * (dt / side.j_dn)
    v_c = vel + 0.5 * dt * jnp.minimum(acc, 0.0)  # the line vel + acc t's mean
    room = jnp.maximum(p_c - (side.p_lim - side.p_scale) + CROSSING_CHORD_WEIGHT * dt * v_c, 0.0)
    steps = (CROSSING_CHORD_WEIGHT + jnp.ceil(-side.a_min / side.j_up)
             + REBOUND_RAMP_WEIGHT * jnp.ceil(side.brake_opp / side.j_up))
    lin = dt * steps
    speed = 2.0 * room / (lin + jnp.sqrt(lin * lin + 2.0 * room / side.brake_opp))
    return jnp.where(side.p_finite, jnp.maximum(side.v_opp, -speed), side.v_opp)


def _rebound_floor(side: Side, dt, vel, acc, v_floor, *, overshoot: bool):
    """Lowest next setpoint (<= 0) after ``acc`` at velocity ``vel`` whose
    careful return to acceleration 0 keeps ``vel >= v_floor`` (0 if none);
    with ``overshoot``, the lower of that and the overshooting return's
    (:func:`_overshoot_floor`)."""
    margin = jnp.maximum((vel + dt * acc / 2.0 - v_floor) / dt, 0.0)
    steps = jnp.maximum(jnp.ceil(gen.rebound_floor_steps_real(margin, side.j_up)), 1.0)
    careful = -gen.rebound_floor(margin, side.j_up, steps)
    if not overshoot:
        return careful
    return jnp.minimum(careful, _overshoot_floor(side, dt, v_floor, margin))


def _overshoot_floor(side: Side, dt, v_floor, margin):
    """Lowest crossing setpoint ``-x`` whose overshooting return keeps the
    velocity at or above ``v_floor``, ``margin * dt`` below ``vel + dt acc / 2``
    (the state's velocity ``vel`` and setpoint ``acc`` before the crossing
    interval), where that return takes one step (``margin <= j_up``, where
    the careful floor is ``-margin``); 0 elsewhere.

    The overshooting return (:func:`_overshoot_step`) goes from ``-x`` up past
    0 to ``c = min(j_up - x, a_max, j_dn, c_stop)``, ``c_stop`` the setpoint
    whose step back to 0 ends at velocity 0 (not above 0: it ends at velocity
    ``<= 0`` at acceleration 0, the careful return's end), then back to 0; the
    velocity's trough is where the return interval crosses 0, higher than the
    careful return's end by ``dt x c / (2 (x + c))``. The trough keeps the
    limit for every ``x`` up to the smallest of the three bounds' larger roots
    (``codegen/derive.py``; each bound's quadratic is <= 0 from 0 up to its
    larger root: the first two have ``qc <= 0``, the third is <= 0 at
    ``x = margin``, where the careful return keeps the limit). At
    ``margin <= j_up`` that is at least ``margin``: never above the careful
    floor. The velocity tail steps to ``c`` from below 0 (:func:`_overshoot_step`);
    from ``c`` it goes on as the velocity certificate does (down at the
    fastest jerk, its crossing no lower than the floor), which keeps the
    velocity below the step back to 0's.

    ``w = (vel + dt acc / 2) / dt`` is taken as ``margin + v_floor / dt``
    (the same where ``margin > 0``; where it is 0 the first bound's root is
    0, and so the floor): computed from ``vel`` and ``acc``, the division
    made XLA:CPU split the root finder's loop into 1600 kernels, 3x the
    time of the range at 4 Hz (float64, 4096 x 7, session 42).
    """
    w = margin + v_floor / dt
    x_j = _bound_root(*gen.rebound_overshoot_jerk(margin, side.j_up))
    x_k = _bound_root(*gen.rebound_overshoot_cap(margin, _return_cap(side)))
    x_s = _bound_root(*gen.rebound_overshoot_stop(margin, w))
    x_o = jnp.minimum(jnp.minimum(x_j, x_k), x_s)
    return jnp.where(margin <= side.j_up, -x_o, 0.0)


def _bound_root(qa, qb, qc):
    """The larger root of ``qa x^2 + qb x + qc`` for a constant ``qa > 0``
    and ``qc <= 0`` wherever ``qb >= 0`` (the overshoot bounds' quadratics,
    whose discriminant is then >= 0): ``(sqrt(disc) - qb) / (2 qa)`` where
    ``qb < 0``, else ``-2 qc / (qb + sqrt(disc))``, the forms that do not
    cancel, with one square root and one division (the general
    :func:`_larger_root` takes two divisions). The division is guarded (a
    zero denominator means ``qb = qc = 0``, root 0)."""
    sq = safe_sqrt(qb * qb - 4.0 * qa * qc)
    den = qb + sq
    return jnp.where(qb < 0, (sq - qb) * (0.5 / qa), -2.0 * qc / jnp.where(den > 0, den, 1.0))


def _return_cap(side: Side):
    """The highest setpoint the overshooting return may reach: within
    ``a_max``, and one step of ``j_dn`` back to 0."""
    return jnp.minimum(side.a_max, side.j_dn)


def _overshoot_step(side: Side, dt, vel, acc):
    """The velocity certificate's next setpoint after ``acc <= 0``: up at the
    fastest jerk; the step from below 0 that reaches it goes past it to the
    overshooting return's ``c`` (:func:`_overshoot_floor`), not below 0; at 0,
    0 (the return's end)."""
    up = acc + side.j_up
    c = jnp.minimum(jnp.minimum(up, _return_cap(side)),
                    gen.overshoot_stop_setpoint(vel, acc, dt))
    return jnp.where(up < 0, up, jnp.where(acc < 0, jnp.maximum(c, 0.0), 0.0))


def _crossing_setpoint(side: Side, ramp, floor):
    """Setpoint ending the interval where the acceleration crosses zero: the
    fastest ramp ``ramp``, but within ``[a_min, 0]`` and not below ``floor``."""
    return jnp.minimum(jnp.maximum(jnp.maximum(ramp, side.a_min), floor), 0.0)


def _brake_step(side: Side, acc):
    """The position certificate's next setpoint after ``acc``: toward ``-b``
    at the fastest jerk (down from above, up from below), then hold it."""
    b = side.brake
    return jnp.where(acc >= -b, jnp.maximum(acc - side.j_dn, -b),
                     jnp.minimum(-b, acc + side.j_up))


def _velocity_certificate_peak(side: Side, dt, pos1, vel1, x, overshoot: bool = True):
    """Peak velocity after setpoint ``x`` under the velocity certificate
    (with ``overshoot=False``, its careful return only: a higher crossing
    setpoint, so a peak at least as high)."""
    xp = jnp.where(x > 0, x, side.j_dn)  # positive placeholder where x <= 0
    m = jnp.maximum(jnp.ceil(xp / side.j_dn), 1.0)
    a_m = jnp.maximum(xp - (m - 1.0) * side.j_dn, 0.0)  # last positive setpoint
    v_m = vel1 + dt * (m - 1.0) * (xp + a_m) / 2.0
    floor = _rebound_floor(side, dt, v_m, a_m, _rebound_velocity(side, dt, pos1, vel1, x),
                           overshoot=overshoot)
    cross = _crossing_setpoint(side, a_m - side.j_dn, floor)
    cross = jnp.minimum(cross, a_m - jnp.finfo(a_m.dtype).tiny)
    peak = gen.interval_velocity_extremum(v_m, a_m, cross, dt)
    return jnp.where(x > 0, peak, vel1)


def _position_certificate_peak(side: Side, dt, pos1, vel1, x):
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
    floor = _rebound_floor(side, dt, v_r, a_r, side.v_opp, overshoot=False)
    designed = (x >= -b) | (v_h >= 0) | (y >= floor)
    return jnp.where(designed, peak, jnp.inf)


def _return_setpoint(side: Side, dt, pos, vel, acc):
    """The return certificate's next setpoint after ``acc``: down at the fastest
    jerk, not below the rebound floor nor below ``-j_up`` (so that one step
    returns it to 0), and not above 0."""
    floor = _rebound_floor(side, dt, vel, acc, _rebound_velocity(side, dt, pos, vel, acc),
                           overshoot=False)
    c = jnp.maximum(jnp.maximum(acc - side.j_dn, side.a_min), jnp.maximum(floor, -side.j_up))
    return jnp.minimum(c, 0.0)


def _stop_drift(side: Side, dt, vel):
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


def _return_certificate_peak(side: Side, dt, pos1, vel1, x):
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


def velocity_tail(side: Side, dt, pos, vel, acc, overshoot: bool = True):
    """The velocity certificate's next setpoint from state ``(pos, vel, acc)``:
    down at the fastest jerk; crossing zero, no lower than the rebound floor;
    once negative, back up toward 0 and past it (:func:`_overshoot_step`).
    :func:`certificate_tail` is at most this (it is the smaller of this and
    the position certificate's next setpoint), so it bounds the tail without
    the position certificates. With ``overshoot=False`` the crossing takes the
    careful floor: at least the tail itself, everywhere (the compacted
    solve's first pass, :func:`jaxsafe.search._first_ends`)."""
    floor = _rebound_floor(side, dt, vel, acc, _rebound_velocity(side, dt, pos, vel, acc),
                           overshoot=overshoot)
    ramp = acc - side.j_dn
    crossing = _crossing_setpoint(side, ramp, floor)
    return jnp.where(acc > 0, jnp.where(ramp > 0, ramp, crossing),
                     _overshoot_step(side, dt, vel, acc))


def certificate_tail(side: Side, dt, pos, vel, acc):
    """The next setpoint both certificates continue with from state ``(vel, acc)``.

    Position certificate: ramp down to the brake floor and hold it. Velocity
    certificate: ramp down; on crossing zero go no lower than the rebound
    floor; once negative, return to 0 (past it where one step reaches it,
    :func:`_overshoot_step`). The smaller of the two keeps
    both (each residual grows with the setpoint).
    """
    pos_next = _brake_step(side, acc)
    vel_next = velocity_tail(side, dt, pos, vel, acc)
    # Where the velocity certificate's continuation also keeps the position
    # (and peaks lower than the brake certificate), it is the position
    # certificate too.
    returns = (_return_certificate_peak(side, dt, pos, vel, acc)
               < _position_certificate_peak(side, dt, pos, vel, acc))
    pos_next = jnp.where(returns, _return_setpoint(side, dt, pos, vel, acc), pos_next)
    return jnp.minimum(pos_next, vel_next)


def residual_parts(side: Side, dt, pos, vel, acc, x, overshoot: bool = True):
    """The three parts of :func:`residual` (each a fraction of its span).

    ``(velocity, interval position, certificate position)``: the peak
    velocity over the interval and the velocity certificate, the interval's
    peak position, and the position certificates' (the lower of the two),
    each minus its limit over the span; -1 for the position parts of a
    continuous joint. Each part is smooth where its certificate's step counts
    do not change; their maximum, the residual, has a kink wherever the
    largest part changes (:func:`jaxsafe.search._regula_falsi_on_parts` says why that matters).
    ``overshoot=False`` leaves the overshooting return out of the velocity
    certificate: a velocity part at least as high, so what it accepts is
    accepted (the compacted solve's first pass, :func:`jaxsafe.search._first_ends`).
    """
    ext = interval_extrema(pos, vel, acc, x, dt)
    pos1, vel1 = step(pos, vel, acc, x, dt)
    v_cert = _velocity_certificate_peak(side, dt, pos1, vel1, x, overshoot)
    v_peak = jnp.maximum(ext.vel_max, v_cert)
    p_cert = jnp.minimum(_position_certificate_peak(side, dt, pos1, vel1, x),
                         _return_certificate_peak(side, dt, pos1, vel1, x))

    def of_pos(peak):
        return jnp.where(side.p_finite, (peak - side.p_lim) / side.p_scale, -1.0)

    return (v_peak - side.v_lim) / side.v_scale, of_pos(ext.pos_max), of_pos(p_cert)


def residual(side: Side, dt, pos, vel, acc, x):
    """Worst upper-limit violation of candidate ``x``, as a fraction of the span.

    The maximum of :func:`residual_parts` (subtraction and division by a
    positive span round monotonically, so it is the same number as the
    violation of the larger peak)."""
    return largest(residual_parts(side, dt, pos, vel, acc, x))


def largest(parts):
    """Maximum of the residual's parts."""
    r_vel, p_ext, p_cert = parts
    return jnp.maximum(r_vel, jnp.maximum(p_ext, p_cert))


def first_largest(parts):
    """Index (int32) of the first largest of the residual's parts."""
    r_vel, p_ext, p_cert = parts
    return jnp.where(p_cert > jnp.maximum(r_vel, p_ext), 2,
                     jnp.where(p_ext > r_vel, 1, 0)).astype(jnp.int32)


def bounds(side: Side, acc):
    """Jerk- and acceleration-feasible setpoints ``[bottom, top]``."""
    top = jnp.minimum(acc + side.j_up, side.a_max)
    bottom = jnp.minimum(jnp.maximum(acc - side.j_dn, side.a_min), top)
    return bottom, top


def accepted_upper_bound(side: Side, dt, pos, vel, acc, tol):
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


def _larger_root(qa, qb, qc):
    """``(root, real)``: the larger real root of ``qa x^2 + qb x + qc`` for
    ``qa >= 0`` (the root of ``qb x + qc`` where ``qa == 0``), in the form
    that does not cancel (``q = -(qb + sign(qb) sqrt(disc)) / 2``, roots
    ``q / qa`` and ``qc / q``); ``real`` is False where there is none (the
    root is then 0). Every division is guarded, so no NaN reaches a value or
    a gradient. A Python ``qa`` (a generated 0) becomes an array of the
    coefficients' dtype: left a Python scalar, the Pallas kernel's Triton
    lowering failed on a select of a float64 constant (H100, session 32)."""
    qa = jnp.asarray(qa, jnp.result_type(qb, qc))
    disc = qb * qb - 4.0 * qa * qc
    sq = safe_sqrt(disc)
    q = -0.5 * jnp.where(qb >= 0, qb + sq, qb - sq)
    q_ok, qa_ok = q != 0, qa > 0
    r_c = qc / jnp.where(q_ok, q, 1.0)
    r_a = q / jnp.where(qa_ok, qa, 1.0)
    root = jnp.where(qa_ok, jnp.maximum(r_a, r_c), r_c)
    real = (disc >= 0) & q_ok
    return jnp.where(real, root, 0.0), real


def velocity_root(side: Side, dt, vel, acc, v_top, rtol):
    """``(x, found)``: a setpoint ``x`` just below the one at which the
    velocity part of the residual (the interval's and the velocity
    certificate's peak) reaches ``v_top`` (rad/s), in closed form, where the
    peak has one of the shapes the search meets most (``found``; ``x`` is 0
    elsewhere).

    The shapes: for ``x <= 0`` after ``acc > 0``, the interval's own peak;
    for ``0 < x <= j_dn`` (one positive setpoint), the crossing interval's
    peak with the crossing setpoint at ``a_min`` or on the fastest ramp
    ``x - j_dn``, whichever is higher. Each shape's peak is increasing in
    ``x``, and it is a lower bound of the velocity part wherever the shape's
    range holds: the rebound floor it leaves out only raises the crossing
    setpoint, and so the peak. Its crossing of ``v_top`` is the larger root
    of a quadratic derived in ``codegen/derive.py``, ``x_v``; ``x`` is
    ``x_v - h`` with ``h = max(rtol |x_v|, r) / 2``, ``r`` the rounding of
    the velocity terms that cancel in ``x_v`` near 0 (``CLOSED_FORM_ULPS``),
    and ``found`` requires ``x_v != 0`` and
    ``x_v + h`` inside the shape's range too. So where ``found``, the
    velocity part exceeds ``v_top`` at ``x + 2 h`` (up to the rounding of
    ``x_v``, a few ulps where the quadratic is well conditioned, as it is in
    all three shapes unless ``vel`` is within rounding of ``v_top``): if ``x``
    is accepted, the end of the accepted setpoints lies within ``2 h`` above
    it (:func:`jaxsafe.search.solve`). Where the rebound floor or a second
    positive setpoint shapes the peak, ``x`` is rejected, since the velocity
    part is higher than its shape there. Which of the three applies follows
    from the peak at ``x = 0``, ``vel + dt max(acc, 0) / 2``: above
    ``v_top``, the root is negative.
    """
    negative = vel + 0.5 * dt * jnp.maximum(acc, 0.0) > v_top
    x_i, ok_i = _larger_root(*gen.velocity_root_interval(vel, acc, dt, v_top))
    x_c, ok_c = _larger_root(*gen.velocity_root_clamped(vel, acc, dt, side.a_min, v_top))
    x_r, ok_r = _larger_root(*gen.velocity_root_ramp(vel, acc, dt, side.j_dn, v_top))
    knee = side.j_dn + side.a_min  # above it, the ramp is above a_min
    ok_i = ok_i & negative & (acc > 0)
    ok_c = ok_c & ~negative & (x_c > 0) & (x_c <= knee)
    ok_r = ok_r & ~negative & (x_r > knee)
    x_v = jnp.where(ok_i, x_i, jnp.where(ok_c, x_c, jnp.where(ok_r, x_r, 0.0)))
    relative = rtol * jnp.abs(x_v)
    eps = float(np.finfo(np.dtype(x_v.dtype)).eps)
    rounding = (CLOSED_FORM_ULPS * eps
                * (dt * jnp.abs(acc) + 2.0 * jnp.abs(vel) + 2.0 * jnp.abs(v_top)) / dt)
    half = 0.5 * jnp.maximum(relative, rounding)
    top = jnp.where(ok_i, 0.0, side.j_dn)  # where each shape's range ends
    found = (ok_i | ok_c | ok_r) & (relative > 0) & (x_v + half <= top)
    return jnp.where(found, x_v - half, 0.0), found


def clipped_tail(side: Side, dt, pos, vel, acc):
    """:func:`certificate_tail` inside the jerk/acceleration bounds."""
    bottom, top = bounds(side, acc)
    return jnp.clip(certificate_tail(side, dt, pos, vel, acc), bottom, top)
