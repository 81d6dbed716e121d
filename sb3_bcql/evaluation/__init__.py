"""Scoring and robustness: what a trained model is measured with.

- :mod:`~sb3_bcql.evaluation.scores`: normalised scores of a model (``evaluate_normalized``), of a dataset's own
  episodes (``evaluate_dataset``), and the evaluation callback that records them;
- :mod:`~sb3_bcql.evaluation.dataset_env`: a dataset's env with D4RL's habits (``OfflineEnv``,
  ``NormalizedScoreInfo``);
- :mod:`~sb3_bcql.evaluation.perturbations`: random perturbations of an env (``ObservationNoise``,
  ``InitialStateNoise``, ``InitialStateShift``, ``RandomPush``, ``ActuatorNoise``);
- :mod:`~sb3_bcql.evaluation.attacks`: adversarial observations (RORL's random, action-diff and min-Q attacks);
- :mod:`~sb3_bcql.evaluation.robustness`: a model scored under those, as a table and plots.
"""

from sb3_bcql.evaluation.attacks import AdversarialObservation, ObservationAttack, attack_sweep
from sb3_bcql.evaluation.dataset_env import NormalizedScoreInfo, OfflineEnv
from sb3_bcql.evaluation.perturbations import (
    ActuatorNoise,
    InitialStateNoise,
    InitialStateShift,
    ObservationNoise,
    RandomPush,
    dataset_observation_std,
)
from sb3_bcql.evaluation.robustness import RobustnessResult, evaluate_robustness, plot_attack_sweep, plot_robustness
from sb3_bcql.evaluation.scores import EvaluationResult, NormalizedEvalCallback, evaluate_dataset, evaluate_normalized

__all__ = [
    "ActuatorNoise",
    "AdversarialObservation",
    "EvaluationResult",
    "InitialStateNoise",
    "InitialStateShift",
    "NormalizedEvalCallback",
    "NormalizedScoreInfo",
    "ObservationAttack",
    "ObservationNoise",
    "OfflineEnv",
    "RandomPush",
    "RobustnessResult",
    "attack_sweep",
    "dataset_observation_std",
    "evaluate_dataset",
    "evaluate_normalized",
    "evaluate_robustness",
    "plot_attack_sweep",
    "plot_robustness",
]
