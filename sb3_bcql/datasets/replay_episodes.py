"""The episodes of an SB3 replay buffer, recovered from its ``dones`` and ``timeouts``, env by env.

See :func:`sb3_bcql.datasets.replay_buffer_to_dataset`, which writes them as a dataset; the builder's replay levels
take them directly.
"""

from __future__ import annotations

from typing import Literal

import gymnasium as gym
import numpy as np
from minari.data_collector import EpisodeBuffer
from stable_baselines3.common.buffers import ReplayBuffer

#: how far outside ``[-1, 1]`` a stored Box action may lie (float rounding) before the buffer is refused
SCALED_TOLERANCE = 1e-5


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
