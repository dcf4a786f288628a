"""The lookahead range (jaxsafe.lookahead): safe in continuous time, contains
the base range, never wider than exact; float64 only; and its two known
defects (strict xfail).

One jitted rollout serves every frequency and limit set (limits and dt are
arguments): a compile of the lookahead range takes over a minute on the
2-core CPU. The lookahead is experimental, so CI runs only the eager
validation; everything else is marked slow (``pytest -m slow``).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import actions, random_limits, reference_violations
from oracle import ExactRangeError, exact_range

import jaxsafe as js

STEPS = 60
BATCH = 8
TOL = 1e-9  # the float64 guarantee, as a fraction of the span
ORACLE_TOL = 1e-9  # the oracle's own tolerance (as in benchmarks/tightness.py)

_rollout = jax.jit(lambda limits, dt, pos0, acts: js.rollout(
    limits, dt, pos0, jnp.zeros_like(pos0), jnp.zeros_like(pos0), acts,
    safe_range=js.lookahead_acceleration_range_with_status))
_lookahead = jax.jit(js.lookahead_acceleration_range_with_status)


def _start_positions(limits, seed, dtype):
    u = np.random.default_rng(seed).uniform(0.0, 1.0, (BATCH, 7))
    return (limits.pos_min + u * (limits.pos_max - limits.pos_min)).astype(dtype)


def _check_rollout(limits, dt, pos0, acts, tol, label):
    tr = _rollout(limits, dt, pos0, acts)
    assert (np.asarray(tr.status) == js.Status.OK).all(), f"{label}: flagged states"
    assert (np.asarray(tr.acc_lo) <= np.asarray(tr.acc_hi)).all(), f"{label}: empty range"
    worst = reference_violations(limits.astype(np.float64), float(dt),
                                 np.asarray(pos0, np.float64), 0.0, 0.0,
                                 np.asarray(tr.acc[1:], np.float64))
    for name, value in worst.items():
        assert value.max() <= tol, f"{label}: {name} violated by {value.max():.3e}"
    return tr


# The lookahead starts each end's search from the base range as computed inside
# the rollout's program; the base range the test compares it with is another
# XLA program (outside the scan), and the two round apart. At 2.5 Hz on these
# states (random limits, bang-bang, session 27) by up to 3.2e-13 rad/s^2,
# 1e-14 of the acceleration span, on 262 of 3360 lower ends; the base range's
# own rolled and unrolled programs differ by as much there. So containment is
# checked up to this fraction of the acceleration span, 100x that rounding and
# far below any width the tests resolve.
PROGRAM_ROUNDING = 1e-12


# The lookahead is experimental (see the module docstring), so its long checks
# run with ``pytest -m slow`` and not in CI: the 1 Hz rollouts took 220 s and
# the oracle test 157 s of a 21-minute suite on the 2-core CPU (session 14).
@pytest.mark.slow
@pytest.mark.parametrize("freq", [1.0, 2.5, 4.0])
def test_lookahead_rollouts_are_safe_in_continuous_time(freq):
    dt = 1.0 / freq
    for seed, (kind, mode) in enumerate([("iiwa", "random"), ("iiwa", "bang"),
                                         ("random", "bang"), ("random", "const")]):
        limits = js.JointLimits.iiwa7(dt) if kind == "iiwa" else random_limits(seed, 7, dt)
        pos0 = _start_positions(limits, seed, np.float64)
        acts = actions(mode, seed, STEPS, (BATCH, 7), switch_prob=0.3)
        tr = _check_rollout(limits, dt, pos0, acts, TOL, f"{kind} {mode}")
        # The lookahead range contains the base range at every visited state
        # (up to the rounding between two programs, PROGRAM_ROUNDING).
        lo, hi = js.safe_acceleration_range(limits, dt, tr.pos[:-1], tr.vel[:-1], tr.acc[:-1])
        slack = PROGRAM_ROUNDING * (np.asarray(limits.acc_max) - np.asarray(limits.acc_min))
        assert (np.asarray(tr.acc_lo) <= np.asarray(lo) + slack).all()
        assert (np.asarray(tr.acc_hi) >= np.asarray(hi) - slack).all()


GRID = 201  # setpoints per range checked by the test below (0.5% apart)


@jax.jit
def _next_range(limits, dt, pos, vel, acc, x):
    """Base range and status at the state that setpoint ``x`` leads to."""
    pos1, vel1 = js.step(pos, vel, acc, x, dt)
    return pos1, vel1, js.safe_acceleration_range_with_status(limits, dt, pos1, vel1, x)


@pytest.mark.slow  # two compiles on a 201-point grid: about 7 minutes on 2 cores
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "known defect (session 14): the accepted setpoints are not always one interval; "
    "on these 616 joint states 44 had grid points inside the range whose next range's "
    "end leads to a flagged or empty state (the next range itself was always OK)"))
def test_every_setpoint_inside_the_lookahead_range_is_accepted():
    """On a grid inside [lo, hi]: the next state's base range is non-empty and
    OK, and so are the ranges after its two ends (what an accepted end is
    checked for, and what the range promises for every setpoint inside)."""
    dt = 1.0
    limits = js.JointLimits.iiwa7(dt)
    tr = _rollout(limits, dt, _start_positions(limits, 2, np.float64),
                  actions("random", 2, 12, (BATCH, 7)))
    p, v, a = (np.asarray(x[1:-1]).reshape(-1, 7) for x in (tr.pos, tr.vel, tr.acc))
    lo, hi, status = (np.asarray(x) for x in _lookahead(limits, dt, p, v, a))
    assert (status == js.Status.OK).all()
    x = lo + np.linspace(0.0, 1.0, GRID).reshape(-1, 1, 1) * (hi - lo)
    p, v, a = (np.broadcast_to(z, x.shape) for z in (p, v, a))
    p1, v1, (lo1, hi1, st1) = _next_range(limits, dt, p, v, a, x)
    assert (np.asarray(st1) == js.Status.OK).all() and (np.asarray(lo1 <= hi1)).all()
    for end in (lo1, hi1):
        _, _, (lo2, hi2, st2) = _next_range(limits, dt, p1, v1, x, end)
        bad = (np.asarray(st2) != js.Status.OK) | np.asarray(lo2 > hi2)
        assert not bad.any(), f"{bad.sum()} grid points lead to a dead end after a next range's end"


def _oracle_states(freq, n, seed):
    """Rated (state, joint, exact range) triples from random-action rollouts."""
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    pos0 = _start_positions(limits, seed, np.float64)
    tr = _rollout(limits, dt, pos0, actions("random", seed, STEPS, (BATCH, 7)))
    rng = np.random.default_rng(seed)
    out = []
    for t, b, j in zip(rng.integers(1, STEPS, 4 * n), rng.integers(0, BATCH, 4 * n),
                       rng.integers(0, 7, 4 * n)):
        state = tuple(float(np.asarray(x)[t, b, j]) for x in (tr.pos, tr.vel, tr.acc))
        lim = {k: float(np.asarray(v)[j]) for k, v in vars(limits).items()}
        try:
            lo_x, hi_x = exact_range(lim, dt, *state, tol=ORACLE_TOL)
        except ExactRangeError:
            continue
        if hi_x - lo_x > 1e-2:  # a point range is not rated (tightness.SLACK_CHECK_WIDTH)
            out.append((state, j, lo_x, hi_x))
        if len(out) == n:
            break
    return limits, dt, out


@pytest.mark.slow  # 157 s on the 2-core CPU; see above
def test_lookahead_is_wider_than_the_base_and_never_wider_than_exact():
    limits, dt, states = _oracle_states(1.0, 12, seed=5)
    assert len(states) >= 8
    gains = []
    for (p, v, a), j, lo_x, hi_x in states:
        args = tuple(np.full(7, x) for x in (p, v, a))
        lo, hi = (float(x[j]) for x in js.safe_acceleration_range(limits, dt, *args))
        lo2, hi2, status = (np.asarray(x)[j] for x in _lookahead(limits, dt, *args))
        assert status == js.Status.OK
        assert lo2 <= lo and hi2 >= hi
        # The oracle's ends are an outer bound within its tolerance of the span.
        slack = 10 * ORACLE_TOL * (lim_span := float(limits.acc_max[j] - limits.acc_min[j]))
        assert hi2 <= hi_x + slack and lo2 >= lo_x - slack, (lo2, hi2, lo_x, hi_x, lim_span)
        gains.append(((hi2 - lo2) - (hi - lo)) / (hi_x - lo_x))
    # At 1 Hz the base range misses 18% of the exact width at the median
    # (benchmarks/results/tightness.md); the lookahead must recover a share.
    assert np.median(gains) > 0.05, gains


@pytest.mark.slow  # a gradient compile of the lookahead: about 10 minutes on 2 cores
@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "known defect (session 14): the implicit gradients at the roots do not match central "
    "differences (530 of 616 ends at 1 Hz); cause not established (suspected: the residual "
    "is built from the base solver's finite-iteration ends, whose errors move the root); "
    "from 6be80fc (session 22) to session 26 the jvp raised TypeError instead, which an "
    "xfail without raises= hid; session 26 saw it fail on the comparison again; "
    "session 28: not the bracket's convergence (40 iterations) nor the residual's jump "
    "at a flagged next state alone (the module docstring)"))
def test_lookahead_gradients_are_finite_and_match_central_differences():
    dt = 1.0
    limits = js.JointLimits.iiwa7(dt)
    pos0 = _start_positions(limits, 2, np.float64)
    tr = _rollout(limits, dt, pos0, actions("random", 2, 12, (BATCH, 7)))
    p, v, a = (np.asarray(x[1:-1]).reshape(-1, 7) for x in (tr.pos, tr.vel, tr.acc))

    # Each state's ends depend on that state alone, so the pullback of a
    # cotangent of ones on one end is that end's derivative per element. One
    # compile for both ends: the cotangent is an argument.
    pullback = jax.jit(lambda ct, *x: jax.vjp(
        lambda *y: _lookahead(limits, dt, *y)[:2], *x)[1](ct))
    ones, zeros = np.ones_like(p), np.zeros_like(p)
    grads = [pullback(ct, p, v, a) for ct in ((ones, zeros), (zeros, ones))]
    for g in grads:
        for gi in g:
            assert np.isfinite(np.asarray(gi)).all()
    checked = 0
    for i, h in ((0, 1e-6), (1, 1e-6), (2, 1e-5)):
        fd = []
        for s in (h, h / 2):
            plus = [x + s * (k == i) for k, x in enumerate((p, v, a))]
            minus = [x - s * (k == i) for k, x in enumerate((p, v, a))]
            up, dn = _lookahead(limits, dt, *plus), _lookahead(limits, dt, *minus)
            fd.append([(np.asarray(up[e]) - np.asarray(dn[e])) / (2 * s) for e in (0, 1)])
        for e in (0, 1):
            d1, d2 = fd[0][e], fd[1][e]
            smooth = np.abs(d1 - d2) <= 1e-5 * (1 + np.abs(d1))  # no kink within h
            np.testing.assert_allclose(np.asarray(grads[e][i])[smooth], d1[smooth],
                                       rtol=1e-4, atol=1e-4)
            checked += int(smooth.sum())
    assert checked > 0.5 * 6 * p.size


def test_lookahead_validates_eagerly():
    limits = js.JointLimits.iiwa7(1.0)
    z = np.zeros(7)
    with pytest.raises(ValueError, match="dt"):
        js.lookahead_acceleration_range(limits, -1.0, z, z, z)
    with pytest.raises(ValueError, match="shapes"):
        js.lookahead_acceleration_range(limits, 1.0, np.zeros(3), z, z)
    with pytest.raises(ValueError, match="float64 only"):  # see jaxsafe.lookahead
        js.lookahead_acceleration_range(limits.astype(np.float32), np.float32(1.0),
                                        *(z.astype(np.float32),) * 3)
