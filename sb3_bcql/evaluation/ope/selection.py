"""Choosing a policy without a simulator: candidates ranked by FQE (or by an FQE ensemble's lower confidence
bound, by importance sampling, or by rollouts through learned dynamics), and an FQE curve along training."""

from __future__ import annotations

import dataclasses
import os
import pathlib
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from minari import MinariDataset
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy

from sb3_bcql.common.data import DatasetError, DatasetLike, refuse_mismatched_space, resolve_dataset
from sb3_bcql.common.rng import preserved_rng
from sb3_bcql.common.validation import check_integer, check_number
from sb3_bcql.evaluation.ope.ensemble import EnsembleEstimate, FQEEnsemble
from sb3_bcql.evaluation.ope.fqe import FQE, FQEEstimate, evaluated_policy
from sb3_bcql.evaluation.ope.importance import ImportanceEstimate, check_density, fitted_behaviour, importance_estimate
from sb3_bcql.evaluation.ope.model_based import DynamicsEnsemble, ModelBasedEstimate, model_based_estimate

Candidate = BaseAlgorithm | BasePolicy | str | os.PathLike
#: what :func:`select_policy` ranks by: the estimated value, or an ensemble's lower confidence bound of it
OBJECTIVES = ("value", "lower_bound")
#: how :func:`select_policy` estimates each candidate's value (see its ``method``)
SELECTION_METHODS = ("fqe", "wis", "dr", "model")


@dataclasses.dataclass
class RankedPolicy:
    """One candidate of :func:`select_policy`: its name, FQE's estimate of it, and whether that estimate is
    trusted (``reliable``: in the data's value range, and a held-out Bellman error within ``max_bellman_ratio``
    of the candidates' median). With an ensemble, ``estimate`` is the members' mean (their spread as its std)
    and ``ensemble`` holds the members and the lower bound. With ``method="wis"`` or ``"dr"``, ``importance``
    holds the estimate ranked by (and ``estimate`` the FQE of doubly robust, ``None`` for ``"wis"``); with
    ``method="model"``, ``model`` does (and ``estimate`` is ``None``)."""

    name: str
    estimate: FQEEstimate | None
    reliable: bool = True
    ensemble: EnsembleEstimate | None = None
    importance: ImportanceEstimate | None = None
    model: ModelBasedEstimate | None = None

    @property
    def value(self) -> float:
        """The estimated value the candidate is ranked by (under ``objective="value"``)."""
        if self.importance is not None:
            return self.importance.initial_value
        if self.model is not None:
            return self.model.initial_value
        assert self.estimate is not None
        return self.estimate.initial_value

    @property
    def lower_bound(self) -> float | None:
        """The ensemble's lower confidence bound of the value (``None`` without an ensemble)."""
        if self.model is not None:
            return self.model.lower_bound
        return None if self.ensemble is None else self.ensemble.lower_bound


class PolicyRanking(list):
    """The candidates of :func:`select_policy`, best estimated first (a list of :class:`RankedPolicy`)."""

    @property
    def best(self) -> str:
        """The name of the candidate ranked first: the highest estimated initial value among the trusted ones."""
        return self[0].name

    @property
    def names(self) -> list[str]:
        return [entry.name for entry in self]

    def to_markdown(self) -> str:
        """A table of the ranking: initial value with its std (the ensemble's spread, or the bootstrap std over
        start states of one FQE), the lower bound where an ensemble gave one, Bellman error, SoftOPC; for
        importance sampling, the value, the effective sample size and the clipped weights."""
        if any(entry.importance is not None for entry in self):
            return self._importance_markdown()
        if any(entry.model is not None for entry in self):
            return self._model_markdown()
        ensembles = [entry.ensemble for entry in self if entry.ensemble is not None]
        spread = "ensemble spread" if ensembles else "bootstrap std"
        bound = [f"{ensembles[0].confidence:.0%} lower bound"] if ensembles else []
        header = ["rank", "policy", "initial value", spread, *bound, "Bellman error", "SoftOPC", "trusted"]
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for rank, entry in enumerate(self, 1):
            est = entry.estimate
            assert est is not None
            bellman = "n/a" if est.bellman_error is None else f"{est.bellman_error:.4g}"
            soft_opc = "n/a" if est.soft_opc is None else f"{est.soft_opc:.4g}"
            lower = [] if not ensembles else ["n/a" if entry.lower_bound is None else f"{entry.lower_bound:.4g}"]
            row = [str(rank), entry.name, f"{est.initial_value:.4g}", f"{est.initial_value_std:.2g}", *lower]
            row += [bellman, soft_opc, "yes" if entry.reliable else "no"]
            lines.append("| " + " | ".join(row) + " |")
        return "\n".join(lines)

    def _importance_markdown(self) -> str:
        header = ["rank", "policy", "method", "initial value", "effective sample size", "clipped weights"]
        rows = []
        for rank, entry in enumerate(self, 1):
            est = entry.importance
            assert est is not None
            ess = f"{est.effective_sample_size:.1f} of {est.n_episodes}"
            rows.append(
                [str(rank), entry.name, est.method, f"{est.initial_value:.4g}", ess, f"{est.clipped_fraction:.1%}"]
            )
        return _table(header, rows)

    def _model_markdown(self) -> str:
        first = self[0].model
        assert first is not None
        header = ["rank", "policy", "initial value", f"spread of {len(first.members)} models",
                  f"{first.confidence:.0%} lower bound", "held-out model error"]  # fmt: skip
        rows = []
        for rank, entry in enumerate(self, 1):
            est = entry.model
            assert est is not None
            rows.append([str(rank), entry.name, f"{est.initial_value:.4g}", f"{est.initial_value_std:.2g}",
                         f"{est.lower_bound:.4g}", f"{est.model_error:.3g}"])  # fmt: skip
        return _table(header, rows)

    def __str__(self) -> str:
        return self.to_markdown()


