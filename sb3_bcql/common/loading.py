"""Loading saved SB3 models: telling which algorithm a file holds, before loading it.

SB3's zip does not record the algorithm's class. Its ``data`` member is JSON (the pickled parts are base64
strings inside it), so the names of the saved attributes, and the type name of the policy class, can be read
without unpickling anything. :func:`saved_algorithm` tells the algorithm from them: an offline algorithm by the
attribute only its files hold (its ``_file_marker``), an SB3 algorithm by its policy class's module.

Model zips hold pickled objects, and SB3's ``load()`` unpickles them (the tensors alone are read with
``weights_only=True``): load only files from a trusted source.
"""

from __future__ import annotations

import io
import json
import os
import pathlib
import re
import zipfile
from collections.abc import Sequence
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

#: the module of an SB3 policy class, ``stable_baselines3.sac.policies`` → ``sac``
SB3_POLICY_MODULE = re.compile(r"^stable_baselines3\.(?P<algo>[a-z0-9_]+)\.policies\Z")
#: SB3's algorithms by the name of their module
SB3_ALGORITHMS = {"sac": "SAC", "td3": "TD3", "ddpg": "DDPG", "ppo": "PPO", "a2c": "A2C", "dqn": "DQN"}


class ModelFileError(ValueError):
    """A file that does not hold a model of the algorithm asked to load it."""


def saved_path(path: str | os.PathLike) -> pathlib.Path:
    """The file SB3's ``load(path)`` reads: ``path``, or ``path`` + ``.zip`` where only that exists."""
    path = pathlib.Path(path)
    if not path.exists() and path.with_suffix(".zip").exists():
        return path.with_suffix(".zip")
    return path


def saved_data(source: str | os.PathLike | io.BufferedIOBase) -> dict[str, Any] | None:
    """The JSON of a saved model's ``data`` (nothing unpickled), or ``None`` where ``source`` is no SB3 zip."""
    position = None
    if isinstance(source, (str, os.PathLike)):
        source = saved_path(source)
        if not source.is_file():
            return None
    else:
        position = source.tell()
    try:
        with zipfile.ZipFile(source) as archive:
            if "data" not in archive.namelist():
                return None
            data = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError):
        return None
    finally:
        if position is not None:
            source.seek(position)  # type: ignore[union-attr]  # position is set only for a file object
    return data if isinstance(data, dict) else None


def _subclasses(cls: type) -> list[type]:
    found: list[type] = []
    sub: type
    for sub in cls.__subclasses__():
        found += [sub, *_subclasses(sub)]
    return found


def _declared_marker(cls: type) -> str | tuple[str, ...] | None:
    return cls.__dict__.get("_file_marker")


def _holds_marker(data: dict[str, Any], cls: type) -> bool:
    """Whether ``data`` holds ``cls``'s marker: the attribute it names, or every attribute of a tuple of them (an
    algorithm that shares one saved attribute with another, BIQL's ``boundary_weight`` with BCQL's, is told by
    the pair with its backbone's)."""
    marker = _declared_marker(cls)
    if marker is None:
        return False
    return all(name in data for name in ((marker,) if isinstance(marker, str) else marker))


def marked_class(cls: type) -> type:
    """The class of ``cls``'s MRO that declares its ``_file_marker`` (``cls`` itself where none does): a
    subclass that adds no saved attribute of its own loads the files of the class it extends."""
    return next((base for base in cls.__mro__ if _declared_marker(base) is not None), cls)


def marked_algorithms(family: type[BaseAlgorithm]) -> list[type[BaseAlgorithm]]:
    """``family`` and its subclasses (those imported so far) that declare a ``_file_marker``: the algorithms
    whose files :func:`saved_algorithm` tells apart."""
    return [cls for cls in [family, *_subclasses(family)] if _declared_marker(cls) is not None]


def saved_algorithm(data: dict[str, Any], family: type[BaseAlgorithm]) -> str | None:
    """The name of the algorithm whose saved ``data`` this is, or ``None`` where it cannot be told.

    :param family: the base class whose subclasses declare a ``_file_marker`` (an attribute only their
        files hold): the most derived subclass whose marker is in ``data`` names it. Otherwise an SB3
        algorithm is told by its policy's module
    """
    marked = [cls for cls in [family, *_subclasses(family)] if _holds_marker(data, cls)]
    if marked:
        most_derived = [c for c in marked if not any(o is not c and issubclass(o, c) for o in marked)]
        return most_derived[0].__name__
    policy = data.get("policy_class")  # SB3 writes the class's module beside its pickle
    module = policy.get("__module__", "") if isinstance(policy, dict) else ""
    match = SB3_POLICY_MODULE.match(str(module))
    return SB3_ALGORITHMS.get(match["algo"]) if match else None


def check_saved_algorithm(
    cls: type[BaseAlgorithm], source: str | os.PathLike | io.BufferedIOBase, family: type[BaseAlgorithm]
) -> None:
    """Refuse, before loading, a file that holds a model of another algorithm than ``cls``.

    A file whose algorithm cannot be told is left to SB3's ``load`` (and its own errors).

    :param family: see :func:`saved_algorithm`
    :raises ModelFileError: naming the algorithm in the file and the one asked for
    """
    data = saved_data(source)
    found = None if data is None else saved_algorithm(data, family)
    expected = marked_class(cls).__name__
    if found is None or found == expected:
        return
    where = source if isinstance(source, (str, os.PathLike)) else "the file"
    raise ModelFileError(
        f"{where} holds a {found} model, not a {expected}: {cls.__name__}.load cannot load it. "
        f"Load it with {found}.load(...)."
    )


def load_model(path: str | os.PathLike, classes: Sequence[type[BaseAlgorithm]], device: str = "cpu") -> BaseAlgorithm:
    """The model saved at ``path``, loaded by the one of ``classes`` whose model it holds.

    The algorithm is told from the file (:func:`saved_algorithm`); where it cannot be, the classes are
    tried in turn. Model zips hold pickled objects: load only files from a trusted source.

    :raises FileNotFoundError: no file at ``path`` (nor at ``path`` + ``.zip``)
    :raises ModelFileError: the file holds a model of none of ``classes``
    :raises ValueError: the algorithm cannot be told and none of ``classes`` loads it (each one's error)
    """
    path = pathlib.Path(path)
    if not saved_path(path).is_file():
        raise FileNotFoundError(f"No saved model at {path}.")
    names = ", ".join(cls.__name__ for cls in classes)
    data = saved_data(path)
    found = None
    if data is not None:
        found = next((n for n in (saved_algorithm(data, base) for base in classes) if n is not None), None)
    if found is not None:
        for cls in classes:
            if marked_class(cls).__name__ == found:
                return cls.load(path, device=device)
        raise ModelFileError(f"{path} holds a {found} model; a model of {names} is needed here.")
    errors = []
    for cls in classes:
        try:
            return cls.load(path, device=device)
        except Exception as error:  # noqa: BLE001 - try the next class
            errors.append(f"{cls.__name__}: {error}")
    raise ValueError(f"{path} holds no model of {names} that loads:\n" + "\n".join(errors))
