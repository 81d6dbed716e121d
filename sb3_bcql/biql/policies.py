"""BIQL's policy: IQL's, with a state-dependent spread by default (the boundary term needs an entropy that varies
from state to state)."""

from __future__ import annotations

from typing import Any

from gymnasium import spaces
from stable_baselines3.common.type_aliases import Schedule

from sb3_bcql.iql.policies import IQLPolicy


class BIQLPolicy(IQLPolicy):
    """:class:`~sb3_bcql.iql.policies.IQLPolicy` with ``state_dependent_std=True`` by default: the log std is a
    head of the actor's network, so the policy's entropy is a function of the state that the boundary term can
    raise where it should. Every other parameter is IQLPolicy's."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Box, lr_schedule: Schedule, **kwargs: Any):
        kwargs.setdefault("state_dependent_std", True)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)


MlpPolicy = BIQLPolicy
