"""The tightest sound range this library has at each decision step length.

At long decision steps (1 Hz) the exact range's ends need chattering
continuations, which only :mod:`jaxsafe.chatter`'s certificate includes; at
shorter steps the base range (:func:`jaxsafe.safe_acceleration_range`) is as
tight or tighter, and 100x to 500x cheaper (README, "Chatter range"). This
module selects between the two by ``dt``, per element:

* ``dt >= CHATTER_MIN_DT``: the chatter range (its status, with
  ``Status.NOT_PARKABLE`` where it fell back to the base range);
* ``dt < CHATTER_MIN_DT``: the base range and its status.

Sound because ``dt`` is fixed along a rollout: every step of a joint's
rollout takes the same one of the two ranges, so that range's own guarantee
holds for the whole rollout (each is safe only under its own certificate;
mixing them along one rollout is not covered by either).

Where ``dt`` is concrete (a Python or numpy value, the usual case) only the
range it selects runs. Where it is traced (``dt`` an argument of a jitted
function) or mixes both sides of the threshold, both ranges run and each
element takes its own.

Scope: float64 only (the chatter range's levels are below float32
rounding; ``ValueError`` otherwise, whatever ``dt``), and the selected
chatter range is not differentiable (differentiating it raises
``TypeError``). Tightness: ``python benchmarks/tightness.py --tight``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsafe.chatter import _chatter_with_status, _check_float64
from jaxsafe.limits import JointLimits, _is_concrete
from jaxsafe.ranges import _check_inputs, _range_with_status

__all__ = ["tight_acceleration_range", "tight_acceleration_range_with_status", "CHATTER_MIN_DT"]

# Decision steps at least this long (s) take the chatter range: 2.5 Hz and
# slower. Width over exact width, median / p10 (benchmarks/tightness.py,
# iiwa, each range on its own rollouts, sessions 44-47, 2-core CPU):
#
#   Hz    base range        chatter range
#   1     0.864 / 0.688     0.9986 / 0.9699
#   1.5   0.916 / 0.654     0.9995 / 0.9671
#   2     0.981 / 0.886     1.0000 / 0.9951
#   2.5   1.0000 / 0.9721   1.0000 / 0.9793
#   4     1.0000 / 0.9995   1.0000 / 0.9827
#   10    1.0000 / 1.0000   0.9233 / 0.7167
#
# The base range misses the goal (median 0.99, p10 0.95) below 2.5 Hz; at
# 2.5 Hz both meet it, and the base range is tighter from 4 Hz.
CHATTER_MIN_DT = 0.4


def tight_acceleration_range_with_status(limits: JointLimits, dt, pos, vel, acc):
    """Safe range of the next acceleration setpoint, and a status: the
    chatter range where ``dt >= CHATTER_MIN_DT``, the base range elsewhere
    (module docstring).

    Same arguments, shapes (``(..., n_joints)``; rad, rad/s, rad/s^2; ``dt``
    in s, a scalar or an array that broadcasts), statuses and guarantee as
    the range selected: :func:`jaxsafe.chatter_acceleration_range_with_status`
    or :func:`jaxsafe.safe_acceleration_range_with_status`. float64 only.
    """
    _check_inputs(limits, dt, pos=pos, vel=vel, acc=acc)
    _check_float64(pos, vel, acc)
    if _is_concrete(dt):  # otherwise both run, selected per element
        long_step = np.asarray(dt) >= CHATTER_MIN_DT
        if long_step.all():
            return _chatter_with_status(limits, dt, pos, vel, acc)
        if not long_step.any():
            return _range_with_status(limits, dt, pos, vel, acc)
    return _selected(limits, dt, pos, vel, acc)


@jax.jit
def _selected(limits, dt, pos, vel, acc):
    """Both ranges, each element taking the one its ``dt`` selects."""
    chatter = _chatter_with_status(limits, dt, pos, vel, acc)
    base = _range_with_status(limits, dt, pos, vel, acc)
    long_step = jnp.asarray(dt) >= CHATTER_MIN_DT
    return tuple(jnp.where(long_step, c, b) for c, b in zip(chatter, base))


def tight_acceleration_range(limits: JointLimits, dt, pos, vel, acc):
    """:func:`tight_acceleration_range_with_status` without the status."""
    lo, hi, _ = tight_acceleration_range_with_status(limits, dt, pos, vel, acc)
    return lo, hi
