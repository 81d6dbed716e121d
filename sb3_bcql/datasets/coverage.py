"""A dataset with a hole in its coverage: the steps whose state lies beyond a percentile of one coordinate removed.

Offline RL's question is what a policy does at states its data never showed. Cutting a region out of a dataset
makes such states on purpose, at a known place, so that an evaluation started there measures it (see the
``coverage`` experiment of :mod:`sb3_bcql.reproduce`).
"""

from __future__ import annotations

import minari
import numpy as np
from minari import MinariDataset
from minari.data_collector import EpisodeBuffer

from sb3_bcql.common.data import (
    DatasetError,
    DatasetLike,
    check_new_dataset_id,
    dataset_env_spec,
    replacing_dataset,
    resolve_dataset,
)
from sb3_bcql.common.reference_scores import reference_scores_and_source
from sb3_bcql.common.validation import check_choice, check_integer, check_number


def coverage_threshold(dataset: DatasetLike, dimension: int, percentile: float) -> float:
    """The ``percentile``-th percentile of observation coordinate ``dimension`` over the dataset's states (every
    observation but each episode's last)."""
    source = resolve_dataset(dataset)
    values = np.concatenate([episode.observations[:-1, dimension] for episode in source.iterate_episodes()])
    return float(np.percentile(values, percentile))


#: which end of a coordinate's range :func:`cut_coverage_hole` removes
SIDES = ("above", "below")


def cut_coverage_hole(
    dataset: DatasetLike,
    new_id: str,
    dimension: int,
    percentile: float,
    side: str = "above",
    *,
    overwrite: bool = False,
) -> MinariDataset:
    """The steps of ``dataset`` whose state has observation coordinate ``dimension`` at most its ``percentile``-th
    percentile (``side="above"``: the hole above it), or at least its ``(100 - percentile)``-th (``side="below"``:
    the hole below it), as a new dataset ``new_id``: ``percentile`` percent of the states kept.

    A removed step splits its episode: each run of kept steps becomes an episode of its own, ending where the
    original one ended (terminated or truncated as it was), or truncated just before a removed step. The truncated
    piece keeps its last true next observation (inside the hole): a truncated step bootstraps from it, as in any
    dataset. The new dataset keeps the source's env, reference scores and spaces; its description gives the cut.

    :param dataset: the source (an id, a folder or a ``MinariDataset``)
    :param new_id: the id of the new dataset, e.g. ``local/invertedpendulum/medium-hole-v0``
    :param dimension: the observation coordinate cut
    :param percentile: the share of the states kept, in percent (0-100)
    :param side: ``"above"`` (remove the largest values of the coordinate) or ``"below"`` (the smallest)
    :param overwrite: replace a dataset ``new_id`` that exists
    :raises DatasetError: a coordinate the observations do not have, or a cut that removes every step
    """
    source = resolve_dataset(dataset)
    check_new_dataset_id(new_id)
    check_integer("dimension", dimension, low=0)
    check_number("percentile", percentile, low=0.0, high=100.0)
    check_choice("side", side, SIDES)
    env_spec = dataset_env_spec(source)
    if env_spec is None:
        raise DatasetError(f"{source.id} records no env: a dataset with a hole keeps its source's env.")
    shape = source.observation_space.shape
    if shape is None or len(shape) != 1 or dimension >= shape[0]:
        raise DatasetError(
            f"The observations of {source.id} have shape {shape}: there is no coordinate {dimension} to cut."
        )
    above = side == "above"
    threshold = coverage_threshold(source, dimension, percentile if above else 100.0 - percentile)
    pieces: list[EpisodeBuffer] = []
    for episode in source.iterate_episodes():
        values = episode.observations[:-1, dimension]
        keep = values <= threshold if above else values >= threshold
        start = None
        for t in range(len(keep) + 1):
            if t < len(keep) and keep[t]:
                start = t if start is None else start
                continue
            if start is not None:
                last = t == len(keep)  # the run reaches the end of the original episode
                terminations = np.zeros(t - start, dtype=bool)
                truncations = np.zeros(t - start, dtype=bool)
                terminations[-1] = bool(episode.terminations[t - 1]) and last
                truncations[-1] = not terminations[-1]
                pieces.append(
                    EpisodeBuffer(
                        id=len(pieces),
                        observations=episode.observations[start : t + 1],
                        actions=episode.actions[start:t],
                        rewards=episode.rewards[start:t],
                        terminations=terminations,
                        truncations=truncations,
                    )
                )
                start = None
    if not pieces:
        raise DatasetError(f"Keeping {percentile:g}% of coordinate {dimension} ({side} cut) removes every step.")
    references, _ = reference_scores_and_source(source)
    scores = {} if references is None else {"ref_min_score": references[0], "ref_max_score": references[1]}
    kept = sum(len(piece.actions) for piece in pieces)
    with replacing_dataset(new_id, overwrite):
        return minari.create_dataset_from_buffers(
            dataset_id=new_id,
            buffer=pieces,
            env=env_spec,
            eval_env=env_spec,
            algorithm_name=f"{source.id}, coverage hole",
            description=(
                f"The steps of {source.id} whose observation coordinate {dimension} is at "
                f"{'most' if above else 'least'} {threshold:.6g} (the states {side} it removed): {kept} of "
                f"{source.total_steps} steps, in {len(pieces)} episodes (cut by sb3_bcql)."
            ),
            data_format="hdf5",
            **scores,
        )
