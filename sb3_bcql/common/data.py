"""Minari datasets → flat float32 transition arrays, with validation.

An episode of ``T`` steps has ``T + 1`` observations and ``T`` actions, rewards,
terminations and truncations (Minari 0.5). We keep every observation once, in episode
order, and remember for each step ``i`` the row of its observation: the next observation
is the row after it. This halves the memory of storing ``next_observations`` separately
and makes episode boundaries impossible to get wrong (the last step of an episode points
to its own final observation, never to the first observation of the next episode).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pathlib
import re
import shutil
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Union

import gymnasium as gym
import minari
import numpy as np
from gymnasium import spaces
from minari import MinariDataset

DatasetLike = Union[str, os.PathLike, MinariDataset]  # noqa: UP007 - a runtime alias

BUILD_HINT = (
    "Build it locally with `python -m sb3_bcql.datasets build --env <EnvId> --levels <level>` "
    "(see the README), or pass `download=True` to fetch it from the Minari hub where a network exists."
)


class DatasetError(ValueError):
    """A dataset that cannot be used for offline training, with the reason and the fix."""


@dataclass
class TransitionArrays:
    """Flat transitions of a dataset, all episodes concatenated.

    :param observations: every observation of every episode, ``(n_steps + n_episodes, *obs_shape)``, float32
    :param obs_index: row in ``observations`` of the observation of each step, ``(n_steps,)``, int32
        (int64 beyond 2**31 rows);
        the next observation of step ``i`` is ``observations[obs_index[i] + 1]``
    :param actions: ``(n_steps, *action_shape)``, float32, in the dataset's (unscaled) action units; a Discrete
        space's actions are ``(n_steps,)``, the action indices as float32 (exact up to 2**24 actions)
    :param rewards: ``(n_steps,)``, float32
    :param terminations: ``(n_steps,)``, float32 (1.0 where the episode ended in a terminal state)
    :param truncations: ``(n_steps,)``, float32 (1.0 where the episode was cut by a time limit)
    :param episode_starts: index of the first step of each episode, ``(n_episodes,)``
    """

    observations: np.ndarray
    obs_index: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    episode_starts: np.ndarray

    @property
    def n_steps(self) -> int:
        return len(self.actions)

    @property
    def next_observations(self) -> np.ndarray:
        """The next observation of every step (a copy: use only on small data)."""
        return self.observations[self.obs_index + 1]

    @property
    def episode_returns(self) -> np.ndarray:
        """The undiscounted return of each episode, ``(n_episodes,)``, float64."""
        return np.add.reduceat(self.rewards.astype(np.float64), self.episode_starts)

    def discounted_episode_returns(self, gamma: float) -> np.ndarray:
        """The discounted return of each episode from its first step, ``(n_episodes,)``, float64."""
        steps = np.arange(self.n_steps) - np.repeat(self.episode_starts, self.episode_lengths)
        return np.add.reduceat(self.rewards.astype(np.float64) * gamma**steps, self.episode_starts)

    @property
    def episode_lengths(self) -> np.ndarray:
        """The number of steps of each episode, ``(n_episodes,)``."""
        return np.diff(np.append(self.episode_starts, self.n_steps))

    @property
    def step_observations(self) -> np.ndarray:
        """The observation of every step (a copy: use only on small data)."""
        return self.observations[self.obs_index]


def dataset_root() -> pathlib.Path:
    """The folder Minari reads local datasets from (``MINARI_DATASETS_PATH`` or ``~/.minari/datasets``)."""
    return pathlib.Path(minari.storage.get_dataset_path())


#: the ids this package writes datasets under: Minari's ``namespace/name-v<version>``, each part made of
#: letters, digits, ``_`` and ``-`` (Minari's own characters: no ``.``, so no part can be ``..``)
NEW_DATASET_ID = re.compile(r"^(?:[-\w]+/)*[-\w]+-v\d+\Z")


def check_new_dataset_id(dataset_id: Any) -> pathlib.Path:
    """The folder a new dataset ``dataset_id`` will be written to, under :func:`dataset_root`.

    Checked before anything is written (or, with ``overwrite``, removed): an id with other characters, or
    one whose folder would leave the dataset root, is refused.

    :raises DatasetError: the id is not ``namespace/name-v<version>`` or leaves the dataset root
    """
    if not isinstance(dataset_id, str) or not NEW_DATASET_ID.match(dataset_id):
        raise DatasetError(
            f"{dataset_id!r} is not a dataset id this package can write: ids are `namespace/name-v<version>` "
            "(e.g. local/hopper/medium-v0), each part made of letters, digits, '_' and '-'."
        )
    root = dataset_root().resolve()
    folder = (root / dataset_id).resolve()
    if root not in folder.parents:
        raise DatasetError(f"The dataset id {dataset_id!r} leads out of the dataset root {root}.")
    return folder


#: the hidden folder under the dataset root where a dataset being replaced waits until its successor is whole
#: (Minari skips hidden folders)
REPLACED_DATASETS = ".sb3_bcql_replaced"


def _host() -> str:
    import socket

    return re.sub(r"[^-\w]", "-", socket.gethostname()) or "host"


def _aside_name(dataset_id: str) -> str:
    """The name under :data:`REPLACED_DATASETS` of ``dataset_id`` set aside by this process, on this host."""
    return f"{dataset_id.replace('/', '__')}.{_host()}.{os.getpid()}.{time.time_ns()}"


def _process_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except (PermissionError, OverflowError, ValueError):
        return False
    return False


def orphaned_replacements(dataset_id: str) -> list[pathlib.Path]:
    """The datasets of ``dataset_id`` that a replacement set aside and never restored or deleted: the process that
    moved them there (on this host) is gone, killed before it could (``SIGKILL``, a power cut). Sets aside by
    other hosts, or by processes still running, are not listed."""
    folder = dataset_root() / REPLACED_DATASETS
    prefix = f"{dataset_id.replace('/', '__')}.{_host()}."
    if not folder.is_dir():
        return []
    found = []
    for path in sorted(folder.iterdir()):
        pid_text = path.name[len(prefix) :].split(".")[0] if path.name.startswith(prefix) else ""
        if pid_text.isdigit() and _process_gone(int(pid_text)):
            found.append(path)
    return found


def check_no_orphan(dataset_id: str) -> None:
    """Refuse to go on with ``dataset_id`` while a dataset a killed replacement set aside waits unrestored.

    :raises DatasetError: naming where the set-aside dataset lies and how to restore or discard it
    """
    orphans = orphaned_replacements(dataset_id)
    if orphans:
        target = dataset_root() / dataset_id
        raise DatasetError(
            f"A replacement of dataset {dataset_id} was killed before it finished: the dataset it replaced lies at "
            f"{orphans[0]}, and {target} may hold a half-written one. To restore the old dataset, remove {target} "
            f"and move {orphans[0]} to {target}; to keep the new one, delete {orphans[0]}."
        )


@contextlib.contextmanager
def _termination_as_exit() -> Iterator[None]:
    """Within the block, ``SIGTERM`` (what ``kill``, ``timeout`` and batch schedulers send) raises ``SystemExit``,
    so that the block's clean-up runs; where a handler of the user's is installed, or off the main thread, it is
    left alone."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) not in (
        signal.SIG_DFL,
        None,
    ):
        yield
        return

    def terminate(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextlib.contextmanager
def replacing_dataset(dataset_id: str, overwrite: bool) -> Iterator[pathlib.Path | None]:
    """Write the dataset ``dataset_id`` inside the ``with`` block without ever losing the one it replaces.

    A dataset already at that id is moved aside (under :data:`REPLACED_DATASETS`) before the block, and the
    block receives the folder where it now lies, so that it can still be read (a dataset combined into
    itself); it is deleted when the block succeeds, and moved back, over whatever the block half wrote, when
    the block raises, is interrupted or gets ``SIGTERM``. Yields ``None`` where no dataset is there. A process
    killed outright (``SIGKILL``) leaves the old dataset aside: the next replacement of, or read by id of, that
    id says where it lies (:func:`check_no_orphan`).

    :raises FileExistsError: a dataset is there and ``overwrite`` is false (nothing is touched)
    :raises DatasetError: an earlier replacement of the id was killed and left its dataset aside
    """
    target = check_new_dataset_id(dataset_id)
    check_no_orphan(dataset_id)
    if not target.exists():
        try:
            with _termination_as_exit():
                yield None
        except BaseException:
            shutil.rmtree(target, ignore_errors=True)
            raise
        return
    if not overwrite:
        raise FileExistsError(f"Dataset {dataset_id} already exists under {dataset_root()}; pass overwrite=True.")
    aside = dataset_root() / REPLACED_DATASETS / _aside_name(dataset_id)
    aside.parent.mkdir(parents=True, exist_ok=True)
    with _termination_as_exit():
        target.rename(aside)
        try:
            yield aside
        except BaseException:
            shutil.rmtree(target, ignore_errors=True)
            aside.rename(target)
            raise
        # renamed first: a deletion cut off midway leaves no folder that looks like an orphan
        deleting = aside.with_name(f"deleting.{aside.name}")
        aside.rename(deleting)
    shutil.rmtree(deleting, ignore_errors=True)


#: the folder of the dataset root that holds the lock files of :func:`dataset_lock`
DATASET_LOCKS = ".sb3_bcql_locks"


@contextlib.contextmanager
def dataset_lock(dataset_id: str) -> Iterator[None]:
    """Hold the lock of ``dataset_id`` for the ``with`` block: one process at a time, on this machine or on
    others sharing the dataset root (``flock``; over NFS, where the server supports it), so that jobs that
    find a dataset missing at once build it once, and the others wait for it and then use it.

    Not re-entrant: a process that holds the lock of an id must not ask for it again.
    """
    path = dataset_root() / DATASET_LOCKS / f"{dataset_id.replace('/', '__')}.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # Windows: no flock; the builder's own checks remain
        yield
        return
    with open(path, "a") as file:
        fcntl.flock(file, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(file, fcntl.LOCK_UN)


def resolve_dataset(dataset: DatasetLike, download: bool = False) -> MinariDataset:
    """Open a dataset given as a Minari id, a path to a dataset folder, or a ``MinariDataset``.

    :param dataset: ``"namespace/env/level-v0"`` looked up under ``MINARI_DATASETS_PATH``,
        a folder holding a Minari dataset (the dataset folder or its ``data/`` folder),
        or an opened ``MinariDataset``
    :param download: fetch a missing id from the Minari hub (needs a network)
    """
    if isinstance(dataset, MinariDataset):
        return dataset
    if not isinstance(dataset, (str, os.PathLike)):
        raise DatasetError(
            f"`dataset` must be a Minari dataset id, a path to a dataset folder or a MinariDataset, "
            f"not {type(dataset).__name__}."
        )
    path = pathlib.Path(dataset)
    if path.is_dir():
        data_path = path / "data" if (path / "data").is_dir() else path
        if not (data_path / "metadata.json").exists():
            raise DatasetError(f"{path} is a folder but holds no Minari dataset (no metadata.json in {data_path}).")
        return _open_checked(data_path)
    dataset_id = str(dataset)
    local = dataset_root() / dataset_id / "data"
    if NEW_DATASET_ID.match(dataset_id):
        check_no_orphan(dataset_id)
    if local.is_dir():
        return _open_checked(local)
    if download:
        return minari.load_dataset(dataset_id, download=True)
    raise DatasetError(
        f"Dataset '{dataset_id}' was not found under the Minari dataset root {dataset_root()}. {BUILD_HINT}"
    )


def _open_checked(data_path: pathlib.Path) -> MinariDataset:
    """``MinariDataset(data_path)``, once its metadata's counts are checked (:func:`check_metadata_counts`):
    Minari allocates an index per recorded episode before anything reads them."""
    import json

    try:
        metadata = json.loads((data_path / "metadata.json").read_text())
    except (OSError, ValueError) as error:
        raise DatasetError(f"The metadata of the dataset at {data_path} cannot be read as JSON ({error}).") from None
    if not isinstance(metadata, dict):
        raise DatasetError(f"The metadata of the dataset at {data_path} is not a JSON object: the dataset is broken.")
    check_metadata_counts(metadata, data_path)
    try:
        return MinariDataset(data_path)
    except (AssertionError, KeyError, ValueError, TypeError) as error:
        raise DatasetError(
            f"The dataset at {data_path} cannot be opened by Minari ({type(error).__name__}: {error})."
        ) from None


def _count(metadata: dict, field: str, data_path: pathlib.Path) -> int:
    value = metadata.get(field)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise DatasetError(
            f"The metadata field `{field}` of the dataset at {data_path} is {value!r}, not a count (an integer "
            ">= 0): the dataset is broken; rebuild it."
        )
    return value


def check_metadata_counts(metadata: dict, data_path: pathlib.Path) -> None:
    """Refuse metadata whose ``total_episodes`` or ``total_steps`` is not a count, or disagrees with the episodes
    the storage holds (for HDF5 storage: its episode groups, and the steps each records), before any array is
    allocated from them.

    :raises DatasetError: naming the field, what it says and what the storage holds
    """
    total_episodes = _count(metadata, "total_episodes", data_path)
    total_steps = _count(metadata, "total_steps", data_path)
    main_file = data_path / "main_data.hdf5"
    if not main_file.is_file():
        return  # another storage (Arrow): its episodes are counted as they are read
    import h5py

    try:
        with h5py.File(main_file, "r") as file:
            episodes = [name for name in file if name.startswith("episode_")]
            steps = [file[name].attrs.get("total_steps") for name in episodes]
    except OSError as error:
        raise DatasetError(f"The dataset file {main_file} cannot be read as HDF5 ({error}): rebuild it.") from None
    if len(episodes) != total_episodes:
        raise DatasetError(
            f"The metadata field `total_episodes` of the dataset at {data_path} says {total_episodes}, but its "
            f"storage holds {len(episodes)} episodes: the dataset is broken; rebuild it."
        )
    if all(isinstance(count, (int, np.integer)) for count in steps) and sum(map(int, steps)) != total_steps:
        raise DatasetError(
            f"The metadata field `total_steps` of the dataset at {data_path} says {total_steps}, but its "
            f"episodes record {sum(map(int, steps))} steps: the dataset is broken; rebuild it."
        )


#: the longest episode limit a dataset may record for its evaluation env (an evaluation episode runs to it)
MAX_EPISODE_STEPS = 10**6


#: functions that register an env id on demand, each given the id a dataset records (and registering it only where
#: it is one of theirs), before the id is looked up: the package's MiniGrid image envs add theirs
#: (:func:`sb3_bcql.envs.register_named_image_env`), for tasks beyond those registered at import
ENV_REGISTRARS: list[Callable[[str], None]] = []


def dataset_env_spec(dataset: MinariDataset) -> gym.envs.registration.EnvSpec | None:
    """The dataset's evaluation env spec (or collection env spec), if it recorded one, checked against the
    registry: a dataset is data, so its env is made from the registered id, never from what it stores.

    :raises DatasetError: the recorded id is not registered, or the stored spec differs from the registered one
        in its entry point, its keyword arguments or its extra wrappers (each can name code to run)
    """
    spec = dataset._eval_env_spec or dataset.env_spec
    if spec is None:
        return None
    for register in ENV_REGISTRARS:  # an env registered when a dataset first names it
        register(spec.id)
    try:
        registered = gym.spec(spec.id)
    except gym.error.Error:
        raise DatasetError(
            f"Dataset '{dataset.id}' records the env '{spec.id}', which is not registered: import the package "
            "that registers it before using the dataset, or pass `env=` yourself."
        ) from None
    differences = []
    if _plain(spec.entry_point) != _plain(registered.entry_point):
        differences.append(f"entry point {spec.entry_point!r} (registered: {registered.entry_point!r})")
    if _plain(spec.kwargs) != _plain(registered.kwargs):
        keys = sorted(set(spec.kwargs) ^ set(registered.kwargs) | _changed_keys(spec.kwargs, registered.kwargs))
        differences.append(f"keyword arguments {', '.join(map(str, keys))}")
    wrappers = [_plain(w.entry_point) for w in spec.additional_wrappers or ()]
    if wrappers != [_plain(w.entry_point) for w in registered.additional_wrappers or ()]:
        differences.append(f"extra wrappers {wrappers}")
    if differences:
        raise DatasetError(
            f"Dataset '{dataset.id}' records the env '{spec.id}' with another {'; '.join(differences)}. The env of "
            "a dataset is made from the registered id only, since a stored entry point or wrapper could run any "
            f"code: pass the env yourself (`env=gym.make('{spec.id}', ...)`, or `env_kwargs` to OfflineEnv), or "
            "rebuild the dataset."
        )
    limit = spec.max_episode_steps
    if limit is not None and (
        isinstance(limit, bool) or not isinstance(limit, int) or not 1 <= limit <= MAX_EPISODE_STEPS
    ):
        raise DatasetError(
            f"Dataset '{dataset.id}' records `max_episode_steps` = {limit!r} for its env '{spec.id}': an episode "
            f"limit must be an integer from 1 to {MAX_EPISODE_STEPS:,} (or none). Rebuild the dataset, or pass the "
            "env yourself."
        )
    _check_recorded_spaces(dataset, spec)
    return spec


def _check_recorded_spaces(dataset: MinariDataset, spec: gym.envs.registration.EnvSpec) -> None:
    """Refuse a dataset whose spaces differ from those of the env it records (made once from the registered id;
    remembered on the dataset): a policy trained on its spaces would act in other units, or fail, in that env."""
    if getattr(dataset, "_sb3_bcql_checked_spec", None) == spec.id:
        return
    if not isinstance(dataset.observation_space, spaces.Box):  # refused by check_spaces, with what to do about it
        return
    try:
        env = gym.make(spec.id)
    except Exception as error:  # an env that cannot be made here (a missing extra, a broken install)
        raise DatasetError(
            f"Dataset '{dataset.id}' records the env '{spec.id}', which cannot be made here "
            f"({type(error).__name__}: {error}): install what it needs, or pass `env=` yourself."
        ) from None
    try:
        for name in ("observation", "action"):
            mine, theirs = getattr(dataset, f"{name}_space"), getattr(env, f"{name}_space")
            differs = box_mismatch(mine, theirs) if isinstance(mine, spaces.Box | spaces.Discrete) else None
            differs = differs or (mine != theirs and "space")
            if differs:
                raise DatasetError(
                    f"The {name} space of dataset '{dataset.id}' is {mine}, but the env it records, '{spec.id}', has "
                    f"{theirs} (their {differs} differ): a policy trained on this data would act in the wrong units "
                    "there. Rebuild the dataset on that env, or record the env it was collected on."
                )
    finally:
        env.close()
    dataset._sb3_bcql_checked_spec = spec.id  # a mark of ours on Minari's object


def _plain(value: Any) -> Any:
    """``value`` as JSON gives it back (tuples as lists, callables as text), for comparing specs."""
    import json

    return json.loads(json.dumps(value, default=repr))


def _changed_keys(mine: dict, theirs: dict) -> set:
    return {key for key in set(mine) & set(theirs) if _plain(mine[key]) != _plain(theirs[key])}


def dataset_env_id(dataset: MinariDataset) -> str | None:
    """The id of the dataset's evaluation env (or collection env), if it recorded one (see
    :func:`dataset_env_spec`, which checks it)."""
    spec = dataset_env_spec(dataset)
    return None if spec is None else spec.id


def make_dataset_env(dataset: MinariDataset, **env_kwargs: Any) -> gym.Env:
    """The dataset's evaluation env, made from its registered id (with the episode limit it records).

    :raises DatasetError: the dataset records no env, or one that differs from the registry's (:func:`dataset_env_spec`)
    """
    spec = dataset_env_spec(dataset)
    if spec is None:
        raise DatasetError(f"Dataset '{dataset.id}' records no env: pass `env=` yourself.")
    return gym.make(spec.id, max_episode_steps=spec.max_episode_steps, **env_kwargs)


def box_mismatch(mine: gym.Space, theirs: gym.Space) -> str | None:
    """How the space ``theirs`` differs from ``mine``: ``"shape"`` (also where it is of another kind), ``"bounds"``
    (of a Box, compared with ``np.allclose``), ``"number of actions"`` (of a Discrete), or ``None`` where they
    match."""
    if isinstance(mine, spaces.Discrete):
        if not isinstance(theirs, spaces.Discrete):
            return "shape"
        return None if (mine.n, mine.start) == (theirs.n, theirs.start) else "number of actions"
    if not isinstance(theirs, spaces.Box) or mine.shape != theirs.shape:
        return "shape"
    assert isinstance(mine, spaces.Box)
    if not (np.allclose(mine.low, theirs.low) and np.allclose(mine.high, theirs.high)):
        return "bounds"
    return None


def mismatched_space(
    observation_space: spaces.Box, action_space: gym.Space, other: Any
) -> tuple[str, gym.Space, gym.Space] | None:
    """The first of ``other``'s observation and action spaces that differs from these (:func:`box_mismatch`), as
    ``(name, ours, theirs)``, or ``None`` where both match. ``other``: an env, a VecEnv or a policy."""
    for name, ours in (("observation", observation_space), ("action", action_space)):
        theirs = getattr(other, f"{name}_space")
        if box_mismatch(ours, theirs) is not None:
            return name, ours, theirs
    return None


def refuse_mismatched_space(observation_space: spaces.Box, action_space: gym.Space, other: Any, message: str) -> None:
    """Raise :class:`DatasetError` with ``message`` (its ``{space}``, ``{ours}`` and ``{theirs}`` filled in) where one
    of ``other``'s spaces differs from these (:func:`mismatched_space`)."""
    mismatch = mismatched_space(observation_space, action_space, other)
    if mismatch is not None:
        space, ours, theirs = mismatch
        named = {"{space}": space, "{ours}": str(ours), "{theirs}": str(theirs)}
        for field, value in named.items():  # not str.format: the message may hold an id with braces
            message = message.replace(field, value)
        raise DatasetError(message)


def check_spaces(dataset: MinariDataset, observation_space: gym.Space, action_space: gym.Space) -> None:
    """Refuse a dataset whose spaces the models cannot use (Box observations; Box or Discrete actions, a Discrete
    counted from 0), or that differ from the env's."""
    if not isinstance(dataset.observation_space, spaces.Box):
        raise DatasetError(
            f"Dataset '{dataset.id}' has a {type(dataset.observation_space).__name__} observation space; only Box "
            "observation spaces are supported (flatten Dict observations, e.g. with gymnasium's FlattenObservation, "
            "when the data is recorded; a MiniGrid dataset's images: python -m sb3_bcql.datasets image-only "
            f"{dataset.id} --id NEW_ID)."
        )
    if not isinstance(dataset.action_space, spaces.Box | spaces.Discrete):
        raise DatasetError(
            f"Dataset '{dataset.id}' has a {type(dataset.action_space).__name__} action space; only Box (continuous) "
            "and Discrete action spaces are supported."
        )
    if isinstance(dataset.action_space, spaces.Discrete) and dataset.action_space.start != 0:
        raise DatasetError(
            f"Dataset '{dataset.id}' has the action space {dataset.action_space}, whose actions start at "
            f"{dataset.action_space.start}: SB3's discrete policies act with 0 to n - 1. Record the data on an env "
            "whose Discrete space starts at 0."
        )
    for name, mine, theirs in (
        ("observation", dataset.observation_space, observation_space),
        ("action", dataset.action_space, action_space),
    ):
        mismatch = box_mismatch(mine, theirs)
        if mismatch == "shape":
            raise DatasetError(
                f"The {name} space of dataset '{dataset.id}' is {mine}, but the env's is {theirs}: "
                f"their shapes differ. Use the env the dataset was recorded on "
                f"({dataset_env_id(dataset) or 'unknown'}) or pass env=None to take it from the dataset."
            )
        if mismatch is not None:
            raise DatasetError(
                f"The {name} space of dataset '{dataset.id}' ({mine}) differs from the env's ({theirs}) in its "
                f"{mismatch}. Use the env the dataset was recorded on ({dataset_env_id(dataset) or 'unknown'})."
            )


#: how far outside its bounds a dataset action may lie and still count as on the bound (float rounding of
#: actions recorded at the bound), relative to the width of the bounds (at least 1)
ACTION_BOUND_TOLERANCE = 1e-5


def check_discrete_actions(transitions: TransitionArrays, action_space: spaces.Discrete, dataset_id: str) -> None:
    """Refuse a dataset whose actions are not the indices ``0`` to ``n - 1`` of ``action_space`` (a Q-network has one
    output per index: any other value would index past it, or be rounded to a neighbour).

    :raises DatasetError: naming how many actions are off, the first and the space
    """
    actions = transitions.actions.reshape(-1)
    bad = np.flatnonzero((actions != np.round(actions)) | (actions < 0) | (actions >= action_space.n))
    if bad.size:
        raise DatasetError(
            f"{bad.size} of the {transitions.n_steps} actions of dataset '{dataset_id}' are not indices of its action "
            f"space {action_space} (the first, at step {int(bad[0])}: {float(actions[bad[0]]):g}); each must be an "
            f"integer from 0 to {action_space.n - 1}. Check that the data was recorded on this env."
        )


def check_action_bounds(
    transitions: TransitionArrays, action_space: spaces.Box, dataset_id: str, clip: bool = False
) -> int:
    """Refuse a dataset whose actions lie outside ``action_space``'s bounds; with ``clip``, warn instead.

    Training would clip such actions into the bounds (the policy's actions are squashed into them), so the
    model would learn from pairs that are not the data: a dataset recorded in other units, or with a
    different action space, would train silently wrong. Actions within :data:`ACTION_BOUND_TOLERANCE` of a
    bound count as on it.

    :return: the number of actions outside the bounds (clipped later, when the buffer scales them)
    :raises DatasetError: some action is outside the bounds and ``clip`` is false
    """
    low = action_space.low.astype(np.float64)
    high = action_space.high.astype(np.float64)
    tolerance = ACTION_BOUND_TOLERANCE * np.maximum(1.0, high - low)
    actions = transitions.actions.reshape(transitions.n_steps, -1)
    excess = np.maximum(actions - (high + tolerance).ravel(), (low - tolerance).ravel() - actions)
    outside = excess > 0
    rows = int(outside.any(axis=1).sum())
    if rows == 0:
        return 0
    worst = np.unravel_index(int(np.argmax(np.where(outside, excess, -np.inf))), actions.shape)
    value, dim = float(actions[worst]), int(worst[1])
    what = (
        f"{rows} of the {transitions.n_steps} actions of dataset '{dataset_id}' lie outside the action space's "
        f"bounds (the farthest: {value:.6g} in dimension {dim}, whose bounds are "
        f"[{low.ravel()[dim]:.6g}, {high.ravel()[dim]:.6g}])"
    )
    if not clip:
        raise DatasetError(
            f"{what}. Training would clip them into the bounds: it would learn from actions that are not the "
            "data's. Check that the dataset's actions are in the env's units, or pass `clip_actions=True` to "
            "clip them."
        )
    warnings.warn(f"{what}; they are clipped into the bounds (clip_actions=True).", stacklevel=3)
    return rows


#: the largest magnitude the float32 buffers hold: a larger float64 value would become inf there
FLOAT32_MAX = float(np.finfo(np.float32).max)


def _check_finite(name: str, values: np.ndarray, episode_id: int, dataset_id: str) -> None:
    flat = values.reshape(len(values), -1)
    ok = np.isfinite(flat)
    if np.issubdtype(flat.dtype, np.floating) and flat.dtype.itemsize > 4:
        ok &= np.abs(flat) <= FLOAT32_MAX
    if not np.all(ok):
        bad = int(np.argwhere(~ok)[0, 0])
        raise DatasetError(
            f"Dataset '{dataset_id}' has a non-finite value (NaN or inf, or beyond float32's range of "
            f"{FLOAT32_MAX:.3g}, which the buffer stores) in `{name}` of episode {episode_id} at step {bad}. "
            "Clean or drop that episode (e.g. MinariDataset.filter_episodes) before training."
        )


def _check_flags(name: str, flags: np.ndarray, episode_id: int, dataset_id: str) -> None:
    """Refuse an episode's ``terminations`` or ``truncations`` unless they are 0/1 flags, set at most at its last
    step: a 0.5 would enter the Bellman targets as half a terminal, and a flag inside an episode would cut its
    returns there while its observations go on."""
    flat = flags.reshape(len(flags), -1) if flags.ndim else flags.reshape(1, 1)
    if flat.shape[1] != 1:
        raise DatasetError(
            f"`{name}` of episode {episode_id} of dataset '{dataset_id}' has shape {flags.shape}: one flag per step "
            "is expected."
        )
    values = flat[:, 0]
    if values.dtype != np.bool_:
        bad = np.flatnonzero(~np.isin(values, (0, 1)))
        if bad.size:
            raise DatasetError(
                f"`{name}` of episode {episode_id} of dataset '{dataset_id}' holds {values[bad[0]].item()!r} at step "
                f"{int(bad[0])}: each step's flag must be 0 or 1 (False or True). Rebuild the dataset with boolean "
                "flags."
            )
    inside = np.flatnonzero(values[:-1].astype(bool))
    if inside.size:
        raise DatasetError(
            f"`{name}` of episode {episode_id} of dataset '{dataset_id}' is set at step {int(inside[0])} of "
            f"{len(values)}: an episode ends at its first termination or truncation, so a flag may be set only at "
            "its last step. Split the episode there (the builder's `import-d4rl` does) and rebuild the dataset."
        )


#: how far outside its observation space a dataset's observation may lie without a warning, relative to the
#: width of the bounds (at least 1): float rounding of observations recorded at a bound
OBSERVATION_BOUND_TOLERANCE = 1e-5


def warn_observations_outside(observations: np.ndarray, space: gym.Space, dataset_id: str) -> int:
    """Warn where observations lie outside the dataset's observation space's finite bounds, naming how many and
    the farthest (in widths of its dimension's bounds): data recorded in other units, or on another env, would
    train a policy for inputs it will not see.

    :return: the number of observations outside the bounds
    """
    if not isinstance(space, spaces.Box) or not len(observations):
        return 0
    low = np.broadcast_to(space.low, space.shape).astype(np.float64).ravel()
    high = np.broadcast_to(space.high, space.shape).astype(np.float64).ravel()
    finite_width = np.where(np.isfinite(high - low), high - low, 1.0)
    scale = np.maximum(1.0, finite_width)
    flat = observations.reshape(len(observations), -1)
    excess = np.zeros(flat.shape[1])
    rows = 0
    for start in range(0, len(flat), 100_000):  # in chunks: no copy of a large dataset
        chunk = flat[start : start + 100_000].astype(np.float64)
        over = np.maximum(chunk - high, low - chunk) / scale  # inf bounds give -inf: never outside
        outside = over > OBSERVATION_BOUND_TOLERANCE
        rows += int(outside.any(axis=1).sum())
        excess = np.maximum(excess, np.where(outside, over, 0.0).max(axis=0))
    if rows == 0:
        return 0
    dim = int(np.argmax(excess))
    warnings.warn(
        f"{rows} of the {len(flat)} observations of dataset '{dataset_id}' lie outside its observation space (the "
        f"farthest {excess[dim]:.3g} times the width of the bounds [{low[dim]:.6g}, {high[dim]:.6g}] beyond them, "
        "in dimension "
        f"{dim}). The data may be in other units than the space, or from another env: check it before training.",
        stacklevel=3,
    )
    return rows


def load_transitions(dataset: MinariDataset) -> TransitionArrays:
    """Read every episode once into preallocated float32 arrays, validating as it goes.

    Raises :class:`DatasetError` for an empty dataset, an episode whose number of
    observations is not its number of steps plus one, or a non-finite value.
    """
    check_metadata_counts(dataset.storage.metadata, pathlib.Path(dataset.storage.data_path))
    n_episodes = dataset.total_episodes
    n_steps = dataset.total_steps
    if n_episodes == 0 or n_steps == 0:
        raise DatasetError(f"Dataset '{dataset.id}' is empty (no episodes or no steps): nothing to train on.")
    check_spaces(dataset, dataset.observation_space, dataset.action_space)
    obs_shape = dataset.observation_space.shape
    act_shape = dataset.action_space.shape

    observations = np.empty((n_steps + n_episodes, *obs_shape), dtype=np.float32)
    index_dtype = np.int32 if n_steps + n_episodes < 2**31 else np.int64
    obs_index = np.empty(n_steps, dtype=index_dtype)
    actions = np.empty((n_steps, *act_shape), dtype=np.float32)
    rewards = np.empty(n_steps, dtype=np.float32)
    terminations = np.empty(n_steps, dtype=np.float32)
    truncations = np.empty(n_steps, dtype=np.float32)
    episode_starts = np.empty(n_episodes, dtype=np.int64)

    step, row, kept = 0, 0, 0
    for k, episode in enumerate(dataset.storage.get_episodes(dataset.episode_indices)):
        ep_id = int(episode["id"])
        ep_obs, ep_act = episode["observations"], episode["actions"]
        length = len(episode["rewards"])
        if len(ep_obs) != length + 1 or len(ep_act) != length:
            raise DatasetError(
                f"Episode {ep_id} of dataset '{dataset.id}' has {len(ep_obs)} observations, {len(ep_act)} actions "
                f"and {length} rewards; Minari episodes need T+1 observations for T steps (the last one is the "
                "final next observation). The dataset is broken (see Farama-Foundation/Minari#199): rebuild it."
            )
        if length == 0:
            continue
        for name, values, shape in (("observations", ep_obs, obs_shape), ("actions", ep_act, act_shape)):
            if np.shape(values)[1:] != tuple(shape):
                raise DatasetError(
                    f"`{name}` of episode {ep_id} of dataset '{dataset.id}' have the shape "
                    f"{np.shape(values)[1:]} each, but the dataset's metadata records a space of shape "
                    f"{tuple(shape)}: the dataset is broken; rebuild it."
                )
        for name, values in (
            ("observations", ep_obs),
            ("actions", ep_act),
            ("rewards", episode["rewards"]),
        ):
            _check_finite(name, np.asarray(values), ep_id, dataset.id)
        for name in ("terminations", "truncations"):
            _check_flags(name, np.asarray(episode[name]), ep_id, dataset.id)
        if step + length > n_steps or k >= n_episodes:
            raise DatasetError(f"Dataset '{dataset.id}' holds more steps than its metadata says ({n_steps}).")
        observations[row : row + length + 1] = ep_obs
        obs_index[step : step + length] = np.arange(row, row + length)
        actions[step : step + length] = ep_act
        rewards[step : step + length] = episode["rewards"]
        terminations[step : step + length] = episode["terminations"]
        truncations[step : step + length] = episode["truncations"]
        episode_starts[kept] = step
        kept += 1
        step += length
        row += length + 1
    if step != n_steps:
        raise DatasetError(f"Dataset '{dataset.id}' holds {step} steps but its metadata says {n_steps}.")
    warn_observations_outside(observations[:row], dataset.observation_space, dataset.id)
    return TransitionArrays(
        observations=observations[:row],
        obs_index=obs_index,
        actions=actions,
        rewards=rewards,
        terminations=terminations,
        truncations=truncations,
        episode_starts=episode_starts[:kept],
    )


def dataset_fingerprint(dataset: DatasetLike) -> str:
    """A short hash (16 hex digits) of a dataset's transitions: its observations, actions, rewards, terminations,
    truncations and episode boundaries, as :func:`load_transitions` reads them. Two builds that give the same data
    share it, whatever their ids or files; results trained on different data can then be told apart (a dataset
    rebuilt on another machine may differ: a behaviour learner trained there can take other floating-point paths).
    """
    transitions = load_transitions(resolve_dataset(dataset))
    digest = hashlib.sha256()
    for array in (
        transitions.observations,
        transitions.obs_index.astype(np.int64),
        transitions.actions,
        transitions.rewards,
        transitions.terminations,
        transitions.truncations,
        transitions.episode_starts,
    ):
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()[:16]


def normalized_score(returns: np.ndarray | float, ref_scores: tuple[float, float]) -> np.ndarray:
    """D4RL's normalised score, ``100 * (R - R_random) / (R_expert - R_random)``."""
    low, high = ref_scores
    return 100.0 * (np.asarray(returns, dtype=np.float64) - low) / (high - low)


def select_episodes(transitions: TransitionArrays, episodes: np.ndarray) -> TransitionArrays:
    """The transitions of the episodes numbered ``episodes`` (positions in ``transitions.episode_starts``, at
    least one), in that order, as new arrays (``transitions`` is left as it is)."""
    episodes = np.asarray(episodes, dtype=np.int64)
    if episodes.size == 0:
        raise ValueError("select_episodes needs at least one episode.")
    starts = transitions.episode_starts
    ends = np.append(starts[1:], transitions.n_steps)
    lengths = ends[episodes] - starts[episodes]
    steps = np.concatenate([np.arange(starts[e], ends[e]) for e in episodes])
    first_rows = transitions.obs_index[starts[episodes]].astype(np.int64)
    rows = np.concatenate([np.arange(r, r + n + 1) for r, n in zip(first_rows, lengths)])
    new_first_rows = np.cumsum(lengths + 1) - (lengths + 1)
    obs_index = np.concatenate([np.arange(r, r + n) for r, n in zip(new_first_rows, lengths)])
    return TransitionArrays(
        observations=transitions.observations[rows],
        obs_index=obs_index.astype(transitions.obs_index.dtype),
        actions=transitions.actions[steps],
        rewards=transitions.rewards[steps],
        terminations=transitions.terminations[steps],
        truncations=transitions.truncations[steps],
        episode_starts=np.cumsum(lengths) - lengths,
    )


def returns_reward_scale(dataset: DatasetLike, multiplier: float = 1000.0, download: bool = False) -> float:
    """``multiplier / (max - min)`` of the dataset's undiscounted episode returns: the ``reward_scale`` with which
    CORL's IQL (and d3rlpy's ``ReturnBasedRewardScaler``) train on the locomotion datasets, so that the spread of
    returns, and with it the advantages' scale that IQL's ``beta`` multiplies, is the same on every dataset.

    :raises DatasetError: the dataset's episodes all have the same return (there is no spread to scale by)
    """
    resolved = resolve_dataset(dataset, download=download)
    returns = load_transitions(resolved).episode_returns
    spread = float(returns.max() - returns.min())
    if not spread > 0:
        raise DatasetError(
            f"Every episode of {resolved.id} returns {returns.max():g}: there is no spread of returns to scale the "
            "rewards by. Set `reward_scale` yourself."
        )
    return multiplier / spread
