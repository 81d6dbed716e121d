"""Optuna samplers of CQL's and BCQL's hyperparameters, in rl_zoo3's sampler/converter form.

A sampler takes ``(trial, n_actions, n_envs, additional_args)`` and returns model kwargs, as rl_zoo3's
``HYPERPARAMS_SAMPLER`` entries do; a converter turns a finished trial's ``params`` back into kwargs
(``--trial-id`` with ``--storage``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import optuna

from sb3_bcql.zoo.safe_config import evaluate

#: ``net_arch`` choices, by name (the name is what Optuna stores)
NET_ARCHS: dict[str, list[int]] = {"small": [64, 64], "medium": [256, 256], "big": [256, 256, 256]}


def _base_kwargs(base: dict[str, Any] | None, name: str) -> dict[str, Any]:
    """A nested kwargs mapping of the base hyperparameters (a string is evaluated as rl_zoo3 does, but with
    :func:`~sb3_bcql.zoo.safe_config.evaluate`: literals and torch classes only)."""
    value = (base or {}).get(name) or {}
    return dict(evaluate(value) if isinstance(value, str) else value)


def convert_cql_params(params: dict[str, Any], base: dict[str, Any] | None = None) -> dict[str, Any]:
    """Sampled (or stored) trial params → CQL kwargs; ``base``: the entry's hyperparameters, to merge into."""
    kwargs: dict[str, Any] = {
        key: params[key]
        for key in ("learning_rate", "actor_learning_rate", "cql_alpha", "batch_size", "gamma")
        if key in params
    }
    if "net_arch" in params:
        policy_kwargs = _base_kwargs(base, "policy_kwargs")
        policy_kwargs["net_arch"] = NET_ARCHS[params["net_arch"]]
        kwargs["policy_kwargs"] = policy_kwargs
    return kwargs


def convert_bcql_params(params: dict[str, Any], base: dict[str, Any] | None = None) -> dict[str, Any]:
    """Sampled (or stored) trial params → BCQL kwargs (CQL's, plus lambda and beta_G)."""
    kwargs = convert_cql_params(params, base)
    if "boundary_weight" in params:
        kwargs["boundary_weight"] = params["boundary_weight"]
    if "entropy_weight" in params:
        generator_kwargs = _base_kwargs(base, "generator_kwargs")
        generator_kwargs["entropy_weight"] = params["entropy_weight"]
        kwargs["generator_kwargs"] = generator_kwargs
    return kwargs


#: the searched hyperparameters: name → (the model argument it sets, how it is suggested)
CQL_SPACE: dict[str, tuple[str, Callable[[optuna.Trial], Any]]] = {
    "learning_rate": ("learning_rate", lambda t: t.suggest_float("learning_rate", 3e-5, 1e-3, log=True)),
    "actor_learning_rate": (
        "actor_learning_rate",
        lambda t: t.suggest_float("actor_learning_rate", 1e-5, 3e-4, log=True),
    ),
    "cql_alpha": ("cql_alpha", lambda t: t.suggest_float("cql_alpha", 0.5, 20.0, log=True)),
    "batch_size": ("batch_size", lambda t: t.suggest_categorical("batch_size", [128, 256, 512])),
    "net_arch": ("policy_kwargs", lambda t: t.suggest_categorical("net_arch", list(NET_ARCHS))),
}
BCQL_SPACE = {
    **CQL_SPACE,
    # lambda of Eq. 6 (paper Table 3 sweeps 0-1.5) and beta_G of Eq. 4 (Table 2 sweeps 0.2-2)
    "boundary_weight": ("boundary_weight", lambda t: t.suggest_float("boundary_weight", 0.0, 2.0)),
    "entropy_weight": ("generator_kwargs", lambda t: t.suggest_float("entropy_weight", 0.1, 5.0, log=True)),
}


def _suggest(trial: optuna.Trial, space: dict[str, tuple[str, Callable[[optuna.Trial], Any]]]) -> None:
    """Suggest every parameter of ``space`` but those whose model argument the user fixed (``-params``)."""
    fixed: set[str] = getattr(trial, "fixed_hyperparams", set())
    for argument, suggest in space.values():
        if argument not in fixed:
            suggest(trial)


def sample_cql_params(
    trial: optuna.Trial, n_actions: int = 0, n_envs: int = 1, additional_args: dict | None = None
) -> dict[str, Any]:
    """Critic and actor learning rates, the conservative weight alpha, the batch size and the net size.

    A hyperparameter given with ``-params`` is fixed: it is not searched (``net_arch`` is fixed by
    ``policy_kwargs``).
    """
    _suggest(trial, CQL_SPACE)
    return convert_cql_params(trial.params, getattr(trial, "base_hyperparams", None))


def sample_bcql_params(
    trial: optuna.Trial, n_actions: int = 0, n_envs: int = 1, additional_args: dict | None = None
) -> dict[str, Any]:
    """CQL's, plus lambda (``boundary_weight``) and beta_G (``entropy_weight``, fixed by ``generator_kwargs``)."""
    _suggest(trial, BCQL_SPACE)
    return convert_bcql_params(trial.params, getattr(trial, "base_hyperparams", None))
