"""Building D4RL-style Minari datasets locally (``python -m sb3_bcql.datasets --help``)."""

from sb3_bcql.datasets.builder import (
    D4RL_REF_SCORES,
    LEVELS,
    build_command,
    build_datasets,
    collect_episodes,
    default_dataset_id,
    env_short_name,
)
from sb3_bcql.datasets.d4rl_import import d4rl_episodes, import_d4rl

__all__ = [
    "D4RL_REF_SCORES",
    "LEVELS",
    "build_command",
    "build_datasets",
    "collect_episodes",
    "d4rl_episodes",
    "default_dataset_id",
    "env_short_name",
    "import_d4rl",
]
