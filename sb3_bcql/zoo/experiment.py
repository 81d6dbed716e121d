"""rl_zoo3's ``ExperimentManager``, taught offline datasets.

What changes against rl_zoo3 (everything else, flags and outputs included, is rl_zoo3's own):

- the entry is chosen by env id and ``--dataset`` (see :mod:`sb3_bcql.zoo.entries`), and its dataset is
  opened and checked against the env *before* any log folder is created;
- the evaluation callback is :class:`~sb3_bcql.evaluation.scores.NormalizedEvalCallback`, so
  ``evaluations.npz`` also holds ``normalized_results``;
- the strings rl_zoo3 would ``eval`` (``policy_kwargs``, ...) are evaluated without running code, and the names
  of classes it would import (``policy``, ``callback``, ``env_wrapper``, ...) are checked against the trusted
  packages unless ``trust_config`` (:mod:`sb3_bcql.zoo.safe_config`);
- ``finetune_timesteps`` (and ``finetune_kwargs``) in an entry, or with ``-params``, fine-tunes online after
  the offline phase;
- ``-optimize`` maximises the normalised score (the intermediate values reported to the pruner too), and
  leaves the hyperparameters given with ``-params`` fixed.
"""

from __future__ import annotations

import os
import pathlib
import sys
from collections import OrderedDict
from collections.abc import Callable
from pprint import pprint
from typing import Any

import gymnasium as gym
import numpy as np
import optuna
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER
from stable_baselines3.common.callbacks import EvalCallback

from sb3_bcql.common.data import check_spaces, normalized_score, resolve_dataset
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.common.reference_scores import reference_scores_and_source
from sb3_bcql.common.validation import check_choice, check_integer
from sb3_bcql.evaluation.ope.selection import OPECallback
from sb3_bcql.evaluation.scores import NormalizedEvalCallback
from sb3_bcql.zoo import OBJECTIVES
from sb3_bcql.zoo.entries import ZooConfigError, load_table, select_entry
from sb3_bcql.zoo.ray_search import WORKER_ENV
from sb3_bcql.zoo.safe_config import EVALUATED_KEYS, check_named_classes, check_unpickled_files, evaluate_strings

#: where the hyperparameter files shipped with the package are (used when -conf is not given): the package's
#: ``zoo_hyperparams/`` (the repository's top-level ``zoo_hyperparams`` links to it, as rl-baselines3-zoo's
#: ``hyperparams`` links to ``rl_zoo3/hyperparams``)
SHIPPED_HYPERPARAMS = (pathlib.Path(__file__).resolve().parents[1] / "zoo_hyperparams",)


def default_config(algo: str) -> str:
    """``zoo_hyperparams/<algo>.yml`` of the working directory, else the one shipped with the package."""
    local = pathlib.Path("zoo_hyperparams") / f"{algo}.yml"
    if local.is_file():
        return str(local)
    shipped = [folder / f"{algo}.yml" for folder in SHIPPED_HYPERPARAMS]
    found = [path for path in shipped if path.is_file()]
    if not found:
        raise ZooConfigError(f"No hyperparameter file for {algo!r} at {' or '.join(map(str, shipped))}: pass -conf.")
    return str(found[0])


#: what ``finetune_kwargs`` may set: the arguments of ``finetune()`` other than the env, the budget and the
#: callbacks (those come from the command line and ``finetune_timesteps``)
FINETUNE_KWARGS = frozenset(
    ("offline_fraction", "learning_starts", "train_freq", "gradient_steps", "buffer_size", "log_interval")
)


#: the model's arguments that rl_zoo3 passes itself, from its flags: a hyperparameter of the same name would be
#: passed twice
COMMAND_LINE_SETTINGS = {"seed": "--seed", "verbose": "--verbose", "device": "--device", "tensorboard_log": "-tb",
                         "env": "--env"}  # fmt: skip


class _NormalizedTrial:
    """An Optuna trial whose reported values are normalised scores; everything else is the trial's."""

    def __init__(
        self, trial: optuna.Trial, ref_scores: tuple[float, float] | None, base: dict[str, Any], fixed: set[str]
    ):
        self._trial = trial
        self._ref_scores = ref_scores
        self.base_hyperparams = base  # read by the samplers, to merge nested kwargs
        self.fixed_hyperparams = fixed  # set with -params: the samplers leave them alone

    def normalize(self, value: float) -> float:
        return value if self._ref_scores is None else float(normalized_score(value, self._ref_scores))

    def report(self, value: float, step: int) -> None:
        self._trial.report(self.normalize(value), step)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._trial, name)


