"""Loading a saved SB3 model whose algorithm is not known in advance."""

from __future__ import annotations

import os
import pathlib
from collections.abc import Sequence

from stable_baselines3.common.base_class import BaseAlgorithm


def load_model(path: str | os.PathLike, classes: Sequence[type[BaseAlgorithm]], device: str = "cpu") -> BaseAlgorithm:
    """The model saved at ``path``, loaded by the first of ``classes`` that can load it.

    Model zips hold pickled objects: load only files from a trusted source.

    :raises FileNotFoundError: no file at ``path`` (nor at ``path`` + ``.zip``)
    :raises ValueError: none of ``classes`` loads it; the message holds each one's error
    """
    path = pathlib.Path(path)
    if not path.exists() and not path.with_suffix(".zip").exists():
        raise FileNotFoundError(f"No saved model at {path}.")
    errors = []
    for cls in classes:
        try:
            return cls.load(path, device=device)
        except Exception as error:  # noqa: BLE001 - try the next class
            errors.append(f"{cls.__name__}: {error}")
    names = ", ".join(cls.__name__ for cls in classes)
    raise ValueError(f"{path} holds no model of {names} that loads:\n" + "\n".join(errors))
