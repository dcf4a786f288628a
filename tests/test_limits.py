"""JointLimits: constructors, pytree behaviour, eager validation."""

import jax
import numpy as np
import pytest

import jaxsafe as js
from jaxsafe.limits import IIWA7


def _kwargs(**over):
    base = dict(pos_min=[-1.0, -2.0], pos_max=[1.0, 2.0], vel_min=[-1.0, -1.0],
                vel_max=[1.0, 1.0], acc_min=[-5.0, -5.0], acc_max=[5.0, 5.0],
                jerk_min=[-50.0, -50.0], jerk_max=[50.0, 50.0])
    base.update(over)
    return base


def test_iiwa7_values_and_jerk_convention():
    dt = 0.05
    lim = js.JointLimits.iiwa7(dt, jerk_factor=0.5)
    np.testing.assert_allclose(lim.pos_max, IIWA7["pos"])
    np.testing.assert_allclose(lim.vel_min, -np.asarray(IIWA7["vel"]))
    np.testing.assert_allclose(lim.jerk_max, 0.5 * 2 * np.asarray(IIWA7["acc"]) / dt)
    assert lim.n_joints == 7


def test_symmetric_and_pytree_roundtrip_under_jit():
    lim = js.JointLimits.symmetric(1.0, 2.0, 3.0, 4.0)
    assert float(lim.vel_min) == -2.0
    out = jax.jit(lambda limits: limits)(lim)
    assert isinstance(out, js.JointLimits)
    np.testing.assert_allclose(out.jerk_max, 4.0)


def test_continuous_joint_allowed():
    lim = js.JointLimits(**_kwargs(pos_min=[-np.inf, -2.0], pos_max=[np.inf, 2.0]))
    assert np.isinf(lim.pos_max[0])


@pytest.mark.parametrize("field,value,message", [
    ("vel_max", [1.0, -2.0], "vel_min >= vel_max at joint 1"),
    ("pos_max", [1.0, -3.0], "pos_min >= pos_max at joint 1"),
    ("acc_max", [np.inf, 5.0], "acc_max is not finite at joint 0"),
    ("jerk_min", [-50.0, np.nan], "jerk_min is NaN at joint 1"),
    ("vel_min", [0.5, -1.0], "vel_min must be < 0, at joint 0"),
    ("pos_min", [np.inf, -2.0], "pos_min"),
])
def test_bad_limits_name_field_and_joint(field, value, message):
    with pytest.raises(ValueError, match=message):
        js.JointLimits(**_kwargs(**{field: value}))


def test_mismatched_shapes():
    with pytest.raises(ValueError, match="do not broadcast"):
        js.JointLimits(**_kwargs(acc_max=[5.0, 5.0, 5.0]))


@pytest.mark.parametrize("dt", [0.0, -0.1, np.inf, np.nan])
def test_bad_dt(dt):
    with pytest.raises(ValueError, match="dt"):
        js.JointLimits.iiwa7(dt)