class _PruningOPECallback(OPECallback):
    """:class:`OPECallback` that reports each estimate to an Optuna trial and stops the trial its pruner prunes."""

    def __init__(self, trial: optuna.Trial, eval_freq: int, n_steps: int, fqe_kwargs: dict[str, Any]):
        super().__init__(eval_freq=eval_freq, n_steps=n_steps, fqe_kwargs=fqe_kwargs)
        self.trial, self.is_pruned = trial, False

    def _on_step(self) -> bool:
        if self.n_calls % self.eval_freq != 0:
            return True
        estimate = self.evaluate()
        self.trial.report(estimate.initial_value, len(self.evaluations))
        self.is_pruned = self.trial.should_prune()
        return not self.is_pruned


def log_interval_kwargs(log_interval: int) -> dict[str, Any]:
    """``learn()``'s keyword for rl_zoo3's ``--log-interval``, as rl_zoo3 maps it: -1 (its default) the
    algorithm's default, below -1 no logging (``None``), a positive value itself (0, which rl_zoo3 passes on and
    which would divide by zero, is the default too)."""
    if log_interval < -1:
        return {"log_interval": None}
    return {"log_interval": log_interval} if log_interval > 0 else {}


def check_trained_agent(path: str) -> None:
    """``-i``: a model zip to continue from, checked before any folder is made (rl_zoo3 would fail on it only
    once the run folder exists).

    :raises ZooConfigError: ``path`` is not a file, not named ``.zip``, or not a zip with a model's ``data``
    """
    import zipfile

    if not path.endswith(".zip") or not os.path.isfile(path):
        raise ZooConfigError(f"-i {path}: the trained agent must be an existing model file ending in .zip.")
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except (OSError, zipfile.BadZipFile) as error:
        raise ZooConfigError(f"-i {path} is not a zip file ({error}): pass a model saved with save().") from None
    if "data" not in names:
        raise ZooConfigError(f"-i {path} is a zip but not a saved model (it has no `data` entry).")


