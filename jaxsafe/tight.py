"""The tightest sound range this library has at each decision step length.

At long decision steps (1 to 2 Hz) the exact range's ends need chattering
continuations, which only :mod:`jaxsafe.chatter`'s certificate includes;
from 2.5 Hz the base range (:func:`jaxsafe.safe_acceleration_range`) meets
the tightness goal too, is tighter than the chatter range from 4 Hz, and is
100x to 500x cheaper (README, "Chatter range"). This module selects between
the two by ``dt``, per element:

* ``dt >= CHATTER_MIN_DT``: the chatter range (its status, with
  ``Status.NOT_PARKABLE`` where it fell back to the base range);
* ``dt < CHATTER_MIN_DT``: the base range and its status.

Sound because ``dt`` is fixed along a rollout: every step of a joint's
rollout takes the same one of the two ranges, so that range's own guarantee
(and its proviso) holds for the whole rollout; mixing the two along one
rollout is covered by neither.

Where ``dt`` is concrete (a Python or numpy value, the usual case) only the
range it selects runs. Where it is traced (``dt`` an argument of a jitted or
vmapped function) or mixes both sides of the threshold, both ranges run
(the base range once: the chatter range's fallback is reused) and each
element takes its own.

Scope: float64 only (the chatter range's levels are below float32
rounding; ``ValueError`` otherwise, whatever ``dt``). Differentiable only
where ``dt`` is concrete and short: the chatter range's ends are bisected
and differentiating them raises ``TypeError``, and where ``dt`` is traced
the chatter range is in the program for every element, so differentiating
raises there too. Tightness: ``python benchmarks/tightness.py --tight``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsafe.chatter import _chatter_and_base, _chatter_with_status, _check_float64
from jaxsafe.limits import JointLimits, _is_concrete
from jaxsafe.ranges import _check_inputs, _range_with_status
from jaxsafe.search import Solver, solver_of

__all__ = ["tight_acceleration_range", "tight_acceleration_range_with_status", "CHATTER_MIN_DT"]

# Decision steps at least this long (s) take the chatter range: 2.5 Hz and
# slower. Width over exact width, median / p10 (benchmarks/tightness.py,
# iiwa, each range on its own rollouts, 2-core CPU; session 43 for the base
# range at 2.5 Hz, 44 at 1 and 4 to 10 Hz, 47 at 1.5 and 2 Hz; the chatter
# range sessions 46 and 47):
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
# 2.5 Hz both meet it and the chatter range is taken (its certificate holds
# from every parkable state, not only on states reached from rest); at 3 Hz
# only the base range was rated (1.0000 / 0.9765, session 47).
CHATTER_MIN_DT = 0.4


def tight_acceleration_range_with_status(limits: JointLimits, dt, pos, vel, acc, *,
                                         solver: Solver | None = None):
    """Safe range of the next acceleration setpoint, and a status: the
    chatter range where ``dt >= CHATTER_MIN_DT``, the base range elsewhere
    (module docstring).

    Same arguments, shapes (``(..., n_joints)``; rad, rad/s, rad/s^2; ``dt``
    in s, a scalar or an array that broadcasts), statuses (int32) and
    guarantee as the range selected:
    :func:`jaxsafe.chatter_acceleration_range_with_status` or
    :func:`jaxsafe.safe_acceleration_range_with_status`. ``solver``: the
    base range's (:class:`jaxsafe.Solver`; ``None``, its defaults), where it
    is selected and where the chatter range falls back to it; inside a
    ``lax.scan`` (rollouts) pass ``Solver(unroll=False)``, as
    :data:`jaxsafe.rollout.rolled_range` does. float64 only.
    """
    _check_inputs(limits, dt, pos=pos, vel=vel, acc=acc)
    _check_float64(pos, vel, acc, caller="tight range")
    solver = solver_of(solver, None)
    if _is_concrete(dt):  # otherwise both run, selected per element
        long_step = np.asarray(dt) >= CHATTER_MIN_DT
        if long_step.all():
            return _chatter_with_status(limits, dt, pos, vel, acc, solver=solver)
        if not long_step.any():
            return _range_with_status(limits, dt, pos, vel, acc, solver=solver)
    return _selected(limits, dt, pos, vel, acc, solver=solver)


@functools.partial(jax.jit, static_argnames="solver")
def _selected(limits, dt, pos, vel, acc, solver: Solver):
    """Both ranges, each element taking the one its ``dt`` selects."""
    chatter, base = _chatter_and_base(limits, dt, pos, vel, acc, solver)
    long_step = jnp.asarray(dt) >= CHATTER_MIN_DT
    return tuple(jnp.where(long_step, c, b) for c, b in zip(chatter, base))


def tight_acceleration_range(limits: JointLimits, dt, pos, vel, acc, *,
                             solver: Solver | None = None):
    """:func:`tight_acceleration_range_with_status` without the status."""
    lo, hi, _ = tight_acceleration_range_with_status(limits, dt, pos, vel, acc, solver=solver)
    return lo, hi
