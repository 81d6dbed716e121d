"""Obtaining the reference policy pi_pre of BCQL: a given model, a saved one, BC, or a CQL trained first.

Plain functions with explicit arguments: :class:`~sb3_bcql.bcql.bcql.BCQL` calls them, and nothing here
imports it.
"""

from __future__ import annotations

import copy
import inspect
import os
import pathlib
from collections.abc import Sequence
from typing import Any

import torch as th
from gymnasium import spaces
from minari import MinariDataset
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.policies import BasePolicy

from sb3_bcql.common.loading import load_model
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.cql import CQL
from sb3_bcql.cql.policies import CQLPolicy

REFERENCE_KINDS = ("cql", "bc")

#: the parameters of CQL's constructor that are not settings of the algorithm: the reference CQL gets
#: its own (the data, no env, a seed of its own, the model's device, the model's logger)
NOT_CQL_SETTINGS = frozenset(
    ("self", "policy", "env", "dataset", "download", "tensorboard_log", "verbose", "seed", "device")
    + ("_init_setup_model",)
)


def backbone_setting_names(backbone: type[BaseAlgorithm]) -> list[str]:
    """The names of ``backbone``'s settings (its speed options included), read from its constructor's signature."""
    parameters = inspect.signature(backbone.__init__).parameters.values()
    return [
        p.name for p in parameters if p.name not in NOT_CQL_SETTINGS and p.kind is not inspect.Parameter.VAR_KEYWORD
    ]


def cql_setting_names() -> list[str]:
    """The names of CQL's settings, its speed options included, read from its constructor's signature."""
    return backbone_setting_names(CQL)


def backbone_settings(model: BaseAlgorithm, backbone: type[BaseAlgorithm]) -> dict[str, Any]:
    """Every ``backbone`` setting of ``model``, as keyword arguments of ``backbone``."""
    return {name: copy.deepcopy(getattr(model, name)) for name in backbone_setting_names(backbone)}


def cql_settings(model: CQL) -> dict[str, Any]:
    """Every CQL setting of ``model``, as keyword arguments of :class:`CQL`."""
    return backbone_settings(model, CQL)


def has_squashed_gaussian_actor(policy: BasePolicy) -> bool:
    """Whether ``policy``'s actor is SAC's tanh-squashed Gaussian (CQL's, BCQL's, SAC's): the distribution whose
    entropy BCQL's boundary states are chosen by."""
    actor = getattr(policy, "actor", None)
    return isinstance(getattr(actor, "action_dist", None), SquashedDiagGaussianDistribution)


def has_actor_of_kind(policy: BasePolicy, actor_kind: str) -> bool:
    """Whether ``policy``'s actor is of the registry's ``actor_kind``: a SAC-style squashed Gaussian, or IQL's
    Gaussian with a state-dependent spread (one of the same spread everywhere has the same entropy at every state:
    no boundary state can raise it)."""
    if actor_kind == "squashed_gaussian":
        return has_squashed_gaussian_actor(policy)
    from sb3_bcql.iql.policies import GaussianActor

    actor = getattr(policy, "actor", None)
    return isinstance(actor, GaussianActor) and actor.state_dependent_std


#: what each kind of reference actor is, for the error that refuses another
ACTOR_KIND_TEXT = {
    "squashed_gaussian": "a SAC-style actor, a tanh-squashed Gaussian (CQL, CalQL, BCQL, SAC, without gSDE)",
    "gaussian": "IQL's Gaussian actor with a state-dependent spread (an IQL or BIQL trained with "
    "policy_kwargs=dict(state_dependent_std=True))",
}


def _refuse_actor(model: BaseAlgorithm, actor_kind: str = "squashed_gaussian") -> None:
    if not has_actor_of_kind(model.policy, actor_kind):
        raise ValueError(
            f"The reference policy must have {ACTOR_KIND_TEXT[actor_kind]}, whose entropy the generator climbs and "
            f"the boundary term compares; the given {type(model).__name__}'s is not."
        )


def check_reference_spec(
    spec: Any, kinds: tuple[str, ...] = REFERENCE_KINDS, actor_kind: str = "squashed_gaussian"
) -> None:
    """Refuse a reference policy spec that cannot work, before any training.

    :param kinds: the names of the references trained here
    :param actor_kind: the kind a given model's actor must be of
    """
    names = " nor ".join(map(repr, kinds))
    if isinstance(spec, BaseAlgorithm):
        _refuse_actor(spec, actor_kind)
        return
    if isinstance(spec, (str, os.PathLike)):
        if str(spec) in kinds:
            return
        path = pathlib.Path(spec)
        if not path.exists() and not path.with_suffix(".zip").exists():
            raise FileNotFoundError(
                f"reference_policy={str(spec)!r} is neither {names} nor a saved model: no file at {path}. Pass a "
                f"trained model with {ACTOR_KIND_TEXT[actor_kind]}, a path to one, or one of {', '.join(kinds)}."
            )
        return
    raise TypeError(
        f"reference_policy must be a model, a path or one of {', '.join(kinds)}, not {type(spec).__name__}."
    )


