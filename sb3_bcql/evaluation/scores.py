"""Evaluation with D4RL's normalised score, as a function and as an ``EvalCallback``."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.type_aliases import GymEnv

from sb3_bcql.common.data import DatasetLike, load_transitions, normalized_score, resolve_dataset
from sb3_bcql.common.reference_scores import check_reference_returns, reference_scores_and_source
from sb3_bcql.common.validation import check_integer


@dataclass
class EvaluationResult:
    """Returns of the evaluation episodes and their normalised scores (None without reference scores).

    ``ref_scores`` are the ``(random, expert)`` returns the scores were normalised with and ``ref_source``
    says where they come from (the dataset's metadata, D4RL's table, or the caller).
    """

    returns: np.ndarray
    lengths: np.ndarray
    normalized: np.ndarray | None
    ref_scores: tuple[float, float] | None = None
    ref_source: str | None = None

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std_return(self) -> float:
        return float(np.std(self.returns))

    @property
    def mean_normalized(self) -> float | None:
        return None if self.normalized is None else float(np.mean(self.normalized))

    @property
    def std_normalized(self) -> float | None:
        return None if self.normalized is None else float(np.std(self.normalized))

    def __str__(self) -> str:
        text = f"return {self.mean_return:.1f} +/- {self.std_return:.1f}"
        if self.normalized is not None:
            text = f"normalized score {self.mean_normalized:.1f} +/- {self.std_normalized:.1f}, " + text
        text = f"{text} ({len(self.returns)} episodes)"
        if self.normalized is not None and self.ref_scores is not None:
            low, high = self.ref_scores
            text += f"; 0 = return {low:.1f}, 100 = return {high:.1f}: {self.ref_source}"
        return text


def make_eval_env(model: Any, seed: int | None = None) -> gym.Env:
    """The evaluation env recorded by the model's dataset (works after ``load()`` too)."""
    env_id = getattr(model, "eval_env_id", None)
    if env_id is None:
        raise ValueError(
            "The model's dataset records no evaluation env: pass `env=` (a Gym env or an env id) to evaluate."
        )
    return _monitored(env_id, seed)


def _monitored(env_id: str, seed: int | None) -> gym.Env:
    env: gym.Env = Monitor(gym.make(env_id))
    if seed is not None:
        env.reset(seed=seed)
    return env


def evaluate_normalized(
    model: Any,
    env: GymEnv | str | None = None,
    n_eval_episodes: int = 10,
    deterministic: bool = True,
    ref_scores: tuple[float, float] | None = None,
    seed: int | None = None,
) -> EvaluationResult:
    """Run ``n_eval_episodes`` episodes and report returns and D4RL normalised scores.

    :param model: a trained model (anything with ``predict``); its ``ref_scores`` (from its
        dataset, saved with it) and ``eval_env_id`` are used when not given
    :param env: the env to evaluate on; ``None`` uses the dataset's evaluation env
    :param n_eval_episodes: number of episodes
    :param deterministic: use deterministic actions
    :param ref_scores: ``(random return, expert return)`` for the normalised score; default: the model's
        (the dataset's own, else D4RL's for a public Minari MuJoCo id: :mod:`sb3_bcql.common.reference_scores`)
    :param seed: seed of the evaluation env's first reset
    :return: the returns, the normalised scores and the references used (``ref_scores``, ``ref_source``)
    """
    check_integer("n_eval_episodes", n_eval_episodes)  # 2.5 would silently run 2
    ref, source = references(model, ref_scores)  # checked before any episode
    if env is None:
        env = make_eval_env(model, seed=seed)
    elif isinstance(env, str):
        env = _monitored(env, seed)
    returns, lengths = evaluate_policy(
        model,
        env,
        n_eval_episodes=n_eval_episodes,
        deterministic=deterministic,
        return_episode_rewards=True,
    )
    returns_arr = np.asarray(returns, dtype=np.float64)
    return EvaluationResult(
        returns=returns_arr,
        lengths=np.asarray(lengths),
        normalized=None if ref is None else normalized_score(returns_arr, ref),
        ref_scores=ref,
        ref_source=source,
    )


#: the source of reference scores passed as ``ref_scores=``
GIVEN_SOURCE = "given as ref_scores="


def references(
    model: Any, ref_scores: tuple[float, float] | None, source: str | None = None
) -> tuple[tuple[float, float] | None, str | None]:
    """The references of a normalised score and their source: ``ref_scores`` where given (with ``source``,
    default "given as ref_scores="), else the model's (from its dataset, saved with it)."""
    if ref_scores is not None:
        return check_reference_returns(ref_scores, "`ref_scores`"), source or GIVEN_SOURCE
    ref = getattr(model, "ref_scores", None)
    if ref is None:
        return None, None
    return check_reference_returns(ref, "The model's ref_scores"), getattr(model, "ref_scores_source", None)


