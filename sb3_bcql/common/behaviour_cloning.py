"""Behaviour cloning by maximum likelihood: the dataset's behaviour policy as a tanh-squashed Gaussian actor (BCQL's
``"bc"`` reference, the main job's BC, the behaviour policy of importance sampling) or as IQL's Gaussian (BIQL's
``"bc"`` reference)."""

from __future__ import annotations

from typing import Any, TypeVar

import torch as th
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.logger import Logger
from tqdm.auto import tqdm

from sb3_bcql.common.buffers import OfflineReplayBuffer

#: a policy with a squashed Gaussian ``actor`` (SB3's SACPolicy, this package's CQLPolicy)
PolicyT = TypeVar("PolicyT", bound=Any)


def train_bc(
    policy: PolicyT,
    buffer: OfflineReplayBuffer,
    n_steps: int,
    batch_size: int,
    seed: int,
    logger: Logger,
    progress: bool = False,
) -> PolicyT:
    """Fit ``policy``'s actor (SAC's, CQL's: a tanh-squashed Gaussian; or IQL's Gaussian) by maximum likelihood to
    the data actions: the empirical behaviour policy.

    ``L_BC = -E_{(s, a) ~ D}[log pi(a|s)]`` for the tanh-squashed Gaussian actor, or for IQL's Gaussian by its own
    ``log_prob``. Samples ``buffer`` with an index generator of its own (seeded with ``seed``), so the model's
    sampling stream is left untouched.
    """
    device = buffer.observations.device
    rng = th.Generator(device=device)
    rng.manual_seed(seed)
    optimizer = policy.actor.optimizer
    squashed = getattr(policy.actor, "action_dist", None)
    # an actor with a density of its own actions, log_prob(obs, actions) (IQL's Gaussian; SAC's actor has none)
    gaussian = not isinstance(squashed, SquashedDiagGaussianDistribution) and callable(
        getattr(policy.actor, "log_prob", None)
    )
    assert gaussian or isinstance(squashed, SquashedDiagGaussianDistribution), (
        "BC fits a squashed Gaussian actor (no gSDE) or IQL's Gaussian"
    )
    for step in tqdm(range(1, n_steps + 1), desc="reference policy (BC)", disable=not progress, mininterval=1.0):
        batch = buffer._get_samples(th.randint(buffer.size(), (batch_size,), generator=rng, device=device))
        if gaussian:
            loss = -policy.actor.log_prob(batch.observations, batch.actions).mean()
        else:
            actions = batch.actions.clamp(-1 + 1e-6, 1 - 1e-6)
            mean, log_std, _ = policy.actor.get_action_dist_params(batch.observations)
            assert squashed is not None
            distribution = squashed.proba_distribution(mean, log_std)
            loss = -distribution.log_prob(actions, th.atanh(actions)).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % 1000 == 0 or step == n_steps:
            logger.record("reference/bc_nll", loss.item())
            logger.record("reference/step", step)
            logger.dump(step=step)
    return policy