def _table(header: list[str], rows: list[list[str]]) -> str:
    """A markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def select_policy(
    candidates: Mapping[str, Candidate] | Sequence[Candidate],
    dataset: DatasetLike,
    n_steps: int = 10_000,
    *,
    seed: int = 0,
    return_threshold: float | None = None,
    max_bellman_ratio: float | None = 10.0,
    ensemble_size: int = 1,
    objective: str = "value",
    confidence: float = 0.9,
    prior_scale: float = 0.0,
    method: str = "fqe",
    behaviour: Candidate | None = None,
    behaviour_steps: int = 5000,
    max_weight: float | None = 100.0,
    model_kwargs: dict[str, Any] | None = None,
    progress_bar: bool = False,
    **fqe_kwargs: Any,
) -> PolicyRanking:
    """Rank policies by their estimated value on ``dataset``: one FQE each (or an ensemble of ``ensemble_size``,
    or an importance-sampling estimate), with the same settings and seed.

    Use it to pick a checkpoint (the zips of a ``CheckpointCallback``), a hyperparameter setting or an
    algorithm with no simulator. The estimates are discounted values at the data's initial states; two
    candidates whose values differ by less than their ``initial_value_std`` are not told apart.

    :param candidates: models, policies or paths of saved models; a mapping names them, a sequence takes a
        path's file name (without ``.zip``) or ``candidate <i>`` as the name
    :param dataset: the dataset every FQE is fitted on
    :param n_steps: gradient steps of each FQE
    :param seed: the seed of every FQE (the same held-out episodes and batches for all)
    :param return_threshold: see :meth:`FQE.estimate`
    :param max_bellman_ratio: a candidate whose held-out Bellman error is more than this many times the
        candidates' median, or whose value lies outside the data's value range, is not trusted: its fit diverged
        (typically a policy that acts where the data never went) and it ranks after every trusted one, with a
        warning. ``None``: rank by value alone
    :param ensemble_size: ``1``: one FQE a candidate; more: an :class:`~sb3_bcql.evaluation.ope.ensemble.
        FQEEnsemble` of that many FQEs on bootstrap resamples of the episodes, whose spread is the estimate's
        uncertainty (the cost is ``ensemble_size`` fits a candidate)
    :param objective: ``"value"``: rank by the estimated value; ``"lower_bound"``: by the ensemble's lower
        confidence bound (pessimistic selection: a value that rests on states or actions the data does not
        cover is one the members disagree on, and ranks low). Needs ``ensemble_size >= 2``
    :param confidence: the one-sided confidence of the lower bound, in ``(0.5, 1)``
    :param prior_scale: the scale of the ensemble members' randomised priors (see
        :class:`~sb3_bcql.evaluation.ope.ensemble.FQEEnsemble`)
    :param method: ``"fqe"``: fitted Q evaluation of the deterministic policies; ``"wis"``: per-decision
        weighted importance sampling, ``"dr"``: doubly robust with an FQE of the stochastic policy as its
        ``Q`` (:mod:`~sb3_bcql.evaluation.ope.importance`; both value the candidates' stochastic policies and
        need their densities: SAC, CQL, BCQL, PPO, not TD3); ``"model"``: rollouts of the deterministic policies
        through one :class:`~sb3_bcql.evaluation.ope.model_based.DynamicsEnsemble` fitted for all candidates
        (``n_steps`` gradient steps), ranked by the members' mean (or, with ``objective="lower_bound"``, by its
        lower bound from their spread)
    :param behaviour: for ``"wis"`` and ``"dr"``: the policy that recorded the data; ``None``: fitted to it by
        maximum likelihood, once for all candidates
    :param behaviour_steps: gradient steps of that fit
    :param max_weight: for ``"wis"`` and ``"dr"``: the clip of the cumulative importance weights
    :param model_kwargs: for ``"model"``: settings of the :class:`~sb3_bcql.evaluation.ope.model_based.
        DynamicsEnsemble` (``n_models``, ``net_arch``, ...) and ``horizon``
    :param progress_bar: show each FQE's progress bar
    :param fqe_kwargs: further settings of every :class:`~sb3_bcql.evaluation.ope.fqe.FQE`
    :return: the candidates, best first
    """
    check_integer("n_steps", n_steps)
    check_integer("ensemble_size", ensemble_size)
    check_integer("behaviour_steps", behaviour_steps)
    if method not in SELECTION_METHODS:
        raise ValueError(f"`method` must be one of 'fqe', 'wis', 'dr', 'model', not {method!r}.")
    if method in ("wis", "dr") and (ensemble_size != 1 or objective != "value"):
        raise ValueError(
            f"method={method!r} gives one estimate a candidate: the ensemble and its lower bound are FQE's "
            "(method='fqe') and the learned dynamics' (method='model')."
        )
    if method == "model" and ensemble_size != 1:
        raise ValueError(
            "method='model' fits one ensemble of dynamics models for all candidates: give its size as "
            "model_kwargs={'n_models': n}, not ensemble_size (FQE's)."
        )
    model_kwargs = dict(model_kwargs or {})
    if model_kwargs and method != "model":
        raise ValueError("`model_kwargs` are the learned dynamics' settings: they need method='model'.")
    if max_weight is not None:
        check_number("max_weight", max_weight, low=1.0)
    check_number("confidence", confidence, low=0.5, high=1.0, low_open=True, high_open=True)
    if objective not in OBJECTIVES:
        raise ValueError(f"`objective` must be one of 'value', 'lower_bound', not {objective!r}.")
    if objective == "lower_bound" and ensemble_size < 2 and method != "model":
        raise ValueError(
            "objective='lower_bound' ranks by the spread of an ensemble of FQEs: give `ensemble_size` >= 2 (5 is a "
            "fair start)."
        )
    if "bootstrap" in fqe_kwargs:
        raise TypeError("`bootstrap` is select_policy's to set (every ensemble member is fitted on a resample).")
    if max_bellman_ratio is not None:
        check_number("max_bellman_ratio", max_bellman_ratio, low=1.0)
    FQE.check_settings(**fqe_kwargs)  # a bad setting or candidate is refused before any FQE is fitted
    named = _named(candidates)
    resolved = resolve_dataset(dataset, download=bool(fqe_kwargs.get("download", False)))
    for name, candidate in list(named.items()):  # each loaded once, and checked, before any fit
        named[name] = _checked_candidate(name, candidate, resolved, needs_density=method in ("wis", "dr"))
    ranked = PolicyRanking()
    if method == "model":  # one fit of the dynamics for every candidate
        horizon = model_kwargs.pop("horizon", None)
        with preserved_rng():
            models = DynamicsEnsemble(resolved, seed=seed, **model_kwargs).learn(n_steps)
    elif method != "fqe":
        mu = _checked_candidate("behaviour", behaviour, resolved, True) if behaviour is not None else None
        if mu is None:
            mu = fitted_behaviour(resolved, behaviour_steps, seed, download=bool(fqe_kwargs.get("download", False)))
        settings = {key: fqe_kwargs[key] for key in ("gamma", "reward_scale", "reward_bias") if key in fqe_kwargs}
    for name, candidate in named.items():
        if method == "model":
            valued = model_based_estimate(
                candidate, models, gamma=fqe_kwargs.get("gamma", 0.99), horizon=horizon, confidence=confidence
            )
            ranked.append(RankedPolicy(name, None, model=valued))
        elif method != "fqe":
            fqe = None
            if method == "dr":
                fqe = FQE(candidate, resolved, seed=seed, **{**fqe_kwargs, "deterministic": False})
                fqe.learn(n_steps, progress_bar=progress_bar)
            value = importance_estimate(
                candidate, resolved, method, behaviour=mu, fqe=fqe, max_weight=max_weight, seed=seed, **settings
            )
            ranked.append(RankedPolicy(name, None if fqe is None else fqe.estimate(return_threshold), importance=value))
            del fqe
        elif ensemble_size == 1:
            fqe = FQE(candidate, resolved, seed=seed, **fqe_kwargs)
            fqe.learn(n_steps, progress_bar=progress_bar)
            ranked.append(RankedPolicy(name, fqe.estimate(return_threshold)))
            del fqe
        else:
            ensemble = FQEEnsemble(
                candidate, resolved, n_members=ensemble_size, seed=seed, prior_scale=prior_scale, **fqe_kwargs
            )
            ensemble.learn(n_steps, progress_bar=progress_bar)
            measured = ensemble.estimate(confidence, return_threshold)
            ranked.append(RankedPolicy(name, measured.as_fqe_estimate(), ensemble=measured))
            del ensemble
    if max_bellman_ratio is not None and method == "fqe":
        mark_diverged(ranked, max_bellman_ratio)

    def score(entry: RankedPolicy) -> float:
        return entry.lower_bound if objective == "lower_bound" else entry.value  # type: ignore[return-value]

    ranked.sort(key=lambda entry: (entry.reliable, score(entry)), reverse=True)
    return ranked


def mark_diverged(ranked: list[RankedPolicy], max_bellman_ratio: float) -> None:
    """Set ``reliable`` of each candidate: its value in the data's value range, its held-out Bellman error at
    most ``max_bellman_ratio`` times the candidates' median; warn of those that are not."""
    estimates = [entry.estimate for entry in ranked]
    errors = [estimate.bellman_error for estimate in estimates if estimate is not None and estimate.bellman_error]
    median = float(np.median(errors)) if errors else None
    for entry in ranked:
        if entry.estimate is None:
            continue
        error = entry.estimate.bellman_error
        diverged = median is not None and error is not None and error > max_bellman_ratio * median
        entry.reliable = entry.estimate.in_range and not diverged
    distrusted = [entry.name for entry in ranked if not entry.reliable]
    if distrusted:
        warnings.warn(
            f"FQE's fit of {', '.join(distrusted)} diverged (a held-out Bellman error over {max_bellman_ratio:g} "
            "times the candidates' median, or a value no policy can have on this data): they rank last. Such a "
            "policy acts where the data never went, and FQE cannot value it.",
            stacklevel=3,
        )


