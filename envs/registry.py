"""Environment registry: ``make(name, **config)`` and ``registered()``."""

from __future__ import annotations

import importlib
from collections.abc import Callable

from brax.envs.base import Env

__all__ = ["make", "registered", "default_config"]

# name -> (module, class name, fixed config). Modules import lazily so that a
# kinematic environment does not import mujoco.
_REGISTRY: dict[str, tuple[str, str, dict]] = {
    "velocity_max": ("envs.velocity_max", "VelocityMax", {}),
    "ball_on_plate": ("envs.ball_on_plate", "BallOnPlate", {}),
    "ball_on_plate_in_place": ("envs.ball_on_plate", "BallOnPlate", {"variant": "in_place"}),
    "ball_on_plate_on_plate": ("envs.ball_on_plate", "BallOnPlate", {"variant": "on_plate"}),
}


def registered() -> tuple[str, ...]:
    """Names :func:`make` accepts, sorted."""
    return tuple(sorted(_REGISTRY))


def _entry(name: str) -> tuple[Callable[..., Env], Callable[[], dict], dict]:
    if name not in _REGISTRY:
        raise ValueError(f"name: unknown environment {name!r}; registered: {registered()}")
    module_name, cls_name, fixed = _REGISTRY[name]
    module = importlib.import_module(module_name)
    return getattr(module, cls_name), module.default_config, fixed


def default_config(name: str) -> dict:
    """The config fields of environment ``name`` and their defaults."""
    _, defaults, fixed = _entry(name)
    cfg = defaults()
    cfg.update(fixed)
    return cfg


def make(name: str, **config) -> Env:
    """A new environment ``name`` with ``config`` overriding its defaults.

    Raises ``ValueError`` naming the field for an unknown name, an unknown
    config field or an invalid value (checked eagerly, before any tracing).
    """
    cls, _, fixed = _entry(name)
    clash = sorted(set(config) & set(fixed))
    if clash:
        raise ValueError(f"{name}: config field(s) {clash} are fixed by this variant")
    return cls(**fixed, **config)
