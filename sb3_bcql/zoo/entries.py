"""How a zoo hyperparameter file names an offline task: an env id, optionally ``@`` a dataset.

rl_zoo3 keys the entries of ``<algo>.yml`` by env id. Offline, one env has many datasets, so an entry
key is ``<EnvId>`` (the env's default task) or ``<EnvId>@<task>`` (e.g. ``Hopper-v5@medium-replay``),
and every entry names its dataset with the ``dataset`` hyperparameter. ``--dataset`` on the command
line picks the entry: a task name (``medium-replay``) selects ``<EnvId>@<task>``; a full dataset id
selects the entry of that env whose ``dataset`` it is, or else the env's default entry with its
``dataset`` replaced.
"""

from __future__ import annotations

import copy
import pathlib
from typing import Any

from sb3_bcql.zoo.safe_config import BoundedSafeLoader, UnsafeConfigError, load_yaml

TASK_SEPARATOR = "@"


class ZooConfigError(ValueError):
    """A hyperparameter file, or a choice of entry in it, that cannot be used."""


def entry_key(env_id: str, task: str | None = None) -> str:
    """The key of the entry for ``env_id`` and ``task`` (``None``: the env's default entry)."""
    return env_id if task is None else f"{env_id}{TASK_SEPARATOR}{task}"


def split_key(key: str) -> tuple[str, str | None]:
    """``"Hopper-v5@medium-replay"`` → ``("Hopper-v5", "medium-replay")``; ``"Hopper-v5"`` → ``("Hopper-v5", None)``."""
    env_id, _, task = key.partition(TASK_SEPARATOR)
    return env_id, (task or None)


def load_table(path: str | pathlib.Path) -> dict[str, dict[str, Any]]:
    """Read a zoo hyperparameter YAML file: a mapping of entry key → hyperparameters.

    Keys starting with ``_`` hold YAML anchors shared by entries (templates) and are dropped. The file is read
    with YAML's safe loader, bounded (:class:`~sb3_bcql.zoo.safe_config.BoundedSafeLoader`: no alias bomb).
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise ZooConfigError(f"Hyperparameter file {path} does not exist (pass one with -conf / --conf-file).")
    with open(path, "rb") as file:
        try:
            table = load_yaml(file, BoundedSafeLoader)
        except UnsafeConfigError as error:
            raise ZooConfigError(f"{path} cannot be read as a hyperparameter file: {error}") from None
    if not isinstance(table, dict) or not all(isinstance(entry, dict) for entry in table.values()):
        raise ZooConfigError(f"{path} must map entry keys (e.g. 'Hopper-v5@medium') to hyperparameter mappings.")
    return {key: entry for key, entry in table.items() if not key.startswith("_")}


def select_entry(
    table: dict[str, dict[str, Any]], env_id: str, dataset: str | None = None, source: str = "the file"
) -> tuple[str, dict[str, Any]]:
    """Pick the entry for ``env_id`` and ``dataset`` (a task name, a dataset id, or ``None``).

    :return: the entry's key and a copy of its hyperparameters (``dataset`` replaced where asked)
    """
    same_env = [key for key in table if split_key(key)[0] == env_id]
    if not same_env:
        raise ZooConfigError(f"{source} has no entry for {env_id}; it has entries for: {', '.join(sorted(table))}.")
    tasks = ", ".join(split_key(key)[1] or "(default)" for key in same_env)
    if dataset is None or "/" not in dataset:  # the default entry, or a task name
        key = entry_key(env_id, dataset)
        if key not in table:
            raise ZooConfigError(
                f"{source} has no entry '{key}'. Entries for {env_id}: {tasks} (choose one with --dataset <task>), "
                "or pass a full dataset id (e.g. --dataset local/hopper/medium-v0) to use the default entry with it."
            )
        return key, copy.deepcopy(table[key])
    for key in same_env:  # a dataset id: the entry made for it, else the default entry with it
        if table[key].get("dataset") == dataset:
            return key, copy.deepcopy(table[key])
    if env_id not in table:
        raise ZooConfigError(
            f"{source} has no entry using {dataset} and no default entry '{env_id}' to reuse (entries: {tasks})."
        )
    entry = copy.deepcopy(table[env_id])
    entry["dataset"] = dataset
    return env_id, entry
