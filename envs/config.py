"""Eager validation of environment configs: every error is a ``ValueError`` naming the field."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["merge", "check_bool", "check_optional_bool", "check_choice", "check_positive",
           "check_fraction", "whole_ratio"]

# Two times whose ratio must be a whole number (steps per episode, physics
# substeps per decision step) may differ from one by this relative amount:
# 1 / 240 and 5 s * 20 Hz are not exact in binary floating point.
RATIO_RTOL = 1e-9


def merge(name: str, defaults: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict:
    """``defaults`` updated by ``overrides``; an unknown key raises ``ValueError``."""
    unknown = sorted(set(overrides) - set(defaults))
    if unknown:
        raise ValueError(f"{name}: unknown config field(s) {unknown}; "
                         f"known: {sorted(defaults)}")
    cfg = dict(defaults)
    cfg.update(overrides)
    return cfg


def check_choice(cfg: Mapping[str, Any], field: str, choices: Iterable[str]) -> str:
    """``cfg[field]`` if it is one of ``choices``."""
    choices = tuple(choices)
    value = cfg[field]
    if value not in choices:
        raise ValueError(f"{field} must be one of {choices}, got {value!r}")
    return value


def check_bool(cfg: Mapping[str, Any], field: str) -> bool:
    """``cfg[field]`` if it is a bool (not a number or a string)."""
    value = cfg[field]
    if not isinstance(value, bool):
        raise ValueError(f"{field} must be true or false, got {value!r}")
    return value


def check_optional_bool(cfg: Mapping[str, Any], field: str) -> bool | None:
    """``cfg[field]`` if it is a bool or ``None`` (JSON ``null``: "let the
    library choose")."""
    value = cfg[field]
    if value is not None and not isinstance(value, bool):
        raise ValueError(f"{field} must be true, false or null, got {value!r}")
    return value


def _number(cfg: Mapping[str, Any], field: str) -> float:
    value = cfg[field]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{field} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{field} must be finite, got {value!r}")
    return value


def check_positive(cfg: Mapping[str, Any], field: str) -> float:
    """``cfg[field]`` as a float if it is finite and > 0."""
    value = _number(cfg, field)
    if value <= 0:
        raise ValueError(f"{field} must be > 0, got {value!r}")
    return value


def check_fraction(cfg: Mapping[str, Any], field: str, *, closed_high: bool = False) -> float:
    """``cfg[field]`` as a float in ``[0, 1)`` (or ``[0, 1]`` with ``closed_high``)."""
    value = _number(cfg, field)
    if value < 0 or value > 1 or (value == 1 and not closed_high):
        interval = "[0, 1]" if closed_high else "[0, 1)"
        raise ValueError(f"{field} must lie in {interval}, got {value!r}")
    return value


def whole_ratio(numerator: float, denominator: float, field: str) -> int:
    """``numerator / denominator`` as an int >= 1, or ``ValueError`` naming ``field``."""
    ratio = numerator / denominator
    whole = round(ratio)
    if whole < 1 or abs(ratio - whole) > RATIO_RTOL * max(1.0, ratio):
        raise ValueError(f"{field}: {numerator!r} / {denominator!r} = {ratio!r} "
                         "is not a whole number >= 1")
    return int(whole)
