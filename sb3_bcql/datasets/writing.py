"""Writing episodes as a Minari dataset, with the reference scores of the normalised score.

Shared by the recorder (:func:`~sb3_bcql.datasets.record_dataset`) and the replay-buffer converter
(:func:`~sb3_bcql.datasets.replay_buffer_to_dataset`): the checks that come before anything is written, the
references the builder would give the env, and the write itself, which never loses a dataset it replaces.
"""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import minari
import numpy as np
from gymnasium.envs.registration import EnvSpec
from minari import MinariDataset
from minari.data_collector import EpisodeBuffer
from stable_baselines3.common.vec_env import VecEnv

from sb3_bcql.common.data import DatasetError, check_new_dataset_id, dataset_root, replacing_dataset
from sb3_bcql.common.reference_scores import REF_SOURCE_KEY

#: the action spaces a recorded or converted dataset may have (the offline algorithms take ``Box`` actions)
RECORDABLE_ACTIONS = (gym.spaces.Box, gym.spaces.Discrete)


def check_target(dataset_id: str, overwrite: bool) -> None:
    """Refuse a bad id, or an id that exists without ``overwrite``, before any work is done."""
    folder = check_new_dataset_id(dataset_id)
    if folder.exists() and not overwrite:
        raise FileExistsError(
            f"Dataset {dataset_id} already exists under {dataset_root()}; pass overwrite=True (--overwrite) to "
            "replace it, or choose another id."
        )


def check_spaces(observation_space: gym.Space, action_space: gym.Space, where: str) -> None:
    """Box observations, and Box or Discrete actions: what a dataset of this package holds."""
    if not isinstance(observation_space, gym.spaces.Box):
        raise ValueError(
            f"{where} has a {type(observation_space).__name__} observation space; datasets recorded here hold Box "
            "observations (flatten a Dict space with gymnasium's FlattenObservation first)."
        )
    if not isinstance(action_space, RECORDABLE_ACTIONS):
        raise ValueError(
            f"{where} has a {type(action_space).__name__} action space; datasets recorded here hold Box or "
            "Discrete actions."
        )
    if isinstance(action_space, gym.spaces.Box) and not (
        np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all()
    ):
        raise ValueError(f"{where} has an unbounded Box action space; the offline algorithms need finite bounds.")


def env_spec_of(env: gym.Env | VecEnv) -> EnvSpec | None:
    """The spec the dataset keeps of ``env`` (the first env of a VecEnv), ``None`` where it has none (an env not
    made by ``gym.make``). Wrappers that cannot be made again from a spec (SB3's ``Monitor``, which
    ``make_vec_env`` adds) are left out of it: they do not change what the env does."""
    spec = env.get_attr("spec", indices=[0])[0] if isinstance(env, VecEnv) else env.spec
    if not isinstance(spec, EnvSpec):
        return None
    kept = tuple(wrapper for wrapper in spec.additional_wrappers if wrapper.kwargs is not None)
    return dataclasses.replace(spec, additional_wrappers=kept)


def write_episodes(
    dataset_id: str,
    episodes: list[EpisodeBuffer],
    *,
    env_spec: EnvSpec | None,
    observation_space: gym.Space,
    action_space: gym.Space,
    ref_scores: tuple[float, float] | None,
    ref_source: str | None,
    algorithm_name: str,
    description: str,
    overwrite: bool,
) -> MinariDataset:
    """``episodes`` as the Minari dataset ``dataset_id`` (hdf5), replacing one that is there only where
    ``overwrite`` (and only once the new one is whole)."""
    if not episodes:
        raise DatasetError(f"There are no episodes to write as {dataset_id}.")
    references: dict = {}
    if ref_scores is not None:
        references = dict(ref_min_score=float(ref_scores[0]), ref_max_score=float(ref_scores[1]))
    with replacing_dataset(dataset_id, overwrite), warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"`(code_permalink|author|author_email)` is set to None")
        dataset_root().joinpath(dataset_id).parent.mkdir(parents=True, exist_ok=True)
        dataset = minari.create_dataset_from_buffers(
            dataset_id=dataset_id,
            buffer=[numbered(episode, index) for index, episode in enumerate(episodes)],
            env=env_spec,
            eval_env=env_spec,
            algorithm_name=algorithm_name,
            author="sb3_bcql",
            observation_space=observation_space,
            action_space=action_space,
            description=description,
            data_format="hdf5",
            **references,
        )
        if ref_source is not None:
            dataset.storage.update_metadata({REF_SOURCE_KEY: ref_source})
    return MinariDataset(dataset.storage.data_path)


def numbered(episode: EpisodeBuffer, index: int) -> EpisodeBuffer:
    """``episode`` with the id ``index``."""
    return EpisodeBuffer(
        id=index,
        observations=episode.observations,
        actions=episode.actions,
        rewards=episode.rewards,
        terminations=episode.terminations,
        truncations=episode.truncations,
    )
