"""Compacted ranges (jaxsafe.Solver.compact): vmapped calls and large
unbatched calls, one compacted solve over the whole batch, give the ranges,
flags and gradients of the plain program."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import iiwa_rollout_states, undecided_shares

import jaxsafe as js
from jaxsafe import search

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


PLAIN = js.Solver(compact=False)


def _per_copy(p, v, a, solver=None):  # one environment's 7 joints
    return js.safe_acceleration_range_with_status(LIM, DT, p, v, a, solver=solver)


# inner=3 (the plain program under vmap, about 28 s) is slow (CI's time,
# session 47): test_api's test_jit_and_vmap_agree_with_eager vmaps the plain
# program in CI.
@pytest.mark.parametrize("inner", [32, pytest.param(3, marks=pytest.mark.slow)])
def test_vmapped_ranges_match_the_plain_program(states, inner):
    """Nested vmaps, limits unbatched: the ends and flags of one plain call
    on all the states. Each side is one solve over all copies: compacted for
    41 x 32 copies (at least COMPACT_MIN_ELEMENTS elements), the plain
    program for 2 x 3."""
    outer = 41 if inner == 32 else 2
    assert (7 * outer * inner >= search.COMPACT_MIN_ELEMENTS) == (inner == 32)
    states = tuple(x[-outer * inner:] for x in states)  # late in the rollouts
    pos, vel, acc = states
    lo, hi, status = (np.asarray(x) for x in _per_copy(pos, vel, acc, PLAIN))
    nested = jax.vmap(jax.vmap(_per_copy))
    vlo, vhi, vstatus = (np.asarray(x).reshape(-1, 7)
                         for x in nested(*(x.reshape(-1, inner, 7) for x in states)))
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


@pytest.mark.parametrize("scatter,scatter_max", [(False, None), (True, None), (True, 10)])
def test_gathered_runs_fn_on_the_masked_elements_only(scatter, scatter_max, monkeypatch):
    """search.gathered: fn's values where masked (up to size of them), the
    default elsewhere and past the first size masked; fn sees only gathered
    elements. The masked elements found by a search of their ranks (CPU),
    by scattering them to their ranks (the kernels' path), or by the search
    again where the scatter's int32 indices could wrap (here: from 10
    elements, SCATTER_MAX_ELEMENTS patched)."""
    if scatter_max is not None:
        monkeypatch.setattr(search, "SCATTER_MAX_ELEMENTS", scatter_max)
    x = jnp.arange(10.0)
    mask = jnp.array([0, 1, 1, 0, 0, 1, 0, 1, 0, 0], bool)
    seen = []

    def fn(v):
        seen.append(v.shape)
        return v * 10.0

    out = np.asarray(search.gathered(mask, (x,), fn, -x, 4, scatter))
    np.testing.assert_array_equal(out, np.where(mask, 10.0 * np.arange(10), -np.arange(10)))
    assert seen == [(4,)]
    short = np.asarray(search.gathered(mask, (x,), fn, -x, 2, scatter))
    np.testing.assert_array_equal(short, [0, 10, 20, -3, -4, -5, -6, -7, -8, -9])


# 1 Hz (the plain program's branch) is marked slow: each case compiles both
# programs of a large range, 30 to 75 s alone on the 2-core CPU.
@pytest.mark.parametrize("freq", [4.0, pytest.param(1.0, marks=pytest.mark.slow)])
def test_large_unbatched_calls_match_the_plain_program(freq):
    """At least COMPACT_MIN_ELEMENTS joints in one unbatched call: the
    compacted solve, through a buffer at 4 Hz (few sides search) and
    through the plain program at 1 Hz (most do), gives the plain program's
    ends and flags."""
    dt = 1.0 / freq
    lim = js.JointLimits.iiwa7(dt)
    batch = 40
    steps = -(-search.COMPACT_MIN_ELEMENTS // (7 * batch))
    pos, vel, acc = iiwa_rollout_states(dt, batch, steps, seed=1)
    assert pos.size >= search.COMPACT_MIN_ELEMENTS - 7 * batch
    pos, vel, acc = (jnp.concatenate([x, x[:batch]]) for x in (pos, vel, acc))
    assert pos.size >= search.COMPACT_MIN_ELEMENTS

    def rng(solver):
        return jax.jit(lambda p, v, a: js.safe_acceleration_range_with_status(
            lim, dt, p, v, a, solver=solver))(pos, vel, acc)

    lo, hi, status = (np.asarray(x) for x in rng(None))
    plo, phi, pstatus = (np.asarray(x) for x in rng(PLAIN))
    # the premise: the upper sides the first pass leaves undecided fit the
    # buffer at 4 Hz, not at 1 Hz
    undecided = undecided_shares(lim, dt, pos, vel, acc)[0]
    assert (undecided <= max(search.COMPACT_FRACTIONS)) == (freq == 4.0), undecided
    np.testing.assert_array_equal(status, pstatus)
    np.testing.assert_allclose(lo, plo, rtol=0, atol=ATOL)
    np.testing.assert_allclose(hi, phi, rtol=0, atol=ATOL)
