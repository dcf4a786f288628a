"""Gradients of both ends: finite on 1e5 reachable states, equal to finite
differences where the range is smooth."""

import jax
import jax.numpy as jnp
import numpy as np
from helpers import actions

import jaxsafe as js
from jaxsafe import certificates, ranges, search

# Limits and dt are arguments, not constants: one compile serves every frequency.
_rollout = jax.jit(lambda limits, dt, z, a: js.rollout(limits, dt, z, z, z, a))


def _reachable_states(freq, steps, batch, seed):
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    tr = _rollout(limits, dt, jnp.zeros((batch, 7)), actions("random", seed, steps, (batch, 7)))
    flat = lambda x: x[:-1].reshape(-1, 7)
    return limits, dt, flat(tr.pos), flat(tr.vel), flat(tr.acc)


def _ends(limits, dt, p, v, a):
    lo, hi = js.safe_acceleration_range(limits, dt, p, v, a)
    return lo.sum(), hi.sum()


# Both ends' gradients from one linearization: one forward trace and compile
# of the unrolled solve instead of one per end (about half of this file's time).
# Shared by both tests at the same shapes (STATES), so it compiles once.
@jax.jit
def _grads(limits, dt, p, v, a):
    ends, pullback = jax.vjp(lambda *x: _ends(limits, dt, *x), p, v, a)
    one, zero = jnp.ones_like(ends[0]), jnp.zeros_like(ends[0])
    return pullback((one, zero)), pullback((zero, one))


STATES = {"steps": 60, "batch": 64}  # 3840 joint-7 states per frequency


def test_gradients_are_finite_on_1e5_reachable_states():
    total = 0
    for freq in (2.5, 10.0, 20.0, 240.0):
        limits, dt, p, v, a = _reachable_states(freq, **STATES, seed=int(freq))
        g_lo, g_hi = _grads(limits, dt, p, v, a)
        for g in (*g_lo, *g_hi):
            assert np.isfinite(np.asarray(g)).all(), f"non-finite gradient at {freq} Hz"
        total += p.size
    assert total >= 100_000


# Of the limit's span. A converged root's residual is within rounding of the
# search target (tol / 4 ~ 3.6e-15 in float64, tolerances.SEARCH_MARGIN); with 12
# bracketing iterations (before session 20) ends stopped 1e-9 to 5e-5 short.
ROOT_GAP = 1e-9


@jax.jit
def _non_roots(limits, dt, p, v, a):
    """Per end ``(lo, hi)``: True where the solve calls the end a root (case 0)
    but its residual is more than ROOT_GAP below the target. There the
    implicit-function gradient (search._upper_end_jvp), evaluated away from
    the root, would not be the returned point's derivative."""
    upper, lower = certificates.sides(limits, dt, p.dtype)
    # The solve's own layout, as the public range lays it out.
    upper, lower, p_, v_, a_, dt_ = ranges._flat_operands(p.shape, upper, lower, p, v, a,
                                                          jnp.asarray(dt, p.dtype))

    def gap(side, sign):
        state = (sign * p_, sign * v_, sign * a_)
        x, _, case = search.solve(side, dt_, *state, search.DEFAULT_SOLVER)
        below = certificates.residual(side, dt_, *state, x) < -ROOT_GAP
        return ((case == 0) & below).reshape(p.shape)  # case 0: a root, said the solve

    return gap(lower, -1.0), gap(upper, 1.0)


def test_every_end_called_a_root_is_one():
    """At 1 to 240 Hz (the long steps are where the bracket is widest), every
    end returned as a root of its residual is one (Solver.iterations;
    benchmarks/solver_convergence.py counts the same on more states)."""
    for freq in (1.0, 2.5, 10.0, 240.0):
        limits, dt, p, v, a = _reachable_states(freq, **STATES, seed=int(10 * freq) + 1)
        short = [int(np.asarray(m).sum()) for m in _non_roots(limits, dt, p, v, a)]
        assert short == [0, 0], f"{freq} Hz: ends short of their root (lo, hi): {short}"


def test_gradients_match_central_differences_where_smooth():
    """Where both ends are smooth within h of the state, the gradients equal
    central differences. Smooth: the central differences at h and h / 2
    agree, and so do the one-sided ones at h (the second rejects states
    sitting exactly on a kink, where every central difference averages the
    two slopes alike)."""
    limits, dt, p, v, a = _reachable_states(10.0, **STATES, seed=3)
    g_lo, g_hi = _grads(limits, dt, p, v, a)

    range_jit = jax.jit(js.safe_acceleration_range)

    def ends(p, v, a):
        return [np.asarray(e) for e in range_jit(limits, dt, p, v, a)]

    at = ends(p, v, a)
    checked = 0
    for i, h in ((0, 1e-6), (1, 1e-6), (2, 1e-5)):
        args = [p, v, a]
        shifted = {}
        for step in (h, -h, h / 2, -h / 2):
            shifted[step] = ends(*[x + step * (k == i) for k, x in enumerate(args)])
        for end, g in ((0, g_lo[i]), (1, g_hi[i])):
            d1 = (shifted[h][end] - shifted[-h][end]) / (2 * h)
            d2 = (shifted[h / 2][end] - shifted[-h / 2][end]) / h
            forward = (shifted[h][end] - at[end]) / h
            backward = (at[end] - shifted[-h][end]) / h
            smooth = ((np.abs(d1 - d2) <= 1e-5 * (1 + np.abs(d1)))
                      & (np.abs(forward - backward) <= 1e-4 * (1 + np.abs(d1))))
            np.testing.assert_allclose(np.asarray(g)[smooth], d1[smooth], rtol=1e-4, atol=1e-4)
            checked += int(smooth.sum())
    assert checked > 0.8 * 6 * p.size
