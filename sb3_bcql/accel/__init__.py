"""How the networks of CQL (and BCQL) are run: precision, compilation, the blocked critic.

CQL's update calls one :class:`CriticEvaluator` for the actor's and the critics' forwards.
:func:`make_speed_options` checks a model's :class:`SpeedOptions`,
and :func:`make_critic_evaluator` builds the evaluator once from them, by applying each module of
:data:`SPEED_MODES` in turn. None of them
changes the results beyond float rounding; removing one is deleting its module, its line in
:data:`SPEED_MODES` and its field of :class:`SpeedOptions`.
"""

from __future__ import annotations

import torch as th
from stable_baselines3.sac.policies import SACPolicy

from sb3_bcql.accel import blocked_critic, compiled, mixed_precision
from sb3_bcql.accel.evaluator import CriticEvaluator
from sb3_bcql.accel.options import SpeedKwargs, SpeedOptions

#: the speed modes, applied in this order over SB3's forwards: each module has ``validate(options)``
#: and ``apply(evaluator, options)``
SPEED_MODES = (mixed_precision, compiled, blocked_critic)


def make_speed_options(**kwargs: object) -> SpeedOptions:
    """:class:`SpeedOptions` of ``kwargs``, refused with a clear error where a speed mode cannot take them."""
    options = SpeedOptions(**kwargs)  # type: ignore[arg-type]
    for mode in SPEED_MODES:
        mode.validate(options)
    return options


def make_critic_evaluator(policy: SACPolicy, options: SpeedOptions, device: th.device) -> CriticEvaluator:
    """The evaluator of ``policy``'s networks that ``options`` ask for."""
    evaluator = CriticEvaluator(policy, device)
    for mode in SPEED_MODES:
        mode.apply(evaluator, options)
    return evaluator


__all__ = [
    "SPEED_MODES",
    "CriticEvaluator",
    "SpeedKwargs",
    "SpeedOptions",
    "make_critic_evaluator",
    "make_speed_options",
]
