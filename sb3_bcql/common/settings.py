"""Settings declared once: an algorithm's own hyperparameters, typed and ranged in its constructor's signature.

An algorithm declares each of its own settings in its ``__init__`` signature, as SB3's algorithms do, with its
range in the annotation (``cql_alpha: NonNegative = 5.0``, ``expectile: Annotated[float, Number(low=0.0,
high=1.0, low_open=True, high_open=True)] = 0.7``), documents it in its class docstring and stores it as an
attribute of the same name, as SB3 does (``tests/test_settings.py`` checks all three for every algorithm).
:func:`check_own_settings` checks the values against the declaration at the top of the constructor, before any
work; ``load()`` re-checks a file's values through the same constructor
(:meth:`~sb3_bcql.common.offline.OfflineAlgorithm.check_settings`). The offline base's settings (learning rate,
batch size, ...) are checked by the base.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, get_origin

from stable_baselines3.common.type_aliases import Schedule

from sb3_bcql.common.validation import check_choice, check_flag, check_integer, check_number, check_rate


class Check:
    """A constraint on a setting's value, carried in its annotation: called with the setting's name and value, it
    raises ``ValueError`` (or ``TypeError``) naming the setting where the value is out of its range."""

    def __call__(self, name: str, value: Any) -> None:
        raise NotImplementedError


@dataclass(frozen=True)
class Number(Check):
    """A real number within bounds (:func:`~sb3_bcql.common.validation.check_number`); ``None`` where
    ``allow_none``."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    allow_infinite: bool = False
    allow_none: bool = False

    def __call__(self, name: str, value: Any) -> None:
        if value is None and self.allow_none:
            return
        check_number(
            name, value, low=self.low, high=self.high, low_open=self.low_open, high_open=self.high_open,
            allow_infinite=self.allow_infinite,
        )  # fmt: skip


@dataclass(frozen=True)
class Integer(Check):
    """An integer ``>= low`` (and ``<= high``); ``None`` where ``allow_none``."""

    low: int = 1
    high: int | None = None
    allow_none: bool = False

    def __call__(self, name: str, value: Any) -> None:
        check_integer(name, value, low=self.low, high=self.high, allow_none=self.allow_none)


@dataclass(frozen=True)
class Rate(Check):
    """A learning rate or a schedule of one (:func:`~sb3_bcql.common.validation.check_rate`)."""

    allow_none: bool = False

    def __call__(self, name: str, value: Any) -> None:
        check_rate(name, value, allow_none=self.allow_none)


@dataclass(frozen=True)
class IsFlag(Check):
    """``True`` or ``False``."""

    def __call__(self, name: str, value: Any) -> None:
        check_flag(name, value)


@dataclass(frozen=True)
class OneOf(Check):
    """One of a few values."""

    choices: tuple[Any, ...]

    def __call__(self, name: str, value: Any) -> None:
        check_choice(name, value, self.choices)


@dataclass(frozen=True)
class Satisfies(Check):
    """A check of its own: ``function(name, value)`` raises where the value is refused."""

    function: Callable[[str, Any], None]

    def __call__(self, name: str, value: Any) -> None:
        self.function(name, value)


#: the common ranges, as annotations
NonNegative = Annotated[float, Number(low=0.0)]
Positive = Annotated[float, Number(low=0.0, low_open=True)]
Real = Annotated[float, Number()]
PositiveInt = Annotated[int, Integer()]
Flag = Annotated[bool, IsFlag()]
OptionalRate = Annotated[float | Schedule | None, Rate(allow_none=True)]
OptionalNonNegative = Annotated[float | None, Number(low=0.0, allow_none=True)]


@functools.cache
def declared_checks(owner: type) -> dict[str, Check]:
    """The settings ``owner.__init__`` declares with a :class:`Check` in their annotation, in signature order, each
    with its check (the annotations are read as ``typing.get_type_hints`` reads them, one by one)."""
    init = owner.__dict__["__init__"]
    namespace = {**vars(__import__("typing")), **init.__globals__}
    checks: dict[str, Check] = {}
    for name, parameter in inspect.signature(init).parameters.items():
        annotation = parameter.annotation
        if isinstance(annotation, str):
            try:
                annotation = eval(annotation, namespace)  # noqa: S307 - the package's own source annotations
            except Exception:  # noqa: BLE001 - a type of the signature only, not a setting with a range
                continue
        if get_origin(annotation) is Annotated:
            found = [meta for meta in annotation.__metadata__ if isinstance(meta, Check)]
            if found:
                checks[name] = found[0]
    return checks


def check_own_settings(owner: type, arguments: dict[str, Any]) -> None:
    """Check each setting ``owner.__init__`` declares with a range (:func:`declared_checks`) on the values of that
    constructor's ``locals()``, in signature order, before any work.

    :raises ValueError: naming the first setting out of its range
    """
    for name, check in declared_checks(owner).items():
        check(name, arguments[name])


__all__ = [
    "Check", "Flag", "Integer", "IsFlag", "NonNegative", "Number", "OneOf", "OptionalNonNegative", "OptionalRate",
    "Positive", "PositiveInt", "Rate", "Real", "Satisfies", "Schedule", "check_own_settings", "declared_checks",
]  # fmt: skip
