"""MiniGrid datasets with Dict observations as datasets of their images (``python -m sb3_bcql.datasets image-only``).

Minari's public MiniGrid datasets (``minigrid/BabyAI-<task>/optimal-v0``, the BabyAI bot's episodes) record
MiniGrid's Dict observation: the egocentric 7x7 image, the direction and the mission text. The offline algorithms
take Box observations, so :func:`image_only_dataset` writes the same episodes with the image alone, and the env of
the new dataset is ``sb3_bcql/BabyAI-<task>-Image-v0`` (:mod:`sb3_bcql.envs`), whose observations are that image:
a policy trained on it is evaluated on the env the data came from. For a task whose mission changes from episode to
episode the image does not say which goal is asked, and the conversion warns of it.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
from minari import MinariDataset
from minari.data_collector import EpisodeBuffer

from sb3_bcql.common.data import DatasetError, DatasetLike, resolve_dataset
from sb3_bcql.common.reference_scores import check_reference_returns, reference_scores_and_source
from sb3_bcql.datasets.writing import check_target, write_episodes
from sb3_bcql.envs import MINIGRID_PREFIXES, register_image_env

#: the shape of MiniGrid's egocentric view, the observation of the image envs
VIEW_SHAPE = (7, 7, 3)


def image_only_dataset(
    source: DatasetLike,
    new_id: str,
    *,
    ref_scores: tuple[float, float] | None = None,
    download: bool = False,
    overwrite: bool = False,
) -> MinariDataset:
    """The episodes of the MiniGrid dataset ``source`` with their image observations alone, as ``new_id``.

    :param source: a dataset with MiniGrid's Dict observations (an ``image`` of MiniGrid's 7x7 egocentric view)
        recorded on a MiniGrid or BabyAI env, e.g. ``minigrid/BabyAI-GoToRedBall/optimal-v0``
    :param new_id: the new dataset's id, e.g. ``local/babyai-gotoredball/optimal-image-v0``
    :param ref_scores: ``(random return, expert return)`` of the new dataset (default: the source's, where it has
        them)
    :param download: fetch ``source`` from the Minari hub where it is not on disk (needs a network)
    :param overwrite: replace a dataset ``new_id`` that exists
    :raises DatasetError: a source of other observations or env, before anything is written
    """
    check_target(new_id, overwrite)
    if ref_scores is not None:
        ref_scores = check_reference_returns(ref_scores, "`ref_scores` (--ref-min / --ref-max)")
    dataset = resolve_dataset(source, download=download)
    space = dataset.observation_space
    image = space.spaces.get("image") if isinstance(space, gym.spaces.Dict) else None
    if not isinstance(image, gym.spaces.Box) or image.shape != VIEW_SHAPE:
        raise DatasetError(
            f"Dataset '{dataset.id}' has the observation space {space}; image-only takes MiniGrid's Dict "
            f"observations with an 'image' of its {VIEW_SHAPE} egocentric view (a fully observed grid, as in the "
            "'optimal-fullobs' datasets, is another observation than the image envs')."
        )
    spec = dataset.env_spec
    if spec is None or not spec.id.startswith(MINIGRID_PREFIXES):
        raise DatasetError(
            f"Dataset '{dataset.id}' records the env {spec.id if spec else None!r}; image-only converts datasets of "
            "MiniGrid's MiniGrid-* and BabyAI-* envs, whose image envs it registers."
        )
    env_id = register_image_env(spec.id)
    episodes: list[EpisodeBuffer] = []
    missions: set[str] = set()
    for episode in dataset.iterate_episodes():
        observations = episode.observations
        missions.update(str(text) for text in observations.get("mission", ()))
        episodes.append(
            EpisodeBuffer(
                id=episode.id,
                observations=np.asarray(observations["image"], dtype=image.dtype),
                actions=np.asarray(episode.actions),
                rewards=np.asarray(episode.rewards, dtype=np.float64),
                terminations=np.asarray(episode.terminations, dtype=bool),
                truncations=np.asarray(episode.truncations, dtype=bool),
            )
        )
    if len(missions) > 1:
        warnings.warn(
            f"Dataset '{dataset.id}' asks {len(missions)} different missions (e.g. {sorted(missions)[:2]}): the "
            "image alone does not say which, so a policy trained on the images cannot tell those goals apart.",
            stacklevel=2,
        )
    source_refs, how = reference_scores_and_source(dataset)
    references = ref_scores if ref_scores is not None else source_refs
    return write_episodes(
        new_id,
        episodes,
        env_spec=gym.spec(env_id),
        observation_space=image,
        action_space=dataset.action_space,
        ref_scores=references,
        ref_source="given" if ref_scores is not None else how,
        algorithm_name=str(dataset.storage.metadata.get("algorithm_name", "unknown")),
        description=f"The episodes of {dataset.id} with their image observations alone (env {env_id}).",
        overwrite=overwrite,
    )
