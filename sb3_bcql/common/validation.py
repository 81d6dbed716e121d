"""Checks of the hyperparameters, run when a model is built, before any work.

Each check names the parameter, what it must be and what it got. Numbers must be real numbers (not
``bool``, not strings), finite and in range; integers must be integers (a float such as ``2.5`` or ``256.0``
is refused: a batch size or a step count is counted, never rounded). A string that reads as a number gets a
hint: YAML 1.1, which PyYAML follows, reads ``3e-4`` (no dot) as a string.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np


def _kind(value: Any) -> str:
    return f"{value!r} ({type(value).__name__})"


def _yaml_hint(value: Any) -> str:
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            return ""
        return f" (YAML reads {value} as a string: write it with a dot and a sign, e.g. 3.0e-4)"
    return ""


def _bound_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        parts.append(f"{'<' if high_open else '<='} {high:g}")
    return " and ".join(parts)


def check_number(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    allow_infinite: bool = False,
) -> float:
    """``value`` as a float, if it is a finite real number within the bounds; else ``ValueError`` naming ``name``.

    :param low: the smallest value allowed (``low_open``: ``value`` must be above it)
    :param high: the largest value allowed (``high_open``: ``value`` must be below it)
    :param allow_infinite: also accept ``inf`` and ``-inf`` (never NaN), for settings where they mean "no limit"
    """
    bounds = _bound_text(low, high, low_open, high_open)
    wanted = f"a {'non-NaN' if allow_infinite else 'finite'} number{' ' + bounds if bounds else ''}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"`{name}` must be {wanted}, got {_kind(value)}{_yaml_hint(value)}.")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond any float
        raise ValueError(f"`{name}` must be {wanted}, got an integer of {len(str(value))} digits.") from None
    if math.isnan(number) or (not allow_infinite and not math.isfinite(number)):
        raise ValueError(f"`{name}` must be {wanted}, got {number}.")
    too_low = low is not None and (number <= low if low_open else number < low)
    too_high = high is not None and (number >= high if high_open else number > high)
    if too_low or too_high:
        raise ValueError(f"`{name}` must be {wanted}, got {value!r}.")
    return number


def check_integer(name: str, value: Any, *, low: int = 1, allow_none: bool = False) -> int | None:
    """``value`` as an int, if it is an integer ``>= low`` (``None`` where ``allow_none``); else ``ValueError``."""
    if value is None and allow_none:
        return None
    wanted = f"an integer >= {low}{' or None' if allow_none else ''}"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"`{name}` must be {wanted}, got {_kind(value)}{_yaml_hint(value)}.")
    if value < low:
        raise ValueError(f"`{name}` must be {wanted}, got {value}.")
    return int(value)


def check_rate(name: str, value: Any, *, allow_none: bool = False) -> None:
    """A learning rate: a finite number > 0, or a schedule (a callable of the remaining progress)."""
    if (value is None and allow_none) or callable(value):
        return
    check_number(name, value, low=0.0, low_open=True)


def check_net_arch(net_arch: Any) -> None:
    """``policy_kwargs["net_arch"]`` as SB3 takes it: a list of layer widths (integers >= 1), or a dict of such
    lists (``pi``, ``qf``); else ``ValueError``."""
    lists = net_arch.values() if isinstance(net_arch, dict) else [net_arch]
    for layers in lists:
        if not isinstance(layers, (list, tuple)):
            raise ValueError(
                f"`net_arch` must be a list of layer widths such as [256, 256], or a dict of such lists "
                f"(dict(pi=[64], qf=[64])), got {net_arch!r}."
            )
        for width in layers:
            check_integer("net_arch", width)


def check_flag(name: str, value: Any) -> bool:
    """``value`` if it is a ``bool`` (NumPy's included); else ``ValueError`` (``"False"`` and ``0`` are not flags)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"`{name}` must be True or False, got {_kind(value)}.")
    return bool(value)


def check_choice(name: str, value: Any, choices: tuple[Any, ...]) -> None:
    """Refuse ``value`` unless it is one of ``choices``."""
    if not any(value == choice and type(value) is type(choice) for choice in choices):
        raise ValueError(f"`{name}` must be one of {', '.join(map(repr, choices))}, got {_kind(value)}.")
