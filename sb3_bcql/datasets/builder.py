"""Build D4RL-style Minari datasets locally (random, medium, medium-replay, full-replay, expert, medium-expert).

The recipes follow D4RL's MuJoCo datasets, with SB3's SAC as the behaviour learner (SB3's DQN for Discrete actions,
with rl-zoo's tuned settings where it has them, :data:`DQN_SETTINGS`):

- ``random``: uniform random actions;
- ``expert``: the fully trained SAC agent (or a saved SB3 agent you give), stochastic actions;
- ``medium``: a SAC checkpoint whose return is about one third of the way from random to expert;
- ``medium-replay``: every transition SAC collected while training up to that checkpoint;
- ``full-replay``: every transition SAC collected over its whole training (D4RL v2's level of that name);
- ``medium-expert``: medium and expert episodes, half of the steps each;
- ``noisy-expert``: the expert's deterministic actions with heavy noise, the "imperfect demonstrations" of
  Fujimoto, Meger and Precup (BCQ, ICML 2019): Gaussian noise of std 0.3 on the actions scaled to [-1, 1] and,
  with probability 0.3, a uniform random action instead (Discrete actions: the random action only). A good
  policy is hidden in data that scores poorly.

The normalised score's references are the same for every level of an env: 0 is the mean return of uniform
random actions, 100 a converged policy's return. That is D4RL's expert return for the robots D4RL has, the
env's known maximum where a policy reaches it (InvertedPendulum: 1000, CartPole: 500), else the return the expert
measured at the end of its training (trained ``sac_timesteps`` steps: only as converged as that; the builder warns where
the expert was still improving). The dataset's metadata says which (``ref_source``).
"""

from __future__ import annotations

import copy
import hashlib
import json
import pathlib
import re
import shutil
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import gymnasium as gym
import minari
import numpy as np
import torch as th
from minari import MinariDataset
from minari.data_collector import EpisodeBuffer
from stable_baselines3 import DQN, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.dqn.policies import DQNPolicy
from stable_baselines3.sac.policies import SACPolicy
from tqdm.auto import tqdm

from sb3_bcql.common.data import check_new_dataset_id, replacing_dataset
from sb3_bcql.common.loading import load_model
from sb3_bcql.common.reference_scores import (
    D4RL_REF_SCORES,
    REF_SOURCE_KEY,
    check_reference_returns,
)
from sb3_bcql.common.save_util import atomic_folder
from sb3_bcql.common.validation import check_integer, check_number
from sb3_bcql.datasets.replay_episodes import replay_buffer_episodes
from sb3_bcql.datasets.writing import numbered

LEVELS = ("random", "medium", "medium-replay", "full-replay", "expert", "medium-expert", "noisy-expert")

#: the ``noisy-expert`` level's noise: the std of the Gaussian noise on the actions scaled to [-1, 1], and the
#: probability of a uniform random action instead (the "imperfect" data of Fujimoto et al., 2019)
NOISY_EXPERT_NOISE = (0.3, 0.3)

#: online SAC steps of the behaviour learner where a level needs one (D4RL's experts trained for 1M steps)
DEFAULT_SAC_TIMESTEPS = 1_000_000

#: returns known exactly without training an expert: the maximum return of the env, which a trained
#: policy reaches (InvertedPendulum pays 1 per step for at most 1000 steps)
KNOWN_MAX_RETURNS = {"invertedpendulum": 1000.0, "cartpole": 500.0}
#: where each known maximum comes from (the dataset's ``ref_source`` says it)
KNOWN_MAX_SOURCES = {
    "invertedpendulum": "InvertedPendulum's maximum return, 1 a step for 1000 steps",
    "cartpole": "CartPole-v1's maximum return, 1 a step for 500 steps",
}

#: the DQN behaviour learner's settings for Discrete-action envs: rl-zoo's tuned DQN hyperparameters
#: (``rl_zoo3/hyperparams/dqn.yml``), less its buffer size (the builder keeps every step, for the replay levels);
#: other envs get SB3's defaults with a 256-256 network. ``sac_kwargs`` override them
DQN_SETTINGS: dict[str, dict[str, Any]] = {
    "cartpole": dict(
        learning_rate=2.3e-3, batch_size=64, learning_starts=1000, gamma=0.99, target_update_interval=10,
        train_freq=256, gradient_steps=128, exploration_fraction=0.16, exploration_final_eps=0.04,
        policy_kwargs=dict(net_arch=[256, 256]),
    ),
    "acrobot": dict(
        learning_rate=6.3e-4, batch_size=128, learning_starts=0, gamma=0.99, target_update_interval=250,
        train_freq=4, gradient_steps=-1, exploration_fraction=0.12, exploration_final_eps=0.1,
        policy_kwargs=dict(net_arch=[256, 256]),
    ),
    "lunarlander": dict(
        learning_rate=6.3e-4, batch_size=128, learning_starts=0, gamma=0.99, target_update_interval=250,
        train_freq=4, gradient_steps=-1, exploration_fraction=0.12, exploration_final_eps=0.1,
        policy_kwargs=dict(net_arch=[256, 256]),
    ),
}  # fmt: skip

