"""Gym wrappers: ``from sb3_bcql.wrappers import OfflineEnv, NormalizedScoreInfo``."""

from sb3_bcql.common.wrappers import NormalizedScoreInfo, OfflineEnv

__all__ = ["NormalizedScoreInfo", "OfflineEnv"]
