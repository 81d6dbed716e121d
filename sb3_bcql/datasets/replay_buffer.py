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
import numpy as np
from minari import MinariDataset
from minari.data_collector import EpisodeBuffer
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.save_util import load_from_pkl
from stable_baselines3.common.vec_env import VecEnv

from sb3_bcql.common.validation import check_integer
from sb3_bcql.datasets.writing import (
    check_spaces,
    check_target,
    checked_references,
    env_spec_of,
    reference_scores_of,
    write_episodes,
)

#: how far outside ``[-1, 1]`` a stored Box action may lie (float rounding) before the buffer is refused
SCALED_TOLERANCE = 1e-5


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


def replay_buffer_episodes(
    buffer: ReplayBuffer,
    observation_space: gym.Space,
    action_space: gym.Space,
    *,
    n_steps: int | None = None,
    actions_scaled: bool = True,
    dones_are: Literal["terminated", "truncated"] | None = None,
    wrapped: Literal["error", "drop-first"] = "error",
) -> list[EpisodeBuffer]:
    """The episodes of ``buffer``, each env's in time order, all of them ordered by the step at which they end
    (ties: by env). Checked against the spaces before any is made; see :func:`replay_buffer_to_dataset`."""
    _check_buffer(buffer, observation_space, action_space, dones_are, wrapped)
    size = buffer.buffer_size if buffer.full else buffer.pos
    order = np.arange(size)
    if buffer.full:
        order = np.concatenate([np.arange(buffer.pos, size), np.arange(buffer.pos)])
    if n_steps is not None:
        order = order[:n_steps]
    ends: list[tuple[int, int, EpisodeBuffer]] = []
    for env_index in range(buffer.n_envs):
        ends += _env_episodes(buffer, env_index, order, action_space, actions_scaled, dones_are, wrapped)
    ends.sort(key=lambda item: (item[0], item[1]))
    return [episode for _, _, episode in ends]


def _check_buffer(
    buffer: ReplayBuffer,
    observation_space: gym.Space,
    action_space: gym.Space,
    dones_are: str | None,
    wrapped: str,
) -> None:
    if buffer.optimize_memory_usage:
        raise ValueError(
            "The replay buffer was made with optimize_memory_usage=True: it keeps no next observations, and the "
            "last observation of each episode was written over by the next episode's first, so its episodes "
            "cannot be recovered. Collect with optimize_memory_usage=False (SB3's default), or record the agent "
            "with sb3_bcql.datasets.record_dataset."
        )
    if not buffer.full and buffer.pos == 0:
        raise ValueError("The replay buffer holds no transitions: there is nothing to convert.")
    if buffer.full and wrapped == "error":
        raise ValueError(
            f"The replay buffer is full: it wrote over its oldest transitions (it holds the last "
            f"{buffer.buffer_size:,} of each env), so its oldest episode lacks its start. Pass wrapped='drop-first' "
            "(--wrapped drop-first) to drop that part episode and keep the rest, or collect with a buffer_size "
            "above the steps trained to keep every episode."
        )
    if not buffer.handle_timeout_termination and dones_are is None:
        raise ValueError(
            "The replay buffer was made with handle_timeout_termination=False: its dones do not tell an episode "
            "that terminated from one a time limit cut (the difference decides whether its last value is "
            "bootstrapped). Pass dones_are='terminated' or 'truncated' (--dones-are) if you know which they were, "
            "or collect with SB3's default handle_timeout_termination=True."
        )
    stored_obs = buffer.observations.shape[2:]
    if stored_obs != observation_space.shape:
        raise ValueError(
            f"The replay buffer's observations have shape {stored_obs}, the env's {observation_space.shape}: "
            "give the env the buffer was collected on."
        )
    if isinstance(action_space, gym.spaces.Box) and buffer.actions.shape[2:] != action_space.shape:
        raise ValueError(
            f"The replay buffer's actions have shape {buffer.actions.shape[2:]}, the env's {action_space.shape}: "
            "give the env the buffer was collected on."
        )
    if isinstance(action_space, gym.spaces.Discrete) and buffer.actions.shape[2:] != (1,):
        raise ValueError(
            f"The replay buffer's actions have shape {buffer.actions.shape[2:]}; a Discrete env's are (1,)."
        )


