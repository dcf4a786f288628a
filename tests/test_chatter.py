"""The chatter range (jaxsafe.chatter): safe in continuous time over rollouts,
every state it reaches parkable, its certificate's own continuation safe, its
constraint parts monotone as the proof needs, never wider than exact and
close to exact at 1 Hz; float64 only, validated eagerly.

One jitted rollout serves every case (limits and dt are arguments), so the
range compiles once per worker.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import actions, joint_limits, random_limits, reference_violations
from oracle import ExactRangeError, exact_range

import jaxsafe as js
from jaxsafe import chatter

STEPS = 40
BATCH = 8
TOL = 1e-9  # the float64 guarantee, as a fraction of the span
ORACLE_TOL = 1e-9  # the oracle's own tolerance (as in benchmarks/tightness.py)
# The oracle's ends are an outer bound of the exact range, wider by what a
# violation of its tolerance allows; a range end beyond them by more than
# this (rad/s^2) is wider than exact.
OUTSIDE_EXACT = 1e-9
# Two float64 integrations of the same setpoints (the library's and the
# reference's long-double one) and the parts' own evaluation differ by a few
# dozen roundings of values up to a few spans: ~1e-14 of the span; the
# bounds below allow 10x that.
ROUNDING = 1e-13

_rollout = jax.jit(lambda limits, dt, pos0, acts: js.rollout(
    limits, dt, pos0, jnp.zeros_like(pos0), jnp.zeros_like(pos0), acts,
    safe_range=js.chatter_acceleration_range_with_status))


def _start_positions(limits, seed):
    u = np.random.default_rng(seed).uniform(0.0, 1.0, (BATCH, 7))
    lo = np.where(np.isfinite(limits.pos_min), limits.pos_min, -1.0)
    hi = np.where(np.isfinite(limits.pos_max), limits.pos_max, 1.0)
    return lo + u * (hi - lo)


def _limits(kind: str, dt: float, seed: int) -> js.JointLimits:
    if kind == "iiwa":
        return js.JointLimits.iiwa7(dt)
    lim = random_limits(seed, 7, dt)
    if kind == "continuous":  # joint 0 turns freely
        f = {k: np.array(v) for k, v in vars(lim).items()}
        f["pos_min"][0], f["pos_max"][0] = -np.inf, np.inf
        lim = js.JointLimits(**f)
    return lim


def _rolled(freq, kind, mode, seed):
    dt = 1.0 / freq
    limits = _limits(kind, dt, seed)
    pos0 = _start_positions(limits, seed)
    acts = actions(mode, seed, STEPS, (BATCH, 7), switch_prob=0.15)
    return limits, dt, pos0, _rollout(limits, dt, jnp.asarray(pos0), acts)


@pytest.mark.parametrize("freq,kind,mode", [
    (1.0, "iiwa", "bang"), (1.0, "random", "random"), (1.0, "continuous", "bang"),
    (2.5, "random", "bang"), (4.0, "iiwa", "const"),
])
def test_rollouts_keep_every_limit_and_stay_parkable(freq, kind, mode):
    limits, dt, pos0, tr = _rolled(freq, kind, mode, seed=int(freq * 10) + len(kind))
    # OK means the certificate gave the range: a fallback to the base range
    # carries Status.NOT_PARKABLE.
    assert (np.asarray(tr.status) == js.Status.OK).all(), "flagged or unparkable states"
    assert (np.asarray(tr.acc_lo) <= np.asarray(tr.acc_hi)).all(), "empty range"
    worst = reference_violations(limits, dt, pos0, 0.0, 0.0, np.asarray(tr.acc[1:]))
    for name, value in worst.items():
        assert value.max() <= TOL, f"{name} violated by {value.max():.3e} of the span"
    # Every state reached is parkable, and the level rose by at most
    # LEVEL_STEP a step above CHATTER_LEVEL.
    excess = np.asarray(chatter.parking_excess(limits, dt, tr.pos, tr.vel, tr.acc))
    assert excess.max() <= chatter.CHATTER_LEVEL + STEPS * chatter.LEVEL_STEP


def test_park_and_chatter_continuation_keeps_the_limits():
    """From states of a rollout, the best park (x0, then y = -x0 - 2 vel1/dt,
    then -y, y, ...) played out for 12 steps breaks no limit by more than its
    computed excess: the certificate's formulas describe its continuation."""
    limits, dt, _, tr = _rolled(1.0, "random", "random", seed=3)
    pos, vel, acc = (np.asarray(x[5]) for x in (tr.pos, tr.vel, tr.acc))
    lim, dtj, p, v, a = chatter._setup(limits, dt, pos, vel, acc)
    x0, m0 = (np.asarray(z) for z in chatter._best_park(lim, dtj, p, v, a))
    vel1 = vel + dt * (acc + x0) / 2.0
    y = -x0 - 2.0 * vel1 / dt
    seq = [x0, y] + [(-y if k % 2 == 0 else y) for k in range(10)]
    worst = reference_violations(limits, dt, pos, vel, acc, np.stack(seq))
    bound = np.maximum(m0, 0.0) + ROUNDING
    for name, value in worst.items():
        assert (value <= bound).all(), f"{name}: {value.max():.3e} over {bound.max():.3e}"


