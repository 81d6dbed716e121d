"""Minari datasets made locally: D4RL-style builds, recordings of any SB3 agent, SB3 replay buffers
(``python -m sb3_bcql.datasets --help``)."""

from sb3_bcql.common.reference_scores import D4RL_REF_SCORES
from sb3_bcql.datasets.builder import (
    LEVELS,
    build_command,
    build_datasets,
    collect_episodes,
    default_dataset_id,
    env_short_name,
)
from sb3_bcql.datasets.combine import combine_datasets
from sb3_bcql.datasets.coverage import coverage_threshold, cut_coverage_hole
from sb3_bcql.datasets.d4rl_import import d4rl_episodes, import_d4rl
from sb3_bcql.datasets.image_only import image_only_dataset
from sb3_bcql.datasets.record import record_dataset
from sb3_bcql.datasets.replay_buffer import replay_buffer_to_dataset
from sb3_bcql.datasets.replay_episodes import replay_buffer_episodes

__all__ = [
    "D4RL_REF_SCORES",
    "LEVELS",
    "build_command",
    "build_datasets",
    "collect_episodes",
    "combine_datasets",
    "coverage_threshold",
    "cut_coverage_hole",
    "d4rl_episodes",
    "default_dataset_id",
    "env_short_name",
    "image_only_dataset",
    "import_d4rl",
    "record_dataset",
    "replay_buffer_episodes",
    "replay_buffer_to_dataset",
]