PolicyFn = Callable[[np.ndarray], np.ndarray]

#: room in the behaviour learner's replay buffer beyond its training steps: SB3 collects whole rounds of
#: ``train_freq`` steps or episodes, and may pass ``sac_timesteps`` by up to one round
REPLAY_SLACK = 10_000

#: the folder under ``MINARI_DATASETS_PATH`` that keeps trained behaviour learners (hidden: Minari skips it)
BEHAVIOR_CACHE = ".sb3_bcql_behavior"
#: written into each kept behaviour learner's folder
CACHE_NOTICE = (
    "A SAC (or DQN) behaviour learner kept by sb3_bcql's dataset builder, reused by later builds of the same recipe.\n"
    "expert.zip and medium.zip are SB3 model files and replay.pkl is a pickle: loading them runs the Python\n"
    "code they name. Keep only files this builder wrote here; never copy another's cache into this folder.\n"
)
#: the ``BehaviorAgents`` fields kept as JSON beside the saved agents
KEPT_RETURNS = ("random_return", "expert_return", "medium_return", "medium_step", "log")


def env_short_name(env_id: str) -> str:
    """``"Hopper-v5"`` → ``"hopper"``, ``"ns/InvertedPendulum-v5"`` → ``"invertedpendulum"``."""
    name = env_id.split("/")[-1]
    name = re.sub(r"-v\d+$", "", name)
    return name.lower()


def default_dataset_id(env_id: str, level: str, namespace: str = "local", version: int = 0) -> str:
    """The id the builder gives a dataset: ``local/hopper/medium-v0``."""
    return f"{namespace}/{env_short_name(env_id)}/{level}-v{version}"


def build_command(env_id: str, level: str) -> str:
    """The shell command that builds a dataset (for error messages and docs)."""
    return f"python -m sb3_bcql.datasets build --env {env_id} --levels {level}"


def collect_episodes(
    env: gym.Env,
    policy: PolicyFn,
    n_steps: int,
    seed: int | None = None,
    desc: str = "collecting",
    progress: bool = True,
) -> list[EpisodeBuffer]:
    """Roll ``policy`` out for ``n_steps`` steps (the last episode is truncated at the budget).

    Each episode holds T+1 observations and T actions/rewards/terminations/truncations.
    """
    episodes: list[EpisodeBuffer] = []
    obs, _ = env.reset(seed=seed)
    ep_obs, ep_act, ep_rew, ep_term, ep_trunc = [obs], [], [], [], []
    for step in tqdm(range(n_steps), desc=desc, disable=not progress, mininterval=1.0):
        action = policy(obs)
        obs, reward, terminated, truncated, _ = env.step(action)
        truncated = truncated or step == n_steps - 1
        ep_obs.append(obs)
        ep_act.append(action)
        ep_rew.append(float(reward))
        ep_term.append(bool(terminated))
        ep_trunc.append(bool(truncated) and not terminated)
        if terminated or truncated:
            episodes.append(_episode(len(episodes), ep_obs, ep_act, ep_rew, ep_term, ep_trunc))
            if step < n_steps - 1:
                obs, _ = env.reset()
                ep_obs, ep_act, ep_rew, ep_term, ep_trunc = [obs], [], [], [], []
    return episodes


def _episode(index: int, obs, act, rew, term, trunc) -> EpisodeBuffer:
    return EpisodeBuffer(
        id=index,
        observations=np.asarray(obs),
        actions=np.asarray(act),
        rewards=np.asarray(rew, dtype=np.float64),
        terminations=np.asarray(term, dtype=bool),
        truncations=np.asarray(trunc, dtype=bool),
    )


def mean_return(env: gym.Env, policy: PolicyFn, n_episodes: int, seed: int | None = None) -> float:
    """Mean undiscounted return of ``policy`` over ``n_episodes`` full episodes."""
    returns = []
    obs, _ = env.reset(seed=seed)
    for _ in range(n_episodes):
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
        obs, _ = env.reset()
    return float(np.mean(returns))


def random_policy(env: gym.Env, seed: int | None = None) -> PolicyFn:
    """Uniform random actions, from the action space's own seeded RNG (so that builds are reproducible)."""
    env.action_space.seed(seed)
    return lambda _obs: env.action_space.sample()


