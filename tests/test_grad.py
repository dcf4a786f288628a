"""Gradients of both ends: finite on 1e5 reachable states, equal to finite
differences where the range is smooth."""

import jax
import jax.numpy as jnp
import numpy as np
from helpers import actions

import jaxsafe as js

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


@jax.jit
def _grads(limits, dt, p, v, a):
    g_lo = jax.grad(lambda *x: _ends(limits, dt, *x)[0], argnums=(0, 1, 2))(p, v, a)
    g_hi = jax.grad(lambda *x: _ends(limits, dt, *x)[1], argnums=(0, 1, 2))(p, v, a)
    return g_lo, g_hi


def test_gradients_are_finite_on_1e5_reachable_states():
    total = 0
    for freq in (2.5, 10.0, 20.0, 240.0):
        limits, dt, p, v, a = _reachable_states(freq, steps=60, batch=64, seed=int(freq))
        g_lo, g_hi = _grads(limits, dt, p, v, a)
        for g in (*g_lo, *g_hi):
            assert np.isfinite(np.asarray(g)).all(), f"non-finite gradient at {freq} Hz"
        total += p.size
    assert total >= 100_000


def test_gradients_match_central_differences_where_smooth():
    limits, dt, p, v, a = _reachable_states(10.0, steps=40, batch=8, seed=3)
    p, v, a = p[::7], v[::7], a[::7]
    g_lo, g_hi = _grads(limits, dt, p, v, a)

    range_jit = jax.jit(js.safe_acceleration_range)

    def ends(p, v, a):
        return range_jit(limits, dt, p, v, a)

    checked = 0
    for i, h in ((0, 1e-6), (1, 1e-6), (2, 1e-5)):
        args = [p, v, a]
        fd = []
        for step in (h, h / 2):
            plus = [x + step * (k == i) for k, x in enumerate(args)]
            minus = [x - step * (k == i) for k, x in enumerate(args)]
            (lo_p, hi_p), (lo_m, hi_m) = ends(*plus), ends(*minus)
            fd.append(((lo_p - lo_m) / (2 * step), (hi_p - hi_m) / (2 * step)))
        for end, g in ((0, g_lo[i]), (1, g_hi[i])):
            d1, d2 = np.asarray(fd[0][end]), np.asarray(fd[1][end])
            smooth = np.abs(d1 - d2) <= 1e-5 * (1 + np.abs(d1))  # no kink within h
            np.testing.assert_allclose(np.asarray(g)[smooth], d1[smooth], rtol=1e-4, atol=1e-4)
            checked += int(smooth.sum())
    assert checked > 0.8 * 6 * p.size
