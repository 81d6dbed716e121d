"""Combining datasets into one (``python -m sb3_bcql.datasets combine A B --id NEW``).

D4RL's medium-expert level is its medium and expert episodes together, so the public Minari
``mujoco/<robot>/medium-v0`` and ``mujoco/<robot>/expert-v0`` make it without any local training.
(medium-replay needs the behaviour learner's replay buffer, which no public dataset holds: only the local
builder makes it.)
"""

from __future__ import annotations

import pathlib
import warnings
from collections.abc import Sequence

import minari
from minari import MinariDataset

from sb3_bcql.common.data import (
    DatasetError,
    DatasetLike,
    check_new_dataset_id,
    dataset_env_spec,
    dataset_root,
    replacing_dataset,
    resolve_dataset,
)
from sb3_bcql.common.reference_scores import check_reference_returns, reference_scores_and_source


def combine_datasets(
    datasets: Sequence[DatasetLike],
    new_id: str,
    *,
    ref_scores: tuple[float, float] | None = None,
    download: bool = False,
    overwrite: bool = False,
) -> MinariDataset:
    """All episodes of ``datasets``, in order, as a new dataset ``new_id`` (Minari's ``combine_datasets``).

    The new dataset carries the sources' reference scores (their own, or D4RL's for public Minari MuJoCo
    ids) when they agree, or ``ref_scores`` when given.

    :param datasets: two or more dataset ids, folders or ``MinariDataset`` objects, of the same env and spaces
    :param new_id: the new dataset's id, e.g. ``local/hopper/medium-expert-v0``
    :param ref_scores: ``(random return, expert return)`` of the new dataset (default: the sources')
    :param download: fetch source ids that are not on disk from the Minari hub (needs a network)
    :param overwrite: replace a dataset ``new_id`` that exists (otherwise it is an error)
    :raises DatasetError: fewer than two datasets, sources whose references differ (and no ``ref_scores``)
    """
    if len(datasets) < 2:
        raise DatasetError(f"Combining needs two or more datasets, got {len(datasets)}.")
    root = dataset_root()
    target = check_new_dataset_id(new_id)
    if ref_scores is not None:
        ref_scores = check_reference_returns(ref_scores, "`ref_scores` (--ref-min / --ref-max)")
    if target.exists() and not overwrite:
        raise FileExistsError(f"Dataset {new_id} already exists under {root}; pass overwrite=True to replace it.")
    sources = [resolve_dataset(dataset, download=download) for dataset in datasets]
    for source in sources:
        dataset_env_spec(source)  # a stored env other than the registry's is refused, not passed on
    folders = [pathlib.Path(source.storage.data_path).parent.resolve() for source in sources]
    if len(set(folders)) < len(folders):
        warnings.warn(
            "The same dataset is given more than once: its episodes are repeated in the combined dataset.",
            stacklevel=2,
        )
    if ref_scores is None:
        found = {reference_scores_and_source(source)[0] for source in sources}
        if len(found) > 1:
            raise DatasetError(
                f"The datasets' reference scores differ ({sorted(map(str, found))}): pass ref_scores=(random, "
                "expert) (on the command line --ref-min and --ref-max) for the combined dataset."
            )
        (ref_scores,) = found
    names = ", ".join(source.id for source in sources)
    with replacing_dataset(new_id, overwrite) as aside:
        if aside is not None:  # a source that is the dataset being replaced is read from where it now lies
            sources = [
                MinariDataset(aside / "data") if folder == target else source
                for folder, source in zip(folders, sources)
            ]
        target.parent.mkdir(parents=True, exist_ok=True)  # Minari makes only the last folder of the id
        combined = minari.combine_datasets(sources, new_id)
        metadata: dict = {"description": f"The episodes of {names}, combined by sb3_bcql."}
        if ref_scores is not None:
            metadata.update(ref_min_score=float(ref_scores[0]), ref_max_score=float(ref_scores[1]))
        combined.storage.update_metadata(metadata)
    return MinariDataset(combined.storage.data_path)