def random_return_episodes(eval_episodes: int) -> int:
    """Episodes of the random policy's return: ``eval_episodes``, at least 10 (its returns vary widely)."""
    return max(eval_episodes, 10)


def random_return(env: gym.Env, seed: int, eval_episodes: int) -> float:
    """The random policy's mean return (the ``ref_min_score`` of D4RL), over :func:`random_return_episodes`."""
    return mean_return(env, random_policy(env, seed), random_return_episodes(eval_episodes), seed=seed + 10_000)


def agent_policy(agent: BaseAlgorithm, deterministic: bool = False) -> PolicyFn:
    return lambda obs: agent.predict(obs, deterministic=deterministic)[0]


def noisy_policy(
    agent: BaseAlgorithm,
    action_space: gym.spaces.Box | gym.spaces.Discrete,
    noise_std: float,
    random_prob: float,
    seed: int,
) -> PolicyFn:
    """``agent``'s deterministic action, scaled to [-1, 1], plus Gaussian noise of std ``noise_std`` and clipped;
    with probability ``random_prob`` a uniform random action instead (the ``noisy-expert`` level). For Discrete
    actions: the agent's deterministic action, or with probability ``random_prob`` a uniform random one."""  # fmt: skip
    rng = np.random.default_rng(seed)
    if isinstance(action_space, gym.spaces.Discrete):
        n = int(action_space.n)

        def epsilon_greedy(obs: np.ndarray) -> np.ndarray:
            if rng.random() < random_prob:
                return np.asarray(rng.integers(n))
            return np.asarray(agent.predict(obs, deterministic=True)[0])

        return epsilon_greedy
    low, high = action_space.low, action_space.high

    def policy(obs: np.ndarray) -> np.ndarray:
        if rng.random() < random_prob:
            scaled = rng.uniform(-1.0, 1.0, size=low.shape)
        else:
            action = agent.predict(obs, deterministic=True)[0]
            scaled = 2.0 * (action - low) / (high - low) - 1.0
            scaled = np.clip(scaled + noise_std * rng.standard_normal(low.shape), -1.0, 1.0)
        return (low + 0.5 * (scaled + 1.0) * (high - low)).astype(action_space.dtype)

    return policy


class _CheckpointReturns(BaseCallback):
    """Evaluates the behaviour learner every ``eval_freq`` steps and keeps a copy of the weights that act (SAC's
    actor, DQN's Q-network).

    :param report: print a line at each evaluation (the step, the return, the time so far and left), so
        that a long training says how far it is also where no progress bar shows (output to a file)
    :param stop_return: stop the training at the first evaluation whose mean return reaches it (the env's
        known maximum: a policy that reaches it has converged); ``None``: train for every step
    """

    def __init__(
        self,
        env: gym.Env,
        eval_freq: int,
        n_episodes: int,
        seed: int,
        report: bool = False,
        stop_return: float | None = None,
    ):
        super().__init__()
        self.eval_env, self.eval_freq, self.n_episodes, self.seed = env, eval_freq, n_episodes, seed
        self.report = report
        self.stop_return = stop_return
        self.checkpoints: list[tuple[int, float, dict]] = []
        self._start = 0.0

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        if self.n_calls % self.eval_freq == 0:
            ret = mean_return(
                self.eval_env,
                agent_policy(self.model),
                self.n_episodes,
                seed=self.seed + self.n_calls,
            )
            self.checkpoints.append((self.num_timesteps, ret, _acting_state(self.model)))
            if self.report:
                elapsed = time.perf_counter() - self._start
                total = self.locals.get("total_timesteps", self.num_timesteps)
                left = elapsed / self.num_timesteps * max(total - self.num_timesteps, 0)
                print(
                    f"{type(self.model).__name__} step {self.num_timesteps:,} of {total:,}: return {ret:.1f}; "
                    f"{elapsed / 60:.1f} min so far, about {left / 60:.1f} min left",
                    flush=True,
                )
            if self.stop_return is not None and ret >= self.stop_return:
                if self.report:
                    name = type(self.model).__name__
                    print(f"{name} reached the return {self.stop_return:g}, the env's maximum: stopping", flush=True)
                return False
        return True


def _acting_network(agent: BaseAlgorithm) -> th.nn.Module:
    """The network that chooses ``agent``'s actions: SAC's actor, DQN's Q-network."""
    policy = agent.policy
    return policy.actor if isinstance(policy, SACPolicy) else cast(DQNPolicy, policy).q_net


def _acting_state(agent: BaseAlgorithm) -> dict:
    """A copy of the weights of :func:`_acting_network`."""
    return {k: v.detach().clone() for k, v in _acting_network(agent).state_dict().items()}


