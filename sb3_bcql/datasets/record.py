"""Recording any agent as a Minari dataset: :func:`record_dataset` (``python -m sb3_bcql.datasets record``).

The agent is an SB3 model, an SB3 policy or a function of a batch of observations; the env is an env, an env id
or an SB3 ``VecEnv`` of any number of envs. Each env's stream is cut into episodes exactly where it ended:
``terminated`` and ``truncated`` are kept apart (SB3's VecEnvs mark a time limit with ``TimeLimit.truncated``),
the true last observation of each episode is kept (the ``terminal_observation`` a VecEnv's auto-reset puts
in ``infos``), and the episodes still running when the budget is spent end as truncated at their last step.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium.envs.registration import EnvSpec
from minari import MinariDataset
from minari.data_collector import EpisodeBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecNormalize
from tqdm.auto import tqdm

from sb3_bcql.common.validation import check_integer, check_number
from sb3_bcql.datasets.references import checked_references, reference_scores_of
from sb3_bcql.datasets.writing import (
    check_spaces,
    check_target,
    env_spec_of,
    write_episodes,
)

#: what :func:`record_dataset` rolls out: an SB3 model or policy (its ``predict``), or a function from a batch of
#: observations ``(n_envs, *obs_shape)`` to a batch of actions in the env's units
Agent = BaseAlgorithm | BasePolicy | Callable[[np.ndarray], np.ndarray]


@dataclass
class _OpenEpisode:
    """The steps of one env's running episode."""

    observations: list[np.ndarray]
    actions: list[Any] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)

    def close(self, last_observation: np.ndarray | None, terminated: bool) -> EpisodeBuffer:
        """The episode, ended by ``last_observation`` (``None``: at the observation it has, truncated)."""
        if last_observation is not None:
            self.observations.append(last_observation)
        length = len(self.actions)
        terminations = np.zeros(length, dtype=bool)
        truncations = np.zeros(length, dtype=bool)
        terminations[-1] = terminated
        truncations[-1] = not terminated
        return EpisodeBuffer(
            observations=np.asarray(self.observations),
            actions=np.asarray(self.actions),
            rewards=np.asarray(self.rewards, dtype=np.float64),
            terminations=terminations,
            truncations=truncations,
        )


def _spec_of_the_same_spaces(spec: EnvSpec | None, venv: VecEnv) -> EnvSpec | None:
    """``spec``, where the env made from its id has the spaces the agent sees (``venv``'s); else ``None``, with a
    warning: wrappers outside the spec (a ``VecFrameStack``) change them, and a dataset must not name an env whose
    observations are not its own (opening it would refuse it)."""
    if spec is None:
        return None
    made = gym.make(spec.id)
    try:
        same = made.observation_space == venv.observation_space and made.action_space == venv.action_space
    finally:
        made.close()
    if not same:
        warnings.warn(
            f"The agent sees other spaces than {spec.id}'s ({venv.observation_space} and {venv.action_space}): "
            "wrappers outside the env's spec change them. The dataset records no env; evaluate a policy trained "
            "on it through the same wrappers (env=...).",
            stacklevel=3,
        )
        return None
    return spec


