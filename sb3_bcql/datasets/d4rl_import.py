"""Convert a D4RL-format hdf5 file (``observations``, ``actions``, ``rewards``, ``terminals``,
``timeouts``, optionally ``next_observations``) into a local Minari dataset."""

from __future__ import annotations

import pathlib

import gymnasium as gym
import h5py
import minari
import numpy as np
from minari import MinariDataset
from minari.data_collector import EpisodeBuffer

from sb3_bcql.common.data import check_new_dataset_id, replacing_dataset
from sb3_bcql.common.reference_scores import check_reference_returns
from sb3_bcql.datasets.builder import D4RL_REF_SCORES, env_short_name

REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts")


def d4rl_episodes(data: dict[str, np.ndarray]) -> list[EpisodeBuffer]:
    """Split flat D4RL arrays into Minari episodes of T steps and T+1 observations.

    An episode ends at a terminal or a timeout (terminal wins when both are set). With
    ``next_observations`` every step is kept and the episode's last next observation closes
    it. Without them (D4RL v0 files) the true final observation of a timed-out episode is
    unknown, so its last step is dropped and the step before is marked truncated; a terminal
    step needs no next observation (no bootstrap), so it is closed by repeating its observation.
    Steps after the last end flag form a truncated episode.
    """
    obs, actions, rewards = data["observations"], data["actions"], data["rewards"]
    terminals = data["terminals"].astype(bool)
    timeouts = data["timeouts"].astype(bool) & ~terminals
    next_obs = data.get("next_observations")
    n = len(rewards)
    ends = [int(end) for end in np.flatnonzero(terminals | timeouts)]
    if not ends or ends[-1] != n - 1:
        ends.append(n - 1)
    episodes: list[EpisodeBuffer] = []
    start = 0
    for end in ends:
        stop = end + 1
        if next_obs is not None:
            ep_obs = np.concatenate([obs[start:stop], next_obs[end : end + 1]])
        elif terminals[end]:
            ep_obs = np.concatenate([obs[start:stop], obs[end : end + 1]])
        else:
            stop = end  # the final observation of a timed-out step is unknown: drop that step
            ep_obs = obs[start : stop + 1]
        length = stop - start
        if length > 0:
            term = terminals[start:stop].copy()
            trunc = np.zeros(length, dtype=bool)
            trunc[-1] = not term[-1]
            episodes.append(
                EpisodeBuffer(
                    id=len(episodes),
                    observations=ep_obs,
                    actions=actions[start:stop],
                    rewards=rewards[start:stop].astype(np.float64),
                    terminations=term,
                    truncations=trunc,
                )
            )
        start = end + 1
    return episodes


def import_d4rl(
    path: str | pathlib.Path,
    env_id: str,
    dataset_id: str,
    ref_scores: tuple[float, float] | None = None,
    overwrite: bool = False,
) -> MinariDataset:
    """Convert the D4RL hdf5 file at ``path`` into the local Minari dataset ``dataset_id``.

    :param path: a D4RL-format hdf5 file
    :param env_id: the Gymnasium env the data belongs to (its spaces must match the arrays)
    :param dataset_id: id of the new dataset, e.g. ``local/hopper/medium-v2``
    :param ref_scores: ``(random, expert)`` returns; default: D4RL's constants for the env
    :param overwrite: replace an existing dataset with that id
    """
    path = pathlib.Path(path)
    folder = check_new_dataset_id(dataset_id)
    if ref_scores is not None:
        ref_scores = check_reference_returns(ref_scores, "`ref_scores` (--ref-min / --ref-max)")
    if not path.is_file():
        raise FileNotFoundError(f"No D4RL file at {path}.")
    if not h5py.is_hdf5(path):
        raise ValueError(f"{path} is not an HDF5 file: give a D4RL-format .hdf5 file (arrays {list(REQUIRED_KEYS)}).")
    with h5py.File(path, "r") as file:
        missing = [key for key in REQUIRED_KEYS if key not in file]
        if missing:
            raise ValueError(f"{path} is not a D4RL file: it lacks {missing} (needs {list(REQUIRED_KEYS)}).")
        data = {key: file[key][()] for key in (*REQUIRED_KEYS, "next_observations") if key in file}
    env = gym.make(env_id)
    if data["observations"].shape[1:] != env.observation_space.shape:
        raise ValueError(
            f"Observations in {path} have shape {data['observations'].shape[1:]}, "
            f"but {env_id} observes {env.observation_space.shape}: pass the env the data was recorded on."
        )
    if data["actions"].shape[1:] != env.action_space.shape:
        raise ValueError(
            f"Actions in {path} have shape {data['actions'].shape[1:]}, but {env_id} acts with "
            f"{env.action_space.shape}: pass the env the data was recorded on."
        )
    if ref_scores is None:
        short = env_short_name(env_id)
        if short not in D4RL_REF_SCORES:
            raise ValueError(f"No D4RL reference scores for {env_id}: pass ref_scores=(random, expert).")
        ref_scores = D4RL_REF_SCORES[short]
    if folder.exists() and not overwrite:
        raise FileExistsError(
            f"Dataset {dataset_id} already exists under {folder.parent}; pass overwrite=True to replace it."
        )
    lengths = {key: len(data[key]) for key in data}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"The arrays of {path} have different lengths ({lengths}): the file is damaged.")
    for key, array in data.items():  # numbers of the right rank, and finite, before anything is written
        if not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
            raise ValueError(f"`{key}` in {path} holds {array.dtype} values, not numbers: the file is damaged.")
        if key in ("rewards", "terminals", "timeouts") and array.ndim != 1:
            raise ValueError(f"`{key}` in {path} has shape {array.shape}: one value per step is expected.")
        if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
            bad = int(np.argmax(~np.isfinite(array).reshape(len(array), -1).all(axis=1)))
            raise ValueError(f"`{key}` in {path} holds a non-finite value (first at step {bad}): the file is damaged.")
    episodes = d4rl_episodes(data) if len(data["rewards"]) else []
    if not episodes:
        raise ValueError(f"{path} holds no step that can be imported: there is nothing to import.")
    with replacing_dataset(dataset_id, overwrite):
        return minari.create_dataset_from_buffers(
            dataset_id=dataset_id,
            buffer=episodes,
            env=env_id,
            eval_env=env_id,
            algorithm_name=f"imported from D4RL file {path.name}",
            ref_min_score=float(ref_scores[0]),
            ref_max_score=float(ref_scores[1]),
            description=f"Imported by sb3_bcql from the D4RL-format file {path.name}.",
            data_format="hdf5",
        )
