"""The reference returns of the normalised score: the dataset's own, else a documented table.

D4RL's normalised score is ``100 * (R - R_random) / (R_expert - R_random)``. D4RL's datasets, and the ones
this package builds, carry ``ref_min_score`` / ``ref_max_score``. The public Minari MuJoCo datasets
(``mujoco/<robot>/<level>-v0``, made with SB3's SAC on the Gymnasium v5 envs) carry none, so for them the
score uses D4RL's random and expert returns of the same robots (:data:`D4RL_REF_SCORES`), the usual choice in
papers. Those were measured on the older gym MuJoCo envs (v2/v3); the v5 envs' dynamics and rewards are close
but not identical, so scores on the two scales compare approximately. Every score says which references it
used (:func:`reference_scores_and_source`).
"""

from __future__ import annotations

import math
import re
import warnings
from typing import Any

from minari import MinariDataset

#: D4RL's reference returns ``(random, expert)`` of the MuJoCo locomotion robots: ``REF_MIN_SCORE`` and
#: ``REF_MAX_SCORE`` of D4RL's ``infos.py`` (Fu et al., "D4RL: Datasets for Deep Data-Driven Reinforcement
#: Learning", 2020)
D4RL_REF_SCORES = {
    "halfcheetah": (-280.178953, 12135.0),
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
    "ant": (-325.6, 3879.7),
}
#: the source of a score made with the dataset's own references
DATASET_SOURCE = "the dataset's ref_min_score / ref_max_score"
#: the metadata key where this package's builder records how the dataset's references were made
REF_SOURCE_KEY = "ref_source"
#: the ids of the public Minari MuJoCo datasets: ``mujoco/<robot>/<level>-v<version>``
PUBLIC_MUJOCO_ID = re.compile(r"^mujoco/(?P<robot>[a-z0-9]+)/[a-z-]+-v\d+\Z")


def d4rl_source(robot: str) -> str:
    """The source of a score made with D4RL's references for ``robot``."""
    return f"D4RL's random and expert returns for {robot} (Fu et al., 2020), the dataset having none"


def public_reference_scores(dataset_id: str) -> tuple[tuple[float, float], str] | None:
    """D4RL's references and their source for a public Minari MuJoCo id of a D4RL robot, else ``None``."""
    match = PUBLIC_MUJOCO_ID.match(dataset_id)
    if match is None or match["robot"] not in D4RL_REF_SCORES:
        return None
    return D4RL_REF_SCORES[match["robot"]], d4rl_source(match["robot"])


def check_reference_returns(ref_scores: Any, what: str = "ref_scores") -> tuple[float, float]:
    """``(random return, expert return)`` as floats, if both are finite and the expert's is above the
    random one; else ``ValueError``. An expert return at or below the random one would invert (or divide
    by zero) every normalised score made with it.

    :param what: how the message names the pair (a parameter, the flags, where it was measured)
    """
    try:
        low, high = (float(value) for value in ref_scores)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a pair (random return, expert return), got {ref_scores!r}.") from None
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ValueError(f"{what} must be finite returns, got ({low}, {high}).")
    if high <= low:
        raise ValueError(
            f"{what}: the expert return {high:g} is not above the random return {low:g}, so every normalised "
            "score made with them would be inverted. Give the references in the right order, or train the "
            "expert longer (--sac-steps) or give one (--behavior-policy)."
        )
    return low, high


def reference_scores_and_source(dataset: MinariDataset) -> tuple[tuple[float, float] | None, str | None]:
    """``((random return, expert return), source)`` for ``dataset``: its own ``ref_min_score`` /
    ``ref_max_score`` where it has them, else D4RL's for a public Minari MuJoCo id, else ``(None, None)``.

    A dataset whose own expert return is not above its random one gets a warning and no references (no
    normalised score rather than an inverted one)."""
    meta = dataset.storage.metadata
    low, high = meta.get("ref_min_score"), meta.get("ref_max_score")
    if low is not None and high is not None:
        try:
            checked = check_reference_returns((low, high), f"Dataset '{dataset.id}''s ref_min_score / ref_max_score")
            how = meta.get(REF_SOURCE_KEY)
            return checked, DATASET_SOURCE if not isinstance(how, str) else f"{DATASET_SOURCE}; {how}"
        except ValueError as error:
            warnings.warn(f"{error} Its scores are not normalised.", stacklevel=2)
            return None, None
    public = public_reference_scores(dataset.id)
    if public is not None:
        return public
    return None, None


def reference_scores(dataset: MinariDataset) -> tuple[float, float] | None:
    """``(random return, expert return)`` of :func:`reference_scores_and_source`, or ``None``."""
    return reference_scores_and_source(dataset)[0]