def _env_episodes(
    buffer: ReplayBuffer,
    env_index: int,
    order: np.ndarray,
    action_space: gym.Space,
    actions_scaled: bool,
    dones_are: str | None,
    wrapped: str,
) -> list[tuple[int, int, EpisodeBuffer]]:
    """The episodes of env ``env_index``, each with the position of its last step in ``order``."""
    assert buffer.next_observations is not None  # not optimize_memory_usage (checked)
    obs = buffer.observations[order, env_index]
    next_obs = buffer.next_observations[order, env_index]
    actions = _env_actions(buffer.actions[order, env_index], action_space, actions_scaled)
    rewards = buffer.rewards[order, env_index].astype(np.float64)
    dones = buffer.dones[order, env_index].astype(bool)
    if dones_are is None:
        timeouts = buffer.timeouts[order, env_index].astype(bool) & dones
    else:
        timeouts = dones.copy() if dones_are == "truncated" else np.zeros_like(dones)
    for name, values in (("observations", obs), ("next observations", next_obs), ("rewards", rewards)):
        if np.issubdtype(values.dtype, np.floating) and not np.isfinite(values).all():
            raise ValueError(f"The replay buffer's {name} of env {env_index} hold a non-finite value.")
    stops = [int(end) + 1 for end in np.flatnonzero(dones)]
    if not stops or stops[-1] != len(order):
        stops.append(len(order))
    start = 0
    if buffer.full and wrapped == "drop-first":
        start = stops.pop(0) if len(stops) > 1 else len(order)
    episodes = []
    for stop in stops:
        if stop <= start:
            continue
        terminations = dones[start:stop] & ~timeouts[start:stop]
        truncations = np.zeros(stop - start, dtype=bool)
        truncations[-1] = not terminations[-1]
        episode = EpisodeBuffer(
            observations=np.concatenate([obs[start:stop], next_obs[stop - 1 : stop]]),
            actions=actions[start:stop],
            rewards=rewards[start:stop],
            terminations=terminations,
            truncations=truncations,
        )
        episodes.append((stop - 1, env_index, episode))
        start = stop
    return episodes


def _env_actions(stored: np.ndarray, action_space: gym.Space, actions_scaled: bool) -> np.ndarray:
    """The stored actions of one env in the env's units."""
    if isinstance(action_space, gym.spaces.Discrete):
        return stored.reshape(len(stored)).astype(np.int64)
    assert isinstance(action_space, gym.spaces.Box)
    if not actions_scaled:
        return stored.astype(action_space.dtype)
    worst = float(np.abs(stored).max(initial=0.0))
    if not np.isfinite(worst) or worst > 1.0 + SCALED_TOLERANCE:
        raise ValueError(
            f"The replay buffer's actions reach {worst:g}, outside [-1, 1]: SB3's off-policy algorithms store Box "
            "actions scaled to [-1, 1], and these are not. If they are in the env's units, pass "
            "actions_scaled=False (--actions-unscaled)."
        )
    low, high = action_space.low, action_space.high
    return (low + 0.5 * (np.clip(stored, -1.0, 1.0) + 1.0) * (high - low)).astype(action_space.dtype)


def _env_parts(env: str | gym.Env | VecEnv) -> tuple[gym.Space, gym.Space, gym.envs.registration.EnvSpec | None]:
    """The env's observation and action spaces and its spec (``None`` where it has none)."""
    if isinstance(env, str):
        env = gym.make(env)
    if isinstance(env, VecEnv | gym.Env):
        return env.observation_space, env.action_space, env_spec_of(env)
    raise TypeError(f"`env` is a {type(env).__name__}; give an env, a registered env id or an SB3 VecEnv.")
