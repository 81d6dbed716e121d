"""Checks of the hyperparameters, run when a model is built, before any work.

Each check names the parameter, what it must be and what it got. Numbers must be real numbers (not
``bool``, not strings), finite and in range; integers must be integers (a float such as ``2.5`` or ``256.0``
is refused: a batch size or a step count is counted, never rounded). A string that reads as a number gets a
hint: YAML 1.1, which PyYAML follows, reads ``3e-4`` (no dot) as a string.
"""

from __future__ import annotations

import math
import numbers
import warnings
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


def check_integer(
    name: str, value: Any, *, low: int = 1, high: int | None = None, allow_none: bool = False
) -> int | None:
    """``value`` as an int, if it is an integer ``>= low`` (and ``<= high``; ``None`` where ``allow_none``); else
    ``ValueError``."""
    if value is None and allow_none:
        return None
    wanted = f"an integer >= {low}{f' and <= {high:,}' if high is not None else ''}{' or None' if allow_none else ''}"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"`{name}` must be {wanted}, got {_kind(value)}{_yaml_hint(value)}.")
    number = int(value)
    if number < low or (high is not None and number > high):
        raise ValueError(f"`{name}` must be {wanted}, got {value}.")
    return number


#: the largest magnitude of ``reward_scale``: the usual scales are near 1 (CORL's ``1000 / (max - min return)``)
MAX_REWARD_SCALE = 1e6
#: the largest magnitude a scaled reward may reach: a critic's targets sum rewards over about ``1 / (1 - gamma)``
#: steps in float32, so larger rewards would overflow them (or lose every digit of the smaller terms)
MAX_SCALED_REWARD = 1e10
#: the largest learning rate: with Adam, rates above 1 make any of these networks diverge at the first steps
MAX_LEARNING_RATE = 1.0

#: the largest batch a model samples: a batch is drawn and run through the networks at once, so a larger one
#: would only exhaust memory (offline RL uses 256 to 1024; ReBRAC's largest is 1024)
MAX_BATCH_SIZE = 2**20


def check_rate(name: str, value: Any, *, allow_none: bool = False) -> None:
    """A learning rate: a finite number > 0 and <= :data:`MAX_LEARNING_RATE`, or a schedule (a callable of the
    remaining progress) whose rate is such a number at the start (progress remaining 1) and a finite number >= 0
    at the end (0): rl_zoo3 wraps a constant of its files in a schedule, so ``learning_rate: .inf`` arrives as
    one."""
    if value is None and allow_none:
        return
    if not callable(value):
        check_number(name, value, low=0.0, low_open=True, high=MAX_LEARNING_RATE)
        return
    for progress, low_open in ((1.0, True), (0.0, False)):
        try:
            rate = value(progress)
        except Exception as error:  # a user's schedule, failing in its own way
            raise ValueError(
                f"`{name}` is a schedule that fails at progress_remaining={progress:g} ({type(error).__name__}: "
                f"{error}): it must map the remaining progress (1 to 0) to a learning rate."
            ) from None
        check_number(name, rate, low=0.0, low_open=low_open, high=MAX_LEARNING_RATE)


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


def check_activation(activation_fn: Any) -> None:
    """``policy_kwargs["activation_fn"]``: an ``nn.Module`` class built without arguments that maps a batch of
    features to features of the same shape (``nn.ReLU``, ``nn.Tanh``); else ``ValueError``, before any network
    is built."""
    import torch as th

    if not (isinstance(activation_fn, type) and issubclass(activation_fn, th.nn.Module)):
        raise ValueError(f"`activation_fn` must be an activation class such as nn.ReLU, got {_kind(activation_fn)}.")
    try:
        with warnings.catch_warnings():  # nn.Softmax's warning of an implicit dimension is for its own users
            warnings.simplefilter("ignore")
            features = activation_fn()(th.zeros(2, 3))
    except Exception as error:  # any failure of a class that is not an activation
        raise ValueError(
            f"`activation_fn` must be an activation class built without arguments, such as nn.ReLU or nn.Tanh: "
            f"{activation_fn.__name__} fails so ({type(error).__name__}: {error})."
        ) from None
    if not isinstance(features, th.Tensor) or features.shape != (2, 3):
        raise ValueError(
            f"`activation_fn` must map features to features of the same shape, as nn.ReLU does: "
            f"{activation_fn.__name__} does not."
        )


