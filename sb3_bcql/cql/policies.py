"""Policies of CQL: SB3's SAC policy, with observation normalisation and batched action sampling."""

from __future__ import annotations

import math

import torch as th
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch.distributions import Normal

from sb3_bcql.common.policies import NormalizedObservationMixin

#: SB3's ``SquashedDiagGaussianDistribution`` epsilon in ``log(1 - tanh(u)^2 + eps)``
TANH_EPS = 1e-6
LOG_2PI = math.log(2.0 * math.pi)


class CQLPolicy(NormalizedObservationMixin, SACPolicy):
    """SB3's ``SACPolicy`` (actor, ``n_critics`` Q-networks and their targets) for offline data.

    Takes every argument of :class:`stable_baselines3.sac.policies.SACPolicy`
    (``net_arch=dict(pi=[...], qf=[...])`` gives the actor and the critics their own
    architectures, ``n_critics`` the number of Q-networks). Adds an
    :class:`~sb3_bcql.common.policies.ObservationNormalizer` applied to the raw observations
    given to ``predict()``; the networks themselves see normalised observations.

    The default optimiser is SB3's (Adam) in PyTorch's fused implementation (``fused=True``: one
    kernel per parameter and step instead of about a dozen; the same update up to float rounding).
    ``optimizer_kwargs`` that name ``fused`` or ``foreach``, and other optimiser classes, are passed on
    unchanged.

    The actor's squashed Gaussian is :class:`UncheckedSquashedDiagGaussian` (no per-step argument
    validation, which reads tensors back to the host); with ``use_sde=True`` it is SB3's.
    """

    def __init__(self, *args, **kwargs):
        kwargs["optimizer_kwargs"] = fused_adam_kwargs(kwargs.get("optimizer_class"), kwargs.get("optimizer_kwargs"))
        super().__init__(*args, **kwargs)
        self._build_normalizer(self.observation_space)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> Actor:
        actor = super().make_actor(features_extractor)
        if type(actor.action_dist) is SquashedDiagGaussianDistribution:
            dist = actor.action_dist
            actor.action_dist = UncheckedSquashedDiagGaussian(dist.action_dim, dist.epsilon)
        return actor


class UncheckedSquashedDiagGaussian(SquashedDiagGaussianDistribution):
    """SB3's ``SquashedDiagGaussianDistribution`` with ``torch.distributions``' argument validation off.

    The validation checks the mean and the std of every new distribution, and every sample given to
    ``log_prob``, with a ``bool()`` of a device tensor: on a GPU each check waits for the device,
    six times per CQL step (counted on CPU: mean and std of two distributions, two samples). The
    values are the same; a non-finite mean or std is caught by the finite check of the losses instead
    (``finite_check_freq``).
    """

    def proba_distribution(self, mean_actions: th.Tensor, log_std: th.Tensor) -> UncheckedSquashedDiagGaussian:
        action_std = th.ones_like(mean_actions) * log_std.exp()
        self.distribution = Normal(mean_actions, action_std, validate_args=False)
        return self


def fused_adam_kwargs(optimizer_class: type[th.optim.Optimizer] | None, optimizer_kwargs: dict | None) -> dict:
    """``optimizer_kwargs`` with ``fused=True`` added when the optimiser is Adam (SB3's default,
    ``optimizer_class=None``) and the user chose no implementation (``fused`` / ``foreach``)."""
    kwargs = dict(optimizer_kwargs or {})
    if optimizer_class in (None, th.optim.Adam) and not {"fused", "foreach"} & kwargs.keys():
        kwargs["fused"] = True
    return kwargs


def stepped_parameters(optimizer: th.optim.Optimizer) -> list[th.Tensor]:
    """The parameters ``optimizer`` updates: a loss that only it steps need backpropagate into these
    (``loss.backward(inputs=...)``), not into the other networks its graph passes through."""
    return [p for group in optimizer.param_groups for p in group["params"]]


def sample_squashed_gaussian(mean: th.Tensor, log_std: th.Tensor, n_samples: int) -> tuple[th.Tensor, th.Tensor]:
    """Draw ``n_samples`` tanh-squashed Gaussian actions per row from one set of parameters.

    The same density as SB3's ``SquashedDiagGaussianDistribution``, but one actor forward
    serves all samples.

    :param mean: ``(batch, action_dim)`` pre-tanh means
    :param log_std: ``(batch, action_dim)`` pre-tanh log standard deviations
    :param n_samples: samples per row
    :return: actions ``(n_samples, batch, action_dim)`` in ``[-1, 1]`` and their log-densities
        ``(n_samples, batch)``
    """
    std = log_std.exp()
    noise = th.randn((n_samples, *mean.shape), device=mean.device, dtype=mean.dtype)
    gaussian = mean + std * noise
    actions = th.tanh(gaussian)
    log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * LOG_2PI).sum(-1)
    log_prob = log_prob - th.log(1.0 - actions.pow(2) + TANH_EPS).sum(-1)
    return actions, log_prob


MlpPolicy = CQLPolicy

__all__ = [
    "BasePolicy",
    "CQLPolicy",
    "MlpPolicy",
    "UncheckedSquashedDiagGaussian",
    "fused_adam_kwargs",
    "sample_squashed_gaussian",
    "stepped_parameters",
]
