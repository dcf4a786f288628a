"""The tight range (jaxsafe.tight): the chatter range at long decision steps,
the base range at short ones, selected per element by dt, eagerly where dt
is concrete and inside the program where it is traced; float64 only."""

import jax
import numpy as np
import pytest

import jaxsafe as js
from jaxsafe import tight

LONG, SHORT = 1.0, 0.25  # s: one on each side of CHATTER_MIN_DT
# Two compiled programs can round an operation differently and steer a
# bisection or root search to another accepted end within its convergence
# (tests/test_compact.py, ATOL); in float64 that stays far below this bound.
ATOL = 1e-9  # rad/s^2

LIMITS = js.JointLimits.iiwa7(LONG)
POS = np.linspace(-1.5, 1.5, 7)
VEL = np.linspace(0.5, -0.5, 7)
ACC = np.linspace(-2.0, 2.0, 7)


def test_the_threshold_lies_between_the_steps_used_here():
    assert SHORT < tight.CHATTER_MIN_DT <= LONG
    assert 1 / 2.5 >= tight.CHATTER_MIN_DT > 1 / 3  # 2.5 Hz takes the chatter range, 3 Hz not


@pytest.mark.parametrize("dt,other", [(LONG, js.chatter_acceleration_range_with_status),
                                      (SHORT, js.safe_acceleration_range_with_status)])
def test_a_concrete_dt_gives_the_selected_range(dt, other):
    got = js.tight_acceleration_range_with_status(LIMITS, dt, POS, VEL, ACC)
    want = other(LIMITS, dt, POS, VEL, ACC)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    assert np.asarray(got[2]).dtype == np.int32
    assert (np.asarray(got[0]) < np.asarray(got[1])).all()  # a range, not a collapse


def test_a_traced_dt_selects_per_element():
    """dt per joint, traced under jit: each joint gets the range its own dt
    selects (each joint's range depends only on its own limits and state)."""
    dt = np.where(np.arange(7) < 3, LONG, SHORT)
    lo, hi, status = jax.jit(js.tight_acceleration_range_with_status)(LIMITS, dt, POS, VEL, ACC)
    assert np.asarray(status).dtype == np.int32
    for sel, (dt_, fn) in ((dt == LONG, (LONG, js.chatter_acceleration_range_with_status)),
                           (dt == SHORT, (SHORT, js.safe_acceleration_range_with_status))):
        wlo, whi, wstatus = (np.asarray(x) for x in fn(LIMITS, dt_, POS, VEL, ACC))
        np.testing.assert_allclose(np.asarray(lo)[sel], wlo[sel], rtol=0, atol=ATOL)
        np.testing.assert_allclose(np.asarray(hi)[sel], whi[sel], rtol=0, atol=ATOL)
        np.testing.assert_array_equal(np.asarray(status)[sel], wstatus[sel])


def test_float32_raises_at_any_step():
    f32 = (POS.astype(np.float32), VEL.astype(np.float32), ACC.astype(np.float32))
    for dt in (LONG, SHORT):
        with pytest.raises(ValueError, match="tight range: float64 only"):
            js.tight_acceleration_range(LIMITS, dt, *f32)


def test_bad_dt_raises_naming_it():
    with pytest.raises(ValueError, match="dt"):
        js.tight_acceleration_range(LIMITS, 0.0, POS, VEL, ACC)


def test_differentiable_at_a_concrete_short_step_only():
    """A concrete short dt is the base range (finite gradients); a long dt,
    or a traced one (the chatter range is then in the program), raises
    rather than return a wrong zero."""
    def width(pos, dt):
        lo, hi = js.tight_acceleration_range(LIMITS, dt, pos, VEL, ACC)
        return (hi - lo).sum()

    g = np.asarray(jax.grad(width)(POS, SHORT))
    assert np.isfinite(g).all() and (g != 0).any()
    with pytest.raises(TypeError, match="not differentiable"):
        jax.grad(width)(POS, LONG)
    with pytest.raises(TypeError, match="not differentiable"):
        jax.jit(jax.grad(width))(POS, SHORT)
