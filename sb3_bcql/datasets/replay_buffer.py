"""An SB3 replay buffer as a Minari dataset: :func:`replay_buffer_to_dataset`
(``python -m sb3_bcql.datasets from-replay-buffer``).

SB3's off-policy algorithms (SAC, TD3, DDPG, DQN) store what they collected in a ``ReplayBuffer``; rl_zoo3's
``--save-replay-buffer`` and ``model.save_replay_buffer`` write it as ``replay_buffer.pkl``. The buffer keeps each
transition's ``next_observations`` (the true last observation of an episode, even where the VecEnv reset), its
``dones`` and, with SB3's default ``handle_timeout_termination=True``, ``timeouts`` that mark the dones that
were time limits: from these the episodes are recovered exactly, env by env. Box actions are stored scaled to
``[-1, 1]`` and are written back in the env's own units.
"""

from __future__ import annotations

import pathlib
from typing import Literal

import gymnasium as gym
from minari import MinariDataset
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.save_util import load_from_pkl
from stable_baselines3.common.vec_env import VecEnv

from sb3_bcql.common.validation import check_integer
from sb3_bcql.datasets.references import checked_references, reference_scores_of
from sb3_bcql.datasets.replay_episodes import replay_buffer_episodes
from sb3_bcql.datasets.writing import (
    check_spaces,
    check_target,
    env_spec_of,
    write_episodes,
)


def replay_buffer_to_dataset(
    buffer: ReplayBuffer | str | pathlib.Path,
    dataset_id: str,
    env: str | gym.Env | VecEnv,
    *,
    n_steps: int | None = None,
    actions_scaled: bool = True,
    dones_are: Literal["terminated", "truncated"] | None = None,
    wrapped: Literal["error", "drop-first"] = "error",
    ref_scores: tuple[float, float] | None = None,
    description: str | None = None,
    overwrite: bool = False,
) -> MinariDataset:
    """Write the transitions of an SB3 replay buffer as the Minari dataset ``dataset_id``, one episode at a time.

    :param buffer: an SB3 ``ReplayBuffer``, or the path of one saved by ``model.save_replay_buffer`` or rl_zoo3's
        ``--save-replay-buffer`` (a pickle, loaded as SB3 loads it: loading runs the code it names, so give only
        files you or your tools wrote)
    :param dataset_id: the new dataset's id, e.g. ``local/hopper/sac-replay-v0``
    :param env: the env the buffer was collected on (an env, an id or a VecEnv): its spaces are checked against
        the buffer's, its bounds turn the stored actions into the env's units, and its spec is the dataset's
    :param n_steps: keep only each env's first ``n_steps`` transitions (default: all of them); the episode
        running at the cut ends there, truncated
    :param actions_scaled: the buffer's Box actions are scaled to ``[-1, 1]`` (as SB3's off-policy algorithms
        store them); ``False``: they are in the env's units already
    :param dones_are: for a buffer made with ``handle_timeout_termination=False``, whose ``dones`` do not tell an
        episode that terminated from one a time limit cut: say which they all were (otherwise such a buffer is
        refused)
    :param wrapped: a buffer that is full has written over its oldest transitions, so its oldest episode lacks its
        start: ``"error"`` refuses it, ``"drop-first"`` drops that part episode of each env and keeps the rest
    :param ref_scores: ``(random return, expert return)`` of the normalised score (default: as the builder's,
        where the env has known references; else none)
    :param description: the dataset's description (default: where the data came from)
    :param overwrite: replace a dataset ``dataset_id`` that exists (only once the new one is whole)
    :return: the written dataset
    """
    check_target(dataset_id, overwrite)
    check_integer("n_steps", n_steps, allow_none=True)
    if dones_are not in (None, "terminated", "truncated"):
        raise ValueError(f"`dones_are` is {dones_are!r}; choose 'terminated', 'truncated' or None.")
    if wrapped not in ("error", "drop-first"):
        raise ValueError(f"`wrapped` is {wrapped!r}; choose 'error' or 'drop-first'.")
    ref_scores = checked_references(ref_scores)
    source = str(buffer) if isinstance(buffer, str | pathlib.Path) else "a replay buffer"
    replay = load_replay_buffer(buffer)
    observation_space, action_space, env_spec = _env_parts(env)
    check_spaces(observation_space, action_space, "The env")
    episodes = replay_buffer_episodes(
        replay,
        observation_space,
        action_space,
        n_steps=n_steps,
        actions_scaled=actions_scaled,
        dones_are=dones_are,
        wrapped=wrapped,
    )
    env_id = None if env_spec is None else env_spec.id
    references, reference_source = reference_scores_of(env_id, ref_scores, seed=0)
    steps = sum(len(episode.rewards) for episode in episodes)
    text = description or (
        f"{steps} transitions of an SB3 replay buffer ({source}) on {env_id or 'an unregistered env'}, in "
        f"{len(episodes)} episodes, converted by sb3_bcql."
    )
    return write_episodes(
        dataset_id,
        episodes,
        env_spec=env_spec,
        observation_space=observation_space,
        action_space=action_space,
        ref_scores=references,
        ref_source=reference_source,
        algorithm_name="an SB3 replay buffer, converted by sb3_bcql",
        description=text,
        overwrite=overwrite,
    )


def load_replay_buffer(buffer: ReplayBuffer | str | pathlib.Path) -> ReplayBuffer:
    """``buffer``, or the SB3 replay buffer saved at that path (SB3's ``load_from_pkl``)."""
    if isinstance(buffer, str | pathlib.Path):
        path = pathlib.Path(buffer)
        candidates = [path, path.with_suffix(".pkl")]
        found = next((candidate for candidate in candidates if candidate.is_file()), None)
        if found is None:
            raise FileNotFoundError(
                f"No replay buffer at {path}: give the file `model.save_replay_buffer(path)` or rl_zoo3's "
                "--save-replay-buffer wrote (replay_buffer.pkl in the run's folder)."
            )
        buffer = load_from_pkl(found)
    if isinstance(buffer, DictReplayBuffer):
        raise ValueError("The replay buffer holds Dict observations; datasets here hold Box observations.")
    if not isinstance(buffer, ReplayBuffer):
        raise TypeError(f"Expected an SB3 ReplayBuffer, got a {type(buffer).__name__}.")
    return buffer


def _env_parts(env: str | gym.Env | VecEnv) -> tuple[gym.Space, gym.Space, gym.envs.registration.EnvSpec | None]:
    """The env's observation and action spaces and its spec (``None`` where it has none)."""
    if isinstance(env, str):
        env = gym.make(env)
    if isinstance(env, VecEnv | gym.Env):
        return env.observation_space, env.action_space, env_spec_of(env)
    raise TypeError(f"`env` is a {type(env).__name__}; give an env, a registered env id or an SB3 VecEnv.")
