"""Offline RL (CQL and BCQL) as Stable-Baselines3 algorithms, fed from Minari datasets."""

from sb3_bcql.bcql import BCQL, BoundaryStateGenerator, GaussianNoiseGenerator
from sb3_bcql.common.data import DatasetError, resolve_dataset
from sb3_bcql.common.finite_checks import NonFiniteLossError
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.cql import CQL
from sb3_bcql.evaluation import (
    NormalizedEvalCallback,
    RobustnessResult,
    evaluate_dataset,
    evaluate_normalized,
    evaluate_robustness,
    plot_attack_sweep,
    plot_robustness,
)
from sb3_bcql.evaluation.ope import FQE, OPECallback, select_policy

__version__ = "0.1.0"

__all__ = [
    "BCQL",
    "BoundaryStateGenerator",
    "GaussianNoiseGenerator",
    "CQL",
    "DatasetError",
    "FQE",
    "NonFiniteLossError",
    "NormalizedEvalCallback",
    "OPECallback",
    "OfflineAlgorithm",
    "RobustnessResult",
    "evaluate_dataset",
    "evaluate_normalized",
    "evaluate_robustness",
    "plot_attack_sweep",
    "plot_robustness",
    "resolve_dataset",
    "select_policy",
]