def _load_acting_state(agent: BaseAlgorithm, state: dict) -> None:
    _acting_network(agent).load_state_dict(state)


def behavior_learner(action_space: gym.Space) -> type[SAC] | type[DQN]:
    """The behaviour learner of an env's actions: SB3's SAC for Box actions, its DQN for Discrete ones."""
    return DQN if isinstance(action_space, gym.spaces.Discrete) else SAC


def learner_settings(env_id: str, learner: type[BaseAlgorithm]) -> dict[str, Any]:
    """The behaviour learner's own settings on ``env_id`` before the user's (:data:`DQN_SETTINGS` for DQN)."""
    if learner is DQN:
        return copy.deepcopy(DQN_SETTINGS.get(env_short_name(env_id), dict(policy_kwargs=dict(net_arch=[256, 256]))))
    return {}


@dataclass
class BehaviorAgents:
    """What training the behaviour learner (SB3's SAC, or its DQN for Discrete actions) gives the recipes."""

    expert: SAC | DQN
    random_return: float
    expert_return: float
    medium: SAC | DQN | None = None
    medium_return: float | None = None
    medium_step: int | None = None
    replay: ReplayBuffer | None = None
    log: list[tuple[int, float]] = field(default_factory=list)


def train_behavior(
    env_id: str,
    sac_timesteps: int,
    seed: int = 0,
    eval_freq: int | None = None,
    eval_episodes: int = 5,
    sac_kwargs: dict | None = None,
    progress: bool = True,
    max_return: float | None = None,
    medium_return: float | None = None,
) -> BehaviorAgents:
    """Train SB3 SAC (DQN for Discrete actions) online; the final agent is the expert, the checkpoint nearest one
    third of the way from random to expert return is the medium agent, its replay buffer up to then medium-replay.

    :param max_return: the env's known maximum return: the training stops at the first evaluation that
        reaches it (the expert has converged), and the medium checkpoint is the one nearest a third of the
        way to it
    :param medium_return: the return the medium checkpoint is chosen nearest instead of that third"""
    env = gym.make(env_id)
    eval_env = gym.make(env_id)
    learner = behavior_learner(env.action_space)
    random_ret = random_return(eval_env, seed, eval_episodes)
    eval_freq = eval_freq or max(sac_timesteps // 20, 1)
    kwargs: dict[str, Any] = dict(learning_starts=min(1000, sac_timesteps // 10))
    kwargs.update(learner_settings(env_id, learner))
    kwargs["buffer_size"] = sac_timesteps + REPLAY_SLACK
    kwargs.update(copy.deepcopy(sac_kwargs or {}))  # SB3 adds keys to policy_kwargs: keep the caller's intact
    agent = learner("MlpPolicy", env, seed=seed, verbose=0, **kwargs)
    checkpoints = _CheckpointReturns(
        eval_env, eval_freq, eval_episodes, seed + 20_000, report=progress, stop_return=max_return
    )
    agent.learn(sac_timesteps, callback=checkpoints, progress_bar=progress)
    expert_ret = mean_return(eval_env, agent_policy(agent), eval_episodes, seed=seed + 30_000)
    top = expert_ret if max_return is None else max_return
    target = random_ret + (top - random_ret) / 3.0 if medium_return is None else medium_return
    step, medium_ret, state = min(checkpoints.checkpoints, key=lambda c: abs(c[1] - target))
    medium = learner("MlpPolicy", env, seed=seed, verbose=0, **{**kwargs, "buffer_size": 1, "learning_starts": 0})
    _load_acting_state(medium, state)
    if isinstance(medium, DQN) and isinstance(agent, DQN):  # explores as the trained expert does (its final epsilon)
        medium.exploration_rate = agent.exploration_rate
    return BehaviorAgents(
        expert=agent,
        random_return=random_ret,
        expert_return=expert_ret,
        medium=medium,
        medium_return=medium_ret,
        medium_step=step,
        replay=agent.replay_buffer,
        log=[(s, r) for s, r, _ in checkpoints.checkpoints],
    )


def behavior_cache_dir(
    env_id: str,
    sac_timesteps: int,
    seed: int,
    eval_episodes: int,
    sac_kwargs: dict | None,
    max_return: float | None = None,
    medium_return: float | None = None,
    learner: type[BaseAlgorithm] = SAC,
) -> pathlib.Path:
    """The folder that keeps the behaviour learner (``learner``, SAC or DQN) of one recipe, under
    ``MINARI_DATASETS_PATH``: its name holds everything that changes the training or the kept medium checkpoint (a
    hash of ``sac_kwargs``, ``eval_episodes``, the return that stops it early and the medium checkpoint's target
    return)."""
    recipe = repr((eval_episodes, sorted((sac_kwargs or {}).items())))
    if max_return is not None:
        recipe += f" stop at {max_return!r}"
    if medium_return is not None:
        recipe += f" medium near {medium_return!r}"
    digest = hashlib.sha256(recipe.encode()).hexdigest()[:12]
    name = f"{env_id}-{learner.__name__.lower()}{sac_timesteps}-seed{seed}-{digest}"
    return pathlib.Path(minari.storage.get_dataset_path()) / BEHAVIOR_CACHE / name


def save_behavior(behavior: BehaviorAgents, folder: pathlib.Path) -> None:
    """Keep ``behavior`` in ``folder``: the expert and the medium checkpoint as SB3 saves, SAC's replay
    buffer, the returns. Written to a temporary folder first, so that an interrupted save leaves nothing
    :func:`load_behavior` would take.

    The agents and the buffer are pickled (SB3's formats: a SAC zip holds pickled objects, a replay buffer
    is one pickle), so :func:`load_behavior` runs code from these files: the folder gets a ``README.txt``
    saying so, and must hold only what this builder wrote (never copy another's cache into it)."""
    assert behavior.medium is not None and behavior.replay is not None
    shutil.rmtree(folder, ignore_errors=True)
    with atomic_folder(folder) as partial:
        behavior.expert.save(partial / "expert")
        behavior.medium.save(partial / "medium")
        behavior.expert.save_replay_buffer(partial / "replay")
        returns = {name: getattr(behavior, name) for name in KEPT_RETURNS}
        (partial / "returns.json").write_text(json.dumps(returns))
        (partial / "README.txt").write_text(CACHE_NOTICE)


def load_behavior(folder: pathlib.Path, learner: type[SAC] | type[DQN] = SAC) -> BehaviorAgents | None:
    """The behaviour learner (of class ``learner``) :func:`save_behavior` kept in ``folder``, or ``None`` if there is
    none."""
    if not (folder / "returns.json").exists():
        return None
    try:
        returns = json.loads((folder / "returns.json").read_text())
        expert = learner.load(folder / "expert", device="cpu")
        expert.load_replay_buffer(folder / "replay")
        medium = learner.load(folder / "medium", device="cpu")
        returns["log"] = [(step, ret) for step, ret in returns["log"]]  # JSON gave lists
        return BehaviorAgents(expert=expert, medium=medium, replay=expert.replay_buffer, **returns)
    except Exception as error:  # noqa: BLE001 - a damaged or incompatible save: train again
        message = f"The behaviour learner kept in {folder} could not be loaded ({error}); training it again."
        warnings.warn(message, stacklevel=3)
        return None


def load_agent(path: str | pathlib.Path) -> BaseAlgorithm:
    """Load a saved agent of any of SB3's algorithms or of this package's (:data:`~sb3_bcql.registry.ALGORITHMS`)."""
    import stable_baselines3 as sb3

    from sb3_bcql.registry import algorithm_classes

    return load_model(path, (SAC, sb3.TD3, sb3.DDPG, sb3.PPO, sb3.A2C, DQN, *algorithm_classes()))


def build_datasets(
    env_id: str,
    levels: Sequence[str] = ("medium",),
    n_steps: int = 1_000_000,
    sac_timesteps: int | None = None,
    seed: int = 0,
    namespace: str = "local",
    version: int = 0,
    behavior_policy: str | pathlib.Path | BaseAlgorithm | None = None,
    ref_scores: tuple[float, float] | None = None,
    sac_kwargs: dict | None = None,
    eval_episodes: int = 5,
    overwrite: bool = False,
    reuse_behavior: bool = True,
    progress: bool = True,
    medium_score: float | None = None,
) -> dict[str, MinariDataset]:
    """Build D4RL-style Minari datasets for a Gymnasium env, under ``MINARI_DATASETS_PATH``.

    :param env_id: a registered Gymnasium env id with a Box observation space and a Box or Discrete action space
        (Discrete: the behaviour learner is SB3's DQN; ``sac_timesteps`` and ``sac_kwargs`` are its steps and
        settings)
    :param levels: any of :data:`LEVELS`
    :param n_steps: steps per dataset (``medium-replay`` holds what SAC collected up to the
        medium checkpoint instead, ``full-replay`` all it collected; ``medium-expert`` holds ``n_steps`` of each half)
    :param sac_timesteps: online SAC steps to train the behaviour learner (the expert). ``None``
        (default): :data:`DEFAULT_SAC_TIMESTEPS` where a level needs the behaviour learner (``medium``,
        ``medium-replay``, ``medium-expert``, ``expert`` without ``behavior_policy``). Where it is needed only
        to measure the expert return of the normalised score (an env without known references), training is
        never started unasked: ``None`` is an error that names the choices (``ref_scores``,
        ``behavior_policy``, or ``sac_timesteps`` to train it)
    :param seed: seed of SAC and of the rollouts
    :param namespace: dataset ids are ``{namespace}/{env}/{level}-v{version}``
    :param version: see ``namespace``
    :param behavior_policy: a saved SB3 agent (path or model) to use as the expert instead of
        training SAC (``medium``/``medium-replay`` still train SAC)
    :param ref_scores: ``(random return, expert return)`` for the normalised score; default:
        D4RL's for halfcheetah/hopper/walker2d/ant, the measured random return and the maximum
        return for InvertedPendulum, measured random and expert (SAC) returns otherwise
    :param sac_kwargs: extra arguments for the behaviour learner, SB3's ``SAC`` (``DQN`` for Discrete actions,
        over :data:`DQN_SETTINGS`)
    :param eval_episodes: episodes per return measurement
    :param overwrite: replace datasets that already exist (otherwise they are an error); a kept
        behaviour learner is still reused (see ``reuse_behavior``)
    :param reuse_behavior: keep the trained SAC behaviour learner (the expert, the medium checkpoint,
        SAC's replay buffer and the returns; about 110 MB for Hopper at 1M steps, mostly the buffer)
        under ``MINARI_DATASETS_PATH/.sb3_bcql_behavior/`` and take it from there when a later call has
        the same recipe (env, ``sac_timesteps``, ``seed``, ``eval_episodes``, ``sac_kwargs``): building
        more levels later skips the SAC training. ``False``: train afresh and keep nothing. The kept files
        are pickled (SB3's formats), so loading them runs code: the folder must hold only what the builder
        wrote
    :param progress: show progress bars
    :param medium_score: the normalised score (on the datasets' reference scores) the medium checkpoint is chosen
        nearest, instead of a third of the way from random to the trained expert's return. D4RL's medium agents
        score 30-60 on its scale (hopper about 44, walker2d 62, halfcheetah 40), far above a third of what a
        short SAC training reaches; this builds data of D4RL's medium level from a shorter training, as long
        as some checkpoint gets there (the dataset's description gives the one chosen). It needs the
        reference scores before the training: D4RL's robots, or ``ref_scores``
    :return: the built datasets by level
    """
    unknown = [level for level in levels if level not in LEVELS]
    if unknown:
        raise ValueError(f"Unknown dataset level(s) {unknown}; choose from {list(LEVELS)}.")
    check_integer("n_steps", n_steps)
    check_integer("sac_timesteps", sac_timesteps, allow_none=True)
    check_integer("seed", seed, low=0)
    check_integer("eval_episodes", eval_episodes)
    if ref_scores is not None:
        ref_scores = check_reference_returns(ref_scores, "`ref_scores` (--ref-min / --ref-max)")
    medium_return = _medium_target(env_id, medium_score, ref_scores)
    ids = {level: default_dataset_id(env_id, level, namespace, version) for level in levels}
    folders = {level: check_new_dataset_id(dataset_id) for level, dataset_id in ids.items()}
    env = gym.make(env_id)
    if not isinstance(env.observation_space, gym.spaces.Box):
        raise ValueError(
            f"{env_id} has a {type(env.observation_space).__name__} observation space; the builder needs Box "
            "observations (record a wrapped env, e.g. gymnasium's FlattenObservation, with record_dataset)."
        )
    action_space = env.action_space
    if not isinstance(action_space, gym.spaces.Box | gym.spaces.Discrete):
        raise ValueError(
            f"{env_id} has a {type(action_space).__name__} action space; the builder needs Box or Discrete actions."
        )
    learner = behavior_learner(action_space)
    root = pathlib.Path(minari.storage.get_dataset_path())
    existing = [ids[level] for level, folder in folders.items() if folder.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"Dataset(s) {existing} already exist under {root}; pass overwrite=True to rebuild.")

    short = env_short_name(env_id)
    wanted = set(levels)
    needed_by = sorted(wanted & {"medium", "medium-replay", "full-replay", "medium-expert"})
    if behavior_policy is None:
        needed_by += sorted(wanted & {"expert", "noisy-expert"})
    max_return = KNOWN_MAX_RETURNS.get(short)
    for_reference = behavior_policy is None and ref_scores is None and short not in D4RL_REF_SCORES | KNOWN_MAX_RETURNS
    if for_reference and not needed_by and sac_timesteps is None:
        raise ValueError(
            f"The normalised score of {env_id}'s datasets needs its random and expert returns, and no expert "
            f"return of {env_id} is known. Measuring one means training an SB3 SAC expert online first (D4RL's "
            f"trained {DEFAULT_SAC_TIMESTEPS:,} steps: hours on a CPU), which is not started unasked. Give the "
            "returns (--ref-min R_RANDOM --ref-max R_EXPERT, or ref_scores=), an expert to measure "
            "(--behavior-policy PATH), or the SAC steps to train one (--sac-steps N, sac_timesteps=)."
        )
    behavior = None
    if needed_by or for_reference:
        sac_timesteps = DEFAULT_SAC_TIMESTEPS if sac_timesteps is None else sac_timesteps
        why = f"the behaviour learner of {', '.join(needed_by)}" if needed_by else ""
        if for_reference:
            why += (" and " if why else "") + f"the expert return of the normalised score ({env_id} has none known)"
        cache = behavior_cache_dir(
            env_id, sac_timesteps, seed, eval_episodes, sac_kwargs, max_return, medium_return, learner
        )
        behavior = load_behavior(cache, learner) if reuse_behavior else None
        if behavior is not None and progress:
            print(f"Reusing the {learner.__name__} behaviour learner kept in {cache}")
        if behavior is None:
            if progress:
                print(
                    f"Training SB3 {learner.__name__} online on {env_id} for {sac_timesteps:,} steps: {why}. Its "
                    "progress is printed at each of its 20 evaluations.",
                    flush=True,
                )
            behavior = train_behavior(
                env_id,
                sac_timesteps,
                seed,
                eval_episodes=eval_episodes,
                sac_kwargs=sac_kwargs,
                progress=progress,
                max_return=max_return,
                medium_return=medium_return,
            )
            if reuse_behavior:
                save_behavior(behavior, cache)
    expert: BaseAlgorithm | None = behavior.expert if behavior is not None else None
    if behavior_policy is not None:
        expert = behavior_policy if isinstance(behavior_policy, BaseAlgorithm) else load_agent(behavior_policy)

    if ref_scores is not None:
        ref_source = "given to the builder (ref_scores, or --ref-min / --ref-max)"
    elif short in D4RL_REF_SCORES:
        ref_scores = D4RL_REF_SCORES[short]
        ref_source = f"D4RL's random and expert returns for {short} (Fu et al., 2020)"
    else:
        if behavior is not None:
            low = behavior.random_return
        else:
            low = random_return(env, seed, eval_episodes)
        random_source = f"0: uniform random actions' mean return over {random_return_episodes(eval_episodes)} episodes"
        if max_return is not None:
            ref_scores = (low, max_return)
            ref_source = f"{random_source}; 100: {KNOWN_MAX_SOURCES[short]}"
        else:
            assert expert is not None
            if behavior is not None and expert is behavior.expert:
                high = behavior.expert_return
                trained = f"the SB3 {learner.__name__} expert after {sac_timesteps:,} steps"
                _warn_if_still_improving(env_id, behavior)
            else:
                high = mean_return(env, agent_policy(expert), eval_episodes, seed=seed + 30_000)
                trained = "the given expert"
            ref_scores = check_reference_returns(
                (low, high), f"the returns measured for {env_id} (random {low:g}, expert {high:g})"
            )
            ref_source = f"{random_source}; 100: the mean return of {trained} over {eval_episodes} episodes"
    if behavior is not None and expert is behavior.expert and max_return is not None:
        if behavior.expert_return < 0.95 * max_return:
            warnings.warn(
                f"The {learner.__name__} expert of {env_id} returned {behavior.expert_return:.1f} after "
                f"{sac_timesteps:,} steps, "
                f"short of the env's maximum {max_return:g} that scores 100: the expert and medium levels are "
                "weaker than their names say. Train it longer (--sac-steps, sac_timesteps=).",
                stacklevel=2,
            )

    def rollout(policy: PolicyFn, steps: int, offset: int, desc: str) -> list[EpisodeBuffer]:
        return collect_episodes(env, policy, steps, seed=seed + offset, desc=desc, progress=progress)

    collected: dict[str, list[EpisodeBuffer]] = {}

    def episodes_of(level: str) -> list[EpisodeBuffer]:
        if level in collected:
            return collected[level]
        if level == "random":
            eps = rollout(random_policy(env, seed + 1), n_steps, 1, "random")
        elif level == "expert":
            assert expert is not None
            eps = rollout(agent_policy(expert), n_steps, 2, "expert")
        elif level == "noisy-expert":
            assert expert is not None
            noisy = noisy_policy(expert, action_space, *NOISY_EXPERT_NOISE, seed=seed + 4)
            eps = rollout(noisy, n_steps, 4, "noisy expert")
        elif level == "medium":
            assert behavior is not None and behavior.medium is not None
            eps = rollout(agent_policy(behavior.medium), n_steps, 3, "medium")
        elif level in ("medium-replay", "full-replay"):
            assert behavior is not None and behavior.replay is not None and behavior.medium_step is not None
            until = behavior.medium_step if level == "medium-replay" else None
            eps = replay_buffer_episodes(behavior.replay, env.observation_space, action_space, n_steps=until)
        else:  # medium-expert
            eps = [*episodes_of("medium"), *episodes_of("expert")]
            eps = [numbered(e, i) for i, e in enumerate(eps)]
        collected[level] = eps
        return eps

    built = {}
    for level in levels:
        episodes = episodes_of(level)
        dataset_id = ids[level]
        with replacing_dataset(dataset_id, overwrite), warnings.catch_warnings():
            warnings.filterwarnings(
                "ignore",
                message=r"`(code_permalink|author|author_email)` is set to None",
            )
            built[level] = _create(
                dataset_id=dataset_id,
                buffer=episodes,
                env=env_id,
                eval_env=env_id,
                algorithm_name=f"sb3_bcql D4RL-style {level} (SB3 {learner.__name__} behaviour learner)",
                ref_min_score=float(ref_scores[0]),
                ref_max_score=float(ref_scores[1]),
                description=_description(
                    env_id,
                    level,
                    sum(len(e.rewards) for e in episodes),
                    sac_timesteps,
                    seed,
                    behavior,
                    discrete=isinstance(action_space, gym.spaces.Discrete),
                ),
                data_format="hdf5",
            )
        built[level].storage.update_metadata({REF_SOURCE_KEY: ref_source})
    return built


def _medium_target(env_id: str, medium_score: float | None, ref_scores: tuple[float, float] | None) -> float | None:
    """The return of ``medium_score`` on the references known before any training (``None``: no target)."""
    if medium_score is None:
        return None
    check_number("medium_score", medium_score)
    references = ref_scores or D4RL_REF_SCORES.get(env_short_name(env_id))
    if references is None:
        raise ValueError(
            f"`medium_score` (--medium-score) is a normalised score, and {env_id}'s reference returns are not known "
            "before its SAC expert is trained: give them (ref_scores=, --ref-min / --ref-max), or leave "
            "medium_score out (the medium checkpoint is then a third of the way to the expert's return)."
        )
    low, high = references
    return float(low + medium_score / 100.0 * (high - low))


def _warn_if_still_improving(env_id: str, behavior: BehaviorAgents) -> None:
    """Warn where the SAC expert's return was still rising at the end of its training: its return, the
    normalised score's 100, is then not a converged policy's."""
    returns = [ret for _, ret in behavior.log]
    if len(returns) < 4:
        return
    split = (3 * len(returns)) // 4
    earlier, last = max(returns[:split]), max(returns[split:])
    if last - earlier > 0.05 * abs(behavior.expert_return - behavior.random_return):
        warnings.warn(
            f"The SAC expert of {env_id} was still improving at the end of its training (best return "
            f"{earlier:.1f} in its first three quarters, {last:.1f} in the last), so the expert return that scores "
            "100 is not a converged policy's: train it longer (--sac-steps, sac_timesteps=) or give the "
            "references (--ref-min / --ref-max).",
            stacklevel=3,
        )


def _create(**kwargs) -> MinariDataset:
    return minari.create_dataset_from_buffers(author="sb3_bcql dataset builder", **kwargs)


def _description(
    env_id: str,
    level: str,
    n_steps: int,
    sac_timesteps: int | None,
    seed: int,
    behavior: BehaviorAgents | None,
    discrete: bool = False,
) -> str:
    text = f"D4RL-style '{level}' data on {env_id}, {n_steps} steps, seed {seed}, built by sb3_bcql."
    if level == "noisy-expert":
        noise_std, random_prob = NOISY_EXPERT_NOISE
        if discrete:
            text += f" The expert's deterministic actions or, with probability {random_prob}, a uniform random action."
        else:
            text += (
                f" The expert's deterministic actions with Gaussian noise of std {noise_std} (actions scaled to "
                f"[-1, 1]) and, with probability {random_prob}, a uniform random action."
            )
    if behavior is not None:
        text += (
            f" Behaviour learner: SB3 {type(behavior.expert).__name__}, {sac_timesteps} steps; random return "
            f"{behavior.random_return:.1f}, "
            f"expert return {behavior.expert_return:.1f}, medium checkpoint at step {behavior.medium_step} "
            f"with return {behavior.medium_return:.1f}."
        )
    return text
