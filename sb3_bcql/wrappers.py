"""Gym wrappers: the dataset's env (``OfflineEnv``, ``NormalizedScoreInfo``) and perturbations for robustness.

``ObservationNoise``, ``InitialStateNoise``, ``RandomPush`` and ``ActionNoise`` perturb an env;
``AdversarialObservation`` attacks what a model observes (RORL's random, action-diff and min-Q attacks);
``sb3_bcql.evaluate_robustness`` scores a model under them.
"""

from sb3_bcql.common.attacks import AdversarialObservation, ObservationAttack, attack_sweep
from sb3_bcql.common.perturbations import (
    ActionNoise,
    InitialStateNoise,
    ObservationNoise,
    RandomPush,
    dataset_observation_std,
)
from sb3_bcql.common.wrappers import NormalizedScoreInfo, OfflineEnv

__all__ = [
    "ActionNoise",
    "AdversarialObservation",
    "ObservationAttack",
    "attack_sweep",
    "InitialStateNoise",
    "NormalizedScoreInfo",
    "ObservationNoise",
    "OfflineEnv",
    "RandomPush",
    "dataset_observation_std",
]
