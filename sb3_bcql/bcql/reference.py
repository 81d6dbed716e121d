"""Obtaining the reference policy pi_pre of BCQL: a given model, a saved one, BC, or a CQL trained first."""

from __future__ import annotations

import copy
import os
import pathlib
from typing import TYPE_CHECKING, Any

import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.utils import ConstantSchedule
from tqdm.auto import tqdm

from sb3_bcql.common.buffers import OfflineReplayBuffer
from sb3_bcql.cql import CQL
from sb3_bcql.cql.policies import CQLPolicy

if TYPE_CHECKING:
    from sb3_bcql.bcql.bcql import BCQL

REFERENCE_KINDS = ("cql", "bc")


def check_reference_spec(spec: Any) -> None:
    """Refuse a reference policy spec that cannot work, before any training."""
    if isinstance(spec, BaseAlgorithm):
        if not hasattr(spec.policy, "actor"):
            raise ValueError(
                f"The reference policy must have a SAC-style actor (CQL, SAC, BC), got a {type(spec).__name__}."
            )
        return
    if isinstance(spec, (str, os.PathLike)):
        if str(spec) in REFERENCE_KINDS:
            return
        path = pathlib.Path(spec)
        if not path.exists() and not path.with_suffix(".zip").exists():
            raise FileNotFoundError(
                f"reference_policy={str(spec)!r} is neither {' nor '.join(map(repr, REFERENCE_KINDS))} nor a saved "
                f"model: no file at {path}. Pass a trained CQL/SAC model, a path to one, 'bc' or 'cql'."
            )
        return
    raise TypeError(f"reference_policy must be a model, a path, 'bc' or 'cql', not {type(spec).__name__}.")


def _check_spaces(policy: BasePolicy, model: BCQL) -> None:
    for name in ("observation_space", "action_space"):
        theirs, ours = getattr(policy, name), getattr(model, name)
        if theirs.shape != ours.shape:
            raise ValueError(
                f"The reference policy's {name.replace('_', ' ')} {theirs} differs from the dataset's {ours}: "
                "use a reference trained on the same env."
            )


def load_saved(path: str | os.PathLike) -> BaseAlgorithm:
    """A saved CQL (or BCQL) or SAC model, on CPU."""
    errors = []
    for cls in (CQL, SAC):
        try:
            return cls.load(path, device="cpu")
        except Exception as error:  # noqa: BLE001 - try the next class
            errors.append(f"{cls.__name__}: {error}")
    raise ValueError(f"{path} holds no CQL or SAC model:\n" + "\n".join(errors))


def train_bc(model: BCQL, n_steps: int, progress: bool = False) -> CQLPolicy:
    """The empirical behaviour policy: a SAC-style actor fitted by maximum likelihood to the data actions.

    ``L_BC = -E_{(s, a) ~ D}[log pi(a|s)]`` for the tanh-squashed Gaussian actor. Uses the model's buffer
    with its own index generator (the model's sampling stream is left untouched).
    """
    buffer = model.replay_buffer
    assert isinstance(buffer, OfflineReplayBuffer)
    policy = CQLPolicy(
        model.observation_space,
        model.action_space,
        ConstantSchedule(model.reference_learning_rate),
        **model.policy_kwargs,
    ).to(model.device)
    policy.obs_normalizer.load_state_dict(model.policy.obs_normalizer.state_dict())
    rng = th.Generator(device=model.device)
    rng.manual_seed(0 if model.seed is None else model.seed + 1)
    optimizer = policy.actor.optimizer
    loss = th.zeros(())
    for step in tqdm(range(1, n_steps + 1), desc="reference policy (BC)", disable=not progress, mininterval=1.0):
        batch = buffer._get_samples(th.randint(buffer.size(), (model.batch_size,), generator=rng, device=model.device))
        actions = batch.actions.clamp(-1 + 1e-6, 1 - 1e-6)
        mean, log_std, _ = policy.actor.get_action_dist_params(batch.observations)
        distribution = policy.actor.action_dist.proba_distribution(mean, log_std)
        loss = -distribution.log_prob(actions, th.atanh(actions)).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % 1000 == 0 or step == n_steps:
            model.logger.record("reference/bc_nll", loss.item())
            model.logger.record("reference/step", step)
            model.logger.dump(step=step)
    return policy


def train_cql(model: BCQL, n_steps: int, progress: bool = False) -> CQLPolicy:
    """A CQL trained first on the same dataset, with the model's settings (the paper's choice)."""
    kwargs = dict(
        learning_rate=model.learning_rate,
        actor_learning_rate=model.actor_learning_rate,
        batch_size=model.batch_size,
        gamma=model.gamma,
        tau=model.tau,
        cql_alpha=model.cql_alpha,
        cql_n_actions=model.cql_n_actions,
        cql_lagrange=model.cql_lagrange,
        cql_target_action_gap=model.cql_target_action_gap,
        normalize_observations=model.normalize_observations,
        reward_scale=model.reward_scale,
        reward_bias=model.reward_bias,
        policy_kwargs=model.policy_kwargs,
        # the speed options: the same results up to float rounding, at the model's speed
        use_bf16=model.use_bf16,
        compile=model.compile,
        compile_mode=getattr(model, "compile_mode", None),
        critic_block_rows=model.critic_block_rows,
        finite_check_freq=model.finite_check_freq,
        seed=None if model.seed is None else model.seed + 1,
        device=model.device,
    )
    kwargs.update(model.reference_kwargs)
    reference = CQL("MlpPolicy", None, dataset=model.dataset, **kwargs)
    reference.set_logger(PrefixedLogger(model.logger, "reference"))
    reference.learn(n_steps, progress_bar=progress, log_interval=1000, tb_log_name="reference")
    return reference.policy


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


def obtain_reference(model: BCQL) -> BasePolicy:
    """The reference policy of ``model`` from ``model.reference_policy_spec`` (``BCQL`` freezes it)."""
    spec = model.reference_policy_spec
    progress = model.verbose >= 1
    if isinstance(spec, BaseAlgorithm):
        policy = copy.deepcopy(spec.policy).to(model.device)
    elif str(spec) == "bc":
        policy = train_bc(model, model.reference_steps, progress)
    elif str(spec) == "cql":
        policy = train_cql(model, model.reference_steps, progress)
    else:
        policy = load_saved(spec).policy.to(model.device)
    _check_spaces(policy, model)
    return policy