def check_optimizer(optimizer_class: Any, optimizer_kwargs: Any) -> None:
    """``policy_kwargs["optimizer_class"]`` (and ``optimizer_kwargs``): a ``torch.optim.Optimizer`` class that
    takes one gradient step with ``step()`` alone (``th.optim.LBFGS`` needs a closure, which SB3's training
    loops do not pass); else ``ValueError``. Tried on one parameter, before any network is built."""
    import torch as th

    if not (isinstance(optimizer_class, type) and issubclass(optimizer_class, th.optim.Optimizer)):
        raise ValueError(
            f"`optimizer_class` must be a torch optimiser class such as th.optim.Adam, got {_kind(optimizer_class)}."
        )
    if not isinstance(optimizer_kwargs, dict):
        raise ValueError(f"`optimizer_kwargs` must be a dict of keyword arguments, got {_kind(optimizer_kwargs)}.")
    parameter = th.nn.Parameter(th.ones(2))
    try:
        optimizer = optimizer_class([parameter], **{"lr": 1e-3, **optimizer_kwargs})
        parameter.sum().backward()
        optimizer.step()
    except Exception as error:  # any failure of the optimiser on a plain step
        raise ValueError(
            f"`optimizer_class` {optimizer_class.__name__} (with optimizer_kwargs {optimizer_kwargs}) cannot take a "
            f"plain step() as SB3 trains ({type(error).__name__}: {error}): use one such as th.optim.Adam or AdamW."
        ) from None


def check_policy_kwargs(policy_kwargs: dict[str, Any]) -> None:
    """The parts of ``policy_kwargs`` that would fail only once networks are built or trained: ``net_arch``
    (:func:`check_net_arch`), ``activation_fn`` (:func:`check_activation`), ``optimizer_class`` and
    ``optimizer_kwargs`` (:func:`check_optimizer`); and that every key is a name (they become keyword arguments)."""
    unnamed = [key for key in policy_kwargs if not isinstance(key, str)]
    if unnamed:
        raise ValueError(
            f"`policy_kwargs` keys are the policy's argument names; {unnamed[0]!r} ({type(unnamed[0]).__name__}) is "
            "not a name. Write them as strings: dict(net_arch=[64, 64]) or {'net_arch': [64, 64]}."
        )
    if "net_arch" in policy_kwargs:
        check_net_arch(policy_kwargs["net_arch"])
    if policy_kwargs.get("activation_fn") is not None:
        check_activation(policy_kwargs["activation_fn"])
    if policy_kwargs.get("optimizer_class") is not None or policy_kwargs.get("optimizer_kwargs"):
        import torch as th

        check_optimizer(
            policy_kwargs.get("optimizer_class") or th.optim.Adam, policy_kwargs.get("optimizer_kwargs") or {}
        )


def check_policy_kwargs_argument(name: str, policy_kwargs: Any) -> None:
    """Refuse ``policy_kwargs`` that are not a dict (or ``None``), or whose entries the policy would refuse
    (:func:`check_policy_kwargs`)."""
    if policy_kwargs is not None and not isinstance(policy_kwargs, dict):
        raise TypeError(f"`{name}` must be a dict of keyword arguments or None, got {type(policy_kwargs).__name__}.")
    if policy_kwargs:
        check_policy_kwargs(policy_kwargs)


def check_flag(name: str, value: Any) -> bool:
    """``value`` if it is a ``bool`` (NumPy's included); else ``ValueError`` (``"False"`` and ``0`` are not flags)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"`{name}` must be True or False, got {_kind(value)}.")
    return bool(value)


def check_choice(name: str, value: Any, choices: tuple[Any, ...]) -> None:
    """Refuse ``value`` unless it is one of ``choices``."""
    if not any(value == choice and type(value) is type(choice) for choice in choices):
        raise ValueError(f"`{name}` must be one of {', '.join(map(repr, choices))}, got {_kind(value)}.")
