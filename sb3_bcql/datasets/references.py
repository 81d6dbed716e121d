"""The normalised score's references of a recorded or converted dataset: the builder's, where the env has them."""

from __future__ import annotations

import gymnasium as gym

from sb3_bcql.common.reference_scores import D4RL_REF_SCORES, check_reference_returns
from sb3_bcql.datasets.builder import KNOWN_MAX_RETURNS, KNOWN_MAX_SOURCES, env_short_name, random_return


def checked_references(ref_scores: tuple[float, float] | None) -> tuple[float, float] | None:
    """``ref_scores`` checked (finite, random below expert), or ``None``."""
    if ref_scores is None:
        return None
    return check_reference_returns(ref_scores, "`ref_scores` (--ref-min / --ref-max)")


def reference_scores_of(
    env_id: str | None, ref_scores: tuple[float, float] | None, seed: int, eval_episodes: int = 10
) -> tuple[tuple[float, float] | None, str | None]:
    """The normalised score's references for data of ``env_id``, and where they come from.

    As the builder's: the given ``ref_scores``; else D4RL's for its robots; else, where the env has a known
    maximum return (InvertedPendulum), uniform random actions' mean return (measured here) and that maximum.
    Otherwise none: the dataset's scores are then returns only (an expert return is never guessed from the
    recorded agent, which need not be an expert).
    """
    if ref_scores is not None:
        return ref_scores, "given (ref_scores, or --ref-min / --ref-max)"
    if env_id is None:
        return None, None
    short = env_short_name(env_id)
    if short in D4RL_REF_SCORES:
        return D4RL_REF_SCORES[short], f"D4RL's random and expert returns for {short} (Fu et al., 2020)"
    if short in KNOWN_MAX_RETURNS:
        low = random_return(gym.make(env_id), seed, eval_episodes)
        source = (
            f"0: uniform random actions' mean return over {eval_episodes} episodes; 100: {KNOWN_MAX_SOURCES[short]}"
        )
        return (low, KNOWN_MAX_RETURNS[short]), source
    return None, None
