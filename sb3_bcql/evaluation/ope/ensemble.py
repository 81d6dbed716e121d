"""An ensemble of fitted Q evaluations on bootstrap resamples of the dataset's episodes.

One FQE gives one value; how far to trust it is not in it. Fitted on ``n_members`` bootstrap resamples of the
episodes (and from as many initialisations), the members agree where the data pins the value down and differ
where it does not: on few episodes, and for a policy whose actions leave the data's support, which each member
extrapolates its own way. Their spread is the estimate's uncertainty, and ``mean - z * spread`` a lower confidence
bound to rank by (pessimistic selection: :func:`~sb3_bcql.evaluation.ope.selection.select_policy` with
``objective="lower_bound"``).
"""

from __future__ import annotations

import dataclasses
import statistics
from typing import Any

import numpy as np

from sb3_bcql.common.data import DatasetLike, resolve_dataset
from sb3_bcql.common.validation import check_integer, check_number
from sb3_bcql.evaluation.ope.fqe import FQE, FQEEstimate, evaluated_policy


@dataclasses.dataclass
class EnsembleEstimate:
    """What :meth:`FQEEnsemble.estimate` measured.

    :param initial_value: the members' mean estimated value at the data's initial states
    :param spread: the standard deviation of the members' values (``ddof=1``): the uncertainty of the estimate
    :param lower_bound: ``initial_value - z * spread``, ``z`` the standard normal quantile of ``confidence``
    :param confidence: the one-sided confidence of ``lower_bound``
    :param members: each member's own estimate
    """

    initial_value: float
    spread: float
    lower_bound: float
    confidence: float
    members: list[FQEEstimate]

    def as_fqe_estimate(self) -> FQEEstimate:
        """The ensemble as one :class:`FQEEstimate`: the members' mean value, with their spread as its std, and
        the means of their Bellman errors and SoftOPCs (the members share the data's value range)."""

        def mean(values: list[float | None]) -> float | None:
            kept = [value for value in values if value is not None]
            return float(np.mean(kept)) if kept else None

        return dataclasses.replace(
            self.members[0],
            initial_value=self.initial_value,
            initial_value_std=self.spread,
            bellman_error=mean([member.bellman_error for member in self.members]),
            soft_opc=mean([member.soft_opc for member in self.members]),
        )

    def __str__(self) -> str:
        values = ", ".join(f"{member.initial_value:.4g}" for member in self.members)
        return (
            f"FQE ensemble of {len(self.members)} (discounted, gamma {self.members[0].gamma:g}): initial value "
            f"{self.initial_value:.4g} +/- {self.spread:.2g} (members: {values}); {self.confidence:.0%} lower bound "
            f"{self.lower_bound:.4g}"
        )


class FQEEnsemble:
    """``n_members`` :class:`~sb3_bcql.evaluation.ope.fqe.FQE` of one policy, member ``k`` with seed ``seed + k``,
    ``bootstrap=True`` (fitted on a resample, with replacement, of the episodes it does not hold out) and a
    randomised prior of ``prior_scale``.

    Each member holds its own buffer: the memory is ``n_members`` times one FQE's.

    :param policy: the evaluated policy (as :class:`~sb3_bcql.evaluation.ope.fqe.FQE` takes it; a path is loaded once)
    :param dataset: the dataset every member is fitted on
    :param n_members: the number of FQEs (at least 2: a spread needs two)
    :param seed: the first member's seed
    :param prior_scale: the scale of each member's prior network (``prior_scale`` of
        :class:`~sb3_bcql.evaluation.ope.policies.FQEPolicy`), in the units of the values; ``0``: bootstrap
        alone. The members only disagree off the data where it is large against the values (on the
        linear-quadratic task of the tests, about the width of the value range, 20 times the values); too large
        for the fit's steps, it swamps the estimate on the data too (see the OPE guide)
    :param fqe_kwargs: further settings of every member
    """

    def __init__(
        self,
        policy: Any,
        dataset: DatasetLike,
        n_members: int = 5,
        seed: int = 0,
        prior_scale: float = 0.0,
        **fqe_kwargs: Any,
    ):
        check_integer("n_members", n_members, low=2)
        check_integer("seed", seed, low=0)
        check_number("prior_scale", prior_scale, low=0.0)
        if "bootstrap" in fqe_kwargs:
            raise TypeError("`bootstrap` is set by FQEEnsemble (every member is fitted on a resample): remove it.")
        FQE.check_settings(**fqe_kwargs)
        resolved = resolve_dataset(dataset, download=bool(fqe_kwargs.get("download", False)))
        evaluated = evaluated_policy(policy)
        #: the scale of the members' priors, in the units of the values
        self.prior_scale = float(prior_scale)
        policy_kwargs = {**(fqe_kwargs.pop("policy_kwargs", None) or {}), "prior_scale": self.prior_scale}
        self.members = [
            FQE(evaluated, resolved, seed=seed + k, bootstrap=True, policy_kwargs=policy_kwargs, **fqe_kwargs)
            for k in range(n_members)
        ]

    def learn(self, n_steps: int, progress_bar: bool = False) -> FQEEnsemble:
        """``n_steps`` gradient steps of every member."""
        check_integer("n_steps", n_steps)
        for member in self.members:
            member.learn(n_steps, progress_bar=progress_bar)
        return self

    def estimate(self, confidence: float = 0.9, return_threshold: float | None = None) -> EnsembleEstimate:
        """The members' mean value, their spread and the lower bound at ``confidence`` (see
        :class:`EnsembleEstimate`).

        :param confidence: the one-sided confidence of the lower bound, in ``(0.5, 1)``
        :param return_threshold: see :meth:`FQE.estimate <sb3_bcql.evaluation.ope.fqe.FQE.estimate>`
        """
        check_number("confidence", confidence, low=0.5, high=1.0, low_open=True, high_open=True)
        members = [member.estimate(return_threshold) for member in self.members]
        values = np.array([member.initial_value for member in members])
        mean, spread = float(values.mean()), float(values.std(ddof=1))
        z = statistics.NormalDist().inv_cdf(confidence)
        return EnsembleEstimate(mean, spread, mean - z * spread, confidence, members)
