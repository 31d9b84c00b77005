"""Checks of user input that name the argument, the allowed values and the fix; the warning category of the package."""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["HAPIWarning", "check_choice", "check_integer", "check_real", "numeric"]


class HAPIWarning(UserWarning):
    """Data or numerics that the algorithms handle but that deserve the user's attention."""


def _hint(hint: str) -> str:
    return f"; {hint}" if hint else ""


def numeric(value: Any) -> Any:
    """A numeric string as the number it spells (YAML 1.1 reads ``1e-3`` as a string), anything else unchanged."""
    if isinstance(value, str):
        try:
            return float(value.strip())
        except ValueError:
            return value
    return value


def check_real(name: str, value: Any, low: float, high: float = np.inf, *, closed_low: bool = False,
               closed_high: bool = False, hint: str = "") -> float:
    """``value`` as a float, or a TypeError/ValueError naming ``name``, the allowed interval and ``hint`` (the fix).

    A numeric string is a TypeError here; hyperparameters pass through :func:`numeric` first.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}{_hint(hint)}")
    number = float(value)
    above = low <= number if closed_low else low < number
    below = number <= high if closed_high else number < high
    if not (np.isfinite(number) and above and below):
        interval = f"{'[' if closed_low else '('}{low:g}, {high:g}{']' if closed_high else ')'}"
        raise ValueError(f"{name} must be a finite number in {interval}, got {value!r}{_hint(hint)}")
    return number


def check_integer(name: str, value: Any, minimum: int = 1, *, hint: str = "") -> int:
    """``value`` as an int ``>= minimum``, else a clear error.

    Integral floats (``1e6``, ``2.0``) are accepted; a string is a TypeError (hyperparameters pass through
    :func:`numeric` first, which turns YAML's ``"1e6"`` into ``1000000.0``).
    """
    kind = "a positive integer" if minimum == 1 else "a non-negative integer" if minimum == 0 else f"an integer >= {minimum}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be {kind}, got {type(value).__name__} {value!r}{_hint(hint)}")
    if not np.isfinite(float(value)) or not float(value).is_integer() or value < minimum:
        raise ValueError(f"{name} must be {kind}, got {value!r}{_hint(hint)}")
    return int(float(value))


def check_choice(name: str, value: Any, choices: Sequence[Any], *, hint: str = "") -> Any:
    """``value`` if it is one of ``choices``, else a ValueError listing them."""
    if value not in choices:
        listed = " or ".join(repr(c) for c in choices)
        raise ValueError(f"{name} must be {listed}, got {value!r}{_hint(hint)}")
    return value
