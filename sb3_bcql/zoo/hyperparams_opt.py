"""Optuna samplers of the algorithms' hyperparameters, in rl_zoo3's sampler/converter form.

Each algorithm declares its search space in its folder (``search_space.py``: ``SEARCH_SPACE``, named by its
:mod:`sb3_bcql.registry` entry): a mapping of searched name → (the model argument it sets, how it is suggested).
:func:`sample_params` and :func:`convert_params` turn a space into rl_zoo3's sampler and converter. A sampler takes
``(trial, n_actions, n_envs, additional_args)`` and returns model kwargs, as rl_zoo3's ``HYPERPARAMS_SAMPLER``
entries do; a converter turns a finished trial's ``params`` back into kwargs (``--trial-id`` with ``--storage``).
A searched name that is not its argument's sets that key inside the argument's mapping (``net_arch`` in
``policy_kwargs``, BCQL's ``entropy_weight`` in ``generator_kwargs``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import optuna

from sb3_bcql.zoo.safe_config import evaluate

#: ``net_arch`` choices, by name (the name is what Optuna stores)
NET_ARCHS: dict[str, list[int]] = {"small": [64, 64], "medium": [256, 256], "big": [256, 256, 256]}

#: a search space: searched name → (the model argument it sets, how it is suggested)
SearchSpace = dict[str, tuple[str, Callable[[optuna.Trial], Any]]]

#: the searches every algorithm shares: the learning rate, the batch size and the net size
COMMON_SPACE: SearchSpace = {
    "learning_rate": ("learning_rate", lambda t: t.suggest_float("learning_rate", 3e-5, 1e-3, log=True)),
    "batch_size": ("batch_size", lambda t: t.suggest_categorical("batch_size", [128, 256, 512])),
    "net_arch": ("policy_kwargs", lambda t: t.suggest_categorical("net_arch", list(NET_ARCHS))),
}


def _base_kwargs(base: dict[str, Any] | None, name: str) -> dict[str, Any]:
    """A nested kwargs mapping of the base hyperparameters (a string is evaluated as rl_zoo3 does, but with
    :func:`~sb3_bcql.zoo.safe_config.evaluate`: literals and torch classes only)."""
    value = (base or {}).get(name) or {}
    return dict(evaluate(value) if isinstance(value, str) else value)


def convert_params(params: dict[str, Any], base: dict[str, Any] | None = None, *, space: SearchSpace) -> dict[str, Any]:
    """Sampled (or stored) trial params → model kwargs; ``base``: the entry's hyperparameters, whose nested
    mappings (``policy_kwargs``, ``generator_kwargs``) the searched values are merged into."""
    kwargs: dict[str, Any] = {}
    for name, (argument, _) in space.items():
        if name not in params:
            continue
        if name == argument:
            kwargs[name] = params[name]
            continue
        nested = kwargs.setdefault(argument, _base_kwargs(base, argument))
        nested[name] = NET_ARCHS[params[name]] if name == "net_arch" else params[name]
    return kwargs


def sample_params(
    trial: optuna.Trial,
    n_actions: int = 0,
    n_envs: int = 1,
    additional_args: dict | None = None,
    *,
    space: SearchSpace,
) -> dict[str, Any]:
    """Suggest every parameter of ``space`` but those whose model argument the user fixed (``-params``: a fixed
    ``policy_kwargs`` fixes ``net_arch``), and return the model kwargs."""
    fixed: set[str] = getattr(trial, "fixed_hyperparams", set())
    for argument, suggest in space.values():
        if argument not in fixed:
            suggest(trial)
    return convert_params(trial.params, getattr(trial, "base_hyperparams", None), space=space)
