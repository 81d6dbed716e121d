"""Offline policies as plain SB3 models: :func:`export_sb3` (``python -m sb3_bcql.export MODEL OUT``).

A CQL, BCQL or IQL model is written as an SB3 ``SAC`` zip, a TD3+BC model as an SB3 ``TD3`` zip, that SB3 alone
loads (``SAC.load``, ``TD3.load``), rl_zoo3's ``enjoy`` plays and the Hugging Face hub integration packages as any
SAC or TD3. The exported model takes the env's raw observations and its deterministic actions are the offline
model's: this package normalises observations before its networks, ``(obs - mean) / std``, and that affine map is
folded into the first layer of each network that reads observations (the actor, the critics and their targets),
which is exact up to float rounding. The critics come along where SB3's networks can hold them, so the export
can also continue training online in SB3's own loop.

- CQL and BCQL: SB3's SAC actor and critics, weight for weight; a learned entropy coefficient keeps its value.
- IQL: its Gaussian actor has the SAC actor's layers and a tanh mean, so SAC's deterministic action
  ``tanh(mu(s))`` is IQL's; a state-independent log std becomes SAC's log-std layer with zero weights.
  SAC's stochastic actions squash a Gaussian sample where IQL clips one, and IQL's value network is not
  exported (SAC has none).
- TD3+BC: SB3's TD3 actor and critics; with ReBRAC's LayerNorm critics (``critic_layer_norm``), which SB3's
  critics cannot hold, only the actor is exported and the critics are freshly initialised (a warning says so).
- DiscreteCQL: SB3's ``DQN`` (sb3-contrib's ``QRDQN`` for the quantile policy), its Q-network and target weight
  for weight, with the model's target interval, ``tau`` and gradient clipping. The export explores with epsilon
  0.05 from its first online step (DQN's default decays from 1.0, which would throw the offline policy away at
  the start of an online run). DiscreteBCQ's actions are restricted by its imitation network, which DQN cannot
  hold, and DiscreteBC has no Q-network: neither is exported.
"""

from __future__ import annotations

import argparse
import pathlib
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from sb3_bcql.common.cli import refuse
from sb3_bcql.common.policies import NormalizedObservationMixin, constructor_arguments
from sb3_bcql.common.save_util import atomic_write

#: the SB3 algorithm each actor kind of :data:`sb3_bcql.registry.ALGORITHMS` is exported as
EXPORTED_AS: dict[str, type[OffPolicyAlgorithm]] = {"squashed_gaussian": SAC, "gaussian": SAC, "deterministic": TD3}
#: the replay-buffer size written into the export (SB3's default for SAC and TD3): an exported model that
#: continues online gets SB3's usual buffer
EXPORTED_BUFFER_SIZE = 1_000_000


def export_sb3(
    model: BaseAlgorithm | str | pathlib.Path,
    path: str | pathlib.Path,
    *,
    env: str | gym.Env | VecEnv | None = None,
    overwrite: bool = False,
) -> pathlib.Path:
    """Write ``model`` as a plain SB3 ``SAC`` (CQL, CalQL, BCQL, IQL) or ``TD3`` (TD3+BC) zip at ``path``.

    :param model: a model of this package, or the path of a saved one (loaded as SB3 loads a zip: loading runs
        the code it names, so give only files you trust)
    :param path: the zip to write (``.zip`` is added where the name has no suffix). For rl_zoo3's ``enjoy``,
        ``logs/sac/<EnvId>_1/<EnvId>.zip`` is the run it finds with ``--algo sac -f logs --exp-id 1``
    :param env: the env the export is meant for: its spaces are checked against the model's before anything
        is written (default: not checked)
    :param overwrite: replace a file at ``path``; otherwise an existing file is an error and is left untouched
    :return: the path written
    """
    from sb3_bcql.registry import ALGORITHMS, algorithm_classes

    target = pathlib.Path(path)
    if not target.suffix:
        target = target.with_suffix(".zip")
    if target.exists() and not overwrite:
        raise FileExistsError(f"{target} exists; pass overwrite=True (--overwrite) to replace it.")
    if isinstance(model, str | pathlib.Path):
        from sb3_bcql.common.loading import load_model

        model = load_model(model, algorithm_classes())
    entry = next((entry for entry in ALGORITHMS if type(model) is entry.load()), None)
    if entry is None:
        names = ", ".join(entry.name for entry in ALGORITHMS)
        raise TypeError(f"Only this package's algorithms ({names}) are exported; got a {type(model).__name__}.")
    assert isinstance(model, OffPolicyAlgorithm)  # every registered algorithm is
    if env is not None:
        _check_env(model, env)
    if entry.discrete:
        exported = _exported_discrete(model)
        with atomic_write(target) as file:
            exported.save(file)  # type: ignore[arg-type]  # a binary file object
        return target
    policy: Any = model.policy
    extractor = getattr(policy.actor, "features_extractor", None)
    if not isinstance(policy, NormalizedObservationMixin) or not isinstance(extractor, FlattenExtractor):
        raise ValueError(
            "Only MlpPolicy models (SB3's FlattenExtractor) are exported: a custom features extractor sits before "
            "the first layer that the observation normalisation is folded into."
        )
    exported = _empty_model(model, entry.actor)
    _copy_weights(model, exported, entry.actor)
    with atomic_write(target) as file:  # a failed save leaves a file already at ``target`` as it was
        exported.save(file)  # type: ignore[arg-type]  # a binary file object
    return target


