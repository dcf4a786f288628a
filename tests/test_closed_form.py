"""The closed-form end (jaxsafe.certificates.velocity_root): where it is
found, the velocity part exceeds its target just above the point it returns,
so an accepted point there is the end of the accepted setpoints."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_limits

import jaxsafe as js
from jaxsafe.certificates import residual_parts, sides, velocity_root
from jaxsafe.tolerances import CLOSED_FORM_RTOL, FEASIBILITY_TOL, SEARCH_MARGIN

TOL = FEASIBILITY_TOL[np.dtype(np.float64)]
TARGET = (0.5 - SEARCH_MARGIN) * TOL  # the lowest search target, the one it aims at
RTOL = CLOSED_FORM_RTOL[np.dtype(np.float64)]
# Past RTOL of the point, the velocity part exceeds the target up to rounding;
# near x = 0 (RTOL |x| below an ulp of the velocity) the residual's own
# rounding (~4e-16 of the span) decides. So the point checked above is also
# this fraction of the acceleration span higher: the root finder's own
# convergence (benchmarks/solver_convergence.py), where the velocity part
# rises by over 1e-13 of its span for the iiwa (slope >= dt / 2).
CONVERGED = 1e-12


def _states(limits, dt, seed):
    """Reachable states, (40 * 32, 7), from random-action rollouts from rest."""
    z = jnp.zeros((32, 7))
    acts = jax.random.uniform(jax.random.PRNGKey(seed), (40, 32, 7), minval=-1, maxval=1)
    tr = jax.jit(lambda a: js.rollout(limits, dt, z, z, z, a))(acts)
    return tuple(jnp.asarray(np.asarray(x[1:]).reshape(-1, 7)) for x in (tr.pos, tr.vel, tr.acc))


@jax.jit
def _check(limits, dt, pos, vel, acc):
    """Per side (upper, mirrored lower): found, and the velocity part minus
    the target at the returned point and just above it (RTOL, CONVERGED)."""
    out = []
    for side, s in zip(sides(limits, dt, pos.dtype), (1.0, -1.0)):
        p, v, a = s * pos, s * vel, s * acc
        x, found = velocity_root(side, dt, v, a, side.v_lim + TARGET * side.v_scale, RTOL)
        above = x + RTOL * jnp.abs(x) + CONVERGED * (side.a_max - side.a_min)
        at = residual_parts(side, dt, p, v, a, x)[0] - TARGET
        over = residual_parts(side, dt, p, v, a, above)[0] - TARGET
        out.append((found, at, over))
    return out


@pytest.mark.parametrize("freq,limit_set", [(4.0, "iiwa"), (20.0, "iiwa"), (2.5, "random"),
                                            (10.0, "random")])
def test_velocity_part_exceeds_the_target_just_above_the_closed_form_point(freq, limit_set):
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt) if limit_set == "iiwa" else random_limits(3, 7, dt)
    pos, vel, acc = _states(limits, dt, seed=int(freq * 10))
    found_share, exact_share = [], []
    for found, at, over in _check(limits, jnp.asarray(dt), pos, vel, acc):
        found, at, over = (np.asarray(x) for x in (found, at, over))
        # the guarantee: the velocity part rejects the point just above
        assert (over[found] > 0).all(), np.sort(over[found])[:5]
        found_share.append(found.mean())
        exact_share.append(np.mean(at[found] <= 0))
    # the premise: the shapes are met, and on a good share of them (those the
    # rebound floor does not shape: 0.36 to 0.43 at 2.5 Hz with these random
    # limits, most at higher rates) the returned point is accepted by the
    # velocity part
    assert min(found_share) > 0.2, found_share
    assert min(exact_share) > 0.25, exact_share


def test_found_only_inside_the_shapes_range():
    """Past one step of the fastest ramp (a second positive setpoint) and
    with the velocity at its limit, no closed form is claimed."""
    dt = 0.25
    limits = js.JointLimits.iiwa7(dt)
    upper, _ = sides(limits, jnp.asarray(dt), jnp.float64)
    v_top = upper.v_lim
    # at rest, the root lies past zero and (iiwa at 4 Hz) below one ramp step
    x, found = velocity_root(upper, dt, jnp.zeros(7), jnp.zeros(7), v_top, RTOL)
    assert np.asarray(found).all() and (np.asarray(x) > 0).all()
    assert (np.asarray(x) <= np.asarray(upper.j_dn)).all()
    # moving at the limit with no acceleration: the root is 0, not claimed
    _, found = velocity_root(upper, dt, v_top, jnp.zeros(7), v_top, RTOL)
    assert not np.asarray(found).any()
