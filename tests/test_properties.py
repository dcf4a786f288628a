"""Property-based invariants over limits, dt and reachable states (hypothesis)."""

import jax
import jax.numpy as jnp
import numpy as np
from helpers import random_limits
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxsafe as js

WARMUP_STEPS = 12  # random steps from rest to reach a non-trivial state
TAIL_STEPS = 60  # steps of the braking continuation checked after the range


@jax.jit
def _reach(limits, dt, pos0, acts):
    z = jnp.zeros_like(pos0)
    tr = js.rollout(limits, dt, pos0, z, z, acts)
    return tr.pos[-1], tr.vel[-1], tr.acc[-1]


@jax.jit
def _range_then_continue(limits, dt, p, v, a, which):
    """The range at (p, v, a); then take one end (which: 0 low, 1 high) and
    continue by always taking the same end, checking every interval."""
    lo, hi, status = js.safe_acceleration_range_with_status(limits, dt, p, v, a)
    first = jnp.where(which == 1, hi, lo)
    acts = jnp.broadcast_to(jnp.where(which == 1, 1.0, -1.0), (TAIL_STEPS, *p.shape))
    p1, v1 = js.step(p, v, a, first, dt)
    tr = js.rollout(limits, dt, p1, v1, first, acts)
    seq = jnp.concatenate([first[None], tr.acc[1:]])
    worst = js.trajectory_violations(limits, dt, p, v, a, seq)
    return lo, hi, status, tr.status, worst


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), freq=st.floats(1.0, 1000.0),
       jf_lo=st.floats(0.2, 1.0), which=st.integers(0, 1))
def test_range_invariants(seed, freq, jf_lo, which):
    dt = 1.0 / freq
    limits = random_limits(seed, 7, dt, jerk_factor=(jf_lo, 1.0))
    rng = np.random.default_rng(seed)
    pos0 = limits.pos_min + rng.uniform(0, 1, 7) * (limits.pos_max - limits.pos_min)
    acts = rng.uniform(-1, 1, (WARMUP_STEPS, 7))
    p, v, a = _reach(limits, dt, pos0, acts)
    lo, hi, status, tail_status, worst = _range_then_continue(limits, dt, p, v, a, which)
    lo, hi = np.asarray(lo), np.asarray(hi)
    assert (np.asarray(status) == 0).all() and (np.asarray(tail_status) == 0).all()
    assert (lo <= hi).all()
    # Inside the jerk and acceleration bounds.
    a = np.asarray(a)
    assert (hi <= np.minimum(a + limits.jerk_max * dt, limits.acc_max) + 1e-9).all()
    assert (lo >= np.maximum(a + limits.jerk_min * dt, limits.acc_min) - 1e-9).all()
    # Continuous-time safe for the step and a 60-step continuation at that end.
    for name in worst._fields:
        assert float(np.max(getattr(worst, name))) <= 1e-9, name
