"""Vmapped ranges (jaxsafe.Solver.compact): one compacted solve over the whole
batch gives the ranges, flags and gradients of the plain program."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsafe as js

DT = 0.05  # 20 Hz: a minority of the sides search, so both paths matter
LIM = js.JointLimits.iiwa7(DT)
# The plain and the compacted program are compiled separately and XLA may
# round an operation differently in each (seen: 4.8e-7 rad/s^2 in float32 at
# 10 Hz, 2-core CPU), which can steer a search to another accepted point
# within its convergence; in float64 that stays far below this bound, itself
# far below the tightness the benchmarks rate (1e-4 of a width and up).
ATOL = 1e-9  # rad/s^2, float64 (conftest enables x64)


@pytest.fixture(scope="module")
def states():
    """Reachable iiwa states from random rollouts, (41 * 32, 7), float64."""
    z = jnp.zeros((32, 7))
    acts = jax.random.uniform(jax.random.PRNGKey(0), (40, 32, 7), minval=-1, maxval=1)
    tr = jax.jit(lambda a: js.rollout(LIM, DT, z, z, z, a))(acts)
    return tuple(np.asarray(x).reshape(-1, 7) for x in (tr.pos, tr.vel, tr.acc))


def _per_copy(p, v, a):  # one environment's 7 joints
    return js.safe_acceleration_range_with_status(LIM, DT, p, v, a)


def test_vmapped_ranges_match_the_plain_program(states):
    """Nested vmaps (41 x 32 copies), limits unbatched: the ends and flags of
    one plain call on all the states."""
    pos, vel, acc = states
    lo, hi, status = (np.asarray(x) for x in _per_copy(pos, vel, acc))
    nested = jax.vmap(jax.vmap(_per_copy))
    vlo, vhi, vstatus = (np.asarray(x).reshape(-1, 7)
                         for x in nested(*(x.reshape(-1, 32, 7) for x in states)))
    # the premise: some sides search (the end lies below the jerk/acceleration
    # top) and most do not
    top = np.minimum(acc + np.asarray(LIM.jerk_max) * DT, np.asarray(LIM.acc_max))
    share = np.mean(hi < top - 1e-9)
    assert 0.01 < share < 0.5
    np.testing.assert_array_equal(vstatus, status)
    np.testing.assert_allclose(vlo, lo, rtol=0, atol=ATOL)
    np.testing.assert_allclose(vhi, hi, rtol=0, atol=ATOL)


@pytest.mark.slow  # about 130 s, mostly compiling both gradient programs
def test_vmapped_gradients_match_the_plain_program(states):
    pos, vel, acc = (jnp.asarray(x[:64]) for x in states)

    def width(p, v, a):
        lo, hi = js.safe_acceleration_range(LIM, DT, p, v, a)
        return jnp.sum(hi - lo)

    g = np.asarray(jax.vmap(jax.grad(width))(pos, vel, acc))
    g_plain = np.asarray(jax.grad(lambda p: width(p, vel, acc))(pos))
    assert np.isfinite(g).all()
    np.testing.assert_allclose(g, g_plain, rtol=1e-9, atol=1e-9)