def test_parts_are_monotone_in_the_setpoint():
    """The interval argument of the module docstring: the rising part never
    falls and the falling part never rises along a grid of setpoints."""
    limits, dt, _, tr = _rolled(2.5, "random", "bang", seed=5)
    state = [np.asarray(x[::4]).reshape(-1, 7) for x in (tr.pos, tr.vel, tr.acc)]
    lim, dtj, p, v, a = chatter._setup(limits, dt, *state)
    grid = jnp.linspace(0.0, 1.0, 257)[:, None, None]
    xs = lim.acc_min + grid * lim.acc_span
    rising, falling = (np.asarray(z) for z in chatter._park_chatter_parts(lim, dtj, p, v, a, xs))
    assert (np.diff(rising, axis=0) >= -ROUNDING).all()
    assert (np.diff(falling, axis=0) <= ROUNDING).all()


def test_never_wider_than_exact_and_close_to_it_at_1hz():
    limits, dt, _, tr = _rolled(1.0, "iiwa", "random", seed=11)
    rng = np.random.default_rng(0)
    ratios = []
    for t, b, j in zip(rng.integers(1, STEPS, 10), rng.integers(0, BATCH, 10),
                       rng.integers(0, 7, 10)):
        p, v, a = (float(x[t, b, j]) for x in (tr.pos, tr.vel, tr.acc))
        try:
            exact = exact_range(joint_limits(limits, j), dt, p, v, a, tol=ORACLE_TOL)
        except ExactRangeError:
            continue
        lo, hi = (float(x[j]) for x in js.chatter_acceleration_range(
            limits, dt, np.full(7, p), np.full(7, v), np.full(7, a)))
        assert hi <= exact[1] + OUTSIDE_EXACT and lo >= exact[0] - OUTSIDE_EXACT, (p, v, a, j)
        if exact[1] - exact[0] > 1e-2:  # a point range is not rated (tightness.py)
            ratios.append((hi - lo) / (exact[1] - exact[0]))
    assert len(ratios) >= 5
    # Measured: median 0.999, min 0.97 on 26 such states (session 45); the
    # base range has median 0.86, p10 0.69 at 1 Hz.
    assert min(ratios) >= 0.9, ratios


def test_float32_and_bad_input_raise():
    limits = js.JointLimits.iiwa7(1.0)
    z = np.zeros(7)
    with pytest.raises(ValueError, match="float64 only"):
        js.chatter_acceleration_range(limits, 1.0, *(np.zeros(7, np.float32),) * 3)
    with pytest.raises(ValueError, match="dt"):
        js.chatter_acceleration_range(limits, -1.0, z, z, z)
    with pytest.raises(ValueError, match="shapes"):
        js.chatter_acceleration_range(limits, 1.0, np.zeros(5), z, z)


def test_vmap_matches_the_batched_call():
    """vmap over the joints of one robot (limits mapped too) against the
    7-joint call (the program the other tests compile)."""
    limits, dt, _, tr = _rolled(1.0, "iiwa", "random", seed=2)
    state = [np.asarray(x[3, 0]) for x in (tr.pos, tr.vel, tr.acc)]
    batched = js.chatter_acceleration_range_with_status(limits, dt, *state)
    mapped = jax.vmap(lambda lim, p, v, a: js.chatter_acceleration_range_with_status(
        lim, dt, p, v, a))(limits, *state)
    for b, m in zip(batched, mapped):
        np.testing.assert_allclose(np.asarray(m), np.asarray(b), rtol=0, atol=1e-12)


def test_infinite_position_on_a_continuous_joint_falls_back_flagged():
    """No position term guards it, so parkability must check finiteness."""
    limits = _limits("continuous", 1.0, seed=4)
    pos = np.zeros(7)
    pos[0] = np.inf
    lo, hi, status = js.chatter_acceleration_range_with_status(limits, 1.0, pos, np.zeros(7),
                                                               np.zeros(7))
    assert int(status[0]) & js.Status.NONFINITE and int(status[0]) & js.Status.NOT_PARKABLE
    assert float(lo[0]) == float(hi[0])  # the base range's collapse, not a full range


def test_a_state_too_fast_to_park_falls_back_flagged():
    """At 20 Hz no iiwa joint at its velocity limit can stop in one park step
    (``y = -x - 2 vel1 / dt`` is beyond its acceleration limit; at 10 Hz
    joint 1, with 15 rad/s^2, still can)."""
    dt = 0.05
    limits = js.JointLimits.iiwa7(dt)
    vel = np.asarray(limits.vel_max) * 0.999
    lo, hi, status = js.chatter_acceleration_range_with_status(limits, dt, np.zeros(7), vel,
                                                               np.zeros(7))
    base = js.safe_acceleration_range(limits, dt, np.zeros(7), vel, np.zeros(7))
    assert (np.asarray(status) & js.Status.NOT_PARKABLE).all()
    np.testing.assert_array_equal(np.asarray(lo), np.asarray(base[0]))
    np.testing.assert_array_equal(np.asarray(hi), np.asarray(base[1]))


def test_nonfinite_state_is_flagged_not_nan():
    limits = js.JointLimits.iiwa7(1.0)
    pos = np.zeros(7)
    pos[2] = np.nan
    lo, hi, status = js.chatter_acceleration_range_with_status(limits, 1.0, pos, np.zeros(7),
                                                               np.zeros(7))
    assert int(status[2]) & js.Status.NONFINITE
    assert np.isfinite(np.asarray(lo)).all() and np.isfinite(np.asarray(hi)).all()
    assert (np.asarray(status)[[0, 1, 3, 4, 5, 6]] == js.Status.OK).all()


def test_differentiating_raises_instead_of_a_silent_zero():
    limits = js.JointLimits.iiwa7(1.0)
    z = np.zeros(7)
    with pytest.raises(TypeError, match="not differentiable"):
        jax.grad(lambda p: js.chatter_acceleration_range(limits, 1.0, p, z, z)[1].sum())(z)