def _check_env(model: OffPolicyAlgorithm, env: str | gym.Env | VecEnv) -> None:
    made = gym.make(env) if isinstance(env, str) else env
    for name, ours in (("action", model.action_space), ("observation", model.observation_space)):
        theirs = getattr(made, f"{name}_space")
        if isinstance(ours, gym.spaces.Discrete):
            if theirs != ours:
                raise ValueError(
                    f"The env's {name} space {theirs} does not match the model's {ours}: give the env the model was "
                    "trained for."
                )
            continue
        if not isinstance(theirs, gym.spaces.Box):
            raise ValueError(
                f"The env has a {type(theirs).__name__} {name} space; the exported model acts on Box spaces "
                f"({ours}): give the env the model was trained for."
            )
        if theirs.shape != ours.shape:
            raise ValueError(
                f"The env's {name} space {theirs} does not match the model's {ours}: give the env the model was "
                "trained for."
            )


def _exported_discrete(model: OffPolicyAlgorithm) -> OffPolicyAlgorithm:
    """DiscreteCQL as SB3's ``DQN`` (``QRDQN`` for the quantile policy), its observation normalisation folded into
    the first layer of the Q-network and of its target."""
    from sb3_contrib import QRDQN
    from stable_baselines3 import DQN

    from sb3_bcql.discrete_cql import DiscreteCQL, QuantileQPolicy

    if type(model) is not DiscreteCQL:
        why = (
            "its actions are restricted by its imitation network, which SB3's DQN cannot hold"
            if type(model).__name__ == "DiscreteBCQ"
            else "it has no Q-network for SB3's DQN to hold"
        )
        raise ValueError(f"A {type(model).__name__} is not exported as an SB3 DQN: {why}. Export a DiscreteCQL.")
    quantile = isinstance(model.policy, QuantileQPolicy)
    network = model.policy.quantile_net if isinstance(model.policy, QuantileQPolicy) else model.policy.q_net
    if not isinstance(network.features_extractor, FlattenExtractor):
        raise ValueError(
            "Only MlpPolicy models (SB3's FlattenExtractor) are exported: a custom features extractor sits before "
            "the first layer that the observation normalisation is folded into."
        )
    arguments = constructor_arguments(model.policy)
    arguments["optimizer_kwargs"] = {k: v for k, v in (arguments.get("optimizer_kwargs") or {}).items() if k != "fused"}
    exported_class = QRDQN if quantile else DQN
    no_env: Any = None  # the spaces are set below: an export needs no env
    exported = exported_class(
        "MlpPolicy", no_env, buffer_size=1, _init_setup_model=False, device="cpu",
        learning_rate=model.learning_rate, batch_size=model.batch_size, tau=model.tau, gamma=model.gamma,
        target_update_interval=model.target_update_interval, max_grad_norm=model.max_grad_norm,
        exploration_initial_eps=0.05, exploration_final_eps=0.05, policy_kwargs=arguments,
    )  # fmt: skip
    exported.observation_space, exported.action_space, exported.n_envs = model.observation_space, model.action_space, 1
    exported._setup_model()
    exported.buffer_size = EXPORTED_BUFFER_SIZE
    exported.replay_buffer = None
    mean, std, state = _statistics_and_weights(model.policy)
    nets = ("quantile_net", "quantile_net_target") if quantile else ("q_net", "q_net_target")
    inner = "quantile_net" if quantile else "q_net"
    for net in nets:
        name = f"{net}.{inner}.0"
        assert isinstance(exported.policy.get_submodule(name), nn.Linear), name
        _fold_normalisation(state, name, mean, std)
    exported.policy.load_state_dict(state)
    return exported


