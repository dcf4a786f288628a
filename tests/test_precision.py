"""The float32 policy: double-word state integration and the limit margin.

``jaxsafe._twofloat`` must be exact under jit (XLA contracts products and
sums into fused multiply-adds, which broke the textbook forms), the
double-word :func:`jaxsafe.kinematics.step_compensated` must follow the exact
integration of its setpoints, and float32 rollouts must keep the *untightened*
limits with no violation at all (``jaxsafe.tolerances.LIMIT_MARGIN``).
"""

from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import actions, random_limits, reference_violations

import jaxsafe as js
from jaxsafe import _twofloat as tf
from jaxsafe.kinematics import step_compensated
from jaxsafe.tolerances import LIMIT_MARGIN

F = lambda x: Fraction(float(x))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_two_sum_and_two_prod_are_exact_under_jit(dtype):
    rng = np.random.default_rng(0)
    a = jnp.asarray(rng.uniform(-30, 30, 300).astype(dtype))
    b = jnp.asarray((rng.uniform(-1, 1, 300) * 10.0 ** rng.uniform(-4, 1, 300)).astype(dtype))
    # Fused with a following sum, as in step_compensated (where FMA contraction bit).
    fused = jax.jit(lambda a, b: (tf.two_sum(a, b), tf.two_prod(a, b),
                                  tf.two_sum(a, tf.two_prod(a, b)[0])))
    (s, e), (p, pe), (s2, e2) = fused(a, b)
    prod_tol = Fraction(2) ** (-2 * (np.finfo(dtype).nmant + 1) + 2)
    for x, y, *out in zip(a, b, s, e, p, pe, s2, e2):
        sv, ev, pv, pev, s2v, e2v = map(F, out)
        assert sv + ev == F(x) + F(y)
        assert abs(pv + pev - F(x) * F(y)) <= prod_tol * abs(F(x) * F(y))
        assert s2v + e2v == F(x) + pv


def test_step_compensated_follows_the_exact_integration():
    rng = np.random.default_rng(1)
    n, steps = 64, 500
    dt = np.float32(1.0 / 3.93)  # not a power of two: products round
    acc = rng.uniform(-15, 15, (steps + 1, n)).astype(np.float32)
    step = jax.jit(step_compensated)
    p = v = pl = vl = jnp.zeros(n, jnp.float32)
    exact_p = [Fraction(0)] * n
    exact_v = [Fraction(0)] * n
    D = F(dt)
    worst_p = worst_v = 0.0
    for k in range(steps):
        p, v, pl, vl = step(p, v, jnp.asarray(acc[k]), jnp.asarray(acc[k + 1]),
                            jnp.float32(dt), pl, vl)
        for i in range(n):
            a0, a1 = F(acc[k, i]), F(acc[k + 1, i])
            exact_p[i] += exact_v[i] * D + D * D * (2 * a0 + a1) / 6
            exact_v[i] += D * (a0 + a1) / 2
        if k % 50 == 49:
            worst_p = max(worst_p, max(abs(float(exact_p[i] - F(p[i]) - F(pl[i])))
                                       for i in range(n)))
            worst_v = max(worst_v, max(abs(float(exact_v[i] - F(v[i]) - F(vl[i])))
                                       for i in range(n)))
    # Positions reach hundreds of rad here; plain float32 accumulation is off
    # by ~1e-3 rad after 500 steps. The double-word state stays at ~1e-9.
    assert worst_v < 1e-9
    assert worst_p < 1e-7


@pytest.mark.parametrize("freq", [1.0, 2.5, 20.0])
@pytest.mark.parametrize("kind", ["iiwa", "random_limits"])
def test_float32_rollouts_never_leave_the_limits(freq, kind):
    dt = 1.0 / freq
    limits = (js.JointLimits.iiwa7(dt) if kind == "iiwa" else random_limits(3, 7, dt))
    limits = limits.astype(np.float32)
    rng = np.random.default_rng(4)
    u = rng.uniform(0.0, 1.0, (16, 7))
    pos0 = (limits.pos_min + u * (limits.pos_max - limits.pos_min)).astype(np.float32)
    zero = np.zeros_like(pos0)
    for seed, mode in enumerate(["bang", "random"]):
        acts = actions(mode, seed, 500, pos0.shape, switch_prob=min(0.1, 20.0 / freq))
        tr = jax.jit(js.rollout)(limits, np.float32(dt), pos0, zero, zero,
                                 acts.astype(jnp.float32))
        assert (np.asarray(tr.status) == js.Status.OK).all()
        worst = reference_violations(limits.astype(np.float64), np.float64(np.float32(dt)),
                                     pos0.astype(np.float64), 0.0, 0.0,
                                     np.asarray(tr.acc[1:], np.float64))
        for name, value in worst.items():
            assert value.max() == 0.0, f"{mode}: {name} exceeded by {value.max():.3e}"


def test_float32_joint_resting_on_its_limit_is_not_flagged():
    limits = js.JointLimits.iiwa7(0.05).astype(np.float32)
    pos = limits.pos_max
    lo, hi, status = js.safe_acceleration_range_with_status(
        limits, np.float32(0.05), pos, np.zeros(7, np.float32), np.zeros(7, np.float32))
    assert (np.asarray(status) == js.Status.OK).all()
    assert (np.asarray(hi) <= 0.0).all() and (np.asarray(lo) < 0.0).all()


def test_margin_is_named_and_small():
    assert LIMIT_MARGIN[np.dtype(np.float64)] == 0.0
    assert 0.0 < LIMIT_MARGIN[np.dtype(np.float32)] < 1e-4