class OfflineExperimentManager(ExperimentManager):
    """rl_zoo3's experiment manager for the offline algorithms (``cql``, ``bcql``).

    Takes rl_zoo3's arguments, plus ``dataset``: the ``--dataset`` choice (a task name such as
    ``medium-replay``, a dataset id, or ``None`` for the env's default entry), ``trust_config``: accept any
    importable class in the keys that name classes (``--trust-config``), not only the trusted packages', and
    for ``-optimize``: ``objective``, ``"score"`` (the normalised score of evaluation episodes in the env) or
    ``"ope"`` (the FQE-estimated value of the trained policy from the dataset alone: no env is stepped), with
    ``ope_steps`` FQE gradient steps per evaluation.
    """

    def __init__(
        self,
        *args: Any,
        dataset: str | None = None,
        trust_config: bool = False,
        objective: str = "score",
        ope_steps: int = 5000,
        **kwargs: Any,
    ):
        check_choice("objective", objective, OBJECTIVES)
        check_integer("ope_steps", ope_steps)
        super().__init__(*args, **kwargs)
        self.dataset_choice = dataset
        self.trust_config = trust_config
        self.objective_kind = objective
        self.ope_steps = ope_steps
        if kwargs.get("config") is None:
            self.config = default_config(self.algo)
        if self.trained_agent:
            check_trained_agent(self.trained_agent)
        self.ref_scores: tuple[float, float] | None = None
        self.ref_scores_source: str | None = None

    # ------------------------------------------------------------------ hyperparameters
    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        print(f"Loading hyperparameters from: {self.config}")
        env_id = self.env_name.gym_id
        key, hyperparams = select_entry(load_table(self.config), env_id, self.dataset_choice, source=self.config)
        print(f"Using the entry '{key}'")
        if self.storage and self.study_name and self.trial_id is not None:  # rl_zoo3 skips trial 0
            print("Loading from Optuna study...")
            params = self.load_trial(self.storage, self.study_name, self.trial_id, convert=False)
            convert: Callable[..., dict[str, Any]] = HYPERPARAMS_CONVERTER[self.algo]  # ours: (params, base)
            hyperparams.update(convert(params, hyperparams))
        if self.custom_hyperparams is not None:
            hyperparams.update(self.custom_hyperparams)
        if self.env_kwargs and "env_kwargs" in hyperparams:
            hyperparams["env_kwargs"] = self.env_kwargs  # the command line wins over the file
            if self._eval_env_kwargs_args is None:
                self.eval_env_kwargs = self.env_kwargs
        for required in ("dataset", "n_timesteps"):
            if required not in hyperparams:
                raise ZooConfigError(f"The entry '{key}' of {self.config} sets no `{required}`.")
        steps = hyperparams["n_timesteps"]
        if isinstance(steps, float) and steps.is_integer():  # rl_zoo3's files write it as !!float 1e6
            hyperparams["n_timesteps"] = int(steps)
        try:
            check_integer("n_timesteps", hyperparams["n_timesteps"])
        except ValueError as error:
            raise ZooConfigError(f"{str(error).rstrip('.')} (set in {self.config}, -params or -n).") from None
        self._check_dataset(hyperparams)
        saved = OrderedDict((name, hyperparams[name]) for name in sorted(hyperparams))
        print("Default hyperparameters for environment (ones being tuned will be overridden):")
        pprint(saved)
        return hyperparams, saved

    def _check_dataset(self, hyperparams: dict[str, Any]) -> None:
        """Open the dataset and compare its spaces with the env's: fail before any folder is made."""
        dataset = resolve_dataset(hyperparams["dataset"], download=bool(hyperparams.get("download", False)))
        env_kwargs = hyperparams.get("env_kwargs") or self.env_kwargs
        try:
            env = gym.make(self.env_name.gym_id, **env_kwargs)
        except Exception as error:  # an env's own refusal of its arguments, whatever its type
            raise ZooConfigError(
                f"{self.env_name.gym_id} cannot be made with the env kwargs {env_kwargs} (--env-kwargs or "
                f"`env_kwargs`): {type(error).__name__}: {error}"
            ) from None
        try:
            check_spaces(dataset, env.observation_space, env.action_space)
        finally:
            env.close()
        self.ref_scores, self.ref_scores_source = reference_scores_and_source(dataset)

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]):
        """rl_zoo3's, with the strings it would ``eval`` (``policy_kwargs``, ...) evaluated first with
        :func:`~sb3_bcql.zoo.safe_config.evaluate`: literals and torch classes only, no code run; the names of
        classes checked (:func:`~sb3_bcql.zoo.safe_config.check_named_classes`); and the
        fine-tuning hyperparameters (``finetune_timesteps``, ``finetune_kwargs``) taken out for :meth:`learn`."""
        hyperparams = evaluate_strings(hyperparams, (*EVALUATED_KEYS, "finetune_kwargs"))
        for name, flag in COMMAND_LINE_SETTINGS.items():
            if name in hyperparams:
                raise ZooConfigError(
                    f"`{name}` is set by rl_zoo3 from the command line ({flag}), not as a hyperparameter: remove it "
                    f"from {self.config} or -params and pass {flag} instead."
                )
        check_named_classes(hyperparams, self.trust_config)
        check_unpickled_files(hyperparams, self.trust_config)
        self.finetune_timesteps = check_integer("finetune_timesteps", hyperparams.pop("finetune_timesteps", 0), low=0)
        self.finetune_kwargs = dict(hyperparams.pop("finetune_kwargs", None) or {})
        from rl_zoo3.utils import ALGOS

        if (self.finetune_timesteps or self.finetune_kwargs) and not hasattr(ALGOS[self.algo], "finetune"):
            raise ZooConfigError(
                f"{ALGOS[self.algo].__name__} has no online fine-tuning: remove `finetune_timesteps` and "
                f"`finetune_kwargs` (set in {self.config} or with -params)."
            )
        unknown = set(self.finetune_kwargs) - FINETUNE_KWARGS
        if unknown:
            raise ZooConfigError(
                f"`finetune_kwargs` takes {', '.join(sorted(FINETUNE_KWARGS))}; not {', '.join(sorted(unknown))}."
            )
        for name, value in hyperparams.items():  # rl_zoo3 takes some to float(): an int beyond it is no setting
            if isinstance(value, int) and not isinstance(value, bool) and abs(value) > sys.float_info.max:
                raise ZooConfigError(
                    f"`{name}` is {str(value)[:12]}... ({len(str(value))} digits), too large a number for any setting "
                    f"(set in {self.config} or with -params)."
                )
        try:
            processed = super()._preprocess_hyperparams(hyperparams)
        except ValueError as error:  # rl_zoo3's own refusals ("Invalid value for learning_rate: ...")
            raise ZooConfigError(f"{str(error).rstrip('.')} (set in {self.config} or with -params).") from None
        self._check_model_settings(processed[0])
        return processed

    def _check_model_settings(self, hyperparams: dict[str, Any]) -> None:
        """Build the model without its networks or data: its own checks of every hyperparameter run before
        rl_zoo3 makes the run folder, and their message (not a traceback) reaches the user."""
        from rl_zoo3.utils import ALGOS

        model_class = ALGOS[self.algo]
        assert issubclass(model_class, OfflineAlgorithm), "the offline zoo registers only offline algorithms"
        settings = {name: value for name, value in hyperparams.items() if name not in ("policy", "dataset")}
        try:
            model_class.check_settings(hyperparams.get("policy", "MlpPolicy"), **settings)
        except (TypeError, ValueError) as error:
            raise ZooConfigError(f"{str(error).rstrip('.')} (set in {self.config} or with -params).") from None

    def learn(self, model: Any) -> None:
        """The offline phase (``n_timesteps`` gradient steps, rl_zoo3's ``learn``), then, with
        ``finetune_timesteps``, online fine-tuning on the training env for that many env steps, with the same
        callbacks (``evaluations.npz`` holds both phases and the timestep where fine-tuning began)."""
        if not self.finetune_timesteps:
            super().learn(model)
            return
        kwargs: dict[str, Any] = {"callback": self.callbacks} if self.callbacks else {}
        try:
            model.learn(self.n_timesteps, **kwargs, **log_interval_kwargs(self.log_interval))
            print(f"Fine-tuning online for {self.finetune_timesteps} env steps")
            model.finetune(model.env, self.finetune_timesteps, **kwargs, **self.finetune_kwargs)
        except KeyboardInterrupt:
            pass  # the model is saved, as rl_zoo3 does
        finally:
            if self.callbacks:
                self.callbacks[0].on_training_end()
            if model.env is not None:
                model.env.close()

    # ------------------------------------------------------------------ callbacks
    def create_callbacks(self) -> None:
        """rl_zoo3's callbacks, with its ``EvalCallback`` replaced by one that records the normalised score."""
        super().create_callbacks()
        for index, callback in enumerate(self.callbacks):
            if type(callback) is EvalCallback:
                self.callbacks[index] = NormalizedEvalCallback(
                    callback.eval_env,
                    callback_on_new_best=callback.callback_on_new_best,
                    best_model_save_path=callback.best_model_save_path,
                    n_eval_episodes=callback.n_eval_episodes,
                    log_path=None if callback.log_path is None else os.path.dirname(callback.log_path),
                    eval_freq=callback.eval_freq,
                    deterministic=callback.deterministic,
                    ref_scores=self.ref_scores,
                    ref_scores_source=self.ref_scores_source,
                )

    # ------------------------------------------------------------------ optimisation
    def objective(self, trial: optuna.Trial) -> float:
        """rl_zoo3's objective, with the normalised score as the value (the order of trials is unchanged); with
        ``objective="ope"``, :meth:`ope_objective`. A trial run by a search worker on Ray keeps the worker's
        ``host:pid`` as its ``worker`` user attribute."""
        if os.environ.get(WORKER_ENV):
            trial.set_user_attr("worker", os.environ[WORKER_ENV])
        if self.objective_kind == "ope":
            return self.ope_objective(trial)
        proxy = _NormalizedTrial(trial, self.ref_scores, self._hyperparams, set(self.custom_hyperparams or {}))
        mean_return = super().objective(proxy)  # type: ignore[arg-type]  # a Trial's stand-in, rl_zoo3 reads it so
        value = proxy.normalize(mean_return)
        trial.set_user_attr("mean_return", float(mean_return))
        return value if np.isfinite(value) else float("-inf")

    def ope_objective(self, trial: optuna.Trial) -> float:
        """Train the trial's model offline and return FQE's estimate of its value at the data's initial states.

        As rl_zoo3's objective, the model is evaluated ``n_evaluations`` times along its ``n_timesteps``; each
        evaluation continues one FQE of the policy (:class:`~sb3_bcql.evaluation.ope.selection.OPECallback`,
        ``ope_steps`` gradient steps, seed 0 for every trial) and reports its estimate to Optuna's pruner.
        The value is the last estimate; its bootstrap std is kept as the trial's ``fqe_initial_value_std``.
        """
        from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER
        from rl_zoo3.utils import ALGOS

        sampler_trial: Any = _NormalizedTrial(trial, None, self._hyperparams, set(self.custom_hyperparams or {}))
        kwargs = self._hyperparams.copy()
        kwargs.update(HYPERPARAMS_SAMPLER[self.algo](sampler_trial, self.n_actions, 1, {}))
        verbose = self.verbose if self.verbose >= 2 else 0
        model = ALGOS[self.algo](env=None, tensorboard_log=None, seed=None, verbose=verbose, device=self.device,
                                 **kwargs)  # fmt: skip
        assert isinstance(model, OfflineAlgorithm)
        eval_freq = max(int(self.n_timesteps / self.n_evaluations), 1)
        callback = _PruningOPECallback(trial, eval_freq, self.ope_steps, {"gamma": model.gamma})
        try:
            model.learn(self.n_timesteps, callback=callback)
        except (AssertionError, ValueError) as error:  # as rl_zoo3: settings that diverge are pruned
            print(error)
            raise optuna.exceptions.TrialPruned() from error
        if callback.is_pruned:
            raise optuna.exceptions.TrialPruned()
        if not callback.evaluations:
            callback.evaluate()
        estimate = callback.evaluations[-1][1]
        trial.set_user_attr("fqe_initial_value_std", estimate.initial_value_std)
        return estimate.initial_value if np.isfinite(estimate.initial_value) else float("-inf")
