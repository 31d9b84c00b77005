"""Checks of user input that name the argument, the allowed values and the fix; the warning category of the package."""

from __future__ import annotations

import numbers
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["HAPIWarning", "check_choice", "check_integer", "check_real", "numeric", "warn_at_caller"]


class HAPIWarning(UserWarning):
    """Data or numerics that the algorithms handle but that deserve the user's attention."""


def _library_folders() -> tuple[str, ...]:
    """The package folders whose frames a warning skips: sb3-hapi's and Stable-Baselines3's."""
    folders = [str(Path(__file__).resolve().parents[1])]
    sb3 = sys.modules.get("stable_baselines3")
    if sb3 is not None and sb3.__file__ is not None:
        folders.append(str(Path(sb3.__file__).resolve().parent))
    return tuple(folder + "/" for folder in folders)


def warn_at_caller(message: str, category: type[Warning] = HAPIWarning) -> None:
    """Issue ``message`` at the first frame outside sb3-hapi and Stable-Baselines3: the user's own call.

    A warning raised during ``learn()`` sits under SB3's loop and callbacks, so no fixed ``stacklevel`` reaches the
    user's line (``model.learn(...)`` in a script, a test, rl-zoo3's ``train``); the frames are walked instead.
    """
    folders = _library_folders()
    frame, level = sys._getframe(1), 2  # level 2: the caller of this function
    while frame.f_back is not None and str(Path(frame.f_code.co_filename).resolve()).startswith(folders):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, category, stacklevel=level)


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
