"""Choosing a policy without a simulator: candidates ranked by FQE, and an FQE curve along training."""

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
from sb3_bcql.evaluation.ope.fqe import FQE, FQEEstimate, evaluated_policy

Candidate = BaseAlgorithm | BasePolicy | str | os.PathLike


@dataclasses.dataclass
class RankedPolicy:
    """One candidate of :func:`select_policy`: its name, FQE's estimate of it, and whether that estimate is
    trusted (``reliable``: in the data's value range, and a held-out Bellman error within ``max_bellman_ratio``
    of the candidates' median)."""

    name: str
    estimate: FQEEstimate
    reliable: bool = True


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
        """A table of the ranking: initial value with its bootstrap std, Bellman error, SoftOPC."""
        lines = [
            "| rank | policy | initial value | bootstrap std | Bellman error | SoftOPC | trusted |",
            "|---|---|---|---|---|---|---|",
        ]
        for rank, entry in enumerate(self, 1):
            est = entry.estimate
            bellman = "n/a" if est.bellman_error is None else f"{est.bellman_error:.4g}"
            soft_opc = "n/a" if est.soft_opc is None else f"{est.soft_opc:.4g}"
            lines.append(
                f"| {rank} | {entry.name} | {est.initial_value:.4g} | {est.initial_value_std:.2g} | {bellman} "
                f"| {soft_opc} | {'yes' if entry.reliable else 'no'} |"
            )
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.to_markdown()


def select_policy(
    candidates: Mapping[str, Candidate] | Sequence[Candidate],
    dataset: DatasetLike,
    n_steps: int = 10_000,
    *,
    seed: int = 0,
    return_threshold: float | None = None,
    max_bellman_ratio: float | None = 10.0,
    progress_bar: bool = False,
    **fqe_kwargs: Any,
) -> PolicyRanking:
    """Rank policies by their FQE-estimated value on ``dataset``: one FQE each, with the same settings and seed.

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
    :param progress_bar: show each FQE's progress bar
    :param fqe_kwargs: further settings of every :class:`~sb3_bcql.evaluation.ope.fqe.FQE`
    :return: the candidates, best first
    """
    check_integer("n_steps", n_steps)
    if max_bellman_ratio is not None:
        check_number("max_bellman_ratio", max_bellman_ratio, low=1.0)
    FQE.check_settings(**fqe_kwargs)  # a bad setting or candidate is refused before any FQE is fitted
    named = _named(candidates)
    resolved = resolve_dataset(dataset, download=bool(fqe_kwargs.get("download", False)))
    for name, candidate in list(named.items()):  # each loaded once, and checked, before any fit
        named[name] = _checked_candidate(name, candidate, resolved)
    ranked = PolicyRanking()
    for name, candidate in named.items():
        fqe = FQE(candidate, dataset, seed=seed, **fqe_kwargs)
        fqe.learn(n_steps, progress_bar=progress_bar)
        ranked.append(RankedPolicy(name, fqe.estimate(return_threshold)))
        del fqe
    if max_bellman_ratio is not None:
        mark_diverged(ranked, max_bellman_ratio)
    ranked.sort(key=lambda entry: (entry.reliable, entry.estimate.initial_value), reverse=True)
    return ranked


def mark_diverged(ranked: list[RankedPolicy], max_bellman_ratio: float) -> None:
    """Set ``reliable`` of each candidate: its value in the data's value range, its held-out Bellman error at
    most ``max_bellman_ratio`` times the candidates' median; warn of those that are not."""
    errors = [entry.estimate.bellman_error for entry in ranked if entry.estimate.bellman_error is not None]
    median = float(np.median(errors)) if errors else None
    for entry in ranked:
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


def _checked_candidate(name: str, candidate: Candidate, dataset: MinariDataset) -> Candidate:
    """``candidate`` as FQE takes it (a saved model loaded), once its spaces are the dataset's.

    :raises DatasetError: the candidate acts on other spaces than the dataset's (named)
    :raises TypeError: the candidate is no model, policy or saved model
    """
    policy = evaluated_policy(candidate)
    refuse_mismatched_space(
        dataset.observation_space,
        dataset.action_space,
        policy,
        f"Candidate {name!r} has the {{space}} space {{theirs}}, but dataset '{dataset.id}' has {{ours}}: every "
        "candidate must be a policy of the dataset's task. Nothing was fitted.",
    )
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