def _named(candidates: Mapping[str, Candidate] | Sequence[Candidate]) -> dict[str, Candidate]:
    if isinstance(candidates, Mapping):
        named = {str(name): candidate for name, candidate in candidates.items()}
    elif isinstance(candidates, Sequence) and not isinstance(candidates, str):
        named = {}
        for i, candidate in enumerate(candidates):
            name = pathlib.Path(candidate).stem if isinstance(candidate, (str, os.PathLike)) else f"candidate {i}"
            named[name if name not in named else f"{name} ({i})"] = candidate
    else:
        raise TypeError("select_policy takes a mapping of names to candidates, or a sequence of candidates.")
    if not named:
        raise ValueError("select_policy needs at least one candidate.")
    for name, candidate in named.items():
        if isinstance(candidate, (str, os.PathLike)):
            path = pathlib.Path(candidate)
            if not path.is_file() and not path.with_name(path.name + ".zip").is_file():
                raise FileNotFoundError(f"Candidate {name!r}: no saved model at {path}.")
    return named


def _checked_candidate(
    name: str, candidate: Candidate, dataset: MinariDataset, needs_density: bool = False
) -> BasePolicy:
    """``candidate`` as FQE takes it (a saved model loaded), once its spaces are the dataset's (and, where
    ``needs_density``, once it has a density over actions).

    :raises DatasetError: the candidate acts on other spaces than the dataset's (named)
    :raises TypeError: the candidate is no model, policy or saved model, or has no density where one is needed
    """
    policy = evaluated_policy(candidate)
    refuse_mismatched_space(
        dataset.observation_space,
        dataset.action_space,
        policy,
        f"Candidate {name!r} has the {{space}} space {{theirs}}, but dataset '{dataset.id}' has {{ours}}: every "
        "candidate must be a policy of the dataset's task. Nothing was fitted.",
    )
    if needs_density:
        try:
            check_density(policy, dataset)
        except TypeError as error:
            raise TypeError(f"Candidate {name!r}: {error} Nothing was fitted.") from None
    return policy


