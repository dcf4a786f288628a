"""Kinematic joint limits as a JAX pytree, validated eagerly.

Units: positions rad, velocities rad/s, accelerations rad/s^2, jerks rad/s^3.
Every field broadcasts to ``(..., n_joints)``. An infinite position limit
(``pos_min = -inf`` and/or ``pos_max = +inf``) marks a continuous joint; every
other limit must be finite. Each limit pair must contain zero strictly
(``min < 0 < max`` for velocity, acceleration and jerk), so that rest is a
state the joint can hold, and ``pos_min < pos_max``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

__all__ = ["JointLimits", "IIWA7"]

_FIELDS = ("pos", "vel", "acc", "jerk")

# KUKA LBR iiwa 7 R800 limits as used by the reference library klimits
# (translearn/limits), joints 1..7. Source: ../shared/FACTS.md.
IIWA7 = {
    "pos": (2.96705972839, 2.09439510239, 2.96705972839, 2.09439510239,
            2.96705972839, 2.09439510239, 3.05432619099),
    "vel": (1.71042266695, 1.71042266695, 1.74532925199, 2.26892802759,
            2.44346095279, 3.14159265359, 3.14159265359),
    "acc": (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
}


def _as_float_array(value) -> np.ndarray:
    """A numpy array of at least float32 (ints and lists become floating)."""
    arr = np.asarray(value)
    return arr.astype(np.result_type(arr.dtype, np.float32))


def _is_concrete(value: Any) -> bool:
    return not isinstance(value, jax.core.Tracer)


@jax.tree_util.register_pytree_node_class
@dataclasses.dataclass(frozen=True, init=False)
class JointLimits:
    """Per-joint position, velocity, acceleration and jerk limits.

    Construct with ``JointLimits(pos_min=..., pos_max=..., ...)``,
    :meth:`symmetric` or :meth:`iiwa7`. Construction validates concrete values
    and raises ``ValueError`` naming the field and the joint; values traced
    under ``jit`` are not re-validated (validate before tracing).
    """

    pos_min: Any
    pos_max: Any
    vel_min: Any
    vel_max: Any
    acc_min: Any
    acc_max: Any
    jerk_min: Any
    jerk_max: Any

    def __init__(self, *, pos_min, pos_max, vel_min, vel_max, acc_min, acc_max,
                 jerk_min, jerk_max):
        values = dict(pos_min=pos_min, pos_max=pos_max, vel_min=vel_min, vel_max=vel_max,
                      acc_min=acc_min, acc_max=acc_max, jerk_min=jerk_min, jerk_max=jerk_max)
        if all(_is_concrete(v) for v in values.values()):
            values = {k: _as_float_array(v) for k, v in values.items()}
            _validate(values)
        for key, value in values.items():
            object.__setattr__(self, key, value)

    # -- pytree ------------------------------------------------------------
    def tree_flatten(self):
        return tuple(getattr(self, f.name) for f in dataclasses.fields(self)), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        for f, child in zip(dataclasses.fields(cls), children):
            object.__setattr__(obj, f.name, child)
        return obj

    # -- constructors --------------------------------------------------------
    @classmethod
    def symmetric(cls, pos, vel, acc, jerk) -> JointLimits:
        """Limits ``[-x, x]`` for each of position, velocity, acceleration, jerk."""
        pos, vel, acc, jerk = (_as_float_array(v) for v in (pos, vel, acc, jerk))
        return cls(pos_min=-pos, pos_max=pos, vel_min=-vel, vel_max=vel,
                   acc_min=-acc, acc_max=acc, jerk_min=-jerk, jerk_max=jerk)

    @classmethod
    def iiwa7(cls, dt, jerk_factor: float = 1.0, dtype=np.float64) -> JointLimits:
        """KUKA iiwa 7 limits; jerk ``jerk_factor * (acc_max - acc_min) / dt``.

        This is the reference library's convention (``../shared/FACTS.md``):
        with ``jerk_factor = 1`` one decision step can swing the acceleration
        across its whole range.
        """
        dt = _check_dt(dt)
        if not (np.isfinite(jerk_factor) and jerk_factor > 0):
            raise ValueError(f"jerk_factor must be finite and > 0, got {jerk_factor!r}")
        acc = np.asarray(IIWA7["acc"], dtype)
        jerk = jerk_factor * 2.0 * acc / np.asarray(dt, dtype)
        return cls.symmetric(np.asarray(IIWA7["pos"], dtype), np.asarray(IIWA7["vel"], dtype),
                             acc, jerk)

    @property
    def n_joints(self) -> int:
        return int(np.broadcast_shapes(*(np.shape(getattr(self, f.name))
                                         for f in dataclasses.fields(self)))[-1])

    def astype(self, dtype) -> JointLimits:
        """The same limits with every field cast to ``dtype``."""
        return jax.tree_util.tree_map(lambda x: np.asarray(x, dtype), self)


def _joint_index(mask: np.ndarray) -> str:
    idx = np.argwhere(mask)[0]
    return "joint " + ",".join(str(int(k)) for k in idx)


def _validate(values: dict[str, np.ndarray]) -> None:
    try:
        np.broadcast_shapes(*(v.shape for v in values.values()))
    except ValueError:
        shapes = ", ".join(f"{k}{v.shape}" for k, v in values.items())
        raise ValueError(f"JointLimits fields do not broadcast: {shapes}") from None
    for name, value in values.items():
        if np.isnan(value).any():
            raise ValueError(f"JointLimits.{name} is NaN at {_joint_index(np.isnan(value))}")
        if not name.startswith("pos") and not np.isfinite(value).all():
            bad = ~np.isfinite(value)
            raise ValueError(f"JointLimits.{name} is not finite at {_joint_index(bad)}")
    for field in _FIELDS:
        lo, hi = np.broadcast_arrays(values[f"{field}_min"], values[f"{field}_max"])
        bad = lo >= hi
        if bad.any():
            raise ValueError(f"JointLimits.{field}_min >= {field}_max at {_joint_index(bad)}")
        if field != "pos":
            if (lo >= 0).any():
                raise ValueError(f"JointLimits.{field}_min must be < 0, at {_joint_index(lo >= 0)}")
            if (hi <= 0).any():
                raise ValueError(
                    f"JointLimits.{field}_max must be > 0, at {_joint_index(hi <= 0)}")
    for name, bad in (("pos_min", np.isposinf(values["pos_min"])),
                      ("pos_max", np.isneginf(values["pos_max"]))):
        if bad.any():
            raise ValueError(f"JointLimits.{name} is infinite on the wrong side at "
                             f"{_joint_index(bad)}")


def _check_dt(dt):
    """Validate a concrete ``dt`` (s): finite and > 0 everywhere."""
    if not _is_concrete(dt):
        return dt
    arr = np.asarray(dt)
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"dt must be numeric, got {arr.dtype}")
    if not np.isfinite(arr).all():
        raise ValueError("dt must be finite")
    if (arr <= 0).any():
        raise ValueError(f"dt must be > 0, got {dt!r}")
    return dt
