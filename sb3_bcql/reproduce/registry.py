"""The experiments of the reproduction, one entry each: its variants, what one of its jobs measures, its section of
the report. The order of :data:`REGISTRY` is the order of the jobs (``--job K``) and of the report's sections.

Adding an experiment: its run function (:mod:`~sb3_bcql.reproduce.experiments`), its section function
(:mod:`~sb3_bcql.reproduce.sections`), its entry here and its name in :data:`~sb3_bcql.reproduce.scales.EXPERIMENTS`
(which a :class:`~sb3_bcql.reproduce.scales.Scale` selects from).
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable
from typing import Any

from sb3_bcql.reproduce import experiments, sections
from sb3_bcql.reproduce.scales import EXPERIMENTS, Scale

#: ``(scale, results folder, env id, level, variant value, seed)`` -> the job's record
Run = Callable[[Scale, pathlib.Path, str, str, Any, int], dict]


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One experiment of the reproduction.

    :param name: its name (``--experiments``, the first part of its jobs' names)
    :param variants: the variants of a task and seed at a scale, by label (the label names the job's file; the
        value goes to ``run``)
    :param run: what one job measures, given the variant's value
    :param section: its section of the report (:mod:`sb3_bcql.reproduce.sections`)
    :param seeds: its seeds at a scale (default: the scale's)
    :param runs_on: whether it runs on a task (by name) at a scale (default: on every task)
    """

    name: str
    variants: Callable[[Scale], dict[str, Any]]
    run: Run
    section: Callable[..., sections.Section]
    seeds: Callable[[Scale], tuple[int, ...]] = lambda scale: scale.seeds
    runs_on: Callable[[Scale, str], bool] = lambda scale, task: True


def _no_variant(run: Callable[[Scale, pathlib.Path, str, str, int], dict]) -> Run:
    """A run function of an experiment with a single variant, which it does not read."""
    return lambda scale, results, env_id, level, _value, seed: run(scale, results, env_id, level, seed)


def main_variants(scale: Scale) -> dict[str, str | None]:
    """``cql`` (no estimator), then the scale's main BCQLs with their estimators."""
    return {"cql": None, **scale.bcql_variants}


REGISTRY: dict[str, Experiment] = {
    entry.name: entry
    for entry in (
        Experiment("main", main_variants, experiments.run_main, sections.main_section),
        Experiment(
            "lambda",
            lambda scale: {f"lambda{lam:g}": float(lam) for lam in scale.lambdas},
            experiments.run_lambda,
            sections.lambda_section,
        ),
        Experiment(
            "beta",
            lambda scale: {f"beta{beta:g}": float(beta) for beta in scale.betas},
            experiments.run_beta,
            sections.beta_section,
        ),
        Experiment(
            "robustness",
            lambda scale: {"cql-bcql": None},
            _no_variant(experiments.run_robustness),
            sections.robustness_section,
        ),
        Experiment(
            "attacks",
            lambda scale: {"cql-bcql": None},
            _no_variant(experiments.run_attacks),
            sections.attacks_section,
        ),
        Experiment(
            "estimators",
            lambda scale: {estimator: estimator for estimator in scale.checked_estimators},
            experiments.run_estimators,
            sections.estimators_section,
        ),
        Experiment("ood", lambda scale: {"cql-bcql": None}, _no_variant(experiments.run_ood), sections.ood_section),
        Experiment(
            "coverage",
            main_variants,
            experiments.run_coverage,
            sections.coverage_section,
            seeds=lambda scale: scale.coverage_seeds,
            runs_on=lambda scale, task: task in scale.coverage_cut,
        ),
    )
}
assert tuple(REGISTRY) == EXPERIMENTS, "the registry and scales.EXPERIMENTS name the same experiments in one order"