def check_reference_spaces(policy: BasePolicy, observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """Refuse a reference policy whose spaces are not those of the data."""
    for name, ours in (("observation_space", observation_space), ("action_space", action_space)):
        theirs = getattr(policy, name)
        if theirs.shape != ours.shape:
            raise ValueError(
                f"The reference policy's {name.replace('_', ' ')} {theirs} differs from the dataset's {ours}: "
                "use a reference trained on the same env."
            )


def given_policy(
    spec: str | os.PathLike | BaseAlgorithm,
    device: th.device,
    classes: Sequence[type[BaseAlgorithm]] = (CQL, SAC),
    actor_kind: str = "squashed_gaussian",
) -> tuple[BasePolicy, float | None]:
    """The policy of a given model, or of a model saved by one of ``classes`` (a copy, on ``device``), its actor
    of ``actor_kind``, and the model's entropy coefficient (:func:`final_ent_coef`)."""
    if isinstance(spec, BaseAlgorithm):
        _refuse_actor(spec, actor_kind)
        return copy.deepcopy(spec.policy).to(device), final_ent_coef(spec)
    model = load_model(spec, classes)
    _refuse_actor(model, actor_kind)
    return model.policy.to(device), final_ent_coef(model)


def train_reference(
    backbone: type[OfflineAlgorithm],
    dataset: MinariDataset,
    n_steps: int,
    settings: dict[str, Any],
    logger: Logger,
    progress: bool = False,
) -> tuple[BasePolicy, float | None]:
    """A ``backbone`` model trained first on ``dataset`` for ``n_steps`` steps with ``settings`` (the paper's choice,
    with CQL).

    :param settings: keyword arguments of ``backbone`` (``policy`` among them, default ``"MlpPolicy"``)
    :param logger: where the reference logs, every key under ``reference/``
    :return: its policy, and its final entropy coefficient where it has one (how much of a SAC-style reference's
        uncertainty is SAC's entropy bonus rather than the data's: it starts at 1 and falls as the temperature is
        learned)
    """
    settings = dict(settings)
    policy = settings.pop("policy", "MlpPolicy")
    reference = backbone(policy, None, dataset=dataset, **settings)
    reference.set_logger(PrefixedLogger(logger, "reference"))
    reference.learn(n_steps, progress_bar=progress, log_interval=1000, tb_log_name="reference")
    return reference.policy, final_ent_coef(reference)


def train_cql(
    dataset: MinariDataset, n_steps: int, settings: dict[str, Any], logger: Logger, progress: bool = False
) -> tuple[CQLPolicy, float]:
    """A CQL trained first on ``dataset`` (:func:`train_reference` of :class:`CQL`)."""
    policy, ent_coef = train_reference(CQL, dataset, n_steps, settings, logger, progress)
    assert isinstance(policy, CQLPolicy) and ent_coef is not None, "a CQL has a learned or a fixed coefficient"
    return policy, ent_coef


def final_ent_coef(model: Any) -> float | None:
    """The entropy coefficient a SAC-style model (SB3's SAC, CQL, BCQL) has now, learned or fixed; ``None`` for
    a model without one (a policy alone)."""
    log_ent_coef = getattr(model, "log_ent_coef", None)
    if log_ent_coef is not None:
        return float(log_ent_coef.detach().exp())
    ent_coef = getattr(model, "ent_coef_tensor", None)
    return None if ent_coef is None else float(ent_coef)


class PrefixedLogger(Logger):
    """Writes to the outputs of ``logger``, every key as ``prefix/key``: the reference CQL's
    ``train/critic_loss`` becomes ``reference/train/critic_loss`` instead of landing on BCQL's own
    curves (at the same steps: both count from 0)."""

    def __init__(self, logger: Logger, prefix: str):
        super().__init__(folder=logger.get_dir(), output_formats=logger.output_formats)
        self.level = logger.level
        self.prefix = prefix

    def record(self, key: str, value: Any, exclude: str | tuple[str, ...] | None = None) -> None:
        super().record(f"{self.prefix}/{key}", value, exclude)

    def record_mean(self, key: str, value: float | None, exclude: str | tuple[str, ...] | None = None) -> None:
        super().record_mean(f"{self.prefix}/{key}", value, exclude)
