"""Offline RL as Stable-Baselines3 algorithms (those of :mod:`sb3_bcql.registry`), fed from Minari datasets."""

from typing import Any

import sb3_bcql.envs  # noqa: F401 - registers the package's envs with Gymnasium (MiniGrid tasks as images)
from sb3_bcql.bcql import BCQL, BoundaryStateGenerator, GaussianNoiseGenerator
from sb3_bcql.common.data import DatasetError, resolve_dataset, returns_reward_scale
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
from sb3_bcql.registry import ALGORITHMS

__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    """Every registered algorithm by its name (``from sb3_bcql import IQL``), and :func:`~sb3_bcql.export.export_sb3`,
    imported when first asked for (so that ``python -m sb3_bcql.export`` runs a module not imported yet)."""
    if name == "export_sb3":
        from sb3_bcql.export import export_sb3

        return export_sb3
    for entry in ALGORITHMS:
        if entry.name == name:
            return entry.load()
    raise AttributeError(f"module 'sb3_bcql' has no attribute {name!r}")


__all__ = [
    "BCQL",
    "CQL",
    "BoundaryStateGenerator",
    "GaussianNoiseGenerator",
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
    "export_sb3",
    "plot_attack_sweep",
    "plot_robustness",
    "resolve_dataset",
    "returns_reward_scale",
    "select_policy",
]
__all__ += [entry.name for entry in ALGORITHMS if entry.name not in __all__]
