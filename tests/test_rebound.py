"""The rebound floor with the overshooting return (jaxsafe.certificates):
the return it is derived for (after the crossing interval) keeps the velocity
floor at every instant, stays inside the jerk and acceleration limits, ends
at acceleration 0 and, where it went past 0, at velocity <= 0; the floor is
the lowest crossing setpoint for which that return does; and the derived
overshoot floor is never above the careful one where it applies. The rebound
velocity (the floor's limit near the opposite position limit) leaves the
opposite side's stop room before that limit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_limits

from jaxsafe import certificates as C
from jaxsafe.kinematics import interval_extrema, step

jax.config.update("jax_enable_x64", True)

# Steps the return may take before it is back at 0: one overshooting step and
# its step back, or up to 1 / 0.2 careful steps (jerk factor 0.2) before them.
RETURN_STEPS = 8
# Rounding allowance, as a fraction of the velocity span: each interval's
# extremum and step carry a few ulps (2.2e-16) of the state's magnitude.
ROUNDING = 1e-12
# How much lower than the floor the crossing setpoint is moved to show the
# floor is the lowest (a fraction of the acceleration span), and the trough
# deficit that must then appear: the trough falls at a rate of at least
# dt / 2 per unit of setpoint magnitude (the crossing interval alone), so
# 1e-6 of the span lowers it by far more than the rounding allowance.
BELOW = 1e-6


def _upper_side(freq, seed, shape):
    """The upper side of random limits at ``freq``, broadcast to ``shape``,
    its dt, and a generator seeded alike for the states."""
    dt = 1.0 / freq
    limits = random_limits(seed, 7, dt)
    upper, _ = C.sides(limits, jnp.asarray(dt), jnp.float64)
    side = jax.tree_util.tree_map(lambda f: jnp.broadcast_to(f, shape), upper)
    return side, dt, np.random.default_rng(seed)


def _sides_and_states(freq, seed, n=4096):
    shape = (n, 7)
    side, dt, rng = _upper_side(freq, seed, shape)
    acc = rng.uniform(0.0, 1.0, shape) * np.asarray(side.a_max)
    # the floor and a velocity above it (the certificate's states: the velocity
    # is at least the floor before the crossing interval)
    v_floor = rng.uniform(0.0, 1.0, shape) * np.asarray(side.v_opp)
    vel = v_floor + rng.uniform(0.0, 1.0, shape) * (np.asarray(side.v_lim) - v_floor)
    return side, dt, jnp.asarray(vel), jnp.asarray(acc), jnp.asarray(v_floor)


def _return(side, dt, vel, acc, cross):
    """The trough, jerk excess and end of the return after the crossing
    interval ``acc -> cross``, following :func:`jaxsafe.certificates._overshoot_step`
    until the setpoint is back at 0 (a step from above 0 goes to 0)."""
    pos = jnp.zeros_like(vel)
    trough = interval_extrema(pos, vel, acc, cross, dt).vel_min
    pos, vel = step(pos, vel, acc, cross, dt)
    a, jerk_excess, past = cross, jnp.zeros_like(vel), jnp.zeros(vel.shape, bool)
    for _ in range(RETURN_STEPS):
        nxt = jnp.where(a > 0, 0.0, C._overshoot_step(side, dt, vel, a))  # 0 stays 0
        jump = jnp.maximum(nxt - a - side.j_up, a - nxt - side.j_dn)
        jerk_excess = jnp.maximum(jerk_excess, jump)
        jerk_excess = jnp.maximum(jerk_excess, nxt - side.a_max)
        trough = jnp.minimum(trough, interval_extrema(pos, vel, a, nxt, dt).vel_min)
        pos, vel = step(pos, vel, a, nxt, dt)
        past = past | (nxt > 0)
        a = nxt
    return trough, jerk_excess, a, vel, past


@jax.jit
def _check(side, dt, vel, acc, v_floor):
    floor = C._rebound_floor(side, dt, vel, acc, v_floor, overshoot=True)
    careful = C._rebound_floor(side, dt, vel, acc, v_floor, overshoot=False)
    margin = jnp.maximum((vel + dt * acc / 2.0 - v_floor) / dt, 0.0)
    derived = C._overshoot_floor(side, dt, v_floor, margin)  # before the minimum
    applies = margin <= side.j_up
    cross = jnp.maximum(floor, side.a_min)
    trough, jerk_excess, a_end, v_end, past = _return(side, dt, vel, acc, cross)
    lower = cross - BELOW * (side.a_max - side.a_min)
    trough_lower = _return(side, dt, vel, acc, lower)[0]
    return (floor, careful, derived, applies, trough, jerk_excess, a_end, v_end, past,
            trough_lower)


@pytest.mark.parametrize("freq", [1.0, 2.5, 4.0, 10.0])
def test_overshooting_return_keeps_the_floor_and_the_floor_is_lowest(freq):
    side, dt, vel, acc, v_floor = _sides_and_states(freq, seed=int(4 * freq))
    out = [np.asarray(o) for o in _check(side, jnp.asarray(dt), vel, acc, v_floor)]
    (floor, careful, derived, applies, trough, jerk_excess, a_end, v_end, past,
     trough_lower) = out
    span = np.asarray(side.v_lim - side.v_opp)
    a_span = np.asarray(side.a_max - side.a_min)
    v_floor = np.asarray(v_floor)
    # the derived overshoot floor alone is never above the careful floor
    # where it applies (the floor takes their minimum as a guard only)
    assert (derived[applies] <= careful[applies] + ROUNDING * a_span[applies]).all()
    # the return keeps the floor at every instant, within the limits' jerk
    # and acceleration, and is back at acceleration 0
    assert ((trough - v_floor) / span >= -ROUNDING).all(), np.min((trough - v_floor) / span)
    assert (jerk_excess <= ROUNDING * a_span).all()
    assert (a_end == 0).all()
    # wherever it went past 0, it ends at velocity <= 0
    assert past.mean() > 0.2, past.mean()
    assert (v_end[past] <= ROUNDING * span[past]).all(), np.max(v_end[past] / span[past])
    # the overshoot lowers the floor on a good share of these states
    overshoots = floor < careful
    assert overshoots.mean() > 0.2, overshoots.mean()
    # lowest: a crossing setpoint slightly lower breaks the floor, wherever the
    # floor is above a_min (else the acceleration limit is what binds)
    binding = overshoots & (floor > np.asarray(side.a_min) + 2 * BELOW * a_span)
    assert binding.mean() > 0.2, binding.mean()
    deficit = (v_floor - trough_lower)[binding] / span[binding]
    assert (deficit > 100 * ROUNDING).all(), np.sort(deficit)[:5]


def test_overshooting_step_ends_at_or_below_velocity_zero():
    side, dt, vel, acc, _ = _sides_and_states(2.5, seed=1)
    neg = -acc  # a state inside the return: acceleration <= 0
    vel = vel - 0.5 * np.asarray(side.v_lim)
    c = C._overshoot_step(side, dt, vel, neg)
    _, v_c = step(jnp.zeros_like(vel), vel, neg, c, dt)
    _, v_end = step(jnp.zeros_like(vel), v_c, c, jnp.zeros_like(c), dt)
    c, v_end = np.asarray(c), np.asarray(v_end)
    past = c > 0
    assert past.mean() > 0.2
    assert (v_end[past] <= ROUNDING * np.asarray(side.v_lim - side.v_opp)[past]).all()


# Steps of the velocity certificate's tail from a positive setpoint until it
# is back at 0 (ramp, crossing and return: at most 1 / 0.2 steps each at
# jerk factor 0.2), and of the opposite side's ramp to its brake floor.
TAIL_STEPS = 16
STOP_RAMP_STEPS = 6
# Rounding allowance for the lowest position, a fraction of the position span.
POS_ROUNDING = 1e-12


def _stop(side, dt, pos, vel, acc, low):
    """The opposite side's stop from a rebound at acceleration ``acc >= 0``:
    setpoints rising by ``j_up`` per step to its brake floor ``b_opp`` (or
    down to it), then held (the hold's lowest point in closed form); the
    lowest position so far."""
    b = side.brake_opp
    for _ in range(STOP_RAMP_STEPS):
        nxt = jnp.where(vel < 0, jnp.where(acc > b, b, jnp.minimum(acc + side.j_up, b)), acc)
        low = jnp.minimum(low, interval_extrema(pos, vel, acc, nxt, dt).pos_min)
        pos, vel = step(pos, vel, acc, nxt, dt)
        acc = nxt
    held = (vel < 0) & (acc == b)
    return jnp.where(held, jnp.minimum(low, pos - vel * vel / (2.0 * b)), low), (vel >= 0) | held


@jax.jit
def _tail_rebound(side, dt, pos, vel, acc):
    """Velocity certificate: its tail from ``(pos, vel, acc > 0)`` until the
    setpoint is back at or above 0 after going below it (the careful
    return's 0, or the overshooting return's ``c >= 0``: the opposite side's
    certificate, which accepted that setpoint, takes over from there), then
    the opposite stop from that setpoint. Measured from the crossing step's
    state on, whose rebound velocity that step's floor was computed with:
    returns it, the lowest position and velocity from there, whether the
    tail returned, went below velocity 0 and stopped."""
    v_floor = jnp.zeros_like(pos)
    low, v_low, before = pos, vel, pos
    below = done = jnp.zeros(pos.shape, bool)
    for _ in range(TAIL_STEPS):
        nxt = C.velocity_tail(side, dt, pos, vel, acc)
        ext = interval_extrema(pos, vel, acc, nxt, dt)
        crossing = ~below & (nxt < 0)
        before = jnp.where(below | crossing, before, jnp.minimum(before, ext.pos_min))
        v_floor = jnp.where(crossing, C._rebound_velocity(side, dt, pos, vel, acc), v_floor)
        low, v_low = jnp.where(crossing, pos, low), jnp.where(crossing, vel, v_low)
        track = (below | crossing) & ~done
        low = jnp.where(track, jnp.minimum(low, ext.pos_min), low)
        v_low = jnp.where(track, jnp.minimum(v_low, ext.vel_min), v_low)
        p1, v1 = step(pos, vel, acc, nxt, dt)
        pos, vel, acc = (jnp.where(done, old, new) for old, new in
                         ((pos, p1), (vel, v1), (acc, nxt)))
        below = below | (acc < 0)
        done = done | (below & (acc >= 0))
    low, stopped = _stop(side, dt, pos, vel, acc, low)
    return v_floor, low, v_low, done, vel < 0, stopped, before


@jax.jit
def _return_rebound(side, dt, pos, vel, acc):
    """Return certificate: its step to :func:`_return_setpoint` ``c`` and back
    to 0, then the opposite stop (same outputs; ``done``: that step is
    jerk-feasible, where the return certificate applies)."""
    v_floor = C._rebound_velocity(side, dt, pos, vel, acc)
    c = C._return_setpoint(side, dt, pos, vel, acc)
    zero = jnp.zeros_like(c)
    e1 = interval_extrema(pos, vel, acc, c, dt)
    p1, v1 = step(pos, vel, acc, c, dt)
    e2 = interval_extrema(p1, v1, c, zero, dt)
    p2, v2 = step(p1, v1, c, zero, dt)
    low, stopped = _stop(side, dt, p2, v2, zero, jnp.minimum(e1.pos_min, e2.pos_min))
    done = c >= acc - side.j_dn
    return v_floor, low, jnp.minimum(e1.vel_min, e2.vel_min), done, v2 < 0, stopped, pos


@pytest.mark.parametrize("freq", [1.0, 2.5, 4.0, 10.0])
@pytest.mark.parametrize("path", ["tail", "return"])
def test_rebound_velocity_leaves_the_opposite_stop_room(freq, path):
    """Wherever a rebound keeps the rebound velocity ``-v`` its floor was
    computed with (the floors keep it there), it and the opposite side's stop
    at its brake floor stay above the opposite position limit (exact
    interval minima and the hold's closed-form lowest point): the travel
    bound of :func:`jaxsafe.certificates._rebound_velocity` (chord credit,
    half the ramp). Checked on the velocity certificate's tail and on the
    return certificate, from random states near that limit."""
    shape = (4096, 7)
    side, dt, rng = _upper_side(freq, int(8 * freq) + (path == "return"), shape)
    f = {k: np.asarray(v) for k, v in side._asdict().items()}
    p_min = f["p_lim"] - f["p_scale"]
    pos = p_min + rng.uniform(0.0, 0.5, shape) * f["p_scale"]
    vel = f["v_opp"] + rng.uniform(0.0, 1.0, shape) * (f["v_lim"] - f["v_opp"])
    lo_acc = 0.0 if path == "tail" else f["a_min"]
    acc = lo_acc + rng.uniform(0.0, 1.0, shape) * (f["a_max"] - lo_acc)
    run = _tail_rebound if path == "tail" else _return_rebound
    state = (jnp.asarray(x) for x in (pos, vel, acc))
    v_floor, low, v_low, done, rebound, stopped, before = (
        np.asarray(o) for o in run(side, jnp.asarray(dt), *state))
    v_span = f["v_lim"] - f["v_opp"]
    # the states whose motion before the rebound keeps the limit (the tail's
    # falling positive setpoints from a state moving toward it may not)
    kept = done & stopped & (v_low >= v_floor - ROUNDING * v_span) & (before >= p_min)
    binding = kept & rebound & (v_floor > f["v_opp"])
    assert kept.mean() > 0.2, kept.mean()
    assert binding.mean() > 0.05, binding.mean()
    excess = (p_min - low)[kept] / f["p_scale"][kept]
    assert (excess <= POS_ROUNDING).all(), np.sort(excess)[-5:]
    # not vacuous: some binding rebounds use most of the room
    room = (pos - p_min)[binding]
    assert ((low - p_min)[binding] < 0.5 * room).any()
