"""Saving and loading the offline algorithms: SB3's zip, written atomically and read back checked.

:class:`SavingMixin` gives :class:`~sb3_bcql.common.offline.OfflineAlgorithm` its ``save`` (through
:func:`~sb3_bcql.common.save_util.atomic_write`, with the RNG states that let a loaded model continue a run
exactly) and its ``load`` (the file's algorithm told before anything is unpickled, the settings checked again
as the constructor checks them, a dataset attached on request).
"""

from __future__ import annotations

import io
import os
import pathlib
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.type_aliases import GymEnv

from sb3_bcql.common.buffers import OfflineReplayBuffer
from sb3_bcql.common.data import DatasetLike
from sb3_bcql.common.loading import check_saved_algorithm
from sb3_bcql.common.reference_scores import check_reference_returns
from sb3_bcql.common.save_util import atomic_write

SelfSaving = TypeVar("SelfSaving", bound="SavingMixin")

if TYPE_CHECKING:  # the mixin's host, for the type checker: SB3's algorithm, whose save and load it wraps
    _Host = BaseAlgorithm
else:
    _Host = object


class SavingMixin(_Host):
    """Atomic ``save`` and checked ``load`` for :class:`~sb3_bcql.common.offline.OfflineAlgorithm` (placed
    before SB3's classes in its bases)."""

    #: what SB3 saves as state dicts (``_get_torch_save_params``): each attribute path that is set (not ``None``)
    _saved_state_dicts: ClassVar[tuple[str, ...]] = ("policy",)
    #: what SB3 saves as tensors, beside the RNG states, each that is set
    _saved_tensors: ClassVar[tuple[str, ...]] = ()
    #: attributes not saved in the zip's data (SB3's ``_excluded_save_params``, extended)
    _unsaved: ClassVar[tuple[str, ...]] = (
        "dataset", "_metric_sums", "_metric_counts", "finite_checks", "online_buffer", "_phase", "_finetune_source",
    )  # fmt: skip

    #: constructor parameters that are no settings to re-check on load
    _NOT_CHECKED_ON_LOAD = frozenset(("self", "policy", "env", "dataset", "download", "device", "_init_setup_model"))

    if TYPE_CHECKING:  # what it reads of its host, OfflineAlgorithm
        _rng_variables: ClassVar[tuple[str, ...]]
        replay_buffer: OfflineReplayBuffer | None
        rng_state: th.Tensor
        sampler_rng_state: th.Tensor
        ref_scores: tuple[float, float] | None
        _restore_rng_on_learn: bool

        @classmethod
        def check_settings(cls, policy: Any = "MlpPolicy", **settings: Any) -> None: ...
        @classmethod
        def setting_names(cls) -> set[str]: ...
        def set_dataset(self, dataset: DatasetLike, download: bool = False) -> None: ...

    @classmethod
    def _algorithm_family(cls) -> type:
        """The class that took this mixin into its bases (``OfflineAlgorithm``): the algorithms a file is
        told among, and whose constructors' settings are checked on load."""
        return next(klass for klass in cls.__mro__ if SavingMixin in klass.__bases__)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), *self._unsaved]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        def is_set(path: str) -> bool:
            value: Any = self
            for name in path.split("."):
                value = getattr(value, name, None)
            return value is not None

        tensors = [name for name in self._saved_tensors if is_set(name)]
        return [name for name in self._saved_state_dicts if is_set(name)], [*self._rng_variables, *tensors]

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """Save the model as SB3 does, atomically: an interrupted save leaves an existing file intact.

        The zip is written by :func:`~sb3_bcql.common.save_util.atomic_write`: to a temporary file beside the
        target, then renamed over it, with the mode an ordinary write would give it; a symbolic link writes
        the file it points to (except another user's link in a shared sticky folder), and the temporary files
        of killed saves are cleaned, so that saves from several machines can share a folder.
        """
        if not isinstance(path, (str, os.PathLike)):
            super().save(path, exclude=exclude, include=include)
            return
        self.rng_state = th.get_rng_state()
        if isinstance(self.replay_buffer, OfflineReplayBuffer) and self.replay_buffer.generator.device.type == "cpu":
            self.sampler_rng_state = self.replay_buffer.generator.get_state()
        final = pathlib.Path(path)
        if final.suffix == "":
            final = final.with_suffix(".zip")
        with atomic_write(final) as file:
            super().save(file, exclude=exclude, include=include)  # type: ignore[arg-type]  # a binary file object

    @classmethod
    def load(
        cls: type[SelfSaving],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        dataset: DatasetLike | None = None,
        download: bool = False,
        **kwargs: Any,
    ) -> SelfSaving:
        """Load a saved model (SB3's ``load``); no dataset is needed to ``predict()``.

        :param dataset: attach this dataset, to continue training with ``learn()``
        :param download: fetch a missing ``dataset`` id from the Minari hub

        Other parameters: see SB3's ``BaseAlgorithm.load``. A file that holds another algorithm's model (a
        SAC's, a BCQL's given to ``CQL.load``) is refused with
        :class:`~sb3_bcql.common.loading.ModelFileError` before anything is loaded. A model zip holds
        pickled objects: load only files from a trusted source.
        """
        if isinstance(path, (str, os.PathLike)):
            file = pathlib.Path(path)
            if not file.is_file() and not (file.suffix != ".zip" and file.with_name(file.name + ".zip").is_file()):
                tried = str(file) if file.suffix == ".zip" else f"{file} nor {file}.zip"
                raise FileNotFoundError(f"No saved model at {tried}: give the path `model.save()` wrote.")
        check_saved_algorithm(cls, path, cls._algorithm_family())
        model = super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        model._check_loaded_settings(skip=set(custom_objects or ()))
        if model.ref_scores is not None:  # SB3's JSON gives the saved tuple back as a list; a tampered file is refused
            model.ref_scores = check_reference_returns(model.ref_scores, f"The ref_scores saved in {path}")
        model._restore_rng_on_learn = True
        if dataset is not None:
            model.set_dataset(dataset, download=download)
        return model

    def _check_loaded_settings(self, skip: set[str]) -> None:
        """Run the constructor's checks again on the settings a zip gave (``load()`` sets them without them):
        an unmodified save passes; an edited value (``cql_alpha=-50``, ``gamma=7``) is refused as the
        constructor refuses it.

        :param skip: settings the caller replaced (``custom_objects``: rl_zoo3's ``enjoy`` gives
            ``learning_rate=0.0``), which are not the file's"""
        names = type(self).setting_names()  # the constructors' up the MRO, a mixin's (BCQL's boundary term) included
        settings = {
            name: getattr(self, name)
            for name in sorted(names - self._NOT_CHECKED_ON_LOAD - skip)
            if name not in ("args", "kwargs") and hasattr(self, name)
        }
        type(self).check_settings(self.policy_class, **settings)