def _policy_arguments(model: OffPolicyAlgorithm, actor: str) -> dict[str, Any]:
    """The exported policy's ``policy_kwargs``: the model's architecture, less what is this package's own."""
    arguments = constructor_arguments(model.policy)
    for name in ("critic_layer_norm", "state_dependent_std"):
        arguments.pop(name, None)
    optimizer_kwargs = {k: v for k, v in (arguments.get("optimizer_kwargs") or {}).items() if k != "fused"}
    arguments["optimizer_kwargs"] = optimizer_kwargs
    if actor == "gaussian":  # SAC's actor options that IQL's actor has no counterpart of: SAC's defaults
        arguments.update(use_sde=False, log_std_init=-3.0, use_expln=False, clip_mean=2.0)
    return arguments


def _empty_model(model: OffPolicyAlgorithm, actor: str) -> OffPolicyAlgorithm:
    """An SB3 model of the exported class with the model's spaces, architecture and learning settings."""
    exported_class = EXPORTED_AS[actor]
    settings: dict[str, Any] = dict(
        learning_rate=model.learning_rate,
        batch_size=model.batch_size,
        tau=model.tau,
        gamma=model.gamma,
        policy_kwargs=_policy_arguments(model, actor),
    )
    if exported_class is SAC:
        ent_coef = getattr(model, "ent_coef", "auto")
        settings.update(
            ent_coef=ent_coef if isinstance(ent_coef, float | int | str) else "auto",
            target_entropy=getattr(model, "target_entropy", -float(np.prod(model.action_space.shape or (1,)))),
            target_update_interval=getattr(model, "target_update_interval", 1),
        )
    else:
        settings.update(
            {name: getattr(model, name) for name in ("policy_delay", "target_policy_noise", "target_noise_clip")}
        )
    no_env: Any = None  # the spaces are set below: an export needs no env
    exported = exported_class("MlpPolicy", no_env, buffer_size=1, _init_setup_model=False, device="cpu", **settings)  # type: ignore[call-arg]
    exported.observation_space, exported.action_space, exported.n_envs = model.observation_space, model.action_space, 1
    exported._setup_model()
    exported.buffer_size = EXPORTED_BUFFER_SIZE  # the buffer SB3 makes when the zip is loaded to train on
    exported.replay_buffer = None
    return exported


def _copy_weights(model: OffPolicyAlgorithm, exported: OffPolicyAlgorithm, actor: str) -> None:
    """The model's networks into ``exported``'s, with the observation normalisation folded in."""
    policy: Any = model.policy
    assert isinstance(policy, NormalizedObservationMixin)
    exported_policy: Any = exported.policy
    mean, std, state = _statistics_and_weights(policy)
    state = {k: v for k, v in state.items() if not k.startswith("value.")}  # IQL's V(s): SAC has none
    if actor == "gaussian" and "actor.log_std" in state:  # one learned log std: a log-std layer of zero weights
        log_std = state.pop("actor.log_std")
        weight = exported_policy.actor.log_std.weight
        state["actor.log_std.weight"] = th.zeros_like(weight)
        state["actor.log_std.bias"] = log_std.clone()
    layer_norm = getattr(policy, "critic_layer_norm", False)
    if layer_norm:
        warnings.warn(
            "The model's critics have LayerNorm layers (critic_layer_norm=True), which SB3's TD3 critics cannot "
            "hold: only the actor is exported, and the exported critics are freshly initialised.",
            stacklevel=3,
        )
        critics = ("critic.", "critic_target.")
        state = {k: v for k, v in state.items() if not k.startswith(critics)}
        state.update({k: v for k, v in exported.policy.state_dict().items() if k.startswith(critics)})
    for name in _first_layers(exported, actor):
        if layer_norm and name.startswith(("critic.", "critic_target.")):
            continue
        _fold_normalisation(state, name, mean, std)
    exported.policy.load_state_dict(state)
    if isinstance(exported, SAC):
        log_ent_coef = getattr(model, "log_ent_coef", None)
        if log_ent_coef is not None and exported.log_ent_coef is not None:
            with th.no_grad():
                exported.log_ent_coef.copy_(log_ent_coef.detach().cpu())