class OPECallback(BaseCallback):
    """Every ``eval_freq`` steps, fit an FQE of the policy being trained and log its estimated value.

    A run without an env still gets a learning curve: ``ope/initial_value`` (with ``ope/initial_value_std``,
    ``ope/bellman_error`` and ``ope/soft_opc``) in the model's logger, and every estimate in
    :attr:`evaluations`. With ``warm_start`` one FQE follows the run, each evaluation continuing its fit from
    the last one with the policy's new weights (cheaper; its estimate trails the policy a little); without, each
    evaluation fits a fresh FQE. The FQE's seeding leaves the training run's random streams untouched.

    :param eval_freq: evaluate every this many calls (gradient steps for the offline algorithms)
    :param n_steps: FQE gradient steps per evaluation
    :param dataset: the dataset to fit on (default: the trained model's own)
    :param warm_start: continue one FQE across evaluations (see above)
    :param fqe_kwargs: settings of the :class:`~sb3_bcql.evaluation.ope.fqe.FQE` (its ``seed``: default 0)
    :param verbose: 1: print each estimate
    """

    def __init__(
        self,
        eval_freq: int = 10_000,
        n_steps: int = 5_000,
        dataset: DatasetLike | None = None,
        warm_start: bool = True,
        fqe_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        check_integer("eval_freq", eval_freq)
        check_integer("n_steps", n_steps)
        self.fqe_kwargs = {"seed": 0, **(fqe_kwargs or {})}
        FQE.check_settings(**self.fqe_kwargs)
        self.eval_freq, self.n_steps, self.dataset, self.warm_start = eval_freq, n_steps, dataset, warm_start
        self.fqe: FQE | None = None
        #: ``(num_timesteps, estimate)`` of every evaluation
        self.evaluations: list[tuple[int, FQEEstimate]] = []

    def _init_callback(self) -> None:
        if self.dataset is None and getattr(self.model, "dataset", None) is None:
            raise DatasetError(
                "OPECallback fits FQE on a dataset: give `dataset=` (the trained model has none of its own)."
            )
        if self.dataset is not None:
            dataset = resolve_dataset(self.dataset, download=bool(self.fqe_kwargs.get("download", False)))
            refuse_mismatched_space(
                dataset.observation_space,
                dataset.action_space,
                self.model,
                f"OPECallback's dataset '{dataset.id}' has the {{space}} space {{ours}}, but the trained model has "
                "{theirs}: FQE values the model on data of its own task. Give that task's dataset.",
            )
            self.dataset = dataset

    def _on_step(self) -> bool:
        if self.n_calls % self.eval_freq == 0:
            self.evaluate()
        return True

    def evaluate(self) -> FQEEstimate:
        """Fit (or continue) the FQE of the current policy, log and keep its estimate."""
        # BaseAlgorithm has no dataset; the trained model's own is there (_init_callback checked it)
        dataset = self.dataset if self.dataset is not None else self.model.dataset  # type: ignore[attr-defined]
        with preserved_rng():
            if self.fqe is None or not self.warm_start:
                self.fqe = FQE(self.model, dataset, **{"device": self.model.device, **self.fqe_kwargs})
            else:
                self.fqe.set_evaluated_policy(self.model)
            self.fqe.learn(self.n_steps, reset_num_timesteps=False)
            estimate = self.fqe.estimate()
        self.evaluations.append((self.num_timesteps, estimate))
        self.logger.record("ope/initial_value", estimate.initial_value)
        self.logger.record("ope/initial_value_std", estimate.initial_value_std)
        if estimate.bellman_error is not None:
            self.logger.record("ope/bellman_error", estimate.bellman_error)
        if estimate.soft_opc is not None:
            self.logger.record("ope/soft_opc", estimate.soft_opc)
        if self.verbose >= 1:
            print(f"Step {self.num_timesteps}: FQE initial value {estimate.initial_value:.4g} +/- "
                  f"{estimate.initial_value_std:.2g}")  # fmt: skip
        return estimate