def evaluate_dataset(dataset: DatasetLike, ref_scores: tuple[float, float] | None = None) -> EvaluationResult:
    """The behaviour policy's score: the returns of the dataset's own episodes, normalised as a model's are.

    The baseline an offline algorithm should beat. A dataset built to a step budget may end in an episode cut
    short by the budget, which counts as it is.

    :param dataset: a Minari id, a dataset folder or a ``MinariDataset``
    :param ref_scores: ``(random return, expert return)``; default: the dataset's
        (:mod:`sb3_bcql.common.reference_scores`)
    """
    dataset = resolve_dataset(dataset)
    transitions = load_transitions(dataset)
    ref, source = references(None, ref_scores) if ref_scores is not None else reference_scores_and_source(dataset)
    returns = transitions.episode_returns
    return EvaluationResult(
        returns=returns,
        lengths=transitions.episode_lengths,
        normalized=None if ref is None else normalized_score(returns, ref),
        ref_scores=ref,
        ref_source=source,
    )


class NormalizedEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` that also reports the D4RL normalised score.

    Takes the arguments of :class:`~stable_baselines3.common.callbacks.EvalCallback`, plus
    ``ref_scores`` (default: the model's, from its dataset) and ``ref_scores_source`` (where they come
    from). Logs ``eval/normalized_score`` and ``eval/normalized_score_std`` next to
    ``eval/mean_reward`` and ``eval/ref_source`` (not to TensorBoard), writes ``normalized_results``,
    ``ref_scores`` and ``ref_source`` into ``evaluations.npz`` next to SB3's ``results``, with the phase of
    each evaluation (``phases``: ``"offline"`` or ``"finetune"``, and ``finetune_start``, the timestep where
    fine-tuning began, once it has), and picks the
    best model by mean return as SB3 does (the normalised score is monotone in it).
    """

    def __init__(
        self,
        *args: Any,
        ref_scores: tuple[float, float] | None = None,
        ref_scores_source: str | None = None,
        **kwargs: Any,
    ):
        super().__init__(*args, **kwargs)
        self.ref_scores = None if ref_scores is None else check_reference_returns(ref_scores, "`ref_scores`")
        self.ref_scores_source = ref_scores_source
        self.evaluations_normalized: list[list[float]] = []
        self.evaluations_phase: list[str] = []

    def _on_step(self) -> bool:
        if not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
            return True
        ref, source = references(self.model, self.ref_scores, self.ref_scores_source)
        episode_rewards, episode_lengths = evaluate_policy(
            self.model,
            self.eval_env,
            n_eval_episodes=self.n_eval_episodes,
            render=self.render,
            deterministic=self.deterministic,
            return_episode_rewards=True,
            warn=self.warn,
        )
        rewards = np.asarray(episode_rewards, dtype=np.float64)
        normalized = None if ref is None else normalized_score(rewards, ref)
        if self.log_path is not None:
            self.evaluations_timesteps.append(self.num_timesteps)
            self.evaluations_results.append(rewards.tolist())
            self.evaluations_length.append(np.asarray(episode_lengths, dtype=np.int64).tolist())
            self.evaluations_phase.append(getattr(self.model, "phase", "offline"))
            extra: dict[str, Any] = {"phases": np.asarray(self.evaluations_phase)}
            start = getattr(self.model, "finetune_start_timesteps", None)
            if start is not None:
                extra["finetune_start"] = np.asarray(start)
            if normalized is not None:
                self.evaluations_normalized.append(normalized.tolist())
                extra["normalized_results"] = self.evaluations_normalized
                extra["ref_scores"], extra["ref_source"] = np.asarray(ref), np.asarray(str(source))
            np.savez(
                self.log_path,
                timesteps=self.evaluations_timesteps,
                results=self.evaluations_results,
                ep_lengths=self.evaluations_length,
                **extra,
            )
        mean_reward, std_reward = float(np.mean(rewards)), float(np.std(rewards))
        self.last_mean_reward = mean_reward
        self.logger.record("eval/mean_reward", mean_reward)
        self.logger.record("eval/mean_ep_length", float(np.mean(episode_lengths)))
        message = f"Eval num_timesteps={self.num_timesteps}, episode_reward={mean_reward:.2f} +/- {std_reward:.2f}"
        if normalized is not None:
            self.logger.record("eval/normalized_score", float(np.mean(normalized)))
            self.logger.record("eval/normalized_score_std", float(np.std(normalized)))
            self.logger.record("eval/ref_source", str(source), exclude="tensorboard")
            message += f", normalized score={np.mean(normalized):.1f} +/- {np.std(normalized):.1f}"
        if self.verbose >= 1:
            print(message)
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)

        continue_training = True
        if mean_reward > self.best_mean_reward:
            if self.best_model_save_path is not None:
                self.model.save(os.path.join(self.best_model_save_path, "best_model"))
            self.best_mean_reward = mean_reward
            if self.callback_on_new_best is not None:
                continue_training = self.callback_on_new_best.on_step()
        if self.callback is not None:
            continue_training = continue_training and self._on_event()
        return continue_training