def record_dataset(
    agent: Agent,
    env: str | gym.Env | VecEnv,
    n_steps: int,
    dataset_id: str,
    *,
    deterministic: bool = False,
    action_noise: ActionNoise | float | None = None,
    epsilon: float = 0.0,
    seed: int | None = None,
    ref_scores: tuple[float, float] | None = None,
    description: str | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> MinariDataset:
    """Roll ``agent`` out in ``env`` for ``n_steps`` steps and write what it did as the Minari dataset ``dataset_id``.

    :param agent: an SB3 model or policy of any algorithm (this package's too; its ``predict`` is called on the
        env's observations), or a function from a batch of observations ``(n_envs, *obs_shape)`` to a batch of
        actions in the env's units
    :param env: an env, a registered env id, or an SB3 ``VecEnv`` (any number of envs; its auto-reset is
        handled). Under a ``VecNormalize`` the agent sees normalised observations and the dataset holds the
        env's own observations and rewards (the ``VecNormalize`` is used as it stands: its statistics are not
        updated). Other VecEnv wrappers (e.g. ``VecFrameStack``) are recorded as the agent sees them: a policy
        learned from such data is evaluated through the same wrappers
    :param n_steps: transitions in the dataset, over all the envs of a VecEnv (the transitions of the last
        vector step past the budget are not kept)
    :param deterministic: the agent's deterministic actions (``predict(..., deterministic=True)``)
    :param action_noise: noise added to Box actions scaled to ``[-1, 1]``, then clipped (as SB3's off-policy
        algorithms add exploration noise): an SB3 ``ActionNoise`` (one copy per env, reset at each of its
        episode ends), or a float, the std of Gaussian noise drawn from ``seed``
    :param epsilon: the probability, at each step of each env, of a uniform random action instead of the agent's
    :param seed: seeds the envs (env ``i`` with ``seed + i``), the noise, the random actions and the agent's own
        sampling (PyTorch's RNG, restored afterwards); ``None``: not seeded
    :param ref_scores: ``(random return, expert return)`` of the normalised score. Default: as the builder's
        (D4RL's for its robots; uniform random actions' return and the maximum for InvertedPendulum), else none
        (the dataset's scores are then returns only)
    :param description: the dataset's description (default: what was recorded, and how)
    :param overwrite: replace a dataset ``dataset_id`` that exists (only once the new one is whole); otherwise
        an existing id is an error before anything is rolled out
    :param progress: show a progress bar
    :return: the written dataset
    """
    check_target(dataset_id, overwrite)
    check_integer("n_steps", n_steps)
    check_number("epsilon", epsilon, low=0.0, high=1.0)
    check_integer("seed", seed, low=0, allow_none=True)
    ref_scores = checked_references(ref_scores)
    act = _action_function(agent, deterministic)
    venv, normalize = _stepped_vec_env(env)
    check_spaces(venv.observation_space, venv.action_space, "The env")
    action_space = venv.action_space
    noise = _noise(action_noise, action_space, venv.num_envs, seed)
    env_spec = _spec_of_the_same_spaces(env_spec_of(venv), venv)
    rng = np.random.default_rng(seed)
    if seed is not None:
        venv.seed(seed)
        action_space.seed(seed)

    with th.random.fork_rng(devices=[]):
        if seed is not None:
            th.manual_seed(seed)
        episodes = _roll_out(venv, normalize, act, n_steps, noise, epsilon, rng, progress)

    env_id = None if env_spec is None else env_spec.id
    references, source = reference_scores_of(env_id, ref_scores, 0 if seed is None else seed)
    name = type(agent).__name__ if isinstance(agent, BaseAlgorithm | BasePolicy) else getattr(agent, "__name__", "")
    name = name or type(agent).__name__
    how = "deterministic" if deterministic else "stochastic"
    if action_noise is not None:
        how += f", with action noise {action_noise!r}"
    if epsilon > 0:
        how += f", a uniform random action with probability {epsilon:g}"
    text = description or (
        f"{n_steps} steps of a {name} agent ({how} actions) on {env_id or 'an unregistered env'} over "
        f"{venv.num_envs} env(s), seed {seed}, recorded by sb3_bcql."
    )
    return write_episodes(
        dataset_id,
        episodes,
        env_spec=env_spec,
        observation_space=venv.observation_space,
        action_space=action_space,
        ref_scores=references,
        ref_source=source,
        algorithm_name=f"recorded by sb3_bcql from a {name} agent",
        description=text,
        overwrite=overwrite,
    )


def _action_function(agent: Agent, deterministic: bool) -> Callable[[np.ndarray], np.ndarray]:
    if isinstance(agent, BaseAlgorithm | BasePolicy):
        return lambda obs: agent.predict(obs, deterministic=deterministic)[0]
    if callable(agent):
        return agent
    raise TypeError(
        f"The agent is a {type(agent).__name__}; give an SB3 model or policy, or a function from a batch of "
        "observations to a batch of actions."
    )


def _stepped_vec_env(env: str | gym.Env | VecEnv) -> tuple[VecEnv, VecNormalize | None]:
    """The VecEnv to step, and the ``VecNormalize`` whose normalisation the agent sees (stepped beneath it)."""
    if isinstance(env, str):
        env = gym.make(env)
    if isinstance(env, gym.Env):
        single = env
        return DummyVecEnv([lambda: single]), None
    if not isinstance(env, VecEnv):
        raise TypeError(f"`env` is a {type(env).__name__}; give an env, a registered env id or an SB3 VecEnv.")
    if isinstance(env, VecNormalize):
        return env.venv, env
    inner = env
    while isinstance(inner, VecEnvWrapper):
        inner = inner.venv
        if isinstance(inner, VecNormalize):
            raise ValueError(
                "The VecEnv has a VecNormalize beneath other wrappers: the observations recorded would be "
                "normalised. Record with the VecNormalize outermost, or with the env beneath it and a policy that "
                "normalises."
            )
    return env, None


def _noise(
    action_noise: ActionNoise | float | None, action_space: gym.Space, n_envs: int, seed: int | None
) -> Callable[[int], np.ndarray] | None:
    """Noise of env ``i`` at one step, or ``None``; an ``ActionNoise`` also gets a ``reset(i)``."""
    if action_noise is None:
        return None
    if not isinstance(action_space, gym.spaces.Box):
        raise ValueError("`action_noise` is for Box actions; for Discrete actions use `epsilon`.")
    if isinstance(action_noise, ActionNoise):
        return _NoiseCopies([copy.deepcopy(action_noise) for _ in range(n_envs)])
    std = check_number("action_noise", action_noise, low=0.0)
    rng = np.random.default_rng(None if seed is None else seed + 1)
    return lambda _index: std * rng.standard_normal(action_space.shape)


class _NoiseCopies:
    """One ``ActionNoise`` per env (an Ornstein-Uhlenbeck noise has a state of its own)."""

    def __init__(self, copies: list[ActionNoise]):
        self.copies = copies

    def __call__(self, index: int) -> np.ndarray:
        return self.copies[index]()

    def reset(self, index: int) -> None:
        self.copies[index].reset()


def _roll_out(
    venv: VecEnv,
    normalize: VecNormalize | None,
    act: Callable[[np.ndarray], np.ndarray],
    n_steps: int,
    noise: Callable[[int], np.ndarray] | None,
    epsilon: float,
    rng: np.random.Generator,
    progress: bool,
) -> list[EpisodeBuffer]:
    """The episodes of ``n_steps`` transitions, in the order they ended (ties: by env)."""
    space = venv.action_space
    n_envs = venv.num_envs
    obs = venv.reset()
    assert isinstance(obs, np.ndarray)  # Box observations (checked)
    running = [_OpenEpisode([obs[i]]) for i in range(n_envs)]
    episodes: list[EpisodeBuffer] = []
    kept = 0
    with tqdm(total=n_steps, desc="recording", disable=not progress, mininterval=1.0) as bar:
        while kept < n_steps:
            seen: Any = obs if normalize is None else normalize.normalize_obs(obs)
            actions = np.asarray(act(seen))
            if actions.shape[0] != n_envs:
                raise ValueError(
                    f"The agent gave {actions.shape[0]} actions for {n_envs} observations: it takes a batch of "
                    "observations and returns one action for each."
                )
            actions = _explore(actions, space, noise, epsilon, rng)
            stepped, rewards, dones, infos = venv.step(actions)
            assert isinstance(stepped, np.ndarray)
            obs = stepped
            for i in range(n_envs):
                if kept == n_steps:  # past the budget: this env's step is not kept
                    break
                episode = running[i]
                episode.actions.append(actions[i])
                episode.rewards.append(float(rewards[i]))
                kept += 1
                if dones[i]:
                    terminated = not infos[i].get("TimeLimit.truncated", False)
                    episodes.append(episode.close(infos[i]["terminal_observation"], terminated))
                    running[i] = _OpenEpisode([obs[i]])
                    if isinstance(noise, _NoiseCopies):
                        noise.reset(i)
                else:
                    episode.observations.append(obs[i])
            bar.update(min(n_envs, n_steps - bar.n))
    episodes += [episode.close(None, terminated=False) for episode in running if episode.actions]
    return episodes


def _explore(
    actions: np.ndarray,
    space: gym.Space,
    noise: Callable[[int], np.ndarray] | None,
    epsilon: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """The agent's actions with noise (in ``[-1, 1]`` units, clipped) and epsilon-random replacements."""
    actions = actions.copy()
    if noise is not None:
        assert isinstance(space, gym.spaces.Box)
        low, high = space.low, space.high
        for i in range(len(actions)):
            scaled = 2.0 * (actions[i] - low) / (high - low) - 1.0
            scaled = np.clip(scaled + noise(i), -1.0, 1.0)
            actions[i] = (low + 0.5 * (scaled + 1.0) * (high - low)).astype(space.dtype)
    if epsilon > 0:
        for i in range(len(actions)):
            if rng.random() < epsilon:
                actions[i] = space.sample()
    return actions