def _statistics_and_weights(policy: Any) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
    """The policy's observation mean and std (flat, float64) and a CPU copy of its weights less the normaliser's."""
    mean = policy.obs_normalizer.mean.detach().cpu().flatten().double()
    std = policy.obs_normalizer.std.detach().cpu().flatten().double()
    state = {k: v.detach().cpu().clone() for k, v in policy.state_dict().items() if not k.startswith("obs_normalizer.")}
    return mean, std, state


def _fold_normalisation(state: dict[str, th.Tensor], name: str, mean: th.Tensor, std: th.Tensor) -> None:
    """Fold ``(obs - mean) / std`` into the linear layer ``name`` of ``state``, whose first inputs are the
    observation (a critic's first layer reads ``[observation, action]``): exact up to float rounding."""
    obs_dim = mean.numel()
    weight, bias = state[f"{name}.weight"].double(), state[f"{name}.bias"].double()
    reads = weight[:, :obs_dim]
    bias = bias - reads @ (mean / std)
    weight = weight.clone()
    weight[:, :obs_dim] = reads / std
    state[f"{name}.weight"], state[f"{name}.bias"] = weight.float(), bias.float()


def _first_layers(exported: OffPolicyAlgorithm, actor: str) -> list[str]:
    """The names of the linear layers that read the observation first, in the exported policy's state dict."""
    policy: Any = exported.policy
    names: list[str] = []
    if isinstance(exported, SAC):
        actor_net = policy.actor
        if len(actor_net.latent_pi) > 0:
            names.append("actor.latent_pi.0")
        else:
            names += ["actor.mu", "actor.log_std"]
    else:
        names += ["actor.mu.0", "actor_target.mu.0"]
    for critic in ("critic", "critic_target"):
        for index in range(policy.critic.n_critics):
            names.append(f"{critic}.qf{index}.0")
    for name in names:
        module = policy.get_submodule(name)
        assert isinstance(module, nn.Linear), f"{name} is a {type(module).__name__}"
    return names


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_bcql.export",
        description="Write a saved CQL, CalQL, BCQL, IQL or TD3+BC model as a plain SB3 SAC or TD3 zip.",
    )
    parser.add_argument("model", help="the saved model (a zip this package wrote)")
    parser.add_argument("out", help="the SB3 zip to write, e.g. logs/sac/Hopper-v5_1/Hopper-v5.zip for rl_zoo3")
    parser.add_argument("--env", default=None, help="check the model's spaces against this env id first")
    parser.add_argument("--overwrite", action="store_true", help="replace a file at OUT")
    args = parser.parse_args(argv)
    if not pathlib.Path(args.model).is_file() and not pathlib.Path(f"{args.model}.zip").is_file():
        refuse(f"{args.model}: no such model file")
    try:
        written = export_sb3(args.model, args.out, env=args.env, overwrite=args.overwrite)
    except (ValueError, FileExistsError, gym.error.Error) as error:  # the checks' refusals, named
        refuse(f"{error}")
    print(
        f"wrote {written}, a plain SB3 zip: stable_baselines3's SAC.load (CQL, CalQL, BCQL, IQL) or TD3.load "
        "(TD3+BC) plays it"
    )


if __name__ == "__main__":
    main()
